"""The launcher (gcs/experiments/launch.py) and the hover experiment as separate OS processes:
`gcs sim` (MAVLink 2 over UDP or MikroKopter + PX4Flow over ptys, rendered sim:// cameras) and
one `gcs onboard run` per MAV with the real detector; ground truth from the simulator's truth
log.  Asserts the Table 2 bounds on the 1-MAV case, the run directory, the logs, and that no
process is left behind (on completion and on Ctrl-C)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gcs.experiments.hover import case_setup, default_vehicle, run_case_processes
from gcs.experiments.launch import Launch, LaunchSpec, VehicleLaunch, live_group_members

# no cache warm-up process (saves seconds); generous readiness in case numba recompiles
FAST = {"warm_cache": False, "ready_timeout_s": 180.0}
SHARP = "sharp"
"""These tests check the launcher and the process pipeline against Table 2's bounds, not the
camera model (docs/BENCHMARKS.md, "Camera model"): the sharp camera's frames cost a third less
to render, so a loaded machine skips fewer of them in these short flights."""


def _gone(pid: int) -> bool:
    """No live process left in the child's process group (its session)."""
    return not live_group_members(pid)


def _check_run(man: dict, rows: list[dict], board: str) -> None:
    assert man["status"] == "completed", man["error"]
    run = Path(man["run_dir"])
    for p in ("run.json", "scenario.toml", "sim/truth.csv", "sim/endpoints.json"):
        assert (run / p).exists(), p
    pids = [man["sim"]["process"]["pid"]] + [v["process"]["pid"] for v in man["vehicles"]]
    assert all(_gone(pid) for pid in pids), "a launched process is still running"
    (row,) = rows
    assert row["case"] == "1-mav" and row["mav"] == 3 and row["role"] == "leader"
    assert row["samples"] >= 150  # 6 s at 30 Hz
    assert not row["crashed"] and row["final_mode"] == "track"
    assert row["vision_used"] > 200  # the real detector on rendered frames
    assert row["mean_error_m"] <= 0.131 and row["std_m"] <= 0.069  # Table 2, 1-MAV
    v = man["vehicles"][0]
    assert Path(v["csv"]).parent == run / "mav3" and Path(v["tlog"]).exists()
    from pymavlink import mavutil

    t = mavutil.mavlink_connection(v["tlog"])
    types = set()
    while (m := t.recv_match()) is not None:
        types.add(m.get_type())
    # what the onboard sent, and the board's telemetry as received (MAVLink autopilot) or the
    # PX4Flow's frames (MikroKopter: the board itself speaks its own protocol)
    got = (
        {"ATTITUDE", "DISTANCE_SENSOR", "OPTICAL_FLOW"} if board == "mavlink" else {"OPTICAL_FLOW"}
    )
    assert {"HEARTBEAT", "LANDING_TARGET", "LOCAL_POSITION_NED"} | got <= types


@pytest.mark.timeout(240)  # ~20 s; more if numba recompiles after a kernel edit
def test_hover_1mav_processes_mavlink(tmp_path):
    rows, _traces, man = run_case_processes(
        "1-mav",
        board="mavlink",
        duration_s=13.0,
        window_s=6.0,
        run_dir=tmp_path / "run",
        camera_model=SHARP,
        **FAST,
    )
    _check_run(man, rows, "mavlink")
    assert man["spec"]["board"] == "mavlink" and rows[0]["mode"] == "processes (mavlink)"


@pytest.mark.timeout(240)  # ~20 s; more if numba recompiles after a kernel edit
def test_hover_1mav_processes_mikrokopter(tmp_path):
    rows, _traces, man = run_case_processes(
        "1-mav",
        board="mikrokopter",
        duration_s=13.0,
        window_s=6.0,
        run_dir=tmp_path / "run",
        camera_model=SHARP,
        **FAST,
    )
    _check_run(man, rows, "mikrokopter")
    eps = {e["kind"] for e in man["sim"]["endpoints"]}
    assert {"flightctrl", "px4flow", "camera"} <= eps


@pytest.mark.timeout(240)
def test_ctrl_c_stops_every_process(tmp_path):
    vs, static, _ = case_setup("1-mav", default_vehicle())
    spec = LaunchSpec(
        name="intr",
        vehicles=[VehicleLaunch(v.cfg, v.initial_position_m, target=v.target) for v in vs],
        world={"static_patterns": static},
        duration_s=None,  # runs until stopped
        **FAST,
    )
    with pytest.raises(KeyboardInterrupt), Launch(spec, run_dir=tmp_path / "run") as run:
        assert run.sim_time() is not None and run.alive_pids()
        raise KeyboardInterrupt
    assert run.alive_pids() == []
    man = json.loads((tmp_path / "run" / "run.json").read_text())
    assert man["status"] == "interrupted"
    # the onboard stopped on SIGTERM like on Ctrl-C: its summary was still written
    summ = json.loads((tmp_path / "run" / "mav3" / "summary.json").read_text())
    assert summ["sysid"] == 3 and summ["frames"] > 0


