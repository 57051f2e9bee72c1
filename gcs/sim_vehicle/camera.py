"""Camera image renderer: ring patterns (with IDs), occluders, clutter and sensor effects.

Ground truth for the detector tests, the vision benchmark, Table 1 and the simulator's camera
stream (issue 3, item 6).  Accurate rather than pretty: every pattern boundary is the projection
of a circle through the *full* camera model, distortion included, computed per pixel by ray
casting, never a warped sprite.

Method
------
* Per camera a cached **undistortion map** holds, for each pixel centre, the normalized
  undistorted coordinates ``(x, y)`` of its ray (``z = 1`` in the camera optical frame: x right,
  y down, z forward) and the 2x2 Jacobian ``d(x, y)/d(u, v)`` (analytic inverse of the
  distortion Jacobian, after Newton-refining OpenCV's iterative undistortion to machine
  precision).  A sub-pixel sample's ray is the first-order expansion around the centre (the
  second-order error is < 1e-4 px for real lenses).
* Each object (pattern, occluder) gets a pixel bounding box (its outline projected through the
  lens).  Inside the boxes, pass 1 casts one ray per pixel centre; every ray is intersected with
  every object whose box contains the pixel and the **nearest hit** wins (exact occlusion
  between patterns and occluders, also for intersecting objects).  Pass 2 re-renders, with
  ``supersample`` x ``supersample`` stratified rays, every pixel whose centre class differs
  from one of its 8 neighbours (all boundary pixels: a straight edge through a pixel always
  separates its centre from a neighbour's) and every pixel of patterns smaller than
  ``full_supersample_px`` (so sub-pixel features of distant patterns are not missed).  Rays that
  miss every object show the background below (partial coverage is blended).
* Reflectance image (grey levels at illumination 1) -> Gaussian blur (optics, ``blur_sigma``
  px, only around objects when the background is flat) -> times an illumination field
  (linear gradient, quadratic vignetting) -> plus Gaussian sensor noise (additive
  ``noise_std`` and shot noise ``shot_noise``*I variance) -> rounded to uint8.
* Noise comes from a cached bank of standard normals read at a random offset per frame, so a
  frame costs one pass instead of drawing 300 000 normals (different frames see different,
  shifted parts of a 4M-sample bank; fine for detection statistics, not for cryptography).

The printed pattern (pattern frame: its plane is x-y, +z out of the printed face): white paper
disc of radius ``(1/2 + margin) d_o``, black ring between ``d_i/2`` and ``d_o/2``, white inner
disc, and, when ``pattern_id`` is not None, the ID code: sector i spans the angles
``[2 pi i/16, 2 pi (i+1)/16)`` from the pattern's +x towards +y, radii ``code_r0..code_r1``
(fractions of ``d_o/2``), printed white where ``code_bits(id)[i]`` (gcs.vision.pattern).
A pattern seen from behind shows plain paper (``back`` level).

Clutter is drawn in image space (discs, rings of any ratio, squares, ellipses; anti-aliased by
analytic coverage); occluders are 3D spheres and boxes in the camera frame (vehicle bodies).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from numba import njit

from gcs.vision.camera import CameraModel
from gcs.vision.pattern import WHYCON_INNER_OUTER_RATIO, PatternGeometry, code_word

__all__ = [
    "Box",
    "Clutter",
    "PatternPose",
    "RenderOptions",
    "Sphere",
    "UndistortionMap",
    "facing_rotation",
    "random_clutter",
    "render",
    "render_chessboard",
    "render_packed",
    "undistortion_map",
]


# ----------------------------------------------------------------------------------------------
# scene description
# ----------------------------------------------------------------------------------------------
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


# ----------------------------------------------------------------------------------------------
# undistortion map (cached per camera)
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class UndistortionMap:
    """Per-pixel ray data of one camera: ``xy`` (H, W, 2) normalized undistorted coordinates of
    each pixel centre (1e6 for pixels beyond the fold of the distortion polynomial, which have
    no ray), ``jac`` (H, W, 4) = d(x, y)/d(u, v) row-major, ``r_limit`` the normalized
    radius up to which projection is trusted (monotonic distortion), ``xy_box`` the normalized
    bounding box of the image (xmin, xmax, ymin, ymax)."""

    xy: np.ndarray
    jac: np.ndarray
    r_limit: float
    xy_box: tuple[float, float, float, float]


def _distortion_jacobian(cam: CameraModel, xy: np.ndarray) -> np.ndarray:
    """d(pixel)/d(normalized) (N, 2, 2) of the plumb_bob model at undistorted points."""
    k1, k2, p1, p2, k3 = cam.dist
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    drad = k1 + r2 * (2 * k2 + 3 * k3 * r2)  # d rad / d r2
    dxd_dx = rad + 2 * x * x * drad + 2 * p1 * y + 6 * p2 * x
    dxd_dy = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y
    dyd_dx = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y
    dyd_dy = rad + 2 * y * y * drad + 6 * p1 * y + 2 * p2 * x
    fx, s, fy = cam.K[0, 0], cam.K[0, 1], cam.K[1, 1]
    J = np.empty((xy.shape[0], 2, 2))
    J[:, 0, 0] = fx * dxd_dx + s * dyd_dx
    J[:, 0, 1] = fx * dxd_dy + s * dyd_dy
    J[:, 1, 0] = fy * dyd_dx
    J[:, 1, 1] = fy * dyd_dy
    return J


def _monotonic_radius(cam: CameraModel) -> float:
    """Largest normalized radius below which r*(1 + k1 r^2 + k2 r^4 + k3 r^6) increases."""
    k1, k2, _, _, k3 = cam.dist
    r = np.linspace(0.0, 10.0, 20001)
    r2 = r * r
    d = 1 + 3 * k1 * r2 + 5 * k2 * r2**2 + 7 * k3 * r2**3
    bad = np.nonzero(d <= 0.05)[0]
    return float(r[bad[0]]) if bad.size else 10.0


_INVALID = 1.0e6  # normalized coordinate marking a pixel without a valid ray


def _map_key(cam: CameraModel) -> tuple:
    return (cam.width, cam.height, cam.K.tobytes(), cam.dist.tobytes())


@functools.lru_cache(maxsize=16)
def _undistortion_map_cached(key: tuple) -> UndistortionMap:
    w, h, kb, db = key
    cam = CameraModel(w, h, np.frombuffer(kb).reshape(3, 3), np.frombuffer(db))
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pix = np.stack([uu.ravel(), vv.ravel()], axis=1)
    xy = cam.undistort_points(pix)
    for _ in range(3):  # Newton refinement to machine precision
        J = _distortion_jacobian(cam, xy)
        res = cam.normalized_to_pixels(xy) - pix
        xy = xy - np.linalg.solve(J, res[:, :, None])[:, :, 0]
    with np.errstate(all="ignore"):
        Jinv = np.linalg.inv(_distortion_jacobian(cam, xy))
        resid = np.abs(cam.normalized_to_pixels(xy) - pix).max(axis=1)
        r = np.sqrt((xy**2).sum(axis=1))
    r_mono = _monotonic_radius(cam)
    # pixels beyond the fold of the polynomial model (strong barrel distortion with k3 < 0 can
    # fold before the image corners) have no ray: they show the background
    valid = (resid < 1e-3) & (r < r_mono) & np.isfinite(Jinv).all(axis=(1, 2))
    if valid.mean() < 0.5:
        raise ValueError(f"{cam.name}: distortion model cannot be inverted over most of the image")
    xy[~valid] = _INVALID
    Jinv[~valid] = 0.0
    xy_img = xy.reshape(h, w, 2).astype(np.float64)
    r_img = float(r[valid].max())
    box = (
        float(xy[valid, 0].min()),
        float(xy[valid, 0].max()),
        float(xy[valid, 1].min()),
        float(xy[valid, 1].max()),
    )
    return UndistortionMap(
        xy=np.ascontiguousarray(xy_img),
        jac=np.ascontiguousarray(Jinv.reshape(h, w, 4)),
        r_limit=min(r_mono, max(1.25 * r_img, r_img + 0.05)) if r_mono > r_img else -1.0,
        xy_box=box,
    )


def undistortion_map(camera: CameraModel) -> UndistortionMap:
    """The cached :class:`UndistortionMap` of ``camera`` (computed once per intrinsics)."""
    return _undistortion_map_cached(_map_key(camera))


# ----------------------------------------------------------------------------------------------
# numba kernels
# ----------------------------------------------------------------------------------------------
# object rows (float64, _NPAR columns); column 0 = type
_RING, _SPHERE, _BOX = 0, 1, 2
_NPAR = 32
_ANALYTIC_CODE_EDGES_PX = 24.0  # smaller patterns supersample their code-sector edges
_TAN1 = math.tan(math.pi / 8)
_TAN3 = math.tan(3 * math.pi / 8)


@njit(cache=True, inline="always", error_model="numpy", fastmath=True)
def _hit(x, y, o, objs, codes):
    """Ray (x, y, 1) against object o -> (depth z [m] or -1 for a miss, value, class)."""
    typ = objs[o, 0]
    if typ == 0:  # ring pattern
        nx, ny, nz = objs[o, 10], objs[o, 11], objs[o, 12]
        nd = nx * x + ny * y + nz
        if abs(nd) < 1e-12:
            return -1.0, 0.0, 0
        tx, ty, tz = objs[o, 1], objs[o, 2], objs[o, 3]
        s = (nx * tx + ny * ty + nz * tz) / nd
        if s <= 0.0:
            return -1.0, 0.0, 0
        qx, qy, qz = s * x - tx, s * y - ty, s - tz
        px = objs[o, 4] * qx + objs[o, 5] * qy + objs[o, 6] * qz
        py = objs[o, 7] * qx + objs[o, 8] * qy + objs[o, 9] * qz
        r2 = px * px + py * py
        if r2 > objs[o, 13]:
            return -1.0, 0.0, 0
        if nd > 0.0:  # seen from behind: plain paper back
            return s, objs[o, 20], 0
        if r2 >= objs[o, 14] or r2 < objs[o, 15]:
            return s, objs[o, 18], 0
        w = codes[o]
        if w != 0 and objs[o, 16] <= r2 < objs[o, 17]:
            # sector k = floor(angle / (pi/8)) without atan2: quadrant, then 3 comparisons
            if py >= 0.0:
                if px > 0.0:
                    q, X, Y = 0, px, py
                else:
                    q, X, Y = 1, py, -px
            elif px < 0.0:
                q, X, Y = 2, -px, -py
            else:
                q, X, Y = 3, -py, px
            if Y < _TAN1 * X:
                k = 4 * q
            elif Y < X:
                k = 4 * q + 1
            elif Y < _TAN3 * X:
                k = 4 * q + 2
            else:
                k = 4 * q + 3
            if (w >> k) & 1:
                return s, objs[o, 18], 2
        return s, objs[o, 19], 1
    if typ == 1:  # sphere
        cx, cy, cz, rr = objs[o, 1], objs[o, 2], objs[o, 3], objs[o, 4]
        a = x * x + y * y + 1.0
        b = x * cx + y * cy + cz
        c = cx * cx + cy * cy + cz * cz - rr * rr
        disc = b * b - a * c
        if disc < 0.0:
            return -1.0, 0.0, 0
        sq = math.sqrt(disc)
        s = (b - sq) / a
        if s <= 0.0:
            s = (b + sq) / a
            if s <= 0.0:
                return -1.0, 0.0, 0
        return s, objs[o, 5], 3
    # box: slab test in the box frame; rows 4..12 = box axes in the camera frame
    tmin = -1e30
    tmax = 1e30
    for i in range(3):
        ax, ay, az = objs[o, 4 + 3 * i], objs[o, 5 + 3 * i], objs[o, 6 + 3 * i]
        oi = -(ax * objs[o, 1] + ay * objs[o, 2] + az * objs[o, 3])
        di = ax * x + ay * y + az
        h = objs[o, 13 + i]
        if abs(di) < 1e-15:
            if oi < -h or oi > h:
                return -1.0, 0.0, 0
        else:
            t1 = (-h - oi) / di
            t2 = (h - oi) / di
            if t1 > t2:
                t1, t2 = t2, t1
            if t1 > tmin:
                tmin = t1
            if t2 < tmax:
                tmax = t2
    if tmax < tmin or tmax <= 0.0:
        return -1.0, 0.0, 0
    s = tmin if tmin > 0.0 else tmax
    return s, objs[o, 16], 3


@njit(cache=True, inline="always", error_model="numpy", fastmath=True)
def _nearest(x, y, cand, nc, objs, codes):
    best = 1e300
    val = 0.0
    lab = -1
    for k in range(nc):
        o = cand[k]
        s, v, c = _hit(x, y, o, objs, codes)
        if s > 0.0 and s < best:
            best = s
            val = v
            lab = o * 4 + c
    return val, lab


@njit(cache=True, inline="always", error_model="numpy", fastmath=True)
def _edge_cdf(t, a, b):
    """Fraction of the unit pixel square (centred at 0) where n.p < t, for a unit normal n
    with |components| a >= b (box-filter coverage of a straight edge)."""
    h = 0.5 * (a + b)
    if t <= -h:
        return 0.0
    if t >= h:
        return 1.0
    k = 0.5 * (a - b)
    if t < -k:
        return (t + h) * (t + h) / (2.0 * a * b)
    if t > k:
        return 1.0 - (h - t) * (h - t) / (2.0 * a * b)
    return 0.5 + t / a


@njit(cache=True, inline="always", error_model="numpy", fastmath=True)
def _ring_analytic(x, y, j00, j01, j10, j11, o, objs, codes, bg):
    """Box-filtered value of ring pattern ``o`` over the pixel whose centre ray is (x, y, 1),
    treating its circles as straight edges across the pixel (exact to O(1/radius)).

    Returns (value, label, ok); ok = False when an ID-code sector edge crosses the pixel (or the
    view is degenerate), which the caller then supersamples.
    """
    if objs[o, 30] == 0.0:
        return bg, -1, False
    q0 = objs[o, 21] * x + objs[o, 22] * y + objs[o, 23]
    q1 = objs[o, 24] * x + objs[o, 25] * y + objs[o, 26]
    q2 = objs[o, 27] * x + objs[o, 28] * y + objs[o, 29]
    if q2 <= 0.0:
        return bg, -1, False
    iw = 1.0 / q2
    px = q0 * iw
    py = q1 * iw
    # d(px, py)/d(x, y), then chain with d(x, y)/d(u, v)
    a00 = (objs[o, 21] - px * objs[o, 27]) * iw
    a01 = (objs[o, 22] - px * objs[o, 28]) * iw
    a10 = (objs[o, 24] - py * objs[o, 27]) * iw
    a11 = (objs[o, 25] - py * objs[o, 28]) * iw
    p00 = a00 * j00 + a01 * j10
    p01 = a00 * j01 + a01 * j11
    p10 = a10 * j00 + a11 * j10
    p11 = a10 * j01 + a11 * j11
    r2 = px * px + py * py
    r = math.sqrt(r2)
    fp = 0.7072 * math.sqrt(p00 * p00 + p01 * p01 + p10 * p10 + p11 * p11)  # footprint [m]
    rp = math.sqrt(objs[o, 13])
    if r > rp + fp:
        return bg, -1, True
    if fp > 0.5 * rp:
        # the pixel's footprint on the plane is as large as the pattern (grazing view, or a
        # plane through the camera): straight-edge coverage is meaningless; supersample
        return bg, -1, False
    if r > 1e-12:
        gu = (px * p00 + py * p10) / r
        gv = (px * p01 + py * p11) / r
    else:
        gu, gv = fp, 0.0
    g = math.sqrt(gu * gu + gv * gv)
    if g < 1e-15:
        return bg, -1, False
    ca = abs(gu) / g
    cb = abs(gv) / g
    if cb > ca:
        ca, cb = cb, ca
    white = objs[o, 18]
    inp = _edge_cdf((rp - r) / g, ca, cb)
    nd = objs[o, 10] * x + objs[o, 11] * y + objs[o, 12]
    if nd > 0.0:  # back side: plain paper
        lab = o * 4 if r <= rp else -1
        return objs[o, 20] * inp + bg * (1.0 - inp), lab, True
    black = objs[o, 19]
    ro = math.sqrt(objs[o, 14])
    ri = math.sqrt(objs[o, 15])
    ino = _edge_cdf((ro - r) / g, ca, cb)
    ini = _edge_cdf((ri - r) / g, ca, cb)
    val = white * ini + black * (ino - ini) + white * (inp - ino) + bg * (1.0 - inp)
    if r > rp:
        lab = -1
    elif r >= ro or r < ri:
        lab = o * 4
    else:
        lab = o * 4 + 1
    w = codes[o]
    if w == 0:
        return val, lab, True
    c0 = math.sqrt(objs[o, 16])
    c1 = math.sqrt(objs[o, 17])
    if r + fp < c0 or r - fp >= c1:
        return val, lab, True
    a = math.atan2(py, px)
    if a < 0.0:
        a += 2.0 * math.pi
    f = a * (8.0 / math.pi)
    k = int(f)
    if k > 15:
        k = 15
    rel = (f - k) * (math.pi / 8.0)
    bk = (w >> k) & 1
    if c0 <= r < c1 and bk:
        lab = o * 4 + 2
    # the sector edges within the footprint whose two sides differ (the lower edge of sector k
    # at angle k pi/8 and its upper edge at (k + 1) pi/8)
    kl = (k + 15) % 16
    ku = (k + 1) % 16
    near_l = r * math.sin(rel) < fp and bk != ((w >> kl) & 1)
    near_u = r * math.sin(math.pi / 8.0 - rel) < fp and bk != ((w >> ku) & 1)
    if (near_l and near_u) or ((near_l or near_u) and objs[o, 31] == 0.0):
        return val, lab, False  # small pattern: corners dominate, supersample
    if not (near_l or near_u) and not bk:
        return val, lab, True
    in0 = _edge_cdf((c0 - r) / g, ca, cb)
    in1 = _edge_cdf((c1 - r) / g, ca, cb)
    if not (near_l or near_u):
        return val + (white - black) * (in1 - in0), lab, True
    # one straight radial edge: fraction of the pixel on sector k's side of it
    if near_l:
        phi = k * (math.pi / 8.0)
        sn, cs = -math.sin(phi), math.cos(phi)
        kn = kl
    else:
        phi = (k + 1) * (math.pi / 8.0)
        sn, cs = math.sin(phi), -math.cos(phi)
        kn = ku
    dist = sn * px + cs * py  # > 0 on sector k's side [m]
    eu = sn * p00 + cs * p10
    ev = sn * p01 + cs * p11
    ge = math.sqrt(eu * eu + ev * ev)
    if ge < 1e-15:
        return val, lab, False
    ea = abs(eu) / ge
    eb = abs(ev) / ge
    if eb > ea:
        ea, eb = eb, ea
    fk = _edge_cdf(dist / ge, ea, eb)
    white_frac = fk * bk + (1.0 - fk) * ((w >> kn) & 1)
    # corner pixels: coverage of (annulus and sector side) approximated by the product
    val += (white - black) * (in1 - in0) * white_frac
    return val, lab, True


@njit(cache=True, error_model="numpy", fastmath=True)
def _render_objects(canvas, xy, jac, rects, objs, codes, full_ss, ss):
    """Ray-cast all objects into ``canvas`` (float32 HxW, in place) inside their rects."""
    n = rects.shape[0]
    if n == 0:
        return
    r0 = rects[:, 0].min()
    r1 = rects[:, 1].max()
    c0 = rects[:, 2].min()
    c1 = rects[:, 3].max()
    hh = r1 - r0
    ww = c1 - c0
    label = np.full((hh + 2, ww + 2), -1, np.int32)  # 1-pixel border of "background"
    value = np.zeros((hh + 2, ww + 2), np.float32)
    state = np.zeros((hh + 2, ww + 2), np.uint8)  # 1 ray, 2 supersample, 3 final, 4 done
    cand = np.empty(n, np.int64)
    alone = np.ones(n, np.bool_)  # rect overlaps no other rect: its only candidate is itself
    for i in range(n):
        for k in range(n):
            if k != i and (
                rects[i, 0] < rects[k, 1]
                and rects[k, 0] < rects[i, 1]
                and rects[i, 2] < rects[k, 3]
                and rects[k, 2] < rects[i, 3]
            ):
                alone[i] = False
    # pass 1: pixels covered by one ring only get the analytic box-filtered value; all others
    # (and code-sector edges) get a centre ray and a class label for pass 2
    for i in range(n):
        for v in range(rects[i, 0], rects[i, 1]):
            for u in range(rects[i, 2], rects[i, 3]):
                li, lj = v - r0 + 1, u - c0 + 1
                if state[li, lj] != 0:
                    continue
                if xy[v, u, 0] > 1e5:  # no valid ray (beyond the lens model's fold)
                    label[li, lj] = -1
                    value[li, lj] = canvas[v, u]
                    state[li, lj] = 3
                    continue
                if alone[i]:
                    cand[0] = i
                    nc = 1
                    force = full_ss[i]
                else:
                    nc = 0
                    force = False
                    for k in range(n):
                        if rects[k, 0] <= v < rects[k, 1] and rects[k, 2] <= u < rects[k, 3]:
                            cand[nc] = k
                            nc += 1
                            if full_ss[k]:
                                force = True
                x, y = xy[v, u, 0], xy[v, u, 1]
                if nc == 1 and not force and objs[cand[0], 0] == 0:
                    val, lab, ok = _ring_analytic(
                        x, y, jac[v, u, 0], jac[v, u, 1], jac[v, u, 2], jac[v, u, 3],
                        cand[0], objs, codes, canvas[v, u],
                    )  # fmt: skip
                    label[li, lj] = lab
                    if ok:
                        value[li, lj] = val
                        state[li, lj] = 3  # final
                    else:
                        state[li, lj] = 2  # supersample
                    continue
                val, lab = _nearest(x, y, cand, nc, objs, codes)
                label[li, lj] = lab
                value[li, lj] = val
                state[li, lj] = 2 if force else 1  # 1: supersample only at a class edge
    # pass 2: supersample class edges of the ray-cast pixels, code edges, small patterns
    inv = 1.0 / ss
    for i in range(n):
        for v in range(rects[i, 0], rects[i, 1]):
            for u in range(rects[i, 2], rects[i, 3]):
                li, lj = v - r0 + 1, u - c0 + 1
                st = state[li, lj]
                if st >= 4:
                    continue
                state[li, lj] = 4
                if st == 3:
                    canvas[v, u] = value[li, lj]
                    continue
                lab = label[li, lj]
                if st == 1:
                    # 4-neighbours suffice: a straight edge through the pixel always
                    # separates its centre from a 4-neighbour's centre
                    edge = (
                        label[li - 1, lj] != lab
                        or label[li + 1, lj] != lab
                        or label[li, lj - 1] != lab
                        or label[li, lj + 1] != lab
                    )
                    if not edge:
                        if lab >= 0:
                            canvas[v, u] = value[li, lj]
                        continue
                if alone[i]:
                    cand[0] = i
                    nc = 1
                else:
                    nc = 0
                    for k in range(n):
                        if rects[k, 0] <= v < rects[k, 1] and rects[k, 2] <= u < rects[k, 3]:
                            cand[nc] = k
                            nc += 1
                x0, y0 = xy[v, u, 0], xy[v, u, 1]
                j00, j01, j10, j11 = jac[v, u, 0], jac[v, u, 1], jac[v, u, 2], jac[v, u, 3]
                bg = canvas[v, u]
                acc = 0.0
                for a in range(ss):
                    dv = (a + 0.5) * inv - 0.5
                    for b in range(ss):
                        du = (b + 0.5) * inv - 0.5
                        x = x0 + j00 * du + j01 * dv
                        y = y0 + j10 * du + j11 * dv
                        val, lb = _nearest(x, y, cand, nc, objs, codes)
                        acc += val if lb >= 0 else bg
                canvas[v, u] = acc * inv * inv


@njit(cache=True, error_model="numpy", fastmath=True)
def _draw_clutter(canvas, shapes):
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


@njit(cache=True, error_model="numpy", fastmath=True)
def _finish(canvas, illum, use_illum, bank, offset, sign, sigma2, shot, out):
    """out = clip(round(canvas * illum + noise)); noise ~ N(0, sigma2 + shot * I)."""
    h, w = canvas.shape
    nb = bank.shape[0]
    k = offset
    noisy = sigma2 > 0.0 or shot > 0.0
    sig = sign * math.sqrt(sigma2)
    lut = np.empty(1024)  # noise sigma vs grey level in steps of 1/4
    for j in range(1024):
        lut[j] = sign * math.sqrt(sigma2 + shot * (j + 0.5) * 0.25)
    for v in range(h):
        for u in range(w):
            x = canvas[v, u]
            if use_illum:
                x *= illum[v, u]
            if noisy:
                if shot > 0.0:
                    j = int(x * 4.0)
                    j = 0 if j < 0 else (1023 if j > 1023 else j)
                    x += lut[j] * bank[k]
                else:
                    x += sig * bank[k]
                k += 1
                if k >= nb:
                    k = 0
            x += 0.5
            if x < 0.0:
                x = 0.0
            elif x > 255.0:
                x = 255.0
            out[v, u] = np.uint8(x)


@njit(cache=True, error_model="numpy", fastmath=True)
def _finish_rects(canvas, bank, offset, sign, sigma2, rects, out):
    """:func:`_finish` (illumination 1, no shot noise) on the pixels of ``rects`` (v0, v1, u0,
    u1) only: pixel (v, u) reads the bank at ``(offset + v * w + u) mod len(bank)``, the index
    :func:`_finish` gives it, so the result is the same pixel value."""
    h, w = canvas.shape
    nb = bank.shape[0]
    noisy = sigma2 > 0.0
    sig = sign * math.sqrt(sigma2)
    for r in range(rects.shape[0]):
        v0, v1 = max(rects[r, 0], 0), min(rects[r, 1], h)
        u0, u1 = max(rects[r, 2], 0), min(rects[r, 3], w)
        for v in range(v0, v1):
            k = (offset + v * w + u0) % nb
            for u in range(u0, u1):
                x = canvas[v, u]
                if noisy:
                    x += sig * bank[k]
                    k += 1
                    if k >= nb:
                        k = 0
                x += 0.5
                if x < 0.0:
                    x = 0.0
                elif x > 255.0:
                    x = 255.0
                out[v, u] = np.uint8(x)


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


# ----------------------------------------------------------------------------------------------
# Python side
# ----------------------------------------------------------------------------------------------
_BANK_SIZE = 1 << 22


@functools.lru_cache(maxsize=1)
def _noise_bank() -> np.ndarray:
    return np.random.default_rng(0x5EED).standard_normal(_BANK_SIZE).astype(np.float32)


@functools.lru_cache(maxsize=4)
def _flat_bank(level: float, sigma2: float, sign: float) -> np.ndarray:
    """The finished uint8 value of a flat-background pixel (grey ``level`` at illumination 1,
    additive noise variance ``sigma2``, no shot noise) for every noise-bank index: computed once
    by :func:`_finish` itself, so a background pixel copied from here is the value
    :func:`_finish` would give it (4 MiB per level, noise and sign)."""
    bank = _noise_bank()
    canvas = np.full((1, bank.shape[0]), level, dtype=np.float32)
    out = np.empty((1, bank.shape[0]), dtype=np.uint8)
    _finish(canvas, canvas, False, bank, 0, sign, sigma2, 0.0, out)
    return out.ravel()


@functools.lru_cache(maxsize=16)
def _illumination(
    w: int, h: int, gradient: float, angle: float, vignetting: float
) -> np.ndarray | None:
    if gradient == 0.0 and vignetting == 0.0:
        return None
    uu, vv = np.meshgrid(np.arange(w) - (w - 1) / 2, np.arange(h) - (h - 1) / 2)
    ramp = (uu * math.cos(angle) + vv * math.sin(angle)) / ((w - 1) / 2)
    r2 = (uu**2 + vv**2) / ((w - 1) ** 2 / 4 + (h - 1) ** 2 / 4)
    field = (1.0 + gradient * ramp) * (1.0 - vignetting * r2)
    return np.clip(field, 0.0, None).astype(np.float32)


@njit(cache=True, error_model="numpy")
def _bbox_kernel(pts, K, dist, w, h, r_limit, bx0, bx1, by0, by1, margin):
    """(status, v0, v1, u0, u1): status 0 = outside, 1 = rect, 2 = whole image.

    The convex hull of ``pts`` is clipped at the near plane z = ``zn``: the projection of the
    part in front is the hull of the front points and of every front-behind segment's crossing
    of the near plane (the crossings of non-edges lie inside it), so an object that straddles
    the camera plane gets its true (possibly huge) box instead of the whole image.
    """
    zn = 1e-3
    n = pts.shape[0]
    nbehind = 0
    x0 = y0 = 1e300
    x1 = y1 = -1e300
    for i in range(n):
        z = pts[i, 2]
        if z <= zn:
            nbehind += 1
            continue
        x = pts[i, 0] / z
        y = pts[i, 1] / z
        x0 = min(x0, x)
        x1 = max(x1, x)
        y0 = min(y0, y)
        y1 = max(y1, y)
    if nbehind == n:
        return 0, 0, 0, 0, 0
    if nbehind > 0:
        for i in range(n):
            zi = pts[i, 2]
            if zi <= zn:
                continue
            for j in range(n):
                zj = pts[j, 2]
                if zj > zn:
                    continue
                f = (zi - zn) / (zi - zj)
                x = (pts[i, 0] + f * (pts[j, 0] - pts[i, 0])) / zn
                y = (pts[i, 1] + f * (pts[j, 1] - pts[i, 1])) / zn
                x0 = min(x0, x)
                x1 = max(x1, x)
                y0 = min(y0, y)
                y1 = max(y1, y)
    if x1 < bx0 or x0 > bx1 or y1 < by0 or y0 > by1:
        return 0, 0, 0, 0, 0
    if r_limit <= 0.0:
        return 2, 0, h, 0, w
    # the normalized rectangle's outline, clamped radially to the trusted radius, distorted
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    umin = vmin = 1e300
    umax = vmax = -1e300
    m = 16
    for side in range(4):
        for j in range(m):
            f = j / m
            if side == 0:
                x, y = x0 + (x1 - x0) * f, y0
            elif side == 1:
                x, y = x1, y0 + (y1 - y0) * f
            elif side == 2:
                x, y = x1 - (x1 - x0) * f, y1
            else:
                x, y = x0, y1 - (y1 - y0) * f
            r2 = x * x + y * y
            if r2 > r_limit * r_limit:
                sc = r_limit / math.sqrt(r2)
                x *= sc
                y *= sc
                r2 = r_limit * r_limit
            rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
            v = K[1, 1] * yd + K[1, 2]
            umin = min(umin, u)
            umax = max(umax, u)
            vmin = min(vmin, v)
            vmax = max(vmax, v)
    u0 = max(0, math.floor(umin - margin))
    u1 = min(w, math.ceil(umax + margin) + 1)
    v0 = max(0, math.floor(vmin - margin))
    v1 = min(h, math.ceil(vmax + margin) + 1)
    if u0 >= u1 or v0 >= v1:
        return 0, 0, 0, 0, 0
    return 1, v0, v1, u0, u1


def _normalized_bbox(
    cam: CameraModel, umap: UndistortionMap, pts: np.ndarray, margin_px: float = 2.0
) -> tuple[int, int, int, int] | None:
    """Pixel rect (v0, v1, u0, u1) (half-open, clipped) covering the projection of the convex
    hull of ``pts`` (N, 3) in the camera frame; None if it is certainly outside the image."""
    st, v0, v1, u0, u1 = _bbox_kernel(
        np.ascontiguousarray(pts, dtype=np.float64), cam.K, cam.dist, cam.width, cam.height,
        umap.r_limit, *umap.xy_box, margin_px,
    )  # fmt: skip
    return None if st == 0 else (v0, v1, u0, u1)


_CIRCLE = np.linspace(0.0, 2 * math.pi, 48, endpoint=False)
_CIRCLE_XY = np.stack([np.cos(_CIRCLE), np.sin(_CIRCLE)], axis=1) / math.cos(math.pi / 48)


_CUBE = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
"""The 8 corners of the cube [-1, 1]^3 (occluder bounding boxes)."""


_GEOMETRY_PARAMS: dict[int, tuple[PatternGeometry, tuple[float, ...]]] = {}


def _geometry_params(g: PatternGeometry) -> tuple[float, ...]:
    """(rp, ro, rp^2, ro^2, ri^2, code r0^2, code r1^2) of a pattern layout [m, m^2]: paper,
    outer and inner ring radii and the code annulus (the squared radii of an object row).
    Cached by object identity (hashing the frozen dataclass costs more than the arithmetic)."""
    hit = _GEOMETRY_PARAMS.get(id(g))
    if hit is not None and hit[0] is g:
        return hit[1]
    if len(_GEOMETRY_PARAMS) > 256:
        _GEOMETRY_PARAMS.clear()
    params = _geometry_params_of(g)
    _GEOMETRY_PARAMS[id(g)] = (g, params)
    return params


def _geometry_params_of(g: PatternGeometry) -> tuple[float, ...]:
    assert g.inner_diameter_m is not None and g.code_r0 is not None and g.code_r1 is not None
    ro = 0.5 * g.outer_diameter_m
    rp = (0.5 + g.margin) * g.outer_diameter_m
    return (rp, ro, rp * rp, ro * ro, (0.5 * g.inner_diameter_m) ** 2, (g.code_r0 * ro) ** 2,
            (g.code_r1 * ro) ** 2)  # fmt: skip


@njit(cache=True, error_model="numpy")
def _scene_kernel(pt, pR, pgp, pcode, minv, mok, outline, occ, occ_pts, K, dist, w, h, r_limit,
                  bx0, bx1, by0, by1, white, black, back, fmax, full_px):  # fmt: skip
    """Object rows, code words, pixel rects and full-supersample flags of a whole scene in one
    compiled call (what :func:`_scene_arrays` documents); objects outside the image dropped.

    Patterns: centres ``pt`` (P, 3), rotations ``pR`` (P, 3, 3), :func:`_geometry_params`
    rows ``pgp`` (P, 7), code words, ``minv`` (P, 9) the inverse of [R_x R_y t] where ``mok``,
    paper outlines ``outline`` (P, 48, 3).  Occluders: finished rows ``occ`` (Q, _NPAR), the
    box corners ``occ_pts`` (Q, 8, 3) (a sphere's corners are made here).  No fast-math: every
    value is the float operation of the per-object code it replaced (bit-identical rows)."""
    npat = pt.shape[0]
    nocc = occ.shape[0]
    m = npat + nocc
    objs = np.zeros((m, _NPAR))
    codes = np.zeros(m, np.int64)
    rects = np.zeros((m, 4), np.int64)
    full = np.zeros(m, np.bool_)
    n = 0
    for p in range(npat):
        st, v0, v1, u0, u1 = _bbox_kernel(
            outline[p], K, dist, w, h, r_limit, bx0, bx1, by0, by1, 2.0
        )
        if st == 0:
            continue
        objs[n, 0] = _RING
        for k in range(3):
            objs[n, 1 + k] = pt[p, k]
            objs[n, 4 + k] = pR[p, k, 0]
            objs[n, 7 + k] = pR[p, k, 1]
            objs[n, 10 + k] = pR[p, k, 2]
        for k in range(5):
            objs[n, 13 + k] = pgp[p, 2 + k]
        objs[n, 18] = white
        objs[n, 19] = black
        objs[n, 20] = back
        if mok[p]:
            for k in range(9):
                objs[n, 21 + k] = minv[p, k]
            objs[n, 30] = 1.0
        z = max(pt[p, 2], 1e-6)
        size_px = 2 * pgp[p, 1] * fmax / z
        full[n] = size_px < full_px
        objs[n, 31] = 1.0 if size_px >= _ANALYTIC_CODE_EDGES_PX else 0.0
        codes[n] = pcode[p]
        rects[n, 0], rects[n, 1], rects[n, 2], rects[n, 3] = v0, v1, u0, u1
        n += 1
    pts = np.empty((8, 3))
    for q in range(nocc):
        if occ[q, 0] == _SPHERE:
            r = occ[q, 4]
            for j in range(8):
                for k in range(3):
                    pts[j, k] = occ[q, 1 + k] + r * _CUBE[j, k]
        else:
            pts[:, :] = occ_pts[q]
        st, v0, v1, u0, u1 = _bbox_kernel(pts, K, dist, w, h, r_limit, bx0, bx1, by0, by1, 2.0)
        if st == 0:
            continue
        objs[n, :] = occ[q]
        rects[n, 0], rects[n, 1], rects[n, 2], rects[n, 3] = v0, v1, u0, u1
        n += 1
    return objs[:n], codes[:n], rects[:n], full[:n]


def _scene_arrays_packed(
    camera: CameraModel,
    umap: UndistortionMap,
    pat_t: np.ndarray,
    pat_R: np.ndarray,
    pat_gp: np.ndarray,
    pat_codes: np.ndarray,
    occ_rows: np.ndarray,
    occ_pts: np.ndarray,
    options: RenderOptions,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_scene_arrays` of a scene given as arrays (see :func:`_scene_kernel`): the
    patterns' outlines and ring inverses by batched numpy (the same per-matrix kernels as one
    call each), the rest in one compiled call."""
    npat = pat_t.shape[0]
    if npat:
        # outline: the paper circle (a 48-gon around it) t + rp (cos, sin) @ R[:, :2]^T
        outline = pat_t[:, None, :] + pat_gp[:, 0, None, None] * (
            _CIRCLE_XY @ pat_R[:, :, :2].transpose(0, 2, 1)
        )
        M = np.stack(
            [pat_R[:, :, 0], pat_R[:, :, 1], pat_t], axis=2
        )  # [px, py, 1] ~ M^-1 (x, y, 1)
        ok = np.abs(np.linalg.det(M)) > 1e-9
        minv = np.zeros((npat, 9))
        if ok.any():
            minv[ok] = np.linalg.inv(M[ok]).reshape(-1, 9)
    else:
        outline, ok, minv = np.zeros((0, 1, 3)), np.zeros(0, np.bool_), np.zeros((0, 9))
    return _scene_kernel(
        pat_t, pat_R, pat_gp, pat_codes, minv, ok, outline, occ_rows, occ_pts,
        camera.K, camera.dist, camera.width, camera.height, umap.r_limit, *umap.xy_box,
        float(options.white), float(options.black), float(options.back),
        float(max(camera.fx, camera.fy)), float(options.full_supersample_px),
    )  # fmt: skip


@njit(cache=True, error_model="numpy")
def _visible_kernel(t, tn, radius, fpx, min_px, zmin):
    """(M,) bool: centre ``t[j]`` (camera frame) with ``z > 0.05`` and ``z > zmin``, projected
    diameter ``2 radius[j] fpx / z >= min_px`` [px], and ``tn[j] <= radius[j]`` (``t @ nrm.T``,
    the signed distances to the frustum's side planes): the camera stream's culling test
    (gcs.sim_vehicle.camera_stream._visible) per element, the same float operations."""
    m = t.shape[0]
    out = np.zeros(m, np.bool_)
    for j in range(m):
        z = t[j, 2]
        if not (z > 0.05 and z > zmin):
            continue
        if not (2.0 * radius[j] * fpx / z >= min_px):
            continue
        ok = True
        for k in range(tn.shape[1]):
            if not (tn[j, k] <= radius[j]):
                ok = False
        out[j] = ok
    return out


def sphere_rows(centers: np.ndarray, radius: float, level: float = Sphere.level) -> np.ndarray:
    """Object rows (Q, _NPAR) of spheres of one ``radius`` [m] and grey ``level`` centred at
    ``centers`` (Q, 3) in the camera frame: the rows :func:`_occluder_arrays` makes of the
    :class:`Sphere` objects (their box corners are zero: :func:`_scene_kernel` makes them)."""
    rows = np.zeros((centers.shape[0], _NPAR))
    rows[:, 0] = _SPHERE
    rows[:, 1:4] = centers
    rows[:, 4] = radius
    rows[:, 5] = level
    return rows


def box_rows(
    centers: np.ndarray, R: np.ndarray, half: np.ndarray, level: float = Box.level
) -> tuple[np.ndarray, np.ndarray]:
    """Object rows (Q, _NPAR) and corners (Q, 8, 3) of boxes with centres ``centers`` (Q, 3),
    one rotation ``R`` (box frame -> camera frame) and half extents ``half`` (Q, 3): what
    :func:`_occluder_arrays` makes of ``Box(c, he, R)`` objects, value for value (the same
    per-box matrix products, batched)."""
    q = centers.shape[0]
    rows = np.zeros((q, _NPAR))
    rows[:, 0] = _BOX
    rows[:, 1:4] = centers
    rows[:, 4:13] = R.T.ravel()
    rows[:, 13:16] = half
    rows[:, 16] = level
    pts = centers[:, None, :] + (_CUBE[None] * half[:, None, :]) @ R.T
    return rows, pts.reshape(q, 8, 3)


def _occluder_arrays(occluders: Sequence[Sphere | Box]) -> tuple[np.ndarray, np.ndarray]:
    """Object rows (Q, _NPAR) of ``occluders`` and their boxes' corners (Q, 8, 3) (zero for
    spheres: :func:`_scene_kernel` makes theirs)."""
    q = len(occluders)
    rows = np.zeros((q, _NPAR))
    pts = np.zeros((q, 8, 3))
    spheres: list[tuple[float, ...]] = []
    for j, occ in enumerate(occluders):
        if isinstance(occ, Sphere):
            cx, cy, cz = occ.center
            spheres.append((j, _SPHERE, cx, cy, cz, occ.radius, occ.level))
        elif isinstance(occ, Box):
            row = rows[j]
            c = np.asarray(occ.center, dtype=np.float64)
            Rb = np.eye(3) if occ.R is None else np.asarray(occ.R, dtype=np.float64)
            he = np.asarray(occ.half_extents, dtype=np.float64)
            row[0] = _BOX
            row[1:4] = c
            row[4:13] = Rb.T.ravel()  # rows of R^T = box axes in the camera frame
            row[13:16] = he
            row[16] = occ.level
            pts[j] = c + (_CUBE * he) @ Rb.T
        else:
            raise TypeError(f"occluder must be a Sphere or a Box, got {type(occ).__name__}")
    if spheres:
        sp = np.array(spheres, dtype=np.float64)
        rows[sp[:, 0].astype(np.int64), :6] = sp[:, 1:]  # type, centre, radius, grey level
    return rows, pts


def _scene_arrays(
    camera: CameraModel,
    umap: UndistortionMap,
    patterns: Sequence[PatternPose],
    occluders: Sequence[Sphere | Box],
    options: RenderOptions,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The renderer's object rows (_NPAR columns), code words, pixel rects and full-supersample
    flags of the patterns (first, in order) and then the occluders (in order) in the image.

    Built for the whole scene at once (:func:`_scene_arrays_packed`): each value is the float
    operation of the former per-object loop (tests/unit/test_render.py keeps that loop as the
    reference and checks the arrays are bit-identical)."""
    if patterns:
        pat_t = np.array([p.t for p in patterns], dtype=np.float64)
        pat_R = np.array([p.R for p in patterns], dtype=np.float64)
        pat_gp = np.array([_geometry_params(p.geometry) for p in patterns])
        pat_codes = np.array(
            [0 if p.pattern_id is None else code_word(p.pattern_id) for p in patterns], np.int64
        )
    else:
        pat_t, pat_R = np.zeros((0, 3)), np.zeros((0, 3, 3))
        pat_gp, pat_codes = np.zeros((0, 7)), np.zeros(0, np.int64)
    occ_rows, occ_pts = _occluder_arrays(occluders)
    return _scene_arrays_packed(
        camera, umap, pat_t, pat_R, pat_gp, pat_codes, occ_rows, occ_pts, options
    )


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


def _clutter_array(shapes: Sequence[Clutter]) -> np.ndarray:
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


def _merge_rects(rects: list[list[int]], pad: int) -> list[list[int]]:
    """Merge rects (v0, v1, u0, u1) whose ``pad``-grown versions overlap."""
    rs = [list(r) for r in rects]
    changed = True
    while changed:
        changed = False
        out: list[list[int]] = []
        for r in rs:
            for q in out:
                if (
                    r[0] - pad < q[1] + pad
                    and q[0] - pad < r[1] + pad
                    and r[2] - pad < q[3] + pad
                    and q[2] - pad < r[3] + pad
                ):
                    q[0], q[1] = min(q[0], r[0]), max(q[1], r[1])
                    q[2], q[3] = min(q[2], r[2]), max(q[3], r[3])
                    changed = True
                    break
            else:
                out.append(r)
        rs = out
    return rs


def _blur(canvas: np.ndarray, sigma: float, regions: list[list[int]] | None) -> None:
    """Gaussian blur in place (whole image, or only inside ``regions`` grown by 3 sigma)."""
    rad = math.ceil(3.0 * sigma)
    k = 2 * rad + 1
    if regions is None:
        cv2.GaussianBlur(canvas, (k, k), sigma, dst=canvas, borderType=cv2.BORDER_REFLECT)
        return
    h, w = canvas.shape
    grown = [[r[0] - rad, r[1] + rad, r[2] - rad, r[3] + rad] for r in regions]
    for v0, v1, u0, u1 in _merge_rects(grown, rad):
        v0, u0, v1, u1 = max(v0, 0), max(u0, 0), min(v1, h), min(u1, w)
        s0, s1, t0, t1 = max(v0 - rad, 0), min(v1 + rad, h), max(u0 - rad, 0), min(u1 + rad, w)
        src = canvas[s0:s1, t0:t1]
        blurred = cv2.GaussianBlur(src, (k, k), sigma, borderType=cv2.BORDER_REFLECT)
        canvas[v0:v1, u0:u1] = blurred[v0 - s0 : v1 - s0, u0 - t0 : u1 - t0]


def _background(camera: CameraModel, options: RenderOptions) -> np.ndarray:
    if options.background_image is not None:
        img = np.asarray(options.background_image, dtype=np.float32)
        if img.shape != (camera.height, camera.width):
            raise ValueError(
                f"background_image is {img.shape[1]}x{img.shape[0]}, camera is "
                f"{camera.width}x{camera.height}"
            )
        return img.copy()
    return np.full((camera.height, camera.width), options.background, dtype=np.float32)


def _finish_frame(
    camera: CameraModel,
    canvas: np.ndarray,
    options: RenderOptions,
    rng: np.random.Generator | None,
    blur_regions: list[list[int]] | None,
) -> np.ndarray:
    """Blur, illumination, noise and quantisation (module docstring).

    ``blur_regions``: the rects (v0, v1, u0, u1) drawn on a flat background (None: the whole
    canvas may differ from it).  Flat background, illumination 1 and no shot noise (the
    simulator's camera stream): only the drawn rects (grown by the blur radius) go through
    :func:`_finish`; every other pixel is copied from :func:`_flat_bank` at its bank index —
    the same values at a fraction of the cost (one 300 KB copy instead of a noise pass)."""
    if options.blur_sigma > 0:
        _blur(canvas, options.blur_sigma, blur_regions)
    illum = _illumination(
        camera.width,
        camera.height,
        float(options.gradient),
        float(options.gradient_angle_rad),
        float(options.vignetting),
    )
    noisy = options.noise_std > 0 or options.shot_noise > 0
    bank = _noise_bank() if noisy else np.zeros(1, np.float32)
    offset, sign = 0, 1.0
    if noisy:
        rng = rng if rng is not None else np.random.default_rng()
        offset = int(rng.integers(0, bank.shape[0]))
        sign = 1.0 if rng.random() < 0.5 else -1.0
    out = np.empty((camera.height, camera.width), dtype=np.uint8)
    if blur_regions is not None and illum is None and options.shot_noise == 0:
        sigma2 = float(options.noise_std) ** 2
        rad = math.ceil(3.0 * options.blur_sigma) if options.blur_sigma > 0 else 0
        rects = np.array(blur_regions, dtype=np.int64).reshape(-1, 4) + np.array(
            [-rad, rad, -rad, rad], dtype=np.int64
        )
        flat = out.reshape(-1)
        if noisy:
            fb = _flat_bank(float(np.float32(options.background)), sigma2, sign)
            n, nb = flat.shape[0], fb.shape[0]
            first = min(n, nb - offset)
            flat[:first] = fb[offset : offset + first]
            done = first
            while done < n:  # wrap around the bank
                k = min(n - done, nb)
                flat[done : done + k] = fb[:k]
                done += k
        else:
            bg = np.full((1, 1), options.background, dtype=np.float32)
            one = np.empty((1, 1), dtype=np.uint8)
            _finish(bg, bg, False, bank, 0, 1.0, 0.0, 0.0, one)
            flat[:] = one[0, 0]
        _finish_rects(canvas, bank, offset, sign, sigma2, rects, out)
        return out
    _finish(
        canvas,
        illum if illum is not None else canvas,
        illum is not None,
        bank,
        offset,
        sign,
        float(options.noise_std) ** 2,
        float(options.shot_noise),
        out,
    )
    return out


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
    canvas = _background(camera, options)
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
        arr = _clutter_array(clutter)
        _draw_clutter(canvas, arr)
        for c in clutter:
            e = c.radius_px * 1.42 + 2
            regions.append([int(c.v - e), int(c.v + e) + 2, int(c.u - e), int(c.u + e) + 2])
    arrays = _scene_arrays(camera, umap, patterns, occluders, options)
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
    """Ray-cast the scene ``arrays`` (:func:`_scene_arrays`) into ``canvas`` and finish the
    frame (``regions``: rects already drawn, e.g. clutter)."""
    objs, codes, rects, full = arrays
    ss = max(1, int(options.supersample))
    _render_objects(canvas, umap.xy, umap.jac, rects, objs, codes, full, ss)
    regions.extend(rects.tolist())
    blur_regions = None if options.background_image is not None else regions
    return _finish_frame(camera, canvas, options, rng, blur_regions)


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
    rotations ``pat_R`` (P, 3, 3) in the camera frame, their :func:`_geometry_params` rows
    ``pat_gp`` (P, 7) and code words ``pat_codes`` (P,) (0: plain ring), occluder rows
    ``occ_rows`` (Q, _NPAR) and box corners ``occ_pts`` (Q, 8, 3) (:func:`sphere_rows`,
    :func:`box_rows`).  The same pixels as :func:`render` of the equivalent objects.  No
    clutter (random clutter takes its ring ratios from the pattern objects: use :func:`render`)."""
    if options.clutter:
        raise ValueError("render_packed draws no clutter: use render()")
    umap = undistortion_map(camera)
    canvas = _background(camera, options)
    regions: list[list[int]] = []
    arrays = _scene_arrays_packed(
        camera, umap, pat_t, pat_R, pat_gp, pat_codes, occ_rows, occ_pts, options
    )
    return _render_scene(camera, umap, canvas, regions, arrays, options, rng)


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
    canvas = _background(camera, options)
    b = border_squares
    corners_b = (
        np.array([[x, y, 0.0] for x in (-(1 + b), cols + b) for y in (-(1 + b), rows + b)])
        * square_m
    )
    rect = _normalized_bbox(camera, umap, corners_b @ R.T + t)
    if rect is not None:
        _render_board(
            canvas, umap.xy, umap.jac, np.array(rect, dtype=np.int64), R, t, float(square_m),
            cols, rows, float(b), float(options.white), float(options.black),
            max(1, int(options.supersample)),
        )  # fmt: skip
    return _finish_frame(camera, canvas, options, rng, None)


def benchmark(frames: int = 200, seed: int = 0) -> list[dict]:
    """Time :func:`render` (one core) on typical simulator frames; one dict per case with
    ``min_ms``, ``median_ms`` and ``p99_ms`` (used by ``gcs bench render`` and docs/BENCHMARKS.md)."""
    import time

    from gcs.vision.pattern import PatternGeometry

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
    ]
    results = []
    for name, cam, pats, opts in cases:
        render(cam, pats, opts, rng)  # warm-up (JIT cache load, maps)
        ts = np.empty(frames)
        for k in range(frames):
            t0 = time.perf_counter()
            render(cam, pats, opts, rng)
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


def replace_options(options: RenderOptions, **changes: object) -> RenderOptions:
    """A copy of ``options`` with ``changes`` (dataclasses.replace)."""
    import dataclasses

    return dataclasses.replace(options, **changes)
