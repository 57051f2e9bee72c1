"""Formation planner: eq. (10), leader limits, hull projection, cost terms (11)/(12) by hand,
the closed-form rollout, and a short planned run replayed through model (8)."""

import math

import numpy as np
import pytest

from gcs.planners import constraints as C
from gcs.planners import formation as fm


def test_desired_state_eq10():
    m = fm.Member(p=1.0, q=0.5, h=1.0)
    # leader heading east (theta = 90 deg): right of the path is south
    pos, th = fm.desired_state(np.array([2.0, 3.0, -1.0, math.pi / 2]), m)
    np.testing.assert_allclose(pos, [1.5, 3.0, -2.0], atol=1e-12)
    assert th == pytest.approx(math.pi / 2)


def test_leader_limits_formulas():
    # followers at q = +0.5 (right) and -1.0 (left), k_max = 1
    kmin, kmax, vmin, vmax = fm.leader_limits([0.5, -1.0], [1.0, 1.0], [1.0, 1.2], [0.1, 0.0])
    assert kmax == pytest.approx(1 / (1 + 0.5))  # right turns bound by the right follower
    assert kmin == pytest.approx(-1 / (1 + 1.0))  # left turns bound by the left follower
    kb = max(kmax, -kmin)
    assert vmax == pytest.approx(min(1.0 / (1 + 0.5 * kb), 1.2 / (1 + 1.0 * kb)))
    assert vmin == pytest.approx(max(0.1 / (1 - 0.5 * kb), 0.0))
    # at the bound the inner follower's curvature equals its own limit: k / (1 - q k) = k_max
    assert kmax / (1 - 0.5 * kmax) == pytest.approx(1.0)
    assert kmin / (1 - (-1.0) * kmin) == pytest.approx(-1.0)
    # every follower's speed stays within its limits for every admissible curvature
    for k in np.linspace(kmin, kmax, 11):
        fac = fm.follower_speed_factor(np.array([0.5, -1.0]), np.array([k]))[:, 0]
        assert np.all(vmax * fac <= np.array([1.0, 1.2]) + 1e-12)


def test_rollout_closed_form():
    # quarter circle of radius 1 (k = 1) at v = 1 from heading north: ends at (1, 1), east
    ro = fm.rollout(
        np.array([0.0, 0.0, -1.0, 0.0]),
        np.array([[1.0]]),
        np.array([[0.5]]),
        np.array([[1.0]]),
        np.array([[math.pi / 2]]),
        2,
    )
    np.testing.assert_allclose(ro.pos[0, -1], [1.0, 1.0, -1.0 - 0.5 * math.pi / 2], atol=1e-12)
    assert ro.th[0, -1] == pytest.approx(math.pi / 2)
    assert ro.s[0, -1] == pytest.approx(math.pi / 2)
    # straight line limit (k = 0)
    ro = fm.rollout(
        np.array([0.0, 0.0, 0.0, math.pi / 2]),
        np.array([[2.0]]),
        np.zeros((1, 1)),
        np.zeros((1, 1)),
        np.array([[1.5]]),
        1,
    )
    np.testing.assert_allclose(ro.pos[0, -1], [0.0, 3.0, 0.0], atol=1e-12)


def test_hull_projection_hand_worked():
    # leader at origin heading north; hull = lateral segment east-west from q=-1 to q=+0.5
    pos = np.array([[0.0, 0.0, -1.0]])
    th = np.array([0.0])
    cs = np.array([[0.0, 2.0], [3.0, 0.0], [0.0, -0.5]])
    rs = np.array([0.5, 1.0, 0.2])
    d = C.hull_clearance(pos, th, -1.0, 0.5, cs, rs)[0]
    # east obstacle: 2.0 - 0.5 (segment end) - 0.5 radius = 1.0; ahead: 3 - 1 = 2;
    # on the segment: -0.2 (inside the hull)
    np.testing.assert_allclose(d, [1.0, 2.0, -0.2], atol=1e-12)
    # heading east: the segment is now north-south; obstacle at (0, 2) is 2 m ahead
    d = C.hull_clearance(pos, np.array([math.pi / 2]), -1.0, 0.5, cs, rs)[0]
    assert d[0] == pytest.approx(2.0 - 0.5)


