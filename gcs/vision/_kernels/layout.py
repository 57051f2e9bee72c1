"""Buffer and vector layouts shared by the compiled stages of the ring detector, and the
buffer operations (window loading, relabelling, queue compaction).

Buffers (allocated once per image size by the detector, flat, row-major, index = y * W + x):

``st`` uint16 per-pixel state: the pixel's grey level (0..255) while it is not labelled, a label
code >= :data:`LABEL_BASE` once a flood fill took it, :data:`BORDER` on the image border and on
the rim of a tracking window.  So "black and not labelled yet" is the single compare
``st[i] < thr``, with one load, and the fills need no bounds checks.  Segments that fail the
minimum size (almost all of them on a noisy background) all get the one code :data:`JUNK`, and
so does an examined segment until it passes: then it gets its own code (black: LABEL_BASE + 2 k
for the k-th examined segment of the frame; the white inner disc grown inside the k-th is
LABEL_BASE + 2 k + 1 from the start).  16 bits per pixel (not 32)
halve the buffer, so that on 640x480 it stays in the core's L2 cache during the fills, and halve
the copy.  Before a scan the frame's grey levels are copied
into the window to be searched (the region around a tracked pattern, or the whole image:
:func:`load_window`), which is also the reset; a pixel is still classified against the threshold
only when the scan or a flood fill reaches it (on-demand thresholding, paper Sect. 3), and white
pixels met by the raster scan are not stored at all.

``q`` int32 flood-fill queue of flat pixel indices (y * W + x).  Every labelled pixel is appended
to it; the entries of a rejected segment are given back at once (its pixels stay labelled in
``st``), so within a frame the queue holds the patterns found and the segment under test; a
pattern's pixels are ``q[S_QSTART : S_QSTART + S_SIZE]`` (black) followed by its ``S_SIZE_W``
white inner-disc pixels.

``cnt`` int64[4]: [queue length, examined segments (labels used), pixels labelled in the frame,
1 while the scan's last free slot holds a provisional recovered candidate].

Pixel coordinates: (u, v) = (x, y) with the centre of the top-left pixel at (0, 0) (OpenCV).
"""

from __future__ import annotations

from numba import njit

# --- parameter vector indices (filled by DetectorParams.as_array) -------------------------------
P_MIN_SIZE = 0  # minimum black segment size [px]
P_MIN_INNER = 1  # minimum inner white segment size [px]
P_RHO_MAX = 2  # roundness tolerance rho_max of eqs. (1), (2)
P_AREA_TOL = 3  # relative tolerance of the black-fraction tests
P_RATIO2 = 4  # (d_i / d_o)^2, expected inner / full-disc area ratio
P_WMAX = 5  # largest fraction of the ring printed white by an ID code
P_CONC_TOL = 6  # concentricity tolerance, fraction of the mean outer semi-axis
P_XI = 7  # tolerance xi of the final test (5)
P_XI_INNER = 8  # tolerance of test (5) applied to the inner disc
P_BORDER = 9  # segments closer than this to the image border are rejected [px]
P_MIN_CONTRAST = 10  # minimum white mean - black mean [grey levels]
P_RATIO_TOL = 11  # relative tolerance of the inner / full-disc area ratio
P_RHO_MAX_IN = 12  # roundness tolerance of eq. (2) (inner disc)
P_RETEST_TOL = 13  # |thr - mid level| above which a candidate is re-tested at its mid level
P_GRAIN_CORR = 14  # share of the pixel-grain allowance above the ratio for the corrected area
P_RECOVER = 15  # 1: look for the hole of segments that fail the outer tests (segment.recover)
N_PARAMS = 16

