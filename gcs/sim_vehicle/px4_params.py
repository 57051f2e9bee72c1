"""Parameters of the simulated autopilot: the PX4-named defaults, the simulator's own integer
encoder (independent of :mod:`gcs.links.mav.params` on purpose, so one bug is not on both ends),
and the JSON store.  The protocol is :mod:`gcs.sim_vehicle.mav_params`."""

from __future__ import annotations

import json
import logging
import math
import struct
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mv

log = logging.getLogger(__name__)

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
    """Parameters of one vehicle, persisted as JSON (gcs.storage: atomic writes, leftovers
    cleaned, a corrupt store kept aside)."""

    def __init__(self, defaults: dict, path: Path | None) -> None:
        self.defaults = dict(defaults)
        self.path = path
        self.values: dict[str, tuple[float | int, int]] = dict(defaults)
        self.corrupt: str | None = None
        """Why the stored file was unusable and where it was kept (None = fine)."""
        self.load()

    def names(self) -> list[str]:
        return sorted(self.values)

    def load(self) -> None:
        """Read the stored values.  Temporary files of interrupted writes are removed; a file
        that cannot be read or parsed is renamed to ``<file>.corrupt-<UTC time>``
        (gcs.storage), reported on stderr and in :attr:`corrupt` (sent as STATUSTEXT), and
        only then are the defaults used."""
        from gcs.errors import DataError
        from gcs.inputs import load_json
        from gcs.storage import clean_temps, quarantine

        if self.path is None:
            return
        clean_temps(self.path)
        if not self.path.exists():
            return
        try:
            data = load_json(self.path, "params")
            if not isinstance(data, dict):
                raise DataError(f"{self.path}: expected a JSON object of parameter values")
        except DataError as e:
            kept = "left in place (not a regular file)"
            if self.path.is_file():
                try:
                    kept = f"kept as {quarantine(self.path).name}"
                except OSError as qe:
                    kept = f"cannot be moved aside ({qe.strerror})"
            self.corrupt = f"{e}; {kept}"
            log.error("parameter store corrupt: %s; using the defaults", self.corrupt)
            return
        for k, v in data.items():
            if k in self.values and isinstance(v, (int, float)):
                ptype = self.values[k][1]
                self.values[k] = (int(v) if ptype in _INT_TYPES else float(v), ptype)

    def save(self) -> None:
        from gcs.storage import write_atomic

        if self.path is None:
            return
        data = {k: v for k, (v, _) in sorted(self.values.items())}
        write_atomic(self.path, json.dumps(data, indent=1))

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
