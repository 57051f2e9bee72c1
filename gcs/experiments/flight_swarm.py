"""Swarm flights in the simulator: tangible FSS and PSO coverage missions.
Frames and conventions: :mod:`gcs.experiments.flights`.
"""

from __future__ import annotations

import contextlib
import json
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcs.errors import UsageError
from gcs.experiments.flights import (
    COMPID_ONBOARD,
    PATTERN_BASE_ID,
    YAW_SLEW_RAD_S,
    FieldTap,
    OdometryTap,
    flight_metrics,
    interval_mask,
    launch_stack,
    set_position_target,
    truth_on_grid,
    visibility_figures,
    wait_sim,
    wrap_pi,
    write_csv,
    write_run_report,
)
from gcs.experiments.launch import free_port


@dataclass
class SwarmFlightOptions:
    """Options of the FSS and coverage flights (see :class:`FormationFlightOptions`)."""

    speed: float = 1.0
    runs_root: Path = Path("runs")
    settle_s: float = 4.0
    hold_end_s: float = 2.0
    report: bool = True
    ready_timeout_s: float = 180.0
    camera_fps: float | None = None
    iterations: int | None = None  # FSS: override the scenario's iteration budget
    arrive_tol_m: float = 0.12  # a move ends when every vehicle is this close to its target
    move_v_m_s: float = 0.6  # speed of the streamed straight moves [m/s]
    move_extra_s: float = 6.0  # a move's timeout beyond its planned duration [s]
    # FSS cost (13): "sensor" = the vehicles' field sensors (NAMED_VALUE_FLOAT FIELD from gcs
    # sim); "ground" = computed on the ground from the transmitters at the reported positions
    # (fallback for vehicles without such a sensor, e.g. a real deployment with virtual ones)
    field_source: str = "sensor"
    field_timeout_s: float = 2.0  # [s] of sim time to wait for a fresh sample per vehicle
    # FSS: correct the odometry drift from the neighbours' patterns seen by the cameras
    # (VisionTap + SwarmPilot.anchor, docs/PLANNERS.md "Visual anchor"); False = odometry only
    visual_anchor: bool = True
    # FSS neighbours in camera view (docs/PLANNERS.md "Flights in the simulator"):
    # "view" = yaw set-points from constraints.view_yaws along each move (turn first, one yaw per
    # move where one keeps the neighbours in view); "centroid" = face the neighbours'
    # centroid in the target configuration and hold it during the move (no view check)
    yaw_mode: str = "view"
    view_margin_deg: float = 10.0  # a yaw keeping every neighbour this far inside the FOV is
    #                                 good enough: among those the smallest turn
    yaw_rate_share: float = 0.6  # a tracked yaw profile turns at most at this share of 45 deg/s
    yaw_extra_max_s: float = 10.0  # ... lengthening a move by at most this [s]
    # a tracked profile turns at most this far per move [deg] (180 deg with up to 10 s more per
    # move keeps more neighbours in view with the larger FSS steps than 90 deg / 6 s)
    yaw_track_max_deg: float = 180.0
    turn_min_s: float = 0.05  # turns shorter than this happen during the move [s]
    turn_settle_s: float = 0.3  # wait after a turn before moving [s]
    # the planner's feasibility check sees the cameras narrowed by this per side [deg] (relative
    # position and yaw errors of the flight; the planner adds 1 deg in its projection); None:
    # the planner gets no cameras (the FOV is not checked)
    plan_fov_margin_deg: float | None = 3.0
    # ... and requires the links possible at intermediate points of the moves
    # (TangibleParams.path_links: a pair crossing in height beyond the vertical FOV mid-move)
    plan_path_links: bool = True


def truth_now(run: Any, sysids: list[int]) -> np.ndarray:
    """The latest true positions (n, 3) NED from the tail of the simulator's truth log."""
    import os

    with run.truth_path.open("rb") as f:
        f.seek(0, os.SEEK_END)
        f.seek(max(0, f.tell() - 16384))
        lines = f.read().decode(errors="replace").split("\n")[1:-1]
    last: dict[int, np.ndarray] = {}
    for line in lines:
        parts = line.split(",")
        with contextlib.suppress(ValueError, IndexError):
            last[int(parts[1])] = np.array([float(parts[2]), float(parts[3]), float(parts[4])])
    return np.array([last.get(s, np.full(3, np.nan)) for s in sysids])


