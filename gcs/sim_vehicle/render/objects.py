"""A scene as the ray caster's object rows: one float64 row of ``NPAR`` columns per pattern or
occluder (column 0 = type: ``RING``, ``SPHERE``, ``BOX``), its ID code word, its pixel rect and
whether it is supersampled in every pixel; plus the camera stream's batched culling test.

Rows of patterns: centre (1:4), R's columns (4:13), squared radii of paper, outer, inner ring and
code annulus (13:18), white/black/back levels (18:21), the inverse of [R_x R_y t] (21:30) and
its validity (30), analytic code edges (31).  Spheres: centre (1:4), radius (4), level (5).
Boxes: centre (1:4), R^T (4:13), half extents (13:16), level (16).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit

from gcs.sim_vehicle.render.lens import UndistortionMap, bbox_kernel
from gcs.sim_vehicle.render.scene import Box, PatternPose, RenderOptions, Sphere
from gcs.vision.camera import CameraModel
from gcs.vision.pattern import PatternGeometry, code_word

# object row types (column 0)
RING, SPHERE, BOX = 0, 1, 2


NPAR = 32


ANALYTIC_CODE_EDGES_PX = 24.0  # smaller patterns supersample their code-sector edges


_CIRCLE = np.linspace(0.0, 2 * math.pi, 48, endpoint=False)


CIRCLE_XY = np.stack([np.cos(_CIRCLE), np.sin(_CIRCLE)], axis=1) / math.cos(math.pi / 48)


CUBE = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
"""The 8 corners of the cube [-1, 1]^3 (occluder bounding boxes)."""


_GEOMETRY_PARAMS: dict[int, tuple[PatternGeometry, tuple[float, ...]]] = {}


def geometry_params(g: PatternGeometry) -> tuple[float, ...]:
    """(rp, ro, rp^2, ro^2, ri^2, code r0^2, code r1^2) of a pattern layout [m, m^2]: paper,
    outer and inner ring radii and the code annulus (the squared radii of an object row).
    Cached by object identity (hashing the frozen dataclass costs more than the arithmetic)."""
    hit = _GEOMETRY_PARAMS.get(id(g))
    if hit is not None and hit[0] is g:
        return hit[1]
    if len(_GEOMETRY_PARAMS) > 256:
        _GEOMETRY_PARAMS.clear()
    params = geometry_params_of(g)
    _GEOMETRY_PARAMS[id(g)] = (g, params)
    return params


def geometry_params_of(g: PatternGeometry) -> tuple[float, ...]:
    assert g.inner_diameter_m is not None and g.code_r0 is not None and g.code_r1 is not None
    ro = 0.5 * g.outer_diameter_m
    rp = (0.5 + g.margin) * g.outer_diameter_m
    return (rp, ro, rp * rp, ro * ro, (0.5 * g.inner_diameter_m) ** 2, (g.code_r0 * ro) ** 2,
            (g.code_r1 * ro) ** 2)  # fmt: skip


@njit(cache=True, error_model="numpy")
def _scene_kernel(pt, pR, pgp, pcode, minv, mok, outline, occ, occ_pts, K, dist, w, h, r_limit,
                  bx0, bx1, by0, by1, white, black, back, fmax, full_px):  # fmt: skip
    """Object rows, code words, pixel rects, full-supersample flags and input indices of a whole scene in one
    compiled call (what :func:`scene_arrays` documents); objects outside the image dropped.

    Patterns: centres ``pt`` (P, 3), rotations ``pR`` (P, 3, 3), :func:`geometry_params`
    rows ``pgp`` (P, 7), code words, ``minv`` (P, 9) the inverse of [R_x R_y t] where ``mok``,
    paper outlines ``outline`` (P, 48, 3).  Occluders: finished rows ``occ`` (Q, NPAR), the
    box corners ``occ_pts`` (Q, 8, 3) (a sphere's corners are made here).  No fast-math: every
    value is the float operation of the per-object code it replaced (bit-identical rows)."""
    npat = pt.shape[0]
    nocc = occ.shape[0]
    m = npat + nocc
    objs = np.zeros((m, NPAR))
    codes = np.zeros(m, np.int64)
    rects = np.zeros((m, 4), np.int64)
    full = np.zeros(m, np.bool_)
    kept = np.zeros(m, np.int64)
    n = 0
    for p in range(npat):
        st, v0, v1, u0, u1 = bbox_kernel(
            outline[p], K, dist, w, h, r_limit, bx0, bx1, by0, by1, 2.0
        )
        if st == 0:
            continue
        objs[n, 0] = RING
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
        objs[n, 31] = 1.0 if size_px >= ANALYTIC_CODE_EDGES_PX else 0.0
        codes[n] = pcode[p]
        rects[n, 0], rects[n, 1], rects[n, 2], rects[n, 3] = v0, v1, u0, u1
        kept[n] = p
        n += 1
    pts = np.empty((8, 3))
    for q in range(nocc):
        if occ[q, 0] == SPHERE:
            r = occ[q, 4]
            for j in range(8):
                for k in range(3):
                    pts[j, k] = occ[q, 1 + k] + r * CUBE[j, k]
        else:
            pts[:, :] = occ_pts[q]
        st, v0, v1, u0, u1 = bbox_kernel(pts, K, dist, w, h, r_limit, bx0, bx1, by0, by1, 2.0)
        if st == 0:
            continue
        objs[n, :] = occ[q]
        rects[n, 0], rects[n, 1], rects[n, 2], rects[n, 3] = v0, v1, u0, u1
        kept[n] = npat + q
        n += 1
    return objs[:n], codes[:n], rects[:n], full[:n], kept[:n]


def scene_arrays_packed(
    camera: CameraModel,
    umap: UndistortionMap,
    pat_t: np.ndarray,
    pat_R: np.ndarray,
    pat_gp: np.ndarray,
    pat_codes: np.ndarray,
    occ_rows: np.ndarray,
    occ_pts: np.ndarray,
    options: RenderOptions,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`scene_arrays` of a scene given as arrays (see :func:`_scene_kernel`): the
    patterns' outlines and ring inverses by batched numpy (the same per-matrix kernels as one
    call each), the rest in one compiled call."""
    npat = pat_t.shape[0]
    if npat:
        # outline: the paper circle (a 48-gon around it) t + rp (cos, sin) @ R[:, :2]^T
        outline = pat_t[:, None, :] + pat_gp[:, 0, None, None] * (
            CIRCLE_XY @ pat_R[:, :, :2].transpose(0, 2, 1)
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
def visible_kernel(t, tn, radius, fpx, min_px, zmin):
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
    """Object rows (Q, NPAR) of spheres of one ``radius`` [m] and grey ``level`` centred at
    ``centers`` (Q, 3) in the camera frame: the rows :func:`occluder_arrays` makes of the
    :class:`Sphere` objects (their box corners are zero: :func:`_scene_kernel` makes them)."""
    rows = np.zeros((centers.shape[0], NPAR))
    rows[:, 0] = SPHERE
    rows[:, 1:4] = centers
    rows[:, 4] = radius
    rows[:, 5] = level
    return rows


def box_rows(
    centers: np.ndarray, R: np.ndarray, half: np.ndarray, level: float = Box.level
) -> tuple[np.ndarray, np.ndarray]:
    """Object rows (Q, NPAR) and corners (Q, 8, 3) of boxes with centres ``centers`` (Q, 3),
    one rotation ``R`` (box frame -> camera frame) and half extents ``half`` (Q, 3): what
    :func:`occluder_arrays` makes of ``Box(c, he, R)`` objects, value for value (the same
    per-box matrix products, batched)."""
    q = centers.shape[0]
    rows = np.zeros((q, NPAR))
    rows[:, 0] = BOX
    rows[:, 1:4] = centers
    rows[:, 4:13] = R.T.ravel()
    rows[:, 13:16] = half
    rows[:, 16] = level
    pts = centers[:, None, :] + (CUBE[None] * half[:, None, :]) @ R.T
    return rows, pts.reshape(q, 8, 3)


def occluder_arrays(occluders: Sequence[Sphere | Box]) -> tuple[np.ndarray, np.ndarray]:
    """Object rows (Q, NPAR) of ``occluders`` and their boxes' corners (Q, 8, 3) (zero for
    spheres: :func:`_scene_kernel` makes theirs)."""
    q = len(occluders)
    rows = np.zeros((q, NPAR))
    pts = np.zeros((q, 8, 3))
    spheres: list[tuple[float, ...]] = []
    for j, occ in enumerate(occluders):
        if isinstance(occ, Sphere):
            cx, cy, cz = occ.center
            spheres.append((j, SPHERE, cx, cy, cz, occ.radius, occ.level))
        elif isinstance(occ, Box):
            row = rows[j]
            c = np.asarray(occ.center, dtype=np.float64)
            Rb = np.eye(3) if occ.R is None else np.asarray(occ.R, dtype=np.float64)
            he = np.asarray(occ.half_extents, dtype=np.float64)
            row[0] = BOX
            row[1:4] = c
            row[4:13] = Rb.T.ravel()  # rows of R^T = box axes in the camera frame
            row[13:16] = he
            row[16] = occ.level
            pts[j] = c + (CUBE * he) @ Rb.T
        else:
            raise TypeError(f"occluder must be a Sphere or a Box, got {type(occ).__name__}")
    if spheres:
        sp = np.array(spheres, dtype=np.float64)
        rows[sp[:, 0].astype(np.int64), :6] = sp[:, 1:]  # type, centre, radius, grey level
    return rows, pts


def scene_arrays(
    camera: CameraModel,
    umap: UndistortionMap,
    patterns: Sequence[PatternPose],
    occluders: Sequence[Sphere | Box],
    options: RenderOptions,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The renderer's object rows (NPAR columns), code words, pixel rects, full-supersample
    flags and input indices (patterns 0..P-1, then occluders P..P+Q-1) of the patterns (first,
    in order) and then the occluders (in order) in the image.

    Built for the whole scene at once (:func:`scene_arrays_packed`): each value is the float
    operation of the former per-object loop (tests/unit/test_render.py keeps that loop as the
    reference and checks the arrays are bit-identical)."""
    if patterns:
        pat_t = np.array([p.t for p in patterns], dtype=np.float64)
        pat_R = np.array([p.R for p in patterns], dtype=np.float64)
        pat_gp = np.array([geometry_params(p.geometry) for p in patterns])
        pat_codes = np.array(
            [0 if p.pattern_id is None else code_word(p.pattern_id) for p in patterns], np.int64
        )
    else:
        pat_t, pat_R = np.zeros((0, 3)), np.zeros((0, 3, 3))
        pat_gp, pat_codes = np.zeros((0, 7)), np.zeros(0, np.int64)
    occ_rows, occ_pts = occluder_arrays(occluders)
    return scene_arrays_packed(
        camera, umap, pat_t, pat_R, pat_gp, pat_codes, occ_rows, occ_pts, options
    )
