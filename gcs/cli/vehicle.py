"""``gcs vehicle …``: talk to one vehicle's boards (info, telemetry, flashing, configuration).

The commands live in modules by capability (ground link, MikroKopter serial, bootloaders)
and are registered here, with their help, in one table (MAVProxy's module style): the
modules do not import this one.
"""

from __future__ import annotations

import importlib

import typer

_COMMANDS: list[tuple[str, str, str]] = [
    ("list", "gcs.cli.vehicle_ground:list_vehicles",
     "List the vehicles that answer (heartbeats within --wait)."),
    ("configure", "gcs.cli.vehicle_ground:configure",
     "Write a vehicle file's configuration as parameters: diff, write, verify, persist."),
    ("info", "gcs.cli.vehicle_mk:info", "Firmware/protocol version of a MikroKopter FlightCtrl."),
    ("telemetry", "gcs.cli.vehicle_mk:telemetry",
     "Live attitude (deg), altitude (m) and battery (V) from the FlightCtrl debug stream."),
    ("bench", "gcs.cli.vehicle_mk:bench",
     "Props-off bench test: small roll/pitch steps; reports the measured response per step."),
    ("flash", "gcs.cli.vehicle_flash:flash",
     "Upload FIRMWARE to a MikroKopter FlightCtrl/BL-Ctrl or a PX4-bootloader board."),
]  # fmt: skip
"""(command, module:function, one-line help)."""

app = typer.Typer(
    no_args_is_help=True, help="Talk to one vehicle's boards: info, telemetry, flash."
)

for _name, _target, _help in _COMMANDS:
    _module, _function = _target.split(":")
    app.command(_name, help=_help)(getattr(importlib.import_module(_module), _function))
