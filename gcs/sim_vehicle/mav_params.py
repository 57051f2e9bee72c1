"""The parameter protocol of the simulated autopilot, as PX4's mavlink_parameters serves it.

PARAM_REQUEST_LIST → one PARAM_VALUE per parameter (sorted by name); PARAM_REQUEST_READ by name
or index; PARAM_SET → the echo.  Integers bytewise to every peer (AUTOPILOT_VERSION advertises
PARAM_ENCODE_BYTEWISE), through the simulator's own encoder (:mod:`gcs.sim_vehicle.px4_params`).
Refusals as PX4: an unknown name or index → PARAM_ERROR DOES_NOT_EXIST and nothing else; a
PARAM_SET with another type than the parameter's → ignored; a value outside the parameter's
range, NaN or infinite → PARAM_ERROR VALUE_OUT_OF_RANGE, a STATUSTEXT naming the range, and
the echo of the value still held.  An accepted PARAM_SET is persisted at once.
"""

from __future__ import annotations

import contextlib
from typing import Any

from pymavlink.dialects.v20 import common as mv

from gcs.links.mav.params import param_value_from_bits, received_bits
from gcs.sim_vehicle.mav_core import Addr, VehicleCore
from gcs.sim_vehicle.px4_params import _param_id, decode_bits, encode_bits


class ParamService(VehicleCore):
    """The parameter protocol of :class:`gcs.sim_vehicle.mavlink_vehicle.MavlinkVehicle`."""

    def _param_value(self, name: str, addr: Addr) -> None:
        names = self.params.names()
        value, ptype = self.params.values[name]
        bits = encode_bits(value, ptype)
        self.send(param_value_from_bits(name, bits, ptype, len(names), names.index(name)), addr)

    def _param_error(self, m: Any, addr: Addr, name: str, index: int, error: int) -> None:
        self.counters["rx_bad_values"] += 1
        self.send(
            self.mav.param_error_encode(
                m.get_srcSystem(), m.get_srcComponent(), name.encode()[:16], index, error
            ),
            addr,
        )

    def _on_PARAM_REQUEST_LIST(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        for name in self.params.names():
            self._param_value(name, addr)

    def _on_PARAM_REQUEST_READ(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        names = self.params.names()
        pid = _param_id(m.param_id)
        if m.param_index >= 0:
            if m.param_index >= len(names):
                self._param_error(m, addr, "", m.param_index, mv.MAV_PARAM_ERROR_DOES_NOT_EXIST)
                return
            name = names[m.param_index]
        elif pid in self.params.values:
            name = pid
        else:
            self._param_error(m, addr, pid, -1, mv.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            return
        self._param_value(name, addr)

    def _on_PARAM_SET(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        name = _param_id(m.param_id)
        if name not in self.params.values:
            self._param_error(m, addr, name, -1, mv.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            return
        ptype = self.params.values[name][1]
        if m.param_type != ptype:  # PX4 ignores a set of another type
            self.counters["rx_bad_values"] += 1
            return
        why = self.params.set(name, decode_bits(received_bits(m), ptype))
        if why is not None:
            self._param_error(m, addr, name, -1, mv.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE)
            self.ap.text(mv.MAV_SEVERITY_WARNING, why[:50])
        else:
            with contextlib.suppress(OSError):
                self.params.save()
        self._param_value(name, addr)
