"""Renderer time per frame (``gcs bench render``): typical simulator scenes through the Caspa
lens, rendered on one core."""

from __future__ import annotations

import math
import time

import numpy as np

from gcs.sim_vehicle.render import (
    PatternPose,
    RenderOptions,
    facing_rotation,
    random_clutter,
    render,
    replace_options,
)
from gcs.sim_vehicle.render.camera_model import CameraModelParams
from gcs.vision.camera import CameraModel
from gcs.vision.pattern import PatternGeometry


def render_times(frames: int = 200, seed: int = 0) -> list[dict]:
    """Time :func:`~gcs.sim_vehicle.render.render` (one core) on typical simulator frames; one
    dict per case with ``min_ms``, ``median_ms`` and ``p99_ms`` (``gcs bench render``)."""
    K = np.array([[424.6, 0.0, 321.3], [0.0, 425.1, 238.9], [0.0, 0.0, 1.0]])
    dist = np.array([-0.301, 0.0987, 0.00041, -0.00027, -0.0142])
    cam640 = CameraModel(640, 480, K, dist, "caspa_640x480")
    K752 = K.copy()
    K752[0, 2] += 56.0
    cam752 = CameraModel(752, 480, K752, dist, "caspa_752x480")
    g = PatternGeometry(0.18)
    rng = np.random.default_rng(seed)
    noisy = RenderOptions(background=110, noise_std=2.0, shot_noise=0.02, blur_sigma=0.6,
                          gradient=0.1)  # fmt: skip
    clutter = replace_options(noisy, clutter=random_clutter(20, 640, 480, rng))
    model = CameraModelParams()
    realistic = model.options(
        RenderOptions(background=110, gradient=0.1), model.steady_exposure(110)
    )

    def poses(n: int, dmin: float, dmax: float) -> list[PatternPose]:
        out = []
        for i in range(n):
            z = dmin + (dmax - dmin) * i / max(n - 1, 1)
            ang = 2 * math.pi * i / n
            t = np.array([0.35 * z * math.cos(ang), 0.25 * z * math.sin(ang), z]) if n > 1 else (
                np.array([0.0, 0.0, z]))  # fmt: skip
            out.append(PatternPose(g, i, facing_rotation(0.3 * i, 0.5, ang), t))
        return out

    cases = [
        ("640x480, 1 pattern at 1 m, clean", cam640, poses(1, 1.0, 1.0), RenderOptions()),
        ("640x480, 5 patterns 1-3 m, clean", cam640, poses(5, 1.0, 3.0), RenderOptions()),
        ("640x480, 5 patterns 1-3 m, noise+blur+gradient", cam640, poses(5, 1.0, 3.0), noisy),
        (
            "640x480, 5 patterns 1-3 m, noisy + 20 clutter shapes",
            cam640,
            poses(5, 1.0, 3.0),
            clutter,
        ),
        ("752x480, 5 patterns 2-5 m, noise+blur+gradient", cam752, poses(5, 2.0, 5.0), noisy),
        (
            "640x480, 10 patterns 1.5-5 m, noise+blur+gradient",
            cam640,
            poses(10, 1.5, 5.0),
            noisy,
        ),
        (
            "640x480, 5 patterns 1-3 m, realistic camera model, 3 px motion",
            cam640,
            poses(5, 1.0, 3.0),
            realistic,
        ),
    ]
    motion = np.tile([3.0, 1.0], (5, 1))  # image motion during the exposure [px]
    results = []
    for name, cam, pats, opts in cases:
        m = motion if opts is realistic else None
        render(cam, pats, opts, rng, motion_px=m)  # warm-up (JIT cache load, maps)
        ts = np.empty(frames)
        for k in range(frames):
            t0 = time.perf_counter()
            render(cam, pats, opts, rng, motion_px=m)
            ts[k] = time.perf_counter() - t0
        results.append(
            {
                "case": name,
                "frames": frames,
                "min_ms": float(ts.min() * 1e3),
                "median_ms": float(np.median(ts) * 1e3),
                "p99_ms": float(np.percentile(ts, 99) * 1e3),
            }
        )
    return results
