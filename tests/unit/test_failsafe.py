"""The failsafe state machine: every transition, its priority and its logged reason."""

from __future__ import annotations

import math

from gcs.config import FailsafeConfig
from gcs.onboard.failsafe import Failsafe, FailsafeInputs, Mode

CFG = FailsafeConfig(
    detection_hold_s=1.0,
    detection_land_s=5.0,
    max_tilt_deg=35.0,
    max_altitude_m=6.0,
    geofence_radius_m=30.0,
)


def inp(t, **kw):
    base = dict(
        time_s=t,
        board_alive=True,
        roll_rad=0.0,
        pitch_rad=0.0,
        height_m=1.5,
        pos_xy_m=(0.0, 0.0),
        needs_vision=True,
        since_detection_s=0.0,
        fresh_detection=True,
        ground_alive=True,
        takeoff_done=True,
    )
    base.update(kw)
    return FailsafeInputs(**base)


def tracking():
    fs = Failsafe(CFG)
    assert fs.step(inp(0.0)) == Mode.TRACK
    return fs


def test_takeoff_waits_for_height():
    fs = Failsafe(CFG)
    assert fs.step(inp(0.0, takeoff_done=False)) == Mode.TAKEOFF
    assert fs.step(inp(0.1, takeoff_done=True)) == Mode.TRACK
    assert fs.transitions[-1].reason == "take-off height reached"


def test_detection_lost_coast_hold_land_sequence():
    fs = tracking()
    t = 0.0
    modes = []
    while t < 7.0:
        t += 1 / 30
        modes.append(fs.step(inp(t, since_detection_s=t, fresh_detection=False)))
    seq = [tr.new for tr in fs.transitions]
    assert seq == [Mode.TRACK, Mode.COAST, Mode.HOLD, Mode.LAND]
    hold = next(tr for tr in fs.transitions if tr.new == Mode.HOLD)
    land = next(tr for tr in fs.transitions if tr.new == Mode.LAND)
    assert 1.0 < hold.time_s < 1.1 and "not seen" in hold.reason
    assert 5.0 < land.time_s < 5.1
    assert modes[-1] == Mode.LAND


def test_hold_recovers_when_pattern_seen_but_land_is_latched():
    fs = tracking()
    fs.step(inp(2.0, since_detection_s=2.0, fresh_detection=False))
    assert fs.mode == Mode.HOLD
    assert fs.step(inp(2.1, since_detection_s=0.0, fresh_detection=True)) == Mode.TRACK
    fs.step(inp(9.0, since_detection_s=6.0, fresh_detection=False))
    assert fs.mode == Mode.LAND
    assert fs.step(inp(9.1, since_detection_s=0.0, fresh_detection=True)) == Mode.LAND


def test_never_seen_counts_from_track_entry():
    fs = tracking()
    assert fs.step(inp(0.5, since_detection_s=math.inf, fresh_detection=False)) == Mode.TRACK
    assert fs.step(inp(1.5, since_detection_s=math.inf, fresh_detection=False)) == Mode.HOLD
    assert fs.step(inp(5.5, since_detection_s=math.inf, fresh_detection=False)) == Mode.LAND


def test_board_silent_in_flight_lands_on_the_estimate_and_wins():
    fs = tracking()
    assert fs.step(inp(1.0, board_alive=False, roll_rad=1.0)) == Mode.LAND
    assert fs.transitions[-1].reason == "flight board silent: landing on the estimate"
    assert fs.step(inp(2.0, since_detection_s=0.0)) == Mode.LAND  # latched
    assert fs.step(inp(2.1, board_alive=False, height_m=0.05)) == Mode.LAND
    assert fs.step(inp(2.7, board_alive=False, height_m=0.05)) == Mode.LANDED


def test_board_silent_on_the_ground_stops():
    fs = Failsafe(CFG)
    assert fs.step(inp(0.5, board_alive=False, takeoff_done=False, on_ground=True)) == Mode.STOPPED
    assert "on the ground" in fs.transitions[-1].reason
    assert fs.step(inp(2.0)) == Mode.STOPPED  # latched


