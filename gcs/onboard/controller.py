"""The position controller of the paper, eq. (9): one PID per axis in the IMU frame.

Eq. (9) (paper notation)::

    θ_D = K_P e_x + K_D de_x/dt + K_I ∫ e_x dτ
    ψ_D = K_P e_y + K_D de_y/dt + K_I ∫ e_y dτ
    U_D = L_P e_z + L_D de_z/dt + L_I ∫ e_z dτ

Here, in the project's conventions (IMU frame I: x forward, y right, z down, horizontal — see
:mod:`gcs.onboard.coords`; FRD angles: pitch > 0 nose up, roll > 0 right wing down):

* the error ``e = p_des - p`` [m] is *how far the vehicle must move*, in frame I.  For a pattern
  target, ``p_des - p = r - r_des`` where ``r`` is the measured pattern position relative to the
  vehicle and ``r_des`` the desired one (both in I);
* ``de/dt = v_des - v`` [m/s] with ``v`` the *measured* velocity (PX4Flow / estimator), never a
  differentiated position (paper Sect. 4.2: the surface-relative speed is in the feedback);
* moving forward needs nose down, moving right needs right wing down, moving down needs less
  thrust, so with FRD signs::

      pitch_sp = -(K_P e_x + K_D de_x + K_I I_x)          [rad]
      roll_sp  = +(K_P e_y + K_D de_y + K_I I_y)          [rad]
      thrust   = T_hover - (L_P e_z + L_D de_z + L_I I_z)  [0..1], then / (cos roll cos pitch)

  (``T_hover = m g / U_max`` from the vehicle model; the tilt division keeps the vertical thrust
  when tilted — a documented choice, switch off with ``tilt_compensation=False``).

Limits: the tilt vector (roll, pitch) is scaled down to ``max_tilt_deg``; thrust is clamped to
``[thrust_min, thrust_max]``.  Anti-windup: each integral is clamped to ±``integral_limit_m_s``
[m s] and does not integrate further while its output is saturated in the direction the error
pushes (conditional integration).  Yaw hold with a rate-limited set-point: the held reference
``yaw_ref`` [rad] starts at the measured yaw and moves towards the set-point ``yaw_des`` (the
target's yaw, shortest way round) at most ``yaw_slew_rad_s`` (default 45 deg/s); then
``yaw_rate_sp = rate_ff + yaw_kp * wrap(yaw_ref - yaw)`` with ``rate_ff`` the reference's own
slew rate (feed-forward), clamped to ±``max_yaw_rate_rad_s``.  A set-point change therefore
turns the vehicle at a bounded rate instead of a yaw-rate step (the camera keeps its
neighbours; documented choice).  :meth:`reset` keeps ``yaw_ref`` (a retarget does not jerk the
heading); ``yaw_des=None`` = no yaw control (rate 0).

Gains come from :class:`gcs.config.ControllerConfig`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gcs.config import ControllerConfig
from gcs.geometry import wrap_angle
from gcs.types import AttitudeSetpoint

TILT_COMPENSATION_MIN_COS = 0.5
"""The thrust's tilt compensation divides by cos(roll) cos(pitch), floored at this (60 deg of
tilt: at most twice the thrust)."""
MAX_YAW_RATE_RAD_S = math.radians(60.0)
"""Default yaw-rate set-point limit [rad/s]."""
YAW_SLEW_RAD_S = math.radians(45.0)
"""Default slew rate of the held heading reference [rad/s]."""


@dataclass(frozen=True)
class ControlOutput:
    """One controller step: the setpoint plus the terms (for logs and Fig. 9 plots).

    error_m, error_rate_m_s, integral_m_s: (x, y, z) in frame I; saturated: tilt or thrust limit
    hit this step.
    """

    setpoint: AttitudeSetpoint
    error_m: tuple[float, float, float]
    error_rate_m_s: tuple[float, float, float]
    integral_m_s: tuple[float, float, float]
    saturated: bool


class PositionController:
    """Eq. (9) with limits, anti-windup and yaw hold (see the module docstring).

    ``hover_thrust``: thrust fraction that balances gravity (``ModelConfig.hover_thrust``).
    """

    def __init__(
        self,
        cfg: ControllerConfig,
        hover_thrust: float,
        *,
        tilt_compensation: bool = True,
        max_yaw_rate_rad_s: float = MAX_YAW_RATE_RAD_S,
        yaw_slew_rad_s: float = YAW_SLEW_RAD_S,
    ) -> None:
        self.cfg = cfg
        self.hover_thrust = float(hover_thrust)
        self.tilt_compensation = tilt_compensation
        self.max_yaw_rate = max_yaw_rate_rad_s
        self.yaw_slew = float(yaw_slew_rad_s)
        self.yaw_ref: float | None = None
        """The rate-limited held heading [rad] (None until the first yaw-controlled step)."""
        self.max_tilt = math.radians(cfg.max_tilt_deg)
        self.integral = np.zeros(3)
        self._last_t: float | None = None

    def reset(self) -> None:
        """Clear the integrals and the time base (on a target or mode change)."""
        self.integral[:] = 0.0
        self._last_t = None

    def update(
        self,
        t: float,
        error_I: np.ndarray,
        error_rate_I: np.ndarray,
        *,
        roll_rad: float = 0.0,
        pitch_rad: float = 0.0,
        yaw_rad: float = 0.0,
        yaw_des_rad: float | None = None,
    ) -> ControlOutput:
        """One step at time ``t`` [s].

        error_I: ``p_des - p`` in frame I [m]; error_rate_I: ``v_des - v`` in frame I [m/s];
        roll/pitch: measured attitude (for the thrust tilt compensation) [rad]; yaw, yaw_des:
        measured and held heading [rad] (``None`` = no yaw control, rate 0).
        """
        c = self.cfg
        e = np.asarray(error_I, dtype=float)
        de = np.asarray(error_rate_I, dtype=float)
        dt = 0.0 if self._last_t is None else max(0.0, t - self._last_t)
        self._last_t = t

        # candidate integral (anti-windup decided after we know about saturation)
        lim = c.integral_limit_m_s
        cand = np.clip(self.integral + e * dt, -lim, lim)

        def raw(integ: np.ndarray) -> tuple[float, float, float]:
            ux = c.kp * e[0] + c.kd * de[0] + c.ki * integ[0]
            uy = c.kp * e[1] + c.kd * de[1] + c.ki * integ[1]
            uz = c.lp * e[2] + c.ld * de[2] + c.li * integ[2]
            return ux, uy, uz

        ux, uy, uz = raw(cand)
        pitch, roll = -ux, uy
        tilt = math.hypot(roll, pitch)
        tilt_sat = tilt > self.max_tilt
        thrust_unc = self.hover_thrust - uz
        if self.tilt_compensation:
            thrust_unc /= max(math.cos(roll_rad) * math.cos(pitch_rad), TILT_COMPENSATION_MIN_COS)
        thrust_sat_hi = thrust_unc > c.thrust_max
        thrust_sat_lo = thrust_unc < c.thrust_min

        # conditional integration: freeze an axis' integral while its output is saturated and
        # the error would push it further into saturation
        new = cand.copy()
        if tilt_sat:
            for k in (0, 1):
                if e[k] * (ux, uy)[k] > 0:
                    new[k] = self.integral[k]
        if (thrust_sat_hi and e[2] < 0) or (thrust_sat_lo and e[2] > 0):
            new[2] = self.integral[2]
        if not np.array_equal(new, cand):
            ux, uy, uz = raw(new)
            pitch, roll = -ux, uy
            tilt = math.hypot(roll, pitch)
            thrust_unc = self.hover_thrust - uz
            if self.tilt_compensation:
                thrust_unc /= max(
                    math.cos(roll_rad) * math.cos(pitch_rad), TILT_COMPENSATION_MIN_COS
                )
        self.integral = new

        if tilt > self.max_tilt:
            s = self.max_tilt / tilt
            roll, pitch = roll * s, pitch * s
        thrust = min(max(thrust_unc, c.thrust_min), c.thrust_max)

        if yaw_des_rad is None:
            yaw_rate = 0.0
        else:
            if self.yaw_ref is None:
                self.yaw_ref = float(yaw_rad)
            step = wrap_angle(yaw_des_rad - self.yaw_ref)
            lim = self.yaw_slew * dt
            step = min(max(step, -lim), lim)
            self.yaw_ref = float(wrap_angle(self.yaw_ref + step))
            ff = step / dt if dt > 0 else 0.0
            yaw_rate = ff + c.yaw_kp * wrap_angle(self.yaw_ref - yaw_rad)
            yaw_rate = min(max(yaw_rate, -self.max_yaw_rate), self.max_yaw_rate)

        sp = AttitudeSetpoint(float(roll), float(pitch), float(yaw_rate), float(thrust))
        return ControlOutput(
            setpoint=sp,
            error_m=(float(e[0]), float(e[1]), float(e[2])),
            error_rate_m_s=(float(de[0]), float(de[1]), float(de[2])),
            integral_m_s=(float(new[0]), float(new[1]), float(new[2])),
            saturated=bool(tilt_sat or thrust_sat_hi or thrust_sat_lo),
        )
