"""Runs (folders of onboard logs) and their reports: verdict, measures, trajectories, relative
distances, errors — on one time axis.

A *run directory* holds the logs the onboard processes wrote (docs/ONBOARD.md, "Logs"): per
vehicle ``<name>-<YYYYmmdd-HHMMSS>.csv`` (columns :data:`gcs.onboard.logs.COLUMNS`) and
``.tlog``; optionally a scenario TOML (``scenario.toml`` or any ``*.toml`` that loads as a
scenario) for obstacles, static patterns, targets and the pattern ID of each vehicle, the
simulator's truth CSV (``sim/truth.csv``), ``run.json`` (the launcher's manifest: each onboard's
mode changes) and ``formation.json`` (``gcs demo``: the true errors and their series).
:func:`find_runs` finds such folders; :func:`write_report` writes ``report.md`` — its first line
says whether the mission did what it was asked (:func:`verdict`), then the time base, a glossary
of every measure (:data:`GLOSSARY`), one table per vehicle and the mode changes — and

* ``trajectories.png`` — top view of each path (truth, else odometry from its own origin) with
  its target track, obstacles and static patterns; axes span the data;
* ``distances.png`` — per vehicle that saw patterns: camera distance, true distance (at each
  frame's capture time) and the target distance (as the paper's Fig. 19/21);
* ``errors.png`` — per vehicle: control error ``|e_I|`` (eq. 9) and true error over time.

*Time*: mission time ``t`` [s] counts from take-off — the first vehicle leaving the ground, on the
simulator's clock (:attr:`Run.t0_sim`).  Each onboard log is put on the simulator's clock by its
offset (:func:`log_offset`): the camera frames' own simulated time stamps (``det_src_t_s``) when
logged, else ``clock_offsets.json``.  Ground truth at a detection is taken at the frame's capture
time, not at the control step that logged it.

Ground-truth distances need the seen pattern's true position: a static pattern's position from
the scenario, or the true pose of the vehicle carrying that pattern ID (+ its mount offset turned
by that vehicle's true yaw).  Unread IDs, shared IDs, or no scenario: the pattern is the
candidate whose true distance matches the camera's best (median over the run, < 0.5 m; without a
scenario camera and pattern are taken at the body origins, so their mount offsets show as a
bias).  Everything is SI, world NED.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs.errors import DataError
from gcs.inputs import check_file, load_json

_STAMP = re.compile(r"^(?P<name>.+)-(?P<stamp>\d{8}-\d{6})$")


@dataclass
class VehicleLog:
    name: str
    path: Path
    cols: dict[str, Any]
    offset_s: float | None = None
    """Simulated time minus this log's clock [s] at its start (None: no simulator clock)."""
    offset_source: str = ""
    clock_map: tuple[np.ndarray, np.ndarray] | None = None
    """(log times, simulated times) of its camera frames, increasing: the log → simulator
    mapping where the simulator slipped behind real time (the offset drifts)."""

    def to_sim(self, t: np.ndarray) -> np.ndarray:
        """Log times as simulated times (:attr:`clock_map`, else :attr:`offset_s`; NaN without)."""
        t = np.asarray(t, dtype=float)
        if self.clock_map is not None:
            tl, ts = self.clock_map
            return t + np.interp(t, tl, ts - tl)  # constant offset beyond the ends
        return t + (np.nan if self.offset_s is None else self.offset_s)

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
    truth: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    """Ground truth per vehicle name on the simulator's clock: ``t``, ``pos`` (n, 3), ``yaw``."""
    t0_sim: float | None = None
    """Mission time zero on the simulator's clock: the first vehicle leaving the ground [s]."""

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
    _time_axis(run)
    return run


