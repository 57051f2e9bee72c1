"""Position and normal of a circle from its image conic (eqs. 6-7), the two-fold ambiguity
resolved with the inner circle."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from gcs.vision._kernels.conic import (
    conic_centre,
    eigh_small,
    sampson_sum,
)


@njit(cache=True)
def circle_cone(C, nrm, radius):
    """Cone matrix M of the image of a circle (centre C, unit normal nrm, radius [m]):
    x^T M x = 0 for the rays x through the circle, M = h^2 I - h (C n^T + n C^T) + (|C|^2 - r^2)
    n n^T with h = n.C (pinhole, normalized coordinates)."""
    h = nrm[0] * C[0] + nrm[1] * C[1] + nrm[2] * C[2]
    c2 = C[0] * C[0] + C[1] * C[1] + C[2] * C[2] - radius * radius
    M = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            v = -h * (C[i] * nrm[j] + nrm[i] * C[j]) + c2 * nrm[i] * nrm[j]
            if i == j:
                v += h * h
            M[i, j] = v
    return M


@njit(cache=True)
def pose_from_conic(Q, radius, inner_radius, obs_du, obs_dv, inner_pts, n_inner, out):
    """Position and normal of a circle of ``radius`` [m] from its image conic Q (eqs. 6-7).

    Eigen-decomposition of Q, sign-normalized so that lambda_0 >= lambda_1 > 0 > lambda_2 with
    eigenvectors q_0, q_1, q_2.  The two planes that cut the cone in a circle have normals
    n = +-sqrt((l0-l1)/(l0-l2)) q_0 + sqrt((l1-l2)/(l0-l2)) q_2; their centres are eq. (7) with the
    circle radius (d_o / 2) as the scale and the sign of the q_0 term following the normal.

    Ambiguity: for each candidate the image of the concentric inner circle (``inner_radius``) is
    predicted (the cone of :func:`circle_cone`).  With at least 8 undistorted edge points of the
    inner disc (``inner_pts[0:n_inner]``, normalized coordinates) the candidate whose predicted
    inner ellipse fits them better (RMS Sampson distance) is chosen; otherwise the one whose
    predicted offset between the inner and outer ellipse centres best matches the observed offset
    (obs_du, obs_dv; normalized coordinates).

    ``out`` (15,): position (3), normal (3, pointing towards the camera), other candidate's
    position (3), ambiguity margin (mismatch of the rejected minus the chosen candidate,
    normalized units), the chosen one's mismatch, ok flag, other candidate's normal (3).  Returns False when Q is not an ellipse seen from the front.
    """
    w = np.empty(3)
    V = np.empty((3, 3))
    eigh_small(Q, w, V)
    npos = 0
    for i in range(3):
        if w[i] > 0.0:
            npos += 1
    if npos == 2:
        l0, l1, l2 = w[2], w[1], w[0]
        q0 = V[:, 2].copy()
        q2 = V[:, 0].copy()
    elif npos == 1:
        l0, l1, l2 = -w[0], -w[1], -w[2]
        q0 = V[:, 0].copy()
        q2 = V[:, 2].copy()
    else:
        out[11] = 0.0
        return False
    if not (l0 >= l1 > 0.0 > l2):
        out[11] = 0.0
        return False
    a = math.sqrt(max(0.0, (l0 - l1) / (l0 - l2)))
    b = math.sqrt(max(0.0, (l1 - l2) / (l0 - l2)))
    scale = radius / math.sqrt(-l0 * l2)
    ou, ov = conic_centre(Q)
    best = 0
    errs = np.empty(2)
    Cs = np.empty((2, 3))
    Ns = np.empty((2, 3))
    for k in range(2):
        sg = 1.0 if k == 0 else -1.0
        C = scale * (sg * a * l2 * q0 + b * l0 * q2)
        nrm = sg * a * q0 + b * q2
        if C[2] < 0.0:
            C = -C
        if nrm[0] * C[0] + nrm[1] * C[1] + nrm[2] * C[2] > 0.0:
            nrm = -nrm
        Cs[k] = C
        Ns[k] = nrm
        Mi = circle_cone(C, nrm, inner_radius)
        if n_inner >= 8:
            # RMS Sampson distance of the inner disc's edge points to the candidate's image of
            # the inner circle: uses the inner ellipse's centre *and* shape
            errs[k] = math.sqrt(sampson_sum(Mi, inner_pts, n_inner) / n_inner)
        else:
            iu, iv = conic_centre(Mi)
            errs[k] = math.hypot(iu - ou - obs_du, iv - ov - obs_dv)
    if errs[1] < errs[0]:
        best = 1
    other = 1 - best
    for i in range(3):
        out[i] = Cs[best, i]
        out[3 + i] = Ns[best, i]
        out[6 + i] = Cs[other, i]
        out[12 + i] = Ns[other, i]
    out[9] = errs[other] - errs[best]
    out[10] = errs[best]
    out[11] = 1.0
    return True
