"""Parameters from the ground (the client side of PX4's mavlink_parameters): download with gap
filling, read and verified write, MAV_CMD_PREFLIGHT_STORAGE; integer parameters decoded in the
encoding of each vehicle component (:mod:`gcs.links.mav.params`).

Every operation addresses one component (1 = autopilot, 191 = the onboard computer that serves
the vehicle configuration, docs/PARAMETERS.md) and only accepts PARAM_VALUE from that component.
The encoding of a component: forced by the station, else its AUTOPILOT_VERSION capability bits,
else the values it sent, else its heartbeat (PX4 → bytewise, as QGroundControl and MAVProxy
decide), else cast.
"""

from __future__ import annotations

import contextlib
import queue
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

from gcs.errors import LinkError, UsageError
from gcs.links.mav.commands import CommandClient, CommandResult
from gcs.links.mav.dialect import mavlink
from gcs.links.mav.params import (
    PARAM_TYPE_NAMES,
    Param,
    ParamEncoding,
    ParamValue,
    decode_message,
    is_int_type,
    looks_bytewise,
    param_id,
    param_set_message,
    received_bits,
    same_value,
)
from gcs.links.mav.station import _Vehicle


@dataclass
class SetResult:
    name: str
    ok: bool
    wanted: ParamValue
    got: ParamValue | None = None
    message: str = ""


def param_error_name(code: int) -> str:
    e = mavlink.enums.get("MAV_PARAM_ERROR", {}).get(code)
    return e.name.removeprefix("MAV_PARAM_ERROR_") if e is not None else str(code)


def check_name(name: str) -> None:
    if not name or len(name) > 16:
        raise UsageError(f"parameter name must be 1..16 characters, got {name!r}")


