"""Planned missions flown in the simulator: formation, tangible FSS and PSO
coverage (docs/PLANNERS.md, "Flights in the simulator").

Every flight is the real stack: ``gcs sim`` + one ``gcs onboard run`` per vehicle, started by
:class:`gcs.experiments.launch.Launch` (MAVLink boards, rendered ``sim://`` cameras, the real
detector), and this process as the ground station (:class:`gcs.links.ground.GroundStation` on
one UDP port that every onboard process sends to).  The ground side only uses the onboard
target API of docs/ONBOARD.md: ``SET_POSITION_TARGET_LOCAL_NED`` (hover at a point of the
vehicle's odometry frame), ``PARAM_SET FOLL_*`` + ``MAV_CMD_DO_FOLLOW`` (hold a neighbour's
pattern at an offset, through the camera), and the reports ``LOCAL_POSITION_NED`` (odometry).

Frames.  World NED [m].  A vehicle's odometry frame O has NED axes and its origin where its
onboard process started, i.e. at its launch point on the ground; a reported odometry position
becomes a world position by adding the launch point (an odometry-based estimate: no ground
truth is used for control).  The simulator's truth log (``sim/truth.csv``) is used only to
*measure* the flights (violations, collisions, visibility, Fig. 26).

Yaw: the onboard target API has a yaw set-point (docs/ONBOARD.md, "Yaw set-point"): the
``yaw`` field of SET_POSITION_TARGET_LOCAL_NED (YAW_IGNORE clear) with a position for the
vehicles flying on odometry, a yaw-only SET_POSITION_TARGET_LOCAL_NED for the pattern
followers (whose FOLL_OFS_* offset is then in their set-point heading frame).  The formation
members fly the planner's desired headings (10); the FSS fish face their neighbours
(``face_neighbours``).  The onboard controller turns at a bounded rate; the visibility is
measured with the true yaws.

Times are the simulator's (read from its truth log, :meth:`Launch.sim_time`); with
``speed`` > 1 the whole stack runs faster than real time.
"""

from __future__ import annotations

import contextlib
import csv
import itertools
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcs.errors import GcsError, UsageError

COMPID_ONBOARD = 191
FIELD_NAME = "FIELD"  # NAMED_VALUE_FLOAT of the simulator's field sensor (docs/PLANNERS.md)
MAV_CMD_DO_FOLLOW = 32
YAW_SLEW_RAD_S = math.radians(45.0)  # the onboard controller's yaw slew limit (ONBOARD.md)
PATTERN_BASE_ID = 10  # vehicle k (1-based in the scenario) carries pattern 10 + k
PATTERN_OFFSET_M = 0.12  # pattern centre from the body origin along its facing [m]
FACING_VEC = {
    "forward": (1.0, 0.0, 0.0),
    "backward": (-1.0, 0.0, 0.0),
    "right": (0.0, 1.0, 0.0),
    "left": (0.0, -1.0, 0.0),
    "down": (0.0, 0.0, 1.0),
    "up": (0.0, 0.0, -1.0),
}


class FlightError(GcsError):
    """A flight could not be set up or flown (message names what)."""


# ---------------------------------------------------------------------------------- helpers


