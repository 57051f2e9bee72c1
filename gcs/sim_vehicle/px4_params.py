"""Parameters of the simulated autopilot: the PX4-named defaults, the simulator's own integer
encoder (independent of :mod:`gcs.links.mav.params` on purpose, so one bug is not on both ends),
and the JSON store.  The protocol is :mod:`gcs.sim_vehicle.mav_params`."""

from __future__ import annotations

import contextlib
import json
import math
import os
import struct
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mv

if TYPE_CHECKING:
    pass

P_REAL, P_INT = mv.MAV_PARAM_TYPE_REAL32, mv.MAV_PARAM_TYPE_INT32
_INT_TYPES = {
    mv.MAV_PARAM_TYPE_UINT8,
    mv.MAV_PARAM_TYPE_INT8,
    mv.MAV_PARAM_TYPE_UINT16,
    mv.MAV_PARAM_TYPE_INT16,
    mv.MAV_PARAM_TYPE_UINT32,
    mv.MAV_PARAM_TYPE_INT32,
}


def default_params(sysid: int, hover_thrust: float, setpoint_timeout_s: float) -> dict:
    """PX4-named parameters of the simulated autopilot: name -> (value, MAV_PARAM_TYPE)."""
    return {
        "BAT_N_CELLS": (4, P_INT),
        "COM_DISARM_LAND": (2.0, P_REAL),
        "COM_DISARM_PRFLT": (10.0, P_REAL),
        "COM_OF_LOSS_T": (float(setpoint_timeout_s), P_REAL),
        "MAV_SYS_ID": (int(sysid), P_INT),
        "MAV_TYPE": (2, P_INT),
        "MIS_TAKEOFF_ALT": (2.5, P_REAL),
        "MPC_LAND_SPEED": (0.7, P_REAL),
        "MPC_THR_HOVER": (round(float(hover_thrust), 4), P_REAL),
        "MPC_TILTMAX_AIR": (25.0, P_REAL),
        "MPC_TKO_SPEED": (1.0, P_REAL),
        "MPC_XY_VEL_MAX": (2.0, P_REAL),
        "MPC_Z_VEL_MAX_DN": (1.0, P_REAL),
        "MPC_Z_VEL_MAX_UP": (1.5, P_REAL),
        "NAV_ACC_RAD": (0.3, P_REAL),
        "RTL_RETURN_ALT": (3.0, P_REAL),
        "SENS_FLOW_MAXHGT": (5.0, P_REAL),
        "SENS_FLOW_MINHGT": (0.3, P_REAL),
        "SIM_FS_HOVER_T": (3.0, P_REAL),
        "SYS_AUTOSTART": (4001, P_INT),
    }


def encode_param(value: float | int, ptype: int, bytewise: bool) -> float:
    """The float that goes into PARAM_VALUE.param_value for ``value`` of MAV_PARAM_TYPE ptype."""
    if ptype in _INT_TYPES:
        iv = int(value)
        if bytewise:
            return struct.unpack("<f", struct.pack("<i", iv))[0]
        return float(iv)
    return float(value)


def decode_param(raw: float, ptype: int, bytewise: bool | None = None) -> float | int:
    """Decode a PARAM_SET/PARAM_VALUE float for MAV_PARAM_TYPE ptype.

    bytewise None: guess — an integral finite value is a C-cast, anything else is the bit pattern.
    """
    if ptype not in _INT_TYPES:
        return float(raw)
    if bytewise is None:
        bytewise = not (math.isfinite(raw) and raw == round(raw) and abs(raw) < 2**31)
    if bytewise:
        return struct.unpack("<i", struct.pack("<f", raw))[0]
    return int(raw)


class ParamStore:
    """Parameters of one vehicle, persisted as JSON (written atomically: temp file + rename)."""

    def __init__(self, defaults: dict, path: Path | None) -> None:
        self.defaults = dict(defaults)
        self.path = path
        self.values: dict[str, tuple[float | int, int]] = dict(defaults)
        self.load()

    def names(self) -> list[str]:
        return sorted(self.values)

    def load(self) -> None:
        if self.path is None or not self.path.exists():
            return
        try:
            data = json.loads(self.path.read_text())
        except (OSError, ValueError):
            return  # a corrupt store is ignored (defaults stay); the next save rewrites it
        for k, v in data.items() if isinstance(data, dict) else ():
            if k in self.values and isinstance(v, (int, float)):
                ptype = self.values[k][1]
                self.values[k] = (int(v) if ptype in _INT_TYPES else float(v), ptype)

    def save(self) -> None:
        if self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        data = {k: v for k, (v, _) in sorted(self.values.items())}
        fd, tmp = tempfile.mkstemp(prefix=self.path.name, suffix=".tmp", dir=self.path.parent)
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(data, f, indent=1)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise

    def reset(self) -> None:
        self.values = dict(self.defaults)

    def get(self, name: str) -> float | int:
        return self.values[name][0]

    def set(self, name: str, value: float | int) -> bool:
        if name not in self.values:
            return False
        ptype = self.values[name][1]
        if ptype in _INT_TYPES:
            self.values[name] = (int(value), ptype)
        else:
            if not math.isfinite(float(value)):
                return False
            self.values[name] = (float(value), ptype)
        return True


def _param_id(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]