def _read_truth_csv(path: Path) -> dict[int, dict[str, np.ndarray]]:
    """The simulator's truth log (``gcs sim --truth-log``) per sysid: time [s] and columns."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    if data.size == 0:
        return {}
    data = np.atleast_1d(data)
    return {int(s): {k: data[k][data["sysid"] == s] for k in data.dtype.names}
            for s in np.unique(data["sysid"])}  # fmt: skip


def takeoff_time(truth_csv: Path) -> float | None:
    """The first simulated time [s] a vehicle of the simulator's truth log is off the ground
    (``on_ground`` 0), None before (or without the file / the column)."""
    import csv

    try:
        with truth_csv.open(newline="") as f:
            rd = csv.reader(f)
            head = next(rd, [])
            if "on_ground" not in head:
                return None
            k = head.index("on_ground")
            for row in rd:
                if len(row) == len(head) and row[k] == "0":
                    return float(row[0])
    except (OSError, ValueError):
        return None
    return None


def _add_sim_truth(run: Run) -> None:
    """Ground truth for the report (:attr:`Run.truth`) and as ``truth_*`` columns at the rows:
    from ``sim/truth.csv`` (separate processes: the camera stream carries no truth) on the
    simulator's clock, each log put on it by its offset (:func:`log_offset`); else from the
    logs' own ``truth_*`` columns (the in-process harness: one clock)."""
    truth_csv = run.path / "sim" / "truth.csv"
    sysid = {}
    if run.scenario is not None:
        sysid = {vc.name: vc.sysid for vc in run.scenario.resolved_vehicles}
    table: dict[int, dict[str, np.ndarray]] = {}
    if truth_csv.exists() and sysid:
        try:
            check_file(truth_csv, "log")  # a regular file within the log limit
            table = _read_truth_csv(truth_csv)
        except (OSError, ValueError, DataError):
            table = {}
    for v in run.vehicles:
        v.offset_s, v.offset_source = log_offset(run, v)
        tr = table.get(sysid.get(v.name, -1))
        if tr is not None and len(tr["time_s"]) >= 2:
            run.truth[v.name] = {
                "t": tr["time_s"],
                "pos": np.stack([tr["north_m"], tr["east_m"], tr["down_m"]], axis=1),
                "yaw": np.unwrap(tr["yaw_rad"]),
                "on_ground": tr.get("on_ground"),
            }
        elif v.has("truth_n_m"):
            ok = np.isfinite(v.col("truth_n_m"))
            run.truth[v.name] = {
                "t": v.t[ok],
                "pos": np.stack([v.col(f"truth_{a}_m")[ok] for a in "ned"], axis=1),
                "yaw": np.unwrap(np.nan_to_num(v.col("truth_yaw_rad")[ok])),
                "on_ground": None,
            }
            if v.offset_s is None:
                v.offset_s, v.offset_source = 0.0, "the log's own clock (in-process simulation)"
        if v.has("truth_n_m") or v.name not in run.truth or v.offset_s is None:
            continue
        t = v.to_sim(v.t)
        pos, yaw, inside = truth_at(run, v.name, t)
        for k, a in enumerate("ned"):
            v.cols[f"truth_{a}_m"] = np.where(inside, pos[:, k], np.nan).tolist()
        v.cols["truth_yaw_rad"] = np.where(inside, yaw, np.nan).tolist()


def log_offset(run: Run, v: VehicleLog) -> tuple[float | None, str]:
    """Simulated time minus the log's clock [s] at its start, and where it comes from: the
    camera frames' own time stamps (``det_src_t_s``, the simulated exposure time, against
    ``det_t_s``, the same instant on the onboard clock) — exact up to the camera link's fastest
    latency, and followed through the run (:attr:`VehicleLog.clock_map`, set here); else
    ``clock_offsets.json`` (name → offset, measured by ``gcs demo`` on the ground as messages
    arrive: late by the ground's own latency)."""

    if v.has("det_src_t_s") and v.has("det_t_s"):
        tl, ts = v.col("det_t_s"), v.col("det_src_t_s")
        ok = np.isfinite(tl) & np.isfinite(ts)
        if ok.any():
            tl, first = np.unique(tl[ok], return_index=True)
            ts = ts[ok][first]
            v.clock_map = (tl, ts)
            return float(ts[0] - tl[0]), "the camera frames' simulated time stamps"
    off_json = run.path / "clock_offsets.json"
    try:
        offsets = load_json(off_json, "json")
        return float(offsets[v.name]), "clock_offsets.json (measured on the ground)"
    except (DataError, KeyError, TypeError, ValueError):
        return None, ""


