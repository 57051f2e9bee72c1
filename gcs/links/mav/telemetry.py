"""Telemetry as a ground station keeps it: one :class:`VehicleState` per vehicle.

:func:`update_state` folds one received message into a vehicle's state (SI units, angles in
rad, NED frame); :class:`StreamStats` counts loss from the MAVLink sequence numbers of one
(system, component) stream; :func:`mode_name` names a HEARTBEAT's flight mode.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

from gcs.links.mav.dialect import mavlink

STALE_AFTER_S = 3.0
"""A vehicle not heard for this long is shown as stale (MAVSDK: 2–3 s)."""
UNKNOWN_TARGET_NUM = 255
"""LANDING_TARGET.target_num the onboard process sends when a pattern's ID was not read."""


def mode_name(hb: Any) -> str:
    """A readable flight mode from a HEARTBEAT (PX4 and ArduPilot names through pymavlink)."""
    try:
        if hb.autopilot == mavlink.MAV_AUTOPILOT_PX4:
            from pymavlink import mavutil

            return mavutil.interpret_px4_mode(hb.base_mode, hb.custom_mode)
        if hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
            from pymavlink import mavutil

            return mavutil.mode_string_v10(hb)
    except Exception:  # unknown mode numbers: fall through
        pass
    if hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return f"custom {hb.custom_mode}"
    for flag, name in (
        (mavlink.MAV_MODE_FLAG_AUTO_ENABLED, "AUTO"),
        (mavlink.MAV_MODE_FLAG_GUIDED_ENABLED, "GUIDED"),
        (mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED, "STABILIZE"),
        (mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED, "MANUAL"),
    ):
        if hb.base_mode & flag:
            return name
    return "—"


@dataclass
class StreamStats:
    """Loss from MAVLink sequence numbers of one (sysid, compid) stream."""

    received: int = 0
    lost: int = 0
    last_seq: int | None = None

    def update(self, seq: int) -> None:
        if self.last_seq is not None:
            gap = (seq - self.last_seq - 1) & 0xFF
            if gap < 128:  # larger gaps are restarts/reordering, not loss
                self.lost += gap
        self.last_seq = seq
        self.received += 1

    @property
    def loss_pct(self) -> float:
        n = self.received + self.lost
        return 100.0 * self.lost / n if n else 0.0


@dataclass
class VehicleState:
    """What the station knows about one vehicle (SI units; angles in rad, NED frame)."""

    sysid: int
    link: str = ""
    address: str = ""
    components: dict[int, int] = field(default_factory=dict)
    """compid → MAV_TYPE from its heartbeats."""
    autopilot: int | None = None
    vehicle_type: int | None = None
    mode: str = "—"
    armed: bool | None = None
    system_status: int | None = None
    battery_v: float | None = None
    battery_pct: float | None = None
    roll_rad: float | None = None
    pitch_rad: float | None = None
    yaw_rad: float | None = None
    altitude_m: float | None = None
    position_ned_m: tuple[float, float, float] | None = None
    home_alt_amsl_m: float | None = None
    """Home altitude above mean sea level from HOME_POSITION [m]."""
    flow_quality: int | None = None
    detections_per_s: float = 0.0
    neighbours: tuple[int, ...] = ()
    """Pattern IDs the vehicle's camera saw in the last 2 s (LANDING_TARGET.target_num).

    ``target_num`` 255 (:data:`UNKNOWN_TARGET_NUM`) means the onboard process saw a pattern but
    could not read its ID: such detections count in ``detections_per_s`` and in
    ``unread_ids``, never as a neighbour ID."""
    unread_ids: int = 0
    """Detections in the last 2 s whose pattern ID could not be read (target_num 255)."""
    neighbour_distance_m: dict[int, float] = field(default_factory=dict)
    link_loss_pct: float = 0.0
    latency_s: float | None = None
    """Round trip of TIMESYNC (or of the last command when no TIMESYNC answer) [s]."""
    first_heard: float | None = None
    last_heard: float | None = None
    last_heartbeat: float | None = None
    messages: int = 0
    signed: bool = False
    """A key is configured for this vehicle (its traffic must be signed)."""
    rejected_unsigned: int = 0
    status_text: str = ""

    def age_s(self, now: float | None = None) -> float | None:
        if self.last_heard is None:
            return None
        return (time.monotonic() if now is None else now) - self.last_heard

    def is_stale(self, now: float | None = None, after_s: float = STALE_AFTER_S) -> bool:
        age = self.age_s(now)
        return age is None or age > after_s

    def as_dict(self, now: float | None = None) -> dict[str, Any]:
        now = time.monotonic() if now is None else now
        age = self.age_s(now)
        return {
            "sysid": self.sysid,
            "link": self.link,
            "address": self.address,
            "components": sorted(self.components),
            "autopilot": self.autopilot,
            "type": self.vehicle_type,
            "mode": self.mode,
            "armed": self.armed,
            "battery_v": self.battery_v,
            "battery_pct": self.battery_pct,
            "roll_deg": None if self.roll_rad is None else math.degrees(self.roll_rad),
            "pitch_deg": None if self.pitch_rad is None else math.degrees(self.pitch_rad),
            "yaw_deg": None if self.yaw_rad is None else math.degrees(self.yaw_rad),
            "altitude_m": self.altitude_m,
            "flow_quality": self.flow_quality,
            "detections_per_s": self.detections_per_s,
            "neighbours": list(self.neighbours),
            "unread_ids": self.unread_ids,
            "link_loss_pct": self.link_loss_pct,
            "latency_ms": None if self.latency_s is None else 1000 * self.latency_s,
            "last_heard_s_ago": age,
            "stale": self.is_stale(now),
            "signed": self.signed,
            "rejected_unsigned": self.rejected_unsigned,
        }


