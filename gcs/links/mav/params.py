"""The parameter protocol's value codec and parameter metadata (the one codec of ``gcs.links``).

PARAM_VALUE and PARAM_SET carry every value in a float32 field.  Integer parameters
(MAV_PARAM_TYPE UINT8 … INT32) travel in one of two encodings:

* ``bytewise`` — the integer's little-endian bytes in the float's four bytes, zero padded
  (PX4, QGroundControl, MAVSDK, and MAVProxy whenever the HEARTBEAT says PX4; advertised as
  MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE in AUTOPILOT_VERSION).  An INT32 4001 travels as
  the float with bits 0x00000FA1, an INT8 -1 as 0x000000FF.
* ``cast`` — the C conversion ``(float)value`` (ArduPilot; MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST).

Some bit patterns are signalling NaNs, which a conversion through a Python float quiets (bit 22
set), so the codec never lets a bytewise value pass through a float: :func:`encode_bits` gives the
32 bits to send (:func:`param_value_message` / :func:`param_set_message` pack them as they are)
and :func:`received_bits` reads them from a received frame's bytes.  Every integer of every type
round-trips exactly, including INT32 values in -2**23 .. -2**22 and UINT32 values above 2**31.

:class:`ParamMeta` is a parameter's metadata (type, range, unit, description) and
:meth:`ParamMeta.check` the one range check that vehicles (refusing a PARAM_SET) and the ground
(refusing before it sends) apply.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any, Literal

from pymavlink.dialects.v20 import common as _mv

ParamEncoding = Literal["cast", "bytewise"]
ParamValue = int | float

UINT8, INT8, UINT16, INT16, UINT32, INT32, UINT64, INT64, REAL32, REAL64 = range(1, 11)
INT_FORMATS: dict[int, str] = {
    UINT8: "<B", INT8: "<b", UINT16: "<H", INT16: "<h", UINT32: "<I", INT32: "<i",
}  # fmt: skip
PARAM_TYPE_NAMES: dict[int, str] = {
    UINT8: "UINT8", INT8: "INT8", UINT16: "UINT16", INT16: "INT16", UINT32: "UINT32",
    INT32: "INT32", UINT64: "UINT64", INT64: "INT64", REAL32: "REAL32", REAL64: "REAL64",
}  # fmt: skip
FLOAT32_MAX = 3.4028234663852886e38

CAP_PARAM_ENCODE_BYTEWISE = _mv.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
CAP_PARAM_ENCODE_C_CAST = _mv.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
_MAVLINK2_HEADER = 10  # bytes before the payload in a MAVLink 2 frame


def is_int_type(ptype: int) -> bool:
    return ptype in INT_FORMATS


def int_range(ptype: int) -> tuple[int, int]:
    """The values MAV_PARAM_TYPE ``ptype`` (an integer type) holds."""
    bits = 8 * struct.calcsize(INT_FORMATS[ptype])
    if INT_FORMATS[ptype].islower():
        return -(2 ** (bits - 1)), 2 ** (bits - 1) - 1
    return 0, 2**bits - 1


def float32(value: float) -> float:
    """``value`` rounded to the nearest float32; ValueError if it does not fit one."""
    v = float(value)
    if math.isfinite(v) and abs(v) > FLOAT32_MAX:
        raise ValueError(f"{value!r} is too large for a float32 (max ±{FLOAT32_MAX:.7g})")
    return struct.unpack("<f", struct.pack("<f", v))[0]


def encode_bits(value: ParamValue, ptype: int, encoding: ParamEncoding) -> int:
    """The 32 bits of the param_value field for ``value`` of MAV_PARAM_TYPE ``ptype``.

    ValueError for an integer outside its type, a non-integral value of an integer type or a
    real too large for a float32.
    """
    if not is_int_type(ptype):
        return struct.unpack("<I", struct.pack("<f", float32(value)))[0]
    if isinstance(value, float) and not value.is_integer():
        raise ValueError(f"{PARAM_TYPE_NAMES[ptype]} needs an integer, got {value!r}")
    ivalue = int(value)
    lo, hi = int_range(ptype)
    if not lo <= ivalue <= hi:
        raise ValueError(f"{ivalue} is out of range {lo}..{hi} of {PARAM_TYPE_NAMES[ptype]}")
    if encoding == "cast":
        return struct.unpack("<I", struct.pack("<f", float(ivalue)))[0]
    raw = struct.pack(INT_FORMATS[ptype], ivalue).ljust(4, b"\0")
    return struct.unpack("<I", raw)[0]


def decode_bits(bits: int, ptype: int, encoding: ParamEncoding) -> ParamValue:
    """Inverse of :func:`encode_bits`: the value that a param_value field's bits stand for."""
    raw = struct.pack("<I", bits & 0xFFFFFFFF)
    if not is_int_type(ptype):
        return struct.unpack("<f", raw)[0]
    if encoding == "cast":
        f = struct.unpack("<f", raw)[0]
        if not math.isfinite(f):
            return 0
        lo, hi = int_range(ptype)
        return min(max(round(f), lo), hi)
    fmt = INT_FORMATS[ptype]
    return struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0]


