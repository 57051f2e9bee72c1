"""The simulator camera's scene side (in process): batched rotations, cheap culling that changes
no pixel, per-exposure deterministic frames, and the render worker loop on a pickled rig."""

from __future__ import annotations

import math
import pickle
import threading

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.geometry import rotation_zyx
from gcs.sim_vehicle import camera_stream as cs
from gcs.sim_vehicle.world import World

ANGLE = st.floats(-math.pi, math.pi, allow_nan=False)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(ANGLE, ANGLE, ANGLE), min_size=1, max_size=5))
def test_batched_rotations_match_geometry(angles):
    att = np.array(angles)
    R = cs.rotations_zyx(att)
    for a, r in zip(angles, R, strict=True):
        np.testing.assert_allclose(r, rotation_zyx(*a), atol=1e-12)


def _rig(n: int) -> cs.CameraRig:
    return cs.CameraRig.from_world(World.simple(n, seed=3))


def _unculled_scene(rig: cs.CameraRig, i: int, pos: np.ndarray, att: np.ndarray):
    """The scene without culling: every pattern in front of the camera and every body sphere
    (a plain transcription, rotation by rotation)."""
    from gcs.sim_vehicle.render import PatternPose, Sphere

    Rwb = [rotation_zyx(*a) for a in att]
    c = rig.cams[i]
    Rwc = Rwb[i] @ c.R_body_cam
    cw = pos[i] + Rwb[i] @ c.t_body_cam
    pats, occ = [], []
    for j in range(rig.n):
        if j == i:
            continue
        p = rig.pats[j]
        t = Rwc.T @ (pos[j] + Rwb[j] @ p.t_body_pat - cw)
        if t[2] > 0.05:
            pats.append(PatternPose(p.geometry, p.pattern_id, Rwc.T @ Rwb[j] @ p.R_body_pat, t))
        tb = Rwc.T @ (pos[j] - cw)
        if tb[2] > cs.BODY_RADIUS_M:
            occ.append(Sphere(tuple(tb), cs.BODY_RADIUS_M))
    return pats, occ


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_culling_changes_no_pixel(seed):
    from gcs.sim_vehicle.render import render

    rng = np.random.default_rng(seed)
    n = 6
    rig = _rig(n)
    # vehicle 0 at the origin looking north; the others around it within 12 m (so none is
    # smaller than MIN_OBJECT_PX), many beside or behind the camera (a sample of scenes: the
    # renderer gets fewer objects, never another image)
    pos = np.zeros((n, 3))
    r, a = rng.uniform(1.5, 12, size=n - 1), rng.uniform(-math.pi, math.pi, size=n - 1)
    pos[1:, 0], pos[1:, 1] = r * np.cos(a), r * np.sin(a)  # 1.5 m .. 12 m away
    pos[1:, 2] = rng.uniform(-2, 0.5, size=n - 1)
    pos[1] = [2.0, 0.2, -0.1]  # one certainly in view
    att = rng.uniform(-0.3, 0.3, size=(n, 3))
    att[1:, 2] = rng.uniform(-math.pi, math.pi, size=n - 1)
    att[1, 2] = math.pi  # facing the camera
    pats, occ = rig.scene(0, pos, att)
    full_pats, full_occ = _unculled_scene(rig, 0, pos, att)
    assert len(pats) <= len(full_pats) and len(occ) <= len(full_occ)
    cam = rig.cams[0].camera
    a = render(cam, pats, rig.options(), rig.frame_rng(0, 7), occluders=occ)
    b = render(cam, full_pats, rig.options(), rig.frame_rng(0, 7), occluders=full_occ)
    np.testing.assert_array_equal(a, b)


def test_culling_drops_objects_outside_the_frustum_and_tiny_ones():
    rig = _rig(4)
    pos = np.array([[0, 0, -1.0], [3, 0, -1.0], [0, 5, -1.0], [80, 0, -1.0]])
    att = np.zeros((4, 3))
    att[1:, 2] = math.pi
    pats, occ = rig.scene(0, pos, att)
    full_pats, _ = _unculled_scene(rig, 0, pos, att)
    # 1: in front (kept); 2: 90 deg to the right (outside the 70 deg FOV); 3: 80 m ahead (a
    # 0.18 m pattern is ~1.1 px there, below MIN_OBJECT_PX)
    assert len(full_pats) == 2 and len(pats) == 1
    assert abs(pats[0].t[2] - 3.0) < 1e-9  # 3 m ahead, pattern 0.1 m behind, camera 0.1 m ahead
    assert len(occ) == 1


def test_frames_are_a_function_of_seed_vehicle_exposure_and_state():
    rig = _rig(2)
    pos = np.array([[0, 0, -1.0], [2.5, 0, -1.0]])
    att = np.array([[0, 0, 0], [0, 0, math.pi]])
    a = rig.render(0, pos, att, 5)
    assert np.array_equal(a, rig.render(0, pos, att, 5))
    assert not np.array_equal(a, rig.render(0, pos, att, 6))  # other noise
    # the other vehicle's pattern is in the middle of the image (dark ring on white paper)
    assert a[230:250, 300:340].min() < 60 and a.mean() > 100
    occluded = rig.render(0, pos, att, 5, occlusion=0.5)
    assert (occluded[240:, :] == 40).all() and np.array_equal(occluded[:240], a[:240])


