"""`gcs experiment sysid` and `gcs sysid` on the real onboard process's logs: one excitation
flight (`gcs sim` + `gcs onboard run` over MAVLink/UDP, rendered camera), identified from the
onboard's own measurements — the CSV's truth columns stay empty in separate processes."""

from __future__ import annotations

import csv
import json

import pytest

from gcs.experiments.hover import default_vehicle
from gcs.experiments.sysid import TOLERANCE, run_sysid_flight


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("sysid") / "run"
    return run_sysid_flight(default_vehicle(), run_dir=run_dir, duration_s=24.0, seed=0)


@pytest.mark.timeout(300)
def test_recovers_model_8_within_5_percent_from_the_onboard_log(flight):
    with flight["csv"].open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) > 300
    assert all(r[k] == "" for r in rows for k in r if k.startswith("truth_"))  # no truth
    got = {r["parameter"]: r for r in flight["rows"]}
    assert got["attitude_time_constant_s"]["true"] == 0.12  # mk1.toml's model is the truth
    assert got["max_thrust_n"]["true"] == 30.0 and got["drag_per_s"]["true"] == 0.35
    for r in flight["rows"]:
        assert abs(r["error"]) <= TOLERANCE, r
        assert 0 < r["ci95"] < 0.1 * r["identified"], r  # an interval, and a tight one
    assert flight["within"]


def test_gcs_sysid_reports_intervals_and_refuses_the_hover_part(flight, gcs_cli, tmp_path):
    r = gcs_cli("sysid", flight["csv"], "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    p = doc["parameters"]
    assert p["max_thrust_n"]["value"] == pytest.approx(30.0, rel=TOLERANCE)
    assert set(p["drag_per_s"]) == {"value", "ci95"}
    r = gcs_cli("sysid", flight["csv"])
    assert r.returncode == 0 and "95 % interval" in r.stdout and "[model]" in r.stdout
    # the same log cut to its first seconds (take-off only): refused in one line
    with flight["csv"].open() as f:
        lines = f.readlines()
    short = tmp_path / "takeoff.csv"
    short.write_text("".join(lines[:120]))
    r = gcs_cli("sysid", short)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    [line] = r.stderr.strip().splitlines()
    assert line.startswith(f"error: {short}: too little excitation") and "fly " in line
