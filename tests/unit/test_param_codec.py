"""The parameter-value codecs against third-party decoding: the ground's one codec
(gcs.links.mav.params) and the simulator's own (gcs.sim_vehicle.px4_params), through real
MAVLink 2 frames parsed by pymavlink, decoded the way MAVProxy's param module decodes a PX4
vehicle's PARAM_VALUE (MAVProxy/modules/mavproxy_param.py: the float packed big-endian, the
integer unpacked from its low bytes), every integer type including negatives and UINT32 above
2**31; metadata range checks (hypothesis)."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega, common

from gcs.links.mav import params as mp
from gcs.sim_vehicle import px4_params as sp

RANGES = {1: (0, 255), 2: (-128, 127), 3: (0, 65535), 4: (-32768, 32767),
          5: (0, 2**32 - 1), 6: (-(2**31), 2**31 - 1)}  # fmt: skip
_MAVPROXY_FMT = {1: (">B", 3), 2: (">b", 3), 3: (">H", 2), 4: (">h", 2), 5: (">I", 0), 6: (">i", 0)}
_vehicle = common.MAVLink(None, srcSystem=1, srcComponent=1)


def _parse(buf: bytes):
    return ardupilotmega.MAVLink(None).parse_char(bytearray(buf))


def mavproxy_decode(m) -> int:
    """MAVProxy's rule for a PX4 vehicle's integer PARAM_VALUE (module docstring)."""
    fmt, start = _MAVPROXY_FMT[m.param_type]
    return struct.unpack(fmt, struct.pack(">f", m.param_value)[start:])[0]


def _float_survives(bits: int) -> bool:
    """Whether these bits survive a conversion through a Python float (not a signalling NaN)."""
    f = struct.unpack("<f", struct.pack("<I", bits))[0]
    return struct.unpack("<I", struct.pack("<f", f))[0] == bits


int_values = st.sampled_from(sorted(RANGES)).flatmap(
    lambda t: st.tuples(st.just(t), st.integers(*RANGES[t]))
)


@given(int_values)
def test_links_codec_bytewise_through_pymavlink(tv):
    ptype, v = tv
    buf = mp.param_value_message("P", v, ptype, 1, 0, "bytewise").pack(_vehicle)
    m = _parse(buf)
    assert (m.param_id, m.param_type) == ("P", ptype)
    assert mp.decode_message(m, "bytewise") == v  # exact, from the frame's bits
    if _float_survives(mp.encode_bits(v, ptype, "bytewise")):
        assert mavproxy_decode(m) == v
        assert mp.decode_param(m.param_value, ptype, "bytewise") == v
    # a PARAM_SET the ground sends decodes the same at the vehicle
    s = _parse(mp.param_set_message(1, 1, "P", v, ptype, "bytewise").pack(_vehicle))
    assert mp.decode_message(s, "bytewise") == v


@given(int_values)
def test_links_codec_cast(tv):
    ptype, v = tv
    m = _parse(mp.param_value_message("P", v, ptype, 1, 0, "cast").pack(_vehicle))
    if abs(v) <= 2**24:  # float32 holds every integer up to 2**24
        assert m.param_value == float(v)
        assert mp.decode_message(m, "cast") == v


@given(int_values)
def test_simulator_codec_bytewise_through_pymavlink(tv):
    ptype, v = tv
    bits = sp.encode_bits(v, ptype)
    assert bits == mp.encode_bits(v, ptype, "bytewise")  # two implementations agree
    m = _parse(mp.param_value_from_bits("P", bits, ptype, 1, 0).pack(_vehicle))
    assert sp.decode_bits(mp.received_bits(m), ptype) == v
    if _float_survives(bits):
        assert mavproxy_decode(m) == v


def test_known_values():
    # MAVSDK 4 sends an int32 4001 as the plain float 4001.0; read bytewise (the float's bits
    # as an int32) that is 1165627392
    assert mp.decode_param(4001.0, mp.INT32, "bytewise") == 1165627392
    assert mp.encode_bits(4001, mp.INT32, "bytewise") == 0x0FA1
    assert mp.encode_bits(-1, mp.INT8, "bytewise") == 0xFF  # zero padded, not sign extended
    assert mp.encode_bits(-2, mp.INT16, "bytewise") == 0xFFFE
    assert mp.encode_bits(3_000_000_000, mp.UINT32, "bytewise") == 3_000_000_000
    for bad in ((256, mp.UINT8), (-1, mp.UINT32), (2**31, mp.INT32), (2.5, mp.INT32)):
        with pytest.raises(ValueError):
            mp.encode_bits(bad[0], bad[1], "bytewise")
    with pytest.raises(ValueError, match="too large for a float32"):
        mp.encode_bits(1e40, mp.REAL32, "bytewise")


@given(st.floats(width=32, allow_nan=False, allow_infinity=False))
def test_reals_are_float32(x):
    for enc in ("cast", "bytewise"):
        m = _parse(mp.param_value_message("R", x, mp.REAL32, 1, 0, enc).pack(_vehicle))
        assert m.param_value == x and mp.decode_message(m, enc) == x
    assert sp.decode_bits(sp.encode_bits(x, mp.REAL32), mp.REAL32) == x


# ---- metadata: every parameter of the simulated autopilot refuses what is outside its range


@given(st.sampled_from(sorted(sp.META)), st.floats(allow_nan=True, allow_infinity=True))
def test_simulator_metadata_refuses_outside_the_range(name, x):
    meta = sp.META[name]
    why = meta.check(x)
    inside = math.isfinite(x) and meta.min <= x <= meta.max
    if mp.is_int_type(meta.type):
        inside = inside and float(x).is_integer()
    assert (why is None) == inside, (name, x, why)
    store = sp.ParamStore(sp.default_params(1, 0.5, 0.5), None)
    old = store.get(name)
    assert (store.set(name, x) is None) == inside
    if not inside:
        assert store.get(name) == old and why.startswith(f"{name} ")
    integral = not mp.is_int_type(meta.type) or float(x).is_integer()
    if math.isfinite(x) and (x < meta.min or x > meta.max) and integral:
        assert why.endswith(f"outside {meta.range_text()}")


def test_defaults_are_inside_their_ranges():
    for name, (value, ptype) in sp.default_params(7, 0.55, 0.5).items():
        assert sp.META[name].type == ptype and sp.META[name].check(value) is None, name
