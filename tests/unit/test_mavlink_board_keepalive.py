"""MavlinkBoard keepalive (CPU per frame): the last setpoint is re-sent only when no
setpoint went out for a keepalive period, so a loop streaming at 30 Hz is not doubled by the
20 Hz re-sends, and the stream never has a gap longer than the period."""

from __future__ import annotations

import itertools

from gcs.links.mavlink import MavlinkBoard


def _board(hz: float = 20.0) -> MavlinkBoard:
    b = MavlinkBoard.__new__(MavlinkBoard)  # the decision alone: no connection, no threads
    b.keepalive_s = 1.0 / hz
    b._sent_at = float("-inf")
    return b


def _simulate(sends_at: list[float], until: float, hz: float = 20.0) -> list[float]:
    """Times of all setpoints out: the loop's and the keepalive thread's re-sends."""
    b = _board(hz)
    out: list[float] = []
    loop = sorted(sends_at)
    t_wake = b.keepalive_s
    while t_wake < until:
        while loop and loop[0] <= t_wake:
            b._sent_at = loop.pop(0)
            out.append(b._sent_at)
        resend, wait = b._keepalive_due(t_wake)
        if resend:
            b._sent_at = t_wake
            out.append(t_wake)
        t_wake += wait
    return sorted(out + loop)


def test_no_resends_while_the_loop_streams_faster():
    loop = [k / 30.0 for k in range(60)]  # 2 s at 30 Hz
    out = _simulate(loop, 2.0)
    assert len(out) == len(loop)


def test_resends_fill_a_stalled_loop_without_gaps_longer_than_the_period():
    loop = [k / 30.0 for k in range(30)] + [2.0 + k / 30.0 for k in range(30)]  # 1 s stall
    out = _simulate(loop, 3.0)
    gaps = [b - a for a, b in itertools.pairwise(out)]
    assert max(gaps) <= 0.05 + 1e-9
    assert 18 <= len(out) - len(loop) <= 21  # ~20 Hz through the stall


def test_nothing_sent_yet_is_due():
    assert _board()._keepalive_due(0.0)[0]
