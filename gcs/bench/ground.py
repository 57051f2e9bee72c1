"""``gcs bench ground``: the ground-station targets, against the project simulator.

* status: a 20-vehicle ``gcs sim`` (its own process), then ``gcs status --json --expect 20``
  as a subprocess — wall time from launching the command to its output with 20 rows
  (target ≤ 3 s), and the in-process discovery time;
* params: 10 simulated vehicles, each with 100 extra REAL32 parameters added to its store (the
  simulator's PX4 set has 20), full download from all of them concurrently (target ≤ 3 s);
* commands: ``--all`` arm to 20 vehicles — spread of the first copies' send times and of the
  COMMAND_ACK arrival times (target: within 100 ms of each other);
* ``--peers``: instead, spoofed source ports and hostile datagrams against one vehicle
  (:mod:`gcs.bench.peers`: real-time factor, arm acknowledgement, memory, idle CPU);
* ``--third-party``: instead, the parameters of all vehicles fetched by the ground station,
  MAVSDK and MAVProxy (:mod:`gcs.bench.third_party_params`: time each, values equal to the
  ground's; MAVProxy skipped with the reason where its own venv cannot be built).

``--json`` prints one object per case.  Ports: free ones on 127.0.0.1 (not 14540/14550).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import subprocess
import sys
import time

from gcs.experiments.launch import free_port


def _sim(n: int, gcs_port: int, seconds: float, extra_params: int, ready) -> None:
    from gcs.sim_vehicle.server import SimConfig, SimServer, build_world

    world, _ = build_world(n, seed=1)
    cfg = SimConfig(speed=1.0, duration_s=seconds, bind_base_port=0, api_base_port=0,
                    gcs_port=gcs_port)  # fmt: skip
    srv = SimServer(world, cfg)
    for v in srv.boards.vehicles:
        for i in range(extra_params):
            v.params.values[f"BENCH_P{i:03d}"] = (0.25 * i, 9)
    ready.set()
    try:
        srv.run()
    finally:
        srv.close()


def _start_sim(n: int, seconds: float, extra: int = 0) -> tuple[mp.Process, int]:
    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    port = free_port()
    proc = ctx.Process(target=_sim, args=(n, port, seconds, extra, ready), daemon=True)
    proc.start()
    if not ready.wait(60):
        proc.kill()
        raise RuntimeError("simulator did not start")
    return proc, port


def status_case(n: int) -> dict:
    from gcs.links.ground import GroundStation

    proc, port = _start_sim(n, 30.0)
    try:
        env = {**os.environ, "GCS_KEYS_DIR": os.devnull + ".nokeys"}
        t0 = time.monotonic()
        p = subprocess.run(
            [sys.executable, "-m", "gcs.cli.main", "status", "--json", "--expect", str(n),
             "--wait", "10", "-c", f"udpin:127.0.0.1:{port}"],
            capture_output=True, text=True, timeout=60, env=env,
        )  # fmt: skip
        cli_s = time.monotonic() - t0
        rows = len(json.loads(p.stdout)["vehicles"]) if p.returncode == 0 else 0
        t0 = time.monotonic()
        with GroundStation([f"udpin:127.0.0.1:{port}"], keys={}) as gs:
            got = gs.wait_for(None, 10.0, count=n)
            lib_s = time.monotonic() - t0
    finally:
        proc.kill()
        proc.join(5)
    return {"case": f"status of {n} vehicles", "cli_wall_s": cli_s, "cli_rows": rows,
            "discovery_s": lib_s, "discovered": len(got), "target_s": 3.0,
            "ok": rows == n and cli_s <= 3.0}  # fmt: skip


def params_case(n: int, extra: int) -> dict:
    from gcs.links.ground import GroundStation

    proc, port = _start_sim(n, 30.0, extra)
    try:
        with GroundStation([f"udpin:127.0.0.1:{port}"], keys={}) as gs:
            gs.wait_for(None, 10.0, count=n)
            ids = sorted(gs.vehicles())
            t0 = time.monotonic()
            got = gs.param_list_many(ids)
            dt = time.monotonic() - t0
    finally:
        proc.kill()
        proc.join(5)
    counts = [len(v) if isinstance(v, dict) else 0 for v in got.values()]
    return {"case": f"parameter download, {n} vehicles", "vehicles": len(ids),
            "params_min": min(counts) if counts else 0, "params_total": sum(counts),
            "wall_s": dt, "target_s": 3.0,
            "ok": len(ids) == n and min(counts) >= 100 and dt <= 3.0}  # fmt: skip


def command_case(n: int) -> dict:
    from gcs.links.ground import GroundStation, spread_s

    proc, port = _start_sim(n, 30.0)
    try:
        with GroundStation([f"udpin:127.0.0.1:{port}"], keys={}) as gs:
            gs.wait_for(None, 10.0, count=n)
            ids = sorted(gs.vehicles())
            res = gs.command(ids, 400, [1])
            gs.command(ids, 400, [0])
    finally:
        proc.kill()
        proc.join(5)
    acks = [r.first_sent + r.rtt_s for r in res.values() if r.ok and r.rtt_s is not None]
    ack_spread = max(acks) - min(acks) if acks else float("nan")
    return {"case": f"--all arm, {n} vehicles", "vehicles": len(ids),
            "accepted": sum(r.ok for r in res.values()), "send_spread_ms": 1000 * spread_s(res),
            "ack_spread_ms": 1000 * ack_spread, "target_ms": 100.0,
            "ok": sum(r.ok for r in res.values()) == n and 1000 * ack_spread <= 100}  # fmt: skip
