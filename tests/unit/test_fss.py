"""FSS operators against a plain transcription of the equations; benchmarks; tangible FSS;
the signal field (13)."""

import math

import numpy as np
import pytest

from gcs.planners import constraints as C
from gcs.planners import fss
from gcs.planners.fields import SignalField


def transcription(cost, lo, hi, prm, rng, x0=None):
    """Bastos Filho et al. 2008, loop by loop, minimisation, same draw order as fss_minimize."""
    D = len(lo)
    span = [hi[d] - lo[d] for d in range(D)]
    k = prm.n_fish
    if x0 is None:
        X = rng.uniform(lo, hi, (k, D))
    else:
        X = np.array(x0, float)
        k = len(X)
    F = [float(cost(X[i : i + 1])[0]) for i in range(k)]
    W = [prm.w_scale / 2] * k
    T = prm.iterations
    best = min(F)
    for t in range(T):
        si = [
            (prm.step_ind_init - (prm.step_ind_init - prm.step_ind_final) * t / T) * s for s in span
        ]
        sv = [(prm.vol_init - (prm.vol_init - prm.vol_final) * t / T) * s for s in span]
        U = rng.uniform(-1.0, 1.0, (k, D))
        dX = [[0.0] * D for _ in range(k)]
        dF = [0.0] * k
        for i in range(k):
            cand = [min(max(X[i][d] + si[d] * U[i][d], lo[d]), hi[d]) for d in range(D)]
            fc = float(cost(np.array([cand]))[0])
            if fc < F[i]:
                dX[i] = [cand[d] - X[i][d] for d in range(D)]
                dF[i] = F[i] - fc
                X[i] = cand
                F[i] = fc
            best = min(best, F[i])
        wsum0 = sum(W)
        m = max(abs(v) for v in dF)
        for i in range(k):
            if m > 0:
                W[i] += dF[i] / m
            W[i] = min(max(W[i], prm.w_min), prm.w_scale)
        s = sum(dF)
        inst = [sum(dX[i][d] * dF[i] for i in range(k)) / s if s > 0 else 0.0 for d in range(D)]
        for i in range(k):
            X[i] = [min(max(X[i][d] + inst[d], lo[d]), hi[d]) for d in range(D)]
        B = [sum(X[i][d] * W[i] for i in range(k)) / sum(W) for d in range(D)]
        R = rng.uniform(0.0, 1.0, k)
        sign = -1.0 if sum(W) > wsum0 else 1.0
        for i in range(k):
            diff = [X[i][d] - B[d] for d in range(D)]
            nrm = math.sqrt(sum(v * v for v in diff))
            if nrm > 0:
                X[i] = [
                    min(max(X[i][d] + sign * sv[d] * R[i] * diff[d] / nrm, lo[d]), hi[d])
                    for d in range(D)
                ]
        F = [float(cost(np.array([X[i]]))[0]) for i in range(k)]
        best = min(best, min(F))
    return np.array(X), best


@pytest.mark.parametrize("name", ["sphere", "rastrigin", "rosenbrock"])
@pytest.mark.parametrize("dim", [2, 5])
def test_operators_match_transcription(name, dim):
    fn, lo, hi = fss.BENCHMARKS[name]
    prm = fss.FssParams(n_fish=8, iterations=25)
    res = fss.fss_minimize(
        fn, [lo] * dim, [hi] * dim, prm, np.random.default_rng(7), keep_history=True
    )
    X, best = transcription(fn, [lo] * dim, [hi] * dim, prm, np.random.default_rng(7))
    np.testing.assert_allclose(res.history_x[-1], X, rtol=1e-8, atol=1e-8)  # fp order
    assert res.best_f == pytest.approx(best, rel=1e-8)
    assert res.evaluations == 8 + 2 * 8 * 25


def test_feeding_and_instinctive_hand_worked():
    w = fss.feeding(np.array([10.0, 10.0, 1.0]), np.array([2.0, 0.0, 1.0]), 1.0, 5000.0)
    assert w == pytest.approx([11.0, 10.0, 1.5])
    assert fss.feeding(np.array([4999.5]), np.array([1.0]), 1.0, 5000.0)[0] == 5000.0
    dx = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 2.0]])
    df = np.array([3.0, 0.0, 1.0])
    assert fss.instinctive_vector(dx, df) == pytest.approx([0.75, 0.5])
    assert fss.instinctive_vector(dx, np.zeros(3)) == pytest.approx([0.0, 0.0])


