"""``gcs experiment ...``: reproduce the paper's experiments (Table 1, the sensor model, ...)."""

from __future__ import annotations

from pathlib import Path

import typer

from gcs.cli import experiment_hover, experiment_sysid
from gcs.cli.common import console, err_console, print_json
from gcs.cli.progress import progress
from gcs.cli.tables import print_rich_table
from gcs.errors import UsageError

app = typer.Typer(no_args_is_help=True, help="Reproduce the paper's experiments.")


def _fmt(x: float | None, nd: int = 1) -> str:
    return "–" if x is None else f"{x:.{nd}f}"


@app.command("table1")
def table1(
    out: Path = typer.Option(None, "--out", help="Folder for table1.csv and table1.png."),
    json_out: bool = typer.Option(False, "--json", help="Print the rows as one JSON list."),
    frames: int = typer.Option(100, "--frames", help="Frames per distance."),
    seed: int = typer.Option(0, "--seed", help="Random seed (noise, jitter)."),
    resolutions: str = typer.Option(
        "320x240,480x360,640x480,752x480", "--resolutions", help="Comma-separated WxH list."
    ),
    distances: str = typer.Option(
        None, "--distances", help="Comma-separated distances [m] (default: the paper's)."
    ),
    cameras: Path = typer.Option(
        None, "--cameras", help="Folder with caspa_752x480.yaml / caspa_640x480.yaml."
    ),
    camera_model: str = typer.Option(
        "realistic",
        "--camera-model",
        help="Simulated camera: realistic (lens blur and defocus, vignetting, shot + read "
        "noise at the auto exposure's gain) | sharp (flat, additive noise only).",
    ),
) -> None:
    """Paper Table 1: a 0.18 m pattern on the optical axis, rendered through the Caspa lens at
    four resolutions; L_e and L_delta after the least-squares scale correction, next to the
    paper's values."""
    from gcs.experiments.table1 import DISTANCES, camera_options, table1_rows

    res_list = [r.strip() for r in resolutions.split(",") if r.strip()]
    for r in res_list:
        parts = r.split("x")
        if len(parts) != 2 or not all(p.isdigit() and int(p) > 0 for p in parts):
            raise UsageError(f"--resolutions: expected WxH like 640x480, got {r!r}")
    try:
        dist = DISTANCES if distances is None else tuple(float(d) for d in distances.split(","))
    except ValueError:
        raise UsageError(f"--distances: expected numbers like 0.5,1,2, got {distances!r}") from None
    if not all(d > 0 for d in dist):
        raise UsageError("--distances: must be > 0 m")
    if camera_model not in ("realistic", "sharp"):
        raise UsageError(f"--camera-model {camera_model}: expected realistic or sharp")
    if frames < 2:
        raise UsageError(f"--frames: need at least 2, got {frames}")
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)

    with progress("Table 1", total=len(res_list) * len(dist), enabled=not json_out) as step:

        def report(msg: str) -> None:
            step.say(msg)
            step.advance()
            if not json_out and not err_console.is_terminal:
                err_console.print(f"  {msg}", highlight=False)

        rows = table1_rows(
            frames, seed, res_list, dist, cameras, camera_options(camera_model), progress=report
        )
    keys = ("resolution", "distance_m", "L_e_cm", "L_delta_pct", "paper_L_e_cm",
            "paper_L_delta_pct", "detection_rate")  # fmt: skip
    if out is not None:
        from gcs.experiments.table1 import plot, write_csv

        write_csv(rows, out / "table1.csv")
        plot(rows, out / "table1.png")
    if json_out:
        print_json([{k: r[k] for k in keys} for r in rows])
        return
    from rich.table import Table

    t = Table(title=f"Table 1: rendered ({frames} frames per distance) vs paper")
    for c in ("res", "L [m]", "D [px]", "L_e [cm]", "paper", "L_δ [%]", "paper", "detected"):
        t.add_column(c, justify="right")
    res_order = list(dict.fromkeys(r["resolution"] for r in rows))
    for res in res_order:
        for r in (r for r in rows if r["resolution"] == res):
            style = None if r["in_range"] else "dim"
            t.add_row(
                res,
                f"{r['distance_m']:g}",
                f"{r['diameter_px']:.1f}",
                _fmt(r["L_e_cm"], 2),
                _fmt(r["paper_L_e_cm"]),
                _fmt(r["L_delta_pct"], 2),
                _fmt(r["paper_L_delta_pct"]),
                f"{100 * r['detection_rate']:.0f}%",
                style=style,
            )
        t.add_section()
    print_rich_table(t)
    console.print("dim rows: beyond the sensor model's range (not used in the correction)")
    for res in res_order:
        c = next(r["correction"] for r in rows if r["resolution"] == res)
        console.print(f"{res}: least-squares correction L^ = {c:.5f} * L_measured")
    if out is not None:
        console.print(f"wrote {out / 'table1.csv'} and {out / 'table1.png'}")


