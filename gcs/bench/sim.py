"""``gcs bench sim``: the simulator's targets.

* physics: 100 vehicles, dynamics + sensors + collisions, as fast as possible (target ≥ 20×);
* telemetry: 50 MAVLink vehicles in real time, a receiver process on the ground port counts
  every message per vehicle and checks the MAVLink sequence numbers for gaps (target: no drops);
* cameras: 10 vehicles with 640×480 cameras at 30 Hz plus full telemetry, one client process
  reading every camera (target: real time, 30 frames/s per camera).
"""

from __future__ import annotations

import multiprocessing as mp
import socket
import threading
import time

from gcs.experiments.launch import free_port_block


def physics(n: int, seconds: float, sensors: bool) -> dict:
    from gcs.sim_vehicle.dynamics import warmup
    from gcs.sim_vehicle.world import World

    warmup()
    w = World.simple(n, seed=1, sensors_enabled=sensors)
    for i in range(n):
        w.set_armed(i, True)
        w.set_attitude_setpoint(i, 0.02, -0.02, 0.1, float(w.params.hover_thrust[i]) * 1.05)
    w.run_for(0.1)
    t0 = time.perf_counter()
    w.run_for(seconds)
    wall = time.perf_counter() - t0
    what = "world+sensors" if sensors else "physics"
    return {"case": f"{what} {n} vehicles", "sim_s": seconds, "wall_s": wall,
            "realtime_factor": seconds / wall}  # fmt: skip


def _receiver(port: int, seconds: float, q) -> None:
    from pymavlink.dialects.v20 import common as mv

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    s.bind(("127.0.0.1", port))
    s.settimeout(0.2)
    parsers: dict = {}
    count: dict = {}
    gaps = 0
    last_seq: dict = {}
    q.put("ready")
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            data, addr = s.recvfrom(65535)
        except TimeoutError:
            continue
        p = parsers.get(addr)
        if p is None:
            p = parsers[addr] = mv.MAVLink(None)
            p.robust_parsing = True
        for m in p.parse_buffer(data) or []:
            sid = m.get_srcSystem()
            count[sid] = count.get(sid, 0) + 1
            seq = m.get_seq()
            if sid in last_seq and seq != (last_seq[sid] + 1) % 256:
                gaps += (seq - last_seq[sid] - 1) % 256
            last_seq[sid] = seq
    q.put((count, gaps))


def telemetry(n: int, seconds: float) -> dict:
    from gcs.sim_vehicle.server import SimConfig, SimServer, build_world

    gcs_port = free_port_block(1)
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    proc = ctx.Process(target=_receiver, args=(gcs_port, seconds + 3.0, q))
    proc.start()
    q.get(timeout=30)
    world, _ = build_world(n, seed=1)
    cfg = SimConfig(speed=1.0, duration_s=seconds, bind_base_port=0, api_base_port=0,
                    gcs_port=gcs_port)  # fmt: skip
    srv = SimServer(world, cfg)
    try:
        srv.run()
        sent = sum(v.counters["tx_frames"] for v in srv.boards.vehicles)
        send_err = srv.boards.send_errors
    finally:
        srv.close()
    count, gaps = q.get(timeout=30)
    proc.join(5)
    got = sum(count.values())
    st = srv.stats
    return {"case": f"telemetry {n} vehicles", "sim_s": st["sim_s"], "wall_s": st["wall_s"],
            "realtime_factor": st["sim_s"] / st["wall_s"], "sent": sent, "received": got,
            "lost": sent - got, "seq_gaps": gaps, "send_errors": send_err,
            "msgs_per_s": got / st["wall_s"]}  # fmt: skip


def _camera_reader(host: str, base: int, n: int, seconds: float, q) -> None:
    """Read every camera for ``seconds`` (one thread each); per camera report the frames, the
    wall time from the first to the last, and the first/last simulated exposure times."""
    from gcs.sim_vehicle.camera_stream import SimCameraClient

    res = [(0, 0.0, 0.0, 0.0, 0.0)] * n
    stop = time.monotonic() + seconds

    def read(k: int) -> None:
        cl = SimCameraClient(host, base + k, timeout_s=10)
        count, w0, t0, w1, t1 = 0, 0.0, 0.0, 0.0, 0.0
        try:
            while time.monotonic() < stop:
                t, _sysid, _img = cl.read()
                w = time.monotonic()
                if count == 0:
                    w0, t0 = w, t
                count, w1, t1 = count + 1, w, t
        except Exception:
            pass
        finally:
            cl.close()
            res[k] = (count, w0, t0, w1, t1)

    c0 = time.process_time()
    ths = [threading.Thread(target=read, args=(k,)) for k in range(n)]
    for t in ths:
        t.start()
    for t in ths:
        t.join()
    q.put((res, time.process_time() - c0))


def cameras(
    n: int, seconds: float, workers: int | None, supersample: int | None, camera_model: str
) -> dict:
    import resource

    import numpy as np

    from gcs.sim_vehicle.server import SimConfig, SimServer, build_world

    world, _ = build_world(n, seed=1)
    # a column northwards, 1.5 m apart, all looking north: each camera sees the patterns of
    # the vehicles in front of it (up to n-1), partly occluding each other
    world.state.pos[:] = np.column_stack(
        [np.arange(n) * 1.5, 0.3 * np.sin(np.arange(n)), np.zeros(n)]
    )
    base = free_port_block(n, socket.SOCK_STREAM)
    cfg = SimConfig(speed=1.0, duration_s=seconds + 4.0, bind_base_port=0, api_base_port=0,
                    gcs_port=0, camera_base_port=base, render_workers=workers,
                    camera_supersample=supersample, camera_model=camera_model)  # fmt: skip
    srv = SimServer(world, cfg)  # starts and warms up the render workers
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    # the reader needs ~1-2 s to start; it reads for `seconds` while the world runs
    proc = ctx.Process(target=_camera_reader, args=("127.0.0.1", base, n, seconds + 1.0, q))
    proc.start()
    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    try:
        srv.run()
        cs = srv.cameras.stats()
    finally:
        srv.close()
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    res, reader_cpu = q.get(timeout=30)
    proc.join(5)
    st = srv.stats
    fps = [(c - 1) / (w1 - w0) if c > 1 and w1 > w0 else 0.0 for c, w0, _t0, w1, _t1 in res]
    # delivered / due exposures between each camera's first and last frame (simulated time)
    share = [c / (round((t1 - t0) * 30.0) + 1) if c > 1 else 0.0 for c, _w0, t0, _w1, t1 in res]
    main_cpu = (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)
    wall = st["wall_s"]
    return {"case": f"cameras {n} x 640x480@30 ({camera_model})", "sim_s": st["sim_s"],
            "wall_s": wall,
            "realtime_factor": st["sim_s"] / wall, "frames": cs["frames_sent"],
            "min_fps_per_camera": min(fps), "mean_fps_per_camera": sum(fps) / len(fps),
            "min_exposures_delivered": min(share),
            "render_workers": cs["render_workers"], "supersample": srv.cameras.rig.supersample,
            "frames_skipped": cs["frames_skipped"], "client_drops": cs["client_drops"],
            "render_cpu_ms_per_frame": cs["render_cpu_ms_per_frame"],
            "cpu_cores_sim_thread": main_cpu / wall,
            "cpu_cores_render": cs["render_cpu_ms_per_frame"] * cs["frames_rendered"] / 1e3 / wall,
            "cpu_cores_reader": reader_cpu / wall}  # fmt: skip
