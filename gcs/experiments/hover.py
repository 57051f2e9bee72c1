"""The paper's hover experiments (Sect. 5, Table 2, Fig. 8–12) reproduced in simulation.

Cases (relative distance 2.5 m everywhere, as in the paper):

* ``1-mav``      — one MAV (id 3) held 2.5 m from a static pattern;
* ``pair``       — follower 1 (id 2, "L" in Table 2) to the static pattern, follower 2 (id 3) to
  follower 1's pattern;
* ``3-in-line``  — the leader (id 1) hovers on PX4Flow odometry, follower 1 (id 2) to the
  leader, follower 2 (id 3) to follower 1;
* ``leader-path`` — the leader flies a path on odometry (in wind), the follower keeps 2.5 m
  (Fig. 11–12).

Table 2's "MAV role" row is reproduced as given: ``leader`` for the MAV stabilised to the static
pattern (1-MAV, pair) or hovering on odometry (3-in-line), ``follower-1`` / ``follower-2`` down
the chain.  The statistic (Table 2 caption): the mean and standard deviation of the distance of
the MAV from its *equilibrium*, measured on ground truth ("external video system"): the
follower's equilibrium is the fixed relative position to the pattern it follows (its current
true position + the desired offset), the leader's is its fixed initial hover point; 3-D distance,
sampled at the frame rate over the last ``window_s`` seconds (paper: ~30 s at 30 fps = 900
samples).

Two runners of the same cases and the same onboard code:

* :func:`run_case_processes` (``gcs experiment hover``, the default): ``gcs sim`` plus one
  ``gcs onboard run`` per MAV as separate OS processes through :mod:`gcs.experiments.launch` —
  MAVLink 2 over UDP or MikroKopter + PX4Flow over ptys, rendered ``sim://`` frames, the real
  ring detector; ground truth from the simulator's truth log (:func:`traces_from_truth`), never
  into the estimators.
* :func:`run_case` / :func:`simulate` (``--inprocess``; the fast test path, used by unit and
  integration tests): the simulated world (:mod:`gcs.sim_vehicle.world`, eq. 8, IMU/PX4Flow/
  sonar noise) and one :class:`gcs.onboard.loop.OnboardLoop` per vehicle on one
  :class:`~gcs.clock.SimClock`, boards wired straight onto the world, detections synthesised
  from the geometry with the noise of the sensor model (range std ``range_std_frac`` × d,
  lateral ``lateral_std_frac`` × d, 98 % reliability — Sect. 3.1/5 figures), FOV from the
  camera calibration, one frame of latency; no image effects, so it is optimistic.

:func:`bench_processes` (``gcs bench onboard --processes N``) runs N onboard processes with
the simulator through the same launcher.
"""

from __future__ import annotations

import itertools
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.clock import SimClock
from gcs.config import VehicleConfig
from gcs.geometry import FACINGS, rotation_zyx
from gcs.onboard.estimator import FlowSample
from gcs.onboard.logs import ExperimentLog
from gcs.onboard.loop import OnboardLoop
from gcs.onboard.targets import PatternHold, TargetManager, Trajectory, parse_target
from gcs.types import AttitudeSetpoint, BoardTelemetry, Detection

PAPER_TABLE2: dict[str, list[tuple[int, str, float, float]]] = {
    # case: [(mav id, role, mean error [m], std [m])]
    "1-mav": [(3, "leader", 0.131, 0.069)],
    "pair": [(2, "leader", 0.196, 0.112), (3, "follower-1", 0.146, 0.082)],
    "3-in-line": [
        (1, "leader", 0.147, 0.078),
        (2, "follower-1", 0.200, 0.125),
        (3, "follower-2", 0.149, 0.083),
    ],
}

DIST_M = 2.5
HEIGHT_M = 1.5


# --------------------------------------------------------------------------- world adapters


class WorldBoard:
    """A FlightBoard wired straight onto world vehicle ``i`` (telemetry from its IMU)."""

    def __init__(self, world: Any, i: int) -> None:
        self.w, self.i = world, i
        self.alive = True
        self.sent = 0
        world.set_armed(i, True)

    def send_setpoint(self, sp: AttitudeSetpoint) -> None:
        if self.alive:
            self.w.set_attitude_setpoint(
                self.i, sp.roll_rad, sp.pitch_rad, sp.yaw_rate_rad_s, sp.thrust
            )
            if sp.thrust <= 0.0:
                self.w.set_armed(self.i, False)
            self.sent += 1

    def telemetry(self) -> BoardTelemetry | None:
        if not self.alive:
            return None
        s = self.w.sensors.imu.latest(self.i)
        if s is None:
            return None
        t, v = s
        a = v["att"]
        return BoardTelemetry(t, float(a[0]), float(a[1]), float(a[2]))

    def is_alive(self) -> bool:
        return self.alive

    def close(self) -> None:
        pass


