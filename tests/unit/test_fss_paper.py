"""The fss_paper scenario's FSS parameters (the cost target, docs/PLANNERS.md "Steps of
fss_paper"): the basic-FSS reference gets exactly the tangible FSS's parameters; and the step sweep's
finding that larger early steps (0.7 -> 0.05 of the box) make the basic FSS find the map's
global basin reliably (the tangible runs are too slow for a unit test; the bench and the seed
table measure them)."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gcs.config import load_scenario
from gcs.planners import fss, runner
from gcs.planners.fields import SignalField, Transmitter

SCEN = Path(__file__).resolve().parents[2] / "hil_configs" / "scenarios" / "fss_paper.toml"


def _setup():
    cfg = load_scenario(SCEN)
    prm = cfg.planner.typed_params()
    fieldf = SignalField(tuple(Transmitter(t.position_m, t.power) for t in prm.transmitters))
    return cfg, prm, fieldf


def test_basic_reference_gets_the_tangible_parameters(monkeypatch):
    cfg, prm, _ = _setup()
    seen = {}
    real_t, real_b = fss.tangible_fss, fss.basic_fss_on_field

    def tangible(fieldf, p0, limits, tp, *a, **k):
        seen["tangible"] = tp
        return real_t(fieldf, p0, limits, replace(tp, fss=replace(tp.fss, iterations=1)), *a, **k)

    def basic(fieldf, p0, tp, rng):
        seen["basic"] = tp
        return real_b(fieldf, p0, tp, rng)

    monkeypatch.setattr(fss, "tangible_fss", tangible)
    monkeypatch.setattr(fss, "basic_fss_on_field", basic)
    runner.run_fss(cfg)
    t, b = seen["tangible"], seen["basic"]
    # the same steps, weights, box, fish and iterations; only the stagnation stop is off
    assert b.fss == replace(t.fss, stall_window=0)
    assert (b.lo_m, b.hi_m) == (t.lo_m, t.hi_m)
    assert t.fss.step_ind_init == prm.step_ind_init
    assert t.fss.step_vol_init == prm.step_vol_init


def test_basic_fss_finds_the_global_basin_with_the_sweeps_large_steps():
    cfg, prm, fieldf = _setup()
    p0 = runner.initial_positions(cfg)
    tp = fss.TangibleParams(
        fss=fss.FssParams(
            n_fish=len(p0),
            iterations=prm.iterations,
            step_ind_init=0.7,
            step_ind_final=0.05,
            step_vol_init=1.4,  # the standard step_vol = 2 step_ind
            step_vol_final=0.1,
        ),
        lo_m=prm.box_min_m,
        hi_m=prm.box_max_m,
    )
    best = np.array(
        [fss.basic_fss_on_field(fieldf, p0, tp, np.random.default_rng(s)).best_f for s in range(40)]
    )
    # global basin 0.1429 at (0, 0, -4) m, the other one 0.1673 (docs/PLANNERS.md "Steps of fss_paper");
    # measured 35 of 40 with these steps (16 of 40 with the scenario's 0.3 -> 0.02, vol 0.02)
    assert (best < 0.15).sum() >= 32
    assert np.median(best) < 0.1435


def test_basic_fss_against_itself_is_a_basin_lottery_per_seed():
    # the control behind the cost target over seeds (docs/PLANNERS.md "The cost target"):
    # the basic FSS on this map, run with two independent random streams per seed, agrees within
    # 10 % on only about 4 of 5 seeds (77.5 % of 0-79, 76.25 % of 100-179) although the two are
    # the same search — the basin a run ends in is set by its first random moves — while the
    # mean best costs agree to about 1 %
    cfg, prm, _ = _setup()
    a = np.array([runner.basic_fss_best(cfg, s)[-1] for s in range(40)])
    b = np.array([runner.basic_fss_best(cfg, 10_000 + s)[-1] for s in range(40)])
    assert len(runner.basic_fss_best(cfg, 0)) == prm.iterations
    assert 0.55 <= np.mean(a / b <= 1.10) <= 0.92
    assert abs(a.mean() / b.mean() - 1.0) < 0.05


def test_fss_seeds_reports_the_mean_ratio_and_the_control(monkeypatch):
    from gcs.bench import planners as bench_planners

    cfg, _prm, _ = _setup()
    real = runner.run_fss

    def short(c, *a, **k):  # 3 iterations: the bookkeeping, not the search, is under test
        prm = c.planner.params
        return real(c.model_copy(update={"planner": c.planner.model_copy(
            update={"params": {**prm, "iterations": 3}})}), *a, **k)  # fmt: skip

    monkeypatch.setattr(runner, "run_fss", short)
    r = bench_planners.fss_seeds(SCEN, 3, first=5)
    runs = [short(cfg.model_copy(update={"seed": s})) for s in (5, 6, 7)]
    tang = np.array([x["best_cost"] for x in runs])
    basic = np.array([x["basic_best_cost_same_iterations"] for x in runs])
    assert r["seeds"] == 3 and r["first_seed"] == 5
    assert r["mean_ratio"] == pytest.approx(tang.mean() / basic.mean())
    assert r["within_10_percent_fraction"] == pytest.approx(np.mean(tang / basic <= 1.10))
    ctl = np.array([runner.basic_fss_best(cfg, s + 10_000)[2] for s in (5, 6, 7)])
    assert r["basic_self_within_10_percent_fraction"] == pytest.approx(np.mean(ctl / basic <= 1.1))
