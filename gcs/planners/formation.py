"""Leader–follower formation flight with localization-aware trajectory optimisation
(paper Sect. 6.1, eqs. 10–12).

Frames and units: world NED [m]; heading theta [rad] from north towards east; curvature k
[1/m] positive for right (clockwise) turns; q [m] positive to the right of the trajectory;
h [m] positive *up* (so z_NED = z_L - h); vertical speed w [m/s] positive up.

Leader (virtual).  The optimisation vector holds piecewise-constant controls: tangential speed
v, vertical speed w (the paper's second velocity, "normal" to the ground plane) and curvature
k over N short steps of dt = 0.1 s and M long steps of variable length delta (layout
``[v(N+M), w(N+M), k(N+M), delta(M)]``; the paper interleaves them, the order is immaterial).
States follow from the controls in closed form (constant-curvature arcs, constant climb rate):
a kinematic model whose limits (speed, curvature -> lateral acceleration v^2 k) keep it
trackable by the MAV model (8); :func:`replay_through_model` checks that by flying the
followers' trajectories with model (8) and the geometric tracking controller.

Followers' desired states, eq. (10): follower i sits p_i behind along the leader's path (arc
length), sigma q_i to the side and h_i above it, with the leader's heading there.

Temporary change of shape (``sigma``, our addition for the paper's "only if it is enforced by
environmental constraints, e.g. in narrow passages"): at every sample of the leader's path the
lateral offsets are scaled by the largest ``sigma`` in ``[sigma_min, 1]`` for which the hull
segment keeps ``clear_req`` (default r_s) from every obstacle (``constraints.shape_scale``,
closed form for circles).  sigma = 1 everywhere the environment leaves room, so the shape changes exactly
where (and as much as) the obstacles force it; ``sigma_min`` keeps every pair of members at
least ``d_safe + pair_margin`` apart.  The leader's cost pays ``gamma * integral (1 - sigma) dt``
so it prefers routes that keep the shape.

Leader cost, eq. (11): the followers' positions are projected onto the plane orthogonal to the
leader's trajectory, giving (for vertical cylinders) the lateral segment [sigma q_min,
sigma q_max]; its clearance d to obstacle l is penalised as ``(min{0, (d - R_hull) / d})^2`` —
our reading of (11), in the same form as (12): zero once the obstacle is R_hull away from the
hull, growing to infinity as it reaches the hull (an obstacle between members would break direct
visibility) — plus ``alpha * sum(delta)`` (time to reach the target).  Constraints: the final
point inside the target region; hull clearance >= clear_req - 5 cm at every sample (so the
members' desired states keep r_s from the obstacles); the leader's limits derived from the
followers' (:func:`leader_limits`) as box bounds.

Follower cost, eq. (12): obstacle term with detection radius r_s and avoidance radius r_a
(``(min{0, (d - r_s)/(d - r_a)})^2``, constraint d >= r_a), the other members as dynamic
obstacles, ``beta * (sum |x_d - x|^2 + sum (theta_d - theta)^2)``.  The members' problems are
solved *jointly* in one SLSQP call (the sum of the n costs (12); the pair terms then use the
current iterate of the other members instead of their previous plans), with the hard pair
constraint ``d_ij >= d_safe`` at every step — our choice: one call instead of n (the solver's
per-call overhead dominates at this size) and collisions excluded by a constraint, not only a
penalty.

Both problems are solved with scipy's SLSQP; the gradients are forward differences of a batch
evaluated by one compiled call (``_formation_kernels``, numba; the numpy functions here are the
readable reference they are tested against), warm-started from the shifted previous solution
(receding horizon, :class:`FormationMPC`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import Bounds, minimize

from gcs.planners import _formation_kernels as K
from gcs.planners import constraints as C
from gcs.planners.model import MavParams, State, TrackingGains, lee_control, step

# ----------------------------------------------------------------------------------------------
# parameters


@dataclass(frozen=True)
class Member:
    """A formation member: p [m] behind, q [m] right, h [m] above the leader's path (10)."""

    p: float = 0.0
    q: float = 0.0
    h: float = 0.0
    cameras: tuple[C.Camera, ...] = ()


@dataclass(frozen=True)
class FormationParams:
    """Parameters (paper values where it gives them: dt = 0.1 s, alpha = beta = 1).

    d_safe_m: members' safety distance [m] (hard pair constraint of the followers' problem);
    pair_margin_m: extra distance kept by the shape change and the pair term of (12);
    sigma_min: smallest lateral scale of the shape (raised so that pairs keep
    d_safe + pair_margin); gamma: cost per second of full compression; clear_req_m: the
    hull's required clearance (None = r_s); sigma_rate_per_m: how fast the members' shape
    scale may change along the path [1/m] (:func:`smooth_sigma`).
    """

    n_short: int = 6
    n_long: int = 4
    dt_s: float = 0.1
    delta_min_s: float = 0.05
    delta_max_s: float = 4.0
    alpha: float = 1.0
    beta: float = 1.0
    r_hull_m: float = 0.6
    r_s_m: float = 0.5
    r_a_m: float = 0.25
    v_max_m_s: float = 1.0  # each follower's limits
    v_min_m_s: float = 0.05
    k_max_1_m: float = 1.5
    w_max_m_s: float = 0.3
    long_samples: int = 8
    initial_maxiter: int = 60
    mpc_maxiter: int = 6
    follower_maxiter: int = 6
    d_safe_m: float = 0.6
    pair_margin_m: float = 0.1
    sigma_min: float = 0.5
    gamma: float = 10.0
    clear_req_m: float | None = None
    follower_speed_factor: float = 1.3
    sigma_rate_per_m: float = 0.25


# ----------------------------------------------------------------------------------------------
# leader limits (paper Sect. 6.1)


def leader_limits(
    q: Sequence[float],
    k_max: Sequence[float],
    v_max: Sequence[float] | None = None,
    v_min: Sequence[float] | None = None,
) -> tuple[float, float, float, float]:
    """Control bounds of the leader from every follower's limits -> (k_min, k_max, v_min, v_max).

    A follower at right offset q turns about the same ICC with the same angular rate: its speed
    is v (1 - q k) and its curvature k / (1 - q k).  With the paper's q positive towards the
    inside of the turn this gives the paper's ``k_L,max = min k_i,max / (1 + q_i k_i,max)``,
    ``k_L,min = max -k_i,max / (1 - q_i k_i,max)``; in our sign convention only the inner side
    of each turn binds: ``k_L,max = min k_i,max / (1 + max(q_i, 0) k_i,max)``,
    ``k_L,min = max -k_i,max / (1 + max(-q_i, 0) k_i,max)``.  The speed bounds are the paper's
    ``v_L,max = min v_i,max / (1 + |q_i| k_L)`` and ``v_L,min = max v_i,min / (1 - |q_i| k_L)``
    evaluated at the largest admissible |k_L| (so they hold for every curvature in the bounds;
    on straight segments the paper's ``min v_i,max`` / ``max v_i,min`` are looser).
    """
    qa, ka = np.asarray(q, float), np.asarray(k_max, float)
    kmax = float(np.min(ka / (1 + np.maximum(qa, 0) * ka)))
    kmin = float(np.max(-ka / (1 + np.maximum(-qa, 0) * ka)))
    kb = max(kmax, -kmin)
    vmax_a = np.full_like(qa, np.inf) if v_max is None else np.asarray(v_max, float)
    vmin_a = np.zeros_like(qa) if v_min is None else np.asarray(v_min, float)
    vL_max = float(np.min(vmax_a / (1 + np.abs(qa) * kb)))
    vL_min = float(np.max(vmin_a / np.maximum(1 - np.abs(qa) * kb, 1e-6)))
    return kmin, kmax, vL_min, vL_max


def follower_speed_factor(q: np.ndarray, k: np.ndarray) -> np.ndarray:
    """v_i / v_L = 1 - q_i k (same ICC, same angular rate)."""
    return 1.0 - np.asarray(q)[..., None] * np.asarray(k)[..., None, :]