class WorldFlow:
    """PX4Flow samples of world vehicle ``i`` as the onboard reader gives them."""

    def __init__(self, world: Any, i: int) -> None:
        self.w, self.i = world, i
        self.raw: list[bytes] = []

    def poll(self) -> list[FlowSample]:
        s = self.w.sensors.flow.take(self.i)
        if s is None:
            return []
        t, v = s
        dist = float(v["distance_m"])
        return [
            FlowSample(
                t,
                float(v["vel"][0]),
                float(v["vel"][1]),
                int(v["quality"]),
                dist if dist > 0.3 else None,
            )
        ]


@dataclass(frozen=True)
class WorldPattern:
    """A pattern in the world: position (NED) [m], face normal (NED), ID."""

    position_m: np.ndarray
    normal: np.ndarray
    pattern_id: int | None


def world_patterns(world: Any, cfgs: list[VehicleConfig]) -> list[WorldPattern]:
    """Static patterns plus each vehicle's carried pattern at the world's current state."""
    out = [
        WorldPattern(np.asarray(sp.position_m), sp.R[:, 2], sp.pattern_id)
        for sp in world.static_patterns
    ]
    for i, c in enumerate(cfgs):
        v = world.vehicle(i)
        R = rotation_zyx(*v.attitude_rad)
        pos = np.asarray(v.position_m) + R @ np.asarray(c.pattern.position_m)
        normal = FACINGS[c.pattern.facing][:, 2]  # the named direction in body FRD
        out.append(WorldPattern(pos, R @ normal, c.pattern.id))
    return out


@dataclass(frozen=True)
class SyntheticCamera:
    """Detections from the geometry with the sensor model's noise (module docstring)."""

    width: int
    height: int
    K: np.ndarray
    range_std_frac: float = 0.006
    lateral_std_frac: float = 0.002
    reliability: float = 0.98
    max_range_m: float = 5.0

    def detect(
        self,
        world: Any,
        i: int,
        cfg: VehicleConfig,
        patterns: list[WorldPattern],
        rng: np.random.Generator,
        own: int,
    ) -> list[Detection]:
        v = world.vehicle(i)
        R = rotation_zyx(*v.attitude_rad)
        mount = cfg.camera.mount
        Rbc = mount.R_body_cam
        cam_w = np.asarray(v.position_m) + R @ np.asarray(mount.position_m)
        out = []
        for k, p in enumerate(patterns):
            if k == own:
                continue
            d_w = p.position_m - cam_w
            dist = float(np.linalg.norm(d_w))
            if dist < 0.3 or dist > self.max_range_m or float(p.normal @ (-d_w)) <= 0.3 * dist:
                continue
            pc = Rbc.T @ (R.T @ d_w)
            if pc[2] <= 0.2:
                continue
            u = self.K[0, 0] * pc[0] / pc[2] + self.K[0, 2]
            vv = self.K[1, 1] * pc[1] / pc[2] + self.K[1, 2]
            if not (10 <= u < self.width - 10 and 10 <= vv < self.height - 10):
                continue
            if rng.random() > self.reliability:
                continue
            los = pc / np.linalg.norm(pc)
            noisy = (
                pc
                + rng.normal(0, self.lateral_std_frac * dist, 3)
                + los * rng.normal(0, self.range_std_frac * dist)
            )
            out.append(
                Detection(
                    tuple(float(x) for x in noisy),
                    (0.0, 0.0, -1.0),
                    (u, vv),
                    (10.0, 10.0),
                    0.0,
                    1.0,
                    1.0,
                    p.pattern_id,
                )
            )
        return out


# --------------------------------------------------------------------------- runner


@dataclass
class SimVehicle:
    """One vehicle of an in-process run."""

    cfg: VehicleConfig
    initial_position_m: tuple[float, float, float]
    target: str
    role: str = ""
    mav_id: int = 0


@dataclass
class VehicleTrace:
    """Per-vehicle results: time [s], true position (NED) [m], equilibrium (NED) [m], mode."""

    name: str
    role: str
    mav_id: int
    t: list[float] = field(default_factory=list)
    pos: list[tuple[float, float, float]] = field(default_factory=list)
    eq: list[tuple[float, float, float]] = field(default_factory=list)
    modes: list[str] = field(default_factory=list)
    transitions: list[str] = field(default_factory=list)
    crashed: bool = False
    on_ground: bool = False
    loop: OnboardLoop | None = None
    csv_path: Path | None = None
    summary: dict[str, Any] | None = None

    def errors(self, window_s: float) -> np.ndarray:
        t = np.asarray(self.t)
        if len(t) == 0:
            return np.zeros(0)
        sel = t >= t[-1] - window_s
        d = np.asarray(self.pos)[sel] - np.asarray(self.eq)[sel]
        return np.linalg.norm(d, axis=1)


def _truth_row(world: Any, i: int) -> dict[str, float]:
    v = world.vehicle(i)
    return {
        "truth_n_m": v.position_m[0],
        "truth_e_m": v.position_m[1],
        "truth_d_m": v.position_m[2],
        "truth_vn_m_s": v.velocity_m_s[0],
        "truth_ve_m_s": v.velocity_m_s[1],
        "truth_vd_m_s": v.velocity_m_s[2],
        "truth_roll_rad": v.attitude_rad[0],
        "truth_pitch_rad": v.attitude_rad[1],
        "truth_yaw_rad": v.attitude_rad[2],
        "truth_thrust": v.thrust,
    }


