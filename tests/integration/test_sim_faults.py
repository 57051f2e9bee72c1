"""Fault injection in the simulator, observed from the outside with pymavlink:
packet loss (from MAVLink sequence numbers), latency and jitter (message time stamps against the
simulated clock), link outages and a vehicle that stops responding (nothing in the window,
back after, commands in the window never obeyed), sensor dropouts (no OPTICAL_FLOW /
DISTANCE_SENSOR samples stamped in the window) — and the faults in the endpoint table.

One in-process simulator (2 vehicles, loopback UDP on free ports, 2x real time) serves all
tests; each test adds its fault with a window that starts just after "now" in simulated time,
so the tests do not depend on how long the others took.
"""

from __future__ import annotations

import json
import statistics
import threading
import time

import pytest

from gcs.experiments.launch import free_port_block
from gcs.links import mavlink as ml
from gcs.sim_vehicle.faults import parse_fault
from gcs.sim_vehicle.server import SimConfig, SimServer, build_world

mv = ml.dialect()
pytestmark = pytest.mark.timeout(60)
SPEED = 4.0


class Sim:
    def __init__(self) -> None:
        world, _ = build_world(2, seed=5)
        base = free_port_block(2)  # vehicle k sends to base + k - 1
        cfg = SimConfig(speed=SPEED, bind_base_port=0, api_base_port=base, gcs_port=0)
        self.conns = [ml.connect(f"udpin:127.0.0.1:{base + k}") for k in range(2)]
        self.held: list = [None, None]  # a message received past a collection's end
        self.srv = SimServer(world, cfg)
        self.thread = threading.Thread(target=self.srv.run, daemon=True)
        self.thread.start()
        for k, c in enumerate(self.conns):
            ml.wait_heartbeat(c, 60.0, sysid=k + 1)  # start-up: a bound for a loaded machine

    @property
    def t(self) -> float:
        return self.srv.world.t

    def fault(self, text: str) -> None:
        self.srv.faults.faults.append(parse_fault(text))

    def window(self, delay_s: float, length_s: float) -> tuple[float, float]:
        t0 = round(self.t + delay_s, 3)
        return t0, round(t0 + length_s, 3)

    def collect(self, k: int, until_t: float, types: tuple[str, ...] | None = None, stop=None):
        """[(receipt sim time, msg)] from vehicle k+1 until the sim time reaches ``until_t``
        (or until ``stop(msg)`` is true for a collected message)."""
        c = self.conns[k]
        out = []
        deadline = time.monotonic() + 4 * (until_t - self.t) / SPEED + 5
        while self.t < until_t and time.monotonic() < deadline:
            if self.held[k] is not None:
                (t, m), self.held[k] = self.held[k], None
            else:
                m = c.recv_match(blocking=True, timeout=0.05)
                t = self.t
            if m is None or m.get_srcSystem() != k + 1 or m.get_type() == "BAD_DATA":
                continue
            if t >= until_t:  # arrived after the end: it belongs to the next collection
                self.held[k] = (t, m)
                break
            if types is None or m.get_type() in types:
                out.append((t, m))
                if stop is not None and stop(m):
                    break
        return out

    def drain(self, k: int) -> None:
        self.held[k] = None
        while self.conns[k].recv_match(blocking=False) is not None:
            pass

    def command(self, k: int, cmd: int, *p: float, wait_sim_s: float = 1.0):
        """Send COMMAND_LONG to vehicle k+1; (result, sim round trip) or None."""
        c = self.conns[k]
        p = (*p, *([0.0] * (7 - len(p))))
        t_sent = self.t
        c.mav.command_long_send(k + 1, 1, cmd, 0, *p)
        acks = self.collect(
            k, self.t + wait_sim_s, ("COMMAND_ACK",), stop=lambda m: m.command == cmd
        )
        for t_rx, m in acks:
            if m.command == cmd:
                return m.result, t_rx - t_sent
        return None

    def close(self) -> None:
        self.srv.stop()
        self.thread.join(5)
        self.srv.close()
        for c in self.conns:
            c.close()