def sigma_floor(members: Sequence[Member], d_min_m: float, floor: float) -> float:
    """Smallest lateral scale keeping every pair >= d_min_m apart: for a pair with offsets
    (dp, dq, dh) the scaled distance sqrt(dp^2 + (sigma dq)^2 + dh^2) >= d_min_m."""
    s = floor
    for i, a in enumerate(members):
        for b in members[i + 1 :]:
            dq = abs(a.q - b.q)
            rest = d_min_m**2 - (a.p - b.p) ** 2 - (a.h - b.h) ** 2
            if rest > 0:
                s = max(s, math.sqrt(rest) / dq if dq > 1e-9 else 1.0)
    return min(s, 1.0)


# ----------------------------------------------------------------------------------------------
# kinematics


def arc_advance(
    x: np.ndarray,
    y: np.ndarray,
    z: np.ndarray,
    th: np.ndarray,
    v: np.ndarray,
    w: np.ndarray,
    k: np.ndarray,
    t: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """State after time t [s] with constant v [m/s], w [m/s up], k [1/m] (NED, closed form)."""
    dth = v * k * t
    th1 = th + dth
    s = v * t
    small = np.abs(dth) < 1e-6
    ks = np.where(small, 1.0, k)
    dx = np.where(small, s * np.cos(th + dth / 2), (np.sin(th1) - np.sin(th)) / ks)
    dy = np.where(small, s * np.sin(th + dth / 2), -(np.cos(th1) - np.cos(th)) / ks)
    return x + dx, y + dy, z - w * t, th1


@dataclass
class Rollout:
    """Sampled states: pos (B, K, 3) NED, th (B, K), t (B, K) [s], arc length s (B, K)."""

    pos: np.ndarray
    th: np.ndarray
    t: np.ndarray
    s: np.ndarray


def rollout(
    x0: np.ndarray, v: np.ndarray, w: np.ndarray, k: np.ndarray, dur: np.ndarray, sub: int
) -> Rollout:
    """Roll out piecewise-constant controls (B, S) with durations (B, S) from x0 = (x, y, z,
    theta) (shape (4,) or one per batch element (B, 4)); ``sub`` samples per segment (the last
    at its end).  Compiled (``_formation_kernels.rollout_k``; it runs a few times every MPC
    step); :func:`rollout_reference` is the numpy version it is tested against."""
    v = np.asarray(v, float)
    B, S = v.shape
    x0s = np.ascontiguousarray(np.broadcast_to(np.asarray(x0, float), (B, 4)))
    return Rollout(*K.rollout_k(x0s, v, np.asarray(w, float), np.asarray(k, float),
                                np.asarray(dur, float), np.full(S, sub, np.int64)))  # fmt: skip


def rollout_reference(
    x0: np.ndarray, v: np.ndarray, w: np.ndarray, k: np.ndarray, dur: np.ndarray, sub: int
) -> Rollout:
    """:func:`rollout` in numpy, vectorised over segments: headings and segment displacements
    are cumulative sums of the closed-form arcs."""
    B, S = v.shape
    x0 = np.broadcast_to(np.asarray(x0, float), (B, 4))
    dth = v * k * dur
    th_start = x0[:, 3:4] + np.concatenate([np.zeros((B, 1)), np.cumsum(dth, 1)[:, :-1]], 1)
    ex, ey, ez, _ = arc_advance(0.0, 0.0, 0.0, th_start, v, w, k, dur)
    zero = np.zeros((B, 1))
    sx = x0[:, :1] + np.concatenate([zero, np.cumsum(ex, 1)[:, :-1]], 1)
    sy = x0[:, 1:2] + np.concatenate([zero, np.cumsum(ey, 1)[:, :-1]], 1)
    sz = x0[:, 2:3] + np.concatenate([zero, np.cumsum(ez, 1)[:, :-1]], 1)
    fr = np.arange(1, sub + 1) / sub
    tj = dur[..., None] * fr  # (B, S, sub)
    px, py, pz, pth = arc_advance(
        sx[..., None],
        sy[..., None],
        sz[..., None],
        th_start[..., None],
        v[..., None],
        w[..., None],
        k[..., None],
        tj,
    )
    t_start = np.concatenate([zero, np.cumsum(dur, 1)[:, :-1]], 1)
    seg_len = np.abs(v) * dur
    s_start = np.concatenate([zero, np.cumsum(seg_len, 1)[:, :-1]], 1)
    pos = np.stack([px, py, pz], -1).reshape(B, S * sub, 3)
    return Rollout(
        pos,
        pth.reshape(B, S * sub),
        (t_start[..., None] + tj).reshape(B, S * sub),
        (s_start[..., None] + np.abs(v)[..., None] * tj).reshape(B, S * sub),
    )


def _extend(p: Any, dp: Any, x: np.ndarray, x0: float) -> np.ndarray:
    """p(x) for x >= x0, its tangent line below x0 (keeps a gradient inside obstacles)."""
    xc = np.maximum(x, x0)
    return np.where(x >= x0, p(xc), p(x0) + dp(x0) * (x - x0))


def penalty_11(d: np.ndarray, r_hull: float, d0: float = K.PENALTY_D0) -> np.ndarray:
    """(min{0, (d - R_hull)/d})^2 (see module docstring); below d0 continued linearly."""
    return _extend(
        lambda x: np.minimum(0.0, (x - r_hull) / x) ** 2,
        lambda x: 2 * np.minimum(0.0, (x - r_hull) / x) * (r_hull / x**2),
        d,
        d0,
    )


def penalty_12(d: np.ndarray, r_s: float, r_a: float, e0: float = K.PENALTY_D0) -> np.ndarray:
    """(min{0, (d - r_s)/(d - r_a)})^2; below d = r_a + e0 continued linearly."""
    return _extend(
        lambda x: np.minimum(0.0, (x - r_s) / (x - r_a)) ** 2,
        lambda x: 2 * np.minimum(0.0, (x - r_s) / (x - r_a)) * ((r_s - r_a) / (x - r_a) ** 2),
        d,
        r_a + e0,
    )


# ----------------------------------------------------------------------------------------------
# batched finite-difference SLSQP


_BLAS: Any = None


def single_thread_blas() -> Any:
    """Context limiting BLAS to one thread (threadpoolctl).  SciPy's SLSQP solves tiny dense
    subproblems; on a loaded machine multi-threaded BLAS made them many times slower."""
    global _BLAS
    if _BLAS is None:
        from threadpoolctl import ThreadpoolController

        _BLAS = ThreadpoolController()
    return _BLAS.limit(limits=1, user_api="blas")


def _sqp(
    fd: Any,
    x0: np.ndarray,
    bounds: Any,
    has_cons: bool,
    maxiter: int,
    h: float = 1e-6,
    fg: Any = None,
) -> np.ndarray:
    """SLSQP with ``fd(x, hs) -> (f, grad (D,), g (m,), jac (m, D))`` giving the cost, the
    inequality constraints (>= 0) and their forward differences with steps hs (D,) in one call
    (steps point away from the upper bound so that every probe stays inside the box).
    ``fg(x) -> (f, g)``, when given, evaluates without derivatives (SLSQP's line search asks
    for values only).  bounds: a list of (lo, hi) or a :class:`scipy.optimize.Bounds`."""
    if not isinstance(bounds, Bounds):
        bounds = Bounds(np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds]))
    lo, hi = bounds.lb, bounds.ub
    cache: dict[str, Any] = {}
    seen: dict[str, Any] = {}  # the best point evaluated: feasible (within tol) and lowest f

    def values(x: np.ndarray) -> tuple[Any, ...]:
        key = x.tobytes()
        if cache.get("key") != key:
            cache.clear()
            cache["key"] = key
            if fg is None:
                hs = np.where(x + h <= hi, h, -h)
                cache["d"] = fd(x, hs)
                cache["v"] = (cache["d"][0], cache["d"][2])
            else:
                cache["v"] = fg(x)
            rank = _rank(*cache["v"], has_cons)
            if "best" not in seen or rank < seen["best"][0]:
                seen["best"] = (rank, x.copy())
        return cache["v"]

    def derivs(x: np.ndarray) -> tuple[Any, ...]:
        values(x)
        if "d" not in cache:
            hs = np.where(x + h <= hi, h, -h)
            cache["d"] = fd(x, hs)
        return cache["d"]

    cons = []
    if has_cons:
        cons.append({"type": "ineq", "fun": lambda x: values(x)[1], "jac": lambda x: derivs(x)[3]})
    with single_thread_blas():
        res = minimize(
            lambda x: float(values(x)[0]),
            np.clip(x0, lo, hi),
            jac=lambda x: derivs(x)[1],
            bounds=bounds,
            constraints=cons,
            method="SLSQP",
            options={"maxiter": maxiter, "ftol": 1e-6},
        )
    x = np.clip(res.x, lo, hi)
    # SciPy's SLSQP returns its last iterate; after a failed line search ("positive
    # directional derivative") that can be far worse than a point it evaluated before (seen
    # in turnarounds: from a feasible start to delta_min, 8 m short of the target) -> the
    # best point evaluated: feasible (violations summing to <= 1e-3) with the lowest cost
    final = _rank(*values(x), has_cons)
    return x if final <= seen["best"][0] else seen["best"][1]


