"""Formation plans as missions: the planned member paths become the mission JSON that
`gcs mission upload` reads (one mission per sysid, waypoints in time order)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from gcs.links.missions import parse_plan_json
from gcs.planners.runner import formation_missions


def _plan(steps: int = 35, dt: float = 0.1):
    t = np.arange(steps) * dt
    members = np.stack([np.c_[t, np.full(steps, e), np.full(steps, -1.0)] for e in (-1, 0, 1)])
    yaw = np.tile(np.linspace(0, math.pi / 2, steps), (3, 1))
    return t, members, yaw


def test_waypoint_per_second_and_the_last():
    t, members, yaw = _plan()
    doc = formation_missions(t, members, yaw, ["a", "b", "c"], [4, 5, 6], "line")
    assert doc["planner"] == "formation" and doc["frame"] == "local_ned"
    v = doc["vehicles"][2]
    assert (v["name"], v["sysid"]) == ("c", 6)
    assert [w["t_s"] for w in v["waypoints"]] == pytest.approx([0.0, 1.0, 2.0, 3.0, 3.4])
    assert v["waypoints"][-1]["position_m"] == pytest.approx([3.4, 1.0, -1.0])
    assert v["waypoints"][-1]["yaw_deg"] == pytest.approx(90.0)


def test_upload_reads_each_vehicle_its_mission():
    t, members, yaw = _plan()
    text = json.dumps(formation_missions(t, members, yaw, ["a", "b", "c"], [1, 2, 3]))
    missions = parse_plan_json(text, "plan.json")
    assert [m.sysid for m in missions] == [1, 2, 3]
    m = missions[0]
    assert len(m.items) == 5
    assert (m.items[1].x, m.items[1].y, m.items[1].z) == pytest.approx((1.0, -1.0, -1.0))


def test_empty_plan_has_no_waypoints():
    doc = formation_missions(np.zeros(0), np.zeros((2, 0, 3)), np.zeros((2, 0)), ["a"], [1])
    assert [len(v["waypoints"]) for v in doc["vehicles"]] == [0, 0]
    assert doc["vehicles"][1]["sysid"] == 2  # named after the scenario's order


def test_a_result_is_not_a_mission_file():
    from gcs.errors import DataError

    with pytest.raises(DataError) as e:
        parse_plan_json('{"planner": "formation", "scenario": "x"}', "plan.json")
    msg = str(e.value)
    assert msg.startswith("plan.json: ") and "no 'waypoints'" in msg and "::" not in msg
    assert "--missions FILE" in msg
