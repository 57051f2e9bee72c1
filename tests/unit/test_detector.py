"""Ring detector (gcs.vision.detector): crafted rejects, tracking, several patterns, clutter."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from gcs.sim_vehicle.render import PatternPose, RenderOptions, facing_rotation, render
from gcs.vision.camera import CameraModel
from gcs.vision.detector import DetectorParams, RingDetector, threshold_sequence
from gcs.vision.pattern import PatternGeometry

CAM = CameraModel.ideal(640, 480, math.radians(74))
LENS = CameraModel(
    640,
    480,
    np.array([[424.6, 0, 321.3], [0, 425.1, 238.9], [0, 0, 1.0]]),
    np.array([-0.301, 0.0987, 0.00041, -0.00027, 0.0]),
)
GEO = PatternGeometry(0.18)


def _canvas(level: int = 200) -> np.ndarray:
    return np.full((480, 640), level, np.uint8)


def _ring(img, c, r_out, ratio=GEO.ratio, hole_shift=(0.0, 0.0), black=25, white=215):
    s = 16  # sub-pixel drawing (anti-aliased)
    cc = (int(c[0] * s), int(c[1] * s))
    cv2.circle(img, cc, int(r_out * s), black, -1, cv2.LINE_AA, shift=4)
    hc = (int((c[0] + hole_shift[0]) * s), int((c[1] + hole_shift[1]) * s))
    if ratio > 0:
        cv2.circle(img, hc, int(r_out * ratio * s), white, -1, cv2.LINE_AA, shift=4)
    return img


def _detect(img, **kw):
    det = RingDetector(CAM, GEO, **kw)
    return det.detect(img), det


def test_drawn_ring_is_detected_positive_control():
    dets, _ = _detect(_ring(_canvas(), (300, 200), 30))
    assert len(dets) == 1
    d = dets[0]
    assert d.pixel == pytest.approx((300, 200), abs=0.3)
    assert d.axes_px[0] == pytest.approx(30, rel=0.05)
    assert d.pattern_id is None
    assert d.bw_ratio == pytest.approx(GEO.ratio**2 / (1 - GEO.ratio**2), rel=0.1)


@pytest.mark.parametrize(
    "name,draw",
    [
        ("disc without hole", lambda im: _ring(im, (300, 200), 30, ratio=0.0)),
        ("ring of ratio 0.25", lambda im: _ring(im, (300, 200), 30, ratio=0.25)),
        ("ring of ratio 0.6", lambda im: _ring(im, (300, 200), 30, ratio=0.6)),
        ("hole off-centre", lambda im: _ring(im, (300, 200), 30, hole_shift=(9.0, 0.0))),
        ("hole off-centre diagonal", lambda im: _ring(im, (300, 200), 30, hole_shift=(6, 6))),
    ],
)
def test_crafted_non_patterns_rejected(name, draw):
    dets, det = _detect(draw(_canvas()))
    assert dets == [], name
    assert det.stats.reasons.sum() >= 1  # a black segment was examined and rejected


def _square_ring(img):
    cv2.rectangle(img, (270, 170), (330, 230), 25, -1)
    h = round(60 * GEO.ratio * math.sqrt(math.pi / 4) / 2)  # hole area ratio as for a ring
    cv2.circle(img, (300, 200), h, 215, -1)
    return img


def _cross(img):
    cv2.rectangle(img, (270, 190), (330, 210), 25, -1)
    cv2.rectangle(img, (290, 170), (310, 230), 25, -1)
    return img


def _star_ring(img):
    pts = []
    for k in range(16):
        r = 30 if k % 2 == 0 else 22
        a = 2 * math.pi * k / 16
        pts.append((300 + r * math.cos(a), 200 + r * math.sin(a)))
    cv2.fillPoly(img, [np.round(np.array(pts)).astype(np.int32)], 25, cv2.LINE_AA)
    cv2.circle(img, (300, 200), 11, 215, -1, cv2.LINE_AA)
    return img


@pytest.mark.parametrize("draw", [_square_ring, _cross, _star_ring])
def test_non_round_blobs_rejected(draw):
    dets, _ = _detect(draw(_canvas()))
    assert dets == []


def test_threshold_sequence_is_binary_subdivision():
    seq = threshold_sequence()
    assert seq[:7] == [128, 64, 192, 32, 96, 160, 224]
    assert sorted(seq) == list(range(1, 256))


def _scene(t, pid=None, roll=0.0, tilt=0.0, az=0.0, cam=LENS, **opts):
    o = RenderOptions(**{"background": 150.0, "noise_std": 3.0, "blur_sigma": 0.6, **opts})
    R = facing_rotation(roll, tilt, az)
    return render(
        cam,
        [PatternPose(GEO, pid, R, np.asarray(t, float))],
        o,
        rng=np.random.default_rng(int(1000 * abs(t[0]) + 7 * roll + 3)),
    )


def test_tracking_sequence_costs_only_the_pattern_area():
    det = RingDetector(LENS, GEO)
    touched = []
    for k in range(12):
        t = np.array([-0.5 + 0.08 * k, 0.2 - 0.03 * k, 2.0 + 0.05 * k])
        dets = det.detect(_scene(t, pid=5, roll=0.2 * k, tilt=0.3, az=k))
        assert len(dets) == 1
        err = np.linalg.norm(np.array(dets[0].position_m) - t) / np.linalg.norm(t)
        assert err < 0.005
        assert dets[0].pattern_id == 5
        if k and det.stats.scans == 1:  # found in its tracking window alone
            touched.append(det.stats.touched)
    # first frame scans from the top-left; tracked frames touch only the pattern (ring + disc)
    # (frames where the pattern left its window also scan the whole frame: touched counts both)
    area = math.pi * (425 * 0.09 / 2.0) ** 2
    assert len(touched) >= 8
    assert max(touched) < 1.5 * area
    assert max(touched) < 0.02 * 640 * 480


def test_lost_pattern_is_found_again_and_reset_forgets():
    det = RingDetector(LENS, GEO)
    assert det.detect(_scene([0.3, 0.1, 1.5]))
    good = det.search_threshold  # mean of the ring's black and the disc's white
    assert 110 < good < 140
    blank = np.full((480, 640), 150, np.uint8)
    assert det.detect(blank) == []
    assert det.stats.thresholds == [good, good]  # the track's window, then the whole frame
    # one threshold per frame (WhyCon): the next frame retries the last good threshold, the one
    # after that the sequence (128, 64, 192, ...), then the last good one again ...
    assert det.detect(blank) == []
    assert det.stats.thresholds == [good]
    assert det.detect(blank) == []
    assert det.stats.thresholds == [128]  # the sequence, from its start
    dets = det.detect(_scene([-0.6, -0.2, 1.8]))
    assert det.stats.thresholds == [good]
    assert len(dets) == 1 and dets[0].position_m[0] < -0.5
    det.reset()
    assert det.detect(_scene([0.0, 0.0, 2.5]))


def test_several_patterns_each_found_once():
    o = RenderOptions(background=150.0, noise_std=3.0, blur_sigma=0.6)
    ts = [np.array([x, y, 2.2]) for x, y in ((-0.6, -0.3), (0.0, 0.25), (0.6, -0.1), (0.3, -0.4))]
    pats = [PatternPose(GEO, i + 2, facing_rotation(0.5 * i, 0.2, i), t) for i, t in enumerate(ts)]
    img = render(LENS, pats, o, rng=np.random.default_rng(3))
    det = RingDetector(LENS, GEO, max_patterns=None)
    for _ in range(2):  # full search, then tracked
        dets = det.detect(img)
        assert sorted(d.pattern_id for d in dets) == [2, 3, 4, 5]
        for d in dets:
            t = ts[d.pattern_id - 2]
            assert np.linalg.norm(np.array(d.position_m) - t) < 0.01
    det2 = RingDetector(LENS, GEO, max_patterns=2)
    assert len(det2.detect(img)) == 2
    assert len(det2.detect(img)) == 2


def test_dark_scene_found_by_threshold_search():
    # everything darker: the pattern's white is ~90, so threshold 128 sees no ring
    img = _scene([0.1, 0.0, 1.5], background=40.0, white=90.0, black=8.0, noise_std=1.0)
    det = RingDetector(LENS, GEO, DetectorParams(min_contrast=20))
    found_at = None
    for k in range(6):
        if det.detect(img):
            found_at = k
            break
    assert found_at is not None and found_at >= 1  # 128 fails, 64 (or a later one) works
    assert det.stats.thresholds[-1] < 128
    assert det.detect(img)  # then it keeps it (adaptive threshold)


def test_clutter_gives_no_false_positives():
    det = RingDetector(LENS, GEO, max_patterns=None)
    rng = np.random.default_rng(11)
    for _ in range(6):
        img = render(LENS, [], RenderOptions(background=128.0, noise_std=4.0, clutter=40), rng=rng)
        assert det.detect(img) == []


def test_pattern_cut_by_the_image_border_rejected():
    img = _ring(_canvas(), (15, 200), 30)
    assert _detect(img)[0] == []


def test_bad_frames_raise():
    det = RingDetector(CAM, GEO)
    with pytest.raises(ValueError, match="calibration"):
        det.detect(np.zeros((240, 320), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        det.detect(np.zeros((480, 640), np.float32))
    with pytest.raises(ValueError):
        RingDetector(CAM, GEO, max_patterns=0)


def test_small_eigen_solvers_and_undistortion_match_the_references():
    from gcs.vision import _kernels as kn

    rng = np.random.default_rng(4)
    for n in (3, 6):
        for _ in range(30):
            a = rng.normal(size=(n, n))
            a = a @ a.T * 10.0 ** rng.uniform(-4, 4) if n == 6 else a + a.T
            w, v = np.empty(n), np.empty((n, n))
            kn.eigh_small(a, w, v)
            w_ref, v_ref = np.linalg.eigh(a)
            assert np.allclose(w, w_ref, rtol=1e-9, atol=1e-12 * np.abs(w_ref).max())
            assert np.allclose(np.abs(np.sum(v * v_ref, axis=0)), 1.0, atol=1e-8)
    # the conic fit (inverse iteration for the smallest eigenvector) recovers an ellipse
    t = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    c, s = math.cos(0.4), math.sin(0.4)
    pts = np.c_[0.1 + 0.05 * c * np.cos(t) - 0.02 * s * np.sin(t), -0.2 + 0.05 * s * np.cos(t)]
    pts[:, 1] += 0.02 * c * np.sin(t)
    Q = kn.fit_conic(pts, len(pts), 2)
    h = np.c_[pts, np.ones(len(pts))]
    assert np.max(np.abs(np.einsum("ij,jk,ik->i", h, Q, h))) < 1e-12
    # Newton undistortion: the inverse of the plumb_bob projection over the whole image
    px = np.c_[rng.uniform(0, 640, 500), rng.uniform(0, 480, 500)]
    und = np.empty_like(px)
    kn.undistort(px, LENS.K, LENS.dist, und)
    back = np.array([kn.project_point(np.array([x, y, 1.0]), LENS.K, LENS.dist) for x, y in und])
    assert np.max(np.abs(back - px)) < 1e-9
    ref = cv2.undistortPoints(px.reshape(-1, 1, 2), LENS.K, LENS.dist).reshape(-1, 2)
    assert np.max(np.abs(ref - und)) < 1e-3  # OpenCV's default: 5 fixed-point steps only


def test_scan_lattice_finds_what_a_full_row_scan_finds():
    # far, tilted patterns near the sensor model's reliable range (d ~ 14-16 px), anywhere in
    # the image: every 3rd pixel of the scanned rows finds the same as every pixel
    rng = np.random.default_rng(8)
    found = 0
    for _ in range(12):
        u, v = rng.uniform(60, 580), rng.uniform(60, 420)
        dist = rng.uniform(4.5, 5.4)
        t = LENS.pixel_rays(np.array([[u, v]]))[0] * dist
        img = render(
            LENS,
            [
                PatternPose(
                    GEO, None, facing_rotation(rng.uniform(0, 6.3), 0.6, rng.uniform(0, 6.3)), t
                )
            ],
            RenderOptions(background=150.0, noise_std=3.0, blur_sigma=0.6),
            rng=rng,
        )
        a = RingDetector(LENS, GEO, DetectorParams(col_step=1)).detect(img)
        b = RingDetector(LENS, GEO).detect(img)
        assert [d.position_m for d in a] == [d.position_m for d in b]
        found += len(b)
    assert found >= 11


def _clutter_stream(seed, n, pattern=None):
    """A camera watching a cluttered scene (40 decoys redrawn every frame: dark discs, dark
    rings with lighter holes of other ratios, squares), detector never reset: the threshold
    search after failures visits 64, 192, 32, 96, ... and every decoy is seen at many levels."""
    rng = np.random.default_rng(seed)
    opts = RenderOptions(background=128.0, noise_std=5.0, blur_sigma=0.6, clutter=40)
    for _ in range(n):
        yield render(LENS, [] if pattern is None else [pattern], opts, rng=rng)


def test_clutter_stream_without_reset_gives_no_false_positives():
    # without kernels.confirm these 2 x 180 frames give 12 false positives (decoys accepted at
    # thresholds far below their own mid grey, and small rings of other ratios before a darker
    # surround), 4 with the mid-level re-test alone
    det = RingDetector(LENS, GEO, max_patterns=1)
    fps = []
    thresholds = set()
    for seed in (2, 5):
        for k, img in enumerate(_clutter_stream(seed, 180)):
            thresholds.add(det.search_threshold)
            d = det.detect(img)
            fps += [(seed, k, x.pixel) for x in d]
    assert len(thresholds) > 10  # the stream really went through the threshold search
    assert fps == []


def test_clutter_stream_with_a_pattern_finds_it():
    t = np.array([0.3, -0.1, 2.2])
    pat = PatternPose(GEO, None, facing_rotation(0.4, math.radians(20), 0.0), t)
    det = RingDetector(LENS, GEO, max_patterns=1)
    found = 0
    for img in _clutter_stream(3, 60, pat):
        d = det.detect(img)
        assert len(d) <= 1
        if d:
            assert np.linalg.norm(np.array(d[0].position_m) - t) < 0.01 * np.linalg.norm(t)
            found += 1
    assert found >= 59
