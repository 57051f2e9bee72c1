"""Reproduce the paper's Table 1 (Sect. 3.1) and fit the sensor model on rendered frames.

Protocol (Table 1): a plain ring with d_o = 0.18 m on the camera's optical axis at the paper's
distances L, facing the camera, seen by the Caspa camera at 320x240, 480x360, 640x480 and
752x480.  752x480 and 640x480 are hil_configs/cameras/caspa_752x480.yaml and
caspa_640x480.yaml (the 640x480 window of the same sensor and lens); 480x360 and 320x240 are the
640x480 mode scaled (binning-like, same field of view, :meth:`CameraModel.scaled`).

Each distance is a sequence of ``frames`` frames tracked by one RingDetector (as the paper's
FPS figures are for tracking), rendered with realistic imaging (``REALISTIC``: mid-grey
background, a 10 % illumination gradient, sensor noise sigma 2 grey levels plus shot noise
0.02*I, optical blur sigma 0.6 px) and the pose jitter of a hovering camera (our choice, per
frame: lateral offset and distance N(0, 5 mm), tilt N(0, 2 deg) in a random direction, a
random in-plane rotation).  Errors are taken against each frame's true distance, so the jitter
moves the pattern over the pixel grid without inflating the spread.

As in the paper, the systematic error is assumed proportional to the distance and removed by
least squares: per resolution, ``c = sum(L * L_m) / sum(L_m^2)`` over all detected frames at
the distances inside the sensor model's range (SensorModel.max_range_m; the paper reports no
values beyond its range either), ``L^ = c * L_m``.  Reported per distance: ``L_e = |mean(L - L^)|`` [cm] and
``L_delta = std(L^ - L) / L`` [%], next to the paper's values, and the detection rate.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs.sim_vehicle.render import PatternPose, RenderOptions, facing_rotation, render
from gcs.vision.camera import CameraModel
from gcs.vision.pattern import PatternGeometry
from gcs.vision.sensor_model import SensorConstants, SensorModel

RESOLUTIONS = ("320x240", "480x360", "640x480", "752x480")
DISTANCES = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.2, 3.5, 4.0, 4.5, 5.0, 5.5)
D_O = 0.18

_NA = None
# Paper Table 1: resolution -> distance -> (L_e [cm], L_delta [%]); "–" entries are None.
PAPER_TABLE1: dict[str, dict[float, tuple[float, float] | None]] = {
    "320x240": dict(zip(DISTANCES, [(1.2, 0.1), (0.1, 0.1), (0.6, 0.1), (0.2, 0.5), (2.0, 0.2),
                                    (1.2, 0.2), (3.0, 0.2), _NA, _NA, _NA, _NA, _NA], strict=True)),
    "480x360": dict(zip(DISTANCES, [(0.9, 0.4), (0.3, 0.1), (0.9, 0.1), (1.0, 0.1), (0.0, 0.2),
                                    (0.7, 0.3), (1.8, 0.7), (1.8, 0.9), _NA, _NA, _NA, _NA],
                        strict=True)),
    "640x480": dict(zip(DISTANCES, [(3.6, 0.6), (1.5, 0.3), (0.1, 0.1), (1.1, 0.1), (0.7, 0.2),
                                    (0.0, 0.2), (3.5, 0.2), (0.8, 0.2), (5.4, 0.4), (2.7, 0.3),
                                    (2.4, 0.6), (6.6, 0.5)], strict=True)),
    "752x480": dict(zip(DISTANCES, [(4.3, 1.2), (2.3, 0.6), (0.4, 0.5), (0.8, 0.1), (1.8, 0.2),
                                    (4.0, 0.2), (2.3, 0.2), (2.2, 0.2), (3.3, 0.4), (2.5, 0.2),
                                    (3.4, 0.6), (6.5, 0.7)], strict=True)),
}  # fmt: skip
PAPER_FPS = {"320x240": 60, "480x360": 46, "640x480": 30, "752x480": 27}
PAPER_RANGES_480 = {0.18: 3.5, 0.09: 2.0, 0.08: 1.5, 0.07: 1.0, 0.05: 0.5}
"""Paper Sect. 3.1: 480x360 maximum measurable distance [m] per pattern diameter [m]."""

REALISTIC = RenderOptions(
    background=110.0, noise_std=2.0, shot_noise=0.02, blur_sigma=0.6, gradient=0.1
)
"""The imaging the committed sensor-model constants were fitted on (``gcs experiment
sensor-model``)."""

SCENE = RenderOptions(background=110.0, gradient=0.1)
"""Table 1's scene (mid-grey background, a 10 % illumination gradient) before the camera."""