def test_volitive_contracts_and_dilates():
    x = np.array([[0.0, 0.0], [2.0, 0.0]])
    w = np.array([1.0, 1.0])  # barycentre (1, 0)
    r = np.array([1.0, 0.5])
    d = fss.volitive_displacement(x, w, True, np.array([0.2, 0.2]), r)
    np.testing.assert_allclose(d, [[0.2, 0.0], [-0.1, 0.0]])  # towards the barycentre
    d = fss.volitive_displacement(x, w, False, np.array([0.2, 0.2]), r)
    np.testing.assert_allclose(d, [[-0.2, 0.0], [0.1, 0.0]])


def test_linear_decay():
    assert fss.linear_decay(0.1, 0.001, 0, 100) == 0.1
    assert fss.linear_decay(0.1, 0.001, 100, 100) == pytest.approx(0.001)
    assert fss.linear_decay(0.1, 0.001, 50, 100) == pytest.approx(0.0505)


@pytest.mark.parametrize("dim", [2, 10, 30])
def test_benchmarks_improve(dim):
    for name, (fn, lo, hi) in fss.BENCHMARKS.items():
        rng = np.random.default_rng(1)
        x0 = rng.uniform(lo, hi, (30, dim))
        f0 = fn(x0).min()
        res = fss.fss_minimize(
            fn,
            [lo] * dim,
            [hi] * dim,
            fss.FssParams(iterations=300),
            np.random.default_rng(1),
            x0=x0,
        )
        assert res.best_f < 0.5 * f0, name
        assert np.all(np.diff(res.best_per_iteration) <= 0)
    res = fss.fss_minimize(
        fss.sphere, [-100] * 2, [100] * 2, fss.FssParams(iterations=500), np.random.default_rng(2)
    )
    assert res.best_f < 0.05


def test_field_eq13_hand_worked():
    f = SignalField.from_positions([(0, 0, 0), (3, 0, -4)])
    # at (0, 0, -2): 1/4 + 1/(9 + 4) = 0.25 + 0.076923
    assert f.true_value(np.array([0.0, 0.0, -2.0])) == pytest.approx(0.25 + 1 / 13)
    v = f.true_value(np.array([[0.0, 0.0, -2.0], [3.0, 0.0, -2.0]]))
    assert v.shape == (2,)
    noisy = SignalField.from_positions([(0, 0, 0)], noise_rel=0.1)
    vals = noisy.measure(np.tile([[1.0, 0.0, 0.0]], (2000, 1)), np.random.default_rng(0))
    assert vals.mean() == pytest.approx(1.0, abs=0.01)
    assert vals.std() == pytest.approx(0.1, rel=0.1)


def test_tangible_fss_keeps_hard_limits():
    f = SignalField.from_positions(
        [(0.0, 0.0, -0.5), (6.0, 0.5, -2.5), (0.5, 6.0, -1.5), (6.5, 6.5, -3.5)], noise_rel=0.01
    )
    lim = C.LocalizationLimits(
        range_soft_m=2.5, range_hard_m=2.8, safety_inner_m=0.6, safety_outer_m=0.9, topology="all"
    )
    sens = C.SwarmSensors.uniform(3, C.Camera.facing("forward"))
    p0 = np.array([[0.8, 0.8, -1.0], [0.8, 2.0, -1.0], [2.0, 0.8, -1.0]])
    tp = fss.TangibleParams(
        fss=fss.FssParams(n_fish=3, iterations=12, step_ind_init=0.3, step_ind_final=0.02)
    )
    r = fss.tangible_fss(f, p0, lim, tp, sensors=sens, rng=np.random.default_rng(3))
    assert r.inner_violations == 0 and r.hard_range_violations == 0
    assert r.min_distance_m >= 0.6 and r.max_distance_m <= 2.8
    assert r.soft_ok_at_measurements == 1.0  # both limits hold at every measurement
    assert r.best_f < f.true_value(p0).min()  # it found a lower intensity
    assert len(r.min_per_iteration) == 12


def test_feasible_targets_scale_back():
    lim = C.LocalizationLimits(range_soft_m=2.5, range_hard_m=2.8, fov_check=False)
    p = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, -1.0]])
    desired = np.array([[0.0, 0.0, -1.0], [4.0, 0.0, -1.0]])  # 4 m apart: too far
    tgt, _ = fss.feasible_targets(p, desired, np.zeros(2), lim, None, face=False)
    d = np.linalg.norm(tgt[1] - tgt[0])
    assert 0.9 <= d <= 2.5
    assert tgt[1, 0] > 1.0  # moved, but only part of the way