def simulate(
    vehicles: list[SimVehicle],
    *,
    static_patterns: list[dict] | None = None,
    wind: dict | None = None,
    duration_s: float = 40.0,
    seed: int = 0,
    fps: float = 30.0,
    log_dir: Path | None = None,
    faults: dict[str, Any] | None = None,
) -> list[VehicleTrace]:
    """Run the vehicles in one process on a SimClock (module docstring).

    static_patterns: ``gcs.config.StaticPattern`` mappings; wind: ``WindConfig`` mapping;
    faults: ``{"vision_off": {name: t}, "board_silent": {name: t}}`` (fault injection, sim time).
    """
    from gcs.config import WorldConfig
    from gcs.sim_vehicle.world import World
    from gcs.vision.camera import CameraModel

    wcfg = WorldConfig.model_validate(
        {"static_patterns": static_patterns or [], "wind": wind or {}}
    )
    cfgs = [v.cfg for v in vehicles]
    pos = np.array([v.initial_position_m for v in vehicles], dtype=float)
    world = World.from_configs(cfgs, pos, np.zeros(len(cfgs)), wcfg, seed=seed)
    clock = SimClock()
    rng = np.random.default_rng(seed + 1000)
    loops, boards, cams, traces = [], [], [], []
    for i, v in enumerate(vehicles):
        board = WorldBoard(world, i)
        exp = None
        if log_dir is not None:
            exp = ExperimentLog(Path(log_dir) / f"{v.cfg.name}.csv")
        loop = OnboardLoop(
            v.cfg,
            board,
            None,
            clock,
            TargetManager(parse_target(v.target)),
            flow=WorldFlow(world, i),
            exp_log=exp,
            truth_fn=(lambda i=i: _truth_row(world, i)) if exp is not None else None,
        )
        cam = CameraModel.load(v.cfg.camera.calibration)
        loops.append(loop)
        boards.append(board)
        cams.append(SyntheticCamera(cam.width, cam.height, cam.K))
        traces.append(VehicleTrace(v.cfg.name, v.role, v.mav_id, loop=loop))
    faults = faults or {}
    frame_steps = max(1, round(1.0 / fps / world.dt))
    pending: list[tuple[float, list[Detection]] | None] = [None] * len(vehicles)
    n_static = len(world.static_patterns)
    while world.t < duration_s - 1e-9:
        world.step()
        clock.advance(world.dt)
        frame = world.steps % frame_steps == 0
        pats = world_patterns(world, cfgs) if frame else []
        for i, v in enumerate(vehicles):
            name = v.cfg.name
            t_silent = faults.get("board_silent", {}).get(name)
            if t_silent is not None and world.t >= t_silent:
                boards[i].alive = False
            if not frame:
                loops[i].tick()
                continue
            if pending[i] is not None:
                loops[i].on_detections(*pending[i])  # one frame of latency
            t_off = faults.get("vision_off", {}).get(name)
            dets = (
                []
                if t_off is not None and world.t >= t_off
                else cams[i].detect(world, i, v.cfg, pats, rng, own=n_static + i)
            )
            pending[i] = (world.t, dets)
            tv = world.vehicle(i)
            tr = traces[i]
            tgt = loops[i].targets.target
            p = np.asarray(tv.position_m)
            if isinstance(tgt, PatternHold):
                # equilibrium: the pattern it follows minus the desired offset (heading frame)
                k = next((j for j, q in enumerate(pats) if q.pattern_id == tgt.pattern_id), None)
                if k is None:
                    continue
                # relative_m is the pattern seen from the body origin, in the heading frame
                R = rotation_zyx(0.0, 0.0, tv.attitude_rad[2])
                eq = pats[k].position_m - R @ np.asarray(tgt.relative_m)
            elif isinstance(tgt, Trajectory):
                # the path point now, in the world: odometry origin = initial position (x, y)
                ref, _ = tgt.sample(clock.now())
                eq = np.array([pos[i, 0] + ref[0], pos[i, 1] + ref[1], ref[2]])
            elif getattr(tgt, "position_m", None) is not None:
                # odometry hover: the fixed initial hover point, in the world
                hp = tgt.position_m
                eq = np.array([pos[i, 0] + hp[0], pos[i, 1] + hp[1], hp[2]])
            else:
                eq = p
            tr.t.append(world.t)
            tr.pos.append(tuple(p))
            tr.eq.append(tuple(eq))
            tr.modes.append(str(loops[i].fs.mode))
    for i, tr in enumerate(traces):
        v = world.vehicle(i)
        tr.crashed, tr.on_ground = v.crashed, v.on_ground
        tr.transitions = [str(t) for t in loops[i].fs.transitions]
        loops[i].close()
    return traces


# --------------------------------------------------------------------------- the cases

