"""ID code sampling along the code annulus and its soft-decision decoding (see :mod:`gcs.vision.ids`)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from gcs.vision._kernels.layout import CODE_CELLS
from gcs.vision._kernels.lens import (
    project_point,
)
from gcs.vision.pattern import CODEBOOK


def word_stats(words: np.ndarray) -> np.ndarray:
    """Per code word (n, 3): its ones, its cyclically adjacent pairs of ones, its pairs of ones
    two sectors apart (rotation invariant; :func:`decode_ml`)."""
    out = np.zeros((len(words), 3))
    n = CODE_CELLS
    for k, w in enumerate(words):
        b = [(int(w) >> i) & 1 for i in range(n)]
        out[k, 0] = sum(b)
        out[k, 1] = sum(b[i] * b[(i + 1) % n] for i in range(n))
        out[k, 2] = sum(b[i] * b[(i + 2) % n] for i in range(n))
    return out


CODE_WORDS = np.array(CODEBOOK, np.int64)
"""The code words (compile-time constants of the kernels)."""
CODE_WSTATS = word_stats(CODE_WORDS)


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
def read_code(flat, width, height, K, dist, C, nrm, radii, n_sub, black, white, leak, s2_floor, ll):
    """Sample the code annulus of the pattern at C (normal nrm) and decode it
    (:func:`decode_ml`; ``ll`` receives the hypotheses' log-likelihoods).
    ex = camera x axis projected onto the pattern plane (y axis if degenerate).
    Returns (ok, word or -1, rotation, phase, margin, gain); ok False: a sample is outside."""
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
    n_angles = n_sub * CODE_CELLS
    samples = np.empty(n_angles)
    if not sample_code(flat, width, height, K, dist, C, nrm, ex, radii, n_angles, samples):
        return False, -1, 0, 0, 0.0, 0.0
    inv = 1.0 / (white - black)
    for k in range(n_angles):
        samples[k] = (samples[k] - black) * inv
    word, rot, phase, margin, gain = decode_ml(
        samples, n_sub, CODE_WORDS, CODE_WSTATS, leak, s2_floor, ll
    )
    return True, word, rot, phase, margin, gain


@njit(cache=True)
def sector_leak(cell_px, sigma_px, n_sub):
    """Share c of a neighbouring sector's light in a sector value (the mean of the central
    ``n_sub - 2`` of its ``n_sub`` samples) under a Gaussian blur of ``sigma_px`` along the ring,
    for sectors ``cell_px`` long: the sector value of bits b is (1 - 2c) b_i + c (b_i-1 + b_i+1)
    in units of the code's contrast."""
    if sigma_px <= 0.0:
        return 0.0
    s = 1.0 / (math.sqrt(2.0) * sigma_px)
    acc = 0.0
    m = n_sub - 2
    for j in range(1, n_sub - 1):
        x = ((j + 0.5) / n_sub - 0.5) * cell_px  # sample offset from the sector centre [px]
        acc += 0.5 * (math.erf((1.5 * cell_px - x) * s) - math.erf((0.5 * cell_px - x) * s))
    return min(acc / m, 1.0 / 3.0)


