"""The V4L2 source through OpenCV's real capture API fed by a recorded video file (no V4L2
device in the test machine: no /dev/video*, no v4l2loopback module), and the camera commands
as a user runs them: ``gcs camera list``, ``gcs camera test``, ``gcs detect v4l2:``.

What this covers of a real camera: OpenCV's VideoCapture object (its read/get/set calls and the
frame layouts it returns), grey conversion, frame counting and rate, the fallback to read
times when the capture's timestamps are not on CLOCK_MONOTONIC, a capture that ends (the
stalled camera: reopen, then one error line).  What it does not: the V4L2 ioctls (pixel-format
and buffer negotiation, driver timestamps, exposure readback) — docs/ONBOARD.md, "Cameras"."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from helpers import run_cli_inprocess

from gcs.clock import WallClock
from gcs.errors import LinkError
from gcs.onboard import v4l2
from gcs.onboard.v4l2 import V4l2Source
from gcs.sim_vehicle.render import PatternPose, RenderOptions, facing_rotation, render
from gcs.vision.camera import CameraModel
from gcs.vision.pattern import PatternGeometry

CAM = CameraModel.ideal(320, 240, math.radians(70))
FRAMES = 24


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    """An MJPG .avi of a ring pattern (ID 7) swinging 1.2 m in front of the camera, and the
    camera's calibration YAML."""
    d = tmp_path_factory.mktemp("v4l2")
    path = d / "ring.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (320, 240), False)
    rng = np.random.default_rng(0)
    for k in range(FRAMES):
        t = np.array([0.05 * math.sin(k / 4), 0.0, 1.2])
        pose = PatternPose(PatternGeometry(0.18), 7, facing_rotation(0.1 * k, 0.2, 0.0), t)
        w.write(render(CAM, [pose], RenderOptions(noise_std=2.0, background=120), rng))
    w.release()
    cal = d / "ideal_320.yaml"
    cal.write_text(CAM.to_ros_yaml())
    return path, cal


def test_v4l2_source_reads_through_opencvs_capture_api(video):
    path, _ = video
    caps = iter([cv2.VideoCapture(str(path)), cv2.VideoCapture()])  # the 2nd: does not open
    src = V4l2Source(
        "v4l2:/dev/video0?width=320&height=240&fps=30&format=GREY&buffers=2&retries=0",
        WallClock(),
        capture=lambda o: next(caps),
    )
    frames = []
    while len(frames) < FRAMES:
        f = src.read()
        assert f is not None
        frames.append(f)
    assert all(f.gray.shape == (240, 320) and f.gray.dtype == np.uint8 for f in frames)
    assert [f.seq for f in frames] == list(range(1, FRAMES + 1))
    assert src.info["timestamps"] == "read"  # a file's positions are not CLOCK_MONOTONIC
    assert src.info["width"] == 320 and src.info["height"] == 240
    # the recording ends: a camera that stops -> reopen (the file refuses) -> one error line
    with pytest.raises(LinkError) as e:
        for _ in range(v4l2.STALL_READS):
            assert src.read() is None
    assert "stopped delivering frames" in str(e.value) and "\n" not in str(e.value)


def test_camera_test_reports_and_writes_the_overlay(video, tmp_path):
    path, cal = video
    png = tmp_path / "overlay.png"
    r = run_cli_inprocess(
        "camera", "test", str(path), "--camera", str(cal), "--frames", "20", "--overlay",
        str(png), "--json",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    assert (rep["width"], rep["height"], rep["frames"], rep["dropped"]) == (320, 240, 20, 0)
    assert rep["fps"] == pytest.approx(30.0, rel=0.01)  # the file's rate
    assert rep["frames_with_detections"] == 20 and rep["latency_ms_median"] is None
    img = cv2.imread(str(png))
    assert img is not None and img.shape == (240, 320, 3)
    assert (img[:, :, 2].astype(int) - img[:, :, 1] > 100).any()  # the red ellipse is drawn
    human = run_cli_inprocess("camera", "test", str(path), "--frames", "5", "--overlay", str(png))
    assert human.returncode == 0 and "320x240" in human.stdout and "fps measured" in human.stdout


def test_camera_commands_on_a_machine_without_cameras(video):
    _, cal = video
    r = run_cli_inprocess("camera", "list", "--json")
    assert r.returncode == 0 and isinstance(json.loads(r.stdout), list)
    r = run_cli_inprocess(
        "detect", "v4l2:/dev/video-none", "--camera", str(cal), "--outer-diameter", "0.18"
    )
    assert r.returncode == 1
    assert r.stderr.strip().splitlines() == [
        "error: v4l2:/dev/video-none: no such device /dev/video-none"
    ]
    r = run_cli_inprocess("camera", "test", "v4l2:/dev/video-none?format=GREY")
    assert r.returncode == 1
    assert r.stderr.strip().splitlines() == [
        "error: v4l2:/dev/video-none: no such device /dev/video-none"
    ]
    r = run_cli_inprocess("camera", "test", "v4l2:/dev/video0?format=RGB3")
    assert r.returncode == 2 and "format=RGB3" in r.stderr and len(r.stderr.splitlines()) == 1


def test_detect_takes_a_camera_url_alone(video):
    path, cal = video
    r = run_cli_inprocess(
        "detect", "v4l2:/dev/video0", str(path), "--camera", str(cal), "--outer-diameter", "0.18"
    )
    assert r.returncode == 2 and "must be the only input" in r.stderr
