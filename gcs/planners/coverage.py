"""PSO environment coverage for cooperative surveillance (paper Sect. 6.3, eq. 14, Fig. 27).

Pieces, all pure numpy (plus shapely for rasterising the areas):

* :class:`CoverageMap`: the areas of interest (polygons and circles, each with a priority,
  default 1 as in the paper) on a square grid (10 cm cells), and the *Environment Map*: the
  cells where a MAV may be, i.e. inside the workspace border shrunk by ``margin_m`` and outside
  every no-fly zone (convex polygons) dilated by ``margin_m``.
* :func:`footprint_masks`: cells *completely* observed by each MAV's down-looking surveillance
  camera from its altitude h and field of view: a rectangle of half-extents
  ``h tan(fov_v/2)`` along the nose and ``h tan(fov_h/2)`` to the right (image top towards the
  nose), rotated by the yaw.  A cell counts (R = 1) when the whole cell lies inside.
* :func:`coverage_cost`: eq. (14), ``f(X) = sum_cells max(0, AoI - sum_i R_i h_opt^2 / h_i^2)``,
  vectorised over a batch of swarms.
* :func:`pso_step` / :func:`pso_minimize`: standard PSO with Clerc & Kennedy's constriction
  (chi = 0.72984, c1 = c2 = 2.05, i.e. phi = 4.1), velocities clamped to a fraction of the box.
* :func:`plan_coverage`: the planner of Fig. 27.  One particle = one whole virtual swarm
  (3 n_r values).  Every particle starts at the current swarm state; at every iteration its
  candidate from the PSO update is the goal of a motion plan from the particle's current
  (feasible) state: synchronised straight min-jerk moves, the goals permuted between the
  identical vehicles (all permutations for n <= 4, else an optimal assignment by
  ``scipy.optimize.linear_sum_assignment`` on squared distances) to avoid collisions; the plan is
  tracked with the MAV model (8) and the geometric controller (gcs/planners/model.py); if a
  localization or environment constraint would break, the particle reverts to the last state
  that kept all constraints (the soft ones too), and that state replaces the particle's
  position and is evaluated by (14).  Each particle keeps the chain of states it went through,
  so the best particle's chain is a feasible deployment from the initial state; it is shortened
  greedily (direct moves between chain states that are themselves feasible) and replayed once
  more for the report.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs.planners import constraints as C
from gcs.planners.model import (
    MavParams,
    State,
    TrackingGains,
    lee_control,
    min_jerk,
    min_jerk_duration,
    segments_min_distance,
    step,
)

# ----------------------------------------------------------------------------------------------
# map


@dataclass(frozen=True)
class Area:
    """An area of interest: a polygon (vertices (north, east) [m]) or a circle, with priority."""

    kind: str  # "polygon" | "circle"
    vertices: tuple[tuple[float, float], ...] = ()
    center: tuple[float, float] = (0.0, 0.0)
    radius: float = 0.0
    priority: float = 1.0

    def shape(self) -> Any:
        from shapely.geometry import Point, Polygon

        if self.kind == "circle":
            return Point(self.center).buffer(self.radius, quad_segs=32)
        return Polygon(self.vertices)


@dataclass
class CoverageMap:
    """Grids over the workspace bounding box; index [i, j] = north i, east j.

    origin: (north, east) of cell [0, 0]'s lower corner [m]; cell_m: cell size [m];
    aoi: (nx, ny) float, the AoI matrix; allowed: (nx, ny) bool, the Environment Map
    (True = a MAV may be here).
    """

    origin: np.ndarray
    cell_m: float
    aoi: np.ndarray
    allowed: np.ndarray
    workspace: Any  # shapely polygon
    no_fly: list[Any]  # shapely polygons (undilated)
    no_fly_dilated: list[Any]
    areas: list[Area]
    margin_m: float

    @property
    def shape(self) -> tuple[int, int]:
        return self.aoi.shape  # type: ignore[return-value]

    def centers(self) -> tuple[np.ndarray, np.ndarray]:
        nx, ny = self.shape
        cn = self.origin[0] + (np.arange(nx) + 0.5) * self.cell_m
        ce = self.origin[1] + (np.arange(ny) + 0.5) * self.cell_m
        return cn, ce

    def allowed_at(self, p: np.ndarray) -> np.ndarray:
        """Environment-map lookup for positions p (..., 2 or 3) NED [m] -> bool (...)."""
        ij = np.floor((p[..., :2] - self.origin) / self.cell_m).astype(np.int64)
        nx, ny = self.shape
        inside = (ij[..., 0] >= 0) & (ij[..., 0] < nx) & (ij[..., 1] >= 0) & (ij[..., 1] < ny)
        i = np.clip(ij[..., 0], 0, nx - 1)
        j = np.clip(ij[..., 1], 0, ny - 1)
        return inside & self.allowed[i, j]


def build_map(
    workspace: Sequence[Sequence[float]],
    areas: Sequence[Area],
    no_fly: Sequence[Sequence[Sequence[float]]] = (),
    cell_m: float = 0.1,
    margin_m: float = 0.4,
) -> CoverageMap:
    """Rasterise areas of interest and the Environment Map (see :class:`CoverageMap`).

    workspace: convex border polygon (north, east) [m]; no_fly: convex polygons; margin_m: the
    dilation of no-fly zones and the erosion of the border (localization/control uncertainty,
    the green safety band of Fig. 30f).
    """
    import shapely
    from shapely.geometry import Polygon

    ws = Polygon(workspace)
    if not ws.is_valid or ws.area <= 0:
        raise ValueError("workspace polygon is not a valid polygon")
    minx, miny, maxx, maxy = ws.bounds
    nx = math.ceil((maxx - minx) / cell_m - 1e-9)
    ny = math.ceil((maxy - miny) / cell_m - 1e-9)
    origin = np.array([minx, miny])
    cn = minx + (np.arange(nx) + 0.5) * cell_m
    ce = miny + (np.arange(ny) + 0.5) * cell_m
    gx, gy = np.meshgrid(cn, ce, indexing="ij")
    aoi = np.zeros((nx, ny))
    for a in areas:
        m = shapely.contains_xy(a.shape(), gx, gy)
        aoi = np.maximum(aoi, np.where(m, a.priority, 0.0))
    aoi *= shapely.contains_xy(ws, gx, gy)
    allowed = shapely.contains_xy(ws.buffer(-margin_m, join_style="mitre"), gx, gy)
    nf = [Polygon(v) for v in no_fly]
    nfd = [z.buffer(margin_m, join_style="mitre") for z in nf]
    for z in nfd:
        allowed &= ~shapely.contains_xy(z, gx, gy)
    return CoverageMap(origin, cell_m, aoi, allowed, ws, nf, nfd, list(areas), margin_m)


# ----------------------------------------------------------------------------------------------
# footprint and cost (14)


@dataclass(frozen=True)
class Surveillance:
    """The surveillance camera (down-looking) and the cost's optimal altitude.

    fov_h_rad: across the vehicle (to the right); fov_v_rad: along the nose; h_opt_m: eq. (14).
    """

    fov_h_rad: float = math.radians(60.0)
    fov_v_rad: float = math.radians(45.0)
    h_opt_m: float = 1.5


def footprint_half_extents(alt_m: np.ndarray, cam: Surveillance) -> tuple[np.ndarray, np.ndarray]:
    """Half-extents [m] of the ground footprint: (along the nose, to the right)."""
    h = np.maximum(np.asarray(alt_m, float), 0.0)
    return h * math.tan(cam.fov_v_rad / 2), h * math.tan(cam.fov_h_rad / 2)


def footprint_masks(
    p: np.ndarray, yaw: np.ndarray, cam: Surveillance, cmap: CoverageMap
) -> np.ndarray:
    """R[..., i, j]: cell (i, j) completely inside the footprint of the MAV at p (..., 3) NED.

    A square cell of side c rotated by angle a relative to the footprint axes extends
    (c/2)(|cos a| + |sin a|) along each footprint axis; the cell is inside when its centre's
    footprint coordinates plus that extent stay within the half-extents (exact for rectangles).
    """
    p = np.asarray(p, float)
    yaw = np.broadcast_to(np.asarray(yaw, float), p.shape[:-1])
    a, b = footprint_half_extents(-p[..., 2], cam)
    cn, ce = cmap.centers()
    dn = cn[:, None] - p[..., 0, None, None]
    de = ce[None, :] - p[..., 1, None, None]
    c, s = np.cos(yaw)[..., None, None], np.sin(yaw)[..., None, None]
    u = c * dn + s * de  # along the nose
    w = -s * dn + c * de  # to the right
    ext = 0.5 * cmap.cell_m * (np.abs(c) + np.abs(s))
    tol = 1e-9  # cells exactly on the footprint edge count as inside
    return (np.abs(u) + ext <= a[..., None, None] + tol) & (
        np.abs(w) + ext <= b[..., None, None] + tol
    )


def _axis_masks(
    p: np.ndarray, yaw0: float, cam: Surveillance, cmap: CoverageMap
) -> tuple[np.ndarray, np.ndarray]:
    """Separable footprint masks for a yaw that is a multiple of 90 deg: (…, nx), (…, ny)."""
    a, b = footprint_half_extents(-p[..., 2], cam)
    k = round(yaw0 / (math.pi / 2)) % 2
    an, be = (a, b) if k == 0 else (b, a)
    cn, ce = cmap.centers()
    h = 0.5 * cmap.cell_m
    mx = np.abs(cn - p[..., 0, None]) + h <= an[..., None] + 1e-9
    my = np.abs(ce - p[..., 1, None]) + h <= be[..., None] + 1e-9
    return mx, my


def coverage_cost(
    p: np.ndarray, cam: Surveillance, cmap: CoverageMap, yaw: float | np.ndarray = 0.0
) -> np.ndarray:
    """Eq. (14) for swarms p (..., n, 3) NED [m] -> (...).  h_i = -p[..., 2] (flat ground)."""
    p = np.asarray(p, float)
    h = np.maximum(-p[..., 2], 1e-6)
    coef = cam.h_opt_m**2 / h**2  # (..., n)
    yaw_a = np.asarray(yaw, float)
    batch = p.shape[:-2]
    q = (yaw_a / (math.pi / 2)) if yaw_a.ndim == 0 else None
    if q is not None and abs(q - round(float(q))) < 1e-12:
        mx, my = _axis_masks(p, float(yaw_a), cam, cmap)
        cov = np.einsum("...ix,...iy->...xy", mx * coef[..., None], my.astype(float))
    else:
        R = footprint_masks(p, np.broadcast_to(yaw_a, p.shape[:-1]), cam, cmap)
        cov = (R * coef[..., None, None]).sum(axis=-3)
    val = np.maximum(0.0, cmap.aoi - cov).sum(axis=(-1, -2))
    return val.reshape(batch)


def coverage_fraction(
    p: np.ndarray, cam: Surveillance, cmap: CoverageMap, yaw: float = 0.0
) -> float:
    """Fraction of the AoI (priority-weighted) removed by the swarm: 1 - f(X) / f(no MAV)."""
    total = float(cmap.aoi.sum())
    if total <= 0:
        return 1.0
    return 1.0 - float(coverage_cost(p, cam, cmap, yaw)) / total


# ----------------------------------------------------------------------------------------------
# PSO


@dataclass(frozen=True)
class PsoParams:
    """Standard PSO with constriction (Clerc & Kennedy 2002): chi = 2 / |2 - phi - sqrt(phi^2 -
    4 phi)| = 0.72984 for phi = c1 + c2 = 4.1.  v_max_frac: velocity clamp per dimension as a
    fraction of the box size."""

    n_particles: int = 24
    iterations: int = 40
    c1: float = 2.05
    c2: float = 2.05
    v_max_frac: float = 0.2
    init_shape_noise_m: float = 0.3

    @property
    def chi(self) -> float:
        phi = self.c1 + self.c2
        return 2.0 / abs(2.0 - phi - math.sqrt(phi * phi - 4.0 * phi))


def pso_velocity(
    x: np.ndarray,
    v: np.ndarray,
    pbest: np.ndarray,
    gbest: np.ndarray,
    r1: np.ndarray,
    r2: np.ndarray,
    prm: PsoParams,
    v_max: np.ndarray,
) -> np.ndarray:
    """v' = chi (v + c1 r1 (pbest - x) + c2 r2 (gbest - x)), clamped to +-v_max."""
    vn = prm.chi * (v + prm.c1 * r1 * (pbest - x) + prm.c2 * r2 * (gbest - x))
    return np.clip(vn, -v_max, v_max)


