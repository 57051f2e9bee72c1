"""The onboard loop (paper Fig. 6): camera → detector → estimator → eq. (9) → flight board.

:class:`OnboardLoop` is transport-free: it is handed a :class:`gcs.types.FlightBoard`, a
detector callable (``gray uint8 → list[Detection]``), optional PX4Flow reader and ground relay,
and is driven by :meth:`OnboardLoop.on_frame` (a camera frame arrived: the camera rate) and
:meth:`OnboardLoop.tick` (no frame for a control period: keeps the setpoint stream at ≥
``min_rate_hz`` = 20 Hz on odometry).  Each call runs one control step:

1. board telemetry (IMU roll/pitch/yaw, altitude) and PX4Flow samples into the estimator;
2. the frame's detections into the estimator (N-consecutive rule, gating — estimator doc);
3. the failsafe state machine picks the mode; the mode picks the reference:
   TAKEOFF climb at (x0, y0) along a 0.8 m/s ramp to the take-off height; TRACK/COAST the target; HOLD odometry hover where
   the mode began; LAND that point with its height ramped down at ``land_speed_m_s``; LANDED
   minimum thrust; STOPPED nothing is sent;
4. eq. (9) (:class:`~gcs.onboard.controller.PositionController`) → setpoint → board;
5. log row (CSV) and relay (LANDING_TARGET, LOCAL_POSITION_NED, NAMED_VALUE_FLOAT,
   STATUSTEXT on transitions).

Ground truth (simulation) comes only through ``truth_fn`` and goes only into the log row.
Yaw: in TRACK/COAST the target's yaw set-point (``yaw_deg``, frame O) when it has one, else
the held heading (first the first measured yaw; after a target without a yaw set-point
replaced one with, the heading reached so); TAKEOFF holds the launch heading, HOLD/LAND keep
the controller's current (rate-limited) heading reference.  When the board reports no yaw (a MikroKopter debug
stream without compass), yaw 0 is assumed: the odometry frame then turns with the vehicle,
which the yaw hold keeps fixed (documented choice).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from gcs.clock import Clock
from gcs.config import FailsafeConfig, VehicleConfig
from gcs.onboard.camera_frame import CameraFrame
from gcs.onboard.controller import ControlOutput, PositionController
from gcs.onboard.coords import odom_to_imu
from gcs.onboard.estimator import Estimate, EstimatorParams, RelativeEstimator
from gcs.onboard.failsafe import Failsafe, FailsafeInputs, Mode
from gcs.onboard.logs import ExperimentLog
from gcs.onboard.px4flow import Px4FlowReader
from gcs.onboard.relay import GroundRelay
from gcs.onboard.targets import (
    OdometryHover,
    PatternHold,
    Reference,
    TargetManager,
    Trajectory,
    continues,
)
from gcs.types import AttitudeSetpoint, BoardTelemetry, Detection, FlightBoard

log = logging.getLogger(__name__)

TAKEOFF_SPEED_M_S = 0.8
"""Climb rate of the take-off ramp [m/s] (documented choice)."""

TAKEOFF_DONE_MARGIN_M = 0.15
"""TAKEOFF ends when the height is within this of ``onboard.takeoff_height_m`` [m]."""

LAND_REF_BELOW_GROUND_M = 0.5
"""The LAND reference's height ramp ends this far below the ground (odometry down, [m]), so the
descent keeps pressing until LANDED."""

FRESH_DETECTION_S = 0.2
"""A used detection counts as fresh (back to TRACK) when the estimator's last used detection
is younger than this [s]."""

MIN_RATE_HZ = 20.0
"""The lowest set-point rate the loop keeps on odometry when no frame comes [Hz]."""

TRIM_NO_TELEMETRY_GRACE_S = 1.0
"""Without attitude telemetry the level trim ends untrimmed this long after its duration [s]."""

LEVEL_TRIM_MIN_SAMPLES = 3
"""A level trim from fewer attitude samples is rejected (no trim)."""

NEIGHBOUR_VELOCITY = True
"""Default of ``OnboardLoop(neighbour_velocity=…)``: a moving pattern target's derivative term
uses the neighbour's estimated velocity (:class:`NeighbourVelocity`)."""

TAKEOFF_GUARD_MARGIN_M = 0.1
"""The take-off guard counts only while the height estimate is this far above the sonar's
minimum range (sonar noise and the range edge do not trigger it)."""

LEVEL_TRIM_MAX_RAD = math.radians(5.0)
"""A ground level calibration reading more than this (roll or pitch) is rejected (the vehicle is
not standing level, or moved): no trim, and a STATUSTEXT says so."""

