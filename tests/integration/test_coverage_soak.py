"""The coverage soak (``gcs bench coverage-soak``): 10 ``gcs mission run coverage`` flights in
sequence, each with 0 constraint violations and its flown coverage within 3 points of the plan
(docs/BENCHMARKS.md).  ~5 min of wall time per flight: behind the slow marker
(``pytest -m slow tests/integration/test_coverage_soak.py``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from gcs.bench.coverage import COVERAGE_TOLERANCE, flight_ok, soak

SCENARIO = Path(__file__).resolve().parents[2] / "hil_configs" / "scenarios" / "coverage_paper.toml"


def _flight(**kw):
    base = {
        "constraint_violations": 0, "collisions": 0, "crashed": [],
        "coverage_fraction": 0.50, "planned_coverage_fraction": 0.51,
    }  # fmt: skip
    base.update(kw)
    return base


@pytest.mark.parametrize(
    "kw, ok",
    [
        ({}, True),
        ({"coverage_fraction": 0.51 - COVERAGE_TOLERANCE + 1e-9}, True),
        ({"coverage_fraction": 0.51 - COVERAGE_TOLERANCE - 1e-3}, False),
        ({"constraint_violations": 5}, False),
        ({"collisions": 1}, False),
        ({"crashed": [2]}, False),
        ({"error": "gcs sim endpoints: not ready within 600 s"}, False),
    ],
)
def test_a_flight_passes_only_without_violations_and_within_the_coverage_tolerance(kw, ok):
    assert flight_ok(_flight(**kw)) is ok


@pytest.mark.slow
@pytest.mark.timeout(10 * 900)
def test_ten_coverage_flights_keep_their_constraints_and_the_planned_coverage(tmp_path):
    out = soak(SCENARIO, 10, tmp_path)
    assert out["failed_to_fly"] == 0, [r["error"] for r in out["flights"] if "error" in r]
    assert out["violations"] == 0 and out["collisions"] == 0
    assert out["worst_coverage_shortfall"] <= COVERAGE_TOLERANCE, out["flights"]
    assert out["flights_ok"] == 10
