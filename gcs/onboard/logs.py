"""Run logs of the onboard process.

* :class:`TlogWriter` — a MAVLink telemetry log in pymavlink's ``.tlog`` format: for each
  frame an 8-byte big-endian time stamp (POSIX microseconds, from the run's Clock
  ``wall_time()``) followed by the raw MAVLink frame.  ``mavlogdump.py``, ``mavloss.py``,
  ``mavutil.mavlink_connection(path)`` and MAVExplorer read it.  It holds frames exactly as they
  went over a link — never re-encoded: every frame the process sent to and received from the
  ground (sent ones as packed by the ground link's one encoder, so the sequence numbers are
  the link's), every frame received from a MAVLink autopilot (ATTITUDE, DISTANCE_SENSOR,
  OPTICAL_FLOW, SYS_STATUS, HEARTBEAT, COMMAND_ACK, …) and from a PX4Flow on its own port.
  What the process sends to its autopilot (SET_ATTITUDE_TARGET, its commands) is not in it:
  those frames carry the same system and component ids as the ground link's but the autopilot
  link's sequence numbers, which would read as losses.  They go, with everything received on
  that link, to the board link's own file ``<name>-<stamp>.board.mavlink`` (same format; a
  suffix pymavlink reads as a MAVLink log, and one that ``*.tlog`` globs of the ground-link
  logs do not pick up).
* :class:`ExperimentLog` — a columnar CSV, one row per control step, columns :data:`COLUMNS`
  (SI units, frames in the names: ``_cam`` camera optical, ``_o`` odometry frame O, ``_i`` IMU
  frame I, ``truth_*`` world NED).  ``t_s`` is the control step's time on the run's clock;
  ``det_t_s``, ``tel_t_s``, ``flow_t_s`` the times (same clock) the step's camera frame was
  captured (empty in a step without a frame), the board telemetry and the PX4Flow sample were
  measured — earlier than ``t_s`` by their latency; ``det_src_t_s`` the frame's capture time on
  the camera's own clock where it has one (the simulated exposure time of ``sim://``: it puts
  the log on the simulator's time axis);
  ``flow_dist_m`` the PX4Flow's sonar range.  Ground truth columns are filled only from the simulator's
  own stream and are never read by the estimator.  Empty cells are unknown values.
"""

from __future__ import annotations

import csv
import math
import struct
import threading
from pathlib import Path
from typing import Any

from gcs.clock import Clock
from gcs.errors import DataError

COLUMNS: tuple[str, ...] = (
    "t_s",
    "mode",
    "n_det",
    "det_t_s",
    "det_src_t_s",
    "det_id",
    "det_x_cam_m",
    "det_y_cam_m",
    "det_z_cam_m",
    "det_used",
    "pos_n_o_m",
    "pos_e_o_m",
    "pos_d_o_m",
    "vel_n_o_m_s",
    "vel_e_o_m_s",
    "vel_d_o_m_s",
    "rel_n_o_m",
    "rel_e_o_m",
    "rel_d_o_m",
    "rel_valid",
    "err_x_i_m",
    "err_y_i_m",
    "err_z_i_m",
    "sp_roll_rad",
    "sp_pitch_rad",
    "sp_yaw_rate_rad_s",
    "sp_thrust",
    "tel_t_s",
    "tel_roll_rad",
    "tel_pitch_rad",
    "tel_yaw_rad",
    "tel_alt_m",
    "flow_t_s",
    "flow_vx_m_s",
    "flow_vy_m_s",
    "flow_quality",
    "flow_dist_m",
    "truth_n_m",
    "truth_e_m",
    "truth_d_m",
    "truth_vn_m_s",
    "truth_ve_m_s",
    "truth_vd_m_s",
    "truth_roll_rad",
    "truth_pitch_rad",
    "truth_yaw_rad",
    "truth_thrust",
)


def _fmt(v: Any, time: bool = False) -> str:
    """A cell: 6 significant digits, times (``time``) to the microsecond (6 digits of a
    simulated time of 300 s would be 1 ms steps)."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        if not math.isfinite(v):
            return ""
        return f"{v:.6f}" if time else f"{v:.6g}"
    return str(v)


class ExperimentLog:
    """CSV writer with the fixed :data:`COLUMNS`; unknown keys are an error (typos)."""

    def __init__(self, path: str | Path, flush_every: int = 30) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = self.path.open("w", newline="")
        self._w = csv.writer(self._f)
        self._w.writerow(COLUMNS)
        self._index = {c: i for i, c in enumerate(COLUMNS)}
        self._n = 0
        self.flush_every = flush_every

    def write(self, row: dict[str, Any]) -> None:
        out = [""] * len(COLUMNS)
        for k, v in row.items():
            out[self._index[k]] = _fmt(v, k.endswith("t_s"))
        self._w.writerow(out)
        self._n += 1
        if self._n % self.flush_every == 0:
            self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


def read_experiment_log(path: str | Path) -> dict[str, list[float]]:
    """Read an experiment CSV into columns of floats (NaN for empty; ``mode`` kept as text)."""
    from gcs.inputs import check_file

    path = Path(path)
    check_file(path, "log")  # a regular file within the log size limit: InputError names it
    try:
        with path.open(newline="") as f:
            rows = list(csv.reader(f))
    except OSError as e:
        raise DataError(f"{path}: cannot read: {e.strerror}") from None
    if not rows or "t_s" not in rows[0]:
        raise DataError(f"{path}: not an experiment log (no t_s column)")
    head = rows[0]
    cols: dict[str, list] = {h: [] for h in head}
    for n, r in enumerate(rows[1:], start=2):
        if len(r) != len(head):
            raise DataError(f"{path}: line {n}: {len(r)} fields, expected {len(head)}")
        for h, v in zip(head, r, strict=True):
            if h == "mode":
                cols[h].append(v)
            else:
                try:
                    cols[h].append(float(v) if v != "" else math.nan)
                except ValueError:
                    raise DataError(f"{path}: line {n}: {h}={v!r} is not a number") from None
    return cols


class TlogWriter:
    """Append pymavlink messages to a .tlog with Clock time stamps (module docstring)."""

    def __init__(self, path: str | Path, clock: Clock) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.clock = clock
        self._f = self.path.open("wb")
        self._lock = threading.Lock()  # a board's reader thread writes too
        self.count = 0

    def write_packet(self, buf: bytes, wall_time_s: float | None = None) -> None:
        """Write one MAVLink frame as it was sent or received."""
        t = self.clock.wall_time() if wall_time_s is None else wall_time_s
        with self._lock:
            if self._f.closed:
                return
            self._f.write(struct.pack(">Q", int(t * 1e6)) + bytes(buf))
            self.count += 1

    def close(self) -> None:
        with self._lock:
            if not self._f.closed:
                self._f.close()
