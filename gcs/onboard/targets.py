"""What the onboard loop holds, and how the ground changes it.

Targets turn the estimate (:class:`gcs.onboard.estimator.Estimate`, frame O) into the control
error of eq. (9) in the IMU frame I (:mod:`gcs.onboard.coords`):
``e = p_des - p`` [m] and ``de = v_des - v`` [m/s].

* :class:`PatternHold` — keep the pattern ``pattern_id`` (static, or a neighbour's) at
  ``relative_m`` from the vehicle, in frame I (x forward, y right, z down; ``(2.5, 0, 0)`` =
  2.5 m straight ahead at the same height).  ``e = R_z(yaw)^T r_O - relative_m``; with
  ``height_m`` set, z holds that height above ground on the sonar instead (the paper's
  leader-follower flights on the slope).  ``de = -v`` (the measured velocity; the pattern's own
  velocity is not differentiated — paper Sect. 4.2).
* :class:`OdometryHover` — hold a point of the odometry frame (``None`` = where engaged).
* :class:`Trajectory` — waypoints in frame O flown at ``speed_m_s`` with a velocity feed-forward,
  then hover at the end (the leader of Fig. 11–12).

Yaw set-point (every target, ``yaw_deg``): the heading [deg, from north towards east, frame O =
NED axes] the vehicle turns to, through the controller's yaw hold with a slew-rate limit
(:class:`gcs.onboard.controller.PositionController`); ``None`` = hold the current heading.
With a yaw set-point, a pattern target's ``relative_m`` is defined in the *set-point heading
frame* ``I_sp = Rz(yaw_sp)`` (x along the commanded heading, horizontal), not in the vehicle's
momentary frame I: ``e = Rz(yaw)^T (r_O - Rz(yaw_sp) relative_m)``.  So the commanded relative
position in the world (frame O) stays fixed while the vehicle turns towards the set-point, and
once turned (yaw = yaw_sp) the offset is the usual frame-I offset.  Without a yaw set-point the
offset is in frame I of the measured yaw (as before; the yaw hold keeps that constant).

Spec strings (CLI ``--target``, ``[onboard] target`` in the vehicle TOML)::

    pattern:ID@X,Y,Z[;height=H][;moving][;no-ff][;yaw=DEG]   e.g. pattern:0@2.5,0,0;yaw=90
    hover[;yaw=DEG] | hover@N,E,D[;yaw=DEG]
    path:N,E,D;N,E,D;...[@SPEED][;yaw=DEG]           e.g. path:0,0,-1.5;10,0,-1.5@0.5

Ground control over MAVLink (standard messages, to the companion component
MAV_COMP_ID_ONBOARD_COMPUTER of the vehicle's system id; see docs/ONBOARD.md):

* PARAM_SET ``FOLL_PAT_ID`` (pattern ID), ``FOLL_OFS_X/Y/Z`` (the offset ``relative_m``, m, frame
  I), ``FOLL_HEIGHT`` (m; 0 = relative z), ``FOLL_VEL_FF`` (1 = eq. 9's derivative uses the
  neighbour's velocity, 0 = ``de = -v``: for a ground that leads the offsets itself) — as
  ArduPilot's FOLL_* parameters; then
* COMMAND_LONG MAV_CMD_DO_FOLLOW (32): param1 = 0 stops following (hover on odometry where the
  vehicle is), param1 > 0 follows the pattern ``FOLL_PAT_ID`` at ``FOLL_OFS_*``;
* SET_POSITION_TARGET_LOCAL_NED (frame MAV_FRAME_LOCAL_NED): with the position bits: hover at
  that point of the odometry frame, at the message's ``yaw`` [rad] unless ``type_mask`` has
  YAW_IGNORE (1024); with the position bits ignored but the yaw not: set the yaw set-point of
  the current target (a pattern follower's heading), nothing else changes.
* A target replaced from the ground without a yaw of its own (DO_FOLLOW, a position target
  with YAW_IGNORE) keeps the yaw set-point of the target it replaces (sticky yaw).

Ground link lost: the current target is kept.  A trajectory finishes and hovers at its end; a
ground setpoint already is a hover at the last point received.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from gcs.errors import UsageError
from gcs.onboard.coords import imu_to_odom, odom_to_imu
from gcs.onboard.estimator import Estimate

DEFAULT_RELATIVE_M = (2.5, 0.0, 0.0)
"""A pattern target's default desired pattern position, frame I [m] (2.5 m straight ahead)."""
DEFAULT_PATH_SPEED_M_S = 0.5
"""A path target's default speed along its waypoints [m/s]."""


@dataclass(frozen=True)
class Reference:
    """Control error for eq. (9): error_I [m] and error_rate_I [m/s] in frame I."""

    error_I: np.ndarray
    error_rate_I: np.ndarray


