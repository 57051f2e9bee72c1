"""MikroKopter serial protocol (FlightCtrl / NaviCtrl / MK3MAG): frames, codec, typed messages.

The paper's vehicles (Saska et al. 2016, Sect. 4.2, Fig. 6) are MikroKopter quadrotors whose
FlightCtrl board stabilises attitude; the onboard computer sends it attitude/thrust commands
over this protocol.  This module is pure (no I/O): bytes in, typed messages out, and back.

Wire format (57600 baud, 8N1)::

    '#'  addr  cmd  data...  crc1 crc2  '\\r'

- ``addr`` is ``'a' + address`` (0 any, 1 FlightCtrl, 2 NaviCtrl, 3 MK3MAG, 5 BL-Ctrl).
- ``cmd`` is one character; by convention lower case = request, upper case = reply.
- ``data`` is the payload in MikroKopter's modified base64: every 3 bytes ``a b c`` become the
  4 characters ``'=' + (a >> 2)``, ``'=' + ((a & 3) << 4 | b >> 4)``,
  ``'=' + ((b & 15) << 2 | c >> 6)``, ``'=' + (c & 63)``; the last group is zero-padded, so a
  decoded payload can be up to 2 bytes longer than what was sent (decoders take the prefix
  they need).  Every data character is therefore in ``'='..'|'`` (61..124).
- ``crc`` = sum of all bytes from ``'#'`` to the last data character, mod 4096, sent as
  ``'=' + crc // 64`` and ``'=' + crc % 64``.

Verified against public sources (read, not copied): the FlightCtrl firmware ``uart.c`` of the
0.8x series as republished in cehberlin/MikroKopterFlightController (``SendOutData``, ``AddCRC``,
``Decode64``, the receive ISR, the ``BearbeiteRxDaten`` command switch and
``DatenUebertragung``), the NaviCtrl ``uart1.c`` (``'u'`` redirect, ``ESC ESC 0x55 0xAA 0x00``
return sequence, ``'b'`` forwarded to the FlightCtrl), and the structures collected in the
PKT project's ``mk_data-stucts.h`` (ChristianBrandtner/portablesMikrokopterTool).  Findings,
including where the sources disagree:

- The CRC and base64 rules above are exactly what ``AddCRC``/``SendOutData`` do; a version
  request to the FlightCtrl encodes as ``#bv@x\\r`` (checked in the unit tests).
- ``'b'`` (ExternControl) is accepted at any address; the FlightCtrl confirms it with ``'B'``
  whose payload is **only the frame-counter byte** of the command (``ConfirmFrame``), not the
  whole structure -- and only when that byte is non-zero, so the counter must skip 0.
- ExternControl layout: the 0.7x/0.8x firmware uses 11 bytes ``Digital[2], RemoteButtons,
  Nick, Roll, Gier, Gas (unsigned), Height, free, Frame, Config``; the structure the PKT
  sources mark "neue Datastrukturen NC 2.13, External Control" (January 2016) is 9 bytes
  ``Nick, Roll, Gier, Gas (signed), Frame, Config, Switches, Free1, Free2``.  The layout is
  therefore chosen from the version reply (``>= 2.13`` -> new).  I could not find a FlightCtrl
  2.13 source in the public index, so the exact boundary relies on that change note.
- Config bits: ``0x01`` valid and ``0x02`` gas-add agree everywhere; ``0x80`` is
  "ignore RC" in older client headers and "ignore RC lost" in the 2.13 header, which also adds
  ``0x20`` use-switches and ``0x40`` ignore-RC-stick.
- Version reply: 10 bytes in both eras.  The first five agree (``SWMajor, SWMinor, ProtoMajor,
  ProtoMinor`` (called ``reserved1`` in 0.8x), ``SWPatch``); the remaining five are
  ``HardwareError[5]`` in newer headers but ``HardwareError[2], HWMajor, reserved2, Flags`` in
  the 0.8x FlightCtrl.  They are kept raw in :attr:`VersionInfo.tail`.
- Debug data ``'D'``: ``Status[2]`` + ``Analog[32]`` little-endian int16 = 66 bytes; ``'d'``
  carries the interval in 10 ms units (0 stops).  The 0.8x FlightCtrl sends the stream without
  expiry (its ``AboTimeOut`` line is commented out), while the NaviCtrl and other
  subscriptions expire after ``ABO_TIMEOUT`` = 4000 ms; hosts should renew well within 4 s.
- Analog labels ``'a'`` (index byte) -> ``'A'`` (index byte + 16 characters).  Which analog
  index means what differs between firmware builds (index 5 is "Height Value" in some and
  "Altitude [0.1m]" in others); the indices are configuration, see ``gcs.links.mk_board``.
- Reset: the FlightCtrl receive ISR reboots (watchdog) on any valid frame whose command byte is
  ``'R'``, whatever the address; this is how flashing tools enter the bootloader.
- The receiving FlightCtrl accepts at most 220 characters per frame (``MAX_EMPFANGS_BUFF``).
"""

