#!/usr/bin/env python3
"""Set up and run gcs from a clean clone with nothing but Python >= 3.11.

    python3 dev.py setup   # create .venv and install gcs[test] (again if pyproject.toml changed)
    python3 dev.py demo    # set up, then run the main job (simulated mission)
    python3 dev.py test    # set up, then run ruff and the test suite

Extra arguments after the command are passed on (to `gcs demo` or to pytest).  The virtual
environment is created once in .venv and reinstalled when pyproject.toml changes.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = Path(os.environ.get("GCS_VENV", ROOT / ".venv"))
BIN = VENV / "bin"


def _run(*cmd: str | Path) -> None:
    print("+", " ".join(str(c) for c in cmd), flush=True)
    rc = subprocess.call([str(c) for c in cmd], cwd=ROOT)
    if rc:
        sys.exit(rc)


def ensure_env() -> None:
    if sys.version_info < (3, 11):  # noqa: UP036 - dev.py may run under an older python3
        sys.exit(f"gcs needs Python >= 3.11, this is {sys.version.split()[0]}")
    stamp = VENV / ".gcs-installed"
    want = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    if stamp.exists() and stamp.read_text() == want:
        return
    if not (BIN / "python").exists():
        print(f"creating virtual environment {VENV}", flush=True)
        venv.create(VENV, with_pip=True)
    _run(BIN / "python", "-m", "pip", "install", "-q", "--upgrade", "pip")
    _run(BIN / "python", "-m", "pip", "install", "-q", "-e", ".[test]")
    stamp.write_text(want)


def main(argv: list[str]) -> None:
    if not argv or argv[0] not in {"demo", "test", "setup"}:
        print(__doc__, file=sys.stderr)
        sys.exit(2)  # usage error
    cmd, rest = argv[0], argv[1:]
    ensure_env()
    if cmd == "demo":
        _run(BIN / "gcs", "demo", *rest)
    elif cmd == "test":
        _run(BIN / "ruff", "check", ".")
        _run(BIN / "ruff", "format", "--check", ".")
        _run(BIN / "python", "-m", "pytest", *rest)


if __name__ == "__main__":
    main(sys.argv[1:])
