"""The lens side of the renderer: per-pixel rays of a camera and pixel boxes of 3D hulls.

Per camera a cached :class:`UndistortionMap` holds, for each pixel centre, the normalized
undistorted coordinates ``(x, y)`` of its ray (``z = 1`` in the camera optical frame) and the
2x2 Jacobian ``d(x, y)/d(u, v)`` (analytic inverse of the plumb_bob distortion Jacobian, after
Newton-refining OpenCV's iterative undistortion to machine precision).  A sub-pixel sample's ray
is the first-order expansion around the centre (the second-order error is < 1e-4 px for real
lenses).  :func:`normalized_bbox` projects the convex hull of 3D points through the full lens
model (near-plane clipped) to the pixel rect that the ray caster visits.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from gcs.vision.camera import CameraModel


@dataclass(frozen=True)
class UndistortionMap:
    """Per-pixel ray data of one camera: ``xy`` (H, W, 2) normalized undistorted coordinates of
    each pixel centre (1e6 for pixels beyond the fold of the distortion polynomial, which have
    no ray), ``jac`` (H, W, 4) = d(x, y)/d(u, v) row-major, ``r_limit`` the normalized
    radius up to which projection is trusted (monotonic distortion), ``xy_box`` the normalized
    bounding box of the image (xmin, xmax, ymin, ymax)."""

    xy: np.ndarray
    jac: np.ndarray
    r_limit: float
    xy_box: tuple[float, float, float, float]


def _distortion_jacobian(cam: CameraModel, xy: np.ndarray) -> np.ndarray:
    """d(pixel)/d(normalized) (N, 2, 2) of the plumb_bob model at undistorted points."""
    k1, k2, p1, p2, k3 = cam.dist
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    drad = k1 + r2 * (2 * k2 + 3 * k3 * r2)  # d rad / d r2
    dxd_dx = rad + 2 * x * x * drad + 2 * p1 * y + 6 * p2 * x
    dxd_dy = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y
    dyd_dx = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y
    dyd_dy = rad + 2 * y * y * drad + 6 * p1 * y + 2 * p2 * x
    fx, s, fy = cam.K[0, 0], cam.K[0, 1], cam.K[1, 1]
    J = np.empty((xy.shape[0], 2, 2))
    J[:, 0, 0] = fx * dxd_dx + s * dyd_dx
    J[:, 0, 1] = fx * dxd_dy + s * dyd_dy
    J[:, 1, 0] = fy * dyd_dx
    J[:, 1, 1] = fy * dyd_dy
    return J


def _monotonic_radius(cam: CameraModel) -> float:
    """Largest normalized radius below which r*(1 + k1 r^2 + k2 r^4 + k3 r^6) increases."""
    k1, k2, _, _, k3 = cam.dist
    r = np.linspace(0.0, 10.0, 20001)
    r2 = r * r
    d = 1 + 3 * k1 * r2 + 5 * k2 * r2**2 + 7 * k3 * r2**3
    bad = np.nonzero(d <= 0.05)[0]
    return float(r[bad[0]]) if bad.size else 10.0


_INVALID = 1.0e6  # normalized coordinate marking a pixel without a valid ray


def _map_key(cam: CameraModel) -> tuple:
    return (cam.width, cam.height, cam.K.tobytes(), cam.dist.tobytes())


@functools.lru_cache(maxsize=16)
def _undistortion_map_cached(key: tuple) -> UndistortionMap:
    w, h, kb, db = key
    cam = CameraModel(w, h, np.frombuffer(kb).reshape(3, 3), np.frombuffer(db))
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pix = np.stack([uu.ravel(), vv.ravel()], axis=1)
    xy = cam.undistort_points(pix)
    for _ in range(3):  # Newton refinement to machine precision
        J = _distortion_jacobian(cam, xy)
        res = cam.normalized_to_pixels(xy) - pix
        xy = xy - np.linalg.solve(J, res[:, :, None])[:, :, 0]
    with np.errstate(all="ignore"):
        Jinv = np.linalg.inv(_distortion_jacobian(cam, xy))
        resid = np.abs(cam.normalized_to_pixels(xy) - pix).max(axis=1)
        r = np.sqrt((xy**2).sum(axis=1))
    r_mono = _monotonic_radius(cam)
    # pixels beyond the fold of the polynomial model (strong barrel distortion with k3 < 0 can
    # fold before the image corners) have no ray: they show the background
    valid = (resid < 1e-3) & (r < r_mono) & np.isfinite(Jinv).all(axis=(1, 2))
    if valid.mean() < 0.5:
        raise ValueError(f"{cam.name}: distortion model cannot be inverted over most of the image")
    xy[~valid] = _INVALID
    Jinv[~valid] = 0.0
    xy_img = xy.reshape(h, w, 2).astype(np.float64)
    r_img = float(r[valid].max())
    box = (
        float(xy[valid, 0].min()),
        float(xy[valid, 0].max()),
        float(xy[valid, 1].min()),
        float(xy[valid, 1].max()),
    )
    return UndistortionMap(
        xy=np.ascontiguousarray(xy_img),
        jac=np.ascontiguousarray(Jinv.reshape(h, w, 4)),
        r_limit=min(r_mono, max(1.25 * r_img, r_img + 0.05)) if r_mono > r_img else -1.0,
        xy_box=box,
    )


def undistortion_map(camera: CameraModel) -> UndistortionMap:
    """The cached :class:`UndistortionMap` of ``camera`` (computed once per intrinsics)."""
    return _undistortion_map_cached(_map_key(camera))


@njit(cache=True, error_model="numpy")
def bbox_kernel(pts, K, dist, w, h, r_limit, bx0, bx1, by0, by1, margin):
    """(status, v0, v1, u0, u1): status 0 = outside, 1 = rect, 2 = whole image.

    The convex hull of ``pts`` is clipped at the near plane z = ``zn``: the projection of the
    part in front is the hull of the front points and of every front-behind segment's crossing
    of the near plane (the crossings of non-edges lie inside it), so an object that straddles
    the camera plane gets its true (possibly huge) box instead of the whole image.
    """
    zn = 1e-3
    n = pts.shape[0]
    nbehind = 0
    x0 = y0 = 1e300
    x1 = y1 = -1e300
    for i in range(n):
        z = pts[i, 2]
        if z <= zn:
            nbehind += 1
            continue
        x = pts[i, 0] / z
        y = pts[i, 1] / z
        x0 = min(x0, x)
        x1 = max(x1, x)
        y0 = min(y0, y)
        y1 = max(y1, y)
    if nbehind == n:
        return 0, 0, 0, 0, 0
    if nbehind > 0:
        for i in range(n):
            zi = pts[i, 2]
            if zi <= zn:
                continue
            for j in range(n):
                zj = pts[j, 2]
                if zj > zn:
                    continue
                f = (zi - zn) / (zi - zj)
                x = (pts[i, 0] + f * (pts[j, 0] - pts[i, 0])) / zn
                y = (pts[i, 1] + f * (pts[j, 1] - pts[i, 1])) / zn
                x0 = min(x0, x)
                x1 = max(x1, x)
                y0 = min(y0, y)
                y1 = max(y1, y)
    if x1 < bx0 or x0 > bx1 or y1 < by0 or y0 > by1:
        return 0, 0, 0, 0, 0
    if r_limit <= 0.0:
        return 2, 0, h, 0, w
    # the normalized rectangle's outline, clamped radially to the trusted radius, distorted
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    umin = vmin = 1e300
    umax = vmax = -1e300
    m = 16
    for side in range(4):
        for j in range(m):
            f = j / m
            if side == 0:
                x, y = x0 + (x1 - x0) * f, y0
            elif side == 1:
                x, y = x1, y0 + (y1 - y0) * f
            elif side == 2:
                x, y = x1 - (x1 - x0) * f, y1
            else:
                x, y = x0, y1 - (y1 - y0) * f
            r2 = x * x + y * y
            if r2 > r_limit * r_limit:
                sc = r_limit / math.sqrt(r2)
                x *= sc
                y *= sc
                r2 = r_limit * r_limit
            rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
            v = K[1, 1] * yd + K[1, 2]
            umin = min(umin, u)
            umax = max(umax, u)
            vmin = min(vmin, v)
            vmax = max(vmax, v)
    u0 = max(0, math.floor(umin - margin))
    u1 = min(w, math.ceil(umax + margin) + 1)
    v0 = max(0, math.floor(vmin - margin))
    v1 = min(h, math.ceil(vmax + margin) + 1)
    if u0 >= u1 or v0 >= v1:
        return 0, 0, 0, 0, 0
    return 1, v0, v1, u0, u1


def normalized_bbox(
    cam: CameraModel, umap: UndistortionMap, pts: np.ndarray, margin_px: float = 2.0
) -> tuple[int, int, int, int] | None:
    """Pixel rect (v0, v1, u0, u1) (half-open, clipped) covering the projection of the convex
    hull of ``pts`` (N, 3) in the camera frame; None if it is certainly outside the image."""
    st, v0, v1, u0, u1 = bbox_kernel(
        np.ascontiguousarray(pts, dtype=np.float64), cam.K, cam.dist, cam.width, cam.height,
        umap.r_limit, *umap.xy_box, margin_px,
    )  # fmt: skip
    return None if st == 0 else (v0, v1, u0, u1)
