"""``gcs sysid LOG…``: least-squares fit of the linear MAV model (paper Sect. 4.2) from
experiment logs (CSV written by ``gcs onboard run`` / ``gcs experiment hover``); prints a
``[model]`` snippet for the vehicle TOML.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import typer

from gcs.cli.common import console, print_json


def register(root: typer.Typer) -> None:
    root.command("sysid", help="Fit the linear model (tau, thrust, drag) to flight logs (LSM).")(
        sysid
    )


def sysid(
    logs: list[Path] = typer.Argument(..., help="Experiment CSV logs."),
    mass: float | None = typer.Option(
        None, "--mass", help="Vehicle mass [kg] for max_thrust_n (default: from --vehicle, 1.3)."
    ),
    vehicle: Path | None = typer.Option(None, "--vehicle", help="Vehicle TOML (for its mass)."),
    skip: float = typer.Option(2.0, "--skip", help="Ignore the first SKIP seconds of each log."),
    json_out: bool = typer.Option(False, "--json", help="Print the fit as JSON."),
) -> None:
    """Fit attitude time constant, thrust coefficient and drag by least squares."""
    from gcs.onboard.sysid import identify

    m = mass
    if m is None and vehicle is not None:
        from gcs.config import load_vehicle

        m = load_vehicle(vehicle).model.mass_kg
    m = 1.3 if m is None else m
    res = identify(list(logs), skip_s=skip)
    if json_out:
        d = asdict(res)
        d["mass_kg"] = m
        d["max_thrust_n"] = res.max_thrust_n(m)
        print_json(d)
        return
    console.print(
        f"# {len(logs)} log(s), data: {res.source}, "
        f"{res.samples_attitude} attitude / {res.samples_accel} acceleration rows",
        highlight=False,
        markup=False,
    )
    console.print(res.snippet(m), highlight=False, markup=False)
