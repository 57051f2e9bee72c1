"""`gcs logs list|show|export` on run folders in the launcher's layout: runs counted once
(not per vehicle folder), scenario and report found, and the CSV / MCAP exports read back
with the csv module and the mcap package's own reader."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest
from helpers import run_cli_inprocess

from gcs.onboard.logs import ExperimentLog

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = """
name = "pair"
duration_s = 10.0
[[vehicles]]
config = "{cfg}"
sysid = 1
name = "leader"
initial_position_m = [2.5, 0.0, 0.0]
[[vehicles]]
config = "{cfg}"
sysid = 2
name = "follower"
initial_position_m = [0.0, 0.0, 0.0]
"""
T = [0.5 + 0.1 * k for k in range(20)]


def _run(d: Path, report: bool = True) -> Path:
    """A run as `gcs demo` / `gcs mission run` lay it out: run.json, scenario, one folder
    per vehicle with its CSV and .tlog, the simulator's folder, the report."""
    d.mkdir(parents=True)
    (d / "run.json").write_text(json.dumps({"name": "pair", "vehicles": []}))
    (d / "scenario.toml").write_text(SCENARIO.format(cfg=ROOT / "hil_configs/vehicles/mk1.toml"))
    (d / "sim").mkdir()
    for k, name in enumerate(("leader", "follower")):
        log = ExperimentLog(d / name / f"{name}-20250101-120000.csv")
        for t in T:
            log.write({"t_s": t, "mode": "track", "pos_n_o_m": k + t, "pos_e_o_m": 0.0,
                       "pos_d_o_m": -1.5, "tel_yaw_rad": math.pi / 2,
                       "truth_n_m": k + t, "truth_e_m": 0.1, "truth_d_m": -1.5,
                       "truth_yaw_rad": 0.0})  # fmt: skip
        log.close()
        (d / name / f"{name}-20250101-120000.tlog").write_bytes(b"")
    if report:
        (d / "report.md").write_text("# run\n")
    return d


def test_list_counts_runs_and_reads_scenario_and_report(tmp_path, monkeypatch):
    runs = tmp_path / "runs"
    _run(runs / "20250101-120000-demo")
    _run(runs / "20250101-130000-demo", report=False)
    monkeypatch.chdir(tmp_path)  # the default folder is ./runs
    p = run_cli_inprocess("logs", "list", "--json")
    assert p.returncode == 0, p.stderr
    rows = {r["run"]: r for r in json.loads(p.stdout)["runs"]}
    assert set(rows) == {"20250101-120000-demo", "20250101-130000-demo"}
    first = rows["20250101-120000-demo"]
    assert sorted(first["vehicles"]) == ["follower", "leader"] and first["tlogs"] == 2
    assert first["scenario"] == "pair" and first["report"] is True
    assert rows["20250101-130000-demo"]["report"] is False
    p = run_cli_inprocess("logs", "list")
    assert p.returncode == 0 and "2 run(s) under runs" in p.stdout
    assert max(map(len, p.stdout.splitlines())) <= 80  # not a terminal: 80 columns


def test_runs_folder_from_environment_and_empty_and_missing(tmp_path, monkeypatch):
    other = tmp_path / "elsewhere"
    _run(other / "r1")
    monkeypatch.setenv("GCS_RUNS", str(other))
    p = run_cli_inprocess("logs", "list", "--json")
    assert [r["run"] for r in json.loads(p.stdout)["runs"]] == ["r1"]
    (tmp_path / "empty").mkdir()
    p = run_cli_inprocess("logs", "list", str(tmp_path / "empty"))
    assert p.returncode == 0 and p.stdout.startswith("no runs under")
    p = run_cli_inprocess("logs", "list", str(tmp_path / "nope"))
    assert p.returncode == 2 and p.stderr.startswith("error: ") and "no such folder" in p.stderr
    p = run_cli_inprocess("logs", "show", "nope")
    assert p.returncode == 2 and "no such run" in p.stderr


def test_show_names_logs_and_latest(tmp_path):
    runs = tmp_path / "runs"
    d = _run(runs / "r1")
    p = run_cli_inprocess("logs", "show", "latest", "--runs", str(runs), "--json")
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout)
    assert info["path"] == str(d) and info["logs"]["leader"]["rows"] == len(T)
    p = run_cli_inprocess("logs", "show", "r1", "--runs", str(runs))
    assert p.returncode == 0 and "pair" in p.stdout and "20 rows" in p.stdout


def test_export_csv(tmp_path):
    d = _run(tmp_path / "r1")
    p = run_cli_inprocess("logs", "export", str(d), "--format", "csv", "--json")
    assert p.returncode == 0, p.stderr
    files = {f["vehicle"]: Path(f["file"]) for f in json.loads(p.stdout)["files"]}
    assert set(files) == {"leader", "follower"}
    with files["follower"].open() as f:
        rows = list(csv.DictReader(f))
    assert next(iter(rows[0])) == "t_s" and len(rows) == len(T)
    assert float(rows[3]["t_s"]) == pytest.approx(T[3])
    assert float(rows[3]["pos_n_o_m"]) == pytest.approx(1 + T[3])
    assert rows[3]["det_id"] == ""  # unknown stays empty, not 'nan'


def test_export_mcap_reads_back(tmp_path):
    from mcap.reader import make_reader

    d = _run(tmp_path / "r1")
    out = tmp_path / "x"
    p = run_cli_inprocess("logs", "export", str(d), "--format", "mcap", "-o", str(out))
    assert p.returncode == 0, p.stderr
    with (out / "leader.mcap").open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.name for s in summary.schemas.values()}
        assert schemas == {"gcs.OnboardLog", "foxglove.PoseInFrame"}
        assert all(s.encoding == "jsonschema" for s in summary.schemas.values())
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == {"/leader/log", "/leader/estimate", "/leader/truth"}
        assert all(c.message_encoding == "json" for c in topics.values())
        msgs: dict[str, list] = {t: [] for t in topics}
        for _schema, channel, message in reader.iter_messages():
            msgs[channel.topic].append((message.log_time, json.loads(message.data)))
    assert all(len(v) == len(T) for v in msgs.values())
    times = [t for t, _ in msgs["/leader/estimate"]]
    assert times == [round(t * 1e9) for t in T]  # the log's own time axis, in ns
    t3, est = msgs["/leader/estimate"][3]
    assert est["timestamp"] == {"sec": t3 // 10**9, "nsec": t3 % 10**9}
    assert est["frame_id"] == "odom_enu"
    pos, q = est["pose"]["position"], est["pose"]["orientation"]
    assert (pos["x"], pos["y"], pos["z"]) == pytest.approx((0.0, T[3], 1.5))  # ENU from NED
    # yaw π/2 in NED (facing east; 6 digits in the CSV) is yaw 0 in ENU: the identity
    assert (q["x"], q["y"], q["z"], abs(q["w"])) == pytest.approx((0, 0, 0, 1), abs=1e-5)
    _t, truth = msgs["/leader/truth"][3]
    assert truth["frame_id"] == "world_enu" and truth["pose"]["position"]["x"] == 0.1
    _t, row = msgs["/leader/log"][3]
    assert row["mode"] == "track" and row["det_id"] is None and row["t_s"] == pytest.approx(T[3])


def test_export_bad_format(tmp_path):
    d = _run(tmp_path / "r1")
    p = run_cli_inprocess("logs", "export", str(d), "--format", "parquet")
    assert p.returncode == 2 and "--format parquet" in p.stderr
