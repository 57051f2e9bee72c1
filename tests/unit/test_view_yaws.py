"""Neighbours kept in camera view (FSS flight): the FOV margin, the yaw set-points of
``constraints.view_yaws`` for the FSS flight, and the split visibility figures of
``gcs.experiments.flights.visibility_figures`` — hand-worked configurations."""

import math

import numpy as np

from gcs.experiments.flights import interval_mask, visibility_figures
from gcs.planners import constraints as C

CAM = C.Camera.facing("forward", 83.0, 59.0)  # the Caspa lens: half angles 41.5 / 29.5 deg
SENS = C.SwarmSensors.uniform(3, CAM)
LIM = C.LocalizationLimits(2.5, 2.8, 0.0, 0.6, 0.9)


def _deg(x):
    return np.degrees(x)


def test_fov_margin_hand_worked_and_agrees_with_in_fov():
    p = np.zeros(3)
    # 30 deg to the right, level: 41.5 - 30 = 11.5 deg horizontal margin (vertical 29.5)
    t = np.array([math.cos(math.radians(30)), math.sin(math.radians(30)), 0.0])
    assert abs(_deg(C.fov_margin(p, 0.0, CAM, t)) - 11.5) < 1e-9
    # 40 deg above straight ahead (NED: up = -z): 29.5 - 40 = -10.5 deg
    t = np.array([math.cos(math.radians(40)), 0.0, -math.sin(math.radians(40))])
    assert abs(_deg(C.fov_margin(p, 0.0, CAM, t)) + 10.5) < 1e-9
    # yawed 90 deg (east): a target east is on the axis
    assert abs(_deg(C.fov_margin(p, math.pi / 2, CAM, np.array([0.0, 2.0, 0.0]))) - 29.5) < 1e-9
    assert C.fov_margin(p, 0.0, CAM, np.array([-2.0, 0.0, 0.0])) < 0  # behind
    assert C.fov_margin(p, 0.0, CAM, p) < 0  # itself
    rng = np.random.default_rng(1)
    q = rng.uniform(-3, 3, (4000, 3))
    y = rng.uniform(-math.pi, math.pi, 4000)
    for cam in (CAM, C.Camera.facing("right", 90.0, 60.0), C.Camera.facing("down", 70.0, 50.0)):
        m = C.fov_margin(np.zeros(3), y, cam, q)
        np.testing.assert_array_equal(m >= 0, C.in_fov(np.zeros(3), y, cam, q))


def test_view_yaws_equilateral_triangle_sees_everyone_with_the_smallest_turn():
    # equilateral triangle, 1.5 m sides, level: each neighbour pair spans 60 deg < 83 deg
    p = np.array([[0.0, 0.0, -1.0], [1.5, 0.0, -1.0], [0.75, 1.5 * math.sqrt(3) / 2, -1.0]])
    vy = C.view_yaws(p[None], np.zeros(3), SENS)
    assert vy.linked().all() and not vy.tracked.any()
    m = vy.margin[C.off_diagonal(3)]
    assert _deg(m.min()) >= 10.0 - 2.0  # the 10 deg cap, on the 2 deg grid
    # vehicle 1 (neighbours at 0 and 60 deg) keeps its yaw 0 within 2 deg of the needed turn:
    # 0 deg sees the neighbour at 60 deg with 41.5 - 60 < 0, so it turns to 60 - 31.5 = 28.5
    assert abs(_deg(vy.profile[0, 0]) - 28.5) <= 2.0
    # every yaw keeps both neighbours in view at the end (and the check of the module agrees)
    assert C.check(p, vy.profile[-1], LIM, SENS).localization


def test_view_yaws_line_middle_vehicle_leaves_the_pair_to_its_neighbours():
    # three in a line (1.2 m apart): the middle one cannot see both (180 deg apart); the ends
    # see it and each other, so every pair is linked
    p = np.array([[0.0, 0.0, -1.0], [1.2, 0.0, -1.0], [2.4, 0.0, -1.0]])
    vy = C.view_yaws(p[None], np.array([0.0, 0.0, 0.0]), SENS)
    assert vy.linked().all()
    assert not vy.needed[1].any()  # both neighbours see the middle one
    assert C.check(p, vy.profile[0], LIM, SENS).localization
    assert abs(C.wrap_angle(vy.profile[0, 2] - math.pi)) < math.radians(45)  # the east end turned


def test_view_yaws_keeps_neighbours_in_view_during_the_turn():
    # vehicle 1 sees both neighbours near +-35 deg at yaw 0; a turn the long way would lose
    # them: the grid's turn sweep keeps every chosen yaw reachable without losing a neighbour
    p = np.array([[0.0, 0.0, -1.0], [1.5, -1.0, -1.0], [1.5, 1.0, -1.0]])
    vy = C.view_yaws(p[None], np.array([0.0, 2.5, -2.5]), SENS)
    assert vy.linked().all()
    for i in range(3):
        y0 = [0.0, 2.5, -2.5][i]
        for s in np.linspace(0, 1, 50):  # along the short-way turn
            yi = y0 + s * C.wrap_angle(vy.profile[0, i] - y0)
            for j in range(3):
                if j != i and C.fov_margin(p[i], y0, CAM, p[j]) >= 0:  # seen at the start
                    assert C.fov_margin(p[i], yi, CAM, p[j]) >= -1e-9, (i, j, s)