def test_worker_loop_renders_the_same_bytes_as_inline_from_a_pickled_rig():
    import multiprocessing as mp

    from gcs.sim_vehicle.render.camera_model import CameraModelParams, Exposure

    rig = _rig(3)
    rig.models = [CameraModelParams.sharp(), CameraModelParams(), CameraModelParams()]
    pos = np.array([[0, 0, -1.0], [2.0, 0.3, -1.1], [4.0, -0.5, -0.9]])
    att = np.array([[0.05, 0, 0], [0, 0, math.pi], [0, 0.1, 3.0]])
    vel = np.array([[0.2, 0, 0], [0, 1.0, 0], [0, 0, 0.3]])
    rate = np.array([[0.3, 0.2, 0.5], [0, 0, 0], [0, 0, 0]])
    ex = Exposure(0.015, 2.0)
    frames = mp.RawArray("B", 2 * rig.frame_bytes())
    parent, child = mp.Pipe()
    th = threading.Thread(
        target=cs._worker_main, args=(child, pickle.loads(pickle.dumps(rig)), frames,
                                      rig.frame_bytes()), daemon=True,
    )  # fmt: skip
    th.start()
    try:
        assert parent.poll(60) and parent.recv() == ("ready", None)
        parent.send((7, 1, 0, pos, att, 11, 0.0, None, None, None))
        parent.send((8, 0, 1, pos, att, 3, 0.25, vel, rate, ex))
        assert parent.poll(30)
        jid, err, cpu_s = parent.recv()
        assert (jid, err) == (7, None) and cpu_s >= 0
        assert parent.poll(30)
        assert parent.recv()[:2] == (8, None)
        buf = np.frombuffer(frames, dtype=np.uint8)
        fb = rig.frame_bytes()
        np.testing.assert_array_equal(
            buf[fb : 2 * fb].reshape(480, 640), rig.render(0, pos, att, 11)
        )
        np.testing.assert_array_equal(
            buf[:fb].reshape(480, 640), rig.render(1, pos, att, 3, 0.25, vel, rate, ex)
        )
        parent.send((9, 0, 7, pos, att, 0, 0.0, None, None, None))  # index out of range: reported
        assert parent.poll(30)
        jid, err, _ = parent.recv()
        assert jid == 9 and err and "IndexError" in err
    finally:
        parent.send(None)
        th.join(10)
    assert not th.is_alive()


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_packed_scene_is_bit_identical_to_the_object_scene(seed):
    """CameraRig.scene_packed (arrays straight to the renderer) against scene() + the
    renderer's object-to-array step: every array bit for bit, and the same pixels; random
    states of 7 vehicles around the camera, plain and coded static patterns and boxes."""
    from gcs.sim_vehicle.render import render, undistortion_map
    from gcs.sim_vehicle.render.objects import scene_arrays, scene_arrays_packed
    from gcs.sim_vehicle.world import StaticPatternPose
    from gcs.vision.pattern import PatternGeometry

    rng = np.random.default_rng(seed)
    n = 7
    rig = _rig(n)
    for k in range(4):  # statics in front of and around vehicle 0 (some culled)
        R = rotation_zyx(*rng.uniform(-math.pi, math.pi, 3))
        p = np.array([rng.uniform(-2, 8), rng.uniform(-4, 4), rng.uniform(-2, 0)])
        sp = StaticPatternPose(p, R, 0.3, 0.12, None if k == 0 else int(rng.integers(0, 70)))
        rig.statics.append((PatternGeometry(sp.outer_diameter_m, sp.inner_diameter_m), sp))
    for _ in range(3):
        c = np.array([rng.uniform(-10, 10), rng.uniform(-10, 10), -1.0])
        rig.boxes.append((c, rng.uniform(0.2, 1.5, 3)))
    opts = rig.options()
    for _ in range(6):
        pos = np.zeros((n, 3))
        r, a = rng.uniform(1.0, 10, size=n), rng.uniform(-1.2, 1.2, size=n)
        pos[:, 0], pos[:, 1] = r * np.cos(a), r * np.sin(a)
        pos[:, 2] = rng.uniform(-2, 0.3, size=n)
        pos[0] = 0.0
        att = rng.uniform(-0.4, 0.4, size=(n, 3))
        att[:, 2] = rng.uniform(-math.pi, math.pi, size=n)
        for i in range(2):
            cam = rig.cams[i].camera
            umap = undistortion_map(cam)
            pats, occ = rig.scene(i, pos, att)
            packed = rig.scene_packed(i, pos, att)
            assert packed[0].shape[0] == len(pats) and packed[4].shape[0] == len(occ)
            ref = scene_arrays(cam, umap, pats, occ, opts)
            got = scene_arrays_packed(cam, umap, *packed, opts)
            for x, y in zip(ref, got, strict=True):
                assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
            img = render(cam, pats, opts, rig.frame_rng(i, 3), occluders=occ)
            np.testing.assert_array_equal(rig.render(i, pos, att, 3), img)
