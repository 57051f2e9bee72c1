"""Golden frames of the renderer: a fixed set of scenes (every code path: clean, noisy, blurred,
gradient/vignetting, clutter, occluders, background image, distant patterns, a pattern's back,
the packed-array entry point, the chessboard, the undistortion map) hashed and compared with
pinned SHA-256 prefixes, so a refactor that changes one pixel fails.

The compiled kernels use fast-math and OpenCV dispatches on CPU features, so the pins hold for
the platform they were taken on (``PINNED_ON``); elsewhere the test is skipped.  To re-pin after
an intended change of the pixels: ``.venv/bin/python tests/unit/test_render_golden.py``.
"""

from __future__ import annotations

import hashlib
import json
import math

import cv2
import llvmlite.binding as llvm
import numba
import numpy as np
import pytest

from gcs.sim_vehicle.render import (
    Box,
    PatternPose,
    RenderOptions,
    Sphere,
    box_rows,
    facing_rotation,
    geometry_params_of,
    random_clutter,
    render,
    render_chessboard,
    render_packed,
    sphere_rows,
    undistortion_map,
)
from gcs.vision.camera import CameraModel
from gcs.vision.pattern import PatternGeometry, code_word

PINNED_ON = ("znver3", "0.68.1", "5.1.0")
"""(LLVM host CPU, numba version, OpenCV version) of the pins."""

PINNED = {
    "clean1": "45295908a85475ae",
    "noisy5": "3f8d4275e7a52db7",
    "clutter": "54d3b8d11770d06b",
    "clutter_explicit": "e21a9902636e4787",
    "occ": "7f786f308b9aa9e4",
    "bgimg": "6bdaa00928aa4442",
    "far": "137dc23b6dea6557",
    "cam752": "3b30441cddf94e4a",
    "back": "43005711e0c9d679",
    "packed": "04e40f77d7bd016a",
    "packed_clean": "5f90afce864e103f",
    "board": "454cbaab932aca74",
    "umap": "50bfc968d0c5b83f",
}

K = np.array([[424.6, 0.0, 321.3], [0.0, 425.1, 238.9], [0.0, 0.0, 1.0]])
DIST = np.array([-0.301, 0.0987, 0.00041, -0.00027, -0.0142])
G = PatternGeometry(0.18)


def _poses(n: int, a: float, b: float) -> list[PatternPose]:
    out = []
    for i in range(n):
        z = a + (b - a) * i / max(n - 1, 1)
        ang = 2 * math.pi * i / n
        t = (
            np.array([0.35 * z * math.cos(ang), 0.25 * z * math.sin(ang), z])
            if n > 1
            else np.array([0.0, 0.0, z])
        )
        out.append(PatternPose(G, i if i % 3 else None, facing_rotation(0.3 * i, 0.5, ang), t))
    return out


def _frames() -> dict[str, np.ndarray]:
    cam = CameraModel(640, 480, K, DIST, "c")
    k2 = K.copy()
    k2[0, 2] += 56
    cam752 = CameraModel(752, 480, k2, DIST, "d")
    rng = np.random.default_rng
    noisy = RenderOptions(
        background=110, noise_std=2.0, shot_noise=0.02, blur_sigma=0.6, gradient=0.1
    )
    out = {
        "clean1": render(cam, _poses(1, 1, 1)),
        "noisy5": render(cam, _poses(5, 1, 3), noisy, rng(1)),
        "clutter": render(cam, _poses(5, 1, 3), RenderOptions(clutter=20, noise_std=3), rng(2)),
    }
    cl = random_clutter(12, 640, 480, rng(3))
    out["clutter_explicit"] = render(
        cam, _poses(3, 1, 2), RenderOptions(clutter=cl, blur_sigma=1.0)
    )
    occ = [
        Sphere((0.05, 0.0, 0.8), 0.05),
        Box((-0.2, 0.1, 1.2), (0.1, 0.02, 0.05), facing_rotation(0.2, 0.3, 0.1)),
    ]
    out["occ"] = render(cam, _poses(5, 1, 3), RenderOptions(noise_std=1.5), rng(4), occluders=occ)
    bg = rng(5).uniform(50, 200, (480, 640))
    opts = RenderOptions(background_image=bg, vignetting=0.3, shot_noise=0.05, blur_sigma=0.8)
    out["bgimg"] = render(cam, _poses(4, 1, 4), opts, rng(6))
    opts = RenderOptions(noise_std=2, gradient=0.2, gradient_angle_rad=0.7)
    out["far"] = render(cam, _poses(10, 4, 9), opts, rng(7))
    out["cam752"] = render(cam752, _poses(5, 2, 5), noisy, rng(8))
    back = PatternPose(G, 5, facing_rotation(0, 2.6, 0.3), np.array([0, 0, 1.5]))
    out["back"] = render(cam, [back])
    pats = _poses(4, 1, 3)
    pt = np.array([p.t for p in pats])
    pR = np.array([p.R for p in pats])
    gp = np.array([geometry_params_of(p.geometry) for p in pats])
    codes = np.array(
        [0 if p.pattern_id is None else code_word(p.pattern_id) for p in pats], np.int64
    )
    srows = sphere_rows(np.array([[0.1, 0.0, 0.9], [-0.3, 0.1, 1.5]]), 0.06)
    brows, bpts = box_rows(
        np.array([[0.0, 0.2, 1.1]]), facing_rotation(0.1, 0.2, 0.3), np.array([[0.1, 0.03, 0.05]])
    )
    rows = np.concatenate([srows, brows])
    pts = np.concatenate([np.zeros((2, 8, 3)), bpts])
    opts = RenderOptions(background=90, noise_std=2.5)
    out["packed"] = render_packed(cam, pt, pR, gp, codes, rows, pts, opts, rng(9))
    opts = RenderOptions(supersample=3)
    out["packed_clean"] = render_packed(cam, pt, pR, gp, codes, rows, pts, opts)
    out["board"] = render_chessboard(
        cam, (9, 6), 0.03, facing_rotation(0.1, 0.3, 0.5), np.array([-0.12, -0.08, 0.6]),
        RenderOptions(noise_std=1), rng(10),
    )  # fmt: skip
    um = undistortion_map(cam)
    out["umap"] = np.concatenate([um.xy.ravel(), um.jac.ravel()])
    return out


def _digest(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()[:16]


def _platform() -> tuple[str, str, str]:
    return (llvm.get_host_cpu_name(), numba.__version__, cv2.__version__)


@pytest.mark.skipif(_platform() != PINNED_ON, reason=f"pins taken on {PINNED_ON}")
def test_rendered_frames_match_the_pinned_hashes():
    got = {name: _digest(img) for name, img in _frames().items()}
    assert got == PINNED


if __name__ == "__main__":
    print(_platform())
    print(json.dumps({name: _digest(img) for name, img in _frames().items()}, indent=4))
