"""``gcs experiment sysid``: fly the identification manoeuvre in the simulator (``gcs sim`` + ``gcs
onboard run`` over the real protocols) and identify the model (8) from the onboard's own log;
prints each parameter's true value, the estimate with its 95 % interval and the error.  Exit 0
when every parameter is within 5 % of the truth, 1 otherwise.  Logic in
:mod:`gcs.experiments.sysid`; registered onto the ``experiment`` group by ``register(app)``.
"""

from __future__ import annotations

import time
from pathlib import Path

import typer

from gcs.cli.common import EXIT_FAILURE, console, err_console, print_json
from gcs.errors import UsageError


def sysid_flight(
    vehicle: Path | None = typer.Option(
        None, "--vehicle", help="Vehicle TOML flown (its [model] is the truth; default mk1)."
    ),
    board: str = typer.Option(
        "mavlink", "--board", help="Flight-board protocol: mavlink (UDP) | mikrokopter (ptys)."
    ),
    speed: float = typer.Option(
        1.0, "--speed", help="Simulated seconds per wall second (processes must keep up)."
    ),
    duration: float = typer.Option(28.0, "--duration", help="Simulated seconds of flight."),
    seed: int = typer.Option(0, "--seed", help="Random seed (sensor noise)."),
    out: Path | None = typer.Option(
        None, "--out", help="Run folder (default runs/STAMP-sysid): logs, run.json."
    ),
    json_out: bool = typer.Option(False, "--json", help="Print the comparison as JSON."),
) -> None:
    """Identify the MAV model from an excitation flight; compare with the simulated truth."""
    from gcs.cli.sysid import print_result, result_dict
    from gcs.experiments.hover import default_vehicle
    from gcs.experiments.sysid import TOLERANCE, excitation_target, run_sysid_flight

    if board not in ("mavlink", "mikrokopter"):
        raise UsageError(f"--board {board}: expected mavlink or mikrokopter")
    if not speed > 0:
        raise UsageError(f"--speed {speed}: must be > 0")
    if duration < 20:
        raise UsageError(f"--duration {duration}: the manoeuvre needs at least 20 s")
    if vehicle is not None:
        from gcs.config import load_vehicle

        base = load_vehicle(vehicle)
    else:
        base = default_vehicle()
    run_dir = (out or Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-sysid").resolve()
    if run_dir.is_dir() and any(run_dir.iterdir()):
        raise UsageError(f"{run_dir}: not empty (a run folder holds one run); choose a new --out")
    if not json_out:
        err_console.print(
            f"gcs experiment sysid: flying {excitation_target()} ({board}, speed {speed:g}) "
            f"in {run_dir}",
            highlight=False,
        )
    r = run_sysid_flight(base, run_dir=run_dir, board=board, speed=speed, duration_s=duration,
                         seed=seed)  # fmt: skip
    m = base.model.mass_kg
    if json_out:
        print_json({"run_dir": str(run_dir), "csv": str(r["csv"]), "within": r["within"],
                    "tolerance": TOLERANCE, "comparison": r["rows"],
                    "fit": result_dict(r["result"], m)})  # fmt: skip
    else:
        print_result(r["result"], m, 1)
        console.print(f"{'parameter':<26} {'true':>8} {'identified':>11} {'error':>8}")
        for x in r["rows"]:
            console.print(
                f"{x['parameter']:<26} {x['true']:>8.4g} {x['identified']:>11.4g} "
                f"{100 * x['error']:>+7.1f} %",
                highlight=False,
            )
        console.print(f"log: {r['csv']}", highlight=False)
    if not r["within"]:
        bad = [x["parameter"] for x in r["rows"] if not x["within"]]
        err_console.print(
            f"[bold red]error:[/] identified {', '.join(bad)} off by more than "
            f"{100 * TOLERANCE:g} %",
            highlight=False,
        )
        raise typer.Exit(EXIT_FAILURE)


def register(app: typer.Typer) -> None:
    app.command(
        "sysid", help="Fly the identification manoeuvre in simulation; identify model (8)."
    )(sysid_flight)
