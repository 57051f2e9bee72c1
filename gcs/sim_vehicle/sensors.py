"""Simulated onboard sensors of N vehicles: IMU, PX4Flow (optical flow + its sonar), a downward
sonar, and a ground-truth stream (the paper's VICON), each with rate, noise, bias, delay and
dropouts (paper Sect. 4.2: "the IMU provides θ^I, ψ^I, PX4Flow provides ẋ^W, ẏ^W, ż^W").

Every sensor samples all vehicles at once (vectorised over N) from the world's
:class:`~gcs.sim_vehicle.dynamics.VehicleState`.  A sample is produced at the sensor's rate,
becomes *visible* ``delay_s`` later, and is lost with probability ``dropout``; consumers call
:meth:`Sensor.latest` (the last visible sample of one vehicle, with its measurement time) or
:meth:`Sensor.take` (the same, but only once per new sample).  Biases are drawn once per vehicle
(``bias_std``) at construction; white noise (``noise_std``) per sample.  All randomness comes from
one seeded generator per sensor, so a run is reproducible from the world seed.

Documented choices where the real sensors are vaguer:

* IMU: angles with noise and a constant bias; gyro = Euler angle rates (small-angle body rates);
  accelerometer = specific force in body FRD, ``R^T (a - g e_D)``.
* PX4Flow: velocity over ground in body x/y (forward/right) [m/s]; quality 255 between 0.5 m and
  3 m altitude, falling linearly to 0 at 0.3 m and at 5 m; velocity noise grows with altitude
  (``noise_std * (1 + h / 2 m)``); no output (quality 0) on the ground. Flow is integrated every
  physics step as OPTICAL_FLOW_RAD does: ``integrated_x = ∫(ω_x − v_y/h) dt``,
  ``integrated_y = ∫(ω_y + v_x/h) dt`` (MAVLink sign convention), plus the integrated gyro.
* Sonar: slant range ``h / (cos roll cos pitch)`` with noise, valid between 0.3 m and 4.0 m
  (MaxBotix HRLV-EZ4 on the PX4Flow); out of range gives ``valid = False``.
* Field sensor (paper Sect. 6.2): the intensity of the scenario's virtual
  transmitters, eq. (13), evaluated by :meth:`gcs.fields.SignalField.measure` (the planners'
  implementation) at the vehicle's *true* position, with its multiplicative (``noise_rel``) and
  additive (``noise_abs``) Gaussian noise drawn from this sensor's generator; rate, delay and
  dropouts from its :class:`SensorSpec` (``noise_std``/``bias_std`` unused).  The MAVLink board
  sends each sample once as ``NAMED_VALUE_FLOAT`` name ``"FIELD"``, ``time_boot_ms`` = the
  measurement time (:mod:`gcs.sim_vehicle.mavlink_vehicle`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numba
import numpy as np

from gcs.fields import SignalField
from gcs.sim_vehicle.dynamics import G, VehicleState


@dataclass(frozen=True)
class SensorSpec:
    """Timing and error model of one sensor.

    rate_hz: sample rate [Hz]; noise_std: white noise std per sample (sensor units);
    bias_std: std of the constant per-vehicle bias (sensor units); delay_s: latency from
    measurement to visibility [s]; dropout: probability that a sample is lost (0..1).
    """

    rate_hz: float
    noise_std: float = 0.0
    bias_std: float = 0.0
    delay_s: float = 0.0
    dropout: float = 0.0

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"sensor rate_hz must be > 0, got {self.rate_hz}")
        if not 0.0 <= self.dropout <= 1.0:
            raise ValueError(f"sensor dropout must be in [0, 1], got {self.dropout}")
        if self.delay_s < 0 or self.noise_std < 0 or self.bias_std < 0:
            raise ValueError("sensor noise_std, bias_std and delay_s must be >= 0")


IMU_DEFAULT = SensorSpec(rate_hz=200.0, noise_std=math.radians(0.3), bias_std=math.radians(0.5))
FLOW_DEFAULT = SensorSpec(rate_hz=20.0, noise_std=0.03, bias_std=0.005, delay_s=0.01)
SONAR_DEFAULT = SensorSpec(rate_hz=20.0, noise_std=0.01, delay_s=0.02)
TRUTH_DEFAULT = SensorSpec(rate_hz=100.0)
FIELD_DEFAULT = SensorSpec(rate_hz=10.0)

SONAR_MIN_M, SONAR_MAX_M = 0.3, 4.0
FLOW_MIN_M, FLOW_GOOD_LO_M, FLOW_GOOD_HI_M, FLOW_MAX_M = 0.3, 0.5, 3.0, 5.0


def flow_quality(alt_m: np.ndarray) -> np.ndarray:
    """PX4Flow quality 0..255 as a function of altitude above ground [m] (documented choice)."""
    h = np.asarray(alt_m, dtype=float)
    rise = np.clip((h - FLOW_MIN_M) / (FLOW_GOOD_LO_M - FLOW_MIN_M), 0.0, 1.0)
    fall = np.clip((FLOW_MAX_M - h) / (FLOW_MAX_M - FLOW_GOOD_HI_M), 0.0, 1.0)
    return np.round(255.0 * np.minimum(rise, fall)).astype(np.int64)


def body_from_ned(att: np.ndarray, v_ned: np.ndarray) -> np.ndarray:
    """Rotate (N,3) NED vectors into body FRD with (N,3) roll/pitch/yaw (ZYX), i.e. R^T v."""
    out = np.empty((att.shape[0], 3))
    _body_from_ned(
        np.ascontiguousarray(att, np.float64), np.ascontiguousarray(v_ned, np.float64), out
    )
    return out


@numba.njit(cache=True)
def _body_from_ned(att, v, out):
    for i in range(att.shape[0]):
        cr, sr = math.cos(att[i, 0]), math.sin(att[i, 0])
        cp, sp = math.cos(att[i, 1]), math.sin(att[i, 1])
        cy, sy = math.cos(att[i, 2]), math.sin(att[i, 2])
        vn, ve, vd = v[i, 0], v[i, 1], v[i, 2]
        # rows of R^T = columns of R = Rz Ry Rx
        out[i, 0] = cp * cy * vn + cp * sy * ve - sp * vd
        out[i, 1] = (sr * sp * cy - cr * sy) * vn + (sr * sp * sy + cr * cy) * ve + sr * cp * vd
        out[i, 2] = (cr * sp * cy + sr * sy) * vn + (cr * sp * sy - sr * cy) * ve + cr * cp * vd


class Sensor:
    """Base class: scheduling, delay line, dropouts, per-vehicle bias, and reading samples.

    Subclasses implement :meth:`measure` (the error-free values, a dict of (N,...) arrays) and
    declare which keys get noise/bias in ``noisy_keys``.
    """

    noisy_keys: tuple[str, ...] = ()

    def __init__(self, n: int, spec: SensorSpec, rng: np.random.Generator) -> None:
        self.n = n
        self.spec = spec
        self.rng = rng
        self.period = 1.0 / spec.rate_hz
        self.next_t = 0.0
        self.bias = {
            k: rng.normal(0.0, spec.bias_std, size=self._shape(k)) if spec.bias_std else 0.0
            for k in self.noisy_keys
        }
        self._queue: deque[tuple[float, float, dict[str, np.ndarray], np.ndarray]] = deque()
        self._lv: dict[str, np.ndarray] | None = None  # latest visible values, (N, ...) each
        self._lt = np.full(n, np.nan)  # their measurement times
        self._seq = np.zeros(n, dtype=np.int64)
        self._taken = np.zeros(n, dtype=np.int64)
        self.enabled = np.ones(n, dtype=bool)
        """Per-vehicle switch (fault injection: a sensor dropout window sets it False)."""
        self.dropped = np.zeros(n, dtype=np.int64)

    def _shape(self, key: str) -> tuple[int, ...]:
        return (self.n,)

    def measure(self, t: float, state: VehicleState) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def integrate(self, dt: float, state: VehicleState) -> None:
        """Called every physics step (sensors that integrate override it)."""

    def update(self, t: float, state: VehicleState) -> None:
        """Sample when due (call after each physics step) and release delayed samples."""
        if t + 1e-12 >= self.next_t:
            # keep the schedule on the grid k/rate even when steps don't divide it
            self.next_t += self.period * max(1, math.floor((t - self.next_t) / self.period) + 1)
            vals = self.measure(t, state)
            for k in self.noisy_keys:
                noise = self.rng.normal(0.0, self.spec.noise_std, size=vals[k].shape)
                vals[k] = vals[k] + self.bias[k] + noise * self._noise_scale(k, vals)
            self._post(vals)
            lost = self.rng.random(self.n) < self.spec.dropout if self.spec.dropout else None
            lost = ~self.enabled if lost is None else lost | ~self.enabled
            self.dropped += lost
            self._queue.append((t + self.spec.delay_s, t, vals, ~lost))
        while self._queue and self._queue[0][0] <= t + 1e-12:
            _, t_meas, vals, ok = self._queue.popleft()
            if self._lv is None:
                self._lv = {k: np.zeros_like(v) for k, v in vals.items()}
            if ok.all():
                for k, v in vals.items():
                    self._lv[k][...] = v
            else:
                for k, v in vals.items():
                    self._lv[k][ok] = v[ok]
            self._lt[ok] = t_meas
            self._seq += ok
            self._deliver(t_meas, vals, ok)

    def _post(self, vals: dict[str, np.ndarray]) -> None:
        """Adjust a noisy sample before it is queued (wrap angles, flag validity)."""

    def _deliver(self, t_meas: float, vals: dict[str, np.ndarray], ok: np.ndarray) -> None:
        """Called when a sample becomes visible for the vehicles in ``ok``."""

    def _noise_scale(self, key: str, vals: dict[str, np.ndarray]) -> np.ndarray | float:
        return 1.0

    def latest(self, i: int) -> tuple[float, dict[str, float | np.ndarray]] | None:
        """(measurement time [s], values) of vehicle i's last visible sample, or None."""
        if self._lv is None or self._seq[i] == 0:
            return None
        return float(self._lt[i]), {k: v[i] for k, v in self._lv.items()}

    def take(self, i: int) -> tuple[float, dict[str, float | np.ndarray]] | None:
        """Like :meth:`latest` but returns each sample only once (None if nothing new)."""
        if self._taken[i] == self._seq[i]:
            return None
        self._taken[i] = self._seq[i]
        return self.latest(i)


