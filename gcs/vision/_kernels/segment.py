"""Segmentation: flood fills with on-demand thresholding, the pattern tests of eqs. (1)-(5),
the decoy confirmation and the raster scan (paper Sect. 3)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, uint64

from gcs.vision._kernels.layout import (
    BORDER,
    JUNK,
    LABEL_BASE,
    MAX_LABELS,
    N_REASONS,
    N_STATS,
    P_AREA_TOL,
    P_BORDER,
    P_CONC_TOL,
    P_GRAIN_CORR,
    P_MIN_CONTRAST,
    P_MIN_INNER,
    P_MIN_SIZE,
    P_RATIO2,
    P_RATIO_TOL,
    P_RECOVER,
    P_RETEST_TOL,
    P_RHO_MAX,
    P_RHO_MAX_IN,
    P_WMAX,
    P_XI,
    P_XI_INNER,
    R_BLACK_FRAC,
    R_BORDER,
    R_CONCENTRIC,
    R_CONTRAST,
    R_ELLIPSE,
    R_HOLE_OPEN,
    R_INNER_ELLIPSE,
    R_INNER_SMALL,
    R_NO_HOLE,
    R_RATIO,
    R_RETEST,
    R_ROUND_IN,
    R_ROUND_OUT,
    R_SMALL,
    S_AREA,
    S_BMEAN,
    S_CX,
    S_CXX,
    S_CXY,
    S_CY,
    S_CYY,
    S_E0,
    S_E1,
    S_ICX,
    S_ICY,
    S_IXMAX,
    S_IXMIN,
    S_IYMAX,
    S_IYMIN,
    S_LABEL,
    S_QSTART,
    S_RECOV,
    S_RHO,
    S_SIZE,
    S_SIZE_W,
    S_THR,
    S_WMEAN,
    S_XI,
    S_XMAX,
    S_XMIN,
    S_YMAX,
    S_YMIN,
    black_code,
)


@njit(cache=True, inline="always")
def _fill_black(st, width, q, tail0, i0, thr, label):
    """4-connected flood fill of pixels darker than ``thr`` from flat index ``i0``, classifying
    each pixel only when the fill reaches it (on-demand thresholding).  One compare per pixel:
    ``st < thr`` holds exactly for black pixels not labelled yet (labels, JUNK and BORDER are
    >= 256).
    Branch-free: the neighbour is always written to the queue and the tail advances only when it
    is black (noise makes that test a coin flip, which a branch would mispredict half the time).
    The segment's pixels are appended to ``q`` from ``tail0`` on; returns the new tail.  The loop
    gathers no statistics: they come from the queue afterwards, only for segments that pass the
    minimum size (most segments of a noisy background are a few pixels)."""
    # unsigned indices: no negative-index wrap-around code in the loop (about 10 % faster)
    one = uint64(1)
    uw = uint64(width)
    st[i0] = label
    q[tail0] = i0
    head = uint64(tail0)
    t = uint64(tail0) + one
    while head < t:
        i = uint64(q[head])
        head += one
        j = i - one
        v = st[j]
        c = v < thr
        st[j] = label if c else v
        q[t] = j
        t += uint64(c)
        j = i + one
        v = st[j]
        c = v < thr
        st[j] = label if c else v
        q[t] = j
        t += uint64(c)
        j = i - uw
        v = st[j]
        c = v < thr
        st[j] = label if c else v
        q[t] = j
        t += uint64(c)
        j = i + uw
        v = st[j]
        c = v < thr
        st[j] = label if c else v
        q[t] = j
        t += uint64(c)
    return np.int64(t)


@njit(cache=True)
def _fill_white(st, width, q, cnt, i0, thr, label, bx0, bx1, by0, by1, max_size):
    """Flood fill of pixels at least ``thr`` bright (and not labelled) from flat index ``i0``,
    confined to the outer bounding box [bx0, bx1] x [by0, by1]; stops early (returns size -1) when
    the fill leaves the box or exceeds ``max_size`` pixels, i.e. when the white region is not a
    hole enclosed by the ring.

    Returns (size, xmin, xmax, ymin, ymax, su, sv, suu, suv, svv, sg).
    """
    inv_w = 1.0 / width
    tail = cnt[0]
    head = tail
    sg = st[i0]
    st[i0] = label
    q[tail] = i0
    tail += 1
    y0 = int((i0 + 0.5) * inv_w)
    xmin = i0 - y0 * width
    xmax = xmin
    ymin = y0
    ymax = y0
    su = 0
    sv = 0
    suu = 0
    suv = 0
    svv = 0
    escaped = False
    while head < tail:
        i = q[head]
        head += 1
        y = int((i + 0.5) * inv_w)
        x = i - y * width
        if x <= bx0 or x >= bx1 or y <= by0 or y >= by1 or head - cnt[0] > max_size:
            escaped = True
            break
        su += x
        sv += y
        suu += x * x
        suv += x * y
        svv += y * y
        xmin = min(xmin, x)
        xmax = max(xmax, x)
        ymin = min(ymin, y)
        ymax = max(ymax, y)
        for j in (i - 1, i + 1, i - width, i + width):
            v = st[j]
            if thr <= v < LABEL_BASE:
                sg += v
                st[j] = label
                q[tail] = j
                tail += 1
    size = tail - cnt[0]
    cnt[0] = tail
    if escaped:
        size = -1
    return size, xmin, xmax, ymin, ymax, su, sv, suu, suv, svv, sg


@njit(cache=True)
def _sum_sq(n):
    """sum_{x=0}^{n} x^2 (0 for n < 0)."""
    if n < 0:
        return 0
    return n * (n + 1) * (2 * n + 1) // 6


@njit(cache=True)
def _examine(flat, st, width, height, q, cnt, qstart, thr, prm, out_row, reasons, rlo, rhi):
    """Test the black segment just filled into ``q[qstart:cnt[0]]`` (paper Sect. 3, eqs. 1-5);
    True if it is a pattern.  The caller has already rejected segments below the minimum size.
    ``rlo``, ``rhi`` (height,): per-row scratch, ``width`` / -1 on entry and on return."""
    label = black_code(cnt[1])
    tail = cnt[0]
    size = tail - qstart
    # One pass over the queue: first and last flat index (their rows are ymin, ymax) and each
    # row's leftmost and rightmost pixel; y = i // width by a multiply and shift (exact for
    # i * width < 2^40).  The segment's pixels stay JUNK (nothing below needs its own code:
    # the extents come from here, the white fill takes only unlabelled pixels) until it
    # passes; the grey sum is taken only for segments that reach the contrast test.
    mul = uint64((1 << 40) // width + 1)
    sh = uint64(40)
    uw = uint64(width)
    imin = q[qstart]
    imax = imin
    for k in range(qstart, tail):
        i = q[k]
        imin = min(imin, i)
        imax = max(imax, i)
        ui = uint64(i)
        y = ui * mul >> sh
        x = np.int64(ui - y * uw)
        rlo[y] = min(rlo[y], x)
        rhi[y] = max(rhi[y], x)
    ymin = imin // width
    ymax = imax // width
    xmin = width
    xmax = -1
    for y in range(ymin, ymax + 1):
        xmin = min(xmin, rlo[y])
        xmax = max(xmax, rhi[y])
    # Filled outer ellipse from the per-row extents of the black segment: ID code cells and the
    # hole are inside the ring, so the leftmost/rightmost black pixel of each row lies on the
    # outer boundary whatever the code.  Integer moments of the filled area (eq. 3).  (The rows
    # of a 4-connected segment between ymin and ymax all hold some of its pixels.)
    area = 0
    fu = 0
    fv = 0
    fuu = 0
    fuv = 0
    fvv = 0
    for y in range(ymin, ymax + 1):
        lo = rlo[y]
        hi = rhi[y]
        rlo[y] = width
        rhi[y] = -1
        n = hi - lo + 1
        sx = (lo + hi) * n // 2
        area += n
        fu += sx
        fv += y * n
        fuu += _sum_sq(hi) - _sum_sq(lo - 1)
        fuv += y * sx
        fvv += y * y * n
    border = int(prm[P_BORDER])
    if xmin < border or ymin < border or xmax >= width - border or ymax >= height - border:
        reasons[R_BORDER] += 1
        return False
    bu = xmax - xmin + 1
    bv = ymax - ymin + 1
    # box test: the filled disc (never more than the box) must hold the segment as a ring (the
    # black-fraction test below, with the box for the disc)
    ring = 1.0 - prm[P_RATIO2]
    tol = prm[P_AREA_TOL]
    if size > bu * bv * ring * (1.0 + tol):
        reasons[R_BLACK_FRAC] += 1
        return False
    # eq. (1): s * d_o^2 / (d_o^2 - d_i^2) estimates the full disc area; we use the filled area
    # A_o directly, which does not depend on how much of the ring the ID code prints white.
    rho = math.pi / (4.0 * area) * bu * bv - 1.0
    if abs(rho) > prm[P_RHO_MAX]:
        reasons[R_ROUND_OUT] += 1
        return False
    frac = size / area
    if frac > ring * (1.0 + tol) or frac < ring * (1.0 - prm[P_WMAX]) * (1.0 - tol):
        reasons[R_BLACK_FRAC] += 1
        return False
    cx = fu / area
    cy = fv / area
    cxx = fuu / area - cx * cx
    cxy = fuv / area - cx * cy
    cyy = fvv / area - cy * cy
    # eq. (4): semi-axes from the covariance eigenvalues.
    tr = 0.5 * (cxx + cyy)
    dd = math.sqrt(max(0.0, 0.25 * (cxx - cyy) ** 2 + cxy * cxy))
    l0 = tr + dd
    l1 = tr - dd
    if l1 <= 0.0:
        reasons[R_ELLIPSE] += 1
        return False
    e0 = 2.0 * math.sqrt(l0)
    e1 = 2.0 * math.sqrt(l1)
    # eq. (5) on the filled disc.
    xi = math.pi * e0 * e1 / area - 1.0
    if abs(xi) > prm[P_XI]:
        reasons[R_ELLIPSE] += 1
        return False
    # Inner white disc: flood fill from the centroid (or a 4-neighbour if that pixel is noise).
    sx0 = int(cx + 0.5)
    sy0 = int(cy + 0.5)
    seed = -1
    for k in range(5):
        px = sx0
        py = sy0
        if k == 1:
            px -= 1
        elif k == 2:
            px += 1
        elif k == 3:
            py -= 1
        elif k == 4:
            py += 1
        j = py * width + px
        if thr <= st[j] < LABEL_BASE:
            seed = j
            break
    if seed < 0:
        reasons[R_NO_HOLE] += 1
        return False
    (
        ws,
        wxmin,
        wxmax,
        wymin,
        wymax,
        wu,
        wv,
        wuu,
        wuv,
        wvv,
        wg,
    ) = _fill_white(st, width, q, cnt, seed, thr, label + 1, xmin, xmax, ymin, ymax, size)
    if ws < 0:
        reasons[R_HOLE_OPEN] += 1
        return False
    if ws < prm[P_MIN_INNER]:
        reasons[R_INNER_SMALL] += 1
        return False
    # eq. (2) for the inner disc.
    rho_in = math.pi / (4.0 * ws) * (wxmax - wxmin + 1) * (wymax - wymin + 1) - 1.0
    if abs(rho_in) > prm[P_RHO_MAX_IN]:
        reasons[R_ROUND_IN] += 1
        return False
    # Area ratio: inner disc / full disc = (d_i/d_o)^2; the code cells are the rest.  (On the
    # pixel counts here; candidates that pass all tests are checked again with the boundary's
    # grey levels accounted for: confirm().)
    if not ratio_bounds_ok(ws, area, prm, 1.0):
        reasons[R_RATIO] += 1
        return False
    code_white = (area - size - ws) / (area - ws)
    if code_white > prm[P_WMAX] + tol * ring or code_white < -tol * ring:
        reasons[R_RATIO] += 1
        return False
    icx = wu / ws
    icy = wv / ws
    if math.hypot(icx - cx, icy - cy) > prm[P_CONC_TOL] * 0.5 * (e0 + e1):
        reasons[R_CONCENTRIC] += 1
        return False
    # eq. (5) on the inner disc (looser: small discs, noise pixels).
    ixx = wuu / ws - icx * icx
    ixy = wuv / ws - icx * icy
    iyy = wvv / ws - icy * icy
    itr = 0.5 * (ixx + iyy)
    idd = math.sqrt(max(0.0, 0.25 * (ixx - iyy) ** 2 + ixy * ixy))
    if itr - idd <= 0.0:
        reasons[R_INNER_ELLIPSE] += 1
        return False
    ixi = math.pi * 4.0 * math.sqrt((itr + idd) * (itr - idd)) / ws - 1.0
    if abs(ixi) > prm[P_XI_INNER]:
        reasons[R_INNER_ELLIPSE] += 1
        return False
    sg = 0
    for k in range(qstart, tail):
        sg += flat[q[k]]
    bmean = sg / size
    wmean = wg / ws
    if wmean - bmean < prm[P_MIN_CONTRAST]:
        reasons[R_CONTRAST] += 1
        return False
    # the threshold must split the two levels well: a threshold near the ring's own grey level
    # makes noise holes in it that would pass for ID code cells
    trel = (thr - bmean) / (wmean - bmean)
    if trel < 0.15 or trel > 0.85:
        reasons[R_CONTRAST] += 1
        return False
    for k in range(qstart, tail):  # the pattern's own code (edge points, later scans)
        st[q[k]] = label
    out_row[S_LABEL] = label
    out_row[S_SIZE] = size
    out_row[S_SIZE_W] = ws
    out_row[S_AREA] = area
    out_row[S_CX] = cx
    out_row[S_CY] = cy
    out_row[S_CXX] = cxx
    out_row[S_CXY] = cxy
    out_row[S_CYY] = cyy
    out_row[S_ICX] = icx
    out_row[S_ICY] = icy
    out_row[S_BMEAN] = bmean
    out_row[S_WMEAN] = wmean
    out_row[S_XMIN] = xmin
    out_row[S_XMAX] = xmax
    out_row[S_YMIN] = ymin
    out_row[S_YMAX] = ymax
    out_row[S_RHO] = rho
    out_row[S_XI] = xi
    out_row[S_E0] = e0
    out_row[S_E1] = e1
    out_row[S_THR] = thr
    out_row[S_QSTART] = qstart
    out_row[S_IXMIN] = wxmin
    out_row[S_IXMAX] = wxmax
    out_row[S_IYMIN] = wymin
    out_row[S_IYMAX] = wymax
    out_row[S_RECOV] = 0.0
    return True


@njit(cache=True)
def ratio_bounds_ok(ws, area, prm, grain_up):
    """The area-ratio test: inner disc / full disc = (d_i/d_o)^2 within [1 - ratio_tol,
    1 + ratio_tol / 2] (asymmetric: blur and a threshold off the mid grey shrink the small inner
    disc, while nothing makes it grow; rings with larger holes (decoys) must not pass), widened
    for the coarse pixel count of a small disc (about +-0.6 / r of its area for radius r [px]:
    allowed for below r ~ 12 px only, larger decoys must meet the plain tolerance); above
    the ratio only ``grain_up`` times that allowance (1 for the pixel counts of
    :func:`_examine`; ``prm[P_GRAIN_CORR]`` for the outer area of :func:`corrected_area`, whose
    boundary is no longer a pixel count)."""
    rel = ws / area / prm[P_RATIO2] - 1.0
    grain = max(0.0, 0.6 / math.sqrt(ws / math.pi) - 0.05)
    return -prm[P_RATIO_TOL] - 0.5 * grain <= rel <= 0.5 * prm[P_RATIO_TOL] + grain_up * grain


@njit(cache=True)
def corrected_area(flat, width, q, row, black, white):
    """Area of the filled outer disc with its anti-aliased boundary accounted for by grey level
    [px^2] (-1 if the ring has no light surround).

    The pixel count at threshold thr takes a boundary pixel as ring when its ring coverage
    exceeds (w_out - thr) / (w_out - black), w_out the grey level just outside: 1/2 only when
    the surround is as light as the inner disc (the paper around a pattern).  Before a darker
    surround (clutter: a dark ring with a light hole on a mid-grey background) the count grows
    by up to a pixel along the whole boundary and the area ratio comes out too small, so a ring
    with a larger hole than d_i/d_o passes for a pattern.  Here the filled disc F (each row's
    pixels between its outermost ring pixels) counts 1 per pixel inside, and its boundary
    pixels (a 4-neighbour outside F) and the pixels outside it with an 8-neighbour in F count
    their ring coverage (w_out - g) / (w_out - black), clipped to [0, 1]: the sum of the
    coverage over the blurred edge, which does not depend on the threshold.  w_out = mean grey
    two pixels outside the row ends of the middle half of the rows."""
    q0 = int(row[S_QSTART])
    nb = int(row[S_SIZE])
    xmin = int(row[S_XMIN])
    xmax = int(row[S_XMAX])
    ymin = int(row[S_YMIN])
    ymax = int(row[S_YMAX])
    nr = ymax - ymin + 1
    lo = np.full(nr, width, np.int64)
    hi = np.full(nr, -1, np.int64)
    for k in range(q0, q0 + nb):
        i = q[k]
        y = i // width
        x = i - y * width
        r = y - ymin
        lo[r] = min(lo[r], x)
        hi[r] = max(hi[r], x)
    yc = 0.5 * (ymin + ymax)
    half = 0.25 * (ymax - ymin) + 0.5
    acc = 0.0
    m = 0
    for r in range(nr):
        y = ymin + r
        if abs(y - yc) <= half:
            acc += flat[y * width + lo[r] - 2] + flat[y * width + hi[r] + 2]
            m += 2
    w_out = acc / m
    if w_out - black < 0.25 * (white - black):
        return -1.0
    inv = 1.0 / (w_out - black)
    # mask of F on the box grown by 2 px (the segment is >= 5 px from the image border)
    mw = xmax - xmin + 5
    mh = nr + 4
    f = np.zeros((mh, mw), np.uint8)
    for r in range(nr):
        for x in range(lo[r], hi[r] + 1):
            f[r + 2, x - xmin + 2] = 1
    area = 0.0
    for yy in range(1, mh - 1):
        row0 = (ymin - 2 + yy) * width + xmin - 2
        for xx in range(1, mw - 1):
            if f[yy, xx]:
                edge = f[yy - 1, xx] & f[yy + 1, xx] & f[yy, xx - 1] & f[yy, xx + 1]
                if edge:
                    area += 1.0
                    continue
            else:
                near = 0
                for dy in range(-1, 2):
                    for dx in range(-1, 2):
                        near |= f[yy + dy, xx + dx]
                if not near:
                    continue
            area += min(max((w_out - flat[row0 + xx]) * inv, 0.0), 1.0)
    return area


@njit(cache=True)
def core_levels(flat, q, q0, nb, nw):
    """Black and white levels of a candidate: the mean grey of the darkest tenth of its ring's
    pixels ``q[q0 : q0 + nb]`` and of the brightest tenth of its inner disc's pixels (the next
    ``nw`` entries).  Free of the blurred edges (the plain segment means are pulled towards each
    other by them); their mean is the tracker's next threshold and the sub-pixel edge level
    (:func:`measure`).  Returns (black, white, flat index of the darkest ring pixel)."""
    hist = np.zeros(256, np.int64)
    darkest = q[q0]
    for k in range(q0, q0 + nb):
        i = q[k]
        g = flat[i]
        hist[g] += 1
        if g < flat[darkest]:
            darkest = i
    want = max(1, nb // 10)
    m = 0
    acc = 0.0
    for g in range(256):
        c = min(hist[g], want - m)
        acc += c * g
        m += c
        if m >= want:
            break
    black = acc / m if m > 0 else -1.0
    hist[:] = 0
    for k in range(q0 + nb, q0 + nb + nw):
        hist[flat[q[k]]] += 1
    want = max(1, nw // 10)
    m = 0
    acc = 0.0
    for g in range(255, -1, -1):
        c = min(hist[g], want - m)
        acc += c * g
        m += c
        if m >= want:
            break
    white = acc / m if m > 0 else -1.0
    return black, white, darkest


@njit(cache=True)
def mid_level(black, white):
    """The threshold midway between a pattern's core levels (its next tracking threshold)."""
    return min(max(int(0.5 * (black + white) + 0.5), 1), 255)