class VisionTap:
    """The neighbours' patterns each vehicle's camera sees, as the ground receives them
    (FSS visual anchor, docs/PLANNERS.md): ``LANDING_TARGET`` of the onboard component 191
    (pattern ID, centre in the observer's body FRD [m], one per used detection) rotated to NED
    by the observer's latest ``ATTITUDE`` from its autopilot (the IMU attitude that also aligns
    its odometry frame), minus the seen vehicle's pattern offset on its body — i.e. the seen
    vehicle's body origin relative to the observer's, NED [m].  Kept for ``keep_s`` seconds of
    ground (wall) time by a reader thread on a :class:`GroundStation` subscription."""

    def __init__(self, gs: Any, sysids: list[int], pattern_ids: list[int],
                 pattern_offsets_m: np.ndarray, odo: OdometryTap, launch_pts: np.ndarray,
                 keep_s: float = 5.0):  # fmt: skip
        from collections import deque

        self.odo = odo
        self.launch = np.asarray(launch_pts, float)
        self.sysids = list(sysids)
        self.index = {s: k for k, s in enumerate(sysids)}
        self.by_pattern = {int(pid): k for k, pid in enumerate(pattern_ids)}
        self.offsets = np.asarray(pattern_offsets_m, float)
        self.keep_s = keep_s
        self.att: dict[int, tuple[float, float, float]] = {}
        self.obs: Any = deque()
        self.log: list[list[Any]] = []  # every observation: ground time [s], i, j, r NED [m]
        self.count: dict[int, int] = dict.fromkeys(sysids, 0)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._t = threading.Thread(target=self._run, args=(gs,), daemon=True)
        self._t.start()
        self._ready.wait(2.0)

    def _run(self, gs: Any) -> None:
        import queue

        from gcs.geometry import rotation_zyx

        with gs.subscribe(["LANDING_TARGET", "ATTITUDE"], self.sysids) as q:
            self._ready.set()
            while not self._stop.is_set():
                try:
                    t, m = q.get(timeout=0.1)
                except queue.Empty:
                    continue
                s = m.get_srcSystem()
                if m.get_type() == "ATTITUDE":
                    if m.get_srcComponent() != COMPID_ONBOARD:
                        self.att[s] = (m.roll, m.pitch, m.yaw)
                    continue
                j = self.by_pattern.get(int(m.target_num))
                i = self.index.get(s)
                if m.get_srcComponent() != COMPID_ONBOARD or j is None or i is None or i == j:
                    continue
                a = self.att.get(s)
                if a is None:
                    continue
                pi, pj = self.odo.pos.get(s), self.odo.pos.get(self.sysids[j])
                if pi is None or pj is None:
                    continue
                r = rotation_zyx(*a) @ np.array([m.x, m.y, m.z]) - self.offsets[j]
                # camera minus odometry (launch point + odometry, no correction) at this time
                disc = r - ((pj + self.launch[j]) - (pi + self.launch[i]))
                with self._lock:
                    self.obs.append((t, i, j, disc))
                    self.log.append([t, i, j, *r, *disc])
                    self.count[s] += 1
                    while self.obs and self.obs[0][0] < t - self.keep_s:
                        self.obs.popleft()

    def recent(self, window_s: float, min_samples: int = 3) -> list[tuple[int, int, np.ndarray]]:
        """Per observed pair (i, j) the median over the last ``window_s`` seconds of the
        camera's relative position minus the odometry's (launch point + odometry of both, no
        correction, at the time the detection arrived) [m] — a difference that changes only
        with the drift, so moving vehicles do not bias it (pairs with at least
        ``min_samples`` detections)."""
        now = time.monotonic()
        with self._lock:
            rows = [(i, j, r) for t, i, j, r in self.obs if t >= now - window_s]
        pairs: dict[tuple[int, int], list[np.ndarray]] = {}
        for i, j, r in rows:
            pairs.setdefault((i, j), []).append(r)
        return [(i, j, np.median(np.array(v), axis=0)) for (i, j), v in sorted(pairs.items())
                if len(v) >= min_samples]  # fmt: skip

    def close(self) -> None:
        self._stop.set()
        self._t.join(1.0)


