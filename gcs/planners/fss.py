"""Fish School Search: the standard operators and the tangible variant (paper Sect. 6.2).

Standard FSS (Bastos Filho, Lima Neto et al. 2008, "A novel search algorithm based on fish
school behavior"; the paper cites Filho & Lima 2009), written for *minimisation*:

1. individual movement  ``x' = x + step_ind * U(-1, 1)^D`` (clipped to the bounds); the move is
   kept only if it improves the cost: ``df = f(x) - f(x') > 0``, ``dx = x' - x``; else
   ``df = 0, dx = 0`` and the fish stays.
2. feeding  ``W <- clip(W + df / max_k |df_k|, W_min, W_scale)``.
3. collective-instinctive movement  ``x <- x + I``, ``I = sum(dx_k df_k) / sum(df_k)``.
4. collective-volitive movement around the barycentre ``B = sum(x_k W_k) / sum(W_k)``:
   ``x <- x -/+ step_vol * U(0, 1) * (x - B) / |x - B|`` (contraction ``-`` when the school's
   total weight grew in this iteration, dilation ``+`` otherwise); then f is evaluated again.
5. linear step decay: ``step(t+1) = step(t) - (step_init - step_final) / T``.

Standard parameters (:class:`FssParams` defaults, as in the 2008 paper and its common
implementations): 30 fish, ``step_ind`` from 10 % to 0.1 % of the search range,
``step_vol = 2 step_ind``, ``W_scale = 5000``, ``W_min = 1``, initial weight ``W_scale / 2``.
Two cost evaluations per fish per iteration.

Stopping: the iteration budget, or — when ``stall_window`` > 0 — *stagnation* (Filho & Lima
2009 name "the progress of the total mass of the school and the rate of the cost changes" as
termination signals; the paper itself stops on the budget).  Our criterion
(:func:`stagnated`): after at least ``max(stall_min_iterations, stall_window)`` iterations,
stop when over the last ``stall_window`` iterations BOTH (a) the best cost improved by at most
``stall_rel_tol`` of its value and (b) the school's total weight grew by at most
``stall_weight_tol`` per fish and iteration (feeding adds at most 1 per fish and iteration, so
this says "almost no fish found anything better").  Default off (``stall_window = 0``).

The operators are pure functions that take their random numbers as arguments, so that a plain
loop transcription of the equations can be checked against them draw for draw
(tests/unit/test_fss.py).

Tangible FSS (:func:`tangible_fss`): each MAV is one fish ``X = [x, y, z]`` (NED); each step
computes the new desired positions from the neighbours' relative positions and the measured
costs (everything the rules need — barycentre, instinctive vector — is a weighted sum of
*relative* positions, so a global frame is not needed; the simulation uses world coordinates
for convenience, with optional relative-localization noise), then moves the vehicles there
"with feasibility check" (:func:`move_with_feasibility_check`): two safety zones and two range
limits (Fig. 23), neighbours in camera view at the measuring positions.  An infeasible desired
configuration is repaired by the least-squares projection onto the limits
(:func:`project_configuration`, :func:`feasible_targets`; our choice, docs/PLANNERS.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from gcs.planners import constraints as C
from gcs.planners.fields import SignalField
from gcs.planners.model import (
    MavParams,
    State,
    TrackingGains,
    lee_control,
    min_jerk,
    min_jerk_duration,
    step,
)

CostFn = Callable[[np.ndarray], np.ndarray]
"""A cost over points (k, D) -> (k,), lower is better."""


@dataclass(frozen=True)
class FssParams:
    """FSS parameters; steps are fractions of the search range (per dimension)."""

    n_fish: int = 30
    iterations: int = 100
    step_ind_init: float = 0.1
    step_ind_final: float = 0.001
    step_vol_init: float | None = None  # None: 2 * step_ind_init
    step_vol_final: float | None = None  # None: 2 * step_ind_final
    w_scale: float = 5000.0
    w_min: float = 1.0
    stall_window: int = 0  # iterations; 0 = stop on the budget only
    stall_rel_tol: float = 1e-3
    stall_weight_tol: float = 0.05
    stall_min_iterations: int = 10

    @property
    def vol_init(self) -> float:
        return 2 * self.step_ind_init if self.step_vol_init is None else self.step_vol_init

    @property
    def vol_final(self) -> float:
        return 2 * self.step_ind_final if self.step_vol_final is None else self.step_vol_final


# ----------------------------------------------------------------------------------------------
# the operators (pure)


def individual_movement(
    x: np.ndarray,
    f: np.ndarray,
    step_ind: np.ndarray,
    u: np.ndarray,
    cost: CostFn,
    lo: np.ndarray,
    hi: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Operator 1.  x (k, D), f (k,), step_ind (D,) absolute, u (k, D) ~ U(-1, 1).

    Returns (x_new, f_new, dx, df) with df = f - f_new > 0 for improved fish, else 0.
    """
    cand = np.clip(x + step_ind * u, lo, hi)
    fc = cost(cand)
    better = fc < f
    x_new = np.where(better[:, None], cand, x)
    f_new = np.where(better, fc, f)
    dx = x_new - x
    df = np.where(better, f - fc, 0.0)
    return x_new, f_new, dx, df


