"""Identification of the MAV model (eq. 8) by least squares from the onboard's own flight logs
(paper Sect. 4.2: "parameters of the linear model are identified using Least Squares Method from
the measured flight data").

Input: experiment CSV logs (:mod:`gcs.onboard.logs`).  Only what the vehicle itself measured
and commanded is read — IMU attitude ``tel_*``, the height (PX4Flow sonar ``flow_dist_m``, else
the board's ``tel_alt_m``), the PX4Flow body velocity ``flow_v*``, each at its measurement time
(``tel_t_s``, ``flow_t_s``), and the setpoints ``sp_*`` — never the estimator's state (whose
process model already assumes a drag and a hover thrust) nor ``truth_*`` columns.

Model: eq. (8) with the board's first-order attitude loop and linear drag, as
:class:`gcs.config.ModelConfig` states it:

* attitude, roll and pitch: ``x'(t) = (u(t - d) - x(t)) / τ`` with ``u`` the setpoint (held
  between log rows), a transport delay ``d`` (setpoint link + telemetry) and a constant offset
  per axis (IMU bias); an *output-error* fit — the response is simulated from the setpoints
  alone on a ``FINE_DT_S`` grid and compared with the measured attitude samples — so the IMU
  noise does not bias τ (a one-step predictor on the noisy attitude does);
* translation (NED): ``a = g e_D - k_T T(t - s) e(ψ, θ, φ) - c v + b`` with ``e`` the thrust
  direction of eq. (8) (:func:`thrust_direction`), ``k_T = U_max/m`` [m/s² per unit thrust], the
  drag ``c`` [1/s], a constant horizontal ``b`` (steady wind ``c w``, attitude offsets), the
  thrust setpoint ``T`` delayed by ``s`` and the velocity taken ``l`` later (its latency), the
  pair with the smallest residual on a 10 ms grid.  The horizontal velocity is the PX4Flow body velocity turned to NED by the IMU
  attitude, the vertical one the central difference of the altitude.  Both sides of the
  (trapezoidal) discretisation ``v_{k+1} - v_k = Δt Φ_{k+½} θ`` are filtered with the same
  triangular window (``window_s`` wide, a box filtered twice), which averages the
  differentiated sensor noise without biasing the linear equation; then linear least squares.

Before it answers, :func:`identify` checks excitation (time in the air, roll/pitch setpoint
steps, horizontal speed changes) and conditioning of the regression; a check that fails raises
:class:`InsufficientExcitation` naming the manoeuvre to fly (``gcs experiment sysid`` flies
them).  Each parameter is given with a 95 % confidence interval from the least-squares
covariance, its sample count reduced to the effectively independent samples (residual
autocorrelation); an interval wider than ``max_rel_ci`` of the value is refused as well.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs.errors import DataError
from gcs.onboard.logs import read_experiment_log

G = 9.80665
Z95 = 1.959964
FINE_DT_S = 0.0005
"""Grid of the attitude output-error fit [s] (the held setpoints switch on it: its step is a
delay error of up to one step)."""
IN_AIR_MIN_M = 0.4
"""Rows below this altitude are not used (ground contact and the sonar's minimum range) [m]."""
IN_FLIGHT_MODES = ("takeoff", "track", "coast", "hold", "land")


class InsufficientExcitation(DataError):
    """The logs do not determine a parameter: the message names the missing manoeuvre (exit
    code 1: the logs are readable, the answer is refused)."""

    exit_code = 1


@dataclass(frozen=True)
class Param:
    """An estimate and the half width of its 95 % confidence interval (same unit)."""

    value: float
    ci95: float

    @property
    def rel(self) -> float:
        return self.ci95 / abs(self.value) if self.value else math.inf

    def scaled(self, k: float) -> Param:
        return Param(self.value * k, self.ci95 * abs(k))


@dataclass(frozen=True)
class SysidResult:
    """Fitted parameters with 95 % intervals; ``*_rms`` residual RMS; ``samples_*`` rows used."""

    attitude_time_constant_s: Param
    attitude_delay_s: Param
    thrust_coeff_m_s2: Param
    drag_per_s: Param
    thrust_delay_s: float
    velocity_delay_s: float
    attitude_offset_rad: tuple[float, float]
    bias_m_s2: tuple[float, float]
    attitude_rms_rad: float
    accel_rms_m_s2: float
    samples_attitude: int
    samples_accel: int
    flight_s: float
    condition: float

    @property
    def hover_thrust(self) -> float:
        return G / self.thrust_coeff_m_s2.value

    def max_thrust_n(self, mass_kg: float) -> Param:
        return self.thrust_coeff_m_s2.scaled(mass_kg)

    def snippet(self, mass_kg: float) -> str:
        """A ``[model]`` TOML snippet for a vehicle file."""
        u = self.max_thrust_n(mass_kg)
        tau, c = self.attitude_time_constant_s, self.drag_per_s
        return (
            "[model]  # identified by `gcs sysid` (least squares, Sect. 4.2)\n"
            f"mass_kg = {mass_kg:.4g}\n"
            f"max_thrust_n = {u.value:.4g}  # ± {u.ci95:.2g} (95 %)\n"
            f"attitude_time_constant_s = {tau.value:.4g}  # ± {tau.ci95:.2g}\n"
            f"drag_per_s = {c.value:.4g}  # ± {c.ci95:.2g}\n"
        )


# ------------------------------------------------------------------------- small pure pieces


def body_axes_ned(att: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Columns x, y, z of :func:`gcs.geometry.rotation_zyx` (body FRD axes in NED) for rows of
    (roll, pitch, yaw) [rad]; each (n, 3)."""
    r, p, y = att[:, 0], att[:, 1], att[:, 2]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    ex = np.stack([cy * cp, sy * cp, -sp], axis=1)
    ey = np.stack([cy * sp * sr - sy * cr, sy * sp * sr + cy * cr, cp * sr], axis=1)
    ez = np.stack([cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr], axis=1)
    return ex, ey, ez


def thrust_direction(att: np.ndarray) -> np.ndarray:
    """The thrust's direction factor of eq. (8) in NED, rows (n, 3), for rows of (roll ψ, pitch
    θ, yaw φ) [rad]: ``a = g e_D - (U/m) e`` with ``e_N = sin θ cos φ + sin ψ sin φ``,
    ``e_E = -(sin ψ cos φ - sin θ sin φ)``, ``e_D = cos θ cos ψ`` — eq. (8)'s ``ẍ = a_E``,
    ``ÿ = -a_N``, ``z̈ = -a_D``; its ``U/m`` is ``k_T T``."""
    r, p, y = att[:, 0], att[:, 1], att[:, 2]
    sr, sp, sy, cy = np.sin(r), np.sin(p), np.sin(y), np.cos(y)
    return np.stack([sp * cy + sr * sy, -(sr * cy - sp * sy), np.cos(p) * np.cos(r)], axis=1)


def flow_to_ned(flow_xy: np.ndarray, att: np.ndarray, v_down: np.ndarray) -> np.ndarray:
    """Horizontal NED velocity (n, 2) from the body-frame ground velocity ``flow_xy`` (n, 2)
    (PX4Flow: forward, right), the attitude (n, 3) and the down velocity (n,): solves
    ``e_x·v = f_x``, ``e_y·v = f_y`` for (v_N, v_E)."""
    ex, ey, _ = body_axes_ned(att)
    rx = flow_xy[:, 0] - ex[:, 2] * v_down
    ry = flow_xy[:, 1] - ey[:, 2] * v_down
    det = ex[:, 0] * ey[:, 1] - ex[:, 1] * ey[:, 0]
    return np.stack(
        [(rx * ey[:, 1] - ry * ex[:, 1]) / det, (ex[:, 0] * ry - ey[:, 0] * rx) / det], 1
    )


def triangle(n_box: int) -> np.ndarray:
    """A box of ``n_box`` samples convolved with itself, normalised to sum 1."""
    b = np.ones(max(1, n_box)) / max(1, n_box)
    return np.convolve(b, b)


def n_effective(res: np.ndarray) -> float:
    """Effectively independent samples of a residual series: ``n / (1 + 2 Σ ρ_k)``, the sum of
    its autocorrelations up to the first non-positive one."""
    r = np.asarray(res, dtype=float) - np.mean(res)
    n = r.size
    if n < 3 or not np.any(r):
        return float(n)
    f = np.fft.rfft(r, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[:n]
    ac = ac / ac[0]
    s = 0.0
    for k in range(1, n):
        if ac[k] <= 0:
            break
        s += ac[k]
    return max(1.0, n / (1.0 + 2.0 * s))


def first_order_response(u: np.ndarray, x0: float, a: float) -> np.ndarray:
    """``x_{k+1} = a x_k + (1 - a) u_k`` from ``x_0`` (the exact response of ``x' = (u - x)/τ``
    to a held input, ``a = exp(-Δt/τ)``)."""
    from scipy.signal import lfilter

    y, _ = lfilter([0.0, 1.0 - a], [1.0, -a], u, zi=[x0])
    return y


def ls_with_ci(
    A: np.ndarray, y: np.ndarray, n_axes: int = 1
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least squares ``A θ ≈ y``; returns (θ, 95 % half widths, residuals).  The covariance
    ``s² (AᵀA)⁻¹`` is scaled by ``n / n_eff`` (:func:`n_effective`, per interleaved axis)."""
    sol, *_ = np.linalg.lstsq(A, y, rcond=None)
    res = y - A @ sol
    n, k = A.shape
    s2 = float(res @ res) / max(1, n - k)
    n_eff = sum(n_effective(res[i::n_axes]) for i in range(n_axes))
    cov = s2 * np.linalg.pinv(A.T @ A) * (n / max(n_eff, 1.0))
    return sol, Z95 * np.sqrt(np.maximum(np.diag(cov), 0.0)), res


def condition_number(A: np.ndarray) -> float:
    """2-norm condition number of ``A`` with unit-norm columns (scale-free collinearity)."""
    norms = np.linalg.norm(A, axis=0)
    if np.any(norms == 0):
        return math.inf
    s = np.linalg.svd(A / norms, compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0 else math.inf


# ------------------------------------------------------------------------- data


@dataclass
class Segment:
    """A contiguous in-flight stretch of one log on a uniform grid (``dt``)."""

    t: np.ndarray
    dt: float
    sp_att: np.ndarray  # (n, 2) roll, pitch setpoints, held [rad]
    thrust: np.ndarray  # (n,) thrust setpoint, held
    att: np.ndarray  # (n, 3) IMU roll, pitch, yaw [rad]
    vel: np.ndarray  # (n, 3) NED [m/s] (flow + altitude)
    t_rows: np.ndarray  # the log's own row times (for held signals)
    sp_rows: np.ndarray  # (m, 3) roll, pitch, thrust setpoints at the rows
    t_att: np.ndarray  # (k,) measurement times of the attitude samples
    att_rows: np.ndarray  # (k, 2) IMU roll, pitch samples [rad]


def height_column(log: dict[str, list]) -> tuple[np.ndarray, str]:
    """Height above ground [m] per row and the column of its measurement time: the PX4Flow
    sonar's range ``flow_dist_m`` (``flow_t_s``) where logged, else the board's ``tel_alt_m``
    (``tel_t_s``); NaN where unknown."""
    n = len(log["t_s"])
    nan = np.full(n, np.nan)
    d = np.asarray(log.get("flow_dist_m", nan), dtype=float)
    if np.isfinite(d).any():
        return d, "flow_t_s"
    return np.asarray(log.get("tel_alt_m", nan), dtype=float), "tel_t_s"


def _held(t_rows: np.ndarray, x: np.ndarray, t: np.ndarray) -> np.ndarray:
    i = np.clip(np.searchsorted(t_rows, t, side="right") - 1, 0, len(t_rows) - 1)
    return x[i]


def measured(t_rows: np.ndarray, t_meas: np.ndarray | None, x: np.ndarray) -> tuple:
    """The distinct samples (times, values) of a signal the rows repeat until a new one comes:
    at their measurement times ``t_meas`` where logged (else the row times), each once."""
    t = t_rows if t_meas is None else np.where(np.isfinite(t_meas), t_meas, t_rows)
    t, first = np.unique(t, return_index=True)
    return t, x[first]


def segments_from_log(
    log: dict[str, list], *, skip_s: float = 0.0, min_len_s: float = 3.0
) -> list[Segment]:
    """In-flight stretches (a flight mode, altitude >= ``IN_AIR_MIN_M``, every input known) of
    one experiment log; the measurements at their own times (``tel_t_s``, ``flow_t_s`` where
    logged), resampled to the median row interval."""
    t = np.asarray(log["t_s"], dtype=float)
    if t.size < 3:
        return []
    need = ["sp_roll_rad", "sp_pitch_rad", "sp_thrust", "tel_roll_rad", "tel_pitch_rad",
            "flow_vx_m_s", "flow_vy_m_s"]  # fmt: skip
    missing = [c for c in need if c not in log]
    if missing:
        raise DataError(f"missing column(s) {', '.join(missing)}")
    col = {c: np.asarray(log[c], dtype=float) for c in need}
    col["height"], h_time = height_column(log)
    need.append("height")
    nan = np.full(t.size, np.nan)
    times = {k: np.asarray(log.get(k, nan), dtype=float) for k in ("tel_t_s", "flow_t_s")}
    yaw = np.nan_to_num(np.asarray(log.get("tel_yaw_rad", nan), dtype=float))
    mode = np.asarray(log.get("mode", ["track"] * t.size))
    ok = (
        np.isin(mode, IN_FLIGHT_MODES)
        & (t >= t[0] + skip_s)
        & np.all(np.isfinite(np.stack([col[c] for c in need], axis=1)), axis=1)
        & (np.nan_to_num(col["height"]) >= IN_AIR_MIN_M)
        & (np.nan_to_num(col["sp_thrust"]) > 0.05)
    )
    dt = float(np.median(np.diff(t)))
    if not dt > 0:
        return []
    # contiguous runs of ok rows without long gaps
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return []
    breaks = np.flatnonzero((np.diff(idx) > 1) | (np.diff(t[idx]) > 5 * dt)) + 1
    out = []
    for run in np.split(idx, breaks):
        if run.size < 3 or t[run[-1]] - t[run[0]] < min_len_s:
            continue
        tr = t[run]
        g = np.arange(tr[0], tr[-1], dt)
        ta, xa = measured(
            tr,
            times["tel_t_s"][run],
            np.stack(
                [col["tel_roll_rad"][run], col["tel_pitch_rad"][run], np.unwrap(yaw[run])], axis=1
            ),
        )
        tf, xf = measured(
            tr,
            times["flow_t_s"][run],
            np.stack([col["flow_vx_m_s"][run], col["flow_vy_m_s"][run]], axis=1),
        )
        th, xh = measured(tr, times[h_time][run], col["height"][run])
        att = np.stack([np.interp(g, ta, xa[:, k]) for k in range(3)], axis=1)
        vd = -np.gradient(np.interp(g, th, xh), dt)
        flow = np.stack([np.interp(g, tf, xf[:, k]) for k in range(2)], axis=1)
        vel = np.column_stack([flow_to_ned(flow, att, vd), vd])
        sp_rows = np.stack([col["sp_roll_rad"][run], col["sp_pitch_rad"][run],
                            col["sp_thrust"][run]], axis=1)  # fmt: skip
        sp = _held(tr, sp_rows, g)
        out.append(Segment(g, dt, sp[:, :2], sp[:, 2], att, vel, tr, sp_rows, ta, xa[:, :2]))
    return out


# ------------------------------------------------------------------------- the fits


def fit_attitude(
    segments: list[Segment],
    *,
    tau_bounds: tuple[float, float] = (0.01, 1.0),
    max_delay_s: float = 0.25,
    settle_s: float = 0.5,
) -> tuple[Param, Param, tuple[float, float], float, int]:
    """(τ, delay, offsets (roll, pitch) [rad], rms [rad], samples) of the attitude loop by output
    error (module docstring): simulated on a ``FINE_DT_S`` grid, compared at the log's rows."""
    from scipy.optimize import minimize_scalar

    fine = []
    for s in segments:
        g = np.arange(s.t_att[0], s.t_att[-1] + FINE_DT_S, FINE_DT_S)
        keep = s.t_att >= s.t_att[0] + settle_s  # compared at the samples, after the start
        fine.append((g, s.att_rows, s, s.t_att[keep], s.att_rows[keep]))

    cache: dict[float, list[np.ndarray]] = {}

    def inputs(d: float) -> list[np.ndarray]:
        if d not in cache:
            cache.clear()
            cache[d] = [_held(s.t_rows, s.sp_rows[:, :2], g - d) for g, _x, s, *_ in fine]
        return cache[d]

    def residuals(tau: float, d: float) -> tuple[np.ndarray, np.ndarray]:
        a = math.exp(-FINE_DT_S / tau)
        res: list[list[np.ndarray]] = [[], []]
        for (g, x, _s, tk, xk), u in zip(fine, inputs(d), strict=True):
            for k in range(2):
                xh = first_order_response(u[:, k], x[0, k], a)
                res[k].append(xk[:, k] - np.interp(tk, g, xh))
        r = [np.concatenate(rk) for rk in res]
        off = np.array([np.mean(rk) for rk in r])
        return np.concatenate([r[0] - off[0], r[1] - off[1]]), off

    def cost_tau(d: float) -> tuple[float, float]:
        f = minimize_scalar(
            lambda lt: float(np.sum(residuals(math.exp(lt), d)[0] ** 2)),
            bounds=(math.log(tau_bounds[0]), math.log(tau_bounds[1])),
            method="bounded",
            options={"xatol": 1e-3},
        )
        return math.exp(f.x), float(f.fun)

    step = 0.02
    delays = np.arange(0.0, max_delay_s + 1e-9, step)
    costs = [cost_tau(float(d))[1] for d in delays]
    i = int(np.argmin(costs))
    f = minimize_scalar(
        lambda d: cost_tau(float(d))[1],
        bounds=(max(0.0, delays[i] - step), delays[i] + step),
        method="bounded",
        options={"xatol": 5e-4},
    )
    d = float(f.x)
    tau = cost_tau(d)[0]
    res, off = residuals(tau, d)
    # Jacobian in (τ, d) for the interval (the offsets are fitted per residual evaluation)
    et, ed = tau * 1e-3, FINE_DT_S
    J = np.column_stack(
        [
            -(residuals(tau + et, d)[0] - residuals(tau - et, d)[0]) / (2 * et),
            -(residuals(tau, d + ed)[0] - residuals(tau, d - ed)[0]) / (2 * ed),
        ]
    )
    n = res.size
    s2 = float(res @ res) / max(1, n - 4)
    half = n // 2
    n_eff = n_effective(res[:half]) + n_effective(res[half:])
    cov = s2 * np.linalg.pinv(J.T @ J) * (n / n_eff)
    ci = Z95 * np.sqrt(np.maximum(np.diag(cov), 0.0))
    rms = math.sqrt(float(np.mean(res**2)))
    return Param(tau, float(ci[0])), Param(d, float(ci[1])), (float(off[0]), float(off[1])), rms, n


def translation_system(
    segments: list[Segment], window_s: float, thrust_delay_s: float, vel_delay_s: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """(A, y) of the filtered translation regression (module docstring) with the thrust
    setpoint delayed by ``thrust_delay_s`` and the velocity measurement advanced by
    ``vel_delay_s`` (its latency); unknowns ``(k_T, c, b_N, b_E)``, rows interleaved N, E, D."""
    As, ys = [], []
    for s in segments:
        n_box = max(1, round(window_s / s.dt))
        h = triangle(n_box)
        if s.t.size < h.size + 2:
            continue
        thrust = _held(s.t_rows, s.sp_rows[:, 2], s.t - thrust_delay_s)
        f_thrust = -thrust[:, None] * thrust_direction(s.att)
        vel = np.stack([np.interp(s.t + vel_delay_s, s.t, s.vel[:, k]) for k in range(3)], 1)
        dv = np.diff(vel, axis=0) / s.dt
        mid = lambda x: 0.5 * (x[1:] + x[:-1])  # noqa: E731
        cols = [mid(f_thrust), -mid(vel)]

        def filt(x: np.ndarray, h: np.ndarray = h) -> np.ndarray:
            return np.stack([np.convolve(x[:, k], h, mode="valid") for k in range(3)], axis=1)

        y = filt(dv) - np.array([0.0, 0.0, G])
        m = y.shape[0]
        A = np.zeros((m, 3, 4))
        A[:, :, 0] = filt(cols[0])
        A[:, :, 1] = filt(cols[1])
        A[:, 0, 2] = 1.0
        A[:, 1, 3] = 1.0
        As.append(A.reshape(-1, 4))
        ys.append(y.reshape(-1))
    if not As:
        return np.zeros((0, 4)), np.zeros(0)
    return np.concatenate(As), np.concatenate(ys)


def fit_translation(
    segments: list[Segment],
    *,
    window_s: float = 0.5,
    max_thrust_delay_s: float = 0.15,
    max_vel_delay_s: float = 0.1,
) -> tuple[np.ndarray, np.ndarray, tuple[float, float], float, int, float]:
    """(θ = (k_T, c, b_N, b_E), 95 % half widths, (thrust delay, velocity latency) [s], rms
    [m/s²], rows, condition number) of the translation model (module docstring); the two
    delays are the pair on a 10 ms grid with the smallest residual."""
    best = None
    for dv in np.arange(0.0, max_vel_delay_s + 1e-9, 0.01):
        for dt in np.arange(0.0, max_thrust_delay_s + 1e-9, 0.01):
            A, y = translation_system(segments, window_s, float(dt), float(dv))
            if y.size < 90:
                raise InsufficientExcitation(
                    f"only {y.size // 3} usable rows in the air (need >= 30)"
                )
            sol, *_ = np.linalg.lstsq(A, y, rcond=None)
            cost = float(np.sum((A @ sol - y) ** 2))
            if best is None or cost < best[0]:
                best = (cost, (float(dt), float(dv)), A, y)
    assert best is not None
    _, delays, A, y = best
    sol, ci, res = ls_with_ci(A, y, n_axes=3)
    rms = math.sqrt(float(np.mean(res**2)))
    return sol, ci, delays, rms, y.size // 3, condition_number(A[:, :2])


# ------------------------------------------------------------------------- excitation checks

MANOEUVRES = {
    "time": "at least {need:g} s in the air (take off, hover, land)",
    "attitude": "roll/pitch setpoint steps (sharp starts and stops of horizontal moves)",
    "speed": "horizontal speed changes: accelerate to >= {need:g} m/s, then stop",
}


def excitation(segments: list[Segment]) -> dict[str, float]:
    """What the logs excite: flight time [s], the spread of the roll/pitch setpoints around
    their 1 s mean [rad], the largest horizontal speed and its spread [m/s]."""
    if not segments:
        return {"flight_s": 0.0, "attitude_steps_rad": 0.0, "speed_max_m_s": 0.0,
                "speed_std_m_s": 0.0}  # fmt: skip
    flight = sum(float(s.t[-1] - s.t[0]) for s in segments)
    hp, spd = [], []
    for s in segments:
        n = max(1, round(1.0 / s.dt))
        k = np.ones(n) / n
        for j in range(2):
            u = s.sp_att[:, j]
            hp.append(u - np.convolve(u, k, mode="same"))
        spd.append(np.hypot(s.vel[:, 0], s.vel[:, 1]))
    sp = np.concatenate(spd)
    return {
        "flight_s": flight,
        "attitude_steps_rad": float(np.std(np.concatenate(hp))),
        "speed_max_m_s": float(np.percentile(sp, 98)),
        "speed_std_m_s": float(np.std(sp)),
    }


NEED = {"flight_s": 10.0, "attitude_steps_rad": math.radians(0.5), "speed_max_m_s": 0.5,
        "speed_std_m_s": 0.15}  # fmt: skip


def check_excitation(ex: dict[str, float]) -> None:
    """Raise :class:`InsufficientExcitation` naming the first manoeuvre the logs lack."""
    if ex["flight_s"] < NEED["flight_s"]:
        raise InsufficientExcitation(
            f"too little excitation: {ex['flight_s']:.1f} s in the air; fly "
            + MANOEUVRES["time"].format(need=NEED["flight_s"])
        )
    if ex["attitude_steps_rad"] < NEED["attitude_steps_rad"]:
        raise InsufficientExcitation(
            f"too little excitation for the attitude time constant (setpoint steps "
            f"{math.degrees(ex['attitude_steps_rad']):.2f} deg rms, need "
            f"{math.degrees(NEED['attitude_steps_rad']):.1f}); fly {MANOEUVRES['attitude']}"
        )
    if ex["speed_max_m_s"] < NEED["speed_max_m_s"] or ex["speed_std_m_s"] < NEED["speed_std_m_s"]:
        raise InsufficientExcitation(
            f"too little excitation for the drag (horizontal speed up to "
            f"{ex['speed_max_m_s']:.2f} m/s, spread {ex['speed_std_m_s']:.2f} m/s); fly "
            + MANOEUVRES["speed"].format(need=NEED["speed_max_m_s"])
        )


MAX_CONDITION = 30.0
"""Largest accepted condition number of the (thrust, drag) regressors with unit columns."""


def identify(
    paths: list[str | Path],
    *,
    skip_s: float = 0.0,
    window_s: float = 0.5,
    max_rel_ci: float = 0.1,
) -> SysidResult:
    """Fit the model to one or more experiment logs (module docstring); refuses
    (:class:`InsufficientExcitation`) when the logs do not determine it."""
    if not paths:
        raise DataError("sysid: no logs given")
    segs: list[Segment] = []
    for p in paths:
        log = read_experiment_log(p)
        if not log["t_s"]:
            raise DataError(f"{p}: empty log")
        try:
            segs += segments_from_log(log, skip_s=skip_s)
        except DataError as e:
            raise DataError(f"{p}: {e}") from None
    where = paths[0] if len(paths) == 1 else f"{len(paths)} logs"
    ex = excitation(segs)
    try:
        check_excitation(ex)
        tau, delay, off, rms_a, n_a = fit_attitude(segs)
        sol, ci, s_thr, rms_t, n_t, cond = fit_translation(segs, window_s=window_s)
    except InsufficientExcitation as e:
        raise InsufficientExcitation(f"{where}: {e}") from None
    if cond > MAX_CONDITION:
        raise InsufficientExcitation(
            f"{where}: thrust and drag are not separable (condition {cond:.0f} > "
            f"{MAX_CONDITION:g}); fly {MANOEUVRES['speed'].format(need=NEED['speed_max_m_s'])}"
        )
    kt, c = Param(float(sol[0]), float(ci[0])), Param(float(sol[1]), float(ci[1]))
    for name, p, why in (
        ("attitude time constant", tau, MANOEUVRES["attitude"]),
        ("thrust coefficient", kt, "climbs and descents"),
        ("drag", c, MANOEUVRES["speed"].format(need=NEED["speed_max_m_s"])),
    ):
        if not p.value > 0 or p.rel > max_rel_ci:
            raise InsufficientExcitation(
                f"{where}: {name} undetermined ({p.value:.3g} ± {p.ci95:.2g}, more than "
                f"± {100 * max_rel_ci:g} %); fly {why}"
            )
    return SysidResult(
        attitude_time_constant_s=tau,
        attitude_delay_s=delay,
        thrust_coeff_m_s2=kt,
        drag_per_s=c,
        thrust_delay_s=s_thr[0],
        velocity_delay_s=s_thr[1],
        attitude_offset_rad=off,
        bias_m_s2=(float(sol[2]), float(sol[3])),
        attitude_rms_rad=rms_a,
        accel_rms_m_s2=rms_t,
        samples_attitude=n_a,
        samples_accel=n_t,
        flight_s=ex["flight_s"],
        condition=cond,
    )
