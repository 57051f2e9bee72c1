"""The onboard failsafes: a small explicit state machine.

Modes and what the loop flies in each (:mod:`gcs.onboard.loop`)::

    TAKEOFF  climb on odometry to the take-off height, then TRACK
    TRACK    fly the target (pattern-relative hold, odometry hover, trajectory)
    COAST    the target's pattern is not seen, the estimate coasts on odometry (<= hold_s)
    HOLD     pattern lost longer than ``detection_hold_s``: hover on odometry where we are
    LAND     descend on odometry at ``land_speed_m_s`` (latched)
    LANDED   on the ground: minimum thrust; the process then disarms and ends (latched)
    STOPPED  the flight board went silent while the vehicle was on the ground: nothing to
             land, stop sending, report (latched)

Transitions (highest priority first; each is logged with its reason and kept in
:attr:`Failsafe.transitions`):

1. board silent (its ``is_alive`` false) → LAND on the estimate in flight — the board may
   still hear the set-points (a link lost one way), and the height estimate coasts on the
   thrust model, so the descent reaches LANDED by rule 7 —, STOPPED on the ground (the level
   trim);
2. attitude beyond ``max_tilt_deg``, height above ``max_altitude_m``, horizontal odometry
   distance from the origin beyond ``geofence_radius_m`` → LAND;
3. no camera frame for ``camera_lost_s`` (only when the loop watches a camera) → LAND;
4. ground link lost for ``ground_lost_land_s`` more after it counted as lost → LAND;
5. pattern not seen for ``detection_land_s`` (counted from the last used detection, or from
   entering TRACK if it was never seen) → LAND;
6. pattern not seen for ``detection_hold_s`` → HOLD; seen again (estimate valid) → TRACK;
   not seen for ``coast_after_s`` (0.25 s: longer than one missed frame plus the
   N-consecutive re-confirmation at 30 fps) → COAST; seen → TRACK;
7. LAND with the height below ``landed_height_m`` for ``landed_dwell_s`` → LANDED.

Losing the ground link (no ground heartbeat for ``ground_link_lost_s``) first sets
:attr:`ground_lost` and logs it, and the target keeps its task — a trajectory goes on and the
vehicle hovers at its end; a ground-streamed setpoint becomes a hover at the last one
(:mod:`gcs.onboard.targets`) — for ``ground_lost_land_s``; the link back within that time
clears it.  Times in seconds, angles in radians unless named ``_deg``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from enum import StrEnum

from gcs.config import FailsafeConfig

log = logging.getLogger(__name__)


class Mode(StrEnum):
    TAKEOFF = "takeoff"
    TRACK = "track"
    COAST = "coast"
    HOLD = "hold"
    LAND = "land"
    LANDED = "landed"
    STOPPED = "stopped"


LATCHED = {Mode.LAND, Mode.LANDED, Mode.STOPPED}


@dataclass(frozen=True)
class Transition:
    time_s: float
    old: Mode
    new: Mode
    reason: str

    def __str__(self) -> str:
        return f"t={self.time_s:.2f}s {self.old} -> {self.new}: {self.reason}"


@dataclass(frozen=True)
class FailsafeInputs:
    """What the state machine looks at each step.

    board_alive: the FlightBoard answered recently; roll/pitch [rad] and height_m (up) may be
    None when unknown; pos_xy_m: odometry position (frame O) [m]; needs_vision: the target is
    pattern-relative; since_detection_s: time since the last used detection of its pattern;
    fresh_detection: this frame's detection was used; ground_alive: ground heartbeat seen
    recently (None = no ground link configured); since_frame_s: time since the last camera
    frame (None = no camera watched); on_ground: the vehicle rests on the ground (the level
    trim before the take-off).
    """

    time_s: float
    board_alive: bool
    roll_rad: float | None
    pitch_rad: float | None
    height_m: float | None
    pos_xy_m: tuple[float, float]
    needs_vision: bool
    since_detection_s: float
    fresh_detection: bool
    ground_alive: bool | None = None
    takeoff_done: bool = True
    since_frame_s: float | None = None
    on_ground: bool = False


class Failsafe:
    """The state machine of the module docstring (``cfg`` from the vehicle config)."""

    def __init__(
        self,
        cfg: FailsafeConfig,
        *,
        start: Mode = Mode.TAKEOFF,
        landed_height_m: float = 0.12,
        landed_dwell_s: float = 0.5,
        coast_after_s: float = 0.25,
        start_time_s: float = 0.0,
    ) -> None:
        self.coast_after_s = coast_after_s
        self.cfg = cfg
        self.mode = start
        self.landed_height_m = landed_height_m
        self.landed_dwell_s = landed_dwell_s
        self.transitions: list[Transition] = []
        self.ground_lost = False
        self._ground_lost_at = 0.0
        self.ground_events: list[tuple[float, str]] = []
        self._track_since = start_time_s
        self._low_since: float | None = None
        self._commanded_land = False

    def force(self, t: float, mode: Mode, reason: str) -> None:
        """Operator/ground command (e.g. land): a transition like any other, logged as INFO
        ``commanded …`` (it is no failsafe)."""
        self._go(t, mode, reason, commanded=True)

    def _go(self, t: float, new: Mode, reason: str, *, commanded: bool = False) -> None:
        """Change mode.  Logged as WARNING when a failsafe acts (HOLD, LAND, STOPPED); as INFO
        for the normal course (take-off done, tracking, coasting, a commanded mode, and the
        touch-down that ends a commanded landing)."""
        if new == self.mode:
            return
        tr = Transition(t, self.mode, new, reason)
        self.transitions.append(tr)
        if commanded:
            log.info("commanded %s", tr)
        elif new == Mode.LANDED and self._commanded_land:
            log.info("mode %s", tr)
        elif new in LATCHED or new == Mode.HOLD:
            log.warning("failsafe %s", tr)
        else:
            log.info("mode %s", tr)
        self._commanded_land = (commanded and new == Mode.LAND) or (
            self._commanded_land and new == Mode.LANDED
        )
        if new == Mode.TRACK and self.mode in (Mode.TAKEOFF, Mode.HOLD):
            self._track_since = t
        self.mode = new

    def step(self, i: FailsafeInputs) -> Mode:
        """Advance the state machine; returns the mode to fly now."""
        c = self.cfg
        t = i.time_s
        if i.ground_alive is not None:
            if not i.ground_alive and not self.ground_lost:
                self.ground_lost = True
                self._ground_lost_at = t
                self.ground_events.append((t, "ground link lost: keeping the task"))
                log.warning("t=%.2fs ground link lost: keeping the task, hover at its end", t)
            elif i.ground_alive and self.ground_lost:
                self.ground_lost = False
                self.ground_events.append((t, "ground link back"))
                log.info("t=%.2fs ground link back", t)

        if self.mode in (Mode.STOPPED, Mode.LANDED):
            return self.mode
        if not i.board_alive:
            if i.on_ground:
                self._go(t, Mode.STOPPED, "flight board silent on the ground")
                return self.mode
            self._go(t, Mode.LAND, "flight board silent: landing on the estimate")

        # limits
        max_tilt = math.radians(c.max_tilt_deg)
        if i.roll_rad is not None and i.pitch_rad is not None:
            tilt = max(abs(i.roll_rad), abs(i.pitch_rad))
            if tilt > max_tilt:
                self._go(t, Mode.LAND, f"tilt {math.degrees(tilt):.1f} deg > {c.max_tilt_deg:g}")
        if i.height_m is not None and i.height_m > c.max_altitude_m:
            self._go(t, Mode.LAND, f"height {i.height_m:.2f} m > {c.max_altitude_m:g} m")
        dist = math.hypot(*i.pos_xy_m)
        if dist > c.geofence_radius_m:
            self._go(t, Mode.LAND, f"geofence: {dist:.1f} m > {c.geofence_radius_m:g} m")
        if i.since_frame_s is not None and i.since_frame_s > c.camera_lost_s:
            self._go(t, Mode.LAND, f"camera: no frame for {i.since_frame_s:.1f} s")
        if self.ground_lost and t - self._ground_lost_at > c.ground_lost_land_s:
            lost_s = t - self._ground_lost_at
            self._go(t, Mode.LAND, f"ground link lost {lost_s:.1f} s > {c.ground_lost_land_s:g} s")

        if self.mode == Mode.LAND:
            if i.height_m is not None and i.height_m < self.landed_height_m:
                if self._low_since is None:
                    self._low_since = t
                if t - self._low_since >= self.landed_dwell_s:
                    self._go(t, Mode.LANDED, f"height {i.height_m:.2f} m: on the ground")
            else:
                self._low_since = None
            return self.mode

        if self.mode == Mode.TAKEOFF:
            if i.takeoff_done:
                self._go(t, Mode.TRACK, "take-off height reached")
            return self.mode

        if not i.needs_vision:
            if self.mode != Mode.TRACK:
                self._go(t, Mode.TRACK, "target does not need the pattern")
            return self.mode

        lost = i.since_detection_s
        if not math.isfinite(lost):
            lost = t - self._track_since
        if lost > c.detection_land_s:
            self._go(t, Mode.LAND, f"pattern not seen for {lost:.1f} s > {c.detection_land_s:g} s")
        elif lost > c.detection_hold_s:
            self._go(t, Mode.HOLD, f"pattern not seen for {lost:.1f} s > {c.detection_hold_s:g} s")
        elif i.fresh_detection:
            self._go(t, Mode.TRACK, "pattern seen")
        elif (
            self.mode == Mode.TRACK
            and math.isfinite(i.since_detection_s)
            and lost > self.coast_after_s
        ):
            self._go(t, Mode.COAST, "pattern not seen: coasting on odometry")
        return self.mode