Detector = Callable[[np.ndarray], list[Detection]]
TruthFn = Callable[[], dict[str, float] | None]


class NeighbourVelocity:
    """Velocity of the followed neighbour in frame O, for eq. (9)'s derivative term.

    Eq. (9) damps ``de/dt``; for a pattern on a neighbour ``e = r - r_des`` and
    ``de/dt = v_neighbour - v``.  The estimator's relative state has no neighbour velocity
    (``r' = -v + w``), so with ``de = -v`` alone a follower damps its *absolute* speed and
    tracks its neighbour like a low-pass filter: it lags the neighbour's own deviations
    (above ~0.05 Hz it inherits most of them), and errors add up along a chain.  This tracks
    the neighbour's position in frame O, ``q = p + r`` (odometry position plus the estimated
    relative position, updated at each used detection), with a critically damped alpha-beta
    filter of bandwidth ``bandwidth_rad_s`` (second-order roll-off, so the vision noise is not
    differentiated into the setpoints: ~1 cm of vision noise at 30 Hz gives ~5-7 mm/s).
    Documented choice (docs/ONBOARD.md): bandwidth 3 rad/s — 4 rad/s lowers the hovering
    chain's errors ~5 % in process, but in the formation_line flight, which turns the
    vehicles, the followers then lose their neighbours' patterns (5 and 8 rad/s, and a
    third-order filter with acceleration feed-forward, do no better) —, valid ``settle_s``
    after (re)start, reset after a gap of ``max_gap_s`` without detections, speed clamped to
    ``max_speed_m_s``.
    """

    def __init__(
        self,
        bandwidth_rad_s: float = 3.0,
        settle_s: float = 1.0,
        max_gap_s: float = 0.3,
        max_speed_m_s: float = 2.0,
    ) -> None:
        self.w = float(bandwidth_rad_s)
        self.settle_s = settle_s
        self.max_gap_s = max_gap_s
        self.max_speed = max_speed_m_s
        self.reset()

    def reset(self) -> None:
        self.q: np.ndarray | None = None
        self.v = np.zeros(3)
        self.t: float | None = None
        self.t0 = 0.0

    def update(self, t: float, q: np.ndarray) -> None:
        """A new neighbour position ``q`` [m, frame O] at time ``t`` [s]."""
        if self.q is None or self.t is None or not 0.0 < t - self.t <= self.max_gap_s:
            if self.q is None or self.t is None or t - self.t > self.max_gap_s:
                self.q, self.v, self.t, self.t0 = np.array(q, dtype=float), np.zeros(3), t, t
            return
        dt = t - self.t
        self.t = t
        pred = self.q + self.v * dt
        res = np.asarray(q, dtype=float) - pred
        # critically damped second-order tracking loop: q' = v + 2 w res, v' = w^2 res
        self.q = pred + min(2.0 * self.w * dt, 1.0) * res
        self.v = self.v + (self.w * self.w * dt) * res
        sp = float(np.linalg.norm(self.v))
        if sp > self.max_speed:
            self.v *= self.max_speed / sp

    def velocity(self, t: float) -> np.ndarray | None:
        """The neighbour's velocity [m/s, frame O], or None (not settled, or stale)."""
        if self.t is None or t - self.t > self.max_gap_s or self.t - self.t0 < self.settle_s:
            return None
        return self.v


@dataclass
class StepInfo:
    """What one step did (tests and benchmarks read it)."""

    time_s: float
    mode: Mode
    setpoint: AttitudeSetpoint | None
    detections: list[Detection] = field(default_factory=list)
    used: Detection | None = None
    control: ControlOutput | None = None
    latency_s: float = 0.0


Say = Callable[[str], None]
"""Where a stage's one-line reports go (the loop logs them and sends them as STATUSTEXT)."""


