"""Host-side MAVLink 2 helpers (pymavlink): connections by URL, signing, parameter decoding,
and :class:`MavlinkBoard`, the :class:`gcs.types.FlightBoard` of a MAVLink autopilot driven by
SET_ATTITUDE_TARGET (what the onboard loop uses on a PX4-class board).

URLs are pymavlink connection strings (docs/ARCHITECTURE.md): ``udpin:0.0.0.0:14540``,
``udpout:127.0.0.1:14580``, ``tcp:host:port``, ``/dev/ttyUSB0`` (with ``baud``).

Parameter values: integer parameters travel bytewise (PX4, advertised by
``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE`` in AUTOPILOT_VERSION) or C-cast (ArduPilot);
:func:`param_value` and :func:`param_encode` use the one codec, :mod:`gcs.links.mav.params`;
:func:`autopilot_bytewise` asks the vehicle which it uses.
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
import time
from collections.abc import Callable
from typing import Any

from gcs.clock import Clock, WallClock
from gcs.errors import LinkError
from gcs.geometry import quat_from_euler
from gcs.links.mav import params as mp
from gcs.links.signing import Signer
from gcs.types import AttitudeSetpoint, BoardTelemetry

BOARD_READS = ("ATTITUDE", "DISTANCE_SENSOR", "SYS_STATUS", "HEARTBEAT")
"""The telemetry :class:`MavlinkBoard` itself reads (besides its listeners' messages)."""
AUTOPILOT_STREAMS = (
    "ATTITUDE_QUATERNION",
    "LOCAL_POSITION_NED",
    "ODOMETRY",
    "OPTICAL_FLOW_RAD",
    "BATTERY_STATUS",
    "SYSTEM_TIME",
    "EXTENDED_SYS_STATE",
    "HOME_POSITION",
    "MISSION_CURRENT",
)
"""Streams a PX4-class autopilot (and ``gcs sim``) sends by default that a companion computer
driving attitude setpoints may not need: :meth:`MavlinkBoard.stop_unread_streams` turns off
those that neither the board nor a listener reads."""


def _mavutil():
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    return mavutil


def dialect():
    """The pymavlink MAVLink 2 ``common`` dialect module."""
    from pymavlink.dialects.v20 import common

    return common


def connect(
    url: str,
    *,
    baud: int = 57600,
    source_system: int = 255,
    source_component: int = 190,
    signing_key: bytes | None = None,
    link_id: int = 0,
) -> Any:
    """Open a pymavlink connection (MAVLink 2, common dialect); sign it with ``signing_key``.

    Raises LinkError naming the URL when it cannot be opened.
    """
    mavutil = _mavutil()
    try:
        conn = mavutil.mavlink_connection(
            url,
            baud=baud,
            source_system=source_system,
            source_component=source_component,
            dialect="common",
            autoreconnect=False,
        )
    except Exception as e:  # pymavlink raises assorted errors (OSError, SerialException, …)
        raise LinkError(f"{url}: cannot open MAVLink connection: {e}") from None
    if signing_key is not None:
        setup_signing(conn, signing_key, link_id=link_id)
    return conn


def setup_signing(conn: Any, key: bytes | None, *, link_id: int = 0) -> Signer:
    """Sign ``conn``'s outgoing frames with ``key`` and refuse incoming ones that are unsigned
    (RADIO_STATUS excepted), badly signed or replayed (:class:`gcs.links.signing.Signer`);
    a refused frame reads as BAD_DATA.  Returns the signer (``set_key`` changes the key)."""
    if key is not None and len(key) != 32:
        raise LinkError(f"signing key must be 32 bytes, got {len(key)}")
    conn.mav.robust_parsing = True  # a refused frame is BAD_DATA, not an exception
    return Signer(key, link_id=link_id).attach(conn.mav).signing


def wait_heartbeat(conn: Any, timeout_s: float = 5.0, sysid: int | None = None) -> Any:
    """The first HEARTBEAT (from ``sysid`` if given) within ``timeout_s`` wall seconds."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        m = conn.recv_match(
            type="HEARTBEAT", blocking=True, timeout=max(0.01, end - time.monotonic())
        )
        if m is not None and (sysid is None or m.get_srcSystem() == sysid):
            return m
    raise LinkError(
        f"no HEARTBEAT within {timeout_s:g} s" + (f" from system {sysid}" if sysid else "")
    )


def param_value(msg: Any, bytewise: bool) -> float | int:
    """Decode a PARAM_VALUE's value (int types per ``bytewise``; :mod:`gcs.links.mav.params`)."""
    return mp.decode_message(msg, "bytewise" if bytewise else "cast")


def param_encode(value: float | int, param_type: int, bytewise: bool) -> float:
    """The float to put into PARAM_SET.param_value (:func:`gcs.links.mav.params.encode_param`)."""
    return mp.encode_param(value, param_type, "bytewise" if bytewise else "cast")


def autopilot_bytewise(conn: Any, target_system: int, timeout_s: float = 3.0) -> bool:
    """Ask for AUTOPILOT_VERSION; True if it advertises bytewise parameter encoding."""
    mv = dialect()
    conn.mav.command_long_send(
        target_system, 1, mv.MAV_CMD_REQUEST_MESSAGE, 0,
        mv.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0,
    )  # fmt: skip
    m = conn.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=timeout_s)
    if m is None:
        raise LinkError(f"system {target_system}: no AUTOPILOT_VERSION within {timeout_s:g} s")
    return bool(m.capabilities & mv.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)