@dataclass
class PsoResult:
    best_x: np.ndarray
    best_f: float
    best_per_iteration: np.ndarray


def pso_minimize(
    cost: Callable[[np.ndarray], np.ndarray],
    lo: Sequence[float],
    hi: Sequence[float],
    prm: PsoParams = PsoParams(n_particles=30, iterations=200),
    rng: np.random.Generator | None = None,
) -> PsoResult:
    """Plain constriction PSO over a box (no motion planning) — the optimiser used inside
    :func:`plan_coverage`, tested on the standard functions."""
    rng = np.random.default_rng(0) if rng is None else rng
    lo_a, hi_a = np.asarray(lo, float), np.asarray(hi, float)
    vmax = prm.v_max_frac * (hi_a - lo_a)
    P, D = prm.n_particles, len(lo_a)
    x = rng.uniform(lo_a, hi_a, (P, D))
    v = rng.uniform(-vmax, vmax, (P, D))
    f = cost(x)
    pb, pf = x.copy(), f.copy()
    g = int(np.argmin(pf))
    hist = []
    for _ in range(prm.iterations):
        r1, r2 = rng.uniform(size=(P, D)), rng.uniform(size=(P, D))
        v = pso_velocity(x, v, pb, pb[g], r1, r2, prm, vmax)
        x = np.clip(x + v, lo_a, hi_a)
        f = cost(x)
        imp = f < pf
        pb[imp], pf[imp] = x[imp], f[imp]
        g = int(np.argmin(pf))
        hist.append(float(pf[g]))
    return PsoResult(pb[g].copy(), float(pf[g]), np.array(hist))


