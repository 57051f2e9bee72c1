"""``gcs mission run formation|fss|coverage SCENARIO.toml``: fly a planned mission in the
simulator (``gcs sim`` + one ``gcs onboard run`` per vehicle, this process as the ground
station); see :mod:`gcs.experiments.flights`.

Each run writes ``runs/<YYYYmmdd-HHMMSS>-<mission>-<scenario>/`` (the launcher's run.json,
the simulator's truth, every vehicle's .tlog/.csv, ``flight.json`` with the figures below,
mission-specific CSVs and the ``gcs report`` figures).  With ``--json`` the figures are printed
under stable keys (SI units): formation — ``obstacle_violations``, ``min_clearance_m``,
``collisions``, ``min_distance_m``, ``visibility_fraction``, ``reached_target``,
``step_ms_median``; fss — ``best_cost``, ``basic_best_cost_same_iterations``,
``constraint_violations``, ``inner_zone_violations``, ``hard_range_violations``,
``collisions``, ``field_source`` (``sensor``: the cost (13) measured by the simulator's field
sensors, NAMED_VALUE_FLOAT "FIELD"; ``ground``: computed on the ground), ``field_samples``;
coverage — ``plan_s``, ``best_cost``, ``coverage_fraction``,
``constraint_violations``, ``collisions``.  All measured on the simulator's ground truth.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from gcs.cli.common import err_console, print_json
from gcs.cli.progress import progress
from gcs.cli.tables import print_rich_table

run_app = typer.Typer(no_args_is_help=True, help="Fly a planned mission in the simulator.")

SpeedOpt = typer.Option(1.0, "--speed", min=0.1, max=20.0, help="Simulated s per wall second.")
RunsOpt = typer.Option(
    Path("runs"), "--runs", envvar="GCS_RUNS", help="Folder for the run directories."
)
JsonOpt = typer.Option(False, "--json", help="Print the figures as JSON on stdout.")
NoReportOpt = typer.Option(False, "--no-report", help="Skip the gcs report figures.")
FpsOpt = typer.Option(None, "--camera-fps", min=1.0, help="Override the cameras' frame rate.")

_SHOW = {
    "formation": ("obstacle_violations", "min_clearance_m", "collisions", "min_distance_m",
                  "visibility_fraction", "reached_target", "end_error_m", "step_ms_median",
                  "mpc_steps", "shape_sigma_min"),
    "fss": ("iterations", "stop_reason", "best_cost", "basic_best_cost_same_iterations",
            "tangible_over_basic", "inner_zone_violations", "hard_range_violations",
            "collisions", "min_distance_m", "max_distance_m", "stops", "returns"),
    "coverage": ("plan_s", "planned_coverage_fraction", "coverage_fraction", "best_cost",
                 "constraint_violations", "collisions", "min_distance_m", "final_error_m"),
}  # fmt: skip


def _show(res: dict[str, Any], json_out: bool) -> None:
    if json_out:
        print_json(res)
        return
    from rich.table import Table

    t = Table(title=f"mission run {res['mission']}: {res['scenario']}", show_header=False)
    for k in _SHOW[res["mission"]]:
        v = res.get(k)
        t.add_row(k, f"{v:.4g}" if isinstance(v, float) else str(v))
    print_rich_table(t)
    err_console.print(f"run directory: {res['run_dir']}")


@run_app.command("formation")
def formation(
    scenario: Path = typer.Argument(..., help="Scenario TOML with [planner] name = 'formation'."),
    speed: float = SpeedOpt,
    runs: Path = RunsOpt,
    max_time: float | None = typer.Option(None, "--max-time", help="MPC time limit [s]."),
    camera_fps: float | None = FpsOpt,
    no_report: bool = NoReportOpt,
    json_out: bool = JsonOpt,
) -> None:
    """Leader–follower formation: the MPC at 10 Hz from the reported states."""
    from gcs.experiments import flight_formation

    opt = flight_formation.FormationFlightOptions(
        speed=speed, runs_root=runs, max_time_s=max_time, camera_fps=camera_fps,
        report=not no_report,
    )  # fmt: skip
    with progress("mission run formation", enabled=not json_out):
        res = flight_formation.fly_formation_mission(scenario, opt)
    _show(res, json_out)


@run_app.command("fss")
def fss(
    scenario: Path = typer.Argument(..., help="Scenario TOML with [planner] name = 'fss'."),
    speed: float = SpeedOpt,
    runs: Path = RunsOpt,
    iterations: int | None = typer.Option(None, "--iterations", min=1, help="Iteration budget."),
    field_source: str = typer.Option(
        "sensor",
        "--field-source",
        help="Cost (13) from the vehicles' field sensors (NAMED_VALUE_FLOAT FIELD of gcs sim) "
        "or computed on the ground at the reported positions (fallback without a sensor).",
    ),
    camera_fps: float | None = FpsOpt,
    no_report: bool = NoReportOpt,
    json_out: bool = JsonOpt,
) -> None:
    """Tangible FSS with the simulated vehicles; Fig. 26 from the flight."""
    from gcs.cli.common import EXIT_USAGE, fail
    from gcs.experiments import flight_swarm

    if field_source not in ("sensor", "ground"):
        fail(f"--field-source {field_source}: must be 'sensor' or 'ground'", EXIT_USAGE)
    opt = flight_swarm.SwarmFlightOptions(
        speed=speed, runs_root=runs, iterations=iterations, camera_fps=camera_fps,
        report=not no_report, field_source=field_source,
    )  # fmt: skip
    with progress("mission run fss", enabled=not json_out):
        res = flight_swarm.fly_fss_mission(scenario, opt)
    _show(res, json_out)


@run_app.command("coverage")
def coverage(
    scenario: Path = typer.Argument(..., help="Scenario TOML with [planner] name = 'coverage'."),
    speed: float = SpeedOpt,
    runs: Path = RunsOpt,
    camera_fps: float | None = FpsOpt,
    no_report: bool = NoReportOpt,
    json_out: bool = JsonOpt,
) -> None:
    """PSO coverage: plan, upload the missions, fly them."""
    from gcs.experiments import flight_swarm

    opt = flight_swarm.SwarmFlightOptions(
        speed=speed, runs_root=runs, camera_fps=camera_fps, report=not no_report
    )
    with progress("mission run coverage", enabled=not json_out):
        res = flight_swarm.fly_coverage_mission(scenario, opt)
    _show(res, json_out)