def test_view_yaws_tracks_when_no_single_yaw_holds_the_path():
    # vehicle 1 stays at the origin; its neighbours swing from north to east around it (a
    # quarter turn of the pair, 2 m away): no single yaw keeps both in view, a profile does
    S = 21
    a = np.linspace(0.0, math.pi / 2, S)
    paths = np.zeros((S, 3, 3))
    paths[:, :, 2] = -1.0
    for k, da in ((1, -0.35), (2, 0.35)):
        paths[:, k, 0] = 2.0 * np.cos(a + da)
        paths[:, k, 1] = 2.0 * np.sin(a + da)
    vy = C.view_yaws(paths, np.zeros(3), SENS)
    assert vy.tracked[0]
    assert vy.margin[0, 1] >= 0 and vy.margin[0, 2] >= 0
    for s in range(S):
        for j in (1, 2):
            assert C.fov_margin(paths[s, 0], vy.profile[s, 0], CAM, paths[s, j]) >= 0
    turned = vy.profile[-1, 0] - vy.profile[0, 0]
    # the pair (+-20 deg around its centre) may sit up to 41.5 - 20 - 10 = 11.5 deg off the axis
    # with the 10 deg margin: from 0 deg the profile lags by up to 2 x 11.5 deg of the 90 deg
    assert math.radians(90 - 2 * 11.5 - 2) <= turned <= math.radians(90 + 2)
    # each step at most max_track_rad / (S - 1): 90 deg over the move by default
    assert np.abs(np.diff(vy.profile[:, 0])).max() <= math.radians(90) / (S - 1) + 1e-9
    slow = C.view_yaws(paths, np.zeros(3), SENS, max_track_rad=math.radians(40))
    assert slow.profile[-1, 0] - slow.profile[0, 0] <= math.radians(40) + 1e-9
    assert slow.margin[0, 1:].min() < 0  # too slow to keep both in view: reported
    # the largest rate per unit path is at least the mean rate, the total turn
    assert C.profile_rate(vy.profile[:, :1]) >= abs(turned) - 1e-9
    assert abs(C.profile_rate(np.array([[0.0], [0.1], [0.3]])) - 0.4) < 1e-12
    assert C.profile_rate(np.zeros((5, 3))) == 0.0 and C.profile_rate(np.zeros((1, 3))) == 0.0


def test_view_yaws_cannot_beat_the_vertical_fov():
    # vehicle 3 is 1.0 m above vehicle 1 at 1.0 m horizontal distance: 45 deg > 29.5 deg, no
    # yaw of either sees the other
    p = np.array([[0.0, 0.0, -1.0], [0.0, 1.5, -1.0], [1.0, 0.0, -2.0]])
    vy = C.view_yaws(p[None], np.zeros(3), SENS)
    assert not vy.linked()[0, 2] and vy.linked()[0, 1]


def test_interval_mask_and_visibility_figures_split_and_causes():
    t = np.arange(0.0, 10.0, 0.5)  # 20 samples
    assert interval_mask(t, [(1.0, 2.0), (9.0, 99.0)]).sum() == 3 + 2
    tri = np.array([[0.0, 0.0, -1.0], [1.5, 0.0, -1.0], [0.75, 1.3, -1.0]])
    good = C.view_yaws(tri[None], np.zeros(3), SENS).profile[0]
    P = np.repeat(tri[None], len(t), axis=0)
    Y = np.repeat(good[None], len(t), axis=0)
    Y[10:14] = good + math.pi  # samples 10-13: every vehicle looks away ("yaw")
    P[14:16, 2, 2] = -2.0  # samples 14, 15: vehicle 3 1 m up at 1.5 m: 33.7 > 29.5 deg
    P[16:18, 2, :2] = [5.0, 5.0]  # samples 16, 17: beyond the hard range ("range")
    first = t < 5.0
    out = visibility_figures(t, P, Y, LIM, SENS, {"fraction": np.ones(20, bool),
                             "first": first, "empty": np.zeros(20, bool)},
                             instants=np.array([0.0, 5.2, 7.0, 99.0]), main="fraction")  # fmt: skip
    assert out["visibility_fraction"] == 12 / 20 and out["visibility_first"] == 1.0
    assert out["visibility_empty"] is None
    assert out["visibility_at_measurements"] == 1 / 3  # 0.0 linked, 5.0 and 7.0 not; 99 out
    lost = out["visibility_lost"]
    assert lost == {"range": 2 / 20, "geometry": 2 / 20, "yaw": 4 / 20}
    assert out["visibility_pairs"]["1-2"] == 16 / 20  # only the yaw samples break it


def test_links_possible_and_the_planner_path_check():
    from gcs.planners import fss

    # A and B swap sides 1 m apart in height: both ends see each other (1 m at 2 m: 26.6 deg
    # < 29.5 deg), mid-move they pass 0.3 m apart horizontally: no yaw sees the other
    p0 = np.array([[0.0, 0.15, -1.0], [2.0, -0.15, -2.0], [1.0, 2.0, -1.5]])
    p1 = np.array([[2.0, 0.15, -1.0], [0.0, -0.15, -2.0], [1.0, 2.0, -1.5]])
    assert C.links_possible(p0[None], SENS) and C.links_possible(p1[None], SENS)
    s = np.linspace(0, 1, 5)[:, None, None]
    assert not C.links_possible(p0[None] + s * (p1 - p0)[None], SENS)
    assert C.links_possible(np.repeat(p0[None], 3, 0), SENS, topology="connected")
    lim = C.LocalizationLimits(2.5, 2.8, 0.0, 0.6, 0.9)
    assert fss._path_hard_ok(p0, p1, lim)  # the distances alone allow the move
    assert not fss._path_hard_ok(p0, p1, lim, path_sensors=SENS)
    assert fss._path_hard_ok(p0, p0 + np.array([0.3, 0.0, 0.0]), lim, path_sensors=SENS)
