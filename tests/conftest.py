"""Shared fixtures: run the real `gcs` CLI as a subprocess, paths to the example configs."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HIL = ROOT / "hil_configs"


@dataclass
class CliResult:
    returncode: int
    stdout: str
    stderr: str


def run_gcs(*args: str | os.PathLike, timeout: float = 120.0, cwd: Path | None = None) -> CliResult:
    """Run ``python -m gcs.cli.main ARGS`` and capture its output (no terminal, wide lines)."""
    env = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1", "TERM": "dumb"}
    proc = subprocess.run(
        [sys.executable, "-m", "gcs.cli.main", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd or ROOT,
        env=env,
        stdin=subprocess.DEVNULL,
    )
    return CliResult(proc.returncode, proc.stdout, proc.stderr)


@pytest.fixture
def gcs_cli():
    return run_gcs


@pytest.fixture
def hil() -> Path:
    return HIL


# The numba kernels (detector, estimator, dynamics, renderer) are compiled on first use and
# cached next to their modules (``cache=True``).  On a fresh checkout that is ~1 min of CPU; if
# every simulator/onboard process a test starts compiled them at once, start-up would exceed
# the tests' time limits.  So the session compiles them once first, in one subprocess, under a
# lock that parallel workers share; later processes load the cache in well under a second.
_WARM_SCRIPT = """
import numpy as np
from gcs.config import load_vehicle
from gcs.onboard.estimator import RelativeEstimator
from gcs.onboard.process import make_detector
from gcs.sim_vehicle.dynamics import warmup
from gcs.sim_vehicle.render import PatternPose, RenderOptions, facing_rotation, render
from gcs.vision.camera import CameraModel
from gcs.vision.pattern import PatternGeometry

cfg = load_vehicle("hil_configs/vehicles/mk1.toml")
make_detector(cfg)
RelativeEstimator(np.eye(3))
warmup()
cam = CameraModel.load(cfg.camera.calibration)
pose = PatternPose(PatternGeometry(0.18), 6, facing_rotation(0.0, 0.0, 1.0), np.array([0, 0, 2.0]))
render(cam, [pose], RenderOptions(background=150.0, noise_std=3.0, blur_sigma=0.6))
"""


def pytest_sessionstart(session: pytest.Session) -> None:
    import fcntl

    lock_path = ROOT / ".pytest-numba-warm.lock"
    with open(lock_path, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        subprocess.run(
            [sys.executable, "-c", _WARM_SCRIPT],
            cwd=ROOT,
            check=True,
            timeout=1200,
            stdin=subprocess.DEVNULL,
        )
