"""Whole frames: the background canvas, the scene ray-cast into it, the sensor effects."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from gcs.sim_vehicle.render.clutter import clutter_array, draw_clutter, random_clutter
from gcs.sim_vehicle.render.effects import Smear, finish_frame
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
    motion_px: np.ndarray | None = None,
) -> np.ndarray:
    """Render ``patterns`` (and ``occluders``) seen by ``camera`` into an HxW uint8 grey image.

    Poses are in the camera optical frame (x right, y down, z forward) [m].  Nearer surfaces
    hide farther ones (per ray).  ``rng`` drives the noise and random clutter (None: a fresh
    unseeded generator when needed).  Everything is deterministic for a seeded ``rng``.
    ``motion_px`` (P + Q, 2): each pattern's and then each occluder's image motion (du, dv)
    [px] during the exposure, drawn as motion blur (None: a still scene).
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
    return _render_scene(camera, umap, canvas, regions, arrays, options, rng, motion_px)


def _render_scene(
    camera: CameraModel,
    umap: UndistortionMap,
    canvas: np.ndarray,
    regions: list[list[int]],
    arrays: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    options: RenderOptions,
    rng: np.random.Generator | None,
    motion_px: np.ndarray | None,
) -> np.ndarray:
    """Ray-cast the scene ``arrays`` (:func:`scene_arrays`) into ``canvas`` and finish the
    frame (``regions``: rects already drawn, e.g. clutter)."""
    objs, codes, rects, full, kept = arrays
    ss = max(1, int(options.supersample))
    render_objects(canvas, umap.xy, umap.jac, rects, objs, codes, full, ss)
    regions.extend(rects.tolist())
    blur_regions = None if options.background_image is not None else regions
    smears = object_smears(camera, objs, rects, kept, options, motion_px)
    return finish_frame(camera, canvas, options, rng, blur_regions, smears)


def defocus_sigma_px(
    camera: CameraModel, depth_m: np.ndarray, options: RenderOptions
) -> np.ndarray:
    """Thin-lens defocus of objects at ``depth_m`` [m] as a Gaussian sigma [px]: a quarter of
    the blur disc's diameter ``aperture * f_px * |1/z - 1/focus|`` (a uniform disc of diameter
    c has a per-axis standard deviation of c/4)."""
    z = np.maximum(np.asarray(depth_m, dtype=np.float64), 1e-3)
    f_px = max(camera.fx, camera.fy)
    return (
        0.25 * options.aperture_diameter_m * f_px * np.abs(1.0 / z - 1.0 / options.focus_distance_m)
    )


def object_smears(
    camera: CameraModel,
    objs: np.ndarray,
    rects: np.ndarray,
    kept: np.ndarray,
    options: RenderOptions,
    motion_px: np.ndarray | None,
) -> list[Smear]:
    """The :class:`Smear` of every drawn object (defocus from its centre's depth, motion from
    ``motion_px`` at its input index), or none when the scene is still and in focus."""
    defocus = options.aperture_diameter_m > 0 and np.isfinite(options.focus_distance_m)
    if objs.shape[0] == 0 or (not defocus and motion_px is None):
        return []
    depth = objs[:, 3]
    sigma = defocus_sigma_px(camera, depth, options) if defocus else np.zeros(depth.shape[0])
    motion = (
        np.zeros((depth.shape[0], 2))
        if motion_px is None
        else np.asarray(motion_px, dtype=np.float64).reshape(-1, 2)[kept]
    )
    return [
        Smear(tuple(int(x) for x in rects[j]), float(sigma[j]), float(motion[j, 0]),
              float(motion[j, 1]), float(depth[j]))
        for j in range(objs.shape[0])
    ]  # fmt: skip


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
    motion_px: np.ndarray | None = None,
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
    return _render_scene(camera, umap, canvas, regions, arrays, options, rng, motion_px)
