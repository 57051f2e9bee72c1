"""Vehicle-side MAVLink 2 of one simulated vehicle: a PX4-like autopilot on top of the world.

Two classes:

* :class:`SimAutopilot` — the flight logic of the simulated board: PX4 main/sub modes (HOLD,
  TAKEOFF, LAND, RTL, MISSION, OFFBOARD; the manual modes hold position since the simulator has
  no RC), a cascaded position controller that turns position/velocity targets into attitude and
  thrust setpoints for the world, the board's own estimate (:class:`~gcs.sim_vehicle.sensors.
  FlowOdometry`: integrated PX4Flow, so it drifts), mission execution, auto-disarm, and the
  setpoint-loss failsafe (no offboard setpoint for ``COM_OF_LOSS_T`` → hover for
  ``SIM_FS_HOVER_T`` → land).
* :class:`MavlinkVehicle` — the MAVLink endpoint (pymavlink's codec, MAVLink 2, optional signing):
  telemetry streams at configurable intervals (plus the field sensor, below; per link, below), commands (COMMAND_LONG/INT, each answered with a
  COMMAND_ACK — unsupported ones with MAV_RESULT_UNSUPPORTED), parameters, missions, FTP (answered
  with NAK), TIMESYNC.  It is transport-agnostic: feed it datagrams with
  :meth:`MavlinkVehicle.receive` and give it a ``send(data, addr_or_None)`` callable.

Field sensor (issue 9 item 3; :class:`gcs.sim_vehicle.sensors.FieldSensor`): when the world
has virtual transmitters, every new sample of vehicle i's field sensor is sent once, at the
sensor's rate, as the standard ``NAMED_VALUE_FLOAT`` with ``name = "FIELD"``, ``value`` = the
measured eq. (13) intensity (dimensionless, noise included) and ``time_boot_ms`` = the
*measurement* time of the sample (simulated ms since start, the clock of every other
``time_boot_ms``); lost samples (dropouts) send nothing.  ``rates_hz["FIELD"] = 0`` silences it.

Parameter encoding (see /work/shared/notes/mavsdk4.md): AUTOPILOT_VERSION advertises
``PARAM_ENCODE_BYTEWISE``; a peer that asked for AUTOPILOT_VERSION (as MAVSDK and QGC always do)
gets integer parameters bytewise (the int32 bits in the float field), every other peer (plain
pymavlink scripts) gets the C-cast float.  Incoming PARAM_SET values for integer parameters are
decoded by value: an integral finite float is a C-cast, anything else (denormal, NaN) is the
bytewise bit pattern.  ``param_encoding`` forces one encoding for all peers.

Message intervals per link (as PX4 keeps a stream set per MAVLink instance): the vehicle's
streams run at ``DEFAULT_RATES_HZ`` / ``rates_hz`` for every peer; ``MAV_CMD_SET_MESSAGE_INTERVAL``
changes them *for the address it came from only* (interval -1: off, 0: back to the vehicle's
rate), and ``GET_MESSAGE_INTERVAL`` / ``REQUEST_MESSAGE(MESSAGE_INTERVAL)`` answer that link's
interval.  So a companion computer on the vehicle's API link can turn off what it does not read
(``gcs onboard`` does, docs/ONBOARD.md) without thinning the ground station's telemetry.  A
message due for several peers is encoded once and sent to each.

Signing (:class:`gcs.links.signing.Signer`, the MAVLink 2 signing spec): with a 32-byte key,
outgoing frames are signed and incoming frames must be signed with the key; one signer serves
every peer, so streams are (link id, system, component) whatever address a frame comes from.
Unsigned frames (except RADIO_STATUS), wrongly signed frames, replays (a stream's old timestamp)
and new streams more than a minute old are dropped and counted in
:attr:`MavlinkVehicle.counters`.  SETUP_SIGNING installs a key (unsigned while the vehicle has
none, signed with the current key once it has one; all zeros switch signing off), kept in
``VehicleOptions.key_file`` across restarts; a key stored there wins over ``signing_key``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import struct
import tempfile
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mv

from gcs.geometry import euler_from_quat, quat_from_euler, wrap_angle
from gcs.links.signing import VehicleKey
from gcs.sim_vehicle.sensors import SONAR_MAX_M, FlowOdometry
from gcs.sim_vehicle.world import World

Addr = Any  # a socket address (host, port), or any hashable peer id for other transports
SendFn = Callable[[bytes, Addr | None], None]

# ------------------------------------------------------------------------------------ PX4 modes

PX4_MANUAL, PX4_ALTCTL, PX4_POSCTL, PX4_AUTO, PX4_ACRO, PX4_OFFBOARD, PX4_STABILIZED = range(1, 8)
AUTO_READY, AUTO_TAKEOFF, AUTO_LOITER, AUTO_MISSION, AUTO_RTL, AUTO_LAND = range(1, 7)

MODE_NAMES = {
    (PX4_MANUAL, 0): "MANUAL",
    (PX4_ALTCTL, 0): "ALTCTL",
    (PX4_POSCTL, 0): "POSCTL",
    (PX4_ACRO, 0): "ACRO",
    (PX4_OFFBOARD, 0): "OFFBOARD",
    (PX4_STABILIZED, 0): "STABILIZED",
    (PX4_AUTO, AUTO_READY): "AUTO.READY",
    (PX4_AUTO, AUTO_TAKEOFF): "AUTO.TAKEOFF",
    (PX4_AUTO, AUTO_LOITER): "AUTO.LOITER",
    (PX4_AUTO, AUTO_MISSION): "AUTO.MISSION",
    (PX4_AUTO, AUTO_RTL): "AUTO.RTL",
    (PX4_AUTO, AUTO_LAND): "AUTO.LAND",
}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT custom_mode: main mode in bits 16..23, sub mode in bits 24..31."""
    return (main << 16) | (sub << 24)


# ------------------------------------------------------------------------------------ params

P_REAL, P_INT = mv.MAV_PARAM_TYPE_REAL32, mv.MAV_PARAM_TYPE_INT32
_INT_TYPES = {
    mv.MAV_PARAM_TYPE_UINT8,
    mv.MAV_PARAM_TYPE_INT8,
    mv.MAV_PARAM_TYPE_UINT16,
    mv.MAV_PARAM_TYPE_INT16,
    mv.MAV_PARAM_TYPE_UINT32,
    mv.MAV_PARAM_TYPE_INT32,
}


def default_params(sysid: int, hover_thrust: float, setpoint_timeout_s: float) -> dict:
    """PX4-named parameters of the simulated autopilot: name -> (value, MAV_PARAM_TYPE)."""
    return {
        "BAT_N_CELLS": (4, P_INT),
        "COM_DISARM_LAND": (2.0, P_REAL),
        "COM_DISARM_PRFLT": (10.0, P_REAL),
        "COM_OF_LOSS_T": (float(setpoint_timeout_s), P_REAL),
        "MAV_SYS_ID": (int(sysid), P_INT),
        "MAV_TYPE": (2, P_INT),
        "MIS_TAKEOFF_ALT": (2.5, P_REAL),
        "MPC_LAND_SPEED": (0.7, P_REAL),
        "MPC_THR_HOVER": (round(float(hover_thrust), 4), P_REAL),
        "MPC_TILTMAX_AIR": (25.0, P_REAL),
        "MPC_TKO_SPEED": (1.0, P_REAL),
        "MPC_XY_VEL_MAX": (2.0, P_REAL),
        "MPC_Z_VEL_MAX_DN": (1.0, P_REAL),
        "MPC_Z_VEL_MAX_UP": (1.5, P_REAL),
        "NAV_ACC_RAD": (0.3, P_REAL),
        "RTL_RETURN_ALT": (3.0, P_REAL),
        "SENS_FLOW_MAXHGT": (5.0, P_REAL),
        "SENS_FLOW_MINHGT": (0.3, P_REAL),
        "SIM_FS_HOVER_T": (3.0, P_REAL),
        "SYS_AUTOSTART": (4001, P_INT),
    }


def encode_param(value: float | int, ptype: int, bytewise: bool) -> float:
    """The float that goes into PARAM_VALUE.param_value for ``value`` of MAV_PARAM_TYPE ptype."""
    if ptype in _INT_TYPES:
        iv = int(value)
        if bytewise:
            return struct.unpack("<f", struct.pack("<i", iv))[0]
        return float(iv)
    return float(value)


def decode_param(raw: float, ptype: int, bytewise: bool | None = None) -> float | int:
    """Decode a PARAM_SET/PARAM_VALUE float for MAV_PARAM_TYPE ptype.

    bytewise None: guess — an integral finite value is a C-cast, anything else is the bit pattern.
    """
    if ptype not in _INT_TYPES:
        return float(raw)
    if bytewise is None:
        bytewise = not (math.isfinite(raw) and raw == round(raw) and abs(raw) < 2**31)
    if bytewise:
        return struct.unpack("<i", struct.pack("<f", raw))[0]
    return int(raw)


