"""Parameters and waypoints of `gcs sim` through clients this project did not write:

* pymavlink's own tools: ``mavparm.MAVParmDict`` saves the fetched parameters to a file and
  loads a file back onto the vehicle (REAL32 values — mavparm writes plain floats, which a PX4
  vehicle reads bytewise for integer types, as real PX4 does); ``mavwp.MAVWPLoader`` loads a QGC
  WPL file, its items are uploaded, downloaded into a new loader and saved: the same file;
* MAVProxy 1.8.75 in a virtual environment of its own (``~/.cache/gcs-test/mavproxy``, created
  once; MAVProxy pulls in opencv-python, so it never enters the project's environment; skipped
  with the reason when the package index cannot be reached): it reads every integer parameter
  as the simulator holds it (its whole download equals the ground station's) and
  ``param set BAT_N_CELLS 3`` takes.

One simulator process for the module (``sim`` fixture).
"""

from __future__ import annotations

import contextlib
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavparm, mavutil, mavwp

from gcs.experiments.launch import free_port_block
from gcs.links.ground import GroundStation

pytestmark = pytest.mark.timeout(240)
MAVPROXY_VERSION = "1.8.75"
VENV = Path(os.environ.get("GCS_TEST_CACHE", Path.home() / ".cache" / "gcs-test")) / "mavproxy"
INTS = {"BAT_N_CELLS": 4, "MAV_SYS_ID": 1, "MAV_TYPE": 2, "SYS_AUTOSTART": 4001}


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    api = free_port_block(3)
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli.main", "sim", "--vehicles", "1", "--duration", "600",
         "--bind-port", str(api + 1), "--api-port", str(api), "--gcs-port", str(api + 2),
         "--state-dir", str(tmp_path_factory.mktemp("state"))],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    yield api, api + 2
    proc.terminate()
    proc.communicate(timeout=20)


def _conn(port: int):
    c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=254)
    assert c.wait_heartbeat(timeout=30) is not None
    return c


def _fetch(c) -> dict:
    """mavutil's parameter download (PARAM_REQUEST_LIST) into c.params."""
    c.param_fetch_all()
    end, count = time.monotonic() + 20, None
    while time.monotonic() < end and (count is None or len(c.params) < count):
        m = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if m is not None:
            count = m.param_count
    assert count is not None and len(c.params) == count
    return dict(c.params)


def test_pymavlink_mavparm_save_and_load(sim, tmp_path):
    api, _ = sim
    c = _conn(api)
    try:
        params = mavparm.MAVParmDict()
        params.update(_fetch(c))
        saved = tmp_path / "sim.parm"
        params.save(str(saved), "MPC_*", verbose=False)
        lines = dict(ln.split() for ln in saved.read_text().splitlines())
        assert float(lines["MPC_XY_VEL_MAX"]) == pytest.approx(2.0)
        saved.write_text(saved.read_text().replace(lines["MPC_XY_VEL_MAX"], "1.250000"))
        loaded = mavparm.MAVParmDict()
        loaded.update(params)
        assert loaded.load(str(saved), "MPC_XY_VEL_MAX", c, check=True) == 1
        c.param_fetch_one("MPC_XY_VEL_MAX")
        m = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=5,
                         condition="PARAM_VALUE.param_id=='MPC_XY_VEL_MAX'")  # fmt: skip
        assert m is not None and m.param_value == pytest.approx(1.25)
    finally:
        c.close()