def camera_options(model: str = "realistic", scene: RenderOptions = SCENE) -> RenderOptions:
    """``scene`` seen by the simulated camera ``model`` ("realistic" or "sharp",
    gcs.sim_vehicle.render.camera_model) at the exposure its auto exposure settles at."""
    from gcs.sim_vehicle.render.camera_model import CameraModelParams

    params = CameraModelParams.named(model)
    return params.options(scene, params.steady_exposure(scene.background))


@dataclass(frozen=True)
class Jitter:
    """Per-frame pose jitter of a hovering camera (standard deviations)."""

    lateral_m: float = 0.005
    distance_m: float = 0.005
    tilt_rad: float = math.radians(2.0)


# Built-in copy of hil_configs/cameras/caspa_640x480.yaml (used when the file is not found).
_CASPA_640 = CameraModel(
    640,
    480,
    np.array([[424.6, 0.0, 321.3], [0.0, 425.1, 238.9], [0.0, 0.0, 1.0]]),
    np.array([-0.301, 0.0987, 0.00041, -0.00027, -0.0142]),
    "caspa_640x480",
)


def camera_dir() -> Path:
    return Path(__file__).resolve().parents[2] / "hil_configs" / "cameras"


def caspa_camera(resolution: str, cameras: Path | None = None) -> CameraModel:
    """The Caspa camera model at ``resolution`` ("WxH", one of RESOLUTIONS)."""
    cameras = cameras or camera_dir()
    w, h = (int(x) for x in resolution.split("x"))
    f752, f640 = cameras / "caspa_752x480.yaml", cameras / "caspa_640x480.yaml"
    if resolution == "752x480" and f752.exists():
        return CameraModel.load(f752)
    base = CameraModel.load(f640) if f640.exists() else _CASPA_640
    if resolution == "752x480":
        K = base.K.copy()
        K[0, 2] += 56.0  # the 640 window is centred on the 752 sensor
        return CameraModel(752, 480, K, base.dist, "caspa_752x480")
    if (w, h) == (base.width, base.height):
        return base
    cam = base.scaled(w, h)
    return CameraModel(w, h, cam.K, cam.dist, f"caspa_{resolution}")


def _jittered_pose(
    geometry: PatternGeometry, distance_m: float, jitter: Jitter, rng: np.random.Generator
) -> PatternPose:
    t = np.array(
        [
            rng.normal(0, jitter.lateral_m),
            rng.normal(0, jitter.lateral_m),
            distance_m + rng.normal(0, jitter.distance_m),
        ]
    )
    R = facing_rotation(
        rng.uniform(0, 2 * math.pi),
        abs(rng.normal(0, jitter.tilt_rad)),
        rng.uniform(0, 2 * math.pi),
    )
    return PatternPose(geometry, None, R, t)


@dataclass
class Sequence_:
    """Measured distances of one sequence: ``true_m``, ``measured_m`` (NaN = not detected),
    ``lateral_px`` (detected centre minus projected centre, per axis)."""

    distance_m: float
    true_m: np.ndarray
    measured_m: np.ndarray
    centre_err_px: np.ndarray

    @property
    def detection_rate(self) -> float:
        return float(np.isfinite(self.measured_m).mean())


def measure_sequence(
    camera: CameraModel,
    geometry: PatternGeometry,
    distance_m: float,
    frames: int,
    rng: np.random.Generator,
    options: RenderOptions = REALISTIC,
    jitter: Jitter = Jitter(),
    detector_factory: Callable | None = None,
) -> Sequence_:
    """Render ``frames`` jittered frames at ``distance_m`` on the optical axis and detect them
    with one tracking RingDetector."""
    from gcs.vision.detector import RingDetector

    det = (detector_factory or RingDetector)(camera, geometry, max_patterns=1)
    true = np.empty(frames)
    meas = np.full(frames, np.nan)
    cerr = np.full((frames, 2), np.nan)
    for k in range(frames):
        pose = _jittered_pose(geometry, distance_m, jitter, rng)
        img = render(camera, [pose], options, rng)
        true[k] = float(np.linalg.norm(pose.t))
        found = det.detect(img)
        if found:
            meas[k] = found[0].distance_m
            cerr[k] = np.asarray(found[0].pixel) - camera.project(pose.t[None])[0]
    return Sequence_(distance_m, true, meas, cerr)


