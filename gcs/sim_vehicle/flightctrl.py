"""Simulated MikroKopter FlightCtrl (and its PX4Flow), served on ptys or TCP.

The vehicle side of :mod:`gcs.links.mk_board`: it speaks the FlightCtrl serial protocol
(:mod:`gcs.links.mikrokopter`) and drives the simulated airframe (the world's dynamics, eq. 8,
whose first-order attitude loop stands for the FlightCtrl's own stabilisation, paper Sect. 4.2).

Behaviour (what a real FlightCtrl does, as far as its public sources show -- see the module
docstring of :mod:`gcs.links.mikrokopter`):

- ``v`` (any address) -> ``V`` with the configured firmware version (default 2.13a, protocol
  11.0; the ExternControl layout follows from it).
- ``b`` -> obeyed only while the Config valid bit is set **and** external control is enabled in
  the board's settings (the FlightCtrl's "External control" parameter); every ``b`` whose frame
  counter is non-zero is confirmed with ``B`` carrying that counter.
- ``d`` -> ``D`` every ``interval * 10 ms``; 0 stops.  Documented choice: the subscription
  expires :data:`~gcs.links.mikrokopter.DEBUG_SUBSCRIPTION_TIMEOUT_S` (4 s) after the last
  ``d``, as the NaviCtrl's ``ABO_TIMEOUT`` does (some FlightCtrl builds never expire it);
  hosts renew it every second.
- ``a`` -> ``A`` (index + 16-character label).  ``R`` -> protocol state reset (and the
  ``on_reset`` hook, e.g. for a simulated bootloader).
- **Command timeout** (documented choice): external control is dropped
  :data:`COMMAND_TIMEOUT_S` = 0.5 s after the last valid ``b``.  That is the FlightCtrl's own
  figure: each PC frame reloads its ``PcZugriff`` counter to 255 and the 2 ms main loop counts
  it down, clearing ``ExternControl.Config`` at zero (255 x 2 ms = 0.51 s).  A real board then
  falls back to the RC sticks; the simulator has no RC, so it does what the FlightCtrl's
  RC-lost failsafe does: it levels and holds hover thrust (with vertical-speed damping) for
  ``hover_s`` (default 2 s), then descends at ``land_rate_m_s`` (0.5 m/s) until it touches
  down and stops the motors.  A valid ``b`` at any time resumes external control.

Simplification: a real FlightCtrl must first be armed with the RC stick gesture before its
motors run; the simulator starts the motors with the first obeyed ``b`` (there is no RC) and
stops them when it is on the ground outside external control.

Gas semantics: with the gas-add bit the external gas is the thrust command; without it the real
board uses it as a *limit* on the RC throttle -- the simulator's virtual RC throttle is
``rc_gas`` (default 1.0 = full stick), so both give the commanded gas unless configured.

The PX4Flow of the paper's vehicles is a separate MAVLink device: :class:`Px4FlowServer`
sends ``OPTICAL_FLOW`` (body-frame velocity flow_comp_m_x/y [m/s], ground distance [m],
quality) and ``DISTANCE_SENSOR`` (cm) through pymavlink on its own pty.

Wiring: :class:`FlightCtrlSim` is pure protocol + failsafe logic over an :class:`Airframe`
(:class:`WorldAirframe` adapts :class:`gcs.sim_vehicle.world.World`); :class:`SerialEndpoint`
gives it a pty (``os.openpty``, raw mode) or a TCP port; :class:`FlightCtrlServer.poll` does
one non-blocking I/O + logic step and is meant to run in a world step hook (or its own thread).
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import fcntl
import json
import math
import os
import select
import socket
import struct
import termios
import threading
import tty
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

from gcs.clock import Clock
from gcs.config import MikroKopterScaling
from gcs.errors import LinkError
from gcs.links import mikrokopter as mk
from gcs.links.mk_board import extern_to_setpoint, layout_for, telemetry_to_debug
from gcs.sim_vehicle.world import WorldClock

COMMAND_TIMEOUT_S = 0.5
"""External control is dropped this long after the last valid ``b`` [s] (see module doc)."""

MOTOR_INDICES = (12, 13, 14, 15)
"""Debug analog indices of motor 1..4 set-points (front, rear, right, left of a "+" quadro)."""
MIXER_GAIN = 200.0
"""Simulated mixer: motor units per radian of attitude error."""

ANALOG_LABELS: tuple[str, ...] = (
    "AngleNick",
    "AngleRoll",
    "AccNick",
    "AccRoll",
    "YawGyro",
    "Altitude [0.1m]",
    "AccZ",
    "Gas",
    "Compass Value",
    "Voltage [0.1V]",
    "Receiver Level",
    "Gyro Compass",
    "Motor 1",
    "Motor 2",
    "Motor 3",
    "Motor 4",
    *(str(i) for i in range(16, 20)),
    "Servo",
    "Hovergas",
    "Current [0.1A]",
    "Capacity [mAh]",
    "Height Setpoint",
    *(str(i) for i in range(25, 27)),
    "Compass Setpoint",
    "I2C-Error",
    "BL Limit",
    "ExtCtrl Mode",
    "Sim Time [0.1s]",
)
"""Labels the simulated board reports for ``a`` (indices 0..31).  29-31 are simulator-specific."""


# --------------------------------------------------------------------------- airframe


@dataclass(frozen=True, slots=True)
class AirframeSample:
    """What the simulated board senses: attitude [rad] (FRD w.r.t. NED), altitude above ground
    [m, up], velocity world NED [m/s], on_ground, and the time [s] of the sample."""

    time_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    altitude_m: float
    velocity_ned_m_s: tuple[float, float, float]
    on_ground: bool


@runtime_checkable
class Airframe(Protocol):
    """The minimal vehicle API the simulated FlightCtrl needs (one vehicle)."""

    hover_thrust: float
    """Thrust fraction that balances gravity."""

    def command(
        self, roll_rad: float, pitch_rad: float, yaw_rate_rad_s: float, thrust: float
    ) -> None: ...

    def set_motors(self, on: bool) -> None: ...

    def sample(self) -> AirframeSample: ...


class WorldAirframe:
    """Vehicle ``index`` of a :class:`gcs.sim_vehicle.world.World` as an :class:`Airframe`."""

    def __init__(self, world, index: int) -> None:  # world: gcs.sim_vehicle.world.World
        self.world = world
        self.index = int(index)
        self.hover_thrust = float(world.params.hover_thrust[self.index])

    def command(
        self, roll_rad: float, pitch_rad: float, yaw_rate_rad_s: float, thrust: float
    ) -> None:
        self.world.set_attitude_setpoint(self.index, roll_rad, pitch_rad, yaw_rate_rad_s, thrust)

    def set_motors(self, on: bool) -> None:
        if bool(self.world.armed[self.index]) != bool(on):
            self.world.set_armed(self.index, on)

    def sample(self) -> AirframeSample:
        v = self.world.vehicle(self.index)
        r, p, y = v.attitude_rad
        return AirframeSample(v.time_s, r, p, y, v.altitude_m, v.velocity_m_s, v.on_ground)

    def flow(self) -> tuple[float, float, float, float, int] | None:
        """The world PX4Flow model's latest visible sample: (measurement time [s], vx_body,
        vy_body [m/s], distance [m], quality)."""
        s = self.world.sensors.flow.latest(self.index)
        if s is None:
            return None
        t, vals = s
        vel = vals["vel"]
        return t, float(vel[0]), float(vel[1]), float(vals["distance_m"]), int(vals["quality"])


# --------------------------------------------------------------------------- board logic


class Mode:
    IDLE = "idle"  # on the ground, motors off, no external control
    EXTERNAL = "external"  # obeying ExternControl
    HOVER = "hover"  # commands stopped: level, hover thrust
    LANDING = "landing"  # descending at land_rate_m_s
    LANDED = "landed"  # touched down after a failsafe, motors off


@dataclass
class FlightCtrlSettings:
    """Settings of one simulated FlightCtrl.

    version: what ``V`` reports.  external_control_enabled: the board's "External control"
    parameter.  command_timeout_s [s], hover_s [s], land_rate_m_s [m/s]: failsafe (module doc).
    battery_full_v / battery_empty_v [V], battery_drain_v_per_s [V/s at full thrust]: a linear
    battery model.  rc_gas: virtual RC throttle 0..1.  debug_expiry_s: [s] or None.
    """

    version: mk.VersionInfo = field(default_factory=lambda: mk.VersionInfo(2, 13, 11, 0, 0))
    external_control_enabled: bool = True
    command_timeout_s: float = COMMAND_TIMEOUT_S
    hover_s: float = 2.0
    land_rate_m_s: float = 0.5
    battery_full_v: float = 16.4
    battery_empty_v: float = 13.2
    battery_drain_v_per_s: float = 0.004
    rc_gas: float = 1.0
    debug_expiry_s: float | None = mk.DEBUG_SUBSCRIPTION_TIMEOUT_S


class FlightCtrlSim:
    """Protocol + failsafe logic of a FlightCtrl over an :class:`Airframe` (no I/O).

    Feed received bytes to :meth:`receive`, call :meth:`tick` regularly (it returns the bytes
    to send).  Time comes from ``clock``.
    """

    def __init__(
        self,
        airframe: Airframe,
        clock: Clock,
        scaling: MikroKopterScaling | None = None,
        settings: FlightCtrlSettings | None = None,
        on_reset: Callable[[], None] | None = None,
    ) -> None:
        self.airframe = airframe
        self.clock = clock
        self.scaling = scaling or MikroKopterScaling()
        self.settings = settings or FlightCtrlSettings()
        self.layout = layout_for(self.scaling, self.settings.version)
        self.on_reset = on_reset
        self.parser = mk.FrameParser()
        self.mode = Mode.IDLE
        self._out = bytearray()
        self._last_valid: float | None = None
        self._mode_since = clock.now()
        self._debug_interval_s: float | None = None
        self._debug_requested_at = 0.0
        self._next_debug = 0.0
        self._last_tick: float | None = None
        self.battery_v = self.settings.battery_full_v
        self.last_extern: mk.ExternControl | None = None
        self.setpoint: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self.counts: dict[str, int] = {}
        self.reset_count = 0

    # -------------------------------------------------------------- protocol
    def receive(self, data: bytes) -> None:
        for f in self.parser.feed(data):
            self.counts[f.command] = self.counts.get(f.command, 0) + 1
            try:
                self._handle(f)
            except mk.FrameError:
                self.counts["bad_payload"] = self.counts.get("bad_payload", 0) + 1

    def _send(self, frame: mk.MkFrame) -> None:
        self._out += frame.encode()

    def _handle(self, f: mk.MkFrame) -> None:
        now = self.clock.now()
        fc = mk.Address.FLIGHTCTRL
        if f.command == "R":
            self._reset()
            return
        if f.address not in (mk.Address.ANY, fc):
            return  # addressed to a NaviCtrl / MK3MAG that is not simulated here
        msg = mk.decode_message(f, self.layout)
        if isinstance(msg, mk.VersionRequest):
            self._send(dataclasses.replace(self.settings.version, address=fc).frame())
        elif isinstance(msg, mk.ExternControl):
            self.last_extern = msg
            if msg.frame_id:
                self._send(mk.ExternControlAck(msg.frame_id, fc).frame())
            if msg.valid and self.settings.external_control_enabled:
                self._last_valid = now
                sp = extern_to_setpoint(msg, self.scaling, self.layout)
                thrust = sp.thrust if msg.gas_add else min(sp.thrust, self.settings.rc_gas)
                self.setpoint = (sp.roll_rad, sp.pitch_rad, sp.yaw_rate_rad_s, thrust)
                self._set_mode(Mode.EXTERNAL, now)
        elif isinstance(msg, mk.DebugRequest):
            if msg.interval_10ms == 0:
                self._debug_interval_s = None
            else:
                first = self._debug_interval_s is None
                self._debug_interval_s = msg.interval_s
                self._debug_requested_at = now
                if first:
                    self._next_debug = now  # first frame right away
        elif isinstance(msg, mk.AnalogLabelRequest):
            i = min(msg.index, 31)
            self._send(mk.AnalogLabel(i, ANALOG_LABELS[i], fc).frame())

    def _reset(self) -> None:
        self.reset_count += 1
        self._debug_interval_s = None
        self._last_valid = None
        if self.mode == Mode.EXTERNAL:
            self._set_mode(Mode.HOVER, self.clock.now())
        if self.on_reset is not None:
            self.on_reset()

    def _set_mode(self, mode: str, now: float) -> None:
        if mode != self.mode:
            self.mode = mode
            self._mode_since = now

    # -------------------------------------------------------------- logic
    def tick(self) -> bytes:
        """Run the failsafe state machine, command the airframe, emit due debug frames."""
        now = self.clock.now()
        dt = 0.0 if self._last_tick is None else max(0.0, now - self._last_tick)
        self._last_tick = now
        s = self.airframe.sample()
        st = self.settings
        if self.mode == Mode.EXTERNAL and (
            self._last_valid is None or now - self._last_valid > st.command_timeout_s
        ):
            self._set_mode(Mode.HOVER, now)
        if self.mode == Mode.HOVER and now - self._mode_since >= st.hover_s:
            self._set_mode(Mode.LANDING, now)
        if self.mode in (Mode.HOVER, Mode.LANDING) and s.on_ground:
            self._set_mode(Mode.LANDED, now)

        climb = -s.velocity_ned_m_s[2]
        hover = self.airframe.hover_thrust
        if self.mode == Mode.EXTERNAL:
            self.airframe.set_motors(True)
            self.airframe.command(*self.setpoint)
            thrust = self.setpoint[3]
        elif self.mode == Mode.HOVER:
            thrust = min(1.0, max(0.0, hover + 0.15 * (0.0 - climb)))
            self.airframe.set_motors(True)
            self.airframe.command(0.0, 0.0, 0.0, thrust)
        elif self.mode == Mode.LANDING:
            thrust = min(1.0, max(0.0, hover + 0.15 * (-st.land_rate_m_s - climb)))
            self.airframe.set_motors(True)
            self.airframe.command(0.0, 0.0, 0.0, thrust)
        else:
            thrust = 0.0
            self.airframe.command(0.0, 0.0, 0.0, 0.0)
            self.airframe.set_motors(False)
        self.battery_v = max(
            st.battery_empty_v, self.battery_v - st.battery_drain_v_per_s * max(0.0, thrust) * dt
        )

        if (
            self._debug_interval_s is not None
            and st.debug_expiry_s is not None
            and now - self._debug_requested_at > st.debug_expiry_s
        ):
            self._debug_interval_s = None
        if self._debug_interval_s is not None and now >= self._next_debug:
            self._send(self._debug_frame(s, thrust, now))
            # keep the phase (no drift), but never queue a burst after a stall
            self._next_debug = max(self._next_debug + self._debug_interval_s, now)
        out = bytes(self._out)
        self._out.clear()
        return out

    def _motor_values(self, s: AirframeSample, gas: int, on: bool) -> tuple[int, ...]:
        """Motor 1..4 (front, rear, right, left; "+" quadro) = gas -/+ MIXER_GAIN x attitude
        error: what a props-off bench test watches (a pitch-up command speeds up the front)."""
        if not on:
            return (0, 0, 0, 0)
        sp_roll, sp_pitch = (
            (self.setpoint[0], self.setpoint[1]) if self.mode == Mode.EXTERNAL else (0, 0)
        )
        e_p = MIXER_GAIN * (sp_pitch - s.pitch_rad)
        e_r = MIXER_GAIN * (sp_roll - s.roll_rad)
        vals = (gas + e_p, gas - e_p, gas - e_r, gas + e_r)
        return tuple(max(0, min(255, round(v))) for v in vals)

    def _debug_frame(self, s: AirframeSample, thrust: float, now: float) -> mk.MkFrame:
        lo, hi = self.scaling.gas_min, self.scaling.gas_max
        gas = round(lo + thrust * (hi - lo))
        hover_gas = round(lo + self.airframe.hover_thrust * (hi - lo))
        motors_on = self.mode not in (Mode.IDLE, Mode.LANDED)
        modes = [Mode.IDLE, Mode.EXTERNAL, Mode.HOVER, Mode.LANDING, Mode.LANDED]
        others = {7: gas, 21: hover_gas, 29: modes.index(self.mode), 30: round(now * 10) % 32768}
        others.update(zip(MOTOR_INDICES, self._motor_values(s, gas, motors_on), strict=True))
        dd = telemetry_to_debug(
            self.scaling,
            s.roll_rad,
            s.pitch_rad,
            s.altitude_m,
            self.battery_v,
            status=(0x01 if motors_on else 0x00, 0x00),
            others=others,
        )
        return mk.DebugData(dd.status, dd.analog, mk.Address.FLIGHTCTRL).frame()


# --------------------------------------------------------------------------- endpoints


class SerialEndpoint:
    """The board's end of a serial line: a pty (host opens :attr:`path`) or a TCP port.

    ``SerialEndpoint.pty()`` creates a pty pair in raw mode and keeps the slave open (so the
    host can open and close it freely); ``SerialEndpoint.tcp(port)`` listens on 127.0.0.1 and
    serves one client at a time (host URL ``socket://127.0.0.1:PORT``).  All I/O is
    non-blocking; bytes written while nobody listens are dropped, as on a real UART.
    """

    def __init__(self) -> None:
        self.path = ""
        self.url = ""
        self._master: int | None = None
        self._slave: int | None = None
        self._listen: socket.socket | None = None
        self._client: socket.socket | None = None
        self.dropped_tx = 0

    @classmethod
    def pty(cls) -> SerialEndpoint:
        ep = cls()
        master, slave = os.openpty()
        tty.setraw(slave)
        tty.setraw(master)
        os.set_blocking(master, False)
        ep._master, ep._slave = master, slave
        ep.path = ep.url = os.ttyname(slave)
        return ep

    @classmethod
    def tcp(cls, port: int = 0, host: str = "127.0.0.1") -> SerialEndpoint:
        ep = cls()
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as e:
            s.close()
            raise LinkError(f"tcp://{host}:{port}: cannot listen: {e.strerror}") from e
        s.listen(1)
        s.setblocking(False)
        ep._listen = s
        ep.path = ep.url = f"socket://{host}:{s.getsockname()[1]}"
        return ep

    def fileno(self) -> int:
        if self._master is not None:
            return self._master
        if self._client is not None:
            return self._client.fileno()
        assert self._listen is not None
        return self._listen.fileno()

    def read(self) -> bytes:
        if self._master is not None:
            try:
                return os.read(self._master, 4096)
            except BlockingIOError:
                return b""
            except OSError as e:
                if e.errno == errno.EIO:
                    return b""
                raise
        if self._client is None:
            assert self._listen is not None
            try:
                c, _ = self._listen.accept()
            except BlockingIOError:
                return b""
            c.setblocking(False)
            self._client = c
        try:
            data = self._client.recv(4096)
        except BlockingIOError:
            return b""
        except OSError:
            data = b""
        if not data:  # peer closed
            self._client.close()
            self._client = None
        return data

    def write(self, data: bytes) -> None:
        if not data:
            return
        try:
            if self._master is not None:
                self._discard_unread()
                n = os.write(self._master, data)
            elif self._client is not None:
                n = self._client.send(data)
            else:
                n = 0
        except (BlockingIOError, BrokenPipeError, ConnectionResetError):
            n = 0
        self.dropped_tx += len(data) - n

    UNREAD_LIMIT = 1024
    """Bytes queued unread on the pty beyond which they are discarded [bytes]."""

    def _discard_unread(self) -> None:
        """A UART with nobody listening loses its bytes; a pty would queue them for whoever
        opens it next.  Emulate the UART: drop the queue once it holds UNREAD_LIMIT bytes."""
        assert self._slave is not None
        try:
            buf = fcntl.ioctl(self._slave, termios.FIONREAD, b"\0\0\0\0")
            queued = struct.unpack("i", buf)[0]
            if queued > self.UNREAD_LIMIT:
                termios.tcflush(self._slave, termios.TCIFLUSH)
                self.dropped_tx += queued
        except OSError:
            pass

    def close(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        for s in (self._client, self._listen):
            if s is not None:
                s.close()
        self._client = self._listen = None


class FlightCtrlServer:
    """A :class:`FlightCtrlSim` on a :class:`SerialEndpoint`.

    :meth:`poll` = read what arrived, handle it, run the logic, write replies (non-blocking).
    Call it from a world step hook (``world.add_step_hook(lambda w: server.poll())``) or run
    :meth:`start` for a background thread that polls every ``period_s`` wall seconds.
    """

    def __init__(self, sim: FlightCtrlSim, endpoint: SerialEndpoint, name: str = "") -> None:
        self.sim = sim
        self.endpoint = endpoint
        self.name = name
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def path(self) -> str:
        return self.endpoint.path

    def poll(self) -> None:
        with self._lock:
            while True:
                data = self.endpoint.read()
                if not data:
                    break
                self.sim.receive(data)
            self.endpoint.write(self.sim.tick())

    def start(self, period_s: float = 0.002) -> None:
        def run() -> None:
            while not self._stop.is_set():
                with contextlib.suppress(OSError, ValueError):
                    select.select([self.endpoint.fileno()], [], [], period_s)
                self.poll()

        self._thread = threading.Thread(target=run, name=f"flightctrl-{self.name}", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        self.endpoint.close()


# --------------------------------------------------------------------------- PX4Flow


class Px4FlowServer:
    """Simulated PX4Flow: MAVLink ``OPTICAL_FLOW`` + ``DISTANCE_SENSOR`` (+ 1 Hz HEARTBEAT).

    flow_source() -> the latest flow measurement (measurement time [s, on ``clock``], vx_body,
    vy_body [m/s, body FRD x/y], ground distance [m], quality) or None.  Each measurement is
    sent once, at the first :meth:`poll` after it appeared, with ``time_usec`` = its measurement
    time (since the server started): a real PX4Flow sends every result as soon as it has it, so
    the only latency is the sensor model's own ``delay_s`` plus the serial line.  (Sending the
    latest sample on a separate 20 Hz schedule, as before, aged every velocity by one more sensor
    period — 50 ms that the onboard estimator, told 10 ms, did not know about.)  System/component
    id 81/50 (documented choice, the PX4Flow's usual defaults).  Uses pymavlink's generated
    encoder; nothing hand-written.
    """

    def __init__(
        self,
        flow_source: Callable[[], tuple[float, float, float, float, int] | None],
        clock: Clock,
        endpoint: SerialEndpoint,
        sysid: int = 81,
        compid: int = 50,
    ) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        self._mavlink = mavlink
        self.flow_source = flow_source
        self.clock = clock
        self.endpoint = endpoint
        self._mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._last_t: float | None = None
        self._next_hb = 0.0
        self._t0 = clock.now()
        self.sent = 0

    @property
    def path(self) -> str:
        return self.endpoint.path

    def poll(self) -> None:
        now = self.clock.now()
        self.endpoint.read()  # discard anything the host sends (parameter requests etc.)
        m = self._mavlink
        if now >= self._next_hb:
            hb = self._mav.heartbeat_encode(m.MAV_TYPE_GENERIC, m.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            self.endpoint.write(hb.pack(self._mav))
            self._next_hb = now + 1.0
        s = self.flow_source()
        if s is None or s[0] == self._last_t:
            return
        t_meas, vx, vy, dist, quality = s
        self._last_t = t_meas
        t_us = max(0, int((t_meas - self._t0) * 1e6))
        if not all(math.isfinite(v) for v in (vx, vy, dist)):
            return
        flow = self._mav.optical_flow_encode(
            t_us, 0, 0, 0, float(vx), float(vy), int(max(0, min(255, quality))), float(dist)
        )
        ds = self._mav.distance_sensor_encode(
            int(t_us // 1000) & 0xFFFFFFFF,
            30,
            500,
            int(max(0, min(65535, round(dist * 100)))),
            m.MAV_DISTANCE_SENSOR_ULTRASOUND,
            0,
            m.MAV_SENSOR_ROTATION_PITCH_270,
            0,
        )
        self.endpoint.write(flow.pack(self._mav) + ds.pack(self._mav))
        self.sent += 1

    def close(self) -> None:
        self.endpoint.close()


# --------------------------------------------------------------------------- wiring helper


@dataclass
class MkVehicleEndpoints:
    """The serial endpoints of one simulated MikroKopter vehicle."""

    name: str
    sysid: int
    flightctrl: FlightCtrlServer
    px4flow: Px4FlowServer | None = None

    def describe(self) -> dict[str, str]:
        d = {"flightctrl": self.flightctrl.path}
        if self.px4flow is not None:
            d["px4flow"] = self.px4flow.path
        return d

    def poll(self) -> None:
        self.flightctrl.poll()
        if self.px4flow is not None:
            self.px4flow.poll()

    def close(self) -> None:
        self.flightctrl.close()
        if self.px4flow is not None:
            self.px4flow.close()


def serve_world(
    world,
    clock: Clock | None = None,
    *,
    tcp_base_port: int | None = None,
    scalings: list[MikroKopterScaling] | None = None,
    settings: FlightCtrlSettings | None = None,
    px4flow: bool = True,
    hook: bool = True,
) -> list[MkVehicleEndpoints]:
    """One simulated FlightCtrl (+ PX4Flow) per world vehicle, polled from a world step hook.

    clock: defaults to the world's own time (:class:`WorldClock`).

    Ptys by default; with ``tcp_base_port`` the FlightCtrl of vehicle k (0-based) listens on
    ``tcp_base_port + 2k`` and its PX4Flow on ``tcp_base_port + 2k + 1``.
    """
    clock = clock or WorldClock(world, epoch=1.7e9)
    out: list[MkVehicleEndpoints] = []
    try:
        for i in range(world.n):
            af = WorldAirframe(world, i)
            sc = scalings[i] if scalings else None
            sim = FlightCtrlSim(af, clock, sc, settings)
            if tcp_base_port is None:
                ep = SerialEndpoint.pty()
            else:
                ep = SerialEndpoint.tcp(tcp_base_port + 2 * i)
            fcs = FlightCtrlServer(sim, ep, world.names[i])
            flow = None
            if px4flow:
                ep2 = (
                    SerialEndpoint.pty()
                    if tcp_base_port is None
                    else SerialEndpoint.tcp(tcp_base_port + 2 * i + 1)
                )
                flow = Px4FlowServer(af.flow, clock, ep2)
            out.append(MkVehicleEndpoints(world.names[i], world.sysids[i], fcs, flow))
    except Exception:
        for v in out:
            v.close()
        raise
    if hook:

        def _poll(_w) -> None:
            for v in out:
                v.poll()

        world.add_step_hook(_poll)
    return out


def announce(vehicles: list[MkVehicleEndpoints], path_file: str | Path | None = None) -> list[str]:
    """Lines naming each vehicle's FlightCtrl / PX4Flow endpoint; optionally write them as JSON.

    The JSON file (``{"vehicles": [{"name", "sysid", "flightctrl", "px4flow"}]}``) is what
    ``gcs vehicle info --sim-file`` reads.
    """
    lines = []
    for v in vehicles:
        lines.append(f"vehicle {v.name} (sysid {v.sysid}) FlightCtrl: {v.flightctrl.path}")
        if v.px4flow is not None:
            lines.append(f"vehicle {v.name} (sysid {v.sysid}) PX4Flow: {v.px4flow.path}")
    if path_file is not None:
        doc = {"vehicles": [{"name": v.name, "sysid": v.sysid, **v.describe()} for v in vehicles]}
        p = Path(path_file)
        tmp = p.with_suffix(p.suffix + ".tmp")
        tmp.write_text(json.dumps(doc, indent=2) + "\n")
        tmp.replace(p)
    return lines
