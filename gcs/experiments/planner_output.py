"""Files of the planners: the figures, the Fig. 26 CSV and the mission JSON that
``gcs plan formation|coverage|fss`` writes (the planners in :mod:`gcs.planners` only compute
over arrays and return results).

It sits in ``experiments`` because every writer of planner output is at or above that level —
``gcs.cli.plan``, ``gcs bench`` and the FSS flight in :mod:`gcs.experiments.flight_swarm` — and
the import rule (cli → bench → experiments → planners) lets all of them import it while it
imports the planners; a package of its own would add a layer for four functions.

Axes of every top view: east to the right, north up [m] (world NED).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gcs.planners import constraints as C
from gcs.planners import coverage as cv
from gcs.planners import formation as fm
from gcs.planners import fss, runner


def write_missions(path: str, mission: dict[str, Any]) -> str:
    """The mission document (``gcs-mission/1``, docs/PLANNERS.md) as JSON at path (its folder
    made if missing).  -> path."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(mission, indent=1))
    return path


def plan_fss(cfg: Any, out_dir: str | None = None) -> dict[str, Any]:
    """:func:`gcs.planners.runner.run_fss`, with the Fig. 26 CSV and PNG in out_dir
    (``files``: their paths)."""
    res, tang, basic = runner.solve_fss(cfg)
    if out_dir:
        res["files"] = write_comparison(out_dir, tang, basic)
    return res


def plan_coverage(cfg: Any, plot: str | None = None, missions: str | None = None) -> dict[str, Any]:
    """:func:`gcs.planners.runner.run_coverage`, with the map + cost plot (PNG) at plot and
    the missions (JSON) at missions (``files``: what was written)."""
    res, plan, cmap, cam, setup = runner.solve_coverage(cfg)
    files: dict[str, str] = {}
    if plot:
        files["plot"] = plot_coverage(plan, cmap, cam, plot, setup.yaw_rad)
    if missions:
        files["missions"] = write_missions(missions, res["missions"])
    res["files"] = files
    return res


def plan_formation(
    cfg: Any, plot: str | None = None, missions: str | None = None
) -> dict[str, Any]:
    """:func:`gcs.planners.runner.run_formation`, with the trajectory plot (PNG) at plot and
    the missions (JSON) at missions (``files``: what was written)."""
    res, run, planner, prm = runner.solve_formation(cfg)
    files: dict[str, str] = {}
    if plot:
        files["plot"] = plot_formation(
            run, planner, prm.targets_m, prm.target_radius_m, plot, f"{cfg.name}"
        )
    if missions:
        files["missions"] = write_missions(missions, res["missions"])
    res["files"] = files
    return res


