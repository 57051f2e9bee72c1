"""`gcs logs list` and `gcs report RUN_DIR` on a run written with the onboard ExperimentLog."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from gcs.experiments.report import load_run, relative_distances, summarize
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
[[world.obstacles]]
kind = "cylinder"
center_m = [1.0, 3.0]
radius_m = 0.5
[[world.static_patterns]]
id = 0
position_m = [8.0, 0.0, -1.5]
"""


def _write_run(d: Path, with_scenario: bool = True) -> None:
    cfg = ROOT / "hil_configs" / "vehicles" / "mk1.toml"  # pattern id 1, camera 0.12 m ahead
    if with_scenario:
        (d / "scenario.toml").write_text(SCENARIO.format(cfg=cfg))
    rng = np.random.default_rng(0)
    t = np.arange(0, 10, 0.05)
    lead = ExperimentLog(d / "leader-20250101-120000.csv")
    fol = ExperimentLog(d / "follower-20250101-120000.csv")
    for ti in t:
        ln, fn = 2.5 + 0.5 * math.sin(ti), 0.1 * math.sin(2 * ti)
        lead.write(
            {
                "t_s": ti,
                "mode": "track",
                "n_det": 0,
                "err_x_i_m": 0.01,
                "truth_n_m": ln,
                "truth_e_m": 0.0,
                "truth_d_m": -1.5,
                "truth_yaw_rad": 0.0,
            }
        )
        # the follower's camera (0.12 m ahead of its origin, 0.02 m below) sees the leader's
        # pattern (on its 0.25 m mast): true camera-to-pattern distance, plus 2 cm noise
        dn, dd = ln - (fn + 0.12), -0.27
        dist = math.hypot(dn, dd) + rng.normal(0, 0.02)
        fol.write({"t_s": ti, "mode": "track", "n_det": 1, "det_id": 1,
                   "det_x_cam_m": 0.0, "det_y_cam_m": 0.0, "det_z_cam_m": dist,
                   "err_x_i_m": 0.2 * math.cos(ti), "err_y_i_m": 0.0, "err_z_i_m": 0.0,
                   "truth_n_m": fn, "truth_e_m": 0.0, "truth_d_m": -1.5,
                   "truth_yaw_rad": 0.0})  # fmt: skip
    lead.close()
    fol.close()
    (d / "leader-20250101-120000.tlog").write_bytes(b"")


