"""Camera sources: image folders, video files, pacing on the clock, stats and clear errors."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from gcs.clock import SimClock
from gcs.errors import DataError, LinkError, UsageError
from gcs.onboard.camera_frame import SourceStats
from gcs.onboard.camera_source import FileSource, open_camera


def _frames(n=5, h=48, w=64):
    return [np.full((h, w, 3), 20 * k, np.uint8) for k in range(n)]


def test_image_folder_in_name_order_grey_and_bad_file_skipped(tmp_path):
    for k, img in enumerate(_frames()):
        cv2.imwrite(str(tmp_path / f"f{k:03d}.png"), img)
    (tmp_path / "f002b.png").write_bytes(b"not a png")
    src = open_camera(f"{tmp_path}?fps=10", SimClock(), realtime=False)
    out = []
    while (f := src.read()) is not None:
        out.append(f)
    assert [int(f.gray[0, 0]) for f in out] == [0, 20, 40, 60, 80]
    assert out[0].gray.dtype == np.uint8 and out[0].gray.ndim == 2
    assert [f.time_s for f in out] == pytest.approx([0, 0.1, 0.2, 0.4, 0.5])  # gap: dropped
    assert src.stats.frames == 5 and src.stats.dropped == 1
    assert src.stats.fps == pytest.approx(8.0)  # 5 frames in 0.5 s


def test_video_file_roundtrip(tmp_path):
    path = tmp_path / "v.avi"
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (64, 48))
    for img in _frames(8):
        wr.write(img)
    wr.release()
    src = open_camera(str(path), SimClock(), realtime=False)
    assert isinstance(src, FileSource) and src.fps == pytest.approx(25.0)
    n = 0
    while (f := src.read()) is not None:
        assert abs(int(f.gray.mean()) - 20 * n) <= 3
        n += 1
    assert n == 8


def test_realtime_pacing_uses_the_clock(tmp_path):
    for k, img in enumerate(_frames(3)):
        cv2.imwrite(str(tmp_path / f"{k}.png"), img)
    clock = SimClock()

    class Stepping(SimClock):
        def sleep(self, s):
            self.advance(s)

    clock = Stepping()
    src = open_camera(f"{tmp_path}?fps=5", clock, realtime=True)
    times = [src.read().time_s for _ in range(3)]
    assert times == pytest.approx([0.0, 0.2, 0.4])


def test_errors_name_the_url(tmp_path):
    with pytest.raises(DataError, match="nope"):
        open_camera(str(tmp_path / "nope"), SimClock())
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no images"):
        open_camera(str(tmp_path / "empty"), SimClock())
    (tmp_path / "x.avi").write_bytes(b"garbage")
    with pytest.raises(DataError, match=r"x\.avi"):
        open_camera(str(tmp_path / "x.avi"), SimClock())
    with pytest.raises(LinkError, match="/dev/video99"):
        open_camera("v4l2:/dev/video99?width=640", SimClock())
    with pytest.raises(UsageError, match="fps"):
        open_camera(f"{tmp_path}?fps=abc", SimClock())
    with pytest.raises(UsageError, match="rtsp"):
        open_camera("rtsp://cam/1", SimClock())


def test_stats_fps_and_drops():
    s = SourceStats()
    for k in range(100):
        s.add(k / 30, gap=1 if k == 50 else 0)
    assert s.fps == pytest.approx(30.0)
    assert s.dropped == 1 and s.frames == 100