def plot_coverage(
    plan: cv.CoveragePlan,
    cmap: cv.CoverageMap,
    cam: cv.Surveillance,
    path: str,
    yaw_rad: float = 0.0,
    title: str = "",
) -> str:
    """Fig. 30f-style map (areas, dilated no-fly zones, trajectories, footprints) and Fig.
    30d-style best cost per iteration, side by side.  East to the right, north up."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon as MPoly
    from matplotlib.patches import Rectangle

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 5.2), gridspec_kw={"width_ratios": [1.25, 1]})
    ext = [
        cmap.origin[1],
        cmap.origin[1] + cmap.shape[1] * cmap.cell_m,
        cmap.origin[0],
        cmap.origin[0] + cmap.shape[0] * cmap.cell_m,
    ]
    ax.imshow(
        np.where(cmap.aoi > 0, cmap.aoi, np.nan),
        origin="lower",
        extent=ext,
        cmap="Blues",
        vmin=0,
        vmax=max(1.5, float(cmap.aoi.max()) * 1.3),
        alpha=0.8,
        interpolation="nearest",
    )
    ax.imshow(
        np.where(cmap.allowed, np.nan, 1.0),
        origin="lower",
        extent=ext,
        cmap="Greys",
        vmin=0,
        vmax=4,
        alpha=0.5,
        interpolation="nearest",
    )
    wx, wy = cmap.workspace.exterior.xy
    ax.plot(wy, wx, "k-", lw=1.5, label="workspace border")
    for k, (z, zd) in enumerate(zip(cmap.no_fly, cmap.no_fly_dilated, strict=True)):
        x_, y_ = z.exterior.xy
        ax.add_patch(
            MPoly(
                np.c_[y_, x_],
                closed=True,
                fc="tab:green",
                ec="darkgreen",
                alpha=0.7,
                label="no-fly zone" if k == 0 else None,
            )
        )
        x_, y_ = zd.exterior.xy
        ax.plot(
            y_, x_, "--", color="darkgreen", lw=1, label="dilated (safety band)" if k == 0 else None
        )
    tr = plan.trajectory
    colors = ["tab:red", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive"]
    a, b = cv.footprint_half_extents(-plan.best_x[:, 2], cam)
    for i in range(tr.shape[1]):
        c = colors[i % len(colors)]
        ax.plot(tr[:, i, 1], tr[:, i, 0], "-", color=c, lw=1.8, label=f"MAV {i + 1}")
        ax.plot(tr[0, i, 1], tr[0, i, 0], "^", color=c, mec="k", ms=8)
        ax.plot(tr[-1, i, 1], tr[-1, i, 0], "o", color=c, mec="k", ms=8)
        # footprint at the final position (yaw 0: half-extent a north, b east)
        an, be = (a[i], b[i])
        if abs(math.sin(yaw_rad)) > 0.5:
            an, be = be, an
        ax.add_patch(
            Rectangle(
                (plan.best_x[i, 1] - be, plan.best_x[i, 0] - an),
                2 * be,
                2 * an,
                fill=False,
                ec=c,
                lw=1.2,
                ls=":",
            )
        )
    ax.set_xlim(ext[0] - 0.2, ext[1] + 0.2)
    ax.set_ylim(ext[2] - 0.2, ext[3] + 0.2)
    ax.set_aspect("equal")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_title(
        title or "Areas of interest (blue), no-fly zones, trajectories (cf. Fig. 30f)", fontsize=10
    )
    ax.legend(fontsize=7, loc="lower left", framealpha=0.9)
    ax.grid(alpha=0.25)
    it = np.arange(1, len(plan.best_per_iteration) + 1)
    ax2.plot(it, plan.best_per_iteration, "o-", ms=3)
    ax2.set_xlabel("PSO iteration")
    ax2.set_ylabel("cost (14) of the best particle [cells]")
    ax2.set_title(
        f"Best cost per iteration (cf. Fig. 30d); coverage {100 * plan.coverage_fraction:.0f} %",
        fontsize=10,
    )
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_comparison(
    out_dir: str, tangible: fss.TangibleResult, basic: fss.FssResult, title: str = ""
) -> dict[str, str]:
    """Fig. 26-style comparison: CSV of per-iteration costs and a PNG.  -> paths written."""
    import csv
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "fss_cost_progress.csv"
    with csv_path.open("w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(
            [
                "iteration",
                "tangible_min_cost",
                "tangible_best_cost",
                "basic_min_cost",
                "basic_best_cost",
            ]
        )
        rows = max(len(tangible.min_per_iteration), len(basic.min_per_iteration))

        def cell(a: np.ndarray, i: int) -> str:
            return f"{a[i]:.6g}" if i < len(a) else ""

        for i in range(rows):
            wr.writerow(
                [
                    i + 1,
                    cell(tangible.min_per_iteration, i),
                    cell(tangible.best_per_iteration, i),
                    cell(basic.min_per_iteration, i),
                    cell(basic.best_per_iteration, i),
                ]
            )
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    it = np.arange(1, len(tangible.min_per_iteration) + 1)
    label = getattr(tangible, "label", "tangible FSS (MAV model)")
    ln = ax.plot(it, tangible.min_per_iteration, "o-", ms=3, lw=1, alpha=0.6, label=label)
    ib = np.arange(1, len(basic.min_per_iteration) + 1)
    lb = ax.plot(ib, basic.min_per_iteration, "s--", ms=3, lw=1, alpha=0.6,
                 label="basic FSS (dimensionless)")  # fmt: skip
    # the best so far (what the cost target compares): with large early steps the lowest cost
    # of each iteration jumps, the best-so-far curves show the progress
    ax.plot(it, tangible.best_per_iteration, "-", lw=2.2, color=ln[0].get_color(),
            label="tangible, best so far")  # fmt: skip
    ax.plot(ib, basic.best_per_iteration, "-", lw=2.2, color=lb[0].get_color(),
            label="basic, best so far")  # fmt: skip
    ax.set_xlabel("iteration")
    ax.set_ylabel("cost (13): lowest in the iteration, best so far")
    ax.set_title(title or "Cost progress (cf. paper Fig. 26)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    tr = tangible.trajectory
    for i in range(tr.shape[1]):
        ax2.plot(tr[:, i, 1], tr[:, i, 0], lw=0.7, alpha=0.7, label=f"MAV {i + 1}")
        ax2.plot(tr[0, i, 1], tr[0, i, 0], "k^", ms=5)
        ax2.plot(tr[-1, i, 1], tr[-1, i, 0], "ko", ms=5)
    ax2.set_xlabel("east [m]")
    ax2.set_ylabel("north [m]")
    ax2.set_title(getattr(tangible, "path_title", "tangible FSS flight (start ^, end o)"))
    ax2.set_aspect("equal")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=8)
    fig.tight_layout()
    png_path = out / "fss_cost_progress.png"
    fig.savefig(png_path, dpi=120)
    plt.close(fig)
    return {"csv": str(csv_path), "png": str(png_path)}


def plot_formation(
    run: fm.FormationRun,
    planner: fm.FormationPlanner,
    targets: Sequence[Any],
    r_target: float,
    path: str,
    title: str = "",
) -> str:
    """Trajectories, hull contours along the first plan and obstacles (cf. Figs. 15, 18):
    east to the right, north up [m]; no-fly zones (cylinders and polygons) filled, with their
    r_a margin dashed; target regions dotted; each member's start (o) and end (x)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Patch
    from matplotlib.patches import Polygon as PolygonPatch

    fig, ax = plt.subplots(figsize=(9.5, 6.5))
    r_a = planner.prm.r_a_m
    for ob in planner.obstacles:
        if isinstance(ob, C.CircleObstacle):
            c, r = ob.center, ob.radius
            ax.add_patch(Circle((c[1], c[0]), r, fc="tab:green", ec="darkgreen", alpha=0.6))
            ax.add_patch(Circle((c[1], c[0]), r + r_a, fill=False, ec="darkgreen", ls="--", lw=0.8))
        else:
            from shapely.geometry import Polygon as ShPolygon

            v = C.convex_ccw(np.asarray(ob.vertices, float))
            ax.add_patch(PolygonPatch(v[:, ::-1], closed=True, fc="tab:green", ec="darkgreen",
                                      alpha=0.6))  # fmt: skip
            ring = np.asarray(ShPolygon(v).buffer(r_a, quad_segs=16).exterior.coords)
            ax.plot(ring[:, 1], ring[:, 0], "--", color="darkgreen", lw=0.8)
    for tg in targets:
        ax.add_patch(Circle((tg[1], tg[0]), r_target, fill=False, ec="k", ls=":", lw=1.2))
    for h in run.hull_contours:
        ax.plot(h[:, 1], h[:, 0], "-", color="0.6", lw=0.8)
    ax.plot(
        run.initial_plan[:, 1], run.initial_plan[:, 0], "k--", lw=1, label="initial leader plan"
    )
    cols = ["tab:red", "tab:blue", "tab:orange", "tab:purple", "tab:brown"]
    for i in range(run.members.shape[1]):
        col = cols[i % 5]
        ax.plot(run.members[:, i, 1], run.members[:, i, 0], "-", color=col, lw=1.5,
                label=f"MAV {i + 1}")  # fmt: skip
        if len(run.members):
            ax.plot(run.members[0, i, 1], run.members[0, i, 0], "o", color=col, ms=5)
            ax.plot(run.members[-1, i, 1], run.members[-1, i, 0], "x", color=col, ms=6)
    # the virtual leader on top (a member at q = 0 would hide it)
    ax.plot(run.leader[:, 1], run.leader[:, 0], "k-", lw=0.7, zorder=5, label="virtual leader")
    handles, _ = ax.get_legend_handles_labels()
    handles += [
        Patch(fc="tab:green", ec="darkgreen", alpha=0.6, label="no-fly zone"),
        Line2D([], [], color="darkgreen", ls="--", lw=0.8, label=f"+ r_a = {r_a:g} m"),
        Line2D([], [], color="0.6", lw=0.8, label="hull along the initial plan"),
        Line2D([], [], color="k", ls=":", lw=1.2, label="target regions"),
        Line2D([], [], color="k", marker="o", ls="", ms=5, label="start"),
        Line2D([], [], color="k", marker="x", ls="", ms=6, label="end"),
    ]
    ax.set_aspect("equal")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_title(
        title or "Formation: trajectories, hull contours (grey), no-fly zones", fontsize=10
    )
    ax.grid(alpha=0.3)
    # outside the axes: inside, "best" still covered a no-fly zone
    ax.legend(handles=handles, fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