class LevelTrim:
    """The ground level calibration (docs/ONBOARD.md, "Level trim"): for ``duration_s`` after
    the first telemetry the vehicle stays on the ground at minimum thrust and the mean
    roll/pitch it reports is taken as the IMU's attitude bias (the ground is taken as level, as
    for an accelerometer level calibration); every sample is then returned with that bias
    removed.  The detections are de-rotated by these angles (eq. 7): a pitch bias b puts a
    pattern 2.5 m ahead 2.5 b too high or low, which the vision target then holds (the
    3-in-line followers' 3-6 cm height offsets over MAVLink).  ``duration_s`` 0: no trim."""

    def __init__(self, duration_s: float, say: Say) -> None:
        self.duration_s = duration_s
        self.say = say
        self.rad: tuple[float, float] | None = None if duration_s > 0 else (0.0, 0.0)
        """(roll, pitch) bias removed from the IMU attitude [rad]; None while calibrating."""
        self._t0: float | None = None  # the first telemetry's time
        self._start: float | None = None  # the first step's time
        self._sum = np.zeros(2)
        self._n = 0

    @property
    def active(self) -> bool:
        return self.rad is None

    def step(self, t: float) -> None:
        """A control step at ``t``: without attitude telemetry the trim ends (untrimmed)
        ``NO_TELEMETRY_GRACE_S`` after its duration."""
        if self.rad is not None:
            return
        if self._start is None:
            self._start = t
        elif t - self._start > self.duration_s + TRIM_NO_TELEMETRY_GRACE_S:
            self.finish()

    def apply(self, tel: BoardTelemetry, new_sample: bool) -> BoardTelemetry:
        """``tel`` (with roll and pitch) with the bias removed; a ``new_sample`` counts into
        the mean while calibrating."""
        assert tel.roll_rad is not None and tel.pitch_rad is not None
        if self.rad is None:
            if self._t0 is None:
                self._t0 = tel.time_s
            if new_sample:
                self._sum += (tel.roll_rad, tel.pitch_rad)
                self._n += 1
            if tel.time_s - self._t0 < self.duration_s:
                return tel
            self.finish()
        assert self.rad is not None
        br, bp = self.rad
        if br == 0.0 and bp == 0.0:
            return tel
        return dataclasses.replace(tel, roll_rad=tel.roll_rad - br, pitch_rad=tel.pitch_rad - bp)

    def airborne(self, height_m: float, above_m: float) -> None:
        """A valid height above ``above_m`` while calibrating: the vehicle is not on the ground
        (a process restarted in flight) — end untrimmed at once instead of holding minimum
        thrust in the air."""
        if self.rad is None and height_m > above_m:
            self.finish(airborne=True)

    def finish(self, *, airborne: bool = False) -> None:
        bias = self._sum / max(self._n, 1)
        if airborne:
            msg = "level trim skipped: airborne (valid height above the sonar's range)"
            bias = np.zeros(2)
        elif self._n < LEVEL_TRIM_MIN_SAMPLES or float(np.max(np.abs(bias))) > LEVEL_TRIM_MAX_RAD:
            msg = (
                f"level trim rejected ({self._n} samples, roll {math.degrees(bias[0]):.2f}"
                f" deg, pitch {math.degrees(bias[1]):.2f} deg): no trim"
            )
            bias = np.zeros(2)
        else:
            msg = (
                f"level trim: roll {math.degrees(bias[0]):.2f} deg, pitch "
                f"{math.degrees(bias[1]):.2f} deg from {self._n} samples"
            )
        self.rad = (float(bias[0]), float(bias[1]))
        log.info(msg)
        self.say(msg)


class TakeoffGuard:
    """The take-off guard (docs/ONBOARD.md, "Take-off guard").

    On the ground a vehicle gets no usable flow (quality 0) and no sonar sample (below the
    sonar's minimum range), so in TAKEOFF the height estimate climbs on the thrust model alone
    until the vehicle rises above that range and the first sample corrects it.  An estimate
    that stays above ``sonar_min_range_m`` + ``TAKEOFF_GUARD_MARGIN_M`` for ``takeoff_guard_s``
    with no valid sample is therefore wrong: the vehicle is below the range, i.e. on or near
    the ground (a frame-driven clock running ahead of the vehicle leaves the estimate at 1 m
    and the vehicle on the ground, never out of TAKEOFF).  Documented choice: the loop
    re-anchors the height estimate on the ground (height 0, vertical speed 0) and restarts the
    take-off climb from there; after ``takeoff_guard_retries`` re-anchors the take-off is given
    up: LAND (latched; the re-anchored estimate lets it reach LANDED at once)."""

    def __init__(self) -> None:
        self.events: list[tuple[float, str]] = []
        """(time, text) of every action (also logged and sent as STATUSTEXT)."""
        self.last_sample_t: float | None = None  # the last valid altitude (sonar) sample
        self.board_altitude = False  # the board has reported an altitude
        self._above_since: float | None = None

    def sample(self, t: float, *, from_board: bool = False) -> None:
        """A valid altitude sample at ``t``."""
        self.last_sample_t = t
        self.board_altitude |= from_board

    def check(
        self, t: float, c: FailsafeConfig, height_m: float, armed: bool
    ) -> tuple[str, bool] | None:
        """(text, give up) when the estimate ``height_m`` [m] must be re-anchored now; ``armed``
        false (not in TAKEOFF, trimming, no altitude sensor, guard off) resets it."""
        if not armed or height_m <= c.sonar_min_range_m + TAKEOFF_GUARD_MARGIN_M:
            self._above_since = None
            return None
        if self._above_since is None:
            self._above_since = t
        since = (
            self._above_since
            if self.last_sample_t is None
            else max(self._above_since, self.last_sample_t)
        )
        if t - since <= c.takeoff_guard_s:
            return None
        n = len(self.events) + 1
        give_up = n > c.takeoff_guard_retries
        text = (
            f"take-off guard: height estimate {height_m:.2f} m > sonar range "
            f"{c.sonar_min_range_m:g} m with no sonar sample for {t - since:.1f} s: re-anchored "
            "on the ground"
            + (", landing" if give_up else f", climbing again ({n}/{c.takeoff_guard_retries})")
        )
        self.events.append((t, text))
        self._above_since = None
        return text, give_up