def _gcs(*args, cwd):
    import subprocess
    import sys

    return subprocess.run(
        [sys.executable, "-m", "gcs.cli.main", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=cwd,
    )


@pytest.mark.timeout(150)
def test_experiment_hover_cli_json_keys_and_mode(tmp_path):
    r = _gcs(
        "experiment", "hover", "--inprocess", "--case", "1-mav", "--duration", "8",
        "--window", "3", "--out", str(tmp_path / "out"), "--json", cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-800:]
    (row,) = json.loads(r.stdout)
    assert list(row) == [
        "case", "mav", "role", "mean_error_m", "std_m", "paper_mean_error_m", "paper_std_m",
    ]  # fmt: skip
    assert row["case"] == "1-mav" and row["paper_mean_error_m"] == 0.131
    assert "mode in-process" in r.stderr
    out = tmp_path / "out"
    assert (out / "table2.csv").exists() and (out / "1-mav_deviation.png").exists()
    assert (out / "1-mav_traces.csv").read_text().startswith("time_s,mav,role")
    bad = _gcs("experiment", "hover", "--case", "2-mav", cwd=tmp_path)
    assert bad.returncode == 2 and "--case 2-mav" in bad.stderr
    assert "Traceback" not in bad.stderr


@pytest.mark.slow  # ~20-40 s (CLI start + cache warm-up); the library-level test above is fast
@pytest.mark.timeout(240)
def test_ctrl_c_on_gcs_experiment_hover_leaves_no_process(tmp_path):
    """SIGINT to the CLI (what Ctrl-C sends): exit 130, run.json says interrupted, every
    launched process group is empty."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "out"
    p = subprocess.Popen(
        [sys.executable, "-m", "gcs.cli.main", "experiment", "hover", "--case", "1-mav",
         "--duration", "60", "--out", str(out)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=tmp_path,
    )  # fmt: skip
    manifest = out / "1-mav" / "run.json"
    try:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            if manifest.exists() and json.loads(manifest.read_text())["status"] == "running":
                break
            assert p.poll() is None, p.stderr.read().decode()[-800:]
            time.sleep(0.2)
        else:
            pytest.fail("the run did not start")
        p.send_signal(signal.SIGINT)
        assert p.wait(timeout=30) == 130
    finally:
        if p.poll() is None:
            p.kill()
    man = json.loads(manifest.read_text())
    assert man["status"] == "interrupted"
    pids = [man["sim"]["process"]["pid"]] + [v["process"]["pid"] for v in man["vehicles"]]
    assert pids and all(_gone(pid) for pid in pids)


LAUNCHER_SCRIPT = """
import sys, time
from pathlib import Path
from gcs.experiments.hover import case_setup, default_vehicle
from gcs.experiments.launch import Launch, LaunchSpec, VehicleLaunch
vs, static, _ = case_setup("1-mav", default_vehicle())
spec = LaunchSpec(name="pd", world={"static_patterns": static}, warm_cache=False,
                  vehicles=[VehicleLaunch(v.cfg, v.initial_position_m, onboard=False) for v in vs])
run = Launch(spec, run_dir=Path(sys.argv[1]))
run.__enter__()
print(run.sim.pid, flush=True)
time.sleep(120)
"""


@pytest.mark.timeout(120)
def test_children_die_with_a_killed_launcher(tmp_path):
    """SIGKILL of the launcher itself (no cleanup code runs): the simulator it started exits
    (parent-death signal); a sim-only launch (no onboard process) keeps this fast."""
    import signal
    import subprocess
    import sys
    import time

    p = subprocess.Popen(
        [sys.executable, "-c", LAUNCHER_SCRIPT, str(tmp_path / "run")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        line = p.stdout.readline()
        assert line.strip().isdigit(), p.stderr.read()[-800:]
        sim_pid = int(line)
        assert live_group_members(sim_pid)  # the simulator runs in its own process group
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
        deadline = time.monotonic() + 15
        while live_group_members(sim_pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not live_group_members(sim_pid)
    finally:
        if p.poll() is None:
            p.kill()
