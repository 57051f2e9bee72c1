"""`gcs plan …` end to end: real processes on the example scenarios (shortened)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import scenario_copy

ROOT = Path(__file__).resolve().parents[2]
SCEN = ROOT / "hil_configs" / "scenarios"
VEH = ROOT / "hil_configs" / "vehicles" / "mk1.toml"


def _gcs(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    return subprocess.run(
        [sys.executable, "-m", "gcs.cli.main", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        cwd=ROOT,
    )


def test_plan_fss_json_and_files(tmp_path):
    scen = scenario_copy("fss_paper.toml", tmp_path, iterations="8")
    r = _gcs("plan", "fss", str(scen), "--json", "--out", str(tmp_path / "out"))
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    for k in ("plan_s", "best_cost", "basic_best_cost", "constraint_violations", "collisions"):
        assert k in d
    assert d["constraint_violations"] == 0 and d["collisions"] == 0
    assert len(d["cost_per_iteration"]) == 8
    csv = (tmp_path / "out" / "fss_cost_progress.csv").read_text().splitlines()
    assert csv[0].startswith("iteration,") and len(csv) == 9
    assert (tmp_path / "out" / "fss_cost_progress.png").stat().st_size > 1000


def test_plan_coverage_json_plot_missions(tmp_path):
    scen = scenario_copy("coverage_paper.toml", tmp_path, iterations="6", particles="8")
    png, mis = tmp_path / "c.png", tmp_path / "m.json"
    r = _gcs("plan", "coverage", str(scen), "--json", "--plot", str(png), "--missions", str(mis))
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    for k in ("plan_s", "best_cost", "coverage_fraction", "constraint_violations", "collisions"):
        assert k in d
    assert d["constraint_violations"] == 0 and d["collisions"] == 0
    assert d["best_cost"] <= d["initial_cost"]
    assert png.stat().st_size > 1000
    m = json.loads(mis.read_text())
    assert m["frame"] == "local_ned" and len(m["vehicles"]) == 3
    assert all(len(v["waypoints"]) >= 1 for v in m["vehicles"])


def test_plan_formation_json(tmp_path):
    scen = scenario_copy("formation_line.toml", tmp_path, targets_m="[[3.0, 0.0, -1.0]]")
    r = _gcs("plan", "formation", str(scen), "--json", "--plot", str(tmp_path / "f.png"))
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    for k in (
        "trajectories",
        "initial_plan_ms",
        "step_ms_median",
        "obstacle_violations",
        "min_clearance_m",
        "visibility_fraction",
        "reached_target",
    ):
        assert k in d
    assert d["reached_target"] is True
    assert len(d["trajectories"]["members_m"]) == 3


def test_wrong_planner_is_a_clear_error(tmp_path):
    r = _gcs("plan", "coverage", str(SCEN / "fss_paper.toml"))
    assert r.returncode == 2
    assert "planner.name is 'fss'" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("bad", ["particles = 1", "cell_m = -0.1"])
def test_bad_params_name_the_field(tmp_path, bad):
    key = bad.split(" = ")[0]
    scen = scenario_copy("coverage_paper.toml", tmp_path, **{key: bad.split(" = ")[1]})
    r = _gcs("plan", "coverage", str(scen))
    assert r.returncode == 2
    assert f"params.{key}" in r.stderr and "Traceback" not in r.stderr
