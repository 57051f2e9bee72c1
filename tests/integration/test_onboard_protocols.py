"""Closed loop over the real protocols: `gcs sim`'s server (MAVLink 2 over UDP, MikroKopter
FlightCtrl + PX4Flow over ptys) in a thread at 4x real time, the onboard loop talking to it
through sockets/ptys.  Detections are synthesised from the world geometry (the camera path has
its own test); ground truth is read from the world only for the assertions."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from gcs.config import WorldConfig
from gcs.experiments.hover import SyntheticCamera, default_vehicle, world_patterns
from gcs.onboard.failsafe import Mode
from gcs.onboard.loop import OnboardLoop
from gcs.onboard.targets import TargetManager, parse_target

server_mod = pytest.importorskip("gcs.sim_vehicle.server")
from gcs.experiments.launch import free_port  # noqa: E402
from gcs.sim_vehicle.world import World  # noqa: E402

SPEED = 4.0
STATIC = [{"id": 0, "position_m": (5.1, 0.0, -1.5), "yaw_deg": 180.0}]


class Sim:
    def __init__(self, board: str, cfg, **sim_kw):
        wcfg = WorldConfig.model_validate({"static_patterns": STATIC})
        self.world = World.from_configs(
            [cfg], np.array([[2.5, 0.0, 0.0]]), np.zeros(1), wcfg, seed=1
        )
        self.api = free_port()
        conf = server_mod.SimConfig(
            speed=SPEED, board=board, bind_base_port=0, api_base_port=self.api, gcs_port=0, **sim_kw
        )
        self.server = server_mod.SimServer(self.world, conf, [cfg])
        self.clock = self.server.clock
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()

    def endpoint(self, kind):
        return next(e.url for e in self.server.endpoints() if e.kind == kind)

    def close(self):
        self.server.stop()
        self.thread.join(timeout=5)
        self.server.close()


def fly(sim, loop, cfg, seconds, *, vision_off_at=None, on_time=None):
    """Drive the loop from the sim's time: a synthetic frame every 1/30 s, ticks between."""
    from gcs.vision.camera import CameraModel

    cam = CameraModel.load(cfg.camera.calibration)
    syn = SyntheticCamera(cam.width, cam.height, cam.K)
    rng = np.random.default_rng(0)
    w = sim.world
    next_frame = w.t
    pending = None
    deadline = time.monotonic() + seconds / SPEED * 3 + 10
    while w.t < seconds and time.monotonic() < deadline:
        if on_time is not None:
            on_time(w.t)
        if w.t >= next_frame:
            next_frame += 1 / 30
            if pending is not None:
                loop.on_detections(*pending)
            dets = syn.detect(w, 0, cfg, world_patterns(w, [cfg]), rng, own=1)
            if vision_off_at is not None and w.t > vision_off_at:
                dets = []
            pending = (sim.clock.now(), dets)
        else:
            loop.tick()
        time.sleep(0.002)


def truth_error(world, target=(2.6, 0.0, 0.0)):
    v = world.vehicle(0)
    q = np.array(STATIC[0]["position_m"])
    return float(np.linalg.norm(q - np.array(v.position_m) - np.array(target)))


def mav_cfg():
    base = default_vehicle()
    return base.model_copy(
        update={
            "board": base.board.model_copy(update={"protocol": "mavlink"}),
            "px4flow": base.px4flow.model_copy(update={"url": ""}),
        }
    )


def open_mav_board(sim, cfg):
    """gcs.links.mavlink.MavlinkBoard as the onboard process opens it (acknowledged start)."""
    from gcs.onboard.process import open_board

    url = f"udpin:127.0.0.1:{sim.api}"
    return open_board(
        cfg.model_copy(update={"board": cfg.board.model_copy(update={"url": url})}), sim.clock
    )


@pytest.mark.timeout(120)
def test_mavlink_board_holds_pattern_then_board_silent_lands_on_the_estimate():
    cfg = mav_cfg()
    sim = Sim("mavlink", cfg)
    board = open_mav_board(sim, cfg)
    try:
        loop = OnboardLoop(
            cfg,
            board,
            None,
            sim.clock,
            TargetManager(parse_target("pattern:0@2.6,0,0")),
            flow=board.px4flow,
        )
        fly(sim, loop, cfg, 14.0)
        assert loop.fs.mode == Mode.TRACK, [str(t) for t in loop.fs.transitions]
        assert truth_error(sim.world) < 0.15
        assert board.sent > 20 * 14 * 0.9  # >= 20 Hz of SET_ATTITUDE_TARGET
        # injected fault: the autopilot goes silent (and deaf) -> LAND on the estimate, LANDED
        # when the estimate is down; the autopilot's own set-point-loss failsafe lands it
        sim.server.boards.vehicles[0].silent = True
        fly(sim, loop, cfg, 30.0)
        assert loop.fs.mode == Mode.LANDED, [str(t) for t in loop.fs.transitions]
        assert "silent" in loop.fs.transitions[-2].reason
        v = sim.world.vehicle(0)
        assert v.on_ground and not v.crashed
    finally:
        board.close()
        sim.close()


@pytest.mark.timeout(120)
def test_mikrokopter_board_over_ptys_holds_then_detection_loss_lands():
    from gcs.links.mk_board import MikroKopterBoard
    from gcs.onboard.px4flow import Px4FlowReader

    cfg = default_vehicle()
    cfg = cfg.model_copy(
        update={
            "failsafe": cfg.failsafe.model_copy(
                update={"detection_hold_s": 1.0, "detection_land_s": 3.0}
            )
        }
    )
    sim = Sim("mikrokopter", cfg)
    board = MikroKopterBoard.open(sim.endpoint("flightctrl"), sim.clock, cfg.board)
    flow = Px4FlowReader(sim.endpoint("px4flow"), sim.clock, baud=115200)
    try:
        board.connect(timeout_s=5.0)
        loop = OnboardLoop(
            cfg, board, None, sim.clock, TargetManager(parse_target("pattern:0@2.6,0,0")), flow=flow
        )
        fly(sim, loop, cfg, 14.0)
        assert loop.fs.mode == Mode.TRACK, [str(t) for t in loop.fs.transitions]
        assert truth_error(sim.world) < 0.2
        fly(sim, loop, cfg, 26.0, vision_off_at=14.0)
        modes = [t.new for t in loop.fs.transitions]
        assert modes[-3:] == [Mode.HOLD, Mode.LAND, Mode.LANDED], modes
        v = sim.world.vehicle(0)
        assert v.on_ground and not v.crashed
    finally:
        flow.close()
        board.close()
        sim.close()