@njit(cache=True)
def _corrected_ratio_ok(flat, width, q, row, prm):
    black, white, _ = core_levels(flat, q, int(row[S_QSTART]), int(row[S_SIZE]), int(row[S_SIZE_W]))
    a = corrected_area(flat, width, q, row, black, white)
    return a > 0.0 and ratio_bounds_ok(row[S_SIZE_W], a, prm, prm[P_GRAIN_CORR])


@njit(cache=True)
def confirm(flat, width, height, q, row, thr, prm, reasons):
    """Last step before a candidate that passed :func:`_examine` at the scan's threshold
    ``thr`` is accepted: the area ratio at the candidate's own mid level with its boundary's grey
    levels accounted for.  Returns True if accepted.

    1. Its mid level: :func:`mid_level` of :func:`core_levels` (the threshold the tracker would
       scan it with in the next frame).  When ``thr`` is more than ``prm[P_RETEST_TOL]`` of the
       contrast away from it, the candidate is segmented again at the mid level and must pass
       all tests of :func:`_examine` there ((1), (5), black fraction, inner disc (2), area
       ratio, concentricity, (5) on the inner disc, contrast), with its centre within the
       concentricity tolerance of the first one: a threshold near a segment's black level
       shrinks the ring and grows the hole (the anti-aliased and blurred boundary pixels of both
       go to the white side), near its white level the opposite, so a dark disc with a lighter
       hole of another ratio passes the area-ratio test at some threshold of the search after
       failures.  The window around the candidate (its box grown by half its size + the border
       margin + 2 px) is copied into scratch buffers and segmented there from its darkest ring
       pixel, so the frame's state buffer and the scan are not disturbed.
    2. The area ratio again with the outer area of :func:`corrected_area` (at the mid level
       the inner disc's count is unbiased, the outer one only before a light surround).
    The candidate's statistics (at ``thr``) are kept; the measurement does not depend on the
    threshold (sub-pixel edges at the core levels)."""
    q0 = int(row[S_QSTART])
    nb = int(row[S_SIZE])
    nw = int(row[S_SIZE_W])
    black, white, darkest = core_levels(flat, q, q0, nb, nw)
    mid = mid_level(black, white)
    if abs(mid - thr) <= prm[P_RETEST_TOL] * (white - black):
        if not _corrected_ratio_ok(flat, width, q, row, prm):
            reasons[R_RATIO] += 1
            return False
        return True
    if flat[darkest] >= mid:
        reasons[R_RETEST] += 1
        return False
    xmin = int(row[S_XMIN])
    xmax = int(row[S_XMAX])
    ymin = int(row[S_YMIN])
    ymax = int(row[S_YMAX])
    border = int(prm[P_BORDER])
    mx = (xmax - xmin) // 2 + border + 2
    my = (ymax - ymin) // 2 + border + 2
    x0 = max(0, xmin - mx)
    x1 = min(width - 1, xmax + mx)
    y0 = max(0, ymin - my)
    y1 = min(height - 1, ymax + my)
    ww = x1 - x0 + 1
    wh = y1 - y0 + 1
    sflat = np.empty(ww * wh, np.uint8)
    sst = np.empty(ww * wh, np.uint16)
    for y in range(wh):
        for x in range(ww):
            g = flat[(y0 + y) * width + x0 + x]
            sflat[y * ww + x] = g
            sst[y * ww + x] = g
    for x in range(ww):
        sst[x] = BORDER
        sst[(wh - 1) * ww + x] = BORDER
    for y in range(wh):
        sst[y * ww] = BORDER
        sst[y * ww + ww - 1] = BORDER
    dy = darkest // width
    seed = (dy - y0) * ww + (darkest - dy * width - x0)
    sq = np.empty(2 * ww * wh + 8, np.int32)
    scnt = np.zeros(4, np.int64)
    tail = _fill_black(sst, ww, sq, 0, seed, mid, JUNK)
    scnt[0] = tail
    if tail < prm[P_MIN_SIZE]:
        reasons[R_RETEST] += 1
        return False
    scnt[1] = 1
    srow = np.zeros(N_STATS)
    sreasons = np.zeros(N_REASONS, np.int64)
    rlo = np.full(wh, ww, np.int64)
    rhi = np.full(wh, -1, np.int64)
    if not _examine(sflat, sst, ww, wh, sq, scnt, 0, mid, prm, srow, sreasons, rlo, rhi):
        reasons[R_RETEST] += 1
        return False
    d = math.hypot(srow[S_CX] + x0 - row[S_CX], srow[S_CY] + y0 - row[S_CY])
    if d > prm[P_CONC_TOL] * 0.5 * (row[S_E0] + row[S_E1]):
        reasons[R_RETEST] += 1
        return False
    if not _corrected_ratio_ok(sflat, ww, sq, srow, prm):
        reasons[R_RETEST] += 1
        return False
    return True


