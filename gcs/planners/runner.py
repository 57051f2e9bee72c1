"""Adapters from a loaded scenario (gcs.config.ScenarioConfig) to the pure planners, and the
result dictionaries the CLI prints with ``--json`` (stable keys, SI units)."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from gcs.errors import UsageError
from gcs.planner_params import (
    CoverageScenarioParams,
    FormationScenarioParams,
    FssScenarioParams,
    LocalizationParams,
)
from gcs.planners import constraints as C
from gcs.planners.model import MavParams


def _need(cfg: Any, name: str) -> Any:
    where = str(cfg.source_file or cfg.name)
    if cfg.planner.name != name:
        raise UsageError(
            f"{where}: planner.name is {cfg.planner.name!r}, this command needs {name!r}"
        )
    return cfg.planner.typed_params()


def limits_of(lp: LocalizationParams) -> C.LocalizationLimits:
    return C.LocalizationLimits(
        range_soft_m=lp.range_soft_m,
        range_hard_m=lp.range_hard_m,
        range_min_m=lp.range_min_m,
        safety_inner_m=lp.safety_inner_m,
        safety_outer_m=lp.safety_outer_m,
        max_heading_diff_rad=math.radians(lp.max_heading_diff_deg),
        fov_check=lp.fov_check,
        visibility_check=lp.visibility_check,
        topology=lp.topology,
    )


def sensors_of(cfg: Any, lp: LocalizationParams, n: int) -> C.SwarmSensors:
    """Per-vehicle localization cameras: facing from params override or the vehicle's mount."""
    cams = []
    vehicles = cfg.resolved_vehicles
    for i in range(n):
        h, v = math.radians(lp.camera_fov_h_deg), math.radians(lp.camera_fov_v_deg)
        if i < len(lp.camera_facings):
            R = C.FACINGS[lp.camera_facings[i]]
        else:
            R = vehicles[i].camera.mount.R_body_cam if i < len(vehicles) else C.FACINGS["forward"]
        cams.append((C.Camera(np.asarray(R, float), h, v),))
    return C.SwarmSensors(tuple(cams))


def mav_of(cfg: Any, v_max: float = 1.0, a_max: float = 1.0) -> MavParams:
    v = cfg.resolved_vehicles[0]
    return MavParams.from_config(v.model, v.controller, v_max_m_s=v_max, a_max_m_s2=a_max)


def obstacles_of(cfg: Any) -> list[C.Obstacle]:
    out: list[C.Obstacle] = []
    for ob in list(cfg.world.obstacles) + list(cfg.world.no_fly_zones):
        if ob.kind == "cylinder":
            out.append(C.CircleObstacle(tuple(ob.center_m), float(ob.radius_m), ob.height_m))
        else:
            out.append(C.PolygonObstacle(np.asarray(ob.vertices_m, float), ob.height_m))
    return out


def initial_positions(cfg: Any) -> np.ndarray:
    return np.array([v.initial_position_m for v in cfg.vehicles], float)


# ----------------------------------------------------------------------------------------------


