"""Scene types of the renderer: patterns, occluders, decoys and how a frame is rendered.

Poses and positions are in the camera optical frame (x right, y down, z forward) [m]; decoys
(:class:`Clutter`) are in image space [px].  The printed pattern (pattern frame: its plane is
x-y, +z out of the printed face): white paper disc of radius ``(1/2 + margin) d_o``, black ring
between ``d_i/2`` and ``d_o/2``, white inner disc, and, when ``pattern_id`` is not None, the ID
code: sector i spans the angles ``[2 pi i/16, 2 pi (i+1)/16)`` from the pattern's +x towards +y,
radii ``code_r0..code_r1`` (fractions of ``d_o/2``), printed white where ``code_bits(id)[i]``
(gcs.vision.pattern).  A pattern seen from behind shows plain paper (``back`` level).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from gcs.vision.pattern import PatternGeometry, code_word


@dataclass(frozen=True)
class PatternPose:
    """One printed pattern in the camera optical frame.

    geometry: the pattern's layout (d_o, d_i, code radii, paper margin).
    pattern_id: ID printed in the code annulus, or None for a plain ring (the paper's pattern).
    R: 3x3 rotation, pattern frame -> camera optical frame (columns: pattern x, y, z axes).
    t: (3,) pattern centre in the camera optical frame [m].
    """

    geometry: PatternGeometry
    pattern_id: int | None
    R: np.ndarray
    t: np.ndarray

    def __post_init__(self) -> None:
        R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        t = np.asarray(self.t, dtype=np.float64).reshape(3)
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ValueError("PatternPose.R must be a rotation matrix")
        if self.pattern_id is not None:
            code_word(self.pattern_id)  # validates the ID range
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)

    @classmethod
    def trusted(
        cls, geometry: PatternGeometry, pattern_id: int | None, R: np.ndarray, t: np.ndarray
    ) -> PatternPose:
        """A pose whose ``R`` (float64 (3, 3), a product of rotations), ``t`` (float64 (3,))
        and ID are known to be valid: built without the checks of the constructor (the
        simulator's camera builds a few per frame; the checks cost ~30 us each)."""
        p = object.__new__(cls)
        object.__setattr__(p, "geometry", geometry)
        object.__setattr__(p, "pattern_id", pattern_id)
        object.__setattr__(p, "R", R)
        object.__setattr__(p, "t", t)
        return p

    @property
    def normal(self) -> np.ndarray:
        """Unit normal of the printed face (pattern +z) in the camera frame."""
        return self.R[:, 2].copy()


@dataclass(frozen=True)
class Sphere:
    """Occluding sphere: centre (3,) [m] in the camera optical frame, radius [m], grey level."""

    center: tuple[float, float, float]
    radius: float
    level: float = 60.0


@dataclass(frozen=True)
class Box:
    """Occluding box: centre (3,) [m], half extents (3,) [m] along its own axes, rotation
    ``R`` (box frame -> camera optical frame; None = axis-aligned), flat grey level."""

    center: tuple[float, float, float]
    half_extents: tuple[float, float, float]
    R: np.ndarray | None = None
    level: float = 60.0


@dataclass(frozen=True)
class Clutter:
    """A decoy drawn in image space (pixels).

    kind: "disc" (filled ellipse), "ring" (ellipse with an elliptic hole of ``inner_ratio``) or
        "square" (rotated square of half side ``radius_px``).
    u, v: centre [px]; radius_px: outer semi-major axis / half side [px];
    aspect: minor/major axis ratio (ellipses); angle_rad: rotation of the major axis / square;
    level: grey level of the shape; inner_ratio, inner_level: hole size (fraction of the outer
    axes) and grey level of the hole (rings).
    """

    kind: str
    u: float
    v: float
    radius_px: float
    level: float
    aspect: float = 1.0
    angle_rad: float = 0.0
    inner_ratio: float = 0.0
    inner_level: float = 200.0

    def __post_init__(self) -> None:
        if self.kind not in ("disc", "ring", "square"):
            raise ValueError(f"Clutter.kind must be disc, ring or square, got {self.kind!r}")


@dataclass(frozen=True)
class RenderOptions:
    """How a frame is rendered (defaults: a clean, flat, noise-free, sharp image).

    background: grey level of the scene behind the patterns (0..255) at illumination 1.
    background_image: optional HxW grey image used instead of the flat ``background``.
    white, black: grey levels of the paper and the ink at illumination 1.
    back: grey level of a pattern seen from behind (plain paper back).
    noise_std: additive Gaussian sensor noise [grey levels].
    shot_noise: signal-dependent noise variance per grey level (sigma^2 = noise_std^2 +
        shot_noise * I).
    blur_sigma: Gaussian optical blur [px] (0 = none).
    gradient: illumination change from the image centre to its edge along ``gradient_angle_rad``
        (0.3 = 30 % brighter on one side, 30 % darker on the other).
    gradient_angle_rad: direction of the gradient in the image (0 = brighter to the right).
    vignetting: relative darkening in the image corners (quadratic in the radius).
    clutter: number of random decoys (drawn fresh each frame from ``rng``; see
        :func:`random_clutter`) or an explicit tuple of :class:`Clutter`.
    supersample: S for the S x S rays per boundary pixel (anti-aliasing).
    full_supersample_px: patterns whose projected outer diameter is below this [px] are
        supersampled in every pixel.
    exposure_gain: the exposure (time x analog gain) relative to the one at which the scene
        shows the grey levels above; scales every level before noise and clipping (saturation).
    focus_distance_m, aperture_diameter_m: thin-lens defocus; an object at depth z [m] is
        blurred by a disc of diameter ``aperture_diameter_m * f_px * |1/z - 1/focus|`` [px]
        (a Gaussian of a quarter of it, the disc's per-axis spread), on top of ``blur_sigma``.
        Aperture 0 = everything in focus.
    """

    background: float = 128.0
    background_image: np.ndarray | None = field(default=None, compare=False)
    white: float = 230.0
    black: float = 20.0
    back: float = 200.0
    noise_std: float = 0.0
    shot_noise: float = 0.0
    blur_sigma: float = 0.0
    gradient: float = 0.0
    gradient_angle_rad: float = 0.0
    vignetting: float = 0.0
    clutter: int | tuple[Clutter, ...] = 0
    supersample: int = 6
    full_supersample_px: float = 12.0
    exposure_gain: float = 1.0
    focus_distance_m: float = math.inf
    aperture_diameter_m: float = 0.0


def facing_rotation(
    roll_rad: float = 0.0, tilt_rad: float = 0.0, tilt_azimuth_rad: float = 0.0
) -> np.ndarray:
    """Rotation (pattern -> camera) of a pattern facing the camera, then turned.

    With all angles 0 the pattern is parallel to the image plane, its +z towards the camera
    (camera -z), its +x along the camera x (image right) and its +y along the camera -y (image
    up), so the code runs counter-clockwise on screen.  ``roll_rad`` turns it about its own
    normal; ``tilt_rad`` then tilts the normal away from the optical axis towards the image
    direction ``tilt_azimuth_rad`` (0 = right, pi/2 = down).
    """
    base = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    c, s = math.cos(roll_rad), math.sin(roll_rad)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    axis = np.array([-math.sin(tilt_azimuth_rad), math.cos(tilt_azimuth_rad), 0.0])
    tilt = cv2.Rodrigues(axis * tilt_rad)[0]
    return tilt @ base @ rz


def replace_options(options: RenderOptions, **changes: object) -> RenderOptions:
    """A copy of ``options`` with ``changes`` (dataclasses.replace)."""
    return dataclasses.replace(options, **changes)
