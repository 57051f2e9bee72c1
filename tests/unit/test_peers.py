"""Bounded telemetry peers of the simulated autopilot (gcs.links.mav.peers): spoofed datagrams
from thousands of source ports make no peer and keep no per-address state; valid senders are
admitted up to the bound, kept while heard, and dropped (with their link intervals) when silent.
The ground station keeps no parser per spoofed source address either."""

from __future__ import annotations

import socket
import time

from pymavlink.dialects.v20 import common as mv

from gcs.experiments.launch import free_port
from gcs.links.ground import GroundStation
from gcs.sim_vehicle.mavlink_vehicle import MavlinkVehicle, VehicleOptions
from gcs.sim_vehicle.world import World

GCS = ("127.0.0.1", 14550)


class Clock:
    def __init__(self) -> None:
        self.t = 1_800_000_000.0

    def __call__(self) -> float:
        return self.t


def _vehicle(**kw):
    w, sent, clock = World.simple(1), [], Clock()
    v = MavlinkVehicle(w, 0, VehicleOptions(sysid=1, **kw), lambda d, a: sent.append((d, a)),
                       [], peer_clock=clock)  # fmt: skip
    return w, v, sent, clock


def _heartbeat(sysid: int = 255) -> bytes:
    src = mv.MAVLink(None, srcSystem=sysid, srcComponent=190)
    return src.heartbeat_encode(mv.MAV_TYPE_GCS, mv.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(src)


def _telemetry_to(w, v, sent, addr) -> int:
    sent.clear()
    for _ in range(round(1.0 / w.dt)):
        w.step()
        v.tick()
    return sum(1 for _, a in sent if a == addr)


def test_spoofed_datagrams_make_no_peers_and_keep_no_state():
    w, v, sent, _ = _vehicle()
    for port in range(20000, 23000):  # 3000 source ports, one garbage byte (or half a frame)
        v.receive(b"\xfd" if port % 2 else b"x", ("10.0.0.9", port))
    assert v.peers == {} and v.peer_table._parsers == {} and v.targets() == []
    assert v.counters["rx_frames"] == 0
    v.receive(_heartbeat(), GCS)  # the real ground station still gets in at once
    assert list(v.peers) == [GCS]
    assert _telemetry_to(w, v, sent, GCS) > 50


def test_peers_are_bounded_and_expire():
    w, v, _sent, clock = _vehicle(max_peers=4, peer_timeout_s=5.0)
    v.receive(_heartbeat(), GCS)
    for port in range(30000, 30100):  # valid frames from 100 ports: only 3 more are admitted
        v.receive(_heartbeat(200), ("10.0.0.9", port))
    assert len(v.peers) == 4 and GCS in v.peers and v.peer_table.refused == 97
    # the spoofed ones fall silent; the ground station keeps sending heartbeats
    v.receive(mv.MAVLink(None, 255, 190).command_long_encode(
        1, 1, mv.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mv.MAVLINK_MSG_ID_ATTITUDE, -1, 0, 0, 0, 0, 0
    ).pack(mv.MAVLink(None, 255, 190)), ("10.0.0.9", 30000))  # fmt: skip
    assert ("10.0.0.9", 30000) in v.link_intervals
    for _ in range(7):
        clock.t += 1.0
        v.receive(_heartbeat(), GCS)
        w.step()
        v.tick()
    assert list(v.peers) == [GCS] and v.link_intervals == {}
    v.receive(_heartbeat(200), ("10.0.0.9", 31000))  # room again
    assert len(v.peers) == 2


def test_ground_keeps_no_state_per_spoofed_address():
    port = free_port()
    with GroundStation([f"udpin:127.0.0.1:{port}"], keys={}, heartbeat_hz=0.1) as gs:
        for i in range(2000):  # garbage, or the start of a frame that never completes
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.sendto(b"\xfd\x09" if i % 2 else b"x", ("127.0.0.1", port))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as real:
            src = mv.MAVLink(None, srcSystem=3, srcComponent=1)
            real.sendto(src.heartbeat_encode(2, 12, 0, 0, 3).pack(src), ("127.0.0.1", port))
            assert 3 in gs.wait_for([3], 5.0)
        end = time.monotonic() + 5
        while gs.bad_data == 0 and time.monotonic() < end:  # the reader got the garbage too
            time.sleep(0.01)
        assert len(gs._senders) == 1 and gs.bad_data > 0


def test_a_configured_destination_keeps_its_link_intervals_when_silent():
    w, sent, clock = World.simple(1), [], Clock()
    v = MavlinkVehicle(w, 0, VehicleOptions(sysid=1, peer_timeout_s=5.0),
                       lambda d, a: sent.append((d, a)), [GCS], peer_clock=clock)  # fmt: skip
    src = mv.MAVLink(None, 255, 190)
    v.receive(src.command_long_encode(
        1, 1, mv.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mv.MAVLINK_MSG_ID_ATTITUDE, -1, 0, 0, 0, 0, 0
    ).pack(src), GCS)  # fmt: skip
    clock.t += 60.0  # silent far beyond the peer timeout
    sent.clear()
    for _ in range(round(1.0 / w.dt)):
        w.step()
        v.tick()
    attitude = [d for d, a in sent if a == GCS and d[7] == mv.MAVLINK_MSG_ID_ATTITUDE]
    assert v.link_intervals[GCS] == {mv.MAVLINK_MSG_ID_ATTITUDE: -1.0} and attitude == []
    assert any(a == GCS for _, a in sent)  # the rest of the stream still goes there
