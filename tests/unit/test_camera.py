"""Camera model: file formats, projection against OpenCV, undistortion round trip."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.errors import DataError
from gcs.vision.camera import CameraModel

HIL = Path(__file__).resolve().parents[2] / "hil_configs"
CAM = CameraModel.load(HIL / "cameras" / "caspa_752x480.yaml")


def test_ros_yaml_loads_and_round_trips(tmp_path: Path):
    assert (CAM.width, CAM.height) == (752, 480)
    assert CAM.fx == pytest.approx(424.6) and CAM.dist[0] == pytest.approx(-0.301)
    p = tmp_path / "c.yaml"
    p.write_text(CAM.to_ros_yaml())
    again = CameraModel.load(p)
    np.testing.assert_array_equal(again.K, CAM.K)
    np.testing.assert_array_equal(again.dist, CAM.dist)


def test_opencv_filestorage_yaml(tmp_path: Path):
    p = tmp_path / "cv.yaml"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", CAM.K)
    fs.write("distortion_coefficients", CAM.dist.reshape(1, 5))
    fs.release()
    cam = CameraModel.load(p)
    assert (cam.width, cam.height) == (640, 480)
    np.testing.assert_allclose(cam.K, CAM.K)
    np.testing.assert_allclose(cam.dist, CAM.dist)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("image_width: 10\n", "image_height: missing"),
        (
            "image_width: 10\nimage_height: 10\ncamera_matrix: {data: [1, 2]}\n",
            "camera_matrix.data: expected 9 numbers",
        ),
        (
            "image_width: 10\nimage_height: 10\ncamera_matrix: {data: [1,0,0,0,1,0,0,0,1]}\n"
            "distortion_model: equidistant\n",
            "distortion_model: expected plumb_bob",
        ),
        ("[1, 2", "invalid YAML"),
    ],
)
def test_bad_files_name_file_and_field(tmp_path: Path, text: str, needle: str):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(DataError) as e:
        CameraModel.load(p)
    assert str(e.value).startswith(str(p)) and needle in str(e.value)
    with pytest.raises(DataError, match="file not found"):
        CameraModel.load(tmp_path / "missing.yaml")


points = st.tuples(st.floats(-0.6, 0.6), st.floats(-0.45, 0.45), st.floats(0.3, 8.0)).map(
    lambda p: np.array([p[0] * p[2], p[1] * p[2], p[2]])
)


@settings(max_examples=60, deadline=None)
@given(points)
def test_project_matches_opencv_and_undistort_inverts(p: np.ndarray):
    px = CAM.project(p[None])
    ref, _ = cv2.projectPoints(p[None], np.zeros(3), np.zeros(3), CAM.K, CAM.dist)
    np.testing.assert_allclose(px, ref.reshape(-1, 2), atol=1e-9)
    xy = CAM.undistort_points(px)
    np.testing.assert_allclose(xy[0], p[:2] / p[2], atol=1e-7)
    ray = CAM.pixel_rays(px)[0]
    np.testing.assert_allclose(ray, p / np.linalg.norm(p), atol=1e-7)


def test_points_behind_camera_are_nan_and_fov():
    assert np.isnan(CAM.project(np.array([[0.0, 0.0, -1.0]]))).all()
    ideal = CameraModel.ideal(640, 480, np.radians(90))
    assert np.degrees(ideal.hfov_rad) == pytest.approx(90.0, abs=1e-6)
    half = ideal.scaled(320, 240)
    assert half.fx == pytest.approx(ideal.fx / 2)
    # the same 3D point lands on the same relative image position
    p = np.array([[0.3, -0.2, 2.0]])
    np.testing.assert_allclose((ideal.project(p) + 0.5) / 2, half.project(p) + 0.5, atol=1e-9)


def test_calibration_that_folds_inside_the_image_is_refused(tmp_path: Path):
    folding = CameraModel(752, 480, CAM.K, np.array([-0.301, 0.0987, 0.0, 0.0, -0.0142]))
    p = tmp_path / "fold.yaml"
    p.write_text(folding.to_ros_yaml())
    with pytest.raises(DataError, match="folds inside the image"):
        CameraModel.load(p)
