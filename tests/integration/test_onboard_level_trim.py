"""Ground level calibration (OnboardLoop level trim, docs/ONBOARD.md "Level trim"): before the
take-off the loop holds the vehicle on the ground at minimum thrust for ``level_trim_s`` and
removes the IMU's mean roll/pitch from every later sample.  In the simulated world the IMU has a
constant per-vehicle attitude bias; the trim must recover it, and the vehicle must still take
off afterwards."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.clock import SimClock
from gcs.experiments.hover import WorldBoard, WorldFlow, default_vehicle
from gcs.onboard.failsafe import Mode
from gcs.onboard.loop import OnboardLoop
from gcs.onboard.targets import TargetManager, parse_target
from gcs.types import BoardTelemetry

sim_world = pytest.importorskip("gcs.sim_vehicle.world")


def _fly(cfg, seconds: float, seed: int = 2):
    """A hover from the ground in the simulated world.  Per control step: ``thrusts`` (t [s],
    thrust set-point; steps that sent one), ``heights`` (t, true height [m]) and ``est_down``
    (t, the estimate's p_z [m, NED, down], 1.0 while the level trim runs else 0.0)."""
    world = sim_world.World.from_configs([cfg], np.zeros((1, 3)), seed=seed)
    clock = SimClock()
    loop = OnboardLoop(
        cfg, WorldBoard(world, 0), None, clock, TargetManager(parse_target("hover")),
        flow=WorldFlow(world, 0),
    )  # fmt: skip
    thrusts, heights, est_down = [], [], []
    while world.t < seconds:
        world.step()
        clock.advance(world.dt)
        info = loop.tick()
        if info is None:
            continue
        if info.setpoint is not None:
            thrusts.append((world.t, info.setpoint.thrust))
        heights.append((world.t, -world.vehicle(0).position_m[2]))
        trimming = float(loop.level_trim_rad is None)
        est_down.append((world.t, float(loop.est.estimate(clock.now()).pos_m[2]), trimming))
    return world, loop, np.array(thrusts), np.array(heights), np.array(est_down)


def test_trim_recovers_the_imu_bias_on_the_ground_then_takes_off():
    cfg = default_vehicle()
    world, loop, thrusts, heights, _e = _fly(cfg, 4.0)
    bias = np.asarray(world.sensors.imu.bias["att"])[0, :2]
    assert np.max(np.abs(bias)) > math.radians(0.6)  # the seed gives a bias worth removing
    assert loop.level_trim_rad is not None
    # 0.3 deg of IMU noise per sample, ~10 samples at 20 Hz: within 0.25 deg
    np.testing.assert_allclose(loop.level_trim_rad, bias, atol=math.radians(0.25))
    assert np.linalg.norm(np.subtract(loop.level_trim_rad, bias)) < 0.5 * np.linalg.norm(bias)
    trim_s = cfg.onboard.level_trim_s
    during = thrusts[thrusts[:, 0] < trim_s - 0.05]
    assert len(during) > 5 and np.all(during[:, 1] == cfg.controller.thrust_min)
    assert np.all(heights[heights[:, 0] < trim_s - 0.05, 1] < 0.01)  # stayed on the ground
    assert heights[-1, 1] > 1.0 and loop.fs.mode in (Mode.TAKEOFF, Mode.TRACK)
    # the estimator now sees the attitude without the bias
    br, bp = loop.level_trim_rad
    tel = loop.trim.apply(BoardTelemetry(10.0, 0.01 + br, -0.02 + bp, 0.0), new_sample=True)
    assert tel.roll_rad == pytest.approx(0.01) and tel.pitch_rad == pytest.approx(-0.02)


def test_trim_off_and_rejected_trim():
    cfg = default_vehicle()
    off = cfg.model_copy(update={"onboard": cfg.onboard.model_copy(update={"level_trim_s": 0})})
    _w, loop, thrusts, _h, _e = _fly(off, 0.3)
    assert loop.level_trim_rad == (0.0, 0.0) and thrusts[-1, 1] > cfg.controller.thrust_min

    class TiltedBoard:  # standing on a slope: 8 deg of pitch is not an IMU bias
        def __init__(self, clock):
            self.clock = clock

        def telemetry(self):
            return BoardTelemetry(self.clock.now(), 0.0, math.radians(8.0), 0.0)

        def send_setpoint(self, sp):
            pass

        def is_alive(self):
            return True

        def close(self):
            pass

    clock = SimClock()
    loop = OnboardLoop(cfg, TiltedBoard(clock), None, clock, TargetManager(parse_target("hover")))
    for _ in range(40):
        clock.advance(0.02)
        loop.tick()
    assert loop.level_trim_rad == (0.0, 0.0)


def test_trim_is_skipped_when_the_vehicle_is_already_airborne():
    """A process restarted in flight must not hold minimum thrust in the air."""
    from gcs.onboard.estimator import FlowSample

    cfg = default_vehicle()

    class AirBoard:
        def __init__(self, clock):
            self.clock, self.sent = clock, []

        def telemetry(self):
            return BoardTelemetry(self.clock.now(), 0.01, 0.0, 0.0)

        def send_setpoint(self, sp):
            self.sent.append(sp)

        def is_alive(self):
            return True

        def close(self):
            pass

    class AirFlow:
        def __init__(self, clock):
            self.clock, self.raw = clock, []

        def poll(self):
            return [FlowSample(self.clock.now(), 0.0, 0.0, 200, 1.2)]  # 1.2 m above ground

    clock = SimClock()
    board = AirBoard(clock)
    loop = OnboardLoop(
        cfg, board, None, clock, TargetManager(parse_target("hover")), flow=AirFlow(clock)
    )
    for _ in range(5):
        clock.advance(0.05)
        loop.tick()
    assert loop.level_trim_rad == (0.0, 0.0)
    assert all(sp.thrust > cfg.controller.thrust_min for sp in board.sent[1:])


def test_estimate_stays_on_the_ground_during_the_trim_and_the_take_off_does_not_overshoot():
    # at minimum thrust on the ground the thrust model alone would sink the height estimate
    # "below the ground" (1.1 m in 0.5 s); the take-off would then climb on a wrong estimate
    # and overshoot to 2.3 m (formation_passage followers lose their neighbours)
    cfg = default_vehicle()
    _w, _loop, _t, h, e = _fly(cfg, 6.0)
    est_down, heights = e[e[:, 2] == 1.0, 1], h[:, 1]
    # on the ground exactly: the estimator's ground bound (without it, fed the hover thrust, the
    # estimate still sinks ~1e-4 m on the IMU's untrimmed tilt bias, cos(roll) cos(pitch) < 1)
    assert len(est_down) > 5 and max(est_down) <= 0.0, max(est_down)
    assert max(heights) < cfg.onboard.takeoff_height_m + 0.35, max(heights)
