"""``gcs bench ...``: measured benchmarks (the measuring code is :mod:`gcs.bench`).

``gcs bench vision [--json] [--quick]``: :mod:`gcs.bench.vision`; ``--json`` prints one object
per case with the keys of :data:`gcs.bench.vision.KEYS`.
"""

from __future__ import annotations

import typer

from gcs.cli import bench_ground, bench_onboard, bench_planners, bench_sim
from gcs.cli.common import console, print_json
from gcs.cli.progress import progress
from gcs.cli.tables import print_rich_table

app = typer.Typer(no_args_is_help=True)


@app.command("vision")
def vision(
    json_out: bool = typer.Option(False, "--json", help="One JSON object per case per line."),
    quick: bool = typer.Option(False, "--quick", help="Fewer frames (a smoke run)."),
    seed: int = typer.Option(1, "--seed", help="Random seed of the rendered scenes."),
) -> None:
    """Ring detector vs cv2.aruco: time per frame, detection rate, false positives, errors."""
    import os

    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    from gcs.bench.vision import NOTES, run_vision

    with progress("bench vision", enabled=not json_out):
        results = run_vision(quick=quick, seed=seed)
    if json_out:
        for r in results:
            print_json(r)
        return
    from rich.table import Table

    tab = Table(title="gcs bench vision (one core)")
    for col in (
        "case",
        "detector",
        "res",
        "median ms",
        "p99 ms",
        "det rate",
        "FP",
        "wrong ID",
        "IDs",
        "err med %",
        "err mean %",
        "err max %",
        "err med mm",
    ):
        tab.add_column(col)

    def f(x, fmt):
        return "-" if x is None else format(x, fmt)

    for r in results:
        tab.add_row(
            r["case"],
            r["detector"],
            r["resolution"],
            f(r["median_ms"], ".3f"),
            f(r["p99_ms"], ".3f"),
            f(r["detection_rate"], ".3f"),
            str(r["false_positives"]),
            str(r["wrong_ids"]),
            str(r["ids_read"]),
            f(r["pos_err_median_pct"], ".3f"),
            f(r["pos_err_mean_pct"], ".3f"),
            f(r["pos_err_max_pct"], ".2f"),
            f(None if r["pos_err_median_m"] is None else 1e3 * r["pos_err_median_m"], ".1f"),
        )
    print_rich_table(tab)
    for note in NOTES:
        console.print(note)


@app.command("render")
def render_bench(
    json_out: bool = typer.Option(False, "--json", help="One JSON object per case per line."),
    frames: int = typer.Option(300, "--frames", help="Frames per case."),
) -> None:
    """Renderer (gcs.sim_vehicle.render) time per frame on one core, typical scenes."""
    from gcs.bench.render import render_times

    with progress("bench render", enabled=not json_out):
        results = render_times(frames)
    if json_out:
        for r in results:
            print_json(r)
        return
    for r in results:
        console.print(f"{r['case']:55s} median {r['median_ms']:.3f} ms  p99 {r['p99_ms']:.3f} ms")


for _group in (bench_sim, bench_onboard, bench_planners, bench_ground):
    _group.register(app)  # each adds its `gcs bench …` commands
