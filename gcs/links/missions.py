"""Mission files: the QGroundControl WPL 110 text format and the planners' JSON output.

A mission is a list of :class:`MissionItem` (MAVLink ``MISSION_ITEM`` fields).  Sequence numbers
are the list positions; files must number their items ``0, 1, 2, …``.

WPL 110 (as QGroundControl and MAVProxy write it)::

    QGC WPL 110
    <seq> <current> <frame> <command> <p1> <p2> <p3> <p4> <x/lat> <y/lon> <z/alt> <autocontinue>

fields separated by tabs (any whitespace is accepted when reading).  ``x``/``y`` are latitude and
longitude in degrees for global frames, or north/east (``MAV_FRAME_LOCAL_NED``) in metres for
local frames; ``z`` is altitude [m] (or down [m] in local NED frames, as MAVLink defines them).

Planner JSON: see :func:`parse_plan_json` (format of docs/PLANNERS.md; the reader also accepts a
bare list of waypoints).  Every reading error is a :class:`gcs.errors.DataError` naming the file
and line (WPL) or JSON path, e.g. ``plan.waypoints:4: expected 12 fields, got 11``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs.errors import DataError

WPL_HEADER = "QGC WPL 110"

# MAV_FRAME values (common.xml)
FRAME_GLOBAL = 0
FRAME_LOCAL_NED = 1
FRAME_MISSION = 2
FRAME_GLOBAL_RELATIVE_ALT = 3
FRAME_LOCAL_ENU = 4
FRAME_GLOBAL_INT = 5
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
FRAME_LOCAL_OFFSET_NED = 7
FRAME_BODY_NED = 8
FRAME_BODY_OFFSET_NED = 9
FRAME_GLOBAL_TERRAIN_ALT = 10
FRAME_GLOBAL_TERRAIN_ALT_INT = 11
FRAME_BODY_FRD = 12
FRAME_LOCAL_FRD = 20
FRAME_LOCAL_FLU = 21
GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})
"""Frames whose x/y are latitude/longitude in degrees (sent as degE7 in MISSION_ITEM_INT)."""
MAX_FRAME = 21

# MAV_CMD values used by the planners' JSON
CMD_NAV_WAYPOINT = 16
CMD_NAV_LOITER_TIME = 19
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22

_FRAME_NAMES = {
    "global": FRAME_GLOBAL,
    "global_relative_alt": FRAME_GLOBAL_RELATIVE_ALT,
    "local_ned": FRAME_LOCAL_NED,
    "local_offset_ned": FRAME_LOCAL_OFFSET_NED,
    "body_ned": FRAME_BODY_NED,
    "body_offset_ned": FRAME_BODY_OFFSET_NED,
    "local_frd": FRAME_LOCAL_FRD,
    "mission": FRAME_MISSION,
}


@dataclass(frozen=True)
class MissionItem:
    """One mission item (MAVLink MISSION_ITEM_INT fields, x/y as floats).

    x, y: latitude/longitude [deg] in global frames, north/east [m] in local NED frames;
    z: altitude [m] (global frames) or down [m] (local NED).  param1..4 depend on ``command``
    (for NAV_WAYPOINT: hold time [s], acceptance radius [m], pass radius [m], yaw [deg]).
    """

    command: int = CMD_NAV_WAYPOINT
    frame: int = FRAME_LOCAL_NED
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    current: bool = False
    autocontinue: bool = True

    def int_xy(self) -> tuple[int, int]:
        """x, y as MISSION_ITEM_INT sends them: degE7 (global), m*1e4 (local), raw (mission)."""
        return _to_int(self.frame, self.x), _to_int(self.frame, self.y)

    def same_as(self, other: MissionItem) -> bool:
        """Equal up to the resolution of MISSION_ITEM_INT (x/y) and float32 (params, z)."""

        def f32(a: float, b: float) -> bool:
            if math.isnan(a) or math.isnan(b):
                return math.isnan(a) and math.isnan(b)
            return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-6)

        return (
            self.command == other.command
            and self.frame == other.frame
            and bool(self.current) == bool(other.current)
            and bool(self.autocontinue) == bool(other.autocontinue)
            and self.int_xy() == other.int_xy()
            and all(
                f32(getattr(self, k), getattr(other, k))
                for k in ("param1", "param2", "param3", "param4", "z")
            )
        )


def _xy_scale(frame: int) -> float:
    if frame in GLOBAL_FRAMES:
        return 1e7
    if frame == FRAME_MISSION:
        return 1.0
    return 1e4


def _to_int(frame: int, v: float) -> int:
    if not math.isfinite(v):
        return 0
    n = round(v * _xy_scale(frame))
    return max(-(2**31), min(2**31 - 1, n))


def from_int_xy(frame: int, x: int, y: int) -> tuple[float, float]:
    """Inverse of :meth:`MissionItem.int_xy`."""
    s = _xy_scale(frame)
    return x / s, y / s


@dataclass
class Mission:
    """A mission for one vehicle (``sysid`` None = whichever vehicle it is uploaded to)."""

    items: list[MissionItem] = field(default_factory=list)
    sysid: int | None = None
    name: str = ""


# --------------------------------------------------------------------------------------------
# limits every mission file keeps (WPL and planner JSON alike)

WORKSPACE_M = 1e4
"""Largest |north|, |east|, |down| of a local-frame item [m]: 10 km, the range configs accept
for any length (gcs.units.physical_bound); a mission beyond it is a typo, not a flight."""
MAX_ALT_M = 1e5
"""Largest |altitude| of a global-frame item [m]."""
MAX_ITEMS = 65535
"""MISSION_COUNT is a uint16."""
_LOCAL_FRAMES = frozenset({1, 4, 7, 8, 9, 12, 20, 21})


def check_item(where: str, it: MissionItem) -> MissionItem:
    """``it`` unchanged if its position is finite, representable in MISSION_ITEM_INT and
    inside the workspace (local frames) or the globe (global frames); DataError naming
    ``where`` and the field otherwise.  Nothing is ever clamped."""
    positional = it.frame in GLOBAL_FRAMES or it.frame in _LOCAL_FRAMES
    for n, v in (("x", it.x), ("y", it.y), ("z", it.z)):
        if not math.isfinite(v) and (positional or n != "z"):
            raise DataError(f"{where}: {n} must be a finite number, got {v}")
    if it.frame in _LOCAL_FRAMES:
        for n, v in (("x", it.x), ("y", it.y), ("z", it.z)):
            if abs(v) > WORKSPACE_M:
                raise DataError(
                    f"{where}: {n} = {v:g} m outside the workspace (±{WORKSPACE_M:g} m)"
                )
    for n, v in (("x", it.x), ("y", it.y)):
        if abs(v * _xy_scale(it.frame)) >= 2**31:
            raise DataError(f"{where}: {n} = {v:g} out of range for frame {it.frame}")
    if it.frame in GLOBAL_FRAMES:
        if abs(it.x) > 90:
            raise DataError(f"{where}: latitude {it.x:g} outside -90..90")
        if abs(it.y) > 180:
            raise DataError(f"{where}: longitude {it.y:g} outside -180..180")
        if abs(it.z) > MAX_ALT_M:
            raise DataError(f"{where}: altitude {it.z:g} m outside ±{MAX_ALT_M:g} m")
    return it


_FENCED_FRAMES = frozenset({FRAME_LOCAL_NED, FRAME_LOCAL_ENU, FRAME_LOCAL_FRD, FRAME_LOCAL_FLU})
"""Frames whose x/y are horizontal positions from the local origin (not offsets, not body)."""


def outside_fence(items: Iterable[MissionItem], radius_m: float) -> tuple[int, float] | None:
    """(index, horizontal distance [m]) of the first local-frame item farther than
    ``radius_m`` from the local origin (the onboard geofence, FS_FENCE_R), or None."""
    for i, it in enumerate(items):
        if it.frame in _FENCED_FRAMES:
            d = math.hypot(it.x, it.y)
            if d > radius_m:
                return i, d
    return None


def check_mission(source: str, items: list[MissionItem], allow_empty: bool = False) -> None:
    """DataError ``source: …`` for a mission without items (unless ``allow_empty``: an empty
    upload clears the vehicle's mission) or with more than MISSION_COUNT can say."""
    if not items and not allow_empty:
        raise DataError(
            f"{source}: the mission has no items (uploading it would clear the vehicle's "
            "mission; use --allow-empty for that)"
        )
    if len(items) > MAX_ITEMS:
        raise DataError(f"{source}: {len(items)} items, more than a mission can hold ({MAX_ITEMS})")


# --------------------------------------------------------------------------------------------
# WPL 110


def _fmt(v: float) -> str:
    if math.isnan(v):
        return "nan"
    if float(v).is_integer() and abs(v) < 1e15:
        return f"{v:.6f}"
    return repr(float(v))


def format_wpl(items: Iterable[MissionItem]) -> str:
    """The items as WPL 110 text (tab separated, one line per item, trailing newline)."""
    lines = [WPL_HEADER]
    for seq, it in enumerate(items):
        fields = [
            str(seq),
            "1" if it.current else "0",
            str(it.frame),
            str(it.command),
            *(_fmt(v) for v in (it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z)),
            "1" if it.autocontinue else "0",
        ]
        lines.append("\t".join(fields))
    return "\n".join(lines) + "\n"


def write_wpl(path: str | Path, items: Iterable[MissionItem]) -> None:
    Path(path).write_text(format_wpl(items), encoding="utf-8")


def _int_field(where: str, name: str, text: str, lo: int, hi: int) -> int:
    try:
        value = int(text)
    except ValueError:
        try:
            f = float(text)
        except ValueError:
            raise DataError(f"{where}: {name} must be an integer, got {text!r}") from None
        if not f.is_integer():
            raise DataError(f"{where}: {name} must be an integer, got {text!r}") from None
        value = int(f)
    if not lo <= value <= hi:
        raise DataError(f"{where}: {name} must be in {lo}..{hi}, got {value}")
    return value


def _float_field(where: str, name: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise DataError(f"{where}: {name} must be a number, got {text!r}") from None
    if math.isinf(value):
        raise DataError(f"{where}: {name} must be finite, got {text!r}")
    return value


_WPL_NAMES = ("param1", "param2", "param3", "param4", "x", "y", "z")


def parse_wpl(text: str, source: str = "<mission>") -> list[MissionItem]:
    """Parse WPL 110 text; raise DataError ``source:LINE: what`` on the first problem."""
    lines = text.splitlines()
    first = next((i for i, ln in enumerate(lines) if ln.strip()), None)
    if first is None:
        raise DataError(f"{source}: empty file (expected the header {WPL_HEADER!r})")
    header = lines[first].strip()
    if header != WPL_HEADER:
        if header.startswith("QGC WPL"):
            raise DataError(
                f"{source}:{first + 1}: unsupported version {header!r} (expected {WPL_HEADER!r})"
            )
        raise DataError(
            f"{source}:{first + 1}: not a QGC WPL 110 file (first line {header[:40]!r})"
        )
    items: list[MissionItem] = []
    for lineno, raw in enumerate(lines[first + 1 :], start=first + 2):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        where = f"{source}:{lineno}"
        parts = line.split()
        if len(parts) != 12:
            raise DataError(f"{where}: expected 12 fields, got {len(parts)}")
        seq = _int_field(where, "index", parts[0], 0, 65535)
        if seq != len(items):
            raise DataError(f"{where}: item index {seq}, expected {len(items)}")
        current = _int_field(where, "current", parts[1], 0, 1)
        frame = _int_field(where, "frame", parts[2], 0, MAX_FRAME)
        command = _int_field(where, "command", parts[3], 0, 65535)
        values = [_float_field(where, n, t) for n, t in zip(_WPL_NAMES, parts[4:11], strict=True)]
        autocontinue = _int_field(where, "autocontinue", parts[11], 0, 1)
        items.append(
            check_item(
                where,
                MissionItem(
                    command=command,
                    frame=frame,
                    param1=values[0],
                    param2=values[1],
                    param3=values[2],
                    param4=values[3],
                    x=values[4],
                    y=values[5],
                    z=values[6],
                    current=bool(current),
                    autocontinue=bool(autocontinue),
                ),
            )
        )
    return items


# --------------------------------------------------------------------------------------------
# planner JSON


def _num(where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise DataError(f"{where}: expected a finite number, got {v!r}")
    return float(v)


def _vec(where: str, v: Any, n: int) -> list[float]:
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise DataError(f"{where}: expected a list of {n} numbers, got {v!r}")
    return [_num(f"{where}[{i}]", x) for i, x in enumerate(v)]


def _waypoint_item(where: str, wp: Any, frame: int) -> MissionItem:
    """A planner waypoint → NAV_WAYPOINT (or the command named in ``command``)."""
    if isinstance(wp, (list, tuple)):
        n, e, d = _vec(where, wp, 3)
        return check_item(
            where,
            MissionItem(command=CMD_NAV_WAYPOINT, frame=frame, param4=math.nan, x=n, y=e, z=d),
        )
    if not isinstance(wp, Mapping):
        raise DataError(f"{where}: expected a waypoint object or [n, e, d], got {wp!r}")
    pos = next((wp[k] for k in ("position_m", "ned_m", "position") if k in wp), None)
    if pos is None:
        raise DataError(f"{where}: waypoint has no position_m")
    n, e, d = _vec(f"{where}.position_m", pos, 3)
    command = wp.get("command", CMD_NAV_WAYPOINT)
    if isinstance(command, str):
        names = {
            "waypoint": CMD_NAV_WAYPOINT,
            "takeoff": CMD_NAV_TAKEOFF,
            "land": CMD_NAV_LAND,
            "loiter_time": CMD_NAV_LOITER_TIME,
        }
        if command.lower() not in names:
            raise DataError(
                f"{where}.command: unknown command {command!r} (one of {sorted(names)})"
            )
        command = names[command.lower()]
    elif isinstance(command, bool) or not isinstance(command, int) or not 0 <= command < 65536:
        raise DataError(f"{where}.command: expected a MAV_CMD number or name, got {command!r}")
    hold = _num(f"{where}.hold_s", wp.get("hold_s", 0.0))
    radius = _num(f"{where}.acceptance_radius_m", wp.get("acceptance_radius_m", 0.0))
    yaw = wp.get("yaw_deg")
    yaw_v = math.nan if yaw is None else _num(f"{where}.yaw_deg", yaw)
    return check_item(
        where,
        MissionItem(
            command=command, frame=frame, param1=hold, param2=radius, param4=yaw_v, x=n, y=e, z=d
        ),
    )


def _frame_of(where: str, v: Any) -> int:
    if v is None:
        return FRAME_LOCAL_NED
    if isinstance(v, str):
        if v.lower() not in _FRAME_NAMES:
            raise DataError(f"{where}: unknown frame {v!r} (one of {sorted(_FRAME_NAMES)})")
        return _FRAME_NAMES[v.lower()]
    if isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= MAX_FRAME:
        return v
    raise DataError(f"{where}: expected a frame name or MAV_FRAME number, got {v!r}")


def _at(where: str, field: str) -> str:
    """Where a field is: ``FILE: field`` at the top level (``where`` = ``FILE:``), else
    ``where.field``."""
    return f"{where} {field}" if where.endswith(":") else f"{where}.{field}"


def _mission_from(where: str, obj: Any, frame: int) -> Mission:
    here = where.removesuffix(":")
    if isinstance(obj, list):
        sep = " " if where.endswith(":") else ""
        return Mission([_waypoint_item(f"{where}{sep}[{i}]", w, frame) for i, w in enumerate(obj)])
    if not isinstance(obj, Mapping):
        raise DataError(f"{here}: expected an object or a list of waypoints")
    frame = _frame_of(_at(where, "frame"), obj.get("frame")) if "frame" in obj else frame
    sysid = obj.get("sysid")
    if sysid is not None and (isinstance(sysid, bool) or not isinstance(sysid, int)):
        raise DataError(f"{_at(where, 'sysid')}: expected an integer, got {sysid!r}")
    if sysid is not None and not 1 <= sysid <= 255:
        raise DataError(f"{_at(where, 'sysid')}: must be in 1..255, got {sysid}")
    if "items" in obj:  # raw mission items
        raw = obj["items"]
        if not isinstance(raw, list):
            raise DataError(f"{_at(where, 'items')}: expected a list")
        items = [_raw_item(_at(where, f"items[{i}]"), r) for i, r in enumerate(raw)]
    else:
        key = next((k for k in ("waypoints", "path", "path_m") if k in obj), None)
        if key is None:
            hint = (
                " (a planner's --json result is not a mission file: write the missions with "
                "gcs plan coverage|formation … --missions FILE)"
                if "planner" in obj and "vehicles" not in obj
                else ""
            )
            raise DataError(f"{here}: no 'waypoints' (or 'items') list{hint}")
        wps = obj[key]
        if not isinstance(wps, list):
            raise DataError(f"{_at(where, key)}: expected a list")
        items = [_waypoint_item(_at(where, f"{key}[{i}]"), w, frame) for i, w in enumerate(wps)]
    return Mission(items=items, sysid=sysid, name=str(obj.get("name", "")))


_RAW_FIELDS = ("param1", "param2", "param3", "param4", "x", "y", "z")


def _raw_item(where: str, r: Any) -> MissionItem:
    if not isinstance(r, Mapping):
        raise DataError(f"{where}: expected an object")
    unknown = set(r) - {*_RAW_FIELDS, "command", "frame", "current", "autocontinue", "seq"}
    if unknown:
        raise DataError(f"{where}: unknown field {sorted(unknown)[0]!r}")
    kw: dict[str, Any] = {}
    for k in _RAW_FIELDS:
        if k in r:
            kw[k] = math.nan if r[k] is None else _num(f"{where}.{k}", r[k])
    cmd = r.get("command", CMD_NAV_WAYPOINT)
    if isinstance(cmd, bool) or not isinstance(cmd, int) or not 0 <= cmd < 65536:
        raise DataError(f"{where}.command: expected a MAV_CMD number, got {cmd!r}")
    kw["command"] = cmd
    kw["frame"] = _frame_of(f"{where}.frame", r.get("frame"))
    kw["current"] = bool(r.get("current", False))
    kw["autocontinue"] = bool(r.get("autocontinue", True))
    return check_item(where, MissionItem(**kw))


def parse_plan_json(text: str, source: str = "<plan>") -> list[Mission]:
    """Read the planners' JSON mission output (docs/PLANNERS.md) into one Mission per vehicle.

    Accepted shapes (frame default ``local_ned``; positions ``[north, east, down]`` in metres)::

        {"frame": "local_ned", "vehicles": [{"sysid": 1, "waypoints": [{"position_m": [n,e,d],
          "hold_s": 0, "yaw_deg": 90, "acceptance_radius_m": 0.3}, …]}, …]}
        {"sysid": 1, "waypoints": [[n, e, d], …]}          # one vehicle
        [[n, e, d], …]                                      # one vehicle, bare path
        {"vehicles": [{"sysid": 1, "items": [{"command": 16, "x": …}, …]}]}   # raw items

    ``yaw_deg`` missing → NaN (MAVLink: keep the current heading).
    """
    from gcs.inputs import parse_json

    doc = parse_json(text, source)  # nesting limit; DataError FILE:LINE:COL: invalid JSON
    frame = FRAME_LOCAL_NED
    if isinstance(doc, Mapping):
        frame = _frame_of(f"{source}: frame", doc.get("frame"))
        if "vehicles" in doc:
            vs = doc["vehicles"]
            if isinstance(vs, Mapping):  # {"1": {...}} keyed by sysid
                out = []
                for k, v in vs.items():
                    m = _mission_from(f"{source}: vehicles.{k}", v, frame)
                    if m.sysid is None:
                        if not str(k).isdigit():
                            raise DataError(f"{source}: vehicles.{k}: key must be a sysid")
                        m.sysid = int(k)
                    out.append(m)
                return out
            if not isinstance(vs, list):
                raise DataError(f"{source}: vehicles: expected a list")
            missions = [
                _mission_from(f"{source}: vehicles[{i}]", v, frame) for i, v in enumerate(vs)
            ]
            if len(missions) > 1 and any(m.sysid is None for m in missions):
                raise DataError(f"{source}: vehicles: every entry needs a sysid")
            return missions
    return [_mission_from(f"{source}: $", doc, frame)]  # JSONPath root: FILE: $.waypoints[0]


def format_plan_json(missions: Iterable[Mission]) -> str:
    """Missions as raw-item planner JSON (what ``gcs mission download -o X.json`` writes)."""

    def item(it: MissionItem) -> dict[str, Any]:
        d: dict[str, Any] = {"command": it.command, "frame": it.frame}
        for k in _RAW_FIELDS:
            v = getattr(it, k)
            d[k] = None if math.isnan(v) else v
        d["current"] = it.current
        d["autocontinue"] = it.autocontinue
        return d

    doc = {
        "vehicles": [
            {"sysid": m.sysid, "name": m.name, "items": [item(i) for i in m.items]}
            for m in missions
        ]
    }
    return json.dumps(doc, indent=1) + "\n"


def read_mission_file(path: str | Path, *, allow_empty: bool = False) -> list[Mission]:
    """Read a ``.waypoints``/``.txt`` WPL 110 file or a ``.json`` planner file through the
    input gate (gcs.inputs: regular file, size limit, JSON nesting limit).

    The format is chosen by content (a WPL file starts with ``QGC WPL``), not by extension.
    A mission without items is a DataError unless ``allow_empty`` (:func:`check_mission`).
    """
    from gcs.inputs import read_text

    text = read_text(path, "mission")
    stripped = text.lstrip()
    if stripped.startswith(("{", "[")):
        missions = parse_plan_json(text, str(path))
    else:
        missions = [Mission(items=parse_wpl(text, str(path)))]
    if not missions and not allow_empty:
        raise DataError(f"{path}: no missions in the file (use --allow-empty to clear)")
    for m in missions:
        who = f"{path}: vehicle {m.sysid}" if m.sysid is not None else str(path)
        check_mission(who, m.items, allow_empty)
    return missions
