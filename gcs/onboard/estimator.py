"""Relative-position estimator: ring detections + PX4Flow velocity + sonar + IMU attitude.

State (9, all in the odometry frame O of :mod:`gcs.onboard.coords`, NED-aligned by the board's
yaw, origin at start)::

    x = [p (3), v (3), r (3)]
    p: vehicle position (odometry, PX4Flow integrated; p_z = -height above ground) [m]
    v: vehicle velocity over ground [m/s]
    r: position of the *target* pattern relative to the vehicle body origin, r = q - p [m]

Process model (per axis; the axes are decoupled, so this is a Kalman filter per axis written
as one block-diagonal filter — the vision covariance couples them only through ``R``)::

    p' = v,   v' = a(att) - c v + w_a,   r' = -v + w_t

with ``a(att)`` the acceleration eq. (8) gives at hover thrust for the measured roll ψ / pitch θ
(in I: ``a_x = -g tan θ``, ``a_y = g tan ψ / cos θ``, rotated to O by the yaw; with the
commanded thrust known (:meth:`add_thrust`) ``a_z = g - g (T / T_hover) cos θ cos ψ``, else 0), ``c``
the model's linear drag [1/s], ``w_a`` white acceleration noise (``accel_noise`` horizontally, ``accel_noise_z`` vertically
where the thrust is not modelled, m²/s³) and
``w_t`` the target's own velocity as white noise (``target_noise_static`` for a fixed pattern,
``target_noise_moving`` for a neighbour, m²/s).  Discretised exactly for the white-noise terms
(Q of a continuous white-acceleration model).

Measurements (each with its own time stamp — see *delay* below).  A vision measurement updates
only ``r`` (the gain rows of ``p`` and ``v`` are zeroed, a "consider" update in Joseph form):
the pattern may move (a neighbour), and its motion must not leak into the odometry velocity
and height that the other axes and the failsafes rely on.

* **vision** (eq. 7 output, camera optical frame): ``r = R(ψ,θ,φ) (R_body_cam p_C + t_cam)``,
  i.e. moved to the body frame by the camera mount (:attr:`CameraMount.R_body_cam`,
  ``position_m``) and de-rotated by the IMU roll, pitch *and* yaw *at the frame's time*.
  Noise: standard deviations ``range_frac * d`` along the optical axis and
  ``hypot(lateral_frac, attitude_std_rad) * d`` across it (d = distance; Table 1 orders of
  magnitude, plus the IMU angle noise that enters through the de-rotation), rotated with the
  same matrices.
* **PX4Flow**: ground velocity in the body frame (forward, right: the sensor tilts with the
  body), ``z = (R(ψ,θ,φ)^T v)[:2]`` with the IMU attitude at the sample's time (so roll/pitch
  and the vertical velocity enter, not only the yaw); samples below ``min_quality`` are
  ignored; noise ``flow_std * (1 + h / 2 m)``.
* **sonar / altitude**: ``p_z = -h`` (flat ground assumed); a slant range is multiplied by
  ``cos ψ cos θ`` first; gated (chi² 1 dof 10.8), and re-initialised from the sample after
  ``alt_reinit_after_rejects`` consecutive rejections (a step in the ground, or a diverged z).

*Ground bound* (``ground_bound``, default on): the flat ground of the altitude model is a bound
on the state.  After every propagation and update (replays included) and in the prediction
:meth:`RelativeEstimator.estimate` returns, a position below it (``p_z > 0``) is put back on it,
``p_z := 0`` with ``v_z := min(v_z, 0)``; the covariance is left as it is.  The model has no
ground reaction: a vehicle standing on the ground below hover thrust (and below the sonar's
minimum range, so no height sample) would sink "below the ground" on the thrust model (the
level trim at minimum thrust sank it 0.6-1.1 m, and the take-off that followed overshot).

Paper Sect. 3.1 — a detection is used *only once the pattern was detected repeatedly*: a pattern
ID must be seen in ``confirm_frames`` (default **N = 3**, 0.1 s at 30 fps) consecutive frames
before its measurements enter the filter; any frame without it resets the count.  Every used
measurement is gated by its Mahalanobis distance (chi² 3 dof, ``gate_chi2`` = 16.27, p = 0.999);
after ``reinit_after_rejects`` consecutive rejections, or when the last used detection is older
than ``detection_hold_s``, the relative state is re-initialised from the next confirmed
measurement.  Through dropouts ``r`` coasts on the odometry velocity (``r' = -v``); the estimate
counts as valid for ``detection_hold_s`` after the last used detection
(:class:`gcs.config.FailsafeConfig`).

*Measurement delay*: camera frames (capture time + processing) arrive late and the PX4Flow has
its own latency.  Every sample carries the time it was *measured*.  The filter keeps the events
of the last ``history_s`` seconds with a state snapshot after each one; a sample older than the
newest processed event rolls the filter back to the snapshot before it and re-propagates through
the later events in time order (a short state history with re-propagation).  Samples older
than the history are dropped and counted (``stats['too_late']``).

*Implementation*: prediction and update are numba kernels (``cache=True``) with the formulas
and product order of a plain numpy transcription (tests/unit/test_estimator_kernels.py: equal
to ~1e-12, a whole run with replays to 1e-9); the state arrays are copy-on-write, so each
history snapshot keeps references instead of copies.  That costs a third of the numpy version's
CPU, which is ~40 % of the onboard main thread (docs/ONBOARD.md, "Estimator").
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numba import njit

from gcs.geometry import rotation_zyx
from gcs.types import Detection

G = 9.80665
_I9 = np.eye(9)
_H_ALT = np.zeros((1, 9))
_H_ALT[0, 2] = 1.0
_H_VIS = np.zeros((3, 9))
_H_VIS[0, 6] = _H_VIS[1, 7] = _H_VIS[2, 8] = 1.0


# ------------------------------------------------------------------------------ kernels
# The filter's algebra as numba kernels (10 onboard processes share one machine: as numpy, the
# 9x9 algebra is ~40 % of the onboard main thread, a few µs of interpreter and ufunc overhead
# per small product).  Same formulas, same order of the products as the numpy transcription (in
# tests/unit/test_estimator.py and compared there to ~1e-12); no fastmath.  They return new
# arrays and never write into their inputs: the filter state is copy-on-write, so a history
# snapshot can keep a reference instead of a copy.


@njit(cache=True)
def _matmul(A, B):  # pragma: no cover - numba
    n, m, k = A.shape[0], A.shape[1], B.shape[1]
    C = np.zeros((n, k))
    for i in range(n):
        for j in range(k):
            acc = 0.0
            for q in range(m):
                acc += A[i, q] * B[q, j]
            C[i, j] = acc
    return C


@njit(cache=True)
def _predict_kernel(x, P, dt, ax, ay, az, c, qa_h, qa_z, qt):  # pragma: no cover - numba
    """(x, P) propagated by dt [s]: the mean of v' = a - c v (+ p' = v, r' = -v) integrated
    exactly, P' = F P F^T + Q with Q of the continuous white-acceleration model."""
    a = np.array([ax, ay, az])
    fv = math.exp(-c * dt)
    gv = (1.0 - fv) / c if c > 0 else dt
    xn = x.copy()
    for k in range(3):
        v0 = x[3 + k]
        if c > 0:
            vt = a[k] / c
            v1 = vt + (v0 - vt) * fv
            dp = vt * dt + (v0 - vt) * gv
        else:
            v1 = v0 + a[k] * dt
            dp = v0 * dt + 0.5 * a[k] * dt * dt
        xn[k] = x[k] + dp
        xn[3 + k] = v1
        xn[6 + k] = x[6 + k] - dp
    F = np.eye(9)
    for k in range(3):
        F[k, 3 + k] = gv
        F[3 + k, 3 + k] = fv
        F[6 + k, 3 + k] = -gv
    q3, q2 = dt**3 / 3.0, dt**2 / 2.0
    Q = np.zeros((9, 9))
    for k in range(3):
        qa = qa_z if k == 2 else qa_h
        ip, iv, ir = k, 3 + k, 6 + k
        Q[ip, ip] = qa * q3
        Q[ip, iv] = qa * q2
        Q[iv, ip] = qa * q2
        Q[iv, iv] = qa * dt
        Q[ir, ir] = qa * q3 + qt * dt
        Q[ir, iv] = -qa * q2
        Q[iv, ir] = -qa * q2
        Q[ir, ip] = -qa * q3
        Q[ip, ir] = -qa * q3
    Pn = _matmul(_matmul(F, P), F.T) + Q
    return xn, Pn