class Imu(Sensor):
    """Attitude [rad], Euler rates [rad/s], specific force in body FRD [m/s²]."""

    noisy_keys = ("att", "gyro", "accel")

    def _shape(self, key: str) -> tuple[int, ...]:
        return (self.n, 3)

    def measure(self, t: float, state: VehicleState) -> dict[str, np.ndarray]:
        f_ned = state.acc - np.array([0.0, 0.0, G])
        f_ned[state.on_ground] = np.array([0.0, 0.0, -G])
        return {
            "att": state.att.copy(),
            "gyro": state.rate.copy(),
            "accel": body_from_ned(state.att, f_ned),
        }

    def _noise_scale(self, key: str, vals: dict[str, np.ndarray]) -> float:
        return 10.0 if key == "accel" else 1.0  # accelerometer noise std = 10 × the angle std

    def _post(self, vals: dict[str, np.ndarray]) -> None:
        a = vals["att"]
        a[:, 2] = (a[:, 2] + math.pi) % (2 * math.pi) - math.pi  # yaw into [-pi, pi)


class Px4Flow(Sensor):
    """PX4Flow: body-frame ground velocity, quality, and OPTICAL_FLOW_RAD integrals.

    Values per sample: ``vel`` (2,) body x/y [m/s] (noise and bias), ``quality`` 0..255,
    ``distance_m`` (its sonar), ``integrated`` (2,) flow [rad], ``integrated_gyro`` (3,) [rad],
    ``integration_time_s`` (since the previous sample).
    """

    noisy_keys = ("vel",)

    def __init__(self, n: int, spec: SensorSpec, rng: np.random.Generator) -> None:
        super().__init__(n, spec, rng)
        self._int_flow = np.zeros((n, 2))
        self._int_gyro = np.zeros((n, 3))
        self._int_t = np.zeros(n)
        self._racc = {
            "integrated": np.zeros((n, 2)),
            "integrated_gyro": np.zeros((n, 3)),
            "integration_time_s": np.zeros(n),
            "quality": np.zeros(n, dtype=np.int64),
            "distance_m": np.zeros(n),
        }
        self._rt = np.zeros(n)
        self._rhas = np.zeros(n, dtype=bool)

    def _shape(self, key: str) -> tuple[int, ...]:
        return (self.n, 2)

    def integrate(self, dt: float, state: VehicleState) -> None:
        h = np.maximum(-state.pos[:, 2], FLOW_MIN_M)
        vb = body_from_ned(state.att, state.vel)
        w = state.rate
        self._int_flow[:, 0] += (w[:, 0] - vb[:, 1] / h) * dt
        self._int_flow[:, 1] += (w[:, 1] + vb[:, 0] / h) * dt
        self._int_gyro += w * dt
        self._int_t += dt

    def measure(self, t: float, state: VehicleState) -> dict[str, np.ndarray]:
        alt = -state.pos[:, 2] + 0.0
        q = flow_quality(alt)
        vb = body_from_ned(state.att, state.vel)[:, :2]
        out = {
            "vel": vb,
            "quality": q,
            "distance_m": alt.copy(),
            "integrated": self._int_flow.copy(),
            "integrated_gyro": self._int_gyro.copy(),
            "integration_time_s": self._int_t.copy(),
        }
        self._int_flow[:] = 0.0
        self._int_gyro[:] = 0.0
        self._int_t[:] = 0.0
        return out

    def _noise_scale(self, key: str, vals: dict[str, np.ndarray]) -> np.ndarray:
        return (1.0 + np.clip(vals["distance_m"], 0.0, None) / 2.0)[:, None]

    def _deliver(self, t_meas: float, vals: dict[str, np.ndarray], ok: np.ndarray) -> None:
        r = self._racc
        r["integrated"][ok] += vals["integrated"][ok]
        r["integrated_gyro"][ok] += vals["integrated_gyro"][ok]
        r["integration_time_s"][ok] += vals["integration_time_s"][ok]
        r["quality"][ok] = vals["quality"][ok]
        r["distance_m"][ok] = vals["distance_m"][ok]
        self._rt[ok] = t_meas
        self._rhas |= ok

    def take_rad(self, i: int) -> tuple[float, dict[str, float | np.ndarray]] | None:
        """OPTICAL_FLOW_RAD view: flow and gyro integrated since the previous call (samples lost
        to dropouts are missing from the integral, as on the real sensor's I2C/serial link)."""
        if not self._rhas[i]:
            return None
        out = {k: v[i].copy() for k, v in self._racc.items()}
        for k in ("integrated", "integrated_gyro", "integration_time_s"):
            self._racc[k][i] = 0.0
        self._rhas[i] = False
        return float(self._rt[i]), out


