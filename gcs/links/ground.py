"""Multi-vehicle MAVLink ground station: discovery, live state, commands, parameters, missions,
keys — a composition of the ground-side services of :mod:`gcs.links.mav`.

One :class:`GroundStation` listens on one or more links (pymavlink connection strings, see
:func:`gcs.links.transport.parse_mavlink_url`) and tracks every vehicle it hears, keyed by MAVLink
system id (:class:`gcs.links.mav.station.StationCore`).  Protocols, all with retries of lost
messages and usable for many vehicles at once:

* commands (:mod:`gcs.links.mav.commands`): COMMAND_LONG to every target in one burst, each
  retried with an incremented ``confirmation`` until its COMMAND_ACK;
* parameters (:mod:`gcs.links.mav.param_client`): PARAM_REQUEST_LIST with gap filling, PARAM_SET
  verified by the echo and a read back, MAV_CMD_PREFLIGHT_STORAGE; integer parameters in the
  component's encoding (:mod:`gcs.links.mav.params`);
* missions (:mod:`gcs.links.mav.missions`): upload, download, clear;
* signing (:mod:`gcs.links.mav.keys`, :mod:`gcs.links.signing`): per-vehicle keys; SETUP_SIGNING.

Nothing here prints.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from gcs.links.mav.commands import MAV_RESULT_NAMES, CommandResult, spread_s
from gcs.links.mav.dialect import mavlink
from gcs.links.mav.keys import KeyClient
from gcs.links.mav.missions import MissionClient
from gcs.links.mav.param_client import ParamClient, SetResult
from gcs.links.mav.params import (
    PARAM_TYPE_NAMES,
    Param,
    ParamEncoding,
    ParamValue,
    decode_param,
    encode_param,
    is_int_type,
    looks_bytewise,
)
from gcs.links.mav.station import DEFAULT_URL, GCS_COMPID, GCS_SYSID
from gcs.links.mav.telemetry import STALE_AFTER_S, UNKNOWN_TARGET_NUM, VehicleState, mode_name


class GroundStation(ParamClient, MissionClient, KeyClient):
    """Talk to many vehicles over one or more links.  Use as a context manager.

    Args:
        urls: connection strings (:func:`gcs.links.transport.parse_mavlink_url`).
        keys: signing keys per sysid (a :class:`gcs.links.signing.KeyStore`, a dict, or None).
        accept_unsigned: sysids whose unsigned traffic is accepted although a key exists
            (used while installing that key).
        param_encoding: force the integer-parameter encoding for every vehicle; None = per
            vehicle component (:mod:`gcs.links.mav.param_client`).
        heartbeat_hz: the station's HEARTBEAT and TIMESYNC rate [Hz].
    """


def run_with(urls: Sequence[str], fn: Callable[[GroundStation], Any], **kw: Any) -> Any:
    """Open a station on ``urls``, call ``fn(station)``, close it (also on Ctrl-C)."""
    with GroundStation(urls, **kw) as gs:
        return fn(gs)


__all__ = [
    "DEFAULT_URL",
    "GCS_COMPID",
    "GCS_SYSID",
    "MAV_RESULT_NAMES",
    "PARAM_TYPE_NAMES",
    "STALE_AFTER_S",
    "UNKNOWN_TARGET_NUM",
    "CommandResult",
    "GroundStation",
    "Param",
    "ParamEncoding",
    "ParamValue",
    "SetResult",
    "VehicleState",
    "decode_param",
    "encode_param",
    "is_int_type",
    "looks_bytewise",
    "mavlink",
    "mode_name",
    "run_with",
    "spread_s",
]