PATTERN_ON_BODY_M = (0.0, 0.0, -0.25)
"""Where each MAV carries its ring (body FRD [m]): 0.25 m above the body centre, on a mast, so
that a follower's camera sees it clear of the leader's body (the simulator occludes with a
0.1 m sphere).  Followers hold it at ``(2.5, 0, -0.25)`` — 2.5 m ahead, level with the body."""

CAMERA_CALIBRATION = "caspa_640x480.yaml"
"""The experiments' camera: the Caspa calibration at 640×480, 30 fps (Table 2: 30 fps)."""


def _vehicle(base: VehicleConfig, name: str, sysid: int, pattern_id: int) -> VehicleConfig:
    cal = Path(base.camera.calibration).parent / CAMERA_CALIBRATION
    return base.model_copy(
        update={
            "name": name,
            "sysid": sysid,
            "pattern": base.pattern.model_copy(
                update={"id": pattern_id, "facing": "backward", "position_m": PATTERN_ON_BODY_M}
            ),
            "camera": base.camera.model_copy(update={"calibration": cal, "fps": 30.0}),
        }
    )


def case_setup(case: str, base: VehicleConfig, wind: dict | None = None):
    """(vehicles, static patterns, wind) of one case.  Vehicles fly north towards +N; the
    static pattern (ID 0) stands at 1.5 m height facing south; MAV k carries pattern 10+k."""
    static_off = f"{DIST_M},0,0"
    off = f"{DIST_M},0,{PATTERN_ON_BODY_M[2]:g}"  # level with the neighbour's body
    static = [{"id": 0, "position_m": (3 * DIST_M + 0.1, 0.0, -HEIGHT_M), "yaw_deg": 180.0}]
    x0 = 3 * DIST_M + 0.1 - DIST_M - 0.1  # start roughly on station
    hover = f"hover@0,0,-{HEIGHT_M:g}"  # the fixed initial position, 1.5 m up
    if case == "1-mav":
        vs = [
            SimVehicle(
                _vehicle(base, "mav3", 3, 13), (x0, 0, 0), f"pattern:0@{static_off}", "leader", 3
            )
        ]
    elif case == "pair":
        vs = [
            SimVehicle(
                _vehicle(base, "mav2", 2, 12), (x0, 0, 0), f"pattern:0@{static_off}", "leader", 2
            ),
            SimVehicle(
                _vehicle(base, "mav3", 3, 13),
                (x0 - DIST_M, 0, 0),
                f"pattern:12@{off};moving",
                "follower-1",
                3,
            ),
        ]
    elif case == "3-in-line":
        static = []
        vs = [
            SimVehicle(_vehicle(base, "mav1", 1, 11), (x0, 0, 0), hover, "leader", 1),
            SimVehicle(
                _vehicle(base, "mav2", 2, 12),
                (x0 - DIST_M, 0, 0),
                f"pattern:11@{off};moving",
                "follower-1",
                2,
            ),
            SimVehicle(
                _vehicle(base, "mav3", 3, 13),
                (x0 - 2 * DIST_M, 0, 0),
                f"pattern:12@{off};moving",
                "follower-2",
                3,
            ),
        ]
    elif case == "leader-path":
        static = []
        h = f"-{HEIGHT_M:g}"
        path = f"path:0,0,{h};6,0,{h};6,3,{h}@0.3"
        vs = [
            SimVehicle(_vehicle(base, "mav1", 1, 11), (0, 0, 0), path, "leader", 1),
            SimVehicle(
                _vehicle(base, "mav2", 2, 12),
                (-DIST_M, 0, 0),
                f"pattern:11@{off};moving",
                "follower-1",
                2,
            ),
        ]
        wind = wind or {"mean_m_s": (1.0, 0.5, 0.0), "gust_std_m_s": 0.3}
    else:
        raise ValueError(f"unknown case {case!r}")
    return vs, static, wind


def default_vehicle() -> VehicleConfig:
    """A paper-like MikroKopter (hil_configs/vehicles/mk1.toml) for the experiments."""
    from gcs.config import load_vehicle

    root = Path(__file__).resolve().parents[2]
    return load_vehicle(root / "hil_configs" / "vehicles" / "mk1.toml")


def _rows(case: str, traces: list[VehicleTrace], window_s: float, mode: str) -> list[dict]:
    paper = {mid: (m, s) for mid, _r, m, s in PAPER_TABLE2.get(case, [])}
    rows = []
    for tr in traces:
        e = tr.errors(window_s)
        pm, ps = paper.get(tr.mav_id, (None, None))
        rows.append(
            {
                "case": case,
                "mav": tr.mav_id,
                "role": tr.role,
                "mean_error_m": float(np.mean(e)) if len(e) else math.nan,
                "std_m": float(np.std(e)) if len(e) else math.nan,
                "paper_mean_error_m": pm,
                "paper_std_m": ps,
                "samples": len(e),
                "crashed": tr.crashed,
                "mode": mode,
            }
        )
    return rows