class TakeoffRamp:
    """The TAKEOFF reference: climb at the take-off point (x0, y0) along a ramp at
    ``TAKEOFF_SPEED_M_S`` (with its feed-forward), not a step to the height."""

    def __init__(self) -> None:
        self._start: tuple[float, float, float] | None = None
        self._t0 = 0.0

    def restart(self) -> None:
        """The next reference starts a new ramp from the estimate then."""
        self._start = None

    def reference(self, t: float, est: Estimate, height_m: float) -> Reference:
        if self._start is None:
            hover = OdometryHover()
            hover.engage(est)
            assert hover.position_m is not None
            self._start, self._t0 = hover.position_m, t
        n, e, d0 = self._start
        d_end = -height_m
        d = max(d0 - TAKEOFF_SPEED_M_S * (t - self._t0), d_end)
        ref = OdometryHover((n, e, d)).reference(t, est)
        if d > d_end:
            ref.error_rate_I[2] -= TAKEOFF_SPEED_M_S
        return ref


class FailsafeHover:
    """The HOLD and LAND references: hover on odometry where the mode began; LAND ramps that
    point's height down at ``land_speed_m_s`` (with its feed-forward) to
    ``LAND_REF_BELOW_GROUND_M`` below the ground.  The heading is the controller's (rate-limited)
    heading reference when the first of them began, kept until the loop is back in TRACK or
    COAST (:meth:`release`)."""

    def __init__(self) -> None:
        self.mode: Mode | None = None
        self.yaw_rad: float | None = None
        self._hover: OdometryHover | None = None
        self._t0 = 0.0

    @property
    def engaged(self) -> bool:
        return self.mode is not None

    def release(self) -> None:
        """Back in TRACK/COAST: a later HOLD or LAND captures a new point and heading."""
        self.mode = None
        self.yaw_rad = None

    def yaw(self, controller_yaw_rad: float | None) -> float | None:
        if self.yaw_rad is None:
            self.yaw_rad = controller_yaw_rad
        return self.yaw_rad

    def reference(self, mode: Mode, t: float, est: Estimate, land_speed_m_s: float) -> Reference:
        if self.mode != mode:
            self.mode = mode
            self._hover = OdometryHover()
            self._hover.engage(est)
            self._t0 = t
        assert self._hover is not None and self._hover.position_m is not None
        if mode != Mode.LAND:
            return self._hover.reference(t, est)
        n, e, d0 = self._hover.position_m
        d = min(d0 + land_speed_m_s * (t - self._t0), LAND_REF_BELOW_GROUND_M)
        ref = OdometryHover((n, e, d)).reference(t, est)
        ref.error_rate_I[2] += land_speed_m_s  # descending feed-forward
        return ref