@njit(cache=True)
def _inverse(S):  # pragma: no cover - numba
    """Inverse of a 1x1, 2x2 or 3x3 matrix (adjugate / determinant); ok False if singular."""
    m = S.shape[0]
    Si = np.zeros((m, m))
    if m == 1:
        if S[0, 0] == 0.0:
            return Si, False
        Si[0, 0] = 1.0 / S[0, 0]
        return Si, True
    if m == 2:
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        if det == 0.0:
            return Si, False
        Si[0, 0] = S[1, 1] / det
        Si[0, 1] = -S[0, 1] / det
        Si[1, 0] = -S[1, 0] / det
        Si[1, 1] = S[0, 0] / det
        return Si, True
    a, b, c = S[0, 0], S[0, 1], S[0, 2]
    d, e, f = S[1, 0], S[1, 1], S[1, 2]
    g, h, i = S[2, 0], S[2, 1], S[2, 2]
    A, B, C = e * i - f * h, -(d * i - f * g), d * h - e * g
    det = a * A + b * B + c * C
    if det == 0.0:
        return Si, False
    Si[0, 0] = A / det
    Si[1, 0] = B / det
    Si[2, 0] = C / det
    Si[0, 1] = -(b * i - c * h) / det
    Si[1, 1] = (a * i - c * g) / det
    Si[2, 1] = -(a * h - b * g) / det
    Si[0, 2] = (b * f - c * e) / det
    Si[1, 2] = -(a * f - c * d) / det
    Si[2, 2] = (a * e - b * d) / det
    return Si, True