def fss_problem(cfg: Any) -> tuple[Any, ...]:
    """The scenario's FSS problem: (field, start positions, limits, tangible params, cameras,
    MAV model) — what both the tangible and the basic FSS are run on."""
    from gcs.planners import fss
    from gcs.planners.fields import SignalField, Transmitter

    prm: FssScenarioParams = _need(cfg, "fss")
    p0 = initial_positions(cfg)
    n = len(p0)
    fieldf = SignalField(
        tuple(Transmitter(t.position_m, t.power) for t in prm.transmitters),
        noise_rel=prm.noise_rel,
        noise_abs=prm.noise_abs,
    )
    tp = fss.TangibleParams(
        fss=fss.FssParams(
            n_fish=n,
            iterations=prm.iterations,
            step_ind_init=prm.step_ind_init,
            step_ind_final=prm.step_ind_final,
            step_vol_init=prm.step_vol_init,
            step_vol_final=prm.step_vol_final,
            w_scale=prm.w_scale,
            w_min=prm.w_min,
            stall_window=prm.stall_window,
            stall_rel_tol=prm.stall_rel_tol,
            stall_weight_tol=prm.stall_weight_tol,
            stall_min_iterations=prm.stall_min_iterations,
        ),
        lo_m=prm.box_min_m,
        hi_m=prm.box_max_m,
        dt_s=prm.motion.dt_s,
        rel_noise=prm.rel_noise,
        face_neighbours=prm.face_neighbours,
    )
    limits = limits_of(prm.localization)
    sensors = sensors_of(cfg, prm.localization, n)
    mav = mav_of(cfg, prm.motion.v_max_m_s, prm.motion.a_max_m_s2)
    return fieldf, p0, limits, tp, sensors, mav


def basic_fss_best(cfg: Any, rng_seed: int) -> np.ndarray:
    """Best cost per iteration of the basic FSS (dimensionless particles) on the scenario's
    map and start, with the random stream ``rng_seed`` — the reference of ``run_fss``."""
    from gcs.planners import fss

    fieldf, p0, _limits, tp, _sensors, _mav = fss_problem(cfg)
    res = fss.basic_fss_on_field(fieldf, p0, basic_params(tp), np.random.default_rng(rng_seed))
    return np.asarray(res.best_per_iteration, float)


def run_fss(cfg: Any) -> dict[str, Any]:
    """Tangible FSS vs basic FSS on the scenario's map and start: the result dictionary."""
    return solve_fss(cfg)[0]


def solve_fss(cfg: Any) -> tuple[dict[str, Any], Any, Any]:
    """:func:`run_fss`'s result (``files`` empty) with the tangible and the basic run
    (:class:`~gcs.planners.fss.TangibleResult`, :class:`~gcs.planners.fss.FssResult`) that
    ``gcs.experiments.planner_output`` writes as CSV and PNG."""
    from gcs.planners import fss

    prm: FssScenarioParams = _need(cfg, "fss")
    fieldf, p0, limits, tp, sensors, mav = fss_problem(cfg)
    t0 = time.perf_counter()
    tang = fss.tangible_fss(
        fieldf, p0, limits, tp, mav, sensors=sensors, rng=np.random.default_rng(cfg.seed)
    )
    basic = fss.basic_fss_on_field(fieldf, p0, basic_params(tp), np.random.default_rng(cfg.seed))
    plan_s = time.perf_counter() - t0
    # compared in the same number of iterations (the tangible run may stop on stagnation)
    basic_same = float(basic.best_per_iteration[max(tang.iterations, 1) - 1])
    ratio = tang.best_f / basic_same if basic_same > 0 else float("inf")
    res = {
        "planner": "fss",
        "scenario": cfg.name,
        "plan_s": plan_s,
        "iterations": prm.iterations,
        "best_cost": tang.best_f,
        "best_position_m": tang.best_x,
        "basic_best_cost": basic.best_f,
        "basic_best_position_m": basic.best_x,
        "basic_best_cost_same_iterations": basic_same,
        "iterations_flown": tang.iterations,
        "stop_reason": tang.stop_reason,
        "tangible_over_basic": ratio,
        "within_10_percent": bool(ratio <= 1.10),
        "cost_per_iteration": tang.min_per_iteration,
        "basic_cost_per_iteration": basic.min_per_iteration,
        "constraint_violations": int(tang.inner_violations + tang.hard_range_violations),
        "inner_zone_violations": tang.inner_violations,
        "hard_range_violations": tang.hard_range_violations,
        "collisions": int(tang.min_distance_m < 2 * mav.radius_m),
        "min_distance_m": tang.min_distance_m,
        "max_distance_m": tang.max_distance_m,
        "stops": tang.stops,
        "returns": tang.returns,
        "soft_limits_at_measurements": tang.soft_ok_at_measurements,
        "files": {},
        "note": "flown with the MAV model (8) in a pure planning simulation, not the simulator",
    }
    return res, tang, basic


