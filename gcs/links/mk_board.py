"""Host side of a MikroKopter FlightCtrl: a :class:`gcs.types.FlightBoard` over its serial protocol.

The onboard computer of the paper (Sect. 4.2, Fig. 6) turns the position controller's output
(eq. 9: desired pitch, roll and thrust) into FlightCtrl ExternControl commands; the FlightCtrl
stabilises the attitude with its IMU.  This module does that mapping and keeps the link alive:

- ``send_setpoint``: :class:`~gcs.types.AttitudeSetpoint` (rad, rad/s, thrust fraction) ->
  ExternControl stick units by :class:`gcs.config.MikroKopterScaling`
  (``stick = sign * stick_per_rad * angle``, ``gas = gas_min + thrust * (gas_max - gas_min)``),
  rounded to integers with error feedback (:class:`StickRounding`: the sticks average to the
  exact set-point over the frames),
  sent at once and then re-sent at ``keepalive_hz`` (>= 10 Hz; the FlightCtrl drops external
  control about 0.5 s after the last PC frame) with a frame counter 1..255 that the board echoes
  in ``B`` (0 is never used: the board does not confirm frame 0).
- Telemetry comes from the debug stream (``d`` renewed every second, well inside the 4 s
  subscription timeout): nick/roll angle (0.1 deg), altitude and battery voltage at the analog
  indices named in the scaling config.
- ``is_alive`` is False once no valid frame arrived for ``silent_timeout_s`` (by the Clock).

In the 2.13 ExternControl layout ``Gas`` is a signed char, so ``gas_max`` is capped at 127 there.

Time: keep-alive and silence use the injected :class:`gcs.clock.Clock`; waiting for a reply
(``connect``, ``analog_labels``) is I/O and is bounded in wall seconds.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from gcs.clock import Clock
from gcs.config import BoardConfig, MikroKopterScaling
from gcs.errors import LinkError, UsageError
from gcs.links import mikrokopter as mk
from gcs.links.transport import ByteTransport, open_transport
from gcs.types import AttitudeSetpoint, BoardTelemetry

log = logging.getLogger(__name__)

LINK_SCHEME = "mikrokopter:"
DEBUG_RENEW_S = 1.0
"""Re-send the debug request this often [s] (subscriptions expire after 4 s)."""


# --------------------------------------------------------------------------- unit mapping


def layout_for(scaling: MikroKopterScaling, version: mk.VersionInfo | None) -> mk.ExternLayout:
    """The ExternControl layout: forced by the config, else from the version (else legacy)."""
    if scaling.extern_layout == "legacy":
        return mk.ExternLayout.LEGACY
    if scaling.extern_layout == "v2.13":
        return mk.ExternLayout.V2_13
    return version.extern_layout if version is not None else mk.ExternLayout.LEGACY


def _gas_range(scaling: MikroKopterScaling, layout: mk.ExternLayout) -> tuple[int, int]:
    if layout == mk.ExternLayout.V2_13:
        top = min(scaling.gas_max, 127)
        return min(scaling.gas_min, top - 1), top
    return scaling.gas_min, scaling.gas_max


STICK_LIMIT = 127
"""Nick, roll and gier are signed chars, used symmetrically (-127..127)."""


class StickRounding:
    """Round stick values to integers with error feedback (first-order noise shaping).

    The ExternControl sticks are integers: one gas step is 1/255 of full thrust in the legacy
    layout and 1/127 in 2.13's (0.8 % of thrust = 0.18 m/s^2 on the paper's 1.3 kg / 30 N MAV,
    what eq. 9's ``L_P = 0.25`` asks for at a 3 cm height error), one nick/roll step 0.24 deg.
    Plain rounding turns every error smaller than half a step into nothing, so the height loop
    limit-cycles through a dead band of a few cm.  Here each frame sends
    ``q_k = round(v_k + r_{k-1})`` and keeps the residual ``r_k = v_k + r_{k-1} - q_k``
    (|r| <= 0.5): the commands average to the exact set-point, and the rounding error is pushed
    to the frame rate (>= 20 Hz), far above the airframe's bandwidth.  A clamped value resets
    its residual (no windup at the stick limits).  Documented choice (docs/ONBOARD.md
    "Stick rounding"); ``MikroKopterScaling.error_feedback = false`` gives plain rounding.
    """

    def __init__(self, n: int = 4) -> None:
        self.residual = [0.0] * n

    def reset(self) -> None:
        self.residual = [0.0] * len(self.residual)

    def round(self, k: int, v: float, lo: int, hi: int) -> int:
        """The integer to send for channel ``k``'s value ``v`` within ``[lo, hi]``."""
        want = v + self.residual[k]
        q = max(lo, min(hi, round(want)))
        self.residual[k] = want - q if lo <= want <= hi else 0.0
        return q