class OnboardLoop:
    """One vehicle's onboard loop (module docstring).

    A step (:meth:`_step`) is a pipeline of stages: ground messages, sensor intake (level trim
    and take-off guard bookkeeping), the estimate (take-off guard), the failsafe mode, the
    mode's reference (target, :class:`TakeoffRamp` or :class:`FailsafeHover`) and eq. (9), the
    set-point out, the reports.  The stages with state of their own are objects:
    :attr:`trim`, :attr:`guard`, :attr:`takeoff`, :attr:`hover`, :attr:`nv`."""

    def __init__(
        self,
        cfg: VehicleConfig,
        board: FlightBoard,
        detector: Detector | None,
        clock: Clock,
        targets: TargetManager,
        *,
        flow: Px4FlowReader | None = None,
        relay: GroundRelay | None = None,
        exp_log: ExperimentLog | None = None,
        truth_fn: TruthFn | None = None,
        estimator_params: EstimatorParams | None = None,
        min_rate_hz: float = MIN_RATE_HZ,
        start_mode: Mode = Mode.TAKEOFF,
        neighbour_velocity: bool | None = None,
        watch_camera: bool = False,
    ) -> None:
        self.cfg = cfg
        self.board = board
        self.detector = detector
        self.clock = clock
        self.targets = targets
        self.flow = flow
        self.relay = relay
        self.exp_log = exp_log
        self.truth_fn = truth_fn
        self.period = 1.0 / max(min_rate_hz, MIN_RATE_HZ)
        mount = cfg.camera.mount
        self._R_body_cam = np.asarray(mount.R_body_cam, dtype=float)  # (a property: computed)
        self._t_body_cam = np.asarray(mount.position_m, dtype=float)
        params = estimator_params or EstimatorParams(
            confirm_frames=cfg.onboard.confirm_frames,
            detection_hold_s=cfg.failsafe.detection_hold_s,
            drag_per_s=cfg.model.drag_per_s,
            min_quality=cfg.px4flow.min_quality,
        )
        tgt = targets.target
        self.est = RelativeEstimator(
            mount.R_body_cam,
            mount.position_m,
            params,
            target_id=tgt.pattern_id if isinstance(tgt, PatternHold) else None,
            target_moving=isinstance(tgt, PatternHold) and tgt.moving,
        )
        self.ctl = PositionController(cfg.controller, cfg.model.hover_thrust)
        use_nv = NEIGHBOUR_VELOCITY if neighbour_velocity is None else neighbour_velocity
        self.nv: NeighbourVelocity | None = NeighbourVelocity() if use_nv else None
        self.fs = Failsafe(cfg.failsafe, start=start_mode, start_time_s=clock.now())
        # ground level calibration (LEVEL_TRIM): only for a start on the ground
        self.trim = LevelTrim(
            cfg.onboard.level_trim_s if start_mode == Mode.TAKEOFF else 0.0, self._say
        )
        self.guard = TakeoffGuard()
        self.takeoff = TakeoffRamp()
        self.hover = FailsafeHover()
        self.watch_camera = watch_camera
        """Frames are expected: none for ``failsafe.camera_lost_s`` lands (the process)."""
        self.steps = 0
        self.last_flow = None
        self._frame_source_t: float | None = None  # the last frame's time on its source's clock
        self._last_tel_t: float | None = None
        self._yaw_hold: float | None = None  # the TRACK/COAST/TAKEOFF heading (module doc)
        self._last_step_t = -math.inf
        self._last_frame_t = clock.now()
        self._n_trans = 0  # failsafe transitions and ground events already reported
        self._n_ground = 0

    @property
    def level_trim_rad(self) -> tuple[float, float] | None:
        """(roll, pitch) bias removed from the IMU attitude [rad]; None while calibrating."""
        return self.trim.rad

    @property
    def takeoff_guard_events(self) -> list[tuple[float, str]]:
        """(time, text) of every take-off guard action (also logged and sent as STATUSTEXT)."""
        return self.guard.events

    def _say(self, text: str) -> None:
        if self.relay is not None:
            self.relay.statustext(text)

    # ------------------------------------------------------------------ inputs
    def _ingest(
        self, t_frame: float | None, dets: list[Detection]
    ) -> tuple[BoardTelemetry | None, Detection | None]:
        """Board telemetry (attitude, altitude), PX4Flow samples and the frame's detections into
        the estimator, **sorted by their time stamps** (the module docstring of
        :mod:`gcs.onboard.estimator`: a sample older than the filter's newest rolls it back
        and replays; handing the step's inputs over in time order makes that the exception
        instead of the rule — the frame is usually older than some of the telemetry that came
        with it and newer than the rest).  Returns the telemetry and the detection used."""
        tel = self.board.telemetry()
        est = self.est
        airborne_m = self.cfg.failsafe.sonar_min_range_m + TAKEOFF_GUARD_MARGIN_M
        items: list[tuple[float, int, Callable[[], object]]] = []
        if tel is not None and tel.roll_rad is not None and tel.pitch_rad is not None:
            tel = self.trim.apply(tel, new_sample=tel.time_s != self._last_tel_t)
        if tel is not None and tel.time_s != self._last_tel_t:
            self._last_tel_t = tel.time_s
            if tel.roll_rad is not None and tel.pitch_rad is not None:
                yaw = tel.yaw_rad if tel.yaw_rad is not None else 0.0
                r, p, ts = tel.roll_rad, tel.pitch_rad, tel.time_s
                items.append((ts, 1, lambda: est.add_attitude(ts, r, p, yaw)))
                if self._yaw_hold is None:
                    self._yaw_hold = yaw
            if tel.altitude_m is not None and self.flow is None:
                alt, ta = tel.altitude_m, tel.time_s
                items.append((ta, 2, lambda: est.add_altitude(ta, alt)))
                self.guard.sample(ta, from_board=True)
                self.trim.airborne(alt, airborne_m)
        if self.flow is not None:
            for s in self.flow.poll():
                items.append((s.time_s, 3, lambda s=s: est.add_flow(s)))
                if s.ground_distance_m is not None and s.ground_distance_m > 0:
                    self.guard.sample(s.time_s)
                    self.trim.airborne(s.ground_distance_m, airborne_m)
                self.last_flow = s
            if self.relay is not None:
                for buf in self.flow.raw:
                    if self.relay.tlog is not None:
                        self.relay.tlog.write_packet(buf)
            self.flow.raw.clear()
        used: list[Detection | None] = [None]
        if t_frame is not None:

            def frame() -> None:
                used[0] = est.add_detections(t_frame, dets)

            items.append((t_frame, 0, frame))
        items.sort(key=lambda it: (it[0], it[1]))  # stable: same-time samples keep their order
        for _t, _k, fn in items:
            fn()
        return tel, used[0]

    def _takeoff_guard(self, t: float, est: Estimate) -> bool:
        """The take-off guard's check (:class:`TakeoffGuard`) and its action; True if it acted."""
        c = self.cfg.failsafe
        armed = (
            c.takeoff_guard_s > 0
            and self.fs.mode == Mode.TAKEOFF
            and not self.trim.active
            and (self.flow is not None or self.guard.board_altitude)  # an altitude sensor
        )
        act = self.guard.check(t, c, -float(est.pos_m[2]), armed)
        if act is None:
            return False
        text, give_up = act
        log.warning("t=%.2fs %s", t, text)
        self._say(text)
        self.est.reanchor_height()  # height 0, vertical speed 0
        self.takeoff.restart()  # the ramp restarts from the re-anchored estimate
        self.ctl.reset()
        if give_up:
            self.fs.force(t, Mode.LAND, "take-off guard: no sonar sample after re-anchoring")
        return True

    def _poll_ground(self) -> None:
        """Ground messages: target changes, land command."""
        if self.relay is not None:
            self.relay.poll()
            if self.targets.changed:
                self.targets.changed = False
                self._retarget()
            if self.relay.land_requested and self.fs.mode not in (Mode.LAND, Mode.LANDED):
                self.fs.force(self.clock.now(), Mode.LAND, "land commanded by the ground")

    def _yaw_setpoint(self, mode: Mode) -> float | None:
        """The yaw the controller turns to in this mode [rad] (module docstring)."""
        y = self.targets.target.yaw_deg
        if mode in (Mode.TRACK, Mode.COAST) and y is not None:
            return math.radians(y)
        if mode in (Mode.HOLD, Mode.LAND) and self.ctl.yaw_ref is not None:
            return self.hover.yaw(self.ctl.yaw_ref)
        return self._yaw_hold

    def _retarget(self) -> None:
        tgt = self.targets.target
        prev = self.targets.previous
        if prev is not None and continues(prev, tgt):
            # only the set-point moved (a streamed offset or hover point): eq. (9)'s
            # integrals, the neighbour-velocity filter and the estimator's target stay
            log.debug("target moved: %s", tgt.describe())
            return
        if tgt.yaw_deg is None and self.ctl.yaw_ref is not None:
            self._yaw_hold = self.ctl.yaw_ref  # hold the heading reached
        if isinstance(tgt, PatternHold):
            self.est.set_target(tgt.pattern_id, tgt.moving)
        if self.nv is not None:
            self.nv.reset()
        self.ctl.reset()
        log.info("target changed: %s", tgt.describe())

    # ------------------------------------------------------------------ driving
    def on_frame(self, frame: CameraFrame) -> StepInfo:
        """Process one camera frame and run a control step."""
        t_in = time.perf_counter()
        dets = self.detector(frame.gray) if self.detector is not None else []
        self._frame_source_t = frame.source_time_s
        return self._step(frame.time_s, dets, t_in)

    def on_detections(self, t_frame: float, dets: list[Detection]) -> StepInfo:
        """Like :meth:`on_frame` for detections made elsewhere (tests, replays)."""
        return self._step(t_frame, dets, time.perf_counter())

    def tick(self) -> StepInfo | None:
        """A control step without a frame if the last step is older than the control period."""
        if self.clock.now() - self._last_step_t < self.period:
            return None
        return self._step(None, [], time.perf_counter())

    # ------------------------------------------------------------------ one step
    def _step(self, t_frame: float | None, dets: list[Detection], t_in: float) -> StepInfo:
        t = self._begin_step(t_frame)
        self._poll_ground()
        tel, used = self._ingest(t_frame, dets)
        est = self.est.estimate(t)
        if self._takeoff_guard(t, est):
            est = self.est.estimate(t)
        mode = self._mode(t, tel, est, used)
        sp, out = self._command(t, mode, tel, est, used)
        if sp is not None:
            self._send(t, mode, sp)
        latency = time.perf_counter() - t_in
        self._report(t, mode, dets, used, est, out, sp, tel, t_frame)
        return StepInfo(t, mode, sp, dets, used, out, latency)

    def _begin_step(self, t_frame: float | None) -> float:
        t = self.clock.now()
        self._last_step_t = t
        if t_frame is not None:
            self._last_frame_t = t
        self.steps += 1
        self.trim.step(t)
        return t

    def _mode(
        self, t: float, tel: BoardTelemetry | None, est: Estimate, used: Detection | None
    ) -> Mode:
        """The failsafe state machine's mode for this step (:mod:`gcs.onboard.failsafe`)."""
        height = -est.pos_m[2] if est.alt_valid else (tel.altitude_m if tel else None)
        takeoff_m = self.cfg.onboard.takeoff_height_m - TAKEOFF_DONE_MARGIN_M
        mode = self.fs.step(
            FailsafeInputs(
                time_s=t,
                board_alive=self.board.is_alive(),
                roll_rad=tel.roll_rad if tel else None,
                pitch_rad=tel.pitch_rad if tel else None,
                height_m=height,
                pos_xy_m=(float(est.pos_m[0]), float(est.pos_m[1])),
                needs_vision=self.targets.target.needs_vision,
                since_detection_s=est.since_detection_s
                if est.rel_valid or math.isfinite(est.since_detection_s)
                else math.inf,
                fresh_detection=used is not None and est.since_detection_s < FRESH_DETECTION_S,
                ground_alive=self.relay.ground_alive() if self.relay else None,
                takeoff_done=height is not None and height >= takeoff_m,
                since_frame_s=t - self._last_frame_t if self.watch_camera else None,
                on_ground=self.fs.mode == Mode.TAKEOFF and self.trim.active,
            )
        )
        if mode in (Mode.TRACK, Mode.COAST) and self.hover.engaged:
            self.hover.release()
            self.ctl.reset()
        return mode

    def _command(
        self,
        t: float,
        mode: Mode,
        tel: BoardTelemetry | None,
        est: Estimate,
        used: Detection | None,
    ) -> tuple[AttitudeSetpoint | None, ControlOutput | None]:
        """The mode's set-point: none (STOPPED), minimum thrust (LANDED; TAKEOFF during the
        level trim), else eq. (9) on the mode's reference."""
        if mode == Mode.STOPPED:
            return None, None
        if mode == Mode.LANDED:
            return AttitudeSetpoint(0.0, 0.0, 0.0, 0.0), None
        if mode == Mode.TAKEOFF and self.trim.active:
            return AttitudeSetpoint(0.0, 0.0, 0.0, self.cfg.controller.thrust_min), None
        ref = self._reference(mode, t, est)
        self._neighbour_feed_forward(t, mode, est, used, ref)
        out = self.ctl.update(
            t,
            ref.error_I,
            ref.error_rate_I,
            roll_rad=tel.roll_rad or 0.0 if tel else 0.0,
            pitch_rad=tel.pitch_rad or 0.0 if tel else 0.0,
            yaw_rad=est.yaw_rad,
            yaw_des_rad=self._yaw_setpoint(mode),
        )
        return out.setpoint, out

    def _reference(self, mode: Mode, t: float, est: Estimate) -> Reference:
        if mode == Mode.TAKEOFF:
            return self.takeoff.reference(t, est, self.cfg.onboard.takeoff_height_m)
        if mode in (Mode.TRACK, Mode.COAST):
            tgt = self.targets.target
            if isinstance(tgt, OdometryHover) and tgt.position_m is None:
                tgt.engage(est, self.cfg.onboard.takeoff_height_m if est.alt_valid else None)
            return tgt.reference(t, est)
        return self.hover.reference(mode, t, est, self.cfg.onboard.land_speed_m_s)

    def _neighbour_feed_forward(
        self, t: float, mode: Mode, est: Estimate, used: Detection | None, ref: Reference
    ) -> None:
        """Eq. (9) with ``de/dt = v_neighbour - v`` for a moving pattern target
        (:class:`NeighbourVelocity`): the neighbour's velocity added to the reference's error
        rate in TRACK.  The filter's samples ``q = p + r`` are stamped with the step's time,
        which is monotonic; the frame time derived from ``since_detection_s`` is not when
        detections are replayed (with it the formation_line followers lost their neighbours)."""
        tgt = self.targets.target
        if self.nv is None or not (isinstance(tgt, PatternHold) and tgt.moving and tgt.velocity_ff):
            return
        if used is not None and est.rel_valid:
            self.nv.update(t, est.pos_m + est.rel_m)
        v_n = self.nv.velocity(t) if mode == Mode.TRACK else None
        if v_n is not None:
            ff = odom_to_imu(v_n, est.yaw_rad)
            if tgt.height_m is not None:
                ff[2] = 0.0  # z holds the sonar height, not the neighbour's
            ref.error_rate_I[:] += ff  # (the reference's own array)

    def _send(self, t: float, mode: Mode, sp: AttitudeSetpoint) -> None:
        """The set-point to the board, and its thrust into the estimator's thrust model.  During
        the level trim the vehicle rests on the ground at minimum thrust: the ground carries
        the rest of its weight, so the model gets the hover thrust (no net force) — fed the
        minimum thrust it sinks the estimate below the ground and the take-off that follows
        overshoots."""
        self.board.send_setpoint(sp)
        hover = self.cfg.model.hover_thrust
        on_ground = mode == Mode.TAKEOFF and self.trim.active
        self.est.add_thrust(t, hover if on_ground else sp.thrust, hover)

    # ------------------------------------------------------------------ outputs
    def _report(self, t, mode, dets, used, est, out, sp, tel, t_frame=None) -> None:
        r = self.relay
        if r is not None:
            for tr in self.fs.transitions[self._n_trans :]:
                r.statustext(f"{tr.old}->{tr.new}: {tr.reason}")
            for _, text in self.fs.ground_events[self._n_ground :]:
                r.statustext(text)
            r.heartbeat(mode)
            if used is not None:
                p_b = self._R_body_cam @ np.asarray(used.position_m) + self._t_body_cam
                r.landing_target(t, used.pattern_id, p_b, used.distance_m)
            err = out.error_m if out is not None else (math.nan,) * 3
            r.status(t, est, err, sp.thrust if sp is not None else math.nan)
        self._n_trans = len(self.fs.transitions)
        self._n_ground = len(self.fs.ground_events)
        if self.exp_log is None:
            return
        d0 = used or (dets[0] if dets else None)
        row = {
            "t_s": t,
            "mode": str(mode),
            "n_det": len(dets),
            "det_t_s": t_frame,
            "det_src_t_s": self._frame_source_t if t_frame is not None else None,
            "det_id": d0.pattern_id if d0 else None,
            "det_x_cam_m": d0.position_m[0] if d0 else None,
            "det_y_cam_m": d0.position_m[1] if d0 else None,
            "det_z_cam_m": d0.position_m[2] if d0 else None,
            "det_used": used is not None,
            "pos_n_o_m": est.pos_m[0],
            "pos_e_o_m": est.pos_m[1],
            "pos_d_o_m": est.pos_m[2],
            "vel_n_o_m_s": est.vel_m_s[0],
            "vel_e_o_m_s": est.vel_m_s[1],
            "vel_d_o_m_s": est.vel_m_s[2],
            "rel_n_o_m": est.rel_m[0] if self.est.rel_init else None,
            "rel_e_o_m": est.rel_m[1] if self.est.rel_init else None,
            "rel_d_o_m": est.rel_m[2] if self.est.rel_init else None,
            "rel_valid": est.rel_valid,
        }
        if out is not None:
            row.update(zip(("err_x_i_m", "err_y_i_m", "err_z_i_m"), out.error_m, strict=True))
        if sp is not None:
            row.update(
                sp_roll_rad=sp.roll_rad,
                sp_pitch_rad=sp.pitch_rad,
                sp_yaw_rate_rad_s=sp.yaw_rate_rad_s,
                sp_thrust=sp.thrust,
            )
        if tel is not None:
            row.update(
                tel_t_s=tel.time_s,
                tel_roll_rad=tel.roll_rad,
                tel_pitch_rad=tel.pitch_rad,
                tel_yaw_rad=tel.yaw_rad,
                tel_alt_m=tel.altitude_m,
            )
        if self.last_flow is not None:
            f = self.last_flow
            row.update(flow_t_s=f.time_s, flow_vx_m_s=f.vx_m_s, flow_vy_m_s=f.vy_m_s,
                       flow_quality=f.quality, flow_dist_m=f.ground_distance_m)  # fmt: skip
        if self.truth_fn is not None:
            truth = self.truth_fn()
            if truth:
                row.update(truth)
        self.exp_log.write(row)

    def close(self) -> None:
        if self.exp_log is not None:
            self.exp_log.close()


__all__ = ["OnboardLoop", "StepInfo", "Trajectory"]