def wrap_pi(a: Any) -> Any:
    """Angle(s) wrapped to [-pi, pi) [rad]."""
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def rot_z(yaw: float) -> np.ndarray:
    """World-from-body rotation about the down axis by yaw [rad] (NED, yaw from north to east)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def facing_towards(d_body: np.ndarray) -> str:
    """The named facing closest to the body-frame direction d_body (FRD)."""
    d = np.asarray(d_body, float)
    d = d / max(np.linalg.norm(d), 1e-9)
    return max(FACING_VEC, key=lambda k: float(np.dot(FACING_VEC[k], d)))


@dataclass
class FollowTree:
    """Who holds whom through its camera: ``parent[i]`` = index of the vehicle i follows (None
    for the root, which flies on odometry) and ``pattern_facing[j]`` = the facing of vehicle j's
    pattern (towards the cameras that look at it)."""

    parent: list[int | None]
    pattern_facing: list[str]

    @property
    def root(self) -> int:
        return self.parent.index(None)


def follow_tree(
    pos: np.ndarray, yaw: np.ndarray, sensors: Any, limits: Any, prefer_root: int | None = None
) -> FollowTree:
    """A follow tree for vehicles at pos (n, 3) world NED with yaws (n,): every non-root vehicle
    sees its parent in a camera within range; each vehicle's (single, flat) pattern faces all the
    cameras that follow it (one named facing, so parents shared by differently placed followers
    are avoided).  Exhaustive over the n^n parent choices (n <= 6); the tree with the shortest
    total parent distance wins (ties: ``prefer_root``)."""
    from gcs.planners import constraints as C

    n = len(pos)
    if n > 6:
        raise UsageError(f"follow tree: {n} vehicles (at most 6 supported)")
    S = C.sees_matrix(pos, yaw, sensors)
    d = C.pairwise_distances(pos)
    rng_ok = d <= limits.range_soft_m
    best: tuple[float, FollowTree] | None = None
    for root in range(n):
        others = [i for i in range(n) if i != root]
        choices = [[j for j in range(n) if j != i and S[i, j] and rng_ok[i, j]] for i in others]
        if any(not c for c in choices):
            continue
        for combo in itertools.product(*choices):
            parent: list[int | None] = [None] * n
            for i, j in zip(others, combo, strict=True):
                parent[i] = j
            if not _acyclic_to(parent, root):
                continue
            facing: list[str] = ["up"] * n
            ok = True
            for j in range(n):
                kids = [i for i in range(n) if parent[i] == j]
                if not kids:
                    continue
                names = set()
                for i in kids:
                    d_world = pos[i] - pos[j]  # from the pattern towards the camera
                    names.add(facing_towards(rot_z(yaw[j]).T @ d_world))
                if len(names) > 1:
                    ok = False
                    break
                facing[j] = names.pop()
            if not ok:
                continue
            cost = sum(d[i, j] for i, j in zip(others, combo, strict=True))
            cost += 0.0 if prefer_root is None or root == prefer_root else 1e-6
            if best is None or cost < best[0]:
                best = (cost, FollowTree(parent, facing))
    if best is None:
        raise FlightError(
            "no follow tree: some vehicle sees no neighbour in range with its camera, or the "
            "patterns cannot face every camera that looks at them"
        )
    return best[1]


def _acyclic_to(parent: list[int | None], root: int) -> bool:
    for i in range(len(parent)):
        seen = 0
        k: int | None = i
        while k is not None and k != root:
            k = parent[k]
            seen += 1
            if seen > len(parent):
                return False
        if k != root:
            return False
    return True


class OdometryTap:
    """Latest odometry (LOCAL_POSITION_NED from the onboard component 191) per sysid, kept by
    a reader thread on a :class:`GroundStation` subscription."""

    def __init__(self, gs: Any, sysids: list[int]):
        self.gs = gs
        self.pos: dict[int, np.ndarray] = {}
        self.vel: dict[int, np.ndarray] = {}
        self.count: dict[int, int] = dict.fromkeys(sysids, 0)
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._t = threading.Thread(target=self._run, args=(sysids,), daemon=True)
        self._t.start()
        self._ready.wait(2.0)

    def _run(self, sysids: list[int]) -> None:
        import queue

        with self.gs.subscribe(["LOCAL_POSITION_NED"], sysids) as q:
            self._ready.set()
            while not self._stop.is_set():
                try:
                    _, m = q.get(timeout=0.1)
                except queue.Empty:
                    continue
                if m.get_srcComponent() != COMPID_ONBOARD:
                    continue
                s = m.get_srcSystem()
                self.pos[s] = np.array([m.x, m.y, m.z])
                self.vel[s] = np.array([m.vx, m.vy, m.vz])
                self.count[s] = self.count.get(s, 0) + 1

    def close(self) -> None:
        self._stop.set()
        self._t.join(1.0)


class FieldTap:
    """The vehicles' field-sensor samples: ``NAMED_VALUE_FLOAT`` name
    ``"FIELD"`` from the autopilot component, ``time_boot_ms`` = measurement time in simulated
    ms (gcs.sim_vehicle.mavlink_vehicle), kept per sysid by a reader thread on a
    :class:`GroundStation` subscription (the ground client records no NAMED_VALUE_FLOAT state of
    its own, so the raw messages are read here)."""

    def __init__(self, gs: Any, sysids: list[int], keep: int = 64):
        from collections import deque

        self.samples: dict[int, Any] = {s: deque(maxlen=keep) for s in sysids}
        self.count: dict[int, int] = dict.fromkeys(sysids, 0)
        self._cv = threading.Condition()
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._t = threading.Thread(target=self._run, args=(gs, sysids), daemon=True)
        self._t.start()
        self._ready.wait(2.0)

    def _run(self, gs: Any, sysids: list[int]) -> None:
        import queue

        with gs.subscribe(["NAMED_VALUE_FLOAT"], sysids) as q:
            self._ready.set()
            while not self._stop.is_set():
                try:
                    _, m = q.get(timeout=0.1)
                except queue.Empty:
                    continue
                name = m.name.decode(errors="replace") if isinstance(m.name, bytes) else m.name
                if name.rstrip("\x00") != FIELD_NAME or m.get_srcComponent() == COMPID_ONBOARD:
                    continue
                s = m.get_srcSystem()
                with self._cv:
                    self.samples[s].append((m.time_boot_ms / 1000.0, float(m.value)))
                    self.count[s] += 1
                    self._cv.notify_all()

    def after(self, sysid: int, t_s: float) -> tuple[float, float] | None:
        """The first sample of ``sysid`` measured at or after ``t_s`` (sim s), or None."""
        with self._cv:
            return next(((t, v) for t, v in self.samples[sysid] if t >= t_s - 1e-6), None)

    def wait_after(self, sysids: list[int], t_s: float, run: Any, timeout_sim_s: float,
                   timeout_wall_s: float) -> dict[int, tuple[float, float]]:  # fmt: skip
        """One sample per vehicle measured at or after ``t_s``; FlightError naming the vehicles
        without one after ``timeout_sim_s`` of simulated (or ``timeout_wall_s`` wall) time."""
        end_wall = time.monotonic() + timeout_wall_s
        while True:
            got = {s: x for s in sysids if (x := self.after(s, t_s)) is not None}
            if len(got) == len(sysids):
                return got
            now = run.sim_time() or 0.0
            if now > t_s + timeout_sim_s or time.monotonic() > end_wall:
                missing = [s for s in sysids if s not in got]
                raise FlightError(
                    f"no field-sensor sample (NAMED_VALUE_FLOAT {FIELD_NAME}) from vehicle(s) "
                    f"{missing} within {timeout_sim_s:g} s after t = {t_s:.2f} s (heard "
                    f"{[self.count[s] for s in missing]}); does the scenario have transmitters?"
                )
            with self._cv:
                self._cv.wait(0.01)

    def close(self) -> None:
        self._stop.set()
        self._t.join(1.0)


def set_position_target(
    gs: Any, sysid: int, p_odom: np.ndarray, yaw_rad: float | None = None
) -> None:
    """SET_POSITION_TARGET_LOCAL_NED to the companion: hover at p_odom (frame O) [m], at the
    heading yaw_rad [rad, NED] (None: YAW_IGNORE, the companion keeps its yaw set-point)."""
    from gcs.links.ground import mavlink

    # ignore velocity, acceleration, yaw rate (and the yaw without one): position (+ yaw)
    mask = 0b100111111000 if yaw_rad is not None else 0b110111111000
    yaw = float(math.remainder(yaw_rad, 2 * math.pi)) if yaw_rad is not None else 0.0
    msg = mavlink.MAVLink_set_position_target_local_ned_message(
        0, sysid, COMPID_ONBOARD, mavlink.MAV_FRAME_LOCAL_NED, mask,
        float(p_odom[0]), float(p_odom[1]), float(p_odom[2]), 0, 0, 0, 0, 0, 0, yaw, 0,
    )  # fmt: skip
    gs.send(sysid, msg)


def set_yaw_target(gs: Any, sysid: int, yaw_rad: float) -> None:
    """Yaw-only SET_POSITION_TARGET_LOCAL_NED (position, velocity, acceleration and yaw rate
    ignored): the yaw set-point [rad, NED] of the companion's current target (a follower)."""
    from gcs.links.ground import mavlink

    msg = mavlink.MAVLink_set_position_target_local_ned_message(
        0, sysid, COMPID_ONBOARD, mavlink.MAV_FRAME_LOCAL_NED, 0b100111111111,
        0, 0, 0, 0, 0, 0, 0, 0, 0, float(math.remainder(yaw_rad, 2 * math.pi)), 0,
    )  # fmt: skip
    gs.send(sysid, msg)


