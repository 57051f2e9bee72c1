"""The flight logic of a simulated PX4-like autopilot (:class:`SimAutopilot`).

PX4 main/sub modes (HOLD, TAKEOFF, LAND, RTL, MISSION, OFFBOARD; the manual modes hold position
since the simulator has no RC), a cascaded position controller that turns position/velocity
targets into attitude and thrust setpoints for the world, the board's own estimate
(:class:`~gcs.sim_vehicle.sensors.FlowOdometry`: integrated PX4Flow, so it drifts), mission
execution, auto-disarm, and the setpoint-loss failsafe (no offboard setpoint for
``COM_OF_LOSS_T`` → hover for ``SIM_FS_HOVER_T`` → land).  Its MAVLink endpoint is
:class:`gcs.sim_vehicle.mavlink_vehicle.MavlinkVehicle`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import common as mv

from gcs.geometry import wrap_angle
from gcs.sim_vehicle.sensors import SONAR_MAX_M, FlowOdometry
from gcs.sim_vehicle.world import World

if TYPE_CHECKING:
    from gcs.sim_vehicle.mavlink_vehicle import VehicleOptions
    from gcs.sim_vehicle.px4_params import ParamStore

EARTH_R = 6378137.0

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