@pytest.fixture(scope="module")
def sim():
    s = Sim()
    yield s
    s.close()


def _seq_loss(msgs) -> tuple[int, int]:
    """(received, lost) from the MAVLink sequence numbers of one sender's messages."""
    lost, last = 0, None
    for _t, m in msgs:
        seq = m.get_seq()
        if last is not None:
            lost += (seq - last - 1) % 256
        last = seq
    return len(msgs), lost


def test_packet_loss_rate_measured_from_sequence_numbers(sim):
    t0, t1 = sim.window(1.0, 4.0)
    sim.fault(f"loss=30@1:{t0}-{t1}")
    sim.drain(0)
    before = sim.collect(0, t0 - 0.05)
    got0, lost0 = _seq_loss(before[1:])
    assert got0 > 50 and lost0 == 0  # a clean link before the window
    sim.collect(0, t0 + 0.05)
    during = sim.collect(0, t1 - 0.05)
    got, lost = _seq_loss(during)
    assert got > 200
    assert lost / (got + lost) == pytest.approx(0.30, abs=0.07)
    # vehicle 2 is not in the fault's sysids: its link stays clean
    sim.drain(1)
    assert _seq_loss(sim.collect(1, sim.t + 0.5)[1:])[1] == 0
    assert sim.srv.faults.counters["lost"] >= lost