class SwarmPilot:
    """Flies a swarm on odometry position set-points from the ground: synchronised straight
    moves streamed at 10 Hz (each vehicle's reference moves at ``move_v_m_s``, all arriving
    together) with the eq. (9) lag compensation, and the paper's two-level feasibility check
    during the move: a look-ahead (reported position + velocity x ``horizon_s``) against the
    inner safety zone and the hard range limit stops the whole swarm where it is (hold), and
    at the end the soft limits must hold, else the swarm flies back to where it started.
    With ``vision`` (a :class:`VisionTap`, the FSS flight) the reported positions and the
    set-points carry the visual anchor's corrections (:meth:`anchor`; docs/PLANNERS.md); with
    ``preview`` the lag compensation leads along the path instead of by velocity."""

    def __init__(self, run: Any, gs: Any, odo: OdometryTap, sysids: list[int],
                 launch_pts: np.ndarray, lag: np.ndarray, opt: SwarmFlightOptions,
                 speed: float):  # fmt: skip
        self.run, self.gs, self.odo, self.sysids = run, gs, odo, sysids
        self.launch = launch_pts
        self.lag = lag
        self.opt = opt
        self.speed = max(speed, 1e-3)
        self.log: list[list[Any]] = []
        self.stops = 0
        self.returns = 0
        self.yaw: np.ndarray | None = None  # the last yaw set-points sent [rad] (None: none)
        self.yaw0 = np.zeros(len(sysids))  # the launch yaws [rad] (before any set-point)
        # cameras for the yaw set-points that keep the neighbours in view (view_profile);
        # None: face the neighbours' centroid in the target configuration
        self.view_sensors: Any = None
        self.views: list[Any] = []  # every move's ViewYaws (diagnosis)
        # FSS visual anchor (docs/PLANNERS.md): corrections of each vehicle's odometry from
        # the relative positions its neighbours' cameras measure; off (zero) without ``vision``
        self.offset = np.zeros((len(sysids), 3))
        self.vision: VisionTap | None = None
        self.anchor_window_s = 2.0  # [s] of ground time of detections per anchor step
        self.anchor_max_step_m = 0.25  # larger corrections are clipped (one bad detection)
        self.anchors: list[list[Any]] = []
        self.anchor_calls = 0
        self.moves: list[list[Any]] = []  # sim t start/end [s], checked, stopped, returned
        # lag compensation of move(): False = reference + lag x its velocity (first order; on a
        # short min-jerk move it runs up to twice the move beyond the target and back),
        # True = the reference lag seconds ahead on the path (stays on the straight segment
        # between start and target, which the feasibility check assumes; the FSS flight)
        self.preview = False

    def reported(self) -> np.ndarray:
        """World NED positions [m]: launch point + odometry + the visual-anchor correction."""
        p = np.array([self.odo.pos.get(s, np.full(3, np.nan)) for s in self.sysids])
        return p + self.launch + self.offset

    def anchor(self, window_s: float | None = None) -> int:
        """One visual-anchor step (docs/PLANNERS.md): the neighbours' relative positions
        measured by the cameras over the last ``window_s`` (default ``anchor_window_s``)
        seconds of simulated time correct the vehicles'
        odometry (:func:`gcs.planners.fss.relative_anchor_offsets`, minimum norm, so the
        swarm's mean stays on odometry); -> the number of observed pairs used."""
        from gcs.planners.fss import relative_anchor_offsets

        if self.vision is None:
            return 0
        self.anchor_calls += 1
        w = self.anchor_window_s if window_s is None else window_s
        disc = self.vision.recent(max(0.3, w / self.speed))
        if not disc:
            return 0
        raw = self.reported() - self.offset
        obs = [(i, j, raw[j] - raw[i] + dd) for i, j, dd in disc]
        d = relative_anchor_offsets(raw + self.offset, obs)
        norm = np.linalg.norm(d, axis=1, keepdims=True)
        d = d * np.minimum(1.0, self.anchor_max_step_m / np.maximum(norm, 1e-12))
        self.offset += d
        now = self.run.sim_time() or 0.0
        self.anchors.append([now, time.monotonic(), len(obs), *d[:, :2].reshape(-1),
                             *self.offset[:, :2].reshape(-1)])  # fmt: skip
        return len(obs)

    def velocities(self) -> np.ndarray:
        return np.array([self.odo.vel.get(s, np.zeros(3)) for s in self.sysids])

    def send(self, p_world: np.ndarray, yaw: np.ndarray | None = None) -> None:
        """Position set-points (n, 3) world NED [m], with yaws (n,) [rad] if given."""
        for k, s in enumerate(self.sysids):
            y = None if yaw is None else float(yaw[k])
            set_position_target(self.gs, s, p_world[k] - self.launch[k] - self.offset[k], y)
        if yaw is not None:
            self.yaw = np.asarray(yaw, float).copy()

    def _face(self, p: np.ndarray) -> np.ndarray:
        from gcs.planners.fss import face_neighbours_yaw

        prev = self.yaw if self.yaw is not None else np.zeros(len(p))
        y = face_neighbours_yaw(p, prev)
        return prev + wrap_pi(y - prev)

    def _tick(self, t_next: float) -> float:
        return wait_sim(self.run, t_next)

    def view_profile(self, start: np.ndarray, targets: np.ndarray,
                     samples: int = 11) -> tuple[np.ndarray, float]:  # fmt: skip
        """Yaw set-points (S, n) [rad] along the straight synchronised move start -> targets
        (S path samples, s = 0 … 1) that keep the neighbours in the cameras' view
        (:func:`gcs.planners.constraints.view_yaws` with ``view_sensors``, from the last yaw
        set-points) and the shortest move duration [s] at which the vehicles can follow them
        (peak yaw rate of the min-jerk profile, 1.875 x rate / T, at most ``yaw_rate_share`` of
        the onboard slew limit)."""
        from gcs.planners import constraints as C

        yaw_now = self.yaw if self.yaw is not None else self.yaw0
        s = np.linspace(0.0, 1.0, samples)[:, None, None]
        vy = C.view_yaws(start[None] + s * (targets - start)[None], yaw_now, self.view_sensors,
                         cap_rad=math.radians(self.opt.view_margin_deg),
                         max_track_rad=math.radians(self.opt.yaw_track_max_deg))  # fmt: skip
        self.views.append(vy)
        rate = C.profile_rate(vy.profile) if vy.tracked.any() else 0.0
        return vy.profile, 1.875 * rate / (self.opt.yaw_rate_share * YAW_SLEW_RAD_S)

    def move(self, targets: np.ndarray, limits: Any, horizon_s: float = 0.6,
             check: bool = True, face: bool = False) -> tuple[np.ndarray, bool, bool]:  # fmt: skip
        """Fly to targets (n, 3) world NED -> (reported end positions, stopped, returned).
        ``face``: each vehicle first turns, hovering where it is, to the yaw of
        :meth:`view_profile` at the start (the turn the short way, kept in view by
        ``view_yaws``; waits the turn at the onboard slew rate ``YAW_SLEW_RAD_S``), then moves
        with the profile's yaw at the same path point as its position set-point — one yaw for
        the whole move unless no single yaw keeps its neighbours in view (the move then lasts
        long enough for the turns).  Without ``view_sensors`` (no cameras given):
        face the neighbours' centroid in the *target* configuration
        (gcs.planners.fss.face_neighbours_yaw) and hold it.  Without ``face`` no yaw is sent.
        Before the move and every 0.5 s during it the visual anchor runs (if ``vision``)."""
        from gcs.planners import constraints as C

        self.anchor()
        start = self.reported()
        n = len(start)
        dist = np.linalg.norm(targets - start, axis=1).max()
        T = max(dist / self.opt.move_v_m_s, 0.5)
        t0 = self.run.sim_time() or 0.0
        t_turn = t0
        dt = 0.1
        stopped = False
        k = 0
        hold: np.ndarray | None = None
        od = C.off_diagonal(n)
        yaw_cmd = None
        profile = None
        if face:
            prev = self.yaw if self.yaw is not None else self.yaw0
            if self.view_sensors is not None:
                profile, T_yaw = self.view_profile(start, targets)
                T = max(T, min(T_yaw, T + self.opt.yaw_extra_max_s))
                yaw_cmd = profile[0]
            else:
                yaw_cmd = self._face(targets)
            turn_s = float(np.abs(wrap_pi(yaw_cmd - prev)).max()) / YAW_SLEW_RAD_S
            if turn_s > self.opt.turn_min_s:  # smaller turns happen during the move
                while (now := self._tick(t0 + k * dt)) < t0 + turn_s + self.opt.turn_settle_s:
                    k += 1
                    self.send(start, yaw_cmd)
                t0, k = now, 0
        while True:
            now = self._tick(t0 + k * dt)
            k += 1
            if self.vision is not None and k % 5 == 0:  # every 0.5 s during the move
                self.anchor(self.anchor_window_s / 2)
            tau = min((now - t0) / T, 1.0)
            s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5  # min-jerk profile
            ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / T if tau < 1 else 0.0
            ref = start + s * (targets - start)
            vref = ds * (targets - start)
            rp, rv = self.reported(), self.velocities()
            if check and hold is None and n > 1:
                pred = rp + rv * horizon_s
                d = C.pairwise_distances(pred)[od]
                far = limits.topology == "all" and d.max() > limits.range_hard_m
                if d.min() < limits.safety_inner_m or far:
                    hold, stopped = rp.copy(), True
                    self.stops += 1
            if hold is not None:
                self.send(hold, yaw_cmd)
            elif self.preview:  # the path point lag seconds ahead: never beyond the target
                tl = np.minimum((now - t0 + self.lag) / T, 1.0)[:, None]
                sl = 10 * tl**3 - 15 * tl**4 + 6 * tl**5
                if profile is not None:
                    yaw_cmd = _profile_at(profile, sl[:, 0])
                self.send(start + sl * (targets - start), yaw_cmd)
            else:
                if profile is not None:
                    yaw_cmd = _profile_at(profile, np.full(n, s))
                self.send(ref + self.lag[:, None] * vref, yaw_cmd)
            self.log.append([now, *rp.reshape(-1), *ref.reshape(-1)])
            goal = hold if hold is not None else targets
            if tau >= 1 and np.linalg.norm(rp - goal, axis=1).max() < self.opt.arrive_tol_m:
                break
            if now - t0 > T + self.opt.move_extra_s:
                break
        end = self.reported()
        self.moves.append([t0, now, int(check), int(stopped), 0, t_turn])
        returned = False
        if check and n > 1:
            rep = C.check(end, np.zeros(n), limits, None)
            if not (bool(rep.inner_zone) and bool(rep.outer_zone) and bool(rep.range_soft)):
                returned = True
                self.returns += 1
                self.moves[-1][4] = 1
                end, _, _ = self.move(start, limits, horizon_s, check=False, face=face)
        return end, stopped, returned


