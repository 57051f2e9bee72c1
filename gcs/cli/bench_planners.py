"""``gcs bench planners``: the planners' targets of issues 8 and 9 on the example scenarios.

Coverage (paper-sized: 3 MAVs, 7 m x 6 m, 10 cm grid) plan time, violations, collisions;
tangible vs basic FSS (the scenario seed, and over seeds 0..N-1 with a basic-vs-basic control);
formation initial plan / MPC step times and flight figures; standard
FSS on sphere / Rastrigin / Rosenbrock.  Timings are wall-clock on this machine; set
OMP_NUM_THREADS=1 on a shared machine (BLAS threads slow the small SLSQP problems down).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from gcs.cli.common import print_json
from gcs.cli.progress import progress
from gcs.cli.tables import print_rich_table

SCEN = Path(__file__).resolve().parents[2] / "hil_configs" / "scenarios"
SHAPES = ("triangle", "line", "passage")


def _fss_functions(iterations: int, runs: int) -> list[dict[str, Any]]:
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


def _fss_seeds(scenario: Path, seeds: int, first: int = 0) -> dict[str, Any]:
    """The cost target over scenario seeds first..first+seeds-1: tangible vs basic FSS, each run with
    the scenario's parameters (the same for both) and that seed.

    Issue 9's target is read over the seeds: the tangible's mean best cost within 10 % of the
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


def register(app: typer.Typer) -> None:
    @app.command("coverage-soak")
    def coverage_soak(
        scenario: Path = typer.Option(
            SCEN / "coverage_paper.toml", "--scenario", help="Coverage scenario TOML."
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
        scenarios: Path = typer.Option(SCEN, "--scenarios", help="Folder of the scenarios."),
        fss_seeds: int = typer.Option(
            -1,
            "--fss-seeds",
            help="Seeds of the FSS cost target over seeds, with its control (default 20, 8 --quick).",
        ),
    ) -> None:
        """Coverage, FSS and formation planners against their targets (docs/BENCHMARKS.md)."""
        import contextlib

        from gcs.config import load_scenario
        from gcs.planners import runner

        out: dict[str, Any] = {}
        running = contextlib.ExitStack()  # the spinner, until the figures are in
        step = running.enter_context(progress("bench planners", enabled=not json_out))
        step.say("coverage")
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
        n_seeds = (8 if quick else 20) if fss_seeds < 0 else fss_seeds
        step.say("fss seeds")
        if n_seeds > 0:
            out["fss_seeds"] = _fss_seeds(scenarios / "fss_paper.toml", n_seeds)
        for shape in SHAPES:
            step.say(f"formation {shape}")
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
        step.say("fss functions")
        out["fss_functions"] = _fss_functions(200 if quick else 2000, 3 if quick else 5)
        running.close()
        tg = {
            "coverage_plan_le_10s": out["coverage"]["plan_s"] <= 10.0,
            "coverage_zero_violations": out["coverage"]["constraint_violations"] == 0
            and out["coverage"]["collisions"] == 0,
            "fss_within_10pct": out["fss"]["tangible_over_basic"] <= 1.10,
            "fss_inner_and_hard_range_kept": out["fss"]["inner_zone_violations"] == 0
            and out["fss"]["hard_range_violations"] == 0,
        }
        if "fss_seeds" in out:  # issue 9's target over the seeds (_fss_seeds docstring)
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
        if json_out:
            print_json(out)
            return
        from rich.table import Table

        keys = ("coverage", "fss", "fss_seeds", *(f"formation_{s}" for s in SHAPES))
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
