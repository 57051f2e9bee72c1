"""MAVLink link to the ground: the onboard process as a companion computer.

The process is component ``MAV_COMP_ID_ONBOARD_COMPUTER`` (191) of its vehicle's system id and
speaks MAVLink 2 through pymavlink on ``VehicleConfig.ground.url``.  It sends:

* HEARTBEAT 1 Hz (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID; ``custom_mode`` = index of
  the failsafe mode in :class:`gcs.onboard.failsafe.Mode`, system status ACTIVE / CRITICAL);
* LANDING_TARGET for each detection used (target_num = pattern ID, MAV_FRAME_BODY_FRD,
  ``x, y, z`` = pattern centre in body FRD [m], ``position_valid`` = 1, ``angle_x/y`` =
  image-plane angles [rad], ``distance`` [m]);
* LOCAL_POSITION_NED 10 Hz: the odometry estimate (frame O) [m, m/s];
* NAMED_VALUE_FLOAT 10 Hz: ``REL_N``, ``REL_E``, ``REL_D`` (target pattern relative position,
  frame O [m]), ``ERR_X/Y/Z`` (control error, frame I [m]), ``THRUST`` (setpoint 0..1);
* STATUSTEXT for every failsafe transition and ground-link event (with its reason).

The link is a :class:`gcs.links.mav.endpoint.ComponentEndpoint` (one encoder, so sequence
numbers are real).  It accepts (to its system id, component 191 or 0): PARAM_REQUEST_LIST / PARAM_REQUEST_READ /
PARAM_SET of the FOLL_* parameters, COMMAND_LONG MAV_CMD_DO_FOLLOW (32) and MAV_CMD_NAV_LAND
(21) (answered with COMMAND_ACK; others MAV_RESULT_UNSUPPORTED), SET_POSITION_TARGET_LOCAL_NED
(position and/or ``yaw`` honouring the type_mask's YAW_IGNORE bit; see
:mod:`gcs.onboard.targets`).  A HEARTBEAT from a ground station (MAV_TYPE_GCS) keeps the
ground link alive.  Every packet sent or received is also written to the run's .tlog.

Signing (``keys``, a :class:`gcs.links.signing.VehicleKey` for component 191): with a key,
everything sent is signed and every received frame must be signed with it — unsigned
(RADIO_STATUS excepted), badly signed and replayed frames are dropped before they are handled
(counted in ``keys.signer.rejected``), so unsigned PARAM_SET / DO_FOLLOW / NAV_LAND do nothing.
SETUP_SIGNING to this system and component 191 (or 0) installs a key (unsigned only while the
process has none; zeros switch signing off), kept across restarts by the VehicleKey, and
``on_key(key)`` passes it on (the process gives it to its MAVLink board).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from gcs.clock import Clock
from gcs.errors import LinkError
from gcs.links.mav.endpoint import ComponentEndpoint
from gcs.links.signing import VehicleKey
from gcs.onboard.failsafe import Mode
from gcs.onboard.logs import TlogWriter
from gcs.onboard.targets import FOLLOW_PARAMS, MAV_CMD_DO_FOLLOW, TargetManager

log = logging.getLogger(__name__)

COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
MAV_CMD_NAV_LAND = 21
YAW_IGNORE = 1024  # POSITION_TARGET_TYPEMASK_YAW_IGNORE
MODES = list(Mode)


class GroundRelay:
    """Ground link + .tlog (module docstring).  ``url`` "" or "none": log only."""

    def __init__(
        self,
        url: str,
        sysid: int,
        clock: Clock,
        tlog: TlogWriter | None,
        targets: TargetManager,
        *,
        lost_after_s: float = 3.0,
        status_hz: float = 10.0,
        params: Any = None,
        keys: VehicleKey | None = None,
        on_key: Callable[[bytes | None], None] | None = None,
    ) -> None:
        self.m = mavlink
        self.sysid = sysid
        self.clock = clock
        self.tlog = tlog
        self.targets = targets
        self.params = params  # gcs.onboard.params.OnboardParams: every component-191 parameter
        self.lost_after_s = lost_after_s
        self.status_period = 1.0 / status_hz
        self.url = url
        self.keys = keys
        self.on_key = on_key
        try:
            self.endpoint = ComponentEndpoint(url, sysid, COMPID)
        except LinkError as e:
            raise LinkError(f"ground link {e}") from None
        self._mav = self.endpoint.mav
        if keys is not None:
            self.endpoint.sign_with(keys.signer)
        self._last_gcs: float | None = None
        self._next_hb = 0.0
        self._next_status = 0.0
        self.land_requested = False
        self.sent = 0
        self.received = 0

    # ------------------------------------------------------------------ sending
    def send(self, msg: Any) -> None:
        buf = self.endpoint.send(msg)  # a ground station not there yet is not fatal
        if self.tlog is not None:
            self.tlog.write_packet(buf)
        self.sent += 1

    def heartbeat(self, mode: Mode) -> None:
        t = self.clock.now()
        if t < self._next_hb:
            return
        self._next_hb = t + 1.0
        m = self.m
        status = m.MAV_STATE_CRITICAL if mode in (Mode.LAND, Mode.STOPPED) else m.MAV_STATE_ACTIVE
        self.send(
            m.MAVLink_heartbeat_message(
                m.MAV_TYPE_ONBOARD_CONTROLLER,
                m.MAV_AUTOPILOT_INVALID,
                0,
                MODES.index(mode),
                status,
                3,
            )
        )

    def statustext(self, text: str, severity: int | None = None) -> None:
        m = self.m
        sev = m.MAV_SEVERITY_WARNING if severity is None else severity
        self.send(m.MAVLink_statustext_message(sev, text[:50].encode()))

    def landing_target(self, t: float, pid: int | None, pos_body: Any, distance: float) -> None:
        x, y, z = (float(v) for v in pos_body)
        ang_x = math.atan2(y, x) if x > 0 else 0.0
        ang_y = math.atan2(z, x) if x > 0 else 0.0
        msg = self.m.MAVLink_landing_target_message(
            int(t * 1e6),
            int(pid if pid is not None else 255) & 0xFF,
            self.m.MAV_FRAME_BODY_FRD,
            ang_x,
            ang_y,
            float(distance),
            0.0,
            0.0,
            x,
            y,
            z,
            [1.0, 0.0, 0.0, 0.0],
            self.m.LANDING_TARGET_TYPE_VISION_FIDUCIAL,
            1,
        )
        self.send(msg)

    def status(self, t: float, est: Any, err_I: Any, thrust: float) -> None:
        if t < self._next_status:
            return
        self._next_status = t + self.status_period
        ms = int(t * 1000) & 0xFFFFFFFF
        p, v = est.pos_m, est.vel_m_s
        self.send(
            self.m.MAVLink_local_position_ned_message(
                ms, float(p[0]), float(p[1]), float(p[2]), float(v[0]), float(v[1]), float(v[2])
            )
        )
        vals = {
            "REL_N": est.rel_m[0],
            "REL_E": est.rel_m[1],
            "REL_D": est.rel_m[2],
            "ERR_X": err_I[0],
            "ERR_Y": err_I[1],
            "ERR_Z": err_I[2],
            "THRUST": thrust,
        }
        for name, val in vals.items():
            self.send(self.m.MAVLink_named_value_float_message(ms, name.encode(), float(val)))

    # ------------------------------------------------------------------ receiving
    def ground_alive(self) -> bool | None:
        """None until a ground station was heard; then whether it was heard recently."""
        if self._last_gcs is None:
            return None
        return self.clock.now() - self._last_gcs <= self.lost_after_s

    def poll(self) -> None:
        for msg in self.endpoint.poll():
            self.received += 1
            if self.tlog is not None:
                self.tlog.write_packet(msg.get_msgbuf())
            self.handle(msg)

    def _for_me(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", self.sysid)
        tc = getattr(msg, "target_component", COMPID)
        return ts in (0, self.sysid) and tc in (0, COMPID)

    def _param_value(self, name: str) -> None:
        names = list(FOLLOW_PARAMS)
        self.send(
            self.m.MAVLink_param_value_message(
                name.encode(),
                float(self.targets.params[name]),
                self.m.MAV_PARAM_TYPE_REAL32,
                len(names),
                names.index(name),
            )
        )

    def handle(self, msg: Any) -> None:
        """Act on one message from the ground (module docstring)."""
        m = self.m
        kind = msg.get_type()
        if kind == "SETUP_SIGNING":
            if self.keys is not None and self.keys.handle_setup(msg):
                log.info("signing key %s", "installed" if self.keys.key else "removed")
                if self.on_key is not None:
                    self.on_key(self.keys.key)
            return
        if kind == "HEARTBEAT":
            if msg.type == m.MAV_TYPE_GCS:
                self._last_gcs = self.clock.now()
            return
        if not self._for_me(msg):
            return
        if self.params is not None and self.params.handle(msg, self):
            return
        if kind == "PARAM_REQUEST_LIST":
            for name in FOLLOW_PARAMS:
                self._param_value(name)
        elif kind == "PARAM_REQUEST_READ":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            name = name.rstrip("\x00")
            if msg.param_index >= 0 and msg.param_index < len(FOLLOW_PARAMS):
                name = FOLLOW_PARAMS[msg.param_index]
            if name in self.targets.params:
                self._param_value(name)
        elif kind == "PARAM_SET":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            name = name.rstrip("\x00")
            if self.targets.set_param(name, float(msg.param_value)):
                self._param_value(name)
            else:
                self.statustext(f"PARAM_SET {name}={msg.param_value}: rejected")
        elif kind == "COMMAND_LONG":
            if msg.command == MAV_CMD_DO_FOLLOW:
                ok = self.targets.command_follow(float(msg.param1))
                res = m.MAV_RESULT_ACCEPTED if ok else m.MAV_RESULT_DENIED
                if ok:
                    self.statustext(f"target: {self.targets.target.describe()}", 6)
            elif msg.command == MAV_CMD_NAV_LAND:
                self.land_requested = True
                res = m.MAV_RESULT_ACCEPTED
            else:
                res = m.MAV_RESULT_UNSUPPORTED
            self.send(m.MAVLink_command_ack_message(msg.command, res))
        elif (
            kind == "SET_POSITION_TARGET_LOCAL_NED"
            and msg.coordinate_frame == m.MAV_FRAME_LOCAL_NED
        ):
            self._position_target(msg)

    def _position_target(self, msg: Any) -> None:
        """SET_POSITION_TARGET_LOCAL_NED: position bits set -> hover there (at ``yaw`` unless
        YAW_IGNORE); position ignored, yaw set -> yaw set-point of the current target."""
        mask = int(msg.type_mask)
        yaw = None if mask & YAW_IGNORE else float(msg.yaw)
        if not (mask & 0b111):
            if self.targets.position_target(msg.x, msg.y, msg.z, yaw):
                self.statustext(f"target: {self.targets.target.describe()}", 6)
        elif (mask & 0b111) == 0b111 and yaw is not None:
            self.targets.set_yaw(math.degrees(yaw))

    def close(self) -> None:
        self.endpoint.close()