def truth_at(run: Run, name: str, t_sim: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position (n, 3) NED [m], yaw (n,) [rad], inside (n,) bool) of vehicle ``name``'s ground
    truth interpolated at simulated times ``t_sim``."""
    tr = run.truth[name]
    t = np.asarray(t_sim, dtype=float)
    pos = np.stack([np.interp(t, tr["t"], tr["pos"][:, k]) for k in range(3)], axis=1)
    yaw = np.interp(t, tr["t"], tr["yaw"])
    inside = np.isfinite(t) & (t >= tr["t"][0]) & (t <= tr["t"][-1])
    return pos, yaw, inside


def _height(v: VehicleLog) -> np.ndarray:
    for c in ("flow_dist_m", "tel_alt_m"):
        if v.has(c):
            return v.col(c)
    return -v.col("pos_d_o_m")


def _time_axis(run: Run) -> None:
    """Mission time zero (:attr:`Run.t0_sim`): the first time any vehicle leaves the ground —
    from the truth's ``on_ground`` flag, else the first truth height above 5 cm, else (per
    log, no common clock) the first row measuring 10 cm of height."""
    starts = []
    for name, tr in run.truth.items():
        og = tr.get("on_ground")
        air = (og == 0) if og is not None else (tr["pos"][:, 2] < -0.05)
        del name
        if air.any():
            starts.append(float(tr["t"][np.argmax(air)]))
    if starts:
        run.t0_sim = min(starts)


def mission_time(run: Run, v: VehicleLog, t_log: np.ndarray | None = None) -> np.ndarray:
    """The log's times (default: its rows) as mission time [s] (module docstring)."""
    t = v.t if t_log is None else np.asarray(t_log, dtype=float)
    if run.t0_sim is not None and v.offset_s is not None:
        return v.to_sim(t) - run.t0_sim
    h = _height(v)
    air = np.nan_to_num(h) > 0.1
    t0 = float(v.t[np.argmax(air)]) if air.any() else float(v.t[0])
    return t - t0


# --------------------------------------------------------------------------------------------
# analysis


def _targets(run: Run) -> dict[str, Any]:
    """Vehicle name → (target spec, initial position world NED) from the scenario."""
    out: dict[str, Any] = {}
    sc = run.scenario
    if sc is None:
        return out
    for sv, vc in zip(sc.vehicles, sc.resolved_vehicles, strict=True):
        out[vc.name] = (vc.onboard.target, np.asarray(sv.initial_position_m, dtype=float))
    return out


def _pattern_sources(run: Run) -> list[tuple[int | None, Any]]:
    """Every pattern in the run: (ID, ("static", position)) or (ID, ("vehicle", name, mount
    offset body FRD)).  Without a scenario each other logged vehicle is a candidate carrying an
    unknown ID at its body origin."""
    out: list[tuple[int | None, Any]] = []
    sc = run.scenario
    names = {v.name for v in run.vehicles}
    if sc is None:
        return [(None, ("vehicle", n, np.zeros(3))) for n in sorted(names)]
    for sp in sc.world.static_patterns:
        out.append((sp.id, ("static", np.asarray(sp.position_m, dtype=float))))
    for vc in sc.resolved_vehicles:
        if vc.name in names:
            out.append((vc.pattern.id, ("vehicle", vc.name, np.asarray(vc.pattern.position_m))))
    return out


def _rotate_yaw(off: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * off[0] - s * off[1], s * off[0] + c * off[1], np.full_like(c, off[2])], 1)


def _camera_offset(run: Run, name: str) -> np.ndarray | None:
    if run.scenario is None:
        return None
    for vc in run.scenario.resolved_vehicles:
        if vc.name == name:
            return np.asarray(vc.camera.mount.position_m, dtype=float)
    return None


def target_distance(run: Run, v: VehicleLog) -> tuple[int | None, float | None]:
    """(pattern ID, camera-to-pattern distance [m]) a pattern follower is asked to hold: its
    target offset (pattern seen from the *body origin*, frame I) minus the camera's mount
    position — a follower holding a 2.5 m offset with its camera 0.12 m ahead sees the pattern
    at ~2.40 m.  (None, None) for other targets."""
    from gcs.onboard.targets import PatternHold, parse_target

    spec = _targets(run).get(v.name, (None, None))[0]
    cam = _camera_offset(run, v.name)
    if not spec or cam is None:
        return None, None
    tgt = parse_target(spec)
    if not isinstance(tgt, PatternHold):
        return None, None
    return tgt.pattern_id, float(np.linalg.norm(np.asarray(tgt.relative_m, dtype=float) - cam))