# --- per-candidate output row --------------------------------------------------------------------
S_LABEL = 0
S_SIZE = 1  # black pixels s
S_SIZE_W = 2  # inner white pixels
S_AREA = 3  # filled outer ellipse area A_o (row extents)
S_CX = 4  # filled-disc centroid u [px]
S_CY = 5
S_CXX = 6  # filled-disc covariance (eq. 3) [px^2]
S_CXY = 7
S_CYY = 8
S_ICX = 9  # inner white centroid [px]
S_ICY = 10
S_BMEAN = 11  # mean grey of the black segment
S_WMEAN = 12  # mean grey of the inner white segment
S_XMIN = 13
S_XMAX = 14
S_YMIN = 15
S_YMAX = 16
S_RHO = 17  # eq. (1) value (signed)
S_XI = 18  # eq. (5) value (signed)
S_E0 = 19  # semi-axes (eq. 4) [px], e0 >= e1
S_E1 = 20
S_THR = 21  # threshold the segment was found with
S_QSTART = 22  # index of the segment's first pixel in the queue
S_IXMIN = 23  # bounding box of the inner white segment
S_IXMAX = 24
S_IYMIN = 25
S_IYMAX = 26
S_RECOV = 27  # 1: recovered from its hole (the ring merged with another dark blob)
N_STATS = 28

# --- rejection reasons (for tests and debugging; kept in a small counter array) ----------------
R_SMALL, R_BORDER, R_ROUND_OUT, R_BLACK_FRAC, R_ELLIPSE, R_NO_HOLE = 0, 1, 2, 3, 4, 5
R_HOLE_OPEN, R_INNER_SMALL, R_ROUND_IN, R_RATIO, R_CONCENTRIC, R_CONTRAST, R_INNER_ELLIPSE = (
    6,
    7,
    8,
    9,
    10,
    11,
    12,
)
R_RETEST = 13  # passed at the scan's threshold, failed at its own mid level
N_REASONS = 14


BORDER = 65535
"""State of the image's outermost rows and columns and of a tracking window's rim: never a
segment, so the flood fills need no bounds checks (patterns that close to the border are rejected
anyway)."""
JUNK = 65534
"""State of the pixels of segments below the minimum size, and of rejected segments once the
frame has used :data:`MAX_LABELS` codes: labelled (never filled again), never a pattern."""
LABEL_BASE = 256
"""State values >= LABEL_BASE are labels: LABEL_BASE + 2 k for the black segment k, + 1 for the
white segment grown inside it; values 0..255 are the grey level of a pixel not labelled yet."""
MAX_LABELS = 32000
"""Examined segments per frame with codes of their own (LABEL_BASE + 2 MAX_LABELS + 1 < JUNK).
Beyond that (only with many tracking windows on extreme clutter) a rejected segment is given
JUNK and its code is reused."""


@njit(cache=True)
def black_code(k):
    """State value of the pixels of black segment ``k``."""
    return LABEL_BASE + 2 * k


@njit(cache=True)
def load_window(flat, st, width, height, x0, y0, x1, y1):
    """Copy the grey levels of the window [x0, x1] x [y0, y1] (clipped to the image) into the
    state buffer and put :data:`BORDER` on its rim and on the image border.  Returns the clipped
    window (x0, y0, x1, y1), rim included."""
    x0 = max(0, x0)
    y0 = max(0, y0)
    x1 = min(width - 1, x1)
    y1 = min(height - 1, y1)
    n = x1 - x0 + 1
    for y in range(y0, y1 + 1):
        a = flat[y * width + x0 : y * width + x1 + 1]
        b = st[y * width + x0 : y * width + x1 + 1]
        if y in (y0, y1, 0, height - 1):
            for x in range(n):
                b[x] = BORDER
        else:
            for x in range(n):  # slices with non-negative loop indices: vectorized
                b[x] = a[x]
            b[0] = BORDER
            b[n - 1] = BORDER
    return x0, y0, x1, y1


@njit(cache=True)
def relabel(st, q, rows, n_rows):
    """Write the labels of the patterns ``rows[0:n_rows]`` (their queue ranges) back into a freshly
    loaded state buffer, so that later scans skip them."""
    for r in range(n_rows):
        qs = int(rows[r, S_QSTART])
        nb = int(rows[r, S_SIZE])
        nw = int(rows[r, S_SIZE_W])
        lab = int(rows[r, S_LABEL])
        for k in range(qs, qs + nb):
            st[q[k]] = lab
        for k in range(qs + nb, qs + nb + nw):
            st[q[k]] = lab + 1