class ParamStore:
    """Parameters of one vehicle, persisted as JSON (written atomically: temp file + rename)."""

    def __init__(self, defaults: dict, path: Path | None) -> None:
        self.defaults = dict(defaults)
        self.path = path
        self.values: dict[str, tuple[float | int, int]] = dict(defaults)
        self.load()

    def names(self) -> list[str]:
        return sorted(self.values)

    def load(self) -> None:
        if self.path is None or not self.path.exists():
            return
        try:
            data = json.loads(self.path.read_text())
        except (OSError, ValueError):
            return  # a corrupt store is ignored (defaults stay); the next save rewrites it
        for k, v in data.items() if isinstance(data, dict) else ():
            if k in self.values and isinstance(v, (int, float)):
                ptype = self.values[k][1]
                self.values[k] = (int(v) if ptype in _INT_TYPES else float(v), ptype)

    def save(self) -> None:
        if self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        data = {k: v for k, (v, _) in sorted(self.values.items())}
        fd, tmp = tempfile.mkstemp(prefix=self.path.name, suffix=".tmp", dir=self.path.parent)
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(data, f, indent=1)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise

    def reset(self) -> None:
        self.values = dict(self.defaults)

    def get(self, name: str) -> float | int:
        return self.values[name][0]

    def set(self, name: str, value: float | int) -> bool:
        if name not in self.values:
            return False
        ptype = self.values[name][1]
        if ptype in _INT_TYPES:
            self.values[name] = (int(value), ptype)
        else:
            if not math.isfinite(float(value)):
                return False
            self.values[name] = (float(value), ptype)
        return True


# ------------------------------------------------------------------------------------ options


@dataclass
class VehicleOptions:
    """Per-vehicle options of the MAVLink board.

    home_lat_deg/home_lon_deg/home_alt_m: the home (and local origin) position reported in
    HOME_POSITION (WGS84, AMSL [m]); param_file: JSON parameter store (None = not persisted);
    signing_key: 32-byte MAVLink 2 secret (None = no signing); key_file: where a key installed
    by SETUP_SIGNING is kept (None = not kept; one found there wins); setpoint_timeout_s: offboard
    setpoint loss time (COM_OF_LOSS_T default) [s]; rates_hz: telemetry rates by message name.
    """

    sysid: int
    compid: int = mv.MAV_COMP_ID_AUTOPILOT1
    home_lat_deg: float = 50.0765
    home_lon_deg: float = 14.4178
    home_alt_m: float = 250.0
    param_file: Path | None = None
    signing_key: bytes | None = None
    key_file: Path | None = None
    setpoint_timeout_s: float = 0.5
    param_encoding: str = "auto"  # auto | bytewise | c_cast
    control_rate_hz: float = 50.0
    rates_hz: dict[str, float] = field(default_factory=dict)


DEFAULT_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "BATTERY_STATUS": 0.5,
    "SYSTEM_TIME": 1.0,
    "ATTITUDE": 20.0,
    "ATTITUDE_QUATERNION": 20.0,
    "LOCAL_POSITION_NED": 20.0,
    "ODOMETRY": 10.0,
    "DISTANCE_SENSOR": 10.0,
    "OPTICAL_FLOW": 10.0,
    "OPTICAL_FLOW_RAD": 10.0,
    "EXTENDED_SYS_STATE": 2.0,
    "HOME_POSITION": 0.2,
    "MISSION_CURRENT": 1.0,
}

MSG_IDS = {name: getattr(mv, f"MAVLINK_MSG_ID_{name}") for name in DEFAULT_RATES_HZ}
MSG_IDS["AUTOPILOT_VERSION"] = mv.MAVLINK_MSG_ID_AUTOPILOT_VERSION
MSG_NAMES = {v: k for k, v in MSG_IDS.items()}

CAPABILITIES = (
    mv.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mv.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mv.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mv.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mv.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mv.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
)
SENSORS = (
    mv.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mv.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mv.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mv.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mv.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW
    | mv.MAV_SYS_STATUS_SENSOR_LASER_POSITION
    | mv.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mv.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mv.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mv.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mv.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mv.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mv.MAV_SYS_STATUS_AHRS
    | mv.MAV_SYS_STATUS_SENSOR_BATTERY
    | mv.MAV_SYS_STATUS_PREARM_CHECK
)

EARTH_R = 6378137.0
FIELD_NAME = b"FIELD"
"""NAMED_VALUE_FLOAT name of the field sensor's samples (module docstring)."""


# ------------------------------------------------------------------------------------ autopilot