def _plain(k: int, v: float, lo: int, hi: int) -> int:
    return max(lo, min(hi, round(v)))


def setpoint_to_extern(
    sp: AttitudeSetpoint,
    scaling: MikroKopterScaling,
    layout: mk.ExternLayout,
    frame_id: int = 0,
    config: int | None = None,
    rounding: StickRounding | None = None,
) -> mk.ExternControl:
    """Map a setpoint (rad, rad/s, thrust 0..1) to ExternControl stick units (clamped).

    rounding: the link's :class:`StickRounding` (error feedback); ``None`` = plain rounding.
    """
    lo, hi = _gas_range(scaling, layout)
    thrust = min(1.0, max(0.0, float(sp.thrust))) if math.isfinite(sp.thrust) else 0.0
    vals = [sp.pitch_rad, sp.roll_rad, sp.yaw_rate_rad_s]
    if not all(math.isfinite(v) for v in vals):
        raise UsageError(f"setpoint has a non-finite value: {sp}")
    rnd = rounding.round if rounding is not None else _plain
    lim = STICK_LIMIT
    return mk.ExternControl(
        nick=rnd(0, scaling.nick_sign * scaling.stick_per_rad * sp.pitch_rad, -lim, lim),
        roll=rnd(1, scaling.roll_sign * scaling.stick_per_rad * sp.roll_rad, -lim, lim),
        yaw=rnd(2, scaling.yaw_sign * scaling.yaw_stick_per_rad_s * sp.yaw_rate_rad_s, -lim, lim),
        gas=rnd(3, lo + thrust * (hi - lo), lo, hi),
        frame_id=frame_id,
        config=scaling.config_bits if config is None else config,
    )


def extern_to_setpoint(
    ec: mk.ExternControl, scaling: MikroKopterScaling, layout: mk.ExternLayout
) -> AttitudeSetpoint:
    """Inverse of :func:`setpoint_to_extern` (what a FlightCtrl makes of the sticks)."""
    lo, hi = _gas_range(scaling, layout)
    return AttitudeSetpoint(
        roll_rad=ec.roll / (scaling.roll_sign * scaling.stick_per_rad),
        pitch_rad=ec.nick / (scaling.nick_sign * scaling.stick_per_rad),
        yaw_rate_rad_s=ec.yaw / (scaling.yaw_sign * scaling.yaw_stick_per_rad_s),
        thrust=min(1.0, max(0.0, (ec.gas - lo) / (hi - lo))),
    )


def debug_to_telemetry(
    dd: mk.DebugData, scaling: MikroKopterScaling, time_s: float
) -> BoardTelemetry:
    """Attitude [rad], altitude [m, up] and battery [V] from a debug frame."""
    a = dd.analog
    ang = math.radians(scaling.angle_scale_deg)
    return BoardTelemetry(
        time_s=time_s,
        roll_rad=scaling.roll_sign * a[scaling.angle_roll_index] * ang,
        pitch_rad=scaling.nick_sign * a[scaling.angle_nick_index] * ang,
        altitude_m=a[scaling.altitude_index] * scaling.altitude_scale_m,
        battery_v=a[scaling.battery_index] * scaling.battery_scale_v,
        extra={"status0": float(dd.status[0]), "status1": float(dd.status[1])},
    )


def telemetry_to_debug(
    scaling: MikroKopterScaling,
    roll_rad: float,
    pitch_rad: float,
    altitude_m: float,
    battery_v: float,
    status: tuple[int, int] = (0, 0),
    others: dict[int, int] | None = None,
) -> mk.DebugData:
    """Inverse of :func:`debug_to_telemetry` (what a FlightCtrl puts in its debug frame)."""
    ang = math.radians(scaling.angle_scale_deg)
    analog = [0] * 32
    for k, v in (others or {}).items():
        analog[k] = int(v)
    analog[scaling.angle_roll_index] = round(scaling.roll_sign * roll_rad / ang)
    analog[scaling.angle_nick_index] = round(scaling.nick_sign * pitch_rad / ang)
    analog[scaling.altitude_index] = round(altitude_m / scaling.altitude_scale_m)
    analog[scaling.battery_index] = round(battery_v / scaling.battery_scale_v)
    analog = [max(-32768, min(32767, v)) for v in analog]
    return mk.DebugData(status, tuple(analog))


