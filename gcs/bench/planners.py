"""``gcs bench planners``: the planners' targets on the example scenarios.

Coverage (paper-sized: 3 MAVs, 7 m x 6 m, 10 cm grid) plan time, violations, collisions;
tangible vs basic FSS (the scenario seed, and over seeds 0..N-1 with a basic-vs-basic control);
formation initial plan / MPC step times and flight figures; standard
FSS on sphere / Rastrigin / Rosenbrock.  Timings are wall-clock on this machine; set
OMP_NUM_THREADS=1 on a shared machine (BLAS threads slow the small SLSQP problems down).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

SCEN = Path(__file__).resolve().parents[2] / "hil_configs" / "scenarios"
SHAPES = ("triangle", "line", "passage")


def fss_functions(iterations: int, runs: int) -> list[dict[str, Any]]:
    import numpy as np

    from gcs.planners import fss

    rows = []
    for name, (fn, lo, hi) in fss.BENCHMARKS.items():
        for dim in (2, 10, 30):
            vals = [
                fss.fss_minimize(
                    fn,
                    [lo] * dim,
                    [hi] * dim,
                    fss.FssParams(iterations=iterations),
                    np.random.default_rng(seed),
                ).best_f
                for seed in range(runs)
            ]
            rows.append(
                {
                    "function": name,
                    "dim": dim,
                    "iterations": iterations,
                    "mean_best": float(np.mean(vals)),
                    "std_best": float(np.std(vals)),
                }
            )
    return rows


CONTROL_SEED_OFFSET = 10_000  # the control basic-FSS runs use seeds s + this


def fss_seeds(scenario: Path, seeds: int, first: int = 0) -> dict[str, Any]:
    """The cost target over scenario seeds first..first+seeds-1: tangible vs basic FSS, each run with
    the scenario's parameters (the same for both) and that seed.

    The cost target is read over the seeds: the tangible's mean best cost within 10 % of the
    basic's (``mean_ratio``).  Per seed the pairing is a lottery on maps with two basins — a
    run's basin is set by its first random moves — so the per-seed fraction within 10 % is
    reported next to a **control**: the basic FSS against itself with seed s + 10000
    (``basic_self_within_10_percent_fraction``), the fraction a search as good as the basic
    one would reach (docs/PLANNERS.md "The cost target")."""
    import numpy as np

    from gcs.config import load_scenario
    from gcs.planners import runner

    cfg = load_scenario(scenario)
    ratios, tang, basic, control, viol = [], [], [], [], 0
    for s in range(first, first + seeds):
        c = cfg.model_copy(update={"seed": s})
        r = runner.run_fss(c)
        ratios.append(r["tangible_over_basic"])
        tang.append(r["best_cost"])
        basic.append(r["basic_best_cost_same_iterations"])
        control.append(runner.basic_fss_best(c, s + CONTROL_SEED_OFFSET)[r["iterations_flown"] - 1])
        viol += r["constraint_violations"] + r["collisions"]
    ratio, tang_a, basic_a = np.array(ratios), np.array(tang), np.array(basic)
    control_ratio = np.array(control) / basic_a
    # the map's global basin (fss_paper: 0.1429 at (0, 0, -4) m; the other basin is 0.1673)
    glob = 1.05 * min(tang_a.min(), basic_a.min())
    return {
        "seeds": seeds,
        "first_seed": first,
        "mean_best_tangible": float(tang_a.mean()),
        "mean_best_basic": float(basic_a.mean()),
        "mean_ratio": float(tang_a.mean() / basic_a.mean()),
        "within_10_percent_fraction": float(np.mean(ratio <= 1.10)),
        "basic_self_within_10_percent_fraction": float(np.mean(control_ratio <= 1.10)),
        "ratio_median": float(np.median(ratio)),
        "ratio_max": float(ratio.max()),
        "tangible_global_basin_runs": int(np.sum(tang_a <= glob)),
        "basic_global_basin_runs": int(np.sum(basic_a <= glob)),
        "control_global_basin_runs": int(np.sum(np.array(control) <= glob)),
        "violations_and_collisions": int(viol),
    }


def run(
    scenarios: Path, quick: bool, seeds: int, on_step: Callable[[str], None] = lambda _: None
) -> dict[str, Any]:
    """Every planner case on the scenarios in ``scenarios`` (``seeds`` < 0: 20, 8 with
    ``quick``), and under ``targets`` whether each target is met; ``on_step`` names each case
    as it starts."""
    from gcs.config import load_scenario
    from gcs.planners import runner

    out: dict[str, Any] = {}
    on_step("coverage")
    cov = runner.run_coverage(load_scenario(scenarios / "coverage_paper.toml"))
    out["coverage"] = {
        k: cov[k]
        for k in (
            "plan_s",
            "best_cost",
            "coverage_fraction",
            "constraint_violations",
            "collisions",
            "grid_cells",
        )
    }
    f = runner.run_fss(load_scenario(scenarios / "fss_paper.toml"))
    out["fss"] = {
        k: f[k]
        for k in (
            "plan_s",
            "best_cost",
            "basic_best_cost",
            "tangible_over_basic",
            "inner_zone_violations",
            "hard_range_violations",
            "collisions",
        )
    }
    n_seeds = (8 if quick else 20) if seeds < 0 else seeds
    on_step("fss seeds")
    if n_seeds > 0:
        out["fss_seeds"] = fss_seeds(scenarios / "fss_paper.toml", n_seeds)
    for shape in SHAPES:
        on_step(f"formation {shape}")
        r = runner.run_formation(load_scenario(scenarios / f"formation_{shape}.toml"))
        out[f"formation_{shape}"] = {
            k: r[k]
            for k in (
                "initial_plan_ms",
                "step_ms_median",
                "step_ms_p95",
                "step_cpu_ms_median",
                "leg_plan_ms",
                "shape_sigma_min",
                "shape_changed_fraction",
                "obstacle_violations",
                "min_clearance_m",
                "collisions",
                "visibility_fraction",
                "reached_target",
            )
        }
    on_step("fss functions")
    out["fss_functions"] = fss_functions(200 if quick else 2000, 3 if quick else 5)
    tg = {
        "coverage_plan_le_10s": out["coverage"]["plan_s"] <= 10.0,
        "coverage_zero_violations": out["coverage"]["constraint_violations"] == 0
        and out["coverage"]["collisions"] == 0,
        "fss_within_10pct": out["fss"]["tangible_over_basic"] <= 1.10,
        "fss_inner_and_hard_range_kept": out["fss"]["inner_zone_violations"] == 0
        and out["fss"]["hard_range_violations"] == 0,
    }
    if "fss_seeds" in out:  # the cost target over the seeds (fss_seeds)
        fs = out["fss_seeds"]
        tg["fss_seeds_mean_within_10pct"] = fs["mean_ratio"] <= 1.10
        tg["fss_seeds_zero_violations"] = fs["violations_and_collisions"] == 0
    for shape in SHAPES:
        fr = out[f"formation_{shape}"]
        # every initial plan: the first leg's and each later leg's (turnarounds)
        fr["initial_plan_ms_max"] = max([fr["initial_plan_ms"], *fr["leg_plan_ms"]])
        tg[f"formation_{shape}_initial_le_300ms"] = fr["initial_plan_ms_max"] <= 300
        tg[f"formation_{shape}_step_median_le_10ms"] = fr["step_ms_median"] <= 10
        tg[f"formation_{shape}_zero_violations"] = fr["obstacle_violations"] == 0 and (
            fr["collisions"] == 0
        )
        tg[f"formation_{shape}_visibility_ge_98pct"] = fr["visibility_fraction"] >= 0.98
        tg[f"formation_{shape}_reached"] = bool(fr["reached_target"])
    out["targets"] = tg
    return out