def basic_params(tp: Any) -> Any:
    """The basic-FSS reference runs the full iteration budget (no stagnation stop), so that
    its curve can be compared at any iteration count."""
    from dataclasses import replace

    return replace(tp, fss=replace(tp.fss, stall_window=0))


def coverage_inputs(cfg: Any) -> tuple[Any, ...]:
    from shapely.geometry import Point

    from gcs.planners import coverage as cv

    prm: CoverageScenarioParams = _need(cfg, "coverage")
    where = str(cfg.source_file or cfg.name)
    if cfg.world.workspace_m is None:
        raise UsageError(f"{where}: world.workspace_m: the coverage planner needs a workspace")
    areas = [
        cv.Area(
            kind=a.kind,
            vertices=tuple(map(tuple, a.vertices_m)),
            center=tuple(a.center_m),
            radius=a.radius_m,
            priority=a.priority,
        )
        for a in prm.areas
    ]
    no_fly = []
    for z in cfg.world.no_fly_zones:
        if z.kind == "polygon":
            no_fly.append(z.vertices_m)
        else:  # a cylinder as its circumscribed 16-gon (convex)
            ring = Point(z.center_m).buffer(z.radius_m / math.cos(math.pi / 16), quad_segs=4)
            no_fly.append(list(ring.exterior.coords)[:-1])
    cmap = cv.build_map(cfg.world.workspace_m, areas, no_fly, prm.cell_m, prm.margin_m)
    cam = cv.Surveillance(
        math.radians(prm.footprint_fov_h_deg), math.radians(prm.footprint_fov_v_deg), prm.h_opt_m
    )
    n = len(cfg.vehicles)
    setup = cv.SwarmSetup(
        limits=limits_of(prm.localization),
        sensors=sensors_of(cfg, prm.localization, n),
        mav=mav_of(cfg, prm.motion.v_max_m_s, prm.motion.a_max_m_s2),
        alt_min_m=prm.alt_min_m,
        alt_max_m=prm.alt_max_m,
        yaw_rad=math.radians(prm.yaw_deg),
        dt_s=prm.motion.dt_s,
        plan_margin_m=prm.plan_margin_m,
        plan_fov_margin_rad=math.radians(prm.plan_fov_margin_deg),
    )
    pso = cv.PsoParams(
        n_particles=prm.particles,
        iterations=prm.iterations,
        c1=prm.c1,
        c2=prm.c2,
        v_max_frac=prm.v_max_frac,
        init_shape_noise_m=prm.init_shape_noise_m,
    )
    return prm, cmap, cam, setup, pso


def run_coverage(cfg: Any) -> dict[str, Any]:
    """The PSO coverage plan of the scenario: the result dictionary (with the missions)."""
    return solve_coverage(cfg)[0]