def relative_distances(run: Run, v: VehicleLog) -> dict[str, Any] | None:
    """Camera-measured and true distance [m] to the pattern ``v`` saw, at each detection's
    capture time (``t``: mission time [s]); the truth is evaluated at the frame's own
    (simulated) capture time, the seen pattern found by its ID, or — an unread ID, or no
    scenario — by the candidate whose true distance matches the camera's best (median over the
    run, < 0.5 m).  ``follow_id``, ``target``: :func:`target_distance`."""
    if not v.has("det_x_cam_m"):
        return None
    cam = np.sqrt(v.col("det_x_cam_m") ** 2 + v.col("det_y_cam_m") ** 2 + v.col("det_z_cam_m") ** 2)
    has = np.isfinite(cam)
    t_cap = np.where(np.isfinite(v.col("det_t_s")), v.col("det_t_s"), v.t)
    t_sim = v.col("det_src_t_s")
    if v.offset_s is not None:
        t_sim = np.where(np.isfinite(t_sim), t_sim, v.to_sim(t_cap))
    ids = v.col("det_id")
    truth = np.full_like(cam, np.nan)
    if v.name in run.truth and np.isfinite(t_sim).any():
        me, yaw, inside = truth_at(run, v.name, np.nan_to_num(t_sim))
        cam_off = _camera_offset(run, v.name)
        if cam_off is not None:  # the camera sits at its mount, turned by the true yaw
            me = me + _rotate_yaw(cam_off, yaw)
        cands = []
        for pid, src in _pattern_sources(run):
            if src[0] == "static":
                p = np.broadcast_to(src[1], me.shape)
            elif src[1] != v.name and src[1] in run.truth:
                p0, y0, _ = truth_at(run, src[1], np.nan_to_num(t_sim))
                p = p0 + _rotate_yaw(src[2], y0)
            else:
                continue
            cands.append((pid, np.linalg.norm(p - me, axis=1)))
        groups = {int(i) for i in ids[np.isfinite(ids) & has]}
        for pid in [*sorted(groups), None]:
            sel = has & inside & ((ids == pid) if pid is not None else ~np.isfinite(ids))
            if not sel.any():
                continue
            pool = [d for i, d in cands if i == pid] if pid is not None else []
            if len(pool) != 1:  # unknown, unread or shared ID: the best-matching candidate
                pool = [d for i, d in cands if pid is None or i == pid or i is None] or pool
                errs = [float(np.median(np.abs(d[sel] - cam[sel]))) for d in pool]
                if not errs or min(errs) > 0.5:
                    continue
                pool = [pool[int(np.argmin(errs))]]
            truth[sel] = pool[0][sel]
    t_m = mission_time(run, v, t_cap)
    follow, target = target_distance(run, v)
    return {"t": t_m, "camera": cam, "truth": truth, "id": ids, "follow_id": follow,
            "target": target}  # fmt: skip


def formation(run: Run) -> list[dict[str, Any]]:
    """The true errors ``gcs demo`` measured (``formation.json``), [] without it."""
    try:
        rows = load_json(run.path / "formation.json", "json")
    except DataError:
        return []
    return rows if isinstance(rows, list) else []