def test_penalties_hand_worked():
    # (11): zero at d >= R_hull, ((d - R)/d)^2 below: d = 0.25, R = 0.5 -> 1
    assert fm.penalty_11(np.array([0.6]), 0.5)[0] == 0.0
    assert fm.penalty_11(np.array([0.25]), 0.5)[0] == pytest.approx(1.0)
    # (12): zero beyond r_s, ((d - r_s)/(d - r_a))^2 between: d=0.6, r_s=1, r_a=0.4 -> 4
    assert fm.penalty_12(np.array([1.2]), 1.0, 0.4)[0] == 0.0
    assert fm.penalty_12(np.array([0.6]), 1.0, 0.4)[0] == pytest.approx(4.0)
    # continued (growing) inside, so the optimiser always has a gradient out
    a, b = fm.penalty_12(np.array([0.3, 0.1]), 1.0, 0.4)
    assert b > a > fm.penalty_12(np.array([0.45]), 1.0, 0.4)[0]


def test_leader_cost_terms():
    members = [fm.Member(0, -0.5, 0), fm.Member(0, 0.5, 0)]
    pl = fm.FormationPlanner(
        members, [C.CircleObstacle((50.0, 50.0), 0.5)], fm.FormationParams(n_short=2, n_long=2)
    )
    X = pl.initial_guess(np.array([0, 0, -1, 0.0]), np.array([5.0, 0, -1]))
    # obstacle far away: the cost is alpha * sum(delta) alone
    c = pl.leader_cost(X[None], np.array([0, 0, -1, 0.0]))[0]
    assert c == pytest.approx(pl.prm.alpha * X[-2:].sum())


def test_follower_cost_tracking_term():
    pl = fm.FormationPlanner([fm.Member()], [], fm.FormationParams(n_short=3, beta=2.0))
    x0 = np.array([[0.0, 0.0, -1.0, 0.0]])
    U = np.r_[np.full(3, 1.0), np.zeros(3), np.zeros(3)][None]  # 1 m/s north for 0.3 s
    des = np.array([[[0.1, 0, -1], [0.2, 0, -1], [0.3, 0, -1.0]]])
    c, _ = pl.followers_cost(U, x0, des, np.zeros((1, 3)))
    assert c[0] == pytest.approx(0.0, abs=1e-18)
    des2 = des + np.array([0.0, 0.1, 0.0])  # 10 cm to the side at each step, heading off by 0.1 rad
    c, _ = pl.followers_cost(U, x0, des2, np.full((1, 3), 0.1))
    assert c[0] == pytest.approx(2.0 * (3 * 0.01 + 3 * 0.01))


def test_followers_pair_constraint_and_term():
    # two members 0.7 m apart flying north side by side: pair g = 0.7 - d_safe; the pair term
    # of (12) is zero beyond d_safe + margin (0.6 + 0.1) and positive closer
    prm = fm.FormationParams(n_short=2, d_safe_m=0.6, pair_margin_m=0.1, beta=0.0)
    pl = fm.FormationPlanner([fm.Member(0, -0.35), fm.Member(0, 0.35)], [], prm)
    x0 = np.array([[0.0, -0.35, -1.0, 0.0], [0.0, 0.35, -1.0, 0.0]])
    U = np.tile(np.r_[np.full(2, 1.0), np.zeros(4)], 2)[None]
    des = np.zeros((2, 2, 3))
    c, g = pl.followers_cost(U, x0, des, np.zeros((2, 2)))
    assert g[0, -1] == pytest.approx(0.1) and c[0] == pytest.approx(0.0)
    x0[1, 1] = 0.3  # 0.65 m apart: inside the margin
    c, g = pl.followers_cost(U, x0, des, np.zeros((2, 2)))
    r_s, r_a = 0.7, 0.55
    assert g[0, -1] == pytest.approx(0.05)
    assert c[0] == pytest.approx(2 * ((0.65 - r_s) / (0.65 - r_a)) ** 2)