@dataclass
class MissionItem:
    """A stored MISSION_ITEM_INT (fields as on the wire)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = 0


class SimAutopilot:
    """PX4-like flight logic for vehicle ``index`` of ``world`` (see the module docstring).

    Control runs at ``control_rate_hz`` from a world step hook.  Targets are in the vehicle's
    own local frame (NED, origin where its estimator started) and are tracked with its own
    drifting estimate, as on a real vehicle.
    """

    def __init__(self, world: World, index: int, params: ParamStore, opts: VehicleOptions):
        self.world = world
        self.i = index
        self.params = params
        self.opts = opts
        self.main, self.sub = PX4_AUTO, AUTO_LOITER
        self.est = FlowOdometry()
        self.att = np.zeros(3)
        self.gyro = np.zeros(3)
        self.failsafe = False
        self.failsafe_since = 0.0
        self.status_texts: deque[tuple[int, str]] = deque(maxlen=20)
        self.mission: list[MissionItem] = []
        self.fence: list[MissionItem] = []
        self.rally: list[MissionItem] = []
        self.mission_current = 0
        self.mission_reached: deque[int] = deque()
        self._wp_arrived_t: float | None = None
        self.hold_pos: np.ndarray | None = None
        self.target_pos: np.ndarray | None = None
        self.target_vel: np.ndarray | None = None
        self.target_yaw: float | None = None
        self.att_sp: tuple[float, float, float, float] | None = None  # roll, pitch, yawrate, thr
        self.last_offboard_t = -1e9
        self.takeoff_alt = 0.0
        self.landed_since: float | None = 0.0
        self.armed_t = 0.0
        self._next_ctrl = 0.0
        self._z_int = 0.0
        self._xy_int = np.zeros(2)
        self._baro_offset = 0.0
        self.battery_v = 16.4
        world.add_step_hook(self._on_step)

    # ---------------------------------------------------------------- state queries

    @property
    def armed(self) -> bool:
        return bool(self.world.armed[self.i])

    @property
    def on_ground(self) -> bool:
        return bool(self.world.state.on_ground[self.i])

    @property
    def crashed(self) -> bool:
        return bool(self.world.state.crashed[self.i])

    @property
    def mode_name(self) -> str:
        return MODE_NAMES.get((self.main, self.sub if self.main == PX4_AUTO else 0), "?")

    def landed_state(self) -> int:
        if self.on_ground:
            return mv.MAV_LANDED_STATE_ON_GROUND
        if self.main == PX4_AUTO and self.sub == AUTO_TAKEOFF:
            return mv.MAV_LANDED_STATE_TAKEOFF
        if self.main == PX4_AUTO and self.sub == AUTO_LAND:
            return mv.MAV_LANDED_STATE_LANDING
        return mv.MAV_LANDED_STATE_IN_AIR

    def text(self, severity: int, msg: str) -> None:
        self.status_texts.append((severity, msg))

    # ---------------------------------------------------------------- commands

    def arm(self, arm: bool, force: bool = False) -> int:
        t = self.world.t
        if arm:
            if self.crashed:
                self.text(mv.MAV_SEVERITY_CRITICAL, "Arming denied: vehicle crashed")
                return mv.MAV_RESULT_DENIED
            if self.armed:
                return mv.MAV_RESULT_ACCEPTED
            self.world.set_armed(self.i, True)
            self.armed_t = t
            self.landed_since = t
            self._z_int = 0.0
            self._xy_int[:] = 0.0
            self.hold_pos = self.est.pos.copy()
            self.target_yaw = float(self.att[2])
            self.text(mv.MAV_SEVERITY_INFO, "Armed")
            return mv.MAV_RESULT_ACCEPTED
        if self.armed and not self.on_ground and not force:
            self.text(mv.MAV_SEVERITY_WARNING, "Disarming denied: not landed")
            return mv.MAV_RESULT_DENIED
        self._disarm("Disarmed")
        return mv.MAV_RESULT_ACCEPTED

    def _disarm(self, why: str) -> None:
        if self.armed:
            self.text(mv.MAV_SEVERITY_INFO, why)
        self.world.set_armed(self.i, False)
        self.failsafe = False
        if self.main == PX4_AUTO and self.sub in (AUTO_LAND, AUTO_TAKEOFF, AUTO_RTL):
            self.main, self.sub = PX4_AUTO, AUTO_LOITER

    def set_mode(self, main: int, sub: int) -> int:
        t = self.world.t
        if (main, sub if main == PX4_AUTO else 0) not in MODE_NAMES:
            return mv.MAV_RESULT_DENIED if main == PX4_AUTO else mv.MAV_RESULT_UNSUPPORTED
        if main == PX4_OFFBOARD and t - self.last_offboard_t > self.params.get("COM_OF_LOSS_T"):
            self.text(mv.MAV_SEVERITY_WARNING, "Offboard denied: no setpoint stream")
            return mv.MAV_RESULT_TEMPORARILY_REJECTED
        if main == PX4_AUTO and sub == AUTO_MISSION and not self.mission:
            return mv.MAV_RESULT_DENIED
        if main == PX4_AUTO and sub == AUTO_TAKEOFF:
            return self.takeoff(float("nan"))
        self._enter(main, sub)
        return mv.MAV_RESULT_ACCEPTED

    def _enter(self, main: int, sub: int) -> None:
        self.main, self.sub = main, sub
        self.failsafe = False if main == PX4_OFFBOARD else self.failsafe
        self.hold_pos = self.est.pos.copy()
        self.target_yaw = float(self.att[2])
        if main == PX4_AUTO and sub == AUTO_MISSION:
            self._wp_arrived_t = None

    def takeoff(self, alt_amsl: float) -> int:
        if not self.armed:
            return mv.MAV_RESULT_TEMPORARILY_REJECTED
        rel = float(self.params.get("MIS_TAKEOFF_ALT"))
        if math.isfinite(alt_amsl) and alt_amsl > self.opts.home_alt_m:
            rel = alt_amsl - self.opts.home_alt_m
        self.takeoff_alt = min(max(rel, 0.5), 50.0)
        self.main, self.sub = PX4_AUTO, AUTO_TAKEOFF
        self.hold_pos = self.est.pos.copy()
        self.hold_pos[2] = -self.takeoff_alt
        self.target_yaw = float(self.att[2])
        self.text(mv.MAV_SEVERITY_INFO, f"Takeoff to {self.takeoff_alt:.1f} m")
        return mv.MAV_RESULT_ACCEPTED

    def land(self) -> int:
        self._enter(PX4_AUTO, AUTO_LAND)
        return mv.MAV_RESULT_ACCEPTED

    # ---------------------------------------------------------------- offboard inputs

    def offboard_attitude(self, roll: float, pitch: float, yaw_rate: float, thrust: float) -> None:
        self.att_sp = (roll, pitch, yaw_rate, thrust)
        self.target_pos = self.target_vel = None
        self.last_offboard_t = self.world.t

    def offboard_position(
        self, pos: np.ndarray | None, vel: np.ndarray | None, yaw: float | None
    ) -> None:
        self.att_sp = None
        self.target_pos = pos
        self.target_vel = vel
        if yaw is not None:
            self.target_yaw = yaw
        self.last_offboard_t = self.world.t

    # ---------------------------------------------------------------- loop

    def _on_step(self, world: World) -> None:
        self._estimate(world)
        t = world.t
        if t + 1e-9 < self._next_ctrl:
            return
        self._next_ctrl = t + 1.0 / self.opts.control_rate_hz
        self.battery_v = max(13.2, 16.4 - 0.0004 * t - 0.6 * float(world.state.thrust[self.i]))
        self._supervise(t)
        self._control(t)

    def _estimate(self, world: World) -> None:
        i = self.i
        imu = world.sensors.imu.take(i)
        if imu is not None:
            self.att = np.asarray(imu[1]["att"], dtype=float)
            self.gyro = np.asarray(imu[1]["gyro"], dtype=float)
        dt = world.dt
        self.est.predict(dt)
        if self.on_ground:  # landed detector (contact): the estimate knows it is on the ground
            self.est.vel[:] = 0.0
            self.est.pos[2] = 0.0
            return
        flow = world.sensors.flow.take(i)
        if flow is not None:
            self.est.flow(float(self.att[2]), flow[1]["vel"], int(flow[1]["quality"]))
        sonar = world.sensors.sonar.take(i)
        if sonar is not None:
            r = float(sonar[1]["range_m"])
            if r <= SONAR_MAX_M:
                alt = r * math.cos(self.att[0]) * math.cos(self.att[1])
                self.est.altitude(alt, sonar[0])
                self._baro_offset = 0.98 * self._baro_offset + 0.02 * (
                    self.world.vehicle(i).altitude_m - alt
                )
            else:  # above the sonar's range: barometer-like altitude (truth + learned offset)
                self.est.altitude(self.world.vehicle(i).altitude_m - self._baro_offset, sonar[0])

    def _supervise(self, t: float) -> None:
        if self.crashed:
            if self.armed:
                self._disarm("Crash detected: disarmed")
            return
        if not self.armed:
            return
        if self.on_ground:
            if self.landed_since is None:
                self.landed_since = t
            landed_for = t - self.landed_since
            wait = (
                self.params.get("COM_DISARM_PRFLT")
                if self.armed_t >= self.landed_since - 1e-9
                else self.params.get("COM_DISARM_LAND")
            )
            lift = self.main == PX4_OFFBOARD or (self.main == PX4_AUTO and self.sub in (
                AUTO_TAKEOFF, AUTO_MISSION))  # fmt: skip
            if (self.main == PX4_AUTO and self.sub == AUTO_LAND and landed_for > 0.5) or (
                not lift and wait > 0 and landed_for > wait
            ):
                self._disarm("Landed: auto-disarmed")
                return
        else:
            self.landed_since = None
        if self.main == PX4_OFFBOARD:
            if t - self.last_offboard_t > self.params.get("COM_OF_LOSS_T"):
                self.failsafe = True
                self.failsafe_since = t
                self.text(mv.MAV_SEVERITY_CRITICAL, "Failsafe: offboard setpoints lost, hover")
                self.main, self.sub = PX4_AUTO, AUTO_LOITER
                self.hold_pos = self.est.pos.copy()
                if self.on_ground:
                    self._disarm("Failsafe on ground: disarmed")
        elif (
            self.failsafe
            and self.main == PX4_AUTO
            and self.sub == AUTO_LOITER
            and t - self.failsafe_since > self.params.get("SIM_FS_HOVER_T")
        ):
            self.text(mv.MAV_SEVERITY_CRITICAL, "Failsafe: landing")
            self.main, self.sub = PX4_AUTO, AUTO_LAND
            self.hold_pos = self.est.pos.copy()

    def _control(self, t: float) -> None:
        w, i = self.world, self.i
        if not self.armed or self.crashed:
            w.set_attitude_setpoint(i, 0.0, 0.0, 0.0, 0.0)
            return
        if self.main == PX4_OFFBOARD and self.att_sp is not None:
            w.set_attitude_setpoint(i, *self.att_sp)
            return
        pos_sp: np.ndarray | None = None
        vel_ff = np.zeros(3)
        vz_limit = (self.params.get("MPC_Z_VEL_MAX_UP"), self.params.get("MPC_Z_VEL_MAX_DN"))
        if self.main == PX4_OFFBOARD:
            pos_sp = self.target_pos
            if self.target_vel is not None:
                vel_ff = np.nan_to_num(np.asarray(self.target_vel, dtype=float))
            if pos_sp is None and self.target_vel is None:
                pos_sp = self.hold_pos
        elif self.main == PX4_AUTO and self.sub == AUTO_TAKEOFF:
            pos_sp = self.hold_pos
            vz_limit = (self.params.get("MPC_TKO_SPEED"), vz_limit[1])
            if abs(self.est.pos[2] + self.takeoff_alt) < 0.1:
                self.text(mv.MAV_SEVERITY_INFO, "Takeoff complete")
                self.main, self.sub = PX4_AUTO, AUTO_LOITER
        elif self.main == PX4_AUTO and self.sub == AUTO_LAND:
            pos_sp = None
            hp = self.hold_pos if self.hold_pos is not None else self.est.pos
            speed = self.params.get("MPC_LAND_SPEED")
            if self.est.pos[2] < -2.0:
                speed = max(speed, 1.0)
            vel_ff = np.array([0.0, 0.0, speed])
            self._track(np.array([hp[0], hp[1], np.nan]), vel_ff, vz_limit)
            return
        elif self.main == PX4_AUTO and self.sub == AUTO_RTL:
            alt = max(self.params.get("RTL_RETURN_ALT"), -self.est.pos[2])
            home = np.array([0.0, 0.0, -alt])
            pos_sp = home
            if np.hypot(*(self.est.pos[:2] - home[:2])) < self.params.get("NAV_ACC_RAD"):
                self._enter(PX4_AUTO, AUTO_LAND)
                self.hold_pos = np.array([0.0, 0.0, 0.0])
        elif self.main == PX4_AUTO and self.sub == AUTO_MISSION:
            pos_sp = self._mission_step(t)
        else:  # LOITER, READY and the manual modes (no RC in simulation): hold
            pos_sp = self.hold_pos
        if pos_sp is None:
            pos_sp = self.est.pos.copy()
            if self.main != PX4_OFFBOARD or self.target_vel is None:
                self.hold_pos = pos_sp
        low = pos_sp is None or np.isnan(pos_sp[2]) or pos_sp[2] > -0.2
        if self.on_ground and low and not (self.main == PX4_OFFBOARD and vel_ff[2] < 0):
            w.set_attitude_setpoint(i, 0.0, 0.0, 0.0, 0.05)  # idle on the ground
            return
        self._track(pos_sp, vel_ff, vz_limit)

    def _track(self, pos_sp: np.ndarray | None, vel_ff: np.ndarray, vz_limit) -> None:
        """Cascaded P-position / PI-velocity controller → roll, pitch, thrust (inverts eq. 8)."""
        w, i = self.world, self.i
        dt = 1.0 / self.opts.control_rate_hz
        p, v = self.est.pos, self.est.vel
        vmax = self.params.get("MPC_XY_VEL_MAX")
        vsp = vel_ff.astype(float).copy()
        if pos_sp is not None:
            e = np.nan_to_num(np.asarray(pos_sp, dtype=float) - p)
            has = ~np.isnan(np.asarray(pos_sp, dtype=float))
            vsp = np.where(has, vsp + np.array([1.0, 1.0, 1.2]) * e, vsp)
        hv = np.hypot(vsp[0], vsp[1])
        if hv > vmax:
            vsp[:2] *= vmax / hv
        vsp[2] = min(max(vsp[2], -vz_limit[0]), vz_limit[1])
        ev = vsp - v
        self._xy_int = np.clip(self._xy_int + ev[:2] * dt, -1.0, 1.0)
        self._z_int = min(max(self._z_int + ev[2] * dt, -2.0), 2.0)
        a = np.array(
            [
                1.8 * ev[0] + 0.4 * self._xy_int[0],
                1.8 * ev[1] + 0.4 * self._xy_int[1],
                3.0 * ev[2] + 1.0 * self._z_int,
            ]
        )
        g = 9.80665
        yaw = float(self.att[2])
        c, s = math.cos(yaw), math.sin(yaw)
        tilt = math.radians(self.params.get("MPC_TILTMAX_AIR"))
        pitch = min(max(-(a[0] * c + a[1] * s) / g, -tilt), tilt)
        roll = min(max((a[1] * c - a[0] * s) / g, -tilt), tilt)
        hover = self.params.get("MPC_THR_HOVER")
        cc = max(math.cos(roll) * math.cos(pitch), 0.5)
        thrust = min(max(hover * (g - a[2]) / g / cc, 0.05), 0.95)
        yaw_sp = self.target_yaw if self.target_yaw is not None else yaw
        yaw_rate = min(max(2.0 * wrap_angle(yaw_sp - yaw), -1.5), 1.5)
        w.set_attitude_setpoint(i, roll, pitch, yaw_rate, thrust)

    # ---------------------------------------------------------------- missions

    def _item_local(self, it: MissionItem) -> np.ndarray:
        """Local NED target [m] of a mission item (local frames, or global via flat earth)."""
        if it.frame in (mv.MAV_FRAME_LOCAL_NED, mv.MAV_FRAME_LOCAL_OFFSET_NED):
            return np.array([it.x / 1e4, it.y / 1e4, it.z])
        if it.frame == mv.MAV_FRAME_LOCAL_ENU:
            return np.array([it.y / 1e4, it.x / 1e4, -it.z])
        lat, lon = it.x / 1e7, it.y / 1e7
        n = math.radians(lat - self.opts.home_lat_deg) * EARTH_R
        e = (
            math.radians(lon - self.opts.home_lon_deg)
            * EARTH_R
            * math.cos(math.radians(self.opts.home_lat_deg))
        )
        if it.frame in (mv.MAV_FRAME_GLOBAL, mv.MAV_FRAME_GLOBAL_INT):
            d = -(it.z - self.opts.home_alt_m)
        else:
            d = -it.z
        if it.x == 0 and it.y == 0:  # "current position" convention
            n, e = self.est.pos[0], self.est.pos[1]
        return np.array([n, e, d])

    def _mission_step(self, t: float) -> np.ndarray | None:
        while self.mission_current < len(self.mission):
            it = self.mission[self.mission_current]
            if it.command == mv.MAV_CMD_NAV_TAKEOFF:
                target = self._item_local(it)
                if self.on_ground or self.est.pos[2] > target[2] + 0.15:
                    return np.array([self.est.pos[0], self.est.pos[1], target[2]])
                self._advance_mission()
                continue
            if it.command in (mv.MAV_CMD_NAV_WAYPOINT, mv.MAV_CMD_NAV_LOITER_TIME):
                target = self._item_local(it)
                acc = it.param2 if it.command == mv.MAV_CMD_NAV_WAYPOINT and it.param2 > 0 else (
                    self.params.get("NAV_ACC_RAD"))  # fmt: skip
                hold = it.param1 if it.param1 > 0 else 0.0
                if np.linalg.norm(self.est.pos - target) < max(acc, 0.1):
                    if self._wp_arrived_t is None:
                        self._wp_arrived_t = t
                    if t - self._wp_arrived_t >= hold:
                        self._wp_arrived_t = None
                        self._advance_mission()
                        continue
                return target
            if it.command == mv.MAV_CMD_NAV_LAND:
                self.mission_reached.append(it.seq)
                self.mission_current += 1
                self._enter(PX4_AUTO, AUTO_LAND)
                return None
            if it.command == mv.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                self.mission_reached.append(it.seq)
                self.mission_current += 1
                self._enter(PX4_AUTO, AUTO_RTL)
                return None
            if it.command == mv.MAV_CMD_DO_CHANGE_SPEED and it.param2 > 0:
                self.params.set("MPC_XY_VEL_MAX", min(it.param2, 10.0))
            self._advance_mission()  # DO_* and unknown items: done immediately
        self.text(mv.MAV_SEVERITY_INFO, "Mission finished, holding")
        self._enter(PX4_AUTO, AUTO_LOITER)
        return self.hold_pos

    def _advance_mission(self) -> None:
        self.mission_reached.append(self.mission[self.mission_current].seq)
        self.mission_current += 1


# ------------------------------------------------------------------------------------ endpoint


class _Out:
    """File-like sink for pymavlink's MAVLink.send (collects one packed frame)."""

    def __init__(self) -> None:
        self.buf = b""

    def write(self, b: bytes) -> None:
        self.buf = bytes(b)


