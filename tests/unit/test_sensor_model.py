"""Sensor model (gcs.vision.sensor_model): range, FOV, detection probability, errors; and a
check against the detector on rendered frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.experiments.table1 import PAPER_RANGES_480, caspa_camera, measure_sequence
from gcs.vision.pattern import PatternGeometry
from gcs.vision.sensor_model import SensorConstants, SensorModel

CAM640 = caspa_camera("640x480")
CAM480 = caspa_camera("480x360")
CAM320 = caspa_camera("320x240")


def test_max_range_scales_with_focal_length_and_pattern_size():
    m = SensorModel.for_camera(CAM640, 0.18)
    f = 0.5 * (CAM640.fx + CAM640.fy)
    assert m.max_range_m == pytest.approx(f * 0.18 / SensorConstants().usable_d_px)
    assert SensorModel.for_camera(CAM320, 0.18).max_range_m == pytest.approx(
        m.max_range_m / 2, rel=1e-3
    )
    assert SensorModel.for_camera(CAM640, 0.09).max_range_m == pytest.approx(m.max_range_m / 2)
    assert SensorModel.for_camera(CAM640, PatternGeometry(0.18)).max_range_m == m.max_range_m


def test_paper_constants_reproduce_the_stated_480x360_range_for_018():
    m = SensorModel.for_camera(CAM480, 0.18, SensorConstants.paper())
    assert m.max_range_m == pytest.approx(PAPER_RANGES_480[0.18], abs=0.05)
    # the rendered-frame model reaches farther than the paper's real camera, never less
    for d, L in PAPER_RANGES_480.items():
        assert SensorModel.for_camera(CAM480, d).max_range_m >= L


def test_in_view_uses_the_whole_pattern_and_the_lens():
    m = SensorModel.for_camera(CAM640, 0.18)
    pts = np.array(
        [
            [0.0, 0.0, 2.0],  # on axis
            [0.0, 0.0, -2.0],  # behind
            [2.0, 0.0, 0.01],  # 90 deg off axis
            [1.75, 0.0, 2.0],  # centre in the image (u = 626), pattern cut by the edge
            [1.2, 0.0, 2.0],  # well inside
        ]
    )
    got = m.in_view(pts)
    assert got.tolist() == [True, False, False, False, True]
    u = CAM640.project(pts[3:4])[0, 0]
    assert u < CAM640.width  # the cut pattern's centre really is inside the image
    assert not m.in_range(np.array([[0.0, 0.0, 1.3 * m.max_range_m]]))[0]
    assert not m.in_range(np.array([[0.0, 0.0, 0.5 * m.min_range_m]]))[0]
    assert m.in_range(np.array([[0.0, 0.0, 0.5 * m.max_range_m]]))[0]


def test_detection_probability_and_errors_vs_distance():
    m = SensorModel.for_camera(CAM640, 0.18)
    c = m.constants
    L = np.linspace(0.5, 16, 60)
    p = m.detection_probability(L)
    assert np.all(np.diff(p) <= 1e-12) and p[0] > 0.999 and p[-1] < 0.01
    L50 = m.focal_px * 0.18 / c.detect_d50_px
    assert m.detection_probability(L50) == pytest.approx(0.5)
    assert m.detection_probability(m.max_range_m) >= 0.99  # the range is inside the 99 % zone
    assert m.detection_probability(2.0, tilt_rad=math.radians(80)) < m.detection_probability(2.0)
    e = m.rel_error(L[m.max_range_m >= L])
    assert np.all(np.diff(e) > 0) and e[-1] <= c.max_rel_error
    assert math.isinf(m.rel_error(1.1 * m.max_range_m))
    assert m.range_sigma_m(2.0) == pytest.approx(2.0 * m.rel_error(2.0))
    assert m.position_sigma_m(2.0) >= m.range_sigma_m(2.0)
    # finer resolution -> smaller error at the same distance
    assert SensorModel.for_camera(CAM320, 0.18).rel_error(2.0) > m.rel_error(2.0)


def test_covariance_and_sampled_measurements():
    m = SensorModel.for_camera(CAM640, 0.18)
    p = np.array([0.5, -0.3, 3.0])
    C = m.covariance_cam(p)
    u = p / np.linalg.norm(p)
    assert u @ C @ u == pytest.approx(m.range_sigma_m(np.linalg.norm(p)) ** 2)
    w = np.cross(u, [0, 0, 1.0])
    w /= np.linalg.norm(w)
    assert w @ C @ w == pytest.approx(m.lateral_sigma_m(np.linalg.norm(p)) ** 2)
    rng = np.random.default_rng(0)
    samples = np.array([m.sample_measurement(p, rng) for _ in range(2000)])
    assert np.abs(samples.mean(axis=0) - p).max() < 1e-3
    assert np.cov(samples.T) == pytest.approx(C, rel=0.15, abs=1e-9)
    assert m.sample_measurement(np.array([0.0, 0.0, 20.0]), rng) is None


def test_model_matches_the_detector_on_rendered_frames():
    """Inside the range the detector meets the model's accuracy; well beyond it, it doesn't."""
    g = PatternGeometry(0.18)
    m = SensorModel.for_camera(CAM320, g)
    rng = np.random.default_rng(5)
    inside = measure_sequence(CAM320, g, 0.9 * m.max_range_m, 12, rng)
    assert inside.detection_rate == 1.0
    rel = np.abs(inside.measured_m - inside.true_m) / inside.true_m
    assert np.sqrt((rel**2).mean()) <= m.constants.max_rel_error
    assert np.sqrt((rel**2).mean()) <= 5 * m.rel_error(0.9 * m.max_range_m)
    beyond = measure_sequence(CAM320, g, 1.6 * m.max_range_m, 12, rng)
    ok = np.isfinite(beyond.measured_m)
    rel_b = np.abs(beyond.measured_m[ok] - beyond.true_m[ok]) / beyond.true_m[ok]
    assert beyond.detection_rate < 0.5 or np.sqrt((rel_b**2).mean()) > m.constants.max_rel_error


def test_reliable_and_id_ranges_detected_off_axis_at_their_ends():
    """At the end of the reliable range a tilted, off-axis ID pattern is still detected; at the
    end of the ID range its ID is read; the ranges are ordered ID < reliable < max."""
    from gcs.sim_vehicle.render import PatternPose, RenderOptions, facing_rotation, render
    from gcs.vision.detector import RingDetector

    g = PatternGeometry(0.18)
    m = SensorModel.for_camera(CAM640, g)
    assert m.id_range_m < m.reliable_range_m() == m.reliable_range_m(True) < m.max_range_m
    opts = RenderOptions(background=150.0, noise_std=3.0, blur_sigma=0.6)
    rng = np.random.default_rng(2)
    det = RingDetector(CAM640, g)
    for dist, want_id in ((0.98 * m.reliable_range_m(), False), (0.95 * m.id_range_m, True)):
        for u, v in ((200, 150), (450, 330)):
            t = CAM640.pixel_rays(np.array([[u, v]]))[0] * dist
            R = facing_rotation(rng.uniform(0, 6.28), np.radians(25), rng.uniform(0, 6.28))
            img = render(CAM640, [PatternPose(g, 17, R, t)], opts, rng=rng)
            d = det.detect(img)
            assert len(d) == 1
            assert np.linalg.norm(np.array(d[0].position_m) - t) < 0.01 * dist
            if want_id:
                assert d[0].pattern_id == 17
