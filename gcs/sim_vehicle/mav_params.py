"""The parameter protocol of the simulated autopilot (vehicle side of PX4's
mavlink_parameters): PARAM_REQUEST_LIST, PARAM_REQUEST_READ, PARAM_SET."""

from __future__ import annotations

import contextlib
import struct
from typing import Any

from gcs.sim_vehicle.mav_core import Addr, VehicleCore
from gcs.sim_vehicle.px4_params import _param_id, decode_param, encode_param


class ParamService(VehicleCore):
    """The parameter protocol of :class:`gcs.sim_vehicle.mavlink_vehicle.MavlinkVehicle`."""

    def _bytewise_for(self, m: Any) -> bool:
        enc = self.opts.param_encoding
        if enc == "bytewise":
            return True
        if enc == "c_cast":
            return False
        return self._peer_key(m) in self.bytewise_peers

    def _param_value(self, name: str, addr: Addr, bytewise: bool) -> None:
        names = self.params.names()
        value, ptype = self.params.values[name]
        self.send(
            self.mav.param_value_encode(
                name.encode(),
                encode_param(value, ptype, bytewise),
                ptype,
                len(names),
                names.index(name),
            ),
            addr,
        )

    def _on_PARAM_REQUEST_LIST(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        bw = self._bytewise_for(m)
        for name in self.params.names():
            self._param_value(name, addr, bw)

    def _on_PARAM_REQUEST_READ(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        names = self.params.names()
        pid = _param_id(m.param_id)
        if m.param_index >= 0:
            if m.param_index >= len(names):
                self.counters["rx_bad_values"] += 1
                return
            name = names[m.param_index]
        elif pid in self.params.values:
            name = pid
        else:
            self.counters["rx_bad_values"] += 1
            return
        self._param_value(name, addr, self._bytewise_for(m))

    def _on_PARAM_SET(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        name = _param_id(m.param_id)
        if name not in self.params.values:
            self.counters["rx_bad_values"] += 1
            return
        ptype = self.params.values[name][1]
        enc = self.opts.param_encoding
        bw = True if enc == "bytewise" else (False if enc == "c_cast" else None)
        try:
            value = decode_param(float(m.param_value), ptype, bw)
        except (OverflowError, ValueError, struct.error):
            value = None
        if value is None or not self.params.set(name, value):
            self.counters["rx_bad_values"] += 1
        else:
            with contextlib.suppress(OSError):
                self.params.save()
        self._param_value(name, addr, self._bytewise_for(m))
