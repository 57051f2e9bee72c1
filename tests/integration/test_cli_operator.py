"""What trips an operator up: the wrong kind of file, the board a scenario asks for, help
that reads as code, dev.py's usage exit code."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from helpers import run_cli_inprocess

ROOT = Path(__file__).resolve().parents[2]
MK1 = ROOT / "hil_configs" / "vehicles" / "mk1.toml"
THREE = ROOT / "hil_configs" / "scenarios" / "three_in_line.toml"


def _errors(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.startswith("error:")]


def test_vehicle_file_where_a_scenario_belongs_is_one_line():
    for argv in (
        ["sim", str(MK1)],
        ["plan", "formation", str(MK1)],
        ["config", "show", str(THREE)],
    ):
        r = run_cli_inprocess(*argv)
        if argv[0] == "config":  # config knows both kinds
            assert r.returncode == 0
            continue
        assert r.returncode == 2
        assert _errors(r.stderr) == [
            f"error: {MK1}: a vehicle file, not a scenario file; a scenario lists [[vehicles]] "
            "with config = VEHICLE.toml (hil_configs/scenarios/)"
        ]
    r = run_cli_inprocess("onboard", "run", "--vehicle", str(THREE), "--duration", "1")
    assert r.returncode == 2 and len(_errors(r.stderr)) == 1
    assert "a scenario file, not a vehicle file" in r.stderr


def _kinds(*extra: str) -> set[str]:
    p = subprocess.run(
        [sys.executable, "-m", "gcs.cli.main", "sim", str(THREE), "--duration", "0.05", "--speed",
         "0", "--bind-port", "0", "--api-port", "0", "--gcs-port", "0", "--json", *extra],
        capture_output=True, text=True, timeout=120, cwd=ROOT, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    return {e["kind"] for e in json.loads(p.stdout)}


def test_sim_serves_the_scenarios_board():
    assert _kinds() == {"flightctrl", "px4flow"}  # three_in_line's mk1 vehicles: MikroKopter
    assert "flightctrl" not in _kinds("--board", "mavlink")


def test_help_names_values_not_python_types():
    r = run_cli_inprocess("status", "--help")
    assert r.returncode == 0
    assert "<bool>" not in r.stdout and "<float" not in r.stdout and "list[" not in r.stdout
    assert "FLOAT" in r.stdout and "INT" in r.stdout
    r = run_cli_inprocess("--help")
    assert "<int>" not in r.stdout and "[default: 0]" not in r.stdout


def test_dev_py_usage_is_exit_2():
    p = subprocess.run([sys.executable, str(ROOT / "dev.py")], capture_output=True, text=True,
                       timeout=30)  # fmt: skip
    assert p.returncode == 2 and "dev.py setup" in p.stderr
