"""Pinhole camera with the 5-coefficient plumb_bob distortion (ROS camera_info / OpenCV).

Frames: camera optical frame (x right, y down, z forward) in metres; image pixels (u right,
v down) with the centre of the top-left pixel at (0, 0), as OpenCV uses them.

Files read: ROS ``camera_info`` YAML (``image_width``, ``image_height``, ``camera_matrix``,
``distortion_model: plumb_bob``, ``distortion_coefficients`` k1 k2 p1 p2 k3) and OpenCV
FileStorage YAML (``camera_matrix``/``distortion_coefficients`` as ``!!opencv-matrix``, with
``image_width``/``image_height``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from gcs.errors import DataError

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)


MAX_IMAGE_SIDE = 16384
"""Largest image width or height a calibration may give [px]."""
MAX_RADIAL = 1000.0
"""Largest |k1|, |k2|, |k3| accepted (fits of real lenses stay within a few units)."""
MAX_TANGENTIAL = 1.0
"""Largest |p1|, |p2| accepted (real lenses: below 0.01)."""


def _check_intrinsics(K: np.ndarray, dist: np.ndarray, width: int, height: int) -> None:
    """ValueError naming the field when K or the distortion is not a plausible camera.

    Focal lengths: a horizontal/vertical field of view between 0.5 deg and 179 deg (f between
    size / (2 tan 89.5 deg) and size / (2 tan 0.25 deg)); principal point within half an image
    of the image; K's last row (0, 0, 1); radial |k| <= MAX_RADIAL, tangential |p| <=
    MAX_TANGENTIAL; every number finite."""
    if not np.all(np.isfinite(K)):
        raise ValueError("camera_matrix: every entry must be finite")
    if not np.all(np.isfinite(dist)):
        raise ValueError("distortion_coefficients: every entry must be finite")
    if not np.allclose(K[2], (0.0, 0.0, 1.0)):
        raise ValueError(f"camera_matrix: last row must be 0 0 1, got {K[2].tolist()}")
    for name, f, size in (("fx", K[0, 0], width), ("fy", K[1, 1], height)):
        lo, hi = size / (2 * np.tan(np.radians(89.5))), size / (2 * np.tan(np.radians(0.25)))
        if not lo <= f <= hi:
            raise ValueError(
                f"camera_matrix: {name} = {f:g} px is implausible for a {size} px image "
                f"(field of view 0.5..179 deg: {lo:.3g}..{hi:.4g} px)"
            )
    for name, c, size in (("cx", K[0, 2], width), ("cy", K[1, 2], height)):
        if not -0.5 * size <= c <= 1.5 * size:
            raise ValueError(f"camera_matrix: {name} = {c:g} px is far outside the image")
    k = dist[[0, 1, 4]]
    p = dist[[2, 3]]
    if np.any(np.abs(k) > MAX_RADIAL) or np.any(np.abs(p) > MAX_TANGENTIAL):
        raise ValueError(
            f"distortion_coefficients: {dist.tolist()} out of range "
            f"(|k1|, |k2|, |k3| <= {MAX_RADIAL:g}, |p1|, |p2| <= {MAX_TANGENTIAL:g})"
        )


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics K (3x3, px), distortion (k1, k2, p1, p2, k3) and image size (px)."""

    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray
    name: str = "camera"

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        d = np.zeros(5)
        dd = np.asarray(self.dist, dtype=np.float64).ravel()
        if dd.size not in (0, 4, 5):
            raise ValueError(f"plumb_bob needs 4 or 5 distortion coefficients, got {dd.size}")
        d[: dd.size] = dd
        if not (0 < self.width <= MAX_IMAGE_SIDE and 0 < self.height <= MAX_IMAGE_SIDE):
            raise ValueError(
                f"image_width/image_height: {self.width}x{self.height} px is not a camera image "
                f"(1..{MAX_IMAGE_SIDE} px each)"
            )
        _check_intrinsics(K, d, self.width, self.height)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", d)

    # --- construction -------------------------------------------------------------------
    @classmethod
    def ideal(
        cls, width: int, height: int, hfov_rad: float, dist: tuple[float, ...] = ()
    ) -> CameraModel:
        """A camera with square pixels, centred principal point and horizontal FOV ``hfov_rad``."""
        f = 0.5 * width / np.tan(0.5 * hfov_rad)
        K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
        return cls(width, height, K, np.array(dist, dtype=float))

    @classmethod
    def load(cls, path: str | Path) -> CameraModel:
        """Load a ROS camera_info YAML or an OpenCV FileStorage YAML; DataError names the file."""
        from gcs.inputs import parse_yaml, read_text

        path = Path(path)
        text = read_text(path, "camera")  # bounded, regular file: InputError names the file
        try:
            if text.lstrip().startswith("%YAML") or "!!opencv-matrix" in text:
                cam = cls._load_opencv(path)
            else:
                cam = cls._from_ros_dict(parse_yaml(text, path), str(path))
            cam.check_invertible(str(path))
            return cam
        except DataError:
            raise
        except (yaml.YAMLError, KeyError, TypeError, ValueError, cv2.error) as e:
            raise DataError(f"{path}: not a valid camera calibration: {e}") from e

    @classmethod
    def _from_ros_dict(cls, data: object, where: str) -> CameraModel:
        if not isinstance(data, dict):
            raise DataError(f"{where}: camera calibration must be a YAML mapping")
        for key in ("image_width", "image_height", "camera_matrix"):
            if key not in data:
                raise DataError(f"{where}: {key}: missing")
        model = data.get("distortion_model", "plumb_bob")
        if model not in ("plumb_bob", "rational_polynomial") and model:
            raise DataError(f"{where}: distortion_model: expected plumb_bob, got {model!r}")
        K = np.array(data["camera_matrix"]["data"], dtype=float)
        if K.size != 9:
            raise DataError(f"{where}: camera_matrix.data: expected 9 numbers, got {K.size}")
        dist = np.array((data.get("distortion_coefficients") or {"data": []})["data"], dtype=float)
        if dist.size not in (0, 4, 5):
            raise DataError(
                f"{where}: distortion_coefficients.data: expected 5 numbers (k1 k2 p1 p2 k3), "
                f"got {dist.size}"
            )
        return cls(
            int(data["image_width"]),
            int(data["image_height"]),
            K.reshape(3, 3),
            dist,
            str(data.get("camera_name", "camera")),
        )

    @classmethod
    def _load_opencv(cls, path: Path) -> CameraModel:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        try:
            K = fs.getNode("camera_matrix").mat()
            d = fs.getNode("distortion_coefficients").mat()
            w = fs.getNode("image_width").real()
            h = fs.getNode("image_height").real()
        finally:
            fs.release()
        if K is None:
            raise DataError(f"{path}: camera_matrix: missing")
        if not w or not h:
            raise DataError(f"{path}: image_width/image_height: missing")
        return cls(int(w), int(h), K, np.zeros(5) if d is None else d, path.stem)

    def check_invertible(self, where: str = "camera") -> None:
        """Raise DataError when the distortion polynomial folds inside the image.

        A calibration whose radial polynomial turns back before the image corners (typical of
        a fit with a large negative k3) maps no ray to the outer pixels; undistorting them then
        gives nonsense.  The check undistorts the border pixels and distorts them back.
        """
        w, h = self.width - 1, self.height - 1
        t = np.linspace(0.0, 1.0, 9)
        zero, one = 0 * t, 0 * t + 1
        u = np.concatenate([t * w, t * w, zero, one * w])
        v = np.concatenate([zero, one * h, t * h, t * h])
        border = np.stack([u, v], 1)
        back = self.normalized_to_pixels(self.undistort_points(border))
        err = float(np.nanmax(np.linalg.norm(back - border, axis=1)))
        if not err < 0.5:
            raise DataError(
                f"{where}: distortion_coefficients: the plumb_bob polynomial folds inside the "
                f"image (border pixels are {err:.1f} px off after undistort/distort); "
                "recalibrate (e.g. with k3 fixed at 0)"
            )

    def to_ros_yaml(self) -> str:
        """ROS camera_info YAML text (rectification identity, projection = K)."""
        P = np.hstack([self.K, np.zeros((3, 1))])
        data = {
            "image_width": self.width,
            "image_height": self.height,
            "camera_name": self.name,
            "camera_matrix": {"rows": 3, "cols": 3, "data": [float(x) for x in self.K.ravel()]},
            "distortion_model": "plumb_bob",
            "distortion_coefficients": {
                "rows": 1,
                "cols": 5,
                "data": [float(x) for x in self.dist],
            },
            "rectification_matrix": {
                "rows": 3,
                "cols": 3,
                "data": [float(x) for x in np.eye(3).ravel()],
            },
            "projection_matrix": {"rows": 3, "cols": 4, "data": [float(x) for x in P.ravel()]},
        }
        return yaml.safe_dump(data, sort_keys=False, default_flow_style=None)

    def scaled(self, width: int, height: int) -> CameraModel:
        """The same lens at another sensor resolution (binning/cropping-free scaling)."""
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0, :] *= sx
        K[1, :] *= sy
        K[0, 2] = (self.K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (self.K[1, 2] + 0.5) * sy - 0.5
        return CameraModel(width, height, K, self.dist.copy(), self.name)

    # --- geometry -------------------------------------------------------------------------
    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def hfov_rad(self) -> float:
        """Horizontal field of view of the undistorted pinhole [rad]."""
        cx = self.K[0, 2]
        return float(np.arctan((cx + 0.5) / self.fx) + np.arctan((self.width - cx - 0.5) / self.fx))

    @property
    def vfov_rad(self) -> float:
        cy = self.K[1, 2]
        return float(
            np.arctan((cy + 0.5) / self.fy) + np.arctan((self.height - cy - 0.5) / self.fy)
        )

    def distort_normalized(self, xy: np.ndarray) -> np.ndarray:
        """Apply plumb_bob to normalized coordinates (N,2) -> distorted normalized (N,2)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        k1, k2, p1, p2, k3 = self.dist
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([xd, yd], axis=1)

    def normalized_to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """Normalized undistorted coordinates (N,2) -> distorted pixels (N,2)."""
        d = self.distort_normalized(xy)
        u = self.K[0, 0] * d[:, 0] + self.K[0, 1] * d[:, 1] + self.K[0, 2]
        v = self.K[1, 1] * d[:, 1] + self.K[1, 2]
        return np.stack([u, v], axis=1)

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """3D points in the camera optical frame (N,3) [m] -> distorted pixels (N,2) [px].

        Points must be in front of the camera (z > 0); others give NaN.
        """
        p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = p[:, :2] / z[:, None]
        xy[z <= 0] = np.nan
        return self.normalized_to_pixels(xy)

    def undistort_points(self, pixels: np.ndarray) -> np.ndarray:
        """Distorted pixels (N,2) -> normalized undistorted coordinates (N,2) (iterative)."""
        px = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        if px.shape[0] == 0:
            return np.zeros((0, 2))
        out = cv2.undistortPoints(px, self.K, self.dist, None, None, criteria=_UNDISTORT_CRITERIA)
        return out.reshape(-1, 2)

    def pixel_rays(self, pixels: np.ndarray) -> np.ndarray:
        """Distorted pixels (N,2) -> unit ray directions in the camera optical frame (N,3)."""
        xy = self.undistort_points(pixels)
        rays = np.hstack([xy, np.ones((xy.shape[0], 1))])
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)