@dataclass
class PatternHold:
    pattern_id: int | None
    relative_m: tuple[float, float, float] = DEFAULT_RELATIVE_M
    height_m: float | None = None
    moving: bool = False
    yaw_deg: float | None = None
    velocity_ff: bool = True
    """A moving pattern's velocity in eq. (9)'s derivative (``;no-ff`` / FOLL_VEL_FF 0: off)."""

    needs_vision = True

    def offset_O(self, yaw_rad: float) -> np.ndarray:
        """The commanded pattern position relative to the vehicle in frame O [m]: relative_m
        rotated by the yaw set-point (or by the measured yaw ``yaw_rad`` without one)."""
        yaw_frame = yaw_rad if self.yaw_deg is None else math.radians(self.yaw_deg)
        return imu_to_odom(np.asarray(self.relative_m, dtype=float), yaw_frame)

    def reference(self, t: float, est: Estimate) -> Reference:
        e = odom_to_imu(est.rel_m - self.offset_O(est.yaw_rad), est.yaw_rad)
        v_I = odom_to_imu(est.vel_m_s, est.yaw_rad)
        de = -v_I
        if self.height_m is not None:
            e[2] = -self.height_m - est.pos_m[2]
        return Reference(e, de)

    def describe(self) -> str:
        h = f";height={self.height_m:g}" if self.height_m is not None else ""
        mv = ";moving" if self.moving else ""
        ff = "" if self.velocity_ff else ";no-ff"
        x, y, z = self.relative_m
        return f"pattern:{self.pattern_id}@{x:g},{y:g},{z:g}{h}{mv}{ff}{_yaw_opt(self.yaw_deg)}"


@dataclass
class OdometryHover:
    position_m: tuple[float, float, float] | None = None
    yaw_deg: float | None = None

    needs_vision = False

    def engage(self, est: Estimate, height_m: float | None = None) -> None:
        if self.position_m is None:
            p = est.pos_m.copy()
            if height_m is not None:
                p[2] = -height_m
            self.position_m = (float(p[0]), float(p[1]), float(p[2]))

    def reference(self, t: float, est: Estimate) -> Reference:
        if self.position_m is None:
            self.engage(est)
        assert self.position_m is not None
        e_O = np.asarray(self.position_m) - est.pos_m
        return Reference(odom_to_imu(e_O, est.yaw_rad), odom_to_imu(-est.vel_m_s, est.yaw_rad))

    def describe(self) -> str:
        if self.position_m is None:
            return "hover" + _yaw_opt(self.yaw_deg)
        return "hover@{:g},{:g},{:g}".format(*self.position_m) + _yaw_opt(self.yaw_deg)


