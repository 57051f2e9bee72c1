"""Runs (folders of onboard logs) and their reports: trajectories, relative distances, errors.

A *run directory* holds the logs the onboard processes wrote (docs/ONBOARD.md, "Logs"): per
vehicle ``<name>-<YYYYmmdd-HHMMSS>.csv`` (columns :data:`gcs.onboard.logs.COLUMNS`) and
``.tlog``; optionally a scenario TOML (``scenario.toml`` or any ``*.toml`` that loads as a
scenario) for obstacles, static patterns and the pattern ID of each vehicle, and the
simulator's truth CSV.  :func:`find_runs` finds such folders; :func:`write_report` writes

* ``trajectories.png`` — top view (east right, north up) of every vehicle's path (ground truth
  when logged, else its odometry, which starts at its own origin), obstacles and static
  patterns from the scenario;
* ``distances.png`` — per follower, the distance to the pattern it sees measured by its camera
  (``|det_*_cam_m|``) against the ground-truth distance (as the paper's Fig. 19/21);
* ``errors.png`` — control error ``|e_I|`` (eq. 9) over time, per vehicle;
* ``report.md`` — a short summary table with the figures embedded.

Ground-truth distances need the seen pattern's true position: a static pattern's position from
the scenario, or the true position of the vehicle carrying that pattern ID (+ its mount offset,
rotated by that vehicle's true yaw).  Without a scenario (or when several vehicles carry the same ID),
each pattern ID is associated with the vehicle whose true distance matches the camera's best (median over the run, < 0.5 m), and the
camera and pattern are taken to sit at the body origins (so their mount offsets show up as a
bias).  Everything is SI,
world NED.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.errors import DataError

_STAMP = re.compile(r"^(?P<name>.+)-(?P<stamp>\d{8}-\d{6})$")


@dataclass
class VehicleLog:
    name: str
    path: Path
    cols: dict[str, Any]

    def col(self, key: str) -> np.ndarray:
        v = self.cols.get(key)
        if v is None:
            return np.full(len(self.cols["t_s"]), np.nan)
        return np.asarray(v, dtype=float)

    @property
    def t(self) -> np.ndarray:
        return self.col("t_s")

    def has(self, key: str) -> bool:
        return key in self.cols and bool(np.isfinite(self.col(key)).any())


@dataclass
class Run:
    path: Path
    vehicles: list[VehicleLog] = field(default_factory=list)
    scenario: Any = None
    tlogs: list[Path] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        ts = [v.t for v in self.vehicles if len(v.t)]
        return max(float(np.nanmax(t) - np.nanmin(t)) for t in ts) if ts else 0.0


def _is_experiment_csv(p: Path) -> bool:
    try:
        with p.open() as f:
            head = f.readline()
    except (OSError, UnicodeDecodeError):
        return False
    return head.startswith("t_s,") and "mode" in head


def _has_logs(p: Path) -> bool:
    return any(_is_experiment_csv(c) for c in p.glob("*.csv")) or any(p.glob("*.tlog"))


def find_runs(root: str | Path) -> list[Path]:
    """Run folders under ``root`` (itself included): a folder with the launcher's ``run.json``,
    or one holding onboard experiment CSVs or .tlogs; a run's own sub-folders (its vehicles'
    logs, the simulator's) are part of it, not runs."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: no such folder")
    found: list[Path] = []

    def walk(p: Path) -> None:
        if (p / "run.json").is_file() or _has_logs(p):
            found.append(p)
            return
        for q in sorted(c for c in p.iterdir() if c.is_dir()):
            walk(q)

    walk(root)
    return sorted(found)


