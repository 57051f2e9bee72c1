"""`gcs mission run …` end to end: `gcs sim` + one `gcs onboard run` per vehicle + the ground
station in the test process (real sockets, processes, rendered cameras, the real detector);
short missions, all figures measured on the simulator's truth."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import scenario_copy

from gcs.experiments.launch import read_truth
from gcs.fields import SignalField

ROOT = Path(__file__).resolve().parents[2]
SCEN = ROOT / "hil_configs" / "scenarios"
VEH = ROOT / "hil_configs" / "vehicles" / "mk1.toml"


def _run(*args: str, timeout: float = 170, fps: float = 15, speed: float = 1) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    p = subprocess.run(
        [sys.executable, "-m", "gcs.cli.main", "mission", "run", *args, "--json", "--no-report",
         "--camera-fps", f"{fps:g}", "--speed", f"{speed:g}"],
        capture_output=True, text=True, timeout=timeout, env=env, cwd=ROOT,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout)


@pytest.mark.timeout(200)
def test_formation_flight_reaches_the_target_without_violations(tmp_path):
    # the line of three (1.2 m spacing, side cameras) 3 m north: a follow tree through the
    # cameras, the odometry leader, the MPC at 10 Hz from the reported states
    scen = scenario_copy("formation_passage.toml", tmp_path, targets_m="[[3.0, 0.0, -1.0]]")
    d = _run("formation", str(scen), "--runs", str(tmp_path / "runs"))
    assert d["reached_target"] and d["end_error_m"] <= 0.5
    assert d["obstacle_violations"] == 0 and d["collisions"] == 0 and d["crashed"] == []
    assert d["landed"] == []  # no follower lost its neighbour and landed
    assert d["min_distance_m"] >= 0.6
    assert d["visibility_fraction"] >= 0.98
    assert d["mpc_steps"] >= 30  # 3 m at ~0.6 m/s, 10 Hz
    run_dir = Path(d["run_dir"])
    assert (run_dir / "mpc.csv").stat().st_size > 1000
    assert json.loads((run_dir / "flight.json").read_text())["reached_target"]
    assert len(list(run_dir.glob("mav*/*.tlog"))) == 3


@pytest.mark.timeout(200)
def test_formation_line_turns_through_180_deg_and_keeps_its_neighbours(tmp_path):
    # the line with side cameras out 2.5 m (to the first target 2.5 m north, 1.5 m west, clear of
    # the no-fly zones: the offline plan keeps 100 % visibility; via (2.5, 0) the shape contracts
    # at the cylinder and the plan itself sees 48 %) and back: the formation turns through 180 deg
    # with the followers holding their neighbours' patterns.  It guards two ways to lose them in
    # the turns: a neighbour-velocity filter fed with frame-time stamps (the followers land;
    # docs/ONBOARD.md, "Following a moving neighbour"), and the neighbour-velocity feed-forward
    # on top of the ground's lag lead (the followers fly ~0.7 m ahead, lose their patterns and
    # collide; docs/PLANNERS.md, the formation flight).
    scen = scenario_copy(
        "formation_line.toml", tmp_path, targets_m="[[2.5, -1.5, -1.0], [0.0, 0.0, -1.0]]"
    )
    d = _run("formation", str(scen), "--runs", str(tmp_path / "runs"))
    assert d["landed"] == [] and d["crashed"] == [] and d["collisions"] == 0
    assert d["reached_target"] and d["end_error_m"] <= 0.5
    assert d["inner_zone_violations"] == 0 and d["hard_range_violations"] == 0
    assert d["visibility_fraction"] >= 0.98


@pytest.mark.timeout(200)
def test_fss_flight_keeps_the_hard_limits_and_writes_fig26(tmp_path):
    # the vehicles hover on odometry (no camera in the loop): 2x real time, 5 fps cameras
    scen = scenario_copy("fss_paper.toml", tmp_path)
    d = _run("fss", str(scen), "--iterations", "2", "--runs", str(tmp_path / "runs"), fps=5,
             speed=2)  # fmt: skip
    assert d["iterations"] == 2 and len(d["cost_per_iteration"]) == 2
    assert d["inner_zone_violations"] == 0 and d["hard_range_violations"] == 0
    assert d["constraint_violations"] == 0 and d["collisions"] == 0 and d["crashed"] == []
    assert d["min_distance_m"] >= 0.6 and d["max_distance_m"] <= 2.8
    # neighbours kept in camera view over the iterations (take-off and the move onto the start
    # excluded), on the truth: 100 % in these short flights, ~98 % over 40 iterations; with no
    # cameras for the planner and the centroid yaw held through the moves, 14 % over 6 iterations
    assert d["visibility_fraction"] >= 0.9, d["visibility_lost"]
    assert d["visibility_at_measurements"] >= 0.8 and d["visibility_moves"] >= 0.85
    run_dir = Path(d["run_dir"])
    rows = (run_dir / "fss_cost_progress.csv").read_text().splitlines()
    assert rows[0].startswith("iteration,tangible_min_cost") and len(rows) >= 3
    assert (run_dir / "fss_cost_progress.png").stat().st_size > 1000
    assert d["best_cost"] > 0 and d["basic_best_cost_same_iterations"] > 0
    # the cost came from the simulator's field sensors over MAVLink (NAMED_VALUE_FLOAT FIELD):
    # every measurement is eq. (13) at the vehicle's TRUE position at its measurement time
    # (1 % noise), not at the reported odometry position
    assert d["field_source"] == "sensor" and min(d["field_samples"].values()) > 20
    truth = read_truth(run_dir / "sim" / "truth.csv")
    field = SignalField.from_positions(
        [(0.0, 0.0, -0.5), (6.0, 0.5, -2.5), (0.5, 6.0, -1.5), (6.5, 6.5, -3.5)]
    )
    with (run_dir / "fss_measurements.csv").open() as f:
        meas = list(csv.DictReader(f))
    assert len(meas) == 1 + 2 * 2  # the start, then two flights per iteration
    for row in meas:
        for s in (1, 2, 3):
            t = float(row[f"measured_at_{s}_s"])
            assert t >= float(row["sim_time_s"]) - 0.011  # measured after the move ended
            tr = truth[s]
            # the truth log is 100 Hz: the field over the neighbouring rows (steep near a
            # transmitter) bounds the true value; 1 % noise -> within 5 % (5 sigma)
            near = [tr["pos"][np.abs(tr["t"] - t) <= 0.011 + 1e-9]]
            true = field.true_value(np.concatenate(near))
            got = float(row[f"cost_{s}"])
            assert 0.95 * true.min() <= got <= 1.05 * true.max(), (s, t, got, true)
    # visual anchor: the neighbours' patterns seen by the cameras reached the ground and
    # corrected the odometry; each observation (seen vehicle's body origin relative to the
    # observer's, NED) agrees with the truth at its time (ground clock mapped to the sim's by
    # the anchor steps' pairs of clocks)
    assert d["visual_anchor"] and d["anchor_steps"] >= 2 and sum(d["vision_samples"].values()) > 0
    with (run_dir / "fss_anchor.csv").open() as f:
        anc = list(csv.DictReader(f))
    with (run_dir / "fss_vision.csv").open() as f:
        vis = list(csv.DictReader(f))
    g = np.array([float(r["ground_time_s"]) for r in anc])
    off = float(np.median([float(r["sim_time_s"]) - 2.0 * t for r, t in zip(anc, g, strict=True)]))
    errs = []
    for r in vis:
        t = 2.0 * float(r["ground_time_s"]) + off  # speed 2: sim s per ground s
        i, j = int(r["observer"]) + 1, int(r["seen"]) + 1
        pi, pj = (np.array([np.interp(t, truth[k]["t"], truth[k]["pos"][:, a]) for a in range(3)])
                  for k in (i, j))  # fmt: skip
        rel = np.array([float(r["rel_n_m"]), float(r["rel_e_m"]), float(r["rel_d_m"])])
        errs.append(np.linalg.norm((rel - (pj - pi))[:2]))
    assert len(errs) > 10 and float(np.median(errs)) < 0.1, np.percentile(errs, [50, 90])


@pytest.mark.timeout(200)
def test_coverage_flight_uploads_and_flies_the_missions(tmp_path):
    # the companions fly streamed odometry set-points (no camera in the loop): 5 fps cameras;
    # real time (at 2x one run of three broke a hard constraint for 0.35 s: not kept up)
    scen = scenario_copy("coverage_paper.toml", tmp_path, iterations="4", particles="6")
    d = _run("coverage", str(scen), "--runs", str(tmp_path / "runs"), fps=5)
    assert d["uploaded"] == {"1": "ok", "2": "ok", "3": "ok"}
    assert d["constraint_violations"] == 0 and d["collisions"] == 0 and d["crashed"] == []
    assert d["final_error_m"] <= 0.4  # odometry drift of the position-holding companions
    assert 0.0 < d["coverage_fraction"] <= 1.0 and d["plan_s"] > 0
    missions = json.loads((Path(d["run_dir"]) / "missions.json").read_text())
    assert len(missions["vehicles"]) == 3