def solve_coverage(cfg: Any) -> tuple[dict[str, Any], Any, Any, Any, Any]:
    """:func:`run_coverage`'s result (``files`` empty) with the plan, map, camera footprint
    and swarm setup (:class:`~gcs.planners.coverage.CoveragePlan`, ``CoverageMap``,
    ``Surveillance``, ``SwarmSetup``) that ``gcs.experiments.planner_output`` plots."""
    from gcs.planners import coverage as cv

    _, cmap, cam, setup, pso = coverage_inputs(cfg)
    p0 = initial_positions(cfg)
    try:
        plan = cv.plan_coverage(p0, cmap, cam, setup, pso, np.random.default_rng(cfg.seed))
    except ValueError as e:
        raise UsageError(f"{cfg.source_file or cfg.name}: {e}") from None
    names = [v.name for v in cfg.resolved_vehicles]
    sysids = [v.sysid for v in cfg.resolved_vehicles]
    mission = cv.missions_json(plan, names, sysids, setup.yaw_rad, cfg.name)
    res = {
        "planner": "coverage",
        "scenario": cfg.name,
        "plan_s": plan.plan_s,
        "best_cost": plan.best_cost,
        "initial_cost": plan.extra["initial_cost"],
        "coverage_fraction": plan.coverage_fraction,
        "constraint_violations": plan.constraint_violations,
        "collisions": plan.collisions,
        "min_distance_m": plan.min_distance_m,
        "max_distance_m": plan.max_distance_m,
        "reverts": plan.reverts,
        "evaluations": plan.evaluations,
        "grid_cells": int(cmap.aoi.size),
        "best_cost_per_iteration": plan.best_per_iteration,
        "distribution_m": plan.best_x,
        "deployment_s": float(plan.segment_times_s.sum()),
        "missions": mission,
        "files": {},
    }
    return res, plan, cmap, cam, setup


def formation_inputs(cfg: Any) -> tuple[Any, ...]:
    from gcs.planners import formation as fm

    prm: FormationScenarioParams = _need(cfg, "formation")
    n = len(prm.members)
    sensors = sensors_of(cfg, prm.localization, n)
    members = [
        fm.Member(m.p_m, m.q_m, m.h_m, sensors.cameras[i]) for i, m in enumerate(prm.members)
    ]
    fp = fm.FormationParams(
        n_short=prm.n_short,
        n_long=prm.n_long,
        long_samples=prm.long_samples,
        delta_max_s=prm.delta_max_s,
        alpha=prm.alpha,
        beta=prm.beta,
        r_hull_m=prm.r_hull_m,
        r_s_m=prm.r_s_m,
        r_a_m=prm.r_a_m,
        v_max_m_s=prm.v_max_m_s,
        v_min_m_s=prm.v_min_m_s,
        k_max_1_m=prm.k_max_1_m,
        w_max_m_s=prm.w_max_m_s,
        initial_maxiter=prm.initial_maxiter,
        mpc_maxiter=prm.mpc_maxiter,
        follower_maxiter=prm.follower_maxiter,
        d_safe_m=prm.d_safe_m if prm.d_safe_m is not None else prm.localization.safety_inner_m,
        pair_margin_m=prm.pair_margin_m,
        sigma_min=prm.sigma_min,
        gamma=prm.gamma,
        clear_req_m=prm.clear_req_m,
    )
    obstacles = obstacles_of(cfg)
    planner = fm.FormationPlanner(members, obstacles, fp)
    return prm, planner, obstacles, limits_of(prm.localization), sensors


def formation_missions(
    times_s: np.ndarray,
    members_m: np.ndarray,
    members_yaw_rad: np.ndarray,
    names: list[str],
    sysids: list[int],
    scenario: str = "",
    sample_dt_s: float = 1.0,
) -> dict[str, Any]:
    """Each member's planned path as the mission a ground station uploads (the format of
    :func:`gcs.planners.coverage.missions_json`, docs/PLANNERS.md): a waypoint every
    ``sample_dt_s`` of plan time and the last one, positions world NED [m], heading [deg].

    ``members_m``: (members, steps, 3); ``members_yaw_rad``: (members, steps)."""
    t = np.asarray(times_s, float)
    if len(t) == 0:
        keep = np.zeros(0, int)
    else:
        marks = np.arange(t[0], t[-1], sample_dt_s)
        keep = np.unique(np.r_[np.searchsorted(t, marks), len(t) - 1])
    vehicles = []
    for i in range(len(members_m)):
        wps = [
            {
                "seq": k,
                "t_s": round(float(t[j]), 3),
                "position_m": [round(float(x), 3) for x in members_m[i][j]],
                "yaw_deg": round(math.degrees(float(members_yaw_rad[i][j])), 2),
                "hold_s": 0.0,
                "acceptance_radius_m": 0.2,
            }
            for k, j in enumerate(keep)
        ]
        vehicles.append({
            "name": names[i] if i < len(names) else f"mav{i + 1}",
            "sysid": int(sysids[i]) if i < len(sysids) else i + 1,
            "waypoints": wps,
        })  # fmt: skip
    return {
        "format": "gcs-mission/1",
        "planner": "formation",
        "scenario": scenario,
        "frame": "local_ned",
        "synchronized": True,
        "vehicles": vehicles,
    }


