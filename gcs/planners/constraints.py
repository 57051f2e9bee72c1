"""Localization constraints shared by the planners (paper Sect. 6, Fig. 23).

The visual relative localization (Sect. 3) only works when neighbours are within its range,
inside a camera's field of view, not hidden by an obstacle, and (for a flat printed pattern)
not at a too different heading.  Two safety zones around each MAV keep them from colliding and
out of each other's propeller wash.  All functions here are pure numpy over arrays with any
leading batch shape ``(..., n, 3)`` so that the PSO can check many candidate swarms at once.

Frames and units: positions are world NED [m] (z down, altitude = -z); yaw is the heading
[rad], 0 = north, positive clockwise seen from above; camera mountings are rotations from the
camera optical frame (x right, y down, z forward) to body FRD.  Roll and pitch are neglected
for the field-of-view test (the MAVs fly at small tilt; say so where it matters).

Choices where the paper is vague (written down here, used by every planner):

* A *link* i–j exists when d_ij <= range, at least one of the two sees the other in a camera
  (the paper's MAVs stabilise relative to a neighbour they see), the headings differ by at most
  ``max_heading_diff_rad`` and no obstacle cuts the segment between them (direct visibility).
* ``topology = "all"``: every pair must be linked (small swarms, the paper's 3 MAVs with the
  2.5 m limit between all of them); ``"connected"``: the link graph must be connected.
* Two range limits: ``range_soft_m`` (the weaker one, may be exceeded during a move) and
  ``range_hard_m`` (never); two safety zones: ``safety_outer_m`` (may be entered during a move)
  and ``safety_inner_m`` (never).  Before the next planning step the soft limits must hold.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from gcs.geometry import FACINGS


@dataclass(frozen=True)
class Camera:
    """One camera used for relative localization: its mounting and field of view.

    R_body_cam: 3x3 rotation, camera optical frame -> body FRD.
    fov_h_rad, fov_v_rad: full horizontal / vertical field of view [rad] (rectangular).
    """

    R_body_cam: np.ndarray
    fov_h_rad: float
    fov_v_rad: float

    @classmethod
    def facing(cls, name: str, fov_h_deg: float = 83.0, fov_v_deg: float = 59.0) -> Camera:
        """A camera looking along a named body direction (forward/backward/left/right/down/up).

        The defaults are the Caspa 752x480 lens of hil_configs/cameras (f ~ 425 px).
        """
        if name not in FACINGS:
            raise ValueError(f"unknown camera facing {name!r} (one of {', '.join(FACINGS)})")
        return cls(FACINGS[name], math.radians(fov_h_deg), math.radians(fov_v_deg))


@dataclass(frozen=True)
class CircleObstacle:
    """Vertical cylinder: centre (north, east) [m], radius [m], top altitude [m] above ground."""

    center: tuple[float, float]
    radius: float
    height: float = 1e9


@dataclass(frozen=True)
class PolygonObstacle:
    """Convex prism: vertices (north, east) [m] (any order of a convex polygon), top [m]."""

    vertices: np.ndarray
    height: float = 1e9


Obstacle = CircleObstacle | PolygonObstacle


@dataclass(frozen=True)
class LocalizationLimits:
    """Parameters of the localization and safety constraints (plain numbers; an adapter from
    the sensor model of gcs/vision can fill them later).

    range_soft_m: weaker relative-localization range limit [m] (may be broken temporarily).
    range_hard_m: hard range limit [m] (never broken).
    range_min_m: closest distance at which a pattern is still measured [m].
    safety_inner_m / safety_outer_m: safety-zone radii between MAV centres [m] (Fig. 23).
    max_heading_diff_rad: largest allowed |yaw_i - yaw_j| of linked MAVs [rad] (pi = no check).
    fov_check: require that one of the pair sees the other in a camera.
    visibility_check: require that no obstacle is between linked MAVs.
    topology: "all" pairs linked, or the link graph "connected".
    """

    range_soft_m: float = 2.5
    range_hard_m: float = 3.0
    range_min_m: float = 0.0
    safety_inner_m: float = 0.6
    safety_outer_m: float = 0.9
    max_heading_diff_rad: float = math.pi
    fov_check: bool = True
    visibility_check: bool = True
    topology: Literal["all", "connected"] = "all"

    def __post_init__(self) -> None:
        if not 0 < self.range_soft_m <= self.range_hard_m:
            raise ValueError("need 0 < range_soft_m <= range_hard_m")
        if not 0 <= self.safety_inner_m <= self.safety_outer_m:
            raise ValueError("need 0 <= safety_inner_m <= safety_outer_m")
        if self.safety_outer_m >= self.range_soft_m:
            raise ValueError("safety_outer_m must be smaller than range_soft_m")


@dataclass(frozen=True)
class SwarmSensors:
    """Per-vehicle cameras (a vehicle with an empty tuple sees nothing)."""

    cameras: tuple[tuple[Camera, ...], ...]

    @classmethod
    def uniform(cls, n: int, camera: Camera | None) -> SwarmSensors:
        return cls(tuple(((camera,) if camera is not None else ()) for _ in range(n)))

    @property
    def n(self) -> int:
        return len(self.cameras)


@dataclass
class ConstraintReport:
    """Result of :func:`check` for one swarm configuration (or a batch: arrays of shape (...)).

    Each field is True where the constraint holds.
    """

    inner_zone: np.ndarray
    outer_zone: np.ndarray
    range_hard: np.ndarray
    range_soft: np.ndarray
    localization: np.ndarray  # links by FOV/heading/visibility within the hard/soft range
    detail: dict[str, np.ndarray] = field(default_factory=dict)

    def hard_ok(self) -> np.ndarray:
        """What must hold at every instant: inner zone, hard range, localization (hard)."""
        return self.inner_zone & self.range_hard & self.localization

    def soft_ok(self) -> np.ndarray:
        """What must hold before the next planning step: everything with the soft limits."""
        return self.hard_ok() & self.outer_zone & self.range_soft & self.detail["links_soft"]


# ----------------------------------------------------------------------------------------------
# geometry


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Wrap angles to (-pi, pi] [rad]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2 * np.pi)


def pairwise_distances(p: np.ndarray) -> np.ndarray:
    """Distances between all MAVs: p (..., n, 3) [m] -> (..., n, n) [m]."""
    d = p[..., :, None, :] - p[..., None, :, :]
    return np.sqrt(np.einsum("...k,...k->...", d, d))


def off_diagonal(n: int) -> np.ndarray:
    return ~np.eye(n, dtype=bool)


def in_fov(p_obs: np.ndarray, yaw_obs: np.ndarray, camera: Camera, p_tgt: np.ndarray) -> np.ndarray:
    """True where ``p_tgt`` is inside ``camera``'s rectangular field of view.

    p_obs, p_tgt: (..., 3) world NED [m]; yaw_obs: (...) [rad] (roll/pitch neglected).
    """
    d = np.asarray(p_tgt, float) - np.asarray(p_obs, float)
    c, s = np.cos(yaw_obs), np.sin(yaw_obs)
    # world NED -> body FRD with yaw only: body = Rz(yaw)^T world
    bx = c * d[..., 0] + s * d[..., 1]
    by = -s * d[..., 0] + c * d[..., 1]
    bz = d[..., 2]
    b = np.stack([bx, by, bz], axis=-1)
    o = b @ camera.R_body_cam  # optical coordinates (R^T b, row form)
    z = o[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        ok = (
            (z > 1e-9)
            & (np.abs(o[..., 0]) <= z * math.tan(camera.fov_h_rad / 2))
            & (np.abs(o[..., 1]) <= z * math.tan(camera.fov_v_rad / 2))
        )
    return ok


def fov_margin(
    p_obs: np.ndarray, yaw_obs: np.ndarray, camera: Camera, p_tgt: np.ndarray
) -> np.ndarray:
    """Angular margin [rad] of ``p_tgt`` inside ``camera``'s rectangular field of view:
    ``min(h/2 − |atan2(x, z)|, v/2 − |atan2(y, z)|)`` of the target in the optical frame
    (x right, y down, z forward), so >= 0 exactly where :func:`in_fov` holds (negative outside,
    by the angle still to turn; behind the camera < h/2 − pi/2 < 0).  Same frames and the same
    neglect of roll/pitch as :func:`in_fov`; arrays broadcast as there."""
    d = np.asarray(p_tgt, float) - np.asarray(p_obs, float)
    c, s = np.cos(yaw_obs), np.sin(yaw_obs)
    bx = c * d[..., 0] + s * d[..., 1]
    by = -s * d[..., 0] + c * d[..., 1]
    b = np.stack([bx, by, np.broadcast_to(d[..., 2], bx.shape)], axis=-1)
    o = b @ camera.R_body_cam
    m = np.minimum(
        camera.fov_h_rad / 2 - np.abs(np.arctan2(o[..., 0], o[..., 2])),
        camera.fov_v_rad / 2 - np.abs(np.arctan2(o[..., 1], o[..., 2])),
    )
    return np.where(o[..., 2] > 1e-9, m, np.minimum(m, -1e-9))


def yaw_grid_margins(
    paths: np.ndarray, yaws: np.ndarray, sensors: SwarmSensors
) -> np.ndarray:  # fmt: skip
    """M[s, i, k, j]: margin [rad] (:func:`fov_margin`, best camera of i) of MAV j in MAV i's
    cameras when i has the yaw ``yaws[i, k]``, for the configurations ``paths`` (S, n, 3) NED
    [m] (e.g. samples along a move); +inf on the diagonal, -inf for a MAV without cameras."""
    paths = np.asarray(paths, float)
    S, n, _ = paths.shape
    yaws = np.asarray(yaws, float)
    out = np.full((S, n, yaws.shape[-1], n), -np.inf)
    for i in range(n):
        p_i = paths[:, i][:, None, None, :]  # (S, 1, 1, 3)
        p_j = paths[:, None, :, :]  # (S, 1, n, 3)
        y = yaws[i][None, :, None]  # (1, K, 1)
        for cam in sensors.cameras[i]:
            out[:, i] = np.maximum(out[:, i], fov_margin(p_i, y, cam, p_j))
        out[:, i, :, i] = np.inf
    return out


@dataclass
class ViewYaws:
    """Result of :func:`view_yaws`: ``profile`` (S, n) yaw set-points [rad] (continuous from
    the current yaws) along the S path samples, ``margin`` (n, n) the worst margin [rad] of j in
    i's cameras over the turn and the path (+inf on the diagonal), ``needed`` (n, n) the
    neighbours each MAV was asked to keep in view, ``tracked`` (n,) the MAVs whose yaw changes
    along the path (no single yaw kept their neighbours in view)."""

    profile: np.ndarray
    margin: np.ndarray
    needed: np.ndarray
    tracked: np.ndarray

    def linked(self) -> np.ndarray:
        """(n, n): the pair is kept in view by at least one of the two (margin >= 0)."""
        s = self.margin >= 0
        return s | s.T


def view_yaws(
    paths: np.ndarray,
    yaw_now: np.ndarray,
    sensors: SwarmSensors,
    cap_rad: float = math.radians(10.0),
    grid_rad: float = math.radians(2.0),
    turn_weight: float = 0.05,
    max_track_rad: float = math.radians(90.0),
    max_combinations: int = 4096,
) -> ViewYaws:
    """Yaw set-points that keep the neighbours in the cameras' view through a move (our
    construction for the tangible FSS flight; docs/PLANNERS.md "Flights in the simulator").

    paths: (S, n, 3) NED [m], the swarm's configurations along the move (S >= 1, the first =
    where the vehicles are now: each first turns there from ``yaw_now`` (n,) [rad], the short
    way, then moves); yaws are tried on a grid of ``grid_rad`` around each current yaw.

    * each MAV i first takes the **one** yaw for the whole move that maximises
      ``min(worst margin over its needed neighbours, over the turn and every path sample,
      cap_rad) − turn_weight·|turn|`` — i.e. among the yaws that keep every neighbour at least
      ``cap_rad`` inside the field of view, the smallest turn; else the best worst margin
      (a turn costs margin only at ``turn_weight`` rad per rad: a tie-break);
    * needed neighbours: each MAV may keep all its neighbours in view or only one of them
      (the middle MAV of a near line cannot see both: a link needs one of the two, module
      docstring); of all the combinations (n^n, at most ``max_combinations``; beyond, every
      MAV keeps all) the one whose worst-covered pair has the largest margin (capped at
      ``cap_rad``) wins, ties to more directed views (the visual anchor uses them all), then
      to smaller turns; a MAV then *needs* the neighbours of its option that do not see it;
    * a MAV whose needed neighbours no single yaw keeps in view over the whole path, but a
      yaw per sample would, **tracks**: per sample the same rule from the previous sample's
      yaw, each step at most ``max_track_rad / (S − 1)`` (a continuous profile, at most
      ``max_track_rad`` over the move; the caller must leave the vehicle time to turn:
      :func:`profile_rate`).
    """
    paths = np.asarray(paths, float)
    S, n, _ = paths.shape
    y0 = np.asarray(yaw_now, float)
    K = max(8, round(2 * math.pi / grid_rad))
    off = (np.arange(K) - K // 2) * (2 * math.pi / K)  # turn offsets [-pi, pi), 0 at K // 2
    cand = y0[:, None] + off[None, :]
    M = yaw_grid_margins(paths, cand, sensors)  # (S, n, K, n)
    c0 = K // 2
    sweep = np.empty_like(M[0])  # the worst margin while turning to k at the first sample
    sweep[:, c0:] = np.minimum.accumulate(M[0, :, c0:], axis=1)
    sweep[:, : c0 + 1] = np.minimum.accumulate(M[0, :, c0::-1], axis=1)[:, ::-1]
    # a neighbour out of view at the current yaw cannot be lost by the turn: only its end counts
    sweep = np.where(M[0, :, c0 : c0 + 1, :] >= 0, sweep, M[0])
    Pm = np.minimum(M.min(axis=0), sweep)  # (n, K, n) one yaw over turn + path
    turn = turn_weight * np.abs(off)
    od = off_diagonal(n)
    need = od.copy()

    def score(i: int, m: np.ndarray) -> np.ndarray:  # m (K, n) -> (K,)
        js = need[i]
        if js.any():
            return m[:, js].min(axis=1)
        return np.where(od[i][None, :], m, -np.inf).max(axis=1)  # the best-seen neighbour

    # options per MAV: keep all neighbours in view, or one of them; every combination of the
    # options (n^n, at most max_combinations) is scored by its worst-covered pair (a link needs
    # one of the two), then the directed views kept (the visual anchor), then the turns
    opts: list[list[tuple[np.ndarray, int]]] = []
    for i in range(n):
        sets = [od[i]] + [np.eye(n, dtype=bool)[j] for j in range(n) if j != i]
        row = []
        for js in sets:
            need[i] = js
            row.append((js, int(np.argmax(np.minimum(score(i, Pm[i]), cap_rad) - turn))))
        opts.append(row)
    combos = itertools.product(*[range(len(o)) for o in opts])
    if math.prod(len(o) for o in opts) > max_combinations:
        combos = iter([tuple(0 for _ in range(n))])  # large swarms: every MAV keeps all in view
    iu, ju = np.triu_indices(n, 1)
    best: tuple[tuple[float, int, float], tuple[int, ...]] | None = None
    for combo in combos:
        ks = np.array([opts[i][c][1] for i, c in enumerate(combo)])
        m = Pm[np.arange(n), ks]  # (n, n)
        cover = np.maximum(m[iu, ju], m[ju, iu])
        worst = float(np.minimum(cover, cap_rad).min()) if len(iu) else 0.0
        # lexicographic: the worst pair (1 deg steps), the directed views, the turns
        val = (
            math.floor(worst / math.radians(1.0)),
            int((m[od] >= 0).sum()),
            -float(turn[ks].sum()),
        )
        if best is None or val > best[0]:
            best = (val, combo)
    assert best is not None
    k_sel = np.array([opts[i][c][1] for i, c in enumerate(best[1])])
    for i, c in enumerate(best[1]):
        sees_me = np.array([j != i and Pm[j, k_sel[j], i] >= 0 for j in range(n)])
        need[i] = opts[i][c][0] & ~sees_me  # what i itself must keep (for the tracking)
    profile = np.repeat(cand[np.arange(n), k_sel][None, :], S, axis=0)
    margin = Pm[np.arange(n), k_sel]  # (n, n)
    tracked = np.zeros(n, dtype=bool)
    for i in range(n):
        if S < 2 or score(i, Pm[i])[k_sel[i]] >= 0:
            continue
        # a yaw per sample: from the first sample's best (with the turn), then step by step
        k = int(np.argmax(np.minimum(score(i, sweep[i]), cap_rad) - turn))
        ks = [k]
        for s in range(1, S):
            step = np.abs(off - off[k])
            reach = np.where(step <= max_track_rad / (S - 1) + 1e-9, -turn_weight * step, -np.inf)
            k = int(np.argmax(np.minimum(score(i, M[s, i]), cap_rad) + reach))
            ks.append(k)
        mt = np.minimum(sweep[i, ks[0]], np.min(M[np.arange(S), i, ks], axis=0))
        if score(i, mt[None, :])[0] > score(i, margin[i][None, :])[0]:
            profile[:, i] = np.unwrap(cand[i, ks])
            margin[i] = mt
            tracked[i] = True
    margin = np.where(od, margin, np.inf)
    return ViewYaws(profile, margin, need, tracked)


def links_possible(
    paths: np.ndarray,
    sensors: SwarmSensors,
    topology: str = "all",
    grid_rad: float = math.radians(5.0),
) -> bool:
    """True when at every configuration of ``paths`` (S, n, 3) NED [m] the links of the
    ``topology`` are *possible* by the cameras: each needed pair has a yaw of one of the two
    (on a ``grid_rad`` grid) that sees the other — what no yaw can fix, e.g. a height
    difference beyond the vertical FOV at their horizontal distance (ranges are not tested)."""
    paths = np.asarray(paths, float)
    n = paths.shape[-2]
    if n < 2:
        return True
    K = max(8, round(2 * math.pi / grid_rad))
    grid = np.broadcast_to(np.linspace(-math.pi, math.pi, K, endpoint=False), (n, K))
    best = yaw_grid_margins(paths, grid, sensors).max(axis=2)  # (S, n, n)
    L = (best >= 0) | (np.swapaxes(best, 1, 2) >= 0)
    return bool(np.all(_topology_ok(L & off_diagonal(n), topology)))


def profile_rate(profile: np.ndarray) -> float:
    """Largest yaw change per unit path parameter [rad] of a :class:`ViewYaws` profile (S, n)
    sampled at s = 0, 1/(S−1), …, 1 (0 for a constant profile)."""
    p = np.asarray(profile, float)
    if len(p) < 2:
        return 0.0
    return float(np.abs(np.diff(p, axis=0)).max() * (len(p) - 1))


def sees_matrix(p: np.ndarray, yaw: np.ndarray, sensors: SwarmSensors) -> np.ndarray:
    """S[..., i, j] = MAV i sees MAV j in one of its cameras.  p (..., n, 3), yaw (..., n)."""
    n = p.shape[-2]
    out = np.zeros((*p.shape[:-2], n, n), dtype=bool)
    for i in range(n):
        for cam in sensors.cameras[i]:
            out[..., i, :] |= in_fov(p[..., i : i + 1, :], yaw[..., i : i + 1], cam, p)
    out &= off_diagonal(n)
    return out


def _segments_hit_circle(
    a: np.ndarray, b: np.ndarray, ob: CircleObstacle, margin: float = 0.0
) -> np.ndarray:
    """True where segment a-b (..., 3) NED passes within radius+margin of a cylinder below its top."""
    c = np.asarray(ob.center, float)
    a2, b2 = a[..., :2], b[..., :2]
    ab = b2 - a2
    L2 = np.einsum("...k,...k->...", ab, ab)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(L2 > 0, np.einsum("...k,...k->...", c - a2, ab) / L2, 0.0)
    t = np.clip(t, 0.0, 1.0)
    closest = a2 + t[..., None] * ab
    dist = np.linalg.norm(closest - c, axis=-1)
    alt = -(a[..., 2] + t * (b[..., 2] - a[..., 2]))
    return (dist < ob.radius + margin) & (alt < ob.height)


def _segments_hit_polygon(a: np.ndarray, b: np.ndarray, ob: PolygonObstacle) -> np.ndarray:
    """True where segment a-b (..., 3) intersects a convex prism (separating-axis test in 2D).

    The height test is conservative: the segment counts as blocked when it crosses the footprint
    and its lower end is below the top.
    """
    a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))  # (n,1,3) x (1,n,3)
    v = np.asarray(ob.vertices, float)
    edges = np.roll(v, -1, axis=0) - v
    normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1)
    seg = b[..., :2] - a[..., :2]
    seg_n = np.stack([-seg[..., 1], seg[..., 0]], axis=-1)
    separated = np.zeros(a.shape[:-1], dtype=bool)
    for k in range(len(v)):
        ax = normals[k]
        pv = v @ ax
        pa, pb = a[..., :2] @ ax, b[..., :2] @ ax
        separated |= (np.maximum(pa, pb) < pv.min()) | (np.minimum(pa, pb) > pv.max())
    pv = np.einsum("mk,...k->...m", v, seg_n)
    ps = np.einsum("...k,...k->...", a[..., :2], seg_n)
    separated |= (pv.max(axis=-1) < ps) | (pv.min(axis=-1) > ps)
    low_alt = np.minimum(-a[..., 2], -b[..., 2])
    return ~separated & (low_alt < ob.height)


def segment_blocked(a: np.ndarray, b: np.ndarray, obstacles: Sequence[Obstacle]) -> np.ndarray:
    """True where an obstacle cuts the segment a-b (direct visibility broken).  a, b (..., 3)."""
    out = np.zeros(np.broadcast_shapes(a.shape, b.shape)[:-1], dtype=bool)
    for ob in obstacles:
        if isinstance(ob, CircleObstacle):
            out |= _segments_hit_circle(a, b, ob)
        else:
            out |= _segments_hit_polygon(a, b, ob)
    return out


def point_obstacle_distance(p: np.ndarray, obstacles: Sequence[Obstacle]) -> np.ndarray:
    """Horizontal clearance [m] from points p (..., 3) to the nearest obstacle (negative inside).

    Points above an obstacle's top get +inf for that obstacle.
    """
    out = np.full(p.shape[:-1], np.inf)
    for ob in obstacles:
        alt = -p[..., 2]
        if isinstance(ob, CircleObstacle):
            d = np.linalg.norm(p[..., :2] - np.asarray(ob.center), axis=-1) - ob.radius
        else:
            d = convex_polygon_signed_distance(p[..., :2], np.asarray(ob.vertices, float))
        out = np.minimum(out, np.where(alt < ob.height, d, np.inf))
    return out


def convex_polygon_signed_distance(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Signed distance [m] from 2D points q (..., 2) to a convex polygon v (k, 2) (< 0 inside)."""
    k = len(v)
    area2 = np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1])
    if area2 < 0:
        v = v[::-1]
    best = np.full(q.shape[:-1], np.inf)
    inside = np.ones(q.shape[:-1], dtype=bool)
    for i in range(k):
        a, b = v[i], v[(i + 1) % k]
        e = b - a
        w = q - a
        t = np.clip((w @ e) / (e @ e), 0.0, 1.0)
        d = np.linalg.norm(w - t[..., None] * e, axis=-1)
        best = np.minimum(best, d)
        inside &= (e[0] * w[..., 1] - e[1] * w[..., 0]) >= 0
    return np.where(inside, -best, best)