def test_shape_scale_hand_worked():
    # leader at the origin heading north; members from q = -1.2 to +1.2; circle of r = 0.5
    # 2 m east: the hull's right end may reach 2 - 0.5 - c_req(0.5) = 1.0 -> sigma = 1/1.2
    cs, rs = np.array([[0.0, 2.0]]), np.array([0.5])
    pos, th = np.array([[0.0, 0.0, -1.0]]), np.array([0.0])
    s = C.shape_scale(pos, th, -1.2, 1.2, cs, rs, 0.5, 0.5)
    assert s[0] == pytest.approx(1.0 / 1.2)
    # 1.5 m ahead of the leader and 1 m east: e = 1.5 >= r + c_req -> no compression
    s = C.shape_scale(pos, th, -1.2, 1.2, np.array([[1.5, 1.0]]), rs, 0.5, 0.5)
    assert s[0] == 1.0
    # obstacle covering the leader's own line point -> sigma_min
    s = C.shape_scale(pos, th, -1.2, 1.2, np.array([[0.3, 0.2]]), rs, 0.5, 0.6)
    assert s[0] == 0.6
    # the compressed hull keeps exactly c_req
    d = C.hull_clearance(pos, th, -1.2 / 1.2, 1.2 / 1.2, cs, rs)
    assert d[0, 0] == pytest.approx(0.5)


def test_sigma_floor_and_smoothing():
    line = [fm.Member(0, -1.2), fm.Member(0, 0.0), fm.Member(0, 1.2)]
    assert fm.sigma_floor(line, 0.7, 0.5) == pytest.approx(0.7 / 1.2)
    tri = [fm.Member(0, 0, 1.0), fm.Member(0, -0.75), fm.Member(0, 0.75)]
    assert fm.sigma_floor(tri, 0.7, 0.3) == pytest.approx(0.7 / 1.5)  # the top pair never binds
    assert fm.sigma_floor(tri, 0.7, 0.5) == 0.5
    s = np.arange(0.0, 6.0, 0.5)
    raw = np.where((s >= 3.0) & (s <= 3.5), 0.6, 1.0)
    out = fm.smooth_sigma(s, raw, -0.5, 1.0, 0.2)
    assert np.all(out <= raw + 1e-12)
    assert np.all(np.abs(np.diff(out)) <= 0.2 * 0.5 + 1e-12)  # at most 0.2 per metre
    assert out[0] == 1.0 and out[-1] == 1.0
    np.testing.assert_allclose(out[s >= 3.0][:2], 0.6)
    assert out[2] == pytest.approx(0.6 + 0.2 * 2.0)  # 2 m before the passage


def test_desired_heading_follows_the_shape_change():
    # straight leader heading north, sigma decreasing by 0.25 per metre: a member at q = -1.2
    # moves right (east) by 0.3 per metre of path -> heading atan(0.3) to the right
    lead = np.array([[[0.0, 0.0, -1.0, 0.0, 0.8, -0.25, 0.0]]])
    pos, th = fm.desired_states(lead, [fm.Member(0, -1.2)])
    np.testing.assert_allclose(pos[0, 0], [0.0, -0.96, -1.0])
    assert th[0, 0] == pytest.approx(math.atan(0.3))
    pos, th = fm.desired_states(lead, [fm.Member(0, 1.2, 0.5)])
    np.testing.assert_allclose(pos[0, 0], [0.0, 0.96, -1.5])
    assert th[0, 0] == pytest.approx(-math.atan(0.3))


