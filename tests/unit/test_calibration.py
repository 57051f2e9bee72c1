"""Chessboard calibration recovers a known camera from rendered views (gcs.vision.calibration,
`gcs camera calibrate`)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from gcs.cli.main import app
from gcs.errors import DataError, UsageError
from gcs.sim_vehicle.render import RenderOptions, render_chessboard
from gcs.vision.calibration import calibrate_images, parse_board
from gcs.vision.camera import CameraModel

TRUE = CameraModel(
    640,
    480,
    np.array([[430.0, 0.0, 322.5], [0.0, 432.0, 236.0], [0.0, 0.0, 1.0]]),
    np.array([-0.28, 0.09, 0.0008, -0.0005, 0.0]),
    "truth",
)
BOARD, SQ = (9, 6), 0.03


def _views(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    centre_b = np.array([(BOARD[0] - 1) / 2 * SQ, (BOARD[1] - 1) / 2 * SQ, 0.0])
    for i in range(n):
        z = rng.uniform(0.42, 0.6)
        ang = 2 * math.pi * i / n
        c = np.array([0.13 * z * math.cos(ang) * 1.6, 0.1 * z * math.sin(ang) * 1.6, z])
        rv = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3)])
        R = cv2.Rodrigues(rv)[0]
        yield R, c - R @ centre_b


@pytest.fixture(scope="module")
def image_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("calib")
    opts = RenderOptions(background=90, noise_std=1.5, blur_sigma=0.6, supersample=4)
    rng = np.random.default_rng(1)
    for i, (R, t) in enumerate(_views(12)):
        img = render_chessboard(TRUE, BOARD, SQ, R, t, opts, rng)
        cv2.imwrite(str(d / f"view{i:02d}.png"), img)
    cv2.imwrite(str(d / "blank.png"), np.full((480, 640), 128, np.uint8))
    return d


def test_calibration_recovers_known_intrinsics(image_dir):
    res = calibrate_images(sorted(image_dir.glob("*.png")), BOARD, SQ, "cal")
    cam = res.camera
    assert res.rejected == [str(image_dir / "blank.png")]
    assert len(res.per_view_rms_px) >= 10
    assert res.rms_px < 0.1
    assert cam.fx == pytest.approx(430.0, rel=2e-3) and cam.fy == pytest.approx(432.0, rel=2e-3)
    assert cam.K[0, 2] == pytest.approx(322.5, abs=1.5) and cam.K[1, 2] == pytest.approx(
        236.0, abs=1.5
    )
    assert cam.dist[0] == pytest.approx(-0.28, abs=0.02)
    # what matters: the fitted model maps pixels to the same rays as the true one (inside the
    # area the views cover; the corners of the image are extrapolation)
    uv = np.array([[90.0, 70.0], [550.0, 70.0], [320.0, 240.0], [90.0, 410.0], [550.0, 410.0]])
    diff = TRUE.project(np.hstack([cam.undistort_points(uv), np.ones((5, 1))])) - uv
    assert np.abs(diff).max() < 1.0


def test_cli_writes_ros_yaml_and_reports_rms(image_dir, tmp_path):
    out = tmp_path / "cam.yaml"
    res = CliRunner().invoke(
        app,
        ["camera", "calibrate", str(image_dir), "--board", "9x6", "--square", "0.03",
         "--out", str(out), "--json"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    import json

    data = json.loads(res.stdout)
    assert data["rms_px"] < 0.15 and data["rejected"] == [str(image_dir / "blank.png")]
    cam = CameraModel.load(out)
    assert (cam.width, cam.height) == (640, 480) and cam.fx == pytest.approx(430, rel=2e-3)


def test_clear_errors(tmp_path, image_dir):
    bad = tmp_path / "bad.png"
    bad.write_text("not an image")
    with pytest.raises(DataError, match=r"bad\.png: not an image"):
        calibrate_images([bad], BOARD, SQ)
    with pytest.raises(DataError, match="file not found"):
        calibrate_images([tmp_path / "missing.png"], BOARD, SQ)
    with pytest.raises(DataError, match=r"only 1 of 2 images.*no corners in: .*blank.png"):
        calibrate_images([image_dir / "view00.png", image_dir / "blank.png"], BOARD, SQ)
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((100, 100), np.uint8))
    with pytest.raises(DataError, match=r"small\.png: image is 100x100"):
        calibrate_images([image_dir / "view00.png", small], BOARD, SQ)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DataError, match="no images"):
        calibrate_images([empty], BOARD, SQ)
    with pytest.raises(UsageError, match="--board"):
        parse_board("nine")
    assert parse_board("9x6") == (9, 6)