# ----------------------------------------------------------------------------------------------
# motion planning + simulated tracking with the revert step


@dataclass(frozen=True)
class SwarmSetup:
    """What the planner must respect: localization limits and sensors, environment, model.

    alt_min_m / alt_max_m: allowed altitude band [m]; yaw_rad: the common heading held by all
    MAVs during the coverage mission (the mutual-heading constraint then holds trivially);
    plan_margin_m: the range limits are tightened and the safety zones widened by this much in
    planning, so that the replayed flight keeps the true limits despite tracking errors;
    plan_fov_margin_rad: likewise each localization camera's field of view is narrowed by this
    much on every side in planning (a flown vehicle drifts by odometry errors of ~0.2 m, which
    moved neighbours planned at the image edge out of view).
    """

    limits: C.LocalizationLimits
    sensors: C.SwarmSensors | None
    mav: MavParams = field(default_factory=MavParams)
    gains: TrackingGains = field(default_factory=TrackingGains)
    alt_min_m: float = 0.8
    alt_max_m: float = 3.0
    yaw_rad: float = 0.0
    dt_s: float = 0.05
    settle_s: float = 0.6
    plan_margin_m: float = 0.05
    plan_fov_margin_rad: float = 0.0

    def planning_sensors(self) -> C.SwarmSensors | None:
        """The sensors with every field of view narrowed by plan_fov_margin_rad per side."""
        m = self.plan_fov_margin_rad
        if self.sensors is None or m <= 0:
            return self.sensors
        return C.SwarmSensors(
            tuple(
                tuple(
                    C.Camera(c.R_body_cam, max(c.fov_h_rad - 2 * m, 1e-3),
                             max(c.fov_v_rad - 2 * m, 1e-3))
                    for c in cams
                )
                for cams in self.sensors.cameras
            )
        )  # fmt: skip

    def planning_limits(self) -> C.LocalizationLimits:
        m = self.plan_margin_m
        lim = self.limits
        return C.LocalizationLimits(
            range_soft_m=lim.range_soft_m - m,
            range_hard_m=lim.range_hard_m - m,
            range_min_m=lim.range_min_m + m,
            safety_inner_m=lim.safety_inner_m + m,
            safety_outer_m=lim.safety_outer_m + m,
            max_heading_diff_rad=lim.max_heading_diff_rad,
            fov_check=lim.fov_check,
            visibility_check=lim.visibility_check,
            topology=lim.topology,
        )