@njit(cache=True)
def _update_kernel(x, P, z, H, R, gate, lo, hi):  # pragma: no cover - numba
    """Kalman update with z = H x + noise(R) (m <= 3): innovation gated by its Mahalanobis
    distance (``gate`` < 0: no gate), gain rows outside ``lo:hi`` zeroed (a "consider"
    update), covariance in Joseph form.  Returns (used, x, P)."""
    m = z.shape[0]
    nu = z - _matmul(H, x.reshape(9, 1)).reshape(m)
    S = _matmul(_matmul(H, P), H.T) + R
    Si, ok = _inverse(S)
    if not ok:
        return False, x, P
    if gate >= 0:
        d2 = _matmul(_matmul(nu.reshape(1, m), Si), nu.reshape(m, 1))[0, 0]
        if d2 > gate:
            return False, x, P
    K = _matmul(_matmul(P, H.T), Si)
    for r in range(9):
        if r < lo or r >= hi:
            for j in range(m):
                K[r, j] = 0.0
    xn = x + _matmul(K, nu.reshape(m, 1)).reshape(9)
    IKH = np.eye(9) - _matmul(K, H)
    Pn = _matmul(_matmul(IKH, P), IKH.T) + _matmul(_matmul(K, R), K.T)
    return True, xn, Pn


def _warm_kernels() -> None:
    """Compile (or load from the numba cache) before the first sample, not in flight."""
    x, P = np.zeros(9), np.eye(9)
    _predict_kernel(x, P, 0.01, 0.0, 0.0, 0.0, 0.35, 0.5, 4.0, 1e-4)
    for m in (1, 2, 3):
        H = np.zeros((m, 9))
        H[:, :m] = np.eye(m)
        _update_kernel(x, P, np.zeros(m), H, np.eye(m), 10.0, 0, 9)


_warmed = False


@dataclass(frozen=True)
class EstimatorParams:
    """Tuning of the estimator (units in the names; see the module docstring)."""

    confirm_frames: int = 3
    gate_chi2: float = 16.27
    reinit_after_rejects: int = 8
    detection_hold_s: float = 1.0
    history_s: float = 0.5
    accel_noise: float = 0.5
    accel_noise_z: float = 4.0
    alt_reinit_after_rejects: int = 5
    target_noise_static: float = 1e-4
    target_noise_moving: float = 0.02
    range_frac: float = 0.01
    lateral_frac: float = 0.003
    attitude_std_rad: float = 0.006
    min_vision_std_m: float = 0.005
    flow_std_m_s: float = 0.04
    sonar_std_m: float = 0.02
    min_quality: int = 50
    drag_per_s: float = 0.35
    use_attitude_input: bool = True
    init_rel_std_m: float = 0.5
    init_vel_std_m_s: float = 0.5
    ground_bound: bool = True