@njit(cache=True)
def recover(flat, st, width, height, q, cnt, qstart, thr, prm, out_row, reasons):
    """A black segment that failed the outer tests of :func:`_examine` (roundness, black
    fraction, eq. 5) may be a ring merged with another dark blob (an occluder touching or
    covering part of it): look for its hole.  On five rows through the middle half of the
    segment's box, white pixels not yet labelled that follow the segment's pixels start a
    flood fill confined to the box (:func:`_fill_white`); the first closed one that passes the
    inner-disc tests (minimum size, eq. 2, eq. 5 on the disc) is the ring's inner disc.  The
    outer ellipse is predicted from it (its moments scaled by d_o / d_i), the row's statistics
    are filled as :func:`_examine` would with that ellipse's box (grown by 15 % + 2 px, within
    the segment's box), and ``S_RECOV`` = 1, unless the ring's black margins on that ellipse
    (0.52 and 0.89 of it) are dark at fewer than 60 % of 48 angles each.  The fix then comes from the outer edge arcs
    that the occluder left visible (robust fit, :func:`gcs.vision._kernels.pipeline.measure`),
    which also rejects the candidate when too little of the edge is visible or the inner disc
    contradicts it.  Returns True if a hole was found."""
    label = black_code(cnt[1])
    tail = cnt[0]
    size = tail - qstart
    imin = q[qstart]
    imax = imin
    xmin = width
    xmax = -1
    for k in range(qstart, tail):
        i = q[k]
        imin = min(imin, i)
        imax = max(imax, i)
        x = i % width
        xmin = min(xmin, x)
        xmax = max(xmax, x)
    ymin = imin // width
    ymax = imax // width
    border = int(prm[P_BORDER])
    if ymax - ymin < 8 or xmax - xmin < 8:
        return False
    found = False
    ws = 0
    for r in range(5):
        y = ymin + (ymax - ymin) // 4 + r * (ymax - ymin) // 8
        row = y * width
        black = False
        for x in range(xmin, xmax + 1):
            v = st[row + x]
            if v == JUNK:
                black = True
                continue
            if not (black and thr <= v < LABEL_BASE):
                continue
            cnt[0] = tail
            (ws, wxmin, wxmax, wymin, wymax, wu, wv, wuu, wuv, wvv, wg) = _fill_white(
                st, width, q, cnt, row + x, thr, label + 1, xmin, xmax, ymin, ymax, size
            )
            black = False
            if ws < prm[P_MIN_INNER]:
                continue
            rho_in = math.pi / (4.0 * ws) * (wxmax - wxmin + 1) * (wymax - wymin + 1) - 1.0
            if abs(rho_in) > prm[P_RHO_MAX_IN]:
                continue
            icx = wu / ws
            icy = wv / ws
            ixx = wuu / ws - icx * icx
            ixy = wuv / ws - icx * icy
            iyy = wvv / ws - icy * icy
            itr = 0.5 * (ixx + iyy)
            idd = math.sqrt(max(0.0, 0.25 * (ixx - iyy) ** 2 + ixy * ixy))
            if itr - idd <= 0.0:
                continue
            ixi = math.pi * 4.0 * math.sqrt((itr + idd) * (itr - idd)) / ws - 1.0
            if abs(ixi) > prm[P_XI_INNER]:
                continue
            found = True
            break
        if found:
            break
    if not found:
        cnt[0] = tail
        return False
    s2 = 1.0 / prm[P_RATIO2]  # (d_o / d_i)^2
    cxx = ixx * s2
    cxy = ixy * s2
    cyy = iyy * s2
    e0 = 2.0 * math.sqrt((itr + idd) * s2)
    e1 = 2.0 * math.sqrt((itr - idd) * s2)
    hx = 1.15 * math.sqrt(4.0 * cxx) + 2.0
    hy = 1.15 * math.sqrt(4.0 * cyy) + 2.0
    bx0 = max(xmin, int(icx - hx))
    bx1 = min(xmax, int(icx + hx) + 1)
    by0 = max(ymin, int(icy - hy))
    by1 = min(ymax, int(icy + hy) + 1)
    if bx0 < border or by0 < border or bx1 >= width - border or by1 >= height - border:
        cnt[0] = tail
        reasons[R_BORDER] += 1
        return False
    sg = 0
    for k in range(qstart, tail):
        sg += flat[q[k]]
    bmean = sg / size
    wmean = wg / ws
    if wmean - bmean < prm[P_MIN_CONTRAST]:
        cnt[0] = tail
        reasons[R_CONTRAST] += 1
        return False
    # the ring's black margins (0.52 and 0.89 of the predicted outer ellipse, never printed
    # white by a code) must be dark at 60 % of 48 angles each, or the hole is not a ring's
    th = 0.5 * math.atan2(2.0 * ixy, ixx - iyy)
    ca = math.cos(th)
    sa = math.sin(th)
    mid = 0.5 * (bmean + wmean)
    for s in (0.52, 0.89):
        dark = 0
        for k in range(48):
            phi = 2.0 * math.pi * k / 48
            x = s * e0 * math.cos(phi)
            y = s * e1 * math.sin(phi)
            px = int(icx + ca * x - sa * y + 0.5)
            py = int(icy + sa * x + ca * y + 0.5)
            if 0 <= px < width and 0 <= py < height and flat[py * width + px] < mid:
                dark += 1
        if dark < 29:
            cnt[0] = tail
            return False
    for k in range(qstart, tail):
        st[q[k]] = label
    out_row[S_LABEL] = label
    out_row[S_SIZE] = size
    out_row[S_SIZE_W] = ws
    out_row[S_AREA] = math.pi * e0 * e1
    out_row[S_CX] = icx
    out_row[S_CY] = icy
    out_row[S_CXX] = cxx
    out_row[S_CXY] = cxy
    out_row[S_CYY] = cyy
    out_row[S_ICX] = icx
    out_row[S_ICY] = icy
    out_row[S_BMEAN] = bmean
    out_row[S_WMEAN] = wmean
    out_row[S_XMIN] = bx0
    out_row[S_XMAX] = bx1
    out_row[S_YMIN] = by0
    out_row[S_YMAX] = by1
    out_row[S_RHO] = 0.0
    out_row[S_XI] = 0.0
    out_row[S_E0] = e0
    out_row[S_E1] = e1
    out_row[S_THR] = thr
    out_row[S_QSTART] = qstart
    out_row[S_IXMIN] = wxmin
    out_row[S_IXMAX] = wxmax
    out_row[S_IYMIN] = wymin
    out_row[S_IYMAX] = wymax
    out_row[S_RECOV] = 1.0
    return True