def encode_param(value: ParamValue, ptype: int, encoding: ParamEncoding) -> float:
    """The param_value float for ``value`` (for peers that set the field as a float).

    Exact except for bytewise values whose bits form a signalling NaN; send those with
    :func:`param_value_message` / :func:`param_set_message`.
    """
    return struct.unpack("<f", struct.pack("<I", encode_bits(value, ptype, encoding)))[0]


def decode_param(fvalue: float, ptype: int, encoding: ParamEncoding) -> ParamValue:
    """The value a param_value float stands for (see :func:`decode_message` for frames)."""
    return decode_bits(struct.unpack("<I", struct.pack("<f", fvalue))[0], ptype, encoding)


def received_bits(msg: Any) -> int:
    """The param_value field's 32 bits of a received PARAM_VALUE or PARAM_SET.

    From the frame's own bytes (the field opens both payloads; MAVLink 2 trims trailing zero
    bytes), so no NaN payload is lost; from the decoded float when there is no frame.
    """
    buf = getattr(msg, "_msgbuf", None)
    if buf is not None and len(buf) > _MAVLINK2_HEADER and buf[0] == 0xFD:
        plen = buf[1]
        payload = bytes(buf[_MAVLINK2_HEADER : _MAVLINK2_HEADER + plen]).ljust(4, b"\0")
        return struct.unpack("<I", payload[:4])[0]
    return struct.unpack("<I", struct.pack("<f", float(msg.param_value)))[0]


def decode_message(msg: Any, encoding: ParamEncoding) -> ParamValue:
    """The value of a received PARAM_VALUE / PARAM_SET under ``encoding``."""
    return decode_bits(received_bits(msg), int(msg.param_type), encoding)


def looks_bytewise(fvalue: float | int, ptype: int, *, bits: bool = False) -> bool | None:
    """Guess an integer value's encoding: True bytewise, False cast, None ambiguous (zero).

    A cast integer is an integral float; a bytewise one is a denormal, a NaN or non-integral.
    ``bits``: ``fvalue`` is the field's 32 bits rather than the float.
    """
    if not is_int_type(ptype):
        return None
    f = struct.unpack("<f", struct.pack("<I", int(fvalue)))[0] if bits else float(fvalue)
    if f == 0.0:
        return None
    if not math.isfinite(f) or not f.is_integer():
        return True
    return abs(f) < 1e-30


def _bits_float(bits: int) -> float:
    return struct.unpack("<f", struct.pack("<I", bits))[0]


class _RawParamValue(_mv.MAVLink_param_value_message):
    """PARAM_VALUE whose param_value is packed from its 32 bits (module docstring)."""

    def __init__(self, pid: bytes, bits: int, ptype: int, count: int, index: int) -> None:
        super().__init__(pid, _bits_float(bits), ptype, count, index)
        self._bits = bits

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        payload = struct.pack("<IHH16sB", self._bits, self.param_count, self.param_index,
                              self._param_id_raw, self.param_type)  # fmt: skip
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


class _RawParamSet(_mv.MAVLink_param_set_message):
    """PARAM_SET whose param_value is packed from its 32 bits (module docstring)."""

    def __init__(self, target_system: int, target_component: int, pid: bytes, bits: int,
                 ptype: int) -> None:  # fmt: skip
        super().__init__(target_system, target_component, pid, _bits_float(bits), ptype)
        self._bits = bits

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        payload = struct.pack("<IBB16sB", self._bits, self.target_system,
                              self.target_component, self._param_id_raw, self.param_type)  # fmt: skip
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