def feeding(w: np.ndarray, df: np.ndarray, w_min: float, w_scale: float) -> np.ndarray:
    """Operator 2: W + df / max|df|, clipped to [w_min, w_scale]."""
    m = np.abs(df).max() if df.size else 0.0
    if m > 0:
        w = w + df / m
    return np.clip(w, w_min, w_scale)


def instinctive_vector(dx: np.ndarray, df: np.ndarray) -> np.ndarray:
    """Operator 3: I = sum(dx df) / sum(df) (zero when no fish improved)."""
    s = df.sum()
    if s <= 0:
        return np.zeros(dx.shape[1])
    return (dx * df[:, None]).sum(0) / s


def barycentre(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    return (x * w[:, None]).sum(0) / w.sum()


def volitive_displacement(
    x: np.ndarray, w: np.ndarray, weight_grew: bool, step_vol: np.ndarray, r: np.ndarray
) -> np.ndarray:
    """Operator 4: displacement of each fish, -/+ step_vol r (x - B)/|x - B|; r (k,) ~ U(0, 1)."""
    b = barycentre(x, w)
    d = x - b
    nrm = np.linalg.norm(d, axis=1, keepdims=True)
    unit = np.divide(d, nrm, out=np.zeros_like(d), where=nrm > 0)
    sign = -1.0 if weight_grew else 1.0
    return sign * step_vol * r[:, None] * unit


def stagnated(best: Sequence[float], weight: Sequence[float], n_fish: int, p: FssParams) -> bool:
    """The stagnation stop (module docstring): ``best`` = best cost after each iteration so far,
    ``weight`` = the school's total weight after each iteration (same length)."""
    W = p.stall_window
    t = len(best)
    if W <= 0 or t < max(p.stall_min_iterations, W) or t <= W:
        return False
    b0, b1 = best[t - 1 - W], best[t - 1]
    cost_stalled = (b0 - b1) <= p.stall_rel_tol * abs(b0)
    weight_stalled = (weight[t - 1] - weight[t - 1 - W]) <= p.stall_weight_tol * n_fish * W
    return bool(cost_stalled and weight_stalled)


def linear_decay(init: float, final: float, t: int, iterations: int) -> float:
    """Operator 5: the step after t of ``iterations`` linear decrements."""
    return init - (init - final) * t / max(iterations, 1)


# ----------------------------------------------------------------------------------------------
# basic FSS


@dataclass
class FssResult:
    best_x: np.ndarray
    best_f: float
    best_per_iteration: np.ndarray  # best cost found so far, after each iteration
    min_per_iteration: np.ndarray  # lowest cost measured within each iteration (Fig. 26)
    evaluations: int
    history_x: list[np.ndarray] = field(default_factory=list)
    iterations: int = 0  # iterations run
    stop_reason: str = "iterations"  # or "stagnation"


def fss_minimize(
    cost: CostFn,
    lo: Sequence[float],
    hi: Sequence[float],
    params: FssParams = FssParams(),
    rng: np.random.Generator | None = None,
    x0: np.ndarray | None = None,
    keep_history: bool = False,
) -> FssResult:
    """Minimise ``cost`` over the box [lo, hi] with standard FSS.

    Random draws per iteration, in this order: u (k, D) ~ U(-1, 1) for the individual movement,
    r (k,) ~ U(0, 1) for the volitive movement.  x0 (k, D) optional initial school (else uniform
    in the box, drawn first).
    """
    rng = np.random.default_rng(0) if rng is None else rng
    lo_a, hi_a = np.asarray(lo, float), np.asarray(hi, float)
    span = hi_a - lo_a
    k = params.n_fish if x0 is None else len(x0)
    x = rng.uniform(lo_a, hi_a, (k, len(lo_a))) if x0 is None else np.array(x0, float)
    f = cost(x)
    w = np.full(k, params.w_scale / 2)
    evals = k
    best_i = int(np.argmin(f))
    best_x, best_f = x[best_i].copy(), float(f[best_i])
    best_hist, min_hist, hist = [], [], [x.copy()] if keep_history else []
    w_hist: list[float] = []
    reason = "iterations"
    T = params.iterations
    for t in range(T):
        s_ind = linear_decay(params.step_ind_init, params.step_ind_final, t, T) * span
        s_vol = linear_decay(params.vol_init, params.vol_final, t, T) * span
        u = rng.uniform(-1.0, 1.0, x.shape)
        x, f_ind, dx, df = individual_movement(x, f, s_ind, u, cost, lo_a, hi_a)
        evals += k
        if f_ind.min() < best_f:
            best_x, best_f = x[int(np.argmin(f_ind))].copy(), float(f_ind.min())
        w_before = w.sum()
        w = feeding(w, df, params.w_min, params.w_scale)
        x = np.clip(x + instinctive_vector(dx, df), lo_a, hi_a)
        r = rng.uniform(0.0, 1.0, k)
        x = np.clip(x + volitive_displacement(x, w, w.sum() > w_before, s_vol, r), lo_a, hi_a)
        f = cost(x)
        evals += k
        if f.min() < best_f:
            best_x, best_f = x[int(np.argmin(f))].copy(), float(f.min())
        it_min = min(float(f_ind.min()), float(f.min()))
        best_hist.append(best_f)
        min_hist.append(it_min)
        w_hist.append(float(w.sum()))
        if keep_history:
            hist.append(x.copy())
        if stagnated(best_hist, w_hist, k, params):
            reason = "stagnation"
            break
    return FssResult(
        best_x, best_f, np.array(best_hist), np.array(min_hist), evals, hist, len(best_hist),
        reason,
    )  # fmt: skip


# ----------------------------------------------------------------------------------------------
# standard benchmark functions (minimum 0)


def sphere(x: np.ndarray) -> np.ndarray:
    return (np.asarray(x) ** 2).sum(-1)


def rastrigin(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x)
    return 10 * x.shape[-1] + (x**2 - 10 * np.cos(2 * np.pi * x)).sum(-1)


def rosenbrock(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x)
    return (100 * (x[..., 1:] - x[..., :-1] ** 2) ** 2 + (1 - x[..., :-1]) ** 2).sum(-1)


BENCHMARKS: dict[str, tuple[CostFn, float, float]] = {
    # name: (function, lower bound, upper bound) per dimension, the usual search boxes
    "sphere": (sphere, -100.0, 100.0),
    "rastrigin": (rastrigin, -5.12, 5.12),
    "rosenbrock": (rosenbrock, -30.0, 30.0),
}


# ----------------------------------------------------------------------------------------------
# tangible FSS


@dataclass(frozen=True)
class TangibleParams:
    """Parameters of the tangible FSS and its feasibility-checked motion.

    lo_m / hi_m: search box (north, east, down) NED [m]; steps are fractions of its size.
    dt_s: simulation step of the flights [s]; settle_s: extra time after the reference ends.
    rel_noise: relative-localization noise (std as a fraction of the distance; Table 1 ~0.2 %).
    face_neighbours: each MAV yaws towards the centroid of its neighbours at its new position
    (so that its camera keeps them in view); else the yaw is held.
    """

    fss: FssParams = FssParams(n_fish=3, iterations=40, step_ind_init=0.08, step_ind_final=0.01)
    lo_m: tuple[float, float, float] = (0.0, 0.0, -4.0)
    hi_m: tuple[float, float, float] = (6.5, 6.5, -0.5)
    dt_s: float = 0.05
    settle_s: float = 1.0
    rel_noise: float = 0.002
    face_neighbours: bool = True
    max_halvings: int = 5
    repair: str = "project"  # or "halve" (docs/PLANNERS.md "repair")
    # also require the cameras' links to be possible at 1/5 … 4/5 of the straight moves
    # (constraints.links_possible; the FSS flight, docs/PLANNERS.md "neighbours in camera view")
    path_links: bool = False


@dataclass
class MoveResult:
    state: State
    stopped: bool  # a hard limit would have broken: the swarm stopped (reverted)
    returned: bool  # the end configuration broke a soft limit: flown back to the start
    min_distance_m: float
    max_distance_m: float
    inner_violations: int
    hard_range_violations: int
    trajectory: np.ndarray  # (steps, n, 3)


def face_neighbours_yaw(p: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Yaw [rad] of each MAV towards the centroid of the others (p (n, 3) NED)."""
    n = len(p)
    if n < 2:
        return fallback.copy()
    c = (p.sum(0)[None, :] - p) / (n - 1)
    d = c - p
    yaw = np.arctan2(d[:, 1], d[:, 0])
    small = np.hypot(d[:, 0], d[:, 1]) < 1e-6
    return np.where(small, fallback, yaw)


def relative_anchor_offsets(
    p: np.ndarray, observations: Sequence[tuple[int, int, np.ndarray]], axes: int = 2
) -> np.ndarray:
    """Corrections (n, 3) [m] of the MAVs' odometry positions from camera-measured relative
    positions (our construction for the tangible FSS in flight; docs/PLANNERS.md "Visual
    anchor").

    p: (n, 3) positions NED [m] (odometry + launch point, possibly already corrected);
    observations: ``(i, j, r_ij)`` — MAV j's body origin seen from MAV i's, NED [m] (a ring
    detection of j's pattern by i's camera, rotated by i's attitude, minus j's pattern offset).
    Returns d minimising ``Σ |(p_j + d_j) − (p_i + d_i) − r_ij|²`` over the first ``axes``
    components (default north/east: the height comes from the sonar and does not drift), the
    **minimum-norm** solution: relative measurements fix only relative positions, so within
    each group of MAVs linked by observations the mean correction is zero (the swarm as a whole
    keeps its odometry position — the absolute drift is unobservable without an external
    reference, as in the paper), and a MAV without observations keeps d = 0."""
    p = np.asarray(p, float)
    n = len(p)
    d = np.zeros((n, 3))
    if not observations:
        return d
    A = np.zeros((len(observations), n))
    b = np.zeros((len(observations), axes))
    for k, (i, j, r) in enumerate(observations):
        A[k, j], A[k, i] = 1.0, -1.0
        b[k] = np.asarray(r, float)[:axes] - (p[j, :axes] - p[i, :axes])
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)  # minimum norm for a rank-deficient A
    d[:, :axes] = sol
    return d


def _config_ok(
    p: np.ndarray,
    yaw: np.ndarray,
    limits: C.LocalizationLimits,
    sensors: C.SwarmSensors | None,
    obstacles: Sequence[C.Obstacle],
) -> np.ndarray:
    """Soft feasibility of configurations p (..., n, 3)."""
    return C.check(p, yaw, limits, sensors, obstacles).soft_ok()


def _path_hard_ok(
    p0: np.ndarray,
    p1: np.ndarray,
    limits: C.LocalizationLimits,
    samples: int = 11,
    path_sensors: C.SwarmSensors | None = None,
) -> bool:
    """Inner zone and hard range along the synchronised straight moves p0 -> p1 (n, 3); with
    ``path_sensors`` also the links possible by the cameras at 1/5 … 4/5 of the moves."""
    n = len(p0)
    if path_sensors is not None and limits.fov_check and n > 1:
        s = np.linspace(0.0, 1.0, 6)[1:-1, None, None]
        if not C.links_possible(p0[None] + s * (p1 - p0)[None], path_sensors, limits.topology):
            return False
    od = C.off_diagonal(n)
    for s in np.linspace(0, 1, samples):
        d = C.pairwise_distances(p0 + s * (p1 - p0))
        if n > 1 and (d[od].min() < limits.safety_inner_m):
            return False
        if limits.topology == "all" and n > 1 and d[od].max() > limits.range_hard_m:
            return False
    return True


def project_configuration(
    desired: np.ndarray,
    limits: C.LocalizationLimits,
    lo: np.ndarray | None = None,
    hi: np.ndarray | None = None,
    margin_m: float = 0.15,
    p_from: np.ndarray | None = None,
    path_margin_m: float = 0.25,
    fov_tan: tuple[float, float] | None = None,
    maxiter: int = 60,
) -> np.ndarray | None:
    """Nearest configuration to ``desired`` (n, 3) that keeps the limits: the least-squares
    projection ``min Σ_i |t_i - d_i|²`` subject to, for every pair,

    * ``safety_outer + m <= |t_i - t_j|`` and (topology "all") ``|t_i - t_j| <= range_soft - m``;
    * with ``p_from`` (the current configuration): ``|r_ij(s)| >= safety_inner + m_path`` at
      s = 1/4, 1/2, 3/4 of the synchronised straight moves (the hard range along them holds
      when it holds at both ends: |r_ij(s)| is convex in s);
    * with ``fov_tan = (tan(h/2), tan(v/2))``: each MAV, yawed towards its neighbours'
      centroid (``face_neighbours_yaw``), has every neighbour inside a level forward camera's
      field of view: ``|lateral| <= forward tan(h/2)``, ``|dz| <= forward tan(v/2)``;
    * the box [lo, hi].

    Solved with SLSQP (scipy, analytic gradients for the distances, finite differences for the
    field of view) from ``desired``, else from ``p_from`` (a symmetric swap of two fish
    has a zero gradient at the desired configuration).  -> targets (n, 3), or None when SLSQP
    does not end feasible.  The repair of an infeasible desired configuration of the tangible FSS (our
    choice; the paper says only "with feasibility check"): translations keep every relative
    limit, so — unless the box binds — the projection keeps the swarm's mean move and changes
    only the fish's relative moves, by as little as the limits allow (docs/PLANNERS.md)."""
    from scipy.optimize import minimize

    d = np.asarray(desired, float)
    n = len(d)
    if n < 2:
        return d.copy() if lo is None else np.clip(d, lo, hi)
    ii, jj = np.triu_indices(n, 1)
    m = len(ii)
    r_lo2 = (limits.safety_outer_m + margin_m) ** 2
    r_hi2 = (limits.range_soft_m - margin_m) ** 2
    r_in2 = (limits.safety_inner_m + path_margin_m) ** 2
    upper = limits.topology == "all"
    svals = (0.25, 0.5, 0.75) if p_from is not None else ()
    r0 = None if p_from is None else (p_from[ii] - p_from[jj])

    def fun(z: np.ndarray) -> tuple[float, np.ndarray]:
        e = z - d.ravel()
        return float(e @ e), 2 * e

    def pair_grad(v: np.ndarray) -> np.ndarray:
        g = np.zeros((m, n, 3))
        g[np.arange(m), ii] = v
        g[np.arange(m), jj] = -v
        return g.reshape(m, -1)

    def cons(z: np.ndarray) -> np.ndarray:
        t = z.reshape(n, 3)
        dv = t[ii] - t[jj]
        q = (dv**2).sum(1)
        out = [q - r_lo2]
        if upper:
            out.append(r_hi2 - q)
        for s in svals:
            rs = (1 - s) * r0 + s * dv
            out.append((rs**2).sum(1) - r_in2)
        return np.concatenate(out)

    def cons_jac(z: np.ndarray) -> np.ndarray:
        t = z.reshape(n, 3)
        dv = t[ii] - t[jj]
        rows = [pair_grad(2 * dv)]
        if upper:
            rows.append(-pair_grad(2 * dv))
        for s in svals:
            rows.append(pair_grad(2 * s * ((1 - s) * r0 + s * dv)))
        return np.vstack(rows)

    constraints = [{"type": "ineq", "fun": cons, "jac": cons_jac}]
    if fov_tan is not None:
        th, tv = fov_tan
        off = ~np.eye(n, dtype=bool)

        def fov_cons(z: np.ndarray) -> np.ndarray:
            t = z.reshape(n, 3)
            c = (t.sum(0)[None, :] - t) / (n - 1)
            u = c[:, :2] - t[:, :2]
            u = u / np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-9)
            r = t[None, :, :] - t[:, None, :]  # r[i, j] = t_j - t_i
            fwd = r[..., 0] * u[:, None, 0] + r[..., 1] * u[:, None, 1]
            lat = -r[..., 0] * u[:, None, 1] + r[..., 1] * u[:, None, 0]
            dz = r[..., 2]
            g = [fwd * th - lat, fwd * th + lat, fwd * tv - dz, fwd * tv + dz]
            return np.concatenate([x[off] for x in g])

        constraints.append({"type": "ineq", "fun": fov_cons})
    bounds = None
    if lo is not None and hi is not None:
        bounds = list(zip(np.tile(lo, n), np.tile(hi, n), strict=True))
    starts = [d] if p_from is None else [d, np.asarray(p_from, float)]
    for x0 in starts:  # the current configuration: when SLSQP fails from the desired one
        res = minimize(
            fun,
            x0.ravel(),
            jac=True,
            method="SLSQP",
            bounds=bounds,
            constraints=constraints,
            options={"maxiter": maxiter, "ftol": 1e-9},
        )
        if not np.all(np.isfinite(res.x)):
            continue
        if min(float(np.min(c["fun"](res.x))) for c in constraints) < -1e-6:
            continue
        t = res.x.reshape(n, 3)
        return t if lo is None else np.clip(t, lo, hi)
    return None


def _forward_fov_tan(
    sensors: C.SwarmSensors | None, limits: C.LocalizationLimits, margin_rad: float
) -> tuple[float, float] | None:
    """(tan(h/2 - margin), tan(v/2 - margin)) of the narrowest camera when every MAV has one
    level forward camera (the case :func:`project_configuration` models); else None (the
    projection then ignores the field of view and the check of the candidates decides)."""
    if sensors is None or not limits.fov_check:
        return None
    fwd = C.FACINGS["forward"]
    cams = []
    for cs in sensors.cameras:
        if len(cs) != 1 or not np.allclose(cs[0].R_body_cam, fwd):
            return None
        cams.append(cs[0])
    h = min(c.fov_h_rad for c in cams) / 2 - margin_rad
    v = min(c.fov_v_rad for c in cams) / 2 - margin_rad
    if h <= 0 or v <= 0:
        return None
    return math.tan(h), math.tan(v)


def feasible_targets(
    p: np.ndarray,
    desired: np.ndarray,
    yaw: np.ndarray,
    limits: C.LocalizationLimits,
    sensors: C.SwarmSensors | None,
    obstacles: Sequence[C.Obstacle] = (),
    face: bool = True,
    max_halvings: int = 5,
    repair: str = "project",
    lo: np.ndarray | None = None,
    hi: np.ndarray | None = None,
    path_sensors: C.SwarmSensors | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Feasible targets for the desired configuration: the target configuration keeps the
    soft limits and the straight synchronised moves keep the hard ones.  -> (targets, yaws).

    ``repair="halve"``: scale each MAV's displacement (per vehicle, by halving) until feasible.
    ``repair="project"``: also try the least-squares projection of ``desired`` onto the
    distance limits (:func:`project_configuration`) and the halving of the moves towards it,
    and keep, of all the feasible candidates, the one nearest to ``desired``."""
    ps = path_sensors
    if repair == "halve":
        return _halve_targets(p, desired, yaw, limits, sensors, obstacles, face, max_halvings, ps)
    if repair != "project":
        raise ValueError(f"unknown repair {repair!r} (project or halve)")
    ok = _feasible_fn(p, yaw, limits, sensors, obstacles, face, ps)
    y = ok(desired)
    if y is not None:
        return np.array(desired, float), y
    cands = [_halve_targets(p, desired, yaw, limits, sensors, obstacles, face, max_halvings, ps)]
    fov = _forward_fov_tan(sensors, limits, math.radians(1.0)) if face else None
    proj = project_configuration(desired, limits, lo, hi, p_from=p, fov_tan=fov)
    if proj is not None:
        y = ok(proj)
        if y is not None:
            cands.append((proj, y))
        else:
            tgt, y = _halve_targets(p, proj, yaw, limits, sensors, obstacles, face, max_halvings,
                                    ps)  # fmt: skip
            cands.append((tgt, y))
    err = [float(((t - desired) ** 2).sum()) for t, _ in cands]
    return cands[int(np.argmin(err))]


def _feasible_fn(
    p: np.ndarray,
    yaw: np.ndarray,
    limits: C.LocalizationLimits,
    sensors: C.SwarmSensors | None,
    obstacles: Sequence[C.Obstacle],
    face: bool,
    path_sensors: C.SwarmSensors | None = None,
) -> Callable[[np.ndarray], np.ndarray | None]:
    def ok(tgt: np.ndarray) -> np.ndarray | None:
        y = face_neighbours_yaw(tgt, yaw) if face else yaw
        if bool(_config_ok(tgt, y, limits, sensors, obstacles)) and _path_hard_ok(
            p, tgt, limits, path_sensors=path_sensors
        ):
            return y
        return None

    return ok


def _halve_targets(
    p: np.ndarray,
    desired: np.ndarray,
    yaw: np.ndarray,
    limits: C.LocalizationLimits,
    sensors: C.SwarmSensors | None,
    obstacles: Sequence[C.Obstacle] = (),
    face: bool = True,
    max_halvings: int = 5,
    path_sensors: C.SwarmSensors | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    n = len(p)
    lam = np.ones(n)
    for _ in range(max_halvings + 1):
        tgt = p + lam[:, None] * (desired - p)
        y = face_neighbours_yaw(tgt, yaw) if face else yaw
        if bool(_config_ok(tgt, y, limits, sensors, obstacles)) and _path_hard_ok(
            p, tgt, limits, path_sensors=path_sensors
        ):
            return tgt, y
        # which vehicles take part in a violation: too close / too far pairs, or every mover
        d = C.pairwise_distances(tgt)
        od = C.off_diagonal(n)
        bad = od & ((d < limits.safety_outer_m) | (d > limits.range_soft_m))
        culprits = bad.any(axis=1)
        if not culprits.any():
            culprits = lam > 0
        lam = np.where(culprits, lam / 2, lam)
    return p.copy(), yaw.copy()


def move_with_feasibility_check(
    st: State,
    targets: np.ndarray,
    yaw_t: np.ndarray,
    limits: C.LocalizationLimits,
    prm: MavParams,
    gains: TrackingGains,
    dt: float,
    settle_s: float,
    sensors: C.SwarmSensors | None = None,
    obstacles: Sequence[C.Obstacle] = (),
    home: tuple[np.ndarray, np.ndarray] | None = None,
    return_tries: int = 3,
) -> MoveResult:
    """Fly the swarm (model (8) + geometric tracking) along synchronised min-jerk lines to
    ``targets``.  At every step the predicted configuration one braking distance ahead is
    checked against the inner safety zone and the hard range limit; if it would break them the
    swarm stops where it is (revert to the last feasible state).  At the end the soft limits
    must hold (both limits before the next step), else the swarm flies back to its start
    (``home``: the start of the first move of a chain of fly-backs, which kept the soft limits;
    at most ``return_tries`` fly-backs, after which the swarm stays where it is)."""
    p_start = st.p.copy()
    yaw_start = st.yaw.copy()
    home = (p_start, yaw_start) if home is None else home
    n = len(p_start)
    od = C.off_diagonal(n)
    T = float(min_jerk_duration(np.linalg.norm(targets - p_start, axis=1).max(), prm))
    steps = math.ceil((T + settle_s) / dt)
    traj = [st.p.copy()]
    dmin, dmax = np.inf, 0.0
    inner_v = range_v = 0
    stopped = False
    hold: np.ndarray | None = None
    horizon = 3.0 * prm.tau_att_s + 0.3  # [s] look-ahead for the stop decision
    for k in range(steps):
        if hold is None:
            pr, vr, ar = min_jerk(p_start, targets, np.asarray(T), k * dt)
            pred = st.p + st.v * horizon
            d = C.pairwise_distances(pred)
            if n > 1 and (
                d[od].min() < limits.safety_inner_m
                or (limits.topology == "all" and d[od].max() > limits.range_hard_m)
            ):
                hold = st.p + st.v * 0.5 * horizon
                stopped = True
        if hold is not None:
            pr, vr, ar = hold, np.zeros_like(hold), np.zeros_like(hold)
        r, pch, U = lee_control(st, pr, vr, ar, prm, gains)
        st = step(st, r, pch, yaw_t, U, prm, dt)
        traj.append(st.p.copy())
        if n > 1:
            d = C.pairwise_distances(st.p)[od]
            dmin, dmax = min(dmin, float(d.min())), max(dmax, float(d.max()))
            inner_v += int(d.min() < limits.safety_inner_m)
            if limits.topology == "all":
                range_v += int(d.max() > limits.range_hard_m)
    returned = False
    if return_tries > 0 and not bool(_config_ok(st.p, st.yaw, limits, sensors, obstacles)):
        back = move_with_feasibility_check(
            st, home[0], home[1], limits, prm, gains, dt, settle_s, None, (), home,
            return_tries - 1,
        )  # fmt: skip
        returned = True
        st = back.state
        traj.extend(back.trajectory[1:])
        dmin, dmax = min(dmin, back.min_distance_m), max(dmax, back.max_distance_m)
        inner_v += back.inner_violations
        range_v += back.hard_range_violations
    return MoveResult(st, stopped, returned, dmin, dmax, inner_v, range_v, np.array(traj))


@dataclass
class TangibleResult:
    best_f: float
    best_x: np.ndarray
    min_per_iteration: np.ndarray  # lowest (true) cost measured by a swarm member per iteration
    best_per_iteration: np.ndarray
    positions: np.ndarray  # (iterations+1, n, 3) measuring positions after each iteration
    trajectory: np.ndarray  # (steps, n, 3) the flown path
    min_distance_m: float
    max_distance_m: float
    inner_violations: int
    hard_range_violations: int
    stops: int
    returns: int
    soft_ok_at_measurements: float  # fraction of measuring configurations keeping soft limits
    iterations: int = 0  # iterations flown
    stop_reason: str = "iterations"  # or "stagnation" (:func:`stagnated`)


def tangible_fss(
    fieldf: SignalField,
    p0: np.ndarray,
    limits: C.LocalizationLimits,
    params: TangibleParams = TangibleParams(),
    prm: MavParams = MavParams(),
    gains: TrackingGains = TrackingGains(),
    sensors: C.SwarmSensors | None = None,
    rng: np.random.Generator | None = None,
    yaw0: np.ndarray | None = None,
    mover: Callable[[State, np.ndarray, np.ndarray], MoveResult] | None = None,
    measure: Callable[[np.ndarray], np.ndarray] | None = None,
    true_cost: Callable[[np.ndarray], np.ndarray] | None = None,
) -> TangibleResult:
    """Tangible FSS flown with the MAV model in a pure simulation loop (not the simulator), or
    — with ``mover`` (fly the swarm from a state to feasible targets + yaws, -> MoveResult),
    ``measure`` (the cost (13) measured at positions) and ``true_cost`` (the noise-free cost
    for the figures) — flown by real vehicles (gcs.experiments.flight_swarm).

    Per iteration (two flights, two measurements per MAV, as the two cost evaluations of the
    basic FSS): (1) each MAV flies to its individual-movement candidate and measures; a MAV
    whose cost did not improve counts its move as void (dx = 0, df = 0) and its next desired
    position is computed from where it was; (2) feeding, instinctive and volitive vectors from
    the relative positions and measured costs give the desired positions, the swarm flies there
    with the feasibility check and measures again.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    fp = params.fss
    lo, hi = np.asarray(params.lo_m, float), np.asarray(params.hi_m, float)
    span = hi - lo
    n = len(p0)
    yaw = np.zeros(n) if yaw0 is None else np.asarray(yaw0, float)
    if params.face_neighbours:
        yaw = face_neighbours_yaw(np.asarray(p0, float), yaw)
    st = State.hover(np.asarray(p0, float), yaw)
    meas = measure or (lambda p: fieldf.measure(p, rng))
    true_value = true_cost or fieldf.true_value
    f = meas(st.p)
    w = np.full(n, fp.w_scale / 2)
    tv0 = true_value(st.p)
    best_i = int(np.argmin(tv0))
    best_f, best_x = float(tv0[best_i]), st.p[best_i].copy()
    mins, bests, positions, traj = [], [], [st.p.copy()], [st.p.copy()]
    stats = {"dmin": np.inf, "dmax": 0.0, "inner": 0, "range": 0, "stops": 0, "returns": 0}
    soft_ok = [bool(_config_ok(st.p, st.yaw, limits, sensors, ()))]

    def fly(st: State, desired: np.ndarray) -> State:
        desired = np.clip(desired, lo, hi)
        tgt, ytgt = feasible_targets(
            st.p,
            desired,
            st.yaw,
            limits,
            sensors,
            (),
            params.face_neighbours,
            params.max_halvings,
            params.repair,
            lo,
            hi,
            sensors if params.path_links else None,
        )
        if mover is not None:
            mv = mover(st, tgt, ytgt)
        else:
            mv = move_with_feasibility_check(
                st, tgt, ytgt, limits, prm, gains, params.dt_s, params.settle_s, sensors
            )
        traj.extend(mv.trajectory[1:])
        stats["dmin"] = min(stats["dmin"], mv.min_distance_m)
        stats["dmax"] = max(stats["dmax"], mv.max_distance_m)
        stats["inner"] += mv.inner_violations
        stats["range"] += mv.hard_range_violations
        stats["stops"] += int(mv.stopped)
        stats["returns"] += int(mv.returned)
        return mv.state

    def noisy_rel(p: np.ndarray) -> np.ndarray:
        # positions as each MAV perceives them: relative-localization noise ~ distance
        if params.rel_noise <= 0:
            return p
        c = p.mean(0)
        d = np.linalg.norm(p - c, axis=1, keepdims=True)
        return p + params.rel_noise * d * rng.standard_normal(p.shape)

    w_hist: list[float] = []
    reason = "iterations"
    T = fp.iterations
    for t in range(T):
        s_ind = linear_decay(fp.step_ind_init, fp.step_ind_final, t, T) * span
        s_vol = linear_decay(fp.vol_init, fp.vol_final, t, T) * span
        x_old = st.p.copy()
        u = rng.uniform(-1.0, 1.0, (n, 3))
        st = fly(st, x_old + s_ind * u)
        f_cand = meas(st.p)
        it_true = [true_value(st.p)]
        better = f_cand < f
        dx = np.where(better[:, None], st.p - x_old, 0.0)
        df = np.where(better, f - f_cand, 0.0)
        f = np.where(better, f_cand, f)
        base = np.where(better[:, None], st.p, x_old)
        w_before = w.sum()
        w = feeding(w, df, fp.w_min, fp.w_scale)
        inst = instinctive_vector(dx, df)
        r = rng.uniform(0.0, 1.0, n)
        vol = volitive_displacement(noisy_rel(base), w, w.sum() > w_before, s_vol, r)
        st = fly(st, base + inst + vol)
        f = meas(st.p)
        tv = true_value(st.p)
        it_true.append(tv)
        it_all = np.concatenate(it_true)
        mins.append(float(it_all.min()))
        if tv.min() < best_f:
            best_f, best_x = float(tv.min()), st.p[int(np.argmin(tv))].copy()
        best_f = min(best_f, float(it_all.min()))
        bests.append(best_f)
        positions.append(st.p.copy())
        soft_ok.append(bool(_config_ok(st.p, st.yaw, limits, sensors, ())))
        w_hist.append(float(w.sum()))
        if stagnated(bests, w_hist, n, fp):
            reason = "stagnation"
            break
    return TangibleResult(
        best_f=best_f,
        best_x=best_x,
        min_per_iteration=np.array(mins),
        best_per_iteration=np.array(bests),
        positions=np.array(positions),
        trajectory=np.array(traj),
        min_distance_m=stats["dmin"],
        max_distance_m=stats["dmax"],
        inner_violations=stats["inner"],
        hard_range_violations=stats["range"],
        stops=stats["stops"],
        returns=stats["returns"],
        soft_ok_at_measurements=float(np.mean(soft_ok)),
        iterations=len(bests),
        stop_reason=reason,
    )


def basic_fss_on_field(
    fieldf: SignalField,
    p0: np.ndarray,
    params: TangibleParams = TangibleParams(),
    rng: np.random.Generator | None = None,
) -> FssResult:
    """Basic FSS with dimensionless particles on the same map and start (Fig. 26 reference):
    same fish count, box, steps and iterations; the costs are the noise-free field."""
    return fss_minimize(
        fieldf.true_value,
        params.lo_m,
        params.hi_m,
        params.fss,
        np.random.default_rng(0) if rng is None else rng,
        x0=np.asarray(p0, float),
    )