def summarize(run: Run) -> list[dict[str, Any]]:
    """One row per vehicle (the measures of :data:`GLOSSARY`)."""
    truth_rows = {r.get("vehicle"): r for r in formation(run)}
    targets = _targets(run)
    rows = []
    for v in run.vehicles:
        t = v.t
        err = np.sqrt(v.col("err_x_i_m") ** 2 + v.col("err_y_i_m") ** 2 + v.col("err_z_i_m") ** 2)
        finite = err[np.isfinite(err)]
        n_det = v.col("n_det")
        h = _height(v)
        tr = truth_rows.get(v.name, {})
        row: dict[str, Any] = {
            "vehicle": v.name,
            "role": tr.get("role"),
            "target": targets.get(v.name, (tr.get("target"), None))[0],
            "samples": len(t),
            "duration_s": float(np.nanmax(t) - np.nanmin(t)) if len(t) else 0.0,
            "flight_s": float(np.sum(np.diff(t)[(np.nan_to_num(h) > 0.1)[1:]])) if len(t) > 1
            else 0.0,
            "detection_rate": float(np.mean(np.nan_to_num(n_det) > 0)) if len(t) else 0.0,
            "err_mean_m": float(np.mean(finite)) if finite.size else None,
            "err_max_m": float(np.max(finite)) if finite.size else None,
            "true_err_mean_m": tr.get("mean_error_m"),
            "true_err_std_m": tr.get("std_m"),
            "true_err_max_m": tr.get("max_error_m"),
            "final_mode": v.cols.get("mode", [""])[-1] if v.cols.get("mode") else "",
            "dist_err_rms_m": None,
            "dist_err_max_m": None,
            "dist_target_m": None,
        }  # fmt: skip
        d = relative_distances(run, v)
        if d is not None:
            row["dist_target_m"] = d["target"]
            ok = np.isfinite(d["camera"]) & np.isfinite(d["truth"])
            if ok.any():
                de = d["camera"][ok] - d["truth"][ok]
                row["dist_err_rms_m"] = float(np.sqrt(np.mean(de**2)))
                row["dist_err_max_m"] = float(np.max(np.abs(de)))
        rows.append(row)
    return rows


TRUE_ERROR_OK_M = 0.3
"""A vehicle kept its target when its true error's mean is at most this [m]."""

GLOSSARY = [
    ("mission time t", "seconds since the first vehicle left the ground; every table and plot "
     "uses it"),
    ("control error \\|e\\|", "the length of eq. (9)'s position error in frame I as the "
     "onboard computed it from its own estimate (camera + PX4Flow) — what its controller saw; "
     "mean and max over the logged control steps"),
    ("true error", "Table 2's measure from ground truth: the distance between the vehicle's "
     "true position and its equilibrium (a follower: the true pose of the pattern it follows "
     "minus the target offset turned by its true heading; the path leader: the nearest point of "
     "its path); mean, std and max after take-off and acquisition"),
    ("camera distance", "\\|p_C\\|, camera to pattern centre, from the onboard detection (eq. 7)"),
    ("true distance", "the same distance from ground truth at the frame's capture time"),
    ("distance error", "camera distance minus true distance (RMS and largest magnitude)"),
    ("target distance", "the camera distance a follower is asked to hold: its target offset "
     "(pattern seen from the body origin) minus its camera's mount position"),
    ("detections", "share of the control steps with at least one pattern detected"),
]  # fmt: skip


def verdict(run: Run, rows: list[dict[str, Any]]) -> str:
    """One sentence: did the mission do what it was asked?  With the demo's true errors
    (``formation.json``): every vehicle kept its target (true error mean <=
    ``TRUE_ERROR_OK_M``), none crashed, all landed.  Without them only the landings are known."""
    landed = [f"{r['vehicle']} ended in mode {r['final_mode'] or 'unknown'}"
              for r in rows if r["final_mode"] != "landed"]  # fmt: skip
    n = len(rows)
    form = formation(run)
    if not form:
        if landed:
            return ("**Not all vehicles landed**: " + "; ".join(landed)
                    + " (no ground-truth targets in this run to check).")  # fmt: skip
        return (
            f"**All {n} vehicles landed normally** (no ground-truth targets in this run to check)."
        )
    problems = list(landed)
    for f in form:
        if f.get("crashed"):
            problems.append(f"{f['vehicle']} crashed")
        elif f.get("mean_error_m") is not None and f["mean_error_m"] > TRUE_ERROR_OK_M:
            problems.append(
                f"{f['vehicle']} missed its target (true error mean {f['mean_error_m']:.2f} m > "
                f"{TRUE_ERROR_OK_M:g} m)"
            )
    if problems:
        return "**Mission not accomplished**: " + "; ".join(problems) + "."
    return (
        f"**Mission accomplished**: all {n} vehicles flew their targets (true error mean "
        f"<= {TRUE_ERROR_OK_M:g} m each) and landed."
    )