@dataclass(frozen=True)
class FlowSample:
    """PX4Flow output: ground velocity along the body x/y axes (forward, right) [m/s],
    quality 0..255, and the sonar slant range [m] (None if invalid)."""

    time_s: float
    vx_m_s: float
    vy_m_s: float
    quality: int
    ground_distance_m: float | None = None


@dataclass(frozen=True)
class Estimate:
    """The estimate at ``time_s`` (frame O; see the module docstring).

    rel_valid: a target pattern measurement was used less than ``detection_hold_s`` ago;
    since_detection_s: time since that measurement (inf if never); alt_valid: a height sample
    was used; rel_cov: 3x3 covariance of ``rel_m``.
    """

    time_s: float
    pos_m: np.ndarray
    vel_m_s: np.ndarray
    rel_m: np.ndarray
    rel_cov: np.ndarray
    rel_valid: bool
    since_detection_s: float
    alt_valid: bool
    yaw_rad: float


@dataclass
class _Event:
    t: float
    seq: int
    kind: str  # "att" | "flow" | "alt" | "vis"
    data: tuple


@dataclass
class _Snap:
    t: float
    x: np.ndarray
    P: np.ndarray
    att: tuple[float, float, float]
    rel_init: bool
    t_vis: float
    rejects: int
    alt_valid: bool
    alt_rejects: int = 0
    thrust_ratio: float | None = None