def correction_factor(seqs: Sequence[Sequence_]) -> float:
    """Least-squares c in L = c * L_measured over all detected frames of ``seqs`` (paper
    Sect. 3.1)."""
    if not seqs:
        return float("nan")
    L = np.concatenate([s.true_m for s in seqs])
    M = np.concatenate([s.measured_m for s in seqs])
    ok = np.isfinite(M)
    if not ok.any():
        return float("nan")
    return float((L[ok] * M[ok]).sum() / (M[ok] ** 2).sum())


def table1_rows(
    frames: int = 100,
    seed: int = 0,
    resolutions: Sequence[str] = RESOLUTIONS,
    distances: Sequence[float] = DISTANCES,
    cameras: Path | None = None,
    options: RenderOptions | None = None,
    jitter: Jitter = Jitter(),
    progress: Callable[[str], None] | None = None,
    constants: SensorConstants | None = None,
) -> list[dict]:
    """Run the Table 1 experiment; one row per (resolution, distance).  ``options``: the
    imaging (default: the realistic camera model, :func:`camera_options`)."""
    options = options if options is not None else camera_options()
    geometry = PatternGeometry(D_O)
    rows: list[dict] = []
    for res in resolutions:
        cam = caspa_camera(res, cameras)
        rng = np.random.default_rng([seed, RESOLUTIONS.index(res) if res in RESOLUTIONS else 9])
        seqs = []
        for L in distances:
            if progress:
                progress(f"{res} L={L} m")
            seqs.append(measure_sequence(cam, geometry, L, frames, rng, options, jitter))
        # the correction is fitted inside the operational range only (the paper reports no
        # distances beyond it); rows outside are reported with in_range = False
        max_range = SensorModel.for_camera(cam, geometry, constants).max_range_m
        c = correction_factor([s for s in seqs if s.distance_m <= max_range])
        for s in seqs:
            ok = np.isfinite(s.measured_m)
            paper = PAPER_TABLE1.get(res, {}).get(s.distance_m)
            row = {
                "resolution": res,
                "distance_m": s.distance_m,
                "L_e_cm": None,
                "L_delta_pct": None,
                "paper_L_e_cm": paper[0] if paper else None,
                "paper_L_delta_pct": paper[1] if paper else None,
                "detection_rate": s.detection_rate,
                "raw_error_cm": None,
                "correction": c,
                "in_range": s.distance_m <= max_range,
                "diameter_px": cam.fx * D_O / s.distance_m,
                "frames": frames,
            }
            if ok.sum() >= 2:
                err = c * s.measured_m[ok] - s.true_m[ok]
                row["L_e_cm"] = 100.0 * abs(float(err.mean()))
                row["L_delta_pct"] = 100.0 * float(err.std(ddof=1)) / s.distance_m
                row["raw_error_cm"] = 100.0 * float((s.measured_m[ok] - s.true_m[ok]).mean())
            rows.append(row)
    return rows


def write_csv(rows: list[dict], path: Path) -> None:
    import csv

    keys = list(rows[0].keys())
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r[k] is None else r[k]) for k in keys})


