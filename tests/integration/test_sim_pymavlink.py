"""`gcs sim` against pymavlink ground-station code: signing on/off, missions (upload, clear,
set current, execution), message intervals, parameter encodings and persistence, the
MavlinkBoard FlightBoard, and the setpoint-loss failsafe.  Loopback UDP, non-default ports;
`gcs sim` subprocesses at 4x real time (the restart after the signing test runs in process)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from gcs.experiments.launch import free_port_block
from gcs.links import mavlink as ml
from gcs.sim_vehicle.server import SimConfig, SimServer, build_world
from gcs.types import AttitudeSetpoint

mv = ml.dialect()
pytestmark = pytest.mark.timeout(90)
KEY = bytes(range(100, 132))


class Sim:
    def __init__(self, tmp: Path, *extra: str, speed: float = 4.0) -> None:
        self.api = free_port_block(2)
        self.bind = self.api + 1
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "gcs.cli.main", "sim", "--vehicles", "1", "--speed",
             str(speed), "--duration", "900", "--bind-port", str(self.bind), "--api-port",
             str(self.api), "--gcs-port", "0", *extra],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            env={**os.environ, "COLUMNS": "200"},
        )  # fmt: skip

    def conn(self, key: bytes | None = None):
        c = ml.connect(f"udpin:127.0.0.1:{self.api}", signing_key=key)
        ml.wait_heartbeat(c, 60.0, sysid=1)  # start-up: a bound for a loaded machine
        return c

    def stop(self) -> int:
        self.proc.send_signal(signal.SIGTERM)
        try:
            _, err = self.proc.communicate(timeout=60)  # a bound for a loaded machine
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
        if self.proc.returncode:
            print(f"gcs sim exited {self.proc.returncode}:\n{err[-2000:]}")
        return self.proc.returncode


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    s = Sim(tmp_path_factory.mktemp("sim"), "--state-dir", str(tmp_path_factory.mktemp("st")))
    c = s.conn()
    yield s, c
    c.close()
    assert s.stop() == 0


def recv(c, type_, timeout=10.0, cond=lambda m: True):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = c.recv_match(type=type_, blocking=True, timeout=0.1)
        if m is not None and m.get_srcSystem() == 1 and cond(m):
            return m
    return None


def command(c, cmd, *p, timeout=10.0):
    p = [*p, *([0.0] * (7 - len(p)))]
    c.mav.command_long_send(1, 1, cmd, 0, *p)
    m = recv(c, "COMMAND_ACK", timeout, lambda a: a.command == cmd)
    return None if m is None else m.result


def test_message_interval_set_get_disable(sim):
    _, c = sim
    assert command(c, mv.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 20000) == mv.MAV_RESULT_ACCEPTED
    first = recv(c, "ATTITUDE")
    stamps = [first.time_boot_ms]
    while stamps[-1] - stamps[0] < 1000:
        stamps.append(recv(c, "ATTITUDE").time_boot_ms)
    # 50 Hz in simulated time (time_boot_ms), whatever the wall speed
    assert 48 <= len(stamps) - 1 <= 52
    c.mav.command_long_send(1, 1, mv.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 30, 0, 0, 0, 0, 0, 0)
    mi = recv(c, "MESSAGE_INTERVAL", cond=lambda m: m.message_id == 30)
    assert mi is not None and mi.interval_us == 20000
    assert command(c, mv.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1) == mv.MAV_RESULT_ACCEPTED
    time.sleep(0.3)
    while c.recv_match(blocking=False) is not None:
        pass
    assert recv(c, "ATTITUDE", 1.0) is None
    assert command(c, mv.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 0) == mv.MAV_RESULT_ACCEPTED
    assert recv(c, "ATTITUDE", 2.0) is not None
    # an unknown message id is refused
    assert command(c, mv.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == mv.MAV_RESULT_DENIED


def _upload(c, items):
    c.mav.mission_count_send(1, 1, len(items), 0)
    for _ in items:
        req = recv(c, "MISSION_REQUEST_INT")
        assert req is not None
        x, y, z = items[req.seq]
        c.mav.mission_item_int_send(1, 1, req.seq, mv.MAV_FRAME_LOCAL_NED, 16, 0, 1,
                                    0, 0.3, 0, float("nan"), int(x * 1e4), int(y * 1e4), z, 0)  # fmt: skip
    ack = recv(c, "MISSION_ACK")
    return ack.type


def test_mission_upload_clear_set_current(sim):
    _, c = sim
    assert _upload(c, [(1, 0, -2), (1, 1, -2), (0, 1, -2)]) == mv.MAV_MISSION_ACCEPTED
    c.mav.mission_request_list_send(1, 1, 0)
    assert recv(c, "MISSION_COUNT").count == 3
    c.mav.mission_set_current_send(1, 1, 2)
    assert recv(c, "MISSION_CURRENT", cond=lambda m: m.seq == 2) is not None
    c.mav.mission_clear_all_send(1, 1, 0)
    assert recv(c, "MISSION_ACK").type == mv.MAV_MISSION_ACCEPTED
    c.mav.mission_request_list_send(1, 1, 0)
    assert recv(c, "MISSION_COUNT").count == 0
    # an item beyond the announced count is an invalid sequence
    c.mav.mission_count_send(1, 1, 1, 0)
    assert recv(c, "MISSION_REQUEST_INT") is not None
    c.mav.mission_item_int_send(1, 1, 5, 1, 16, 0, 1, 0, 0, 0, 0, 0, 0, -2.0, 0)
    assert recv(c, "MISSION_ACK").type == mv.MAV_MISSION_INVALID_SEQUENCE


def test_mission_is_executed(sim):
    _, c = sim
    assert _upload(c, [(0, 0, -1.5), (1.0, 0.0, -1.5)]) == mv.MAV_MISSION_ACCEPTED
    assert command(c, mv.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mv.MAV_RESULT_ACCEPTED
    assert command(c, mv.MAV_CMD_MISSION_START, 0, 0) == mv.MAV_RESULT_ACCEPTED
    reached = set()
    end = time.monotonic() + 60  # a bound for a loaded machine
    while len(reached) < 2 and time.monotonic() < end:
        m = recv(c, "MISSION_ITEM_REACHED", 0.5)
        if m is not None:
            reached.add(m.seq)
    assert reached == {0, 1}
    lp = recv(c, "LOCAL_POSITION_NED")
    assert abs(lp.x - 1.0) < 0.35 and abs(lp.z + 1.5) < 0.3
    assert command(c, mv.MAV_CMD_NAV_LAND) == mv.MAV_RESULT_ACCEPTED
    hb = recv(c, "HEARTBEAT", 20, lambda h: not h.base_mode & mv.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None
    c.mav.mission_clear_all_send(1, 1, 0)
    assert recv(c, "MISSION_ACK") is not None


def test_params_as_px4_serves_them(sim):
    """Integers bytewise to every peer, before and after AUTOPILOT_VERSION; PARAM_ERROR for an
    unknown name; an out-of-range value refused with PARAM_ERROR and the old value echoed."""
    _, c = sim
    for _ in range(2):  # the same encoding before and after asking for capabilities
        c.mav.param_request_read_send(1, 1, b"SYS_AUTOSTART", -1)
        m = recv(c, "PARAM_VALUE", cond=lambda m: m.param_id == "SYS_AUTOSTART")
        assert m.param_type == mv.MAV_PARAM_TYPE_INT32 and ml.param_value(m, True) == 4001
        assert ml.autopilot_bytewise(c, 1) is True
    c.mav.param_set_send(1, 1, b"SYS_AUTOSTART", ml.param_encode(4100, 6, True), 6)
    got = recv(c, "PARAM_VALUE", cond=lambda m: m.param_id == "SYS_AUTOSTART")
    assert ml.param_value(got, True) == 4100
    c.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, 9)
    err = recv(c, "PARAM_ERROR", cond=lambda m: m.param_id == "NO_SUCH_PARAM")
    assert err is not None and err.error == mv.MAV_PARAM_ERROR_DOES_NOT_EXIST
    c.mav.param_set_send(1, 1, b"MPC_THR_HOVER", 3.4e38, 9)
    err = recv(c, "PARAM_ERROR", cond=lambda m: m.param_id == "MPC_THR_HOVER")
    assert err is not None and err.error == mv.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
    kept = recv(c, "PARAM_VALUE", cond=lambda m: m.param_id == "MPC_THR_HOVER")
    assert 0.05 <= kept.param_value <= 0.95
    c.mav.param_request_list_send(1, 1)
    names = set()
    while (m := recv(c, "PARAM_VALUE", 5.0)) is not None:
        names.add(m.param_id)
        if len(names) == m.param_count:
            break
    assert {"SYS_AUTOSTART", "MIS_TAKEOFF_ALT", "COM_OF_LOSS_T"} <= names


def test_mavlink_board_offboard_attitude_and_failsafe(sim):
    _, c = sim
    board = ml.MavlinkBoard(c, 1, keepalive_hz=20.0)
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 3 and (
            board.telemetry() is None or board.telemetry().altitude_m is None
        ):
            time.sleep(0.05)
        assert board.is_alive() and board.telemetry().roll_rad is not None
        board.send_setpoint(AttitudeSetpoint(0.0, 0.0, 0.0, 0.5))
        time.sleep(0.2)
        assert board.command(mv.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mv.MAV_RESULT_ACCEPTED
        assert board.command(mv.MAV_CMD_DO_SET_MODE, 1, 6) == mv.MAV_RESULT_ACCEPTED
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and (board.telemetry().altitude_m or 0) < 1.0:
            time.sleep(0.05)
        assert board.telemetry().altitude_m >= 1.0
        assert board.telemetry().armed is True
        # stop the setpoint stream: the board hovers, then lands and disarms (failsafe)
        board._stop.set()  # (the board's reader thread would share the connection's messages)
        board._reader.join(1)
        board._writer.join(1)
        hb = recv(c, "HEARTBEAT", 20, lambda h: (h.custom_mode >> 16) & 0xFF == 4)
        assert hb is not None and (hb.custom_mode >> 24) == 3  # AUTO.LOITER (hover)
        hb = recv(c, "HEARTBEAT", 30, lambda h: (h.custom_mode >> 24) == 6)
        assert hb is not None  # AUTO.LAND
        hb = recv(c, "HEARTBEAT", 20, lambda h: not h.base_mode & mv.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb is not None
    finally:
        board._stop.set()
        board._reader.join(1)
        board._writer.join(1)


def test_signing_then_params_persist_across_restart_unsigned(tmp_path):
    """`gcs sim --signing-keys`: unsigned peers are refused, signed ones obeyed, and a signed
    parameter write is persisted; a restart on the same state folder without keys (in process,
    same file naming) serves the value back on an unsigned link."""
    keys = tmp_path / "keys"
    keys.mkdir(mode=0o700)
    kf = keys / "1.key"
    kf.write_bytes(KEY)
    kf.chmod(0o600)
    state = tmp_path / "state"
    s = Sim(tmp_path, "--signing-keys", str(keys), "--state-dir", str(state))
    try:
        signed = s.conn(KEY)
        hb = recv(signed, "HEARTBEAT")
        assert hb is not None and ml.dialect() is not None
        assert getattr(hb, "_signed", False), "vehicle frames are not signed"
        unsigned = ml.connect(f"udpin:127.0.0.1:{s.api}")  # no key: cannot even arm
        signed.close()
        ml.wait_heartbeat(unsigned, 20.0)  # it still *receives* (signed) heartbeats
        assert command(unsigned, mv.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=1.5) is None
        unsigned.close()
        signed = ml.connect(f"udpin:127.0.0.1:{s.api}", signing_key=KEY)
        ml.wait_heartbeat(signed, 20.0)
        assert command(signed, mv.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mv.MAV_RESULT_ACCEPTED
        hb = recv(signed, "HEARTBEAT", 20, lambda h: h.base_mode & mv.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb is not None
        signed.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 3.5, mv.MAV_PARAM_TYPE_REAL32)
        v = recv(signed, "PARAM_VALUE", cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
        assert v.param_value == pytest.approx(3.5)
        signed.close()
    finally:
        assert s.stop() == 0
    files = list(state.glob("*.params.json"))
    assert len(files) == 1 and not list(state.glob("*.tmp"))
    world, _ = build_world(1, seed=0)
    api = free_port_block(2)
    cfg = SimConfig(speed=4.0, bind_base_port=api + 1, api_base_port=api, gcs_port=0,
                    state_dir=state)  # fmt: skip
    srv = SimServer(world, cfg)
    th = threading.Thread(target=srv.run, daemon=True)
    th.start()
    c = ml.connect(f"udpin:127.0.0.1:{api}")
    try:
        ml.wait_heartbeat(c, 60.0, sysid=1)
        assert not getattr(recv(c, "HEARTBEAT"), "_signed", True)
        c.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
        v = recv(c, "PARAM_VALUE", cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
        assert v.param_value == pytest.approx(3.5)
        # unsigned commands are obeyed again
        assert command(c, mv.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mv.MAV_RESULT_ACCEPTED
    finally:
        c.close()
        srv.stop()
        th.join(30)
        srv.close()
