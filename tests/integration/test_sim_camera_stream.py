"""The simulator's camera stream over TCP, rendered by worker processes: frames with timestamps
at the camera rate, showing the other vehicle's pattern where it really is (checked with the
project's detector), vehicle switching, and the occlusion and camera-dropout faults."""

from __future__ import annotations

import socket
import threading

import numpy as np
import pytest

from gcs.experiments.launch import free_port_block
from gcs.sim_vehicle.camera_stream import SimCameraClient
from gcs.sim_vehicle.faults import parse_fault
from gcs.sim_vehicle.server import SimConfig, SimServer, build_world

# render workers may compile (numba, cold cache) for up to WORKER_START_TIMEOUT_S (120 s) at load
pytestmark = pytest.mark.timeout(240)


@pytest.fixture(scope="module")
def server():
    world, _ = build_world(2, seed=4)
    # vehicle 1 hovers 2.5 m north of vehicle 2, both at 1.5 m; vehicle 2 looks north at it
    world.state.pos[:] = [[2.5, 0.0, -1.5], [0.0, 0.0, -1.5]]
    world.state.on_ground[:] = False
    for i in range(2):
        world.set_armed(i, True)
        world.set_attitude_setpoint(i, 0.0, 0.0, 0.0, float(world.params.hover_thrust[i]))
        world.state.thrust[i] = world.params.hover_thrust[i]
    port = free_port_block(2, socket.SOCK_STREAM)
    cfg = SimConfig(
        speed=1.0, bind_base_port=0, api_base_port=0, gcs_port=0, camera_base_port=port,
        faults=["occlusion=0.5@1:0-1000"], render_workers=2,
    )  # fmt: skip
    srv = SimServer(world, cfg)
    srv.boards.vehicles[0].silent = srv.boards.vehicles[1].silent = True  # no autopilot I/O
    for v in srv.boards.vehicles:  # keep hovering on the raw setpoints (autopilot disarmed)
        v.ap.world.armed[v.i] = True
        v.ap.arm = lambda *a, **k: 0  # type: ignore[method-assign]
    th = threading.Thread(target=srv.run, daemon=True)
    th.start()
    yield srv, port
    srv.stop()
    th.join(5)
    srv.close()


def test_frames_show_the_other_vehicle_and_switch(server):
    from gcs.vision.detector import RingDetector
    from gcs.vision.pattern import PatternGeometry

    srv, port = server
    cl = SimCameraClient("127.0.0.1", port + 1)  # vehicle 2's camera
    try:
        frames = [cl.read() for _ in range(4)]
        ts = [f[0] for f in frames]
        assert all(f[1] == 2 for f in frames)
        assert frames[0][2].shape == (480, 640) and frames[0][2].dtype == np.uint8
        dts = np.diff(ts)
        assert np.allclose(dts, 1 / 30, atol=0.006)  # 30 Hz in simulated time (5 ms steps)
        cam = srv.cameras.rig.cams[1].camera
        det = RingDetector(cam, PatternGeometry(0.18), max_patterns=1)
        found = det.detect(frames[-1][2])
        assert found, "the other vehicle's pattern is not in the image"
        d = found[0]
        # pattern 0.1 m behind vehicle 1's centre, camera 0.1 m ahead of vehicle 2's: 2.3 m
        assert d.position_m[2] == pytest.approx(2.3, abs=0.1)
        assert d.pattern_id == 0  # default ID of sysid 1
        # switch to vehicle 1's camera: it looks north, away from vehicle 2 -> nothing; and its
        # lower half is covered by the occlusion fault
        cl.sock.sendall(b"vehicle=1\n")
        for _ in range(60):
            _t, sysid, img = cl.read()
            if sysid == 1:
                break
        assert sysid == 1
        assert (img[300:, :] == 40).all() and img[:200, :].mean() > 100
    finally:
        cl.close()


def test_rendered_in_workers_and_camera_dropout_window(server):
    srv, port = server
    eps = [e for e in srv.endpoints() if e.kind == "camera"]
    assert len(eps) == 2 and "2 render workers" in eps[0].note
    assert srv.cameras.pool is not None and srv.cameras.pool.workers == 2
    cl = SimCameraClient("127.0.0.1", port + 1)
    try:
        t0 = round(srv.world.t + 0.4, 3)
        t1 = round(t0 + 0.5, 3)
        srv.faults.faults.append(parse_fault(f"dropout=camera@2:{t0}-{t1}"))
        ts = [cl.read()[0]]
        while ts[-1] < t1 + 0.2:
            ts.append(cl.read()[0])
    finally:
        cl.close()
    assert not [t for t in ts if t0 <= t < t1]
    before, after = [t for t in ts if t < t0], [t for t in ts if t >= t1]
    assert before and after and after[0] - t1 < 0.04  # back at the next exposure
    st = srv.cameras.stats()
    assert st["frames_rendered"] >= st["frames_sent"] > 0 and st["render_errors"] == 0
