"""Host MikroKopterBoard <-> simulated FlightCtrl over a real pty (and TCP), bounded in time."""

from __future__ import annotations

import itertools
import math
import os
import threading
import time

import pytest

from gcs.clock import WallClock
from gcs.config import MikroKopterScaling
from gcs.links import mikrokopter as mk
from gcs.links.mk_board import MikroKopterBoard
from gcs.links.transport import open_transport
from gcs.sim_vehicle.flightctrl import (
    AirframeSample,
    FlightCtrlServer,
    FlightCtrlSettings,
    FlightCtrlSim,
    Mode,
    SerialEndpoint,
)
from gcs.types import AttitudeSetpoint

pytestmark = pytest.mark.timeout(60)

G = 9.80665


class StandInAirframe:
    """Tiny stand-in for the world: first-order attitude (tau 0.1 s) and vertical dynamics,
    integrated lazily up to the clock's time whenever it is touched (thread-safe)."""

    hover_thrust = 0.5

    def __init__(self, clock, altitude_m: float = 0.0) -> None:
        self.clock = clock
        self._lock = threading.Lock()
        self.t = clock.now()
        self.roll = self.pitch = self.yaw = 0.0
        self.alt = altitude_m
        self.climb = 0.0
        self.cmd = (0.0, 0.0, 0.0, 0.0)
        self.motors = False

    def _advance(self) -> None:
        now = self.clock.now()
        while self.t < now:
            dt = min(0.002, now - self.t)
            r, p, yr, th = self.cmd
            k = 1 - math.exp(-dt / 0.1)
            self.roll += (r - self.roll) * k
            self.pitch += (p - self.pitch) * k
            self.yaw += yr * dt
            thrust = th if self.motors else 0.0
            acc = (thrust / self.hover_thrust) * math.cos(self.roll) * math.cos(self.pitch) * G - G
            self.climb += acc * dt
            self.alt += self.climb * dt
            if self.alt <= 0.0:
                self.alt, self.climb = 0.0, max(0.0, self.climb)
            self.t += dt

    def command(self, roll_rad, pitch_rad, yaw_rate_rad_s, thrust) -> None:
        with self._lock:
            self._advance()
            self.cmd = (roll_rad, pitch_rad, yaw_rate_rad_s, thrust)

    def set_motors(self, on: bool) -> None:
        with self._lock:
            self._advance()
            self.motors = on

    def sample(self) -> AirframeSample:
        with self._lock:
            self._advance()
            on_ground = self.alt <= 0.0 and self.climb <= 0.0
            return AirframeSample(
                self.t, self.roll, self.pitch, self.yaw, self.alt, (0.0, 0.0, -self.climb),
                on_ground,
            )  # fmt: skip


MIN_WAIT_S = 20.0
"""Every wait below is for a condition that must come; its bound is how long a loaded machine
(load 10-30 on 2 cores) may starve the threads, never a measurement: at least this long."""


def _wait(pred, timeout: float, step: float = 0.01) -> bool:
    end = time.monotonic() + max(timeout, MIN_WAIT_S)
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return pred()


@pytest.fixture
def rig(request):
    """(server, board, airframe, clock) on a fresh pty; everything closed afterwards."""
    params = getattr(request, "param", {})
    clock = WallClock()
    af = StandInAirframe(clock, altitude_m=params.get("altitude_m", 0.0))
    scaling = MikroKopterScaling(**params.get("scaling", {}))
    settings = FlightCtrlSettings(**params.get("settings", {}))
    sim = FlightCtrlSim(af, clock, scaling, settings)
    server = FlightCtrlServer(sim, SerialEndpoint.pty(), "mk-test")
    server.start()
    board = MikroKopterBoard(open_transport(server.path, timeout=0.05), clock, scaling)
    yield server, board, af, clock
    board.close()
    server.close()


def test_pty_path_is_a_tty(rig):
    server, *_ = rig
    assert server.path.startswith("/dev/")
    fd = os.open(server.path, os.O_RDWR | os.O_NOCTTY)
    try:
        assert os.isatty(fd)
    finally:
        os.close(fd)


def test_version_over_pty(rig):
    _server, board, *_ = rig
    v = board.connect(timeout_s=3.0, debug=False)
    assert v.firmware == "2.13a"
    assert board.layout is mk.ExternLayout.V2_13
    assert board.is_alive()


