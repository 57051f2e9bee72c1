"""``gcs report RUN_DIR [--out DIR] [--json]``: PNG plots and a Markdown summary of a run.

Writes ``trajectories.png`` (top view with obstacles), ``distances.png`` (relative distance from
the onboard cameras against ground truth, as the paper's Fig. 19/21), ``errors.png`` (control
errors over time) and ``report.md`` embedding them; see :mod:`gcs.experiments.report`.
"""

from __future__ import annotations

from pathlib import Path

import typer

from gcs.cli.common import console, print_json


def report(
    run_dir: Path = typer.Argument(..., help="Run directory (see gcs logs list)."),
    out: Path | None = typer.Option(None, "--out", "-o", help="Write here (default: RUN_DIR)."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """Write plots and a Markdown summary of a run."""
    from gcs.experiments.report import load_run, write_report

    run = load_run(run_dir)
    res = write_report(run, out)
    if json_out:
        print_json(res)
        return
    console.print(f"wrote {Path(res['out']) / 'report.md'} and {', '.join(res['figures'])}")


def register(root: typer.Typer) -> None:
    root.command("report", rich_help_panel="Ground station")(report)