def load_run(path: str | Path) -> Run:
    """Read a run folder (DataError naming the folder or file if it is not one)."""
    from gcs.onboard.logs import read_experiment_log

    path = Path(path)
    if not path.is_dir():
        raise DataError(f"{path}: not a folder (expected a run directory)")
    # flat (every log in the folder) or the launcher's layout (<run>/<vehicle>/<logs>)
    run = Run(path=path, tlogs=sorted([*path.glob("*.tlog"), *path.glob("*/*.tlog")]))
    for csv in sorted([*path.glob("*.csv"), *path.glob("*/*.csv")]):
        if not _is_experiment_csv(csv):
            continue
        cols = read_experiment_log(csv)
        m = _STAMP.match(csv.stem)
        run.vehicles.append(VehicleLog(m.group("name") if m else csv.stem, csv, cols))
    if not run.vehicles:
        raise DataError(f"{path}: no onboard experiment logs (*.csv with a t_s column) in it")
    for toml in sorted(path.glob("*.toml")):
        try:
            from gcs.config import load_scenario

            run.scenario = load_scenario(toml)
            break
        except Exception:  # not a scenario (a vehicle file, or invalid): ignore it
            continue
    _add_sim_truth(run)
    return run


def _read_truth_csv(path: Path) -> dict[int, dict[str, np.ndarray]]:
    """The simulator's truth log (``gcs sim --truth-log``) per sysid: time [s] and columns."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    if data.size == 0:
        return {}
    data = np.atleast_1d(data)
    return {int(s): {k: data[k][data["sysid"] == s] for k in data.dtype.names}
            for s in np.unique(data["sysid"])}  # fmt: skip


def _add_sim_truth(run: Run) -> None:
    """Ground-truth columns from ``sim/truth.csv`` for logs without them (separate processes:
    the camera stream carries no truth), on each onboard's clock through
    ``clock_offsets.json`` (name → simulated time minus onboard time [s], written by
    ``gcs demo``) and the scenario's name → sysid."""
    import json

    truth_csv, off_json = run.path / "sim" / "truth.csv", run.path / "clock_offsets.json"
    if run.scenario is None or not truth_csv.exists() or not off_json.exists():
        return
    try:
        offsets = json.loads(off_json.read_text())
        truth = _read_truth_csv(truth_csv)
    except (OSError, ValueError):
        return
    sysid = {vc.name: vc.sysid for vc in run.scenario.resolved_vehicles}
    cols = {"truth_n_m": "north_m", "truth_e_m": "east_m", "truth_d_m": "down_m",
            "truth_roll_rad": "roll_rad", "truth_pitch_rad": "pitch_rad",
            "truth_yaw_rad": "yaw_rad"}  # fmt: skip
    for v in run.vehicles:
        tr = truth.get(sysid.get(v.name, -1))
        if v.has("truth_n_m") or tr is None or v.name not in offsets or len(tr["time_s"]) < 2:
            continue
        t = v.t + float(offsets[v.name])
        inside = (t >= tr["time_s"][0]) & (t <= tr["time_s"][-1])
        for mine, theirs in cols.items():
            x = tr[theirs]
            if theirs.endswith("_rad"):
                x = np.unwrap(x)
            val = np.interp(t, tr["time_s"], x)
            v.cols[mine] = np.where(inside, val, np.nan).tolist()


# --------------------------------------------------------------------------------------------
# analysis


def _xy(v: VehicleLog) -> tuple[np.ndarray, np.ndarray, str]:
    if v.has("truth_n_m"):
        return v.col("truth_n_m"), v.col("truth_e_m"), "truth"
    return v.col("pos_n_o_m"), v.col("pos_e_o_m"), "odometry"


def _pattern_sources(run: Run) -> dict[int, Any]:
    """Pattern ID → ("static", position) or ("vehicle", VehicleLog, mount_offset_body)."""
    out: dict[int, Any] = {}
    sc = run.scenario
    if sc is None:
        return out
    for sp in sc.world.static_patterns:
        if sp.id is not None:
            out[sp.id] = ("static", np.asarray(sp.position_m, dtype=float))
    by_name = {v.name: v for v in run.vehicles}
    for vc in sc.resolved_vehicles:
        if vc.pattern.id is None or vc.name not in by_name:
            continue
        entry = (by_name[vc.name], np.asarray(vc.pattern.position_m, dtype=float))
        prev = out.get(vc.pattern.id)
        if prev is not None and prev[0] == "vehicles":
            prev[1].append(entry)
        else:
            out[vc.pattern.id] = ("vehicles", [entry])
    return out


