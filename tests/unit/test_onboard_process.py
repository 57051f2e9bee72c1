"""gcs.onboard.process pieces without processes: the target-first detector wrapper (asks the
ring detector for as few patterns as find the target) and the warm-up frame."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.onboard.process import TargetFirstDetector, warmup_frame
from gcs.vision.camera import CameraModel
from gcs.vision.detector import RingDetector
from gcs.vision.pattern import PatternGeometry

GEO = PatternGeometry(0.18)
CAM = CameraModel.ideal(640, 480, np.radians(70.0))


def _frames(n=6):
    from gcs.sim_vehicle.render import PatternPose, RenderOptions, render

    face = np.diag([-1.0, 1.0, -1.0])  # the printed face looks back at the camera
    rng = np.random.default_rng(0)
    pats = [  # a near neighbour (ID 12) and one further ahead, up and left (ID 11)
        PatternPose(GEO, 12, face, np.array([0.0, -0.25, 2.4])),
        PatternPose(GEO, 11, face, np.array([-0.45, -0.3, 3.0])),
    ]
    return [render(CAM, pats, RenderOptions(noise_std=2.0), rng) for _ in range(n)]


class Counting:
    """RingDetector that records how many patterns each call asked for."""

    def __init__(self):
        self.det = RingDetector(CAM, GEO, max_patterns=4)
        self.asked: list[int] = []

    @property
    def max_patterns(self):
        return self.det.max_patterns

    @max_patterns.setter
    def max_patterns(self, v):
        self.det.max_patterns = v

    def detect(self, gray):
        self.asked.append(self.det.max_patterns)
        return self.det.detect(gray)


@pytest.mark.parametrize("target", [11, 12])
def test_target_first_finds_the_target_and_then_asks_for_no_more_than_needed(target):
    frames = _frames()
    base = Counting()
    tf = TargetFirstDetector(base, lambda: target)
    ids = [{d.pattern_id for d in tf.detect(f)} for f in frames]
    assert all(target in s for s in ids), ids
    # steady state: one detect call per frame, asking for at most the target's rank + 1 (<= 2)
    tail = base.asked[-3:]
    assert len(base.asked) <= len(frames) + 2 and max(tail) <= 2 and tf.want <= 2
    # the reference: the plain detector with max 4 finds both patterns in every frame
    ref = RingDetector(CAM, GEO, max_patterns=4)
    assert {d.pattern_id for d in ref.detect(frames[0])} == {11, 12}


def test_target_absent_searches_fully_and_no_target_asks_for_one():
    frames = _frames(3)
    base = Counting()
    tf = TargetFirstDetector(base, lambda: 40)  # not in view
    for f in frames:
        assert all(d.pattern_id != 40 for d in tf.detect(f))
    assert tf.full_searches == len(frames) and 4 in base.asked and tf.want == 1
    base2 = Counting()
    tf2 = TargetFirstDetector(base2, lambda: None)
    assert len(tf2.detect(frames[0])) == 1 and base2.asked == [1]


def test_warmup_frame_holds_a_detectable_id0_pattern():
    img = warmup_frame(CAM.width, CAM.height, GEO)
    dets = RingDetector(CAM, GEO, max_patterns=None).detect(img)
    assert [d.pattern_id for d in dets] == [0]