from __future__ import annotations

import base64
import struct
from dataclasses import dataclass, field
from enum import IntEnum, StrEnum
from typing import ClassVar

from gcs.errors import LinkError

BAUDRATE = 57600
"""The MikroKopter UART speed (8N1)."""

START = 0x23  # '#'
END = 0x0D  # '\r'
_B64_OFFSET = 0x3D  # '='
_STD_ALPHABET = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/"
_MK_ALPHABET = bytes(range(_B64_OFFSET, _B64_OFFSET + 64))
_TO_MK = bytes.maketrans(_STD_ALPHABET, _MK_ALPHABET)
_FROM_MK = bytes.maketrans(_MK_ALPHABET, _STD_ALPHABET)
MAX_FRAME_LEN = 220
"""Longest frame (bytes from ``#`` to ``\\r``) the parser accepts, as the FlightCtrl's buffer."""

NAVICTRL_RETURN_SEQUENCE = bytes([0x1B, 0x1B, 0x55, 0xAA, 0x00])
"""Raw bytes (not a frame) that make a redirected NaviCtrl take its debug UART back."""

DEBUG_SUBSCRIPTION_TIMEOUT_S = 4.0
"""``ABO_TIMEOUT``: a streamed subscription not renewed for this long stops [s]."""


class Address(IntEnum):
    """Bus addresses; on the wire ``'a' + address``."""

    ANY = 0
    FLIGHTCTRL = 1
    NAVICTRL = 2
    MK3MAG = 3
    BLCTRL = 5


class NaviUart(IntEnum):
    """Payload of the NaviCtrl ``'u'`` command: where its debug UART is redirected."""

    FLIGHTCTRL = 0
    MK3MAG = 1
    MKGPS = 2


class ExternLayout(StrEnum):
    """ExternControl structure layout, chosen from the firmware version (see module doc)."""

    LEGACY = "legacy"  # FlightCtrl < 2.13: 11 bytes
    V2_13 = "v2.13"  # FlightCtrl >= 2.13: 9 bytes


# ExternControl.Config bits
EC_VALID = 0x01
EC_GAS_ADD = 0x02
EC_USE_SWITCH = 0x20
EC_IGNORE_RC_STICK = 0x40
EC_IGNORE_RC_LOST = 0x80


class FrameError(LinkError):
    """A MikroKopter frame or payload that cannot be decoded (names the problem)."""


# --------------------------------------------------------------------------- base64 + CRC


def encode_base64(data: bytes) -> bytes:
    """MikroKopter base64: 3 bytes -> 4 characters ``'=' + 6 bits``, last group zero-padded.

    The same 6-bit grouping as RFC 4648 base64 with another alphabet, so it is the standard
    codec (zero-padded to whole groups, hence no ``'='`` padding) and one ``bytes.translate``.
    """
    padded = bytes(data) + bytes(-len(data) % 3)
    return base64.b64encode(padded).translate(_TO_MK)