def test_stagnation_criterion_hand_worked():
    p = fss.FssParams(n_fish=3, stall_window=3, stall_rel_tol=0.01, stall_min_iterations=3)
    w = [7500.0 + 0.1 * i for i in range(6)]  # the school hardly gains weight
    assert not fss.stagnated([1.0, 0.9, 0.8], w[:3], 3, p)  # not enough iterations yet
    assert fss.stagnated([1.0, 0.9, 0.9, 0.9, 0.8995], w[:5], 3, p)  # < 1 % in 3 iterations
    assert not fss.stagnated([1.0, 0.9, 0.9, 0.9, 0.85], w[:5], 3, p)  # still improving
    grown = [7500.0, 7501.0, 7502.0, 7503.0, 7504.0]  # one full feeding per iteration
    assert not fss.stagnated([1.0, 0.9, 0.9, 0.9, 0.9], grown, 3, fss.FssParams(
        n_fish=3, stall_window=3, stall_weight_tol=0.05, stall_min_iterations=3))  # fmt: skip
    assert not fss.stagnated([1.0] * 9, [1.0] * 9, 3, fss.FssParams(stall_window=0))  # off


def test_stagnation_stops_on_a_plateau_not_while_improving():
    def plateau(x):
        return np.ones(len(x))  # flat: no fish ever improves

    p = fss.FssParams(n_fish=10, iterations=200, stall_window=15, stall_min_iterations=20)
    r = fss.fss_minimize(plateau, [-5] * 2, [5] * 2, p, np.random.default_rng(1))
    assert r.stop_reason == "stagnation" and r.iterations == 20  # max(min_iterations, window)
    assert r.evaluations == 10 + 2 * 10 * 20
    f, lo, hi = fss.BENCHMARKS["sphere"]
    r = fss.fss_minimize(f, [lo] * 2, [hi] * 2, fss.FssParams(iterations=150, stall_window=15),
                         np.random.default_rng(1))  # fmt: skip
    assert r.stop_reason == "iterations" and r.iterations == 150


def test_relative_anchor_offsets_recover_relative_positions():
    """Odometry drifted by unknown offsets; camera relative measurements (exact here) restore
    the relative positions; the mean correction is zero (the absolute drift is unobservable);
    a MAV without observations is left alone; heights are not touched."""
    true = np.array([[0.8, 0.8, -1.0], [0.8, 2.0, -1.2], [2.0, 0.8, -1.0], [5.0, 5.0, -1.0]])
    drift = np.array([[0.3, -0.1, 0.0], [-0.2, 0.4, 0.05], [0.5, 0.5, 0.0], [0.7, 0.0, 0.0]])
    rep = true + drift
    obs = [(i, j, true[j] - true[i]) for i, j in [(0, 1), (1, 0), (2, 0)]]
    d = fss.relative_anchor_offsets(rep, obs)
    fixed = rep + d
    for i, j in [(0, 1), (0, 2), (1, 2)]:
        np.testing.assert_allclose((fixed[j] - fixed[i])[:2], (true[j] - true[i])[:2], atol=1e-9)
    np.testing.assert_allclose(d[:3, :2].sum(0), 0.0, atol=1e-9)
    np.testing.assert_allclose(d[3], 0.0)
    np.testing.assert_allclose(d[:, 2], 0.0)
    assert fss.relative_anchor_offsets(rep, []).shape == (4, 3)
    # inconsistent (noisy) observations: the least-squares compromise
    d2 = fss.relative_anchor_offsets(rep[:2], [(0, 1, true[1] - true[0] + [0.1, 0, 0]),
                                               (1, 0, true[0] - true[1])])  # fmt: skip
    np.testing.assert_allclose((rep[1] + d2[1] - rep[0] - d2[0])[0], 0.05, atol=1e-9)


def test_project_configuration_hand_worked():
    """Least-squares projection onto the distance limits (margin 0.05 m here): two fish desired
    4 m apart -> 2.45 m apart about the same midpoint; 0.5 m apart -> 0.95 m; the box x >= 1
    binds -> fish 0 at x = 1, fish 1 at 1 + 2.45."""
    lim = C.LocalizationLimits(range_soft_m=2.5, range_hard_m=2.8, safety_outer_m=0.9)
    far = np.array([[0.0, 0.0, -1.0], [4.0, 0.0, -1.0]])
    t = fss.project_configuration(far, lim, margin_m=0.05)
    np.testing.assert_allclose(t, [[0.775, 0.0, -1.0], [3.225, 0.0, -1.0]], atol=1e-5)
    near = np.array([[0.0, 0.0, -1.0], [0.5, 0.0, -1.0]])
    t = fss.project_configuration(near, lim, margin_m=0.05)
    np.testing.assert_allclose(t, [[-0.225, 0.0, -1.0], [0.725, 0.0, -1.0]], atol=1e-5)
    lo, hi = np.array([1.0, -5.0, -4.0]), np.array([9.0, 5.0, 0.0])
    t = fss.project_configuration(
        far, lim, lo, hi, margin_m=0.05
    )  # unconstrained fish 0 would be at 0.775
    np.testing.assert_allclose(t, [[1.0, 0.0, -1.0], [3.45, 0.0, -1.0]], atol=1e-5)