def relative_distances(run: Run, v: VehicleLog) -> dict[str, np.ndarray] | None:
    """Camera-measured and true distance [m] to the pattern ``v`` saw, over ``v``'s time."""
    if not v.has("det_x_cam_m"):
        return None
    t = v.t
    cam = np.sqrt(v.col("det_x_cam_m") ** 2 + v.col("det_y_cam_m") ** 2 + v.col("det_z_cam_m") ** 2)
    ids = v.col("det_id")
    truth = np.full_like(t, np.nan)
    src = _pattern_sources(run)
    if v.has("truth_n_m"):
        for pid in {int(i) for i in ids[np.isfinite(ids)]}:
            s = src.get(pid)
            if s is not None and s[0] == "static":
                continue
            cands = [c for c in (s[1] if s else []) if c[0] is not v]
            if len(cands) == 1:
                src[pid] = ("vehicle", *cands[0])
                continue
            # unknown or ambiguous (several vehicles carry this ID): match distances
            pool = [c[0] for c in cands] if cands else None
            guess = _associate(run, v, cam, ids == pid, pool)
            if guess is None:
                src.pop(pid, None)
            else:
                off = next((o for g, o in cands if g is guess), np.zeros(3))
                src[pid] = ("vehicle", guess, off)
    if v.has("truth_n_m"):
        me = np.stack([v.col("truth_n_m"), v.col("truth_e_m"), v.col("truth_d_m")], axis=1)
        cam_off = _camera_offset(run, v.name)
        if cam_off is not None:  # the camera sits at the mount offset, rotated by true yaw
            yaw = np.nan_to_num(v.col("truth_yaw_rad"))
            c, sn = np.cos(yaw), np.sin(yaw)
            me = me + np.stack([c * cam_off[0] - sn * cam_off[1], sn * cam_off[0] + c * cam_off[1],
                                np.full_like(c, cam_off[2])], axis=1)  # fmt: skip
        for pid in {int(i) for i in ids[np.isfinite(ids)]}:
            s = src.get(pid)
            if s is None:
                continue
            sel = ids == pid
            if s[0] == "static":
                tgt = np.broadcast_to(s[1], me.shape)
            else:
                other: VehicleLog = s[1]
                if not other.has("truth_n_m"):
                    continue
                ot = other.t
                yaw = np.interp(t, ot, np.nan_to_num(other.col("truth_yaw_rad")))
                base = np.stack(
                    [np.interp(t, ot, other.col(f"truth_{a}_m")) for a in ("n", "e", "d")], axis=1
                )
                off = s[2]
                c, sn = np.cos(yaw), np.sin(yaw)
                tgt = base + np.stack([c * off[0] - sn * off[1], sn * off[0] + c * off[1],
                                       np.full_like(c, off[2])], axis=1)  # fmt: skip
            truth[sel] = np.linalg.norm(tgt[sel] - me[sel], axis=1)
    return {"t": t, "camera": cam, "truth": truth, "id": ids}


def _camera_offset(run: Run, name: str) -> np.ndarray | None:
    if run.scenario is None:
        return None
    for vc in run.scenario.resolved_vehicles:
        if vc.name == name:
            return np.asarray(vc.camera.mount.position_m, dtype=float)
    return None


def _associate(
    run: Run,
    v: VehicleLog,
    cam: np.ndarray,
    sel: np.ndarray,
    pool: list[VehicleLog] | None = None,
) -> VehicleLog | None:
    """Without a scenario: the vehicle carrying a pattern ID is the one whose true distance
    matches the camera's best (median absolute difference over the samples with that ID,
    accepted below 0.5 m)."""
    t = v.t
    me = np.stack([v.col("truth_n_m"), v.col("truth_e_m"), v.col("truth_d_m")], axis=1)
    best, best_err = None, 0.5
    for other in run.vehicles if pool is None else pool:
        if other is v or not other.has("truth_n_m"):
            continue
        ot = other.t
        pos = np.stack([np.interp(t, ot, other.col(f"truth_{a}_m")) for a in ("n", "e", "d")], 1)
        d = np.linalg.norm(pos - me, axis=1)
        ok = sel & np.isfinite(cam) & np.isfinite(d)
        if ok.sum() < 3:
            continue
        err = float(np.median(np.abs(d[ok] - cam[ok])))
        if err < best_err:
            best, best_err = other, err
    return best


