"""Message intervals per link in the simulated autopilot (the onboard turns off the
streams it does not read without thinning the ground station's telemetry)."""

from __future__ import annotations

from collections import Counter

from pymavlink.dialects.v20 import common as mv

from gcs.sim_vehicle.mavlink_vehicle import MavlinkVehicle, VehicleOptions
from gcs.sim_vehicle.world import World

GCS = ("127.0.0.1", 14550)
ONBOARD = ("127.0.0.1", 14540)


def _command(v: MavlinkVehicle, addr, cmd: int, *p: float) -> None:
    src = mv.MAVLink(None, srcSystem=v.opts.sysid, srcComponent=191)
    args = [*p, *([0.0] * (7 - len(p)))]
    v.receive(src.command_long_encode(v.opts.sysid, 1, cmd, 0, *args).pack(src), addr)


def _run(w: World, v: MavlinkVehicle, sent: list, seconds: float) -> dict:
    sent.clear()
    for _ in range(round(seconds / w.dt)):
        w.step()
        v.tick()
    per: dict = {GCS: Counter(), ONBOARD: Counter()}
    for data, addr in sent:
        for m in mv.MAVLink(None).parse_buffer(data) or []:
            per[addr][m.get_type()] += 1
    return per


def test_set_message_interval_applies_to_the_link_it_came_from():
    w = World.simple(1)
    sent: list = []
    v = MavlinkVehicle(w, 0, VehicleOptions(sysid=1), lambda d, a: sent.append((d, a)), [ONBOARD])
    _command(v, GCS, mv.MAV_CMD_REQUEST_MESSAGE, mv.MAVLINK_MSG_ID_HEARTBEAT)  # GCS is a peer
    before = _run(w, v, sent, 2.0)
    for addr in (GCS, ONBOARD):
        assert 38 <= before[addr]["ATTITUDE"] <= 42 and before[addr]["LOCAL_POSITION_NED"] >= 38
    # the onboard link: LOCAL_POSITION_NED off, ATTITUDE at 50 Hz
    _command(v, ONBOARD, mv.MAV_CMD_SET_MESSAGE_INTERVAL, mv.MAVLINK_MSG_ID_LOCAL_POSITION_NED, -1)
    _command(v, ONBOARD, mv.MAV_CMD_SET_MESSAGE_INTERVAL, mv.MAVLINK_MSG_ID_ATTITUDE, 20000)
    after = _run(w, v, sent, 2.0)
    assert after[ONBOARD]["LOCAL_POSITION_NED"] == 0
    assert 98 <= after[ONBOARD]["ATTITUDE"] <= 102
    # the ground station's telemetry is what it was
    assert 38 <= after[GCS]["ATTITUDE"] <= 42 and 38 <= after[GCS]["LOCAL_POSITION_NED"] <= 42
    assert after[GCS]["OPTICAL_FLOW"] == before[GCS]["OPTICAL_FLOW"]
    # each link's GET_MESSAGE_INTERVAL answers its own interval
    sent.clear()
    _command(v, ONBOARD, mv.MAV_CMD_GET_MESSAGE_INTERVAL, mv.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    _command(v, GCS, mv.MAV_CMD_GET_MESSAGE_INTERVAL, mv.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    got = {
        a: m.interval_us
        for d, a in sent
        for m in mv.MAVLink(None).parse_buffer(d) or []
        if m.get_type() == "MESSAGE_INTERVAL"
    }
    assert got == {ONBOARD: -1, GCS: 50000}
    # interval 0: back to the vehicle's rate
    _command(v, ONBOARD, mv.MAV_CMD_SET_MESSAGE_INTERVAL, mv.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0)
    again = _run(w, v, sent, 2.0)
    assert 38 <= again[ONBOARD]["LOCAL_POSITION_NED"] <= 42
