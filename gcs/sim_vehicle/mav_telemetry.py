"""Telemetry of the simulated autopilot: the message producers (HEARTBEAT, SYS_STATUS, …,
AUTOPILOT_VERSION), the field sensor's NAMED_VALUE_FLOAT, and the per-tick scheduler."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mv

from gcs.geometry import quat_from_euler
from gcs.sim_vehicle.autopilot import PX4_AUTO, PX4_OFFBOARD, px4_custom_mode
from gcs.sim_vehicle.mav_core import (
    CAPABILITIES,
    FIELD_NAME,
    SENSORS,
    Addr,
    VehicleCore,
    _ned_to_body,
)
from gcs.sim_vehicle.sensors import SONAR_MAX_M


class TelemetryService(VehicleCore):
    """Telemetry of :class:`gcs.sim_vehicle.mavlink_vehicle.MavlinkVehicle`."""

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
        self.peer_table.expire(self._peer_clock())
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