def test_project_configuration_keeps_path_and_camera_view():
    """Fish swapping places would pass through each other: with p_from the projected moves keep
    0.6 + 0.25 m at 1/4, 1/2, 3/4 of the way; with the forward cameras (fov_tan) the projected
    configuration passes the full check with each fish facing its neighbours; the mean move is
    kept (translations keep every relative limit)."""
    lim = C.LocalizationLimits(range_soft_m=2.5, range_hard_m=2.8, topology="all")
    p = np.array([[0.0, 0.0, -1.0], [1.2, 0.0, -1.0], [0.6, 1.0, -1.0]])
    desired = np.array([[1.2, 0.0, -1.0], [0.0, 0.0, -1.0], [0.6, 1.0, -1.0]])
    t = fss.project_configuration(desired, lim, p_from=p)
    for s in (0.25, 0.5, 0.75):
        q = p + s * (t - p)
        assert C.pairwise_distances(q)[C.off_diagonal(3)].min() >= 0.85 - 1e-6
    sens = C.SwarmSensors.uniform(3, C.Camera.facing("forward"))
    tall = np.array([[0.0, 0.0, -1.0], [1.5, 0.0, -3.0], [0.7, 1.2, -1.0]])  # 2 m above
    assert not bool(C.check(tall, fss.face_neighbours_yaw(tall, np.zeros(3)), lim, sens).soft_ok())
    fov = fss._forward_fov_tan(sens, lim, np.radians(1.0))
    assert fov == pytest.approx((np.tan(np.radians(40.5)), np.tan(np.radians(28.5))))
    t = fss.project_configuration(tall, lim, fov_tan=fov)
    y = fss.face_neighbours_yaw(t, np.zeros(3))
    assert bool(C.check(t, y, lim, sens).soft_ok())
    np.testing.assert_allclose(t.mean(0), tall.mean(0), atol=1e-5)


def test_feasible_targets_projection_keeps_more_than_halving():
    """The case of test_feasible_targets_scale_back: halving fish 1's 3 m move once gives
    x = 2.5 (squared error 2.25 to the desired); the projection (default margin 0.15 m: 2.35 m
    apart about the midpoint x = 2) gives 0.825 / 3.175 (error 2 x 0.825² = 1.36) and is kept."""
    lim = C.LocalizationLimits(range_soft_m=2.5, range_hard_m=2.8, fov_check=False)
    p = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, -1.0]])
    desired = np.array([[0.0, 0.0, -1.0], [4.0, 0.0, -1.0]])
    halve, _ = fss.feasible_targets(p, desired, np.zeros(2), lim, None, face=False, repair="halve")
    np.testing.assert_allclose(halve[1], [2.5, 0.0, -1.0])
    tgt, _ = fss.feasible_targets(p, desired, np.zeros(2), lim, None, face=False)
    np.testing.assert_allclose(tgt, [[0.825, 0.0, -1.0], [3.175, 0.0, -1.0]], atol=1e-5)
    same, _ = fss.feasible_targets(p, p + 0.1, np.zeros(2), lim, None, face=False)
    np.testing.assert_allclose(same, p + 0.1)  # a feasible desired configuration is kept
    with pytest.raises(ValueError, match="repair"):
        fss.feasible_targets(p, desired, np.zeros(2), lim, None, face=False, repair="x")


def test_fly_back_is_bounded_and_goes_home():
    """A move ending inside the outer zone flies back to the start of the first move, at most
    ``return_tries`` times (so a fly-back that ends infeasible cannot fly back to its own,
    infeasible, start without end)."""
    from gcs.planners.model import MavParams, State, TrackingGains

    lim = C.LocalizationLimits(range_soft_m=2.5, range_hard_m=2.8, fov_check=False)
    p = np.array([[0.0, 0.0, -1.0], [0.7, 0.0, -1.0]])  # start already inside the outer zone
    st = State.hover(p, np.zeros(2))
    r = fss.move_with_feasibility_check(
        st, p + np.array([0.1, 0.0, 0.0]), np.zeros(2), lim, MavParams(), TrackingGains(), 0.05, 0.5
    )
    assert r.returned
    np.testing.assert_allclose(r.state.p, p, atol=0.05)  # back at the start
    one = fss.move_with_feasibility_check(
        st, p + np.array([0.1, 0.0, 0.0]), np.zeros(2), lim, MavParams(), TrackingGains(), 0.05, 0.5,
        return_tries=1,
    )  # fmt: skip
    assert len(r.trajectory) > len(one.trajectory)  # 3 fly-backs vs 1