_TRANSITION = re.compile(r"^t=(?P<t>-?[\d.]+)s (?P<rest>.*)$")


def events(run: Run) -> list[tuple[float, str, str]]:
    """(mission time [s], vehicle, event) of each onboard's mode changes (``run.json``)."""
    try:
        man = load_json(run.path / "run.json", "json")
    except DataError:
        return []
    by_name = {v.name: v for v in run.vehicles}
    out = []
    for mv in man.get("vehicles", []):
        v = by_name.get(mv.get("name"))
        summ = (mv.get("result") or {}).get("summary") or {}
        for text in summ.get("transitions", []):
            m = _TRANSITION.match(text)
            if v is None or m is None:
                continue
            t = float(mission_time(run, v, np.array([float(m.group("t"))]))[0])
            out.append((t, v.name, m.group("rest")))
    return sorted(out)


# --------------------------------------------------------------------------------------------
# figures


def _limits(values: list[np.ndarray], margin: float = 0.1, min_span: float = 0.5) -> tuple:
    x = np.concatenate([np.asarray(a, dtype=float).ravel() for a in values])
    x = x[np.isfinite(x)]
    if x.size == 0:
        return (-1.0, 1.0)
    lo, hi = float(x.min()), float(x.max())
    pad = max(margin * (hi - lo), (min_span - (hi - lo)) / 2, 0.0)
    return (lo - pad, hi + pad)


def _formation_series(run: Run) -> dict[str, dict[str, np.ndarray]]:
    out = {}
    for f in formation(run):
        s = f.get("series")
        if s and s.get("t_sim_s"):
            out[f["vehicle"]] = {k: np.asarray(x, dtype=float) for k, x in s.items()}
    return out


