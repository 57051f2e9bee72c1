"""The input gate (gcs.inputs) and the physical ranges of config floats (gcs.config)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs import inputs
from gcs.inputs import MAX_DEPTH, InputError
from gcs.units import check_physical, physical_bound


def test_limit_is_inclusive_and_one_more_byte_is_refused(tmp_path: Path, monkeypatch):
    monkeypatch.setitem(inputs.LIMITS, "key", 10)
    p = tmp_path / "k"
    p.write_bytes(b"x" * 10)
    assert inputs.read_bytes(p, "key") == b"x" * 10
    p.write_bytes(b"x" * 11)
    with pytest.raises(InputError, match=r"^.*/k: 11 bytes, larger than the 10 bytes limit"):
        inputs.read_bytes(p, "key")


@pytest.mark.parametrize(
    ("path", "why"),
    [("/dev/zero", "a character device"), ("/", "a folder"), ("/no/such", "file not found")],
)
def test_non_regular_files_are_refused_without_reading(path: str, why: str):
    with pytest.raises(InputError) as e:
        inputs.read_bytes(path, "config")
    assert str(e.value).startswith(f"{path}: ") and why in str(e.value)
    assert "\n" not in str(e.value)


def _nested(depth: int, fmt: str) -> str:
    if fmt == "toml":
        return "a = " + "[" * depth + "]" * depth + "\n"
    return "[" * depth + "]" * depth


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 200), st.sampled_from(["toml", "json", "yaml"]))
def test_nesting_is_accepted_exactly_up_to_the_limit(depth: int, fmt: str):
    text = _nested(depth, fmt)
    parse = {"toml": inputs.parse_toml, "json": inputs.parse_json, "yaml": inputs.parse_yaml}[fmt]
    # a TOML document adds one level (its table) around the array
    levels = depth + (1 if fmt == "toml" else 0)
    if levels <= MAX_DEPTH:
        parse(text, "f")
    else:
        with pytest.raises(InputError, match=f"^f: nested deeper than {MAX_DEPTH} levels$"):
            parse(text, "f")


@settings(max_examples=60, deadline=None)
@given(st.text(max_size=200))
def test_any_text_parses_or_gives_one_line_naming_the_file(text: str):
    for parse in (inputs.parse_toml, inputs.parse_json, inputs.parse_yaml):
        try:
            parse(text, "some/file")
        except InputError as e:
            assert str(e).startswith("some/file") and "\n" not in str(e)


def test_yaml_error_has_line_and_column():
    with pytest.raises(InputError, match=r"^c\.yaml:3:1: invalid YAML: .*flow sequence"):
        inputs.parse_yaml("a: 1\nb: [1, 2\n", "c.yaml")


def test_yaml_alias_bomb_is_refused():
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, 7)]
    with pytest.raises(InputError, match="more than 1000000 values"):
        inputs.parse_yaml("\n".join(lines), "bomb.yaml")


def test_json_error_names_line_and_column():
    with pytest.raises(InputError, match=r"^m\.json:2:1: invalid JSON"):
        inputs.parse_json('{"a": 1,\n}', "m.json")
    assert inputs.parse_json(json.dumps({"a": [1, 2]}), "m.json") == {"a": [1, 2]}


@given(st.floats(allow_nan=False, allow_infinity=False), st.sampled_from(
    ["position_m", "duration_s", "yaw_deg", "rate_hz", "mass_kg", "gain"]))  # fmt: skip
def test_physical_bound_by_unit_suffix(x: float, name: str):
    bound, _ = physical_bound(name)
    if abs(x) <= bound:
        assert check_physical(x, name) == x
        assert check_physical((0.0, x), name) == (0.0, x)
    else:
        with pytest.raises(ValueError, match="not a physical value"):
            check_physical((0.0, x), name)


def test_suffixes_pick_the_longest_unit():
    assert physical_bound("speed_m_s")[1] == "m/s" and physical_bound("x_m")[1] == "m"
    assert physical_bound("stick_per_rad")[0] > 1e3  # stick units per radian, not an angle
    assert math.isclose(physical_bound("yaw_deg")[0], 360.0)
