"""Formation flight in the simulator: the planner's leader on odometry, followers on
their cameras, the MPC re-planning from the reported states.  Frames and conventions:
:mod:`gcs.experiments.flights`.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.errors import UsageError
from gcs.experiments.flights import (
    FACING_VEC,
    PATTERN_BASE_ID,
    PATTERN_OFFSET_M,
    FlightError,
    FollowTree,
    flight_metrics,
    follow_tree,
    launch_stack,
    rot_z,
    set_follow,
    set_position_target,
    set_yaw_target,
    truth_on_grid,
    wait_sim,
    wrap_pi,
    write_csv,
    write_run_report,
)
from gcs.experiments.launch import free_port


@dataclass
class FormationFlightOptions:
    speed: float = 1.0
    runs_root: Path = Path("runs")
    max_time_s: float | None = None  # [s] of MPC time; None = the scenario's max_time_s
    settle_s: float = 4.0  # hover after take-off before the MPC starts [s]
    lead_s: float = 0.0  # the odometry leader's reference this far ahead (besides the lag) [s]
    # re-send a follower's offset (FOLL_OFS_* + DO_FOLLOW) when it changed by more [m]; 0 =
    # every step (the followers fly with FOLL_VEL_FF 0, see fly_formation_mission)
    ofs_update_m: float = 0.0
    hold_end_s: float = 2.0
    catch_up_s: float = 15.0  # after the MPC's end: time for the vehicles to arrive [s]
    settle_speed_m_s: float = 0.1  # ... or to settle: every reported speed below this
    settle_time_s: float = 2.0  # ... for this long [s]
    report: bool = True
    ready_timeout_s: float = 180.0  # wall seconds for the processes to start (loaded machines)
    camera_fps: float | None = None  # override the vehicles' camera rate (None = theirs)
    extra: dict[str, Any] = field(default_factory=dict)


def formation_vehicles(cfg: Any, planner: Any, mem0: np.ndarray, yaw0: float, sensors: Any,
                       limits: Any, camera_fps: float | None = None,
                       ) -> tuple[list[Any], FollowTree, list[int]]:  # fmt: skip
    """Vehicle configs for the flight: camera facing from the planner's sensors, pattern ID
    10 + k facing its followers' cameras, take-off height = the member's planned altitude,
    targets: the root hovers on odometry, the others hold their parent's pattern."""
    from gcs.experiments.launch import VehicleLaunch
    from gcs.planners import constraints as C

    n = len(planner.members)
    vehicles = cfg.resolved_vehicles
    if len(vehicles) != n:
        raise UsageError(f"{cfg.source_file}: {len(vehicles)} vehicles but {n} formation members")
    yaws = np.full(n, yaw0)
    tree = follow_tree(mem0[:, :3], yaws, sensors, limits)
    pids = [PATTERN_BASE_ID + k + 1 for k in range(n)]
    cam_names = [
        next((name for name, R in C.FACINGS.items()
              if np.allclose(R, sensors.cameras[k][0].R_body_cam)), "forward")
        for k in range(n)
    ]  # fmt: skip
    check_follow_views(
        mem0, yaw0, tree, cam_names, sensors, [v.name for v in vehicles], str(cfg.source_file)
    )
    out = []
    for k, v in enumerate(vehicles):
        cam_name = cam_names[k]
        pf = tree.pattern_facing[k]
        ppos = tuple(PATTERN_OFFSET_M * np.asarray(FACING_VEC[pf]))
        cam_upd: dict[str, Any] = {"mount": v.camera.mount.model_copy(update={"facing": cam_name,
                "position_m": tuple(CAMERA_OFFSET_M * np.asarray(FACING_VEC[cam_name]))})}  # fmt: skip
        if camera_fps:
            cam_upd["fps"] = camera_fps
        cam = v.camera.model_copy(update=cam_upd)
        pat = v.pattern.model_copy(update={"id": pids[k], "facing": pf, "position_m": ppos})
        h = float(-mem0[k, 2])
        onb = v.onboard.model_copy(update={"takeoff_height_m": h})
        vc = v.model_copy(update={"camera": cam, "pattern": pat, "onboard": onb})
        par = tree.parent[k]
        if par is None:
            target = f"hover@0,0,{-h:g};yaw={math.degrees(yaw0):.2f}"
            role = "leader (odometry)"
        else:
            ofs = follow_offset(mem0[par, :3], mem0[k, :3], yaw0, ppos_of(par, tree))
            target = "pattern:{}@{:.3f},{:.3f},{:.3f};moving;yaw={:.2f}".format(
                pids[par], *ofs, math.degrees(yaw0)
            )
            role = f"follower of {vehicles[par].name}"
        launch_at = (float(mem0[k, 0]), float(mem0[k, 1]), 0.0)
        out.append(VehicleLaunch(vc, launch_at, target=target, role=role,
                                 initial_yaw_deg=math.degrees(yaw0)))  # fmt: skip
    return out, tree, pids