def test_report_with_scenario(tmp_path, gcs_cli):
    run_dir = tmp_path / "runs" / "r1"
    run_dir.mkdir(parents=True)
    _write_run(run_dir)
    run = load_run(run_dir)
    assert [v.name for v in run.vehicles] == ["follower", "leader"]
    follower = run.vehicles[0]
    d = relative_distances(run, follower)
    ok = np.isfinite(d["truth"])
    assert ok.all()
    # camera vs truth differ only by the 2 cm noise (mount offsets accounted for)
    assert np.sqrt(np.mean((d["camera"] - d["truth"]) ** 2)) == pytest.approx(0.02, abs=0.006)
    rows = {r["vehicle"]: r for r in summarize(run)}
    assert rows["follower"]["detection_rate"] == 1.0
    assert rows["follower"]["err_max_m"] == pytest.approx(0.2, abs=1e-3)
    r = gcs_cli("report", run_dir, "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["figures"] == ["trajectories.png", "distances.png", "errors.png"]
    for f in doc["figures"]:
        data = (run_dir / f).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    md = (run_dir / "report.md").read_text()
    assert "![Top view of the trajectories](trajectories.png)" in md
    assert "| follower | 200 |" in md and "Scenario: `pair`" in md
    r = gcs_cli("logs", "list", tmp_path / "runs", "--json")
    assert r.returncode == 0, r.stderr
    [row] = json.loads(r.stdout)["runs"]
    assert row["vehicles"] == ["follower", "leader"] and row["tlogs"] == 1 and row["report"]


def test_report_without_scenario_associates_by_distance(tmp_path):
    _write_run(tmp_path, with_scenario=False)
    run = load_run(tmp_path)
    d = relative_distances(run, run.vehicles[0])
    assert np.isfinite(d["truth"]).all()  # leader found by matching distances
    bias = float(np.mean(d["truth"] - d["camera"]))
    assert 0.05 < bias < 0.2  # mount offsets unknown without the scenario: a visible bias


def test_report_errors(tmp_path, gcs_cli):
    r = gcs_cli("report", tmp_path / "missing")
    assert r.returncode == 2 and "not a folder" in r.stderr and "Traceback" not in r.stderr
    (tmp_path / "x.csv").write_text("a,b\n1,2\n")
    r = gcs_cli("report", tmp_path)
    assert r.returncode == 2 and "no onboard experiment logs" in r.stderr
    r = gcs_cli("logs", "list", tmp_path / "nope")
    assert r.returncode == 2 and "no such folder" in r.stderr


# --- the report on the launcher's layout: simulator truth, camera time stamps, mission time

PROC_SCENARIO = """
name = "line"
[[vehicles]]
config = "{cfg}"
sysid = 1
name = "leader"
target = "path:0,0,-1.5;3,0,-1.5@0.5"
initial_position_m = [2.5, 0.0, 0.0]
[[vehicles]]
config = "{cfg}"
sysid = 2
name = "follower"
target = "pattern:1@2.5,0,-0.25;moving"
initial_position_m = [0.0, 0.0, 0.0]
"""
TAKEOFF_SIM_S = 101.0
LATENCY_S = 0.15
"""Frame capture to control step: the detection is logged this much after its frame."""


def _leader_north(t_sim: float) -> float:
    return 2.5 + max(0.0, t_sim - 103.0) * 1.0  # 1 m/s north after take-off and climb


def _write_process_run(d: Path) -> None:
    """Two onboard logs on their own clock (sim time = onboard + 100 s), the simulator's truth
    log, a follower whose detections are logged LATENCY_S after their frames' capture."""
    cfg = ROOT / "hil_configs" / "vehicles" / "mk1.toml"
    (d / "scenario.toml").write_text(PROC_SCENARIO.format(cfg=cfg))
    (d / "sim").mkdir()
    lines = ["time_s,sysid,north_m,east_m,down_m,vn_m_s,ve_m_s,vd_m_s,roll_rad,pitch_rad,"
             "yaw_rad,armed,on_ground,crashed"]  # fmt: skip
    for ts in np.arange(100.0, 110.0, 0.01):
        air = ts >= TAKEOFF_SIM_S
        down = -1.5 if air else 0.0
        lines.append(
            f"{ts:.2f},1,{_leader_north(ts):.4f},0.1,{down},0,0,0,0,0,0,1,{int(not air)},0"
        )
        lines.append(f"{ts:.2f},2,0.0,-0.1,{down},0,0,0,0,0,0,1,{int(not air)},0")
    (d / "sim" / "truth.csv").write_text("\n".join(lines) + "\n")
    rng = np.random.default_rng(1)
    for name in ("leader", "follower"):
        log = ExperimentLog(d / name / f"{name}-20250101-120000.csv")
        for t in np.arange(0.0, 10.0, 1 / 30):
            t_frame = t - LATENCY_S
            row = {"t_s": t, "mode": "track", "n_det": 0, "err_x_i_m": 0.05,
                   "flow_dist_m": 1.5 if t + 100 >= TAKEOFF_SIM_S else 0.0}  # fmt: skip
            if t_frame >= 0:  # every step processes a frame
                row.update(det_t_s=t_frame, det_src_t_s=t_frame + 100.0)
            if name == "follower" and t_frame >= 0:
                # camera 0.12 m ahead, 0.02 m below; the leader's ring 0.25 m up
                ts = t_frame + 100.0
                dist = math.hypot(_leader_north(ts) - 0.12, 0.2, 0.27) + rng.normal(0, 0.005)
                row.update(n_det=1, det_id=1, det_x_cam_m=0.0, det_y_cam_m=0.0, det_z_cam_m=dist)
                if abs(t - 5.0) < 0.02:  # once, another vehicle's pattern far away
                    row.update(det_id=7, det_z_cam_m=7.5)
            log.write(row)
        log.close()


@pytest.fixture
def process_run(tmp_path):
    _write_process_run(tmp_path)
    return load_run(tmp_path)


def test_camera_vs_truth_at_the_frames_capture_time(process_run):
    run = process_run
    fol = next(v for v in run.vehicles if v.name == "follower")
    assert fol.offset_s == pytest.approx(100.0) and "camera" in fol.offset_source
    d = relative_distances(run, fol)
    ok = np.isfinite(d["truth"])
    assert ok.sum() > 200
    err = d["camera"][ok] - d["truth"][ok]
    # at the capture time: only the 5 mm noise (at the row time the leader moved 0.15 m)
    assert np.sqrt(np.mean(err**2)) < 0.01
    assert d["target"] == pytest.approx(math.hypot(2.5 - 0.12, 0.27), abs=1e-9)  # 2.395 m


def test_one_time_axis_from_take_off(process_run):
    from gcs.experiments.report import mission_time

    run = process_run
    assert run.t0_sim == pytest.approx(TAKEOFF_SIM_S)
    lead = next(v for v in run.vehicles if v.name == "leader")
    t = mission_time(run, lead)
    assert "camera" in lead.offset_source  # every frame's time stamp, detection or not
    assert t[0] == pytest.approx(-1.0) and t[-1] == pytest.approx(10.0 - 1.0 - 1 / 30, abs=1e-4)


def test_plots_take_their_scale_and_target_from_the_data(process_run):
    import matplotlib

    matplotlib.use("Agg")
    from gcs.experiments.report import fig_distances, fig_errors, fig_trajectories

    run = process_run
    fig = fig_trajectories(run)
    ax = fig.axes[0]
    east = ax.get_xlim()
    assert -0.5 < east[0] < -0.1 and 0.1 < east[1] < 0.5  # data within ±0.1 m: no ±8 m axis
    north = ax.get_ylim()
    assert -1.5 < north[0] < 0.0 and 9.5 < north[1] < 11.0  # follower at 0, leader to 9.5
    labels = [ln.get_label() for ln in ax.get_lines()]
    assert "leader target" in labels  # its path, put in the world at its start
    path = next(ln for ln in ax.get_lines() if ln.get_label() == "leader target")
    assert list(path.get_ydata()) == [2.5, 5.5]
    fol = next(v for v in run.vehicles if v.name == "follower")
    fig = fig_distances(run, [(fol, relative_distances(run, fol))])
    ax = fig.axes[0]
    by = {ln.get_label(): ln for ln in ax.get_lines()}
    tgt = next(ln for lab, ln in by.items() if lab.startswith("target distance"))
    assert list(tgt.get_ydata()) == pytest.approx([2.395, 2.395], abs=1e-3)
    assert np.isfinite(by["true distance"].get_ydata()).sum() > 200
    assert 7.5 not in list(by["camera distance"].get_ydata())  # only the followed pattern (ID 1)
    assert ax.get_xlabel() == "mission time [s]"
    fig = fig_errors(run)
    assert all(any(ln.get_label() == "target 0" for ln in a.get_lines()) for a in fig.axes)


def test_report_markdown_says_the_outcome_first_and_defines_its_measures(process_run):
    from gcs.experiments.report import GLOSSARY, write_report

    res = write_report(process_run)
    md = (process_run.path / "report.md").read_text().splitlines()
    assert md[0].startswith("# Run report")
    # no formation.json (no true errors) and the logs end in track
    assert md[2].startswith("**Not all vehicles landed**: follower ended in mode track")
    assert md[2] == res["verdict"]
    text = "\n".join(md)
    assert "t = simulated time − 101.00 s" in text
    assert "follower t = onboard time -1.00 s" in text
    for name, _ in GLOSSARY:
        assert text.count(f"- **{name}**:") == 1
    assert "| follower | 300 |" in text and "| 2.40 |" in text  # target distance column


def test_logs_follow_a_simulator_that_slips_behind_real_time():
    from gcs.experiments.report import Run, VehicleLog, log_offset

    t = np.arange(0.0, 20.0, 0.1)
    t_sim = 50.0 + 0.5 * t  # the simulator at half speed: the offset drifts by 10 s
    v = VehicleLog("v", Path("v.csv"), {"t_s": list(t), "det_t_s": list(t),
                                        "det_src_t_s": list(t_sim)})  # fmt: skip
    off, src = log_offset(Run(Path(".")), v)
    assert off == pytest.approx(50.0) and "camera" in src
    assert v.to_sim(np.array([10.0, 19.9, 25.0])) == pytest.approx(
        [55.0, 59.95, 65.05]
    )  # constant beyond the end


def test_verdict_from_the_true_errors(process_run):
    from gcs.experiments.report import verdict

    run = process_run
    rows = [{"vehicle": v.name, "final_mode": "landed"} for v in run.vehicles]
    form = [{"vehicle": "leader", "mean_error_m": 0.05, "crashed": False},
            {"vehicle": "follower", "mean_error_m": 0.44, "crashed": False}]  # fmt: skip
    (run.path / "formation.json").write_text(json.dumps(form))
    assert verdict(run, rows) == (
        "**Mission not accomplished**: follower missed its target (true error mean 0.44 m > 0.3 m)."
    )
    form[1]["mean_error_m"] = 0.1
    (run.path / "formation.json").write_text(json.dumps(form))
    assert verdict(run, rows).startswith("**Mission accomplished**: all 2 vehicles")