def _planned_track(run: Run, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(north, east) of a path or hover target in the world (its odometry origin at the
    initial position); empty for a pattern target (its equilibrium moves: ``formation.json``)."""
    from gcs.onboard.targets import OdometryHover, Trajectory, parse_target

    spec, p0 = _targets(run).get(name, (None, None))
    if not spec:
        return np.zeros(0), np.zeros(0)
    tgt = parse_target(spec)
    if isinstance(tgt, Trajectory):
        pts = np.asarray(tgt.waypoints_m, dtype=float)
    elif isinstance(tgt, OdometryHover) and tgt.position_m is not None:
        pts = np.asarray([tgt.position_m], dtype=float)
    else:
        return np.zeros(0), np.zeros(0)
    return pts[:, 0] + p0[0], pts[:, 1] + p0[1]


def fig_trajectories(run: Run) -> Any:
    """Top view (east right, north up): each vehicle's path (truth, else odometry from its
    origin) and its target (equilibrium track, dashed), static patterns and obstacles; the
    axes span the data (not to scale when one span is much smaller)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 6))
    _plot_obstacles(ax, run.scenario)
    series = _formation_series(run)
    ns, es = [], []
    for v in run.vehicles:
        n, e, kind = _xy(v)
        ok = np.isfinite(n) & np.isfinite(e)
        if not ok.any():
            continue
        (line,) = ax.plot(e[ok], n[ok], lw=1.4, label=f"{v.name} ({kind})")
        ax.plot(e[ok][0], n[ok][0], "o", color=line.get_color(), ms=5)
        ax.plot(e[ok][-1], n[ok][-1], "s", color=line.get_color(), ms=5)
        ns.append(n[ok])
        es.append(e[ok])
        s = series.get(v.name)
        tn, te = (s["eq_n_m"], s["eq_e_m"]) if s is not None else _planned_track(run, v.name)
        if tn.size:
            ax.plot(te, tn, "--", lw=1, color=line.get_color(), alpha=0.8,
                    label=f"{v.name} target")  # fmt: skip
            ns.append(tn)
            es.append(te)
    if run.scenario is not None:
        for sp in run.scenario.world.static_patterns:
            ns.append(np.array([sp.position_m[0]]))
            es.append(np.array([sp.position_m[1]]))
    ax.set_xlim(*_limits(es or [np.zeros(1)]))
    ax.set_ylim(*_limits(ns or [np.zeros(1)]))
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    stretched = max(x1 - x0, y1 - y0) > 3 * min(x1 - x0, y1 - y0)
    ax.set_xlabel("east [m]" + (" (axes not to scale)" if stretched else ""))
    if not stretched:
        ax.set_aspect("equal", adjustable="box")
    ax.set_ylabel("north [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    ax.set_title("Top view: paths (o start, ■ end) and targets (dashed)")
    fig.tight_layout()
    return fig


def fig_distances(run: Run, dists: list[tuple[VehicleLog, dict[str, Any]]]) -> Any:
    """Per vehicle that saw patterns: camera distance, true distance and target distance over
    mission time (as the paper's Fig. 19/21); a follower's panel shows the pattern it follows."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(dists), 1, figsize=(8, 2.6 * len(dists)), squeeze=False,
                             sharex=True)  # fmt: skip
    for ax, (v, d) in zip(axes[:, 0], dists, strict=True):
        sel = np.ones(d["t"].shape, bool) if d["follow_id"] is None else d["id"] == d["follow_id"]
        t, truth = d["t"][sel], d["truth"][sel]
        ax.plot(t, d["camera"][sel], ".", ms=2, label="camera distance")
        if np.isfinite(truth).any():
            ax.plot(t, truth, "-", lw=1, color="k", label="true distance")
        else:
            ax.plot([], [], "-", color="k", label="true distance (no ground truth)")
        if d["target"] is not None:
            ax.axhline(d["target"], ls="--", color="tab:red", lw=1,
                       label=f"target distance {d['target']:.2f} m")  # fmt: skip
            title = f"{v.name}: distance to the pattern it follows (ID {d['follow_id']})"
        else:
            title = f"{v.name}: distance to the patterns it sees (no distance target)"
        ax.set_ylabel("distance [m]")
        ax.set_title(title, fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    axes[-1, 0].set_xlabel("mission time [s]")
    fig.tight_layout()
    return fig


def fig_errors(run: Run) -> Any:
    """Per vehicle: the control error |e| (onboard estimate) and the true error (ground truth)
    over mission time, with the target 0."""
    import matplotlib.pyplot as plt

    series = _formation_series(run)
    vs = run.vehicles
    fig, axes = plt.subplots(len(vs), 1, figsize=(8, 2.2 * len(vs)), squeeze=False, sharex=True)
    for ax, v in zip(axes[:, 0], vs, strict=True):
        err = np.sqrt(v.col("err_x_i_m") ** 2 + v.col("err_y_i_m") ** 2 + v.col("err_z_i_m") ** 2)
        ax.plot(mission_time(run, v), err, lw=1, label="control error |e| (onboard estimate)")
        s = series.get(v.name)
        if s is not None and run.t0_sim is not None:
            ts = s["t_sim_s"] - run.t0_sim
            keep = ts >= float(np.nanmin(mission_time(run, v)))  # while its log runs
            ax.plot(ts[keep], s["error_m"][keep], lw=1, color="k",
                    label="true error (ground truth)")  # fmt: skip
        ax.axhline(0.0, ls="--", color="tab:red", lw=1, label="target 0")
        ax.set_ylabel("[m]")
        ax.set_title(v.name, fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("mission time [s]")
    fig.tight_layout()
    return fig


def _xy(v: VehicleLog) -> tuple[np.ndarray, np.ndarray, str]:
    if v.has("truth_n_m"):
        return v.col("truth_n_m"), v.col("truth_e_m"), "truth"
    return v.col("pos_n_o_m"), v.col("pos_e_o_m"), "odometry"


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


# --------------------------------------------------------------------------------------------
# the report


def _time_md(run: Run) -> list[str]:
    lines = []
    if run.t0_sim is not None:
        lines.append(
            f"Time: mission time t [s] from take-off (the first vehicle leaving the ground), "
            f"on the simulator's clock: t = simulated time − {run.t0_sim:.2f} s."
        )
        offs = []
        for v in run.vehicles:
            if v.offset_s is None:
                continue
            txt = f"{v.name} t = onboard time {v.offset_s - run.t0_sim:+.2f} s"
            if v.clock_map is not None:
                drift = float(np.ptp(v.clock_map[1] - v.clock_map[0]))
                if drift > 0.25:  # beyond the camera link's jitter
                    txt += f" at its start, drifting by {drift:.2f} s (the simulator slipped)"
            offs.append(txt)
        srcs = sorted({v.offset_source for v in run.vehicles if v.offset_source})
        if offs:
            lines.append(
                "Onboard logs (CSV rows, `onboard.log` lines): "
                + "; ".join(offs)
                + f" (from {', '.join(srcs)})."
            )
        win = next((f.get("window_sim_s") for f in formation(run) if f.get("window_sim_s")), None)
        if win:
            a, b = (float(x) - run.t0_sim for x in win)
            lines.append(f"True errors over t = {a:.1f} … {b:.1f} s (after take-off and "
                         "acquisition).")  # fmt: skip
    else:
        lines.append(
            "Time: mission time t [s] from each vehicle's own take-off (no common clock in "
            "this run)."
        )
    return lines


def write_report(run: Run, out: str | Path | None = None) -> dict[str, Any]:
    """Write the PNGs and report.md into ``out`` (default: the run folder); return a summary."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out) if out is not None else run.path
    out.mkdir(parents=True, exist_ok=True)
    figs: list[tuple[str, str]] = []

    def save(fig: Any, name: str, caption: str) -> None:
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        figs.append((name, caption))

    save(fig_trajectories(run), "trajectories.png", "Top view of the trajectories")
    dists = [(v, relative_distances(run, v)) for v in run.vehicles]
    dists = [(v, d) for v, d in dists if d is not None and np.isfinite(d["camera"]).any()]
    if dists:
        save(fig_distances(run, dists), "distances.png",
             "Relative distance: camera, ground truth and target")  # fmt: skip
    save(fig_errors(run), "errors.png", "Control error and true error over time")
    rows = summarize(run)

    def f(x: Any, d: int = 2) -> str:
        return "—" if x is None else (f"{x:.{d}f}" if isinstance(x, float) else str(x))

    kinds = sorted({_xy(v)[2] for v in run.vehicles})
    md = [
        f"# Run report: {run.path.name}",
        "",
        verdict(run, rows),
        "",
        f"Folder `{run.path}`; {len(run.vehicles)} vehicle log(s), {len(run.tlogs)} .tlog file(s), "
        f"{run.duration_s:.1f} s."
        + (f" Scenario: `{run.scenario.name}`." if run.scenario is not None else "")
        + f" Trajectories from {', '.join(kinds)}.",
        *_time_md(run),
        "",
        "## Measures",
        "",
        *[f"- **{k}**: {d}." for k, d in GLOSSARY],
        "",
        "## Vehicles",
        "",
        "| vehicle | samples | flight [s] | detections | control error mean / max [m] "
        "| true error mean / std / max [m] | distance error RMS / max [m] "
        "| target distance [m] | final mode |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        te = "—" if r["true_err_mean_m"] is None else (
            f"{r['true_err_mean_m']:.3f} / {f(r['true_err_std_m'], 3)} / "
            f"{f(r['true_err_max_m'], 3)}")  # fmt: skip
        md.append(
            f"| {r['vehicle']} | {r['samples']} | {f(r['flight_s'], 1)} | "
            f"{100 * r['detection_rate']:.0f} % | {f(r['err_mean_m'])} / {f(r['err_max_m'])} | "
            f"{te} | {f(r['dist_err_rms_m'], 3)} / {f(r['dist_err_max_m'], 3)} | "
            f"{f(r['dist_target_m'])} | {r['final_mode']} |"
        )
    targets = [(r["vehicle"], r["target"]) for r in rows if r["target"]]
    if targets:
        md += ["", "Targets: " + "; ".join(f"{n} `{t}`" for n, t in targets) + "."]
    ev = events(run)
    if ev:
        md += ["", "## Events", "", "| t [s] | vehicle | mode change |", "|---|---|---|"]
        md += [f"| {t:.2f} | {n} | {e} |" for t, n, e in ev]
    md.append("")
    for name, caption in figs:
        md += [f"## {caption}", "", f"![{caption}]({name})", ""]
    (out / "report.md").write_text("\n".join(md), encoding="utf-8")
    return {"out": str(out), "figures": [n for n, _ in figs], "vehicles": rows,
            "verdict": verdict(run, rows), "t0_sim_s": run.t0_sim}  # fmt: skip
