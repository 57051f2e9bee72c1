"""``gcs sim``: run simulated vehicles that speak the real protocols (MAVLink 2 or MikroKopter).

Examples::

    gcs sim --vehicles 3                      # 3 vehicles, PX4 SITL ports, real time, until Ctrl-C
    gcs sim hil_configs/scenarios/three_in_line.toml --speed 4 --duration 60
    gcs sim --vehicles 2 --bind-port 24580 --api-port 24540 --gcs-port 0 --fault loss=10
"""

from __future__ import annotations

import signal
from pathlib import Path

import typer

from gcs.cli.common import err_console, print_json
from gcs.errors import UsageError


def register(root: typer.Typer) -> None:
    root.command("sim", help="Run N simulated vehicles (MAVLink 2 / MikroKopter) with cameras.")(
        sim
    )


def sim(
    scenario: Path | None = typer.Argument(
        None, help="Scenario TOML (vehicles, initial states, world, faults). Omit for --vehicles."
    ),
    vehicles: int = typer.Option(
        0, "--vehicles", "-n", help="Number of default vehicles (when no scenario is given)."
    ),
    duration: float | None = typer.Option(
        None, "--duration", help="Stop after this many simulated seconds (default: until Ctrl-C)."
    ),
    speed: float = typer.Option(
        1.0, "--speed", help="Simulated seconds per wall second (0 = as fast as possible)."
    ),
    seed: int | None = typer.Option(None, "--seed", help="Random seed (default: scenario's or 0)."),
    board: str | None = typer.Option(
        None,
        "--board",
        help="Flight-board protocol the vehicles serve: mavlink|mikrokopter (default: the "
        "scenario's vehicles' [board] protocol; mavlink with --vehicles).",
    ),
    host: str = typer.Option("127.0.0.1", "--host", help="Address to bind and send to."),
    bind_port: int = typer.Option(
        14580, "--bind-port", help="Vehicle k listens on UDP bind-port+k-1 (0 = any free port)."
    ),
    api_port: int = typer.Option(
        14540, "--api-port", help="Vehicle k sends to api-port+k-1 (MAVSDK/offboard link; 0 = off)."
    ),
    gcs_port: int = typer.Option(
        14550, "--gcs-port", help="Every vehicle also sends to this ground-station port (0 = off)."
    ),
    camera_port: int = typer.Option(
        0,
        "--camera-port",
        help="Vehicle k serves its camera at sim://HOST:camera-port+k-1 (0 = off).",
    ),
    mk_port: int | None = typer.Option(
        None, "--mk-port", help="MikroKopter board: TCP ports from here instead of ptys."
    ),
    state_dir: Path | None = typer.Option(
        None,
        "--state-dir",
        help="Folder for the vehicles' persistent parameters and the signing keys installed "
        "by SETUP_SIGNING (gcs keys install; default: none).",
    ),
    signing_keys: Path | None = typer.Option(
        None,
        "--signing-keys",
        help="Folder of per-vehicle signing keys SYSID.key: sign the links (a key installed "
        "by SETUP_SIGNING and kept in --state-dir wins).",
    ),
    fault: list[str] = typer.Option(
        [],
        "--fault",
        help="Fault KIND[=VALUE][@SYSIDS][:START-END], e.g. loss=20, latency=80~20, "
        "outage@2:10-15, silent@3:30-, dropout=flow@1:5-8, occlusion=0.5@2 (repeatable).",
    ),
    render_workers: int | None = typer.Option(
        None,
        "--render-workers",
        help="Camera render processes (default: one per core, max 4; 0 = in the simulator "
        "thread: every exposure rendered, reproducible frame sequences).",
    ),
    camera_supersample: int | None = typer.Option(
        None, "--camera-supersample", help="S x S rays per boundary pixel of camera frames (3)."
    ),
    camera_model: str | None = typer.Option(
        None,
        "--camera-model",
        help="Simulated cameras: realistic (blur, motion blur, auto exposure, shot + read "
        "noise) | sharp (flatters the detector). Default: each vehicle config's camera.sim "
        "model; sharp for vehicles without a config.",
    ),
    truth_log: Path | None = typer.Option(
        None, "--truth-log", help="Write ground truth (the VICON stream) as CSV here."
    ),
    endpoints_file: Path | None = typer.Option(
        None, "--endpoints-file", help="Write the endpoint table as JSON here."
    ),
    json_out: bool = typer.Option(False, "--json", help="Print the endpoints as JSON on stdout."),
    bootloader: str | None = typer.Option(
        None,
        "--bootloader",
        help="Serve only a board in its bootloader on a pty: flightctrl|blctrl|px4 "
        "(--fault drop@ADDR, stall@ADDR:S, reset@ADDR).",
    ),
    flash_file: Path | None = typer.Option(
        None, "--flash-file", help="With --bootloader: the board's flash image file."
    ),
) -> None:
    """Start a world and serve each vehicle's flight board and camera until stopped."""
    if bootloader is not None:
        from gcs.cli.vehicle_flash import sim_bootloader

        return sim_bootloader(bootloader, flash_file, list(fault), duration, json_out)
    from gcs.sim_vehicle.endpoints import write_endpoints_file
    from gcs.sim_vehicle.server import SimConfig, SimServer, build_world

    scen = None
    faults = list(fault)
    keys: dict[int, bytes] = {}
    if camera_model not in (None, "realistic", "sharp"):
        raise UsageError(f"--camera-model {camera_model}: expected realistic or sharp")
    if scenario is not None:
        from gcs.config import load_scenario

        if vehicles:
            raise UsageError("give either a scenario file or --vehicles, not both")
        scen = load_scenario(scenario)
        faults = list(getattr(scen.world, "faults", []) or []) + faults
        for v in scen.resolved_vehicles:
            if v.ground.signing_key is not None and v.ground.signing_key.exists():
                from gcs.links.signing import read_key

                keys[v.sysid] = read_key(v.ground.signing_key)
    elif vehicles <= 0:
        raise UsageError("give a scenario file or --vehicles N (N >= 1)")
    board = board or _scenario_board(scen)
    world, vcfgs = build_world(vehicles or None, scen, seed=seed)
    if signing_keys is not None:
        from gcs.links.signing import KeyStore

        store = KeyStore(signing_keys)
        for sysid in world.sysids:
            k = store.get(sysid)
            if k is None:
                raise UsageError(f"{store.path_for(sysid)}: no signing key for vehicle {sysid}")
            keys[sysid] = k
    cfg = SimConfig(
        speed=speed,
        duration_s=duration,
        host=host,
        bind_base_port=bind_port,
        api_base_port=api_port,
        gcs_port=gcs_port,
        camera_base_port=camera_port,
        board=board,
        state_dir=state_dir,
        signing_keys=keys,
        faults=faults,
        truth_log=truth_log,
        mk_tcp_base_port=mk_port,
        render_workers=render_workers,
        camera_supersample=camera_supersample,
        camera_model=camera_model,
        setpoint_timeout_s=(
            {v.sysid: v.failsafe.setpoint_timeout_s for v in vcfgs} if vcfgs else {}
        ),
    )
    server = SimServer(world, cfg, vcfgs)
    try:
        eps = server.endpoints()
        if endpoints_file is not None:
            write_endpoints_file(endpoints_file, eps)
        if json_out:
            print_json([e.__dict__ for e in eps])
        else:
            _table(eps, cfg)
        stop = server.stop

        def handler(signum, frame):
            stop()

        old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            server.run()
        finally:
            for s, h in old.items():
                signal.signal(s, h)
        st = server.stats
        rt = st["sim_s"] / st["wall_s"] if st["wall_s"] > 0 else 0.0
        err_console.print(
            f"stopped at t = {world.t:.2f} s simulated ({rt:.2f}x real time, "
            f"{len(world.events)} events, {sum(1 for e in world.events if e.kind == 'crash')} crashes)"
        )
    finally:
        server.close()


def _scenario_board(scen) -> str:
    """The board protocol of the scenario's vehicles (mavlink without a scenario)."""
    if scen is None:
        return "mavlink"
    kinds = sorted({str(v.board.protocol) for v in scen.resolved_vehicles})
    if len(kinds) > 1:
        raise UsageError(
            f"{scen.source_file}: vehicles on different boards ({', '.join(kinds)}); "
            "choose one with --board"
        )
    return kinds[0] if kinds else "mavlink"


def _table(eps, cfg) -> None:
    from gcs.cli.tables import Col, print_table

    speed = f"{cfg.speed:g}x" if cfg.speed else "as fast as possible"
    faults = any(e.faults for e in eps)
    cols = [Col("sysid", "right"), "name", "kind", "connect with", "note",
            *(("faults",) if faults else ())]  # fmt: skip
    rows = [[str(e.sysid), e.name, e.kind, e.url, e.note, *((e.faults,) if faults else ())]
            for e in eps]  # fmt: skip
    print_table(cols, rows, title=f"gcs sim: board {cfg.board}, speed {speed}")
    err_console.print("running; Ctrl-C or SIGTERM stops" + (
        f" (or after {cfg.duration_s:g} s simulated)" if cfg.duration_s else ""))  # fmt: skip
