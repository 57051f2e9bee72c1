"""Every onboard failsafe finishes the job, observed from outside the onboard processes:
one ``gcs onboard run`` process per vehicle (MAVLink board over UDP, ``sim://`` camera over
TCP at 10 fps, ground relay over UDP; ``--clock sim``, so that a simulator slowed by the load
of six processes does not fire time-outs early; board-silence and set-point-loss timeouts of
2 s for the stalls of a loaded machine) against `gcs sim`'s server in real time, each
vehicle given one
fault once it tracks its hover target — its camera stops delivering frames, its autopilot
goes silent, its ground station stops sending heartbeats, or it breaks its geofence or tilt
limit.  Each must go to LAND within the bound docs/ONBOARD.md names ("Failsafes"), reach
LANDED, be disarmed, exit 0 and print its summary.  The mode changes are the STATUSTEXTs the
relay sends at each transition, stamped on arrival with the simulated time.

One flight serves all the tests (the module fixture): the vehicles fly side by side, so the
tests cost one start-up.
"""

from __future__ import annotations

import contextlib
import json
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import pytest

from gcs.config import BoardProtocol, WorldConfig
from gcs.experiments.hover import default_vehicle
from gcs.experiments.launch import free_port, free_port_block, vehicle_dict, write_toml
from gcs.links import mavlink as ml
from gcs.sim_vehicle.faults import parse_fault
from gcs.sim_vehicle.server import SimConfig, SimServer
from gcs.sim_vehicle.world import World

pytestmark = pytest.mark.timeout(300)
SPEED = 1.0
FPS = 10.0
TAKEOFF_M = 1.0
STEP_S = 1.0 / 20.0  # the loop's control period (20 Hz)
SLACK_S = 0.5  # arrival of the STATUSTEXT (UDP, the simulator's loop) [simulated s]
GROUND_LOST_S, GROUND_LAND_S = 1.0, 2.0  # mav3's ground-link timeouts [s]
STALL_S = 2.0  # board silence / set-point loss timeouts: the machine's load stalls processes
FENCE_M = 1.2  # mav4's geofence radius; its target lies beyond it
TILT_DEG = 4.0  # mav5's tilt limit; its 2 m move needs more


@dataclass
class Vehicle:
    """One vehicle's process and what the test saw of it (simulated times)."""

    name: str
    sysid: int
    target: str
    failsafe: dict = field(default_factory=dict)
    ground: object = None
    proc: subprocess.Popen | None = None
    texts: list[tuple[float, str]] = field(default_factory=list)
    fault_t: float | None = None
    heartbeats: bool = True
    summary: dict | None = None
    returncode: int | None = None
    stderr: str = ""
    armed_end: bool = True
    on_ground_end: bool = False
    crashed: bool = False

    def when(self, prefix: str) -> float | None:
        return next((t for t, s in self.texts if s.startswith(prefix)), None)

    def mode_change(self, new: str) -> tuple[float, str] | None:
        return next(((t, s) for t, s in self.texts if f"->{new}:" in s), None)


def _vehicles() -> list[Vehicle]:
    return [
        Vehicle("cam", 1, f"hover@0,0,-{TAKEOFF_M:g}"),
        Vehicle("board", 2, f"hover@0,0,-{TAKEOFF_M:g}"),
        Vehicle(
            "ground",
            3,
            f"hover@0,0,-{TAKEOFF_M:g}",
            {"ground_link_lost_s": GROUND_LOST_S, "ground_lost_land_s": GROUND_LAND_S},
        ),
        Vehicle(
            "fence", 4, f"hover@{FENCE_M + 1.0:g},0,-{TAKEOFF_M:g}", {"geofence_radius_m": FENCE_M}
        ),
        Vehicle("tilt", 5, f"hover@2,0,-{TAKEOFF_M:g}", {"max_tilt_deg": TILT_DEG}),
    ]