def run_case(
    case: str,
    *,
    base: VehicleConfig | None = None,
    duration_s: float = 40.0,
    window_s: float = 30.0,
    seed: int = 0,
    wind: dict | None = None,
    log_dir: Path | None = None,
) -> tuple[list[dict], list[VehicleTrace]]:
    """Run one case IN PROCESS (fast test path: same loops, synthetic detections); rows with
    the JSON keys of ``gcs experiment hover --json`` plus ``mode = "in-process"``."""
    base = base or default_vehicle()
    vs, static, wind = case_setup(case, base, wind)
    traces = simulate(
        vs, static_patterns=static, wind=wind, duration_s=duration_s, seed=seed, log_dir=log_dir
    )
    if log_dir is not None:
        for tr in traces:
            tr.csv_path = Path(log_dir) / f"{tr.name}.csv"
    return _rows(case, traces, window_s, "in-process"), traces


# --------------------------------------------------------------------------- process mode


def _pattern_world(
    pid: int | None,
    vs: list[SimVehicle],
    static: list[dict],
    truth: dict[int, dict[str, Any]],
    k: int,
) -> np.ndarray | None:
    """World NED position [m] of pattern ``pid`` at truth sample k (None: not in the world)."""
    for sp in static:
        if sp.get("id") == pid:
            return np.asarray(sp["position_m"], dtype=float)
    for v in vs:
        if v.cfg.pattern.id == pid:
            tr = truth[v.cfg.sysid]
            R = rotation_zyx(*tr["att"][k])
            return tr["pos"][k] + R @ np.asarray(v.cfg.pattern.position_m)
    return None


