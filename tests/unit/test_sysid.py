"""Model identification: least squares recovers known simulator parameters within 5 %."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.errors import DataError
from gcs.experiments.hover import SimVehicle, default_vehicle, simulate
from gcs.onboard.sysid import G, fit_attitude_tau, fit_translation, identify


def test_attitude_fit_on_exact_first_order():
    rng = np.random.default_rng(0)
    tau = 0.17
    t = np.cumsum(rng.uniform(0.02, 0.05, 400))
    u = rng.normal(0, 0.1, (400, 2))
    x = np.zeros((400, 2))
    for k in range(399):
        x[k + 1] = u[k] + (x[k] - u[k]) * math.exp(-(t[k + 1] - t[k]) / tau)
    est, rms, n = fit_attitude_tau([(t, x, u)])
    assert est == pytest.approx(tau, rel=1e-4) and rms < 1e-6 and n == 399


def test_translation_fit_on_exact_model():
    rng = np.random.default_rng(1)
    kT, c, dt = 23.0, 0.4, 0.001
    n = 20000
    att = np.column_stack(
        [0.1 * np.sin(np.arange(n) * dt * 2), 0.1 * np.cos(np.arange(n) * dt), np.zeros(n)]
    )
    T = 9.80665 / kT + 0.05 * np.sin(np.arange(n) * dt * 3)
    v = np.zeros((n, 3))
    for k in range(n - 1):
        r, p = att[k, 0], att[k, 1]
        ez = np.array([math.sin(p) * math.cos(r), -math.sin(r), math.cos(p) * math.cos(r)])
        a = -kT * T[k] * ez + [0, 0, G] - c * v[k]
        v[k + 1] = v[k] + a * dt
    t = np.arange(n) * dt
    kt_est, c_est, b, rms, _ = fit_translation([(t[::10], v[::10], att[::10], T[::10])])
    assert kt_est == pytest.approx(kT, rel=0.01)
    assert c_est == pytest.approx(c, rel=0.03)
    del rng, b, rms


def test_recovers_simulator_parameters_within_5_percent(tmp_path):
    base = default_vehicle()
    model = base.model.model_copy(
        update={"attitude_time_constant_s": 0.15, "drag_per_s": 0.5, "max_thrust_n": 32.0}
    )
    cfg = base.model_copy(update={"model": model})
    path = "path:0,0,-1.5;4,0,-2.0;4,4,-1.2;0,4,-1.8;0,0,-1.5@1.2"
    simulate([SimVehicle(cfg, (0, 0, 0), path)], duration_s=25.0, seed=3, log_dir=tmp_path)
    res = identify([tmp_path / f"{cfg.name}.csv"])
    assert res.source == "truth"
    assert res.attitude_time_constant_s == pytest.approx(0.15, rel=0.05)
    assert res.drag_per_s == pytest.approx(0.5, rel=0.05)
    assert res.max_thrust_n(cfg.model.mass_kg) == pytest.approx(32.0, rel=0.05)
    snippet = res.snippet(cfg.model.mass_kg)
    assert "attitude_time_constant_s = 0.1" in snippet and "[model]" in snippet


def test_bad_logs(tmp_path):
    with pytest.raises(DataError, match="no logs"):
        identify([])
    p = tmp_path / "x.csv"
    p.write_text("a,b\n1,2\n")
    with pytest.raises(DataError, match="not an experiment log"):
        identify([p])
