"""The onboard loop closed around the simulated world in one process (SimClock, synthetic
detections from the geometry): take-off, hold 2.5 m from a static pattern, detection-loss
failsafe ending in a landing.  The protocol-level runs are in test_onboard_protocols.py."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import minimal_vehicle_cfg

from gcs.clock import SimClock
from gcs.config import CameraMount
from gcs.onboard.estimator import FlowSample
from gcs.onboard.failsafe import Mode
from gcs.onboard.loop import OnboardLoop
from gcs.onboard.targets import TargetManager, parse_target
from gcs.types import AttitudeSetpoint, BoardTelemetry, Detection

sim_world = pytest.importorskip("gcs.sim_vehicle.world")


class WorldBoard:
    """FlightBoard straight onto the world (telemetry from its IMU), for in-process tests."""

    def __init__(self, world, i, clock):
        self.w, self.i, self.clock = world, i, clock
        self.alive = True
        self.sent = 0
        world.set_armed(i, True)

    def send_setpoint(self, sp: AttitudeSetpoint) -> None:
        if self.alive:
            self.w.set_attitude_setpoint(
                self.i, sp.roll_rad, sp.pitch_rad, sp.yaw_rate_rad_s, sp.thrust
            )
            self.sent += 1

    def telemetry(self):
        s = self.w.sensors.imu.latest(self.i)
        if s is None:
            return None
        t, v = s
        a = v["att"]
        return BoardTelemetry(
            time_s=t, roll_rad=float(a[0]), pitch_rad=float(a[1]), yaw_rad=float(a[2])
        )

    def is_alive(self):
        return self.alive

    def close(self):
        pass


class WorldFlow:
    def __init__(self, world, i):
        self.w, self.i = world, i
        self.raw: list = []

    def poll(self):
        s = self.w.sensors.flow.take(self.i)
        if s is None:
            return []
        t, v = s
        return [
            FlowSample(
                t,
                float(v["vel"][0]),
                float(v["vel"][1]),
                int(v["quality"]),
                float(v["distance_m"]) if v["distance_m"] > 0.3 else None,
            )
        ]


def synthetic_detection(world, i, q_world, mount: CameraMount, rng, pid=0):
    from gcs.config import rotation_zyx

    v = world.vehicle(i)
    R = rotation_zyx(*v.attitude_rad)
    p_body = R.T @ (np.asarray(q_world) - np.asarray(v.position_m))
    p_cam = mount.R_body_cam.T @ (p_body - np.asarray(mount.position_m))
    if p_cam[2] < 0.3 or abs(p_cam[0] / p_cam[2]) > 0.6 or abs(p_cam[1] / p_cam[2]) > 0.45:
        return []
    d = np.linalg.norm(p_cam)
    p_cam = p_cam + rng.normal(0, 0.003 * d, 3) + p_cam / d * rng.normal(0, 0.008 * d)
    return [Detection(tuple(p_cam), (0, 0, -1.0), (0, 0), (10, 10), 0.0, 1.0, 1.0, pid)]


def run(cfg, target, seconds, *, cut_vision_at=None, kill_board_at=None, seed=0, relay=None):
    world = sim_world.World.from_configs([cfg], np.zeros((1, 3)), seed=seed)
    clock = SimClock()
    board = WorldBoard(world, 0, clock)
    tm = TargetManager(parse_target(target))
    if relay is not None:
        relay = relay(clock, tm)
    loop = OnboardLoop(cfg, board, None, clock, tm, flow=WorldFlow(world, 0), relay=relay)
    q = np.array([2.6, 0.0, -1.5])
    rng = np.random.default_rng(seed)
    steps_per_frame = round((1 / 30) / world.dt)
    errs = []
    pending = None
    while world.t < seconds:
        world.step()
        clock.advance(world.dt)
        if world.steps % steps_per_frame == 0:
            if pending is not None:  # detections arrive one frame late (processing delay)
                loop.on_detections(*pending)
            dets = synthetic_detection(world, 0, q, cfg.camera.mount, rng)
            if cut_vision_at is not None and world.t > cut_vision_at:
                dets = []
            pending = (world.t, dets)
            if kill_board_at is not None and world.t > kill_board_at:
                board.alive = False
            v = world.vehicle(0)
            if loop.fs.mode == Mode.TRACK and world.t > seconds - 8:
                errs.append(np.linalg.norm(q - np.array(v.position_m) - [2.5 + 0.1, 0, 0]))
        else:
            loop.tick()
    return world, loop, board, errs


def test_takeoff_and_hold_2_5_m_from_static_pattern():
    cfg = minimal_vehicle_cfg()
    world, loop, board, errs = run(cfg, "pattern:0@2.6,0,0", 22.0)
    v = world.vehicle(0)
    assert not v.crashed and not v.on_ground
    assert loop.fs.mode == Mode.TRACK
    assert len(errs) > 200
    assert np.mean(errs) < 0.10, np.mean(errs)
    assert board.sent > 20 * 22  # >= 20 Hz setpoint stream


def test_detection_loss_holds_then_lands_without_crash():
    cfg = minimal_vehicle_cfg(failsafe={"detection_hold_s": 1.0, "detection_land_s": 3.0})
    world, loop, _board, _ = run(cfg, "pattern:0@2.6,0,0", 24.0, cut_vision_at=12.0)
    seq = [(tr.new, round(tr.time_s, 1)) for tr in loop.fs.transitions]
    modes = [m for m, _ in seq]
    assert modes[-4:] == [Mode.COAST, Mode.HOLD, Mode.LAND, Mode.LANDED], seq
    t_hold = next(t for m, t in seq if m == Mode.HOLD)
    t_land = next(t for m, t in seq if m == Mode.LAND)
    assert 13.0 <= t_hold <= 13.3 and 15.0 <= t_land <= 15.3
    v = world.vehicle(0)
    assert v.on_ground and not v.crashed
    # while holding it stayed near where it lost the pattern (odometry hover)
    assert abs(v.position_m[0]) < 0.5 and abs(v.position_m[1]) < 0.5


def test_ground_link_lost_keeps_the_path_and_hovers_at_its_end(tmp_path):
    from gcs.onboard.logs import TlogWriter
    from gcs.onboard.relay import GroundRelay

    def relay(clock, tm):
        r = GroundRelay("", 1, clock, TlogWriter(tmp_path / "x.tlog", clock), tm)
        r._last_gcs = 0.0  # a ground station was heard at t=0, then never again
        return r

    # the task goes on for ground_lost_land_s (then it lands: test_onboard_failsafes.py)
    cfg = minimal_vehicle_cfg(failsafe={"ground_lost_land_s": 30.0})
    world, loop, _b, _ = run(cfg, "path:0,0,-1.5;3,0,-1.5@0.5", 16.0, relay=relay)
    assert loop.fs.ground_lost
    assert "keeping the task" in loop.fs.ground_events[0][1]
    assert loop.fs.mode == Mode.TRACK
    v = world.vehicle(0)
    assert abs(v.position_m[0] - 3.0) < 0.3 and abs(v.position_m[2] + 1.5) < 0.2
    assert np.linalg.norm(v.velocity_m_s) < 0.2  # hovering at the end of the path
