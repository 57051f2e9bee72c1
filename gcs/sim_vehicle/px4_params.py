"""Parameters of the simulated autopilot: the PX4-named defaults (metadata: type, range, unit,
description in :mod:`gcs.links.mav.metadata`), the simulator's own integer encoder (independent of :mod:`gcs.links.mav.params` on
purpose, so one bug is not on both ends) and the JSON store that refuses what PX4's metadata
forbids.  The protocol is :mod:`gcs.sim_vehicle.mav_params`.

Integers travel bytewise to every peer, as PX4 sends them (MAVProxy and QGroundControl decode
bytewise whenever the heartbeat says PX4; MAVSDK always): the integer's little-endian bytes,
zero padded, in the float field's four bytes.  The encoder works on those 32 bits
(:func:`encode_bits`, :func:`decode_bits`) so that no bit pattern passes through a Python float.
"""

from __future__ import annotations

import json
import logging
import math
import struct
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mv

from gcs.links.mav.metadata import AUTOPILOT
from gcs.links.mav.params import ParamMeta

log = logging.getLogger(__name__)

P_REAL, P_INT = mv.MAV_PARAM_TYPE_REAL32, mv.MAV_PARAM_TYPE_INT32
_INT_SIZES = {  # MAV_PARAM_TYPE -> (bytes, signed)
    mv.MAV_PARAM_TYPE_UINT8: (1, False),
    mv.MAV_PARAM_TYPE_INT8: (1, True),
    mv.MAV_PARAM_TYPE_UINT16: (2, False),
    mv.MAV_PARAM_TYPE_INT16: (2, True),
    mv.MAV_PARAM_TYPE_UINT32: (4, False),
    mv.MAV_PARAM_TYPE_INT32: (4, True),
}
_INT_TYPES = frozenset(_INT_SIZES)

META: dict[str, ParamMeta] = AUTOPILOT
"""Metadata of every parameter of the simulated autopilot (:mod:`gcs.links.mav.metadata`)."""


def default_params(sysid: int, hover_thrust: float, setpoint_timeout_s: float) -> dict:
    """PX4-named parameters of the simulated autopilot: name -> (value, MAV_PARAM_TYPE)."""
    values: dict[str, float | int] = {
        "BAT_N_CELLS": 4,
        "COM_DISARM_LAND": 2.0,
        "COM_DISARM_PRFLT": 10.0,
        "COM_OF_LOSS_T": float(setpoint_timeout_s),
        "MAV_SYS_ID": int(sysid),
        "MAV_TYPE": 2,
        "MIS_TAKEOFF_ALT": 2.5,
        "MPC_LAND_SPEED": 0.7,
        "MPC_THR_HOVER": round(float(hover_thrust), 4),
        "MPC_TILTMAX_AIR": 25.0,
        "MPC_TKO_SPEED": 1.0,
        "MPC_XY_VEL_MAX": 2.0,
        "MPC_Z_VEL_MAX_DN": 1.0,
        "MPC_Z_VEL_MAX_UP": 1.5,
        "NAV_ACC_RAD": 0.3,
        "RTL_RETURN_ALT": 3.0,
        "SENS_FLOW_MAXHGT": 5.0,
        "SENS_FLOW_MINHGT": 0.3,
        "SIM_FS_HOVER_T": 3.0,
        "SYS_AUTOSTART": 4001,
    }
    return {n: (v, META[n].type) for n, v in values.items()}


def encode_bits(value: float | int, ptype: int) -> int:
    """The 32 bits of param_value for ``value``: integers bytewise, reals as float32."""
    if ptype in _INT_SIZES:
        size, signed = _INT_SIZES[ptype]
        raw = int(value).to_bytes(size, "little", signed=signed) + bytes(4 - size)
        return int.from_bytes(raw, "little")
    return int.from_bytes(struct.pack("<f", float(value)), "little")


def decode_bits(bits: int, ptype: int) -> float | int:
    """Inverse of :func:`encode_bits`."""
    raw = (bits & 0xFFFFFFFF).to_bytes(4, "little")
    if ptype in _INT_SIZES:
        size, signed = _INT_SIZES[ptype]
        return int.from_bytes(raw[:size], "little", signed=signed)
    return struct.unpack("<f", raw)[0]


def check(name: str, value: float | int, ptype: int) -> str | None:
    """Why ``value`` may not be held for ``name`` (None: it may)."""
    meta = META.get(name)
    if meta is not None:
        return meta.check(value)
    if not math.isfinite(float(value)):
        return f"{name} {value} is not a finite number"
    return None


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
            if k in self.values and isinstance(v, (int, float)) and not isinstance(v, bool):
                ptype = self.values[k][1]
                if check(k, v, ptype) is None:  # a stored value out of range is not flown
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

    def set(self, name: str, value: float | int) -> str | None:
        """Hold ``value``; None when done, else why not (the old value is kept)."""
        if name not in self.values:
            return f"no parameter {name}"
        ptype = self.values[name][1]
        why = check(name, value, ptype)
        if why is not None:
            return why
        self.values[name] = (int(value) if ptype in _INT_TYPES else float(value), ptype)
        return None


def _param_id(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]
