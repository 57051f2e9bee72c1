"""ID code reading (gcs.vision.ids): table decoding, rotation, tilt, noise, "no ID" over wrong."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.sim_vehicle.render import PatternPose, RenderOptions, facing_rotation, render
from gcs.vision.camera import CameraModel
from gcs.vision.detector import RingDetector
from gcs.vision.ids import decode_read, decode_table
from gcs.vision.pattern import CODE_CELLS, CODEBOOK, PatternGeometry, code_bits, decode_bits

LENS = CameraModel(
    640,
    480,
    np.array([[424.6, 0, 321.3], [0, 425.1, 238.9], [0, 0, 1.0]]),
    np.array([-0.301, 0.0987, 0.00041, -0.00027, 0.0]),
)
GEO = PatternGeometry(0.18)


def _word(bits) -> int:
    return sum(1 << i for i in range(CODE_CELLS) if bits[i])


def test_decode_table_agrees_with_decode_bits():
    ids, shifts = decode_table()
    rng = np.random.default_rng(0)
    words = list(rng.integers(0, 1 << 16, 3000))
    for pid in range(len(CODEBOOK)):
        b = code_bits(pid)
        for s in (0, 5, 11):
            r = np.roll(b, s)
            words.append(_word(r))
            r2 = r.copy()
            r2[(3 * s + pid) % 16] ^= True
            words.append(_word(r2))
    for w in words:
        bits = np.array([(int(w) >> i) & 1 for i in range(16)], dtype=bool)
        pid, shift = decode_bits(bits)
        assert (None if ids[w] < 0 else int(ids[w])) == pid
        if pid is not None:
            assert int(shifts[w]) == shift


def test_decode_read_uncertain_sectors():
    w = _word(code_bits(9))
    assert decode_read(w, 0, 0).pattern_id == 9
    assert decode_read(w, 0b11, 0).pattern_id is None  # two uncertain sectors: no ID
    assert decode_read(0, 0, 0).reason == "plain"


def _expected_angle(R: np.ndarray) -> float:
    n = R[:, 2]
    ex = np.array([1.0, 0, 0]) - n[0] * n
    ex /= np.linalg.norm(ex)
    ey = np.cross(n, ex)
    px = R[:, 0]
    return math.atan2(px @ ey, px @ ex)


def _angdiff(a, b):
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


@pytest.mark.parametrize("pid", [0, 7, 23, 42, 70])
def test_id_and_angle_under_rotation_and_tilt(pid):
    rng = np.random.default_rng(pid)
    for k in range(6):
        roll = rng.uniform(0, 2 * math.pi)
        R = facing_rotation(roll, rng.uniform(0, math.radians(35)), rng.uniform(0, 2 * math.pi))
        t = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3), rng.uniform(0.8, 2.2)])
        img = render(
            LENS,
            [PatternPose(GEO, pid, R, t)],
            RenderOptions(background=150.0, noise_std=4.0, blur_sigma=0.7),
            rng=rng,
        )
        dets = RingDetector(LENS, GEO).detect(img)
        assert len(dets) == 1, k
        assert dets[0].pattern_id == pid, k
        assert _angdiff(dets[0].angle_rad, _expected_angle(R)) < 0.12, k


def test_plain_ring_has_no_id():
    img = render(
        LENS,
        [PatternPose(GEO, None, facing_rotation(0.3), np.array([0.0, 0.0, 1.2]))],
        RenderOptions(background=150.0, noise_std=3.0),
        rng=np.random.default_rng(1),
    )
    d = RingDetector(LENS, GEO).detect(img)
    assert len(d) == 1 and d[0].pattern_id is None and d[0].angle_rad is None


def test_no_wrong_ids_under_heavy_noise_and_small_size():
    """Prefer no ID: over hard frames (far, blurred, noisy) an ID is either right or None."""
    rng = np.random.default_rng(5)
    det = RingDetector(LENS, GEO)
    wrong = read = 0
    for _ in range(60):
        pid = int(rng.integers(0, len(CODEBOOK)))
        R = facing_rotation(
            rng.uniform(0, 6.3), rng.uniform(0, math.radians(35)), rng.uniform(0, 6.3)
        )
        t = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(1.5, 4.5)])
        img = render(
            LENS,
            [PatternPose(GEO, pid, R, t)],
            RenderOptions(background=150.0, noise_std=12.0, blur_sigma=1.0),
            rng=rng,
        )
        for d in det.detect(img):
            if d.pattern_id is not None:
                read += 1
                wrong += d.pattern_id != pid
    assert wrong == 0
    assert read >= 5  # and the test did read some


def _degrade(img, sigma, motion, noise, rng):
    from gcs.bench.vision import degrade

    return degrade(img, sigma, motion, noise, rng, angle=0.7)


@pytest.mark.parametrize(("dist", "sigma", "motion"), [(3.0, 1.2, 0.0), (2.5, 1.0, 3.0)])
def test_ids_read_under_blur_and_noise(dist, sigma, motion):
    """Soft decisions read the code through blur and motion blur (a hard threshold at mid grey
    read 0 of 200 at 2.5 m with sigma = 1 px): every frame's own read right or None, most
    right, and the tracked identity right in every frame after the first."""
    rng = np.random.default_rng(int(10 * dist))
    det = RingDetector(LENS, GEO)
    one = RingDetector(LENS, GEO, warm_up=False)
    own = tracked = 0
    for k in range(8):
        pid = 23
        R = facing_rotation(0.5 + 0.03 * k, math.radians(25), 1.0)
        t = np.array([0.3 + 0.005 * k, -0.2, dist])
        img = render(LENS, [PatternPose(GEO, pid, R, t)], RenderOptions(background=150.0), rng=rng)
        img = _degrade(img, sigma, motion, 5.0, rng)
        d = det.detect(img)
        one.reset()
        s = one.detect(img)
        assert len(d) == 1 and len(s) == 1
        assert s[0].pattern_id in (None, pid) and d[0].pattern_id in (None, pid)
        own += s[0].pattern_id == pid
        tracked += d[0].pattern_id == pid and k > 0
    assert own >= 5
    assert tracked == 7


def test_identity_kept_by_tracking_when_reads_fail():
    """Once confirmed, a tracked pattern keeps its ID through frames too blurred to read, and
    loses it when another pattern takes its place."""
    rng = np.random.default_rng(3)
    det = RingDetector(LENS, GEO)
    R = facing_rotation(0.2, math.radians(15), 0.4)
    t = np.array([0.1, 0.05, 2.0])
    ro = RenderOptions(background=150.0, noise_std=3.0)
    d = det.detect(render(LENS, [PatternPose(GEO, 40, R, t)], ro, rng=rng))
    assert d[0].pattern_id == 40 and d[0].id_read
    for _ in range(4):  # code cells smeared: this frame's read alone gives no ID
        img = _degrade(render(LENS, [PatternPose(GEO, 40, R, t)], ro, rng=rng), 3.5, 0, 3, rng)
        one = RingDetector(LENS, GEO, warm_up=False).detect(img)
        assert one and one[0].pattern_id is None
        d = det.detect(img)
        assert len(d) == 1 and d[0].pattern_id == 40 and not d[0].id_read
    # another pattern at the same place: the first read of it (reads of a strongly confirmed
    # track are skipped in all but every id_reread-th frame) rejects the identity at once
    seen = []
    for _ in range(det.params.id_reread + 1):
        d = det.detect(render(LENS, [PatternPose(GEO, 7, R, t)], ro, rng=rng))
        seen.append(d[0].pattern_id)
    k = next(i for i, x in enumerate(seen) if x != 40)
    assert k < det.params.id_reread and set(seen[k:]) <= {None, 7} and seen[-1] == 7
