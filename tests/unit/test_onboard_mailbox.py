"""The onboard process's frame mailbox (robust to short descheduling): two slots,
oldest first; a third frame pushes out the oldest and is counted."""

from __future__ import annotations

import numpy as np

from gcs.onboard.camera_frame import CameraFrame
from gcs.onboard.process import _Mailbox


def _f(k: int) -> CameraFrame:
    return CameraFrame(np.zeros((2, 2), np.uint8), k / 30.0, k)


def test_a_frame_behind_is_processed_late_not_dropped():
    box = _Mailbox()
    box.put(_f(0))
    box.put(_f(1))  # the loop was descheduled for a frame period
    assert box.take(0.0).seq == 0 and box.take(0.0).seq == 1
    assert box.replaced == 0 and box.take(0.0) is None


def test_more_than_a_frame_behind_drops_the_oldest():
    box = _Mailbox()
    for k in range(5):
        box.put(_f(k))
    assert box.replaced == 3
    assert [box.take(0.0).seq, box.take(0.0).seq] == [3, 4]


def test_stale_backlog_from_before_the_loop_started_is_not_counted():
    box = _Mailbox(t_start=10 / 30.0)
    for k in range(14):  # frames 0-9 queued while the board was being opened
        box.put(_f(k))
    assert box.replaced == 2  # frames 10 and 11 were the loop's to take
    assert [box.take(0.0).seq, box.take(0.0).seq] == [12, 13]
