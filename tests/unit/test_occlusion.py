"""Occluded patterns (rendered 3D occluders in front of the ring): found or rejected, and a fix
that is reported is within its own covariance (3 sigma)."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.bench.vision import _bench_camera, degrade, mahalanobis, occluded_scene
from gcs.vision.detector import RingDetector
from gcs.vision.pattern import PatternGeometry

CAM = _bench_camera()
GEO = PatternGeometry(0.18)
DET = RingDetector(CAM, GEO)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    kind=st.sampled_from(["sphere", "box"]),
    level=st.sampled_from([40.0, 200.0]),
    cover=st.floats(0.0, 0.45),
    dist=st.floats(1.2, 3.5),
    seed=st.integers(0, 2**16),
)
def test_occluded_pattern_found_or_rejected_never_biased(kind, level, cover, dist, seed):
    rng = np.random.default_rng(seed)
    img, t, _hidden = occluded_scene(CAM, GEO, rng, dist, cover, level, kind)
    DET.reset()
    dets = DET.detect(degrade(img, 0.0, 0.0, 3.0, rng))
    assert len(dets) <= 1
    for d in dets:
        assert 0.0 <= d.occluded_fraction <= DET.params.max_occluded
        assert mahalanobis(d, t) < 3.0


def test_dark_occluder_merged_with_the_ring_is_recovered():
    """A dark sphere touching the ring merges with it into one black segment that fails the
    roundness tests; the ring is recovered from its hole and its visible edge arcs."""
    rng = np.random.default_rng(7)
    found = 0
    occluded = 0
    for _ in range(6):
        img, t, _ = occluded_scene(CAM, GEO, rng, 2.0, 0.1, 40.0, "sphere")
        DET.reset()
        d = DET.detect(degrade(img, 0.0, 0.0, 3.0, rng))
        if d:
            found += 1
            occluded += d[0].occluded_fraction > 0.0
            assert mahalanobis(d[0], t) < 3.0
    assert found >= 5 and occluded >= 3


def test_covariance_grows_with_the_occluded_share():
    rng = np.random.default_rng(2)
    img, _, _ = occluded_scene(CAM, GEO, rng, 2.0, 0.0, 200.0, "sphere")
    clean = RingDetector(CAM, GEO).detect(degrade(img, 0.0, 0.0, 1.0, rng))[0]
    rng = np.random.default_rng(2)
    img, _, _ = occluded_scene(CAM, GEO, rng, 2.0, 0.25, 200.0, "sphere")
    occ = RingDetector(CAM, GEO).detect(degrade(img, 0.0, 0.0, 1.0, rng))[0]
    assert occ.occluded_fraction > clean.occluded_fraction
    assert np.trace(occ.position_cov) > np.trace(clean.position_cov)