class Sonar(Sensor):
    """Downward range finder: ``range_m`` (slant range [m]) and ``valid`` (inside its limits)."""

    noisy_keys = ("range_m",)

    def measure(self, t: float, state: VehicleState) -> dict[str, np.ndarray]:
        tilt = np.maximum(np.cos(state.att[:, 0]) * np.cos(state.att[:, 1]), 0.2)
        return {"range_m": np.maximum(-state.pos[:, 2], 0.0) / tilt}

    def _post(self, vals: dict[str, np.ndarray]) -> None:
        r = vals["range_m"]
        vals["valid"] = (r >= SONAR_MIN_M) & (r <= SONAR_MAX_M)


class GroundTruth(Sensor):
    """Exact position/velocity/attitude (the VICON of the paper's experiments): for logs and
    evaluation only, never fed into a vehicle's own estimate."""

    def measure(self, t: float, state: VehicleState) -> dict[str, np.ndarray]:
        return {"pos": state.pos.copy(), "vel": state.vel.copy(), "att": state.att.copy()}


class FieldSensor(Sensor):
    """Eq. (13) of the virtual transmitters at each vehicle's true position (module docstring):
    ``value`` (N,), dimensionless intensity, noise of ``field`` (a :class:`SignalField`)."""

    def __init__(
        self, n: int, spec: SensorSpec, rng: np.random.Generator, field: SignalField
    ) -> None:
        super().__init__(n, spec, rng)
        self.field = field

    def measure(self, t: float, state: VehicleState) -> dict[str, np.ndarray]:
        return {"value": np.asarray(self.field.measure(state.pos, self.rng), dtype=float)}