def param_value_message(
    name: str, value: ParamValue, ptype: int, count: int, index: int, encoding: ParamEncoding
) -> Any:
    """A PARAM_VALUE for ``value`` in ``encoding`` (packs the exact bits)."""
    bits = encode_bits(value, ptype, encoding)
    return _RawParamValue(name.encode(), bits, ptype, count, index)


def param_value_from_bits(
    name: str, bits: int, ptype: int, count: int, index: int
) -> Any:  # fmt: skip
    """A PARAM_VALUE whose param_value field is ``bits`` exactly (for a peer with its own
    encoder)."""
    return _RawParamValue(name.encode(), bits & 0xFFFFFFFF, ptype, count, index)


def param_set_message(
    target_system: int, target_component: int, name: str, value: ParamValue, ptype: int,
    encoding: ParamEncoding,
) -> Any:  # fmt: skip
    """A PARAM_SET of ``value`` in ``encoding`` (packs the exact bits)."""
    bits = encode_bits(value, ptype, encoding)
    return _RawParamSet(target_system, target_component, name.encode(), bits, ptype)


def param_id(msg: Any) -> str:
    """The parameter name of a PARAM_* message (NUL padding removed)."""
    pid = msg.param_id
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", "replace")
    return str(pid).split("\0", 1)[0]


def same_value(a: ParamValue, b: ParamValue, ptype: int) -> bool:
    """Whether a value read back equals the one written (REAL32: up to float32 rounding)."""
    if is_int_type(ptype):
        return int(a) == int(b)
    fa, fb = float(a), float(b)
    if math.isnan(fa) or math.isnan(fb):
        return math.isnan(fa) and math.isnan(fb)
    try:
        f32 = float32(fb)
    except ValueError:
        return False
    return fa == f32 or math.isclose(fa, fb, rel_tol=2e-7, abs_tol=1e-12)


@dataclass
class Param:
    """A parameter as read from a vehicle (value decoded)."""

    name: str
    value: ParamValue
    type: int
    index: int = -1
    count: int = 0

    @property
    def type_name(self) -> str:
        return PARAM_TYPE_NAMES.get(self.type, str(self.type))


# ---------------------------------------------------------------------------- metadata


@dataclass(frozen=True)
class ParamMeta:
    """One parameter's metadata: MAV_PARAM_TYPE, the accepted range [min, max], unit, text.

    ``min``/``max`` are inclusive; integer types also keep to their type's range.
    """

    name: str
    type: int
    min: float
    max: float
    unit: str = ""
    description: str = ""

    @property
    def type_name(self) -> str:
        return PARAM_TYPE_NAMES.get(self.type, str(self.type))

    def range_text(self) -> str:
        """``[min, max] unit`` as the one-line errors print it."""
        unit = f" {self.unit}" if self.unit and self.unit != "1" else ""
        return f"[{_num(self.min)}, {_num(self.max)}]{unit}"

    def check(self, value: float | int) -> str | None:
        """None if ``value`` may be set, else the reason (``NAME value outside [..] unit``)."""
        try:
            v = float(value)
        except (TypeError, ValueError, OverflowError):
            return f"{self.name} {value!r} is not a number"
        if math.isnan(v) or math.isinf(v):
            return f"{self.name} {_num(v)} is not a finite number"
        if is_int_type(self.type) and not v.is_integer():
            return f"{self.name} {_num(v)} is not an integer ({self.type_name})"
        if not self.min <= v <= self.max:
            return f"{self.name} {_num(v)} outside {self.range_text()}"
        if not is_int_type(self.type) and abs(v) > FLOAT32_MAX:
            return f"{self.name} {_num(v)} is too large for a float32"
        return None

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "type": self.type_name,
            "min": self.min,
            "max": self.max,
            "unit": self.unit,
            "description": self.description,
        }


def _num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e15 else f"{v:.7g}"


def meta_for(name: str, ptype: int, lo: float | None, hi: float | None, unit: str = "",
             description: str = "") -> ParamMeta:  # fmt: skip
    """A :class:`ParamMeta`; an open bound becomes the type's limit (float32 for reals)."""
    if is_int_type(ptype):
        tlo, thi = int_range(ptype)
    else:
        tlo, thi = -FLOAT32_MAX, FLOAT32_MAX
    return ParamMeta(name, ptype, tlo if lo is None else lo, thi if hi is None else hi, unit,
                     description)  # fmt: skip