def test_camera_without_frames_lands_after_camera_lost_s_for_any_target():
    fs = tracking()
    kw = dict(needs_vision=False, since_detection_s=math.inf, fresh_detection=False)
    assert fs.step(inp(1.0, since_frame_s=CFG.camera_lost_s - 0.01, **kw)) == Mode.TRACK
    assert fs.step(inp(1.1, since_frame_s=CFG.camera_lost_s + 0.01, **kw)) == Mode.LAND
    assert fs.transitions[-1].reason.startswith("camera: no frame for 5.0 s")
    fs = tracking()  # None: no camera watched
    assert fs.step(inp(9.0, since_frame_s=None, **kw)) == Mode.TRACK


def test_limits_land():
    for kw, word in [
        (dict(roll_rad=math.radians(40)), "tilt"),
        (dict(pitch_rad=-math.radians(36)), "tilt"),
        (dict(height_m=6.5), "height"),
        (dict(pos_xy_m=(25.0, 20.0)), "geofence"),
    ]:
        fs = tracking()
        assert fs.step(inp(1.0, **kw)) == Mode.LAND, kw
        assert fs.transitions[-1].reason.startswith(word)
    fs = tracking()
    assert fs.step(inp(1.0, roll_rad=math.radians(30), pos_xy_m=(20.0, 20.0))) == Mode.TRACK


def test_land_then_landed_after_dwell():
    fs = tracking()
    fs.force(1.0, Mode.LAND, "operator")
    assert fs.step(inp(1.1, height_m=0.05)) == Mode.LAND
    assert fs.step(inp(1.3, height_m=0.5)) == Mode.LAND  # bounced: dwell restarts
    assert fs.step(inp(1.4, height_m=0.05)) == Mode.LAND
    assert fs.step(inp(1.95, height_m=0.05)) == Mode.LANDED
    assert fs.step(inp(3.0, height_m=3.0)) == Mode.LANDED


def test_ground_link_lost_keeps_task():
    fs = tracking()
    assert fs.step(inp(1.0, ground_alive=False)) == Mode.TRACK
    assert fs.ground_lost and "keeping the task" in fs.ground_events[-1][1]
    fs.step(inp(2.0, ground_alive=True))
    assert not fs.ground_lost and len(fs.ground_events) == 2


def test_ground_link_lost_longer_than_ground_lost_land_s_lands():
    fs = tracking()
    assert fs.step(inp(1.0, ground_alive=False)) == Mode.TRACK
    assert fs.step(inp(1.0 + CFG.ground_lost_land_s - 0.01, ground_alive=False)) == Mode.TRACK
    assert fs.step(inp(1.0 + CFG.ground_lost_land_s + 0.01, ground_alive=False)) == Mode.LAND
    assert fs.transitions[-1].reason.startswith("ground link lost 10.0 s > 10 s")
    fs = tracking()  # back in time: the task goes on, and a later loss counts afresh
    fs.step(inp(1.0, ground_alive=False))
    fs.step(inp(5.0, ground_alive=True))
    fs.step(inp(12.0, ground_alive=False))
    assert fs.step(inp(20.0, ground_alive=False)) == Mode.TRACK


def test_odometry_targets_ignore_detections():
    fs = tracking()
    for k in range(300):
        m = fs.step(
            inp(k * 0.1, needs_vision=False, since_detection_s=math.inf, fresh_detection=False)
        )
    assert m == Mode.TRACK


def test_a_commanded_landing_is_logged_as_info_not_as_a_failsafe(caplog):
    import logging

    from gcs.config import FailsafeConfig
    from gcs.onboard.failsafe import Failsafe, Mode

    fs = Failsafe(FailsafeConfig(), start=Mode.TRACK)
    with caplog.at_level(logging.INFO, logger="gcs.onboard.failsafe"):
        fs.force(10.0, Mode.LAND, "land commanded by the ground")
        fs._go(12.0, Mode.LANDED, "on the ground")
        fs2 = Failsafe(FailsafeConfig(), start=Mode.TRACK)
        fs2._go(3.0, Mode.LAND, "pattern not seen for 20 s")
    levels = [(r.levelname, r.getMessage().split(":")[0]) for r in caplog.records]
    assert levels == [
        ("INFO", "commanded t=10.00s track -> land"),
        ("INFO", "mode t=12.00s land -> landed"),
        ("WARNING", "failsafe t=3.00s track -> land"),
    ]
