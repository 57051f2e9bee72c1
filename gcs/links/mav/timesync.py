"""TIMESYNC (the MAVLink time-synchronisation protocol, as PX4's mavlink_timesync answers it).

A request has ``tc1 == 0`` and ``ts1`` = the sender's clock [ns]; the answer carries the
answerer's clock in ``tc1`` and echoes ``ts1``.  :class:`TimesyncProbe` is the asking side: the
round trip of an answer is the link latency.
"""

from __future__ import annotations

import time
from typing import Any

from gcs.links.mav.dialect import mavlink

PROBE_TTL_S = 5.0
"""Unanswered probes are forgotten after this long [s]."""


def answer(msg: Any, now_ns: int) -> Any | None:
    """The TIMESYNC answer to ``msg`` (None if ``msg`` is itself an answer)."""
    if msg.tc1 != 0:
        return None
    return mavlink.MAVLink_timesync_message(now_ns, msg.ts1)


class TimesyncProbe:
    """Outstanding TIMESYNC requests of one peer, by their ``ts1`` (monotonic clock)."""

    def __init__(self) -> None:
        self.sent: dict[int, float] = {}

    def request(self) -> Any:
        """A new request (remembered until answered or :data:`PROBE_TTL_S` old)."""
        ts = time.monotonic_ns()
        now = time.monotonic()
        self.sent = {k: t for k, t in self.sent.items() if t > now - PROBE_TTL_S}
        self.sent[ts] = now
        return mavlink.MAVLink_timesync_message(0, ts)

    def round_trip_s(self, msg: Any, now: float) -> float | None:
        """The round trip [s] if ``msg`` answers one of our requests, else None."""
        sent = self.sent.pop(msg.ts1, None)
        return None if sent is None else now - sent