def summarize(run: Run) -> list[dict[str, Any]]:
    """One row per vehicle: duration, samples, detection rate, |e| stats, distance error."""
    rows = []
    for v in run.vehicles:
        t = v.t
        err = np.sqrt(v.col("err_x_i_m") ** 2 + v.col("err_y_i_m") ** 2 + v.col("err_z_i_m") ** 2)
        finite = err[np.isfinite(err)]
        n_det = v.col("n_det")
        row: dict[str, Any] = {
            "vehicle": v.name,
            "samples": len(t),
            "duration_s": float(np.nanmax(t) - np.nanmin(t)) if len(t) else 0.0,
            "detection_rate": float(np.mean(np.nan_to_num(n_det) > 0)) if len(t) else 0.0,
            "err_mean_m": float(np.mean(finite)) if finite.size else None,
            "err_max_m": float(np.max(finite)) if finite.size else None,
            "final_mode": v.cols.get("mode", [""])[-1] if v.cols.get("mode") else "",
            "dist_err_rms_m": None,
            "dist_err_max_m": None,
        }
        d = relative_distances(run, v)
        if d is not None:
            ok = np.isfinite(d["camera"]) & np.isfinite(d["truth"])
            if ok.any():
                de = d["camera"][ok] - d["truth"][ok]
                row["dist_err_rms_m"] = float(np.sqrt(np.mean(de**2)))
                row["dist_err_max_m"] = float(np.max(np.abs(de)))
        rows.append(row)
    return rows


# --------------------------------------------------------------------------------------------
# figures and report


def _plot_obstacles(ax: Any, sc: Any) -> None:
    from matplotlib.patches import Circle, Polygon

    if sc is None:
        return
    for ob in [*sc.world.obstacles, *sc.world.no_fly_zones]:
        nfz = ob in sc.world.no_fly_zones
        style = dict(facecolor="red" if nfz else "grey", alpha=0.25 if nfz else 0.6, lw=0)
        if ob.kind == "cylinder":
            n, e = ob.center_m
            ax.add_patch(Circle((e, n), ob.radius_m, **style))
        else:
            ax.add_patch(Polygon([(e, n) for n, e in ob.vertices_m], closed=True, **style))
    for sp in sc.world.static_patterns:
        ax.plot(sp.position_m[1], sp.position_m[0], "k*", ms=12)
        ax.annotate(f"pattern {sp.id}", (sp.position_m[1], sp.position_m[0]), fontsize=8,
                    xytext=(4, 4), textcoords="offset points")  # fmt: skip
    if sc.world.workspace_m:
        ws = np.asarray([*sc.world.workspace_m, sc.world.workspace_m[0]])
        ax.plot(ws[:, 1], ws[:, 0], "k--", lw=0.8)


