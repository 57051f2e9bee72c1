"""WPL 110 / planner JSON mission files, parameter files and parameter encodings."""

from __future__ import annotations

import json
import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.errors import DataError
from gcs.links.ground import decode_param, encode_param, looks_bytewise
from gcs.links.missions import (
    GLOBAL_FRAMES,
    WORKSPACE_M,
    Mission,
    MissionItem,
    format_plan_json,
    format_wpl,
    from_int_xy,
    parse_plan_json,
    parse_wpl,
    read_mission_file,
)
from gcs.paramdefs import PARAMS, ParamRow, format_param_file, parse_param_file

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, width=32)


@st.composite
def items(draw):
    frame = draw(st.sampled_from([0, 1, 2, 3, 6, 7, 8, 10, 20, 21]))
    if frame in GLOBAL_FRAMES:
        x = draw(st.floats(-90, 90, allow_nan=False))
        y = draw(st.floats(-180, 180, allow_nan=False))
    else:  # inside the workspace (WORKSPACE_M); frame 2 (mission) holds raw values
        x = draw(st.floats(-WORKSPACE_M, WORKSPACE_M, allow_nan=False))
        y = draw(st.floats(-WORKSPACE_M, WORKSPACE_M, allow_nan=False))
    z = draw(st.floats(-WORKSPACE_M, WORKSPACE_M, allow_nan=False, width=32))
    return MissionItem(
        command=draw(st.integers(0, 65535)),
        frame=frame,
        param1=draw(finite),
        param2=draw(finite),
        param3=draw(finite),
        param4=draw(st.one_of(finite, st.just(math.nan))),
        x=x,
        y=y,
        z=z,
        current=draw(st.booleans()),
        autocontinue=draw(st.booleans()),
    )


def _eq(a: MissionItem, b: MissionItem) -> bool:
    for k in ("param1", "param2", "param3", "param4", "x", "y", "z"):
        va, vb = getattr(a, k), getattr(b, k)
        if not (va == vb or (math.isnan(va) and math.isnan(vb))):
            return False
    return (a.command, a.frame, a.current, a.autocontinue) == (
        b.command,
        b.frame,
        b.current,
        b.autocontinue,
    )


@given(st.lists(items(), max_size=30))
def test_wpl_round_trip_is_exact(its):
    text = format_wpl(its)
    assert text.startswith("QGC WPL 110\n")
    back = parse_wpl(text)
    assert len(back) == len(its)
    assert all(_eq(a, b) for a, b in zip(its, back, strict=True))


@given(items())
def test_int_encoding_within_resolution(it):
    x, y = it.int_xy()
    bx, by = from_int_xy(it.frame, x, y)
    res = 1e-7 if it.frame in GLOBAL_FRAMES else (1.0 if it.frame == 2 else 1e-4)
    assert abs(bx - it.x) <= res / 2 + 1e-9 * abs(it.x)
    assert abs(by - it.y) <= res / 2 + 1e-9 * abs(it.y)


@given(st.lists(items(), min_size=1, max_size=10), st.data())
def test_corrupting_one_line_names_that_line(its, data):
    lines = format_wpl(its).splitlines()
    i = data.draw(st.integers(1, len(lines) - 1))
    kind = data.draw(st.sampled_from(["drop_field", "bad_number", "bad_index", "bad_frame"]))
    parts = lines[i].split("\t")
    if kind == "drop_field":
        parts = parts[:-1]
    elif kind == "bad_number":
        parts[4 + data.draw(st.integers(0, 6))] = "1.2.3"
    elif kind == "bad_index":
        parts[0] = str(int(parts[0]) + 5)
    else:
        parts[2] = "99"
    lines[i] = "\t".join(parts)
    with pytest.raises(DataError) as e:
        parse_wpl("\n".join(lines), "m.waypoints")
    assert f"m.waypoints:{i + 1}:" in str(e.value)


@settings(max_examples=200)
@given(st.text(max_size=300))
def test_arbitrary_text_never_crashes(text):
    try:
        out = parse_wpl("QGC WPL 110\n" + text, "f")
    except DataError as e:
        assert str(e).startswith("f:")
    else:
        assert all(isinstance(i, MissionItem) for i in out)


@pytest.mark.parametrize(
    "text,needle",
    [
        ("", "empty file"),
        ("QGC WPL 100\n", "unsupported version"),
        ("hello\n", "not a QGC WPL 110 file"),
        ("QGC WPL 110\n0 1 0 16 0 0 0 0 91 8 10 1\n", "latitude"),
        ("QGC WPL 110\n0 1 0 16 0 0 0 0 47 8 10 2\n", "autocontinue"),
        ("QGC WPL 110\n0 1 1 16 0 0 0 0 nan 0 0 1\n", "x must be a finite number"),
        ("QGC WPL 110\n0 1 1 16 0 0 0 0 inf 0 0 1\n", "must be finite"),
    ],
)
def test_specific_errors(text, needle):
    with pytest.raises(DataError, match=needle):
        parse_wpl(text, "x.txt")


