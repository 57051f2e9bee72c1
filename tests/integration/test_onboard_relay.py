"""Ground relay over real UDP: the companion component reports (HEARTBEAT, LANDING_TARGET,
LOCAL_POSITION_NED, NAMED_VALUE_FLOAT, STATUSTEXT), takes FOLL_* parameters, MAV_CMD_DO_FOLLOW,
SET_POSITION_TARGET_LOCAL_NED and NAV_LAND from a ground station; the .tlog reads back with
pymavlink; ground link lost keeps the task."""

from __future__ import annotations

import time

import numpy as np
import pytest
from pymavlink import mavutil

from gcs.clock import SimClock
from gcs.experiments.hover import SimVehicle, default_vehicle, simulate
from gcs.experiments.launch import free_port
from gcs.onboard.estimator import Estimate
from gcs.onboard.failsafe import Mode
from gcs.onboard.logs import TlogWriter
from gcs.onboard.relay import COMPID, GroundRelay
from gcs.onboard.targets import OdometryHover, PatternHold, TargetManager


def _recv_until(conn, done, timeout_s=15.0):
    """Messages received until ``done(messages)`` holds (or ``timeout_s`` passed: a bound for a
    loaded machine, not a measurement), then whatever else is already queued."""
    out: list = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not done(out):
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is not None and m.get_type() != "BAD_DATA":
            out.append(m)
    while (m := conn.recv_match(blocking=False)) is not None:
        if m.get_type() != "BAD_DATA":
            out.append(m)
    return out


def _kinds(msgs) -> set[str]:
    return {m.get_type() for m in msgs}