@njit(cache=True)
def compact(q, rows, n_rows):
    """Move the queue ranges of the patterns ``rows[0:n_rows]`` to the front of the queue (their
    ``S_QSTART`` updated); returns the new queue length."""
    tail = 0
    for r in range(n_rows):
        qs = int(rows[r, S_QSTART])
        n = int(rows[r, S_SIZE]) + int(rows[r, S_SIZE_W])
        if qs != tail:
            for k in range(n):
                q[tail + k] = q[qs + k]
        rows[r, S_QSTART] = tail
        tail += n
    return tail


# measure() parameter vector
M_BAND, M_ITER, M_R_OUT, M_R_IN, M_CODE0, M_CODE1, M_CODE2, M_READ, M_MIN_CELL, M_ID_CONTRAST = (
    0,
    1,
    2,
    3,
    4,
    5,
    6,
    7,
    8,
    9,
)
M_ID_LLR, M_CODE_MID, M_CODE_WIDTH, M_BLURCORR = 10, 11, 12, 13
M_S2_FLOOR = 14  # floor of the code fit's residual variance (normalized grey^2)
M_QXI = 15  # xi tolerance of test (5), for the quality value
M_TRACK_MARGIN = 16  # tracking window margin, fraction of the box size (+ 4 px)
M_OUTLIER = 17  # edge points beyond this many robust sigmas of the conic are outliers
M_MAX_OCC = 18  # largest occluded share of the outer boundary a fix is reported with
M_OCC_COV = 19  # covariance inflation per occluded share: cov *= 1 + M_OCC_COV * occ / (1 - occ)
M_RATIO2 = 20  # (d_i / d_o)^2 (recovered candidates' area-ratio check)
M_RATIO_TOL = 21  # its relative tolerance
M_CONC = 22  # concentricity tolerance, fraction of the mean outer semi-axis
N_MPARAMS = 23
# measure() output vector
O_POS, O_NRM, O_ALT, O_AMB, O_RES, O_OK, O_IDSTAT, O_WORD, O_MARGIN, O_PHASE, O_NPTS = (
    0,
    3,
    6,
    9,
    10,
    11,
    12,
    13,
    14,
    15,
    16,
)
O_SIG2 = 17
O_BLACK = 18  # ring black level: mean of its darkest tenth
O_WHITE = 19  # disc white level: mean of its brightest tenth
O_ROT = 20  # code rotation of the best word (read sector i = code sector i - rot)
O_GAIN = 21  # fitted code contrast (normalized)
O_OCC = 22  # occluded share of the outer boundary
O_COV = 23  # position covariance (6: xx, xy, xz, yy, yz, zz) [m^2]
N_MOUT = 29
# O_IDSTAT: 0 not read (disabled or skipped), 1 read (O_WORD: word index, -1 plain ring),
# 2 too small, 3 low contrast, 4 outside image
# O_MARGIN: log-likelihood margin of the best code hypothesis over the second best
CODE_CELLS = 16
N_SUB = 8
N_WORDS = 71  # code words (gcs.vision.pattern.CODEBOOK); code log-likelihood rows are N_WORDS + 1
# long (the last entry: plain ring)


# detection vector (one row per pattern, filled by measure_all)
D_OK = 0  # 1.0 if measured
D_POS = 1  # position (3) [m]
D_NRM = 4  # normal (3)
D_PX = 7  # pixel centre (u, v)
D_AXES = 9  # semi-axes (2) [px]
D_ROUND = 11  # |rho| of eq. (1)
D_BW = 12  # inner white / outer black pixels
D_QUAL = 13  # quality 0..1
D_IDSTAT = 14  # O_IDSTAT
D_WORD = 15  # O_WORD
D_MARGIN = 16  # O_MARGIN
D_PHASE = 17
D_ROT = 18
D_OCC = 19  # O_OCC
D_COV = 20  # O_COV (6)
N_DET = 26
# track row (one per measured pattern, in detection order): next start pixel, threshold, window
T_START, T_THR, T_X0, T_Y0, T_X1, T_Y1 = 0, 1, 2, 3, 4, 5
N_TRACK = 6