class RelativeEstimator:
    """The filter of the module docstring.

    R_body_cam, cam_pos_m: camera mount (``VehicleConfig.camera.mount``); target_id: pattern ID
    whose relative position is estimated (None: plain rings / any ID — the detection nearest the
    prediction is used); target_moving: the target is a neighbour (larger target noise).
    """

    def __init__(
        self,
        R_body_cam: np.ndarray,
        cam_pos_m: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0),
        params: EstimatorParams | None = None,
        *,
        target_id: int | None = None,
        target_moving: bool = False,
    ) -> None:
        global _warmed
        if not _warmed:
            _warm_kernels()
            _warmed = True
        self.p = params or EstimatorParams()
        self.R_bc = np.asarray(R_body_cam, dtype=float)
        self.t_c = np.asarray(cam_pos_m, dtype=float)
        self.target_id = target_id
        self.target_moving = target_moving
        self.x = np.zeros(9)
        self.P = np.diag([1e-4] * 3 + [self.p.init_vel_std_m_s**2] * 3 + [1e2] * 3)
        self.t = 0.0
        self._started = False
        self.att = (0.0, 0.0, 0.0)
        self.rel_init = False
        self.t_vis = -math.inf
        self.rejects = 0
        self.alt_valid = False
        self.alt_rejects = 0
        self.thrust_ratio: float | None = None
        self._rot_att: tuple[float, float, float] | None = None
        self._rot = np.eye(3)
        self._hist: deque[tuple[_Event, _Snap]] = deque()
        self._seq = 0
        self._consec: dict[int | None, int] = {}
        self.stats = {"vision_used": 0, "vision_rejected": 0, "unconfirmed": 0, "too_late": 0}
        self.stats.update({"flow_used": 0, "flow_rejected": 0, "alt_used": 0, "alt_rejected": 0})
        self.stats.update({"reinit": 0, "replays": 0, "alt_reinit": 0})

    # ----------------------------------------------------------------------------- inputs

    def set_target(self, target_id: int | None, moving: bool | None = None) -> None:
        """Estimate the relative position of another pattern from now on (resets ``r``)."""
        if target_id != self.target_id:
            self.target_id = target_id
            self.rel_init = False
            self.t_vis = -math.inf
            self._consec.clear()
        if moving is not None:
            self.target_moving = moving

    def add_attitude(self, t: float, roll_rad: float, pitch_rad: float, yaw_rad: float) -> None:
        """IMU attitude sample measured at ``t`` [s]."""
        self._push(_Event(t, 0, "att", (roll_rad, pitch_rad, yaw_rad)))

    def add_thrust(self, t: float, thrust: float, hover_thrust: float) -> None:
        """Commanded collective thrust (0..1) from ``t`` on; ``hover_thrust`` balances g."""
        self._push(_Event(t, 0, "thr", (float(thrust) / max(hover_thrust, 1e-3),)))

    def add_flow(self, s: FlowSample) -> None:
        """PX4Flow sample (velocity and, if given, its sonar)."""
        if s.quality >= self.p.min_quality:
            self._push(_Event(s.time_s, 0, "flow", (s.vx_m_s, s.vy_m_s)))
        if s.ground_distance_m is not None and s.ground_distance_m > 0:
            self._push(_Event(s.time_s, 0, "alt", (float(s.ground_distance_m), True)))

    def add_altitude(self, t: float, height_m: float, *, slant: bool = False) -> None:
        """Height above ground [m] (positive up); ``slant`` = raw range along the body z."""
        self._push(_Event(t, 0, "alt", (float(height_m), slant)))

    def add_detections(self, t: float, detections: list[Detection]) -> Detection | None:
        """All detections of the frame captured at ``t`` [s]; returns the one used (if any).

        Applies the N-consecutive-frames rule per pattern ID before anything enters the filter.
        Without a target ID (``target_id=None``: an odometry hover, or a pattern target without
        an ID) any confirmed detection is a candidate — unread IDs (``pattern_id=None``) and
        read ones alike — and the one nearest the prediction is used (so the onboard relay
        reports the neighbours it sees while hovering, e.g. for the FSS flight's visual anchor).
        """
        seen = {d.pattern_id for d in detections}
        for pid in list(self._consec):
            if pid not in seen:
                self._consec[pid] = 0
        for pid in seen:
            self._consec[pid] = self._consec.get(pid, 0) + 1
        if self.target_id is None:
            # any ID (the class docstring): each candidate's own ID confirmed (N frames)
            cands = [d for d in detections if self.confirmed(d.pattern_id)]
            if not cands:
                self.stats["unconfirmed"] += bool(detections)
                return None
        else:
            cands = [d for d in detections if d.pattern_id == self.target_id]
            if not cands:
                return None
            if self._consec.get(self.target_id, 0) < self.p.confirm_frames:
                self.stats["unconfirmed"] += 1
                return None
        if len(cands) > 1:
            pred = self.x[6:9] if self.rel_init else None
            if pred is None:
                cands.sort(key=lambda d: d.distance_m)
            else:
                cands.sort(key=lambda d: float(np.linalg.norm(self._vision_r(d, self.att) - pred)))
        d = cands[0]
        self._push(_Event(t, 0, "vis", (d,)))
        return d

    def confirmed(self, pattern_id: int | None) -> bool:
        """True while ``pattern_id`` has been detected in the last ``confirm_frames`` frames."""
        return self._consec.get(pattern_id, 0) >= self.p.confirm_frames

    # ----------------------------------------------------------------------------- output

    def estimate(self, t: float) -> Estimate:
        """The state predicted to ``t`` [s] (does not change the filter)."""
        x, P = self.x, self.P
        if t > self.t:
            x, P = self._predict(x, P, t - self.t, self.att)
            x = self._on_ground(x)
        x, P = x.copy(), P[6:9, 6:9].copy()  # the caller's arrays never alias the state
        since = t - self.t_vis
        return Estimate(
            time_s=t,
            pos_m=x[0:3],
            vel_m_s=x[3:6],
            rel_m=x[6:9],
            rel_cov=P,
            rel_valid=self.rel_init and since <= self.p.detection_hold_s,
            since_detection_s=since,
            alt_valid=self.alt_valid,
            yaw_rad=self.att[2],
        )

    def reset_position(self, pos_m: np.ndarray | None = None) -> None:
        """Move the odometry origin (p := pos, default 0)."""
        x = self.x.copy()  # copy-on-write: history snapshots share the state arrays
        x[0:3] = 0.0 if pos_m is None else np.asarray(pos_m, dtype=float)
        self.x = x

    def reanchor_height(self) -> None:
        """Put the height estimate on the ground: p_z := 0, v_z := 0 (the take-off guard,
        :class:`gcs.onboard.loop.TakeoffGuard`)."""
        x = self.x.copy()  # copy-on-write: history snapshots share the state arrays
        x[2] = 0.0
        x[5] = 0.0
        self.x = x

    # ----------------------------------------------------------------------------- internals

    def _push(self, ev: _Event) -> None:
        self._seq += 1
        ev.seq = self._seq
        if not self._started:
            self._started = True
            self.t = ev.t
        if ev.t >= self.t:
            self._apply(ev)
            self._record(ev)
            return
        # late sample: roll back to the snapshot after the last event before it, re-propagate
        hist = self._hist
        if not hist or ev.t < hist[0][0].t:
            self.stats["too_late"] += 1
            return
        i = bisect.bisect_right([e.t for e, _ in hist], ev.t) - 1
        self._restore(hist[i][1])
        replay = [e for e, _ in list(hist)[i + 1 :]]
        while len(hist) > i + 1:
            hist.pop()
        self.stats["replays"] += 1
        for e in [ev, *replay]:
            self._apply(e)
            self._record(e)

    def _record(self, ev: _Event) -> None:
        snap = _Snap(  # x and P by reference: the state arrays are never written in place
            self.t,
            self.x,
            self.P,
            self.att,
            self.rel_init,
            self.t_vis,
            self.rejects,
            self.alt_valid,
            self.alt_rejects,
            self.thrust_ratio,
        )
        self._hist.append((ev, snap))
        horizon = self.t - self.p.history_s
        while len(self._hist) > 1 and self._hist[0][0].t < horizon:
            self._hist.popleft()

    def _restore(self, s: _Snap) -> None:
        self.t, self.x, self.P, self.att = s.t, s.x, s.P, s.att
        self.rel_init, self.t_vis, self.rejects, self.alt_valid = (
            s.rel_init,
            s.t_vis,
            s.rejects,
            s.alt_valid,
        )
        self.alt_rejects = s.alt_rejects
        self.thrust_ratio = s.thrust_ratio

    def _accel_input(self, att: tuple[float, float, float]) -> tuple[float, float, float]:
        if not self.p.use_attitude_input:
            return 0.0, 0.0, 0.0
        roll, pitch, yaw = att
        ax = -G * math.tan(pitch)
        ay = G * math.tan(roll) / max(math.cos(pitch), 0.2)
        c, s = math.cos(yaw), math.sin(yaw)
        az = 0.0
        if self.thrust_ratio is not None:  # eq. (8) z row: g - (U/m) cos θ cos ψ
            az = G - G * self.thrust_ratio * math.cos(roll) * math.cos(pitch)
        return c * ax - s * ay, s * ax + c * ay, az

    def _predict(self, x: np.ndarray, P: np.ndarray, dt: float, att) -> tuple:
        """Propagate (x, P) by dt [s] with the model of the module docstring (new arrays)."""
        if dt <= 0:
            return x, P
        ax, ay, az = self._accel_input(att)
        p = self.p
        qt = p.target_noise_moving if self.target_moving else p.target_noise_static
        return _predict_kernel(
            x, P, float(dt), ax, ay, az, float(p.drag_per_s), float(p.accel_noise),
            float(p.accel_noise_z), float(qt),
        )  # fmt: skip

    def _on_ground(self, x: np.ndarray) -> np.ndarray:
        """``x`` with the ground bound of the module docstring (a new array if it acts)."""
        if not self.p.ground_bound or x[2] <= 0.0:
            return x
        x = x.copy()  # copy-on-write: never write the state in place
        x[2] = 0.0
        x[5] = min(float(x[5]), 0.0)
        return x

    def _R(self, att: tuple[float, float, float]) -> np.ndarray:
        """``rotation_zyx(*att)`` (body -> O), cached for the current attitude sample."""
        if att is not self._rot_att:
            self._rot = rotation_zyx(*att)
            self._rot_att = att
        return self._rot

    def _advance(self, t: float) -> None:
        if t > self.t:
            self.x, self.P = self._predict(self.x, self.P, t - self.t, self.att)
            self.t = t

    def _vision_r(self, d: Detection, att) -> np.ndarray:
        R = self._R(att)
        return R @ (self.R_bc @ np.asarray(d.position_m, dtype=float) + self.t_c)

    def _update(
        self,
        z: np.ndarray,
        H: np.ndarray,
        R: np.ndarray,
        gate: float | None,
        only: slice | None = None,
    ) -> bool:
        lo, hi = (0, 9) if only is None else (only.start, only.stop)
        ok, self.x, self.P = _update_kernel(
            self.x, self.P, np.asarray(z, dtype=float), H, R,
            -1.0 if gate is None else float(gate), lo, hi,
        )  # fmt: skip
        return bool(ok)

    def _apply(self, ev: _Event) -> None:
        """Advance to the event's time, use it, then bound the state (:meth:`_on_ground`)."""
        self._advance(ev.t)
        self._use(ev)
        self.x = self._on_ground(self.x)

    def _use(self, ev: _Event) -> None:
        p = self.p
        if ev.kind == "att":
            self.att = ev.data  # type: ignore[assignment]
        elif ev.kind == "thr":
            self.thrust_ratio = ev.data[0]
        elif ev.kind == "flow":
            vx, vy = ev.data
            # body-frame ground velocity (the sensor tilts with the body): z = (R^T v)[:2]
            Rt = self._R(self.att).T
            h = max(-self.x[2], 0.0) if self.alt_valid else 1.0
            std = p.flow_std_m_s * (1.0 + h / 2.0)
            H = np.zeros((2, 9))
            H[:, 3:6] = Rt[:2]
            ok = self._update(np.array([vx, vy]), H, np.eye(2) * std * std, 13.8)
            self.stats["flow_used" if ok else "flow_rejected"] += 1
        elif ev.kind == "alt":
            h, slant = ev.data
            if slant:
                h = h * math.cos(self.att[0]) * math.cos(self.att[1])
            R = np.array([[p.sonar_std_m**2]])
            if not self.alt_valid or self.alt_rejects >= p.alt_reinit_after_rejects:
                if self.alt_valid:
                    self.stats["alt_reinit"] += 1
                self.alt_rejects = 0
                self.x, self.P = self.x.copy(), self.P.copy()  # copy-on-write (history)
                self.x[2] = -h
                self.P[2, :] = 0.0
                self.P[:, 2] = 0.0
                self.P[2, 2] = p.sonar_std_m**2
                self.alt_valid = True
                self.stats["alt_used"] += 1
                return
            ok = self._update(np.array([-h]), _H_ALT, R, 10.8)
            self.alt_rejects = 0 if ok else self.alt_rejects + 1
            self.stats["alt_used" if ok else "alt_rejected"] += 1
        elif ev.kind == "vis":
            (d,) = ev.data
            self._vision(ev.t, d)

    def _vision(self, t: float, d: Detection) -> None:
        p = self.p
        Rob = self._R(self.att)
        M = Rob @ self.R_bc
        z = M @ np.asarray(d.position_m, dtype=float) + Rob @ self.t_c
        dist = max(d.distance_m, 0.1)
        # lateral: detector noise plus the IMU attitude noise used for the de-rotation
        s_lat = max(math.hypot(p.lateral_frac, p.attitude_std_rad) * dist, p.min_vision_std_m)
        s_rng = max(p.range_frac * dist, p.min_vision_std_m)
        Rc = np.diag([s_lat**2, s_lat**2, s_rng**2])
        R = M @ Rc @ M.T
        stale = t - self.t_vis > p.detection_hold_s
        if not self.rel_init or stale or self.rejects >= p.reinit_after_rejects:
            if self.rel_init:
                self.stats["reinit"] += 1
            self.x, self.P = self.x.copy(), self.P.copy()  # copy-on-write (history)
            self.x[6:9] = z
            self.P[6:9, :] = 0.0
            self.P[:, 6:9] = 0.0
            self.P[6:9, 6:9] = R + np.eye(3) * 1e-6
            self.rel_init = True
            self.t_vis = t
            self.rejects = 0
            self.stats["vision_used"] += 1
            return
        if self._update(z, _H_VIS, R, p.gate_chi2, only=slice(6, 9)):
            self.t_vis = t
            self.rejects = 0
            self.stats["vision_used"] += 1
        else:
            self.rejects += 1
            self.stats["vision_rejected"] += 1