def parse_link(link: str) -> tuple[str, int]:
    """``mikrokopter:URL[?baud=N]`` -> (pyserial URL, baud).  URL: device, pty, socket://, loop://."""
    if not link.startswith(LINK_SCHEME):
        raise UsageError(f"{link}: not a MikroKopter link (expected mikrokopter:/dev/ttyUSB0)")
    rest = link[len(LINK_SCHEME) :]
    baud = mk.BAUDRATE
    if "?baud=" in rest or "&baud=" in rest:
        base, _, query = rest.partition("?")
        keep = []
        for part in query.split("&"):
            if part.startswith("baud="):
                try:
                    baud = int(part[5:])
                except ValueError:
                    raise UsageError(f"{link}: baud must be an integer, got {part[5:]!r}") from None
            elif part:
                keep.append(part)
        rest = base + ("?" + "&".join(keep) if keep else "")
    if not rest:
        raise UsageError(f"{link}: missing the port or URL after 'mikrokopter:'")
    return rest, baud


# --------------------------------------------------------------------------- the board


@dataclass
class LinkStats:
    """Counters of one board link (frames in/out, confirmations, parser drops)."""

    frames_sent: int = 0
    setpoints_sent: int = 0
    acks: int = 0
    last_ack_latency_s: float | None = None
    debug_frames: int = 0
    parser: mk.ParserStats = field(default_factory=mk.ParserStats)


