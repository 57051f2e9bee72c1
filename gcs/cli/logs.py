"""``gcs logs list|show|export``: the runs that ``gcs demo``, ``gcs mission run`` and the
experiments write, and their logs.

Runs are looked for under ``runs/`` (where the project writes them), or the folder given
with ``--runs`` or ``$GCS_RUNS`` (which also tells ``gcs demo``, ``gcs mission run`` and
``gcs experiment hover`` where to write them).  A run is a folder with the launcher's ``run.json`` or
with onboard logs (``*.csv`` experiment logs, ``*.tlog`` MAVLink logs, flat or one folder per
vehicle); a command that takes RUN accepts its path, its name under the runs folder, or
``latest``.  The .tlog files open with pymavlink's tools (``mavlogdump.py FILE.tlog``);
``export`` writes one CSV (PlotJuggler) or MCAP (Foxglove, PlotJuggler) file per vehicle.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from gcs.cli.common import console, err_console, print_json
from gcs.cli.tables import Col, WideOpt, key_values, print_table
from gcs.errors import DataError, UsageError

app = typer.Typer(no_args_is_help=True, help="Find, show and export run logs.")

RunsOpt = typer.Option(
    Path("runs"), "--runs", envvar="GCS_RUNS", help="Folder the runs are in (searched below)."
)
JsonOpt = typer.Option(False, "--json", help="Print JSON on stdout.")


def _info(root: Path, p: Path) -> dict[str, Any]:
    """What ``list`` and ``show`` say about the run folder ``p``."""
    from gcs.experiments.report import load_run

    man = _manifest(p)
    row: dict[str, Any] = {
        "run": str(p.relative_to(root)) if p != root and p.is_relative_to(root) else str(p),
        "path": str(p),
        "report": (p / "report.md").is_file(),
    }
    try:
        run = load_run(p)
    except DataError as e:  # only .tlog files, or a broken CSV: still listed
        row.update(vehicles=[], duration_s=None, tlogs=len(list(p.glob("**/*.tlog"))),
                   scenario=man.get("name"), problem=str(e))  # fmt: skip
        return row
    row.update(
        vehicles=[v.name for v in run.vehicles],
        duration_s=run.duration_s,
        tlogs=len(run.tlogs),
        scenario=run.scenario.name if run.scenario is not None else man.get("name"),
        logs={v.name: {"csv": str(v.path), "rows": len(v.t)} for v in run.vehicles},
        tlog_files=[str(t) for t in run.tlogs],
    )
    return row


def _manifest(p: Path) -> dict[str, Any]:
    from gcs.errors import DataError
    from gcs.inputs import load_json

    try:
        doc = load_json(p / "run.json", "json")
    except DataError:
        return {}
    return doc if isinstance(doc, dict) else {}


def _resolve(run: str, runs: Path) -> Path:
    """RUN as a path, a name under ``runs``, or ``latest``; UsageError if none is a run."""
    from gcs.experiments.report import find_runs

    if run == "latest":
        found = find_runs(runs)
        if not found:
            raise UsageError(f"{runs}: no runs in it")
        return max(found, key=lambda q: q.stat().st_mtime)
    for cand in (Path(run), runs / run):
        if cand.is_dir():
            return cand
    raise UsageError(f"{run}: no such run (not a folder, nor a run under {runs})")


@app.command("list")
def list_runs(
    root: Path | None = typer.Argument(None, help="Folder to search (default: --runs)."),
    runs: Path = RunsOpt,
    json_out: bool = JsonOpt,
    wide: bool = WideOpt,
) -> None:
    """List the runs: vehicles, duration, .tlog files, scenario, report."""
    from gcs.experiments.report import find_runs

    base = root or runs
    rows = [_info(base, p) for p in find_runs(base)]
    if json_out:
        print_json({"runs": [{k: r.get(k) for k in ("run", "path", "vehicles", "duration_s",
                    "tlogs", "scenario", "report", "problem") if k in r} for r in rows]})  # fmt: skip
        return
    if not rows:
        console.print(f"no runs under {base}", highlight=False)
        return
    print_table(
        ["run", "vehicles", Col("s", "right"), Col("tlogs", "right"), "scenario", "report"],
        [
            [
                r["run"],
                ", ".join(r["vehicles"]) or ("no CSV logs" if "problem" in r else "—"),
                "—" if r["duration_s"] is None else f"{r['duration_s']:.1f}",
                str(r["tlogs"]),
                r["scenario"] or "—",
                "yes" if r["report"] else "no",
            ]
            for r in rows
        ],
        title=f"{len(rows)} run(s) under {base}",
        wide=wide,
    )


@app.command("show")
def show(
    run: str = typer.Argument(..., help="Run folder, its name under --runs, or 'latest'."),
    runs: Path = RunsOpt,
    json_out: bool = JsonOpt,
) -> None:
    """One run: scenario, vehicles and their logs, duration, report."""
    p = _resolve(run, runs)
    info = _info(runs, p)
    if "problem" in info and not info["tlogs"]:
        raise DataError(info["problem"])
    if json_out:
        print_json(info)
        return
    pairs: list[tuple[str, str]] = [
        ("run", info["path"]),
        ("scenario", info["scenario"] or "—"),
        ("duration", "—" if info["duration_s"] is None else f"{info['duration_s']:.1f} s"),
        ("report", str(p / "report.md") if info["report"] else "none (gcs report RUN)"),
    ]
    for name, lg in info.get("logs", {}).items():
        pairs.append((name, f"{lg['rows']} rows, {lg['csv']}"))
    pairs.append((".tlog", f"{info['tlogs']} file(s)"))
    key_values(pairs, title=f"run {info['run']}")


@app.command("export")
def export(
    run: str = typer.Argument(..., help="Run folder, its name under --runs, or 'latest'."),
    fmt: str = typer.Option("mcap", "--format", "-f", help="mcap (Foxglove) or csv (PlotJuggler)."),
    out: Path | None = typer.Option(None, "--out", "-o", help="Folder (default RUN/export)."),
    runs: Path = RunsOpt,
    json_out: bool = JsonOpt,
) -> None:
    """Write one file per vehicle for PlotJuggler / Foxglove (CSV or MCAP)."""
    from gcs.experiments.report import load_run
    from gcs.onboard.log_export import write_csv, write_mcap

    if fmt not in ("csv", "mcap"):
        raise UsageError(f"--format {fmt}: must be 'csv' or 'mcap'")
    p = _resolve(run, runs)
    loaded = load_run(p)
    dest = out or p / "export"
    dest.mkdir(parents=True, exist_ok=True)
    files = []
    for v in loaded.vehicles:
        f = dest / f"{v.name}.{fmt}"
        if fmt == "csv":
            files.append({"vehicle": v.name, "file": str(f), "rows": write_csv(f, v.cols)})
        else:
            files.append(
                {"vehicle": v.name, "file": str(f), "messages": write_mcap(f, v.name, v.cols)}
            )
    if json_out:
        print_json({"run": str(p), "format": fmt, "files": files})
        return
    for x in files:
        n = x["rows"] if fmt == "csv" else sum(x["messages"].values())
        err_console.print(f"{x['vehicle']}: {n} {'rows' if fmt == 'csv' else 'messages'} → {x['file']}",
                          highlight=False)  # fmt: skip
