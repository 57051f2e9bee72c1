"""Conformance of `gcs sim` with a client we did not write: MAVSDK 4.x (native API, PyPI).

One `gcs sim` subprocess (loopback, non-default ports, 2x real time) and one MAVSDK connection
(on a background asyncio loop) are shared by the tests of this module, which run in order:
telemetry, parameters, mission_raw, arm/take-off/land, offboard attitude.  Ground truth comes
from the simulator's --truth-log CSV (the VICON stream), so "it climbs" is checked on the
world, not only on what the vehicle reports.
"""

from __future__ import annotations

import asyncio
import csv
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

mavsdk = pytest.importorskip("mavsdk")

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins import mission_raw, offboard  # noqa: E402

from gcs.experiments.launch import free_port_block  # noqa: E402

pytestmark = pytest.mark.timeout(120)

SPEED = 4.0


class _Loop:
    """An asyncio loop in a thread; run(coro, timeout) from the test thread."""

    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()

    def run(self, coro, timeout: float = 30.0):
        return asyncio.run_coroutine_threadsafe(asyncio.wait_for(coro, timeout), self.loop).result(
            timeout + 5
        )

    def close(self) -> None:
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(5)


class Env:
    def __init__(self, tmp: Path) -> None:
        base = free_port_block(2)
        self.api_port, self.bind_port = base, base + 1
        self.truth = tmp / "truth.csv"
        self.proc = subprocess.Popen(
            [
                sys.executable, "-m", "gcs.cli.main", "sim", "--vehicles", "1",
                "--speed", str(SPEED), "--duration", "600", "--seed", "3",
                "--bind-port", str(self.bind_port), "--api-port", str(self.api_port),
                "--gcs-port", "0", "--state-dir", str(tmp / "state"),
                "--truth-log", str(self.truth),
            ],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env={**os.environ, "COLUMNS": "200"},
        )  # fmt: skip
        self.loop = _Loop()
        self.mavsdk = None
        self.system = None

    async def connect(self):
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self.mavsdk = Mavsdk(cfg)
        await self.mavsdk.__aenter__()
        await self.mavsdk.add_any_connection(f"udpin://127.0.0.1:{self.api_port}")
        self.system = await self.mavsdk.first_autopilot(timeout_s=20.0)
        return self.system

    def truth_rows(self) -> list[dict[str, float]]:
        with self.truth.open() as f:
            return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f) if r]

    def truth_now(self) -> dict[str, float]:
        for _ in range(50):
            rows = self.truth_rows()
            if rows and len(rows[-1]) == 14:
                return rows[-1]
            time.sleep(0.05)
        raise AssertionError("no ground truth")

    def close(self) -> str:
        if self.mavsdk is not None:
            with_timeout = self.loop.run(self.mavsdk.__aexit__(None, None, None), 10)
            del with_timeout
        self.loop.close()
        self.proc.send_signal(signal.SIGTERM)
        try:
            _, err = self.proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
        return err


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    e = Env(tmp_path_factory.mktemp("mavsdk"))
    try:
        system = e.loop.run(e.connect(), 30)
        assert system is not None, "MAVSDK found no autopilot"
        yield e
    finally:
        err = e.close()
        assert e.proc.returncode == 0, err[-2000:]


def _wait(env: Env, pred, timeout_s: float, what: str, period: float = 0.1):
    t0 = time.monotonic()
    last = None
    while time.monotonic() - t0 < timeout_s:
        last = pred()
        if last:
            return last
        time.sleep(period)
    raise AssertionError(f"timed out waiting for {what} (last: {last})")


def test_telemetry_attitude_position_distance_health(env: Env):
    tel = TelemetryAsync(env.system)

    async def first(gen, ok=lambda _x: True):
        async for x in gen:
            if ok(x):
                return x

    async def read():
        att = await first(tel.subscribe_attitude_euler())
        pv = await first(tel.subscribe_position_velocity_ned())
        ds = await first(tel.subscribe_distance_sensor(), lambda d: d.maximum_distance_m > 0)
        h = await first(tel.subscribe_health(), lambda h: h.is_gyrometer_calibration_ok)
        armed = await first(tel.subscribe_armed())
        return att, pv, ds, h, armed

    att, pv, ds, h, armed = env.loop.run(read(), 15)
    # resting level on the ground: small noisy attitude, local position at its origin
    assert abs(att.roll_deg) < 3 and abs(att.pitch_deg) < 3
    assert abs(pv.position.down_m) < 0.05 and abs(pv.velocity.north_m_s) < 0.05
    assert math.isclose(ds.minimum_distance_m, 0.3, abs_tol=0.01)
    assert math.isclose(ds.maximum_distance_m, 4.0, abs_tol=0.01)
    assert h.is_gyrometer_calibration_ok and h.is_accelerometer_calibration_ok
    assert h.is_armable
    assert armed is False


def test_all_params_equal_the_ground_stations(env: Env):
    """MAVSDK's whole download equals gcs.links.ground's (integers bytewise for both)."""
    from gcs.links.ground import GroundStation

    got = env.loop.run(ParamAsync(env.system).get_all_params(), 30)
    theirs = {p.name: p.value for p in got.int_params} | {p.name: p.value for p in got.float_params}
    with GroundStation([f"udpout:127.0.0.1:{env.bind_port}"], keys={}) as gs:
        gs.require([1], 10)
        ours = {n: p.value for n, p in gs.param_list(1).items()}
    assert theirs.keys() == ours.keys()
    assert all(theirs[n] == pytest.approx(v, rel=1e-6) for n, v in ours.items()), theirs
    assert (
        isinstance(theirs["SYS_AUTOSTART"], int)
        and theirs["SYS_AUTOSTART"] == ours["SYS_AUTOSTART"]
    )


