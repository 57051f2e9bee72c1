"""`gcs demo --headless --signing` end to end: `gcs sim` + 3 `gcs onboard run` + the ground station as
separate processes over the real protocols; the followers hold their spacing on their cameras
(true error from the simulator's truth log), everything lands, every process is reaped, the
report is written with the camera distances on the truth time axis; every MAVLink link is
signed."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.experiments.launch import live_group_members

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    """One signed demo run shared by the module's tests: (run folder, the finished process)."""
    tmp = tmp_path_factory.mktemp("demo")
    out = tmp / "run"
    p = subprocess.run(
        [sys.executable, "-m", "gcs.cli.main", "demo", "--headless", "--duration", "14",
         "--every", "2", "--out", str(out), "--json", "--signing"],
        capture_output=True, text=True, timeout=170, cwd=ROOT,
        env={**os.environ, "GCS_KEYS_DIR": str(tmp / "keys"), "COLUMNS": "200"},
    )  # fmt: skip
    return out, p


@pytest.mark.timeout(180)
def test_demo_headless(demo_run):
    out, p = demo_run
    assert "Traceback" not in p.stderr, p.stderr[-3000:]
    assert p.returncode == 0, p.stderr[-3000:]
    doc = json.loads(p.stdout)
    assert not doc["problems"]
    # progress lines while flying, then the landing
    lines = [x for x in p.stderr.splitlines() if x.startswith("t=")]
    assert len(lines) >= 5 and any("follower1: track" in x for x in lines)
    # the report and the logs
    for f in ("report.md", "trajectories.png", "distances.png", "errors.png", "run.json"):
        assert (out / f).exists(), f
    assert len(list(out.glob("*/*.tlog"))) == 3 and (out / "sim" / "truth.csv").exists()
    report = (out / "report.md").read_text()
    assert report.splitlines()[2].startswith("**Mission accomplished**"), report[:500]
    assert "## Measures" in report and "Trajectories from truth" in report
    assert "(from the camera frames' simulated time stamps)" in report
    # followers kept their spacing on their cameras: true (Table 2) error within bounds
    form = {r["vehicle"]: r for r in doc["formation"]}
    for f in ("follower1", "follower2"):
        assert form[f]["samples"] > 100, form[f]
        assert form[f]["mean_error_m"] < 0.35 and form[f]["max_error_m"] < 0.8, form[f]
        assert not form[f]["crashed"]
    assert form["leader"]["max_error_m"] < 0.5  # flew its path
    rows = {r["vehicle"]: r for r in doc["vehicles"]}
    for f in ("follower1", "follower2"):
        assert rows[f]["detection_rate"] > 0.6  # the pattern ahead seen (landing included)
        # camera vs true distance at each frame's capture time (Fig. 19/21): cm, not dm
        assert rows[f]["dist_err_rms_m"] < 0.03
        assert rows[f]["dist_target_m"] == pytest.approx(2.395, abs=1e-3)
    assert {o["final_mode"] for o in doc["onboard"]} == {"landed"}
    # signed end to end: every link signed with the vehicle's key, nothing dropped at the ground
    assert doc["signing"]["rejected"] == {"leader": 0, "follower1": 0, "follower2": 0}
    keys = out / "keys"
    assert sorted(p.name for p in keys.iterdir()) == ["1.key", "2.key", "3.key"]
    assert stat.S_IMODE((keys / "1.key").stat().st_mode) == 0o600
    from pymavlink import mavutil

    from gcs.links.signing import Signer, is_signed

    for sysid, name in enumerate(("leader", "follower1", "follower2"), start=1):
        [tlog] = (out / name).glob("*.tlog")
        signer = Signer((keys / f"{sysid}.key").read_bytes(), clock=lambda: 0.0)
        log = mavutil.mavlink_connection(str(tlog))
        n = 0
        while (m := log.recv_match()) is not None and n < 200:
            assert is_signed(m), m
            if m.get_srcComponent() == 191:  # sent by the onboard: its key, growing stamps
                assert signer.verify(m)
            n += 1
        assert n == 200
    # every process of the run is gone
    man = json.loads((out / "run.json").read_text())
    pids = [man["sim"]["process"]["pid"]] + [v["process"]["pid"] for v in man["vehicles"]]
    assert all(not live_group_members(pid) for pid in pids)


@pytest.mark.timeout(240)
def test_demo_headless_on_the_mikrokopter_board(tmp_path):
    """The paper's hardware path: every vehicle on the simulated FlightCtrl + PX4Flow ptys."""
    out = tmp_path / "run"
    p = subprocess.run(
        [sys.executable, "-m", "gcs.cli.main", "demo", "--headless", "--board", "mikrokopter",
         "--duration", "8", "--every", "2", "--out", str(out), "--json"],
        capture_output=True, text=True, timeout=230, cwd=ROOT,
        env={**os.environ, "GCS_KEYS_DIR": str(tmp_path / "keys"), "COLUMNS": "200"},
    )  # fmt: skip
    assert "Traceback" not in p.stderr, p.stderr[-3000:]
    assert p.returncode == 0, p.stderr[-3000:]
    doc = json.loads(p.stdout)
    assert not doc["problems"] and {o["final_mode"] for o in doc["onboard"]} == {"landed"}
    man = json.loads((out / "run.json").read_text())
    assert man["spec"]["board"] == "mikrokopter"
    for v in man["vehicles"]:  # each onboard opened its FlightCtrl pty
        cfg = (out / v["name"] / "vehicle.toml").read_text()
        assert 'protocol = "mikrokopter"' in cfg and "/dev/pts/" in cfg, cfg
    rows = {r["vehicle"]: r for r in doc["vehicles"]}
    assert all(rows[f]["detection_rate"] > 0.5 for f in ("follower1", "follower2"))
    assert (out / "report.md").read_text().splitlines()[2].startswith("**")