def assign_goals(p0: np.ndarray, goals: np.ndarray, clearance_m: float) -> np.ndarray:
    """Permute each swarm's goals among its identical vehicles (p0, goals (P, n, 3)).

    n <= 4: every permutation is tried; the one with the least sum of squared distances among
    those whose synchronised straight moves keep ``clearance_m`` is chosen (if none does, the
    least-cost one).  n > 4: linear_sum_assignment on squared distances (optimal assignments of
    this kind keep straight synchronised moves well separated, Turpin et al. 2014).
    """
    P, n, _ = p0.shape
    if n <= 1:
        return goals.copy()
    if n <= 4:
        perms = np.array(list(itertools.permutations(range(n))))
        g = goals[:, perms, :]  # (P, k, n, 3)
        cost = ((g - p0[:, None]) ** 2).sum(axis=(-1, -2))
        clear = segments_min_distance(np.broadcast_to(p0[:, None], g.shape), g, samples=11)
        pen = np.where(clear >= clearance_m, 0.0, 1e6 + (clearance_m - clear) * 1e6)
        best = np.argmin(cost + pen, axis=1)
        return g[np.arange(P), best]
    from scipy.optimize import linear_sum_assignment

    out = np.empty_like(goals)
    for k in range(P):
        d2 = ((p0[k][:, None, :] - goals[k][None, :, :]) ** 2).sum(-1)
        _, col = linear_sum_assignment(d2)
        out[k] = goals[k][col]
    return out


