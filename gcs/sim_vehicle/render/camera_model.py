"""The simulated camera as a device: optics, sensor and auto exposure, turned into the
:class:`~.scene.RenderOptions` of each frame.

A frame is exposed for ``exposure_s`` at analog gain ``gain``.  The scene's grey levels
(:class:`~.scene.RenderOptions` ``white``, ``black``, ``background``) are what the sensor reads
at unity gain after ``scene_exposure_s`` (the light level of the scene), so a frame's levels are
scaled by ``exposure_gain = exposure_s * gain / scene_exposure_s`` and saturate at 255.

* **Optics**: a Gaussian of ``optics_blur_sigma_px`` (lens MTF, Bayer-free mono sensor), thin-
  lens defocus of an ``aperture_diameter_m`` lens focused at ``focus_distance_m`` (per object,
  from its depth), vignetting darkening the corners by ``vignetting_corner_fraction``.
* **Motion blur**: each object's image motion during ``exposure_s`` (the camera's and the
  object's velocities and the camera's rotation; :func:`image_motion_px`), per object.
* **Sensor noise**: photon shot noise and read noise.  An output grey level I is
  ``gain * g * n`` for n photo-electrons (``g`` = ``conversion_gain_grey_per_electron``), so
  its variance is ``gain * g * I`` (shot) plus ``(gain * read_noise_grey)^2`` (read noise,
  referred to the output at unity gain); rounding adds the 1/12 grey^2 of quantisation.
* **Auto exposure** (:class:`AutoExposure`): the mean grey level of each delivered frame is
  metered, and the exposure (time first, up to ``exposure_max_s``, then gain up to
  ``gain_max``) moves towards the one that brings the mean to ``ae_target_grey`` as a first-
  order lag of time constant ``ae_time_constant_s`` in log exposure, one frame late (the frame
  being read out is metered while the next is exposed).

``CameraModelParams.sharp()`` is the flattering camera: no blur, no motion, no vignetting,
a fixed exposure, additive noise only.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from gcs.sim_vehicle.render.scene import RenderOptions


@dataclass(frozen=True)
class CameraModelParams:
    """The simulated camera's imaging parameters (module docstring; units in the names).

    Defaults: the Caspa VGA camera (Aptina MT9V032-class 1/3" mono sensor, 6 um pixels, a
    2.5 mm f/2 lens focused at 2 m) in an indoor lab, chosen so that the simulated Table 1
    repeatability and the in-flight relative-distance errors land in the paper's ranges
    (docs/BENCHMARKS.md, "Camera model")."""

    model: str = "realistic"
    optics_blur_sigma_px: float = 0.7
    focus_distance_m: float = 2.0
    aperture_diameter_m: float = 1.25e-3
    vignetting_corner_fraction: float = 0.25
    motion_blur: bool = True
    read_noise_grey: float = 1.5
    conversion_gain_grey_per_electron: float = 0.04
    scene_exposure_s: float = 0.07
    exposure_max_s: float = 0.02
    gain_max: float = 4.0
    auto_exposure: bool = True
    ae_target_grey: float = 110.0
    ae_time_constant_s: float = 0.25
    fixed_noise_grey: float = 0.0
    """Additive noise of the sharp model [grey levels] (0 for the realistic model, whose noise
    is shot + read noise)."""

    @classmethod
    def sharp(cls, noise_grey: float = 2.0) -> CameraModelParams:
        """The flattering camera: sharp, still, flat, fixed exposure, additive noise only."""
        return cls(
            model="sharp", optics_blur_sigma_px=0.0, aperture_diameter_m=0.0,
            vignetting_corner_fraction=0.0, motion_blur=False, read_noise_grey=0.0,
            conversion_gain_grey_per_electron=0.0, auto_exposure=False,
            fixed_noise_grey=noise_grey,
        )  # fmt: skip

    @classmethod
    def named(cls, model: str) -> CameraModelParams:
        if model == "sharp":
            return cls.sharp()
        if model == "realistic":
            return cls()
        raise ValueError(f"camera model must be realistic or sharp, got {model!r}")

    def options(self, base: RenderOptions, exposure: Exposure) -> RenderOptions:
        """``base`` (scene levels, supersampling) with this camera's effects for a frame taken
        with ``exposure``."""
        g = exposure.gain
        return dataclasses.replace(
            base,
            noise_std=math.hypot(g * self.read_noise_grey, self.fixed_noise_grey),
            shot_noise=g * self.conversion_gain_grey_per_electron,
            blur_sigma=self.optics_blur_sigma_px,
            vignetting=self.vignetting_corner_fraction,
            exposure_gain=exposure.exposure_s * g / self.scene_exposure_s,
            focus_distance_m=self.focus_distance_m,
            aperture_diameter_m=self.aperture_diameter_m,
        )

    def initial_exposure(self) -> Exposure:
        """The exposure a camera starts with: the scene's reference exposure (split into time
        and gain; without auto exposure, kept for good as it is, at unity gain)."""
        if not self.auto_exposure:
            return Exposure(self.scene_exposure_s, 1.0)
        return split_exposure(self.scene_exposure_s, self.exposure_max_s, self.gain_max)

    def steady_exposure(self, mean_grey_at_reference: float) -> Exposure:
        """The exposure auto exposure settles at for a scene whose mean grey level at the
        reference exposure is ``mean_grey_at_reference`` (ignoring saturation)."""
        if not self.auto_exposure:
            return self.initial_exposure()
        want = self.scene_exposure_s * self.ae_target_grey / max(mean_grey_at_reference, 1.0)
        return split_exposure(want, self.exposure_max_s, self.gain_max)


@dataclass(frozen=True)
class Exposure:
    """One frame's exposure time [s] and analog gain (>= 1)."""

    exposure_s: float
    gain: float

    @property
    def total_s(self) -> float:
        return self.exposure_s * self.gain


