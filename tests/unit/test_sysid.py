"""Model identification (gcs.onboard.sysid): the pieces on exact data, the excitation checks,
and the in-process harness's onboard measurements (no truth columns read) for a model that is
not the default one."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.errors import DataError
from gcs.geometry import rotation_zyx
from gcs.onboard.sysid import (
    InsufficientExcitation,
    Param,
    check_excitation,
    first_order_response,
    flow_to_ned,
    identify,
    ls_with_ci,
    n_effective,
    thrust_direction,
    triangle,
)

angles = st.floats(-0.5, 0.5)


@settings(max_examples=200, deadline=None)
@given(angles, angles, st.floats(-math.pi, math.pi), st.floats(-3, 3), st.floats(-3, 3),
       st.floats(-1, 1))  # fmt: skip
def test_flow_to_ned_inverts_the_body_velocity(r, p, y, vn, ve, vd):
    v = np.array([vn, ve, vd])
    body = rotation_zyx(r, p, y).T @ v  # what the PX4Flow measures (forward, right)
    got = flow_to_ned(body[None, :2], np.array([[r, p, y]]), np.array([vd]))
    assert got[0] == pytest.approx(v[:2], abs=1e-9)


def test_thrust_direction_is_eq_8_in_ned():
    # a = g e_D - (U/m) e:  a_E = U/m (sin ψ cos φ - sin θ sin φ) = eq. (8)'s x'',
    # a_N = -U/m (sin θ cos φ + sin ψ sin φ) = -y'',  a_D = g - U/m cos θ cos ψ = -z''
    # (the simulator's dynamics use the same terms)
    r, p, y = 0.1, -0.2, 0.7
    e = thrust_direction(np.array([[r, p, y]]))[0]
    assert e[0] == pytest.approx(math.sin(p) * math.cos(y) + math.sin(r) * math.sin(y))
    assert -e[1] == pytest.approx(math.sin(r) * math.cos(y) - math.sin(p) * math.sin(y))
    assert e[2] == pytest.approx(math.cos(p) * math.cos(r))


def test_first_order_response_is_exact_for_a_held_input():
    tau, dt = 0.12, 0.001
    u = np.r_[np.zeros(10), np.ones(500)]
    x = first_order_response(u, 0.0, math.exp(-dt / tau))
    t = (np.arange(510) - 10) * dt
    want = np.where(t > 0, 1 - np.exp(-np.clip(t, 0, None) / tau), 0.0)
    assert x == pytest.approx(want, abs=1e-12)


def test_effective_samples_and_intervals():
    rng = np.random.default_rng(0)
    white = rng.normal(size=20000)
    assert n_effective(white) == pytest.approx(20000, rel=0.05)
    ar = np.zeros(20000)
    for k in range(1, ar.size):  # AR(1), ρ = 0.9: n (1 - ρ) / (1 + ρ) ≈ n / 19
        ar[k] = 0.9 * ar[k - 1] + rng.normal()
    assert n_effective(ar) == pytest.approx(20000 / 19, rel=0.25)
    assert triangle(5).sum() == pytest.approx(1.0) and triangle(5).size == 9
    A = np.column_stack([np.ones(2000), np.linspace(0, 1, 2000)])
    y = A @ [1.0, 2.0] + rng.normal(0, 0.1, 2000)
    sol, ci, _ = ls_with_ci(A, y)
    assert np.all(np.abs(sol - [1.0, 2.0]) < ci)  # a 95 % interval covers the truth here
    assert ci[1] == pytest.approx(1.96 * 0.1 * math.sqrt(12 / 2000), rel=0.1)
    assert Param(2.0, 0.1).rel == pytest.approx(0.05)


@pytest.mark.parametrize(
    ("ex", "words"),
    [
        ({"flight_s": 4.0}, "4.0 s in the air"),
        ({"attitude_steps_rad": 0.001}, "roll/pitch setpoint steps"),
        ({"speed_max_m_s": 0.3}, "accelerate to >= 0.5 m/s, then stop"),
    ],
)
def test_check_excitation_names_the_missing_manoeuvre(ex, words):
    ok = {"flight_s": 30.0, "attitude_steps_rad": 0.03, "speed_max_m_s": 1.5,
          "speed_std_m_s": 0.5}  # fmt: skip
    check_excitation(ok)
    with pytest.raises(InsufficientExcitation, match=words) as e:
        check_excitation({**ok, **ex})
    assert e.value.exit_code == 1 and "\n" not in str(e.value)


@pytest.fixture(scope="module")
def harness_logs(tmp_path_factory):
    """The in-process harness (onboard loop on the simulated sensors): an excitation path with
    a non-default model, and a hover."""
    from gcs.experiments.hover import SimVehicle, default_vehicle, simulate

    d = tmp_path_factory.mktemp("sysid")
    base = default_vehicle()
    model = base.model.model_copy(
        update={"attitude_time_constant_s": 0.15, "drag_per_s": 0.5, "max_thrust_n": 32.0}
    )
    cfg = base.model_copy(update={"model": model, "name": "ex"})
    path = "path:0,0,-1.5;4,0,-2.0;4,4,-1.2;0,4,-1.8;0,0,-1.5@1.2"
    simulate([SimVehicle(cfg, (0, 0, 0), path)], duration_s=25.0, seed=3, log_dir=d)
    hov = base.model_copy(update={"name": "hov"})
    simulate([SimVehicle(hov, (0, 0, 0), "hover@0,0,-1.5")], duration_s=14.0, seed=1, log_dir=d)
    return d / "ex.csv", d / "hov.csv", cfg


def test_recovers_a_non_default_model_from_onboard_measurements(harness_logs):
    ex, _, cfg = harness_logs
    import csv

    with ex.open() as f:
        rows = list(csv.DictReader(f))
    assert rows[100]["truth_vn_m_s"] != ""  # the harness logs truth: identify must not use it
    for r in rows:  # blank every truth column: the result must not change
        for k in r:
            if k.startswith("truth_"):
                r[k] = ""
    blind = ex.with_name("blind.csv")
    with blind.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    res = identify([blind])
    assert res == identify([ex])
    assert res.attitude_time_constant_s.value == pytest.approx(0.15, rel=0.05)
    assert res.drag_per_s.value == pytest.approx(0.5, rel=0.05)
    assert res.max_thrust_n(cfg.model.mass_kg).value == pytest.approx(32.0, rel=0.05)
    for p in (res.attitude_time_constant_s, res.drag_per_s, res.thrust_coeff_m_s2):
        assert 0 < p.rel < 0.1
    snippet = res.snippet(cfg.model.mass_kg)
    assert "[model]" in snippet and "attitude_time_constant_s = 0.1" in snippet


def test_refuses_a_hover_log_naming_the_manoeuvre(harness_logs, gcs_cli):
    _, hov, _ = harness_logs
    with pytest.raises(InsufficientExcitation, match="horizontal speed changes"):
        identify([hov])
    r = gcs_cli("sysid", hov)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    [line] = r.stderr.strip().splitlines()
    assert line.startswith(f"error: {hov}: too little excitation for the drag")


def test_bad_logs(tmp_path):
    with pytest.raises(DataError, match="no logs"):
        identify([])
    p = tmp_path / "x.csv"
    p.write_text("a,b\n1,2\n")
    with pytest.raises(DataError, match="not an experiment log"):
        identify([p])
    p.write_text("t_s,mode\n0,track\n1,track\n2,track\n")
    with pytest.raises(DataError, match="missing column"):
        identify([p])