@dataclass
class SimOutcome:
    reached: np.ndarray  # (P, n, 3) the state each swarm ends in (reverted if needed)
    reverted: np.ndarray  # (P,) a constraint would have broken: reverted
    complete: np.ndarray  # (P,) the whole move kept every constraint
    trajectory: np.ndarray  # (steps+1, P, n, 3)
    hard_violations: np.ndarray  # (P,) steps with a broken hard/environment constraint
    collisions: np.ndarray  # (P,) steps with two MAVs closer than 2 radius
    min_distance_m: np.ndarray  # (P,)
    end_step: np.ndarray  # (P,) index into trajectory of `reached`


def _hard_env_ok(
    p: np.ndarray, yaw: np.ndarray, setup: SwarmSetup, lim: C.LocalizationLimits, cmap: CoverageMap
) -> tuple[np.ndarray, np.ndarray]:
    """(hard_ok, soft_ok) for positions p (P, n, 3); with limits other than the true ones
    (planning) also the planning sensors (narrowed fields of view)."""
    sensors = setup.sensors if lim is setup.limits else setup.planning_sensors()
    rep = C.check(p, yaw, lim, sensors)
    alt = -p[..., 2]
    env = (cmap.allowed_at(p) & (alt >= setup.alt_min_m) & (alt <= setup.alt_max_m)).all(-1)
    hard = rep.hard_ok() & env
    soft = rep.soft_ok() & env
    return hard, soft