def connected(adj: np.ndarray) -> np.ndarray:
    """True where the undirected graph with adjacency (..., n, n) bool is connected."""
    n = adj.shape[-1]
    reach = adj | np.eye(n, dtype=bool)
    r = reach.astype(np.int32)
    for _ in range(max(1, math.ceil(math.log2(max(n, 2))))):
        r = np.minimum(r @ r, 1)
    return r.all(axis=(-1, -2))


# ----------------------------------------------------------------------------------------------
# the check


def link_matrix(
    p: np.ndarray,
    yaw: np.ndarray,
    limits: LocalizationLimits,
    sensors: SwarmSensors | None,
    obstacles: Sequence[Obstacle] = (),
    range_m: float | None = None,
) -> np.ndarray:
    """L[..., i, j]: MAVs i and j are relatively localized (symmetric, see module docstring)."""
    n = p.shape[-2]
    rng = limits.range_hard_m if range_m is None else range_m
    d = pairwise_distances(p)
    L = (d <= rng) & (d >= limits.range_min_m) & off_diagonal(n)
    if limits.fov_check and sensors is not None:
        S = sees_matrix(p, yaw, sensors)
        L &= S | np.swapaxes(S, -1, -2)
    if limits.max_heading_diff_rad < math.pi:
        dy = np.abs(wrap_angle(yaw[..., :, None] - yaw[..., None, :]))
        L &= dy <= limits.max_heading_diff_rad
    if limits.visibility_check and obstacles:
        blocked = segment_blocked(p[..., :, None, :], p[..., None, :, :], obstacles)
        L &= ~blocked
    return L