def plot(rows: list[dict], path: Path) -> None:
    """Two panels (L_e and L_delta vs L), ours solid, paper dashed, one colour per resolution."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.6), dpi=120, layout="constrained")
    axes = fig.subplots(1, 2)
    colours = dict(
        zip(RESOLUTIONS, ["tab:blue", "tab:orange", "tab:green", "tab:red"], strict=True)
    )
    for res in dict.fromkeys(r["resolution"] for r in rows):
        rr = [r for r in rows if r["resolution"] == res]
        col = colours.get(res, "k")
        L = [r["distance_m"] for r in rr]
        for ax, key in zip(axes, ("L_e_cm", "L_delta_pct"), strict=True):
            ours = [np.nan if r[key] is None else r[key] for r in rr]
            paper = [np.nan if r["paper_" + key] is None else r["paper_" + key] for r in rr]
            ax.plot(L, ours, "o-", color=col, label=f"{res} rendered")
            ax.plot(L, paper, "s--", color=col, alpha=0.6, mfc="none", label=f"{res} paper")
    axes[0].set_ylabel("L_e = |L - L^| [cm]")
    axes[1].set_ylabel("L_delta = std / L [%]")
    for ax, title in zip(
        axes, ("corrected mean error", "repeatability (standard deviation)"), strict=True
    ):
        ax.set_xlabel("distance L [m]")
        ax.set_title(title)
        ax.set_yscale("symlog", linthresh=0.01)
        ax.grid(True, which="both", alpha=0.3)
    axes[1].legend(fontsize=7, ncol=2, loc="upper left")
    fig.suptitle("Table 1: d_o = 0.18 m on the optical axis, Caspa lens (rendered) vs paper")
    fig.savefig(path)


# ----------------------------------------------------------------------------------------------
# sensor model fit
# ----------------------------------------------------------------------------------------------
def fit_sensor_model(
    frames: int = 40,
    seed: int = 1,
    cameras: Path | None = None,
    diameters_px: Sequence[float] | None = None,
    options: RenderOptions = REALISTIC,
    jitter: Jitter = Jitter(),
    max_rel_error: float = 0.01,
    progress: Callable[[str], None] | None = None,
) -> tuple[SensorConstants, list[dict]]:
    """Fit :class:`SensorConstants` on rendered sequences over a range of apparent diameters.

    The 640x480 Caspa camera looks at a 0.18 m pattern from distances giving apparent diameters
    ``diameters_px``; per sequence we record the detection rate, the relative RMS distance
    error and the centre error.  Fits: the logistic detection curve (least squares on the
    rates), ``usable_d_px`` = the smallest diameter from which on all larger ones the relative
    RMS error is <= ``max_rel_error`` and the detection rate >= 99 %, and the power law of the
    relative error on the usable diameters (log-log least squares, reference 20 px).
    """
    from scipy.optimize import least_squares

    cam = caspa_camera("640x480", cameras)
    geometry = PatternGeometry(D_O)
    f = 0.5 * (cam.fx + cam.fy)
    if diameters_px is None:
        diameters_px = (5, 5.5, 6, 6.5, 7, 7.5, 8, 9, 10, 11, 12, 13, 14, 15, 16, 18, 20, 25,
                        30, 40, 60, 80)  # fmt: skip
    rng = np.random.default_rng(seed)
    data: list[dict] = []
    for D in diameters_px:
        L = f * D_O / D
        if progress:
            progress(f"D={D} px (L={L:.2f} m)")
        s = measure_sequence(cam, geometry, L, frames, rng, options, jitter)
        ok = np.isfinite(s.measured_m)
        rel = (s.measured_m[ok] - s.true_m[ok]) / s.true_m[ok]
        data.append(
            {
                "diameter_px": float(D),
                "distance_m": L,
                "detection_rate": s.detection_rate,
                "rel_rms": float(np.sqrt((rel**2).mean())) if ok.any() else float("nan"),
                "rel_bias": float(rel.mean()) if ok.any() else float("nan"),
                "centre_rms_px": float(np.sqrt(np.nanmean(s.centre_err_px**2)))
                if ok.any()
                else float("nan"),
            }
        )
    Ds = np.array([d["diameter_px"] for d in data])
    rate = np.array([d["detection_rate"] for d in data])
    rel = np.array([d["rel_rms"] for d in data])

    def resid(x: np.ndarray) -> np.ndarray:
        return 1.0 / (1.0 + np.exp(-(Ds - x[0]) / max(x[1], 1e-3))) - rate

    d50, scale = least_squares(resid, x0=[6.0, 0.5], bounds=([0, 0.01], [100, 20])).x
    good = (rate >= 0.99) & np.isfinite(rel) & (rel <= max_rel_error)
    usable = float(Ds.max())
    for i in range(len(Ds) - 1, -1, -1):  # from the largest diameter down
        if not good[i]:
            break
        usable = float(Ds[i])
    sel = (Ds >= usable) & np.isfinite(rel) & (rel > 0)
    A = np.stack([np.ones(sel.sum()), np.log(20.0 / Ds[sel])], axis=1)
    coef, *_ = np.linalg.lstsq(A, np.log(rel[sel]), rcond=None)
    centre = np.array([d["centre_rms_px"] for d in data])
    centre_sigma = float(np.nanmedian(centre[Ds >= usable]))
    consts = SensorConstants(
        usable_d_px=round(usable, 2),
        detect_d50_px=round(float(d50), 2),
        detect_scale_px=round(float(scale), 3),
        rel_error_ref=float(f"{math.exp(coef[0]):.2g}"),
        ref_d_px=20.0,
        rel_error_exp=round(float(coef[1]), 2),
        centre_sigma_px=round(centre_sigma, 3),
        max_rel_error=max_rel_error,
    )
    return consts, data