def test_latency_and_jitter_measured_by_a_pymavlink_client(sim):
    def lags(msgs):
        return [t_rx - m.time_boot_ms / 1000.0 for t_rx, m in msgs]

    sim.drain(0)
    t0, t1 = sim.window(1.0, 3.0)
    sim.fault(f"latency=200~50@1:{t0}-{t1}")
    base = lags(sim.collect(0, t0 - 0.1, ("ATTITUDE",)))
    base_rtt = sim.command(0, mv.MAV_CMD_REQUEST_MESSAGE, mv.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    msgs = sim.collect(0, t0 + 2.0, ("ATTITUDE",))
    during = lags([(t, m) for t, m in msgs if m.time_boot_ms / 1000.0 >= t0 + 0.01])
    assert len(base) > 10 and len(during) > 30
    # 200 ms more than on the clean link, in simulated time; uniform +-50 ms jitter
    # (standard deviation 50/sqrt(3) = 29 ms) on top of the clean link's own spread
    assert statistics.mean(during) - statistics.mean(base) == pytest.approx(0.200, abs=0.04)
    assert 0.015 < statistics.pstdev(during) < 0.06
    assert statistics.pstdev(during) > statistics.pstdev(base) + 0.01
    assert min(during) > 0.14 and max(during) < 0.40
    # both ways: a command's acknowledgement comes back after two delayed trips
    assert base_rtt is not None and base_rtt[1] < 0.1
    rtt = sim.command(0, mv.MAV_CMD_REQUEST_MESSAGE, mv.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert rtt is not None and rtt[0] == mv.MAV_RESULT_ACCEPTED
    assert 0.28 < rtt[1] < 0.65
    sim.collect(0, t1 + 0.1)


def _silence_checks(sim, kind: str) -> None:
    t0, t1 = sim.window(1.1, 1.5)  # (at least one 1 Hz heartbeat before the window)
    sim.fault(f"{kind}@1:{t0}-{t1}")
    sim.drain(0)
    msgs = sim.collect(0, t0 + 0.3)
    assert any(m.get_type() == "HEARTBEAT" for t, m in msgs if t < t0)
    assert not [m for t, m in msgs if t > t0 + 0.1]
    # a command in the window is neither answered nor obeyed, not even late
    assert sim.command(0, mv.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, wait_sim_s=0.6) is None
    msgs = sim.collect(0, t1 - 0.02)
    assert not msgs, [m.get_type() for _t, m in msgs]
    after = sim.collect(0, t1 + 1.2, ("HEARTBEAT", "COMMAND_ACK"))
    hbs = [(t, m) for t, m in after if m.get_type() == "HEARTBEAT"]
    assert hbs and hbs[0][0] < t1 + 1.1  # back after the window (1 Hz heartbeat)
    assert not [m for _t, m in after if m.get_type() == "COMMAND_ACK"]
    assert not hbs[-1][1].base_mode & mv.MAV_MODE_FLAG_SAFETY_ARMED
    assert not sim.srv.world.armed[0]
    # and it obeys again
    res = sim.command(0, mv.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert res is not None and res[0] == mv.MAV_RESULT_ACCEPTED
    assert sim.command(0, mv.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)[0] == mv.MAV_RESULT_ACCEPTED


def test_link_outage_window_nothing_then_back(sim):
    n0 = sim.srv.faults.counters["outage_dropped"]
    _silence_checks(sim, "outage")
    assert sim.srv.faults.counters["outage_dropped"] > n0 + 50


def test_vehicle_that_stops_responding_answers_nothing(sim):
    _silence_checks(sim, "silent")


def test_sensor_dropout_no_flow_or_distance_samples_in_window(sim):
    t0, t1 = sim.window(0.6, 1.5)
    sim.fault(f"dropout=flow@1:{t0}-{t1}")
    sim.fault(f"dropout=sonar@1:{t0}-{t1}")
    sim.drain(0)
    types = ("OPTICAL_FLOW", "OPTICAL_FLOW_RAD", "DISTANCE_SENSOR")
    msgs = sim.collect(0, t1 + 1.0, types)
    stamp = {
        "OPTICAL_FLOW": lambda m: m.time_usec / 1e6,
        "OPTICAL_FLOW_RAD": lambda m: m.time_usec / 1e6,
        "DISTANCE_SENSOR": lambda m: m.time_boot_ms / 1000.0,
    }
    for typ in types:
        ts = [stamp[typ](m) for _t, m in msgs if m.get_type() == typ]
        assert any(t < t0 for t in ts) and any(t >= t1 for t in ts), typ
        # (the dropout switch is applied after each step's sensor update: one step of lag)
        inside = [t for t in ts if t0 + 0.01 <= t < t1]
        assert not inside, (typ, inside)
        rx = [t for t, m in msgs if m.get_type() == typ]
        assert not [t for t in rx if t0 + 0.3 < t < t1 - 0.05], typ  # nothing stale either
    # vehicle 2's sensors are untouched
    sim.drain(1)
    other = sim.collect(1, sim.t + 0.5, ("DISTANCE_SENSOR",))
    assert len(other) >= 3


def test_endpoint_table_shows_the_faults_per_vehicle(sim):
    from typer.testing import CliRunner

    from gcs.cli.main import app

    res = CliRunner().invoke(app, [
        "sim", "--vehicles", "2", "--speed", "0", "--duration", "0.1", "--json",
        "--bind-port", "0", "--api-port", "0", "--gcs-port", "0",
        "--fault", "loss=10", "--fault", "outage@2:1-2", "--fault", "dropout=sonar@1:3-4",
    ])  # fmt: skip
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout.strip().splitlines()[0])
    by = {r["sysid"]: r["faults"] for r in rows}
    assert by == {1: "loss=10, dropout=sonar@1:3-4", 2: "loss=10, outage@2:1-2"}
    # faults added while running show up on the rows of the vehicles they act on
    sim.fault("occlusion=0.3@2:100-")
    eps = {e.sysid: e.faults for e in sim.srv.endpoints()}
    assert "outage@1:" in eps[1] and "silent@1:" in eps[1] and "latency=200~50@1" in eps[1]
    assert "occlusion" not in eps[2]  # a camera fault, and this world serves no cameras