def simulate_moves(
    p0: np.ndarray,
    goals: np.ndarray,
    setup: SwarmSetup,
    cmap: CoverageMap,
    lim: C.LocalizationLimits | None = None,
    revert_margin_s: float = 0.3,
    freeze: bool = True,
) -> SimOutcome:
    """Track the synchronised min-jerk moves p0 -> goals (P, n, 3) with model (8) + Lee
    control, checking every step.  A swarm whose hard constraints break is frozen and its
    result reverts to the last step (at least ``revert_margin_s`` before the break) at which all
    constraints, soft ones included, held.  Yaw is held at ``setup.yaw_rad``."""
    lim = setup.planning_limits() if lim is None else lim
    P, n, _ = p0.shape
    dist = np.linalg.norm(goals - p0, axis=-1).max(axis=-1)
    T = min_jerk_duration(dist, setup.mav)
    dt = setup.dt_s
    steps = math.ceil((float(T.max()) + setup.settle_s) / dt)
    yaw = np.full((P, n), setup.yaw_rad)
    st = State.hover(p0.copy(), yaw)
    traj = np.empty((steps + 1, P, n, 3))
    traj[0] = p0
    alive = np.ones(P, dtype=bool)
    soft_hist = np.zeros((steps + 1, P), dtype=bool)
    soft_hist[0] = True
    broke_at = np.full(P, -1)
    viol = np.zeros(P, dtype=np.int64)
    coll = np.zeros(P, dtype=np.int64)
    od = C.off_diagonal(n)
    dmin = np.full(P, np.inf)
    for k in range(steps):
        pr, vr, ar = min_jerk(p0, goals, T, k * dt)
        r, pch, U = lee_control(st, pr, vr, ar, setup.mav, setup.gains)
        st = step(st, r, pch, yaw, U, setup.mav, dt)
        traj[k + 1] = np.where(alive[:, None, None], st.p, traj[k])
        hard, soft = _hard_env_ok(st.p, yaw, setup, lim, cmap)
        if n > 1:
            dd = np.where(od, C.pairwise_distances(st.p), np.inf).min(axis=(-1, -2))
            dmin = np.where(alive, np.minimum(dmin, dd), dmin)
            coll += alive & (dd < 2 * setup.mav.radius_m)
        viol += alive & ~hard
        soft_hist[k + 1] = soft & alive
        newly = alive & ~hard
        broke_at = np.where(newly, k + 1, broke_at)
        if freeze:
            alive &= hard
        if not alive.any():
            break
    end = np.full(P, steps)
    complete = broke_at < 0
    # goal must actually be reached (within 10 cm) to be 'complete'
    err = np.linalg.norm(traj[steps] - goals, axis=-1).max(-1)
    complete &= err < 0.1
    margin = math.ceil(revert_margin_s / dt)
    for q in np.nonzero(~complete)[0]:
        lim_k = (broke_at[q] - margin) if broke_at[q] >= 0 else steps
        ok = np.nonzero(soft_hist[: max(lim_k, 0) + 1, q])[0]
        end[q] = int(ok[-1]) if len(ok) else 0
    reached = traj[end, np.arange(P)]
    reached = np.where(complete[:, None, None], goals, reached)
    end = np.where(complete, steps, end)
    return SimOutcome(reached, ~complete, complete, traj, viol, coll, dmin, end)


# ----------------------------------------------------------------------------------------------
# the planner


@dataclass
class CoveragePlan:
    """Result of :func:`plan_coverage`.  Positions NED [m], times [s]."""

    best_x: np.ndarray  # (n, 3) final swarm distribution
    best_cost: float
    coverage_fraction: float
    best_per_iteration: np.ndarray
    waypoints: np.ndarray  # (k+1, n, 3) the deployment: rest-to-rest moves between these
    segment_times_s: np.ndarray  # (k,) duration of each move
    trajectory: np.ndarray  # (steps, n, 3) replayed deployment, dt_s apart
    dt_s: float
    constraint_violations: int
    collisions: int
    min_distance_m: float
    max_distance_m: float
    plan_s: float
    reverts: int
    evaluations: int
    extra: dict[str, Any] = field(default_factory=dict)


def _shortcut_chain(
    chain: list[np.ndarray], setup: SwarmSetup, cmap: CoverageMap
) -> list[np.ndarray]:
    """Greedy shortening: from each state jump to the farthest later chain state reachable
    by one complete feasible move (checked in one batch)."""
    out = [chain[0]]
    i = 0
    k = len(chain) - 1
    while i < k:
        js = np.arange(i + 1, k + 1)
        p0 = np.repeat(chain[i][None], len(js), axis=0)
        goals = np.array([chain[j] for j in js])
        goals = assign_goals(p0, goals, setup.planning_limits().safety_inner_m)
        sim = simulate_moves(p0, goals, setup, cmap)
        ok = np.nonzero(sim.complete)[0]
        if len(ok):
            j_idx = int(ok[-1])
            out.append(goals[j_idx])
            i = int(js[j_idx])
        else:  # keep the original next state (it was reached by a feasible, reverted move)
            out.append(chain[i + 1])
            i += 1
    return out