def _line_planner(**kw):
    members = [fm.Member(0, -1.2), fm.Member(0, 0.0), fm.Member(0, 1.2)]
    obs = [C.CircleObstacle((4.0, 0.3), 0.6), C.CircleObstacle((6.5, -2.5), 0.5)]
    return fm.FormationPlanner(members, obs, fm.FormationParams(**kw))


def test_compiled_kernels_match_the_numpy_reference():
    rng = np.random.default_rng(3)
    pl = _line_planner()
    x0, tg = np.array([0.0, 0.0, -1.0, 0.1]), np.array([8.0, 0.5, -1.0])
    X = pl.initial_guess(x0, tg)[None] + rng.normal(0, 0.05, (12, 3 * pl.S + pl.prm.n_long))
    f, g = pl.leader_eval(X, x0, tg, 0.5)
    np.testing.assert_allclose(f, pl.leader_cost(X, x0), rtol=1e-10)
    np.testing.assert_allclose(g, pl.leader_constraints(X, x0, tg, 0.5), atol=1e-10)
    # derivatives with reused segment prefixes == the plain batched forward differences
    hs = np.full(X.shape[1], 1e-6)
    a = pl.leader_fd(X[0], hs, x0, tg, 0.5)
    b = fm.batched_fd(lambda B: pl.leader_eval(B, x0, tg, 0.5))(X[0], hs)
    for u, v in zip(a, b, strict=True):
        np.testing.assert_allclose(u, v, rtol=1e-7, atol=1e-6)
    N = pl.prm.n_short
    x0s = np.array([[0, -1.2, -1, 0], [0, 0, -1, 0], [0, 1.2, -1, 0.0]])
    des = np.stack([x0s[:, :3] + [0.1 * (j + 1), 0, 0] for j in range(N)], 1)
    U = pl.track_guess(x0s, des)[None] + rng.normal(0, 0.1, (8, 9 * N))
    fa, ga = pl.followers_eval(U, x0s, des, np.zeros((3, N)))
    fb, gb = pl.followers_cost(U, x0s, des, np.zeros((3, N)))
    np.testing.assert_allclose(fa, fb, rtol=1e-10)
    np.testing.assert_allclose(ga, gb, atol=1e-12)


def test_short_run_replayed_has_no_violations():
    cam = C.Camera.facing("forward", 120, 90)
    members = [
        fm.Member(0, 0, 0, (cam,)),
        fm.Member(1.0, -0.6, 0, (cam,)),
        fm.Member(1.0, 0.6, 0, (cam,)),
    ]
    obstacles = [C.CircleObstacle((2.5, 1.6), 0.4)]
    pl = fm.FormationPlanner(members, obstacles, fm.FormationParams(mpc_maxiter=3))
    run = fm.fly_formation(
        pl, np.array([0.0, 0.0, -1.0, 0.0]), [(4.0, 0.0, -1.0)], 0.5, max_time_s=20.0
    )
    assert run.legs_reached == [True]
    lim = C.LocalizationLimits(
        range_soft_m=2.5,
        range_hard_m=3.0,
        safety_inner_m=0.5,
        safety_outer_m=0.7,
        topology="connected",
    )
    sens = C.SwarmSensors(tuple(m.cameras for m in members))
    P, Y = fm.replay_through_model(run)
    ev = fm.evaluate(run, pl, obstacles, lim, sens, P, Y)
    assert ev["obstacle_violations"] == 0 and ev["collisions"] == 0
    assert ev["min_distance_m"] >= pl.prm.d_safe_m
    assert ev["min_clearance_m"] > 0
    assert ev["visibility_fraction"] >= 0.98
    assert np.abs(P - run.members).max() < 0.2  # the model tracks the plan closely