def _topology_ok(L: np.ndarray, topology: str) -> np.ndarray:
    n = L.shape[-1]
    if n < 2:
        return np.ones(L.shape[:-2], dtype=bool)
    if topology == "all":
        return (L | np.eye(n, dtype=bool)).all(axis=(-1, -2))
    return connected(L)


def check(
    p: np.ndarray,
    yaw: np.ndarray,
    limits: LocalizationLimits,
    sensors: SwarmSensors | None = None,
    obstacles: Sequence[Obstacle] = (),
    range_pairs: str | None = None,
) -> ConstraintReport:
    """Check every constraint for swarm positions p (..., n, 3) NED [m] and yaws (..., n) [rad].

    range_pairs: which pairs the range limits apply to: "all" pairs, or "linked" (the
    connectivity requirement alone).  Default: follows ``limits.topology`` ("all" -> all pairs,
    "connected" -> only the topology test with the respective range).
    """
    p = np.asarray(p, float)
    yaw = np.asarray(yaw, float)
    n = p.shape[-2]
    d = pairwise_distances(p)
    od = off_diagonal(n)
    dmin = np.where(od, d, np.inf).min(axis=(-1, -2)) if n > 1 else np.full(p.shape[:-2], np.inf)
    inner = dmin >= limits.safety_inner_m
    outer = dmin >= limits.safety_outer_m
    L_hard = link_matrix(p, yaw, limits, sensors, obstacles, limits.range_hard_m)
    L_soft = L_hard & (d <= limits.range_soft_m)
    rp = range_pairs or ("all" if limits.topology == "all" else "linked")
    if rp == "all":
        dmax = np.where(od, d, 0.0).max(axis=(-1, -2)) if n > 1 else np.zeros(p.shape[:-2])
        r_hard = dmax <= limits.range_hard_m
        r_soft = dmax <= limits.range_soft_m
    else:
        r_hard = np.ones(p.shape[:-2], dtype=bool)
        r_soft = r_hard.copy()
    loc = _topology_ok(L_hard, limits.topology)
    links_soft = _topology_ok(L_soft, limits.topology)
    return ConstraintReport(
        inner_zone=inner,
        outer_zone=outer,
        range_hard=r_hard,
        range_soft=r_soft,
        localization=loc,
        detail={"links_soft": links_soft, "min_distance_m": dmin, "links": L_hard},
    )