CAMERA_OFFSET_M = 0.1  # camera from the body origin along its facing [m]
VIEW_MARGIN_DEG = 5.0  # a parent's pattern must lie this far inside the follower's FOV [deg]


def check_follow_views(
    mem0: np.ndarray,
    yaw0: float,
    tree: FollowTree,
    cam_names: list[str],
    sensors: Any,
    names: list[str],
    where: str,
    margin_deg: float = VIEW_MARGIN_DEG,
) -> None:
    """Every follower must see its parent's pattern in the initial formation with the flight's
    real mountings — camera CAMERA_OFFSET_M and pattern PATTERN_OFFSET_M from the body origins
    along their facings (the planner's FOV test, gcs.planners.constraints.in_fov, uses the body
    centres) — at least ``margin_deg`` inside the field of view on each axis (for the pattern's
    own size, tilt and tracking errors).  Otherwise a UsageError names the pair and the angles
    (a down camera 1 m above neighbours 0.75 m to the side saw them 44 deg off its axis, beyond
    the 41.5 deg half-FOV, though the centres are at 37 deg)."""
    m = math.radians(margin_deg)
    bad = []
    for i, par in enumerate(tree.parent):
        if par is None:
            continue
        cam = sensors.cameras[i][0]
        R = rot_z(yaw0)
        p_cam = mem0[i, :3] + R @ (CAMERA_OFFSET_M * np.asarray(FACING_VEC[cam_names[i]]))
        p_pat = mem0[par, :3] + R @ ppos_of(par, tree)
        o = cam.R_body_cam.T @ (R.T @ (p_pat - p_cam))  # optical x right, y down, z forward
        ah = math.degrees(math.atan2(abs(o[0]), o[2]))
        av = math.degrees(math.atan2(abs(o[1]), o[2]))
        lim_h = math.degrees(cam.fov_h_rad / 2 - m)
        lim_v = math.degrees(cam.fov_v_rad / 2 - m)
        if o[2] <= 0 or ah > lim_h or av > lim_v:
            bad.append(
                f"{names[i]}'s {cam_names[i]} camera sees {names[par]}'s pattern {ah:.1f} deg / "
                f"{av:.1f} deg off its axis (limits {lim_h:.1f} / {lim_v:.1f} deg: half FOV - "
                f"{margin_deg:g} deg)"
            )
    if bad:
        raise UsageError(f"{where}: formation geometry: " + "; ".join(bad))


def ppos_of(j: int, tree: FollowTree) -> np.ndarray:
    """Pattern centre of vehicle j in its body frame [m]."""
    return PATTERN_OFFSET_M * np.asarray(FACING_VEC[tree.pattern_facing[j]])


def follow_offset(
    p_parent: np.ndarray,
    p_self: np.ndarray,
    yaw: float,
    ppos: np.ndarray,
    yaw_parent: float | None = None,
) -> np.ndarray:
    """FOLL_OFS_*: where the parent's pattern should be seen from the follower, in the
    follower's set-point heading frame (yaw = the follower's yaw set-point; docs/ONBOARD.md)
    [m]: Rz(yaw)^T (p_parent + Rz(yaw_parent) ppos - p_self) (yaw_parent None = yaw)."""
    R = rot_z(yaw)
    Rp = R if yaw_parent is None else rot_z(yaw_parent)
    return R.T @ (np.asarray(p_parent) + Rp @ ppos - np.asarray(p_self))