def _config(v: Vehicle):
    base = default_vehicle()
    return base.model_copy(
        update={
            "name": f"mav{v.sysid}",
            "sysid": v.sysid,
            "board": base.board.model_copy(
                update={"protocol": BoardProtocol.MAVLINK, "silent_timeout_s": STALL_S}
            ),
            "px4flow": base.px4flow.model_copy(update={"url": ""}),
            "camera": base.camera.model_copy(update={"fps": FPS}),
            "onboard": base.onboard.model_copy(
                update={"takeoff_height_m": TAKEOFF_M, "target": v.target}
            ),
            "failsafe": base.failsafe.model_copy(update=v.failsafe),
        }
    )


def _listen(sim: SimServer, v: Vehicle, stop: threading.Event) -> None:
    """The vehicle's ground station: collects STATUSTEXTs (stamped with the simulated time)
    and sends a GCS HEARTBEAT every 0.2 s while ``v.heartbeats``."""
    c = v.ground
    mv = ml.dialect()
    next_hb = 0.0
    while not stop.is_set():
        m = c.recv_match(blocking=True, timeout=0.05)
        if m is not None and m.get_type() == "STATUSTEXT":
            v.texts.append((sim.world.t, m.text))
        if v.heartbeats and time.monotonic() >= next_hb:  # (sent once a packet came in)
            next_hb = time.monotonic() + 0.2
            with contextlib.suppress(OSError):
                c.mav.heartbeat_send(mv.MAV_TYPE_GCS, mv.MAV_AUTOPILOT_INVALID, 0, 0, 0)


class _Ground:
    """udpin socket of one vehicle's ground station (pymavlink answers the last sender)."""

    def __init__(self, port: int) -> None:
        self.conn = ml.connect(f"udpin:127.0.0.1:{port}")

    def recv_match(self, **kw):
        return self.conn.recv_match(**kw)

    @property
    def mav(self):
        return self.conn.mav

    def close(self) -> None:
        self.conn.close()


def _wait(cond, sim_s: float, what: str) -> None:
    end = time.monotonic() + 4 * sim_s / SPEED + 20
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


@pytest.fixture(scope="module")
def flight(tmp_path_factory) -> dict[str, Vehicle]:
    run = tmp_path_factory.mktemp("failsafes")
    vs = _vehicles()
    cfgs = [_config(v) for v in vs]
    pos = np.array([[0.0, 4.0 * k, 0.0] for k in range(len(vs))])
    world = World.from_configs(cfgs, pos, np.zeros(len(vs)), WorldConfig(), seed=3)
    api = free_port_block(len(vs))
    cams = free_port_block(len(vs), socket.SOCK_STREAM)
    conf = SimConfig(
        speed=SPEED, bind_base_port=0, api_base_port=api, gcs_port=0,
        camera_base_port=cams, render_workers=0,
        setpoint_timeout_s={v.sysid: STALL_S for v in vs},
    )  # fmt: skip
    sim = SimServer(world, conf, cfgs)
    # the renderer's kernels load (or compile) here, not in the simulator's thread: there the
    # pause would silence every autopilot at once
    sim.cameras.rig.render(0, world.state.pos, world.state.att, 0)
    th = threading.Thread(target=sim.run, daemon=True)
    th.start()
    stop = threading.Event()
    listeners = []
    try:
        for k, (v, cfg) in enumerate(zip(vs, cfgs, strict=True)):
            gport = free_port()
            v.ground = _Ground(gport)
            d = run / cfg.name
            d.mkdir()
            source = f"sim://127.0.0.1:{cams + k}?vehicle={v.sysid}"
            c = cfg.model_copy(
                update={
                    "board": cfg.board.model_copy(update={"url": f"udpin:127.0.0.1:{api + k}"}),
                    "camera": cfg.camera.model_copy(update={"source": source}),
                    "ground": cfg.ground.model_copy(update={"url": f"udpout:127.0.0.1:{gport}"}),
                    "onboard": cfg.onboard.model_copy(update={"log_dir": d}),
                }
            )
            write_toml(d / "vehicle.toml", vehicle_dict(c))
            argv = [
                sys.executable, "-m", "gcs.cli.main", "onboard", "run", "--vehicle",
                str(d / "vehicle.toml"), "--clock", "sim", "--clock-rate", f"{SPEED:g}",
                "--json", "--duration", "120",
            ]  # fmt: skip
            v.proc = subprocess.Popen(
                argv, stdout=(d / "summary.json").open("w"), stderr=(d / "onboard.log").open("w")
            )
            lt = threading.Thread(target=_listen, args=(sim, v, stop), daemon=True)
            lt.start()
            listeners.append(lt)
        for v in vs:
            _wait(lambda v=v: v.when("takeoff->track") is not None, 120, f"{v.name} tracking")
        # the faults (the geofence and tilt vehicles break their limits by themselves)
        t = round(sim.world.t + 0.5, 3)
        by = {v.name: v for v in vs}
        by["cam"].fault_t = t
        sim.faults.faults.append(parse_fault(f"dropout=camera@1:{t}-"))
        by["board"].fault_t = t
        sim.faults.faults.append(parse_fault(f"silent@2:{t}-"))
        _wait(lambda: sim.world.t >= t, 5, "the fault time")
        by["ground"].heartbeats = False
        by["ground"].fault_t = sim.world.t
        for v in vs:
            assert v.proc is not None
            _wait(lambda v=v: v.proc.poll() is not None, 60, f"{v.name} exiting")
        for k, v in enumerate(vs):
            assert v.proc is not None
            v.returncode = v.proc.returncode
            out = (run / f"mav{v.sysid}" / "summary.json").read_text()
            v.summary = json.loads(out) if out.strip() else None
            v.stderr = (run / f"mav{v.sysid}" / "onboard.log").read_text()
            view = world.vehicle(k)
            v.armed_end, v.on_ground_end, v.crashed = view.armed, view.on_ground, view.crashed
        return by
    finally:
        stop.set()
        for v in vs:
            if v.proc is not None and v.proc.poll() is None:
                v.proc.kill()
                v.proc.wait(5)
        for lt in listeners:
            lt.join(2)
        for v in vs:
            if v.ground is not None:
                v.ground.close()
        sim.stop()
        th.join(5)
        sim.close()


