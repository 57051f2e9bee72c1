"""Parameters served by a component, as PX4's mavlink_parameters serves them.

:class:`ParamServer` answers PARAM_REQUEST_LIST (one PARAM_VALUE per parameter, index = the
store's order), PARAM_REQUEST_READ (by name, or by index when it is >= 0) and PARAM_SET for a
:class:`ParamStore`, with integers in one encoding for every peer (PX4: bytewise, advertised in
AUTOPILOT_VERSION), decoded from and encoded to the frame's exact bits
(:mod:`gcs.links.mav.params`).

Refusals, as PX4 makes them:

* an unknown name or index (PARAM_SET, PARAM_REQUEST_READ) → PARAM_ERROR
  ``MAV_PARAM_ERROR_DOES_NOT_EXIST`` to the sender, no PARAM_VALUE;
* a PARAM_SET whose ``param_type`` is not the parameter's → ignored (PX4 logs it and sends
  nothing);
* a value the store refuses (outside the parameter's range, NaN, infinite, not an integer) →
  PARAM_ERROR ``MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE`` and the PARAM_VALUE echo of the value still
  held, so a client that does not know PARAM_ERROR sees that the write did not take.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mv

from gcs.links.mav.params import (
    ParamEncoding,
    ParamValue,
    decode_message,
    param_id,
    param_value_message,
)


class ParamStore(Protocol):
    """What :class:`ParamServer` serves."""

    def names(self) -> list[str]: ...

    def get(self, name: str) -> ParamValue: ...

    def type_of(self, name: str) -> int:
        """The parameter's MAV_PARAM_TYPE."""
        ...

    def set(self, name: str, value: ParamValue) -> str | None:
        """Hold ``value``; None when done, else why not (the old value is kept)."""
        ...


class ParamServer:
    """The parameter protocol of one component (module docstring).

    ``send(msg, request)``: send ``msg`` in answer to the message ``request``;
    ``on_refused(text)``: told why a PARAM_SET was refused (e.g. for a STATUSTEXT).
    """

    def __init__(
        self,
        store: ParamStore,
        sysid: int,
        compid: int,
        send: Callable[[Any, Any], None],
        *,
        encoding: ParamEncoding = "bytewise",
        on_refused: Callable[[str], None] | None = None,
    ) -> None:
        self.store = store
        self.sysid = sysid
        self.compid = compid
        self.encoding: ParamEncoding = encoding
        self._send = send
        self.on_refused = on_refused
        self.refused = 0

    def for_me(self, msg: Any) -> bool:
        return msg.target_system == self.sysid and msg.target_component in (0, self.compid)

    def value_message(self, name: str) -> Any:
        names = self.store.names()
        return param_value_message(
            name, self.store.get(name), self.store.type_of(name), len(names), names.index(name),
            self.encoding,
        )  # fmt: skip

    def _error(self, msg: Any, name: str, index: int, error: int) -> None:
        self._send(
            mv.MAVLink_param_error_message(
                msg.get_srcSystem(), msg.get_srcComponent(), name.encode()[:16], index, error
            ),
            msg,
        )

    def handle(self, msg: Any) -> bool:
        """Answer ``msg`` if it is a parameter request for this component; whether it was."""
        kind = msg.get_type()
        if kind not in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            return False
        if not self.for_me(msg):
            return False
        if kind == "PARAM_REQUEST_LIST":
            for name in self.store.names():
                self._send(self.value_message(name), msg)
        elif kind == "PARAM_REQUEST_READ":
            self._read(msg)
        else:
            self._set(msg)
        return True

    def _read(self, msg: Any) -> None:
        names = self.store.names()
        if msg.param_index >= 0:
            if msg.param_index >= len(names):
                self._error(msg, "", msg.param_index, mv.MAV_PARAM_ERROR_DOES_NOT_EXIST)
                return
            name = names[msg.param_index]
        else:
            name = param_id(msg)
            if name not in names:
                self._error(msg, name, -1, mv.MAV_PARAM_ERROR_DOES_NOT_EXIST)
                return
        self._send(self.value_message(name), msg)

    def _set(self, msg: Any) -> None:
        name = param_id(msg)
        if name not in self.store.names():
            self._error(msg, name, -1, mv.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            return
        ptype = self.store.type_of(name)
        if int(msg.param_type) != ptype:
            self.refused += 1
            return
        why = self.store.set(name, decode_message(msg, self.encoding))
        if why is not None:
            self.refused += 1
            self._error(msg, name, -1, mv.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE)
            if self.on_refused is not None:
                self.on_refused(why)
        self._send(self.value_message(name), msg)