def _narrowed(sensors: Any, margin_rad: float) -> Any:
    """The sensors with every camera's field of view narrowed by ``margin_rad`` per side."""
    from gcs.planners import constraints as C

    return C.SwarmSensors(tuple(
        tuple(C.Camera(c.R_body_cam, max(c.fov_h_rad - 2 * margin_rad, 1e-3),
                       max(c.fov_v_rad - 2 * margin_rad, 1e-3)) for c in cams)
        for cams in sensors.cameras))  # fmt: skip


def _profile_at(profile: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Yaws (n,) of a yaw profile (S, n) sampled at path parameters 0 … 1, at each vehicle's
    path parameter s (n,) (linear interpolation)."""
    grid = np.linspace(0.0, 1.0, len(profile))
    return np.array([np.interp(s[i], grid, profile[:, i]) for i in range(profile.shape[1])])


def _swarm_launch(cfg: Any, opt: SwarmFlightOptions,
                  pattern_facing: str | None = None) -> tuple[list[Any], np.ndarray]:  # fmt: skip
    """Vehicles of a swarm mission: launched below their initial positions, taking off to
    their altitude, hovering on odometry; pattern 10 + k each (facing ``pattern_facing`` on
    the body if given, else the vehicle config's)."""
    from gcs.experiments.launch import VehicleLaunch

    out = []
    p0 = np.array([v.initial_position_m for v in cfg.vehicles], float)
    for k, (sv, v) in enumerate(zip(cfg.vehicles, cfg.resolved_vehicles, strict=True)):
        h = float(-sv.initial_position_m[2])
        if h <= 0.2:
            raise UsageError(f"{cfg.source_file}: vehicles[{k}].initial_position_m: down must be "
                             "negative (the flight altitude) for a swarm mission")  # fmt: skip
        pat: dict[str, Any] = {"id": PATTERN_BASE_ID + k + 1}
        if pattern_facing is not None:
            pat["facing"] = pattern_facing
        upd: dict[str, Any] = {
            "pattern": v.pattern.model_copy(update=pat),
            "onboard": v.onboard.model_copy(update={"takeoff_height_m": h}),
        }
        if opt.camera_fps:
            upd["camera"] = v.camera.model_copy(update={"fps": opt.camera_fps})
        vc = v.model_copy(update=upd)
        out.append(VehicleLaunch(vc, (float(p0[k, 0]), float(p0[k, 1]), 0.0),
                                 target=f"hover@0,0,{-h:g}", role=sv.role or f"fish {k + 1}",
                                 initial_yaw_deg=sv.initial_yaw_deg))  # fmt: skip
    return out, p0


def _swarm_spec(name: str, cfg: Any, vls: list[Any], port: int, opt: SwarmFlightOptions,
                autopilot_to_ground: bool = False,
                world: dict[str, Any] | None = None, clock: str = "wall") -> Any:  # fmt: skip
    from gcs.experiments.launch import LaunchSpec

    if world is None:
        world = cfg.world.model_dump(mode="json", exclude_none=True)
    return LaunchSpec(
        name=name, vehicles=vls, world=world,
        speed=opt.speed, duration_s=None, seed=cfg.seed, runs_root=opt.runs_root,
        ground_url=f"udpout:127.0.0.1:{port}", sim_gcs_port=port if autopilot_to_ground else 0,
        ready_timeout_s=opt.ready_timeout_s, clock=clock,
    )  # fmt: skip


@dataclass
class _FlownFss:
    """Adapter of a flown tangible FSS for
    :func:`gcs.experiments.planner_output.write_comparison`."""

    min_per_iteration: np.ndarray
    best_per_iteration: np.ndarray
    trajectory: np.ndarray
    label: str = "tangible FSS flown in gcs sim (truth)"
    path_title: str = "flown paths, simulator truth (start ^, end o)"


def fly_fss_mission(scenario: str | Path, opt: SwarmFlightOptions | None = None) -> dict[str, Any]:
    """``gcs mission run fss``: the tangible FSS (gcs.planners.fss.tangible_fss) with the
    vehicles of ``gcs sim``: the rules and the feasibility check run on the ground from the
    reported positions — odometry corrected by the visual anchor (``opt.visual_anchor``,
    :class:`VisionTap`, :meth:`SwarmPilot.anchor`: the neighbours' relative positions from the
    cameras) — each move is flown by :class:`SwarmPilot`; the cost (13) is
    what each vehicle's field sensor measured at its true position after the move
    (``NAMED_VALUE_FLOAT "FIELD"`` from ``gcs sim``, the first sample taken after the move
    ended, read by :class:`FieldTap`; the scenario's transmitters and noise are given to the
    simulator as ``[world.field_sensor]``).  ``opt.field_source = "ground"`` is the explicit
    fallback for vehicles without such a sensor: (13) computed on the ground at the reported
    position with the scenario's noise.  Fig. 26 from the
    flight: the lowest true cost (13) at the vehicles' true positions per iteration, against
    the basic FSS on the same map and start (``fss_cost_progress.csv`` / ``.png`` in the run
    directory).  ``face_neighbours`` (the scenario's, default on): every fish yaws towards its
    neighbours' centroid in the move's target configuration (as the planner intends), turning
    while hovering before the move and holding that yaw during it; the patterns face forward
    so the neighbours' cameras see them."""
    from dataclasses import replace

    from gcs.config import load_scenario
    from gcs.experiments import planner_output
    from gcs.experiments.launch import read_truth
    from gcs.fields import field_sensor_setup
    from gcs.planner_params import FssScenarioParams
    from gcs.planners import fss, runner
    from gcs.planners.model import State

    opt = opt or SwarmFlightOptions()
    if opt.field_source not in ("sensor", "ground"):
        raise UsageError(f"field source {opt.field_source!r}: must be 'sensor' or 'ground'")
    cfg = load_scenario(scenario)
    prm: FssScenarioParams = runner._need(cfg, "fss")
    fieldf, timing = field_sensor_setup(cfg)
    if fieldf is None:
        raise UsageError(f"{cfg.source_file}: world.field_sensor: disabled or no transmitters")
    iters = opt.iterations or prm.iterations
    tp = fss.TangibleParams(
        fss=fss.FssParams(
            n_fish=len(cfg.vehicles), iterations=iters, step_ind_init=prm.step_ind_init,
            step_ind_final=prm.step_ind_final, step_vol_init=prm.step_vol_init,
            step_vol_final=prm.step_vol_final, w_scale=prm.w_scale, w_min=prm.w_min,
            stall_window=prm.stall_window, stall_rel_tol=prm.stall_rel_tol,
            stall_weight_tol=prm.stall_weight_tol, stall_min_iterations=prm.stall_min_iterations,
        ),
        lo_m=prm.box_min_m, hi_m=prm.box_max_m, dt_s=prm.motion.dt_s, rel_noise=prm.rel_noise,
        face_neighbours=prm.face_neighbours,
        path_links=opt.plan_fov_margin_deg is not None and opt.plan_path_links,
    )  # fmt: skip
    face = tp.face_neighbours
    limits = runner.limits_of(prm.localization)
    n = len(cfg.vehicles)
    sensors = runner.sensors_of(cfg, prm.localization, n)
    mav = runner.mav_of(cfg, prm.motion.v_max_m_s, prm.motion.a_max_m_s2)
    if opt.yaw_mode not in ("view", "centroid"):
        raise UsageError(f"yaw mode {opt.yaw_mode!r}: must be 'view' or 'centroid'")
    # the planner's feasibility check (soft limits incl. the links through the cameras, the
    # projection's FOV constraint) with the cameras narrowed for the flight's errors
    plan_sensors = (
        None if opt.plan_fov_margin_deg is None
        else _narrowed(sensors, math.radians(opt.plan_fov_margin_deg))
    )  # fmt: skip
    # the fish face their neighbours (face_neighbours), so their patterns face forward: each
    # camera then sees the neighbours' patterns from their front (the visual anchor)
    vls, p0 = _swarm_launch(cfg, opt, "forward" if face else None)
    sysids = [v.config.sysid for v in vls]
    launch_pts = np.array([v.initial_position_m for v in vls])
    lag = np.array([v.config.controller.kd / v.config.controller.kp for v in vls])
    yaw = np.array([math.radians(sv.initial_yaw_deg) for sv in cfg.vehicles])
    pat_ids = [v.config.pattern.id for v in vls]
    pat_off = np.array([v.config.pattern.position_m for v in vls], float)
    port = free_port()
    # the simulator gets the transmitters (its scenario has no planner section): every
    # autopilot's field sensor, sent to the ground port with the rest of its telemetry
    world = cfg.world.model_dump(mode="json", exclude_none=True)
    world["field_sensor"] = {
        **timing, "enabled": opt.field_source == "sensor",
        "transmitters": [{"position_m": list(t.position_m), "power": t.power}
                         for t in fieldf.transmitters],
        "noise_rel": fieldf.noise_rel, "noise_abs": fieldf.noise_abs,
    }  # fmt: skip
    use_sensor = opt.field_source == "sensor"
    spec = _swarm_spec(f"fss-{cfg.name}", cfg, vls, port, opt, autopilot_to_ground=use_sensor,
                       world=world)  # fmt: skip
    rng = np.random.default_rng(cfg.seed)
    meas_log: list[list[Any]] = []
    t_wall = time.monotonic()
    with launch_stack(spec, sysids, port) as (run, gs, odo):
        startup_s = time.monotonic() - t_wall
        tap = FieldTap(gs, sysids) if use_sensor else None
        vis = (
            VisionTap(gs, sysids, pat_ids, pat_off, odo, launch_pts) if opt.visual_anchor else None
        )
        pilot = SwarmPilot(run, gs, odo, sysids, launch_pts, lag, opt, opt.speed)
        pilot.yaw0 = yaw.copy()
        if opt.yaw_mode == "view":
            pilot.view_sensors = sensors
        t_start = wait_sim(run, (run.sim_time() or 0.0) + opt.settle_s, 60.0 / max(opt.speed, 0.1))
        start, _, _ = pilot.move(p0, limits, check=False, face=face)  # onto the exact start
        pilot.vision = vis  # anchored from the first FSS move on
        pilot.preview = True
        t_iter0 = run.sim_time() or 0.0  # the FSS iterations (the mission) start here

        def mover(st: Any, tgt: np.ndarray, ytgt: np.ndarray) -> Any:
            before = pilot.log.__len__()
            end, stopped, returned = pilot.move(tgt, limits, face=face)
            tr = np.array([r[1 : 1 + 3 * n] for r in pilot.log[before:]]).reshape(-1, n, 3)
            d = np.array([np.linalg.norm(a[:, None] - a[None], axis=-1)[~np.eye(n, dtype=bool)]
                          for a in tr]) if len(tr) else np.full((1, 1), np.nan)  # fmt: skip
            return fss.MoveResult(
                State.hover(end, pilot.yaw if pilot.yaw is not None else yaw), stopped, returned, float(np.nanmin(d)), float(np.nanmax(d)),
                int((d.min(1) < limits.safety_inner_m).sum()),
                int((d.max(1) > limits.range_hard_m).sum()) if limits.topology == "all" else 0,
                tr if len(tr) else end[None],
            )  # fmt: skip

        def measure(p: np.ndarray) -> np.ndarray:
            now = run.sim_time() or 0.0
            if tap is None:  # fallback: (13) at the reported positions, computed here
                f = fieldf.measure(p, rng)
                t_meas = np.full(n, now)
            else:  # the vehicles' sensors: the first sample after the move ended
                got = tap.wait_after(sysids, now, run, opt.field_timeout_s,
                                     opt.ready_timeout_s)  # fmt: skip
                f = np.array([got[s][1] for s in sysids])
                t_meas = np.array([got[s][0] for s in sysids])
            meas_log.append([now, *p.reshape(-1), *f, *t_meas])
            return f

        def true_cost(_p: np.ndarray) -> np.ndarray:
            return fieldf.true_value(truth_now(run, sysids))

        res = fss.tangible_fss(fieldf, start, limits, tp, mav, sensors=plan_sensors,
                               rng=rng, yaw0=pilot.yaw if pilot.yaw is not None else yaw,
                               mover=mover, measure=measure, true_cost=true_cost)  # fmt: skip
        t_iter1 = run.sim_time() or 0.0
        t_end = wait_sim(run, (run.sim_time() or 0.0) + opt.hold_end_s)
        field_samples = dict(tap.count) if tap is not None else {}
        if tap is not None:
            tap.close()
        vision_samples = dict(vis.count) if vis is not None else {}
        if vis is not None:
            vis.close()
    run_dir = run.run_dir
    basic = fss.basic_fss_on_field(fieldf, start, runner.basic_params(replace(tp)),
                                   np.random.default_rng(cfg.seed))  # fmt: skip
    truth = read_truth(run.truth_path)
    tg, P, Y = truth_on_grid(truth, sysids, t_start, t_end)
    met = flight_metrics(P, Y, limits, sensors, [], 2 * mav.radius_m)
    vis_fig = _fss_visibility(tg, P, Y, limits, sensors, t_iter0, t_iter1, pilot.moves,
                              [max(r[-n:]) for r in meas_log])  # fmt: skip
    files = planner_output.write_comparison(str(run_dir), _FlownFss(res.min_per_iteration,
                                 res.best_per_iteration, P), basic)  # fmt: skip
    write_csv(run_dir / "fss_measurements.csv",
               ["sim_time_s", *[f"reported_{s}_{a}" for s in sysids for a in "ned"],
                *[f"cost_{s}" for s in sysids], *[f"measured_at_{s}_s" for s in sysids]],
               meas_log)  # fmt: skip
    write_csv(run_dir / "fss_anchor.csv",
               ["sim_time_s", "ground_time_s", "pairs",
                *[f"step_{s}_{a}_m" for s in sysids for a in "ne"],
                *[f"offset_{s}_{a}_m" for s in sysids for a in "ne"]], pilot.anchors)  # fmt: skip
    write_csv(run_dir / "pilot.csv",
               ["sim_time_s", *[f"reported_{s}_{a}" for s in sysids for a in "ned"],
                *[f"reference_{s}_{a}" for s in sysids for a in "ned"]], pilot.log)  # fmt: skip
    write_csv(run_dir / "fss_moves.csv", ["start_s", "end_s", "checked", "stopped",
              "returned", "turn_start_s"], pilot.moves)  # fmt: skip
    if vis is not None:
        write_csv(run_dir / "fss_vision.csv", ["ground_time_s", "observer", "seen", "rel_n_m",
                  "rel_e_m", "rel_d_m", "minus_odometry_n_m", "minus_odometry_e_m",
                  "minus_odometry_d_m"], vis.log)  # fmt: skip
    steps = np.array([r[3 : 3 + 2 * n] for r in pilot.anchors]).reshape(-1, n, 2)
    basic_same = float(basic.best_per_iteration[max(res.iterations, 1) - 1])
    out: dict[str, Any] = {
        "mission": "fss",
        "scenario": cfg.name,
        "run_dir": str(run_dir),
        "speed": opt.speed,
        "startup_wall_s": startup_s,
        "flight_wall_s": time.monotonic() - t_wall - startup_s,
        "iterations": res.iterations,
        "stop_reason": res.stop_reason,
        "best_cost": res.best_f,
        "best_position_m": res.best_x,
        "basic_best_cost_same_iterations": basic_same,
        "tangible_over_basic": res.best_f / basic_same if basic_same > 0 else None,
        "cost_per_iteration": res.min_per_iteration,
        "basic_cost_per_iteration": basic.min_per_iteration[: res.iterations],
        **met,
        **vis_fig,
        "constraint_violations": met["inner_zone_violations"] + met["hard_range_violations"],
        "yaw_mode": opt.yaw_mode if face else None,
        "plan_fov_margin_deg": opt.plan_fov_margin_deg,
        "tracked_yaw_moves": int(sum(bool(v.tracked.any()) for v in pilot.views)),
        "stops": pilot.stops,
        "returns": pilot.returns,
        "visual_anchor": opt.visual_anchor,
        "anchor_steps": len(pilot.anchors),
        "anchor_calls": pilot.anchor_calls,
        "anchor_step_median_m": float(np.median(np.linalg.norm(steps, axis=-1)))
        if len(steps)
        else None,
        "anchor_offset_final_m": pilot.offset[:, :2],
        "vision_samples": vision_samples,
        "crashed": [s for s in sysids if truth[s]["crashed"]],
        "files": files,
        "field_source": opt.field_source,
        "field_samples": field_samples,
        "measurement": (
            "cost (13) measured by each vehicle's field sensor in gcs sim at its true position "
            "(NAMED_VALUE_FLOAT FIELD, first sample after each move)"
            if use_sensor
            else "cost (13) computed on the ground from the virtual transmitters at the "
            "reported (odometry) positions with the scenario's noise (--field-source ground)"
        ),
    }
    if opt.report:
        out["report"] = write_run_report(run_dir)
    (run_dir / "flight.json").write_text(json.dumps(out, indent=2, default=_jsonable) + "\n")
    return out


def _fss_visibility(t: np.ndarray, P: np.ndarray, Y: np.ndarray, limits: Any, sensors: Any,
                    t_iter0: float, t_iter1: float, moves: list[list[Any]],
                    instants: list[float]) -> dict[str, Any]:  # fmt: skip
    """The FSS flight's visibility figures (docs/PLANNERS.md "Flights in the simulator"):
    ``visibility_fraction`` over the FSS iterations — from the end of the move onto the start
    configuration (take-off and that move excluded) to the last measurement —,
    ``visibility_fraction_flight`` over the whole measured flight (from ``settle_s`` after the
    vehicles were ready to the end of the hold), and the iterations split into
    ``visibility_moves`` (the moves, pilot.moves start..end), ``visibility_turns`` (turning on
    the spot before a move) and ``visibility_hover`` (the rest: measuring, planning),
    ``visibility_positioning`` (before the iterations), ``visibility_at_measurements``."""
    it = (t >= t_iter0) & (t <= t_iter1)
    fss_moves = [m for m in moves if m[0] >= t_iter0 - 1e-6]
    mv = interval_mask(t, [(m[0], m[1]) for m in fss_moves]) & it
    tu = interval_mask(t, [(m[5], m[0] - 1e-6) for m in fss_moves if m[0] > m[5]]) & it & ~mv
    parts = {"fraction": it, "fraction_flight": np.ones(len(t), dtype=bool), "moves": mv,
             "turns": tu, "hover": it & ~mv & ~tu, "positioning": t < t_iter0}  # fmt: skip
    return visibility_figures(t, P, Y, limits, sensors, parts, np.array(instants), "fraction")


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return str(o)


def fly_coverage_mission(
    scenario: str | Path, opt: SwarmFlightOptions | None = None
) -> dict[str, Any]:
    """``gcs mission run coverage``: plan the PSO coverage (gcs.planners.runner.run_coverage),
    upload each vehicle's mission (the planner JSON of docs/PLANNERS.md, as ``gcs mission
    upload`` does) to its autopilot in ``gcs sim`` and fly it: the synchronised waypoints are
    flown one segment after the other, all vehicles leaving together, by streaming each
    vehicle's planned (replayed) trajectory as odometry position set-points to its companion
    (the onboard process flies position targets; the autopilot stores the mission but the
    companion has the controls).  Figures on the simulator's truth: constraint_violations
    (samples breaking a hard constraint: inner zone, hard range, localization links, the
    Environment Map and altitude band — the map counted per vehicle from its first sample inside
    it, since the scenario's start may lie in the map's margin),
    collisions (< 2 radii), coverage_fraction / best_cost of eq. (14) at the true final
    positions."""
    from gcs.config import load_scenario
    from gcs.experiments.launch import read_truth
    from gcs.links.missions import parse_plan_json
    from gcs.planners import constraints as C
    from gcs.planners import coverage as cv
    from gcs.planners import runner

    opt = opt or SwarmFlightOptions()
    cfg = load_scenario(scenario)
    plan_res = runner.run_coverage(cfg)
    _, cmap, cam, setup, _ = runner.coverage_inputs(cfg)
    mission = plan_res["missions"]
    vls, p0 = _swarm_launch(cfg, opt)
    sysids = [v.config.sysid for v in vls]
    launch_pts = np.array([v.initial_position_m for v in vls])
    lag = np.array([v.config.controller.kd / v.config.controller.kp for v in vls])
    port = free_port()
    # the onboards on the simulated time (--clock sim): with wall clocks a simulator slowed by
    # the machine's load stretches every odometry by the same factor, and the vehicles stop
    # short of the plan or are carried outside the allowed region (docs/PLANNERS.md)
    spec = _swarm_spec(f"coverage-{cfg.name}", cfg, vls, port, opt, autopilot_to_ground=True,
                       clock="sim")  # fmt: skip
    missions = parse_plan_json(json.dumps(mission, default=_jsonable), "coverage plan")
    by_sysid = {m.sysid: m for m in missions}
    uploaded: dict[int, str] = {}
    t_wall = time.monotonic()
    with launch_stack(spec, sysids, port) as (run, gs, odo):
        startup_s = time.monotonic() - t_wall
        for s in sysids:
            try:
                gs.mission_upload(s, by_sysid[s].items)
                uploaded[s] = "ok"
            except Exception as e:  # reported, the flight goes on (the companion flies)
                uploaded[s] = f"failed: {e}"
        pilot = SwarmPilot(run, gs, odo, sysids, launch_pts, lag, opt, opt.speed)
        t_start = wait_sim(run, (run.sim_time() or 0.0) + opt.settle_s, 60.0 / max(opt.speed, 0.1))
        pilot.move(p0, setup.limits, check=False)
        traj = np.array([v["trajectory"]["positions_m"] for v in mission["vehicles"]])  # (n, T, 3)
        dt = float(mission["vehicles"][0]["trajectory"]["dt_s"])
        t_fly = run.sim_time() or 0.0
        vel = np.gradient(traj, dt, axis=1) if traj.shape[1] > 1 else np.zeros_like(traj)
        for k in range(traj.shape[1]):
            wait_sim(run, t_fly + k * dt)
            pilot.send(traj[:, k] + lag[:, None] * vel[:, k])
        pilot.move(traj[:, -1], setup.limits, check=False)  # settle on the distribution
        t_end = wait_sim(run, (run.sim_time() or 0.0) + opt.hold_end_s)
    run_dir = run.run_dir
    truth = read_truth(run.truth_path)
    _, P, _ = truth_on_grid(truth, sysids, t_start, t_end)
    # the flight's part that the plan covers: from the start of the deployment on
    _, Pf, Yf = truth_on_grid(truth, sysids, t_fly, t_end)
    met = flight_metrics(Pf, Yf, setup.limits, setup.sensors, [], 2 * setup.mav.radius_m)
    # the plan's hard test: localization (inner zone, hard range, links) + Environment Map +
    # altitude band; a vehicle launched inside the map's margin (the scenario's start) counts
    # for the map only once it has been in the allowed region
    rep = C.check(Pf, Yf, setup.limits, setup.sensors)
    alt = -Pf[..., 2]
    inside = cmap.allowed_at(Pf) & (alt >= setup.alt_min_m) & (alt <= setup.alt_max_m)
    armed = np.maximum.accumulate(inside, axis=0)
    hard_bad = ~rep.hard_ok() | (armed & ~inside).any(-1)
    final = P[-1]
    cost = float(cv.coverage_cost(final[None], cam, cmap, setup.yaw_rad)[0])
    frac = float(cv.coverage_fraction(final, cam, cmap, setup.yaw_rad))
    out: dict[str, Any] = {
        "mission": "coverage",
        "scenario": cfg.name,
        "run_dir": str(run_dir),
        "speed": opt.speed,
        "startup_wall_s": startup_s,
        "flight_wall_s": time.monotonic() - t_wall - startup_s,
        "plan_s": plan_res["plan_s"],
        "planned_best_cost": plan_res["best_cost"],
        "planned_coverage_fraction": plan_res["coverage_fraction"],
        "best_cost": cost,
        "coverage_fraction": frac,
        "constraint_violations": int(hard_bad.sum()),
        "collisions": met["collisions"],
        **{k: v for k, v in met.items() if k not in ("collisions",)},
        "final_distribution_m": final,
        "planned_distribution_m": traj[:, -1],
        "final_error_m": float(np.linalg.norm(final - traj[:, -1], axis=1).max()),
        "uploaded": uploaded,
        "crashed": [s for s in sysids if truth[s]["crashed"]],
        "deployment_s": traj.shape[1] * dt,
    }
    write_csv(run_dir / "pilot.csv",
               ["sim_time_s", *[f"reported_{s}_{a}" for s in sysids for a in "ned"],
                *[f"reference_{s}_{a}" for s in sysids for a in "ned"]], pilot.log)  # fmt: skip
    (run_dir / "missions.json").write_text(json.dumps(mission, indent=1, default=_jsonable))
    if opt.report:
        out["report"] = write_run_report(run_dir)
    (run_dir / "flight.json").write_text(json.dumps(out, indent=2, default=_jsonable) + "\n")
    return out
