"""``gcs bench onboard``: options and printing; the measurement is :mod:`gcs.bench.onboard`."""

from __future__ import annotations

import time

import typer

from gcs.bench import onboard as bb
from gcs.cli.common import console, print_json, runs_root
from gcs.cli.progress import progress


def register(app: typer.Typer) -> None:
    app.command("onboard", help="Onboard loop: frame-to-setpoint latency at 640x480.")(
        bench_onboard
    )


def bench_onboard(
    frames: int = typer.Option(300, "--frames", help="Frames to time."),
    noise: float = typer.Option(
        2.0, "--noise", help="Sensor noise std of the frames [grey levels] (gcs sim: 2)."
    ),
    processes: int = typer.Option(
        0, "--processes", help="Instead: N onboard processes + gcs sim (real-time check)."
    ),
    duration: float = typer.Option(20.0, "--duration", help="--processes: flight [sim s]."),
    speed: float = typer.Option(1.0, "--speed", help="--processes: simulator speed."),
    board: str = typer.Option("mavlink", "--board", help="--processes: mavlink|mikrokopter."),
    layout: str = typer.Option(
        "chain", "--layout", help="--processes: chain (each sees all ahead) | row (one each)."
    ),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
) -> None:
    """Time the onboard loop from a 640x480 grey frame to the setpoint handed to the board."""
    if processes:
        from gcs.errors import UsageError
        from gcs.experiments.hover import bench_processes

        if not 1 <= processes <= 50:
            raise UsageError(f"--processes {processes}: expected 1..50")
        if layout not in ("chain", "row"):
            raise UsageError(f"--layout {layout}: expected chain or row")
        import os

        load0 = os.getloadavg()[0]
        with progress(f"bench onboard: {processes} processes", enabled=not json_out):
            r = bench_processes(
                processes, duration_s=duration, speed=speed, board=board, layout=layout,
                runs_root=runs_root(),
            )  # fmt: skip
        r["load_average_1min_before"] = load0
        r["cpu_ms_per_frame"] = bb.cpu_summary(r)
        if json_out:
            print_json(r)
            return
        console.print(
            f"{r['case']}: simulator {r['sim_real_time_factor']:.2f}x real time, frames "
            f"{r['frames']}/{r['expected_frames']} ({r['dropped_frames']} dropped by the loops, "
            f"{r['frames_missed']} missed) — target real time, no missed frames: "
            f"{'met' if r['ok'] else 'MISSED'}; logs {r['run_dir']}",
            highlight=False,
        )
        c, ren = r["cpu_ms_per_frame"], r.get("sim_render") or {}
        console.print(
            f"  render pool: {ren.get('frames_rendered')} rendered, {ren.get('frames_skipped')} "
            f"skipped ({ren.get('frames_skipped_in_flight')} after every onboard was ready at "
            f"{ren.get('sim_time_ready_s')} s), {ren.get('client_drops')} client drops; CPU per "
            f"frame: sim main "
            f"{c.get('sim_main_ms')} ms, render {c.get('render_workers_ms')} ms, onboards "
            f"{c.get('onboard_ms_min')}-{c.get('onboard_ms_max')} ms; cores {c['cores']}; "
            f"load {r['load_average_1min_before']:.1f} -> {r['load_average_1min']:.1f}",
            highlight=False,
        )
        for v in r["vehicles"]:
            console.print(
                f"  MAV {v['mav']} {v['role']}: {v['frames']} frames ({v['camera_fps'] or 0:.1f} fps), "
                f"{v['dropped_frames']} dropped, setpoints {v['setpoint_rate_hz'] or 0:.1f} Hz, "
                f"{v['final_mode']}",
                highlight=False,
            )
        return
    t0 = time.perf_counter()
    with progress("bench onboard", enabled=not json_out):
        r = bb.run_bench(frames, noise_std=noise)
    r["wall_s"] = time.perf_counter() - t0
    if json_out:
        print_json(r)
        return
    console.print(
        f"{r['case']}: median {r['median_ms']:.3f} ms, p99 {r['p99_ms']:.3f} ms, "
        f"max {r['max_ms']:.3f} ms over {r['frames']} frames "
        f"({r['detections_used']} detections used) — target median <= 2 ms: "
        f"{'met' if r['ok'] else 'MISSED'}",
        highlight=False,
    )
