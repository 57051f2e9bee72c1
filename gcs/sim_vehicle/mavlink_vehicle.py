"""Vehicle-side MAVLink 2 of one simulated vehicle: a PX4-like autopilot on top of the world.

Two classes:

* :class:`SimAutopilot` — the flight logic of the simulated board: PX4 main/sub modes (HOLD,
  TAKEOFF, LAND, RTL, MISSION, OFFBOARD; the manual modes hold position since the simulator has
  no RC), a cascaded position controller that turns position/velocity targets into attitude and
  thrust setpoints for the world, the board's own estimate (:class:`~gcs.sim_vehicle.sensors.
  FlowOdometry`: integrated PX4Flow, so it drifts), mission execution, auto-disarm, and the
  setpoint-loss failsafe (no offboard setpoint for ``COM_OF_LOSS_T`` → hover for
  ``SIM_FS_HOVER_T`` → land).
* :class:`MavlinkVehicle` — the MAVLink endpoint (pymavlink's codec, MAVLink 2, optional signing):
  telemetry streams at configurable intervals (plus the field sensor, below; per link, below), commands (COMMAND_LONG/INT, each answered with a
  COMMAND_ACK — unsupported ones with MAV_RESULT_UNSUPPORTED), parameters, missions, FTP (answered
  with NAK), TIMESYNC.  It is transport-agnostic: feed it datagrams with
  :meth:`MavlinkVehicle.receive` and give it a ``send(data, addr_or_None)`` callable.

Field sensor (:class:`gcs.sim_vehicle.sensors.FieldSensor`): when the world
has virtual transmitters, every new sample of vehicle i's field sensor is sent once, at the
sensor's rate, as the standard ``NAMED_VALUE_FLOAT`` with ``name = "FIELD"``, ``value`` = the
measured eq. (13) intensity (dimensionless, noise included) and ``time_boot_ms`` = the
*measurement* time of the sample (simulated ms since start, the clock of every other
``time_boot_ms``); lost samples (dropouts) send nothing.  ``rates_hz["FIELD"] = 0`` silences it.

Parameters (:mod:`gcs.sim_vehicle.mav_params`): as PX4, integers bytewise to every peer
(AUTOPILOT_VERSION advertises ``PARAM_ENCODE_BYTEWISE``), values outside the metadata's range
(:data:`gcs.sim_vehicle.px4_params.META`), NaN or infinite refused with PARAM_ERROR and the echo
of the value kept.

Peers (:mod:`gcs.links.mav.peers`): an address becomes a telemetry peer when a valid (and, when
signing, accepted) frame comes from it, stays one while heard within ``peer_timeout_s`` of wall
time, and there are at most ``max_peers``; spoofed or garbage datagrams from any number of
source ports cost neither telemetry nor per-address state.  Missions: MISSION_REQUEST (float)
is answered with MISSION_ITEM, MISSION_REQUEST_INT with MISSION_ITEM_INT, as PX4 does.

Message intervals per link (as PX4 keeps a stream set per MAVLink instance): the vehicle's
streams run at ``DEFAULT_RATES_HZ`` / ``rates_hz`` for every peer; ``MAV_CMD_SET_MESSAGE_INTERVAL``
changes them *for the address it came from only* (interval -1: off, 0: back to the vehicle's
rate), and ``GET_MESSAGE_INTERVAL`` / ``REQUEST_MESSAGE(MESSAGE_INTERVAL)`` answer that link's
interval.  So a companion computer on the vehicle's API link can turn off what it does not read
(``gcs onboard`` does, docs/ONBOARD.md) without thinning the ground station's telemetry.  A
message due for several peers is encoded for each with that destination's own sequence number
(as PX4 numbers each MAVLink instance's frames), so a peer sent a subset sees no false losses.

Signing (:class:`gcs.links.signing.Signer`, the MAVLink 2 signing spec): with a 32-byte key,
outgoing frames are signed and incoming frames must be signed with the key; one signer serves
every peer, so streams are (link id, system, component) whatever address a frame comes from.
Unsigned frames (except RADIO_STATUS), wrongly signed frames, replays (a stream's old timestamp)
and new streams more than a minute old are dropped and counted in
:attr:`MavlinkVehicle.counters`.  SETUP_SIGNING installs a key (unsigned while the vehicle has
none, signed with the current key once it has one; all zeros switch signing off), kept in
``VehicleOptions.key_file`` across restarts; a key stored there wins over ``signing_key``.
"""

from __future__ import annotations

from gcs.sim_vehicle.autopilot import (
    AUTO_LAND,
    AUTO_LOITER,
    AUTO_MISSION,
    AUTO_READY,
    AUTO_RTL,
    AUTO_TAKEOFF,
    MODE_NAMES,
    PX4_AUTO,
    PX4_OFFBOARD,
    MissionItem,
    SimAutopilot,
    px4_custom_mode,
)
from gcs.sim_vehicle.mav_commands import CommandService
from gcs.sim_vehicle.mav_core import DEFAULT_RATES_HZ, MSG_IDS, Addr, SendFn, VehicleOptions
from gcs.sim_vehicle.mav_missions import MissionService
from gcs.sim_vehicle.mav_params import ParamService
from gcs.sim_vehicle.mav_telemetry import TelemetryService
from gcs.sim_vehicle.px4_params import META, ParamStore, decode_bits, default_params, encode_bits


class MavlinkVehicle(CommandService, ParamService, MissionService, TelemetryService):
    """The MAVLink endpoint of one simulated vehicle (see the module docstring): the core of
    :mod:`gcs.sim_vehicle.mav_core` with the command, parameter, mission and telemetry services.

    ``destinations``: addresses that get telemetry from the start (PX4 SITL: the API port and
    the GCS port); every peer that writes to the vehicle is added.
    """


__all__ = [
    "AUTO_LAND",
    "AUTO_LOITER",
    "AUTO_MISSION",
    "AUTO_READY",
    "AUTO_RTL",
    "AUTO_TAKEOFF",
    "DEFAULT_RATES_HZ",
    "META",
    "MODE_NAMES",
    "MSG_IDS",
    "PX4_AUTO",
    "PX4_OFFBOARD",
    "Addr",
    "MavlinkVehicle",
    "MissionItem",
    "ParamStore",
    "SendFn",
    "SimAutopilot",
    "VehicleOptions",
    "decode_bits",
    "default_params",
    "encode_bits",
    "px4_custom_mode",
]
