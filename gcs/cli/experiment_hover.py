"""``gcs experiment hover``: the paper's Table 2 hover cases and the leader path (Fig. 8–12) in
simulation; logic in :mod:`gcs.experiments.hover` and :mod:`gcs.experiments.launch`.
Registered onto the ``experiment`` group by ``register(app)``.

Default mode: separate processes — ``gcs sim`` (MAVLink/UDP or MikroKopter/pty boards, rendered
``sim://`` cameras) plus one ``gcs onboard run`` per MAV with the real detector; ground truth
from the simulator's truth log.  ``--inprocess``: the fast test path (same onboard loops on a
simulated clock, detections synthesised from the geometry) — the output says which ran.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import typer

from gcs.cli.common import console, err_console, print_json, runs_root
from gcs.cli.progress import progress
from gcs.cli.tables import print_rich_table
from gcs.errors import UsageError

CASES = ("1-mav", "pair", "3-in-line", "leader-path")
JSON_KEYS = ("case", "mav", "role", "mean_error_m", "std_m", "paper_mean_error_m", "paper_std_m")


def _vec3(text: str | None, what: str):
    if text is None:
        return None
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise UsageError(f"{what} {text!r}: expected N,E,D in m/s") from None
    if len(v) != 3:
        raise UsageError(f"{what} {text!r}: expected N,E,D in m/s")
    return v


def hover(
    case: list[str] = typer.Option(
        list(CASES), "--case", help="Case(s): 1-mav, pair, 3-in-line, leader-path."
    ),
    wind: str | None = typer.Option(
        None, "--wind", help="Mean wind N,E,D [m/s] for every case (leader-path: 1,0.5,0)."
    ),
    gust: float = typer.Option(0.0, "--gust", help="Gust standard deviation [m/s]."),
    duration: float = typer.Option(
        40.0, "--duration", help="Simulated seconds of flight per case (each onboard's run)."
    ),
    window: float = typer.Option(30.0, "--window", help="Statistics over the last WINDOW s."),
    speed: float = typer.Option(
        1.0, "--speed", help="Simulated seconds per wall second (processes must keep up)."
    ),
    board: str = typer.Option(
        "mavlink", "--board", help="Flight-board protocol: mavlink (UDP) | mikrokopter (ptys)."
    ),
    inprocess: bool = typer.Option(
        False, "--inprocess", help="Fast in-process harness (synthetic detections) instead."
    ),
    seed: int = typer.Option(0, "--seed", help="Random seed."),
    camera_model: str = typer.Option(
        "realistic",
        "--camera-model",
        help="Simulated cameras: realistic (blur, motion blur, auto exposure, shot + read "
        "noise) | sharp (flat, still, additive noise: flatters the detector).",
    ),
    out: Path | None = typer.Option(
        None, "--out", help="Output folder (default runs/STAMP-hover/): CSV, PNG, run dirs."
    ),
    json_out: bool = typer.Option(False, "--json", help="Print the rows as a JSON list."),
) -> None:
    """Table 2: mean error and std from the equilibrium on ground truth, next to the paper."""
    from gcs.experiments.hover import plot_case, run_case, run_case_processes, write_traces_csv

    for c in case:
        if c not in CASES:
            raise UsageError(f"--case {c}: unknown (one of {', '.join(CASES)})")
    if window > duration:
        raise UsageError(f"--window {window} longer than --duration {duration}")
    if camera_model not in ("realistic", "sharp"):
        raise UsageError(f"--camera-model {camera_model}: expected realistic or sharp")
    if board not in ("mavlink", "mikrokopter"):
        raise UsageError(f"--board {board}: expected mavlink or mikrokopter")
    if not speed > 0:
        raise UsageError(f"--speed {speed}: must be > 0")
    w = _vec3(wind, "--wind")
    out = out or runs_root() / f"{time.strftime('%Y%m%d-%H%M%S')}-hover"
    out.mkdir(parents=True, exist_ok=True)
    mode = (
        "in-process (synthetic detections)" if inprocess
        else f"processes ({board}, {camera_model} cameras)"
    )  # fmt: skip
    err_console.print(f"gcs experiment hover: mode {mode}, output {out}")

    def _term(*_):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _term)  # the launcher's cleanup runs on SIGTERM as on Ctrl-C
    rows: list[dict] = []
    with progress("experiment hover", total=len(case), enabled=not json_out) as step:
        for c in case:
            step.say(f"case {c}")
            if not err_console.is_terminal:
                err_console.print(f"case {c} …")
            wind_cfg = None
            if w is not None or gust > 0:
                wind_cfg = {"mean_m_s": w or (0.0, 0.0, 0.0), "gust_std_m_s": gust}
            if inprocess:
                r, traces = run_case(
                    c, duration_s=duration, window_s=window, seed=seed, wind=wind_cfg,
                    log_dir=out / c,
                )  # fmt: skip
            else:
                r, traces, _ = run_case_processes(
                    c, board=board, duration_s=duration, window_s=window, speed=speed,
                    seed=seed, wind=wind_cfg, run_dir=out / c, camera_model=camera_model,
                )  # fmt: skip
            rows.extend(r)
            plot_case(c, traces, out, window)
            write_traces_csv(out / f"{c}_traces.csv", traces)
            step.advance()
    import csv

    with (out / "table2.csv").open("w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=list(rows[0]))
        wr.writeheader()
        wr.writerows(rows)
    if json_out:
        print_json([{k: r[k] for k in JSON_KEYS} for r in rows])
        return
    from rich.table import Table

    tab = Table(title=f"Table 2 (simulation, {mode}) vs paper, errors in cm")
    for col in ("case", "MAV", "role", "mean", "std", "paper mean", "paper std", "samples"):
        tab.add_column(col)

    def cm(x):
        return "-" if x is None else f"{100 * x:.1f}"

    for r in rows:
        tab.add_row(
            r["case"], str(r["mav"]), r["role"], cm(r["mean_error_m"]), cm(r["std_m"]),
            cm(r["paper_mean_error_m"]), cm(r["paper_std_m"]), str(r["samples"]),
        )  # fmt: skip
    print_rich_table(tab)
    console.print(f"mode: {mode}; CSV, PNG and run logs in {out}")


def register(app: typer.Typer) -> None:
    app.command("hover", help="Table 2 hover cases + leader path in simulation (Fig. 8-12).")(hover)
