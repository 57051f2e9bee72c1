"""Camera model (plumb_bob, the same as :class:`gcs.vision.camera.CameraModel`): undistortion
of pixels and projection of points."""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True)
def undistort(px, K, dist, out):
    """Distorted pixels (N,2) -> undistorted normalized coordinates (N,2): the root of the
    plumb_bob model d(x, y) = (x_d, y_d) (the same one OpenCV's undistortPoints approaches by
    fixed-point iteration), by Newton's method with the analytic Jacobian from OpenCV's first
    guess (2-3 steps to machine precision where the fixed-point iteration needs 20-40 for
    1e-12 on a k1 = -0.3 lens); a point where Newton does not converge takes the fixed-point
    iteration (up to 40 steps, stops at 1e-12 change)."""
    fx = K[0, 0]
    fy = K[1, 1]
    skew = K[0, 1]
    ccx = K[0, 2]
    ccy = K[1, 2]
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    for k in range(px.shape[0]):
        yd = (px[k, 1] - ccy) / fy
        xd = (px[k, 0] - ccx - skew * yd) / fx
        # first step of the fixed-point iteration as the start
        r2 = xd * xd + yd * yd
        icd = 1.0 / (1.0 + ((k3 * r2 + k2) * r2 + k1) * r2)
        x = (xd - (2.0 * p1 * xd * yd + p2 * (r2 + 2.0 * xd * xd))) * icd
        y = (yd - (p1 * (r2 + 2.0 * yd * yd) + 2.0 * p2 * xd * yd)) * icd
        done = False
        for _ in range(12):
            r2 = x * x + y * y
            rad = 1.0 + ((k3 * r2 + k2) * r2 + k1) * r2
            drad = 2.0 * k1 + (4.0 * k2 + 6.0 * k3 * r2) * r2  # d rad / d(r2) * 2
            fxv = x * rad + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
            fyv = y * rad + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
            j11 = rad + drad * x * x + 2.0 * p1 * y + 6.0 * p2 * x
            j12 = drad * x * y + 2.0 * p1 * x + 2.0 * p2 * y
            j22 = rad + drad * y * y + 6.0 * p1 * y + 2.0 * p2 * x
            det = j11 * j22 - j12 * j12
            if det == 0.0 or not math.isfinite(det):
                break
            sx = (j22 * fxv - j12 * fyv) / det
            sy = (j11 * fyv - j12 * fxv) / det
            x -= sx
            y -= sy
            # quadratic convergence: after a step below 1e-10 the error is ~1e-20
            if abs(sx) + abs(sy) < 1e-10:
                done = True
                break
        if not done:
            x = xd
            y = yd
            for _ in range(40):
                r2 = x * x + y * y
                icd = 1.0 / (1.0 + ((k3 * r2 + k2) * r2 + k1) * r2)
                dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
                dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
                xn = (xd - dx) * icd
                yn = (yd - dy) * icd
                ch = abs(xn - x) + abs(yn - y)
                x = xn
                y = yn
                if ch < 1e-12:
                    break
        out[k, 0] = x
        out[k, 1] = y


@njit(cache=True)
def project_point(P, K, dist):
    """Point in the camera optical frame [m] -> distorted pixel (u, v)."""
    x = P[0] / P[2]
    y = P[1] / P[2]
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    r2 = x * x + y * y
    rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * rad + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * rad + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]
