"""Identification of the linear model by least squares from flight logs (paper Sect. 4.2:
"parameters of the linear model are identified using Least Squares Method from the measured
flight data").

Input: experiment CSV logs (:mod:`gcs.onboard.logs`).  Model (eq. 8 with the board's first-order
attitude loop and linear drag, as the simulator and :class:`gcs.config.ModelConfig` use it):

* attitude: ``x' = (u - x) / τ`` for roll and pitch, ``u`` the setpoint.  With the setpoint held
  between log rows, ``x_{k+1} = u_k + (x_k - u_k) e^{-Δt_k/τ}`` exactly; τ minimises the squared
  one-step prediction error (a one-parameter least-squares fit, bounded search);
* translation: ``a - g e_D = -k_T T R(ψ,θ,φ) e_D - c v + b`` (NED), unknowns the thrust
  coefficient ``k_T = U_max / m`` [m/s² per unit thrust], the drag ``c`` [1/s] and a constant
  ``b`` per axis (absorbs a steady wind ``c w`` and sensor biases) — linear least squares over all
  three axes stacked.  ``a`` is the central difference of the velocity.

Columns used: ground truth (``truth_*``, simulation) when present, else the flight's own
measurements (attitude ``tel_*``, velocity ``vel_*_o`` from the estimator, thrust ``sp_thrust``).
The hover thrust follows as ``g / k_T`` and ``max_thrust_n = k_T * mass``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcs.errors import DataError
from gcs.geometry import rotation_zyx
from gcs.onboard.logs import read_experiment_log

G = 9.80665


@dataclass(frozen=True)
class SysidResult:
    """Fitted parameters; ``*_rms`` are the residual RMS; ``samples`` rows used per fit."""

    attitude_time_constant_s: float
    thrust_coeff_m_s2: float
    drag_per_s: float
    bias_m_s2: tuple[float, float, float]
    hover_thrust: float
    attitude_rms_rad: float
    accel_rms_m_s2: float
    samples_attitude: int
    samples_accel: int
    source: str

    def max_thrust_n(self, mass_kg: float) -> float:
        return self.thrust_coeff_m_s2 * mass_kg

    def snippet(self, mass_kg: float) -> str:
        """A ``[model]`` TOML snippet for a vehicle file."""
        return (
            "[model]  # identified by `gcs sysid` (least squares, Sect. 4.2)\n"
            f"mass_kg = {mass_kg:.4g}\n"
            f"max_thrust_n = {self.max_thrust_n(mass_kg):.4g}\n"
            f"attitude_time_constant_s = {self.attitude_time_constant_s:.4g}\n"
            f"drag_per_s = {self.drag_per_s:.4g}\n"
            f"# hover thrust {self.hover_thrust:.4f}; residuals: attitude "
            f"{math.degrees(self.attitude_rms_rad):.2f} deg, accel {self.accel_rms_m_s2:.3f} m/s^2\n"
        )


def _body_z_ned(att: np.ndarray) -> np.ndarray:
    """The body z axis in NED (third column of :func:`gcs.geometry.rotation_zyx`) for rows of
    (roll, pitch, yaw) [rad]; shape (n, 3)."""
    return np.array([rotation_zyx(r, p, y)[:, 2] for r, p, y in att]).reshape(-1, 3)


def _cols(log: dict[str, list], names: list[str]) -> np.ndarray:
    return np.column_stack([np.asarray(log[n], dtype=float) for n in names])


Segment = tuple[np.ndarray, ...]


def fit_attitude_tau(
    segments: list[Segment], bounds: tuple[float, float] = (0.005, 2.0)
) -> tuple[float, float, int]:
    """τ [s] of ``x' = (u - x)/τ`` from segments (t (n,), x (n,k), u (n,k)) [s, rad];
    returns (τ, rms [rad], rows used)."""
    from scipy.optimize import minimize_scalar

    parts = []
    for t, x, u in segments:
        dt = np.diff(t)
        x0, x1, u0 = x[:-1], x[1:], u[:-1]
        ok = (dt > 0) & np.all(np.isfinite(x0) & np.isfinite(x1) & np.isfinite(u0), axis=1)
        parts.append((dt[ok], x0[ok], x1[ok], u0[ok]))
    dt, x0, x1, u0 = (np.concatenate([p[k] for p in parts]) for k in range(4))
    if len(dt) < 20:
        raise DataError(f"attitude fit: only {len(dt)} usable rows (need >= 20)")

    def cost(log_tau: float) -> float:
        a = np.exp(-dt / math.exp(log_tau))[:, None]
        return float(np.sum((u0 + (x0 - u0) * a - x1) ** 2))

    r = minimize_scalar(cost, bounds=(math.log(bounds[0]), math.log(bounds[1])), method="bounded")
    return math.exp(r.x), math.sqrt(cost(r.x) / x0.size), len(dt)


def fit_translation(segments: list[Segment]) -> tuple[float, float, np.ndarray, float, int]:
    """(k_T, c, b (3,), rms, rows) of the translational model (module docstring) from segments
    (t (n,) [s], vel (n,3) NED [m/s], att (n,3) [rad], thrust (n,) [0..1])."""
    rows_A, rows_y = [], []
    for t, vel, att, thrust in segments:
        if len(t) < 3:
            continue
        dt2 = t[2:] - t[:-2]
        acc = (vel[2:] - vel[:-2]) / np.where(dt2 > 0, dt2, np.nan)[:, None]
        a_k, T, v = att[1:-1], thrust[1:-1], vel[1:-1]
        ez = _body_z_ned(a_k)
        ok = (
            np.all(np.isfinite(acc), axis=1)
            & np.all(np.isfinite(ez), axis=1)
            & np.isfinite(T)
            & np.all(np.isfinite(v), axis=1)
            & (T > 0.05)  # in the air, motors running
        )
        n = int(ok.sum())
        A = np.zeros((3 * n, 5))
        A[:, 0] = (-T[ok, None] * ez[ok]).reshape(-1)
        A[:, 1] = (-v[ok]).reshape(-1)
        for k in range(3):
            A[k::3, 2 + k] = 1.0
        rows_A.append(A)
        rows_y.append((acc[ok] - np.array([0.0, 0.0, G])).reshape(-1))
    A = np.concatenate(rows_A) if rows_A else np.zeros((0, 5))
    y = np.concatenate(rows_y) if rows_y else np.zeros(0)
    n = len(y) // 3
    if n < 30:
        raise DataError(f"translation fit: only {n} usable rows in flight (need >= 30)")
    sol, *_ = np.linalg.lstsq(A, y, rcond=None)
    rms = float(np.sqrt(np.mean((A @ sol - y) ** 2)))
    return float(sol[0]), float(sol[1]), sol[2:5], rms, n


def identify(paths: list[str | Path], *, skip_s: float = 2.0) -> SysidResult:
    """Fit the model to one or more experiment logs (the first ``skip_s`` of each skipped)."""
    if not paths:
        raise DataError("sysid: no logs given")
    att_segs: list[Segment] = []
    tr_segs: list[Segment] = []
    source = "truth"
    for p in paths:
        log = read_experiment_log(p)
        t = np.asarray(log["t_s"], dtype=float)
        if len(t) == 0:
            raise DataError(f"{p}: empty log")
        keep = t >= t[0] + skip_s
        truth = np.asarray(log.get("truth_vn_m_s", [math.nan]), dtype=float)
        if np.isfinite(truth).any():
            att = _cols(log, ["truth_roll_rad", "truth_pitch_rad", "truth_yaw_rad"])
            vel = _cols(log, ["truth_vn_m_s", "truth_ve_m_s", "truth_vd_m_s"])
            thrust = np.asarray(log["truth_thrust"], dtype=float)
            if not np.isfinite(thrust).any():
                thrust = np.asarray(log["sp_thrust"], dtype=float)
        else:
            source = "onboard measurements"
            att = _cols(log, ["tel_roll_rad", "tel_pitch_rad", "tel_yaw_rad"])
            att[:, 2] = np.nan_to_num(att[:, 2])
            vel = _cols(log, ["vel_n_o_m_s", "vel_e_o_m_s", "vel_d_o_m_s"])
            thrust = np.asarray(log["sp_thrust"], dtype=float)
        sp = _cols(log, ["sp_roll_rad", "sp_pitch_rad"])
        att_segs.append((t[keep], att[keep, :2], sp[keep]))
        tr_segs.append((t[keep], vel[keep], att[keep], thrust[keep]))
    tau, rms_a, n_a = fit_attitude_tau(att_segs)
    kt, c, b, rms_t, n_t = fit_translation(tr_segs)
    return SysidResult(
        attitude_time_constant_s=tau,
        thrust_coeff_m_s2=kt,
        drag_per_s=c,
        bias_m_s2=(float(b[0]), float(b[1]), float(b[2])),
        hover_thrust=G / kt if kt > 0 else math.nan,
        attitude_rms_rad=rms_a,
        accel_rms_m_s2=rms_t,
        samples_attitude=n_a,
        samples_accel=n_t,
        source=source,
    )