class MikroKopterBoard:
    """A FlightCtrl behind a byte transport; implements :class:`gcs.types.FlightBoard`.

    transport: an open :class:`~gcs.links.transport.ByteTransport`.  clock: time source for
    keep-alive and silence.  scaling: stick and telemetry mapping.  keepalive_hz: setpoint
    resend rate [Hz] (>= 10).  silent_timeout_s: [s] without a valid frame -> not alive.
    address: the FlightCtrl's bus address (1).  via_navictrl: the serial line ends at a NaviCtrl;
    :meth:`connect` first redirects its UART to the FlightCtrl (``u`` 0) and :meth:`close` sends
    the raw return sequence.  start: run the background I/O thread (else call :meth:`service`).
    """

    def __init__(
        self,
        transport: ByteTransport,
        clock: Clock,
        scaling: MikroKopterScaling | None = None,
        *,
        keepalive_hz: float = 20.0,
        silent_timeout_s: float = 0.5,
        address: int = mk.Address.FLIGHTCTRL,
        via_navictrl: bool = False,
        start: bool = True,
    ) -> None:
        if keepalive_hz < 10.0:
            raise UsageError(f"keepalive_hz must be >= 10 Hz, got {keepalive_hz}")
        self.transport = transport
        self.clock = clock
        self.scaling = scaling or MikroKopterScaling()
        self.keepalive_period_s = 1.0 / keepalive_hz
        self.silent_timeout_s = silent_timeout_s
        self.address = int(address)
        self.via_navictrl = via_navictrl
        self.stats = LinkStats()
        self._parser = mk.FrameParser()
        self.stats.parser = self._parser.stats
        self._lock = threading.RLock()
        self._version: mk.VersionInfo | None = None
        self._version_event = threading.Event()
        self._labels: dict[int, str] = {}
        self._label_cond = threading.Condition()
        self._telemetry: BoardTelemetry | None = None
        self._debug: mk.DebugData | None = None
        self._last_rx: float | None = None
        self._setpoint: AttitudeSetpoint | None = None
        self._rounding = StickRounding() if self.scaling.error_feedback else None
        self._frame_id = 0
        self._sent_at: dict[int, float] = {}
        self._next_keepalive = 0.0
        self._debug_interval_s: float | None = None
        self._next_debug_renew = 0.0
        self._listeners: list[Callable[[mk.MkFrame], None]] = []
        self._closed = False
        self._error: LinkError | None = None
        self._thread: threading.Thread | None = None
        if start:
            self._thread = threading.Thread(target=self._run, name="mk-board", daemon=True)
            self._thread.start()

    # ---------------------------------------------------------------- construction helpers
    @classmethod
    def open(
        cls, link: str, clock: Clock, board: BoardConfig | None = None, **kw: object
    ) -> MikroKopterBoard:
        """Open ``mikrokopter:URL`` (or a bare URL with ``board``'s settings)."""
        if link.startswith(LINK_SCHEME):
            url, baud = parse_link(link)
        else:
            url, baud = link, (board.baud if board else mk.BAUDRATE)
        transport = open_transport(url, baudrate=baud, timeout=0.05)
        opts: dict[str, object] = {}
        if board is not None:
            opts = {
                "scaling": board.mikrokopter,
                "keepalive_hz": board.keepalive_hz,
                "silent_timeout_s": board.silent_timeout_s,
            }
        opts.update(kw)
        return cls(transport, clock, **opts)  # type: ignore[arg-type]

    # ---------------------------------------------------------------- FlightBoard protocol
    def send_setpoint(self, sp: AttitudeSetpoint) -> None:
        """Send ``sp`` now and keep re-sending it at the keep-alive rate."""
        with self._lock:
            self._setpoint = sp
            self._send_setpoint_locked()

    def telemetry(self) -> BoardTelemetry | None:
        with self._lock:
            return self._telemetry

    def is_alive(self) -> bool:
        with self._lock:
            if self._last_rx is None:
                return False
            return self.clock.now() - self._last_rx <= self.silent_timeout_s

    def close(self, release: bool = True) -> None:
        """Release external control (valid bit cleared) and stop the debug stream -- unless
        ``release`` is False (then the board just stops hearing from us, as after a host
        crash) -- stop the I/O thread and close the link."""
        if self._closed:
            return
        if release:
            with contextlib.suppress(LinkError):
                self.release()
                self._send(mk.DebugRequest(0, self.address).frame())
        if self.via_navictrl:
            with contextlib.suppress(LinkError):
                self.transport.write(mk.NAVICTRL_RETURN_SEQUENCE)
        self._closed = True
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        self.transport.close()

    def __enter__(self) -> MikroKopterBoard:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- more
    @property
    def version(self) -> mk.VersionInfo | None:
        return self._version

    @property
    def layout(self) -> mk.ExternLayout:
        return layout_for(self.scaling, self._version)

    @property
    def last_debug(self) -> mk.DebugData | None:
        return self._debug

    @property
    def last_rx_time(self) -> float | None:
        return self._last_rx

    def add_listener(self, fn: Callable[[mk.MkFrame], None]) -> None:
        """Call ``fn(frame)`` (from the I/O thread) for every valid frame received."""
        self._listeners.append(fn)

    def release(self) -> None:
        """Stop commanding: one ExternControl with the config byte 0 (not valid), no resends."""
        with self._lock:
            self._setpoint = None
            ec = mk.ExternControl(frame_id=self._next_frame_id(), config=0)
            self._send(ec.frame(self.layout, self.address))

    def connect(self, timeout_s: float = 3.0, debug: bool = True) -> mk.VersionInfo:
        """Ask for the version (retrying every 0.25 s) and start the debug stream.

        Raises LinkError naming the URL when no version reply arrives within ``timeout_s``
        (wall seconds).
        """
        deadline = time.monotonic() + timeout_s
        if self.via_navictrl:
            self.redirect_navictrl()
        while True:
            self._send(mk.VersionRequest(self.address).frame())
            left = deadline - time.monotonic()
            if self._thread is None:
                self.service(timeout=min(0.25, max(0.0, left)))
            if self._version_event.wait(timeout=min(0.25, max(0.0, left))):
                break
            self._raise_thread_error()
            if time.monotonic() >= deadline:
                raise LinkError(
                    f"{self.transport.url}: no version reply from the FlightCtrl within "
                    f"{timeout_s:g} s (check the port, the baud rate {mk.BAUDRATE} and power)"
                )
        if debug:
            self.request_debug(self.scaling.debug_interval_s)
        assert self._version is not None
        return self._version

    def request_debug(self, interval_s: float | None) -> None:
        """Start (interval in s) or stop (None/0) the debug stream; renewed automatically."""
        with self._lock:
            if not interval_s:
                self._debug_interval_s = None
                self._send(mk.DebugRequest(0, self.address).frame())
                return
            self._debug_interval_s = float(interval_s)
            self._send(mk.DebugRequest.every(interval_s, self.address).frame())
            self._next_debug_renew = self.clock.now() + DEBUG_RENEW_S

    def analog_labels(
        self, indices: range | list[int] = range(32), timeout_s: float = 3.0
    ) -> dict[int, str]:
        """Ask for the analog labels one by one (the board answers one ``A`` per ``a``)."""
        out: dict[int, str] = {}
        deadline = time.monotonic() + timeout_s
        for i in indices:
            for _attempt in range(3):
                self._send(mk.AnalogLabelRequest(i, self.address).frame())
                end = min(deadline, time.monotonic() + 0.3)
                with self._label_cond:
                    while i not in self._labels and time.monotonic() < end:
                        if self._thread is None:
                            self._label_cond.release()
                            try:
                                self.service(timeout=0.02)
                            finally:
                                self._label_cond.acquire()
                        else:
                            self._label_cond.wait(timeout=max(0.0, end - time.monotonic()))
                    if i in self._labels:
                        out[i] = self._labels[i]
                        break
            if time.monotonic() >= deadline:
                break
        return out

    def redirect_navictrl(self) -> None:
        """Send the NaviCtrl ``u`` command so this line talks to the FlightCtrl behind it."""
        self._send(mk.RedirectUart(mk.NaviUart.FLIGHTCTRL).frame())

    def send_raw(self, frame: mk.MkFrame) -> None:
        self._send(frame)

    # ---------------------------------------------------------------- I/O
    def _next_frame_id(self) -> int:
        self._frame_id = self._frame_id % 255 + 1  # 1..255, never 0
        return self._frame_id

    def _send(self, frame: mk.MkFrame) -> None:
        if self._closed:
            raise LinkError(f"{self.transport.url}: link is closed")
        self.transport.write(frame.encode())
        self.stats.frames_sent += 1

    def _send_setpoint_locked(self) -> None:
        assert self._setpoint is not None
        fid = self._next_frame_id()
        ec = setpoint_to_extern(
            self._setpoint, self.scaling, self.layout, fid, rounding=self._rounding
        )
        now = self.clock.now()
        self._send(ec.frame(self.layout, self.address))
        self._sent_at[fid] = now
        if len(self._sent_at) > 64:
            for k in sorted(self._sent_at, key=self._sent_at.__getitem__)[:32]:
                del self._sent_at[k]
        self.stats.setpoints_sent += 1
        self._next_keepalive = now + self.keepalive_period_s

    def service(self, timeout: float = 0.0) -> int:
        """One I/O step: read what is there (waiting up to ``timeout`` wall s), handle it,
        send the keep-alive / debug renewal when due.  Returns the number of frames handled."""
        data = self.transport.read(4096, timeout=timeout)
        frames = self._parser.feed(data) if data else []
        for f in frames:
            self._handle(f)
        with self._lock:
            now = self.clock.now()
            if self._setpoint is not None and now >= self._next_keepalive:
                self._send_setpoint_locked()
            if self._debug_interval_s and now >= self._next_debug_renew:
                self._send(mk.DebugRequest.every(self._debug_interval_s, self.address).frame())
                self._next_debug_renew = now + DEBUG_RENEW_S
        return len(frames)

    def _handle(self, f: mk.MkFrame) -> None:
        now = self.clock.now()
        try:
            msg = mk.decode_message(f, self.layout)
        except mk.FrameError as e:
            log.debug("%s: %s", self.transport.url, e)
            return
        with self._lock:
            self._last_rx = now
            if isinstance(msg, mk.VersionInfo):
                if f.address in (self.address, mk.Address.ANY) or self._version is None:
                    self._version = msg
                    self._version_event.set()
            elif isinstance(msg, mk.DebugData):
                self._debug = msg
                self._telemetry = debug_to_telemetry(msg, self.scaling, now)
                self.stats.debug_frames += 1
            elif isinstance(msg, mk.ExternControlAck):
                sent = self._sent_at.pop(msg.frame_id, None)
                self.stats.acks += 1
                if sent is not None:
                    self.stats.last_ack_latency_s = now - sent
        if isinstance(msg, mk.AnalogLabel):
            with self._label_cond:
                self._labels[msg.index] = msg.text
                self._label_cond.notify_all()
        for fn in self._listeners:
            fn(f)

    def _run(self) -> None:
        while not self._closed:
            try:
                self.service(timeout=0.005)
            except LinkError as e:
                if not self._closed:
                    self._error = e
                    log.warning("%s", e)
                return

    def _raise_thread_error(self) -> None:
        if self._error is not None:
            raise self._error
