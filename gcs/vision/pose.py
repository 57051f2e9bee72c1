"""3D pose of a ring pattern from its image (paper Sect. 3, eqs. 6-7; Yang et al. 2012).

The paper (like the original WhyCon) undistorts only the four ellipse (co-)vertices; that is not
precise enough off-axis through a wide lens.  Here instead:

1. sub-pixel points of the *outer* boundary of the black ring are measured across the edge
   (:func:`gcs.vision._kernels.edges.edge_points`: linear interpolation of the local mid-grey
   crossing along rows near the left/right sides and along columns near the top/bottom);
2. every point is undistorted with the camera's plumb_bob model into normalized coordinates;
3. a conic Q (eq. 6) is fitted to them by least squares (algebraic fit on normalized points,
   refined by two Sampson re-weightings);
4. eq. (7) gives the centre: with Q's eigenvalues l0 >= l1 > 0 > l2 and eigenvectors q0, q1, q2,
   x = r / sqrt(-l0 l2) * (+-q0 l2 sqrt((l0-l1)/(l0-l2)) + q2 l0 sqrt((l1-l2)/(l0-l2))), where
   r = d_o / 2 is the circle's *radius* (the paper writes d_o; our derivation and the renderer
   agree on the radius), and the plane normal n = +-q0 sqrt((l0-l1)/(l0-l2)) + q2 sqrt((l1-l2)/(l0-l2)).
5. The two-fold ambiguity (the +- above) is resolved with the inner white disc: each candidate
   predicts the image of the concentric inner circle (d_i), whose centre perspective shifts away
   from the outer ellipse's centre along the tilt.  The detector measures sub-pixel edge points of
   the inner disc the same way as the outer ones
   (:func:`gcs.vision._kernels.edges.inner_edge_points`), undistorts them and takes the
   candidate whose predicted inner ellipse fits them better (RMS Sampson distance): that uses
   the inner ellipse's position and shape, from many points.  With fewer than 8 inner points it
   falls back to the offset between the inner segment's centroid and the outer ellipse's centre.
   When the view is nearly frontal both candidates almost coincide, so a wrong choice then costs
   little; far away (sub-pixel offsets) the choice can still be wrong, see docs/BENCHMARKS.md
   for the measured rate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs.vision import _kernels as kn
from gcs.vision.camera import CameraModel


@dataclass(frozen=True, slots=True)
class RingPose:
    """position_m: circle centre in the camera optical frame [m]; normal: unit, towards the
    camera; alt_position_m: the rejected candidate of the two-fold ambiguity; margin: how much
    better the chosen candidate explains the inner disc (normalized image units, >= 0);
    conic: Q of eq. (6) in normalized undistorted coordinates."""

    position_m: np.ndarray
    normal: np.ndarray
    alt_position_m: np.ndarray
    margin: float
    residual: float
    conic: np.ndarray


def fit_ellipse_normalized(points_norm: np.ndarray, iterations: int = 2) -> np.ndarray:
    """Conic (3x3, eq. 6) through normalized points (N,2), N >= 6."""
    pts = np.ascontiguousarray(points_norm, dtype=np.float64).reshape(-1, 2)
    if pts.shape[0] < 6:
        raise ValueError(f"need at least 6 points for a conic, got {pts.shape[0]}")
    return kn.fit_conic(pts, pts.shape[0], iterations)


def pose_from_conic(
    Q: np.ndarray,
    outer_diameter_m: float,
    inner_diameter_m: float,
    inner_offset_norm=(0.0, 0.0),
    inner_points_norm: np.ndarray | None = None,
) -> RingPose | None:
    """Eq. (7) and the normal from the conic Q; the ambiguity is resolved with
    ``inner_points_norm`` (N,2), undistorted edge points of the inner disc, when there are at
    least 8, else with ``inner_offset_norm``, the observed offset of the inner disc's centre from
    the outer ellipse centre (normalized coordinates)."""
    out = np.zeros(15)
    pts = np.zeros((0, 2)) if inner_points_norm is None else inner_points_norm
    pts = np.ascontiguousarray(pts, dtype=np.float64).reshape(-1, 2)
    ok = kn.pose_from_conic(
        np.ascontiguousarray(Q, dtype=np.float64),
        0.5 * outer_diameter_m,
        0.5 * inner_diameter_m,
        float(inner_offset_norm[0]),
        float(inner_offset_norm[1]),
        pts,
        pts.shape[0],
        out,
    )
    if not ok:
        return None
    return RingPose(
        out[0:3].copy(), out[3:6].copy(), out[6:9].copy(), float(out[9]), float(out[10]), Q
    )


def pose_from_boundary(
    camera: CameraModel,
    boundary_px: np.ndarray,
    outer_diameter_m: float,
    inner_diameter_m: float,
    inner_centroid_px: tuple[float, float] | None = None,
    iterations: int = 2,
) -> RingPose | None:
    """Pose from distorted sub-pixel boundary points of the outer circle (N,2) [px].

    ``inner_centroid_px``: centroid of the inner white disc [px], for the ambiguity (None: the
    inner disc is assumed to be centred in the outer ellipse, i.e. no information)."""
    px = np.ascontiguousarray(boundary_px, dtype=np.float64).reshape(-1, 2)
    if px.shape[0] < 6:
        return None
    norm = np.empty_like(px)
    kn.undistort(px, camera.K, camera.dist, norm)
    Q = kn.fit_conic(norm, norm.shape[0], iterations)
    if inner_centroid_px is None:
        return pose_from_conic(Q, outer_diameter_m, inner_diameter_m)
    ic = np.empty((1, 2))
    kn.undistort(np.array([inner_centroid_px], dtype=np.float64), camera.K, camera.dist, ic)
    ou, ov = kn.conic_centre(Q)
    return pose_from_conic(Q, outer_diameter_m, inner_diameter_m, (ic[0, 0] - ou, ic[0, 1] - ov))
