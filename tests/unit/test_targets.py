"""Targets: spec parsing, control errors in frame I, trajectories, the FOLL_* ground API."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.errors import UsageError
from gcs.onboard.estimator import Estimate
from gcs.onboard.targets import (
    OdometryHover,
    PatternHold,
    TargetManager,
    Trajectory,
    follow_values,
    parse_target,
)


def est(pos=(0, 0, -1.5), vel=(0, 0, 0), rel=(2.5, 0, 0), yaw=0.0):
    return Estimate(
        0.0,
        np.array(pos, float),
        np.array(vel, float),
        np.array(rel, float),
        np.eye(3),
        True,
        0.0,
        True,
        yaw,
    )


def test_parse_specs():
    t = parse_target("pattern:3@2.5,0.5,-0.2;height=1.8;moving")
    assert isinstance(t, PatternHold) and t.pattern_id == 3
    assert t.relative_m == (2.5, 0.5, -0.2) and t.height_m == 1.8 and t.moving
    assert parse_target(t.describe()) == t
    assert isinstance(parse_target("hover"), OdometryHover)
    assert parse_target("hover@1,2,-3").position_m == (1, 2, -3)
    p = parse_target("path:0,0,-1.5;4,0,-1.5;4,3,-1.5@0.5")
    assert isinstance(p, Trajectory) and p.duration_s == pytest.approx(14.0)
    for bad in [
        "pattern:x@1,2,3",
        "pattern:80@1,2,3",
        "hover@1,2",
        "path:1,2,3@-1",
        "fly",
        "pattern:1@1,2,3;speed=2",
    ]:
        with pytest.raises(UsageError):
            parse_target(bad)


def test_pattern_error_in_imu_frame():
    # pattern 3 m north, vehicle heading east (yaw 90 deg): in I it is 3 m to the left
    t = PatternHold(0, (2.5, 0.0, 0.0))
    ref = t.reference(0.0, est(rel=(3.0, 0.0, 0.1), vel=(0.0, 0.4, 0.0), yaw=math.pi / 2))
    assert np.allclose(ref.error_I, [-2.5, -3.0, 0.1], atol=1e-12)
    assert np.allclose(ref.error_rate_I, [-0.4, 0.0, 0.0], atol=1e-12)
    # too far from the pattern (2.7 ahead instead of 2.5) -> move forward 0.2
    ref = t.reference(0.0, est(rel=(2.7, 0.0, 0.0)))
    assert ref.error_I[0] == pytest.approx(0.2)
    # height mode: z from the odometry height instead of the pattern
    t = PatternHold(0, (2.5, 0.0, 0.0), height_m=2.0)
    assert t.reference(0.0, est(pos=(0, 0, -1.5), rel=(2.5, 0, 0.7))).error_I[2] == pytest.approx(
        -0.5
    )


def test_hover_and_trajectory():
    h = OdometryHover()
    ref = h.reference(0.0, est(pos=(1.0, 2.0, -1.5)))
    assert h.position_m == (1.0, 2.0, -1.5) and np.allclose(ref.error_I, 0)
    ref = h.reference(1.0, est(pos=(1.5, 2.0, -1.5), yaw=math.pi))
    assert np.allclose(ref.error_I, [0.5, 0.0, 0.0], atol=1e-12)  # heading south: ahead
    tr = Trajectory([(0, 0, -1.5), (2, 0, -1.5)], 0.5)
    p, v = tr.sample(10.0)
    assert np.allclose(p, [0, 0, -1.5]) and np.allclose(v, 0)
    p, v = tr.sample(12.0)
    assert np.allclose(p, [1, 0, -1.5]) and np.allclose(v, [0.5, 0, 0])
    assert not tr.finished(12.0)
    p, v = tr.sample(20.0)
    assert np.allclose(p, [2, 0, -1.5]) and np.allclose(v, 0) and tr.finished(20.0)


def test_ground_follow_commands():
    tm = TargetManager(OdometryHover())
    assert tm.set_param("FOLL_PAT_ID", 4)
    assert tm.set_param("FOLL_OFS_X", 3.0)
    assert not tm.set_param("FOLL_PAT_ID", 4.5)
    assert not tm.set_param("FOLL_PAT_ID", 99)
    assert not tm.set_param("NOPE", 1)
    assert not tm.set_param("FOLL_OFS_Y", math.nan)
    assert tm.command_follow(1)
    assert isinstance(tm.target, PatternHold) and tm.target.pattern_id == 4
    assert tm.target.relative_m == (3.0, 0.0, 0.0) and tm.changed
    assert tm.command_follow(0) and isinstance(tm.target, OdometryHover)
    assert not tm.command_follow(-1)
    assert tm.position_target(1.0, 2.0, -2.0)
    assert tm.target.position_m == (1.0, 2.0, -2.0)


def test_yaw_option_parses_and_round_trips():
    for spec, cls in [
        ("pattern:3@2.5,0.5,-0.2;moving;yaw=90", PatternHold),
        ("hover;yaw=-45", OdometryHover),
        ("hover@1,2,-3;yaw=180", OdometryHover),
        ("path:0,0,-1.5;4,0,-1.5@0.5;yaw=30", Trajectory),
    ]:
        t = parse_target(spec)
        assert isinstance(t, cls) and t.yaw_deg is not None
        assert parse_target(t.describe()) == t
    assert parse_target("hover@1,2,-3;yaw=180").position_m == (1, 2, -3)
    p = parse_target("path:0,0,-1.5;4,0,-1.5@0.5;yaw=30")
    assert p.speed_m_s == 0.5 and p.yaw_deg == 30 and len(p.waypoints_m) == 2
    assert parse_target("pattern:3@2.5,0,0").yaw_deg is None
    for bad in ["hover;yaw=x", "pattern:1@1,2,3;yaw=nan", "hover;yaw=", "hover;spin"]:
        with pytest.raises(UsageError):
            parse_target(bad)


def test_pattern_offset_is_in_the_setpoint_heading_frame():
    # set-point heading east (90 deg), offset 2.5 m ahead -> the pattern is wanted 2.5 m EAST of
    # the vehicle in frame O, whatever the vehicle's momentary yaw while it turns
    t = PatternHold(0, (2.5, 0.0, 0.0), yaw_deg=90.0)
    for yaw in np.linspace(0.0, math.pi / 2, 7):
        ref = t.reference(0.0, est(rel=(0.0, 2.5, 0.0), yaw=yaw))
        assert np.allclose(ref.error_I, 0.0, atol=1e-12), yaw
    # 0.3 m too far east, vehicle still heading north: move 0.3 m east = right in its frame I
    ref = t.reference(0.0, est(rel=(0.0, 2.8, 0.0), yaw=0.0))
    assert np.allclose(ref.error_I, [0.0, 0.3, 0.0], atol=1e-12)
    # without a set-point the offset turns with the vehicle (frame I of the measured yaw)
    t0 = PatternHold(0, (2.5, 0.0, 0.0))
    ref = t0.reference(0.0, est(rel=(0.0, 2.5, 0.0), yaw=0.0))
    assert np.allclose(ref.error_I, [-2.5, 2.5, 0.0], atol=1e-12)


def test_ground_yaw_setpoints_are_sticky_and_honour_yaw_ignore():
    from pymavlink.dialects.v20 import common as m

    from gcs.clock import SimClock
    from gcs.onboard.relay import COMPID, GroundRelay

    tm = TargetManager(parse_target("pattern:4@2.5,0,0;moving"))
    relay = GroundRelay("none", 7, SimClock(), None, tm)

    def spt(mask, x, y, z, yaw):
        return m.MAVLink_set_position_target_local_ned_message(
            0, 7, COMPID, m.MAV_FRAME_LOCAL_NED, mask, x, y, z, 0, 0, 0, 0, 0, 0, yaw, 0
        )

    # yaw only (position, velocity, acceleration ignored): the current target's yaw, no retarget
    relay.handle(spt(0b100111111111, 0, 0, 0, math.pi / 2))
    assert isinstance(tm.target, PatternHold) and tm.yaw_deg == pytest.approx(90.0)
    assert not tm.changed
    # DO_FOLLOW replaces the target: the yaw set-point stays
    assert tm.command_follow(1) and tm.yaw_deg == pytest.approx(90.0)
    # position with yaw -> hover there at that yaw (wrapped to [-180, 180])
    relay.handle(spt(0b100111111000, 1.0, 2.0, -2.0, 3 * math.pi / 2))
    assert tm.target.position_m == (1.0, 2.0, -2.0) and tm.yaw_deg == pytest.approx(-90.0)
    # position with YAW_IGNORE (1024): the yaw set-point is kept
    relay.handle(spt(0b110111111000, 3.0, 2.0, -2.0, 0.0))
    assert tm.target.position_m == (3.0, 2.0, -2.0) and tm.yaw_deg == pytest.approx(-90.0)
    # everything ignored, or a non-finite yaw: nothing changes
    relay.handle(spt(0b110111111111, 9.0, 9.0, 9.0, 0.0))
    relay.handle(spt(0b100111111111, 0, 0, 0, math.nan))
    assert tm.target.position_m == (3.0, 2.0, -2.0) and tm.yaw_deg == pytest.approx(-90.0)
    assert not tm.position_target(1, 2, 3, math.inf)


def test_a_target_that_only_moves_continues_and_any_other_change_does_not():
    from gcs.onboard.targets import continues

    a = parse_target("pattern:4@2.5,0,0;moving")
    assert continues(a, parse_target("pattern:4@2.0,1.0,-0.3;moving;yaw=30"))
    assert not continues(a, parse_target("pattern:5@2.5,0,0;moving"))
    assert not continues(a, parse_target("pattern:4@2.5,0,0"))
    assert not continues(a, parse_target("pattern:4@2.5,0,0;moving;height=1.5"))
    assert not continues(a, parse_target("pattern:4@2.5,0,0;moving;no-ff"))
    assert continues(OdometryHover((0, 0, -1)), OdometryHover((3, 1, -2)))
    assert not continues(OdometryHover(), a) and not continues(a, OdometryHover())


def test_follow_velocity_feed_forward_parameter_and_spec_option():
    t = parse_target("pattern:4@2.5,0,0;moving;no-ff")
    assert isinstance(t, PatternHold) and not t.velocity_ff
    assert parse_target(t.describe()) == t
    assert parse_target("pattern:4@2.5,0,0;moving").velocity_ff
    tm = TargetManager(t)
    assert tm.params["FOLL_VEL_FF"] == 0.0 and tm.previous is None
    assert tm.command_follow(1) and not tm.target.velocity_ff
    assert tm.previous is t  # what the set replaced
    assert tm.set_param("FOLL_VEL_FF", 1) and tm.command_follow(1)
    assert tm.target.velocity_ff
    assert tm.previous is t  # still the first one: the loop has not taken the change yet


def test_follow_values_of_a_pattern_target_and_none_for_others():
    got = follow_values("pattern:3@2,-1,0.5;height=1.5;no-ff")
    assert got == {"id": 3.0, "x": 2.0, "y": -1.0, "z": 0.5, "height": 1.5, "ff": 0.0}
    assert follow_values("pattern:any")["id"] == 0.0
    assert follow_values("hover") is None and follow_values("path:0,0,-1;1,0,-1@0.5") is None