@app.command("sensor-model")
def sensor_model(
    frames: int = typer.Option(40, "--frames", help="Frames per apparent diameter."),
    seed: int = typer.Option(1, "--seed", help="Random seed."),
    json_out: bool = typer.Option(False, "--json", help="Print constants and data as JSON."),
    cameras: Path = typer.Option(None, "--cameras", help="Folder with the Caspa camera YAMLs."),
) -> None:
    """Fit the sensor model's constants on rendered frames and compare them with the committed
    ones (gcs.vision.sensor_model.SensorConstants) and the paper's stated ranges."""
    from dataclasses import asdict

    from gcs.experiments.table1 import PAPER_RANGES_480, caspa_camera, fit_sensor_model
    from gcs.vision.sensor_model import SensorConstants, SensorModel

    with progress("sensor model", enabled=not json_out) as step:

        def report(msg: str) -> None:
            step.say(msg)
            if not json_out and not err_console.is_terminal:
                err_console.print(f"  {msg}", highlight=False)

        consts, data = fit_sensor_model(frames, seed, cameras, progress=report)
    cam480 = caspa_camera("480x360", cameras)
    ranges = {
        str(d): {
            "paper_m": L,
            "fitted_m": SensorModel.for_camera(cam480, d, consts).max_range_m,
            "committed_m": SensorModel.for_camera(cam480, d).max_range_m,
        }
        for d, L in PAPER_RANGES_480.items()
    }
    if json_out:
        print_json(
            {
                "fitted": asdict(consts),
                "committed": asdict(SensorConstants()),
                "ranges_480x360": ranges,
                "data": data,
            }
        )
        return
    from rich.table import Table

    t = Table(title="rendered sequences (640x480 Caspa, d_o = 0.18 m)")
    for c in ("D [px]", "L [m]", "detected", "rel RMS %", "rel bias %", "centre RMS px"):
        t.add_column(c, justify="right")
    for d in data:
        t.add_row(
            f"{d['diameter_px']:g}",
            f"{d['distance_m']:.2f}",
            f"{100 * d['detection_rate']:.0f}%",
            f"{100 * d['rel_rms']:.3f}",
            f"{100 * d['rel_bias']:.3f}",
            f"{d['centre_rms_px']:.3f}",
        )
    print_rich_table(t)
    console.print(f"fitted:    {consts}")
    console.print(f"committed: {SensorConstants()}")
    t2 = Table(title="480x360 maximum range [m] per pattern diameter")
    for c in ("d_o [m]", "paper", "fitted", "committed"):
        t2.add_column(c, justify="right")
    for d, r in ranges.items():
        t2.add_row(d, f"{r['paper_m']:.1f}", f"{r['fitted_m']:.2f}", f"{r['committed_m']:.2f}")
    print_rich_table(t2)


experiment_hover.register(app)  # `gcs experiment hover`
experiment_sysid.register(app)  # `gcs experiment sysid`