class ParamClient(CommandClient):
    """The parameter operations of a ground station."""

    def _encoding(self, v: _Vehicle, comp: int) -> ParamEncoding:
        if self.param_encoding is not None:
            return self.param_encoding
        if comp in v.param_encoding:
            return v.param_encoding[comp]
        caps = v.capabilities.get(comp)
        if caps is not None:
            if caps & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE:
                return "bytewise"
            if caps & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST:
                return "cast"
        if comp == 1 and v.state.autopilot == mavlink.MAV_AUTOPILOT_PX4:
            return "bytewise"
        return "cast"

    def param_encoding_of(self, sysid: int, component: int = 1) -> ParamEncoding:
        """The integer-parameter encoding used with this vehicle's component."""
        return self._encoding(self._require_vehicle(sysid), component)

    def probe_capabilities(
        self, sysid: int, component: int = 1, timeout_s: float = 0.5
    ) -> int | None:
        """Ask for AUTOPILOT_VERSION (MAV_CMD_REQUEST_MESSAGE 148); its capability bits.

        Done once per component before the first parameter operation (unless an encoding is
        forced), because peers may pick the encoding by whether the station asked (as MAVSDK
        and QGroundControl always do).
        """
        v = self._require_vehicle(sysid)
        if component in v.capabilities:
            return v.capabilities[component]
        v.capabilities[component] = None
        with self.subscribe(["AUTOPILOT_VERSION", "COMMAND_ACK"], [sysid]) as q:
            for attempt in range(2):
                msg = mavlink.MAVLink_command_long_message(
                    sysid,
                    component,
                    mavlink.MAV_CMD_REQUEST_MESSAGE,
                    attempt,
                    148,
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
                self._send(v, msg)
                end = time.monotonic() + timeout_s / 2
                while (left := end - time.monotonic()) > 0:
                    try:
                        _, m = q.get(timeout=left)
                    except queue.Empty:
                        break
                    if component and m.get_srcComponent() != component:
                        continue
                    if m.get_type() == "AUTOPILOT_VERSION":
                        v.capabilities[component] = int(m.capabilities)
                        return v.capabilities[component]
                    if (
                        m.command == mavlink.MAV_CMD_REQUEST_MESSAGE
                        and m.result != mavlink.MAV_RESULT_ACCEPTED
                    ):
                        return None
        return None

    def _prepare(self, sysid: int, comp: int) -> _Vehicle:
        v = self._require_vehicle(sysid)
        if self.param_encoding is None and comp not in v.capabilities:
            self.probe_capabilities(sysid, comp)
        return v

    def _decode_value(self, v: _Vehicle, comp: int, m: Any) -> Param:
        return Param(
            name=param_id(m),
            value=decode_message(m, self._encoding(v, comp)),
            type=int(m.param_type),
            index=int(m.param_index),
            count=int(m.param_count),
        )

    def _guess_encoding(self, v: _Vehicle, comp: int, raw: Iterable[Any]) -> None:
        """Settle a component's integer encoding from the values it sent (if not told)."""
        if self.param_encoding is not None or comp in v.param_encoding:
            return
        caps = v.capabilities.get(comp)
        if caps is not None and caps & (
            mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        ):
            return
        votes = [looks_bytewise(received_bits(m), m.param_type, bits=True) for m in raw]
        yes, no = votes.count(True), votes.count(False)
        if yes or no:
            v.param_encoding[comp] = "bytewise" if yes > no else "cast"

    @contextlib.contextmanager
    def _param_values(self, sysid: int, comp: int) -> Iterator[Callable[..., Any]]:
        """``get(timeout, errors=False)`` → the next PARAM_VALUE (or PARAM_ERROR, with
        ``errors``) from (sysid, comp), or None on timeout."""
        with self.subscribe(["PARAM_VALUE", "PARAM_ERROR"], [sysid]) as q:

            def get(timeout: float, errors: bool = False) -> Any:
                end = time.monotonic() + max(0.0, timeout)
                while True:
                    try:
                        _, m = q.get(timeout=max(0.0, end - time.monotonic()))
                    except queue.Empty:
                        return None
                    if comp != 0 and m.get_srcComponent() != comp:
                        continue
                    if errors or m.get_type() == "PARAM_VALUE":
                        return m

            yield get

    def param_list(
        self,
        sysid: int,
        *,
        component: int = 1,
        timeout_s: float = 5.0,
        gap_s: float = 0.25,
        retries: int = 5,
    ) -> dict[str, Param]:
        """Download every parameter (PARAM_REQUEST_LIST, then missing indices one by one).

        Raises LinkError if the component never answers or indices stay missing after
        ``retries`` rounds of PARAM_REQUEST_READ.
        """
        v = self._prepare(sysid, component)
        raw: dict[int, Any] = {}
        count: int | None = None
        end = time.monotonic() + timeout_s
        with self._param_values(sysid, component) as get:
            m = None
            attempts = 0
            while attempts < 3:
                attempts += 1
                self._send(v, mavlink.MAVLink_param_request_list_message(sysid, component))
                m = get(min(max(1.0, 4 * gap_s), end - time.monotonic()))
                if m is not None:
                    break
                if time.monotonic() >= end:
                    break
            if m is None:
                raise LinkError(
                    f"vehicle {sysid} component {component}: no PARAM_VALUE answer to "
                    f"PARAM_REQUEST_LIST ({attempts} requests)"
                )
            rounds = 0  # re-request rounds that brought nothing new (a slow peer still counts)
            had = -1
            while True:
                if m is not None and m.param_index != 65535:
                    count = int(m.param_count)
                    if 0 <= m.param_index < count:
                        raw[int(m.param_index)] = m
                if count is not None and len(raw) >= count:
                    break
                m = get(gap_s)
                if m is not None:
                    continue
                missing = [i for i in range(count or 0) if i not in raw]
                if len(raw) > had >= 0:
                    rounds = max(0, rounds - 1)
                had = len(raw)
                if time.monotonic() > end or rounds >= retries:
                    shown = ", ".join(map(str, missing[:10])) + ("…" if len(missing) > 10 else "")
                    raise LinkError(
                        f"vehicle {sysid}: parameter download incomplete: {len(raw)} of {count} "
                        f"after {rounds} fruitless re-request rounds (missing indices {shown})"
                    )
                rounds += 1
                for i in missing:
                    self._send(
                        v, mavlink.MAVLink_param_request_read_message(sysid, component, b"", i)
                    )
        self._guess_encoding(v, component, raw.values())
        out = {}
        for i in sorted(raw):
            p = self._decode_value(v, component, raw[i])
            out[p.name] = p
        v.params.update({(component, k): p for k, p in out.items()})
        return out

    def param_list_many(
        self, sysids: Iterable[int], **kw: Any
    ) -> dict[int, dict[str, Param] | LinkError]:
        """:meth:`param_list` for many vehicles concurrently; errors returned per vehicle."""
        targets = sorted(set(sysids))

        def one(s: int) -> dict[str, Param] | LinkError:
            try:
                return self.param_list(s, **kw)
            except LinkError as e:
                return e

        if not targets:
            return {}
        with ThreadPoolExecutor(max_workers=min(32, len(targets))) as ex:
            return dict(zip(targets, ex.map(one, targets), strict=True))

    def param_get(
        self,
        sysid: int,
        name: str,
        *,
        component: int = 1,
        timeout_s: float = 0.5,
        retries: int = 3,
    ) -> Param:
        """Read one parameter by name; LinkError if the component does not answer."""
        check_name(name)
        v = self._prepare(sysid, component)
        with self._param_values(sysid, component) as get:
            for _ in range(retries + 1):
                self._send(
                    v,
                    mavlink.MAVLink_param_request_read_message(sysid, component, name.encode(), -1),
                )
                end = time.monotonic() + timeout_s
                while (m := get(end - time.monotonic(), errors=True)) is not None:
                    if param_id(m) == name and m.get_type() == "PARAM_ERROR":
                        raise LinkError(
                            f"vehicle {sysid}: no parameter {name!r} "
                            f"(PARAM_ERROR {param_error_name(m.error)})"
                        )
                    if param_id(m) == name:
                        self._guess_encoding(v, component, [m])
                        p = self._decode_value(v, component, m)
                        v.params[(component, name)] = p
                        return p
        raise LinkError(
            f"vehicle {sysid}: no parameter {name!r} (no PARAM_VALUE after {retries + 1} requests)"
        )

    def param_set(
        self,
        sysid: int,
        name: str,
        value: ParamValue,
        *,
        ptype: int | None = None,
        component: int = 1,
        timeout_s: float = 0.5,
        retries: int = 3,
        verify: bool = True,
    ) -> SetResult:
        """Set one parameter, wait for its echo, then read it back (``verify``).

        The parameter's type comes from ``ptype``, else the cache, else a read.  Never
        raises for a refused, lost or unverifiable write: the result says what happened.
        """
        check_name(name)
        v = self._prepare(sysid, component)
        if ptype is None:
            cached = v.params.get((component, name))
            if cached is None:
                try:
                    cached = self.param_get(
                        sysid, name, component=component, timeout_s=timeout_s, retries=retries
                    )
                except LinkError as e:
                    return SetResult(name, False, value, None, str(e).split(": ", 1)[-1])
            ptype = cached.type
        if is_int_type(ptype):
            if isinstance(value, float) and not float(value).is_integer():
                return SetResult(
                    name, False, value, None, f"{PARAM_TYPE_NAMES[ptype]} needs an integer"
                )
            value = int(value)
        else:
            value = float(value)
        try:
            msg = param_set_message(
                sysid, component, name, value, ptype, self._encoding(v, component)
            )
        except ValueError as e:
            return SetResult(name, False, value, None, str(e))
        got: Param | None = None
        error: str | None = None
        with self._param_values(sysid, component) as get:
            for _ in range(retries + 1):
                self._send(v, msg)
                end = time.monotonic() + timeout_s
                while (m := get(end - time.monotonic(), errors=True)) is not None:
                    if param_id(m) != name:
                        continue
                    if m.get_type() == "PARAM_ERROR":  # the echo of the old value may follow
                        error = f"refused: PARAM_ERROR {param_error_name(m.error)}"
                        if m.error == mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST:
                            return SetResult(name, False, value, None, error)
                        continue
                    got = self._decode_value(v, component, m)
                    break
                if got is not None or error is not None:
                    break
        if got is None:
            why = error or f"no PARAM_VALUE echo after {retries + 1} sets"
            return SetResult(name, False, value, None, why)
        v.params[(component, name)] = got
        if error is not None or not same_value(got.value, value, ptype):
            kept = f"vehicle kept {got.value!r}"
            return SetResult(name, False, value, got.value, f"{kept} ({error})" if error else kept)
        if verify:
            try:
                back = self.param_get(
                    sysid, name, component=component, timeout_s=timeout_s, retries=retries
                )
            except LinkError as e:
                return SetResult(name, False, value, got.value, f"read back failed: {e}")
            if not same_value(back.value, value, ptype):
                return SetResult(name, False, value, back.value, f"reads back {back.value!r}")
            got = back
        return SetResult(name, True, value, got.value, "ok")

    def param_set_many(
        self,
        sysid: int,
        values: dict[str, tuple[ParamValue, int | None]],
        **kw: Any,
    ) -> list[SetResult]:
        """Set several parameters on one vehicle, in order; every result reported."""
        return [
            self.param_set(sysid, name, val, ptype=pt, **kw) for name, (val, pt) in values.items()
        ]

    def storage_write(self, sysid: int, component: int = 1, **kw: Any) -> CommandResult:
        """MAV_CMD_PREFLIGHT_STORAGE param1=1: persist the parameters on the vehicle."""
        return self.command(
            [sysid], mavlink.MAV_CMD_PREFLIGHT_STORAGE, [1, 0], target_component=component, **kw
        )[sysid]