def _rank(f: float, g: np.ndarray, has_cons: bool, tol: float = 1e-3) -> tuple[bool, float, float]:
    """Order of points for :func:`_sqp`: feasible first (constraint violations summing to at
    most tol), then the smaller violation, then the lower cost."""
    viol = float(-np.minimum(np.asarray(g, float), 0.0).sum()) if has_cons else 0.0
    bad = viol > tol
    return (bad, viol if bad else 0.0, float(f))


def batched_fd(fg_b: Any) -> Any:
    """``fd(x, hs)`` for :func:`_sqp` from a batch evaluation ``fg_b(X (B, D)) -> (f (B,),
    g (B, m))``: one call on x and its D perturbations."""

    def fd(x: np.ndarray, hs: np.ndarray) -> tuple[Any, ...]:
        D = len(x)
        X = np.repeat(x[None], D + 1, axis=0)
        X[np.arange(1, D + 1), np.arange(D)] += hs
        f, g = fg_b(X)
        return f[0], (f[1:] - f[0]) / hs, g[0], ((g[1:] - g[0]) / hs[:, None]).T

    return fd


def _fd_solve(
    fg_b: Any, x0: np.ndarray, bounds: list[tuple[float, float]], has_cons: bool, maxiter: int
) -> np.ndarray:
    """:func:`_sqp` with forward differences of a batch evaluation (:func:`batched_fd`)."""
    return _sqp(batched_fd(fg_b), x0, bounds, has_cons, maxiter)


# ----------------------------------------------------------------------------------------------
# the planner


@dataclass
class FormationRun:
    """Outcome of :func:`fly_formation` (offline receding-horizon simulation)."""

    times_s: np.ndarray  # (T,)
    leader: np.ndarray  # (T, 4) x, y, z, theta of the virtual leader
    members: np.ndarray  # (T, n, 3) executed member positions (kinematic)
    members_yaw: np.ndarray  # (T, n)
    desired: np.ndarray  # (T, n, 3) desired positions (10)
    initial_plan: np.ndarray  # (K, 3) the first leader plan
    hull_contours: list[np.ndarray]  # [(2, 3)] hull segments along the initial plan
    initial_plan_ms: float
    step_ms: np.ndarray
    legs_reached: list[bool]
    sigma: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (T,) shape scale
    extra: dict[str, Any] = field(default_factory=dict)