class MavlinkBoard:
    """A MAVLink autopilot as a :class:`gcs.types.FlightBoard`.

    Each setpoint becomes SET_ATTITUDE_TARGET: roll/pitch in the quaternion (yaw = the board's
    current yaw, so the attitude part does not command a heading), the yaw *rate* in
    ``body_yaw_rate``, thrust 0..1; type_mask ignores the roll and pitch rates.  The last
    setpoint is re-sent when none was sent for a ``1 / keepalive_hz`` period (PX4 leaves
    OFFBOARD after 0.5 s without one), so the stream never drops below ``keepalive_hz`` and a
    loop that sends faster (the onboard loop at the camera rate) is not doubled by re-sends.
    A reader thread keeps the latest ATTITUDE / DISTANCE_SENSOR / SYS_STATUS / HEARTBEAT;
    :meth:`add_listener` hands other messages of the autopilot (e.g. the PX4Flow's forwarded
    OPTICAL_FLOW) to a callback; ``record`` gets every frame received, as it arrived, and
    ``record_sent`` every frame sent, as this link's one encoder packed it (the link's tlog; sends
    are serialized, so frames reach it in sequence-number order).  :meth:`start_offboard` is the
    acknowledged start of a companion computer (level setpoints streaming, OFFBOARD, arm).  With ``heartbeat_hz`` the
    board also sends HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER) as ``source_component``.
    ``telemetry().time_s`` is the receive time of the last ATTITUDE (else of the last message).
    """

    def __init__(
        self,
        url_or_conn: str | Any,
        target_system: int = 1,
        target_component: int = 1,
        *,
        clock: Clock | None = None,
        keepalive_hz: float = 20.0,
        silent_timeout_s: float = 0.5,
        signing_key: bytes | None = None,
        source_system: int = 255,
        source_component: int = 190,
        heartbeat_hz: float = 0.0,
        record: Callable[[bytes], None] | None = None,
        record_sent: Callable[[bytes], None] | None = None,
    ) -> None:
        self.conn = (
            connect(
                url_or_conn,
                signing_key=signing_key,
                source_system=source_system,
                source_component=source_component,
            )
            if isinstance(url_or_conn, str)
            else url_or_conn
        )
        self.url = url_or_conn if isinstance(url_or_conn, str) else "MAVLink connection"
        self.heartbeat_s = 1.0 / heartbeat_hz if heartbeat_hz > 0 else 0.0
        self._listeners: dict[str, list[Callable[[Any], None]]] = {}
        self.record = record
        self.record_sent = record_sent
        self._tx_lock = threading.Lock()  # the keepalive thread and the caller both send
        if record_sent is not None:
            self.conn.mav.set_send_callback(self._on_sent)
        self._att_t: float | None = None
        self.sent = 0
        self.mv = dialect()
        self.target = (target_system, target_component)
        self.clock = clock or WallClock()
        self.keepalive_s = 1.0 / keepalive_hz
        self.silent_timeout_s = silent_timeout_s
        self._lock = threading.Lock()
        self._ack_cond = threading.Condition(self._lock)
        self._acks: dict[int, int] = {}
        self._sp: AttitudeSetpoint | None = None
        self._sent_at = -math.inf  # time.monotonic() of the last setpoint sent
        self._fields: dict[str, Any] = {}
        self._last_rx: float | None = None
        self._yaw = 0.0
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read_loop, daemon=True, name="mavboard-rx")
        self._writer = threading.Thread(target=self._keepalive, daemon=True, name="mavboard-tx")
        self._reader.start()
        self._writer.start()

    def _read_loop(self) -> None:
        while not self._stop.is_set():
            try:
                m = self.conn.recv_match(blocking=True, timeout=0.1)
            except Exception:
                continue
            if m is None or m.get_type() == "BAD_DATA":
                continue
            if self.record is not None:
                self.record(m.get_msgbuf())
            if m.get_srcSystem() != self.target[0]:
                continue
            t = m.get_type()
            with self._lock:
                self._last_rx = self.clock.now()
                if t == "ATTITUDE":
                    self._att_t = self._last_rx
                    self._fields.update(roll=m.roll, pitch=m.pitch, yaw=m.yaw)
                    self._yaw = m.yaw
                elif t == "DISTANCE_SENSOR":
                    self._fields["altitude_m"] = m.current_distance / 100.0
                elif t == "SYS_STATUS" and m.voltage_battery != 65535:
                    self._fields["battery_v"] = m.voltage_battery / 1000.0
                elif t == "COMMAND_ACK":
                    self._acks[m.command] = int(m.result)
                    self._ack_cond.notify_all()
                elif t == "HEARTBEAT":
                    self._fields["armed"] = bool(m.base_mode & self.mv.MAV_MODE_FLAG_SAFETY_ARMED)
                    self._fields["custom_mode"] = float(m.custom_mode)
            for fn in self._listeners.get(t, ()):
                fn(m)

    def _on_sent(self, msg: Any) -> None:
        """pymavlink's send callback (under ``_tx_lock``): the frame as packed and written."""
        if self.record_sent is not None:
            self.record_sent(bytes(msg.get_msgbuf()))

    def set_signing_key(self, key: bytes | None) -> None:
        """Sign with, and require, ``key`` from now on (None: unsigned) — the vehicle's key
        changed (SETUP_SIGNING)."""
        signing = self.conn.mav.signing
        if isinstance(signing, Signer):
            signing.set_key(key)
        elif key is not None:
            setup_signing(self.conn, key)

    def add_listener(self, msg_type: str, fn: Callable[[Any], None]) -> None:
        """Call ``fn(msg)`` (reader thread) for each ``msg_type`` message of the autopilot."""
        self._listeners.setdefault(msg_type, []).append(fn)

    def _keepalive(self) -> None:
        next_hb = 0.0
        wait = self.keepalive_s
        while not self._stop.wait(wait):
            with self._lock:
                sp = self._sp
            resend, wait = self._keepalive_due(time.monotonic())
            if sp is not None and resend:
                with contextlib.suppress(LinkError):
                    self._send(sp)
            if self.heartbeat_s and time.monotonic() >= next_hb:
                next_hb = time.monotonic() + self.heartbeat_s
                with contextlib.suppress(OSError), self._tx_lock:
                    self.conn.mav.heartbeat_send(
                        self.mv.MAV_TYPE_ONBOARD_CONTROLLER, self.mv.MAV_AUTOPILOT_INVALID, 0, 0, 0
                    )

    def _keepalive_due(self, now: float) -> tuple[bool, float]:
        """(re-send the last setpoint now?, seconds until the keepalive thread looks again):
        only when nothing was sent for a keepalive period (2 % slack for a late wake-up);
        else when that period will have passed since the last send."""
        since = now - self._sent_at
        if since >= 0.98 * self.keepalive_s:
            return True, self.keepalive_s
        return False, self.keepalive_s - since

    def _send(self, sp: AttitudeSetpoint) -> None:
        with self._lock:
            yaw = self._yaw
        q = quat_from_euler(sp.roll_rad, sp.pitch_rad, yaw)
        mask = (
            self.mv.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
            | self.mv.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
        )
        try:
            with self._tx_lock:
                self.conn.mav.set_attitude_target_send(
                    int(self.clock.now() * 1000) & 0xFFFFFFFF, *self.target, mask, q,
                    0.0, 0.0, float(sp.yaw_rate_rad_s), float(min(max(sp.thrust, 0.0), 1.0)),
                )  # fmt: skip
            self.sent += 1
            self._sent_at = time.monotonic()
        except OSError as e:
            raise LinkError(f"MAVLink board {self.target[0]}: send failed: {e}") from None

    def send_setpoint(self, sp: AttitudeSetpoint) -> None:
        vals = (sp.roll_rad, sp.pitch_rad, sp.yaw_rate_rad_s, sp.thrust)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"non-finite setpoint {sp}")
        with self._lock:
            self._sp = sp
        self._send(sp)

    def telemetry(self) -> BoardTelemetry | None:
        with self._lock:
            if self._last_rx is None:
                return None
            f = dict(self._fields)
            t = self._att_t if self._att_t is not None else self._last_rx
        return BoardTelemetry(
            time_s=t,
            roll_rad=f.get("roll"),
            pitch_rad=f.get("pitch"),
            yaw_rad=f.get("yaw"),
            altitude_m=f.get("altitude_m"),
            battery_v=f.get("battery_v"),
            armed=f.get("armed"),
            extra={"custom_mode": f["custom_mode"]} if "custom_mode" in f else {},
        )

    def is_alive(self) -> bool:
        with self._lock:
            last = self._last_rx
        return last is not None and self.clock.now() - last <= self.silent_timeout_s

    def command(self, command: int, *params: float, timeout_s: float = 2.0) -> int:
        """COMMAND_LONG and wait (wall time) for its COMMAND_ACK; returns the MAV_RESULT."""
        p = [*params, *([0.0] * (7 - len(params)))][:7]
        with self._lock:
            self._acks.pop(command, None)
        with self._tx_lock:
            self.conn.mav.command_long_send(*self.target, command, 0, *p)
        end = time.monotonic() + timeout_s
        with self._ack_cond:
            while command not in self._acks:
                left = end - time.monotonic()
                if left <= 0:
                    break
                self._ack_cond.wait(left)
            if command in self._acks:
                return self._acks.pop(command)
        raise LinkError(f"system {self.target[0]}: no COMMAND_ACK for command {command}")

    def stop_unread_streams(
        self, candidates: tuple[str, ...] = AUTOPILOT_STREAMS, timeout_s: float = 0.5
    ) -> dict[str, int | None]:
        """Turn off, on this link only, the autopilot's streams that nothing here reads
        (MAV_CMD_SET_MESSAGE_INTERVAL, interval -1: standard MAVLink; PX4 and ``gcs sim`` keep
        a stream set per link, so the ground station's telemetry is not touched).  Returns
        the MAV_RESULT per message (None: no answer — the rest is then not tried); a refusal
        is not an error (the messages keep coming and are ignored, as before)."""
        used = set(BOARD_READS) | set(self._listeners)
        out: dict[str, int | None] = {}
        for name in candidates:
            if name in used:
                continue
            msgid = getattr(self.mv, f"MAVLINK_MSG_ID_{name}", None)
            if msgid is None:
                continue
            try:
                out[name] = self.command(
                    self.mv.MAV_CMD_SET_MESSAGE_INTERVAL, float(msgid), -1.0, timeout_s=timeout_s
                )
            except LinkError:
                out[name] = None
                break
        return out

    def wait_alive(self, timeout_s: float = 5.0) -> None:
        """Wait (wall time) until the autopilot has been heard; LinkError naming the URL."""
        end = time.monotonic() + timeout_s
        while not self.is_alive():
            if time.monotonic() > end:
                raise LinkError(
                    f"{self.url}: no MAVLink from system {self.target[0]} in {timeout_s:g} s"
                )
            time.sleep(0.02)

    def start_offboard(self, timeout_s: float = 5.0, custom_main_mode: int = 6) -> None:
        """Companion-computer start: wait for the autopilot, stream a level zero-thrust
        setpoint, switch to OFFBOARD (MAV_CMD_DO_SET_MODE, PX4 custom main mode 6) and arm
        (MAV_CMD_COMPONENT_ARM_DISARM); each must be acknowledged ACCEPTED, else LinkError."""
        self.wait_alive(timeout_s)
        self.send_setpoint(AttitudeSetpoint(0.0, 0.0, 0.0, 0.0))
        time.sleep(2 * self.keepalive_s)
        mv = self.mv
        steps = [
            ("OFFBOARD", mv.MAV_CMD_DO_SET_MODE, mv.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
            ("arm", mv.MAV_CMD_COMPONENT_ARM_DISARM, 1),
        ]
        for name, cmd, p1 in steps:
            p2 = custom_main_mode if cmd == mv.MAV_CMD_DO_SET_MODE else 0
            res = self.command(cmd, p1, p2, timeout_s=timeout_s)
            if res != mv.MAV_RESULT_ACCEPTED:
                who = f"{self.url}: system {self.target[0]}"
                raise LinkError(f"{who} refused {name} (MAV_RESULT {res})")

    def disarm(self, timeout_s: float = 1.0) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM 0 (an autopilot refuses it in the air); returns the
        MAV_RESULT, LinkError when no COMMAND_ACK comes within ``timeout_s``."""
        return self.command(self.mv.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, timeout_s=timeout_s)

    def close(self) -> None:
        self._stop.set()
        for th in (self._writer, self._reader):
            if th.is_alive() and th is not threading.current_thread():
                th.join(1.0)
        with contextlib.suppress(Exception):
            self.conn.close()