@pytest.mark.timeout(90)
def test_relay_reports_and_obeys_the_ground(tmp_path):
    port = free_port()
    gcs = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
    )
    clock = SimClock()
    tlog = TlogWriter(tmp_path / "run.tlog", clock)
    tm = TargetManager(OdometryHover())
    relay = GroundRelay(f"udpout:127.0.0.1:{port}", 7, clock, tlog, tm, lost_after_s=3.0)
    try:
        est = Estimate(
            0.0,
            np.array([1.0, 2.0, -1.5]),
            np.zeros(3),
            np.array([2.5, 0, 0]),
            np.eye(3),
            True,
            0.0,
            True,
            0.0,
        )
        relay.heartbeat(Mode.TRACK)
        relay.landing_target(0.0, 4, (2.5, 0.1, -0.2), 2.51)
        relay.status(0.0, est, (0.1, 0.0, 0.0), 0.43)
        relay.statustext("track->hold: pattern not seen")
        want = {"HEARTBEAT", "LANDING_TARGET", "LOCAL_POSITION_NED", "NAMED_VALUE_FLOAT",
                "STATUSTEXT"}  # fmt: skip
        got = _recv_until(gcs, lambda ms: want <= _kinds(ms))
        assert want <= _kinds(got)
        assert all(m.get_srcSystem() == 7 and m.get_srcComponent() == COMPID for m in got)
        lt = next(m for m in got if m.get_type() == "LANDING_TARGET")
        assert lt.target_num == 4 and lt.x == pytest.approx(2.5) and lt.position_valid == 1
        lp = next(m for m in got if m.get_type() == "LOCAL_POSITION_NED")
        assert (lp.x, lp.y, lp.z) == pytest.approx((1.0, 2.0, -1.5))

        # ground -> onboard: heartbeat, FOLL_* params, DO_FOLLOW, position target, land
        gcs.mav.heartbeat_send(
            mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
        )
        gcs.mav.param_set_send(
            7, COMPID, b"FOLL_PAT_ID", 3.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32
        )
        gcs.mav.param_set_send(7, COMPID, b"FOLL_OFS_X", 2.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        gcs.mav.command_long_send(7, COMPID, 32, 0, 1, 0, 0, 0, 0, 0, 0)
        deadline = time.monotonic() + 15  # a bound for a loaded machine
        while time.monotonic() < deadline and not isinstance(tm.target, PatternHold):
            relay.poll()
            time.sleep(0.01)
        assert isinstance(tm.target, PatternHold)
        assert tm.target.pattern_id == 3 and tm.target.relative_m == (2.0, 0.0, 0.0)
        assert relay.ground_alive() is True
        replies = _recv_until(
            gcs,
            lambda ms: (
                "COMMAND_ACK" in _kinds(ms)
                and {"FOLL_PAT_ID", "FOLL_OFS_X"}
                <= {m.param_id for m in ms if m.get_type() == "PARAM_VALUE"}
            ),
        )
        acks = [m for m in replies if m.get_type() == "COMMAND_ACK"]
        assert acks and acks[0].command == 32 and acks[0].result == 0
        pv = [m.param_id for m in replies if m.get_type() == "PARAM_VALUE"]
        assert "FOLL_PAT_ID" in pv and "FOLL_OFS_X" in pv
        gcs.mav.set_position_target_local_ned_send(
            0,
            7,
            COMPID,
            mavutil.mavlink.MAV_FRAME_LOCAL_NED,
            0b110111111000,
            3.0,
            -1.0,
            -2.0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        )
        gcs.mav.command_long_send(7, COMPID, 21, 0, 0, 0, 0, 0, 0, 0, 0)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and not relay.land_requested:
            relay.poll()
            time.sleep(0.01)
        assert isinstance(tm.target, OdometryHover) and tm.target.position_m == (3.0, -1.0, -2.0)
        assert relay.land_requested
        clock.advance(3.5)
        assert relay.ground_alive() is False  # no heartbeat for 3.5 s
    finally:
        relay.close()
        tlog.close()
        gcs.close()
    # the .tlog reads back with pymavlink, time stamps from the clock
    log = mavutil.mavlink_connection(str(tmp_path / "run.tlog"))
    msgs = []
    while (m := log.recv_match()) is not None:
        msgs.append(m)
    types = {m.get_type() for m in msgs}
    assert {"HEARTBEAT", "LANDING_TARGET", "PARAM_SET", "COMMAND_LONG", "STATUSTEXT"} <= types
    assert msgs[0]._timestamp == pytest.approx(clock.wall_time() - 3.5, abs=1.0)


def test_failsafes_by_injected_faults_end_on_the_ground():
    """Tilt limit, geofence and board-silent faults in the simulated world: each lands/stops
    the vehicle without a crash (the paper's vehicle and defaults)."""
    base = default_vehicle()
    # geofence: a path that leaves a 3 m fence
    cfg = base.model_copy(
        update={"failsafe": base.failsafe.model_copy(update={"geofence_radius_m": 3.0})}
    )
    tr = simulate([SimVehicle(cfg, (0, 0, 0), "path:0,0,-1.5;6,0,-1.5@1.0")], duration_s=16.0)
    assert any("geofence" in t for t in tr[0].transitions)
    assert tr[0].on_ground and not tr[0].crashed
    # tilt limit lower than what the path needs at take-off acceleration
    cfg = base.model_copy(
        update={
            "failsafe": base.failsafe.model_copy(update={"max_tilt_deg": 2.0}),
        }
    )
    tr = simulate([SimVehicle(cfg, (0, 0, 0), "path:0,0,-1.5;6,0,-1.5@2.0")], duration_s=14.0)
    assert any(t.split(": ", 1)[1].startswith("tilt") for t in tr[0].transitions)
    assert tr[0].on_ground and not tr[0].crashed
    # altitude limit
    cfg = base.model_copy(
        update={"failsafe": base.failsafe.model_copy(update={"max_altitude_m": 2.0})}
    )
    tr = simulate([SimVehicle(cfg, (0, 0, 0), "hover@0,0,-3")], duration_s=14.0)
    assert any("height" in t and "land" in t for t in tr[0].transitions)
    assert tr[0].on_ground and not tr[0].crashed
