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
    from gcs.bench.vision import NOTES, WHYCON, run_ids, run_occlusion, run_vision

    with progress("bench vision", enabled=not json_out):
        results = run_vision(quick=quick, seed=seed)
        occ = run_occlusion(n=40 if quick else 200, seed=seed + 2)
        ids = run_ids(sequences=2 if quick else 8, frames=10, seed=seed + 1)
    if json_out:
        for r in results:
            print_json(r)
        for r in occ:
            print_json({"case": "occlusion", **r})
        for r in ids:
            print_json({"case": "ids", **r})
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
    tab = Table(title="occluded patterns (targets: <= 30 % hidden found >= 90 %, error < 3 sigma)")
    for col in ("occluder", "grey", "hidden", "frames", "found", "max err/sigma", "err med %"):
        tab.add_column(col)
    for r in occ:
        tab.add_row(
            r["occluder"], f"{r['level']:g}", r["hidden"], str(r["frames"]),
            f(r["found"], ".2f"), f(r["max_sigma"], ".2f"), f(r["err_median_pct"], ".3f"),
        )  # fmt: skip
    print_rich_table(tab)
    tab = Table(title="ID reads, 0.18 m at 640x480 (targets: >= 95 % to 3 m, >= 80 % to 4.5 m)")
    for col in ("dist m", "blur px", "motion px", "noise", "dets", "single", "tracked", "wrong"):
        tab.add_column(col)
    for r in ids:
        tab.add_row(
            f"{r['distance_m']:g}", f"{r['blur_sigma_px']:g}", f"{r['motion_px']:g}",
            f"{r['noise']:g}", str(r["detections"]), f(r["read_single"], ".2f"),
            f(r["read_tracked"], ".2f"), str(r["wrong_single"] + r["wrong_tracked"]),
        )  # fmt: skip
    print_rich_table(tab)
    tab = Table(
        title="WhyCon (C++ -O2) on comparable frames, as measured when the targets were set"
    )
    tab.add_column("figure")
    tab.add_column("WhyCon")
    for k, v in WHYCON.items():
        tab.add_row(k, v)
    print_rich_table(tab)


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
