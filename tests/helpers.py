"""Helpers shared by several test modules (importable as ``helpers``: pytest puts tests/ on
sys.path for tests/conftest.py).  Fixtures live in conftest.py; plain functions here."""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from unittest import mock

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "hil_configs" / "scenarios"
MK1 = ROOT / "hil_configs" / "vehicles" / "mk1.toml"


@dataclass
class Result:
    returncode: int
    stdout: str
    stderr: str


def run_cli_inprocess(*argv: str) -> Result:
    """Run the real CLI entry point (gcs.cli.main.main) in this process: the console script's
    argument parsing, error handling and exit codes, without ~1 s of start-up per call.
    Asserts that no traceback reached stderr."""
    from gcs.cli import main as cli_main

    out, err = io.StringIO(), io.StringIO()
    code = 0
    with (
        mock.patch.object(sys, "argv", ["gcs", *argv]),
        mock.patch.dict(
            os.environ, {"COLUMNS": "200", "NO_COLOR": "1", "TERM": "dumb", "GCS_NO_FAST_EXIT": "1"}
        ),
        contextlib.redirect_stdout(out),
        contextlib.redirect_stderr(err),
    ):
        try:
            cli_main.main()
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    r = Result(code, out.getvalue(), err.getvalue())
    assert "Traceback" not in r.stderr, r.stderr
    return r


def scenario_copy(name: str, tmp: Path, **repl: str) -> Path:
    """hil_configs/scenarios/NAME copied into tmp with its vehicle path made absolute and each
    top-level-looking ``key = …`` line of ``repl`` replaced (every key must be found)."""
    text = (SCENARIOS / name).read_text().replace('"../vehicles/mk1.toml"', json.dumps(str(MK1)))
    for key, val in repl.items():
        text, n = re.subn(rf"(?m)^{key} = .*$", f"{key} = {val}", text)
        assert n, key
    out = tmp / name
    out.write_text(text)
    return out


def minimal_vehicle_cfg(**overrides: Any):
    """The smallest valid VehicleConfig (MAVLink board, sim camera, forward mount); top-level
    sections of ``overrides`` replace the defaults."""
    from gcs.config import VehicleConfig

    data: dict[str, Any] = {
        "name": "t1",
        "sysid": 1,
        "board": {"protocol": "mavlink", "url": "udpin:127.0.0.1:1"},
        "camera": {
            "source": "sim://127.0.0.1:1",
            "calibration": "hil_configs/cameras/caspa_640x480.yaml",
            "mount": {"position_m": (0.1, 0.0, 0.0), "facing": "forward"},
        },
    }
    data.update(overrides)
    return VehicleConfig.model_validate(data, context={"base_dir": str(ROOT)})