@dataclass
class _Upload:
    peer: Addr
    sysid: int
    compid: int
    mission_type: int
    count: int
    items: list[MissionItem | None]
    next_seq: int = 0
    last_t: float = 0.0
    retries: int = 0


class MavlinkVehicle:
    """The MAVLink endpoint of one simulated vehicle (see the module docstring).

    ``destinations``: addresses that get telemetry from the start (PX4 SITL: the API port and
    the GCS port); every peer that writes to the vehicle is added.
    """

    def __init__(
        self,
        world: World,
        index: int,
        opts: VehicleOptions,
        send: SendFn,
        destinations: list[Addr] | None = None,
        clock_wall: Callable[[], float] | None = None,
    ) -> None:
        self.world = world
        self.i = index
        self.opts = opts
        self._send_fn = send
        self.destinations: list[Addr] = list(destinations or [])
        self.peers: dict[Addr, float] = {}
        self._wall = clock_wall or time.time
        self._wall0 = self._wall() - world.t
        hover = float(world.params.hover_thrust[index])
        self.params = ParamStore(
            default_params(opts.sysid, hover, opts.setpoint_timeout_s), opts.param_file
        )
        self.ap = SimAutopilot(world, index, self.params, opts)
        self.out = _Out()
        # signing timestamps follow the real clock (a peer refuses a new stream more than a
        # minute behind its own), not the simulated one, which slips under load
        self.keys = VehicleKey(opts.sysid, opts.compid, opts.signing_key, stored=opts.key_file)
        opts.signing_key = self.keys.key
        self.mav = mv.MAVLink(self.out, srcSystem=opts.sysid, srcComponent=opts.compid)
        self.mav.robust_parsing = True
        self.keys.signer.attach(self.mav)
        self._parsers: dict[Addr, mv.MAVLink] = {}
        self.counters: dict[str, int] = {
            "rx_frames": 0,
            "rx_bad_frames": 0,
            "rx_bad_crc": 0,
            "rx_rejected_unsigned": 0,
            "rx_rejected_bad_signature": 0,
            "rx_rejected_replay": 0,
            "rx_bad_values": 0,
            "rx_unknown": 0,
            "tx_frames": 0,
        }
        self.bytewise_peers: set[tuple[int, int]] = set()
        self.intervals: dict[int, float] = {
            MSG_IDS[k]: 1.0 / v for k, v in DEFAULT_RATES_HZ.items()
        }
        for name, hz in opts.rates_hz.items():
            if name in MSG_IDS:
                self.intervals[MSG_IDS[name]] = 1.0 / hz if hz > 0 else -1.0
        self._next_due: dict[int, float] = dict.fromkeys(self.intervals, 0.0)
        # per-link overrides (module docstring): address -> {msgid: interval [s] or -1}
        self.link_intervals: dict[Addr, dict[int, float]] = {}
        self._link_due: dict[Addr, dict[int, float]] = {}
        self._uploads: dict[tuple[Addr, int], _Upload] = {}
        self.silent = False  # fault injection: a vehicle that stops responding
        self._last_reached: int = -1
        self._home_sent = False

    # ---------------------------------------------------------------- helpers

    @property
    def signing(self) -> bool:
        return self.opts.signing_key is not None

    def _new_parser(self) -> mv.MAVLink:
        p = mv.MAVLink(None, srcSystem=self.opts.sysid, srcComponent=self.opts.compid)
        p.robust_parsing = True
        return self.keys.signer.attach(p)

    def enable_signing(self, key: bytes | None) -> None:
        """Switch signing on (32-byte key) or off (None), for outgoing and incoming frames."""
        if key is not None and len(key) != 32:
            raise ValueError("a MAVLink 2 signing key has 32 bytes")
        self.keys.signer.set_key(key)
        self.opts.signing_key = key

    def time_boot_ms(self) -> int:
        return int(self.world.t * 1000) & 0xFFFFFFFF

    def time_usec(self) -> int:
        return int(self.world.t * 1e6)

    def send(self, msg: Any, to: Addr | list[Addr] | None = None) -> None:
        """Pack and send one message to ``to`` (a list: each of them, packed once) or to
        every destination and peer."""
        if self.silent:
            return
        self.mav.send(msg)
        self.counters["tx_frames"] += 1
        data = self.out.buf
        if isinstance(to, list):
            for a in to:
                self._send_fn(data, a)
            return
        if to is not None:
            self._send_fn(data, to)
            return
        for addr in self.targets():
            self._send_fn(data, addr)

    def targets(self) -> list[Addr]:
        out = list(self.destinations)
        for a in self.peers:
            if a not in out:
                out.append(a)
        return out

    # ---------------------------------------------------------------- receive

    def receive(self, data: bytes, addr: Addr) -> None:
        """Handle one datagram (or chunk of a byte stream) from ``addr``. Never raises."""
        if self.silent:
            return
        self.peers[addr] = self.world.t
        p = self._parsers.get(addr)
        if p is None:
            p = self._parsers[addr] = self._new_parser()
        try:
            msgs = p.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed input despite robust_parsing
            self.counters["rx_bad_frames"] += 1
            self._parsers[addr] = self._new_parser()
            return
        for m in msgs:
            try:
                self._dispatch(m, addr)
            except Exception:
                self.counters["rx_bad_values"] += 1

    def _dispatch(self, m: Any, addr: Addr) -> None:
        t = m.get_type()
        if t == "BAD_DATA":
            self._count_bad(m)
            return
        self.counters["rx_frames"] += 1
        if t == "UNKNOWN" or t.startswith("UNKNOWN"):
            self.counters["rx_unknown"] += 1
            return
        handler = getattr(self, "_on_" + t, None)
        if handler is not None:
            handler(m, addr)

    def _count_bad(self, m: Any) -> None:
        reason = str(getattr(m, "reason", ""))
        if "signature" in reason.lower():
            rej = self.keys.signer.rejected
            self.counters["rx_rejected_unsigned"] = rej["unsigned"]
            self.counters["rx_rejected_bad_signature"] = rej["bad_signature"]
            self.counters["rx_rejected_replay"] = rej["replay"] + rej["stale"]
            return
        if "crc" in reason.lower():
            self.counters["rx_bad_crc"] += 1
        self.counters["rx_bad_frames"] += 1

    def _for_me(self, m: Any) -> bool:
        ts = getattr(m, "target_system", 0)
        tc = getattr(m, "target_component", 0)
        return ts in (0, self.opts.sysid) and tc in (0, self.opts.compid)

    def _peer_key(self, m: Any) -> tuple[int, int]:
        return (m.get_srcSystem(), m.get_srcComponent())

    # ---------------------------------------------------------------- handlers

    def _on_HEARTBEAT(self, m: Any, addr: Addr) -> None:
        pass

    def _on_SETUP_SIGNING(self, m: Any, addr: Addr) -> None:
        if self.keys.handle_setup(m):
            self.opts.signing_key = self.keys.key

    def _on_TIMESYNC(self, m: Any, addr: Addr) -> None:
        if m.tc1 == 0:
            self.send(self.mav.timesync_encode(int(self._wall() * 1e9), m.ts1), addr)

    def _on_SET_ATTITUDE_TARGET(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        mask = m.type_mask
        ap = self.ap
        vals = [*m.q, m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate, m.thrust]
        use_att = not mask & mv.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
        use_thr = not mask & mv.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
        use_rates = [not mask & b for b in (1, 2, 4)]
        prev = ap.att_sp or (float(ap.att[0]), float(ap.att[1]), 0.0, ap.world.state.thrust[ap.i])
        roll, pitch, yaw_rate, thrust = (float(x) for x in prev)
        try:
            if use_att:
                if not all(math.isfinite(x) for x in m.q) or sum(x * x for x in m.q) < 1e-18:
                    raise ValueError  # NaN or degenerate quaternion
                roll, pitch, yaw = euler_from_quat(list(m.q))
                yaw_rate = min(max(2.0 * wrap_angle(yaw - float(ap.att[2])), -1.5), 1.5)
            dt = 1.0 / 50.0
            if use_rates[0] and not use_att:
                roll += _finite(m.body_roll_rate) * dt
            if use_rates[1] and not use_att:
                pitch += _finite(m.body_pitch_rate) * dt
            if use_rates[2]:
                yaw_rate = _finite(m.body_yaw_rate)
            if use_thr:
                thrust = _finite(m.thrust)
                if not 0.0 <= thrust <= 1.0:
                    raise ValueError
        except ValueError:
            self.counters["rx_bad_values"] += 1
            return
        del vals
        ap.offboard_attitude(roll, pitch, yaw_rate, thrust)

    def _on_SET_POSITION_TARGET_LOCAL_NED(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        mask = m.type_mask
        ap = self.ap
        pos = np.array([m.x, m.y, m.z], dtype=float)
        vel = np.array([m.vx, m.vy, m.vz], dtype=float)
        use_pos = (mask & 0b111) != 0b111
        use_vel = (mask & 0b111000) != 0b111000
        if use_pos and not np.isfinite(pos[[b for b in range(3) if not mask & (1 << b)]]).all():
            self.counters["rx_bad_values"] += 1
            return
        if use_vel and not np.isfinite(vel).all():
            self.counters["rx_bad_values"] += 1
            return
        if np.abs(np.nan_to_num(pos)).max() > 1e5 or np.abs(np.nan_to_num(vel)).max() > 100:
            self.counters["rx_bad_values"] += 1
            return
        frame = m.coordinate_frame
        yaw = None if mask & (1 << 10) or not math.isfinite(m.yaw) else float(m.yaw)
        c, s = math.cos(float(ap.att[2])), math.sin(float(ap.att[2]))
        if frame in (mv.MAV_FRAME_BODY_NED, mv.MAV_FRAME_BODY_OFFSET_NED):
            vel = np.array([c * vel[0] - s * vel[1], s * vel[0] + c * vel[1], vel[2]])
            if frame == mv.MAV_FRAME_BODY_OFFSET_NED:
                pos = ap.est.pos + np.array(
                    [c * pos[0] - s * pos[1], s * pos[0] + c * pos[1], pos[2]]
                )
        elif frame == mv.MAV_FRAME_LOCAL_OFFSET_NED:
            pos = ap.est.pos + pos
        elif frame != mv.MAV_FRAME_LOCAL_NED:
            self.counters["rx_bad_values"] += 1
            return
        for b in range(3):
            if mask & (1 << b):
                pos[b] = np.nan
        ap.offboard_position(pos if use_pos else None, vel if use_vel else None, yaw)

    def _on_COMMAND_LONG(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        p = [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7]
        self._command(m, addr, m.command, p)

    def _on_COMMAND_INT(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        p = [m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z]
        self._command(m, addr, m.command, p)

    def _ack(self, m: Any, addr: Addr, command: int, result: int, param2: int = 0) -> None:
        self.send(
            self.mav.command_ack_encode(
                command, result, 0, param2, m.get_srcSystem(), m.get_srcComponent()
            ),
            addr,
        )

    def _command(self, m: Any, addr: Addr, cmd: int, p: list[float]) -> None:
        ap = self.ap
        R = mv
        result = R.MAV_RESULT_UNSUPPORTED
        after: Callable[[], None] | None = None
        if cmd == R.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] not in (0.0, 1.0):
                result = R.MAV_RESULT_DENIED
            else:
                result = ap.arm(p[0] == 1.0, force=abs(p[1] - 21196) < 0.5)
        elif cmd == R.MAV_CMD_NAV_TAKEOFF:
            result = ap.takeoff(p[6])
        elif cmd == R.MAV_CMD_NAV_LAND:
            result = ap.land()
        elif cmd == R.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            ap._enter(PX4_AUTO, AUTO_RTL)
            result = R.MAV_RESULT_ACCEPTED
        elif cmd == R.MAV_CMD_NAV_LOITER_UNLIM:
            ap._enter(PX4_AUTO, AUTO_LOITER)
            result = R.MAV_RESULT_ACCEPTED
        elif cmd == R.MAV_CMD_DO_SET_MODE:
            if not all(math.isfinite(x) for x in p[:3]):
                result = R.MAV_RESULT_DENIED
            elif int(p[0]) & R.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                result = ap.set_mode(int(p[1]), int(p[2]))
            else:
                result = R.MAV_RESULT_UNSUPPORTED
        elif cmd == R.MAV_CMD_MISSION_START:
            if not ap.mission:
                result = R.MAV_RESULT_DENIED
            else:
                first = int(p[0]) if math.isfinite(p[0]) and 0 < p[0] < len(ap.mission) else None
                if first is not None:
                    ap.mission_current = first
                if ap.mission_current >= len(ap.mission):
                    ap.mission_current = 0
                ap._enter(PX4_AUTO, AUTO_MISSION)
                result = R.MAV_RESULT_ACCEPTED
        elif cmd == R.MAV_CMD_DO_SET_MISSION_CURRENT:
            seq = int(p[0]) if math.isfinite(p[0]) else -1
            if 0 <= seq < max(len(ap.mission), 1):
                ap.mission_current = seq
                result = R.MAV_RESULT_ACCEPTED
                after = self._send_mission_current
            else:
                result = R.MAV_RESULT_DENIED
        elif cmd == R.MAV_CMD_DO_CHANGE_SPEED:
            if math.isfinite(p[1]) and 0 < p[1] <= 20:
                self.params.set("MPC_XY_VEL_MAX", p[1])
                result = R.MAV_RESULT_ACCEPTED
            else:
                result = R.MAV_RESULT_DENIED
        elif cmd == R.MAV_CMD_DO_FLIGHTTERMINATION:
            if p[0] > 0.5:
                ap._disarm("Flight termination")
            result = R.MAV_RESULT_ACCEPTED
        elif cmd == R.MAV_CMD_REQUEST_MESSAGE:
            msgid = int(p[0]) if math.isfinite(p[0]) else -1
            if msgid in self._producers():
                result = R.MAV_RESULT_ACCEPTED
                if msgid == R.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                    self.bytewise_peers.add(self._peer_key(m))
                after = lambda: self._produce(msgid, addr)  # noqa: E731
            elif msgid == R.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
                result = R.MAV_RESULT_ACCEPTED
                mid = int(p[1]) if math.isfinite(p[1]) else 0
                after = lambda: self._send_interval(mid, addr)  # noqa: E731
            else:
                result = R.MAV_RESULT_UNSUPPORTED
        elif cmd == R.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self.bytewise_peers.add(self._peer_key(m))
            result = R.MAV_RESULT_ACCEPTED
            after = lambda: self._produce(R.MAVLINK_MSG_ID_AUTOPILOT_VERSION, addr)  # noqa: E731
        elif cmd == R.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(p[0], p[1], addr)
        elif cmd == R.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0]) if math.isfinite(p[0]) else -1
            if mid in self.intervals or mid in self.link_intervals.get(addr, {}):
                result = R.MAV_RESULT_ACCEPTED
                after = lambda: self._send_interval(mid, addr)  # noqa: E731
            else:
                result = R.MAV_RESULT_DENIED
        elif cmd == R.MAV_CMD_PREFLIGHT_STORAGE:
            op = int(p[0]) if math.isfinite(p[0]) else -1
            if op == 0:
                self.params.load()
                result = R.MAV_RESULT_ACCEPTED
            elif op == 1:
                result = self._save_params()
            elif op == 2:
                self.params.reset()
                result = self._save_params()
            else:
                result = R.MAV_RESULT_DENIED
        elif cmd == R.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            if p[0] in (1.0, 0.0) and (ap.on_ground or not ap.armed):
                result = R.MAV_RESULT_ACCEPTED
                if p[0] == 1.0:
                    after = self._reboot
            else:
                result = R.MAV_RESULT_DENIED
        self._ack(m, addr, cmd, result)
        if after is not None:
            after()

    def _save_params(self) -> int:
        try:
            self.params.save()
        except OSError as e:
            self.ap.text(mv.MAV_SEVERITY_ERROR, f"param save failed: {e.strerror}")
            return mv.MAV_RESULT_FAILED
        return mv.MAV_RESULT_ACCEPTED

    def _reboot(self) -> None:
        self.ap._disarm("Rebooting")
        self.params.load()
        self.ap.est.reset()

    def _set_interval(self, msgid_f: float, us: float, addr: Addr) -> int:
        """SET_MESSAGE_INTERVAL for the link ``addr`` (module docstring)."""
        if not (math.isfinite(msgid_f) and math.isfinite(us)):
            return mv.MAV_RESULT_DENIED
        msgid = int(msgid_f)
        if msgid not in self._producers():
            return mv.MAV_RESULT_DENIED
        link = self.link_intervals.setdefault(addr, {})
        due = self._link_due.setdefault(addr, {})
        if us == -1:
            link[msgid] = -1.0
        elif us == 0:  # the vehicle's own rate again
            link.pop(msgid, None)
            due.pop(msgid, None)
            return mv.MAV_RESULT_ACCEPTED
        elif us > 0:
            link[msgid] = max(us / 1e6, 0.001)
        else:
            return mv.MAV_RESULT_DENIED
        due[msgid] = self.world.t
        return mv.MAV_RESULT_ACCEPTED

    def _interval_for(self, msgid: int, addr: Addr | None) -> float | None:
        link = self.link_intervals.get(addr) if addr is not None else None
        if link is not None and msgid in link:
            return link[msgid]
        return self.intervals.get(msgid)

    def _send_interval(self, msgid: int, addr: Addr) -> None:
        iv = self._interval_for(msgid, addr)
        us = -1 if iv is None or iv < 0 else round(iv * 1e6)
        self.send(self.mav.message_interval_encode(msgid, us), addr)

    # ---------------------------------------------------------------- params

    def _bytewise_for(self, m: Any) -> bool:
        enc = self.opts.param_encoding
        if enc == "bytewise":
            return True
        if enc == "c_cast":
            return False
        return self._peer_key(m) in self.bytewise_peers

    def _param_value(self, name: str, addr: Addr, bytewise: bool) -> None:
        names = self.params.names()
        value, ptype = self.params.values[name]
        self.send(
            self.mav.param_value_encode(
                name.encode(),
                encode_param(value, ptype, bytewise),
                ptype,
                len(names),
                names.index(name),
            ),
            addr,
        )

    def _on_PARAM_REQUEST_LIST(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        bw = self._bytewise_for(m)
        for name in self.params.names():
            self._param_value(name, addr, bw)

    def _on_PARAM_REQUEST_READ(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        names = self.params.names()
        pid = _param_id(m.param_id)
        if m.param_index >= 0:
            if m.param_index >= len(names):
                self.counters["rx_bad_values"] += 1
                return
            name = names[m.param_index]
        elif pid in self.params.values:
            name = pid
        else:
            self.counters["rx_bad_values"] += 1
            return
        self._param_value(name, addr, self._bytewise_for(m))

    def _on_PARAM_SET(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        name = _param_id(m.param_id)
        if name not in self.params.values:
            self.counters["rx_bad_values"] += 1
            return
        ptype = self.params.values[name][1]
        enc = self.opts.param_encoding
        bw = True if enc == "bytewise" else (False if enc == "c_cast" else None)
        try:
            value = decode_param(float(m.param_value), ptype, bw)
        except (OverflowError, ValueError, struct.error):
            value = None
        if value is None or not self.params.set(name, value):
            self.counters["rx_bad_values"] += 1
        else:
            with contextlib.suppress(OSError):
                self.params.save()
        self._param_value(name, addr, self._bytewise_for(m))

    # ---------------------------------------------------------------- missions

    def _mission_list(self, mission_type: int) -> list[MissionItem] | None:
        ap = self.ap
        return {
            mv.MAV_MISSION_TYPE_MISSION: ap.mission,
            mv.MAV_MISSION_TYPE_FENCE: ap.fence,
            mv.MAV_MISSION_TYPE_RALLY: ap.rally,
        }.get(mission_type)

    def _set_mission_list(self, mission_type: int, items: list[MissionItem]) -> None:
        ap = self.ap
        if mission_type == mv.MAV_MISSION_TYPE_MISSION:
            ap.mission = items
            ap.mission_current = 0
            if ap.main == PX4_AUTO and ap.sub == AUTO_MISSION:
                ap._enter(PX4_AUTO, AUTO_LOITER)
        elif mission_type == mv.MAV_MISSION_TYPE_FENCE:
            ap.fence = items
        else:
            ap.rally = items

    def _mack(self, m: Any, addr: Addr, result: int, mission_type: int) -> None:
        self.send(
            self.mav.mission_ack_encode(
                m.get_srcSystem(), m.get_srcComponent(), result, mission_type
            ),
            addr,
        )

    def _on_MISSION_COUNT(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        mt = getattr(m, "mission_type", 0)
        if self._mission_list(mt) is None:
            self._mack(m, addr, mv.MAV_MISSION_UNSUPPORTED, mt)
            return
        if m.count > 1000:
            self._mack(m, addr, mv.MAV_MISSION_NO_SPACE, mt)
            return
        if m.count == 0:
            self._set_mission_list(mt, [])
            self._mack(m, addr, mv.MAV_MISSION_ACCEPTED, mt)
            return
        up = _Upload(addr, m.get_srcSystem(), m.get_srcComponent(), mt, m.count, [None] * m.count)
        up.last_t = self.world.t
        self._uploads[(addr, mt)] = up
        self._request_item(up)

    def _request_item(self, up: _Upload) -> None:
        self.send(
            self.mav.mission_request_int_encode(up.sysid, up.compid, up.next_seq, up.mission_type),
            up.peer,
        )

    def _store_item(self, m: Any, addr: Addr, item: MissionItem) -> None:
        up = self._uploads.get((addr, item.mission_type))
        if up is None:
            return
        if item.seq != up.next_seq:
            if item.seq >= up.count:
                self._mack(m, addr, mv.MAV_MISSION_INVALID_SEQUENCE, item.mission_type)
                del self._uploads[(addr, item.mission_type)]
            else:
                self._request_item(up)  # out of order: ask again for the one we need
            return
        up.items[item.seq] = item
        up.next_seq += 1
        up.last_t = self.world.t
        up.retries = 0
        if up.next_seq < up.count:
            self._request_item(up)
            return
        del self._uploads[(addr, item.mission_type)]
        self._set_mission_list(item.mission_type, [x for x in up.items if x is not None])
        self._mack(m, addr, mv.MAV_MISSION_ACCEPTED, item.mission_type)

    def _on_MISSION_ITEM_INT(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        vals = [m.param1, m.param2, m.param3, m.param4, m.z]
        if not all(math.isfinite(v) or math.isnan(v) for v in vals) or not math.isfinite(m.z):
            self._mack(m, addr, mv.MAV_MISSION_INVALID, getattr(m, "mission_type", 0))
            self._uploads.pop((addr, getattr(m, "mission_type", 0)), None)
            return
        item = MissionItem(
            m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2,
            m.param3, m.param4, m.x, m.y, m.z, getattr(m, "mission_type", 0),
        )  # fmt: skip
        self._store_item(m, addr, item)

    def _on_MISSION_ITEM(self, m: Any, addr: Addr) -> None:
        """Legacy float items: converted to the INT form (lat/lon ×1e7, local x/y ×1e4)."""
        if not self._for_me(m):
            return
        if not (math.isfinite(m.x) and math.isfinite(m.y) and math.isfinite(m.z)):
            self._mack(m, addr, mv.MAV_MISSION_INVALID, getattr(m, "mission_type", 0))
            return
        scale = 1e4 if m.frame in (mv.MAV_FRAME_LOCAL_NED, mv.MAV_FRAME_LOCAL_ENU) else 1e7
        item = MissionItem(
            m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2,
            m.param3, m.param4, round(m.x * scale), round(m.y * scale), m.z,
            getattr(m, "mission_type", 0),
        )  # fmt: skip
        self._store_item(m, addr, item)

    def _on_MISSION_REQUEST_LIST(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        mt = getattr(m, "mission_type", 0)
        items = self._mission_list(mt)
        if items is None:
            self._mack(m, addr, mv.MAV_MISSION_UNSUPPORTED, mt)
            return
        self.send(
            self.mav.mission_count_encode(m.get_srcSystem(), m.get_srcComponent(), len(items), mt),
            addr,
        )

    def _on_MISSION_REQUEST_INT(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        mt = getattr(m, "mission_type", 0)
        items = self._mission_list(mt)
        if items is None or not 0 <= m.seq < len(items):
            self._mack(m, addr, mv.MAV_MISSION_INVALID_SEQUENCE, mt)
            return
        it = items[m.seq]
        self.send(
            self.mav.mission_item_int_encode(
                m.get_srcSystem(), m.get_srcComponent(), it.seq, it.frame, it.command,
                int(it.seq == self.ap.mission_current), it.autocontinue, it.param1, it.param2,
                it.param3, it.param4, it.x, it.y, it.z, mt,
            ),
            addr,
        )  # fmt: skip

    _on_MISSION_REQUEST = _on_MISSION_REQUEST_INT

    def _on_MISSION_CLEAR_ALL(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        mt = getattr(m, "mission_type", 0)
        if mt == mv.MAV_MISSION_TYPE_ALL:
            for k in (0, 1, 2):
                self._set_mission_list(k, [])
        elif self._mission_list(mt) is None:
            self._mack(m, addr, mv.MAV_MISSION_UNSUPPORTED, mt)
            return
        else:
            self._set_mission_list(mt, [])
        self._mack(m, addr, mv.MAV_MISSION_ACCEPTED, mt)

    def _on_MISSION_SET_CURRENT(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        if 0 <= m.seq < len(self.ap.mission):
            self.ap.mission_current = m.seq
            self.ap._wp_arrived_t = None
        else:
            self.counters["rx_bad_values"] += 1
        self._send_mission_current()

    def _on_MISSION_ACK(self, m: Any, addr: Addr) -> None:
        pass

    def _send_mission_current(self, addr: Addr | None = None) -> None:
        ap = self.ap
        n = len(ap.mission)
        if n == 0:
            state = mv.MISSION_STATE_NO_MISSION
        elif ap.mission_current >= n:
            state = mv.MISSION_STATE_COMPLETE
        elif ap.main == PX4_AUTO and ap.sub == AUTO_MISSION:
            state = mv.MISSION_STATE_ACTIVE
        else:
            state = (
                mv.MISSION_STATE_PAUSED if ap.mission_current > 0 else mv.MISSION_STATE_NOT_STARTED
            )
        mode = 1 if ap.main == PX4_AUTO and ap.sub == AUTO_MISSION else 2
        self.send(self.mav.mission_current_encode(min(ap.mission_current, max(n - 1, 0)), n,
                                                  state, mode), addr)  # fmt: skip

    # ---------------------------------------------------------------- FTP

    def _on_FILE_TRANSFER_PROTOCOL(self, m: Any, addr: Addr) -> None:
        if m.target_system not in (0, self.opts.sysid):
            return
        req = bytes(m.payload)
        if len(req) < 12:
            self.counters["rx_bad_values"] += 1
            return
        seq = struct.unpack_from("<H", req, 0)[0]
        session, opcode = req[2], req[3]
        # MAVFTP NAK (opcode 129): size 1, data[0] = error (10 FileNotFound for opens, 7 else)
        err = 10 if opcode in (4, 6, 7, 8, 11, 15) else 7
        payload = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, 129, 1, opcode, 0, 0, 0)
        payload += bytes([err]) + bytes(251 - 12 - 1)
        self.send(
            self.mav.file_transfer_protocol_encode(0, m.get_srcSystem(), m.get_srcComponent(),
                                                   list(payload)),
            addr,
        )  # fmt: skip

    # ---------------------------------------------------------------- telemetry

    def _producers(self) -> dict[int, Callable[[], Any]]:
        return {
            mv.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            mv.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            mv.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery,
            mv.MAVLINK_MSG_ID_SYSTEM_TIME: self._system_time,
            mv.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            mv.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_q,
            mv.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position,
            mv.MAVLINK_MSG_ID_ODOMETRY: self._odometry,
            mv.MAVLINK_MSG_ID_DISTANCE_SENSOR: self._distance,
            mv.MAVLINK_MSG_ID_OPTICAL_FLOW: self._flow,
            mv.MAVLINK_MSG_ID_OPTICAL_FLOW_RAD: self._flow_rad,
            mv.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._ext_state,
            mv.MAVLINK_MSG_ID_HOME_POSITION: self._home,
            mv.MAVLINK_MSG_ID_MISSION_CURRENT: None,  # type: ignore[dict-item]
            mv.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
        }

    def _produce(self, msgid: int, addr: Addr | list[Addr] | None = None) -> None:
        """Send message ``msgid`` now to ``addr`` (a list: each of them; None: every target)."""
        if isinstance(addr, list):
            if len(addr) == len(self.targets()):
                addr = None  # everyone: the usual path
            elif msgid == mv.MAVLINK_MSG_ID_MISSION_CURRENT:
                for a in addr:
                    self._send_mission_current(a)
                return
        if msgid == mv.MAVLINK_MSG_ID_MISSION_CURRENT:
            self._send_mission_current(addr)  # type: ignore[arg-type]
            return
        fn = self._producers().get(msgid)
        if fn is not None:
            msg = fn()
            if msg is not None:
                self.send(msg, addr)

    def tick(self) -> None:
        """Send whatever telemetry is due at the world's current time (call after steps)."""
        if self.silent:
            return
        t = self.world.t
        links = self.link_intervals
        targets = self.targets() if links else None
        for msgid, iv in self.intervals.items():
            if iv <= 0:
                continue
            due = self._next_due.get(msgid, 0.0)
            if t + 1e-9 >= due:
                self._next_due[msgid] = due + iv if t - due < iv else t + iv
                if targets is None:
                    self._produce(msgid)
                    continue
                to = [a for a in targets if msgid not in links.get(a, ())]
                if to:
                    self._produce(msgid, to)
        for addr, link in links.items():  # the links' own rates
            dues = self._link_due.setdefault(addr, {})
            for msgid, iv in link.items():
                if iv <= 0:
                    continue
                due = dues.get(msgid, 0.0)
                if t + 1e-9 >= due:
                    dues[msgid] = due + iv if t - due < iv else t + iv
                    self._produce(msgid, addr)
        fs = self.world.sensors.field
        if fs is not None and self.opts.rates_hz.get("FIELD", 1.0) > 0:
            smp = fs.take(self.i)
            if smp is not None:
                self.send(self._field(smp[0], float(smp[1]["value"])))
        ap = self.ap
        while ap.mission_reached:
            seq = ap.mission_reached.popleft()
            self.send(self.mav.mission_item_reached_encode(seq))
            self._send_mission_current()
        while ap.status_texts:
            sev, txt = ap.status_texts.popleft()
            self.send(self.mav.statustext_encode(sev, txt.encode()[:50]))
        for key, up in list(self._uploads.items()):
            if t - up.last_t > 0.5:
                up.retries += 1
                up.last_t = t
                if up.retries > 5:
                    del self._uploads[key]
                    self.send(self.mav.mission_ack_encode(up.sysid, up.compid,
                              mv.MAV_MISSION_OPERATION_CANCELLED, up.mission_type), up.peer)  # fmt: skip
                else:
                    self._request_item(up)

    def _heartbeat(self) -> Any:
        ap = self.ap
        base = mv.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if ap.armed:
            base |= mv.MAV_MODE_FLAG_SAFETY_ARMED
        if ap.main == PX4_AUTO:
            base |= mv.MAV_MODE_FLAG_AUTO_ENABLED | mv.MAV_MODE_FLAG_GUIDED_ENABLED
        elif ap.main == PX4_OFFBOARD:
            base |= mv.MAV_MODE_FLAG_GUIDED_ENABLED
        base |= mv.MAV_MODE_FLAG_STABILIZE_ENABLED
        if ap.crashed:
            status = mv.MAV_STATE_EMERGENCY
        elif ap.failsafe:
            status = mv.MAV_STATE_CRITICAL
        elif ap.armed:
            status = mv.MAV_STATE_ACTIVE
        else:
            status = mv.MAV_STATE_STANDBY
        sub = ap.sub if ap.main == PX4_AUTO else 0
        return self.mav.heartbeat_encode(
            mv.MAV_TYPE_QUADROTOR, mv.MAV_AUTOPILOT_PX4, base, px4_custom_mode(ap.main, sub), status
        )

    def _sys_status(self) -> Any:
        ap = self.ap
        health = SENSORS
        if ap.crashed:
            health &= ~(mv.MAV_SYS_STATUS_PREARM_CHECK | mv.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
        drop = 0
        pct = int(max(0, min(100, (ap.battery_v - 13.2) / (16.8 - 13.2) * 100)))
        return self.mav.sys_status_encode(
            SENSORS, SENSORS, health, 250, int(ap.battery_v * 1000),
            int(100 * 8.0 * float(self.world.state.thrust[self.i])), pct, drop,
            self.counters["rx_bad_frames"] & 0xFFFF, 0, 0, 0, 0,
        )  # fmt: skip

    def _battery(self) -> Any:
        ap = self.ap
        cell = int(ap.battery_v / 4 * 1000)
        volts = [cell] * 4 + [65535] * 6
        pct = int(max(0, min(100, (ap.battery_v - 13.2) / (16.8 - 13.2) * 100)))
        return self.mav.battery_status_encode(
            0, mv.MAV_BATTERY_FUNCTION_ALL, mv.MAV_BATTERY_TYPE_LIPO, 2500, volts,
            int(100 * 8.0 * float(self.world.state.thrust[self.i])), -1, -1, pct,
        )  # fmt: skip

    def _system_time(self) -> Any:
        return self.mav.system_time_encode(int(self._wall() * 1e6), self.time_boot_ms())

    def _attitude(self) -> Any:
        a, g = self.ap.att, self.ap.gyro
        return self.mav.attitude_encode(self.time_boot_ms(), *(float(x) for x in a),
                                        *(float(x) for x in g))  # fmt: skip

    def _attitude_q(self) -> Any:
        a, g = self.ap.att, self.ap.gyro
        q = quat_from_euler(float(a[0]), float(a[1]), float(a[2]))
        return self.mav.attitude_quaternion_encode(self.time_boot_ms(), *q,
                                                   *(float(x) for x in g))  # fmt: skip

    def _local_position(self) -> Any:
        p, v = self.ap.est.pos, self.ap.est.vel
        return self.mav.local_position_ned_encode(self.time_boot_ms(), *(float(x) for x in p),
                                                  *(float(x) for x in v))  # fmt: skip

    def _odometry(self) -> Any:
        ap = self.ap
        a = ap.att
        q = quat_from_euler(float(a[0]), float(a[1]), float(a[2]))
        vb = _ned_to_body(a, ap.est.vel)
        nan21 = [float("nan")] + [0.0] * 20
        return self.mav.odometry_encode(
            self.time_usec(), mv.MAV_FRAME_LOCAL_NED, mv.MAV_FRAME_BODY_FRD,
            *(float(x) for x in ap.est.pos), q, *(float(x) for x in vb),
            *(float(x) for x in ap.gyro), nan21, nan21, 0, mv.MAV_ESTIMATOR_TYPE_VIO, 100,
        )  # fmt: skip

    def _fresh(self, sensor: Any) -> Any:
        """The sensor's latest sample, or None when it is stale (older than its delay plus three
        periods: a dead sensor, e.g. a dropout fault, publishes nothing, as on PX4)."""
        s = sensor.latest(self.i)
        if s is None or self.world.t - s[0] > sensor.spec.delay_s + 3.0 * sensor.period + 1e-6:
            return None
        return s

    def _distance(self) -> Any:
        s = self._fresh(self.world.sensors.sonar)
        if s is None:
            return None
        r = float(s[1]["range_m"])
        cm = int(min(max(r, 0.0), 65.0) * 100)
        q = 100 if s[1].get("valid") else 0
        return self.mav.distance_sensor_encode(
            int(s[0] * 1000), 30, int(SONAR_MAX_M * 100), cm, mv.MAV_DISTANCE_SENSOR_ULTRASOUND,
            0, mv.MAV_SENSOR_ROTATION_PITCH_270, 255, 0.0, 0.0, (0, 0, 0, 0), q,
        )  # fmt: skip

    def _flow(self) -> Any:
        s = self._fresh(self.world.sensors.flow)
        if s is None:
            return None
        v = s[1]
        h = max(float(v["distance_m"]), 0.3)
        vel = np.asarray(v["vel"], dtype=float)
        # flow_x/flow_y: image flow [dpix*10] of a 16 mm / 6 µm-pixel lens at 400 Hz (PX4Flow)
        pix_per_rad = 16e-3 / 24e-6
        fx = int(max(-32768, min(32767, -vel[1] / h * pix_per_rad / 400 * 10)))
        fy = int(max(-32768, min(32767, vel[0] / h * pix_per_rad / 400 * 10)))
        return self.mav.optical_flow_encode(
            int(s[0] * 1e6), 0, fx, fy, float(vel[0]), float(vel[1]), int(v["quality"]),
            float(v["distance_m"]) if v["distance_m"] > 0.3 else -1.0,
            float(-vel[1] / h), float(vel[0] / h),
        )  # fmt: skip

    def _flow_rad(self) -> Any:
        s = self.world.sensors.flow.take_rad(self.i)
        if s is None:
            return None
        v = s[1]
        integ = np.asarray(v["integrated"], dtype=float)
        gyro = np.asarray(v["integrated_gyro"], dtype=float)
        return self.mav.optical_flow_rad_encode(
            int(s[0] * 1e6), 0, int(float(v["integration_time_s"]) * 1e6), float(integ[0]),
            float(integ[1]), float(gyro[0]), float(gyro[1]), float(gyro[2]), 2500,
            int(v["quality"]), 0, float(v["distance_m"]),
        )  # fmt: skip

    def _field(self, t_meas: float, value: float) -> Any:
        """NAMED_VALUE_FLOAT "FIELD": eq. (13) measured at t_meas [s] (module docstring)."""
        return self.mav.named_value_float_encode(
            int(t_meas * 1000) & 0xFFFFFFFF, FIELD_NAME, float(value)
        )

    def _ext_state(self) -> Any:
        return self.mav.extended_sys_state_encode(
            mv.MAV_VTOL_STATE_UNDEFINED, self.ap.landed_state()
        )

    def _home(self) -> Any:
        o = self.opts
        return self.mav.home_position_encode(
            int(o.home_lat_deg * 1e7), int(o.home_lon_deg * 1e7), int(o.home_alt_m * 1000),
            0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self.time_usec(),
        )  # fmt: skip

    def _autopilot_version(self) -> Any:
        ver = (1 << 24) | (15 << 16) | (0 << 8) | 255  # 1.15.0 release, like PX4
        uid = 0x6763730000000000 | self.opts.sysid
        return self.mav.autopilot_version_encode(
            CAPABILITIES, ver, ver, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x26AC, 0x0011, uid,
        )  # fmt: skip


def _finite(x: float) -> float:
    x = float(x)
    if not math.isfinite(x) or abs(x) > 100.0:
        raise ValueError("non-finite or absurd value")
    return x


def _param_id(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


def _ned_to_body(att: np.ndarray, v: np.ndarray) -> np.ndarray:
    from gcs.sim_vehicle.sensors import body_from_ned

    return body_from_ned(np.asarray(att, float).reshape(1, 3), np.asarray(v, float).reshape(1, 3))[
        0
    ]