def desired_headings(mpc: Any) -> np.ndarray:
    """The members' desired headings (10) at the virtual leader's current arc length (n,) [rad]
    (the yaw of each member's desired state, gcs.planners.formation.desired_states)."""
    from gcs.planners import formation as fm

    ps = np.array([m.p for m in mpc.pl.members])
    return fm.desired_states(mpc.path.at(mpc.s_now - ps)[:, None], mpc.pl.members)[1][:, 0]


def fly_formation_mission(
    scenario: str | Path, opt: FormationFlightOptions | None = None
) -> dict[str, Any]:
    """``gcs mission run formation``: the formation MPC (gcs.planners.formation) at 10 Hz of
    simulator time against the real stack (module docstring).  Each step takes the members'
    reported (odometry) positions: the virtual leader re-plans (11), the members' problem (12)
    is solved from the reported states (its plans are logged in mpc.csv).  The references sent
    are the members' desired states (10) one step ahead — smooth, and kept clear of the
    obstacles by the leader's hull constraint — with a velocity lead compensating the lag of
    eq. (9) on a position set-point (K_D/K_P times the velocity): the root of the follow tree
    flies its reference on odometry (SET_POSITION_TARGET_LOCAL_NED); every other member holds
    its parent's pattern through its camera at the offset between the two references
    (FOLL_OFS_*), led by K_D/K_P times the follower's own velocity like the root's reference.
    That lead is the lag of eq. (9) with ``de = -v`` (the follower damps its own speed), so the
    followers are told ``FOLL_VEL_FF = 0``: the onboard loop's neighbour-velocity feed-forward
    (NeighbourVelocity) would come on top of the lead and put a follower K_D/K_P x v_parent
    (~1.2 s x v) *ahead* of its plan — in the short formation_line variants (first target 2.5 m
    out) the followers then swung 0.6-0.7 m ahead, their parents' patterns went 40-50 deg off
    the side cameras' axes (half field of view 41.5 deg), they landed and collided (every one
    of 4 recorded flights).  A DO_FOLLOW that only moves the offset keeps the filter and
    eq. (9)'s integrals (:func:`gcs.onboard.targets.continues`), so the offsets are re-sent
    every step (``ofs_update_m`` 0).  Using the members'
    plans from the reported states as references instead fed the PID lag back into the plan
    and made the leader oscillate (a limit cycle at the tilt limit), so they are not sent.  Figures are measured on
    the simulator's truth.  -> the result dictionary (also ``RUN_DIR/flight.json``)."""
    from gcs.config import load_scenario
    from gcs.experiments.launch import LaunchSpec, read_truth
    from gcs.planners import formation as fm
    from gcs.planners import runner

    opt = opt or FormationFlightOptions()
    cfg = load_scenario(scenario)
    prm, planner, obstacles, limits, sensors = runner.formation_inputs(cfg)
    x0 = np.r_[np.asarray(prm.leader_start_m, float), math.radians(prm.leader_yaw_deg)]
    mpc = fm.FormationMPC(planner, x0, prm.targets_m, prm.target_radius_m)
    mem0 = mpc.initial_member_states()
    yaw0 = float(x0[3])
    vls, tree, pids = formation_vehicles(cfg, planner, mem0, yaw0, sensors, limits, opt.camera_fps)
    sysids = [v.config.sysid for v in vls]
    launch_pts = np.array([v.initial_position_m for v in vls])
    # eq. (9) on a position set-point (no velocity feed-forward in the target API) settles at
    # K_P e = K_D v, i.e. lags v K_D / K_P behind a point moving at v: lead by that much
    lag = np.array([v.config.controller.kd / v.config.controller.kp for v in vls])
    port = free_port()
    spec = LaunchSpec(
        name=f"formation-{cfg.name}", vehicles=vls,
        world=cfg.world.model_dump(mode="json", exclude_none=True), speed=opt.speed,
        duration_s=None, seed=cfg.seed, runs_root=opt.runs_root,
        ground_url=f"udpout:127.0.0.1:{port}", sim_gcs_port=0,
        ready_timeout_s=opt.ready_timeout_s,
    )  # fmt: skip
    max_t = opt.max_time_s if opt.max_time_s is not None else prm.max_time_s
    n = len(vls)
    rows: list[list[Any]] = []
    step_ms: list[float] = []
    t_wall = time.monotonic()
    with launch_stack(spec, sysids, port) as (run, gs, odo):
        startup_s = time.monotonic() - t_wall
        t_start = wait_sim(run, (run.sim_time() or 0.0) + opt.settle_s, 60.0 / max(opt.speed, 0.1))
        heading = mem0[:, 3].copy()
        last_ofs: dict[int, np.ndarray] = {}
        prev_des: np.ndarray | None = None
        yaw_des: np.ndarray | None = None
        t_next = t_base = t_start
        k = k_base = resyncs = 0
        finished = False
        while not finished and k * planner.prm.dt_s < max_t:
            now = wait_sim(run, t_next)
            rep = np.array([odo.pos.get(s, np.full(3, np.nan)) for s in sysids]) + launch_pts
            if np.isnan(rep).any():
                raise FlightError("no odometry report from some vehicle (LOCAL_POSITION_NED)")
            st = mpc.step(np.c_[rep, heading])
            finished = st.finished
            step_ms.append(st.step_ms)
            heading = st.plans_th[:, 0]
            # references: the members' desired states (10) one step ahead (smooth, clear of
            # the obstacles by the leader's plan (11)), their velocity from the previous step
            # -> the eq. (9) lag compensation (module docstring)
            des = st.desired
            vel = (des - prev_des) / planner.prm.dt_s if prev_des is not None else 0 * des
            vel[:, 2] = 0.0
            prev_des = des.copy()
            # yaw set-points: the members' desired headings (10), unwrapped (continuous)
            yd = desired_headings(mpc)
            yaw_des = yd if yaw_des is None else yaw_des + wrap_pi(yd - yaw_des)
            r = tree.root
            goal = des[r] + (opt.lead_s + lag[r]) * vel[r]
            set_position_target(gs, sysids[r], goal - launch_pts[r], float(yaw_des[r]))
            for i in range(n):
                par = tree.parent[i]
                if par is None:
                    continue
                yi = float(yaw_des[i])
                set_yaw_target(gs, sysids[i], yi)
                ofs = follow_offset(des[par], des[i], yi, ppos_of(par, tree), float(yaw_des[par]))
                ofs = ofs - rot_z(yi).T @ (lag[i] * vel[i])
                if i not in last_ofs or np.abs(ofs - last_ofs[i]).max() > opt.ofs_update_m:
                    set_follow(gs, sysids[i], pids[par], ofs, velocity_ff=False)
                    last_ofs[i] = ofs
            rows.append(
                [now, k, st.leg, *st.leader[:3], st.sigma, st.step_ms,
                 *np.asarray(rep).reshape(-1), *st.desired.reshape(-1)]
            )  # fmt: skip
            k += 1
            t_next = t_base + (k - k_base) * planner.prm.dt_s
            # more than a step behind the simulator (a starved machine: steps of 50-200 ms
            # were seen at load 9): go on from now instead of running the missed steps back to
            # back — that burst moved the references seconds ahead within a fraction of a second
            late = (run.sim_time() or t_next) - t_next
            if late > planner.prm.dt_s:
                t_base, k_base, t_next = t_next + late, k, t_next + late
                resyncs += 1
        # the formation's centre relative to the virtual leader (mean over the members' desired
        # offsets) and the last target: the final hold and the end error below both use them
        centre_off = (mem0[:, :3] - x0[:3]).mean(0)
        last_t = np.asarray(prm.targets_m[-1], float)
        # the virtual leader is in the target region: hold the last plan until the vehicles
        # (which lag the plan) have arrived, at most catch_up_s
        final = mpc.desired_now() if rows else mem0[:, :3]
        if rows and mpc.finished:
            # the MPC ends a leg once the virtual leader is within half the target radius,
            # and the vehicles lag the plan: holding that last plan left the formation's true
            # centre 0.3-0.53 m short of a 0.5 m target (10 runs of formation_passage).  The
            # hold moves the whole formation (shape kept, within the target region the planner
            # reached: at most r/2) so that its centre, as the result measures it, is on the
            # last target.
            shift = last_t[:2] - (final.mean(0) - centre_off)[:2]
            norm = float(np.linalg.norm(shift))
            if norm > 0.5 * prm.target_radius_m:
                shift *= 0.5 * prm.target_radius_m / norm
            final = final.copy()
            final[:, :2] += shift
        yf = yaw_des if yaw_des is not None else np.full(n, yaw0)
        r = tree.root
        t_c = run.sim_time() or 0.0
        set_position_target(gs, sysids[r], final[r] - launch_pts[r], float(yf[r]))
        for i in range(n):
            par = tree.parent[i]
            if par is not None:
                set_yaw_target(gs, sysids[i], float(yf[i]))
                set_follow(gs, sysids[i], pids[par],
                           follow_offset(final[par], final[i], float(yf[i]), ppos_of(par, tree),
                                         float(yf[par])), velocity_ff=False)  # fmt: skip
        # ... or until they have settled: every reported speed below settle_speed_m_s for
        # settle_time_s (the followers hold patterns, so their odometry may never come within
        # 0.15 m of the plan; waiting longer then changes nothing but the wall time)
        still_since: float | None = None
        while (now := run.sim_time() or 0.0) < t_c + opt.catch_up_s:
            wait_sim(run, now + 0.2)
            rep = np.array([odo.pos.get(s, np.full(3, np.nan)) for s in sysids]) + launch_pts
            if np.nanmax(np.linalg.norm(rep[:, :2] - final[:, :2], axis=1)) < 0.15:
                break
            spd = np.array([np.linalg.norm(odo.vel.get(s, np.full(3, np.inf))) for s in sysids])
            if spd.max() < opt.settle_speed_m_s:
                still_since = now if still_since is None else still_since
                if now - still_since >= opt.settle_time_s:
                    break
            else:
                still_since = None
        t_end = wait_sim(run, (run.sim_time() or 0.0) + opt.hold_end_s)
    run_dir = run.run_dir
    header = ["sim_time_s", "step", "leg", "leader_n", "leader_e", "leader_d", "sigma", "step_ms"]
    for tag in ("reported", "desired"):
        header += [f"{tag}_{v.config.name}_{a}" for v in vls for a in "ned"]
    write_csv(run_dir / "mpc.csv", header, rows)
    truth = read_truth(run.truth_path)
    _, P, Y = truth_on_grid(truth, sysids, t_start, t_end)
    met = flight_metrics(P, Y, limits, sensors, obstacles, planner.prm.d_safe_m)
    crashed = [s for s in sysids if truth[s]["crashed"]]
    # a vehicle on the ground at the end (a failsafe LAND, e.g. a follower that lost its
    # neighbour's pattern) is not part of a formation that reached the target
    landed = [s for k, s in enumerate(sysids) if -P[-1, k, 2] < 0.3]
    # target reached: the virtual leader reached every leg and the formation's true centre
    # (mean over the members' desired offsets) ends within the target radius of the last target
    end_centre = P[-1].mean(0) - centre_off
    end_err = float(np.linalg.norm(end_centre[:2] - last_t[:2]))
    reached = bool(mpc.finished and len(mpc.legs_reached) == len(prm.targets_m)
                   and end_err <= prm.target_radius_m and not crashed and not landed)  # fmt: skip
    res: dict[str, Any] = {
        "mission": "formation",
        "scenario": cfg.name,
        "run_dir": str(run_dir),
        "speed": opt.speed,
        "startup_wall_s": startup_s,
        "flight_wall_s": time.monotonic() - t_wall - startup_s,
        **met,
        "crashed": crashed,
        "landed": landed,
        "reached_target": reached,
        "legs_reached": list(mpc.legs_reached),
        "end_error_m": end_err,
        "initial_plan_ms": mpc.initial_plan_ms,
        "step_ms_median": float(np.median(step_ms)) if step_ms else None,
        "mpc_steps": len(step_ms),
        "mpc_duration_s": len(step_ms) * planner.prm.dt_s,
        "mpc_resyncs": resyncs,  # times the 10 Hz loop was > 1 step late and skipped ahead
        "follow_tree": {
            vls[i].config.name: (vls[p].config.name if p is not None else None)
            for i, p in enumerate(tree.parent)
        },
        "shape_sigma_min": float(min((r[6] for r in rows), default=1.0)),
        "note": "flown in gcs sim by gcs onboard run processes; metrics on the simulator truth",
    }
    if opt.report:
        res["report"] = write_run_report(run_dir)
    (run_dir / "flight.json").write_text(json.dumps(res, indent=2, default=str) + "\n")
    return res