def update_state(st: VehicleState, msg: Any, mtype: str, comp: int) -> None:
    """Fold one telemetry message from component ``comp`` into ``st``."""
    if mtype == "HEARTBEAT":
        st.components[comp] = msg.type
        if msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID or comp == 1:
            st.autopilot = msg.autopilot
            st.vehicle_type = msg.type
            st.mode = mode_name(msg)
            st.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            st.system_status = msg.system_status
    elif mtype == "SYS_STATUS":
        if msg.voltage_battery != 65535:
            st.battery_v = msg.voltage_battery / 1000.0
        if msg.battery_remaining >= 0:
            st.battery_pct = float(msg.battery_remaining)
    elif mtype == "BATTERY_STATUS":
        if msg.battery_remaining >= 0:
            st.battery_pct = float(msg.battery_remaining)
        cells = [c for c in msg.voltages if c != 65535]
        if cells and st.battery_v is None:
            st.battery_v = sum(cells) / 1000.0
    elif mtype == "ATTITUDE":
        st.roll_rad, st.pitch_rad, st.yaw_rad = msg.roll, msg.pitch, msg.yaw
    elif mtype == "LOCAL_POSITION_NED" and (comp == 1 or 1 not in st.components):
        st.position_ned_m = (msg.x, msg.y, msg.z)
        st.altitude_m = -msg.z
    elif mtype == "DISTANCE_SENSOR":
        if st.position_ned_m is None and msg.current_distance > 0:
            st.altitude_m = msg.current_distance / 100.0
    elif mtype == "GLOBAL_POSITION_INT":
        if st.position_ned_m is None:
            st.altitude_m = msg.relative_alt / 1000.0
    elif mtype in ("OPTICAL_FLOW", "OPTICAL_FLOW_RAD"):
        st.flow_quality = int(msg.quality)
    elif mtype == "HOME_POSITION":
        st.home_alt_amsl_m = msg.altitude / 1000.0
    elif mtype == "STATUSTEXT":
        text = msg.text
        st.status_text = text.decode("utf-8", "replace") if isinstance(text, bytes) else text


def refresh_detections(
    st: VehicleState, detections: Any, now: float, window_s: float = 2.0
) -> None:
    """Detections per second, neighbour IDs and distances over the last ``window_s`` [s]
    from ``detections`` (a deque of (time, target_num, distance) of LANDING_TARGET)."""
    d = detections
    while d and d[0][0] < now - window_s:
        d.popleft()
    span = min(window_s, now - (st.first_heard or now)) or window_s
    st.detections_per_s = len(d) / max(span, 0.5) if d else 0.0
    known = [(i, dist) for _, i, dist in d if i != UNKNOWN_TARGET_NUM]
    st.neighbours = tuple(sorted({i for i, _ in known}))
    st.neighbour_distance_m = dict(known)
    st.unread_ids = len(d) - len(known)
