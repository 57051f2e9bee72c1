"""``gcs bench sim``: options and printing; the cases are :mod:`gcs.bench.sim`."""

from __future__ import annotations

import typer

from gcs.bench import sim as bb
from gcs.cli.common import console, print_json
from gcs.cli.progress import progress
from gcs.errors import UsageError


def register(app: typer.Typer) -> None:
    app.command("sim", help="Simulator: physics speed, telemetry drops, camera streams.")(bench_sim)


def bench_sim(
    quick: bool = typer.Option(False, "--quick", help="Shorter runs (a smoke test)."),
    json_out: bool = typer.Option(False, "--json", help="One JSON object per case on stdout."),
    only: str = typer.Option("physics,telemetry,cameras", "--only", help="Cases to run."),
    render_workers: int | None = typer.Option(
        None,
        "--render-workers",
        help="Camera render processes (default: one per core; 0 = inline).",
    ),
    supersample: int | None = typer.Option(
        None, "--camera-supersample", help="S x S rays per boundary pixel (default: the stream's)."
    ),
    camera_model: str = typer.Option(
        "realistic", "--camera-model", help="Simulated cameras: realistic | sharp."
    ),
) -> None:
    """Measure the simulator against its targets (docs/BENCHMARKS.md)."""
    if camera_model not in ("realistic", "sharp"):
        raise UsageError(f"--camera-model {camera_model}: expected realistic or sharp")
    cases = {c.strip() for c in only.split(",") if c.strip()}
    T = 3.0 if quick else 10.0
    results = []
    with progress("bench sim", enabled=not json_out) as step:
        if "physics" in cases:
            step.say("physics")
            results.append(bb.physics(100, T * 2, sensors=False))
            results.append(bb.physics(100, T * 2, sensors=True))
        if "telemetry" in cases:
            step.say("telemetry")
            results.append(bb.telemetry(50, T))
        if "cameras" in cases:
            step.say("cameras")
            results.append(bb.cameras(10, T, render_workers, supersample, camera_model))
    if json_out:
        for r in results:
            print_json(r)
        return
    for r in results:
        console.print(", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}"
                                for k, v in r.items()))  # fmt: skip