def decode_base64(chars: bytes) -> bytes:
    """Inverse of :func:`encode_base64`; the result includes any zero padding (3 bytes/4 chars).

    Raises FrameError when the length is not a multiple of 4 or a character is outside
    ``'='..'|'``.
    """
    chars = bytes(chars)
    if len(chars) % 4:
        raise FrameError(f"base64 data length {len(chars)} is not a multiple of 4")
    if chars.translate(None, _MK_ALPHABET):
        i = next(k for k, ch in enumerate(chars) if ch not in _MK_ALPHABET) // 4 * 4
        raise FrameError(f"invalid base64 character in {chars[i : i + 4]!r}")
    return base64.b64decode(chars.translate(_FROM_MK))


def checksum(data: bytes) -> bytes:
    """The two CRC characters for ``data`` (from ``#`` to the last data character)."""
    crc = sum(data) % 4096
    return bytes((_B64_OFFSET + crc // 64, _B64_OFFSET + crc % 64))


# --------------------------------------------------------------------------- frames


@dataclass(frozen=True, slots=True)
class MkFrame:
    """One decoded frame: address (0..25), command character, payload (decoded, padded)."""

    address: int
    command: str
    payload: bytes = b""

    def encode(self) -> bytes:
        return encode_frame(self.address, self.command, self.payload)


def encode_frame(address: int, command: str, payload: bytes = b"") -> bytes:
    """``#`` + ``'a'+address`` + command + base64(payload) + CRC + ``\\r``."""
    if not 0 <= int(address) <= 25:
        raise ValueError(f"MikroKopter address must be 0..25, got {address}")
    if len(command) != 1 or not (0x20 < ord(command) < 0x7F) or command == "#":
        raise ValueError(f"MikroKopter command must be one printable character, got {command!r}")
    head = bytes((START, ord("a") + int(address), ord(command))) + encode_base64(bytes(payload))
    return head + checksum(head) + b"\r"


def decode_frame(raw: bytes) -> MkFrame:
    """Decode one complete frame (``#`` ... ``\\r``); raises FrameError naming the problem."""
    raw = bytes(raw)
    if len(raw) < 6:
        raise FrameError(f"frame too short ({len(raw)} bytes): {raw[:40]!r}")
    if raw[0] != START or raw[-1] != END:
        raise FrameError(f"frame must start with '#' and end with '\\r': {raw[:40]!r}")
    if len(raw) > MAX_FRAME_LEN:
        raise FrameError(f"frame too long ({len(raw)} > {MAX_FRAME_LEN} bytes)")
    body, crc = raw[:-3], raw[-3:-1]
    if checksum(body) != crc:
        raise FrameError(f"bad CRC {crc!r} (expected {checksum(body)!r}) in {raw[:40]!r}")
    addr = body[1] - ord("a")
    if not 0 <= addr <= 25:
        raise FrameError(f"bad address character {chr(body[1])!r}")
    return MkFrame(addr, chr(body[2]), decode_base64(body[3:]))


@dataclass
class ParserStats:
    """What a :class:`FrameParser` accepted and dropped (counts since construction)."""

    frames_ok: int = 0
    frames_dropped: int = 0
    """Frames that started with ``#`` but were rejected (CRC, length, bad character)."""
    crc_errors: int = 0
    length_errors: int = 0
    truncated: int = 0
    """Frames cut short by a byte that cannot occur inside a frame (e.g. a new ``#``)."""
    bytes_dropped: int = 0
    """Bytes that did not end up in an accepted frame (garbage between frames + rejected)."""


class FrameParser:
    """Streaming parser: feed it any chunks of bytes, get complete valid frames back.

    It resynchronises on every ``#``: bytes outside a frame are skipped, a frame interrupted
    by a byte that cannot occur inside one (anything below ``'='`` other than ``\\r``) is
    dropped and, if that byte is ``#``, a new frame starts there.  Frames with a bad CRC, a
    data length that is not a multiple of 4, or longer than :data:`MAX_FRAME_LEN` are dropped
    and counted in :attr:`stats`.
    """

    def __init__(self, max_frame_len: int = MAX_FRAME_LEN) -> None:
        self.max_frame_len = max_frame_len
        self.stats = ParserStats()
        self._buf = bytearray()
        self._in_frame = False

    def _drop(self, *, crc: bool = False, length: bool = False, truncated: bool = False) -> None:
        self.stats.frames_dropped += 1
        self.stats.crc_errors += int(crc)
        self.stats.length_errors += int(length)
        self.stats.truncated += int(truncated)
        self.stats.bytes_dropped += len(self._buf)
        self._buf.clear()
        self._in_frame = False

    def feed(self, data: bytes) -> list[MkFrame]:
        """Consume ``data``; return the frames it completed, in order."""
        out: list[MkFrame] = []
        for byte in data:
            if not self._in_frame:
                if byte == START:
                    self._in_frame = True
                    self._buf.append(byte)
                else:
                    self.stats.bytes_dropped += 1
                continue
            if byte == END:
                self._buf.append(byte)
                frame = self._finish()
                if frame is not None:
                    out.append(frame)
                continue
            if byte < _B64_OFFSET and not (len(self._buf) == 2 and byte > 0x20 and byte != START):
                # (the command character may be any printable, e.g. '0' in debug builds)
                self._drop(truncated=True)
                if byte == START:
                    self._in_frame = True
                    self._buf.append(byte)
                else:
                    self.stats.bytes_dropped += 1
                continue
            self._buf.append(byte)
            if len(self._buf) > self.max_frame_len:
                self._drop(length=True)
        return out

    def _finish(self) -> MkFrame | None:
        raw = bytes(self._buf)
        # '#', addr, cmd, data (multiple of 4), crc1, crc2, '\r'
        if len(raw) < 6 or (len(raw) - 6) % 4:
            self._drop(length=True)
            return None
        if checksum(raw[:-3]) != raw[-3:-1]:
            self._drop(crc=True)
            return None
        try:
            frame = decode_frame(raw)
        except FrameError:
            self._drop(length=True)
            return None
        self._buf.clear()
        self._in_frame = False
        self.stats.frames_ok += 1
        return frame


# --------------------------------------------------------------------------- typed messages


def _need(payload: bytes, n: int, what: str) -> None:
    if len(payload) < n:
        raise FrameError(f"{what}: payload {len(payload)} bytes, need {n}")


def _clamp(v: int, lo: int, hi: int) -> int:
    return max(lo, min(hi, int(v)))


@dataclass(frozen=True, slots=True)
class VersionRequest:
    """``v``: ask a board for its firmware and protocol version (no payload)."""

    COMMAND: ClassVar[str] = "v"
    address: int = Address.FLIGHTCTRL

    def frame(self) -> MkFrame:
        return MkFrame(self.address, self.COMMAND)


@dataclass(frozen=True, slots=True)
class VersionInfo:
    """``V``: firmware ``sw_major.sw_minor`` + patch letter, serial protocol version.

    ``tail``: the last 5 bytes, raw (hardware error flags; their layout differs by era, see the
    module docstring).
    """

    COMMAND: ClassVar[str] = "V"
    SIZE: ClassVar[int] = 10
    sw_major: int
    sw_minor: int
    proto_major: int
    proto_minor: int
    sw_patch: int
    tail: bytes = bytes(5)
    address: int = Address.FLIGHTCTRL

    @property
    def firmware(self) -> str:
        """E.g. ``"2.13a"`` (patch 0 = ``a``), ``"0.86d"``."""
        return f"{self.sw_major}.{self.sw_minor:02d}{chr(ord('a') + min(self.sw_patch, 25))}"

    @property
    def protocol(self) -> str:
        return f"{self.proto_major}.{self.proto_minor}"

    @property
    def extern_layout(self) -> ExternLayout:
        """Which ExternControl structure this firmware expects (>= 2.13: 9-byte layout)."""
        if (self.sw_major, self.sw_minor) >= (2, 13):
            return ExternLayout.V2_13
        return ExternLayout.LEGACY

    @property
    def hardware_errors(self) -> bool:
        """Any hardware error bit set (first two bytes of the tail, valid in both eras)."""
        return any(self.tail[:2])

    def payload(self) -> bytes:
        tail = bytes(self.tail[:5]).ljust(5, b"\0")
        return (
            bytes((self.sw_major, self.sw_minor, self.proto_major, self.proto_minor, self.sw_patch))
            + tail
        )

    def frame(self) -> MkFrame:
        return MkFrame(self.address, self.COMMAND, self.payload())

    @classmethod
    def decode(cls, payload: bytes, address: int = Address.FLIGHTCTRL) -> VersionInfo:
        _need(payload, cls.SIZE, "version reply 'V'")
        p = payload
        return cls(p[0], p[1], p[2], p[3], p[4], bytes(p[5:10]), address)


@dataclass(frozen=True, slots=True)
class ExternControl:
    """``b``: external stick command (the onboard computer's attitude/thrust setpoint).

    Stick units (not SI): ``nick``, ``roll``, ``yaw`` -128..127 (signed char); ``gas`` 0..255
    in the legacy layout (unsigned), -128..127 in the 2.13 layout (signed).  ``frame`` is the
    counter the board echoes in ``B`` (0 = no confirmation); ``config`` the EC_* bits.
    Fields that only one layout carries (``height``, ``digital``, ``remote_buttons`` legacy;
    ``switches`` 2.13) are ignored when encoding the other.
    """

    COMMAND: ClassVar[str] = "b"
    SIZES: ClassVar[dict[ExternLayout, int]] = {ExternLayout.LEGACY: 11, ExternLayout.V2_13: 9}
    nick: int = 0
    roll: int = 0
    yaw: int = 0
    gas: int = 0
    frame_id: int = 0
    config: int = 0
    height: int = 0
    switches: int = 0
    digital: tuple[int, int] = (0, 0)
    remote_buttons: int = 0

    @property
    def valid(self) -> bool:
        return bool(self.config & EC_VALID)

    @property
    def gas_add(self) -> bool:
        return bool(self.config & EC_GAS_ADD)

    def payload(self, layout: ExternLayout) -> bytes:
        s8 = lambda v: _clamp(v, -128, 127)  # noqa: E731
        u8 = lambda v: _clamp(v, 0, 255)  # noqa: E731
        if layout == ExternLayout.LEGACY:
            return struct.pack(
                "<BBBbbbBbBBB",
                u8(self.digital[0]),
                u8(self.digital[1]),
                u8(self.remote_buttons),
                s8(self.nick),
                s8(self.roll),
                s8(self.yaw),
                u8(self.gas),
                s8(self.height),
                0,
                u8(self.frame_id),
                u8(self.config),
            )
        return struct.pack(
            "<bbbbBBBBB",
            s8(self.nick),
            s8(self.roll),
            s8(self.yaw),
            s8(self.gas),
            u8(self.frame_id),
            u8(self.config),
            u8(self.switches),
            0,
            0,
        )

    def frame(self, layout: ExternLayout, address: int = Address.FLIGHTCTRL) -> MkFrame:
        return MkFrame(address, self.COMMAND, self.payload(layout))

    @classmethod
    def decode(cls, payload: bytes, layout: ExternLayout) -> ExternControl:
        _need(payload, cls.SIZES[layout], f"ExternControl 'b' ({layout} layout)")
        if layout == ExternLayout.LEGACY:
            d0, d1, rb, nick, roll, yaw, gas, height, _free, fr, cfg = struct.unpack(
                "<BBBbbbBbBBB", payload[:11]
            )
            return cls(
                nick, roll, yaw, gas, fr, cfg, height=height, digital=(d0, d1), remote_buttons=rb
            )
        nick, roll, yaw, gas, fr, cfg, sw, _f1, _f2 = struct.unpack("<bbbbBBBBB", payload[:9])
        return cls(nick, roll, yaw, gas, fr, cfg, switches=sw)


@dataclass(frozen=True, slots=True)
class ExternControlAck:
    """``B``: the FlightCtrl confirms an ExternControl by echoing its frame counter."""

    COMMAND: ClassVar[str] = "B"
    frame_id: int
    address: int = Address.FLIGHTCTRL

    def frame(self) -> MkFrame:
        return MkFrame(self.address, self.COMMAND, bytes((self.frame_id & 0xFF,)))

    @classmethod
    def decode(cls, payload: bytes, address: int = Address.FLIGHTCTRL) -> ExternControlAck:
        _need(payload, 1, "ExternControl confirmation 'B'")
        return cls(payload[0], address)


@dataclass(frozen=True, slots=True)
class DebugRequest:
    """``d``: stream debug data every ``interval_10ms`` x 10 ms (0 stops; 1..255)."""

    COMMAND: ClassVar[str] = "d"
    interval_10ms: int
    address: int = Address.FLIGHTCTRL

    @classmethod
    def every(cls, seconds: float, address: int = Address.FLIGHTCTRL) -> DebugRequest:
        """Request for an interval in seconds (rounded to 10 ms, clamped to 10 ms..2.55 s)."""
        return cls(_clamp(round(seconds * 100), 1, 255), address)

    @property
    def interval_s(self) -> float:
        return self.interval_10ms / 100.0

    def frame(self) -> MkFrame:
        return MkFrame(self.address, self.COMMAND, bytes((_clamp(self.interval_10ms, 0, 255),)))

    @classmethod
    def decode(cls, payload: bytes, address: int = Address.FLIGHTCTRL) -> DebugRequest:
        _need(payload, 1, "debug request 'd'")
        return cls(payload[0], address)


@dataclass(frozen=True, slots=True)
class DebugData:
    """``D``: two status bytes and 32 signed 16-bit analog values (meaning per firmware).

    Common FlightCtrl assignment: 0 nick angle, 1 roll angle (0.1 deg), 5 altitude/height,
    9 battery voltage (0.1 V), 7 gas, 21 hover gas, 22 current (0.1 A), 23 capacity (mAh).
    """

    COMMAND: ClassVar[str] = "D"
    SIZE: ClassVar[int] = 66
    status: tuple[int, int] = (0, 0)
    analog: tuple[int, ...] = field(default_factory=lambda: (0,) * 32)
    address: int = Address.FLIGHTCTRL

    def __post_init__(self) -> None:
        if len(self.analog) != 32:
            raise ValueError(f"DebugData needs 32 analog values, got {len(self.analog)}")

    def payload(self) -> bytes:
        vals = [_clamp(v, -32768, 32767) for v in self.analog]
        return struct.pack("<BB32h", self.status[0] & 0xFF, self.status[1] & 0xFF, *vals)

    def frame(self) -> MkFrame:
        return MkFrame(self.address, self.COMMAND, self.payload())

    @classmethod
    def decode(cls, payload: bytes, address: int = Address.FLIGHTCTRL) -> DebugData:
        _need(payload, cls.SIZE, "debug data 'D'")
        vals = struct.unpack("<BB32h", payload[: cls.SIZE])
        return cls((vals[0], vals[1]), tuple(vals[2:]), address)


@dataclass(frozen=True, slots=True)
class AnalogLabelRequest:
    """``a``: ask for the 16-character label of analog value ``index`` (0..31)."""

    COMMAND: ClassVar[str] = "a"
    index: int
    address: int = Address.FLIGHTCTRL

    def frame(self) -> MkFrame:
        return MkFrame(self.address, self.COMMAND, bytes((_clamp(self.index, 0, 255),)))

    @classmethod
    def decode(cls, payload: bytes, address: int = Address.FLIGHTCTRL) -> AnalogLabelRequest:
        _need(payload, 1, "analog label request 'a'")
        return cls(payload[0], address)


@dataclass(frozen=True, slots=True)
class AnalogLabel:
    """``A``: index + 16-character label (ASCII/Latin-1, space padded; :attr:`text` strips)."""

    COMMAND: ClassVar[str] = "A"
    SIZE: ClassVar[int] = 17
    index: int
    label: str
    address: int = Address.FLIGHTCTRL

    @property
    def text(self) -> str:
        return self.label.rstrip(" \0")

    def payload(self) -> bytes:
        raw = self.label.encode("latin-1", "replace")[:16].ljust(16, b" ")
        return bytes((self.index & 0xFF,)) + raw

    def frame(self) -> MkFrame:
        return MkFrame(self.address, self.COMMAND, self.payload())

    @classmethod
    def decode(cls, payload: bytes, address: int = Address.FLIGHTCTRL) -> AnalogLabel:
        _need(payload, cls.SIZE, "analog label 'A'")
        return cls(payload[0], payload[1:17].decode("latin-1"), address)


@dataclass(frozen=True, slots=True)
class Reset:
    """``R``: reboot the board (the FlightCtrl's receive ISR triggers its watchdog on any valid
    frame with command ``R``); flashing tools send it to enter the bootloader."""

    COMMAND: ClassVar[str] = "R"
    address: int = Address.ANY

    def frame(self) -> MkFrame:
        return MkFrame(self.address, self.COMMAND)


@dataclass(frozen=True, slots=True)
class RedirectUart:
    """``u`` to the NaviCtrl: route its debug UART to the FlightCtrl (or MK3MAG / GPS).

    After :data:`NaviUart.FLIGHTCTRL` every byte goes straight through to the FlightCtrl, so a
    host connected to the NaviCtrl can use the FlightCtrl commands; send
    :data:`NAVICTRL_RETURN_SEQUENCE` (raw) to get the NaviCtrl back.
    """

    COMMAND: ClassVar[str] = "u"
    target: int = NaviUart.FLIGHTCTRL
    address: int = Address.NAVICTRL

    def frame(self) -> MkFrame:
        return MkFrame(self.address, self.COMMAND, bytes((int(self.target) & 0xFF,)))

    @classmethod
    def decode(cls, payload: bytes, address: int = Address.NAVICTRL) -> RedirectUart:
        _need(payload, 1, "UART redirect 'u'")
        return cls(payload[0], address)


Message = (
    VersionRequest
    | VersionInfo
    | ExternControl
    | ExternControlAck
    | DebugRequest
    | DebugData
    | AnalogLabelRequest
    | AnalogLabel
    | Reset
    | RedirectUart
)


def decode_message(frame: MkFrame, layout: ExternLayout = ExternLayout.LEGACY) -> Message | MkFrame:
    """Typed message for a known command, else the frame itself.

    ``layout`` selects the ExternControl structure (from :attr:`VersionInfo.extern_layout`).
    Raises FrameError when a known command's payload is too short.
    """
    c, p, a = frame.command, frame.payload, frame.address
    if c == "v":
        return VersionRequest(a)
    if c == "V":
        return VersionInfo.decode(p, a)
    if c == "b":
        return ExternControl.decode(p, layout)
    if c == "B":
        return ExternControlAck.decode(p, a)
    if c == "d":
        return DebugRequest.decode(p, a)
    if c == "D":
        return DebugData.decode(p, a)
    if c == "a":
        return AnalogLabelRequest.decode(p, a)
    if c == "A":
        return AnalogLabel.decode(p, a)
    if c == "R":
        return Reset(a)
    if c == "u" and a == Address.NAVICTRL:
        return RedirectUart.decode(p, a)
    return frame


def reset_frame(address: int = Address.ANY) -> bytes:
    """Encoded reset command (``#aR@S\\r`` for address 0)."""
    return Reset(address).frame().encode()


def version_request_frame(address: int = Address.FLIGHTCTRL) -> bytes:
    """Encoded version request (``#bv@x\\r`` for the FlightCtrl)."""
    return VersionRequest(address).frame().encode()
