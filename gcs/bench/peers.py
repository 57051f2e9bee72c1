"""Spoofed and hostile senders against one simulated vehicle (``gcs bench ground --peers``).

The vehicle (``gcs.sim_vehicle.server.SimServer``, 1 vehicle, real time) runs in its own process;
this process is the ground station (:class:`gcs.links.ground.GroundStation`) and the attacker.

* **spoofed peers**: one 1-byte datagram and one valid HEARTBEAT from each of ``ports`` fresh
  source ports (each its own socket); then the vehicle's real-time factor over ``window_s``
  (from its ATTITUDE ``time_boot_ms`` against the wall clock) and the COMMAND_ACK round trip
  of ``arms`` arm/disarm commands (targets: factor ≥ 0.99, ack ≤ 50 ms);
* **hostile datagrams**: ``hostile`` datagrams of random bytes (1–280 bytes) from 64 sockets,
  paced so the vehicle's socket does not overflow; the vehicle process's resident memory and its
  CPU use over ``window_s`` of idle (only the ground station connected) before and after
  (targets: memory growth ≤ 5 MiB, idle CPU not higher).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import random
import socket
import statistics
import time
from typing import Any

MIB = 1 << 20


def _vehicle(gcs_port: int, bind_port_q: Any, seconds: float) -> None:
    from gcs.sim_vehicle.server import SimConfig, SimServer, build_world

    world, _ = build_world(1, seed=1)
    cfg = SimConfig(speed=1.0, duration_s=seconds, bind_base_port=0, api_base_port=0,
                    gcs_port=gcs_port)  # fmt: skip
    srv = SimServer(world, cfg)
    bind_port_q.put(srv.boards.socks[0].getsockname()[1])
    try:
        srv.run()
    finally:
        srv.close()


def _proc_stats(pid: int) -> tuple[float, float]:
    """(resident memory [bytes], CPU time used [s]) of process ``pid`` (Linux /proc)."""
    with open(f"/proc/{pid}/status") as f:
        rss = next(int(ln.split()[1]) * 1024 for ln in f if ln.startswith("VmRSS:"))
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return float(rss), cpu


def _start(seconds: float) -> tuple[Any, int, int]:
    from gcs.experiments.launch import free_port

    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    gcs_port = free_port()
    proc = ctx.Process(target=_vehicle, args=(gcs_port, q, seconds), daemon=True)
    proc.start()
    return proc, gcs_port, q.get(timeout=60)


def _rtf(gs: Any, window_s: float) -> float:
    """Simulated seconds per wall second from ATTITUDE.time_boot_ms over ``window_s``."""
    with gs.subscribe(["ATTITUDE"], [1]) as q:
        t0, m0 = q.get(timeout=5)
        end = t0 + window_s
        t1, m1 = t0, m0
        while t1 < end:
            t1, m1 = q.get(timeout=5)
    return (m1.time_boot_ms - m0.time_boot_ms) / 1000.0 / (t1 - t0)


def _arm_rtts(gs: Any, n: int) -> list[float]:
    out = []
    for i in range(n):
        r = gs.command([1], 400, [float((i + 1) % 2)])[1]
        if r.ok and r.rtt_s is not None:
            out.append(r.rtt_s)
    return out


def spoofed_peers(ports: int = 3000, window_s: float = 5.0, arms: int = 10) -> dict:
    """The spoofed-peers case (module docstring)."""
    from pymavlink.dialects.v20 import common as mv

    from gcs.links.ground import GroundStation

    proc, gcs_port, bind = _start(60.0 + 2 * window_s)
    try:
        with GroundStation([f"udpin:127.0.0.1:{gcs_port}"], keys={}) as gs:
            gs.require([1], 20.0)
            rtf_before = _rtf(gs, window_s)
            src = mv.MAVLink(None, srcSystem=200, srcComponent=190)
            hb = src.heartbeat_encode(mv.MAV_TYPE_GCS, mv.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(src)
            t0 = time.monotonic()
            for i in range(ports):
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                    s.sendto(b"\x00" if i % 2 else b"\xfd", ("127.0.0.1", bind))
                    s.sendto(hb, ("127.0.0.1", bind))
            spoof_s = time.monotonic() - t0
            rtf = _rtf(gs, window_s)
            rtts = _arm_rtts(gs, arms)
    finally:
        proc.kill()
        proc.join(5)
    worst = max(rtts) if rtts else float("nan")
    return {"case": f"1 vehicle, {ports} spoofed source ports", "ports": ports,
            "spoof_wall_s": spoof_s, "rtf_before": rtf_before, "rtf": rtf,
            "arm_acks": len(rtts), "arm_ack_median_ms": 1000 * statistics.median(rtts)
            if rtts else float("nan"), "arm_ack_max_ms": 1000 * worst,
            "target": "rtf >= 0.99, ack <= 50 ms",
            "ok": rtf >= 0.99 and len(rtts) == arms and worst <= 0.050}  # fmt: skip


def hostile_datagrams(count: int = 1_000_000, window_s: float = 5.0) -> dict:
    """The hostile-datagrams case (module docstring)."""
    from gcs.links.ground import GroundStation

    proc, gcs_port, bind = _start(600.0)
    rng = random.Random(7)
    blobs = [rng.randbytes(rng.randint(1, 280)) for _ in range(4096)]
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(64)]
    try:
        with GroundStation([f"udpin:127.0.0.1:{gcs_port}"], keys={}) as gs:
            gs.require([1], 20.0)
            time.sleep(window_s)  # settle: imports, first telemetry
            _, cpu0 = _proc_stats(proc.pid)
            time.sleep(window_s)
            rss1, cpu1 = _proc_stats(proc.pid)
            idle_before = (cpu1 - cpu0) / window_s
            t0 = time.monotonic()
            for i in range(count):
                socks[i % 64].sendto(blobs[i % 4096], ("127.0.0.1", bind))
                if i % 2000 == 1999:
                    time.sleep(0.002)  # the vehicle reads 256 per socket per poll
            flood_s = time.monotonic() - t0
            time.sleep(1.0)
            rss2, cpu2 = _proc_stats(proc.pid)
            time.sleep(window_s)
            rss3, cpu3 = _proc_stats(proc.pid)
            idle_after = (cpu3 - cpu2) / window_s
            alive = gs.command([1], 400, [0])[1].ok
    finally:
        for s in socks:
            s.close()
        proc.kill()
        proc.join(5)
    growth = max(rss2, rss3) - rss1
    return {"case": f"1 vehicle, {count} hostile datagrams", "datagrams": count,
            "flood_wall_s": flood_s, "rss_before_mib": rss1 / MIB,
            "rss_after_mib": max(rss2, rss3) / MIB, "rss_growth_mib": growth / MIB,
            "idle_cpu_before": idle_before, "idle_cpu_after": idle_after, "still_answers": alive,
            "target": "memory growth <= 5 MiB, idle CPU not higher",
            "ok": alive and growth <= 5 * MIB and idle_after <= idle_before * 1.1 + 0.02}  # fmt: skip