def set_follow(
    gs: Any, sysid: int, pattern_id: int, offset_I: np.ndarray, *, velocity_ff: bool
) -> None:
    """PARAM_SET FOLL_PAT_ID / FOLL_OFS_X/Y/Z / FOLL_VEL_FF then MAV_CMD_DO_FOLLOW(1), fire and
    forget (the 10 Hz loop repeats them; the acknowledgements are in the tlog).  A repeat that
    only moves the offset keeps the onboard controller's integrals (targets.continues)."""
    from gcs.links.ground import mavlink

    real = mavlink.MAV_PARAM_TYPE_REAL32
    for name, val in (
        ("FOLL_PAT_ID", float(pattern_id)),
        ("FOLL_OFS_X", float(offset_I[0])),
        ("FOLL_OFS_Y", float(offset_I[1])),
        ("FOLL_OFS_Z", float(offset_I[2])),
        ("FOLL_VEL_FF", 1.0 if velocity_ff else 0.0),
    ):
        gs.send(
            sysid,
            mavlink.MAVLink_param_set_message(sysid, COMPID_ONBOARD, name.encode(), val, real),
        )
    gs.send(
        sysid,
        mavlink.MAVLink_command_long_message(
            sysid, COMPID_ONBOARD, MAV_CMD_DO_FOLLOW, 0, 1, 0, 0, 0, 0, 0, 0
        ),
    )


