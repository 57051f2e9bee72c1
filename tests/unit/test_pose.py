"""Pose from the ellipse (eqs. 6-7): exact math, undistortion, and accuracy on rendered frames."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.sim_vehicle.render import PatternPose, RenderOptions, facing_rotation, render
from gcs.vision import _kernels as kn
from gcs.vision.camera import CameraModel
from gcs.vision.detector import RingDetector
from gcs.vision.pattern import PatternGeometry
from gcs.vision.pose import fit_ellipse_normalized, pose_from_boundary, pose_from_conic

LENS = CameraModel(
    640,
    480,
    np.array([[424.6, 0, 321.3], [0, 425.1, 238.9], [0, 0, 1.0]]),
    np.array([-0.301, 0.0987, 0.00041, -0.00027, 0.0]),
)
GEO = PatternGeometry(0.18)


def _circle_points(C, n, r, k=64):
    n = n / np.linalg.norm(n)
    ex = np.cross(n, [0.0, 1.0, 0.0])
    ex /= np.linalg.norm(ex)
    ey = np.cross(n, ex)
    a = np.linspace(0, 2 * np.pi, k, endpoint=False)
    return C + r * (np.cos(a)[:, None] * ex + np.sin(a)[:, None] * ey)


@given(
    x=st.floats(-1.0, 1.0),
    y=st.floats(-0.8, 0.8),
    z=st.floats(0.5, 6.0),
    tilt=st.floats(0.0, 1.0),
    az=st.floats(0, 2 * math.pi),
)
@settings(max_examples=60, deadline=None)
def test_eq7_recovers_circle_exactly_one_of_two_candidates(x, y, z, tilt, az):
    C = np.array([x, y, z])
    n = -C / np.linalg.norm(C)  # facing the camera, then tilted
    axis = np.cross(n, [math.cos(az), math.sin(az), 0.0])
    axis /= np.linalg.norm(axis)
    n = n * math.cos(tilt) + np.cross(axis, n) * math.sin(tilt)
    Q = kn.circle_cone(C, n, 0.09)
    Q = Q / np.linalg.norm(Q)
    # the inner-disc offset as observed (exact) picks the true candidate
    ou, ov = kn.conic_centre(Q)
    iu, iv = kn.conic_centre(kn.circle_cone(C, n, 0.09 * GEO.ratio))
    p = pose_from_conic(Q, 0.18, 0.18 * GEO.ratio, (iu - ou, iv - ov))
    assert p is not None
    assert np.allclose(p.position_m, C, atol=1e-7 * z)
    assert p.normal[2] < 0 or np.dot(p.normal, C) < 0  # towards the camera
    if tilt > 0.05 and z < 3:
        assert np.degrees(np.arccos(min(1.0, abs(np.dot(p.normal, n))))) < 1e-3


def test_undistort_kernel_matches_camera_model():
    rng = np.random.default_rng(0)
    px = np.column_stack([rng.uniform(0, 639, 400), rng.uniform(0, 479, 400)])
    out = np.empty_like(px)
    kn.undistort(px, LENS.K, LENS.dist, out)
    assert np.allclose(out, LENS.undistort_points(px), atol=1e-9)
    # and back through the forward model
    back = np.array([kn.project_point(np.array([u, v, 1.0]), LENS.K, LENS.dist) for u, v in out])
    assert np.allclose(back, px, atol=1e-6)


def test_conic_fit_of_exact_ellipse_points():
    C = np.array([0.3, -0.2, 2.0])
    n = np.array([0.2, 0.3, -1.0])
    pts3 = _circle_points(C, n, 0.09)
    xy = pts3[:, :2] / pts3[:, 2:]
    Q = fit_ellipse_normalized(xy)
    h = np.hstack([xy, np.ones((len(xy), 1))])
    res = np.einsum("ij,jk,ik->i", h, Q, h)
    assert np.abs(res).max() < 1e-9
    true = kn.circle_cone(C, n / np.linalg.norm(n), 0.09)
    true /= np.linalg.norm(true)
    assert min(np.abs(Q - true).max(), np.abs(Q + true).max()) < 1e-6


def test_pose_from_distorted_boundary_points():
    C = np.array([-0.8, 0.5, 1.8])  # far off-axis, strong barrel distortion there
    n = np.array([0.3, -0.2, -1.0])
    px = LENS.project(_circle_points(C, n, 0.09, 200))
    inner = LENS.project(C[None])[0]  # approx. inner centre
    p = pose_from_boundary(LENS, px, 0.18, 0.18 * GEO.ratio, tuple(inner))
    assert p is not None
    assert np.linalg.norm(p.position_m - C) < 1e-6


@given(
    u=st.floats(70, 570),
    v=st.floats(70, 410),
    dist=st.floats(0.5, 3.0),
    roll=st.floats(0, 2 * math.pi),
    tilt=st.floats(0, math.radians(35)),
    az=st.floats(0, 2 * math.pi),
    seed=st.integers(0, 2**16),
)
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_rendered_pose_accuracy(u, v, dist, roll, tilt, az, seed):
    t = LENS.pixel_rays(np.array([[u, v]]))[0] * dist
    R = facing_rotation(roll, tilt, az)
    rp = (
        t
        + (
            R
            @ np.array(
                [[0.12 * math.cos(a), 0.12 * math.sin(a), 0] for a in np.linspace(0, 6.28, 12)]
            ).T
        ).T
    )
    pp = LENS.project(rp)
    if not (pp.min() > 8 and pp[:, 0].max() < 632 and pp[:, 1].max() < 472):
        return  # pattern not fully inside the image
    img = render(
        LENS,
        [PatternPose(GEO, None, R, t)],
        RenderOptions(background=150.0, noise_std=3.0, blur_sigma=0.6),
        rng=np.random.default_rng(seed),
    )
    dets = RingDetector(LENS, GEO).detect(img)
    assert len(dets) == 1
    d = dets[0]
    err = np.linalg.norm(np.array(d.position_m) - t)
    assert err < 0.01 * dist  # single frames; the benchmark reports the median (~0.1 %)
    assert abs(np.linalg.norm(d.normal) - 1) < 1e-9
    assert np.dot(d.normal, t) < 0


def test_ambiguity_resolved_at_close_range_tilt():
    for az in np.linspace(0, 2 * np.pi, 6, endpoint=False):
        t = np.array([0.1, -0.05, 0.9])
        R = facing_rotation(0.4, math.radians(35), az)
        img = render(
            LENS,
            [PatternPose(GEO, None, R, t)],
            RenderOptions(background=150.0, noise_std=2.0, blur_sigma=0.5),
            rng=np.random.default_rng(1),
        )
        d = RingDetector(LENS, GEO).detect(img)[0]
        ang = np.degrees(np.arccos(np.clip(np.dot(d.normal, R[:, 2]), -1, 1)))
        assert ang < 2.0, (az, ang)


def test_ambiguity_resolved_far_away_by_the_inner_edge_points():
    # 3.5-4.5 m, tilted 30 deg: the inner/outer centre offset is ~0.1 px there, so the centroid
    # offset alone picked the mirrored normal in ~1 of 4 such frames; the inner ellipse's edge
    # points decide reliably
    rng = np.random.default_rng(5)
    det = RingDetector(LENS, GEO)
    wrong = 0
    for _ in range(16):
        dist = 3.5 + rng.uniform(0, 1.0)
        t = LENS.pixel_rays(np.array([[rng.uniform(200, 440), rng.uniform(150, 330)]]))[0] * dist
        R = facing_rotation(rng.uniform(0, 6.28), math.radians(30), rng.uniform(0, 6.28))
        img = render(
            LENS,
            [PatternPose(GEO, None, R, t)],
            RenderOptions(background=150.0, noise_std=3.0, blur_sigma=0.6),
            rng=rng,
        )
        det.reset()
        d = det.detect(img)[0]
        ang = np.degrees(np.arccos(np.clip(np.dot(d.normal, R[:, 2]), -1, 1)))
        wrong += ang > 10.0
    assert wrong == 0