def test_debug_stream_at_requested_interval(rig):
    server, board, _af, clock = rig
    times: list[float] = []
    board.add_listener(lambda f: times.append(clock.now()) if f.command == "D" else None)
    board.connect(debug=False)
    board.request_debug(0.05)
    assert _wait(lambda: len(times) >= 21, timeout=5.0)
    gaps = sorted(b - a for a, b in itertools.pairwise(times[1:]))
    median = gaps[len(gaps) // 2]
    assert median == pytest.approx(0.05, abs=0.012)
    tel = board.telemetry()
    assert tel is not None and tel.battery_v == pytest.approx(16.4, abs=0.1)
    # stopping the stream stops it
    board.request_debug(None)
    time.sleep(0.15)
    n = len(times)
    time.sleep(0.3)
    assert len(times) <= n + 1
    assert server.sim.parser.stats.frames_dropped == 0


def test_extern_control_echo_and_tilt(rig):
    server, board, af, _clock = rig
    board.connect()
    sp = AttitudeSetpoint(roll_rad=0.10, pitch_rad=-0.05, yaw_rate_rad_s=0.0, thrust=0.5)
    board.send_setpoint(sp)
    assert _wait(lambda: board.stats.acks >= 5, timeout=3.0)
    assert server.sim.mode == Mode.EXTERNAL
    # the vehicle tilts as commanded and the debug stream reports it
    assert _wait(
        lambda: (t := board.telemetry()) is not None and abs(t.roll_rad - 0.10) < 0.01, 3.0
    )
    tel = board.telemetry()
    assert tel.pitch_rad == pytest.approx(-0.05, abs=0.01)
    assert af.roll == pytest.approx(0.10, abs=0.01)
    # every confirmation matches a frame we sent
    assert board.stats.acks <= board.stats.setpoints_sent
    assert board.stats.last_ack_latency_s is not None and board.stats.last_ack_latency_s >= 0
    # the simulated board decoded stick values the host encoded: with error feedback each frame
    # carries one of the two integers around the exact 0.10 rad * 242.5 = 24.25 units (their
    # mean over frames is the exact value: test_mikrokopter.py checks that on the encoder)
    ec = server.sim.last_extern
    exact = 0.10 * 242.5
    assert ec is not None and ec.valid and ec.roll in (math.floor(exact), math.ceil(exact))


@pytest.mark.parametrize("rig", [{"settings": {"hover_s": 0.4}, "altitude_m": 0.6}], indirect=True)
def test_timeout_hover_then_land_when_host_goes_quiet(rig):
    server, board, af, _clock = rig
    board.connect()
    board.send_setpoint(AttitudeSetpoint(0.05, 0.0, 0.0, 0.5))
    assert _wait(lambda: server.sim.mode == Mode.EXTERNAL, 2.0)
    time.sleep(0.3)
    assert server.sim.mode == Mode.EXTERNAL  # keep-alive holds it
    t_quiet = time.monotonic()
    board.close(release=False)  # host crash: no release frame, just silence
    assert _wait(lambda: server.sim.mode == Mode.HOVER, 2.0)
    dt_hover = time.monotonic() - t_quiet
    # not before the 0.5 s command timeout (less the last keep-alive period); how much later
    # depends on the machine's load, so no upper bound is asserted
    assert dt_hover >= 0.4
    assert abs(af.roll) < 0.05 or _wait(lambda: abs(af.roll) < 0.02, 1.0)  # levelled
    assert _wait(lambda: server.sim.mode in (Mode.LANDING, Mode.LANDED), 2.0)
    assert _wait(lambda: server.sim.mode == Mode.LANDED, 5.0)
    assert af.alt == 0.0 and not af.motors


@pytest.mark.parametrize("rig", [{"scaling": {"config_bits": 0x02}}], indirect=True)
def test_not_obeyed_without_valid_bit(rig):
    server, board, af, _clock = rig
    board.connect()
    board.send_setpoint(AttitudeSetpoint(0.2, 0.0, 0.0, 0.6))
    assert _wait(lambda: board.stats.acks >= 3, 2.0)  # still confirmed ...
    assert server.sim.mode == Mode.IDLE  # ... but not obeyed
    assert af.roll == 0.0 and not af.motors


@pytest.mark.parametrize("rig", [{"settings": {"external_control_enabled": False}}], indirect=True)
def test_not_obeyed_when_external_control_disabled(rig):
    server, board, _af, _clock = rig
    board.connect()
    board.send_setpoint(AttitudeSetpoint(0.2, 0.0, 0.0, 0.6))
    assert _wait(lambda: board.stats.acks >= 3, 2.0)
    assert server.sim.mode == Mode.IDLE


def test_legacy_layout_from_version():
    clock = WallClock()
    af = StandInAirframe(clock)
    settings = FlightCtrlSettings(version=mk.VersionInfo(0, 88, 11, 0, 4))
    sim = FlightCtrlSim(af, clock, None, settings)
    server = FlightCtrlServer(sim, SerialEndpoint.pty(), "old")
    server.start()
    board = MikroKopterBoard(open_transport(server.path), clock)
    try:
        assert board.connect().firmware == "0.88e"
        assert board.layout is mk.ExternLayout.LEGACY and sim.layout is mk.ExternLayout.LEGACY
        board.send_setpoint(AttitudeSetpoint(0.0, 0.1, 0.0, 0.5))
        assert _wait(lambda: sim.mode == Mode.EXTERNAL, 2.0)
        assert sim.setpoint[1] == pytest.approx(0.1, abs=0.005)
    finally:
        board.close()
        server.close()


def test_labels_and_silent_board_detection(rig):
    server, board, *_ = rig
    board.connect()
    labels = board.analog_labels([0, 5, 9])
    assert labels == {0: "AngleNick", 5: "Altitude [0.1m]", 9: "Voltage [0.1V]"}
    assert _wait(board.is_alive, 1.0)
    server.close()  # the board goes silent
    assert _wait(lambda: not board.is_alive(), 2.0)


def test_garbage_on_the_line_is_skipped(rig):
    server, board, *_ = rig
    board.connect(debug=False)
    n = board.stats.parser.frames_ok  # before the request: its reply may come at once
    board.transport.write(b"\x00\xffnoise#bv@y\r#b")  # garbage + a bad-CRC frame + a stub
    board.transport.write(mk.version_request_frame())
    assert _wait(lambda: board.stats.parser.frames_ok > n, 5.0)
    st = server.sim.parser.stats
    assert st.crc_errors >= 1 and st.bytes_dropped > 0


def test_over_tcp():
    clock = WallClock()
    af = StandInAirframe(clock)
    sim = FlightCtrlSim(af, clock)
    server = FlightCtrlServer(sim, SerialEndpoint.tcp(0), "tcp")
    server.start()
    board = MikroKopterBoard(open_transport(server.path), clock)
    try:
        assert server.path.startswith("socket://127.0.0.1:")
        assert board.connect().firmware == "2.13a"
    finally:
        board.close()
        server.close()


# ----------------------------------------------------------------------------- CLI
@pytest.fixture
def served():
    clock = WallClock()
    af = StandInAirframe(clock)
    sim = FlightCtrlSim(af, clock)
    server = FlightCtrlServer(sim, SerialEndpoint.pty(), "mk1")
    server.start()
    yield server
    server.close()


@pytest.fixture
def cli(gcs_cli):
    def run(args):
        r = gcs_cli(*args, timeout=30)
        assert "Traceback" not in r.stderr, r.stderr
        return r

    return run


def test_cli_info_and_telemetry_json(served, tmp_path, cli):
    import json

    r = cli(["vehicle", "info", "--link", f"mikrokopter:{served.path}", "--json"])
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["firmware"] == "2.13a" and doc["extern_control_layout"] == "v2.13"
    # the endpoint file written by the simulator works as well
    from gcs.sim_vehicle.flightctrl import MkVehicleEndpoints, announce

    f = tmp_path / "endpoints.json"
    lines = announce([MkVehicleEndpoints("mk1", 1, served)], f)
    assert lines == [f"vehicle mk1 (sysid 1) FlightCtrl: {served.path}"]
    r = cli(["vehicle", "telemetry", "--sim-file", str(f), "--vehicle", "mk1", "--json"])
    assert r.returncode == 0, r.stderr
    snap = json.loads(r.stdout)
    assert snap["alive"] is True and snap["battery_v"] == pytest.approx(16.4, abs=0.1)
    assert snap["roll_deg"] == pytest.approx(0.0, abs=0.2)


def test_cli_bench_requires_props_off_and_moves_the_board(served, cli):
    import json

    link = f"mikrokopter:{served.path}"
    r = cli(["vehicle", "bench", "--link", link])
    assert r.returncode == 2
    r = cli(["vehicle", "bench", "--link", link, "--props-off", "--angle-deg", "9"])
    assert r.returncode == 2
    args = ["vehicle", "bench", "--link", link, "--props-off", "--step-s", "0.6", "--json"]
    r = cli(args)
    assert r.returncode == 0, r.stderr
    steps = json.loads(r.stdout)["steps"]
    assert [s["step"] for s in steps] == ["roll +", "roll -", "pitch +", "pitch -"]
    assert steps[0]["roll_meas_deg"] > 1.5 and steps[1]["roll_meas_deg"] < -1.5
    assert steps[2]["pitch_meas_deg"] > 1.5 and steps[3]["pitch_meas_deg"] < -1.5
    assert all(s["acks"] > 0 for s in steps)
    assert [s["motor_check"] for s in steps] == ["ok"] * 4
    assert served.sim.last_extern is not None and not served.sim.last_extern.valid  # released


def test_cli_bad_link_is_one_line(tmp_path, cli):
    r = cli(["vehicle", "info", "--link", "udpin:0.0.0.0:14550"])
    assert r.returncode != 0
    r = cli(["vehicle", "info", "--sim-file", str(tmp_path / "none.json")])
    assert r.returncode == 2


# ----------------------------------------------------------------------------- real world
def test_world_vehicle_tilts_and_climbs_over_pty_and_px4flow_speaks_mavlink(tmp_path):
    from pymavlink import mavutil

    from gcs.sim_vehicle.flightctrl import announce, serve_world
    from gcs.sim_vehicle.world import World

    world = World.simple(1)
    vehicles = serve_world(world)  # polled from the world's step hook, world time
    stop = threading.Event()

    def run():  # real-time stepping of the world (test harness, not control code)
        t0 = time.monotonic()
        while not stop.is_set():
            target = time.monotonic() - t0
            world.advance_to(target, max_steps=50)
            time.sleep(0.002)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    clock = WallClock()
    lines = announce(vehicles, tmp_path / "ep.json")
    assert lines[0].startswith("vehicle sim1 (sysid 1) FlightCtrl: /dev/")
    assert "PX4Flow" in lines[1]
    board = MikroKopterBoard(open_transport(vehicles[0].flightctrl.path), clock)
    flow = mavutil.mavlink_connection(vehicles[0].px4flow.path, baud=115200)
    try:
        assert board.connect(timeout_s=30.0).firmware == "2.13a"  # a bound for a loaded machine
        hover = float(world.params.hover_thrust[0])
        board.send_setpoint(AttitudeSetpoint(0.08, 0.0, 0.0, min(1.0, hover * 1.15)))
        assert _wait(lambda: world.vehicle(0).altitude_m > 0.3, 30.0)
        v = world.vehicle(0)
        assert v.attitude_rad[0] == pytest.approx(0.08, abs=0.02)
        assert _wait(lambda: (t := board.telemetry()) is not None and t.altitude_m > 0.2, 20.0)
        msg = None
        for _ in range(20):  # up to ~1 s of samples (the first may predate take-off)
            msg = flow.recv_match(type="OPTICAL_FLOW", blocking=True, timeout=3.0)
            if msg is None or msg.ground_distance > 0.1:
                break
        assert msg is not None and msg.ground_distance > 0.1
        # positive roll (right wing down) drifts east (+y body = east at yaw 0)
        assert _wait(lambda: world.vehicle(0).velocity_m_s[1] > 0.1, 20.0)
    finally:
        board.close()
        flow.close()
        stop.set()
        th.join(timeout=30.0)  # the stepping thread polls the endpoints: stop it before closing
        for v in vehicles:
            v.close()


# ----------------------------------------------------------------------------- gcs sim
def test_gcs_sim_board_mikrokopter_end_to_end(tmp_path, cli):
    """`gcs sim --board mikrokopter` serves a FlightCtrl per vehicle; `gcs vehicle` talks to it."""
    import json
    import subprocess
    import sys

    ep = tmp_path / "ep.json"
    env = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1"}
    cmd = [sys.executable, "-m", "gcs.cli.main", "sim", "--vehicles", "2", "--board",
           "mikrokopter", "--endpoints-file", str(ep), "--duration", "30"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert _wait(ep.exists, 20.0), "gcs sim wrote no endpoint file"
        rows = json.loads(ep.read_text())["vehicles"]
        fcs = {r["name"]: r["url"] for r in rows if r["kind"] == "flightctrl"}
        assert set(fcs) == {"sim1", "sim2"} and all(u.startswith("/dev/") for u in fcs.values())
        r = cli(["vehicle", "info", "--sim-file", str(ep), "--vehicle", "sim2", "--json"])
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout)["firmware"] == "2.13a"
        r = cli(["vehicle", "telemetry", "--link", f"mikrokopter:{fcs['sim1']}", "--json"])
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout)["alive"] is True
    finally:
        proc.terminate()
        try:
            out, _err = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _err = proc.communicate()
    # each FlightCtrl's pty is printed on a line that names its vehicle
    for name, url in fcs.items():
        assert any(name in ln and "flightctrl" in ln and url in ln for ln in out.splitlines())
