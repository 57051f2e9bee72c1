"""Renderer (gcs.sim_vehicle.render): geometry against the forward camera model, occlusion, IDs,
sensor effects.  The checks use CameraModel.project (forward distortion), independent of the
renderer's cached undistortion map."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from gcs.sim_vehicle.render import (
    Box,
    Clutter,
    PatternPose,
    RenderOptions,
    Sphere,
    facing_rotation,
    render,
    render_chessboard,
    undistortion_map,
)
from gcs.vision.camera import CameraModel
from gcs.vision.pattern import PatternGeometry, code_bits

WHITE, BLACK = 230.0, 20.0
CAM = CameraModel.ideal(640, 480, math.radians(70), dist=(-0.3, 0.1, 0.0005, -0.0005, 0.0))
PLAIN = CameraModel.ideal(640, 480, math.radians(70))
G = PatternGeometry(0.18)


def _darkness(img: np.ndarray) -> np.ndarray:
    """Black coverage per pixel for a scene whose background is the paper white."""
    return np.clip((WHITE - img.astype(np.float64)) / (WHITE - BLACK), 0.0, 1.0)


def _polygon_area_centroid(p: np.ndarray) -> tuple[float, float, float]:
    x, y = p[:, 0], p[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    a = 0.5 * cross.sum()
    cx = ((x + x1) * cross).sum() / (6 * a)
    cy = ((y + y1) * cross).sum() / (6 * a)
    return abs(a), cx, cy


def _projected_circle(cam: CameraModel, pose: PatternPose, radius: float, n: int = 2000):
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    pts = pose.t + radius * (np.stack([np.cos(a), np.sin(a)], axis=1) @ pose.R[:, :2].T)
    return cam.project(pts)


def _annulus_moments(cam: CameraModel, pose: PatternPose) -> tuple[float, float, float]:
    ao, cxo, cyo = _polygon_area_centroid(_projected_circle(cam, pose, G.outer_diameter_m / 2))
    ai, cxi, cyi = _polygon_area_centroid(_projected_circle(cam, pose, G.inner_diameter_m / 2))
    a = ao - ai
    return a, (ao * cxo - ai * cxi) / a, (ao * cyo - ai * cyi) / a


def test_undistortion_map_inverts_the_forward_model():
    m = undistortion_map(CAM)
    rng = np.random.default_rng(0)
    v = rng.integers(0, CAM.height, 200)
    u = rng.integers(0, CAM.width, 200)
    back = CAM.normalized_to_pixels(m.xy[v, u])
    assert np.abs(back - np.stack([u, v], axis=1)).max() < 1e-6
    # Jacobian: a small step in pixels moves the ray as the forward model says
    xy = m.xy[v, u]
    J = m.jac[v, u].reshape(-1, 2, 2)
    step = np.array([0.3, -0.2])
    moved = CAM.normalized_to_pixels(xy + J @ step)
    assert np.abs(moved - (np.stack([u, v], axis=1) + step)).max() < 1e-3


@pytest.mark.parametrize(
    ("cam", "t", "tilt"),
    [
        (PLAIN, (0.0, 0.0, 1.0), 0.0),
        (CAM, (0.0, 0.0, 1.5), 0.0),
        (CAM, (0.55, 0.35, 1.3), 0.5),
        (CAM, (-0.7, 0.2, 2.0), 0.6),
    ],
)
def test_black_ring_area_and_centroid_match_projected_circles(cam, t, tilt):
    pose = PatternPose(G, None, facing_rotation(0.2, tilt, 1.0), t)
    img = render(cam, [pose], RenderOptions(background=WHITE, white=WHITE, black=BLACK))
    d = _darkness(img)
    area = d.sum()
    vv, uu = np.mgrid[0 : cam.height, 0 : cam.width]
    cu, cv = (d * uu).sum() / area, (d * vv).sum() / area
    a_true, cu_true, cv_true = _annulus_moments(cam, pose)
    assert area == pytest.approx(a_true, rel=3e-3)
    assert math.hypot(cu - cu_true, cv - cv_true) < 0.02
    # the undistorted image would be clearly different off-axis: the test has teeth
    if cam is CAM and t[0] != 0:
        a_pin, cu_pin, cv_pin = _annulus_moments(PLAIN, pose)
        assert (
            abs(a_pin - a_true) / a_true > 0.02
            or math.hypot(cu_pin - cu_true, cv_pin - cv_true) > 2
        )


def test_distortion_moves_the_outer_edge_where_the_model_says():
    pose = PatternPose(G, None, facing_rotation(), (0.6, 0.0, 1.2))
    opts = RenderOptions(background=WHITE, white=WHITE, black=BLACK, supersample=8)
    img = render(CAM, [pose], opts).astype(float)
    # the ring's right and left outer edges on the image row through its centre
    edge_pts = CAM.project(np.array([[0.6 + 0.09, 0.0, 1.2], [0.6 - 0.09, 0.0, 1.2]]))
    row = round(edge_pts[0, 1])
    assert abs(edge_pts[0, 1] - row) < 0.5  # on the horizon row, y = 0 maps to v = cy
    profile = img[row]
    mid = 0.5 * (WHITE + BLACK)
    for u_true, side in ((edge_pts[0, 0], +1), (edge_pts[1, 0], -1)):
        u0 = round(u_true)
        seg = np.arange(u0 - 4, u0 + 5)
        vals = profile[seg]
        # sub-pixel crossing of the half level
        k = np.nonzero(np.diff(np.sign(vals - mid)))[0][0]
        a, b = vals[k], vals[k + 1]
        u_cross = seg[k] + (mid - a) / (b - a)
        assert abs(u_cross - u_true) < 0.1, (side, u_cross, u_true)
    # with the pinhole model the edge would be several pixels away
    assert abs(PLAIN.project(np.array([[0.69, 0.0, 1.2]]))[0, 0] - edge_pts[0, 0]) > 3


def test_id_code_sectors_are_where_the_pattern_frame_says():
    pose = PatternPose(G, 5, facing_rotation(0.7, 0.3, 2.0), (0.1, -0.05, 0.8))
    img = render(CAM, [pose], RenderOptions())
    bits = code_bits(5)
    rm = 0.5 * (G.code_r0 + G.code_r1) * G.outer_diameter_m / 2
    a = (np.arange(16) + 0.5) * 2 * math.pi / 16
    pts = pose.t + rm * (np.stack([np.cos(a), np.sin(a)], axis=1) @ pose.R[:, :2].T)
    px = np.round(CAM.project(pts)).astype(int)
    vals = img[px[:, 1], px[:, 0]]
    assert np.all(vals[bits] > 200) and np.all(vals[~bits] < 50)
    # a plain ring has no code
    img0 = render(CAM, [PatternPose(G, None, pose.R, pose.t)])
    assert np.all(img0[px[:, 1], px[:, 0]] < 50)


def test_code_runs_counter_clockwise_on_screen_for_facing_rotation():
    pose = PatternPose(G, 0, facing_rotation(), (0.0, 0.0, 1.0))  # ID 0: sectors 0..3 white
    img = render(PLAIN, [pose])
    c = PLAIN.project(pose.t[None])[0]
    r = 0.5 * (G.code_r0 + G.code_r1) * 0.09 * PLAIN.fx
    up_right = img[round(c[1] - r * 0.7), round(c[0] + r * 0.7)]
    down_left = img[round(c[1] + r * 0.7), round(c[0] - r * 0.7)]
    assert up_right > 200 and down_left < 50


def test_nearer_pattern_hides_farther_one_whatever_the_list_order():
    near = PatternPose(G, None, facing_rotation(), (0.0, 0.0, 1.0))
    far = PatternPose(PatternGeometry(0.5), None, facing_rotation(), (0.0, 0.0, 2.0))
    for order in ([near, far], [far, near]):
        img = render(PLAIN, order, RenderOptions(background=128))
        c = PLAIN.project(near.t[None])[0].round().astype(int)
        assert img[c[1], c[0]] == round(WHITE)  # near pattern's inner white disc
        ring = PLAIN.project(np.array([[0.07, 0.0, 1.0]]))[0].round().astype(int)
        assert img[ring[1], ring[0]] == round(BLACK)


def test_occluders_hide_patterns_behind_them_only():
    pose = PatternPose(G, None, facing_rotation(), (0.0, 0.0, 1.5))
    c = PLAIN.project(pose.t[None])[0].round().astype(int)
    front = render(PLAIN, [pose], occluders=[Sphere((0.0, 0.0, 1.0), 0.05, level=77)])
    behind = render(PLAIN, [pose], occluders=[Sphere((0.0, 0.0, 2.0), 0.05, level=77)])
    assert front[c[1], c[0]] == 77 and behind[c[1], c[0]] == round(WHITE)
    box = render(PLAIN, [pose], occluders=[Box((0.0, 0.0, 1.0), (0.02, 0.02, 0.02), level=66)])
    assert box[c[1], c[0]] == 66
    # a rotated box: its footprint moves with the rotation
    Rz = cv2.Rodrigues(np.array([0.0, 0.0, math.pi / 4]))[0]
    rot = render(PLAIN, [], occluders=[Box((0.0, 0.0, 1.0), (0.1, 0.01, 0.01), Rz, level=66)])
    diag = PLAIN.project(np.array([[0.06, 0.06, 0.99]]))[0].round().astype(int)
    axis = PLAIN.project(np.array([[0.08, 0.0, 0.99]]))[0].round().astype(int)
    assert rot[diag[1], diag[0]] == 66 and rot[axis[1], axis[0]] == 128


def test_back_side_shows_plain_paper():
    R = facing_rotation(0.0, math.pi, 0.0)  # turned around: +z away from the camera
    img = render(PLAIN, [PatternPose(G, 3, R, (0.0, 0.0, 1.0))], RenderOptions(back=190))
    c = (round(PLAIN.K[1, 2]), round(PLAIN.K[0, 2]))
    ring = PLAIN.project(np.array([[0.07, 0.0, 1.0]]))[0].round().astype(int)
    assert img[c] == 190 and img[ring[1], ring[0]] == 190


def test_patterns_outside_or_behind_are_skipped_and_straddling_ones_clipped():
    behind = PatternPose(G, None, facing_rotation(), (0.0, 0.0, -1.0))
    outside = PatternPose(G, None, facing_rotation(), (5.0, 0.0, 1.0))
    edge = PatternPose(G, None, facing_rotation(), (0.70, 0.0, 1.0))  # half out of the image
    assert np.all(render(CAM, [behind, outside]) == 128)
    img = render(CAM, [edge])
    inner = CAM.project(np.array([[0.70 - 0.07, 0.0, 1.0]]))[0].round().astype(int)
    assert img[inner[1], inner[0]] == round(BLACK)


def test_noise_blur_gradient_and_determinism():
    opts = RenderOptions(noise_std=4.0)
    a = render(PLAIN, [], opts, np.random.default_rng(3)).astype(float)
    b = render(PLAIN, [], opts, np.random.default_rng(3)).astype(float)
    c = render(PLAIN, [], opts, np.random.default_rng(4)).astype(float)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert a.std() == pytest.approx(4.0, rel=0.05) and a.mean() == pytest.approx(128, abs=0.2)
    g = render(PLAIN, [], RenderOptions(gradient=0.25)).astype(float)
    assert g[:, -1].mean() == pytest.approx(160, abs=1) and g[:, 0].mean() == pytest.approx(
        96, abs=1
    )
    pose = PatternPose(G, None, facing_rotation(), (0.0, 0.0, 1.0))
    sharp = render(PLAIN, [pose]).astype(float)
    blurred = render(PLAIN, [pose], RenderOptions(blur_sigma=1.5)).astype(float)
    assert np.abs(np.diff(blurred, axis=1)).max() < 0.6 * np.abs(np.diff(sharp, axis=1)).max()
    assert abs(blurred.sum() - sharp.sum()) / sharp.sum() < 1e-3  # blur keeps the energy


def test_clutter_is_drawn():
    shapes = (
        Clutter("ring", 100, 100, 30, level=20, inner_ratio=0.7, inner_level=220),
        Clutter("square", 400, 300, 20, level=40, angle_rad=0.3),
    )
    img = render(PLAIN, [], RenderOptions(clutter=shapes))
    assert img[100, 100] == 220 and img[100, 100 + 25] == 20 and img[300, 400] == 40
    rnd = render(PLAIN, [], RenderOptions(clutter=12), np.random.default_rng(1))
    assert (rnd != 128).mean() > 0.01


def test_chessboard_corners_are_found_where_projected():
    R = facing_rotation(0.1, 0.4, 0.5) @ np.diag([1.0, -1.0, -1.0])  # board +z away from camera
    t = np.array([-0.15, -0.08, 0.7])
    img = render_chessboard(CAM, (9, 6), 0.035, R, t, RenderOptions(background=100))
    ok, corners = cv2.findChessboardCorners(img, (9, 6))
    assert ok
    corners = cv2.cornerSubPix(
        img, corners, (5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
    ).reshape(-1, 2)
    obj = np.array([[i * 0.035, j * 0.035, 0.0] for j in range(6) for i in range(9)])
    truth = CAM.project(obj @ R.T + t)
    # OpenCV may number the corners from either end
    if np.abs(corners - truth).max() > np.abs(corners[::-1] - truth).max():
        corners = corners[::-1]
    err = np.linalg.norm(corners - truth, axis=1)
    assert err.max() < 0.25 and err.mean() < 0.06, (err.max(), err.mean())


def test_analytic_coverage_agrees_with_brute_force_supersampling():
    pats = [
        PatternPose(G, i, facing_rotation(0.3 * i, 0.4, i), t)
        for i, t in enumerate([(0, 0, 1.0), (0.6, 0.3, 1.5), (-0.7, -0.3, 2.0), (0.3, -0.4, 4.0)])
    ]
    fast = render(CAM, pats).astype(int)
    brute = render(CAM, pats, RenderOptions(supersample=16, full_supersample_px=1e9)).astype(int)
    diff = np.abs(fast - brute)
    # 6x6 supersampling itself is off by up to ~2 samples (12 levels); the analytic corners of
    # code sectors (product of two edge coverages) by up to ~20 levels in a few pixels
    assert diff.max() <= 24 and (diff > 12).sum() < 20 and diff.mean() < 0.02
    assert (brute != 128).sum() > 10000  # the patterns are really there


def test_pattern_straddling_the_camera_plane_beside_the_camera_draws_nothing():
    """A pattern 4 m to the left whose disc crosses z = 0 must not leak into the image
    (regression: its bounding box became the whole image and grazing rays got coverage)."""
    from gcs.sim_vehicle.render import PatternPose, RenderOptions, render
    from gcs.vision.camera import CameraModel
    from gcs.vision.pattern import PatternGeometry

    cam = CameraModel.ideal(640, 480, np.radians(75), (-0.3, 0.1, 0, 0, 0))
    ang = 0.3
    R = np.array([[0, np.sin(ang), np.cos(ang)], [1, 0, 0], [0, np.cos(ang), -np.sin(ang)]]).T
    pose = PatternPose(PatternGeometry(0.18), 3, R, np.array([-4.4, -0.49, 0.07]))
    opts = RenderOptions()
    empty = render(cam, [], opts, np.random.default_rng(1))
    with_it = render(cam, [pose], opts, np.random.default_rng(1))
    np.testing.assert_array_equal(with_it, empty)


@pytest.mark.parametrize(
    "opts",
    [
        RenderOptions(noise_std=2.0, supersample=3),  # the simulator's camera stream
        RenderOptions(noise_std=3.0, clutter=6),
        RenderOptions(noise_std=2.0, blur_sigma=0.8, background=90.0),
        RenderOptions(),  # noise-free
    ],
)
def test_flat_background_fast_finish_gives_the_full_pass_pixels(opts):
    """The fast finish (background pixels copied from the precomputed noisy-background bank,
    only the drawn rects through the noise pass) gives exactly the pixels of the full pass."""
    from gcs.sim_vehicle.render.clutter import clutter_array, draw_clutter, random_clutter
    from gcs.sim_vehicle.render.effects import blur, finish_frame
    from gcs.sim_vehicle.render.frame import background_canvas
    from gcs.sim_vehicle.render.objects import scene_arrays
    from gcs.sim_vehicle.render.raycast import render_objects
    from gcs.sim_vehicle.render.scene import replace_options
    from gcs.vision.pattern import WHYCON_INNER_OUTER_RATIO

    poses = [
        PatternPose(G, 7, facing_rotation(0.2, 0.3, 1.0), (0.3, -0.1, 1.6)),
        PatternPose(G, 30, facing_rotation(), (-0.4, 0.2, 3.0)),
    ]
    occ = [Sphere((0.25, 0.05, 1.2), 0.05)]
    for seed in range(4):
        # the frame as render() makes it (fast path) ...
        fast = render(CAM, poses, opts, np.random.default_rng(seed), occluders=occ)
        # ... and by hand: same canvas, blur on the same regions, then the full noise pass
        rng = np.random.default_rng(seed)
        umap = undistortion_map(CAM)
        canvas = background_canvas(CAM, opts)
        regions: list[list[int]] = []
        if opts.clutter:
            clutter = random_clutter(
                opts.clutter, CAM.width, CAM.height, rng,
                tuple({WHYCON_INNER_OUTER_RATIO} | {p.geometry.ratio for p in poses}),
            )  # fmt: skip
            draw_clutter(canvas, clutter_array(clutter))
            for c in clutter:
                e = c.radius_px * 1.42 + 2
                regions.append([int(c.v - e), int(c.v + e) + 2, int(c.u - e), int(c.u + e) + 2])
        objs, codes, rects, full, _kept = scene_arrays(CAM, umap, poses, occ, opts)
        render_objects(canvas, umap.xy, umap.jac, rects, objs, codes, full, opts.supersample)
        regions.extend([list(map(int, r)) for r in rects])
        if opts.blur_sigma > 0:
            blur(canvas, opts.blur_sigma, regions)
        slow = finish_frame(
            CAM, canvas, replace_options(opts, blur_sigma=0.0), rng, None
        )  # blur_regions None: every pixel through the full pass
        np.testing.assert_array_equal(fast, slow)
        assert (fast != fast[0, 0]).any()


def _scene_arrays_reference(camera, umap, patterns, occluders, options):
    """A per-object scene builder, written object by object as a plain transcription of the
    row layout: the reference the batched :func:`scene_arrays` must match bit for bit."""
    from gcs.sim_vehicle.render import lens as L
    from gcs.sim_vehicle.render import objects as O
    from gcs.vision.pattern import code_word

    rows, codes, rects, full = [], [], [], []
    for p in patterns:
        g = p.geometry
        ro = 0.5 * g.outer_diameter_m
        rp = (0.5 + g.margin) * g.outer_diameter_m
        ring = p.t + rp * (O.CIRCLE_XY @ p.R[:, :2].T)
        rect = L.normalized_bbox(camera, umap, ring)
        if rect is None:
            continue
        row = np.zeros(O.NPAR)
        row[0] = O.RING
        row[1:4] = p.t
        row[4:7] = p.R[:, 0]
        row[7:10] = p.R[:, 1]
        row[10:13] = p.R[:, 2]
        row[13] = rp * rp
        row[14] = ro * ro
        row[15] = (0.5 * g.inner_diameter_m) ** 2
        row[16] = (g.code_r0 * ro) ** 2
        row[17] = (g.code_r1 * ro) ** 2
        row[18], row[19], row[20] = options.white, options.black, options.back
        M = np.stack([p.R[:, 0], p.R[:, 1], p.t], axis=1)
        if abs(np.linalg.det(M)) > 1e-9:
            row[21:30] = np.linalg.inv(M).ravel()
            row[30] = 1.0
        rows.append(row)
        codes.append(0 if p.pattern_id is None else code_word(p.pattern_id))
        rects.append(rect)
        z = max(float(p.t[2]), 1e-6)
        size_px = 2 * ro * max(camera.fx, camera.fy) / z
        full.append(size_px < options.full_supersample_px)
        row[31] = 1.0 if size_px >= O.ANALYTIC_CODE_EDGES_PX else 0.0
    for occ in occluders:
        row = np.zeros(O.NPAR)
        c = np.asarray(occ.center, dtype=np.float64)
        if isinstance(occ, Sphere):
            row[0] = O.SPHERE
            row[1:4] = c
            row[4] = occ.radius
            row[5] = occ.level
            corners = c + occ.radius * O.CUBE
        else:
            Rb = np.eye(3) if occ.R is None else np.asarray(occ.R, dtype=np.float64)
            he = np.asarray(occ.half_extents, dtype=np.float64)
            row[0] = O.BOX
            row[1:4] = c
            row[4:13] = Rb.T.ravel()
            row[13:16] = he
            row[16] = occ.level
            corners = c + (O.CUBE * he) @ Rb.T
        rect = L.normalized_bbox(camera, umap, corners)
        if rect is None:
            continue
        rows.append(row)
        codes.append(0)
        rects.append(rect)
        full.append(False)
    if not rows:
        return (np.zeros((0, O.NPAR)), np.zeros(0, np.int64), np.zeros((0, 4), np.int64),
                np.zeros(0, np.bool_))  # fmt: skip
    return (np.array(rows), np.array(codes, dtype=np.int64), np.array(rects, dtype=np.int64),
            np.array(full, dtype=np.bool_))  # fmt: skip


def test_batched_scene_arrays_are_bit_identical_to_the_per_object_builder():
    from gcs.sim_vehicle.render.objects import scene_arrays

    rng = np.random.default_rng(3)
    umap = undistortion_map(CAM)
    geos = [G, PatternGeometry(0.12, 0.05), PatternGeometry(0.3, margin=0.3)]
    opts = RenderOptions(white=221.0, black=13.0, back=190.0, full_supersample_px=15.0)
    kinds = set()
    for _ in range(60):
        pats = []
        for _ in range(int(rng.integers(0, 8))):
            # in front, beside, behind the camera and edge-on ones (det of [R_x R_y t] ~ 0)
            t = rng.uniform([-3, -2, -1], [3, 2, 12])
            R = facing_rotation(*rng.uniform([-3, 0, -3], [3, 1.6, 3]))
            if rng.random() < 0.15:  # edge-on: the centre in the printed plane
                t[2] = abs(t[2]) + 1.0
                x = t / np.linalg.norm(t)
                n = np.cross(x, rng.normal(size=3))
                n /= np.linalg.norm(n)
                R = np.column_stack([x, np.cross(n, x), n])
            pid = None if rng.random() < 0.2 else int(rng.integers(0, 71))
            pats.append(PatternPose(geos[int(rng.integers(0, 3))], pid, R, t))
        occ: list = []
        for _ in range(int(rng.integers(0, 6))):
            c = tuple(rng.uniform([-3, -2, -1], [3, 2, 12]))
            if rng.random() < 0.6:
                occ.append(Sphere(c, float(rng.uniform(0.05, 0.5)), float(rng.uniform(0, 255))))
            else:
                Rb = None if rng.random() < 0.3 else facing_rotation(*rng.uniform(-2, 2, 3))
                occ.append(Box(c, tuple(rng.uniform(0.05, 1.0, 3)), Rb, float(rng.uniform(0, 99))))
        got = scene_arrays(CAM, umap, pats, occ, opts)
        ref = _scene_arrays_reference(CAM, umap, pats, occ, opts)
        for a, b in zip(got[:4], ref, strict=True):
            assert a.dtype == b.dtype and a.shape == b.shape
            assert a.tobytes() == b.tobytes()
        kinds.update(int(k) for k in got[0][:, 0])
        kinds.update(f"full{int(f)}" for f in got[3])
        kinds.update("edge-on" for r in got[0] if r[0] == 0 and r[30] == 0)
    # the sample covered rings, spheres, boxes, small and large rings, and edge-on rings
    assert {0, 1, 2, "full0", "full1", "edge-on"} <= kinds
