"""Chessboard camera calibration with OpenCV.

Board: ``board = (columns, rows)`` *inner* corners (OpenCV's ``patternSize``; "9x6" is the usual
A4 board of 10 x 7 squares), ``square_m`` the side of one square [m].  Corners are found with
``cv2.findChessboardCornersSB`` (sector-based) or, when that fails, the classic
``findChessboardCorners``, then refined with ``cornerSubPix``.  The model is the 5-coefficient plumb_bob; by
default k3 is fixed at 0 (as the ROS camera calibrator does: with few views k3 mostly fits
noise) and estimated with ``fix_k3=False``.  The reprojection error reported is the RMS over all
corners of all used views [px], and per view.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from gcs.errors import DataError, UsageError
from gcs.vision.camera import CameraModel

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp")
MIN_VIEWS = 4
"""Fewest views with a found board for a calibration (10-20 are recommended)."""


@dataclass(frozen=True)
class CalibrationResult:
    """camera: the fitted model; rms_px: reprojection RMS over all corners [px];
    per_view_rms_px: {image: RMS of that view [px]}; rejected: images in which the board was
    not found."""

    camera: CameraModel
    rms_px: float
    per_view_rms_px: dict[str, float]
    rejected: list[str] = field(default_factory=list)
    board: tuple[int, int] = (9, 6)
    square_m: float = 0.0


def parse_board(text: str) -> tuple[int, int]:
    """``"9x6"`` -> (9, 6) inner corners; UsageError naming the option otherwise."""
    parts = text.lower().replace("*", "x").split("x")
    try:
        cols, rows = (int(p) for p in parts)
    except ValueError:
        raise UsageError(
            f"--board: expected COLSxROWS inner corners like 9x6, got {text!r}"
        ) from None
    if cols < 2 or rows < 2:
        raise UsageError(f"--board: need at least 2x2 inner corners, got {text!r}")
    return cols, rows


def expand_images(paths: Sequence[str | Path]) -> list[Path]:
    """Files as given; folders expanded to their image files (sorted)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES)
            if not found:
                raise DataError(f"{p}: folder contains no images")
            out.extend(found)
        else:
            out.append(p)
    return out


def read_gray(path: Path) -> np.ndarray:
    """Read an image as 8-bit grey; DataError naming the file if it cannot be read."""
    from gcs.vision.frames import decode_image

    return decode_image(path, cv2.IMREAD_GRAYSCALE)


def board_points(board: tuple[int, int], square_m: float) -> np.ndarray:
    """Object points (cols*rows, 3) [m] in OpenCV order: row by row, x along a row."""
    cols, rows = board
    g = np.zeros((rows * cols, 3), np.float32)
    g[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    return g


def find_corners(gray: np.ndarray, board: tuple[int, int]) -> np.ndarray | None:
    """Sub-pixel inner corners (N, 2) [px] of ``board`` in ``gray``, or None if not found.

    Found by ``findChessboardCornersSB`` (or the classic detector) and refined with
    ``cornerSubPix`` (half window ~ a quarter square; on rendered boards this halves the
    corner error of SB alone, ~0.05 px instead of ~0.1 px, and the focal-length error with it).
    """
    flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    ok, corners = cv2.findChessboardCornersSB(gray, board, flags=flags)
    if not ok:
        ok, corners = cv2.findChessboardCorners(
            gray, board, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        if not ok:
            return None
    corners = np.ascontiguousarray(corners.reshape(-1, 1, 2), dtype=np.float32)
    c = corners.reshape(-1, 2)
    cols = board[0]
    d = float(np.linalg.norm(c[1:cols] - c[: cols - 1], axis=1).min())
    half = int(max(2, min(11, d / 4)))
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
    c = cv2.cornerSubPix(gray, corners, (half, half), (-1, -1), crit)
    return c.reshape(-1, 2).astype(np.float64)


def calibrate_views(
    views: dict[str, np.ndarray],
    image_size: tuple[int, int],
    board: tuple[int, int],
    square_m: float,
    name: str = "camera",
    fix_k3: bool = True,
    rejected: Sequence[str] = (),
) -> CalibrationResult:
    """Calibrate from detected corners: ``views`` {image name: (N, 2) corners [px]},
    ``image_size`` (width, height) [px]."""
    if not square_m > 0:
        raise UsageError(f"--square: must be > 0 m, got {square_m}")
    if len(views) < MIN_VIEWS:
        total = len(views) + len(rejected)
        msg = (
            f"the {board[0]}x{board[1]} board was found in only {len(views)} of {total} images; "
            f"need at least {MIN_VIEWS} (10-20 recommended)"
        )
        if rejected:
            msg += "; no corners in: " + ", ".join(rejected)
        raise DataError(msg)
    obj = board_points(board, square_m)
    names = list(views)
    img_pts = [views[n].reshape(-1, 1, 2).astype(np.float32) for n in names]
    obj_pts = [obj.reshape(-1, 1, 3)] * len(names)
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(
        obj_pts, img_pts, image_size, None, None, flags=flags, criteria=crit
    )
    dist = np.asarray(dist, dtype=np.float64).ravel()[:5]
    cam = CameraModel(int(image_size[0]), int(image_size[1]), K, dist, name)
    per_view: dict[str, float] = {}
    for n, ip, rv, tv in zip(names, img_pts, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(obj, rv, tv, K, dist)
        e = proj.reshape(-1, 2) - ip.reshape(-1, 2)
        per_view[n] = float(math.sqrt((e**2).sum(axis=1).mean()))
    return CalibrationResult(cam, float(rms), per_view, list(rejected), board, square_m)


def calibrate_images(
    paths: Sequence[str | Path],
    board: tuple[int, int],
    square_m: float,
    name: str = "camera",
    fix_k3: bool = True,
) -> CalibrationResult:
    """Find the board in every image and calibrate (errors name the offending files)."""
    files = expand_images(paths)
    if not files:
        raise UsageError("no images given")
    views: dict[str, np.ndarray] = {}
    rejected: list[str] = []
    size: tuple[int, int] | None = None
    first = ""
    for f in files:
        gray = read_gray(f)
        wh = (gray.shape[1], gray.shape[0])
        if size is None:
            size, first = wh, str(f)
        elif wh != size:
            raise DataError(
                f"{f}: image is {wh[0]}x{wh[1]}, but {first} is {size[0]}x{size[1]}; "
                "all calibration images must have the same size"
            )
        corners = find_corners(gray, board)
        if corners is None:
            rejected.append(str(f))
        else:
            views[str(f)] = corners
    assert size is not None
    return calibrate_views(views, size, board, square_m, name, fix_k3, rejected)
