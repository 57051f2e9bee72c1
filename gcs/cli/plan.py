"""``gcs plan …``: offline planning of the paper's three multi-MAV scenarios (Sect. 6).

The planners are pure computations (gcs/planners); these commands load a scenario, run one,
print a summary (or ``--json`` with stable keys) and write plots / missions.  Heavy modules
are imported inside the commands so that ``gcs --help`` stays fast.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from gcs.cli.common import EXIT_USAGE, err_console, fail, print_json
from gcs.cli.progress import progress
from gcs.cli.tables import print_rich_table

app = typer.Typer(no_args_is_help=True, help="Plan formation, FSS and coverage missions offline.")


def _load(path: Path) -> Any:
    from gcs.config import load_scenario

    return load_scenario(path)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return ", ".join(_fmt(x) for x in v) or "—"
    return str(v)


def _summary(title: str, rows: dict[str, Any]) -> None:
    from rich.table import Table

    t = Table(title=title, show_header=False)
    for k, v in rows.items():
        t.add_row(k, _fmt(v))
    print_rich_table(t)


@app.command("coverage")
def coverage(
    scenario: Path = typer.Argument(..., help="Scenario TOML with [planner] name = 'coverage'."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON on stdout."),
    plot: Path | None = typer.Option(None, "--plot", help="Write the map + cost plot (PNG)."),
    missions: Path | None = typer.Option(
        None, "--missions", help="Write the per-vehicle missions (JSON, docs/PLANNERS.md)."
    ),
) -> None:
    """PSO swarm distribution and deployment (eq. 14, Fig. 27)."""
    from gcs.experiments.planner_output import plan_coverage

    with progress("plan coverage", enabled=not json_out):
        res = plan_coverage(
            _load(scenario), str(plot) if plot else None, str(missions) if missions else None
        )
    if json_out:
        print_json(res)
        return
    _summary(
        f"coverage plan: {res['scenario']}",
        {
            k: res[k]
            for k in (
                "plan_s",
                "initial_cost",
                "best_cost",
                "coverage_fraction",
                "constraint_violations",
                "collisions",
                "min_distance_m",
                "max_distance_m",
                "reverts",
                "deployment_s",
            )
        },
    )
    for k, v in res["files"].items():
        err_console.print(f"wrote {k}: {v}")


@app.command("fss")
def fss_cmd(
    scenario: Path = typer.Argument(..., help="Scenario TOML with [planner] name = 'fss'."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON on stdout."),
    out: Path | None = typer.Option(
        None, "--out", help="Folder for fss_cost_progress.csv/.png (Fig. 26 comparison)."
    ),
) -> None:
    """Tangible FSS vs basic FSS on the same map and start (eq. 13, Fig. 26)."""
    from gcs.experiments.planner_output import plan_fss

    with progress("plan fss", enabled=not json_out):
        res = plan_fss(_load(scenario), str(out) if out else None)
    if json_out:
        print_json(res)
        return
    _summary(
        f"tangible FSS: {res['scenario']}",
        {
            k: res[k]
            for k in (
                "plan_s",
                "iterations",
                "best_cost",
                "basic_best_cost",
                "tangible_over_basic",
                "constraint_violations",
                "collisions",
                "min_distance_m",
                "max_distance_m",
                "stops",
                "returns",
            )
        },
    )
    for k, v in res["files"].items():
        err_console.print(f"wrote {k}: {v}")


@app.command("formation")
def formation(
    scenario: Path = typer.Argument(..., help="Scenario TOML with [planner] name = 'formation'."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON on stdout."),
    plot: Path | None = typer.Option(None, "--plot", help="Write the trajectory plot (PNG)."),
    missions: Path | None = typer.Option(
        None, "--missions", help="Write the per-vehicle missions (JSON, docs/PLANNERS.md)."
    ),
) -> None:
    """Leader–follower formation in a receding horizon (eqs. 10–12).

    Obstacles: cylinders and convex polygons (their true distance; a non-convex polygon is
    planned around by its convex hull).  ``--json``: the result with ``trajectories`` (dt_s,
    t_s, leader_m, members_m per member, members_yaw_rad, sigma); ``initial_plan_ms`` is the
    first leg's plan, ``leg_plan_ms`` the later legs' (turnarounds)."""
    from gcs.experiments.planner_output import plan_formation

    if plot is not None and not plot.parent.is_dir():
        fail(f"--plot {plot}: folder {plot.parent} does not exist", EXIT_USAGE)
    cfg = _load(scenario)
    with progress("plan formation", enabled=not json_out):
        res = plan_formation(cfg, str(plot) if plot else None, str(missions) if missions else None)
    if json_out:
        print_json(res)
        return
    _summary(
        f"formation: {res['scenario']}",
        {
            k: res[k]
            for k in (
                "initial_plan_ms",
                "leg_plan_ms",
                "step_ms_median",
                "step_cpu_ms_median",
                "steps",
                "duration_s",
                "obstacle_violations",
                "min_clearance_m",
                "collisions",
                "visibility_fraction",
                "reached_target",
                "shape_sigma_min",
            )
        },
    )
    for k, v in res["files"].items():
        err_console.print(f"wrote {k}: {v}")
