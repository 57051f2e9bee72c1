"""Commands and offboard set-points of the simulated autopilot: COMMAND_LONG / COMMAND_INT
(each answered with a COMMAND_ACK; unsupported ones MAV_RESULT_UNSUPPORTED),
SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED, message intervals per link."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mv

from gcs.geometry import euler_from_quat, wrap_angle
from gcs.sim_vehicle.autopilot import AUTO_LOITER, AUTO_MISSION, AUTO_RTL, PX4_AUTO
from gcs.sim_vehicle.mav_core import Addr, VehicleCore, _finite


class CommandService(VehicleCore):
    """Commands of :class:`gcs.sim_vehicle.mavlink_vehicle.MavlinkVehicle`."""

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
                after = lambda: self._produce(msgid, addr)  # noqa: E731
            elif msgid == R.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
                result = R.MAV_RESULT_ACCEPTED
                mid = int(p[1]) if math.isfinite(p[1]) else 0
                after = lambda: self._send_interval(mid, addr)  # noqa: E731
            else:
                result = R.MAV_RESULT_UNSUPPORTED
        elif cmd == R.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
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
        if addr not in self.peer_table and addr not in self.destinations:
            return mv.MAV_RESULT_TEMPORARILY_REJECTED  # no room for another peer's link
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