def _formation_md(path: Path) -> list[str]:
    """The true formation errors ``gcs demo`` measured (``formation.json``), as a table."""
    import json

    try:
        rows = json.loads(path.read_text())
    except (OSError, ValueError):
        return []
    if not rows:
        return []
    md = [
        "## Formation: true error against the equilibrium (Table 2 definition)",
        "",
        "| vehicle | role | target | samples | mean [m] | std [m] | max [m] |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        vals = [r.get(k) for k in ("mean_error_m", "std_m", "max_error_m")]
        md.append(
            f"| {r['vehicle']} | {r['role']} | `{r['target']}` | {r['samples']} | "
            + " | ".join("—" if x is None else f"{x:.3f}" for x in vals)
            + " |"
        )
    return [*md, ""]


def write_report(run: Run, out: str | Path | None = None) -> dict[str, Any]:
    """Write the PNGs and report.md into ``out`` (default: the run folder); return a summary."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out) if out is not None else run.path
    out.mkdir(parents=True, exist_ok=True)
    figs: list[tuple[str, str]] = []

    fig, ax = plt.subplots(figsize=(7, 6))
    _plot_obstacles(ax, run.scenario)
    kinds = set()
    for v in run.vehicles:
        n, e, kind = _xy(v)
        kinds.add(kind)
        ok = np.isfinite(n) & np.isfinite(e)
        if not ok.any():
            continue
        (line,) = ax.plot(e[ok], n[ok], lw=1.2, label=f"{v.name} ({kind})")
        ax.plot(e[ok][0], n[ok][0], "o", color=line.get_color(), ms=5)
        ax.plot(e[ok][-1], n[ok][-1], "s", color=line.get_color(), ms=5)
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.set_title("Top view (o start, ■ end)")
    fig.tight_layout()
    fig.savefig(out / "trajectories.png", dpi=110)
    plt.close(fig)
    figs.append(("trajectories.png", "Top view of the trajectories"))

    dists = [(v, relative_distances(run, v)) for v in run.vehicles]
    dists = [(v, d) for v, d in dists if d is not None and np.isfinite(d["camera"]).any()]
    if dists:
        fig, axes = plt.subplots(len(dists), 1, figsize=(8, 2.6 * len(dists)), squeeze=False)
        for ax, (v, d) in zip(axes[:, 0], dists, strict=True):
            ax.plot(d["t"], d["camera"], ".", ms=2, label="onboard camera")
            if np.isfinite(d["truth"]).any():
                ax.plot(d["t"], d["truth"], "-", lw=1, color="k", label="ground truth")
            ax.set_ylabel("distance [m]")
            ax.set_title(f"{v.name}: distance to the pattern it sees", fontsize=9)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8)
        axes[-1, 0].set_xlabel("time [s]")
        fig.tight_layout()
        fig.savefig(out / "distances.png", dpi=110)
        plt.close(fig)
        figs.append(("distances.png", "Relative distance: onboard camera vs ground truth"))

    fig, ax = plt.subplots(figsize=(8, 3.2))
    for v in run.vehicles:
        err = np.sqrt(v.col("err_x_i_m") ** 2 + v.col("err_y_i_m") ** 2 + v.col("err_z_i_m") ** 2)
        if np.isfinite(err).any():
            ax.plot(v.t, err, lw=1, label=v.name)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("|control error| [m]")
    ax.set_title("Control error of eq. (9), frame I")
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "errors.png", dpi=110)
    plt.close(fig)
    figs.append(("errors.png", "Control errors over time"))

    rows = summarize(run)

    def f(x: Any, d: int = 2) -> str:
        return "—" if x is None else (f"{x:.{d}f}" if isinstance(x, float) else str(x))

    md = [
        f"# Run report: {run.path.name}",
        "",
        f"Folder `{run.path}`; {len(run.vehicles)} vehicle log(s), {len(run.tlogs)} .tlog file(s), "
        f"{run.duration_s:.1f} s."
        + (f" Scenario: `{run.scenario.name}`." if run.scenario is not None else ""),
        f"Trajectories from {', '.join(sorted(kinds))}.",
        "",
        "| vehicle | samples | duration [s] | detections | mean \\|e\\| [m] | max \\|e\\| [m] "
        "| distance error RMS [m] | max [m] | final mode |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        md.append(
            f"| {r['vehicle']} | {r['samples']} | {f(r['duration_s'], 1)} | "
            f"{100 * r['detection_rate']:.0f} % | {f(r['err_mean_m'])} | {f(r['err_max_m'])} | "
            f"{f(r['dist_err_rms_m'], 3)} | {f(r['dist_err_max_m'], 3)} | {r['final_mode']} |"
        )
    md.append("")
    md += _formation_md(run.path / "formation.json")
    for name, caption in figs:
        md += [f"## {caption}", "", f"![{caption}]({name})", ""]
    (out / "report.md").write_text("\n".join(md), encoding="utf-8")
    return {"out": str(out), "figures": [n for n, _ in figs], "vehicles": rows}