def _finished(v: Vehicle, reason: str, bound_s: float, *, disarmed: bool | None = True) -> None:
    """LAND for ``reason`` within ``bound_s`` of the fault (simulated s), then LANDED; the
    process exited 0 with its summary saying whether the board acknowledged the disarm; the
    vehicle did not crash."""
    assert v.returncode == 0, v.stderr[-2000:]
    assert v.summary is not None and v.summary["final_mode"] == "landed", v.summary
    land = v.mode_change("land")
    assert land is not None, v.texts
    assert reason in land[1], land
    if v.fault_t is not None:
        assert land[0] - v.fault_t <= bound_s + STEP_S + SLACK_S, (land, v.fault_t)
    assert v.mode_change("landed") is not None, v.texts
    assert v.summary["disarmed"] is disarmed
    assert not v.crashed


def test_camera_dropout_lands_disarms_and_summarises(flight):
    v = flight["cam"]
    _finished(v, "camera: no frame", default_vehicle().failsafe.camera_lost_s)
    assert v.on_ground_end and not v.armed_end
    assert v.summary["camera_error"] == ""  # a dropout is no error: the camera thread waits


def test_silent_board_lands_on_the_estimate_and_summarises(flight):
    v = flight["board"]
    # LAND once the board counts as silent; the autopilot ignores everything (the fault), so
    # the disarm goes unanswered and its own set-point-loss failsafe lands the vehicle
    _finished(v, "flight board silent", STALL_S, disarmed=False)


def test_ground_link_lost_lands_after_its_two_timeouts(flight):
    v = flight["ground"]
    _finished(v, "ground link lost", GROUND_LOST_S + GROUND_LAND_S)
    assert v.on_ground_end and not v.armed_end


@pytest.mark.parametrize("name, reason", [("fence", "geofence"), ("tilt", "tilt")])
def test_limit_breach_lands_disarms_and_summarises(flight, name, reason):
    v = flight[name]
    _finished(v, reason, STEP_S)
    assert v.on_ground_end and not v.armed_end