def run_formation(cfg: Any) -> dict[str, Any]:
    """The formation flight of the scenario, planned in a receding horizon and replayed
    through model (8): the result dictionary (with trajectories and missions)."""
    return solve_formation(cfg)[0]


def solve_formation(cfg: Any) -> tuple[dict[str, Any], Any, Any, Any]:
    """:func:`run_formation`'s result (``files`` empty) with the run, the planner and the
    scenario's formation parameters (:class:`~gcs.planners.formation.FormationRun`,
    ``FormationPlanner``, ``FormationScenarioParams``) that ``gcs.experiments.planner_output``
    plots."""
    from gcs.planners import formation as fm

    prm, planner, obstacles, limits, sensors = formation_inputs(cfg)
    x0 = np.r_[np.asarray(prm.leader_start_m, float), math.radians(prm.leader_yaw_deg)]
    run = fm.fly_formation(planner, x0, prm.targets_m, prm.target_radius_m, prm.max_time_s)
    planned = fm.evaluate(run, planner, obstacles, limits, sensors)
    P, Y = fm.replay_through_model(run, mav_of(cfg))
    replayed = fm.evaluate(run, planner, obstacles, limits, sensors, P, Y)
    mission = formation_missions(
        run.times_s, np.transpose(run.members, (1, 0, 2)), np.transpose(run.members_yaw),
        [v.name for v in cfg.resolved_vehicles], [v.sysid for v in cfg.resolved_vehicles],
        cfg.name,
    )  # fmt: skip
    res = {
        "planner": "formation",
        "scenario": cfg.name,
        "initial_plan_ms": run.initial_plan_ms,
        "step_ms_median": float(np.median(run.step_ms)) if len(run.step_ms) else None,
        "step_ms_p95": float(np.percentile(run.step_ms, 95)) if len(run.step_ms) else None,
        "step_cpu_ms_median": float(np.median(run.extra["step_cpu_ms"]))
        if len(run.step_ms)
        else None,
        "steps": len(run.step_ms),
        "obstacle_violations": replayed["obstacle_violations"],
        "min_clearance_m": replayed["min_clearance_m"],
        "collisions": replayed["collisions"],
        "min_distance_m": replayed["min_distance_m"],
        "visibility_fraction": replayed["visibility_fraction"],
        "reached_target": bool(
            all(run.legs_reached) and len(run.legs_reached) == len(prm.targets_m)
        ),
        "legs_reached": run.legs_reached,
        "shape_sigma_min": float(run.sigma.min()) if len(run.sigma) else 1.0,
        "shape_changed_fraction": float(np.mean(run.sigma < 0.999)) if len(run.sigma) else 0.0,
        "leg_plan_ms": run.extra.get("leg_plan_ms", []),
        "planned": planned,
        "duration_s": float(run.times_s[-1]) if len(run.times_s) else 0.0,
        "trajectories": {
            "dt_s": planner.prm.dt_s,
            "t_s": run.times_s,
            "leader_m": run.leader[:, :3],
            "members_m": np.transpose(run.members, (1, 0, 2)),
            "members_yaw_rad": np.transpose(run.members_yaw),
            "sigma": run.sigma,
        },
        "missions": mission,
        "files": {},
        "note": "offline receding-horizon planning; members replayed through model (8)",
    }
    return res, run, planner, prm