def replay(waypoints: Sequence[np.ndarray], setup: SwarmSetup, cmap: CoverageMap) -> dict[str, Any]:
    """Fly the waypoint chain rest-to-rest against the *true* limits (no planning margin) and
    count what breaks.  -> trajectory (steps, n, 3), times, violations, collisions, distances."""
    lim = setup.limits
    trajs, times = [waypoints[0][None]], []
    viol = coll = 0
    dmin, dmax = np.inf, 0.0
    n = len(waypoints[0])
    od = C.off_diagonal(n)
    for a, b in itertools.pairwise(waypoints):
        # count against the true limits over the whole move (no freezing in the replay)
        sim = simulate_moves(a[None], b[None], setup, cmap, lim=lim, freeze=False)
        tr = sim.trajectory[:, 0]
        yaw = np.full(tr.shape[:2], setup.yaw_rad)
        hard, _ = _hard_env_ok(tr, yaw, setup, lim, cmap)
        viol += int((~hard).sum())
        if n > 1:
            d = C.pairwise_distances(tr)[:, od]
            coll += int((d.min(-1) < 2 * setup.mav.radius_m).sum())
            dmin = min(dmin, float(d.min()))
            dmax = max(dmax, float(d.max()))
        trajs.append(tr[1:])
        times.append(len(tr[1:]) * setup.dt_s)
    return {
        "trajectory": np.concatenate(trajs, axis=0),
        "segment_times_s": np.array(times),
        "violations": viol,
        "collisions": coll,
        "min_distance_m": dmin,
        "max_distance_m": dmax,
    }


