"""Everything after segmentation for the patterns of a frame (:func:`measure`), and one compiled
call per step of a frame (each call from Python costs 3-6 us with cold caches)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from gcs.vision._kernels.code import (
    read_code,
)
from gcs.vision._kernels.conic import (
    conic_centre,
    fit_conic,
)
from gcs.vision._kernels.edges import (
    edge_points,
    inner_edge_points,
)
from gcs.vision._kernels.layout import (
    CODE_CELLS,
    D_AXES,
    D_BITS,
    D_BW,
    D_IDSTAT,
    D_OK,
    D_PHASE,
    D_POS,
    D_PX,
    D_QUAL,
    D_ROUND,
    D_UNC,
    M_BAND,
    M_BLURCORR,
    M_CODE0,
    M_CODE2,
    M_CODE_MID,
    M_CODE_WIDTH,
    M_ID_BLUR,
    M_ID_CONTRAST,
    M_ITER,
    M_MARGIN,
    M_MIN_CELL,
    M_QXI,
    M_R_IN,
    M_R_OUT,
    M_READ,
    M_TRACK_MARGIN,
    N_SUB,
    O_BITS,
    O_BLACK,
    O_IDSTAT,
    O_NPTS,
    O_OK,
    O_PHASE,
    O_POS,
    O_SIG2,
    O_UNC,
    O_WHITE,
    S_BMEAN,
    S_CX,
    S_CY,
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
from gcs.vision._kernels.lens import (
    undistort,
)
from gcs.vision._kernels.pose import (
    pose_from_conic,
)
from gcs.vision._kernels.segment import (
    core_levels,
    mid_level,
    scan,
)


@njit(cache=True)
def measure(flat, st, q, width, height, row, K, dist, mp, edge, edge_norm, out):
    """Everything after detection for one pattern (sub-pixel boundary, undistortion, conic, pose,
    code sectors) in one compiled call; results in ``out`` (O_* indices).  Returns ok."""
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
    Q = fit_conic(edge_norm, n, int(mp[M_ITER]))
    ic = np.empty((1, 2))
    icp = np.empty((1, 2))
    icp[0, 0] = row[S_ICX]
    icp[0, 1] = row[S_ICY]
    undistort(icp, K, dist, ic)
    ou, ov = conic_centre(Q)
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
        edge[n:],
    )
    inner_norm = edge_norm[n : n + ni]
    undistort(edge[n : n + ni], K, dist, inner_norm)
    pose = np.zeros(15)
    if not pose_from_conic(
        Q, mp[M_R_OUT], mp[M_R_IN], ic[0, 0] - ou, ic[0, 1] - ov, inner_norm, ni, pose
    ):
        return False
    # Blur shrinks the mid-grey contour of a dark convex disc by sigma^2 / (2 R) (sigma^2: PSF
    # variance incl. the pixel box = measured spread - 1/12 of the differencing); R = mean
    # semi-axis [px].  Scale the position by R / (R + shift) to undo it.
    sig2 = 0.25  # assumed when too few profiles were measured
    if blur[1] >= 4:
        sig2 = min(max(blur[0] / blur[1] - 1.0 / 12.0, 0.0), 4.0)
    if mp[M_BLURCORR] != 0.0:
        rr = math.sqrt(row[S_E0] * row[S_E1])
        f = 1.0 / (1.0 + sig2 / (2.0 * rr * rr))
        for i in range(3):
            pose[i] *= f
            pose[6 + i] *= f
    out[O_SIG2] = sig2
    out[O_BLACK] = black_lo
    out[O_WHITE] = white_c
    out[0:11] = pose[0:11]
    out[O_OK] = 1.0
    if mp[M_READ] == 0.0:
        return True
    minor = row[S_E1]
    cell_px = 2.0 * math.pi * mp[M_CODE_MID] * minor / CODE_CELLS
    # a code sector must be long enough against the measured blur (blurred neighbouring
    # sectors merge, and a confident but wrong read would follow)
    min_cell = max(mp[M_MIN_CELL], mp[M_ID_BLUR] * math.sqrt(sig2))
    if cell_px < min_cell or mp[M_CODE_WIDTH] * minor < 1.5:
        out[O_IDSTAT] = 2.0
        return True
    black = row[S_BMEAN]
    white = row[S_WMEAN]
    if white - black < mp[M_ID_CONTRAST]:
        out[O_IDSTAT] = 3.0
        return True
    ok, bits, unc, phase = read_code(
        flat,
        width,
        height,
        K,
        dist,
        pose[0:3],
        pose[3:6],
        mp[M_CODE0 : M_CODE2 + 1],
        N_SUB,
        CODE_CELLS,
        mp[M_MARGIN],
        black,
        white,
    )
    if not ok:
        out[O_IDSTAT] = 4.0
        return True
    out[O_IDSTAT] = 1.0
    out[O_BITS] = bits
    out[O_UNC] = unc
    out[O_PHASE] = phase
    return True


@njit(cache=True)
def measure_all(
    flat, st, q, width, height, rows, n, K, dist, mp, edge, edge_norm, mouts, dv, tracks
):
    """:func:`measure` for the patterns ``rows[0:n]``: results in ``mouts[k]``, the detection
    vector (D_*) in ``dv[k]``; the tracks (T_*) of the measured ones, in order, in ``tracks``.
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
        if not measure(flat, st, q, width, height, row, K, dist, mp, edge, edge_norm, o):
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
        d[D_BITS] = o[O_BITS]
        d[D_UNC] = o[O_UNC]
        d[D_PHASE] = o[O_PHASE]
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
        reasons, 1, 1,
    ):  # fmt: skip
        r = rows[n]
        if r[S_XMIN] > x0 + 1 and r[S_XMAX] < x1 - 1 and r[S_YMIN] > y0 + 1 and r[S_YMAX] < y1 - 1:
            return 1
    return 0


@njit(cache=True)
def search_frame(
    flat, st, width, height, q, cnt, rows, n, want, start, thr, prm, reasons, step, cstep, K,
    dist, mp, edge, edge_norm, mouts, dv, tracks, res,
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
        want - n, reasons, step, cstep,
    )  # fmt: skip
    res[0] = found
    res[1] = 0
    if n + found:
        res[1] = measure_all(
            flat, st, q, width, height, rows, n + found, K, dist, mp, edge, edge_norm, mouts, dv,
            tracks,
        )  # fmt: skip