def test_params_float_and_int_round_trip(env: Env):
    par = ParamAsync(env.system)

    async def go():
        f0 = await par.get_param_float("MPC_XY_VEL_MAX")
        i0 = await par.get_param_int("SYS_AUTOSTART")
        await par.set_param_float("MPC_XY_VEL_MAX", 3.25)
        await par.set_param_int("SYS_AUTOSTART", 4321)
        return (
            f0,
            i0,
            await par.get_param_float("MPC_XY_VEL_MAX"),
            await par.get_param_int("SYS_AUTOSTART"),
        )

    f0, i0, f1, i1 = env.loop.run(go(), 20)
    assert f0 == pytest.approx(2.0) and i0 == 4001
    assert f1 == pytest.approx(3.25) and i1 == 4321
    # restore the speed limit the flight tests assume
    env.loop.run(par.set_param_float("MPC_XY_VEL_MAX", 2.0), 10)


def test_mission_raw_upload_download_round_trip(env: Env):
    mr = MissionRawAsync(env.system)
    items = [
        mission_raw.MissionItem(i, 1, 16, int(i == 0), 1, 0.0, 0.3, 0.0, float("nan"),
                                int(x * 1e4), int(y * 1e4), -2.0, 0)
        for i, (x, y) in enumerate([(1.0, 0.0), (1.0, 1.5), (0.0, 1.5)])
    ]  # fmt: skip

    async def go():
        await mr.upload_mission(items)
        return await mr.download_mission()

    got = env.loop.run(go(), 20)
    assert len(got) == 3
    for a, b in zip(items, got, strict=True):
        assert (b.seq, b.frame, b.command, b.x, b.y) == (a.seq, a.frame, a.command, a.x, a.y)
        assert b.z == pytest.approx(-2.0) and b.param2 == pytest.approx(0.3)
    env.loop.run(mr.clear_mission(), 10)
    assert env.loop.run(mr.download_mission(), 10) == []


def test_arm_takeoff_2m_land_disarm(env: Env):
    act = ActionAsync(env.system)
    tel = TelemetryAsync(env.system)
    env.loop.run(act.set_takeoff_altitude(2.0), 10)
    assert env.loop.run(act.get_takeoff_altitude(), 10) == pytest.approx(2.0)
    env.loop.run(act.arm(), 10)
    assert _wait(env, lambda: env.loop.run(tel.armed(), 5), 5, "armed")
    env.loop.run(act.takeoff(), 10)
    # the world's vehicle really climbs to 2 m and holds it
    _wait(env, lambda: env.truth_now()["down_m"] < -1.85, 15, "climb to 2 m in ground truth")
    time.sleep(1.0)
    tr = env.truth_now()
    assert -2.2 < tr["down_m"] < -1.8, tr
    assert env.loop.run(tel.in_air(), 5) is True
    pv = env.loop.run(tel.position_velocity_ned(), 5)
    assert -2.3 < pv.position.down_m < -1.7
    env.loop.run(act.land(), 10)
    _wait(env, lambda: env.truth_now()["on_ground"] == 1.0, 15, "touch-down")
    _wait(env, lambda: not env.loop.run(tel.armed(), 5), 10, "auto-disarm after landing")
    tr = env.truth_now()
    assert tr["crashed"] == 0.0 and abs(tr["down_m"]) < 0.01


def test_offboard_attitude_tilts_and_moves(env: Env):
    act = ActionAsync(env.system)
    tel = TelemetryAsync(env.system)
    off = OffboardAsync(env.system)
    start = env.truth_now()
    env.loop.run(act.arm(), 10)
    # climb on attitude setpoints: level, thrust above hover (hover = 1.3*9.81/30 = 0.425)
    env.loop.run(off.set_attitude(offboard.Attitude(0.0, 0.0, 0.0, 0.55)), 5)
    env.loop.run(off.start(), 10)
    _wait(env, lambda: env.truth_now()["down_m"] < -1.0, 10, "offboard climb")
    env.loop.run(off.set_attitude(offboard.Attitude(10.0, 0.0, 0.0, 0.44)), 5)
    time.sleep(1.5 / SPEED * 2)
    att = env.loop.run(tel.attitude_euler(), 5)
    tr = env.truth_now()
    assert 7.0 < att.roll_deg < 13.0, att
    assert math.degrees(tr["roll_rad"]) == pytest.approx(10.0, abs=2.0)
    assert tr["east_m"] - start["east_m"] > 0.3, (start, tr)  # rolled right -> moves east
    assert tr["ve_m_s"] > 0.3
    env.loop.run(off.set_attitude(offboard.Attitude(0.0, 0.0, 0.0, 0.42)), 5)
    env.loop.run(off.stop(), 10)  # -> AUTO.LOITER (hold)
    env.loop.run(act.land(), 10)
    _wait(env, lambda: not env.loop.run(tel.armed(), 5), 20, "landed and disarmed")
    assert env.truth_now()["crashed"] == 0.0
