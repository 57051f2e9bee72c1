"""Ray casting of a scene's object rows (:mod:`.objects`) into a reflectance canvas.

Inside each object's pixel rect, pass 1 casts one ray per pixel centre; every ray is intersected
with every object whose rect contains the pixel and the **nearest hit** wins (exact occlusion
between patterns and occluders, also for intersecting objects).  Pass 2 re-renders, with
``supersample`` x ``supersample`` stratified rays, every pixel whose centre class differs from
one of its 8 neighbours (all boundary pixels: a straight edge through a pixel always separates
its centre from a neighbour's) and every pixel of patterns smaller than ``full_supersample_px``
(so sub-pixel features of distant patterns are not missed); large patterns' ring edges are
box-filtered analytically instead.  Rays that miss every object show the background below
(partial coverage is blended).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_TAN1 = math.tan(math.pi / 8)


_TAN3 = math.tan(3 * math.pi / 8)


@njit(cache=True, inline="always", error_model="numpy", fastmath=True)
def _hit(x, y, o, objs, codes):
    """Ray (x, y, 1) against object o -> (depth z [m] or -1 for a miss, value, class)."""
    typ = objs[o, 0]
    if typ == 0:  # ring pattern
        nx, ny, nz = objs[o, 10], objs[o, 11], objs[o, 12]
        nd = nx * x + ny * y + nz
        if abs(nd) < 1e-12:
            return -1.0, 0.0, 0
        tx, ty, tz = objs[o, 1], objs[o, 2], objs[o, 3]
        s = (nx * tx + ny * ty + nz * tz) / nd
        if s <= 0.0:
            return -1.0, 0.0, 0
        qx, qy, qz = s * x - tx, s * y - ty, s - tz
        px = objs[o, 4] * qx + objs[o, 5] * qy + objs[o, 6] * qz
        py = objs[o, 7] * qx + objs[o, 8] * qy + objs[o, 9] * qz
        r2 = px * px + py * py
        if r2 > objs[o, 13]:
            return -1.0, 0.0, 0
        if nd > 0.0:  # seen from behind: plain paper back
            return s, objs[o, 20], 0
        if r2 >= objs[o, 14] or r2 < objs[o, 15]:
            return s, objs[o, 18], 0
        w = codes[o]
        if w != 0 and objs[o, 16] <= r2 < objs[o, 17]:
            # sector k = floor(angle / (pi/8)) without atan2: quadrant, then 3 comparisons
            if py >= 0.0:
                if px > 0.0:
                    q, X, Y = 0, px, py
                else:
                    q, X, Y = 1, py, -px
            elif px < 0.0:
                q, X, Y = 2, -px, -py
            else:
                q, X, Y = 3, -py, px
            if Y < _TAN1 * X:
                k = 4 * q
            elif Y < X:
                k = 4 * q + 1
            elif Y < _TAN3 * X:
                k = 4 * q + 2
            else:
                k = 4 * q + 3
            if (w >> k) & 1:
                return s, objs[o, 18], 2
        return s, objs[o, 19], 1
    if typ == 1:  # sphere
        cx, cy, cz, rr = objs[o, 1], objs[o, 2], objs[o, 3], objs[o, 4]
        a = x * x + y * y + 1.0
        b = x * cx + y * cy + cz
        c = cx * cx + cy * cy + cz * cz - rr * rr
        disc = b * b - a * c
        if disc < 0.0:
            return -1.0, 0.0, 0
        sq = math.sqrt(disc)
        s = (b - sq) / a
        if s <= 0.0:
            s = (b + sq) / a
            if s <= 0.0:
                return -1.0, 0.0, 0
        return s, objs[o, 5], 3
    # box: slab test in the box frame; rows 4..12 = box axes in the camera frame
    tmin = -1e30
    tmax = 1e30
    for i in range(3):
        ax, ay, az = objs[o, 4 + 3 * i], objs[o, 5 + 3 * i], objs[o, 6 + 3 * i]
        oi = -(ax * objs[o, 1] + ay * objs[o, 2] + az * objs[o, 3])
        di = ax * x + ay * y + az
        h = objs[o, 13 + i]
        if abs(di) < 1e-15:
            if oi < -h or oi > h:
                return -1.0, 0.0, 0
        else:
            t1 = (-h - oi) / di
            t2 = (h - oi) / di
            if t1 > t2:
                t1, t2 = t2, t1
            if t1 > tmin:
                tmin = t1
            if t2 < tmax:
                tmax = t2
    if tmax < tmin or tmax <= 0.0:
        return -1.0, 0.0, 0
    s = tmin if tmin > 0.0 else tmax
    return s, objs[o, 16], 3


@njit(cache=True, inline="always", error_model="numpy", fastmath=True)
def _nearest(x, y, cand, nc, objs, codes):
    best = 1e300
    val = 0.0
    lab = -1
    for k in range(nc):
        o = cand[k]
        s, v, c = _hit(x, y, o, objs, codes)
        if s > 0.0 and s < best:
            best = s
            val = v
            lab = o * 4 + c
    return val, lab


@njit(cache=True, inline="always", error_model="numpy", fastmath=True)
def _edge_cdf(t, a, b):
    """Fraction of the unit pixel square (centred at 0) where n.p < t, for a unit normal n
    with |components| a >= b (box-filter coverage of a straight edge)."""
    h = 0.5 * (a + b)
    if t <= -h:
        return 0.0
    if t >= h:
        return 1.0
    k = 0.5 * (a - b)
    if t < -k:
        return (t + h) * (t + h) / (2.0 * a * b)
    if t > k:
        return 1.0 - (h - t) * (h - t) / (2.0 * a * b)
    return 0.5 + t / a


@njit(cache=True, inline="always", error_model="numpy", fastmath=True)
def _ring_analytic(x, y, j00, j01, j10, j11, o, objs, codes, bg):
    """Box-filtered value of ring pattern ``o`` over the pixel whose centre ray is (x, y, 1),
    treating its circles as straight edges across the pixel (exact to O(1/radius)).

    Returns (value, label, ok); ok = False when an ID-code sector edge crosses the pixel (or the
    view is degenerate), which the caller then supersamples.
    """
    if objs[o, 30] == 0.0:
        return bg, -1, False
    q0 = objs[o, 21] * x + objs[o, 22] * y + objs[o, 23]
    q1 = objs[o, 24] * x + objs[o, 25] * y + objs[o, 26]
    q2 = objs[o, 27] * x + objs[o, 28] * y + objs[o, 29]
    if q2 <= 0.0:
        return bg, -1, False
    iw = 1.0 / q2
    px = q0 * iw
    py = q1 * iw
    # d(px, py)/d(x, y), then chain with d(x, y)/d(u, v)
    a00 = (objs[o, 21] - px * objs[o, 27]) * iw
    a01 = (objs[o, 22] - px * objs[o, 28]) * iw
    a10 = (objs[o, 24] - py * objs[o, 27]) * iw
    a11 = (objs[o, 25] - py * objs[o, 28]) * iw
    p00 = a00 * j00 + a01 * j10
    p01 = a00 * j01 + a01 * j11
    p10 = a10 * j00 + a11 * j10
    p11 = a10 * j01 + a11 * j11
    r2 = px * px + py * py
    r = math.sqrt(r2)
    fp = 0.7072 * math.sqrt(p00 * p00 + p01 * p01 + p10 * p10 + p11 * p11)  # footprint [m]
    rp = math.sqrt(objs[o, 13])
    if r > rp + fp:
        return bg, -1, True
    if fp > 0.5 * rp:
        # the pixel's footprint on the plane is as large as the pattern (grazing view, or a
        # plane through the camera): straight-edge coverage is meaningless; supersample
        return bg, -1, False
    if r > 1e-12:
        gu = (px * p00 + py * p10) / r
        gv = (px * p01 + py * p11) / r
    else:
        gu, gv = fp, 0.0
    g = math.sqrt(gu * gu + gv * gv)
    if g < 1e-15:
        return bg, -1, False
    ca = abs(gu) / g
    cb = abs(gv) / g
    if cb > ca:
        ca, cb = cb, ca
    white = objs[o, 18]
    inp = _edge_cdf((rp - r) / g, ca, cb)
    nd = objs[o, 10] * x + objs[o, 11] * y + objs[o, 12]
    if nd > 0.0:  # back side: plain paper
        lab = o * 4 if r <= rp else -1
        return objs[o, 20] * inp + bg * (1.0 - inp), lab, True
    black = objs[o, 19]
    ro = math.sqrt(objs[o, 14])
    ri = math.sqrt(objs[o, 15])
    ino = _edge_cdf((ro - r) / g, ca, cb)
    ini = _edge_cdf((ri - r) / g, ca, cb)
    val = white * ini + black * (ino - ini) + white * (inp - ino) + bg * (1.0 - inp)
    if r > rp:
        lab = -1
    elif r >= ro or r < ri:
        lab = o * 4
    else:
        lab = o * 4 + 1
    w = codes[o]
    if w == 0:
        return val, lab, True
    c0 = math.sqrt(objs[o, 16])
    c1 = math.sqrt(objs[o, 17])
    if r + fp < c0 or r - fp >= c1:
        return val, lab, True
    a = math.atan2(py, px)
    if a < 0.0:
        a += 2.0 * math.pi
    f = a * (8.0 / math.pi)
    k = int(f)
    if k > 15:
        k = 15
    rel = (f - k) * (math.pi / 8.0)
    bk = (w >> k) & 1
    if c0 <= r < c1 and bk:
        lab = o * 4 + 2
    # the sector edges within the footprint whose two sides differ (the lower edge of sector k
    # at angle k pi/8 and its upper edge at (k + 1) pi/8)
    kl = (k + 15) % 16
    ku = (k + 1) % 16
    near_l = r * math.sin(rel) < fp and bk != ((w >> kl) & 1)
    near_u = r * math.sin(math.pi / 8.0 - rel) < fp and bk != ((w >> ku) & 1)
    if (near_l and near_u) or ((near_l or near_u) and objs[o, 31] == 0.0):
        return val, lab, False  # small pattern: corners dominate, supersample
    if not (near_l or near_u) and not bk:
        return val, lab, True
    in0 = _edge_cdf((c0 - r) / g, ca, cb)
    in1 = _edge_cdf((c1 - r) / g, ca, cb)
    if not (near_l or near_u):
        return val + (white - black) * (in1 - in0), lab, True
    # one straight radial edge: fraction of the pixel on sector k's side of it
    if near_l:
        phi = k * (math.pi / 8.0)
        sn, cs = -math.sin(phi), math.cos(phi)
        kn = kl
    else:
        phi = (k + 1) * (math.pi / 8.0)
        sn, cs = math.sin(phi), -math.cos(phi)
        kn = ku
    dist = sn * px + cs * py  # > 0 on sector k's side [m]
    eu = sn * p00 + cs * p10
    ev = sn * p01 + cs * p11
    ge = math.sqrt(eu * eu + ev * ev)
    if ge < 1e-15:
        return val, lab, False
    ea = abs(eu) / ge
    eb = abs(ev) / ge
    if eb > ea:
        ea, eb = eb, ea
    fk = _edge_cdf(dist / ge, ea, eb)
    white_frac = fk * bk + (1.0 - fk) * ((w >> kn) & 1)
    # corner pixels: coverage of (annulus and sector side) approximated by the product
    val += (white - black) * (in1 - in0) * white_frac
    return val, lab, True


@njit(cache=True, error_model="numpy", fastmath=True)
def render_objects(canvas, xy, jac, rects, objs, codes, full_ss, ss):
    """Ray-cast all objects into ``canvas`` (float32 HxW, in place) inside their rects."""
    n = rects.shape[0]
    if n == 0:
        return
    r0 = rects[:, 0].min()
    r1 = rects[:, 1].max()
    c0 = rects[:, 2].min()
    c1 = rects[:, 3].max()
    hh = r1 - r0
    ww = c1 - c0
    label = np.full((hh + 2, ww + 2), -1, np.int32)  # 1-pixel border of "background"
    value = np.zeros((hh + 2, ww + 2), np.float32)
    state = np.zeros((hh + 2, ww + 2), np.uint8)  # 1 ray, 2 supersample, 3 final, 4 done
    cand = np.empty(n, np.int64)
    alone = np.ones(n, np.bool_)  # rect overlaps no other rect: its only candidate is itself
    for i in range(n):
        for k in range(n):
            if k != i and (
                rects[i, 0] < rects[k, 1]
                and rects[k, 0] < rects[i, 1]
                and rects[i, 2] < rects[k, 3]
                and rects[k, 2] < rects[i, 3]
            ):
                alone[i] = False
    # pass 1: pixels covered by one ring only get the analytic box-filtered value; all others
    # (and code-sector edges) get a centre ray and a class label for pass 2
    for i in range(n):
        for v in range(rects[i, 0], rects[i, 1]):
            for u in range(rects[i, 2], rects[i, 3]):
                li, lj = v - r0 + 1, u - c0 + 1
                if state[li, lj] != 0:
                    continue
                if xy[v, u, 0] > 1e5:  # no valid ray (beyond the lens model's fold)
                    label[li, lj] = -1
                    value[li, lj] = canvas[v, u]
                    state[li, lj] = 3
                    continue
                if alone[i]:
                    cand[0] = i
                    nc = 1
                    force = full_ss[i]
                else:
                    nc = 0
                    force = False
                    for k in range(n):
                        if rects[k, 0] <= v < rects[k, 1] and rects[k, 2] <= u < rects[k, 3]:
                            cand[nc] = k
                            nc += 1
                            if full_ss[k]:
                                force = True
                x, y = xy[v, u, 0], xy[v, u, 1]
                if nc == 1 and not force and objs[cand[0], 0] == 0:
                    val, lab, ok = _ring_analytic(
                        x, y, jac[v, u, 0], jac[v, u, 1], jac[v, u, 2], jac[v, u, 3],
                        cand[0], objs, codes, canvas[v, u],
                    )  # fmt: skip
                    label[li, lj] = lab
                    if ok:
                        value[li, lj] = val
                        state[li, lj] = 3  # final
                    else:
                        state[li, lj] = 2  # supersample
                    continue
                val, lab = _nearest(x, y, cand, nc, objs, codes)
                label[li, lj] = lab
                value[li, lj] = val
                state[li, lj] = 2 if force else 1  # 1: supersample only at a class edge
    # pass 2: supersample class edges of the ray-cast pixels, code edges, small patterns
    inv = 1.0 / ss
    for i in range(n):
        for v in range(rects[i, 0], rects[i, 1]):
            for u in range(rects[i, 2], rects[i, 3]):
                li, lj = v - r0 + 1, u - c0 + 1
                st = state[li, lj]
                if st >= 4:
                    continue
                state[li, lj] = 4
                if st == 3:
                    canvas[v, u] = value[li, lj]
                    continue
                lab = label[li, lj]
                if st == 1:
                    # 4-neighbours suffice: a straight edge through the pixel always
                    # separates its centre from a 4-neighbour's centre
                    edge = (
                        label[li - 1, lj] != lab
                        or label[li + 1, lj] != lab
                        or label[li, lj - 1] != lab
                        or label[li, lj + 1] != lab
                    )
                    if not edge:
                        if lab >= 0:
                            canvas[v, u] = value[li, lj]
                        continue
                if alone[i]:
                    cand[0] = i
                    nc = 1
                else:
                    nc = 0
                    for k in range(n):
                        if rects[k, 0] <= v < rects[k, 1] and rects[k, 2] <= u < rects[k, 3]:
                            cand[nc] = k
                            nc += 1
                x0, y0 = xy[v, u, 0], xy[v, u, 1]
                j00, j01, j10, j11 = jac[v, u, 0], jac[v, u, 1], jac[v, u, 2], jac[v, u, 3]
                bg = canvas[v, u]
                acc = 0.0
                for a in range(ss):
                    dv = (a + 0.5) * inv - 0.5
                    for b in range(ss):
                        du = (b + 0.5) * inv - 0.5
                        x = x0 + j00 * du + j01 * dv
                        y = y0 + j10 * du + j11 * dv
                        val, lb = _nearest(x, y, cand, nc, objs, codes)
                        acc += val if lb >= 0 else bg
                canvas[v, u] = acc * inv * inv