def wait_sim(run: Any, t: float, timeout_s: float = 30.0) -> float:
    """Block until the simulator's time reaches t [s]; -> its time."""
    end = time.monotonic() + timeout_s
    while True:
        now = run.sim_time()
        if now is not None and now >= t:
            return now
        if run.sim is not None and run.sim.poll() is not None:
            raise FlightError(f"gcs sim exited ({run.sim.returncode}): {run.sim.stderr_tail(300)}")
        if time.monotonic() > end:
            raise FlightError(f"simulator time did not reach {t:.1f} s (now {now})")
        time.sleep(0.002)


def truth_on_grid(
    truth: dict[int, dict[str, Any]], sysids: list[int], t0: float, t1: float, dt: float = 0.05
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ground truth of the vehicles on a common time grid: t (T,), positions (T, n, 3) NED,
    yaws (T, n)."""
    if not all(s in truth for s in sysids):
        missing = [s for s in sysids if s not in truth]
        raise FlightError(f"sim/truth.csv: no rows for vehicle(s) {missing}")
    t = np.arange(t0, t1 + 1e-9, dt)
    P = np.zeros((len(t), len(sysids), 3))
    Y = np.zeros((len(t), len(sysids)))
    for k, s in enumerate(sysids):
        tr = truth[s]
        for a in range(3):
            P[:, k, a] = np.interp(t, tr["t"], tr["pos"][:, a])
        Y[:, k] = np.interp(t, tr["t"], np.unwrap(tr["att"][:, 2]))
    return t, P, Y


def flight_metrics(
    P: np.ndarray,
    Y: np.ndarray,
    limits: Any,
    sensors: Any,
    obstacles: list[Any],
    d_safe_m: float,
) -> dict[str, Any]:
    """Violations on the truth: obstacle_violations (samples with a vehicle inside a no-fly zone
    below its top), min_clearance_m, collisions (samples with two vehicles closer than
    d_safe_m), min/max distance, and the localization figures of constraints.check."""
    from gcs.planners import constraints as C

    n = P.shape[1]
    clear = C.point_obstacle_distance(P, obstacles) if obstacles else np.full(P.shape[:2], np.inf)
    od = C.off_diagonal(n)
    d = C.pairwise_distances(P)[:, od] if n > 1 else np.full((len(P), 1), np.inf)
    rep = C.check(P, Y, limits, sensors, obstacles)
    return {
        "samples": len(P),
        "obstacle_violations": int((clear.min(-1) < 0).sum()),
        "min_clearance_m": float(clear.min()) if np.isfinite(clear).any() else None,
        "collisions": int((d.min(-1) < d_safe_m).sum()),
        "min_distance_m": float(d.min()),
        "max_distance_m": float(d.max()),
        "inner_zone_violations": int((~rep.inner_zone).sum()),
        "hard_range_violations": int((~rep.range_hard).sum()),
        "visibility_fraction": float(np.mean(rep.localization)),
    }


def interval_mask(t: np.ndarray, intervals: Any) -> np.ndarray:
    """True where t (T,) [s] lies in one of the closed intervals [(a, b), …] [s]."""
    t = np.asarray(t, float)
    m = np.zeros(len(t), dtype=bool)
    for a, b in intervals:
        m |= (t >= a) & (t <= b)
    return m


def visibility_figures(
    t: np.ndarray,
    P: np.ndarray,
    Y: np.ndarray,
    limits: Any,
    sensors: Any,
    parts: dict[str, np.ndarray],
    instants: np.ndarray | None = None,
    main: str | None = None,
) -> dict[str, Any]:
    """Localization links on the truth (``constraints.check(...).localization``: the
    topology's links within the hard range, FOV, heading, visibility) split over parts of a
    flight: ``visibility_<name>`` = the fraction of the samples of t (T,) where ``parts[name]``
    (T,) bool holds that had every link (None for an empty part); with ``instants`` [s] also
    ``visibility_at_measurements`` (the configuration at those times, nearest sample).  For
    the ``main`` part: ``visibility_pairs`` (per pair "a-b", 1-based: linked fraction) and
    ``visibility_lost`` — the fraction of its samples with a pair unlinked because it is beyond
    the hard range ("range"), because no yaw of either MAV would see the other
    ("geometry": e.g. their height difference beyond the vertical FOV at their horizontal
    distance), or else because of the yaws flown ("yaw")."""
    from gcs.planners import constraints as C

    rep = C.check(P, Y, limits, sensors)
    loc = rep.localization
    out: dict[str, Any] = {}
    for name, m in parts.items():
        out[f"visibility_{name}"] = float(np.mean(loc[m])) if np.any(m) else None
    if instants is not None and len(t):
        k = np.clip(np.searchsorted(t, np.asarray(instants, float)), 0, len(t) - 1)
        k = k[(np.asarray(instants) >= t[0]) & (np.asarray(instants) <= t[-1])]
        out["visibility_at_measurements"] = float(np.mean(loc[k])) if len(k) else None
    if main is not None and np.any(parts[main]):
        m = parts[main]
        n = P.shape[1]
        L = rep.detail["links"][m]
        out["visibility_pairs"] = {f"{i + 1}-{j + 1}": float(np.mean(L[:, i, j]))
                                   for i in range(n) for j in range(i + 1, n)}  # fmt: skip
        d = C.pairwise_distances(P[m])
        grid = np.linspace(-math.pi, math.pi, 72, endpoint=False)
        best = np.full(L.shape, -np.inf)  # best margin over the yaw grid, i sees j
        if sensors is not None:
            yg = np.broadcast_to(grid, (n, len(grid)))
            for a in range(0, len(d), 500):  # chunks: (500, n, 72, n)
                best[a : a + 500] = C.yaw_grid_margins(P[m][a : a + 500], yg, sensors).max(2)
        possible = (best >= 0) | (np.swapaxes(best, 1, 2) >= 0) | ~limits.fov_check
        od = C.off_diagonal(n)
        bad = ~L & od
        far = bad & (d > limits.range_hard_m)
        geo = bad & ~far & ~possible
        yaw = bad & ~far & possible
        out["visibility_lost"] = {
            "range": float(np.mean(far.any((1, 2)))),
            "geometry": float(np.mean(geo.any((1, 2)))),
            "yaw": float(np.mean(yaw.any((1, 2)))),
        }
    return out


def write_csv(path: Path, header: list[str], rows: list[list[Any]]) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            w.writerow([f"{x:.6g}" if isinstance(x, float) else x for x in r])


@contextlib.contextmanager
def launch_stack(spec: Any, sysids: list[int], port: int, ready_s: float = 30.0):
    """Launch the processes and a ground station listening on ``port``; yields (run, gs, odo)."""
    from gcs.experiments.launch import Launch
    from gcs.links.ground import GroundStation

    with GroundStation([f"udpin:127.0.0.1:{port}"]) as gs, Launch(spec) as run:
        got = gs.wait_for(sysids, timeout_s=ready_s)
        missing = [s for s in sysids if s not in got]
        if missing:
            raise FlightError(gs.missing_message(missing, ready_s))
        odo = OdometryTap(gs, sysids)
        try:
            yield run, gs, odo
        finally:
            odo.close()


def write_run_report(run_dir: Path) -> dict[str, Any]:
    """``gcs report`` figures for the run (gcs.experiments.report), best effort."""
    try:
        from gcs.experiments.report import load_run, write_report

        return write_report(load_run(run_dir), None)
    except Exception as e:  # the flight's own results stay valid without the report
        return {"error": f"report: {e}"}
