"""The simulator's endpoint table: which vehicle serves what where (printed by ``gcs sim`` and
written as JSON for scripts and tests)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Endpoint:
    """One row of the endpoint table: which vehicle, what (``mavlink``, ``camera``, …), where,
    and the faults injected on it (as written: ``loss=20, outage@2:10-15``)."""

    sysid: int
    name: str
    kind: str
    url: str
    note: str = ""
    faults: str = ""


def write_endpoints_file(path: Path, endpoints: list[Endpoint]) -> None:
    """JSON list of endpoints (written atomically), for scripts and tests."""
    doc = {
        "vehicles": [
            {
                "sysid": e.sysid,
                "name": e.name,
                "kind": e.kind,
                "url": e.url,
                "note": e.note,
                "faults": e.faults,
            }
            for e in endpoints
        ]
    }
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    tmp.replace(path)
