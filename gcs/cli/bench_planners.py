"""``gcs bench coverage-soak`` and ``gcs bench planners``: options and printing; the cases are
:mod:`gcs.bench.coverage` and :mod:`gcs.bench.planners`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from gcs.bench import planners as bp
from gcs.cli.common import print_json
from gcs.cli.progress import progress
from gcs.cli.tables import print_rich_table


def register(app: typer.Typer) -> None:
    @app.command("coverage-soak")
    def coverage_soak(
        scenario: Path = typer.Option(
            bp.SCEN / "coverage_paper.toml", "--scenario", help="Coverage scenario TOML."
        ),
        flights: int = typer.Option(10, "--flights", min=1, help="Flights, flown in sequence."),
        speed: float = typer.Option(1.0, "--speed", min=0.1, max=20.0, help="gcs sim --speed."),
        runs: Path = typer.Option(
            Path("runs"), "--runs", envvar="GCS_RUNS", help="Folder for the run directories."
        ),
        json_out: bool = typer.Option(False, "--json", help="JSON on stdout."),
    ) -> None:
        """Fly `gcs mission run coverage` N times in sequence: each flight's constraint
        violations and flown vs planned coverage (exit 1 unless every flight has 0 violations
        and coverage within 3 points of the plan; docs/BENCHMARKS.md)."""
        from gcs.bench.coverage import soak

        with progress("coverage soak", flights, enabled=not json_out) as step:

            def done(k: int, row: dict[str, Any]) -> None:
                step.advance()
                step.say(f"flight {k + 1}: {'ok' if row['ok'] else 'FAILED'}")

            out = soak(scenario, flights, runs, speed=speed, on_flight=done)
        if json_out:
            print_json(out)
        else:
            from rich.table import Table

            tab = Table(title=f"coverage soak: {out['flights_ok']} of {flights} flights ok")
            for col in ("flight", "violations", "coverage", "planned", "final error m", "load"):
                tab.add_column(col)
            for k, r in enumerate(out["flights"]):
                if "error" in r:
                    tab.add_row(str(k + 1), f"[red]{r['error']}[/]", "", "", "", "")
                    continue
                tab.add_row(
                    str(k + 1),
                    str(r["constraint_violations"]),
                    f"{100 * r['coverage_fraction']:.1f} %",
                    f"{100 * r['planned_coverage_fraction']:.1f} %",
                    f"{r['final_error_m']:.2f}",
                    f"{r['load_1min']:.1f}",
                )
            print_rich_table(tab)
        if out["flights_ok"] < flights:
            raise typer.Exit(1)

    @app.command("planners")
    def planners(
        json_out: bool = typer.Option(False, "--json", help="JSON on stdout."),
        quick: bool = typer.Option(False, "--quick", help="Fewer FSS benchmark iterations."),
        scenarios: Path = typer.Option(bp.SCEN, "--scenarios", help="Folder of the scenarios."),
        fss_seeds: int = typer.Option(
            -1,
            "--fss-seeds",
            help="Seeds of the FSS cost target over seeds, with its control (default 20, 8 --quick).",
        ),
    ) -> None:
        """Coverage, FSS and formation planners against their targets (docs/BENCHMARKS.md)."""
        with progress("bench planners", enabled=not json_out) as step:  # until the figures are in
            out = bp.run(scenarios, quick, fss_seeds, step.say)
        tg = out["targets"]
        if json_out:
            print_json(out)
            return
        from rich.table import Table

        keys = ("coverage", "fss", "fss_seeds", *(f"formation_{s}" for s in bp.SHAPES))
        for key in (k for k in keys if k in out):
            t = Table(title=key, show_header=False)
            for k, v in out[key].items():
                t.add_row(k, f"{v:.4g}" if isinstance(v, float) else str(v))
            print_rich_table(t)
        t = Table(title="standard FSS (30 fish)")
        for c in ("function", "dim", "iterations", "mean_best", "std_best"):
            t.add_column(c)
        for r in out["fss_functions"]:
            t.add_row(
                r["function"],
                str(r["dim"]),
                str(r["iterations"]),
                f"{r['mean_best']:.4g}",
                f"{r['std_best']:.3g}",
            )
        print_rich_table(t)
        t = Table(title="targets")
        t.add_column("target")
        t.add_column("met")
        for k, v in tg.items():
            t.add_row(k, "yes" if v else "[red]no[/]")
        print_rich_table(t)
