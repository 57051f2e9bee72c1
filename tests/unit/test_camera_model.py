"""The simulated camera model measured back from rendered frames: blur from edge spread
functions (optics, defocus, motion), noise variance against grey level (shot + read noise),
the auto exposure's step response, and image motion from the vehicles' motion."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from gcs.sim_vehicle.render import PatternPose, RenderOptions, facing_rotation, render
from gcs.sim_vehicle.render.camera_model import (
    AutoExposure,
    CameraModelParams,
    Exposure,
    body_rates,
    image_motion_px,
    split_exposure,
)
from gcs.sim_vehicle.render.effects import smear_kernel
from gcs.vision.camera import CameraModel
from gcs.vision.pattern import PatternGeometry

CAM = CameraModel.ideal(640, 480, math.radians(70))
BIG = PatternGeometry(1.0)  # outer radius 0.5 m: at 1 m its edge is f/2 px right of the centre


def _edge_variance(img: np.ndarray, u_edge: float, rows: slice) -> float:
    """Variance [px^2] of the line spread function across the near-vertical edge at column
    ``u_edge`` (the derivative of the edge profile, averaged over ``rows``)."""
    prof = img[rows].astype(np.float64).mean(axis=0)
    u0 = round(u_edge)
    seg = prof[u0 - 15 : u0 + 16]
    lsf = np.abs(np.diff(seg))
    x = np.arange(lsf.size) + 0.5
    mu = (lsf * x).sum() / lsf.sum()
    return float((lsf * (x - mu) ** 2).sum() / lsf.sum())


def _big_edge(options: RenderOptions, motion_px=None) -> tuple[np.ndarray, float]:
    z = 1.0
    pose = PatternPose(BIG, None, facing_rotation(), np.array([0.0, 0.0, z]))
    img = render(CAM, [pose], options, np.random.default_rng(0), motion_px=motion_px)
    u_edge = CAM.K[0, 2] + CAM.fx * 0.5 * BIG.outer_diameter_m / z
    return img, u_edge


ROWS = slice(235, 246)
SAMPLING = 2.0 / 12.0  # the pixel's box filter and the finite difference add 1/12 px^2 each


@pytest.mark.parametrize("sigma", [0.8, 1.6])
def test_optics_blur_is_measured_back_from_the_edge_spread(sigma):
    img, u = _big_edge(RenderOptions(white=230, black=20, background=230, blur_sigma=sigma))
    var = _edge_variance(img, u, ROWS) - SAMPLING
    assert math.sqrt(var) == pytest.approx(sigma, rel=0.08)


def test_defocus_blur_follows_the_thin_lens_disc():
    """Aperture A, focus F: a disc of A f_px |1/z - 1/F| px, drawn as a Gaussian of a quarter
    of it; the object at 1 m with a 5 mm aperture focused at 0.3 m."""
    opts = RenderOptions(
        white=230, black=20, background=230, aperture_diameter_m=5e-3, focus_distance_m=0.3
    )
    img, u = _big_edge(opts)
    want = 0.25 * 5e-3 * max(CAM.fx, CAM.fy) * abs(1 / 1.0 - 1 / 0.3)
    var = _edge_variance(img, u, ROWS) - SAMPLING
    assert want > 1.0
    assert var == pytest.approx(want**2, rel=0.1)


@pytest.mark.parametrize("motion", [4.0, 8.0])
def test_motion_blur_along_the_motion_widens_the_edge_by_a_box(motion):
    """Motion of d px across an edge adds a box of width d (variance d^2/12); motion along
    the edge leaves it as sharp as it was."""
    opts = RenderOptions(white=230, black=20, background=230, blur_sigma=0.5)
    across, u = _big_edge(opts, np.array([[motion, 0.0]]))
    along, _ = _big_edge(opts, np.array([[0.0, motion]]))
    still, _ = _big_edge(opts)
    floor = 0.5**2 + 0.25**2 + SAMPLING
    assert _edge_variance(across, u, ROWS) == pytest.approx(floor + motion**2 / 12, rel=0.1)
    assert _edge_variance(along, u, ROWS) == pytest.approx(_edge_variance(still, u, ROWS), abs=0.1)


def test_smear_kernel_is_normalised_and_centred():
    k = smear_kernel(0.7, 5.0, -3.0)
    v, u = np.mgrid[: k.shape[0], : k.shape[1]] - k.shape[0] // 2
    assert k.sum() == pytest.approx(1.0, abs=1e-5)
    assert (k * u).sum() == pytest.approx(0.0, abs=1e-4)
    assert (k * v).sum() == pytest.approx(0.0, abs=1e-4)
    # second moment along the segment: sigma^2 + L^2/12 of the sampled segment
    d = np.array([5.0, -3.0]) / math.hypot(5, 3)
    var = (k * (u * d[0] + v * d[1]) ** 2).sum()
    assert var == pytest.approx(0.7**2 + 34 / 12, rel=0.05)


def test_noise_variance_grows_linearly_with_the_grey_level():
    """Shot + read noise: var(I) = read^2 + shot * I (+ 1/12 of rounding)."""
    read, shot = 1.5, 0.08
    levels = np.array([20.0, 60.0, 110.0, 160.0, 210.0])
    var = []
    for lv in levels:
        opts = RenderOptions(background=lv, noise_std=read, shot_noise=shot)
        img = render(CAM, [], opts, np.random.default_rng(int(lv)))
        var.append(img.astype(np.float64).var())
    slope, icpt = np.polyfit(levels, np.array(var), 1)
    assert slope == pytest.approx(shot, rel=0.05)
    assert icpt == pytest.approx(read**2 + 1 / 12, rel=0.1)


def test_camera_model_noise_scales_with_the_gain():
    """At analog gain g the shot variance per grey level is g * conversion gain and the read
    noise g * read noise; the exposure gain keeps the levels where auto exposure put them."""
    p = CameraModelParams(read_noise_grey=1.2, conversion_gain_grey_per_electron=0.04)
    o1 = p.options(RenderOptions(), Exposure(0.01, 1.0))
    o3 = p.options(RenderOptions(), Exposure(0.01, 3.0))
    assert o3.shot_noise == pytest.approx(3 * o1.shot_noise)
    assert o3.noise_std == pytest.approx(3 * o1.noise_std)
    assert o3.exposure_gain == pytest.approx(3 * o1.exposure_gain)
    assert o1.exposure_gain == pytest.approx(0.01 / p.scene_exposure_s)


def test_sharp_model_is_the_flat_noisy_frame():
    p = CameraModelParams.sharp(2.0)
    o = p.options(RenderOptions(supersample=3), p.initial_exposure())
    assert o == RenderOptions(supersample=3, noise_std=2.0, focus_distance_m=2.0)


def test_auto_exposure_step_response_is_a_first_order_lag():
    """The scene gets 2x brighter at t = 0: the log-exposure error decays as exp(-t/tau),
    one frame behind (each frame is metered for the next)."""
    tau, fps = 0.2, 30.0
    p = CameraModelParams(ae_time_constant_s=tau, exposure_max_s=1.0, gain_max=1.0)
    ae = AutoExposure(p)
    brightness = 110.0 / p.scene_exposure_s  # grey level per second of exposure

    def mean(e: Exposure, b: float) -> float:
        return b * e.total_s

    t = 0.0
    for _ in range(60):  # settle
        ae.meter(mean(ae.exposure, brightness), t)
        t += 1 / fps
    e0 = ae.exposure.total_s
    assert mean(ae.exposure, brightness) == pytest.approx(110.0, rel=1e-3)
    errs = []
    for _ in range(30):
        ae.meter(mean(ae.exposure, 2 * brightness), t)
        t += 1 / fps
        errs.append(math.log(ae.exposure.total_s / (e0 / 2)))
    n = np.arange(1, 31)
    np.testing.assert_allclose(errs, math.log(2) * np.exp(-n / fps / tau), rtol=1e-6)
    assert errs[round(tau * fps) - 1] == pytest.approx(math.log(2) / math.e, rel=1e-6)


def test_exposure_time_first_then_gain():
    assert split_exposure(0.01, 0.02, 4.0) == Exposure(0.01, 1.0)
    assert split_exposure(0.05, 0.02, 4.0) == Exposure(0.02, 2.5)
    assert split_exposure(1.0, 0.02, 4.0) == Exposure(0.02, 4.0)


def test_image_motion_of_a_sideways_target_and_a_turning_camera():
    # target 2 m ahead moving right at 1 m/s for 10 ms: f * v * T / z
    d = image_motion_px(np.array([[0.0, 0.0, 2.0]]), np.array([[1.0, 0.0, 0.0]]), 400, 400, 0.01)
    np.testing.assert_allclose(d, [[2.0, 0.0]])
    # yawing at 1 rad/s (level): body rates = Euler rates
    w = body_rates(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(w, [[0.0, 0.0, 1.0]])


def test_camera_stream_motion_blur_from_the_vehicles_velocities():
    """The rig's image motion of the other vehicle's pattern: the target flying sideways at
    v (NED east) seen by a forward camera: f v T / z to the right."""
    from gcs.sim_vehicle.camera_stream import CameraRig
    from gcs.sim_vehicle.world import World

    w = World.simple(2, dt=0.01, seed=1)
    rig = CameraRig.from_world(w)
    pos = np.array([[0.0, 0.0, -1.0], [2.0, 0.0, -1.0]])
    att = np.zeros((2, 3))  # vehicle 1's pattern (on its back) faces vehicle 0's camera
    vel = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    arrays, motion = rig.scene_moving(0, pos, att, vel, np.zeros((2, 3)), 0.01)
    assert arrays[0].shape[0] == 1 and motion is not None
    z = arrays[0][0, 2]
    cam = rig.cams[0].camera
    assert motion[0, 0] == pytest.approx(cam.fx * 1.0 * 0.01 / z, rel=1e-6)
    assert abs(motion[0, 1]) < 1e-9
    # the camera yawing right at 1 rad/s sweeps the scene left by about f * 1 * T
    rate = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    _, turning = rig.scene_moving(0, pos, att, np.zeros((2, 3)), rate, 0.01)
    assert turning[0, 0] == pytest.approx(-cam.fx * 0.01, rel=0.1)


def test_realistic_model_frames_are_deterministic_per_exposure():
    from gcs.sim_vehicle.camera_stream import CameraRig
    from gcs.sim_vehicle.world import World

    w = World.simple(2, dt=0.01, seed=3)
    rig = CameraRig.from_world(w)
    rig.models = [CameraModelParams()] * 2
    pos = np.array([[0.0, 0.0, -1.0], [2.0, 0.3, -1.2]])
    att = np.array([[0.1, 0.0, 0.0], [0.0, 0.05, math.pi]])
    vel = np.array([[0.3, 0.0, 0.0], [0.0, 1.0, 0.0]])
    rate = np.array([[0.2, 0.5, 0.1], [0.0, 0.0, 0.0]])
    e = Exposure(0.012, 1.5)
    a = rig.render(0, pos, att, 7, 0.0, vel, rate, e)
    b = rig.render(0, pos, att, 7, 0.0, vel, rate, e)
    still = rig.render(0, pos, att, 7, 0.0, np.zeros((2, 3)), np.zeros((2, 3)), e)
    np.testing.assert_array_equal(a, b)
    assert (a != still).any()


def test_config_fields_validate_ranges():
    from pydantic import ValidationError

    from gcs.config import CameraSimConfig

    assert CameraSimConfig().model == "realistic"
    for bad in (
        {"optics_blur_sigma_px": -1},
        {"exposure_max_s": 0},
        {"gain_max": 0.5},
        {"ae_target_grey": 300},
        {"model": "pinhole"},
    ):
        with pytest.raises(ValidationError):
            CameraSimConfig(**bad)
    fields = {f.name for f in dataclasses.fields(CameraModelParams)} - {"fixed_noise_grey"}
    assert fields == set(CameraSimConfig.model_fields)


def test_config_defaults_are_the_model_defaults():
    from gcs.config import CameraSimConfig
    from gcs.sim_vehicle.camera_stream import camera_model_params

    assert camera_model_params(CameraSimConfig()) == CameraModelParams()
    sharp = camera_model_params(CameraSimConfig(model="sharp"))
    assert sharp == CameraModelParams.sharp(2.0)