# ----------------------------------------------------------------------------------------------
# obstacle distances of the formation hull (vertical prisms: cylinders and convex polygons)


def obstacle_arrays(obstacles: Sequence[Obstacle]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Obstacles for the compiled kernels (``_formation_kernels``): vertices (n_o, V, 2)
    (north, east) [m] counter-clockwise in that plane, vertex counts (n_o,), radii (n_o,) [m].
    A cylinder is its centre with its radius; a polygon its vertices with radius 0 — the true
    distance to the polygon, not an enclosing circle.  A polygon that is not convex (the
    config asks for convex ones) is replaced by its convex hull (conservative)."""
    polys: list[np.ndarray] = []
    rad: list[float] = []
    for ob in obstacles:
        if isinstance(ob, CircleObstacle):
            polys.append(np.asarray(ob.center, float).reshape(1, 2))
            rad.append(float(ob.radius))
        else:
            polys.append(convex_ccw(np.asarray(ob.vertices, float)))
            rad.append(0.0)
    V = max((len(v) for v in polys), default=1)
    ov = np.zeros((len(polys), V, 2))
    for i, v in enumerate(polys):
        ov[i, : len(v)] = v
    return ov, np.array([len(v) for v in polys], np.int64), np.array(rad, float)


def convex_ccw(v: np.ndarray) -> np.ndarray:
    """The convex hull of the vertices v (k, 2), counter-clockwise in the (north, east) plane
    (the polygon itself when it is convex; collinear vertices dropped)."""
    from scipy.spatial import ConvexHull

    return v[ConvexHull(v).vertices]  # scipy: counter-clockwise for 2-D hulls


def circles_of(obstacles: Sequence[Obstacle]) -> tuple[np.ndarray, np.ndarray]:
    """Obstacles as circles: centres (n_o, 2) NED [m], radii (n_o,) [m] (a polygon by its
    enclosing circle about the vertex mean).  Used only by the numpy reference functions
    below (:func:`point_clearance`, :func:`hull_clearance`, :func:`shape_scale`, the
    formation planner's ``leader_cost`` / ``followers_cost``), which are written for
    cylinders; the planner itself uses the true polygon distances of the kernels."""
    cs, rs = [], []
    for ob in obstacles:
        if isinstance(ob, CircleObstacle):
            cs.append(ob.center)
            rs.append(ob.radius)
        else:
            v = np.asarray(ob.vertices, float)
            c = v.mean(0)
            cs.append(tuple(c))
            rs.append(float(np.linalg.norm(v - c, axis=1).max()))
    return np.array(cs, float).reshape(-1, 2), np.array(rs, float)


def point_clearance(p: np.ndarray, cs: np.ndarray, rs: np.ndarray) -> np.ndarray:
    """Distance [m] from points (..., 2+) to each circle boundary: (..., n_o)."""
    return np.linalg.norm(p[..., None, :2] - cs, axis=-1) - rs


def hull_clearance(
    pos: np.ndarray,
    th: np.ndarray,
    qmin: float | np.ndarray,
    qmax: float | np.ndarray,
    cs: np.ndarray,
    rs: np.ndarray,
) -> np.ndarray:
    """Clearance [m] between each obstacle and the followers' hull projected onto the plane
    orthogonal to the trajectory (the lateral segment [qmin, qmax] through each sample; qmin,
    qmax scalars or shaped like th).  pos (..., 3), th (...) -> (..., n_o)."""
    nrm = np.stack([-np.sin(th), np.cos(th)], -1)  # right normal
    qmin = np.asarray(qmin, float)[..., None]
    qmax = np.asarray(qmax, float)[..., None]
    a = pos[..., :2] + qmin * nrm
    b = pos[..., :2] + qmax * nrm
    ab = (b - a)[..., None, :]
    ac = cs - a[..., None, :]
    L2 = np.maximum((ab**2).sum(-1), 1e-12)
    t = np.clip((ac * ab).sum(-1) / L2, 0.0, 1.0)
    closest = a[..., None, :] + t[..., None] * ab
    return np.linalg.norm(cs - closest, axis=-1) - rs


def shape_scale(
    pos: np.ndarray,
    th: np.ndarray,
    qmin: float,
    qmax: float,
    cs: np.ndarray,
    rs: np.ndarray,
    c_req: float,
    sigma_min: float,
) -> np.ndarray:
    """Lateral scale sigma (...) in [sigma_min, 1] of the hull [sigma qmin, sigma qmax] at
    samples pos (..., 3), th (...): the largest one keeping c_req [m] from every circle.

    Along the right normal n through the sample, circle l (centre offset t along n, distance
    e along the heading) reaches within c_req of the line on (t - a, t + a) with
    a = sqrt((r_l + c_req)^2 - e^2): entirely right of the leader -> sigma <= (t - a)/qmax,
    entirely left -> sigma <= (t + a)/qmin; covering the leader itself -> sigma_min.
    """
    nrm = np.stack([-np.sin(th), np.cos(th)], -1)
    dc = cs - pos[..., None, :2]  # (..., n_o, 2)
    t = (dc * nrm[..., None, :]).sum(-1)
    e2 = (dc**2).sum(-1) - t**2
    R = rs + c_req
    near = e2 < R**2
    a = np.sqrt(np.maximum(R**2 - e2, 0.0))
    right, left = t - a >= 0, t + a <= 0
    with np.errstate(divide="ignore", invalid="ignore"):
        s_r = np.where(qmax > 0, (t - a) / qmax if qmax > 0 else 1.0, 1.0)
        s_l = np.where(qmin < 0, (t + a) / qmin if qmin < 0 else 1.0, 1.0)
    s = np.where(~near, 1.0, np.where(right, s_r, np.where(left, s_l, sigma_min)))
    return np.maximum(np.minimum(s.min(-1) if s.shape[-1] else 1.0, 1.0), sigma_min)