def split_exposure(total_s: float, exposure_max_s: float, gain_max: float) -> Exposure:
    """Exposure time first (up to ``exposure_max_s``), then gain (up to ``gain_max``)."""
    t = min(max(total_s, 1e-6), exposure_max_s)
    return Exposure(t, min(max(total_s / t, 1.0), gain_max))


class AutoExposure:
    """Auto exposure of one camera (module docstring): :meth:`meter` each delivered frame's
    mean grey level at its capture time; :attr:`exposure` is what the next frame gets."""

    def __init__(self, params: CameraModelParams) -> None:
        self.params = params
        self.exposure = params.initial_exposure()
        self._t: float | None = None

    def meter(self, mean_grey: float, t_s: float) -> Exposure:
        """Take the mean grey level of the frame exposed at ``t_s`` [s]; returns the exposure
        of the next frame."""
        p = self.params
        if not p.auto_exposure:
            return self.exposure
        dt = 0.0 if self._t is None else max(t_s - self._t, 0.0)
        self._t = t_s
        if dt <= 0.0:
            return self.exposure
        alpha = 1.0 - math.exp(-dt / p.ae_time_constant_s) if p.ae_time_constant_s > 0 else 1.0
        err = math.log(p.ae_target_grey / min(max(mean_grey, 0.5), 255.0))
        total = self.exposure.total_s * math.exp(alpha * err)
        self.exposure = split_exposure(total, p.exposure_max_s, p.gain_max)
        return self.exposure


def frame_mean_grey(img: np.ndarray) -> float:
    """The metered brightness of a frame: the mean of every 4th pixel of every 4th row."""
    return float(img[::4, ::4].mean())


def image_motion_px(
    t_cam: np.ndarray, v_cam: np.ndarray, fx: float, fy: float, exposure_s: float
) -> np.ndarray:
    """(M, 2) image displacement (du, dv) [px] during ``exposure_s`` of points at ``t_cam``
    (M, 3) moving at ``v_cam`` (M, 3) [m/s], both in the camera optical frame (pinhole
    derivative of u = fx x/z, v = fy y/z; distortion changes it by a few % at the edges)."""
    z = np.maximum(t_cam[:, 2], 1e-3)
    du = fx * (v_cam[:, 0] * z - t_cam[:, 0] * v_cam[:, 2]) / (z * z)
    dv = fy * (v_cam[:, 1] * z - t_cam[:, 1] * v_cam[:, 2]) / (z * z)
    return np.stack([du, dv], axis=1) * exposure_s


def body_rates(att: np.ndarray, euler_rates: np.ndarray) -> np.ndarray:
    """(N, 3) body angular velocity (p, q, r) [rad/s] of ZYX Euler angles ``att`` (N, 3) roll,
    pitch, yaw [rad] changing at ``euler_rates`` (N, 3) [rad/s]."""
    phi, th = att[:, 0], att[:, 1]
    dphi, dth, dpsi = euler_rates[:, 0], euler_rates[:, 1], euler_rates[:, 2]
    p = dphi - dpsi * np.sin(th)
    q = dth * np.cos(phi) + dpsi * np.cos(th) * np.sin(phi)
    r = -dth * np.sin(phi) + dpsi * np.cos(th) * np.cos(phi)
    return np.stack([p, q, r], axis=1)
