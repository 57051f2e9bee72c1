"""``gcs detect`` end to end (subprocess): JSON lines, folders, videos, annotate, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from gcs.sim_vehicle.render import PatternPose, RenderOptions, facing_rotation, render
from gcs.vision.camera import CameraModel
from gcs.vision.pattern import PatternGeometry

ROOT = Path(__file__).resolve().parents[2]
CAMERA = ROOT / "hil_configs" / "cameras" / "caspa_640x480.yaml"
GEO = PatternGeometry(0.18)
KEYS = {"source", "frame", "elapsed_ms", "detections"}
DKEYS = {"id", "position", "normal", "pixel", "axes", "roundness", "quality"}


def _gcs(*args, timeout=60):
    exe = Path(sys.executable).with_name("gcs")
    return subprocess.run(
        [str(exe), *map(str, args)], capture_output=True, text=True, timeout=timeout, cwd=ROOT
    )


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    d = tmp_path_factory.mktemp("frames")
    cam = CameraModel.load(CAMERA)
    ts = []
    for k in range(4):
        t = np.array([-0.3 + 0.2 * k, 0.1, 2.0])
        img = render(
            cam,
            [PatternPose(GEO, 6, facing_rotation(0.3 * k, 0.3, 1.0), t)],
            RenderOptions(background=150.0, noise_std=3.0, blur_sigma=0.6),
            rng=np.random.default_rng(k),
        )
        cv2.imwrite(str(d / f"f{k}.png"), img)
        ts.append(t)
    return d, ts


def test_json_lines_on_a_folder(frames):
    d, ts = frames
    r = _gcs("detect", d, "--camera", CAMERA, "--outer-diameter", 0.18, "--json")
    assert r.returncode == 0, r.stderr
    lines = [json.loads(x) for x in r.stdout.splitlines()]
    assert len(lines) == 4
    for k, obj in enumerate(lines):
        assert set(obj) == KEYS
        assert obj["source"].endswith(f"f{k}.png") and obj["frame"] == 0
        assert obj["elapsed_ms"] >= 0
        (det,) = obj["detections"]
        assert set(det) == DKEYS
        assert det["id"] == 6
        assert np.linalg.norm(np.array(det["position"]) - ts[k]) < 0.01
        assert det["normal"][2] < 0


def test_bad_inputs_named_and_tracker_recovers(frames, tmp_path):
    d, _ = frames
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"this is not a png")
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.full((240, 320), 128, np.uint8))
    empty = tmp_path / "empty"
    empty.mkdir()
    missing = tmp_path / "missing.png"
    r = _gcs(
        "detect",
        d / "f0.png",
        bad,
        small,
        empty,
        missing,
        d / "f1.png",
        "--camera",
        CAMERA,
        "--outer-diameter",
        0.18,
        "--json",
    )
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    err = r.stderr
    assert f"{bad}: not an image" in err
    assert f"{small}: image is 320x240" in err and "640x480" in err
    assert f"{empty}: folder contains no images" in err
    assert f"{missing}: file not found" in err
    lines = [json.loads(x) for x in r.stdout.splitlines()]
    assert [Path(x["source"]).name for x in lines] == ["f0.png", "f1.png"]
    assert all(len(x["detections"]) == 1 for x in lines)


def test_video_sequence_and_annotate(frames, tmp_path):
    d, _ = frames
    video = tmp_path / "seq.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (640, 480), False)
    if not w.isOpened():
        pytest.skip("no MJPG video writer in this OpenCV build")
    for k in range(4):
        w.write(cv2.imread(str(d / f"f{k}.png"), cv2.IMREAD_GRAYSCALE))
    w.release()
    ann = tmp_path / "ann"
    r = _gcs(
        "detect", video, "--camera", CAMERA, "--outer-diameter", 0.18, "--json", "--annotate", ann
    )
    assert r.returncode == 0, r.stderr
    lines = [json.loads(x) for x in r.stdout.splitlines()]
    assert [x["frame"] for x in lines] == [0, 1, 2, 3]
    assert all(len(x["detections"]) == 1 for x in lines)
    pngs = sorted(ann.glob("*.png"))
    assert len(pngs) == 4
    assert cv2.imread(str(pngs[0])).shape == (480, 640, 3)


def test_human_output_and_bad_camera(frames, tmp_path):
    d, _ = frames
    r = _gcs("detect", d / "f2.png", "--camera", CAMERA, "--outer-diameter", 0.18)
    assert r.returncode == 0 and "id 6 at" in r.stdout
    cam = tmp_path / "cam.yaml"
    cam.write_text("image_width: [oops\n")
    r = _gcs("detect", d / "f2.png", "--camera", cam, "--outer-diameter", 0.18)
    assert r.returncode == 2 and str(cam) in r.stderr and "Traceback" not in r.stderr