def _nearest_on_path(p: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Closest point to p on the polyline pts (n, 3)."""
    if len(pts) == 1:
        return pts[0]
    best, best_d = pts[0], math.inf
    for a, b in itertools.pairwise(pts):
        ab = b - a
        f = float(np.clip((p - a) @ ab / max(ab @ ab, 1e-12), 0.0, 1.0))
        q = a + f * ab
        d = float(np.linalg.norm(p - q))
        if d < best_d:
            best, best_d = q, d
    return best


def traces_from_truth(
    vs: list[SimVehicle],
    static: list[dict],
    truth: dict[int, dict[str, Any]],
    *,
    t_end: float | None,
    fps: float = 30.0,
) -> list[VehicleTrace]:
    """Per-vehicle true position and equilibrium at ``fps`` (the truth log is 100 Hz) up to
    ``t_end`` (simulated s).  Equilibria (Table 2 caption): a pattern follower's is the pattern
    it follows (static, or the neighbour's carried pattern, true pose) minus the desired offset
    turned by the follower's true heading; an odometry hover's is the fixed point of frame O put
    in the world at the initial position; a path leader's is the nearest point of its path (the
    path in the world) — cross-track, since the path's start time is the onboard's own."""
    out = []
    for v in vs:
        tr = truth.get(v.cfg.sysid)
        vt = VehicleTrace(v.cfg.name, v.role, v.mav_id)
        out.append(vt)
        if tr is None or len(tr["t"]) == 0:
            continue
        t_all = tr["t"]
        t1 = t_end if t_end is not None else float(t_all[-1])
        times = np.arange(float(t_all[0]), t1, 1.0 / fps)
        idx = np.clip(np.searchsorted(t_all, times), 0, len(t_all) - 1)
        tgt = parse_target(v.target)
        p0 = np.asarray(v.initial_position_m, dtype=float)
        for k in idx:
            p = tr["pos"][k]
            if isinstance(tgt, PatternHold):
                P = _pattern_world(tgt.pattern_id, vs, static, truth, int(k))
                if P is None:
                    continue
                R = rotation_zyx(0.0, 0.0, float(tr["att"][k][2]))
                eq = P - R @ np.asarray(tgt.relative_m)
            elif isinstance(tgt, Trajectory):
                pts = np.asarray(tgt.waypoints_m, dtype=float) + np.array([p0[0], p0[1], 0.0])
                eq = _nearest_on_path(p, pts)
            elif getattr(tgt, "position_m", None) is not None:
                hp = tgt.position_m
                eq = np.array([p0[0] + hp[0], p0[1] + hp[1], hp[2]])
            else:
                eq = p
            vt.t.append(float(t_all[k]))
            vt.pos.append(tuple(float(x) for x in p))
            vt.eq.append(tuple(float(x) for x in eq))
        vt.crashed = bool(tr["crashed"])
    return out


def run_case_processes(
    case: str,
    *,
    base: VehicleConfig | None = None,
    board: str = "mavlink",
    duration_s: float = 40.0,
    window_s: float = 30.0,
    speed: float = 1.0,
    seed: int = 0,
    wind: dict | None = None,
    runs_root: Path = Path("runs"),
    run_dir: Path | None = None,
    camera_model: str | None = None,
    **launch_kw: Any,
) -> tuple[list[dict], list[VehicleTrace], dict[str, Any]]:
    """Run one case as separate processes (``gcs sim`` + one ``gcs onboard run`` per MAV over
    MAVLink/UDP or MikroKopter/ptys, rendered ``sim://`` frames, the real detector), through
    :class:`gcs.experiments.launch.Launch`; statistics from the simulator's truth log over the
    last ``window_s`` before the first onboard ended.  ``launch_kw``: more
    :class:`~gcs.experiments.launch.LaunchSpec` fields; ``camera_model``: the simulated
    cameras' model ("realistic" / "sharp"; None: the vehicle config's ``camera.sim.model``).
    Returns (rows, traces, run.json)."""
    from gcs.experiments.launch import Launch, LaunchSpec, VehicleLaunch, read_truth

    base = base or default_vehicle()
    if camera_model is not None:
        sim = base.camera.sim.model_copy(update={"model": camera_model})
        base = base.model_copy(update={"camera": base.camera.model_copy(update={"sim": sim})})
    vs, static, wind = case_setup(case, base, wind)
    spec = LaunchSpec(
        name=f"hover-{case}",
        vehicles=[
            VehicleLaunch(v.cfg, tuple(v.initial_position_m), target=v.target, role=v.role)
            for v in vs
        ],
        world={"static_patterns": static, "wind": wind or {}},
        board=board,
        speed=speed,
        duration_s=duration_s,
        seed=seed,
        runs_root=runs_root,
        **launch_kw,
    )
    with Launch(spec, run_dir=run_dir) as run:
        results = run.wait()
    manifest = run.manifest()
    failed = {n: r for n, r in results.items() if r.get("returncode") != 0}
    if failed:
        from gcs.experiments.launch import LaunchError

        n, r = next(iter(failed.items()))
        raise LaunchError(
            f"onboard {n} exited {r.get('returncode')}: {(r.get('error') or '').strip()[-300:]}"
            f" (run dir {run.run_dir})"
        )
    truth = read_truth(run.truth_path)
    traces = traces_from_truth(vs, static, truth, t_end=run.sim_time_end)
    for tr, v in zip(traces, vs, strict=True):
        summ = results.get(v.cfg.name, {}).get("summary") or {}
        tr.csv_path = Path(summ["csv"]) if summ.get("csv") else None
        tr.transitions = list(summ.get("transitions", []))
        tr.summary = summ
    rows = _rows(case, traces, window_s, f"processes ({board})")
    for row, tr in zip(rows, traces, strict=True):
        s = tr.summary or {}
        row.update(
            frames=s.get("frames"),
            dropped_frames=s.get("dropped_frames"),
            camera_fps=s.get("camera_fps"),
            vision_used=(s.get("estimator") or {}).get("vision_used"),
            final_mode=s.get("final_mode"),
        )
    manifest["table2"] = rows
    (run.run_dir / "run.json").write_text(json.dumps(manifest, indent=2, default=str) + "\n")
    return rows, traces, manifest


# --------------------------------------------------------------------------- plots


def plot_case(case: str, traces: list[VehicleTrace], out_dir: Path, window_s: float) -> list[Path]:
    """Fig. 8-like deviation over time and Fig. 9-like sensor/controller plots (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    fig, axes = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    t_end = max((tr.t[-1] for tr in traces if tr.t), default=0.0)
    for tr in traces:
        if not tr.t:
            continue
        t = np.asarray(tr.t)
        d = np.asarray(tr.pos) - np.asarray(tr.eq)
        lab = f"MAV {tr.mav_id} ({tr.role})"
        for k in range(3):
            axes[k].plot(t, 100 * d[:, k], lw=0.9, label=lab)
        axes[3].plot(t, 100 * np.linalg.norm(d, axis=1), lw=0.9, label=lab)
    names = ("x = north", "y = east", "z = down", "3-D distance")
    for k, ax in enumerate(axes):
        ax.set_ylabel(f"{names[k]} [cm]")
        ax.grid(True, alpha=0.4)
        ax.axvspan(t_end - window_s, t_end, color="0.9", zorder=0)
        lo, hi = (-60, 60) if k < 3 else (0, 80)
        ax.set_ylim(lo, hi)
    axes[0].legend(fontsize=8, loc="upper right", ncol=3)
    axes[-1].set_xlabel("simulated time [s] (grey: the statistics window)")
    fig.suptitle(f"{case}: deviation from the equilibrium on ground truth (cf. Fig. 8)")
    fig.tight_layout()
    p = out_dir / f"{case}_deviation.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    # Fig. 9: sensor data (relative localisation, PX4Flow) and controller output, per MAV
    from gcs.onboard.logs import read_experiment_log

    for tr in traces:
        csv_path = tr.csv_path
        if csv_path is None or not Path(csv_path).exists():
            continue
        log = read_experiment_log(csv_path)
        t = np.asarray(log["t_s"], dtype=float)
        fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
        for ax_name, lab in (("x", "x right"), ("y", "y down"), ("z", "z forward")):
            axes[0].plot(t, log[f"det_{ax_name}_cam_m"], ".", ms=1.5, label=f"{lab} (camera)")
        axes[0].set_ylabel("pattern position\n(camera frame) [m]")
        axes[1].plot(t, log["flow_vx_m_s"], lw=0.8, label="vx forward")
        axes[1].plot(t, log["flow_vy_m_s"], lw=0.8, label="vy right")
        axes[1].set_ylabel("PX4Flow velocity [m/s]")
        axes[2].plot(t, np.degrees(np.asarray(log["sp_roll_rad"], float)), lw=0.8, label="roll sp")
        axes[2].plot(
            t, np.degrees(np.asarray(log["sp_pitch_rad"], float)), lw=0.8, label="pitch sp"
        )
        thr = np.asarray(log["sp_thrust"], dtype=float)
        axes[2].plot(t, 100 * (thr - np.nanmedian(thr)), lw=0.8, label="thrust - median [%]")
        axes[2].set_ylabel("controller (9)\n[deg] / [%]")
        axes[2].set_xlabel("onboard clock [s]")
        for ax, loc in zip(axes, ("center right", "upper right", "upper right"), strict=True):
            ax.grid(True, alpha=0.4)
            ax.legend(fontsize=8, loc=loc, ncol=3)
        fig.suptitle(
            f"{case}, MAV {tr.mav_id} ({tr.role}): sensor data and controller output (cf. Fig. 9)"
        )
        fig.tight_layout()
        p = out_dir / f"{case}_mav{tr.mav_id}_sensors.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


def write_traces_csv(path: Path, traces: list[VehicleTrace]) -> Path:
    """One CSV of every trace: time, MAV, role, true position, equilibrium, 3-D error [m]."""
    import csv

    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(
            ["time_s", "mav", "role", "north_m", "east_m", "down_m",
             "eq_north_m", "eq_east_m", "eq_down_m", "error_m"]
        )  # fmt: skip
        for tr in traces:
            for t, p, q in zip(tr.t, tr.pos, tr.eq, strict=True):
                e = math.dist(p, q)
                wr.writerow([f"{t:.3f}", tr.mav_id, tr.role, *(f"{x:.4f}" for x in (*p, *q, e))])
    return path


# --------------------------------------------------------------------------- N-process bench


def chain_setup(n: int, base: VehicleConfig, layout: str = "chain"):
    """``n`` MAVs for the process benchmark.  ``chain``: in a line 2.5 m apart, the first
    holding a static pattern, MAV k following MAV k-1 (each camera sees every pattern ahead)
    with its height held on the sonar (``;height=``, as the paper's following flights, Sect. 5:
    "the elevation ... is fixed for both MAVs based on the feedback from the sonar"; with the
    height relative to the neighbour, the 10-MAV chain passed a take-off overshoot of 0.1 m on
    amplified ~1.3x per vehicle, the last ones climbing to 3-5 m and dropping to the ground —
    docs/ONBOARD.md "Chains and height"); ``row``: side by side 3 m apart, each holding its own
    static pattern (one pattern in view)."""
    vs, static = [], []
    if layout == "chain":
        x_front = 2.5 * n
        static.append({"id": 0, "position_m": (x_front + 2.6, 0.0, -HEIGHT_M), "yaw_deg": 180.0})
        off = f"{DIST_M},0,{PATTERN_ON_BODY_M[2]:g}"
        for k in range(1, n + 1):
            tgt = (
                f"pattern:0@{DIST_M + 0.1},0,0"
                if k == 1
                else f"pattern:{10 + k - 1}@{off};moving;height={HEIGHT_M:g}"
            )
            role = "leader" if k == 1 else f"follower-{k - 1}"
            cfg = _vehicle(base, f"mav{k}", k, 10 + k)
            vs.append(SimVehicle(cfg, (x_front - DIST_M * (k - 1), 0.0, 0.0), tgt, role, k))
    elif layout == "row":
        for k in range(1, n + 1):
            e = 3.0 * (k - 1)
            static.append({"id": 50 + k, "position_m": (2.6, e, -HEIGHT_M), "yaw_deg": 180.0})
            cfg = _vehicle(base, f"mav{k}", k, 10 + k)
            vs.append(SimVehicle(cfg, (0.0, e, 0.0), f"pattern:{50 + k}@2.6,0,0", "leader", k))
    else:
        raise ValueError(f"unknown layout {layout!r} (chain or row)")
    return vs, static


def sim_camera_stats(sim_log: Path) -> dict[str, Any] | None:
    """The camera-stream statistics ``gcs sim`` logs when it stops (the ``gcs sim: camera
    stats {…}`` line of its stderr): frames rendered/sent/skipped, client drops, render CPU."""
    import json

    try:
        lines = sim_log.read_text(errors="replace").splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        if line.startswith("gcs sim: camera stats "):
            try:
                return json.loads(line[len("gcs sim: camera stats ") :])
            except ValueError:
                return None
    return None


def bench_processes(
    n: int,
    *,
    duration_s: float = 20.0,
    speed: float = 1.0,
    board: str = "mavlink",
    layout: str = "chain",
    runs_root: Path = Path("runs"),
    seed: int = 0,
) -> dict[str, Any]:
    """``gcs sim`` + ``n`` ``gcs onboard run`` processes through the launcher; per vehicle the
    frames received against the camera rate, dropped frames (sequence gaps + frames the loop
    had no time for), setpoint rate, final mode; the simulator's real-time factor while all ran
    (truth-log time over wall time)."""
    from gcs.experiments.launch import Launch, LaunchSpec, VehicleLaunch

    base = default_vehicle()
    vs, static = chain_setup(n, base, layout)
    spec = LaunchSpec(
        name=f"bench-onboard-{n}",
        vehicles=[VehicleLaunch(v.cfg, v.initial_position_m, target=v.target, role=v.role)
                  for v in vs],
        world={"static_patterns": static},
        board=board, speed=speed, duration_s=duration_s, seed=seed, runs_root=runs_root,
        ready_timeout_s=120.0,
    )  # fmt: skip
    import time as _time

    with Launch(spec) as run:
        w0, s0 = _time.monotonic(), run.sim_time() or 0.0
        cpu0: dict[str, float] = {}
        for p in [run.sim, *run.onboards.values()]:
            if p is not None:
                p.sample_cpu()
                cpu0[p.name] = p.cpu_s
        results = run.wait()
        w1 = run.wall_end or _time.monotonic()
        s1 = run.sim_time_end or run.sim_time() or s0
    wall = max(w1 - w0, 1e-9)

    def cpu_share(p) -> float:  # CPU seconds per wall second while all ran (1.0 = one core)
        return (p.cpu_s - cpu0.get(p.name, 0.0)) / wall

    per = []
    for v in vs:
        s = results.get(v.cfg.name, {}).get("summary") or {}
        expected = s.get("duration_s", 0.0) * v.cfg.camera.fps
        per.append(
            {
                "mav": v.mav_id,
                "role": v.role,
                "frames": s.get("frames"),
                "expected_frames": round(expected),
                "dropped_frames": s.get("dropped_frames"),
                "camera_fps": s.get("camera_fps"),
                "setpoint_rate_hz": s.get("setpoint_rate_hz"),
                "latency_ms_median": s.get("latency_ms_median"),
                "final_mode": s.get("final_mode"),
                "returncode": results.get(v.cfg.name, {}).get("returncode"),
                "cpu_cores": round(cpu_share(run.onboards[v.cfg.name]), 3),
                # CPU per frame received (the loop also runs odometry steps between frames)
                "cpu_ms_per_frame": round(
                    1e3 * cpu_share(run.onboards[v.cfg.name]) * wall / max(s.get("frames") or 0, 1),
                    3,
                ),
            }
        )
    frames = sum(p["frames"] or 0 for p in per)
    expected = sum(p["expected_frames"] for p in per)
    dropped = sum(p["dropped_frames"] or 0 for p in per)
    rt = (s1 - s0) / max(w1 - w0, 1e-9) / speed
    cams = sim_camera_stats(Path(run.run_dir) / "sim" / "sim.log")
    render = None
    if cams:
        # the render workers are the simulator's children: their CPU is not in sim_cpu_cores
        render = {
            "cpu_ms_per_frame": round(cams.get("render_cpu_ms_per_frame", 0.0), 3),
            "cpu_cores": round(cams.get("render_cpu_s", 0.0) / wall, 3),
            "workers": cams.get("render_workers"),
            "frames_rendered": cams.get("frames_rendered"),
            "frames_skipped": cams.get("frames_skipped"),
            "skipped_at_s": cams.get("skipped_at_s"),  # simulated exposure times (first 1000)
            "client_drops": cams.get("client_drops"),
            "sim_time_ready_s": run.sim_time_ready,
            "frames_skipped_in_flight": skipped_in_flight(cams, run.sim_time_ready),
        }
    return {
        "case": f"{n} onboard processes + gcs sim ({layout}, {board}, speed {speed:g})",
        "processes": n,
        "duration_s": duration_s,
        "sim_real_time_factor": rt,
        "sim_cpu_cores": round(cpu_share(run.sim), 3) if run.sim else None,
        "onboard_cpu_cores_total": round(sum(p["cpu_cores"] for p in per), 3),
        "sim_render": render,
        "load_average_1min": os.getloadavg()[0],
        "frames": frames,
        "expected_frames": expected,
        "frames_missed": max(0, expected - frames) + dropped,
        "dropped_frames": dropped,
        "vehicles": per,
        "run_dir": str(run.run_dir),
        "ok": bool(
            rt >= 0.98
            and frames >= 0.98 * expected
            and dropped <= 0.01 * expected
            and (render is None or render["frames_skipped_in_flight"] == 0)
        ),
    }


def skipped_in_flight(cams: dict[str, Any], t_ready: float | None) -> int | None:
    """Exposures the render pool skipped once every onboard process was ready (simulated time
    ``t_ready`` [s]); the ones before are the processes' start-up (ten interpreters importing
    at once on two cores), not the real-time operation the benchmark is about.  ``None`` when
    it cannot be told (no ready time, or more skips than ``skipped_at_s`` lists and its last
    one before ``t_ready``)."""
    times = cams.get("skipped_at_s") or []
    total = int(cams.get("frames_skipped") or 0)
    if t_ready is None:
        return None if total else 0
    after = sum(1 for t in times if t >= t_ready)
    if total > len(times):  # the unlisted ones came after the listed ones
        return after + total - len(times) if times and times[-1] >= t_ready else None
    return after
