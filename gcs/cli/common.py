"""Conventions every command shares: exit codes, ``--json`` output, errors, consoles.

Exit codes: 0 ok, 1 failure (a vehicle refused, a link timed out, a target missed),
2 usage or input error (bad flag, bad config, unreadable file).

``--json``: a command that reports data prints JSON on stdout (one object, or one object per
line for streams, as each command documents) and nothing else there; human-readable text and
progress go to stderr.
"""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
import typer
from rich.console import Console

EXIT_OK, EXIT_FAILURE, EXIT_USAGE = 0, 1, 2

console = Console(soft_wrap=True)
"""Human output (tables, summaries) on stdout."""
err_console = Console(stderr=True, soft_wrap=True)
"""Diagnostics, progress and errors on stderr."""


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if isinstance(obj, np.ndarray):
        return [_jsonable(x) for x in obj.tolist()]
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(x) for x in obj]
    return obj


def dumps(obj: Any) -> str:
    """JSON text for ``--json`` output: numpy values converted, NaN/inf as null."""
    return json.dumps(_jsonable(obj), default=str)


def print_json(obj: Any) -> None:
    """Print one JSON document (or one line of a JSON-lines stream) on stdout."""
    sys.stdout.write(dumps(obj) + "\n")
    sys.stdout.flush()


RUNS_ENV = "GCS_RUNS"
"""Environment variable naming the folder runs are written to and looked for in."""


def runs_root() -> Path:
    """Where runs go: ``$GCS_RUNS``, else ``runs`` under the current folder."""
    return Path(os.environ.get(RUNS_ENV) or "runs")


def fail(message: str, code: int = EXIT_FAILURE) -> NoReturn:
    """Print ``error: message`` on stderr and exit with ``code``."""
    from rich.markup import escape

    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)
