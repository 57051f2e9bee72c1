"""Camera image renderer: ring patterns (with IDs), occluders, clutter and sensor effects.

Ground truth for the detector tests, the vision benchmark, Table 1 and the simulator's camera
stream.  Accurate rather than pretty: every pattern boundary is the projection of a circle
through the *full* camera model, distortion included, computed per pixel by ray casting, never a
warped sprite.

One module per concern, each importing only the ones before it:

* :mod:`.scene` — what is in front of the camera (patterns, occluders, decoys) and the
  :class:`RenderOptions` of a frame;
* :mod:`.lens` — per-pixel rays of a camera (:func:`undistortion_map`) and pixel boxes of 3D
  hulls;
* :mod:`.objects` — a scene as the ray caster's object rows (also from arrays, for the
  simulator's camera stream), and its culling test;
* :mod:`.raycast` — the compiled ray caster (nearest hit, supersampled boundaries);
* :mod:`.clutter` — image-space decoys;
* :mod:`.effects` — blur, illumination, noise and quantisation;
* :mod:`.frame` — :func:`render` and :func:`render_packed`: the above in order;
* :mod:`.board` — a calibration chessboard.

Performance figures: ``gcs bench render`` (:mod:`gcs.bench.render`).
"""

from gcs.sim_vehicle.render.board import render_chessboard
from gcs.sim_vehicle.render.clutter import random_clutter
from gcs.sim_vehicle.render.frame import render, render_packed
from gcs.sim_vehicle.render.lens import UndistortionMap, undistortion_map
from gcs.sim_vehicle.render.objects import box_rows, geometry_params_of, sphere_rows
from gcs.sim_vehicle.render.scene import (
    Box,
    Clutter,
    PatternPose,
    RenderOptions,
    Sphere,
    facing_rotation,
    replace_options,
)

__all__ = [
    "Box",
    "Clutter",
    "PatternPose",
    "RenderOptions",
    "Sphere",
    "UndistortionMap",
    "box_rows",
    "facing_rotation",
    "geometry_params_of",
    "random_clutter",
    "render",
    "render_chessboard",
    "render_packed",
    "replace_options",
    "sphere_rows",
    "undistortion_map",
]
