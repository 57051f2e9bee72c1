"""The ground CLI against the project simulator (`gcs sim`) in its own process: discovery,
parameters in the simulator's encoding, commands to all vehicles, Ctrl-C; and the default PX4
SITL ports (14550) inside a private network namespace."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcs.experiments.launch import free_port

pytestmark = pytest.mark.timeout(120)
ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1", "TERM": "dumb"}


def gcs(*args: str, timeout: float = 40):
    p = subprocess.run(
        [sys.executable, "-m", "gcs.cli.main", *args], capture_output=True, text=True,
        timeout=timeout, cwd=ROOT, env=ENV, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert "Traceback" not in p.stderr, p.stderr
    return p


@pytest.fixture
def sim(tmp_path):
    port = free_port()
    env = {**ENV, "GCS_KEYS_DIR": str(tmp_path / "keys")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli.main", "sim", "--vehicles", "2", "--duration", "40",
         "--bind-port", "0", "--api-port", "0", "--gcs-port", str(port)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT, env=env,
    )  # fmt: skip
    try:
        yield port
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def test_against_simulator(sim, tmp_path, monkeypatch):
    c = ["-c", f"udpin:127.0.0.1:{sim}"]
    p = gcs("status", "--json", "--expect", "2", "--wait", "15", *c)
    assert p.returncode == 0, p.stderr
    rows = json.loads(p.stdout)["vehicles"]
    assert [r["sysid"] for r in rows] == [1, 2] and all(r["autopilot"] == 12 for r in rows)
    # integer parameters bytewise, as PX4 sends them to every peer
    p = gcs("params", "get", "SYS_AUTOSTART", "MAV_SYS_ID", "--all", "--json", "--wait", "2.5", *c)
    assert p.returncode == 0, p.stderr
    vals = json.loads(p.stdout)["vehicles"]
    assert vals["1"]["SYS_AUTOSTART"]["value"] == 4001
    assert [vals[s]["MAV_SYS_ID"]["value"] for s in ("1", "2")] == [1, 2]
    p = gcs("params", "set", "BAT_N_CELLS", "3", "--sysid", "2", "--persist", *c)
    assert p.returncode == 0, p.stderr
    for cmd in (["arm"], ["takeoff", "--alt", "1.0"]):
        p = gcs(*cmd, "--all", "--json", "--wait", "2.5", *c)
        assert p.returncode == 0, p.stderr
        assert all(r["ok"] for r in json.loads(p.stdout)["results"])
    time.sleep(3)
    p = gcs("status", "--json", "--expect", "2", "--wait", "5", *c)
    alts = [r["altitude_m"] for r in json.loads(p.stdout)["vehicles"]]
    assert all(a > 0.5 for a in alts), alts
    # a flying vehicle refuses a plain disarm: one error line with the reason, exit 1, no table
    p = gcs("disarm", "--sysid", "1", *c)
    assert p.returncode == 1 and "refused: DENIED" in p.stderr and not p.stdout
    p = gcs("land", "--all", "--wait", "2.5", *c)
    assert p.returncode == 0, p.stderr


def test_ctrl_c_leaves_nothing(sim):
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli.main", "status", "--watch", "-c",
         f"udpin:127.0.0.1:{sim}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=ENV,
    )  # fmt: skip
    # stdout is a pipe: a line per vehicle a second; interrupt once the first one is there
    import select

    seen = ""
    end = time.monotonic() + 60
    while time.monotonic() < end and "sysid=" not in seen and proc.poll() is None:
        if select.select([proc.stdout], [], [], 0.5)[0]:
            seen += proc.stdout.readline()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=10)
    assert proc.returncode in (0, 130), err
    assert "Traceback" not in err
    assert "sysid=1 mode=" in seen + out


@pytest.mark.netns
def test_default_ports_in_network_namespace():
    if not shutil.which("unshare"):
        pytest.skip("unshare not available")
    probe = subprocess.run(["unshare", "-n", "-r", "true"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip(f"network namespaces not allowed here: {probe.stderr.decode().strip()}")
    py = sys.executable
    script = f"""
set -e
ip link set lo up
{py} -m gcs.cli.main sim --vehicles 2 --duration 30 >/dev/null 2>&1 &
SIM=$!
trap 'kill -INT $SIM 2>/dev/null; wait $SIM 2>/dev/null' EXIT
{py} -m gcs.cli.main status --json --expect 2 --wait 15
{py} -m gcs.cli.main arm --all --json --wait 1.5
"""
    p = subprocess.run(
        ["unshare", "-n", "-r", "sh", "-c", script], capture_output=True, text=True,
        timeout=90, cwd=ROOT, env={**ENV, "GCS_KEYS_DIR": "/nonexistent-gcs-keys"},
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    status, arm = (json.loads(x) for x in p.stdout.strip().splitlines()[-2:])
    assert [r["sysid"] for r in status["vehicles"]] == [1, 2]
    assert all(r["ok"] for r in arm["results"]) and arm["spread_ms"] < 100
