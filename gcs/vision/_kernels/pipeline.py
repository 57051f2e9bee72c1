"""Everything after segmentation for the patterns of a frame (:func:`measure`), and one compiled
call per step of a frame (each call from Python costs 3-6 us with cold caches)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from gcs.vision._kernels.code import read_code, sector_leak
from gcs.vision._kernels.conic import conic_centre, fit_conic
from gcs.vision._kernels.edges import edge_points, inner_edge_points
from gcs.vision._kernels.layout import (
    CODE_CELLS,
    D_AXES,
    D_BW,
    D_COV,
    D_IDSTAT,
    D_MARGIN,
    D_OCC,
    D_OK,
    D_PHASE,
    D_POS,
    D_PX,
    D_QUAL,
    D_ROT,
    D_ROUND,
    D_WORD,
    M_BAND,
    M_BLURCORR,
    M_CODE0,
    M_CODE2,
    M_CODE_MID,
    M_CODE_WIDTH,
    M_CONC,
    M_ID_CONTRAST,
    M_ITER,
    M_MAX_OCC,
    M_MIN_CELL,
    M_OCC_COV,
    M_OUTLIER,
    M_QXI,
    M_R_IN,
    M_R_OUT,
    M_RATIO2,
    M_RATIO_TOL,
    M_READ,
    M_S2_FLOOR,
    M_TRACK_MARGIN,
    N_SUB,
    O_BLACK,
    O_COV,
    O_GAIN,
    O_IDSTAT,
    O_MARGIN,
    O_NPTS,
    O_OCC,
    O_OK,
    O_PHASE,
    O_POS,
    O_ROT,
    O_SIG2,
    O_WHITE,
    O_WORD,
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
    S_WMEAN,
    S_XI,
    S_XMAX,
    S_XMIN,
    S_YMAX,
    S_YMIN,
    T_START,
    T_THR,
    T_X0,
    T_X1,
    T_Y0,
    T_Y1,
    compact,
    load_window,
    relabel,
)
from gcs.vision._kernels.lens import project_point, undistort
from gcs.vision._kernels.pose import pose_from_conic
from gcs.vision._kernels.segment import core_levels, mid_level, scan

N_BINS = 24
"""Angular bins of the outer boundary for the occluded share (15 deg each)."""


@njit(cache=True)
def conic_axes(Q):
    """Semi-axes (major, minor) of the ellipse x^T Q x = 0 in its coordinates' units (NaN when
    it is not an ellipse)."""
    a = Q[0, 0]
    b = Q[0, 1]
    c = Q[1, 1]
    u, v = conic_centre(Q)
    f = Q[0, 2] * u + Q[1, 2] * v + Q[2, 2]
    tr = 0.5 * (a + c)
    dd = math.sqrt(max(0.0, 0.25 * (a - c) ** 2 + b * b))
    lb = tr + dd
    ls = tr - dd
    if a * c - b * b <= 0.0 or not (-f / ls > 0.0 and -f / lb > 0.0):
        return math.nan, math.nan
    return math.sqrt(-f / ls), math.sqrt(-f / lb)


@njit(cache=True)
def recovered_ok(flat, width, height, edge, n_in, row, mp, black, white):
    """The checks of a candidate recovered from its hole (``S_RECOV``), on the inlier edge points
    ``edge[0:n_in]`` [px]: the ellipse through them is concentric with the hole (within
    ``mp[M_CONC]`` of its mean semi-axis), holds it in the pattern's area ratio (d_i/d_o)^2
    within -``mp[M_RATIO_TOL]`` .. +``mp[M_RATIO_TOL]`` / 2 (the tests of an unoccluded ring),
    has the hole's aspect ratio, and the ring's black margins (0.52 and 0.89 of that ellipse, never printed white by a code)
    are darker than the mid level at no less than 1 - ``mp[M_MAX_OCC]`` of 48 angles each."""
    Qp = fit_conic(edge, n_in, 1)
    a, b = conic_axes(Qp)
    if not b > 0.0:
        return False
    u, v = conic_centre(Qp)
    if math.hypot(u - row[S_ICX], v - row[S_ICY]) > mp[M_CONC] * 0.5 * (a + b):
        return False
    rel = row[S_SIZE_W] / (math.pi * a * b) / mp[M_RATIO2] - 1.0
    if not -mp[M_RATIO_TOL] <= rel <= 0.5 * mp[M_RATIO_TOL]:
        return False
    # the images of two concentric circles are nearly similar ellipses: the same aspect ratio
    # (the hole's, from its moments) within 0.15 + 1.5 / sqrt(its pixels) in log
    if abs(math.log(a / b) - math.log(row[S_E0] / row[S_E1])) > 0.15 + 1.5 / math.sqrt(
        row[S_SIZE_W]
    ):
        return False
    # major axis direction of Qp: eigenvector of its 2x2 part with the smaller eigenvalue
    th = 0.5 * math.atan2(2.0 * Qp[0, 1], Qp[0, 0] - Qp[1, 1]) + 0.5 * math.pi
    ca = math.cos(th)
    sa = math.sin(th)
    mid = 0.5 * (black + white)
    need = (1.0 - mp[M_MAX_OCC]) * 48
    for s in (0.52, 0.89):
        dark = 0
        for k in range(48):
            phi = 2.0 * math.pi * k / 48
            x = s * a * math.cos(phi)
            y = s * b * math.sin(phi)
            px = u + ca * x - sa * y
            py = v + sa * x + ca * y
            g = _grey(flat, width, height, px, py)
            if 0.0 <= g < mid:
                dark += 1
        if dark < need:
            return False
    return True


@njit(cache=True)
def _grey(flat, width, height, u, v):
    """Grey level of the pixel nearest to (u, v), -1 outside the image."""
    x = int(u + 0.5)
    y = int(v + 0.5)
    if x < 0 or y < 0 or x >= width or y >= height:
        return -1.0
    return float(flat[y * width + x])


@njit(cache=True)
def sampson_px(Q, pts, n, fpx, res):
    """Sampson distance of ``pts[0:n]`` (normalized coordinates) to the conic Q, times ``fpx``
    (pixels per normalized unit), into ``res``."""
    for k in range(n):
        x = pts[k, 0]
        y = pts[k, 1]
        m0 = Q[0, 0] * x + Q[0, 1] * y + Q[0, 2]
        m1 = Q[1, 0] * x + Q[1, 1] * y + Q[1, 2]
        m2 = Q[2, 0] * x + Q[2, 1] * y + Q[2, 2]
        val = x * m0 + y * m1 + m2
        g = 2.0 * math.sqrt(m0 * m0 + m1 * m1)
        res[k] = abs(val) / g * fpx if g > 0.0 else 1e9


@njit(cache=True)
def robust_outer_fit(edge, edge_norm, n, row, iters, k_out, fpx, keep):
    """Conic of the outer boundary from its edge points with outlier rejection (eq. 6).

    Points far from the segment's moment ellipse (eqs. 3-4: |Mahalanobis radius - 1| > 0.3) are
    dropped first: on a ring merged with another dark blob they lie on the blob.  Then a conic
    is fitted (:func:`gcs.vision._kernels.conic.fit_conic`); if a point is more than 1 px off
    it, the inliers of a random sample consensus (:func:`ransac_inliers`) replace the points.
    Then points farther than ``k_out`` robust sigmas (1.4826 MAD of the Sampson distances in
    pixels, at least 0.3 px) are rejected and the conic refitted, until none is rejected.  ``keep`` (n,) receives 1
    for an inlier.  Returns (Q, inliers, robust sigma [px])."""
    cx = row[S_CX]
    cy = row[S_CY]
    a = row[S_CXX]
    b = row[S_CXY]
    c = row[S_CYY]
    det = a * c - b * b
    m = 0
    for k in range(n):
        keep[k] = 1
    if det > 0.0:
        # filled-disc covariance of an ellipse of semi-axes e: e^2 / 4 along each axis
        ia = c / det * 0.25
        ib = -b / det * 0.25
        ic = a / det * 0.25
        for k in range(n):
            du = edge[k, 0] - cx
            dv = edge[k, 1] - cy
            rr = math.sqrt(max(ia * du * du + 2.0 * ib * du * dv + ic * dv * dv, 0.0))
            if abs(rr - 1.0) > 0.3:
                keep[k] = 0
    res = np.empty(n)
    Q = np.zeros((3, 3))
    sig = 0.0
    for rnd in range(5):
        m = 0
        for k in range(n):
            if keep[k]:
                m += 1
        if m < 8:
            return Q, m, sig
        pts = np.empty((m, 2))
        j = 0
        for k in range(n):
            if keep[k]:
                pts[j, 0] = edge_norm[k, 0]
                pts[j, 1] = edge_norm[k, 1]
                j += 1
        Q = fit_conic(pts, m, iters)
        sampson_px(Q, edge_norm, n, fpx, res)
        r_in = np.empty(m)
        j = 0
        worst = 0.0
        for k in range(n):
            if keep[k]:
                r_in[j] = res[k]
                worst = max(worst, res[k])
                j += 1
        if rnd == 0 and worst > 1.0:
            # a least-squares fit pulled by a long run of wrong points (an occluder's edge
            # along the ring) hides them among the residuals: restart from the consensus
            ransac_inliers(edge_norm, n, keep, fpx, 0.6, res)
            continue
        sig = 1.4826 * np.median(r_in)
        lim = max(k_out * sig, 0.3)
        changed = False
        for k in range(n):
            if keep[k] and res[k] > lim:
                keep[k] = 0
                changed = True
        if not changed:
            break
    m = 0
    for k in range(n):
        if keep[k]:
            m += 1
    return Q, m, sig


@njit(cache=True)
def ransac_inliers(edge_norm, n, keep, fpx, tol_px, res):
    """Random sample consensus for an ellipse among the points with ``keep`` = 1: 96 conics
    through 5 points each (a fixed pseudo-random sequence, so the result depends only on the
    points), the one with the most points within ``tol_px`` wins; ``keep`` is set to its
    inliers.  ``res`` (n,): scratch."""
    idx = np.empty(n, np.int64)
    m = 0
    for k in range(n):
        if keep[k]:
            idx[m] = k
            m += 1
    if m < 8:
        return
    sample = np.empty((5, 2))
    best = -1
    best_keep = np.zeros(n, np.int64)
    state = np.uint64(0x9E3779B97F4A7C15)
    for _it in range(96):
        for s in range(5):
            state = state * np.uint64(6364136223846793005) + np.uint64(1442695040888963407)
            j = idx[int((state >> np.uint64(33)) % np.uint64(m))]
            sample[s, 0] = edge_norm[j, 0]
            sample[s, 1] = edge_norm[j, 1]
        Qs = fit_conic(sample, 5, 0)
        if Qs[0, 0] * Qs[1, 1] - Qs[0, 1] * Qs[0, 1] <= 0.0:
            continue  # not an ellipse
        sampson_px(Qs, edge_norm, n, fpx, res)
        cnt = 0
        for k in range(m):
            if res[idx[k]] <= tol_px:
                cnt += 1
        if cnt > best:
            best = cnt
            for k in range(n):
                best_keep[k] = 0
            for k in range(m):
                if res[idx[k]] <= tol_px:
                    best_keep[idx[k]] = 1
    if best >= 8:
        for k in range(n):
            keep[k] = best_keep[k]


@njit(cache=True)
def occluded_share(edge, keep, n, cx, cy):
    """Share of the outer boundary without support: of :data:`N_BINS` angular bins about the
    ellipse centre (cx, cy) [px], those with no inlier among ``edge[0:n]`` (``keep`` = 1) or
    more rejected points than inliers.  Then the inliers are moved to the front of ``edge``
    (order kept)."""
    inl = np.zeros(N_BINS, np.int64)
    outl = np.zeros(N_BINS, np.int64)
    for k in range(n):
        a = math.atan2(edge[k, 1] - cy, edge[k, 0] - cx)
        b = int((a + math.pi) / (2.0 * math.pi) * N_BINS) % N_BINS
        if keep[k]:
            inl[b] += 1
        else:
            outl[b] += 1
    occ = 0
    for i in range(N_BINS):
        if inl[i] == 0 or outl[i] > inl[i]:
            occ += 1
    return occ / N_BINS


@njit(cache=True)
def compact_points(edge, edge_norm, keep, n):
    """Move the points with ``keep`` = 1 to the front of ``edge`` and ``edge_norm`` (order
    kept); returns their count."""
    j = 0
    for k in range(n):
        if keep[k]:
            edge[j, 0] = edge[k, 0]
            edge[j, 1] = edge[k, 1]
            edge_norm[j, 0] = edge_norm[k, 0]
            edge_norm[j, 1] = edge_norm[k, 1]
            j += 1
    return j


@njit(cache=True)
def position_cov(pos, alt, sig_px, n_in, r_px, fpx, sig2, occ, mp, out):
    """Position covariance [m^2] (6: xx, xy, xz, yy, yz, zz) of a fix at ``pos``.

    Along the line of sight: the relative range error equals the relative radius error,
    sigma_D = D sigma_R / R, sigma_R^2 = s^2 / n + (0.1 px)^2 + (0.3 sigma_blur^2 / 2R)^2 (s the
    edge points' robust scatter [px] over n inliers; a floor for the edge level and the pixel
    grain; a third of the blur-shrink correction); across it sigma_lat = D sigma_c / f,
    sigma_c^2 = 2 s^2 / n + (0.05 px)^2.  Both are inflated by 1 + ``mp[M_OCC_COV]`` occ /
    (1 - occ) for the occluded share occ (a fit to an arc constrains the centre and the size
    less than one to the whole ellipse).  The two-fold ambiguity adds d d^T / 4 with d the
    difference to the rejected candidate, so that choosing the wrong one is a 2-sigma error."""
    D = math.sqrt(pos[0] ** 2 + pos[1] ** 2 + pos[2] ** 2)
    s2 = sig_px * sig_px / max(n_in, 1)
    shrink = 0.3 * sig2 / (2.0 * r_px)
    sr2 = s2 + 0.01 + shrink * shrink
    sc2 = 2.0 * s2 + 0.0025
    infl = 1.0 + mp[M_OCC_COV] * occ / max(1.0 - occ, 1e-3)
    var_d = (D * D * sr2 / (r_px * r_px)) * infl * infl
    var_l = (D * D * sc2 / (fpx * fpx)) * infl * infl
    el = np.empty(3)
    for i in range(3):
        el[i] = pos[i] / D
    d = np.empty(3)
    for i in range(3):
        d[i] = pos[i] - alt[i]
    k = 0
    for i in range(3):
        for j in range(i, 3):
            eye = 1.0 if i == j else 0.0
            out[k] = var_l * (eye - el[i] * el[j]) + var_d * el[i] * el[j] + 0.25 * d[i] * d[j]
            k += 1


@njit(cache=True)
def measure(flat, st, q, width, height, row, K, dist, mp, edge, edge_norm, out, ll, read):
    """Everything after detection for one pattern (sub-pixel boundary, undistortion, robust conic,
    pose, covariance, ID code) in one compiled call; results in ``out`` (O_* indices), the code
    hypotheses' log-likelihoods in ``ll`` (when read).  ``read``: 0 skips the code read.
    Returns ok (False also when the occluded share exceeds ``mp[M_MAX_OCC]`` or the inner disc
    contradicts the fix)."""
    out[:] = 0.0
    blur = np.zeros(2)
    # ring black: mean of the darkest tenth of the black segment's pixels.  (The mean of its
    # darker half is pulled up on far ID patterns, where the blurred white code cells reach most
    # of the ring's pixels; that raised the edge level and made the outer ellipse too large.)
    # Paper white: mean of the brightest tenth of the inner disc's pixels (the paper margin
    # outside the ring is too narrow on distant patterns to show its true white under blur).
    # With both levels free of the blurred edges, the mid-level contour is the true edge up to
    # the curvature shrink sigma^2 / 2R, which blur_correction removes.
    black_lo, white_c, _ = core_levels(
        flat, q, int(row[S_QSTART]), int(row[S_SIZE]), int(row[S_SIZE_W])
    )
    if black_lo < 0.0:
        black_lo = row[S_BMEAN]
    if white_c < 0.0:
        white_c = row[S_WMEAN]
    n = edge_points(
        flat,
        st,
        width,
        int(row[S_LABEL]),
        int(row[S_XMIN]),
        int(row[S_XMAX]),
        int(row[S_YMIN]),
        int(row[S_YMAX]),
        row[S_CX],
        row[S_CY],
        mp[M_BAND],
        white_c,
        black_lo,
        edge,
        blur,
    )
    out[O_NPTS] = n
    if n < 8:
        return False
    undistort(edge[:n], K, dist, edge_norm)
    fpx = math.sqrt(K[0, 0] * K[1, 1])
    keep = np.empty(n, np.int64)
    Q, n_in, sig_px = robust_outer_fit(
        edge, edge_norm, n, row, int(mp[M_ITER]), mp[M_OUTLIER], fpx, keep
    )
    if n_in < 8:
        return False
    ou, ov = conic_centre(Q)
    cen = np.empty(3)
    cen[0] = ou
    cen[1] = ov
    cen[2] = 1.0
    cxp, cyp = project_point(cen, K, dist)
    occ = occluded_share(edge, keep, n, cxp, cyp)
    compact_points(edge, edge_norm, keep, n)
    out[O_OCC] = occ
    if occ > mp[M_MAX_OCC]:
        return False
    if row[S_RECOV] != 0.0 and not recovered_ok(
        flat, width, height, edge, n_in, row, mp, black_lo, white_c
    ):
        return False
    ic = np.empty((1, 2))
    icp = np.empty((1, 2))
    icp[0, 0] = row[S_ICX]
    icp[0, 1] = row[S_ICY]
    undistort(icp, K, dist, ic)
    ni = inner_edge_points(
        flat,
        st,
        width,
        int(row[S_LABEL]) + 1,
        int(row[S_IXMIN]),
        int(row[S_IXMAX]),
        int(row[S_IYMIN]),
        int(row[S_IYMAX]),
        row[S_ICX],
        row[S_ICY],
        mp[M_BAND],
        white_c,
        black_lo,
        edge[n_in:],
    )
    inner_norm = edge_norm[n_in : n_in + ni]
    undistort(edge[n_in : n_in + ni], K, dist, inner_norm)
    pose = np.zeros(15)
    if not pose_from_conic(
        Q, mp[M_R_OUT], mp[M_R_IN], ic[0, 0] - ou, ic[0, 1] - ov, inner_norm, ni, pose
    ):
        return False
    # inner disc as the consistency check: its edge points must lie on the inner circle the
    # fix predicts (RMS Sampson distance, pixels) within the edge scatter and a pixel
    if ni >= 8 and pose[10] * fpx > max(1.0, 4.0 * sig_px):
        return False
    rr = math.sqrt(row[S_E0] * row[S_E1])  # mean semi-axis [px] (eq. 4)
    minor = row[S_E1]
    # Blur shrinks the mid-grey contour of a dark convex disc by sigma^2 / (2 R) (sigma^2: PSF
    # variance incl. the pixel box = measured spread - 1/12 of the differencing); R = mean
    # semi-axis [px].  Scale the position by R / (R + shift) to undo it.
    sig2 = 0.25  # assumed when too few profiles were measured
    if blur[1] >= 4:
        sig2 = min(max(blur[0] / blur[1] - 1.0 / 12.0, 0.0), 4.0)
    if mp[M_BLURCORR] != 0.0:
        f = 1.0 / (1.0 + sig2 / (2.0 * rr * rr))
        for i in range(3):
            pose[i] *= f
            pose[6 + i] *= f
    out[O_SIG2] = sig2
    out[O_BLACK] = black_lo
    out[O_WHITE] = white_c
    out[0:11] = pose[0:11]
    out[O_OK] = 1.0
    position_cov(pose[0:3], pose[6:9], sig_px, n_in, rr, fpx, sig2, occ, mp, out[O_COV : O_COV + 6])
    if mp[M_READ] == 0.0 or read == 0:
        return True
    # physical limits of the code: a sector (along the ring at the code's mid radius, on the
    # ellipse's minor axis) and the code annulus' width must span a minimum of pixels
    cell_px = 2.0 * math.pi * mp[M_CODE_MID] * minor / CODE_CELLS
    if cell_px < mp[M_MIN_CELL] or mp[M_CODE_WIDTH] * minor < 0.8:
        out[O_IDSTAT] = 2.0
        return True
    if row[S_WMEAN] - row[S_BMEAN] < mp[M_ID_CONTRAST]:
        out[O_IDSTAT] = 3.0
        return True
    leak = sector_leak(2.0 * math.pi * mp[M_CODE_MID] * rr / CODE_CELLS, math.sqrt(sig2), N_SUB)
    ok, word, rot, phase, margin, gain = read_code(
        flat, width, height, K, dist, pose[0:3], pose[3:6], mp[M_CODE0 : M_CODE2 + 1], N_SUB,
        black_lo, white_c, leak, mp[M_S2_FLOOR], ll,
    )  # fmt: skip
    if not ok:
        out[O_IDSTAT] = 4.0
        return True
    out[O_IDSTAT] = 1.0
    out[O_WORD] = word
    out[O_MARGIN] = margin
    out[O_PHASE] = phase
    out[O_ROT] = rot
    out[O_GAIN] = gain
    return True


@njit(cache=True)
def measure_all(
    flat, st, q, width, height, rows, n, K, dist, mp, edge, edge_norm, mouts, dv, tracks, lls,
    reads,
):  # fmt: skip
    """:func:`measure` for the patterns ``rows[0:n]``: results in ``mouts[k]``, the code
    log-likelihoods in ``lls[k]`` (``reads[k]`` = 0: not read), the detection vector (D_*) in
    ``dv[k]``; the tracks (T_*) of the measured ones, in order, in ``tracks``.
    Next threshold: midway between the ring's black and the disc's white (the cores' levels of
    :func:`measure`: the plain segment means are biased towards each other by the blurred edges,
    which puts the threshold low, where the inner disc looks too large for the ratio test).
    Returns the number of measured patterns."""
    nt = 0
    for k in range(n):
        row = rows[k]
        o = mouts[k]
        d = dv[k]
        d[:] = 0.0
        if not measure(
            flat, st, q, width, height, row, K, dist, mp, edge, edge_norm, o, lls[k], reads[k]
        ):
            continue
        d[D_OK] = 1.0
        for i in range(6):
            d[D_POS + i] = o[O_POS + i]
        d[D_PX] = row[S_CX]
        d[D_PX + 1] = row[S_CY]
        d[D_AXES] = row[S_E0]
        d[D_AXES + 1] = row[S_E1]
        d[D_ROUND] = abs(row[S_RHO])
        d[D_BW] = row[S_SIZE_W] / row[S_SIZE]
        contrast = row[S_WMEAN] - row[S_BMEAN]
        d[D_QUAL] = (
            max(0.0, 1.0 - abs(row[S_XI]) / mp[M_QXI])
            * min(1.0, contrast / 100.0)
            * min(1.0, row[S_E1] / 8.0)
        )
        d[D_IDSTAT] = o[O_IDSTAT]
        d[D_WORD] = o[O_WORD]
        d[D_MARGIN] = o[O_MARGIN]
        d[D_PHASE] = o[O_PHASE]
        d[D_ROT] = o[O_ROT]
        d[D_OCC] = o[O_OCC]
        for i in range(6):
            d[D_COV + i] = o[O_COV + i]
        t = tracks[nt]
        nt += 1
        t[T_THR] = mid_level(o[O_BLACK], o[O_WHITE])
        t[T_START] = int(row[S_CY] + 0.5) * width + int(row[S_CX] + 0.5)
        mx = int(mp[M_TRACK_MARGIN] * (row[S_XMAX] - row[S_XMIN])) + 4
        my = int(mp[M_TRACK_MARGIN] * (row[S_YMAX] - row[S_YMIN])) + 4
        t[T_X0] = int(row[S_XMIN]) - mx
        t[T_Y0] = int(row[S_YMIN]) - my
        t[T_X1] = int(row[S_XMAX]) + mx
        t[T_Y1] = int(row[S_YMAX]) + my
    return nt


@njit(cache=True)
def track_window(flat, st, width, height, q, cnt, rows, n, track, prm, reasons):
    """Step 1 of a frame for one tracked pattern (``track``: T_* row): load the window around
    its last detection (clipped; the patterns ``rows[0:n]`` found before keep their labels) and
    scan it from the last centre at the pattern's threshold for one pattern, into ``rows[n]``.
    Returns 1 if found and not touching the window's rim (a ring there may be cut by it: left
    to the full search), else 0."""
    if cnt[0] > width * height:
        cnt[0] = compact(q, rows, n)
    x0, y0, x1, y1 = load_window(
        flat, st, width, height, track[T_X0], track[T_Y0], track[T_X1], track[T_Y1]
    )
    if n:
        relabel(st, q, rows, n)
    if scan(
        flat, st, width, x0, y0, x1, y1, q, cnt, track[T_START], track[T_THR], prm, rows[n:], 1,
        reasons, 1, 1, False,
    ):  # fmt: skip
        r = rows[n]
        if r[S_XMIN] > x0 + 1 and r[S_XMAX] < x1 - 1 and r[S_YMIN] > y0 + 1 and r[S_YMAX] < y1 - 1:
            return 1
    return 0


@njit(cache=True)
def search_frame(
    flat, st, width, height, q, cnt, rows, n, want, start, thr, prm, reasons, step, cstep, K,
    dist, mp, edge, edge_norm, mouts, dv, tracks, lls, reads, res,
):  # fmt: skip
    """Step 2 of a frame: load the whole frame (the patterns ``rows[0:n]`` found before keep
    their labels, so the scan skips them) and scan it at ``thr`` for up to ``want - n`` more
    patterns, into ``rows[n:]``; if there are any patterns then, :func:`measure_all` for all of
    them.  ``res`` (2,): [patterns found by this scan, patterns measured]."""
    cnt[0] = compact(q, rows, n)
    load_window(flat, st, width, height, 0, 0, width - 1, height - 1)
    relabel(st, q, rows, n)
    found = scan(
        flat, st, width, 0, 0, width - 1, height - 1, q, cnt, start, thr, prm, rows[n:],
        want - n, reasons, step, cstep, True,
    )  # fmt: skip
    res[0] = found
    res[1] = 0
    if n + found:
        res[1] = measure_all(
            flat, st, q, width, height, rows, n + found, K, dist, mp, edge, edge_norm, mouts, dv,
            tracks, lls, reads,
        )  # fmt: skip
