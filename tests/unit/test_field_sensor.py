"""The simulator's field sensor: eq. (13) of the scenario's virtual transmitters
at each vehicle's true position, with noise, rate, delay and dropouts; its MAVLink output
(NAMED_VALUE_FLOAT "FIELD"); where the transmitters come from in a scenario."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mv

from gcs import fields as gf
from gcs.config import load_scenario
from gcs.sim_vehicle import sensors as sn
from gcs.sim_vehicle.dynamics import VehicleParams, VehicleState
from gcs.sim_vehicle.mavlink_vehicle import MavlinkVehicle, VehicleOptions
from gcs.sim_vehicle.world import World

ROOT = Path(__file__).resolve().parents[2]
FIELD = gf.SignalField.from_positions([(0.0, 0.0, -0.5), (6.0, 0.5, -2.5)], noise_rel=0.05)


def world(n=3, field=FIELD, spec=sn.FIELD_DEFAULT, seed=4) -> World:
    pos = np.array([[1.0 + k, 2.0 - 0.5 * k, -1.0 - 0.3 * k] for k in range(n)])
    w = World(VehicleParams.uniform(n), VehicleState.resting(pos), seed=seed, field=field,
              sensor_specs={"field_spec": spec})  # fmt: skip
    # flying at hover thrust with a drift velocity: the truth changes between samples
    w.state.vel[:] = [0.3, -0.2, 0.0]
    w.state.on_ground[:] = False
    for i in range(n):
        w.set_armed(i, True)
        w.set_attitude_setpoint(i, 0.0, 0.0, 0.0, float(w.params.hover_thrust[i]))
    return w


def collect(w: World, seconds: float) -> list[tuple[int, float, float, np.ndarray]]:
    """(vehicle, measurement time, value, true position at that time) of every new sample."""
    out = []
    hist: dict[float, np.ndarray] = {}
    for _ in range(round(seconds / w.dt)):
        w.step()
        hist[round(w.t, 6)] = w.state.pos.copy()
        for i in range(w.n):
            s = w.sensors.field.take(i)
            if s is not None:
                out.append((i, s[0], float(s[1]["value"]), hist[round(s[0], 6)][i]))
    return out


def test_value_is_the_field_at_the_true_position_within_the_noise():
    w = world()
    rows = collect(w, 8.0)
    assert len(rows) > 200
    rel = np.array([v / FIELD.true_value(p) - 1.0 for _, _, v, p in rows])
    # multiplicative noise of 5 %: mean ~ 0, std ~ 0.05, nothing beyond 5 sigma
    assert abs(rel.mean()) < 0.015
    assert 0.04 < rel.std() < 0.06
    assert np.abs(rel).max() < 5 * 0.05
    # the vehicles moved (gravity, their velocity), so the truth was not a constant
    vals = [FIELD.true_value(p) for i, _, _, p in rows if i == 0]
    assert np.ptp(vals) > 0.01


def test_noise_free_sensor_is_exactly_eq13():
    f = gf.SignalField.from_positions([(0.0, 0.0, -0.5), (6.5, 6.5, -3.5)])
    rows = collect(world(field=f), 1.0)
    for _, _, v, p in rows:
        d2 = [np.sum((p - np.array(s)) ** 2) for s in [(0.0, 0.0, -0.5), (6.5, 6.5, -3.5)]]
        assert v == pytest.approx(sum(1.0 / d for d in d2), rel=1e-12)


def test_rate_and_measurement_times_on_the_grid():
    rows = collect(world(spec=sn.SensorSpec(rate_hz=20.0)), 5.0)
    t0 = sorted(t for i, t, _, _ in rows if i == 0)
    # 20 Hz for 5 s, each sample taken once: the first at the first step, then k / 20 Hz
    assert len(t0) == 101
    assert np.allclose(np.diff(t0[1:]), 0.05, atol=1e-9) and t0[1] == pytest.approx(0.05)


def test_delay_makes_samples_visible_later():
    w = world(spec=sn.SensorSpec(rate_hz=10.0, delay_s=0.2))
    w.run_for(1.0)
    t_meas, _ = w.sensors.field.latest(0)
    assert w.t - t_meas >= 0.2 - 1e-9 and w.t - t_meas < 0.3 + 1e-9


def w_dropped(rows) -> int:
    keys = [(i, round(t, 6)) for i, t, _, _ in rows]
    return len(keys) - len(set(keys))


def test_dropout_loses_the_expected_fraction():
    w = world(spec=sn.SensorSpec(rate_hz=50.0, dropout=0.3))
    rows = collect(w, 10.0)
    assert int(w.sensors.field.dropped.sum()) + len(rows) == 3 * 501
    got = len(rows)  # of 3 vehicles x 501 samples
    # binomial(1503, 0.7): mean 1052, sd ~ 18
    assert 980 < got < 1120
    assert w_dropped(rows) == 0  # every delivered sample is a fresh one (no repeats)


def test_no_transmitters_means_no_field_sensor():
    w = World.simple(2)
    assert w.sensors.field is None
    w.run_for(0.2)


def test_adding_the_field_sensor_changes_no_other_draw():
    a, b = world(field=None), world()
    for w in (a, b):
        w.run_for(1.0)
    ia, ib = a.sensors.imu.latest(1), b.sensors.imu.latest(1)
    assert np.array_equal(ia[1]["att"], ib[1]["att"])
    fa, fb = a.sensors.flow.latest(2), b.sensors.flow.latest(2)
    assert np.array_equal(fa[1]["vel"], fb[1]["vel"])


def test_mavlink_named_value_float_field():
    w = world(n=2, spec=sn.SensorSpec(rate_hz=10.0, dropout=0.0))
    sent: list[bytes] = []
    v = MavlinkVehicle(w, 1, VehicleOptions(sysid=7), lambda d, a: sent.append(d), ["gcs"])
    hist: dict[int, np.ndarray] = {}
    for _ in range(round(3.0 / w.dt)):
        w.step()
        hist[round(w.t * 1000)] = w.state.pos[1].copy()
        v.tick()
    p = mv.MAVLink(None)
    msgs = [m for d in sent for m in (p.parse_buffer(d) or [])]
    fm = [m for m in msgs if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "FIELD"]
    assert 29 <= len(fm) <= 31  # 10 Hz for 3 s
    assert all(m.get_srcSystem() == 7 and m.get_srcComponent() == 1 for m in fm)
    for m in fm:
        truth = FIELD.true_value(hist[m.time_boot_ms])
        assert abs(m.value / truth - 1.0) < 5 * 0.05  # float32 on the wire, 5 % noise
    # silenced by rates_hz FIELD = 0
    sent.clear()
    v2 = MavlinkVehicle(w, 0, VehicleOptions(sysid=8, rates_hz={"FIELD": 0.0}),
                        lambda d, a: sent.append(d), ["gcs"])  # fmt: skip
    for _ in range(100):
        w.step()
        v2.tick()
    msgs = [m for d in sent for m in (mv.MAVLink(None).parse_buffer(d) or [])]
    assert not [m for m in msgs if m.get_type() == "NAMED_VALUE_FLOAT"]


def _scenario(tmp: Path, planner: str, world_extra: str = "") -> Path:
    veh = ROOT / "hil_configs" / "vehicles" / "mk1.toml"
    text = f"""name = "t"
