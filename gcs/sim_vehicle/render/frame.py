"""Whole frames: the background canvas, the scene ray-cast into it, the sensor effects."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from gcs.sim_vehicle.render.clutter import clutter_array, draw_clutter, random_clutter
from gcs.sim_vehicle.render.effects import finish_frame
from gcs.sim_vehicle.render.lens import UndistortionMap, undistortion_map
from gcs.sim_vehicle.render.objects import scene_arrays, scene_arrays_packed
from gcs.sim_vehicle.render.raycast import render_objects
from gcs.sim_vehicle.render.scene import Box, Clutter, PatternPose, RenderOptions, Sphere
from gcs.vision.camera import CameraModel
from gcs.vision.pattern import WHYCON_INNER_OUTER_RATIO


def background_canvas(camera: CameraModel, options: RenderOptions) -> np.ndarray:
    if options.background_image is not None:
        img = np.asarray(options.background_image, dtype=np.float32)
        if img.shape != (camera.height, camera.width):
            raise ValueError(
                f"background_image is {img.shape[1]}x{img.shape[0]}, camera is "
                f"{camera.width}x{camera.height}"
            )
        return img.copy()
    return np.full((camera.height, camera.width), options.background, dtype=np.float32)


def render(
    camera: CameraModel,
    patterns: Sequence[PatternPose],
    options: RenderOptions = RenderOptions(),
    rng: np.random.Generator | None = None,
    occluders: Sequence[Sphere | Box] = (),
) -> np.ndarray:
    """Render ``patterns`` (and ``occluders``) seen by ``camera`` into an HxW uint8 grey image.

    Poses are in the camera optical frame (x right, y down, z forward) [m].  Nearer surfaces
    hide farther ones (per ray).  ``rng`` drives the noise and random clutter (None: a fresh
    unseeded generator when needed).  Everything is deterministic for a seeded ``rng``.
    """
    umap = undistortion_map(camera)
    canvas = background_canvas(camera, options)
    clutter: Sequence[Clutter]
    if isinstance(options.clutter, int):
        if options.clutter > 0:
            rng = rng if rng is not None else np.random.default_rng()
            ratios = {WHYCON_INNER_OUTER_RATIO} | {p.geometry.ratio for p in patterns}
            clutter = random_clutter(
                options.clutter, camera.width, camera.height, rng, tuple(ratios)
            )
        else:
            clutter = ()
    else:
        clutter = options.clutter
    regions: list[list[int]] = []
    if clutter:
        arr = clutter_array(clutter)
        draw_clutter(canvas, arr)
        for c in clutter:
            e = c.radius_px * 1.42 + 2
            regions.append([int(c.v - e), int(c.v + e) + 2, int(c.u - e), int(c.u + e) + 2])
    arrays = scene_arrays(camera, umap, patterns, occluders, options)
    return _render_scene(camera, umap, canvas, regions, arrays, options, rng)


def _render_scene(
    camera: CameraModel,
    umap: UndistortionMap,
    canvas: np.ndarray,
    regions: list[list[int]],
    arrays: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    options: RenderOptions,
    rng: np.random.Generator | None,
) -> np.ndarray:
    """Ray-cast the scene ``arrays`` (:func:`scene_arrays`) into ``canvas`` and finish the
    frame (``regions``: rects already drawn, e.g. clutter)."""
    objs, codes, rects, full = arrays
    ss = max(1, int(options.supersample))
    render_objects(canvas, umap.xy, umap.jac, rects, objs, codes, full, ss)
    regions.extend(rects.tolist())
    blur_regions = None if options.background_image is not None else regions
    return finish_frame(camera, canvas, options, rng, blur_regions)


def render_packed(
    camera: CameraModel,
    pat_t: np.ndarray,
    pat_R: np.ndarray,
    pat_gp: np.ndarray,
    pat_codes: np.ndarray,
    occ_rows: np.ndarray,
    occ_pts: np.ndarray,
    options: RenderOptions = RenderOptions(),
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """:func:`render` of a scene given as arrays instead of objects (the simulator's camera
    stream builds them for all vehicles at once): pattern centres ``pat_t`` (P, 3) and
    rotations ``pat_R`` (P, 3, 3) in the camera frame, their :func:`geometry_params` rows
    ``pat_gp`` (P, 7) and code words ``pat_codes`` (P,) (0: plain ring), occluder rows
    ``occ_rows`` (Q, NPAR) and box corners ``occ_pts`` (Q, 8, 3) (:func:`sphere_rows`,
    :func:`box_rows`).  The same pixels as :func:`render` of the equivalent objects.  No
    clutter (random clutter takes its ring ratios from the pattern objects: use :func:`render`)."""
    if options.clutter:
        raise ValueError("render_packed draws no clutter: use render()")
    umap = undistortion_map(camera)
    canvas = background_canvas(camera, options)
    regions: list[list[int]] = []
    arrays = scene_arrays_packed(
        camera, umap, pat_t, pat_R, pat_gp, pat_codes, occ_rows, occ_pts, options
    )
    return _render_scene(camera, umap, canvas, regions, arrays, options, rng)