def test_narrow_passage_changes_shape_only_there():
    from gcs.config import load_scenario
    from gcs.planners import runner

    root = __import__("pathlib").Path(__file__).resolve().parents[2]
    cfg = load_scenario(root / "hil_configs" / "scenarios" / "formation_passage.toml")
    r = runner.run_formation(cfg)
    assert r["reached_target"] and r["obstacle_violations"] == 0 and r["collisions"] == 0
    assert r["visibility_fraction"] >= 0.98
    north = np.asarray(r["trajectories"]["leader_m"])[:, 0]
    sig = np.asarray(r["trajectories"]["sigma"])
    in_gap = np.abs(north - 6.0) < 0.3
    assert sig[in_gap].max() < 0.8  # the 2.4 m line cannot keep r_s in the 2.6 m gap
    far = np.abs(north - 6.0) > 3.5
    assert np.all(sig[far] == 1.0)  # the shape is the desired one away from the wall
    # members never closer than the safety distance, the line recovers after the wall
    M = np.asarray(r["trajectories"]["members_m"])
    assert np.linalg.norm(M[0, -1] - M[2, -1]) == pytest.approx(2.4, abs=0.1)


def test_flight_geometry_check_uses_the_real_mountings():
    # the paper's triangle: a down camera (0.1 m below its body) above two side ones with
    # up-facing patterns (0.12 m above theirs); at h = 1.0 m, q = 0.75 m the centres are 36.9 deg
    # off the camera axis, camera -> pattern 43.9 deg: beyond the 41.5 deg half FOV
    from gcs.errors import UsageError
    from gcs.experiments import flight_formation as ff
    from gcs.experiments.flights import FollowTree

    sens = C.SwarmSensors(
        (
            (C.Camera.facing("down"),),
            (C.Camera.facing("right"),),
            (C.Camera.facing("left"),),
        )
    )
    tree = FollowTree([2, None, 1], ["up", "right", "up"])
    names = ["top", "left", "right"]
    cams = ["down", "right", "left"]

    def mem(h):
        return np.array([[0, 0, -1 - h, 0], [0, -0.75, -1, 0], [0, 0.75, -1, 0]], float)

    with pytest.raises(UsageError, match=r"top's down camera sees right's pattern 43\.9 deg"):
        ff.check_follow_views(mem(1.0), 0.0, tree, cams, sens, names, "x.toml")
    ff.check_follow_views(mem(1.5), 0.0, tree, cams, sens, names, "x.toml")  # 30.4 deg: fine
    # the margin: 30.4 deg passes a 10 deg margin (31.5) but not 12 deg (29.5)
    ff.check_follow_views(mem(1.5), 0.0, tree, cams, sens, names, "x.toml", margin_deg=10)
    with pytest.raises(UsageError):
        ff.check_follow_views(mem(1.5), 0.0, tree, cams, sens, names, "x.toml", margin_deg=12)


def test_turnaround_plan_reaches_the_target_from_the_first_start(monkeypatch):
    # the line (q = +-1.2 m): v_L,max = 0.61 m/s, k_L,max = 0.54 1/m.  Back from 8 m north
    # while heading north: ~8 m + a half turn (5.9 m) do not fit into N dt + M 4 s at 0.8 v_max
    # (~8.1 m), so the leg's long steps may be longer and the first start is feasible
    members = [fm.Member(0, q, 0) for q in (-1.2, 0.0, 1.2)]
    pl = fm.FormationPlanner(members, [])
    x0, tg = np.array([8.0, 0.0, -1.0, 0.0]), np.array([0.0, 0.0, -1.0])
    L = pl._pursuit_length(x0, tg)
    assert pytest.approx(8.0 + math.pi / pl.kmax) == L
    need = (L / (0.8 * pl.vmax) - 0.6) / 4
    assert pl.leg_delta_max(x0, tg) == pytest.approx(1.2 * need) and need > 4.0
    # a target within reach keeps the scenario's bound
    assert pl.leg_delta_max(np.array([0.0, 0.0, -1.0, 0.0]), np.array([3.0, 0, -1])) == 4.0
    calls = []
    real = fm._sqp
    monkeypatch.setattr(fm, "_sqp", lambda *a, **k: calls.append(1) or real(*a, **k))
    X = pl.plan_leader(x0, tg, 0.5)
    _, g = pl._leader_values(X, x0, tg, 0.5)
    assert g[0] >= -1e-3 and len(calls) == 1  # in the target region, one SLSQP run
    assert X[3 * pl.S :].max() > 4.0
    # a forced turn: the greedy start turning right (the long way for a left turn) ends facing
    # the target too
    Xr = pl.initial_guess(np.array([0.0, 0.0, -1.0, 0.0]), np.array([0.0, -3.0, -1.0]), turn=1)
    assert (
        Xr[2 * pl.S] > 0
        and pl.initial_guess(np.array([0.0, 0.0, -1.0, 0.0]), np.array([0.0, -3.0, -1.0]))[2 * pl.S]
        < 0
    )