def test_qgc_example_parses():
    text = (
        "QGC WPL 110\n"
        "0\t1\t0\t16\t0\t0\t0\t0\t47.3977419\t8.5455938\t488.0\t1\n"
        "1\t0\t3\t22\t15.0\t0\t0\tnan\t47.3979\t8.5457\t10.0\t1\n"
    )
    a, b = parse_wpl(text)
    assert a.current and not b.current
    assert b.command == 22 and b.param1 == 15.0 and math.isnan(b.param4)
    assert a.int_xy() == (473977419, 85455938)


def test_plan_json_shapes():
    doc = {
        "frame": "local_ned",
        "vehicles": [
            {"sysid": 1, "waypoints": [{"position_m": [1, 2, -1.5], "hold_s": 2, "yaw_deg": 90}]},
            {"sysid": 2, "waypoints": [[0, 0, -1], [3, 0, -1]]},
        ],
    }
    ms = parse_plan_json(json.dumps(doc))
    assert [m.sysid for m in ms] == [1, 2]
    w = ms[0].items[0]
    assert (w.x, w.y, w.z, w.param1, w.param4, w.frame) == (1, 2, -1.5, 2, 90, 1)
    assert math.isnan(ms[1].items[0].param4)
    [bare] = parse_plan_json("[[1,2,3]]")
    assert bare.sysid is None and bare.items[0].x == 1
    raw = format_plan_json([Mission(ms[0].items, 1)])
    [again] = parse_plan_json(raw)
    assert again.sysid == 1 and again.items[0].same_as(w)


@pytest.mark.parametrize(
    "text,needle",
    [
        ("{", "invalid JSON"),
        ('{"vehicles": [{"sysid": 1, "waypoints": [[1, 2]]}]}', r"waypoints\[0\]"),
        ('{"vehicles": [{"sysid": 1}]}', "no 'waypoints'"),
        ('{"vehicles": [{"waypoints": []}, {"waypoints": []}]}', "needs a sysid"),
        ('{"frame": "mars", "waypoints": []}', "unknown frame"),
        ('{"sysid": 1, "waypoints": [{"position_m": [0, 0, "x"]}]}', "finite number"),
    ],
)
def test_plan_json_errors(text, needle):
    with pytest.raises(DataError, match=needle):
        parse_plan_json(text, "plan.json")


def test_read_mission_file_errors(tmp_path):
    with pytest.raises(DataError, match="file not found"):
        read_mission_file(tmp_path / "none.waypoints")
    bad = tmp_path / "b.bin"
    bad.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(DataError, match="not UTF-8 text"):
        read_mission_file(bad)


# ---- parameter encodings (gcs.links.ground) and parameter files (gcs.paramdefs)

INT_TYPES = {1: (0, 255), 2: (-128, 127), 3: (0, 65535), 4: (-32768, 32767),
             5: (0, 2**32 - 1), 6: (-(2**31), 2**31 - 1)}  # fmt: skip


@given(st.sampled_from(sorted(INT_TYPES)), st.data())
def test_param_encodings_round_trip(ptype, data):
    lo, hi = INT_TYPES[ptype]
    v = data.draw(st.integers(lo, hi))
    f = encode_param(v, ptype, "bytewise")
    g = struct.unpack("<f", struct.pack("<f", f))[0]  # through a float32 field
    if not math.isnan(g):  # NaN payloads may not survive a float conversion
        assert decode_param(g, ptype, "bytewise") == v
    if abs(v) < 2**24:  # exactly representable in float32
        assert decode_param(encode_param(v, ptype, "cast"), ptype, "cast") == v


def test_known_encodings():
    # MAVSDK 4 sends an int32 4001 as the plain float 4001.0; read bytewise (the float's bits
    # as an int32) that is 1165627392
    assert decode_param(float(4001), 6, "bytewise") == 1165627392
    bw = encode_param(4001, 6, "bytewise")
    assert struct.pack("<f", bw) == struct.pack("<i", 4001)
    assert encode_param(4001, 6, "cast") == 4001.0
    assert looks_bytewise(bw, 6) is True
    assert looks_bytewise(4001.0, 6) is False
    assert looks_bytewise(0.0, 6) is None
    assert looks_bytewise(0.5, 9) is None
    with pytest.raises(Exception, match="out of range"):
        encode_param(300, 1, "cast")


def test_param_file_round_trip_and_errors():
    rows = [ParamRow(1, 1, "MPC_XY_VEL_MAX", 2.5, 9), ParamRow(2, 191, "PAT_ID", 3, 6)]
    back = parse_param_file(format_param_file(rows))
    assert [(r.sysid, r.component, r.name, r.value, r.type) for r in back] == [
        (1, 1, "MPC_XY_VEL_MAX", 2.5, 9),
        (2, 191, "PAT_ID", 3, 6),
    ]
    assert isinstance(back[1].value, int)
    [m] = parse_param_file("CTL_KP 0.4\n")
    assert m.sysid is None and m.value == 0.4
    for text, needle in [
        ("1\t1\tX\t1.5\t6\n", "integer parameter"),
        ("A B C\n", "expected 5 fields"),
        ("THIS_NAME_IS_WAY_TOO_LONG 1\n", "1..16 characters"),
        ("X abc\n", "must be a number"),
    ]:
        with pytest.raises(DataError, match=needle):
            parse_param_file(text, "p.params")


def test_parameter_table_names_are_short_and_unique():
    names = [p.name for p in PARAMS]
    assert len(names) == len(set(names))
    assert all(1 <= len(n) <= 16 for n in names)
