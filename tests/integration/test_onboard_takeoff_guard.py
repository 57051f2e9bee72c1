"""Take-off guard (OnboardLoop._takeoff_guard, docs/ONBOARD.md "Take-off guard"), fault
injected in the simulated world: for the first seconds the board passes only minimum thrust to
the vehicle (the take-off thrust "integrated ahead of the vehicle" of the --clock sim CI failure),
so the estimator climbs on the thrust model alone while the vehicle stays on the ground, below
the sonar's minimum range.  Without the guard the vehicle never leaves TAKEOFF; with it the
estimate is re-anchored on the ground, the climb restarts and the vehicle takes off."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.clock import SimClock
from gcs.experiments.hover import WorldBoard, WorldFlow, default_vehicle
from gcs.onboard.failsafe import Mode
from gcs.onboard.loop import OnboardLoop
from gcs.onboard.targets import TargetManager, parse_target
from gcs.types import AttitudeSetpoint

sim_world = pytest.importorskip("gcs.sim_vehicle.world")


class WithheldThrustBoard(WorldBoard):
    """The vehicle gets minimum thrust until ``release_s`` whatever the loop sends."""

    def __init__(self, world, i, release_s, thrust_min):
        super().__init__(world, i)
        self.release_s, self.thrust_min = release_s, thrust_min

    def send_setpoint(self, sp: AttitudeSetpoint) -> None:
        if self.w.t < self.release_s:
            sp = AttitudeSetpoint(0.0, 0.0, 0.0, self.thrust_min)
        super().send_setpoint(sp)


def _fly(cfg, seconds=14.0, release_s=4.0):
    world = sim_world.World.from_configs([cfg], np.zeros((1, 3)), seed=1)
    clock = SimClock()
    board = WithheldThrustBoard(world, 0, release_s, cfg.controller.thrust_min)
    loop = OnboardLoop(
        cfg, board, None, clock, TargetManager(parse_target("hover")), flow=WorldFlow(world, 0)
    )
    while world.t < seconds:
        world.step()
        clock.advance(world.dt)
        loop.tick()
    return world, loop


def _with_guard(cfg, guard_s):
    fs = cfg.failsafe.model_copy(update={"takeoff_guard_s": guard_s})
    return cfg.model_copy(update={"failsafe": fs})


def test_without_the_guard_the_vehicle_never_leaves_takeoff():
    world, loop = _fly(_with_guard(default_vehicle(), 0.0))
    assert loop.fs.mode == Mode.TAKEOFF  # the estimate says airborne ...
    assert -world.vehicle(0).position_m[2] < 0.3  # ... the vehicle is on the ground
    assert loop.takeoff_guard_events == []


def test_the_guard_reanchors_the_estimate_and_the_vehicle_takes_off():
    cfg = default_vehicle()
    world, loop = _fly(cfg)
    assert loop.takeoff_guard_events, "the guard did not act"
    t0, text = loop.takeoff_guard_events[0]
    assert "re-anchored" in text and "climbing again" in text
    assert t0 < 4.0 + cfg.failsafe.takeoff_guard_s + 1.0
    v = world.vehicle(0)
    assert loop.fs.mode == Mode.TRACK and not v.crashed
    assert abs(-v.position_m[2] - cfg.onboard.takeoff_height_m) < 0.3
    assert abs(loop.est.estimate(world.t).pos_m[2] - v.position_m[2]) < 0.3


def test_the_guard_lands_after_its_retries():
    cfg = default_vehicle()
    fs = cfg.failsafe.model_copy(update={"takeoff_guard_retries": 1})
    world, loop = _fly(cfg.model_copy(update={"failsafe": fs}), seconds=20.0, release_s=99.0)
    assert len(loop.takeoff_guard_events) == 2 and "landing" in loop.takeoff_guard_events[-1][1]
    assert loop.fs.mode in (Mode.LAND, Mode.LANDED)
    assert any("take-off guard" in str(tr) for tr in loop.fs.transitions)
    assert not world.vehicle(0).crashed