def test_turnaround_blocked_the_short_way_plans_the_long_way_round():
    # formation_triangle's first turnaround (the virtual leader at the target 8 m north,
    # heading 27 deg west of north, back to the start): the short way round (left) leads the
    # hull over the no-fly zone at (6.5, -2.5) m.  With only the greedy start and its two bends
    # every start ended infeasible (hull clearance -0.18 m, the zone's constraint -0.63 m),
    # the MPC followed that plan through the zone and the members, held off it by their own
    # constraint, fell 4 m behind (offline visibility 95 %).  The forced turns of the
    # multi-start include the long way round (right), which is feasible.
    from gcs.config import load_scenario
    from gcs.planners import runner

    root = __import__("pathlib").Path(__file__).resolve().parents[2]
    cfg = load_scenario(root / "hil_configs" / "scenarios" / "formation_triangle.toml")
    _, pl, *_ = runner.formation_inputs(cfg)
    x0, tg = np.array([7.82, 0.57, -1.0, -0.48]), np.array([0.0, 0.0, -1.0])
    X = pl.plan_leader(x0, tg, 0.5)
    _, g = pl._leader_values(X, x0, tg, 0.5)
    assert g.min() >= -1e-3  # in the target region, every hull constraint kept
    ro = pl._leader_rollout(X[None], x0)
    hull = pl.hull_clearance_of(ro.pos[0], ro.th[0], pl.sigma_of(ro.pos[0], ro.th[0]))
    assert hull.min() >= pl.c_req - 0.05 - 1e-3
    assert X[2 * pl.S] > 0  # it turns right: the long way round


def _one(vertices, radius=0.0):
    obs = (
        [C.CircleObstacle(tuple(vertices), radius)]
        if radius
        else [C.PolygonObstacle(np.asarray(vertices, float))]
    )
    return C.obstacle_arrays(obs)