class FormationPlanner:
    """Leader plan (11) + followers (12); the receding horizon is :class:`FormationMPC`."""

    def __init__(
        self,
        members: Sequence[Member],
        obstacles: Sequence[C.Obstacle],
        prm: FormationParams = FormationParams(),
    ):
        self.members = list(members)
        self.prm = prm
        self.obstacles = list(obstacles)
        self.cs, self.rs = C.circles_of(obstacles)  # the numpy references' cylinders
        self.ov, self.onv, self.orad = C.obstacle_arrays(obstacles)
        q = np.array([m.q for m in self.members])
        self.q = q
        self.qmin, self.qmax = float(min(q.min(), 0.0)), float(max(q.max(), 0.0))
        n = len(q)
        self.kmin, self.kmax, self.vmin, self.vmax = leader_limits(
            q, [prm.k_max_1_m] * n, [prm.v_max_m_s] * n, [prm.v_min_m_s] * n
        )
        self.S = prm.n_short + prm.n_long
        self.c_req = prm.r_s_m if prm.clear_req_m is None else prm.clear_req_m
        self.sigma_min = sigma_floor(self.members, prm.d_safe_m + prm.pair_margin_m, prm.sigma_min)
        self.X: np.ndarray | None = None
        self.delta_hi = prm.delta_max_s  # the current leg's bound (:meth:`leg_delta_max`)
        # starts of a leg's initial plan, tried in turn until one is feasible: (turn, bend)
        # of :meth:`initial_guess` -- the greedy pursuit, bent to each side, then forced
        # round each way (one of them is the long way round: a turnaround whose short way is
        # blocked by an obstacle; a start equal to one tried before is skipped)
        self.initial_starts: list[tuple[int, float]] = [
            (0, 0.0), (0, 0.3), (0, -0.3), (1, 0.0), (-1, 0.0),
        ]  # fmt: skip
        self._lb: Bounds | None = None
        self._fb: Bounds | None = None
        self._warm_kernels()

    def _warm_kernels(self) -> None:
        """Load (or compile, the first time on a machine) the numba kernels now, so that the
        one-off cost is not counted as planning time."""
        x0 = np.zeros(4)
        X = self.initial_guess(x0, np.array([1.0, 0.0, 0.0]))
        self.leader_fd(X, np.full(len(X), 1e-6), x0, np.zeros(3), 1.0)
        self._leader_values(X, x0, np.zeros(3), 1.0)
        self._leader_rollout(X[None], x0)
        self.sigma_of(np.zeros((1, 3)), np.zeros(1))
        n, N = len(self.members), self.prm.n_short
        self.followers_eval(np.zeros((1, 3 * N * n)) + 0.1, np.zeros((n, 4)) + np.arange(n)[:, None],
                            np.zeros((n, N, 3)), np.zeros((n, N)))  # fmt: skip

    # -- leader -------------------------------------------------------------------------------
    def _unpack(self, X: np.ndarray) -> tuple[np.ndarray, ...]:
        S, M, N = self.S, self.prm.n_long, self.prm.n_short
        v, w, k = X[:, :S], X[:, S : 2 * S], X[:, 2 * S : 3 * S]
        dl = X[:, 3 * S : 3 * S + M]
        dur = np.concatenate([np.full((len(X), N), self.prm.dt_s), dl], 1)
        return v, w, k, dur

    def _leader_rollout(self, X: np.ndarray, x0: np.ndarray) -> Rollout:
        """Samples of the leader's plans X (B, D) from x0 (4,): each short step once, each long
        step ``long_samples`` times (compiled, one pass)."""
        v, w, k, dur = self._unpack(X)
        N, M = self.prm.n_short, self.prm.n_long
        nsub = np.r_[np.ones(N, np.int64), np.full(M, self.prm.long_samples, np.int64)]
        x0s = np.ascontiguousarray(np.broadcast_to(np.asarray(x0, float), (len(X), 4)))
        return Rollout(*K.rollout_k(x0s, np.ascontiguousarray(v), np.ascontiguousarray(w),
                                    np.ascontiguousarray(k), dur, nsub))  # fmt: skip

    def _leader_rollout_reference(self, X: np.ndarray, x0: np.ndarray) -> Rollout:
        """:meth:`_leader_rollout` from :func:`rollout_reference` (numpy)."""
        v, w, k, dur = self._unpack(X)
        N = self.prm.n_short
        rollout = rollout_reference
        short = rollout(x0, v[:, :N], w[:, :N], k[:, :N], dur[:, :N], 1)
        end = np.stack(
            [short.pos[:, -1, 0], short.pos[:, -1, 1], short.pos[:, -1, 2], short.th[:, -1]], 1
        )
        # long part: roll out all batch elements from their own short-horizon end states
        lr = rollout(end, v[:, N:], w[:, N:], k[:, N:], dur[:, N:], self.prm.long_samples)
        return Rollout(
            np.concatenate([short.pos, lr.pos], 1),
            np.concatenate([short.th, lr.th], 1),
            np.concatenate([short.t, short.t[:, -1:] + lr.t], 1),
            np.concatenate([short.s, short.s[:, -1:] + lr.s], 1),
        )

    def _sample_weights(self, X: np.ndarray) -> np.ndarray:
        """Duration [s] each rollout sample stands for (dt short, delta/long_samples long)."""
        _, _, _, dur = self._unpack(X)
        N, L = self.prm.n_short, self.prm.long_samples
        return np.concatenate([dur[:, :N], np.repeat(dur[:, N:] / L, L, axis=1)], 1)

    def sigma_of(self, pos: np.ndarray, th: np.ndarray) -> np.ndarray:
        """Shape scale at leader states pos (..., 3), th (...) (``constraints.shape_scale``
        with this planner's values; compiled, true polygon distances)."""
        th = np.asarray(th, float)
        P = np.ascontiguousarray(np.asarray(pos, float).reshape(-1, pos.shape[-1]))
        out = K.sigma_batch(P, th.reshape(-1), self.qmin, self.qmax, self.ov, self.onv,
                            self.orad, self.c_req, self.sigma_min)  # fmt: skip
        return out.reshape(th.shape)

    def obstacle_clearance(self, pos: np.ndarray) -> np.ndarray:
        """Signed horizontal clearance [m] of points pos (..., 2+) NED to each obstacle
        (..., n_o) (compiled; cylinders and the true polygons)."""
        P = np.ascontiguousarray(np.asarray(pos, float).reshape(-1, pos.shape[-1]))
        return K.point_dist_batch(P, self.ov, self.onv, self.orad).reshape(
            *pos.shape[:-1], len(self.orad)
        )

    def hull_clearance_of(self, pos: np.ndarray, th: np.ndarray, sg: np.ndarray) -> np.ndarray:
        """Signed clearance [m] of the compressed hull segments [sg qmin, sg qmax] through
        pos (..., 3) at th (...) to each obstacle (..., n_o) (compiled)."""
        th = np.asarray(th, float)
        sg = np.broadcast_to(np.asarray(sg, float), th.shape).reshape(-1)
        P = np.ascontiguousarray(np.asarray(pos, float).reshape(-1, pos.shape[-1]))
        out = K.hull_dist_batch(P, th.reshape(-1), sg * self.qmin, sg * self.qmax, self.ov,
                                self.onv, self.orad)  # fmt: skip
        return out.reshape(*th.shape, len(self.orad))

    def leader_cost(self, X: np.ndarray, x0: np.ndarray, ro: Rollout | None = None) -> np.ndarray:
        """Eq. (11) (+ the shape term) for a batch of optimisation vectors X (B, D) — the numpy
        reference of ``_formation_kernels.leader_eval`` (cylinders; see
        ``constraints.circles_of``)."""
        ro = self._leader_rollout(X, x0) if ro is None else ro
        sg = C.shape_scale(
            ro.pos, ro.th, self.qmin, self.qmax, self.cs, self.rs, self.c_req, self.sigma_min
        )
        d = C.hull_clearance(ro.pos, ro.th, sg * self.qmin, sg * self.qmax, self.cs, self.rs)
        obst = penalty_11(d, self.prm.r_hull_m).sum(axis=(1, 2))
        shape = self.prm.gamma * ((1 - sg) * self._sample_weights(X)).sum(1)
        return obst + shape + self.prm.alpha * X[:, 3 * self.S :].sum(1)

    def leader_constraints(
        self,
        X: np.ndarray,
        x0: np.ndarray,
        target: np.ndarray,
        r_target: float,
        ro: Rollout | None = None,
    ) -> np.ndarray:
        """>= 0: final point in the target region; per obstacle, the compressed hull keeps
        clear_req - 5 cm at every sample.  The followers' limits enter as box bounds."""
        ro = self._leader_rollout(X, x0) if ro is None else ro
        fin = ro.pos[:, -1, :2]
        g_t = r_target**2 - ((fin - target[:2]) ** 2).sum(1)
        sg = C.shape_scale(
            ro.pos, ro.th, self.qmin, self.qmax, self.cs, self.rs, self.c_req, self.sigma_min
        )
        d = C.hull_clearance(ro.pos, ro.th, sg * self.qmin, sg * self.qmax, self.cs, self.rs)
        g_h = (d.min(axis=1) - self.c_req + 0.05) if d.size else np.zeros((len(X), 0))
        return np.concatenate([g_t[:, None], g_h], 1)

    def leader_eval(
        self, X: np.ndarray, x0: np.ndarray, target: np.ndarray, r_target: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Cost and constraints of the leader for a batch, compiled (``leader_eval`` kernel)."""
        p = self.prm
        return K.leader_eval(
            np.ascontiguousarray(X, dtype=float),
            np.asarray(x0, float),
            p.n_short,
            p.n_long,
            p.dt_s,
            p.long_samples,
            self.qmin,
            self.qmax,
            self.ov,
            self.onv,
            self.orad,
            p.r_hull_m,
            p.alpha,
            p.gamma,
            self.c_req,
            self.sigma_min,
            np.asarray(target, float),
            float(r_target),
            0.05,
        )

    def _leader_values(
        self, x: np.ndarray, x0: np.ndarray, target: np.ndarray, r_target: float
    ) -> tuple[float, np.ndarray]:
        f, g = self.leader_eval(x[None], x0, target, r_target)
        return float(f[0]), g[0]

    def leader_fd(
        self, x: np.ndarray, hs: np.ndarray, x0: np.ndarray, target: np.ndarray, r_target: float
    ) -> tuple[Any, ...]:
        """Cost, gradient, constraints and Jacobian of the leader at x by forward differences
        (compiled, segment prefixes reused: ``_formation_kernels.leader_fd``)."""
        p = self.prm
        return K.leader_fd(
            np.asarray(x, float), hs, np.asarray(x0, float), p.n_short, p.n_long, p.dt_s,
            p.long_samples, self.qmin, self.qmax, self.ov, self.onv, self.orad, p.r_hull_m,
            p.alpha, p.gamma, self.c_req, self.sigma_min, np.asarray(target, float),
            float(r_target), 0.05,
        )  # fmt: skip

    def _bounds(self) -> Bounds:
        if self._lb is None:
            b = self._bounds_list()
            self._lb = Bounds(np.array([x[0] for x in b]), np.array([x[1] for x in b]))
        return self._lb

    def _bounds_list(self) -> list[tuple[float, float]]:
        p, S, M = self.prm, self.S, self.prm.n_long
        return (
            [(self.vmin, self.vmax)] * S
            + [(-p.w_max_m_s, p.w_max_m_s)] * S
            + [(self.kmin, self.kmax)] * S
            + [(p.delta_min_s, self.delta_hi)] * M
        )

    def _pursuit_length(self, x0: np.ndarray, target: np.ndarray, turn: int = 0) -> float:
        """Path length [m] of a pursuit of the target: the turn towards it at the largest
        admissible curvature (the short way round, or ``turn`` = +1 right / -1 left) plus
        the straight distance (an estimate: the turn's displacement is neglected)."""
        dvec = target[:2] - x0[:2]
        err0 = (math.atan2(dvec[1], dvec[0]) - x0[3] + math.pi) % (2 * math.pi) - math.pi
        if turn and err0 * turn < 0:
            err0 += turn * 2 * math.pi
        kb = max(min(self.kmax, -self.kmin), 1e-3)
        return float(np.linalg.norm(dvec)) + abs(err0) / kb

    def leg_delta_max(self, x0: np.ndarray, target: np.ndarray) -> float:
        """Upper bound of the long steps delta for a leg from x0 [s]: ``delta_max_s``, or longer
        when the horizon N dt + M delta_max_s at 0.8 v_max would end clearly (> 25 %) short of
        the target (a turnaround: half a turning circle + the way back), so that the
        constraint "final point in the target region" of (11) can be met by the leg's initial
        plan (then with 20 % to spare).  Without it every start of a turnaround's plan is
        infeasible, so all of the multi-start runs (up to 440 ms)."""
        p = self.prm
        need = (self._pursuit_length(x0, target, 0) / (0.8 * self.vmax)
                - p.n_short * p.dt_s) / p.n_long  # fmt: skip
        return p.delta_max_s if need <= 1.25 * p.delta_max_s else 1.2 * need

    def initial_guess(
        self, x0: np.ndarray, target: np.ndarray, turn: int = 0, bend: float = 0.0
    ) -> np.ndarray:
        """Greedy pursuit of the target: each segment steers towards it with the admissible
        curvature; long steps share the remaining (arc + straight) path length.  ``turn``
        (+1 right, -1 left) forces the first turn's direction (the long way round, for a
        start on the other side of an obstacle); ``bend`` adds bend * k_max to the
        long-horizon curvatures (a start curving to one side)."""
        p, S, M, N = self.prm, self.S, self.prm.n_long, self.prm.n_short
        v0 = 0.8 * self.vmax
        path_len = self._pursuit_length(x0, target, turn)
        dl = float(np.clip((path_len - v0 * N * p.dt_s) / v0 / M, p.delta_min_s, self.delta_hi))
        dur = np.r_[np.full(N, p.dt_s), np.full(M, dl)]
        climb = float(
            np.clip(-(target[2] - x0[2]) / max(path_len / v0, 1e-3), -p.w_max_m_s, p.w_max_m_s)
        )
        k = np.zeros(S)
        x, y, th = x0[0], x0[1], x0[3]
        turned = 0.0
        for j in range(S):
            e = (math.atan2(target[1] - y, target[0] - x) - th + math.pi) % (2 * math.pi) - math.pi
            if turn and e * turn < 0 and abs(turned) < math.pi:
                e += turn * 2 * math.pi  # keep turning the forced way until facing the target
            k[j] = np.clip(e / max(v0 * dur[j], 1e-3), self.kmin, self.kmax)
            turned += v0 * k[j] * dur[j]
            x, y, _, th = arc_advance(x, y, 0.0, th, v0, 0.0, k[j], dur[j])
        if bend:
            k[N:] = np.clip(k[N:] + bend * self.kmax, self.kmin, self.kmax)
        return np.r_[np.full(S, v0), np.full(S, climb), k, np.full(M, dl)]

    def plan_leader(
        self,
        x0: np.ndarray,
        target: np.ndarray,
        r_target: float,
        warm: np.ndarray | None = None,
        maxiter: int | None = None,
    ) -> np.ndarray:
        """Minimise (11) from x0 (x, y, z, theta) towards the target region -> X."""
        x0 = np.asarray(x0, float)
        tg = np.asarray(target, float)
        if warm is None:
            # a new leg: its delta bound, so that the target is within the horizon
            dh = self.leg_delta_max(x0, tg)
            if dh != self.delta_hi:
                self.delta_hi, self._lb = dh, None
            # the greedy pursuit first; if its optimum is infeasible (a local solver started
            # straight at an obstacle may stay behind it) the next of ``initial_starts``:
            # bending to each side, then the first turn forced right and left (the long way
            # round); the first feasible result is kept, else the least infeasible
            best, tried = None, []
            for turn, bend in self.initial_starts:
                X0 = self.reach_target(self.initial_guess(x0, tg, turn, bend), x0, tg, r_target)
                if any(np.array_equal(X0, t) for t in tried):
                    continue
                tried.append(X0)
                X = _sqp(
                    lambda x, hs: self.leader_fd(x, hs, x0, tg, r_target),
                    X0,
                    self._bounds(),
                    True,
                    maxiter or self.prm.initial_maxiter,
                    fg=lambda x: self._leader_values(x, x0, tg, r_target),
                )
                f, g = self._leader_values(X, x0, tg, r_target)
                infeasible = float(np.minimum(g, 0).sum()) < -1e-3
                if best is None or (infeasible, f) < best[0]:
                    best = ((infeasible, f), X)
                if not infeasible:
                    break
            X = best[1]
        else:
            X = _sqp(
                lambda x, hs: self.leader_fd(x, hs, x0, tg, r_target),
                warm,
                self._bounds(),
                True,
                maxiter or self.prm.mpc_maxiter,
                fg=lambda x: self._leader_values(x, x0, tg, r_target),
            )
        self.X = X
        return X

    def reach_target(
        self, X: np.ndarray, x0: np.ndarray, target: np.ndarray, r_target: float, iters: int = 8
    ) -> np.ndarray:
        """A start whose final point is inside the target region: Gauss-Newton steps of the
        vector X on the target constraint of (11) alone (minimum-norm, clipped to the bounds)
        until it holds with a margin of r^2/4.  The greedy pursuit's long constant-curvature
        steps may end up to ~1 m off after a turnaround, and SLSQP started there sometimes left
        the target region altogether."""
        b = self._bounds()
        X = np.clip(np.asarray(X, float).copy(), b.lb, b.ub)
        want = 0.25 * r_target**2
        for _ in range(iters):
            hs = np.where(b.ub - X >= 1e-6, 1e-6, -1e-6)
            _, _, g, jac = self.leader_fd(X, hs, x0, target, r_target)
            if g[0] >= want:
                break
            gt = jac[0]
            X = np.clip(X + (want - g[0]) / max(float(gt @ gt), 1e-12) * gt, b.lb, b.ub)
        return X

    def shift(self, X: np.ndarray) -> np.ndarray:
        """Warm start for the next step: drop the first short control, pull one from the long
        horizon, shorten the first long step by dt."""
        S, N, p = self.S, self.prm.n_short, self.prm
        out = X.copy()
        for a in range(3):
            blk = X[a * S : (a + 1) * S]
            out[a * S : (a + 1) * S] = np.r_[blk[1:N], blk[N], blk[N:]]
        dl = X[3 * S :].copy()
        dl[0] = max(dl[0] - p.dt_s, p.delta_min_s)
        out[3 * S :] = dl
        return out

    # -- followers ----------------------------------------------------------------------------
    def _pair_radii(self) -> tuple[float, float]:
        """r_s, r_a of the pair term of (12): zero beyond d_safe + pair_margin, infinite just
        below d_safe (where the hard pair constraint holds anyway)."""
        p = self.prm
        return p.d_safe_m + p.pair_margin_m, p.d_safe_m - 0.5 * p.pair_margin_m

    def followers_cost(
        self, U: np.ndarray, x0s: np.ndarray, des: np.ndarray, des_th: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Sum of the members' costs (12) for a batch U (B, n 3N) and the constraints
        (>= 0: per member and obstacle d - r_a; per pair d_ij - d_safe) — the numpy reference
        of ``_formation_kernels.followers_eval``.  x0s (n, 4), des (n, N, 3), des_th (n, N)."""
        p, N = self.prm, self.prm.n_short
        n = len(x0s)
        B = len(U)
        Ur = U.reshape(B, n, 3, N)
        pos = np.zeros((B, n, N, 3))
        th = np.zeros((B, n, N))
        for i in range(n):
            ro = rollout(x0s[i], Ur[:, i, 0], Ur[:, i, 1], Ur[:, i, 2], np.full((B, N), p.dt_s), 1)
            pos[:, i], th[:, i] = ro.pos, ro.th
        c = np.zeros(B)
        gs = []
        if len(self.rs):
            d = C.point_clearance(pos, self.cs, self.rs)  # (B, n, N, n_o)
            c = c + penalty_12(d, p.r_s_m, p.r_a_m).sum(axis=(1, 2, 3))
            gs.append((d.min(axis=2) - p.r_a_m).reshape(B, -1))
        prs, pra = self._pair_radii()
        pair_g = []
        for i in range(n):
            for j in range(i + 1, n):
                dd = np.linalg.norm(pos[:, i] - pos[:, j], axis=-1)  # (B, N)
                c = c + penalty_12(dd, prs, pra).sum(1)
                pair_g.append(dd.min(1) - p.d_safe_m)
        if pair_g:
            gs.append(np.stack(pair_g, 1))
        dth = (th - des_th + np.pi) % (2 * np.pi) - np.pi
        c = c + p.beta * (((pos - des) ** 2).sum(axis=(1, 2, 3)) + (dth**2).sum(axis=(1, 2)))
        g = np.concatenate(gs, 1) if gs else np.zeros((B, 0))
        return c, g

    def followers_eval(
        self, U: np.ndarray, x0s: np.ndarray, des: np.ndarray, des_th: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`followers_cost`, compiled (``followers_eval`` kernel)."""
        p = self.prm
        prs, pra = self._pair_radii()
        return K.followers_eval(
            np.ascontiguousarray(U, dtype=float),
            np.ascontiguousarray(x0s, dtype=float),
            np.ascontiguousarray(des, dtype=float),
            np.ascontiguousarray(des_th, dtype=float),
            p.n_short,
            p.dt_s,
            self.ov,
            self.onv,
            self.orad,
            p.r_s_m,
            p.r_a_m,
            p.beta,
            p.d_safe_m,
            prs,
            pra,
        )

    def follower_bounds(self) -> Bounds:
        """Box bounds of the members' controls (v, w, k per member and step)."""
        if self._fb is None:
            b = self._follower_bounds_list()
            self._fb = Bounds(np.array([x[0] for x in b]), np.array([x[1] for x in b]))
        return self._fb

    def _follower_bounds_list(self) -> list[tuple[float, float]]:
        p, N = self.prm, self.prm.n_short
        one = (
            [(p.v_min_m_s, p.v_max_m_s * p.follower_speed_factor)] * N
            + [(-p.w_max_m_s, p.w_max_m_s)] * N
            + [(-p.k_max_1_m, p.k_max_1_m)] * N
        )
        return one * len(self.members)

    def plan_followers(
        self,
        x0s: np.ndarray,
        des: np.ndarray,
        des_th: np.ndarray,
        warm: np.ndarray,
        maxiter: int | None = None,
    ) -> np.ndarray:
        """Minimise the members' costs (12) jointly -> U (n 3N): member i's v, w, k over N."""
        n = len(self.members)
        has_cons = bool(len(self.orad)) or n > 1
        return _sqp(
            batched_fd(lambda B: self.followers_eval(B, x0s, des, des_th)),
            warm,
            self.follower_bounds(),
            has_cons,
            maxiter or self.prm.follower_maxiter,
            fg=lambda x: tuple(a[0] for a in self.followers_eval(x[None], x0s, des, des_th)),
        )

    def track_guess(self, x0s: np.ndarray, des: np.ndarray) -> np.ndarray:
        """A warm start for the followers: per member, the speed and curvature that pursue
        its desired positions (used at the start and after a re-synchronisation).  Plain
        float arithmetic (no numpy in the loop: it ran every MPC step)."""
        p, N = self.prm, self.prm.n_short
        dt = p.dt_s
        vlo, vhi = p.v_min_m_s, p.v_max_m_s * p.follower_speed_factor
        out = np.zeros((len(x0s), 3, N))
        for i, st in enumerate(np.asarray(x0s, float).tolist()):
            x, y, z, th = st[:4]
            di = des[i].tolist()
            for j in range(N):
                dx, dy = di[j][0] - x, di[j][1] - y
                dist = math.hypot(dx, dy)
                e = (
                    (math.atan2(dy, dx) - th + math.pi) % (2 * math.pi) - math.pi
                    if dist > 1e-6
                    else 0.0
                )
                v = min(max(dist * math.cos(e) / dt, vlo), vhi)
                w = min(max(-(di[j][2] - z) / dt, -p.w_max_m_s), p.w_max_m_s)
                k = min(max(2 * math.sin(e) / max(dist, 1e-3), -p.k_max_1_m), p.k_max_1_m)
                out[i, 0, j], out[i, 1, j], out[i, 2, j] = v, w, k
                x, y, z, th = K.arc(x, y, z, th, v, w, k, dt)
        return out.reshape(-1)


def smooth_sigma(
    s: np.ndarray, sig: np.ndarray, s_prev: float, sig_prev: float, rate_per_m: float
) -> np.ndarray:
    """Shape scale along the planned leader samples (arc lengths s (K,) [m], raw scales sig
    (K,) from ``constraints.shape_scale``) limited to change by at most rate_per_m per metre of path:
    the members start to close up before a passage and open out after it (a running minimum
    backwards and forwards, from the last flown value sig_prev at s_prev).  Never above the
    raw scale, so the hull clearance still holds."""
    out = np.minimum(np.asarray(sig, float).copy(), 1.0)
    for i in range(len(out) - 2, -1, -1):
        out[i] = min(out[i], out[i + 1] + rate_per_m * (s[i + 1] - s[i]))
    last, s_last = sig_prev, s_prev
    for i in range(len(out)):
        out[i] = min(out[i], last + rate_per_m * max(s[i] - s_last, 0.0))
        last, s_last = out[i], s[i]
    out[out > 1.0 - 1e-9] = 1.0
    return out


def shift_follower_controls(U: np.ndarray, n: int, N: int) -> np.ndarray:
    """Warm start of the followers for the next step: each block shifted by one step."""
    Ur = U.reshape(n, 3, N)
    return np.concatenate([Ur[..., 1:], Ur[..., -1:]], -1).reshape(-1)


# ----------------------------------------------------------------------------------------------
# desired states (10) from the leader's path history + plan


class LeaderPath:
    """The leader's travelled path (arc length s -> x, y, z, theta, sigma, dsigma/ds, k),
    extended backwards along the initial heading so that followers with p_i > 0 have desired
    states from the start.  Headings are stored continuous (not wrapped), so they interpolate
    directly.  W = 7 columns."""

    W = 7

    def __init__(self, x0: np.ndarray, back_m: float = 10.0, sigma0: float = 1.0):
        th = float(x0[3])
        ss = np.linspace(-back_m, 0.0, 21)
        self._s = np.zeros(1024)
        self._st = np.zeros((1024, self.W))
        self.n = len(ss)
        self._s[: self.n] = ss
        self._st[: self.n, :5] = np.c_[
            x0[0] + ss * math.cos(th), x0[1] + ss * math.sin(th), np.full(21, x0[2]),
            np.full(21, th), np.full(21, sigma0),
        ]  # fmt: skip

    @property
    def s(self) -> np.ndarray:
        return self._s[: self.n]

    @property
    def st(self) -> np.ndarray:
        return self._st[: self.n]

    def append(self, s: float, st: np.ndarray) -> None:
        if s > self._s[self.n - 1] + 1e-9:
            if self.n == len(self._s):
                self._s = np.r_[self._s, np.zeros(self.n)]
                self._st = np.vstack([self._st, np.zeros((self.n, self.W))])
            st = np.asarray(st, float)
            prev = self._st[self.n - 1, 3]
            self._s[self.n] = s
            self._st[self.n] = st
            self._st[self.n, 3] = prev + ((st[3] - prev + math.pi) % (2 * math.pi) - math.pi)
            self.n += 1

    def at(
        self,
        s_query: np.ndarray,
        extra_s: np.ndarray | None = None,
        extra_st: np.ndarray | None = None,
    ) -> np.ndarray:
        """States (..., W) = (x, y, z, theta, sigma, dsigma/ds, k) at arc lengths s_query (...)
        from the history and, beyond its end, the planned extra samples (extra_s (K,),
        extra_st (K, W) with continuous headings)."""
        s, st = self.s, self.st
        sq = np.asarray(s_query, float)
        lo = max(0, int(np.searchsorted(s, sq.min() if sq.size else 0.0)) - 1)
        s, st = s[lo:], st[lo:]
        if extra_s is not None and extra_st is not None and len(extra_s):
            keep = extra_s > s[-1] + 1e-9
            s = np.r_[s, extra_s[keep]]
            st = np.vstack([st, extra_st[keep]])
        flat = sq.reshape(-1)
        out = np.stack([np.interp(flat, s, st[:, i]) for i in range(self.W)], -1)
        return out.reshape(*sq.shape, self.W)


def desired_states(lead: np.ndarray, members: Sequence[Member]) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (10) with the shape scale, vectorised: leader states lead (n, K, W) (LeaderPath
    columns) at each member's t_{p_i} -> member positions (n, K, 3) NED [m] and headings
    (n, K) [rad].

    The heading is the tangent of the member's desired path: x_i(s) = x_L(s) + sigma(s) q_i n(s)
    (n the right normal) has the direction (1 - sigma q_i k) t + q_i sigma' n, i.e.
    theta_i = theta_L + atan2(q_i sigma', 1 - sigma q_i k); with a constant shape (sigma' = 0)
    this is the paper's theta_i = theta_L(t_{p_i})."""
    q0 = np.array([m.q for m in members])[:, None]
    q = q0 * lead[..., 4]
    h = np.array([m.h for m in members])[:, None]
    th = lead[..., 3]
    pos = np.stack(
        [lead[..., 0] - q * np.sin(th), lead[..., 1] + q * np.cos(th), lead[..., 2] - h], -1
    )
    heading = th + np.arctan2(q0 * lead[..., 5], np.maximum(1 - q * lead[..., 6], 1e-3))
    return pos, heading


def desired_state(leader_st: np.ndarray, m: Member, sigma: float = 1.0) -> tuple[np.ndarray, float]:
    """Eq. (10) with the shape scale: position NED and yaw of member m given the leader state
    (x, y, z, theta[, sigma]) at t_{p_i}."""
    x, y, z, th = leader_st[:4]
    if len(leader_st) > 4:
        sigma = float(leader_st[4])
    q = sigma * m.q
    return np.array([x - q * math.sin(th), y + q * math.cos(th), z - m.h]), float(th)


@dataclass
class MpcStep:
    """One receding-horizon step of :class:`FormationMPC`.

    leader: virtual leader state after the step (x, y, z, theta); sigma: shape scale there;
    plans: members' planned positions over the short horizon (n, N, 3) NED [m] and headings
    plans_th (n, N) [rad] (row 0 = one dt ahead); desired: desired positions (10) one dt ahead
    (n, 3); leader_plan: the leader's planned samples (K, 3); step_ms: compute time [ms];
    done: the leg's target region reached (the step before was the last of the leg).
    """

    leader: np.ndarray
    sigma: float
    plans: np.ndarray
    plans_th: np.ndarray
    desired: np.ndarray
    leader_plan: np.ndarray
    step_ms: float  # without a new leg's initial plan (counted in FormationMPC.leg_plan_ms)
    leg: int
    leg_done: bool
    finished: bool
    step_cpu_ms: float = 0.0  # process CPU time of the step [ms] (less sensitive to load)


class FormationMPC:
    """The formation's receding horizon at 1/dt (10 Hz) through the targets in turn.

    Each :meth:`step` takes the members' current states (x, y, z, heading) — the kinematic
    prediction offline, the reported states in a flight — re-plans the virtual leader (warm
    start, a few SLSQP iterations) and advances it by dt, derives the members' desired states
    (10) from its travelled path + plan, and solves the members' problem (12) from the given
    states.  A leg ends when the virtual leader is within half the target radius; the next leg
    starts with a fresh initial plan (multi-start).
    """

    def __init__(
        self,
        planner: FormationPlanner,
        x0: np.ndarray,
        targets: Sequence[Sequence[float]],
        r_target: float,
    ):
        self.pl = planner
        self.targets = [np.asarray(t, float) for t in targets]
        self.r_target = float(r_target)
        self.lx = np.asarray(x0, float).copy()
        s0 = float(planner.sigma_of(self.lx[None, :3], np.array([self.lx[3]]))[0])
        self.path = LeaderPath(self.lx, sigma0=s0)
        self.sigma = s0
        self.s_now = 0.0
        self.leg = 0
        self.finished = False
        self.legs_reached: list[bool] = []
        n, N = len(planner.members), planner.prm.n_short
        self.U: np.ndarray | None = None
        self.n, self.N = n, N
        t0 = time.perf_counter()
        self.X = planner.plan_leader(self.lx, self.targets[0], self.r_target)
        self.initial_plan_ms = (time.perf_counter() - t0) * 1e3
        self._fresh = True
        self.leg_plan_ms: list[float] = []

    def initial_member_states(self) -> np.ndarray:
        """Members' states (x, y, z, heading) at their desired positions (10) now."""
        out = []
        for m in self.pl.members:
            d, th = desired_state(self.path.at(np.array([self.s_now - m.p]))[0], m)
            out.append(np.r_[d, th])
        return np.array(out)

    def desired_now(self) -> np.ndarray:
        """Members' desired positions (10) at the leader's current arc length (n, 3)."""
        ps = np.array([m.p for m in self.pl.members])
        return desired_states(self.path.at(self.s_now - ps)[:, None], self.pl.members)[0][:, 0]

    def step(self, member_states: np.ndarray) -> MpcStep:
        """One 10 Hz step from the members' states (n, 4) (see the class docstring)."""
        pl, p = self.pl, self.pl.prm
        N = p.n_short
        ts = time.perf_counter()
        tc = time.process_time()
        tgt = self.targets[self.leg]
        leg_done = False
        if np.linalg.norm(self.lx[:2] - tgt[:2]) <= self.r_target * 0.5:
            self.legs_reached.append(True)
            leg_done = True
            self.leg += 1
            if self.leg >= len(self.targets):
                self.finished = True
            else:
                tgt = self.targets[self.leg]
                t1, c1 = time.perf_counter(), time.process_time()
                self.X = pl.plan_leader(self.lx, tgt, self.r_target)
                self.leg_plan_ms.append((time.perf_counter() - t1) * 1e3)
                ts += time.perf_counter() - t1  # a leg's initial plan is not an MPC step
                tc += time.process_time() - c1
                self._fresh = True
        if not self.finished:
            if not self._fresh:
                self.X = pl.plan_leader(self.lx, tgt, self.r_target, warm=pl.shift(self.X))
            self._fresh = False
        X = self.X
        ro = pl._leader_rollout(X[None], self.lx)
        v, w, k = X[0], X[pl.S], X[2 * pl.S]
        if self.finished:
            v, w = pl.vmin * 0.0, 0.0
        # desired member states over the short horizon from history + plan
        plan_s = self.s_now + ro.s[0, :N]
        sig_all = smooth_sigma(
            self.s_now + ro.s[0],
            pl.sigma_of(ro.pos[0], ro.th[0]),
            self.s_now,
            self.sigma,
            p.sigma_rate_per_m,
        )
        # d sigma / ds at the samples (central differences over the flown value and the plan)
        s_all = np.r_[self.s_now, self.s_now + ro.s[0]]
        sg_ext = np.r_[self.sigma, sig_all]
        dsig = (sg_ext[2:] - sg_ext[:-2]) / np.maximum(s_all[2:] - s_all[:-2], 1e-6)
        plan_sig, plan_dsig = sig_all[:N], dsig[:N]
        prev = self.path.st[-1, 3]
        plan_th = prev + np.unwrap(np.r_[0.0, ro.th[0, :N] - prev])[1:]
        plan_st = np.c_[ro.pos[0, :N], plan_th, plan_sig, plan_dsig, X[2 * pl.S : 2 * pl.S + N]]
        if self.finished:
            plan_s = np.full(N, self.s_now)
        ps = np.array([m.p for m in pl.members])
        lead = self.path.at(plan_s[None, :] - ps[:, None], plan_s, plan_st)  # (n, N, 5)
        des, des_th = desired_states(lead, pl.members)
        x0s = np.asarray(member_states, float)
        # warm start: the shifted previous solution, or a fresh pursuit of the desired states
        # when that is better (e.g. after a member fell behind)
        guess = pl.track_guess(x0s, des)
        if self.U is not None:
            f2, _ = pl.followers_eval(np.stack([self.U, guess]), x0s, des, des_th)
            if f2[0] <= f2[1]:
                guess = self.U
        U = pl.plan_followers(x0s, des, des_th, guess)
        Ur = U.reshape(self.n, 3, N)
        ro_m = rollout(x0s, Ur[:, 0], Ur[:, 1], Ur[:, 2], np.full((self.n, N), p.dt_s), 1)
        plans, plans_th = ro_m.pos, ro_m.th
        self.U = shift_follower_controls(U, self.n, N)
        # advance the virtual leader by one short step
        nx_, ny_, nz_, nth = arc_advance(
            self.lx[0], self.lx[1], self.lx[2], self.lx[3], v, w, k, p.dt_s
        )
        self.s_now += abs(v) * p.dt_s
        self.lx = np.array([nx_, ny_, nz_, nth], float)
        self.sigma = float(plan_sig[0])
        self.path.append(self.s_now, np.r_[self.lx, self.sigma, plan_dsig[0], k])
        step_ms = (time.perf_counter() - ts) * 1e3
        return MpcStep(
            self.lx.copy(), self.sigma, plans, plans_th, des[:, 0].copy(), ro.pos[0],
            step_ms, self.leg, leg_done, self.finished, (time.process_time() - tc) * 1e3,
        )  # fmt: skip


def fly_formation(
    planner: FormationPlanner,
    x0: np.ndarray,
    targets: Sequence[tuple[float, float, float]],
    r_target: float,
    max_time_s: float = 120.0,
) -> FormationRun:
    """Offline receding-horizon run at 1/dt (10 Hz) with :class:`FormationMPC`: each member
    applies its first planned control (kinematic execution).  Not the simulator flight: a pure
    planning simulation (``gcs mission run formation`` flies the same MPC in ``gcs sim``)."""
    p = planner.prm
    mpc = FormationMPC(planner, x0, targets, r_target)
    mem = mpc.initial_member_states()
    ro0 = planner._leader_rollout(mpc.X[None], mpc.lx)
    init_plan = ro0.pos[0]
    sg0 = planner.sigma_of(ro0.pos[0], ro0.th[0])
    hulls = []
    for kk in range(0, ro0.pos.shape[1], 2):
        th = ro0.th[0, kk]
        nrm = np.array([-math.sin(th), math.cos(th), 0.0])
        pos = ro0.pos[0, kk]
        hulls.append(
            np.array([pos + sg0[kk] * planner.qmin * nrm, pos + sg0[kk] * planner.qmax * nrm])
        )
    times, L, MP, MY, DS, SG, step_ms, cpu_ms = [], [], [], [], [], [], [], []
    t = 0.0
    while t < max_time_s:
        st = mpc.step(mem)
        if st.finished:
            break
        step_ms.append(st.step_ms)
        cpu_ms.append(st.step_cpu_ms)
        th_next = st.plans_th[:, 0]
        mem = np.c_[st.plans[:, 0], th_next]
        t += p.dt_s
        times.append(t)
        L.append(st.leader)
        MP.append(mem[:, :3].copy())
        MY.append(th_next.copy())
        DS.append(mpc.desired_now())
        SG.append(st.sigma)
    legs = list(mpc.legs_reached)
    if len(legs) < len(mpc.targets) and not mpc.finished:
        legs.append(False)
    return FormationRun(
        np.array(times),
        np.array(L),
        np.array(MP),
        np.array(MY),
        np.array(DS),
        init_plan,
        hulls,
        mpc.initial_plan_ms,
        np.array(step_ms),
        legs,
        np.array(SG),
        {"leg_plan_ms": list(mpc.leg_plan_ms), "step_cpu_ms": np.array(cpu_ms)},
    )


# ----------------------------------------------------------------------------------------------
# evaluation


def evaluate(
    run: FormationRun,
    planner: FormationPlanner,
    obstacles: Sequence[C.Obstacle],
    limits: C.LocalizationLimits,
    sensors: C.SwarmSensors | None,
    positions: np.ndarray | None = None,
    yaws: np.ndarray | None = None,
    d_safe_m: float | None = None,
) -> dict[str, Any]:
    """Obstacle violations, clearance, collisions and localization visibility of a run (or of
    replayed positions (T, n, 3) with yaws (T, n)).  ``collisions``: samples with two members
    closer than their safety distance d_safe_m (default the planner's ``d_safe_m``)."""
    d_safe = planner.prm.d_safe_m if d_safe_m is None else d_safe_m
    P = run.members if positions is None else positions
    Y = run.members_yaw if yaws is None else yaws
    clear = (
        planner.obstacle_clearance(P) if len(planner.orad) else np.full((*P.shape[:-1], 1), np.inf)
    )
    rep = C.check(P, Y, limits, sensors, obstacles)
    n = P.shape[1]
    od = C.off_diagonal(n)
    d = C.pairwise_distances(P)[:, od] if n > 1 else np.full((len(P), 1), np.inf)
    return {
        "obstacle_violations": int((clear.min(-1) < 0).sum()),
        "min_clearance_m": float(clear.min()) if clear.size else float("inf"),
        "collisions": int((d.min(-1) < d_safe - 1e-9).sum()),
        "min_distance_m": float(d.min()),
        "visibility_fraction": float(np.mean(rep.localization)) if len(P) else 0.0,
    }


def replay_through_model(
    run: FormationRun,
    prm: MavParams = MavParams(),
    gains: TrackingGains = TrackingGains(),
    dt: float = 0.02,
) -> tuple[np.ndarray, np.ndarray]:
    """Fly the members' planned positions (10 Hz) with model (8) + geometric tracking (yaw =
    planned yaw).  -> positions (T, n, 3) and yaws (T, n) sampled at the plan's times."""
    P, Y, tp = run.members, run.members_yaw, run.times_s
    if len(P) < 2:
        return P.copy(), Y.copy()
    dtp = float(tp[1] - tp[0])
    V = np.gradient(P, dtp, axis=0)
    A = np.gradient(V, dtp, axis=0)
    st = State.hover(P[0].copy(), Y[0].copy())
    st.v = V[0].copy()
    sub = max(1, round(dtp / dt))
    outP, outY = [st.p.copy()], [st.yaw.copy()]
    for k in range(len(P) - 1):
        for j in range(sub):
            a = j / sub
            pr = (1 - a) * P[k] + a * P[k + 1]
            vr = (1 - a) * V[k] + a * V[k + 1]
            ar = (1 - a) * A[k] + a * A[k + 1]
            yd = Y[k] + a * (((Y[k + 1] - Y[k]) + np.pi) % (2 * np.pi) - np.pi)
            r, pch, U = lee_control(st, pr, vr, ar, prm, gains)
            st = step(st, r, pch, yd, U, prm, dtp / sub)
        outP.append(st.p.copy())
        outY.append(st.yaw.copy())
    return np.array(outP), np.array(outY)
