"""The coverage soak (``gcs bench coverage-soak``): ``gcs mission run coverage`` flown N times,
one flight after the other (each runs the simulator and one onboard process per vehicle: they
would compete for the CPU in parallel), against the target of docs/PLANNERS.md — every flight
with 0 constraint violations and its flown coverage within ``COVERAGE_TOLERANCE`` of the plan.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

COVERAGE_TOLERANCE = 0.03
"""Flown coverage fraction may fall this far below the planned one (3 points)."""

FLIGHT_KEYS = (
    "constraint_violations", "collisions", "coverage_fraction", "planned_coverage_fraction",
    "final_error_m", "flight_wall_s", "run_dir",
)  # fmt: skip


READY_TIMEOUT_S = 600.0
"""Wall seconds each flight's simulator and onboards may take to start (a loaded machine)."""


def flight_ok(r: dict[str, Any], tolerance: float = COVERAGE_TOLERANCE) -> bool:
    """0 violations, 0 collisions, none crashed, coverage within ``tolerance`` of the plan."""
    if r.get("error"):
        return False
    short = r["planned_coverage_fraction"] - r["coverage_fraction"]
    return (
        r["constraint_violations"] == 0
        and r["collisions"] == 0
        and not r.get("crashed")
        and short <= tolerance
    )


def soak(
    scenario: Path,
    flights: int,
    runs_root: Path,
    *,
    speed: float = 1.0,
    on_flight: Callable[[int, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Fly ``flights`` coverage missions in sequence; -> per-flight figures (``FLIGHT_KEYS``,
    ``ok``, ``load_1min`` at its end; ``error`` for a flight that failed to fly, which counts as
    not ok) and the totals over the flights flown (``flights_ok``, worst shortfall of coverage,
    violations)."""
    from gcs.errors import GcsError
    from gcs.experiments.flight_swarm import SwarmFlightOptions, fly_coverage_mission

    opt = SwarmFlightOptions(
        speed=speed, runs_root=runs_root, report=False, ready_timeout_s=READY_TIMEOUT_S
    )
    rows: list[dict[str, Any]] = []
    for k in range(flights):
        try:
            r = fly_coverage_mission(scenario, opt)
        except GcsError as e:
            row: dict[str, Any] = {"error": str(e), "ok": False, "load_1min": os.getloadavg()[0]}
        else:
            row = {key: r[key] for key in FLIGHT_KEYS}
            row["ok"] = flight_ok(r)
            row["load_1min"] = os.getloadavg()[0]
        rows.append(row)
        if on_flight is not None:
            on_flight(k, row)
    flown = [r for r in rows if "error" not in r]
    short = [r["planned_coverage_fraction"] - r["coverage_fraction"] for r in flown]
    return {
        "scenario": str(scenario),
        "flights": rows,
        "flights_ok": sum(r["ok"] for r in rows),
        "failed_to_fly": len(rows) - len(flown),
        "violations": sum(r["constraint_violations"] for r in flown),
        "collisions": sum(r["collisions"] for r in flown),
        "worst_coverage_shortfall": max(short) if short else None,
        "planned_coverage_fraction": flown[0]["planned_coverage_fraction"] if flown else None,
    }
