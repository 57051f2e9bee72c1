"""The ``gcs`` command line: one Typer application, command groups registered in one place.

Each command group lives in its own module under ``gcs/cli/`` and is added in ``_GROUPS``
below (name, module, one-line help), in the spirit of MAVProxy's module table.  A module
exposes ``app: typer.Typer`` (a group) or ``register(root: typer.Typer)`` (top-level commands).
"""

from __future__ import annotations

import importlib
import logging
import sys

import typer
from rich.markup import escape

from gcs import __version__
from gcs.cli import helpstyle
from gcs.cli.common import EXIT_USAGE, err_console
from gcs.errors import GcsError

# (command name, module, one-line help). Top-level commands use name None.
_GROUPS: list[tuple[str | None, str, str]] = [
    (None, "gcs.cli.demo", "The main job in simulation: 3 vehicles in line, end to end."),
    ("config", "gcs.cli.config_cmd", "Validate and show hil_configs files (vehicles, scenarios)."),
    (None, "gcs.cli.sim", "Run simulated vehicles (MAVLink 2 / MikroKopter) with cameras."),
    ("onboard", "gcs.cli.onboard", "The onboard process: camera → estimator → PID (9) → board."),
    ("vehicle", "gcs.cli.vehicle", "Vehicles: list, configure, info, telemetry, bench, flash."),
    (None, "gcs.cli.status", "Live status of every vehicle (one row each)."),
    (None, "gcs.cli.commands", "Vehicle commands: arm, disarm, takeoff, land, hold, estop."),
    ("params", "gcs.cli.params", "Vehicle parameters: list, get, set, diff, save, load."),
    ("mission", "gcs.cli.mission", "Missions: upload, download, clear (WPL 110 / planner JSON)."),
    ("keys", "gcs.cli.keys", "MAVLink 2 signing keys: generate, install, list."),
    ("plan", "gcs.cli.plan", "Plan formation, FSS and coverage missions offline (Sect. 6)."),
    (None, "gcs.cli.report", "Report of a run: PNG plots and a Markdown summary."),
    ("logs", "gcs.cli.logs", "Runs and their logs: list, show, export (CSV, MCAP)."),
    (None, "gcs.cli.detect", "Find ring patterns in images, folders and videos."),
    ("pattern", "gcs.cli.pattern", "Printable ring patterns (with IDs) at true scale."),
    ("camera", "gcs.cli.camera", "Camera calibration (chessboard) to ROS camera_info YAML."),
    ("experiment", "gcs.cli.experiment", "Reproduce the paper's experiments (Tables 1 and 2)."),
    (None, "gcs.cli.sysid", "Fit the linear MAV model to flight logs (least squares)."),
    ("bench", "gcs.cli.bench", "Benchmarks: vision, render, sim, onboard, ground, planners."),
]

helpstyle.install()
app = typer.Typer(
    name="gcs",
    help=(
        "Ground station, onboard software and simulator for GPS-denied MAV swarms that hold "
        "formation by seeing each other's ring patterns (Saska et al. 2016)."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="markdown",  # not "rich": its markup eats units in brackets ([s], [m])
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"gcs {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    verbose: int = typer.Option(
        0,
        "--verbose",
        "-v",
        count=True,
        show_default=False,
        help="More log output on stderr (-v info, -vv debug).",
    ),
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    level = logging.WARNING - 10 * min(verbose, 2)
    logging.basicConfig(
        level=level, stream=sys.stderr, format="%(asctime)s %(name)s %(levelname)s: %(message)s"
    )


for _name, _module, _help in _GROUPS:
    _mod = importlib.import_module(_module)
    if _name is None:
        _mod.register(app)
    else:
        app.add_typer(_mod.app, name=_name, help=_help)


def main() -> None:
    """Console-script entry point: run the app, turn GcsError into one line + exit code."""
    try:
        app()
    except GcsError as e:
        for line in str(e).splitlines() or [type(e).__name__]:
            err_console.print(
                f"[bold red]error:[/] {escape(line)}", highlight=False, soft_wrap=True
            )
        sys.exit(e.exit_code)
    except KeyboardInterrupt:
        err_console.print("interrupted")
        sys.exit(130)
    except typer.Exit:
        raise
    except OSError as e:
        err_console.print(f"[bold red]error:[/] {escape(str(e))}", highlight=False, soft_wrap=True)
        sys.exit(EXIT_USAGE if isinstance(e, FileNotFoundError) else 1)


if __name__ == "__main__":
    main()