@njit(cache=True)
def decode_ml(samples, n_sub, words, wstats, leak, s2_floor, ll):
    """Soft-decision (maximum-likelihood) decoding of the normalized code samples ``samples``
    (n_sub per sector, 0 black .. 1 white) against every code word at every rotation.

    For the two sub-sector phases whose sector values vary most, the sector values v (16) are
    fitted by v = a + g t for each word's rotated template t = (1 - 2c) b + c (b_i-1 + b_i+1)
    (c = ``leak``, :func:`sector_leak`; offset a and gain g > 0 free, so blur and a narrow code
    annulus, which lower the code's contrast, do not bias the decision); a word's residual SS is
    the least over phases and rotations.  The "plain ring" hypothesis is the constant fit
    (residual S_vv).  ``wstats`` (n_words, 3): per word its ones k, cyclically adjacent one
    pairs and pairs two apart (they fix sum t and sum t^2 for every rotation); the correlation
    sum b.u, u = v smoothed by the leak, comes from two 256-entry tables per phase.

    ``ll`` (n_words + 1,): log-likelihood of each word (the last entry: plain) relative to the
    best hypothesis, -(SS - SS_best) / (2 s^2), s^2 = max(SS_best / 13, ``s2_floor``) (Gaussian
    residuals with the best fit's variance; the plain hypothesis pays 10 for its missing gain:
    the best of 1136 templates fitted to pure noise explains about that much more).
    Returns (best word or -1 for plain, its rotation r (read sector i = code sector i - r),
    phase, margin = ll of the best minus the second-best hypothesis (>= 0), gain g)."""
    n = samples.shape[0]
    cells = n // n_sub
    nw = words.shape[0]
    ssmin = np.full(nw, np.inf)
    rotmin = np.zeros(nw, np.int64)
    phmin = np.zeros(nw, np.int64)
    gmin = np.zeros(nw)
    # phases by the variance of their sector values
    var = np.empty(n_sub)
    vals = np.empty((n_sub, cells))
    for p in range(n_sub):
        s1 = 0.0
        s2 = 0.0
        for i in range(cells):
            acc = 0.0
            for j in range(1, n_sub - 1):
                acc += samples[(i * n_sub + p + j) % n]
            v = acc / (n_sub - 2)
            vals[p, i] = v
            s1 += v
            s2 += v * v
        var[p] = s2 - s1 * s1 / cells
    p1 = 0
    for p in range(n_sub):
        if var[p] > var[p1]:
            p1 = p
    p2 = (p1 + 1) % n_sub
    for p in range(n_sub):
        if p != p1 and var[p] > var[p2]:
            p2 = p
    svv_min = np.inf
    u = np.empty(cells)
    tlo = np.empty(256)
    thi = np.empty(256)
    c = leak
    for pk in range(2):
        p = p1 if pk == 0 else p2
        v = vals[p]
        sv = 0.0
        svv = 0.0
        for i in range(cells):
            sv += v[i]
            svv += v[i] * v[i]
            u[i] = (1.0 - 2.0 * c) * v[i] + c * (v[(i - 1) % cells] + v[(i + 1) % cells])
        svv -= sv * sv / cells
        svv_min = min(svv_min, svv)
        tlo[0] = 0.0
        thi[0] = 0.0
        for j in range(8):
            b = 1 << j
            for m in range(b):
                tlo[m + b] = tlo[m] + u[j]
                thi[m + b] = thi[m] + u[8 + j]
        for w in range(nw):
            k = wstats[w, 0]
            stt = (
                (1.0 - 2.0 * c) ** 2 * k
                + 4.0 * c * (1.0 - 2.0 * c) * wstats[w, 1]
                + c * c * (2.0 * k + 2.0 * wstats[w, 2])
                - k * k / cells
            )
            if stt <= 1e-12:
                continue
            word = words[w]
            for r in range(cells):
                rw = ((word << r) | (word >> (cells - r))) & 0xFFFF
                stv = tlo[rw & 255] + thi[rw >> 8] - k * sv / cells
                if stv <= 0.0:
                    continue
                ss = svv - stv * stv / stt
                if ss < ssmin[w]:
                    ssmin[w] = ss
                    rotmin[w] = r
                    phmin[w] = p
                    gmin[w] = stv / stt
    best = -1
    ssb = svv_min
    for w in range(nw):
        if ssmin[w] < ssb:
            ssb = ssmin[w]
            best = w
    s2 = max(max(ssb, 0.0) / (cells - 3), s2_floor)
    inv = 0.5 / s2
    top = -np.inf
    second = -np.inf
    for w in range(nw):
        x = -(ssmin[w] - ssb) * inv if ssmin[w] < np.inf else -1e9
        ll[w] = x
    ll[nw] = -(svv_min - ssb) * inv + 10.0
    for w in range(nw + 1):
        x = ll[w]
        if x > top:
            second = top
            top = x
        elif x > second:
            second = x
    for w in range(nw + 1):
        ll[w] -= top
    if ll[nw] == 0.0:
        return -1, 0, 0, top - second, 0.0
    best = 0
    for w in range(nw):
        if ll[w] == 0.0:
            best = w
            break
    return best, rotmin[best], phmin[best], top - second, gmin[best]
