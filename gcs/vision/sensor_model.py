"""Sensor model of the visual relative localization (paper Sect. 3.1).

The operational space of one camera + pattern pair, for planners and the simulator's
camera-less mode: field of view, maximum range, detection probability and expected error as
functions of distance, resolution (through the focal length in pixels) and pattern diameter.

Everything depends on the pattern's apparent outer diameter in pixels,
``D = f * d_o / L`` (f: focal length [px], d_o [m], L: distance [m]; the on-axis value, a tilt
``theta`` shrinks the minor axis to ``D cos(theta)``).  The images of a pattern of diameter d at
distance L and of 2d at 2L are the same, so one set of constants, fitted on rendered frames in
pixel units, serves every resolution and pattern size:

* detection probability (any detection, good or bad):
  ``p(D) = 1 / (1 + exp(-(D - detect_d50_px) / detect_scale_px))``;
* relative error of the distance (RMS of bias and noise, before the paper's least-squares scale
  correction): ``e_rel(D) = rel_error_ref * (ref_d_px / D) ** rel_error_exp`` for
  ``D >= usable_d_px``; below ``usable_d_px`` the detector still fires but its distance error
  grows quickly (several % at D ~ 10 px), so
* **maximum range** (the paper's "maximum measurable distance with acceptable system
  properties"): ``L_max = f * d_o / usable_d_px``, where ``usable_d_px`` is the smallest D at
  which, on rendered frames, the relative distance error stays <= ``max_rel_error`` (1 %) and
  the detection rate >= 99 %;
* lateral error (perpendicular to the line of sight): ``sigma_lat = L * centre_sigma_px / f``;
* **reliable range** ``f * d_o / reliable_d_px``: detection rate >= 99 % anywhere in the image,
  tilted up to 35 deg (the detection target's "inside the sensor model's range"); shorter than L_max, which
  is measured on the optical axis; the same for plain rings and ID patterns;
* **ID range** ``f * d_o / id_read_d_px``: the ID is read (farther, a detection has no ID).

The constants are fitted by ``gcs experiment sensor-model`` (gcs.experiments.table1.fit_sensor_model)
on frames from the renderer (noise, blur, pose jitter of a hovering camera) and the RingDetector;
the committed values (``SensorConstants()``) and how they compare with the paper's Table 1 and
stated ranges are in docs/BENCHMARKS.md ("Renderer and Table 1").  Real images (motion blur,
defocus, worse lenses) are worse than rendered ones: ``SensorConstants.paper()`` gives constants
matched to the paper's 480x360 ranges instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from gcs.vision.camera import CameraModel
from gcs.vision.pattern import PatternGeometry


@dataclass(frozen=True)
class SensorConstants:
    """Fitted constants of the sensor model, in pixel units (see the module docstring).

    usable_d_px: smallest apparent outer diameter with acceptable accuracy [px] (sets L_max).
    detect_d50_px, detect_scale_px: logistic detection probability vs diameter [px].
    rel_error_ref, ref_d_px, rel_error_exp: relative distance error power law
        e_rel(D) = rel_error_ref * (ref_d_px / D) ** rel_error_exp.
    centre_sigma_px: std of the ellipse centre [px] (lateral error).
    reliable_d_px: smallest on-axis apparent diameter f d_o / L [px] down to which the detection
        rate stays >= 99 % for patterns anywhere in the image, tilted up to 35 deg, through the
        Caspa lens (k1 = -0.3), plain and with IDs alike (sets reliable_range_m).
    id_read_d_px: the same for reading the ID: down to this diameter most IDs (>= ~85 % over
        the range, fewer near its end) are read; beyond it a detection carries no ID (never a
        wrong one in the benchmark).
    border_px: the whole pattern (with its white margin) must be this far inside the image [px].
    max_rel_error: the accuracy criterion used for usable_d_px (fraction of the distance).
    """

    # fitted by `gcs experiment sensor-model --frames 150` (seed 1), see docs/BENCHMARKS.md
    usable_d_px: float = 12.0
    detect_d50_px: float = 6.65
    detect_scale_px: float = 0.238
    rel_error_ref: float = 0.0012
    ref_d_px: float = 20.0
    rel_error_exp: float = 1.5
    centre_sigma_px: float = 0.046
    # measured with `gcs bench vision` and the range sweep in docs/BENCHMARKS.md ("Vision")
    reliable_d_px: float = 13.9
    id_read_d_px: float = 30.0
    border_px: float = 5.0
    max_rel_error: float = 0.01

    @classmethod
    def paper(cls) -> SensorConstants:
        """Constants matched to the paper: 480x360 Caspa reaches L_max = 3.5 m with d_o =
        0.18 m (D ~ 16 px), errors as in Table 1 (L_delta <= ~1 %)."""
        return replace(cls(), usable_d_px=16.4, rel_error_ref=0.004, rel_error_exp=1.0)


@dataclass(frozen=True)
class SensorModel:
    """The sensor model of one camera looking for one pattern geometry."""

    camera: CameraModel
    pattern: PatternGeometry
    constants: SensorConstants = SensorConstants()

    @classmethod
    def for_camera(
        cls,
        camera: CameraModel,
        pattern: PatternGeometry | float,
        constants: SensorConstants | None = None,
    ) -> SensorModel:
        """``pattern``: a PatternGeometry or its outer diameter d_o [m]."""
        if not isinstance(pattern, PatternGeometry):
            pattern = PatternGeometry(float(pattern))
        return cls(camera, pattern, constants or SensorConstants())

    # --- pixel scale ----------------------------------------------------------------------
    @property
    def focal_px(self) -> float:
        """Mean focal length [px]."""
        return 0.5 * (self.camera.fx + self.camera.fy)

    def diameter_px(self, distance_m: float | np.ndarray, tilt_rad: float | np.ndarray = 0.0):
        """Apparent outer diameter (minor axis for a tilted pattern) [px] at ``distance_m``."""
        L = np.maximum(np.asarray(distance_m, dtype=float), 1e-9)
        return self.focal_px * self.pattern.outer_diameter_m * np.cos(tilt_rad) / L

    # --- operational space ----------------------------------------------------------------
    @property
    def max_range_m(self) -> float:
        """Maximum measurable distance L_max = f d_o / usable_d_px [m] (pattern facing)."""
        return self.focal_px * self.pattern.outer_diameter_m / self.constants.usable_d_px

    def reliable_range_m(self, with_id: bool = False) -> float:
        """Distance up to which the detection rate is >= 99 % for any pose in the field of view
        (off-axis, tilted up to 35 deg) [m]: f d_o / reliable_d_px.  The same for plain and ID
        patterns (``with_id`` is accepted for clarity); shorter than :attr:`max_range_m`, which
        is the on-axis accuracy limit."""
        del with_id  # measured equal for plain rings and ID patterns (docs/BENCHMARKS.md)
        return self.focal_px * self.pattern.outer_diameter_m / self.constants.reliable_d_px

    @property
    def id_range_m(self) -> float:
        """Distance up to which the pattern's ID is read [m]: f d_o / id_read_d_px."""
        return self.focal_px * self.pattern.outer_diameter_m / self.constants.id_read_d_px

    @property
    def min_range_m(self) -> float:
        """Closest distance at which the whole pattern (with margin) fits in the image [m]."""
        d_paper = self.pattern.outer_diameter_m * (1.0 + 2.0 * self.pattern.margin)
        fit = min(self.camera.width, self.camera.height) - 2.0 * self.constants.border_px
        return self.focal_px * d_paper / max(fit, 1.0)

    @property
    def hfov_rad(self) -> float:
        return self.camera.hfov_rad

    @property
    def vfov_rad(self) -> float:
        return self.camera.vfov_rad

    def in_view(self, points_cam: np.ndarray) -> np.ndarray:
        """Whether patterns centred at ``points_cam`` (N, 3) [m, camera optical frame] are
        entirely inside the image (their white margin ``border_px`` from the edge), ignoring
        range.  Uses the full camera model (distortion)."""
        p = np.atleast_2d(np.asarray(points_cam, dtype=float))
        z = p[:, 2]
        out = np.zeros(p.shape[0], dtype=bool)
        front = z > 1e-6
        if not front.any():
            return out
        uv = self.camera.project(p[front])
        L = np.linalg.norm(p[front], axis=1)
        r_px = 0.5 * self.diameter_px(L) * (1.0 + 2.0 * self.pattern.margin)
        m = r_px + self.constants.border_px
        ok = (
            (uv[:, 0] >= m - 0.5)
            & (uv[:, 0] <= self.camera.width - 0.5 - m)
            & (uv[:, 1] >= m - 0.5)
            & (uv[:, 1] <= self.camera.height - 0.5 - m)
        )
        # a point far outside the lens' valid field can project back into the image: reject
        # rays more than 1.1x the image's widest angle off the optical axis
        ang = np.arccos(np.clip(z[front] / L, -1.0, 1.0))
        half_diag = math.atan(
            math.hypot(
                max(self.camera.K[0, 2] + 0.5, self.camera.width - self.camera.K[0, 2] - 0.5)
                / self.camera.fx,
                max(self.camera.K[1, 2] + 0.5, self.camera.height - self.camera.K[1, 2] - 0.5)
                / self.camera.fy,
            )
        )
        out[front] = ok & (ang <= 1.1 * half_diag)
        return out

    def in_range(self, points_cam: np.ndarray) -> np.ndarray:
        """in_view and min_range <= distance <= max_range."""
        p = np.atleast_2d(np.asarray(points_cam, dtype=float))
        L = np.linalg.norm(p, axis=1)
        return self.in_view(p) & (self.max_range_m >= L) & (self.min_range_m <= L)

    # --- reliability and precision ----------------------------------------------------------
    def detection_probability(
        self, distance_m: float | np.ndarray, tilt_rad: float | np.ndarray = 0.0
    ) -> float | np.ndarray:
        """Probability that the detector finds the pattern (in view) at ``distance_m``."""
        c = self.constants
        D = self.diameter_px(distance_m, tilt_rad)
        p = 1.0 / (1.0 + np.exp(-(D - c.detect_d50_px) / c.detect_scale_px))
        return float(p) if np.ndim(p) == 0 else p

    def rel_error(self, distance_m: float | np.ndarray) -> float | np.ndarray:
        """Expected relative distance error (RMS, fraction of the distance); inf beyond the
        usable diameter."""
        c = self.constants
        D = np.asarray(self.diameter_px(distance_m), dtype=float)
        e = c.rel_error_ref * (c.ref_d_px / D) ** c.rel_error_exp
        e = np.where(c.usable_d_px <= D, e, np.inf)
        return float(e) if np.ndim(e) == 0 else e

    def range_sigma_m(self, distance_m: float | np.ndarray) -> float | np.ndarray:
        """Expected error along the line of sight [m]."""
        r = np.asarray(self.rel_error(distance_m)) * np.asarray(distance_m, dtype=float)
        return float(r) if np.ndim(r) == 0 else r

    def lateral_sigma_m(self, distance_m: float | np.ndarray) -> float | np.ndarray:
        """Expected error perpendicular to the line of sight, per axis [m]."""
        r = np.asarray(distance_m, dtype=float) * self.constants.centre_sigma_px / self.focal_px
        return float(r) if np.ndim(r) == 0 else r

    def position_sigma_m(self, distance_m: float | np.ndarray) -> float | np.ndarray:
        """Expected 3D position error (RMS of the range and both lateral axes) [m]."""
        r = np.sqrt(
            np.asarray(self.range_sigma_m(distance_m)) ** 2
            + 2.0 * np.asarray(self.lateral_sigma_m(distance_m)) ** 2
        )
        return float(r) if np.ndim(r) == 0 else r

    def covariance_cam(self, point_cam: np.ndarray) -> np.ndarray:
        """3x3 position covariance [m^2] in the camera frame for a pattern at ``point_cam``:
        range variance along the line of sight, lateral variance across it."""
        p = np.asarray(point_cam, dtype=float).reshape(3)
        L = float(np.linalg.norm(p))
        u = p / max(L, 1e-12)
        sr = float(self.range_sigma_m(L))
        sl = float(self.lateral_sigma_m(L))
        P = np.outer(u, u)
        return sr * sr * P + sl * sl * (np.eye(3) - P)

    def sample_measurement(
        self, point_cam: np.ndarray, rng: np.random.Generator, tilt_rad: float = 0.0
    ) -> np.ndarray | None:
        """A simulated detection (camera-less mode): None if out of view / range or missed,
        else the position plus Gaussian error from :meth:`covariance_cam`."""
        p = np.asarray(point_cam, dtype=float).reshape(3)
        if not self.in_range(p[None])[0]:
            return None
        if rng.random() > self.detection_probability(float(np.linalg.norm(p)), tilt_rad):
            return None
        return rng.multivariate_normal(p, self.covariance_cam(p))