class FlowOdometry:
    """The board's own position estimate: PX4Flow velocities rotated by the IMU yaw and
    integrated (so it drifts like a real one), altitude from the sonar.

    ``update(imu_att, flow_vel_body, flow_quality, sonar_range, dt)`` for one vehicle; read
    ``pos``/``vel`` (NED [m], [m/s]).  Samples with quality below ``min_quality`` are ignored
    (velocity decays towards zero, as PX4's estimator coasts).
    """

    def __init__(self, min_quality: int = 50) -> None:
        self.min_quality = min_quality
        self.pos = np.zeros(3)
        self.vel = np.zeros(3)
        self.z_valid = False
        self._last_alt: float | None = None

    def reset(self, pos_ned: np.ndarray | None = None) -> None:
        self.pos = np.zeros(3) if pos_ned is None else np.array(pos_ned, dtype=float)
        self.vel = np.zeros(3)
        self._last_alt = None

    def predict(self, dt: float) -> None:
        self.pos[:2] += self.vel[:2] * dt

    def flow(self, yaw: float, vel_body_xy: np.ndarray, quality: int) -> None:
        if quality >= self.min_quality:
            c, s = math.cos(yaw), math.sin(yaw)
            vx, vy = float(vel_body_xy[0]), float(vel_body_xy[1])
            self.vel[0] = c * vx - s * vy
            self.vel[1] = s * vx + c * vy
        else:
            self.vel[:2] *= 0.9

    def altitude(self, alt_m: float, t: float, on_ground_hint: bool = False) -> None:
        """A valid height sample [m] (positive up) at time t [s]."""
        if self._last_alt is not None:
            t0, a0 = self._last_alt
            if t > t0:
                vz = -(alt_m - a0) / (t - t0)
                self.vel[2] = 0.7 * self.vel[2] + 0.3 * vz
        self._last_alt = (t, alt_m)  # type: ignore[assignment]
        self.pos[2] = -alt_m
        self.z_valid = True
