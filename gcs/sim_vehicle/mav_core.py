"""The MAVLink endpoint core of one simulated vehicle: encoder, per-peer parsers, signing
checks, counters, peers and message intervals; the services of
:class:`gcs.sim_vehicle.mavlink_vehicle.MavlinkVehicle` build on it."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from pymavlink.dialects.v20 import common as mv

from gcs.links.mav import ftp
from gcs.links.mav.peers import PeerTable
from gcs.links.signing import VehicleKey
from gcs.sim_vehicle.autopilot import SimAutopilot
from gcs.sim_vehicle.px4_params import ParamStore, default_params

if TYPE_CHECKING:
    from gcs.sim_vehicle.mav_missions import _Upload
from gcs.sim_vehicle.world import World

Addr = Any  # a socket address (host, port), or any hashable peer id for other transports
SendFn = Callable[[bytes, Addr | None], None]

# ------------------------------------------------------------------------------------ options


@dataclass
class VehicleOptions:
    """Per-vehicle options of the MAVLink board.

    home_lat_deg/home_lon_deg/home_alt_m: the home (and local origin) position reported in
    HOME_POSITION (WGS84, AMSL [m]); param_file: JSON parameter store (None = not persisted);
    signing_key: 32-byte MAVLink 2 secret (None = no signing); key_file: where a key installed
    by SETUP_SIGNING is kept (None = not kept; one found there wins); setpoint_timeout_s: offboard
    setpoint loss time (COM_OF_LOSS_T default) [s]; rates_hz: telemetry rates by message name;
    peer_timeout_s / max_peers: a telemetry peer is dropped when not heard this long (wall
    clock [s]); at most this many (:mod:`gcs.links.mav.peers`).
    """

    sysid: int
    compid: int = mv.MAV_COMP_ID_AUTOPILOT1
    home_lat_deg: float = 50.0765
    home_lon_deg: float = 14.4178
    home_alt_m: float = 250.0
    param_file: Path | None = None
    signing_key: bytes | None = None
    key_file: Path | None = None
    peer_timeout_s: float = 5.0
    max_peers: int = 8
    setpoint_timeout_s: float = 0.5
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

# ------------------------------------------------------------------------------------ endpoint


class VehicleCore:
    """The MAVLink endpoint of one simulated vehicle (the services' common state).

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
        peer_clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.world = world
        self.i = index
        self.opts = opts
        self._send_fn = send
        self.destinations: list[Addr] = list(destinations or [])
        self._wall = clock_wall or time.time
        self._peer_clock = peer_clock
        self._wall0 = self._wall() - world.t
        hover = float(world.params.hover_thrust[index])
        self.params = ParamStore(
            default_params(opts.sysid, hover, opts.setpoint_timeout_s), opts.param_file
        )
        self.ap = SimAutopilot(world, index, self.params, opts)
        if self.params.corrupt:
            self.ap.status_texts.append((3, "params: stored file corrupt, kept aside; defaults"))
        # signing timestamps follow the real clock (a peer refuses a new stream more than a
        # minute behind its own), not the simulated one, which slips under load
        self.keys = VehicleKey(opts.sysid, opts.compid, opts.signing_key, stored=opts.key_file)
        opts.signing_key = self.keys.key
        self.mav = mv.MAVLink(None, srcSystem=opts.sysid, srcComponent=opts.compid)
        self.mav.robust_parsing = True
        self.keys.signer.attach(self.mav)
        self._tx_seq: dict[Addr, int] = {}
        """The next sequence number per destination (:meth:`encode`)."""
        # telemetry peers: admitted by a valid frame, alive, bounded (gcs.links.mav.peers);
        # alive is judged on the real clock: a GCS heartbeats at 1 Hz of real time, whatever
        # the simulator's speed
        self.peer_table = PeerTable(
            self._new_parser, timeout_s=opts.peer_timeout_s, max_peers=opts.max_peers
        )
        self.peer_table.on_expire = self._forget_link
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
        """Pack and send one message to ``to`` (a list: each of them) or to every destination
        and peer, each with its own sequence number (:meth:`encode`)."""
        if self.silent:
            return
        dests = to if isinstance(to, list) else [to] if to is not None else self.targets()
        self.counters["tx_frames"] += 1
        for addr in dests:
            self._send_fn(self.encode(msg, addr), addr)

    def encode(self, msg: Any, addr: Addr) -> bytes:
        """``msg`` packed (and signed) for ``addr`` with that destination's next sequence
        number: as PX4 numbers each MAVLink instance's frames, so a peer that was sent a
        subset (its own message intervals) sees a gap only where a frame was lost."""
        seq = self._tx_seq.get(addr, 0)
        if seq == 0 and len(self._tx_seq) > 2 * len(self.destinations) + 2 * len(self.peers) + 8:
            live = set(self.destinations) | set(self.peers)
            self._tx_seq = {a: n for a, n in self._tx_seq.items() if a in live}
        self.mav.seq = seq
        buf = bytes(msg.pack(self.mav))
        self._tx_seq[addr] = (seq + 1) % 256
        return buf

    @property
    def peers(self) -> dict[Addr, float]:
        """Live telemetry peers → when last heard (wall clock [s])."""
        return self.peer_table.last_heard

    def targets(self) -> list[Addr]:
        out = list(self.destinations)
        for a in self.peer_table.last_heard:
            if a not in out:
                out.append(a)
        return out

    def _forget_link(self, addr: Addr) -> None:
        """An expired peer's per-link message intervals go with it (a configured destination
        is a link of its own, like a PX4 MAVLink instance, and keeps them)."""
        if addr in self.destinations:
            return
        self.link_intervals.pop(addr, None)
        self._link_due.pop(addr, None)

    # ---------------------------------------------------------------- receive

    def receive(self, data: bytes, addr: Addr) -> None:
        """Handle one datagram (or chunk of a byte stream) from ``addr``. Never raises."""
        if self.silent:
            return
        p = self.peer_table.parser_for(addr)
        try:
            msgs = p.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed input despite robust_parsing
            self.counters["rx_bad_frames"] += 1
            self.peer_table.replace_parser(addr)
            return
        valid = any(m.get_type() != "BAD_DATA" for m in msgs)
        self.peer_table.parsed(addr, p, valid, self._peer_clock())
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

    def _ack(self, m: Any, addr: Addr, command: int, result: int, param2: int = 0) -> None:
        self.send(
            self.mav.command_ack_encode(
                command, result, 0, param2, m.get_srcSystem(), m.get_srcComponent()
            ),
            addr,
        )

    def _on_FILE_TRANSFER_PROTOCOL(self, m: Any, addr: Addr) -> None:
        if m.target_system not in (0, self.opts.sysid):
            return
        reply = ftp.nak_reply(bytes(m.payload))
        if reply is None:
            self.counters["rx_bad_values"] += 1
            return
        self.send(
            self.mav.file_transfer_protocol_encode(0, m.get_srcSystem(), m.get_srcComponent(),
                                                   list(reply)),
            addr,
        )  # fmt: skip


def _finite(x: float) -> float:
    x = float(x)
    if not math.isfinite(x) or abs(x) > 100.0:
        raise ValueError("non-finite or absurd value")
    return x


def _ned_to_body(att: np.ndarray, v: np.ndarray) -> np.ndarray:
    from gcs.sim_vehicle.sensors import body_from_ned

    return body_from_ned(np.asarray(att, float).reshape(1, 3), np.asarray(v, float).reshape(1, 3))[
        0
    ]
