"""Image-space decoys (:class:`~.scene.Clutter`): random shapes that are not valid patterns,
drawn anti-aliased by analytic coverage."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit

from gcs.sim_vehicle.render.scene import Clutter
from gcs.vision.pattern import WHYCON_INNER_OUTER_RATIO


def random_clutter(
    n: int,
    width: int,
    height: int,
    rng: np.random.Generator,
    avoid_ratios: Sequence[float] = (WHYCON_INNER_OUTER_RATIO,),
    min_radius_px: float = 4.0,
    max_radius_px: float = 40.0,
) -> tuple[Clutter, ...]:
    """``n`` random decoys that are not valid patterns: dark and light discs and ellipses,
    squares, and dark rings with lighter holes whose inner/outer ratio stays >= 0.12 away from
    every ratio in ``avoid_ratios``."""
    out = []
    for i in range(n):
        kind = ("disc", "ring", "square", "ring")[i % 4]
        r = float(rng.uniform(min_radius_px, max_radius_px))
        u = float(rng.uniform(0, width))
        v = float(rng.uniform(0, height))
        level = float(rng.uniform(5, 90) if rng.random() < 0.7 else rng.uniform(150, 250))
        ratio = 0.0
        if kind == "ring":
            for _ in range(100):
                ratio = float(rng.uniform(0.1, 0.9))
                if all(abs(ratio - a) >= 0.12 for a in avoid_ratios):
                    break
            level = float(rng.uniform(5, 70))
        out.append(
            Clutter(
                kind=kind,
                u=u,
                v=v,
                radius_px=r,
                level=level,
                aspect=float(rng.uniform(0.5, 1.0)),
                angle_rad=float(rng.uniform(0, math.pi)),
                inner_ratio=ratio,
                inner_level=float(rng.uniform(150, 250)),
            )
        )
    return tuple(out)


def clutter_array(shapes: Sequence[Clutter]) -> np.ndarray:
    kinds = {"disc": 0, "ring": 1, "square": 2}
    return np.array(
        [
            [
                kinds[c.kind],
                c.u,
                c.v,
                c.radius_px,
                c.aspect,
                c.angle_rad,
                c.level,
                c.inner_ratio,
                c.inner_level,
            ]
            for c in shapes
        ],
        dtype=np.float64,
    ).reshape(-1, 9)


@njit(cache=True, error_model="numpy", fastmath=True)
def draw_clutter(canvas, shapes):
    """Image-space decoys with analytic (distance-based) coverage.

    shapes rows: kind (0 ellipse, 1 ring, 2 square), u, v, a (px), aspect, angle, level,
    inner_ratio, inner_level.
    """
    h, w = canvas.shape
    for i in range(shapes.shape[0]):
        kind = int(shapes[i, 0])
        cu, cv, a = shapes[i, 1], shapes[i, 2], shapes[i, 3]
        asp, ang, lev = shapes[i, 4], shapes[i, 5], shapes[i, 6]
        kin, lin = shapes[i, 7], shapes[i, 8]
        ca, sa = math.cos(ang), math.sin(ang)
        ext = (a * 1.4143 if kind == 2 else a) + 2.0
        v0 = max(0, int(cv - ext))
        v1 = min(h, int(cv + ext) + 2)
        u0 = max(0, int(cu - ext))
        u1 = min(w, int(cu + ext) + 2)
        b = a * asp
        for v in range(v0, v1):
            for u in range(u0, u1):
                dx, dy = u - cu, v - cv
                xr = ca * dx + sa * dy
                yr = -sa * dx + ca * dy
                if kind == 2:
                    d = max(abs(xr), abs(yr)) - a
                    dhole = 1.0
                else:
                    # distance to an ellipse boundary, first-order (exact for circles)
                    q = math.sqrt((xr / a) ** 2 + (yr / b) ** 2) + 1e-12
                    g = math.sqrt((xr / (a * a)) ** 2 + (yr / (b * b)) ** 2) + 1e-12
                    d = (q - 1.0) * q / g
                    if kind == 1 and kin > 0.0:
                        qi = q / kin
                        gi = g / kin
                        dhole = (qi - 1.0) * qi / gi
                    else:
                        dhole = 1.0
                cov = min(max(0.5 - d, 0.0), 1.0)
                if cov <= 0.0:
                    continue
                hole = min(max(0.5 - dhole, 0.0), 1.0)
                val = lev * (1.0 - hole) + lin * hole
                canvas[v, u] = canvas[v, u] * (1.0 - cov) + val * cov
