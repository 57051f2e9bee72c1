"""A ground DO_FOLLOW that only moves the offset keeps eq. (9)'s integrals and the
neighbour-velocity filter (a ground streaming offsets at 10 Hz must not clear them every
step); a new pattern restarts them (docs/ONBOARD.md, "Changing the target from the ground")."""

from __future__ import annotations

import numpy as np
from helpers import minimal_vehicle_cfg
from test_onboard_loop_order import PERIOD, _Board, _Flow

from gcs.clock import SimClock
from gcs.onboard.failsafe import Mode
from gcs.onboard.loop import OnboardLoop
from gcs.onboard.targets import TargetManager, parse_target
from gcs.types import Detection


def _fly(loop, clock, board, n, x=2.7):
    for _ in range(n):
        clock.advance(PERIOD)
        board.new_sample()
        d = Detection((0.0, 0.0, x), (0.0, 0.0, -1.0), (320.0, 240.0), (20.0, 20.0), 0.0, 1.0,
                      1.0, 5)  # fmt: skip
        loop.on_detections(clock.now() - 0.01, [d])


def test_offset_only_follow_keeps_the_integrals_and_a_new_pattern_restarts_them():
    cfg = minimal_vehicle_cfg()
    clock = SimClock()
    board = _Board(clock)
    tm = TargetManager(parse_target("pattern:5@2.5,0,0;moving"))
    loop = OnboardLoop(cfg, board, None, clock, tm, flow=_Flow(), start_mode=Mode.TRACK)
    _fly(loop, clock, board, 60)  # the pattern 0.2 m further than wanted: the x integral grows
    before = loop.ctl.integral.copy()
    assert before[0] > 0.05
    nv_t0 = loop.nv.t0  # when the neighbour-velocity filter (re)started
    # the ground moves the offset (same pattern): a continuation
    tm.set_param("FOLL_PAT_ID", 5)
    tm.set_param("FOLL_OFS_X", 2.6)
    assert tm.command_follow(1)
    tm.changed = False
    loop._retarget()
    assert loop.targets.target.relative_m == (2.6, 0.0, 0.0)
    np.testing.assert_array_equal(loop.ctl.integral, before)
    assert loop.nv.t0 == nv_t0 and loop.nv.q is not None
    # a different pattern: a new target, integrals restart
    tm.set_param("FOLL_PAT_ID", 6)
    assert tm.command_follow(1)
    tm.changed = False
    loop._retarget()
    assert not loop.ctl.integral.any() and loop.nv.q is None