@njit(cache=True, inline="always")
def _scan_row(
    flat,
    st,
    width,
    height,
    q,
    cnt,
    i0,
    i1,
    cstep,
    thr,
    prm,
    out,
    found,
    max_found,
    reasons,
    rlo,
    rhi,
    check,
):
    """Scan flat indices i0, i0 + cstep, ... < i1 of one row; returns the updated number of
    patterns found (``check`` = False: candidates are accepted without :func:`confirm`).  A rejected segment's queue entries are given back (its pixels stay
    labelled), so the queue holds only the patterns found and the segment being examined and
    stays small and in cache; ``cnt[2]`` counts all pixels labelled."""
    min_size = int(prm[P_MIN_SIZE])
    for i in range(i0, i1, cstep):
        if st[i] < thr:
            # a black pixel whose four neighbours are all white is a one-pixel segment: skipped
            # without being labelled (no fill can reach it later)
            if (
                (st[i - 1] >= thr)
                & (st[i + 1] >= thr)
                & (st[i - width] >= thr)
                & (st[i + width] >= thr)
            ):
                reasons[R_SMALL] += 1
                continue
            qstart = cnt[0]
            tail = _fill_black(st, width, q, qstart, i, thr, JUNK)
            cnt[0] = tail
            if tail - qstart < min_size:
                reasons[R_SMALL] += 1
                ok = False
            else:
                cnt[1] += 1
                outer = reasons[R_ROUND_OUT] + reasons[R_BLACK_FRAC] + reasons[R_ELLIPSE]
                ok = _examine(
                    flat, st, width, height, q, cnt, qstart, thr, prm, out[found], reasons, rlo, rhi
                )
                recovered = False
                if (
                    not ok
                    and check
                    and prm[P_RECOVER] != 0.0
                    and reasons[R_ROUND_OUT] + reasons[R_BLACK_FRAC] + reasons[R_ELLIPSE] > outer
                    and tail - qstart >= 2 * min_size
                ):
                    ok = recover(
                        flat, st, width, height, q, cnt, qstart, thr, prm, out[found], reasons
                    )
                    recovered = ok
                if (
                    ok
                    and check
                    and not recovered
                    and not confirm(flat, width, height, q, out[found], thr, prm, reasons)
                ):
                    ok = False
                    for k in range(qstart, cnt[0]):  # its own codes are not needed
                        st[q[k]] = JUNK
                if not ok and cnt[1] >= MAX_LABELS:
                    # out of codes: this segment becomes JUNK and its code is used again
                    for k in range(qstart, cnt[0]):
                        st[q[k]] = JUNK
                    cnt[1] -= 1
            cnt[2] += cnt[0] - qstart
            if ok and recovered and found + 1 >= max_found:
                # a candidate recovered from its hole in the last free slot is provisional (the
                # fit may still reject it): the scan goes on, and a plain candidate found
                # later takes the slot (cnt[3] = 1 while it holds the provisional one)
                cnt[3] = 1
            elif ok:
                cnt[3] = 0
                found += 1
                if found >= max_found:
                    return found
            else:
                cnt[0] = qstart
    return found