[[vehicles]]
config = "{veh}"
initial_position_m = [1.0, 1.0, -1.0]
[world.field_sensor]
rate_hz = 5.0
dropout = 0.1
{world_extra}
{planner}
"""
    p = tmp / "s.toml"
    p.write_text(text)
    return p


def test_scenario_transmitters_from_the_fss_planner_or_the_world(tmp_path):
    fss = """[planner]
name = "fss"
[planner.params]
noise_rel = 0.03
[[planner.params.transmitters]]
position_m = [2.0, 2.0, -2.0]
power = 2.0
"""
    w = World.from_scenario(load_scenario(_scenario(tmp_path, fss)))
    f = w.sensors.field
    assert f.field.transmitters == (gf.Transmitter((2.0, 2.0, -2.0), 2.0),)
    assert f.field.noise_rel == 0.03 and f.spec.rate_hz == 5.0 and f.spec.dropout == 0.1
    own = """noise_rel = 0.0
[[world.field_sensor.transmitters]]
position_m = [0.0, 1.0, -1.0]"""
    w = World.from_scenario(load_scenario(_scenario(tmp_path, fss, own)))
    assert w.sensors.field.field.transmitters == (gf.Transmitter((0.0, 1.0, -1.0), 1.0),)
    assert w.sensors.field.field.noise_rel == 0.0
    # no planner and no transmitters: no sensor; disabled: none either
    assert World.from_scenario(load_scenario(_scenario(tmp_path, ""))).sensors.field is None
    off = _scenario(tmp_path, fss, "enabled = false")
    assert World.from_scenario(load_scenario(off)).sensors.field is None
    # the paper scenario: its four transmitters, 1 % noise
    paper = load_scenario(ROOT / "hil_configs" / "scenarios" / "fss_paper.toml")
    f, timing = gf.field_sensor_setup(paper)
    assert len(f.transmitters) == 4 and f.noise_rel == 0.01 and timing["rate_hz"] > 0


def test_one_implementation_and_sim_does_not_import_planners():
    from gcs.planners import fields as pf

    assert pf.SignalField is gf.SignalField and pf.Transmitter is gf.Transmitter
    for name in ("sensors.py", "world.py", "mavlink_vehicle.py", "server.py"):
        tree = ast.parse((ROOT / "gcs" / "sim_vehicle" / name).read_text())
        mods = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        mods += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
        assert not [m for m in mods if m.startswith("gcs.planners")], name