def test_polygon_distances_against_shapely():
    from shapely.geometry import LineString, Point, Polygon

    from gcs.planners import _formation_kernels as K

    rng = np.random.default_rng(3)
    # a convex pentagon given clockwise (the kernels get it counter-clockwise)
    v = np.array([[0.0, 0.0], [0.5, 1.5], [2.0, 2.0], [2.5, 0.5], [1.2, -0.8]])[::-1]
    ov, onv, orad = _one(v)
    poly = Polygon(v)
    for _ in range(200):
        p = rng.uniform(-2, 4, 2)
        d = K.obs_point_dist(p[0], p[1], ov, onv, orad, 0)
        ref = poly.exterior.distance(Point(p)) * (-1 if poly.contains(Point(p)) else 1)
        assert d == pytest.approx(ref, abs=1e-9)
        a, b = p, rng.uniform(-2, 4, 2)
        seg = LineString([a, b])
        ds = K.obs_seg_dist(a[0], a[1], b[0], b[1], ov, onv, orad, 0)
        if not seg.intersects(poly):
            assert ds == pytest.approx(seg.distance(poly), abs=1e-9)
        else:
            assert ds <= 1e-12  # overlapping: minus the penetration depth
        # where the line p + t n comes within c of the polygon: shapely's buffer (64-gon arcs)
        ang = rng.uniform(0, 2 * np.pi)
        n = np.array([np.cos(ang), np.sin(ang)])
        lo, hi = K.obs_line_interval(p[0], p[1], n[0], n[1], 0.4, ov, onv, orad, 0)
        inter = LineString([p - 20 * n, p + 20 * n]).intersection(poly.buffer(0.4, quad_segs=64))
        if inter.is_empty:
            assert lo > hi
        else:
            ts = [(np.asarray(c) - p) @ n for c in inter.coords]
            assert lo == pytest.approx(min(ts), abs=2e-3) and hi == pytest.approx(max(ts), abs=2e-3)
    # a cylinder through the same kernels: the closed forms
    ov, onv, orad = _one((1.0, 2.0), 0.5)
    assert K.obs_point_dist(1.0, 0.0, ov, onv, orad, 0) == pytest.approx(1.5)
    assert K.obs_seg_dist(0.0, 0.0, 2.0, 0.0, ov, onv, orad, 0) == pytest.approx(1.5)


def test_polygon_hand_worked():
    from gcs.planners import _formation_kernels as K

    ov, onv, orad = _one([[0, 0], [1, 0], [1, 1], [0, 1]])  # the unit square
    assert K.obs_point_dist(0.5, 0.5, ov, onv, orad, 0) == pytest.approx(-0.5)
    assert K.obs_point_dist(2.0, 2.0, ov, onv, orad, 0) == pytest.approx(math.sqrt(2))
    # a segment 0.2 m into the square from below (north = x): penetration depth 0.2
    assert K.obs_seg_dist(0.5, -1.0, 0.5, 0.2, ov, onv, orad, 0) == pytest.approx(-0.2)
    # across the whole square: depth 0.5 (pushed out sideways)
    assert K.obs_seg_dist(0.5, -1.0, 0.5, 2.0, ov, onv, orad, 0) == pytest.approx(-0.5)
    # the shape scale of a line formation (q = -1.2..1.2) at (0.5, -1.5) heading north, the
    # square 1.5 m to its right (east): the lateral line reaches r_s = 0.5 of it at t = 1.0
    s = K.sigma_at(0.5, -1.5, 0.0, -1.2, 1.2, ov, onv, orad, 0.5, 0.5)
    assert s == pytest.approx(1.0 / 1.2)
    # its enclosing circle (centre (0.5, 0.5), radius 0.707) would give (2 - 1.207) / 1.2
    cs, rs = C.circles_of([C.PolygonObstacle(np.array([[0, 0], [1, 0], [1, 1], [0, 1.0]]))])
    s_c = C.shape_scale(np.array([[0.5, -1.5, 0]]), np.array([0.0]), -1.2, 1.2, cs, rs, 0.5, 0.5)
    assert s_c[0] == pytest.approx(max(0.5, (2 - 0.5 - math.sqrt(0.5)) / 1.2))


def test_planner_uses_the_true_polygon_not_its_enclosing_circle():
    # a thin wall (4 m x 0.2 m) along the route, 0.9 m to the right of the straight line: its
    # enclosing circle (r = 2 m) would cover the line; the true distance leaves room
    wall = C.PolygonObstacle(np.array([[1.0, 0.9], [5.0, 0.9], [5.0, 1.1], [1.0, 1.1]]))
    members = [fm.Member(0, 0.0, 0)]
    pl = fm.FormationPlanner(members, [wall], fm.FormationParams(mpc_maxiter=3))
    run = fm.fly_formation(
        pl, np.array([0.0, 0.0, -1.0, 0.0]), [(6.0, 0.0, -1.0)], 0.5, max_time_s=30.0
    )
    assert run.legs_reached == [True]
    clear = pl.obstacle_clearance(run.members)[..., 0]
    assert clear.min() > pl.prm.r_a_m  # the member never came within r_a of the wall
    assert np.abs(run.members[:, 0, 1]).max() < 0.6  # no detour around a 2 m circle
    ev = fm.evaluate(run, pl, [wall], C.LocalizationLimits(topology="connected"), None)
    assert ev["obstacle_violations"] == 0
    assert ev["min_clearance_m"] == pytest.approx(clear.min())