@njit(cache=True)
def scan(
    flat, st, width, x0, y0, x1, y1, q, cnt, start, thr, prm, out, max_found, reasons, step, cstep,
    check,
):  # fmt: skip
    """Raster scan of the loaded window [x0, x1] x [y0, y1] (rim included; see
    :func:`load_window`) from flat index ``start`` for black pixels not yet labelled; each starts
    a flood fill and, when large enough, the segment tests (:func:`_examine`).

    Only every ``step``-th row is scanned (the rows y = start row mod step, from the start row
    on, wrapping around, the start row's left part last), and in them every ``cstep``-th pixel:
    a pattern whose image spans at least ``step`` rows crosses one of them with its black ring,
    in runs at least as long as the ring is wide along the row, so one of its pixels is on the
    lattice when that is at least ``cstep``; the fill then takes in the whole ring whatever rows
    it covers, and segments that meet no lattice pixel are never classified at all.
    ``check``: candidates must pass :func:`confirm`, and segments that fail the outer tests are
    searched for a ring's hole (:func:`recover`); False only for a tracked pattern's window (it
    passed when it was first found, tracking follows it at its own mid level, and a ring cut by
    the window's rim is left to the full search).
    Stops after ``max_found`` patterns; returns how many were found (their statistics in
    ``out[0:found]``).  Found patterns stay labelled, so a later scan in the same frame skips them.
    """
    if max_found <= 0:
        return 0
    cnt[3] = 0
    height = st.size // width
    step = max(1, step)
    cstep = max(1, cstep)
    ys = start // width
    ys = min(max(ys, y0 + 1), y1 - 1)
    r0 = y0 + 1 + ((ys - (y0 + 1)) % step)
    nr = (y1 - 1 - r0) // step + 1  # scanned rows r0, r0 + step, ... < y1
    if nr <= 0:
        return 0
    k0 = (ys - r0) // step
    found = 0
    rlo = np.full(height, width, np.int64)  # per-row extents scratch of _examine
    rhi = np.full(height, -1, np.int64)
    for k in range(nr + 1):
        y = r0 + ((k0 + k) % nr) * step
        row = y * width
        lo = row + x0 + 1
        hi = row + x1
        if k == 0:
            lo = max(lo, min(start, hi))
        elif k == nr:
            hi = min(hi, max(start, lo))
        found = _scan_row(
            flat,
            st,
            width,
            height,
            q,
            cnt,
            lo,
            hi,
            cstep,
            thr,
            prm,
            out,
            found,
            max_found,
            reasons,
            rlo,
            rhi,
            check,
        )
        if found >= max_found:
            break
    if cnt[3] and found < max_found:
        found += 1  # the provisional recovered candidate (see _scan_row)
    cnt[3] = 0
    return found