WPL = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t50.0765\t14.4178\t250\t1
1\t0\t3\t22\t0\t0\t0\t0\t50.0765\t14.4178\t2.5\t1
2\t0\t3\t16\t0\t0.3\t0\t0\t50.07651\t14.41781\t2.5\t1
3\t0\t3\t21\t0\t0\t0\t0\t50.07651\t14.41781\t0\t1
"""


def test_pymavlink_mavwp_round_trip(sim, tmp_path):
    api, _ = sim
    src = tmp_path / "in.waypoints"
    src.write_text(WPL)
    wp = mavwp.MAVWPLoader(target_system=1, target_component=1)
    assert wp.load(str(src)) == 4
    c = _conn(api)
    try:
        c.waypoint_count_send(wp.count())
        end = time.monotonic() + 20
        while time.monotonic() < end:
            m = c.recv_match(type=["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"],
                             blocking=True, timeout=1)  # fmt: skip
            if m is None:
                continue
            if m.get_type() == "MISSION_ACK":
                assert m.type == 0
                break
            c.mav.send(wp.wp(m.seq))
        else:
            pytest.fail("no MISSION_ACK")
        c.waypoint_request_list_send()
        n = c.recv_match(type="MISSION_COUNT", blocking=True, timeout=5).count
        back = mavwp.MAVWPLoader(target_system=1, target_component=1)
        for seq in range(n):
            c.waypoint_request_send(seq)
            back.add(c.recv_match(type="MISSION_ITEM", blocking=True, timeout=5))
        c.mav.mission_ack_send(1, 1, 0)
    finally:
        c.close()
    out = tmp_path / "out.waypoints"
    back.save(str(out))
    again = mavwp.MAVWPLoader()
    assert again.load(str(out)) == wp.count()
    fields = ("frame", "command", "param1", "param2", "param3", "param4", "x", "y", "z",
              "autocontinue")  # fmt: skip
    for i in range(wp.count()):
        a, b = wp.wp(i), again.wp(i)
        for f in fields:
            # MISSION_ITEM carries float32 (50.07651 arrives as 50.0765114), saved with 6 decimals
            assert getattr(b, f) == pytest.approx(getattr(a, f), abs=5e-6), (i, f)


def _mavproxy() -> Path:
    """MAVProxy's own virtual environment (created once; module docstring)."""
    exe = VENV / "bin" / "mavproxy.py"
    if exe.exists():
        return exe
    VENV.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True, timeout=120)
    p = subprocess.run(
        [str(VENV / "bin" / "pip"), "install", "-q", f"MAVProxy=={MAVPROXY_VERSION}"],
        capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    if p.returncode != 0 or not exe.exists():
        pytest.skip(f"MAVProxy {MAVPROXY_VERSION} not installable here: {p.stderr.strip()[-300:]}")
    return exe


class _Mavproxy:
    """MAVProxy as an operator drives it: commands on stdin, its console on stdout."""

    def __init__(self, exe: Path, master: str, cwd: Path) -> None:
        self.proc = subprocess.Popen(
            [str(exe), f"--master={master}", "--nowait", f"--state-basedir={cwd}"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            cwd=cwd, bufsize=1,
        )  # fmt: skip
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def send(self, cmd: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(cmd + "\n")
        self.proc.stdin.flush()

    def wait_for(self, pattern: str, timeout_s: float, start: int = 0) -> re.Match[str]:
        rx = re.compile(pattern)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for line in self.lines[start:]:
                if (m := rx.search(line)) is not None:
                    return m
            time.sleep(0.05)
        pytest.fail(f"MAVProxy did not print {pattern!r} in {timeout_s:g} s:\n" +
                    "\n".join(self.lines[-30:]))  # fmt: skip

    def close(self) -> None:
        with contextlib.suppress(OSError, ValueError):
            self.send("exit")
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)


def test_mavproxy_reads_every_integer_and_sets_one(sim, tmp_path):
    """MAVProxy's whole download (the mav.parm it saves) equals the ground station's."""
    api, gcs = sim
    mp = _Mavproxy(_mavproxy(), f"udpin:127.0.0.1:{gcs}", tmp_path)
    try:
        # the simulator NAKs MAVFTP, so MAVProxy falls back to PARAM_REQUEST_LIST at once
        mp.wait_for(r"Received (\d+) parameters", 60)
        saved = mp.wait_for(r"Saved \d+ parameters to (\S+)", 10).group(1)
        theirs = {n: float(v) for n, v in (ln.split()[:2] for ln in Path(saved).read_text()
                                            .splitlines() if ln.strip())}  # fmt: skip
        with GroundStation([f"udpin:127.0.0.1:{api}"], keys={}) as gs:
            gs.require([1], 10)
            ours = {n: p.value for n, p in gs.param_list(1).items()}
        assert theirs.keys() == ours.keys()
        assert all(theirs[n] == pytest.approx(v, rel=1e-6) for n, v in ours.items()), theirs
        for name, value in INTS.items():
            start = len(mp.lines)
            mp.send(f"param show {name}")
            got = mp.wait_for(rf"(?:^|> ){name}\s+(\S+)$", 10, start)
            assert float(got.group(1)) == value, (name, got.group(0))
        start = len(mp.lines)
        mp.send("param set BAT_N_CELLS 3")
        time.sleep(1.0)  # MAVProxy retries a set until the echo matches; it prints a failure
        mp.send("param show BAT_N_CELLS")
        got = mp.wait_for(r"(?:^|> )BAT_N_CELLS\s+(\S+)$", 10, start)
        assert float(got.group(1)) == 3
        assert not any("invalid returned value" in ln for ln in mp.lines[start:]), mp.lines
    finally:
        mp.close()
