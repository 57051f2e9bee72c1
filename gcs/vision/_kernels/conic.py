"""Conic fit (eq. 6) to undistorted edge points, small symmetric eigen-decompositions, conic
centre and Sampson distance."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def sampson_sum(M, pts, n):
    """Sum over ``pts[0:n]`` (normalized coordinates) of the squared Sampson distance to the
    conic M (x^T M x = 0): (x^T M x)^2 / |grad|^2 [normalized units^2]."""
    acc = 0.0
    for k in range(n):
        x = pts[k, 0]
        y = pts[k, 1]
        m0 = M[0, 0] * x + M[0, 1] * y + M[0, 2]
        m1 = M[1, 0] * x + M[1, 1] * y + M[1, 2]
        m2 = M[2, 0] * x + M[2, 1] * y + M[2, 2]
        val = x * m0 + y * m1 + m2
        g2 = 4.0 * (m0 * m0 + m1 * m1)
        if g2 > 0.0:
            acc += val * val / g2
    return acc


@njit(cache=True)
def eigh_small(A, w, V):
    """Eigen-decomposition of the small symmetric matrix ``A`` (n x n, not modified) by cyclic
    Jacobi rotations: eigenvalues ascending in ``w`` (n,), unit eigenvectors in the columns of
    ``V`` (n x n), as ``np.linalg.eigh``.  Used for the 6x6 scatter matrix of the conic fit and
    the 3x3 conic of eq. (7): LAPACK's driver costs ~6 us per call on matrices this small (~17 us
    with cold caches), the rotations ~1 us, and allocate nothing."""
    n = A.shape[0]
    B = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            B[i, j] = A[i, j]
            V[i, j] = 1.0 if i == j else 0.0
    for _sweep in range(60):
        off = 0.0
        dia = 0.0
        for i in range(n):
            dia += B[i, i] * B[i, i]
            for j in range(i + 1, n):
                off += B[i, j] * B[i, j]
        if off <= 1e-32 * dia or off == 0.0:
            break
        for p in range(n - 1):
            for r in range(p + 1, n):
                bpr = B[p, r]
                if bpr == 0.0:
                    continue
                theta = (B[r, r] - B[p, p]) / (2.0 * bpr)
                t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                sn = t * c
                for k in range(n):
                    bkp = B[k, p]
                    bkr = B[k, r]
                    B[k, p] = c * bkp - sn * bkr
                    B[k, r] = sn * bkp + c * bkr
                for k in range(n):
                    bpk = B[p, k]
                    brk = B[r, k]
                    B[p, k] = c * bpk - sn * brk
                    B[r, k] = sn * bpk + c * brk
                for k in range(n):
                    vkp = V[k, p]
                    vkr = V[k, r]
                    V[k, p] = c * vkp - sn * vkr
                    V[k, r] = sn * vkp + c * vkr
    for i in range(n):
        w[i] = B[i, i]
    # sort ascending (insertion sort on n <= 6), columns of V with them
    for i in range(1, n):
        j = i
        while j > 0 and w[j - 1] > w[j]:
            tmp = w[j - 1]
            w[j - 1] = w[j]
            w[j] = tmp
            for k in range(n):
                tmp = V[k, j - 1]
                V[k, j - 1] = V[k, j]
                V[k, j] = tmp
            j -= 1


@njit(cache=True)
def _min_eigvec(M, x, ev, V):
    """Unit eigenvector of the smallest eigenvalue of the symmetric positive semi-definite 6x6
    matrix ``M`` into ``x`` (which holds the start vector): inverse iteration with a Cholesky
    factor of M (the conic fit's smallest eigenvalue is the residual, orders of magnitude below
    the next one, so a few solves converge to machine precision); falls back to the full
    Jacobi decomposition (:func:`eigh_small`) when M is singular or the iteration is slow.
    ``ev`` (6,), ``V`` (6, 6): scratch."""
    n = 6
    L = V  # the Cholesky factor (lower) reuses the scratch
    ok = True
    for j in range(n):
        acc = M[j, j]
        for k in range(j):
            acc -= L[j, k] * L[j, k]
        if not acc > 1e-300:
            ok = False
            break
        ljj = math.sqrt(acc)
        L[j, j] = ljj
        for i in range(j + 1, n):
            acc = M[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = acc / ljj
    if ok:
        y = ev
        for _it in range(40):
            # solve L L^T z = x
            for i in range(n):
                acc = x[i]
                for k in range(i):
                    acc -= L[i, k] * y[k]
                y[i] = acc / L[i, i]
            for i in range(n - 1, -1, -1):
                acc = y[i]
                for k in range(i + 1, n):
                    acc -= L[k, i] * y[k]
                y[i] = acc / L[i, i]
            nz = 0.0
            dot = 0.0
            for i in range(n):
                nz += y[i] * y[i]
                dot += y[i] * x[i]
            nz = math.sqrt(nz)
            if dot < 0.0:
                nz = -nz
            ch = 0.0
            for i in range(n):
                v = y[i] / nz
                ch = max(ch, abs(v - x[i]))
                x[i] = v
            if ch < 1e-15:
                return
    eigh_small(M, ev, V)
    for i in range(n):
        x[i] = V[i, 0]


@njit(cache=True)
def fit_conic(pts, n, iterations):
    """Least-squares conic through ``pts[0:n]`` (normalized camera coordinates).

    Algebraic fit a x^2 + b xy + c y^2 + d x + e y + f = 0 with |(a..f)| = 1 on Hartley-normalized
    points (smallest eigenvector of the 6x6 scatter matrix), then ``iterations`` re-weightings by
    the inverse squared gradient (Sampson distance), which removes most of the algebraic bias.
    Returns the symmetric 3x3 conic matrix Q of eq. (6) (points (u', v', 1) with x^T Q x = 0).
    """
    mx = 0.0
    my = 0.0
    for k in range(n):
        mx += pts[k, 0]
        my += pts[k, 1]
    mx /= n
    my /= n
    ss = 0.0
    for k in range(n):
        ss += (pts[k, 0] - mx) ** 2 + (pts[k, 1] - my) ** 2
    s = math.sqrt(ss / (2.0 * n))
    if s <= 0.0:
        s = 1.0
    xs = np.empty(n)
    ys = np.empty(n)
    for k in range(n):
        xs[k] = (pts[k, 0] - mx) / s
        ys[k] = (pts[k, 1] - my) / s
    w = np.ones(n)
    c = np.full(6, 1.0 / math.sqrt(6.0))  # start vector of the inverse iteration
    ev = np.empty(6)
    V = np.empty((6, 6))
    M = np.empty((6, 6))
    for it in range(iterations + 1):
        # scatter matrix sum_k w_k d_k d_k^T, d = (x^2, xy, y^2, x, y, 1): its entries are the
        # weighted moments of order 0..4 (15 distinct ones), accumulated as scalars
        m00 = m10 = m01 = m20 = m11 = m02 = m30 = m21 = m12 = m03 = 0.0
        m40 = m31 = m22 = m13 = m04 = 0.0
        for k in range(n):
            x = xs[k]
            y = ys[k]
            wk = w[k]
            wx = wk * x
            wy = wk * y
            wxx = wx * x
            wxy = wx * y
            wyy = wy * y
            m00 += wk
            m10 += wx
            m01 += wy
            m20 += wxx
            m11 += wxy
            m02 += wyy
            m30 += wxx * x
            m21 += wxx * y
            m12 += wxy * y
            m03 += wyy * y
            m40 += wxx * x * x
            m31 += wxx * x * y
            m22 += wxx * y * y
            m13 += wxy * y * y
            m04 += wyy * y * y
        M[0, 0] = m40
        M[0, 1] = m31
        M[0, 2] = m22
        M[0, 3] = m30
        M[0, 4] = m21
        M[0, 5] = m20
        M[1, 1] = m22
        M[1, 2] = m13
        M[1, 3] = m21
        M[1, 4] = m12
        M[1, 5] = m11
        M[2, 2] = m04
        M[2, 3] = m12
        M[2, 4] = m03
        M[2, 5] = m02
        M[3, 3] = m20
        M[3, 4] = m11
        M[3, 5] = m10
        M[4, 4] = m02
        M[4, 5] = m01
        M[5, 5] = m00
        for i in range(6):
            for j in range(i):
                M[i, j] = M[j, i]
        _min_eigvec(M, c, ev, V)  # warm start: the previous iteration's conic
        if it < iterations:
            for k in range(n):
                x = xs[k]
                y = ys[k]
                gx = 2.0 * c[0] * x + c[1] * y + c[3]
                gy = c[1] * x + 2.0 * c[2] * y + c[4]
                g2 = gx * gx + gy * gy
                w[k] = 1.0 / g2 if g2 > 1e-300 else 1.0
    Cn = np.empty((3, 3))
    Cn[0, 0] = c[0]
    Cn[0, 1] = 0.5 * c[1]
    Cn[1, 0] = 0.5 * c[1]
    Cn[1, 1] = c[2]
    Cn[0, 2] = 0.5 * c[3]
    Cn[2, 0] = 0.5 * c[3]
    Cn[1, 2] = 0.5 * c[4]
    Cn[2, 1] = 0.5 * c[4]
    Cn[2, 2] = c[5]
    T = np.zeros((3, 3))
    T[0, 0] = 1.0 / s
    T[1, 1] = 1.0 / s
    T[0, 2] = -mx / s
    T[1, 2] = -my / s
    T[2, 2] = 1.0
    # Q = T^T Cn T, written out (a BLAS call per 3x3 product costs more than the arithmetic)
    CT = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += Cn[i, k] * T[k, j]
            CT[i, j] = acc
    Q = np.empty((3, 3))
    nq = 0.0
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += T[k, i] * CT[k, j]
            Q[i, j] = acc
            nq += acc * acc
    nq = math.sqrt(nq)
    for i in range(3):
        for j in range(3):
            Q[i, j] /= nq
    return Q


@njit(cache=True)
def conic_centre(Q):
    """Centre (u, v) of the ellipse x^T Q x = 0 (NaN when degenerate)."""
    a = Q[0, 0]
    b = Q[0, 1]
    c = Q[1, 1]
    det = a * c - b * b
    if det == 0.0:
        return math.nan, math.nan
    u = (-Q[0, 2] * c + Q[1, 2] * b) / det
    v = (-Q[1, 2] * a + Q[0, 2] * b) / det
    return u, v