def test_runner_with_a_polygon_no_fly_zone(tmp_path):
    # a scenario with a polygon no-fly zone through the runner (the --json dictionary and the
    # plot): the all-pairs visibility check must broadcast polygons as it does cylinders
    from gcs.config import load_scenario
    from gcs.experiments import planner_output

    root = __import__("pathlib").Path(__file__).resolve().parents[2]
    src = (root / "hil_configs" / "scenarios" / "formation_triangle.toml").read_text()
    src = src.replace("../vehicles/", str(root / "hil_configs" / "vehicles") + "/")
    src = src.replace(
        'kind = "cylinder"\ncenter_m = [4.0, 0.3]\nradius_m = 0.6',
        'kind = "polygon"\nvertices_m = [[3.4, 0.0], [4.6, -0.2], [4.8, 0.6], [3.6, 0.8]]',
    )
    src = src.replace(
        "targets_m = [[8.0, 0.5, -1.0], [0.0, 0.0, -1.0], [8.0, 0.5, -1.0], [0.0, 0.0, -1.0]]",
        "targets_m = [[7.0, 0.5, -1.0]]",
    )
    assert 'kind = "polygon"' in src and "[[7.0, 0.5, -1.0]]" in src
    scen = tmp_path / "poly.toml"
    scen.write_text(src)
    r = planner_output.plan_formation(load_scenario(scen), str(tmp_path / "p.png"))
    assert r["reached_target"] and r["obstacle_violations"] == 0 and r["collisions"] == 0
    assert r["min_clearance_m"] > 0 and r["visibility_fraction"] >= 0.98
    tr = r["trajectories"]
    T = len(tr["t_s"])
    assert np.shape(tr["members_m"]) == (3, T, 3) and np.shape(tr["members_yaw_rad"]) == (3, T)
    assert (tmp_path / "p.png").stat().st_size > 10_000


def test_compiled_rollout_matches_the_numpy_reference():
    rng = np.random.default_rng(5)
    B, S = 4, 7
    x0 = rng.normal(size=(B, 4))
    v, w = rng.uniform(0.1, 1.0, (B, S)), rng.uniform(-0.3, 0.3, (B, S))
    k = rng.uniform(-1.5, 1.5, (B, S))
    k[0, 2] = 0.0  # the straight-line limit
    dur = rng.uniform(0.05, 3.0, (B, S))
    for sub in (1, 3):
        a, b = fm.rollout(x0, v, w, k, dur, sub), fm.rollout_reference(x0, v, w, k, dur, sub)
        for f in ("pos", "th", "t", "s"):
            np.testing.assert_allclose(getattr(a, f), getattr(b, f), atol=1e-9)
    members = [fm.Member(0, q, 0) for q in (-1.2, 0.0, 1.2)]
    pl = fm.FormationPlanner(members, [C.CircleObstacle((4.0, 0.3), 0.6)])
    X = np.stack([pl.initial_guess(np.array([0, 0, -1, 0.2]), np.array([8, 0.5, -1.0]))] * 2)
    X[1, : pl.S] *= 0.7
    a = pl._leader_rollout(X, np.array([0, 0, -1, 0.2]))
    b = pl._leader_rollout_reference(X, np.array([0, 0, -1, 0.2]))
    for f in ("pos", "th", "t", "s"):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), atol=1e-9)
