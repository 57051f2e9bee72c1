"""Compiled (numba) evaluation of the formation problems (eqs. 10-12) for batches of candidate
vectors, used by :mod:`gcs.planners.formation` for the forward-difference gradients of SLSQP.

Each kernel is a loop transcription of the numpy reference functions of ``formation.py``
(``rollout``, ``penalty_11``, ``penalty_12``, ``FormationPlanner.leader_cost`` /
``leader_constraints`` / ``followers_cost``) and ``constraints.py`` (``shape_scale``,
``hull_clearance``);
``tests/unit/test_formation.py`` checks them against each other.  Frames and units as in
``formation.py``: world NED [m], heading theta [rad] from north towards east, curvature k [1/m]
positive for right turns, q [m] positive to the right, vertical speed w [m/s] positive up.

Obstacles (vertical prisms) enter as ``ov (n_o, V, 2)`` vertices (north, east) [m], ``onv (n_o,)``
vertex counts and ``orad (n_o,)`` radii: obstacle l is the set of points within orad[l] of the
convex polygon ov[l, :onv[l]] (counter-clockwise in the (north, east) plane) — a cylinder is one
vertex with its radius, a polygon its vertices with radius 0 (``constraints.obstacle_arrays``).
Distances are signed (negative inside): :func:`obs_point_dist`, :func:`obs_seg_dist` (a segment:
Euclidean distance when apart, minus the penetration depth by the separating-axis theorem when
they overlap) and :func:`obs_line_interval` (where a line comes within a distance of it).  For
cylinders they reduce to the closed forms of ``constraints.point_clearance`` / ``hull_clearance`` /
``shape_scale``; the polygon cases are tested against shapely.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

PENALTY_D0 = 0.05  # [m] below this clearance (beyond r_a for 12) the penalties continue linearly


@njit(cache=True)
def arc(x, y, z, th, v, w, k, t):
    """State after t [s] at constant v, w, k from (x, y, z, th): a constant-curvature arc."""
    dth = v * k * t
    if abs(dth) < 1e-6:
        s = v * t
        m = th + dth / 2
        return x + s * math.cos(m), y + s * math.sin(m), z - w * t, th + dth
    th1 = th + dth
    return (
        x + (math.sin(th1) - math.sin(th)) / k,
        y - (math.cos(th1) - math.cos(th)) / k,
        (z - w * t),
        th1,
    )


@njit(cache=True)
def rollout_k(x0s, v, w, k, dur, nsub):
    """States along piecewise-constant controls (B, S) with durations (B, S) from x0s (B, 4):
    segment j sampled nsub[j] times (the last at its end) -> pos (B, K, 3) NED, th (B, K),
    t (B, K) [s], arc length s (B, K) [m], K = sum(nsub) (formation.rollout_reference)."""
    B, S = v.shape
    K = 0
    for j in range(S):
        K += nsub[j]
    pos = np.empty((B, K, 3))
    th_o = np.empty((B, K))
    t_o = np.empty((B, K))
    s_o = np.empty((B, K))
    for b in range(B):
        x, y, z, th = x0s[b, 0], x0s[b, 1], x0s[b, 2], x0s[b, 3]
        t0, s0 = 0.0, 0.0
        c = 0
        for j in range(S):
            vj, wj, kj, dj = v[b, j], w[b, j], k[b, j], dur[b, j]
            ns = nsub[j]
            for m in range(1, ns + 1):
                tj = dj * m / ns
                px, py, pz, pth = arc(x, y, z, th, vj, wj, kj, tj)
                pos[b, c, 0], pos[b, c, 1], pos[b, c, 2] = px, py, pz
                th_o[b, c] = pth
                t_o[b, c] = t0 + tj
                s_o[b, c] = s0 + abs(vj) * tj
                c += 1
            x, y, z, th = arc(x, y, z, th, vj, wj, kj, dj)
            t0 += dj
            s0 += abs(vj) * dj
    return pos, th_o, t_o, s_o


@njit(cache=True)
def pen11(d, r_hull):
    """(min{0, (d - R_hull)/d})^2, continued linearly below PENALTY_D0 (formation.penalty_11)."""
    d0 = PENALTY_D0
    if d >= d0:
        m = min(0.0, (d - r_hull) / d)
        return m * m
    m0 = min(0.0, (d0 - r_hull) / d0)
    return m0 * m0 + 2 * m0 * (r_hull / (d0 * d0)) * (d - d0)


@njit(cache=True)
def pen12(d, r_s, r_a):
    """(min{0, (d - r_s)/(d - r_a)})^2, continued linearly below r_a + PENALTY_D0."""
    x0 = r_a + PENALTY_D0
    if d >= x0:
        m = min(0.0, (d - r_s) / (d - r_a))
        return m * m
    m0 = min(0.0, (x0 - r_s) / (x0 - r_a))
    return m0 * m0 + 2 * m0 * ((r_s - r_a) / ((x0 - r_a) ** 2)) * (d - x0)


@njit(cache=True)
def _pt_seg(px, py, ax, ay, bx, by):
    """Distance [m] from point p to segment a-b."""
    abx, aby = bx - ax, by - ay
    L2 = abx * abx + aby * aby
    t = 0.0 if L2 < 1e-24 else min(1.0, max(0.0, ((px - ax) * abx + (py - ay) * aby) / L2))
    ex, ey = px - (ax + t * abx), py - (ay + t * aby)
    return math.sqrt(ex * ex + ey * ey)


@njit(cache=True, inline="always")
def obs_point_dist(px, py, ov, onv, orad, ell):
    """Signed distance [m] from (px, py) to obstacle ell (negative inside)."""
    nv = onv[ell]
    if nv == 1:
        dx, dy = px - ov[ell, 0, 0], py - ov[ell, 0, 1]
        return math.sqrt(dx * dx + dy * dy) - orad[ell]
    inside = True
    best = 1e18
    for i in range(nv):
        j = i + 1 if i + 1 < nv else 0
        ax, ay = ov[ell, i, 0], ov[ell, i, 1]
        bx, by = ov[ell, j, 0], ov[ell, j, 1]
        best = min(best, _pt_seg(px, py, ax, ay, bx, by))
        if (bx - ax) * (py - ay) - (by - ay) * (px - ax) < 0.0:
            inside = False
    return (-best if inside else best) - orad[ell]


@njit(cache=True)
def obs_seg_dist(ax, ay, bx, by, ov, onv, orad, ell):
    """Signed distance [m] between segment a-b and obstacle ell: the Euclidean distance when
    apart, minus the penetration depth (separating axes: the polygon's edge normals and the
    segment's normal) when they overlap."""
    nv = onv[ell]
    if nv == 1:
        return _pt_seg(ov[ell, 0, 0], ov[ell, 0, 1], ax, ay, bx, by) - orad[ell]
    sx, sy = bx - ax, by - ay
    sl = math.sqrt(sx * sx + sy * sy)
    n_ax = nv + (1 if sl > 1e-12 else 0)
    sep_max = -1e18
    for k in range(n_ax):
        if k < nv:
            j = k + 1 if k + 1 < nv else 0
            ex, ey = ov[ell, j, 0] - ov[ell, k, 0], ov[ell, j, 1] - ov[ell, k, 1]
            el = math.sqrt(ex * ex + ey * ey)
            if el < 1e-12:
                continue
            nx, ny = ey / el, -ex / el
        else:
            nx, ny = -sy / sl, sx / sl
        pmin, pmax = 1e18, -1e18
        for i in range(nv):
            pr = ov[ell, i, 0] * nx + ov[ell, i, 1] * ny
            pmin = min(pmin, pr)
            pmax = max(pmax, pr)
        pa, pb = ax * nx + ay * ny, bx * nx + by * ny
        sep = max(min(pa, pb) - pmax, pmin - max(pa, pb))
        sep_max = max(sep_max, sep)
    if sep_max <= 0.0:
        return sep_max - orad[ell]  # overlapping: minus the penetration depth
    d = 1e18
    for i in range(nv):
        j = i + 1 if i + 1 < nv else 0
        vx, vy, wx, wy = ov[ell, i, 0], ov[ell, i, 1], ov[ell, j, 0], ov[ell, j, 1]
        d = min(d, _pt_seg(vx, vy, ax, ay, bx, by))
        d = min(d, _pt_seg(ax, ay, vx, vy, wx, wy))
        d = min(d, _pt_seg(bx, by, vx, vy, wx, wy))
    return d - orad[ell]


@njit(cache=True)
def _clip(f0, f1, lo_b, hi_b, tl, th):
    """Narrow [tl, th] to the t with lo_b <= f0 + t f1 <= hi_b."""
    if abs(f1) < 1e-12:
        if f0 < lo_b or f0 > hi_b:
            return 1e18, -1e18
        return tl, th
    t1, t2 = (lo_b - f0) / f1, (hi_b - f0) / f1
    if t1 > t2:
        t1, t2 = t2, t1
    return max(tl, t1), min(th, t2)


@njit(cache=True)
def obs_line_interval(px, py, nx, ny, c, ov, onv, orad, ell):
    """The t (lo, hi) for which p + t n (n a unit vector) is within c [m] of obstacle ell
    (lo > hi: never): the union of the line's intervals in the polygon, in the discs of radius
    orad + c about its vertices and in the bands of half-width orad + c along its edges."""
    nv = onv[ell]
    R = orad[ell] + c
    lo, hi = 1e18, -1e18
    for i in range(nv):
        dx, dy = ov[ell, i, 0] - px, ov[ell, i, 1] - py
        t = dx * nx + dy * ny
        e2 = dx * dx + dy * dy - t * t
        if e2 < R * R:
            a = math.sqrt(R * R - e2)
            lo, hi = min(lo, t - a), max(hi, t + a)
    if nv < 3:
        return lo, hi
    tl, th = -1e18, 1e18
    for i in range(nv):
        j = i + 1 if i + 1 < nv else 0
        ax, ay = ov[ell, i, 0], ov[ell, i, 1]
        ex, ey = ov[ell, j, 0] - ax, ov[ell, j, 1] - ay
        # inside (left of every edge): cross(e, p + t n - a) >= 0
        tl, th = _clip(ex * (py - ay) - ey * (px - ax), ex * ny - ey * nx, 0.0, 1e18, tl, th)
        el = math.sqrt(ex * ex + ey * ey)
        if el < 1e-12:
            continue
        ux, uy = ex / el, ey / el
        bl, bh = _clip((px - ax) * ux + (py - ay) * uy, nx * ux + ny * uy, 0.0, el, -1e18, 1e18)
        bl, bh = _clip((px - ax) * uy - (py - ay) * ux, nx * uy - ny * ux, -R, R, bl, bh)
        if bl <= bh:
            lo, hi = min(lo, bl), max(hi, bh)
    if tl <= th:
        lo, hi = min(lo, tl), max(hi, th)
    return lo, hi


@njit(cache=True, inline="always")
def sigma_at(px, py, th, qmin, qmax, ov, onv, orad, c_req, smin):
    """Lateral shape scale in [smin, 1] at a leader sample: the largest sigma for which the hull
    segment [sigma qmin, sigma qmax] keeps c_req [m] from every obstacle (constraints.shape_scale).

    Along the right normal n the line comes within c_req of obstacle l on (lo, hi): entirely
    right of the leader -> sigma <= lo/qmax, entirely left -> sigma <= hi/qmin, covering the
    leader itself -> smin.
    """
    nx, ny = -math.sin(th), math.cos(th)
    s = 1.0
    for ell in range(len(orad)):
        if onv[ell] == 1:  # a cylinder: closed form (the general routine is ~4x slower)
            dx, dy = ov[ell, 0, 0] - px, ov[ell, 0, 1] - py
            t = dx * nx + dy * ny
            e2 = dx * dx + dy * dy - t * t
            R = orad[ell] + c_req
            if e2 >= R * R:
                continue
            a = math.sqrt(R * R - e2)
            lo, hi = t - a, t + a
        else:
            lo, hi = obs_line_interval(px, py, nx, ny, c_req, ov, onv, orad, ell)
            if lo > hi:
                continue
        if lo >= 0.0:
            if qmax > 0.0:
                s = min(s, lo / qmax)
        elif hi <= 0.0:
            if qmin < 0.0:
                s = min(s, hi / qmin)
        else:
            s = smin
    return max(s, smin)


@njit(cache=True, inline="always")
def seg_clear(px, py, th, a_q, b_q, ov, onv, orad, ell):
    """Signed clearance [m] from the lateral segment [a_q, b_q] through (px, py) (heading th)
    to obstacle ell."""
    nx, ny = -math.sin(th), math.cos(th)
    ax, ay = px + a_q * nx, py + a_q * ny
    bx, by = px + b_q * nx, py + b_q * ny
    if onv[ell] == 1:  # a cylinder: closed form
        cx, cy = ov[ell, 0, 0], ov[ell, 0, 1]
        abx, aby = bx - ax, by - ay
        L2 = max(abx * abx + aby * aby, 1e-12)
        t = min(1.0, max(0.0, ((cx - ax) * abx + (cy - ay) * aby) / L2))
        ex, ey = cx - (ax + t * abx), cy - (ay + t * aby)
        return math.sqrt(ex * ex + ey * ey) - orad[ell]
    return obs_seg_dist(ax, ay, bx, by, ov, onv, orad, ell)


@njit(cache=True)
def sigma_batch(P, TH, qmin, qmax, ov, onv, orad, c_req, smin):
    """:func:`sigma_at` at samples P (K, 2+) NED, TH (K,) -> (K,)."""
    out = np.empty(P.shape[0])
    for i in range(P.shape[0]):
        out[i] = sigma_at(P[i, 0], P[i, 1], TH[i], qmin, qmax, ov, onv, orad, c_req, smin)
    return out


@njit(cache=True)
def point_dist_batch(P, ov, onv, orad):
    """:func:`obs_point_dist` of points P (K, 2+) to every obstacle -> (K, n_o) [m]."""
    no = len(orad)
    out = np.empty((P.shape[0], no))
    for i in range(P.shape[0]):
        for ell in range(no):
            out[i, ell] = obs_point_dist(P[i, 0], P[i, 1], ov, onv, orad, ell)
    return out


@njit(cache=True)
def hull_dist_batch(P, TH, A, Bq, ov, onv, orad):
    """:func:`seg_clear` of lateral segments [A_i, B_i] through P (K, 2+) at TH (K,) to every
    obstacle -> (K, n_o) [m]."""
    no = len(orad)
    out = np.empty((P.shape[0], no))
    for i in range(P.shape[0]):
        for ell in range(no):
            out[i, ell] = seg_clear(P[i, 0], P[i, 1], TH[i], A[i], Bq[i], ov, onv, orad, ell)
    return out


@njit(cache=True)
def leader_eval(
    X,
    x0,
    n_short,
    n_long,
    dt,
    sub,
    qmin,
    qmax,
    ov,
    onv,
    orad,
    r_hull,
    alpha,
    gamma,
    c_req,
    smin,
    target,
    r_target,
    clear_tol,
):
    """Eq. (11) and the leader's constraints for a batch X (B, 3S + M), S = N + M.

    Returns f (B,) and g (B, 1 + n_o) >= 0: [target: r^2 - |p_end - target|^2,
    per obstacle: min over samples of (compressed-hull clearance - c_req + clear_tol)].
    """
    B = X.shape[0]
    S = n_short + n_long
    no = len(orad)
    f = np.zeros(B)
    g = np.zeros((B, 1 + no))
    for b in range(B):
        x, y, z, th = x0[0], x0[1], x0[2], x0[3]
        cost = 0.0
        gmin = np.full(no, 1e9)
        for j in range(S):
            v, w, k = X[b, j], X[b, S + j], X[b, 2 * S + j]
            if j < n_short:
                dur, ns = dt, 1
            else:
                dur, ns = X[b, 3 * S + j - n_short], sub
                cost += alpha * dur
            for m in range(1, ns + 1):
                px, py, _pz, pth = arc(x, y, z, th, v, w, k, dur * m / ns)
                sg = sigma_at(px, py, pth, qmin, qmax, ov, onv, orad, c_req, smin)
                cost += gamma * (1.0 - sg) * (dur / ns)
                for ell in range(no):
                    d = seg_clear(px, py, pth, sg * qmin, sg * qmax, ov, onv, orad, ell)
                    cost += pen11(d, r_hull)
                    if d < gmin[ell]:
                        gmin[ell] = d
            x, y, z, th = arc(x, y, z, th, v, w, k, dur)
        f[b] = cost
        g[b, 0] = r_target * r_target - (x - target[0]) ** 2 - (y - target[1]) ** 2
        for ell in range(no):
            g[b, 1 + ell] = gmin[ell] - c_req + clear_tol
    return f, g


@njit(cache=True)
def followers_eval(
    U, x0s, des, des_th, n_short, dt, ov, onv, orad, r_s, r_a, beta, d_safe, pair_r_s, pair_r_a
):
    """Eq. (12) for all members at once, batch U (B, n * 3N) (member i: v, w, k over N steps).

    Cost: sum over members of the obstacle term (r_s, r_a) + beta * tracking of des (n, N, 3)
    and des_th (n, N) + the pair term (12) between members (radii pair_r_s, pair_r_a).
    Constraints g (B, n * n_o + n(n-1)/2) >= 0: per member and obstacle min clearance - r_a;
    per pair min distance - d_safe.
    """
    B = U.shape[0]
    n = x0s.shape[0]
    N = n_short
    no = len(orad)
    npair = n * (n - 1) // 2
    f = np.zeros(B)
    g = np.zeros((B, n * no + npair))
    P = np.zeros((n, N, 3))
    for b in range(B):
        cost = 0.0
        for i in range(n):
            x, y, z, th = x0s[i, 0], x0s[i, 1], x0s[i, 2], x0s[i, 3]
            base = 3 * N * i
            for ell in range(no):
                g[b, i * no + ell] = 1e9
            for j in range(N):
                v, w, k = U[b, base + j], U[b, base + N + j], U[b, base + 2 * N + j]
                x, y, z, th = arc(x, y, z, th, v, w, k, dt)
                P[i, j, 0], P[i, j, 1], P[i, j, 2] = x, y, z
                for ell in range(no):
                    d = obs_point_dist(x, y, ov, onv, orad, ell)
                    cost += pen12(d, r_s, r_a)
                    if d - r_a < g[b, i * no + ell]:
                        g[b, i * no + ell] = d - r_a
                e0, e1, e2 = des[i, j, 0] - x, des[i, j, 1] - y, des[i, j, 2] - z
                dth = (th - des_th[i, j] + math.pi) % (2 * math.pi) - math.pi
                cost += beta * (e0 * e0 + e1 * e1 + e2 * e2 + dth * dth)
        c = n * no
        for i in range(n):
            for i2 in range(i + 1, n):
                dmin = 1e9
                for j in range(N):
                    d = math.sqrt(
                        (P[i, j, 0] - P[i2, j, 0]) ** 2
                        + (P[i, j, 1] - P[i2, j, 1]) ** 2
                        + (P[i, j, 2] - P[i2, j, 2]) ** 2
                    )
                    cost += pen12(d, pair_r_s, pair_r_a)
                    dmin = min(dmin, d)
                g[b, c] = dmin - d_safe
                c += 1
        f[b] = cost
    return f, g


@njit(cache=True)
def _leader_segments(
    X, j0, x, y, z, th, cost, gmin, n_short, n_long, dt, sub, qmin, qmax, ov, onv, orad, r_hull,
    alpha, gamma, c_req, smin, st_out, cost_out, gmin_out,
):  # fmt: skip
    """Roll the leader vector X (3S + M) from segment j0 on, starting from state (x, y, z, th)
    with the cost and per-obstacle min clearance gmin of the segments before; record the state,
    cost and gmin at each segment start in st_out/cost_out/gmin_out (when they have rows).
    Returns (cost, end x, end y); gmin is updated in place."""
    S = n_short + n_long
    no = len(orad)
    rec = st_out.shape[0] > 0
    for j in range(j0, S):
        if rec:
            st_out[j, 0], st_out[j, 1], st_out[j, 2], st_out[j, 3] = x, y, z, th
            cost_out[j] = cost
            for ell in range(no):
                gmin_out[j, ell] = gmin[ell]
        v, w, k = X[j], X[S + j], X[2 * S + j]
        if j < n_short:
            dur, ns = dt, 1
        else:
            dur, ns = X[3 * S + j - n_short], sub
            cost += alpha * dur
        for m in range(1, ns + 1):
            px, py, _pz, pth = arc(x, y, z, th, v, w, k, dur * m / ns)
            sg = sigma_at(px, py, pth, qmin, qmax, ov, onv, orad, c_req, smin)
            cost += gamma * (1.0 - sg) * (dur / ns)
            for ell in range(no):
                d = seg_clear(px, py, pth, sg * qmin, sg * qmax, ov, onv, orad, ell)
                cost += pen11(d, r_hull)
                if d < gmin[ell]:
                    gmin[ell] = d
        x, y, z, th = arc(x, y, z, th, v, w, k, dur)
    return cost, x, y


@njit(cache=True)
def leader_fd(
    X, hs, x0, n_short, n_long, dt, sub, qmin, qmax, ov, onv, orad, r_hull, alpha, gamma, c_req,
    smin, target, r_target, clear_tol,
):  # fmt: skip
    """Cost f, constraints g (as :func:`leader_eval`) of one leader vector X and their forward
    differences with steps hs (D,): -> f, grad (D,), g (1 + n_o,), jac (1 + n_o, D).

    A perturbed control of segment j re-rolls only segments j.. (the state, cost and clearance
    at each segment start are kept from the base pass); the vertical speeds w do not enter
    (11) or the planar target constraint, so their columns are exactly zero.
    """
    S = n_short + n_long
    no = len(orad)
    D = X.shape[0]
    st = np.zeros((S, 4))
    cst = np.zeros(S)
    gm = np.zeros((S, no))
    gmin = np.full(no, 1e9)
    f0, ex, ey = _leader_segments(
        X, 0, x0[0], x0[1], x0[2], x0[3], 0.0, gmin, n_short, n_long, dt, sub, qmin, qmax,
        ov, onv, orad, r_hull, alpha, gamma, c_req, smin, st, cst, gm,
    )  # fmt: skip
    g0 = np.zeros(1 + no)
    g0[0] = r_target * r_target - (ex - target[0]) ** 2 - (ey - target[1]) ** 2
    for ell in range(no):
        g0[1 + ell] = gmin[ell] - c_req + clear_tol
    grad = np.zeros(D)
    jac = np.zeros((1 + no, D))
    none_st = np.zeros((0, 4))
    none_c = np.zeros(0)
    none_g = np.zeros((0, no))
    Xp = X.copy()
    for c in range(D):
        if S <= c < 2 * S:
            continue  # vertical speed: no influence
        if c < S:
            j = c
        elif c < 3 * S:
            j = c - 2 * S
        else:
            j = n_short + c - 3 * S
        Xp[c] = X[c] + hs[c]
        gp = gm[j].copy()
        f1, ex1, ey1 = _leader_segments(
            Xp, j, st[j, 0], st[j, 1], st[j, 2], st[j, 3], cst[j], gp, n_short, n_long, dt,
            sub, qmin, qmax, ov, onv, orad, r_hull, alpha, gamma, c_req, smin, none_st, none_c,
            none_g,
        )  # fmt: skip
        Xp[c] = X[c]
        grad[c] = (f1 - f0) / hs[c]
        gt = r_target * r_target - (ex1 - target[0]) ** 2 - (ey1 - target[1]) ** 2
        jac[0, c] = (gt - g0[0]) / hs[c]
        for ell in range(no):
            jac[1 + ell, c] = (gp[ell] - c_req + clear_tol - g0[1 + ell]) / hs[c]
    return f0, grad, g0, jac