def _frame_count(tlog: Path) -> int:
    """Frames in a .tlog, walked by their MAVLink 2 headers (8-byte time stamp, 0xFD, length,
    incompat flags: 12 + length bytes, 13 more if signed) — independent of pymavlink."""
    data, i, n = tlog.read_bytes(), 0, 0
    while i < len(data):
        i += 8
        assert data[i] == 0xFD, f"{tlog}: no frame at byte {i}"
        i += 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
        n += 1
    assert i == len(data)
    return n


def _tool(name: str, *args: str) -> str:
    exe = Path(sys.executable).parent / name  # the scripts pymavlink installs beside python
    if not exe.exists():
        pytest.skip(f"{name} not installed with pymavlink")
    p = subprocess.run([sys.executable, str(exe), *args], capture_output=True, text=True,
                       timeout=120)  # fmt: skip
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr[-2000:]
    return p.stdout


@pytest.mark.timeout(180)
def test_tlogs_read_by_pymavlink_tools(demo_run):
    """The onboard tlogs of the run, judged by pymavlink's own tools: mavloss.py finds no loss
    on a loss-free run (real sequence numbers: each frame logged as its encoder sent it),
    mavlogdump.py reads every frame and finds the vehicle telemetry (ATTITUDE, OPTICAL_FLOW,
    DISTANCE_SENSOR from the autopilot) beside what the onboard sent, mavflighttime.py and
    mavsummarize.py run on them."""
    out, p = demo_run
    assert p.returncode == 0, p.stderr[-3000:]
    tlogs = sorted(out.glob("*/*.tlog"))
    assert len(tlogs) == 3
    for tlog in tlogs:
        n = _frame_count(tlog)
        assert n > 500
        loss = _tool("mavloss.py", str(tlog))
        assert f"Total: {n} packets, 0 lost 0.0%" in loss, loss
        sources = {tuple(int(x) for x in ln.split()[:2]) for ln in loss.splitlines()
                   if ln.strip()[:1].isdigit()}  # fmt: skip
        sysid = int(tlog.parent.name != "leader") + int(tlog.parent.name == "follower2") + 1
        assert sources == {(sysid, 191), (sysid, 1), (255, 190)}, loss
        dump = _tool("mavlogdump.py", str(tlog)).splitlines()
        assert len(dump) == n
        types = {ln.split(": ", 1)[1].split(" ", 1)[0] for ln in dump}
        assert {
            "ATTITUDE",
            "OPTICAL_FLOW",
            "DISTANCE_SENSOR",
            "SYS_STATUS",
            "HEARTBEAT",
            "LANDING_TARGET",
            "LOCAL_POSITION_NED",
            "NAMED_VALUE_FLOAT",
        } <= types, types
        assert "Total time in air" in _tool("mavflighttime.py", str(tlog))
        summary = _tool("mavsummarize.py", str(tlog))
        assert "Num Flights" in summary and "Total time (mm:ss)" in summary


@pytest.mark.timeout(180)
def test_board_link_logs_read_by_pymavlink_tools(demo_run):
    """Each onboard's autopilot link has its own log (`.board.mavlink`, outside the `*.tlog`
    glob): mavloss.py finds no loss on it (the onboard's frames numbered by that link's one
    encoder, the autopilot's by its own), mavlogdump.py reads every frame, among them the
    SET_ATTITUDE_TARGET and COMMAND_LONG the onboard sent and the ATTITUDE it received."""
    out, p = demo_run
    assert p.returncode == 0, p.stderr[-3000:]
    logs = sorted(out.glob("*/*.board.mavlink"))
    assert [x.parent.name for x in logs] == ["follower1", "follower2", "leader"]
    for log in logs:
        n = _frame_count(log)
        assert n > 200
        loss = _tool("mavloss.py", str(log))
        assert f"Total: {n} packets, 0 lost 0.0%" in loss, loss
        sources = {tuple(int(x) for x in ln.split()[:2]) for ln in loss.splitlines()
                   if ln.strip()[:1].isdigit()}  # fmt: skip
        sysid = int(log.parent.name != "leader") + int(log.parent.name == "follower2") + 1
        assert sources == {(sysid, 191), (sysid, 1)}, loss
        dump = _tool("mavlogdump.py", str(log)).splitlines()
        assert len(dump) == n
        types = {ln.split(": ", 1)[1].split(" ", 1)[0] for ln in dump}
        assert {"SET_ATTITUDE_TARGET", "COMMAND_LONG", "HEARTBEAT", "ATTITUDE"} <= types, types
        sent = [ln for ln in dump if "SET_ATTITUDE_TARGET" in ln]
        assert len(sent) > n // 10 and all(f"target_system : {sysid}" in ln for ln in sent)