@dataclass
class Trajectory:
    """Piecewise-linear path through ``waypoints_m`` (frame O) at ``speed_m_s``, starting at
    the first call; hovers at the last waypoint afterwards."""

    waypoints_m: list[tuple[float, float, float]]
    speed_m_s: float = DEFAULT_PATH_SPEED_M_S
    yaw_deg: float | None = None
    t0: float | None = None
    _times: list[float] = field(default_factory=list)

    needs_vision = False

    def __post_init__(self) -> None:
        if len(self.waypoints_m) < 1:
            raise UsageError("a path needs at least one waypoint")
        if not self.speed_m_s > 0:
            raise UsageError(f"path speed must be > 0, got {self.speed_m_s}")
        pts = np.asarray(self.waypoints_m, dtype=float)
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1) if len(pts) > 1 else np.zeros(0)
        self._times = [0.0, *np.cumsum(seg / self.speed_m_s).tolist()]

    @property
    def duration_s(self) -> float:
        return self._times[-1]

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(position [m], velocity [m/s]) of the path at time t [s] (frame O)."""
        if self.t0 is None:
            self.t0 = t
        tau = t - self.t0
        pts = np.asarray(self.waypoints_m, dtype=float)
        if tau <= 0 or len(pts) == 1:
            return pts[0].copy(), np.zeros(3)
        if tau >= self._times[-1]:
            return pts[-1].copy(), np.zeros(3)
        k = int(np.searchsorted(self._times, tau, side="right")) - 1
        t_a, t_b = self._times[k], self._times[k + 1]
        f = (tau - t_a) / (t_b - t_a)
        v = (pts[k + 1] - pts[k]) / (t_b - t_a)
        return pts[k] + f * (pts[k + 1] - pts[k]), v

    def finished(self, t: float) -> bool:
        return self.t0 is not None and t - self.t0 >= self._times[-1]

    def reference(self, t: float, est: Estimate) -> Reference:
        p, v = self.sample(t)
        return Reference(
            odom_to_imu(p - est.pos_m, est.yaw_rad), odom_to_imu(v - est.vel_m_s, est.yaw_rad)
        )

    def describe(self) -> str:
        pts = ";".join("{:g},{:g},{:g}".format(*p) for p in self.waypoints_m)
        return f"path:{pts}@{self.speed_m_s:g}{_yaw_opt(self.yaw_deg)}"


Target = PatternHold | OdometryHover | Trajectory


def _yaw_opt(yaw_deg: float | None) -> str:
    return "" if yaw_deg is None else f";yaw={yaw_deg:g}"


def _parse_yaw(text: str, spec: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise UsageError(f"target {spec!r}: bad yaw {text!r} (degrees)") from None
    if not math.isfinite(v):
        raise UsageError(f"target {spec!r}: bad yaw {text!r} (degrees)")
    return v


def _split_yaw(text: str, spec: str) -> tuple[str, float | None]:
    """``BODY[;yaw=DEG]`` -> (BODY, yaw or None) for the hover and path specs."""
    body, sep, opt = text.partition(";yaw=")
    if not sep:
        return text, None
    return body, _parse_yaw(opt, spec)


def _vec3(text: str, what: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise UsageError(f"target {what}: expected three numbers X,Y,Z, got {text!r}") from None
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise UsageError(f"target {what}: expected three numbers X,Y,Z, got {text!r}")
    return vals  # type: ignore[return-value]


def parse_target(spec: str) -> Target:
    """Parse a target spec string (module docstring); UsageError naming the spec if bad."""
    s = spec.strip()
    if s == "hover" or s.startswith("hover;"):
        body, yaw = _split_yaw(s, spec)
        if body != "hover":
            raise UsageError(f"target {spec!r}: expected hover[;yaw=DEG]")
        return OdometryHover(None, yaw)
    if s.startswith("hover@"):
        body, yaw = _split_yaw(s[6:], spec)
        return OdometryHover(_vec3(body, spec), yaw)
    if s.startswith("pattern:"):
        body, *opts = s[8:].split(";")
        pid_text, _, rel_text = body.partition("@")
        try:
            pid = None if pid_text in ("", "none", "any") else int(pid_text)
        except ValueError:
            raise UsageError(f"target {spec!r}: pattern ID must be an integer") from None
        if pid is not None and not 0 <= pid < 71:
            raise UsageError(f"target {spec!r}: pattern ID must be 0..70")
        rel = _vec3(rel_text, spec) if rel_text else DEFAULT_RELATIVE_M
        height, moving, yaw, ff = None, False, None, True
        for o in opts:
            if o == "moving":
                moving = True
            elif o == "no-ff":
                ff = False
            elif o.startswith("yaw="):
                yaw = _parse_yaw(o[4:], spec)
            elif o.startswith("height="):
                try:
                    height = float(o[7:])
                except ValueError:
                    raise UsageError(f"target {spec!r}: bad height {o[7:]!r}") from None
            else:
                raise UsageError(
                    f"target {spec!r}: unknown option {o!r} (height=, moving, no-ff, yaw=)"
                )
        return PatternHold(pid, rel, height, moving, yaw, ff)
    if s.startswith("path:"):
        rest, yaw = _split_yaw(s[5:], spec)
        body, _, speed_text = rest.partition("@")
        pts = [_vec3(p, spec) for p in body.split(";") if p]
        try:
            speed = float(speed_text) if speed_text else DEFAULT_PATH_SPEED_M_S
        except ValueError:
            raise UsageError(f"target {spec!r}: bad speed {speed_text!r}") from None
        return Trajectory(pts, speed, yaw)
    raise UsageError(
        f"target {spec!r}: expected pattern:ID@X,Y,Z, hover, hover@N,E,D or path:N,E,D;N,E,D@SPEED"
    )


# ------------------------------------------------------------------------------ ground control

MAV_CMD_DO_FOLLOW = 32
FOLLOW_PARAMS = (
    "FOLL_PAT_ID", "FOLL_OFS_X", "FOLL_OFS_Y", "FOLL_OFS_Z", "FOLL_HEIGHT", "FOLL_VEL_FF",
)  # fmt: skip


def follow_values(spec: str) -> dict[str, float] | None:
    """The FOLL_* parameter values a ``pattern:`` target spec stands for, by the part of their
    :data:`gcs.paramdefs.PARAMS` field after ``onboard.target:`` (id, x, y, z, height, ff);
    None for hover and path targets."""
    if not spec.strip().startswith("pattern:"):
        return None
    t = parse_target(spec)
    assert isinstance(t, PatternHold)
    rel = t.relative_m
    return {
        "id": float(t.pattern_id if t.pattern_id is not None else 0),
        "x": float(rel[0]),
        "y": float(rel[1]),
        "z": float(rel[2]),
        "height": float(t.height_m or 0.0),
        "ff": 1.0 if t.velocity_ff else 0.0,
    }


def continues(old: Target, new: Target) -> bool:
    """``new`` only moves ``old``'s set-point: the same kind of target and, for a pattern, the
    same pattern, height mode and feed-forward (a new offset or a new hover point).  The loop
    then keeps eq. (9)'s integrals and the neighbour-velocity filter (a ground that streams
    offsets or set-points at 10 Hz would otherwise clear them every step)."""
    if isinstance(old, PatternHold) and isinstance(new, PatternHold):
        return (old.pattern_id, old.moving, old.height_m is None, old.velocity_ff) == (
            new.pattern_id, new.moving, new.height_m is None, new.velocity_ff,
        )  # fmt: skip
    return isinstance(old, OdometryHover) and isinstance(new, OdometryHover)


class TargetManager:
    """The current target plus the ground-facing FOLL_* parameters (module docstring)."""

    def __init__(self, target: Target) -> None:
        self.target = target
        self.params: dict[str, float] = {
            "FOLL_PAT_ID": 0.0,
            "FOLL_OFS_X": 2.5,
            "FOLL_OFS_Y": 0.0,
            "FOLL_OFS_Z": 0.0,
            "FOLL_HEIGHT": 0.0,
            "FOLL_VEL_FF": 1.0,
        }
        if isinstance(target, PatternHold):
            self.params["FOLL_PAT_ID"] = float(target.pattern_id or 0)
            x, y, z = target.relative_m
            self.params.update({"FOLL_OFS_X": x, "FOLL_OFS_Y": y, "FOLL_OFS_Z": z})
            self.params["FOLL_HEIGHT"] = float(target.height_m or 0.0)
            self.params["FOLL_VEL_FF"] = 1.0 if target.velocity_ff else 0.0
        self.changed = False
        """Set when the ground replaced the target (the loop retargets)."""
        self.previous: Target | None = None
        """The target the last :meth:`set` replaced (for :func:`continues`)."""

    @property
    def yaw_deg(self) -> float | None:
        """The current target's yaw set-point [deg, frame O] (None = hold the heading)."""
        return self.target.yaw_deg

    def set(self, target: Target) -> None:
        """Replace the target; one without a yaw set-point keeps the previous one's."""
        if target.yaw_deg is None:
            target.yaw_deg = self.target.yaw_deg
        if not self.changed:  # several sets between two loop polls: keep the first old one
            self.previous = self.target
        self.target = target
        self.changed = True

    def set_yaw(self, yaw_deg: float) -> bool:
        """A yaw set-point [deg, frame O] for the current target (nothing else changes)."""
        if not math.isfinite(yaw_deg):
            return False
        self.target.yaw_deg = float(math.remainder(yaw_deg, 360.0))
        return True

    def set_param(self, name: str, value: float) -> bool:
        """PARAM_SET of one FOLL_* parameter; False for an unknown name or a bad value."""
        if name not in self.params or not math.isfinite(value):
            return False
        if name == "FOLL_PAT_ID" and not (0 <= value < 71 and float(value).is_integer()):
            return False
        self.params[name] = float(value)
        return True

    def command_follow(self, param1: float) -> bool:
        """MAV_CMD_DO_FOLLOW: param1 = 0 → hover where we are; > 0 → follow FOLL_PAT_ID."""
        if not math.isfinite(param1) or param1 < 0:
            return False
        if param1 == 0:
            self.set(OdometryHover())
            return True
        p = self.params
        h = p["FOLL_HEIGHT"]
        self.set(
            PatternHold(
                int(p["FOLL_PAT_ID"]),
                (p["FOLL_OFS_X"], p["FOLL_OFS_Y"], p["FOLL_OFS_Z"]),
                height_m=h if h > 0 else None,
                moving=True,
                velocity_ff=p["FOLL_VEL_FF"] != 0,
            )
        )
        return True

    def position_target(
        self, north_m: float, east_m: float, down_m: float, yaw_rad: float | None = None
    ) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED (position[, yaw]): hover at that odometry point
        [m], at heading yaw_rad [rad] (None: YAW_IGNORE, keep the yaw set-point)."""
        vals = (north_m, east_m, down_m)
        if not all(math.isfinite(v) for v in vals):
            return False
        if yaw_rad is not None and not math.isfinite(yaw_rad):
            return False
        yaw = None if yaw_rad is None else float(math.remainder(math.degrees(yaw_rad), 360.0))
        self.set(OdometryHover((float(north_m), float(east_m), float(down_m)), yaw))
        return True
