"""A calibration chessboard rendered through the full camera model (camera calibration tests)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from gcs.sim_vehicle.render.effects import finish_frame
from gcs.sim_vehicle.render.frame import background_canvas
from gcs.sim_vehicle.render.lens import normalized_bbox, undistortion_map
from gcs.sim_vehicle.render.scene import RenderOptions
from gcs.vision.camera import CameraModel


@njit(cache=True, error_model="numpy", fastmath=True)
def _render_board(canvas, xy, jac, rect, R, t, square, cols, rows, border, white, black, ss):
    """Chessboard (cols x rows inner corners, squares of ``square`` m, ``border`` squares of
    white margin) with full supersampling inside ``rect``.  Board frame: origin at the first
    inner corner, x along the columns, y along the rows, z = R[:, 2]."""
    nx, ny, nz = R[0, 2], R[1, 2], R[2, 2]
    nt = nx * t[0] + ny * t[1] + nz * t[2]
    inv = 1.0 / ss
    xmin = -(1.0 + border) * square
    xmax = (cols + border) * square
    ymin = -(1.0 + border) * square
    ymax = (rows + border) * square
    for v in range(rect[0], rect[1]):
        for u in range(rect[2], rect[3]):
            if xy[v, u, 0] > 1e5:
                continue
            acc = 0.0
            bg = canvas[v, u]
            for a in range(ss):
                dv = (a + 0.5) * inv - 0.5
                for b in range(ss):
                    du = (b + 0.5) * inv - 0.5
                    x = xy[v, u, 0] + jac[v, u, 0] * du + jac[v, u, 1] * dv
                    y = xy[v, u, 1] + jac[v, u, 2] * du + jac[v, u, 3] * dv
                    nd = nx * x + ny * y + nz
                    val = bg
                    if abs(nd) > 1e-12:
                        s = nt / nd
                        if s > 0:
                            qx, qy, qz = s * x - t[0], s * y - t[1], s - t[2]
                            px = R[0, 0] * qx + R[1, 0] * qy + R[2, 0] * qz
                            py = R[0, 1] * qx + R[1, 1] * qy + R[2, 1] * qz
                            if xmin <= px < xmax and ymin <= py < ymax:
                                i = math.floor(px / square)
                                j = math.floor(py / square)
                                inside = -1 <= i < cols and -1 <= j < rows
                                val = black if inside and (i + j) % 2 == 0 else white
                    acc += val
            canvas[v, u] = acc * inv * inv


def render_chessboard(
    camera: CameraModel,
    board: tuple[int, int],
    square_m: float,
    R: np.ndarray,
    t: np.ndarray,
    options: RenderOptions = RenderOptions(),
    rng: np.random.Generator | None = None,
    border_squares: float = 1.0,
) -> np.ndarray:
    """Render a chessboard with ``board`` = (columns, rows) inner corners and ``square_m`` [m]
    squares, fully supersampled, through ``camera``.

    Board frame: origin at the first inner corner (OpenCV's object point 0), x along a row of
    corners, y to the next row, z = R[:, 2]; ``R``, ``t`` map it to the camera optical frame.
    The board has ``border_squares`` of white margin around the (cols+1) x (rows+1) squares.
    """
    cols, rows = int(board[0]), int(board[1])
    R = np.asarray(R, dtype=np.float64).reshape(3, 3)
    t = np.asarray(t, dtype=np.float64).reshape(3)
    umap = undistortion_map(camera)
    canvas = background_canvas(camera, options)
    b = border_squares
    corners_b = (
        np.array([[x, y, 0.0] for x in (-(1 + b), cols + b) for y in (-(1 + b), rows + b)])
        * square_m
    )
    rect = normalized_bbox(camera, umap, corners_b @ R.T + t)
    if rect is not None:
        _render_board(
            canvas, umap.xy, umap.jac, np.array(rect, dtype=np.int64), R, t, float(square_m),
            cols, rows, float(b), float(options.white), float(options.black),
            max(1, int(options.supersample)),
        )  # fmt: skip
    return finish_frame(camera, canvas, options, rng, None)
