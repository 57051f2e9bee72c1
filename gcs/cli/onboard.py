"""``gcs onboard``: the onboard process of one vehicle (camera → detector → estimator → eq. 9
→ flight board, with failsafes, relay and logs).  See docs/ONBOARD.md.

Examples::

    gcs onboard run --vehicle hil_configs/vehicles/mk1.toml --target 'pattern:0@2.5,0,0'
    gcs onboard run --vehicle hil_configs/vehicles/px4_1.toml --target hover --duration 30
"""

from __future__ import annotations

import signal
import threading
from dataclasses import asdict
from pathlib import Path

import typer

from gcs.cli.common import console, err_console, print_json

app = typer.Typer(no_args_is_help=True)


@app.command("run")
def run(
    vehicle: Path = typer.Option(..., "--vehicle", help="Vehicle TOML (hil_configs/vehicles/…)."),
    target: str | None = typer.Option(
        None,
        "--target",
        help="pattern:ID@X,Y,Z[;height=H][;moving][;no-ff] | hover[@N,E,D] | "
        "path:N,E,D;…[@SPEED]; any with [;yaw=DEG] (default: the file's onboard.target; "
        "docs/ONBOARD.md 'Targets').",
    ),
    duration: float | None = typer.Option(
        None, "--duration", help="Stop after this many (clock) seconds."
    ),
    clock_rate: float = typer.Option(
        1.0, "--clock-rate", help="Clock seconds per wall second (pair with gcs sim --speed)."
    ),
    clock: str = typer.Option(
        "auto",
        "--clock",
        help="wall: the wall clock × --clock-rate (hardware); sim: follow the simulated time "
        "of the sim:// camera's frames, at --clock-rate between frames (a simulator that falls "
        "behind drops time; opt-in, see docs/ONBOARD.md); auto: wall (for now).",
    ),
    log_dir: Path | None = typer.Option(None, "--log-dir", help="Folder for .tlog and CSV."),
    board_url: str | None = typer.Option(None, "--board", help="Override board.url."),
    camera_url: str | None = typer.Option(None, "--camera", help="Override camera.source."),
    px4flow_url: str | None = typer.Option(None, "--px4flow", help="Override px4flow.url."),
    ground_url: str | None = typer.Option(None, "--ground", help="Override ground.url."),
    json_out: bool = typer.Option(False, "--json", help="Print the run summary as JSON."),
    ready_file: Path | None = typer.Option(
        None,
        "--ready-file",
        help="Write this JSON file (pid, sysid, log paths) once the board is started and the "
        "loop runs (for launchers).",
    ),
) -> None:
    """Fly one vehicle with its onboard loop until --duration, Ctrl-C, landing or a board stop."""
    from gcs.config import load_vehicle
    from gcs.onboard.process import run_onboard
    from gcs.onboard.targets import parse_target

    cfg = load_vehicle(vehicle)
    upd: dict = {}
    if board_url:
        upd["board"] = cfg.board.model_copy(update={"url": board_url})
    if camera_url:
        upd["camera"] = cfg.camera.model_copy(update={"source": camera_url})
    if px4flow_url is not None:
        upd["px4flow"] = cfg.px4flow.model_copy(update={"url": px4flow_url})
    if ground_url is not None:
        upd["ground"] = cfg.ground.model_copy(update={"url": ground_url})
    if upd:
        cfg = cfg.model_copy(update=upd)
    if target:
        parse_target(target)  # bad spec: one line, before opening anything
    from gcs.onboard.process import make_clock

    make_clock(clock, clock_rate, cfg.camera.source)  # bad --clock: one line, before opening
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    err_console.print(
        f"onboard {cfg.name} (sysid {cfg.sysid}): board {cfg.board.url}, camera {cfg.camera.source}"
    )
    on_ready = None
    if ready_file is not None:

        def on_ready(info: dict) -> None:
            import json
            import os

            tmp = ready_file.with_suffix(ready_file.suffix + ".tmp")
            tmp.write_text(json.dumps({"pid": os.getpid(), **info}) + "\n")
            tmp.replace(ready_file)

    summary = run_onboard(
        cfg,
        target=target,
        duration_s=duration,
        clock_rate=clock_rate,
        clock_mode=clock,
        log_dir=log_dir,
        stop=stop,
        on_ready=on_ready,
    )
    if json_out:
        print_json(asdict(summary))
        return
    console.print(
        f"{summary.vehicle}: {summary.duration_s:.1f} s, {summary.frames} frames "
        f"({summary.camera_fps:.1f} fps, {summary.dropped_frames} dropped), "
        f"setpoints {summary.setpoint_rate_hz:.1f} Hz, final mode {summary.final_mode}"
    )
    for t in summary.transitions:
        console.print(f"  {t}")
    console.print(f"logs: {summary.tlog}, {summary.csv}")