def plan_coverage(
    p_init: np.ndarray,
    cmap: CoverageMap,
    cam: Surveillance,
    setup: SwarmSetup,
    pso: PsoParams = PsoParams(),
    rng: np.random.Generator | None = None,
    callback: Callable[[int, float], None] | None = None,
) -> CoveragePlan:
    """The planner of Fig. 27 (see the module docstring).  p_init (n, 3) NED [m]: the current
    swarm state (must itself keep the constraints)."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(0) if rng is None else rng
    p_init = np.asarray(p_init, float)
    n = len(p_init)
    P = pso.n_particles
    _hard, soft = _hard_env_ok(
        p_init[None], np.full((1, n), setup.yaw_rad), setup, setup.planning_limits(), cmap
    )
    if not bool(soft[0]):
        raise ValueError(
            "the initial swarm state breaks a constraint (range, safety zone, camera view, "
            "no-fly zone, workspace border or altitude band)"
        )
    lo = np.tile([cmap.origin[0], cmap.origin[1], -setup.alt_max_m], n)
    hi = np.tile(
        [
            cmap.origin[0] + cmap.shape[0] * cmap.cell_m,
            cmap.origin[1] + cmap.shape[1] * cmap.cell_m,
            -setup.alt_min_m,
        ],
        n,
    )
    vmax = pso.v_max_frac * (hi - lo)
    clearance = setup.planning_limits().safety_inner_m
    # initial candidates: the current swarm shape translated to uniformly random places (a
    # rigid translation keeps the relative constraints, so first moves can go far) plus a
    # small random change of shape; the first move from p_init decides what is reachable
    centre = p_init.mean(0)
    lo3, hi3 = lo[:3], hi[:3]
    shift = rng.uniform(lo3, hi3, (P, 3)) - centre
    cand0 = p_init[None] + shift[:, None, :]
    cand0 = cand0 + rng.uniform(-1, 1, cand0.shape) * pso.init_shape_noise_m
    cand0 = np.clip(cand0.reshape(P, 3 * n), lo, hi).reshape(P, n, 3)
    start = np.repeat(p_init[None], P, axis=0)
    sim0 = simulate_moves(start, assign_goals(start, cand0, clearance), setup, cmap)
    x = sim0.reached.reshape(P, 3 * n)
    v = rng.uniform(-vmax, vmax, (P, 3 * n)) * 0.5
    f = coverage_cost(sim0.reached, cam, cmap, setup.yaw_rad)
    pb, pf = x.copy(), f.copy()
    chains: list[list[np.ndarray]] = [
        [p_init.copy()] + ([sim0.reached[q].copy()] if np.any(sim0.reached[q] != p_init) else [])
        for q in range(P)
    ]
    pb_chain = [list(c) for c in chains]
    g = int(np.argmin(pf))
    hist = []
    reverts = int(sim0.reverted.sum())
    evals = P
    for it in range(pso.iterations):
        r1, r2 = rng.uniform(size=x.shape), rng.uniform(size=x.shape)
        v = pso_velocity(x, v, pb, pb[g], r1, r2, pso, vmax)
        cand = np.clip(x + v, lo, hi).reshape(P, n, 3)
        cur = x.reshape(P, n, 3)
        goals = assign_goals(cur, cand, clearance)
        sim = simulate_moves(cur, goals, setup, cmap)
        reverts += int(sim.reverted.sum())
        xn = sim.reached.reshape(P, 3 * n)
        x = xn
        for q in range(P):
            if np.any(sim.reached[q] != chains[q][-1]):
                chains[q].append(sim.reached[q].copy())
        f = coverage_cost(sim.reached, cam, cmap, setup.yaw_rad)
        evals += P
        imp = f < pf
        for q in np.nonzero(imp)[0]:
            pb[q], pf[q] = x[q], f[q]
            pb_chain[q] = list(chains[q])
        g = int(np.argmin(pf))
        hist.append(float(pf[g]))
        if callback is not None:
            callback(it, float(pf[g]))
    best_chain = pb_chain[g]
    wps = _shortcut_chain(best_chain, setup, cmap)
    rep = replay(wps, setup, cmap)
    best = wps[-1]
    plan_s = time.perf_counter() - t0
    return CoveragePlan(
        best_x=best,
        best_cost=float(coverage_cost(best, cam, cmap, setup.yaw_rad)),
        coverage_fraction=coverage_fraction(best, cam, cmap, setup.yaw_rad),
        best_per_iteration=np.array(hist),
        waypoints=np.array(wps),
        segment_times_s=rep["segment_times_s"],
        trajectory=rep["trajectory"],
        dt_s=setup.dt_s,
        constraint_violations=rep["violations"],
        collisions=rep["collisions"],
        min_distance_m=rep["min_distance_m"],
        max_distance_m=rep["max_distance_m"],
        plan_s=plan_s,
        reverts=reverts,
        evaluations=evals,
        extra={
            "chain_length": len(best_chain),
            "initial_cost": float(coverage_cost(p_init, cam, cmap, setup.yaw_rad)),
        },
    )


# ----------------------------------------------------------------------------------------------
# outputs


def missions_json(
    plan: CoveragePlan,
    names: Sequence[str],
    sysids: Sequence[int],
    yaw_rad: float,
    scenario: str = "",
    sample_dt_s: float = 0.1,
) -> dict[str, Any]:
    """The per-vehicle missions a ground station uploads (format in docs/PLANNERS.md)."""
    n = plan.waypoints.shape[1]
    t_marks = np.concatenate([[0.0], np.cumsum(plan.segment_times_s)])
    stride = max(1, round(sample_dt_s / plan.dt_s))
    vehicles = []
    for i in range(n):
        wps = [
            {
                "seq": k,
                "t_s": round(float(t_marks[k]), 3),
                "position_m": [round(float(x), 3) for x in w[i]],
                "yaw_deg": round(math.degrees(yaw_rad), 2),
                "hold_s": 0.0,
                "acceptance_radius_m": 0.1,
            }
            for k, w in enumerate(plan.waypoints)
        ]
        tr = plan.trajectory[::stride, i]
        vehicles.append(
            {
                "name": names[i] if i < len(names) else f"mav{i + 1}",
                "sysid": int(sysids[i]) if i < len(sysids) else i + 1,
                "waypoints": wps,
                "trajectory": {
                    "dt_s": plan.dt_s * stride,
                    "positions_m": np.round(tr, 3).tolist(),
                },
            }
        )
    return {
        "format": "gcs-mission/1",
        "planner": "coverage",
        "scenario": scenario,
        "frame": "local_ned",
        "synchronized": True,
        "vehicles": vehicles,
    }
