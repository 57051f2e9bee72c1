"""Export an onboard experiment log (:mod:`gcs.onboard.logs` columns) for replay tools.

* :func:`write_csv` — one CSV per vehicle, time in the first column ``t_s`` [s]: PlotJuggler's
  CSV loader plots every other column against it.
* :func:`write_mcap` — one MCAP file per vehicle with JSON-encoded channels (Foxglove and
  PlotJuggler open it):

  - ``/NAME/log`` (schema ``gcs.OnboardLog``): every column of a row, numbers and the mode;
  - ``/NAME/estimate`` (``foxglove.PoseInFrame``, frame ``odom_enu``): the onboard estimate
    of the position in its odometry frame O with the board's attitude;
  - ``/NAME/truth`` (``foxglove.PoseInFrame``, frame ``world_enu``): the simulator's true
    pose, where the log has it.

  Poses are converted from the log's NED/FRD to the ENU/FLU convention the 3-D panels of
  these tools assume (x east, y north, z up).  Message times are the log's ``t_s``
  (nanoseconds), so every channel of a vehicle shares its time axis.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

Columns = Mapping[str, Sequence[Any]]
"""Column name → values, one per row (``read_experiment_log``); ``t_s`` is required."""

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer"}},
}
_VEC3 = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in ("x", "y", "z")},
}
_QUAT = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in ("x", "y", "z", "w")},
}
POSE_IN_FRAME_SCHEMA: dict[str, Any] = {
    "title": "foxglove.PoseInFrame",
    "description": "A timestamped pose for an object or reference frame in 3D space",
    "$comment": "Subset of the Foxglove schema foxglove.PoseInFrame (JSON encoding).",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "pose": {
            "type": "object",
            "title": "foxglove.Pose",
            "properties": {"position": _VEC3, "orientation": _QUAT},
        },
    },
}

_NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_FRD_TO_FLU = np.diag([1.0, -1.0, -1.0])


def _euler_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation matrix R = Rz(yaw) Ry(pitch) Rx(roll) (body to world)."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])  # fmt: skip


def _quaternion(r: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w), w >= 0, of a rotation matrix (Shepperd: the largest diagonal term)."""
    t = np.trace(r)
    k = int(np.argmax([t, r[0, 0], r[1, 1], r[2, 2]]))
    if k == 0:
        s = 2.0 * math.sqrt(1.0 + t)
        q = ((r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4)
    else:
        i, j, m = (k - 1, k % 3, (k + 1) % 3)
        s = 2.0 * math.sqrt(1.0 + r[i, i] - r[j, j] - r[m, m])
        v = [0.0, 0.0, 0.0]
        v[i], v[j], v[m] = s / 4, (r[j, i] + r[i, j]) / s, (r[m, i] + r[i, m]) / s
        q = (v[0], v[1], v[2], (r[m, j] - r[j, m]) / s)
    sign = -1.0 if q[3] < 0 else 1.0
    return tuple(float(sign * x) for x in q)  # type: ignore[return-value]


def quaternion_enu_flu(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Orientation (x, y, z, w) of body FLU in ENU from roll, pitch, yaw [rad] of FRD in NED."""
    return _quaternion(_NED_TO_ENU @ _euler_zyx(roll, pitch, yaw) @ _FRD_TO_FLU)


def _num(v: Any) -> float | None:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _pose(cols: Columns, i: int, pos: tuple[str, str, str], att: tuple[str, str, str]) -> Any:
    """(position ENU, quaternion) of row ``i``, or None when the position is unknown."""
    n, e, d = (_num(cols[k][i]) if k in cols else None for k in pos)
    if n is None or e is None or d is None:
        return None
    r, p, y = ((_num(cols[k][i]) if k in cols else None) or 0.0 for k in att)
    return {"x": e, "y": n, "z": -d}, quaternion_enu_flu(r, p, y)


def _stamp(t_s: float) -> tuple[int, dict[str, int]]:
    ns = max(0, round(t_s * 1e9))
    return ns, {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def write_csv(path: str | Path, cols: Columns) -> int:
    """Write ``cols`` as CSV (``t_s`` first, empty cells for unknown values); rows written."""
    names = ["t_s", *(k for k in cols if k != "t_s")]
    n = len(cols["t_s"])
    with Path(path).open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(names)
        for i in range(n):
            row = []
            for k in names:
                v = cols[k][i]
                x = _num(v) if not isinstance(v, str) else None
                row.append(v if isinstance(v, str) else ("" if x is None else f"{x:.9g}"))
            w.writerow(row)
    return n


def _log_schema(cols: Columns) -> dict[str, Any]:
    props = {k: {"type": "string"} if k == "mode" else {"type": ["number", "null"]} for k in cols}
    return {"title": "gcs.OnboardLog", "type": "object", "properties": props}


def write_mcap(path: str | Path, name: str, cols: Columns) -> dict[str, int]:
    """Write one vehicle's log as MCAP (module docstring); messages written per topic."""
    from mcap.writer import Writer

    topics = {
        f"/{name}/log": ("gcs.OnboardLog", _log_schema(cols)),
        f"/{name}/estimate": ("foxglove.PoseInFrame", POSE_IN_FRAME_SCHEMA),
        f"/{name}/truth": ("foxglove.PoseInFrame", POSE_IN_FRAME_SCHEMA),
    }
    sources = {
        f"/{name}/estimate": (("pos_n_o_m", "pos_e_o_m", "pos_d_o_m"),
                              ("tel_roll_rad", "tel_pitch_rad", "tel_yaw_rad"), "odom_enu"),
        f"/{name}/truth": (("truth_n_m", "truth_e_m", "truth_d_m"),
                           ("truth_roll_rad", "truth_pitch_rad", "truth_yaw_rad"), "world_enu"),
    }  # fmt: skip
    for topic, (pos, _att, _frame) in list(sources.items()):  # no such column: no channel
        if not any(_num(x) is not None for x in cols.get(pos[0], ())):
            del sources[topic], topics[topic]
    counts = dict.fromkeys(topics, 0)
    with Path(path).open("wb") as f:
        w = Writer(f)
        w.start(profile="", library="gcs")
        chan = {}
        for topic, (schema_name, schema) in topics.items():
            sid = w.register_schema(
                name=schema_name, encoding="jsonschema", data=json.dumps(schema).encode()
            )
            chan[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        seq = 0
        for i, t in enumerate(cols["t_s"]):
            ts = _num(t)
            if ts is None:
                continue
            ns, stamp = _stamp(ts)
            msgs: dict[str, Any] = {
                f"/{name}/log": {k: (v[i] if k == "mode" else _num(v[i])) for k, v in cols.items()}
            }
            for topic, (pos, att, frame) in sources.items():
                pose = _pose(cols, i, pos, att)
                if pose is not None:
                    p, q = pose
                    msgs[topic] = {
                        "timestamp": stamp,
                        "frame_id": frame,
                        "pose": {
                            "position": p,
                            "orientation": dict(zip("xyzw", q, strict=True)),
                        },
                    }
            for topic, m in msgs.items():
                w.add_message(
                    chan[topic], log_time=ns, publish_time=ns, sequence=seq,
                    data=json.dumps(m).encode(),
                )  # fmt: skip
                seq += 1
                counts[topic] += 1
        w.finish()
    return counts
