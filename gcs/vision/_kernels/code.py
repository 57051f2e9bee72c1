"""ID code sampling along the code annulus and sector decisions (see :mod:`gcs.vision.ids`)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from gcs.vision._kernels.lens import (
    project_point,
)


@njit(cache=True)
def _bilinear(flat, width, height, u, v):
    if u < 0.0 or v < 0.0 or u > width - 1.001 or v > height - 1.001:
        return -1.0
    x0 = int(u)
    y0 = int(v)
    fx = u - x0
    fy = v - y0
    i = y0 * width + x0
    a = flat[i] * (1.0 - fx) + flat[i + 1] * fx
    b = flat[i + width] * (1.0 - fx) + flat[i + width + 1] * fx
    return a * (1.0 - fy) + b * fy


@njit(cache=True)
def sample_code(flat, width, height, K, dist, C, nrm, ex, radii, n_angles, out):
    """Grey levels around the code annulus: for angle k (phi_k = 2 pi (k + 0.5) / n_angles in the
    pattern plane, measured from ``ex`` towards ey = n x ex) the mean over ``radii`` [m] of the
    bilinearly interpolated grey at the projection of C + r (cos phi ex + sin phi ey).
    Returns False when a sample falls outside the image."""
    ey0 = nrm[1] * ex[2] - nrm[2] * ex[1]
    ey1 = nrm[2] * ex[0] - nrm[0] * ex[2]
    ey2 = nrm[0] * ex[1] - nrm[1] * ex[0]
    P = np.empty(3)
    for k in range(n_angles):
        phi = 2.0 * math.pi * (k + 0.5) / n_angles
        cphi = math.cos(phi)
        sphi = math.sin(phi)
        acc = 0.0
        for r in radii:
            P[0] = C[0] + r * (cphi * ex[0] + sphi * ey0)
            P[1] = C[1] + r * (cphi * ex[1] + sphi * ey1)
            P[2] = C[2] + r * (cphi * ex[2] + sphi * ey2)
            u, v = project_point(P, K, dist)
            g = _bilinear(flat, width, height, u, v)
            if g < 0.0:
                return False
            acc += g
        out[k] = acc / len(radii)
    return True


@njit(cache=True)
def sectors(samples, n_sub, margin):
    """Best sector phase and the sector bits from normalized samples (0 black .. 1 white), see
    :mod:`gcs.vision.ids`.  Returns (bits, uncertain_mask, phase)."""
    n = samples.shape[0]
    cells = n // n_sub
    best_score = -1.0
    best_p = 0
    vals = np.empty(cells)
    best_vals = np.empty(cells)
    for p in range(n_sub):
        score = 0.0
        for i in range(cells):
            acc = 0.0
            for j in range(1, n_sub - 1):
                acc += samples[(i * n_sub + p + j) % n]
            vals[i] = acc / (n_sub - 2)
            score += abs(vals[i] - 0.5)
        if score > best_score:
            best_score = score
            best_p = p
            best_vals[:] = vals
    bits = 0
    unc = 0
    for i in range(cells):
        if best_vals[i] > 0.5:
            bits |= 1 << i
        if abs(best_vals[i] - 0.5) < margin:
            unc |= 1 << i
    return bits, unc, best_p


@njit(cache=True)
def read_code(flat, width, height, K, dist, C, nrm, radii, n_sub, cells, margin, black, white):
    """Sample the code annulus of the pattern at C (normal nrm) and split it into sectors.
    ex = camera x axis projected onto the pattern plane (y axis if degenerate).
    Returns (ok, bits, uncertain_mask, phase)."""
    ex = np.empty(3)
    d = nrm[0]
    ex[0] = 1.0 - d * nrm[0]
    ex[1] = -d * nrm[1]
    ex[2] = -d * nrm[2]
    nx = math.sqrt(ex[0] ** 2 + ex[1] ** 2 + ex[2] ** 2)
    if nx < 1e-6:
        d = nrm[1]
        ex[0] = -d * nrm[0]
        ex[1] = 1.0 - d * nrm[1]
        ex[2] = -d * nrm[2]
        nx = math.sqrt(ex[0] ** 2 + ex[1] ** 2 + ex[2] ** 2)
    ex /= nx
    n_angles = n_sub * cells
    samples = np.empty(n_angles)
    if not sample_code(flat, width, height, K, dist, C, nrm, ex, radii, n_angles, samples):
        return False, 0, 0, 0
    inv = 1.0 / (white - black)
    for k in range(n_angles):
        samples[k] = (samples[k] - black) * inv
    bits, unc, phase = sectors(samples, n_sub, margin)
    return True, bits, unc, phase
