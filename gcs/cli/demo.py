"""``gcs demo [--headless] [--board B] [--duration S] [--out DIR]``: the main job, end to end, in
simulation.

Starts, through the launcher (:mod:`gcs.experiments.launch`), each as its own OS process that
talks only through the real protocols:

1. ``gcs sim`` with three vehicles in line (2.5 m apart, facing north) and a static pattern
   (ID 0, ahead of the leader, facing south): MAVLink 2 boards on UDP (``--board mikrokopter``:
   the paper's MikroKopter FlightCtrl and PX4Flow, each on a pty), a rendered camera stream
   per vehicle, ground truth logged to ``sim/truth.csv``;
2. one ``gcs onboard run`` per vehicle (the paper's "3 MAVs in line", Sect. 5, with a moving
   leader as in Fig. 11–12): the leader (pattern ID 1) takes off and flies a path north on its
   own odometry (``path:0,0,-1.5;L,0,-1.5@0.25``, L from the duration, 1..4 m); follower 1
   keeps the leader's pattern 2.5 m ahead, level with its body (``pattern:1@2.5,0,-0.25;moving``),
   follower 2 follower 1's (``pattern:2@…``) — using only their cameras.  Each vehicle carries
   its ring on a 0.25 m mast (body FRD ``(0, 0, -0.25)``), facing backward: mounted lower, the
   simulator's body occluder (a 0.1 m sphere) hides the ring's lower half from behind and the
   detector never finds it;
3. the ground station (this process) on a free UDP port that the onboard computers
   (component 191) and the simulated autopilots (component 1) send to: a live view (a row
   per vehicle: onboard mode, height, patterns seen, camera distance to the followed
   pattern, control error, and a top-view strip of the chain), or, with ``--headless`` or
   when stdout is not a terminal, a line per event (a mode change, a status text) and a line
   per vehicle every ``--every`` seconds;
4. after ``--duration`` seconds of mission time (simulated, from the first vehicle leaving the
   ground: the report's time axis, also the live view's ``t``) MAV_CMD_NAV_LAND to every
   onboard computer; the onboards descend, report LANDED and exit; then every process is
   stopped (the launcher:
   SIGTERM to each process group, then SIGKILL) and the report is written (``gcs report``).

Run folder (default ``runs/<YYYYmmdd-HHMMSS>-demo``; see the launcher for the layout):
``run.json``, ``scenario.toml``, ``vehicles/``, ``sim/truth.csv``, ``<name>/`` onboard logs,
``clock_offsets.json`` (simulated time minus each onboard's clock, measured on the ground from
the LANDING_TARGET time stamps as they arrive — the report prefers the exact offset from the
camera frames' simulated time stamps in the onboard logs), ``formation.json`` (true errors and
their series) and the report (``report.md``, PNGs).  The followers' error is the Table 2 one: the distance between the true
position and the equilibrium (the true pose of the followed pattern minus the offset, turned by
the follower's true heading), over the mission after ``SETTLE_S`` (take-off and acquisition).

With ``--signing`` every MAVLink link is signed (MAVLink 2 signing): a new key per vehicle is
written to ``<run>/keys/<sysid>.key`` (0600) and named as each vehicle's ``ground.signing_key``;
the simulator signs each autopilot with it, each onboard process signs its ground and
autopilot links with it, and the ground station signs with and requires it.  The summary's
``signing`` entry counts, per vehicle, the frames the ground dropped as unsigned or badly
signed (0 in a clean run).

Exit codes: 0 when every process ran, every vehicle landed and the report was written; 1 when
a process failed or a vehicle did not land; 130 on Ctrl-C (every process stopped).
"""

from __future__ import annotations

import contextlib
import json
import math
import queue
import statistics
import threading
import time
from pathlib import Path
from typing import Any

import typer

from gcs.cli.common import EXIT_FAILURE, console, err_console, fail, print_json, runs_root
from gcs.cli.progress import progress

SPACING_M = 2.5
HEIGHT_M = 1.5
MAST_M = (0.0, 0.0, -0.25)
"""Where each vehicle carries its ring (body FRD [m]): on a mast, clear of its body."""
LEADER_SPEED_M_S = 0.25
SETTLE_S = 8.0
"""Mission time excluded from the true-error statistics: take-off and first acquisition [s]."""
NAMES = ("leader", "follower1", "follower2")
ROLES = ("leader", "follower-1", "follower-2")
MODES = ("takeoff", "track", "coast", "hold", "land", "landed", "stopped")
"""gcs.onboard.failsafe.Mode in order: the onboard HEARTBEAT's custom_mode indexes it."""


def leader_path(duration_s: float) -> str:
    """The leader's path (frame O of the leader): north at 0.25 m/s for the flight time."""
    length = min(4.0, max(1.0, LEADER_SPEED_M_S * (duration_s - SETTLE_S)))
    h = f"-{HEIGHT_M:g}"
    return f"path:0,0,{h};{length:g},0,{h}@{LEADER_SPEED_M_S:g}"


def demo_vehicles(
    duration_s: float, keys_dir: Path | None = None
) -> list[tuple[Any, tuple[float, float, float], str, str]]:
    """(config, initial position world NED [m], target spec, role) of the three vehicles;
    with ``keys_dir`` each signs with ``<keys_dir>/<sysid>.key``."""
    from gcs.config import load_vehicle

    root = Path(__file__).resolve().parents[2]
    base = load_vehicle(root / "hil_configs" / "vehicles" / "mk1.toml")
    cal = root / "hil_configs" / "cameras" / "caspa_640x480.yaml"
    off = f"{SPACING_M:g},0,{MAST_M[2]:g}"
    targets = [leader_path(duration_s), f"pattern:1@{off};moving", f"pattern:2@{off};moving"]
    out = []
    for k, (name, tgt, role) in enumerate(zip(NAMES, targets, ROLES, strict=True)):
        cfg = base.model_copy(
            update={
                "name": name,
                "sysid": k + 1,
                "pattern": base.pattern.model_copy(
                    update={"id": k + 1, "facing": "backward", "position_m": MAST_M}
                ),
                "camera": base.camera.model_copy(update={"calibration": cal, "fps": 30.0}),
                # followers wait (hover) for the leader's pattern instead of landing at once
                "failsafe": base.failsafe.model_copy(
                    update={"detection_hold_s": 2.0, "detection_land_s": 20.0}
                ),
                "onboard": base.onboard.model_copy(
                    update={"target": tgt, "takeoff_height_m": HEIGHT_M}
                ),
                "ground": base.ground.model_copy(
                    update={"signing_key": keys_dir / f"{k + 1}.key" if keys_dir else None}
                ),
            }
        )
        out.append((cfg, (SPACING_M * (2 - k), 0.0, 0.0), tgt, role))
    return out


def demo_spec(
    duration_s: float,
    ground_port: int,
    run_dir: Path,
    keys_dir: Path | None = None,
    board: str = "mavlink",
) -> Any:
    """The launcher's spec of the demo (module docstring); ``board``: the flight-board protocol
    every vehicle's simulated board serves (``mavlink`` | ``mikrokopter``)."""
    from gcs.experiments.launch import LaunchSpec, VehicleLaunch

    vs = demo_vehicles(duration_s, keys_dir)
    front = vs[0][1][0] + float(leader_path(duration_s).split(";")[1].split(",")[0])
    static = [{"id": 0, "position_m": (front + 4.0, 0.0, -HEIGHT_M), "yaw_deg": 180.0}]
    return LaunchSpec(
        name="demo",
        vehicles=[VehicleLaunch(c, p, target=t, role=r) for c, p, t, r in vs],
        world={"static_patterns": static},
        board=board,
        duration_s=None,  # the demo lands them, then they exit on their own
        runs_root=run_dir.parent,
        ground_url=f"udpout:127.0.0.1:{ground_port}",
        sim_gcs_port=ground_port,
        ready_timeout_s=120.0,
    )


class Monitor:
    """What the ground hears from each onboard computer (component 191), kept current by a
    thread: failsafe mode, last LANDING_TARGET per pattern ID (distance [m]), control error
    ``|ERR_X/Y/Z|`` [m], last STATUSTEXT; and the onboard clock offsets to simulated time."""

    def __init__(self, gs: Any, sysids: list[int], sim_time: Any = None) -> None:
        self.gs = gs
        self.sysids = sysids
        self.sim_time = sim_time
        self.lock = threading.Lock()
        self.mode: dict[int, str] = {}
        self.seen: dict[int, dict[int, tuple[float, float]]] = {s: {} for s in sysids}
        self.err: dict[int, dict[str, float]] = {s: {} for s in sysids}
        self.text: dict[int, str] = {}
        self.offsets: dict[int, list[float]] = {s: [] for s in sysids}
        self._next_offset: dict[int, float] = {}
        self.stop = threading.Event()
        self.th = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> Monitor:
        self.th.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop.set()
        self.th.join(2.0)

    def _run(self) -> None:
        types = ["HEARTBEAT", "LANDING_TARGET", "NAMED_VALUE_FLOAT", "STATUSTEXT"]
        with self.gs.subscribe(types, self.sysids) as q:
            while not self.stop.is_set():
                try:
                    now, m = q.get(timeout=0.2)
                except queue.Empty:
                    continue
                if m.get_srcComponent() != 191:
                    continue
                self._take(now, m)

    def _take(self, now: float, m: Any) -> None:
        s, kind = m.get_srcSystem(), m.get_type()
        with self.lock:
            if kind == "HEARTBEAT":
                i = int(m.custom_mode)
                self.mode[s] = MODES[i] if 0 <= i < len(MODES) else str(i)
            elif kind == "LANDING_TARGET":
                self.seen[s][int(m.target_num)] = (now, float(m.distance))
                self._offset(s, m.time_usec / 1e6)
            elif kind == "NAMED_VALUE_FLOAT":
                name = m.name if isinstance(m.name, str) else m.name.decode()
                self.err[s][name.rstrip("\x00")] = float(m.value)
            elif kind == "STATUSTEXT":
                t = m.text if isinstance(m.text, str) else m.text.decode("utf-8", "replace")
                self.text[s] = t.rstrip("\x00")

    def _offset(self, s: int, t_onboard: float) -> None:
        """Simulated time minus onboard time, sampled at most twice a second per vehicle."""
        if self.sim_time is None:
            return
        wall = time.monotonic()
        if wall < self._next_offset.get(s, 0.0):
            return
        self._next_offset[s] = wall + 0.5
        t_sim = self.sim_time()
        if t_sim is not None:
            self.offsets[s].append(t_sim - t_onboard)

    def clock_offsets(self) -> dict[int, float]:
        with self.lock:
            return {s: statistics.median(v) for s, v in self.offsets.items() if v}

    def snapshot(self) -> dict[int, dict[str, Any]]:
        now = time.monotonic()
        with self.lock:
            out = {}
            for s in self.sysids:
                seen = {i: d for i, (t, d) in self.seen[s].items() if now - t < 1.0}
                e = self.err[s]
                err = (
                    math.sqrt(sum(e.get(k, 0.0) ** 2 for k in ("ERR_X", "ERR_Y", "ERR_Z")))
                    if e
                    else None
                )
                out[s] = {"mode": self.mode.get(s, "—"), "seen": seen, "err_m": err,
                          "text": self.text.get(s, "")}  # fmt: skip
            return out


TAKEOFF_TIMEOUT_S = 60.0
"""Wall seconds the demo waits for the first take-off on top of ``--duration``."""


class MissionClock:
    """Mission time [s] for the live view: simulated time since the first vehicle left the
    ground (the report's time axis, :func:`gcs.experiments.report.takeoff_time`); 0 before take-off."""

    def __init__(self, truth_csv: Path, sim_time: Any) -> None:
        self.truth_csv, self.sim_time = truth_csv, sim_time
        self.t0: float | None = None
        self._next = 0.0

    def now(self) -> float:
        from gcs.experiments.report import takeoff_time

        if self.t0 is None and time.monotonic() >= self._next:
            self._next = time.monotonic() + 0.5
            self.t0 = takeoff_time(self.truth_csv)
        t = self.sim_time()
        return 0.0 if self.t0 is None or t is None else max(0.0, t - self.t0)


def _follow_id(target: str) -> int | None:
    if target.startswith("pattern:"):
        return int(target[8:].split("@")[0])
    return None


def _view(gs: Any, mon: Monitor, vehicles: list, t_flight: float, duration: float,
          width: int | None = 80) -> Any:  # fmt: skip
    """The live view: a row per vehicle and a top-view strip of the chain, within ``width``."""
    from rich.console import Group
    from rich.text import Text

    from gcs.cli.tables import Col, render

    states, snap = gs.vehicles(), mon.snapshot()
    cols = [Col("MAV", "right"), "role", "mode", Col("h m", "right"), "sees",
            Col("d m", "right"), Col("|e| m", "right"), "last message"]  # fmt: skip
    rows = []
    strip_pos: list[tuple[float, str]] = []
    for k, (cfg, p0, tgt, role) in enumerate(vehicles):
        s = cfg.sysid
        st, sn = states.get(s), snap.get(s, {})
        fid = _follow_id(tgt)
        seen = sn.get("seen", {})
        dist = seen.get(fid) if fid is not None else None
        alt = None if st is None else st.altitude_m
        mode = sn.get("mode", "—")
        style = {"track": "green", "coast": "yellow", "hold": "bold red"}.get(mode, "")
        rows.append([
            str(s), role, Text(mode, style=style),
            "—" if alt is None else f"{alt:.2f}",
            ",".join("?" if i == 255 else str(i) for i in sorted(seen)) or "—",
            "—" if dist is None else f"{dist:.2f}",
            "—" if sn.get("err_m") is None else f"{sn['err_m']:.2f}",
            (sn.get("text") or "")[:150],
        ])  # fmt: skip
        if st is not None and st.position_ned_m is not None:
            strip_pos.append((p0[0] + st.position_ned_m[0], "LF"[k > 0] + (str(k) if k else "")))
    title = f"gcs demo: 3 MAVs in line, t = {t_flight:4.1f} / {duration:g} s"
    lines = render(cols, rows, title=title, width=width)
    label = "top view, north → (0…12 m): |"
    n = max(12, min(60, (width or 200) - len(label) - 1))
    line = [" "] * n
    for north, name in strip_pos:  # north from 0 (left) to 12 m (right)
        i = round(north / 12.0 * (n - 3))
        for j, ch in enumerate(name):
            if 0 <= i + j < n:
                line[i + j] = ch
    return Group(*lines, Text(label + "".join(line) + "|", style="cyan"))


def _events(mon: Monitor, vehicles: list, seen: dict[int, tuple[str, str]], t: float) -> list[str]:
    """Lines for what changed since ``seen`` (updated): onboard modes and status texts."""
    out = []
    snap = mon.snapshot()
    for cfg, *_ in vehicles:
        sn = snap.get(cfg.sysid, {})
        now = (sn.get("mode", "—"), sn.get("text", ""))
        before = seen.get(cfg.sysid, ("—", ""))
        if now[0] != before[0]:
            out.append(f"t={t:5.1f} s  {cfg.name}: mode {before[0]} → {now[0]}")
        if now[1] and now[1] != before[1]:
            out.append(f"t={t:5.1f} s  {cfg.name}: {now[1]}")
        seen[cfg.sysid] = now
    return out


def _progress(gs: Any, mon: Monitor, vehicles: list, t_flight: float) -> list[str]:
    """One line per vehicle: onboard mode, height, distance to the followed pattern."""
    states, snap = gs.vehicles(), mon.snapshot()
    lines = []
    for cfg, _p0, tgt, _role in vehicles:
        s = cfg.sysid
        st, sn = states.get(s), snap.get(s, {})
        alt = None if st is None else st.altitude_m
        fid = _follow_id(tgt)
        dist = sn.get("seen", {}).get(fid) if fid is not None else None
        txt = f"t={t_flight:5.1f} s  {cfg.name}: {sn.get('mode', '—')}, h {alt or 0:.2f} m"
        if fid is not None:
            txt += ", pattern " + ("not seen" if dist is None else f"{dist:.2f} m ahead")
        lines.append(txt)
    return lines


def formation_errors(
    truth_csv: Path, static: list[dict], vehicles: list, t_from: float, t_to: float
) -> list[dict]:
    """Per vehicle, the true (Table 2) error between ``t_from`` and ``t_to`` [simulated s]:
    statistics, and its series (10 Hz: simulated time, error, equilibrium north/east) for the
    report's plots."""
    import numpy as np

    from gcs.experiments.hover import SimVehicle, traces_from_truth
    from gcs.experiments.launch import read_truth

    sv = [SimVehicle(c, p, t, r, c.sysid) for c, p, t, r in vehicles]
    traces = traces_from_truth(sv, static, read_truth(truth_csv), t_end=t_to)
    rows = []
    for tr, (cfg, _p, tgt, role) in zip(traces, vehicles, strict=True):
        t = np.asarray(tr.t)
        eq = np.asarray(tr.eq).reshape(-1, 3)
        e_all = np.linalg.norm(np.asarray(tr.pos).reshape(-1, 3) - eq, axis=1)
        sel = t >= t_from
        e = e_all[sel]
        k = slice(None, None, 3)
        rows.append({
            "vehicle": cfg.name, "role": role, "target": tgt, "samples": int(e.size),
            "mean_error_m": float(e.mean()) if e.size else None,
            "std_m": float(e.std()) if e.size else None,
            "max_error_m": float(e.max()) if e.size else None,
            "crashed": tr.crashed,
            "window_sim_s": [t_from, t_to],
            "series": {"t_sim_s": np.round(t[k], 3).tolist(),
                       "error_m": np.round(e_all[k], 4).tolist(),
                       "eq_n_m": np.round(eq[k, 0], 3).tolist(),
                       "eq_e_m": np.round(eq[k, 1], 3).tolist()},
        })  # fmt: skip
    return rows


def demo(
    headless: bool = typer.Option(
        False,
        "--headless",
        help="No live view: a line per event (also when stdout is not a terminal).",
    ),
    duration: float = typer.Option(
        40.0, "--duration", min=5.0, help="Mission time from take-off to landing [s]."
    ),
    out: Path | None = typer.Option(None, "--out", help="Run folder (default runs/STAMP-demo)."),
    every: float = typer.Option(
        5.0, "--every", min=0.5, help="Without the live view: seconds between progress lines."
    ),
    json_out: bool = typer.Option(False, "--json", help="Print the run summary as JSON."),
    signing: bool = typer.Option(
        False,
        "--signing",
        help="MAVLink 2 signing on every link: a new key per vehicle in RUN/keys (0600) that "
        "the simulator, the onboard processes and the ground station sign with and require.",
    ),
    board: str = typer.Option(
        "mavlink",
        "--board",
        help="Flight board of every vehicle: mavlink (MAVLink 2 over UDP) or mikrokopter "
        "(the simulated FlightCtrl and PX4Flow over their ptys, as on the paper's MAVs).",
    ),
) -> None:
    """Simulate 3 vehicles in line: take off, the leader flies, the followers keep spacing."""
    from gcs.experiments.launch import Launch, free_port_block, run_dir_for
    from gcs.experiments.report import load_run, write_report
    from gcs.links.ground import GroundStation

    if board not in ("mavlink", "mikrokopter"):
        fail(f"--board: {board!r}: expected mavlink or mikrokopter", 2)
    run_dir = (out or run_dir_for("demo", runs_root())).resolve()
    if run_dir.is_dir() and any(run_dir.iterdir()):
        fail(f"{run_dir}: not empty (a run folder holds one run); choose a new --out", 2)
    run_dir.mkdir(parents=True, exist_ok=True)
    port = free_port_block(1)
    keys: dict[int, bytes] = {}
    keys_dir = run_dir / "keys" if signing else None
    if keys_dir is not None:
        from gcs.links.signing import KeyStore

        store = KeyStore(keys_dir)
        for k in range(len(NAMES)):
            store.generate(k + 1)
        keys = store.all()
    spec = demo_spec(duration, port, run_dir, keys_dir, board)
    vehicles = demo_vehicles(duration, keys_dir)
    sysids = [c.sysid for c, *_ in vehicles]
    problems: list[str] = []
    formation: list[dict] = []
    offsets: dict[int, float] = {}
    interrupted = False
    rejected: dict[int, int] = {}
    t_land_sim = t_ready_sim = t_takeoff_sim = None
    try:
        with GroundStation([f"udpin:127.0.0.1:{port}"], keys=keys) as gs:
            err_console.print(f"demo: starting gcs sim + 3 onboard processes in {run_dir}")
            starting = progress("demo: starting", enabled=not json_out)
            with starting as step, Launch(spec, run_dir=run_dir) as run, \
                    Monitor(gs, sysids, run.sim_time) as mon:  # fmt: skip
                step.done()
                t_ready_sim = run.sim_time()
                err_console.print("demo: all processes up; taking off")
                t0 = time.monotonic()
                clock = MissionClock(run.truth_path, run.sim_time)

                def alive() -> bool:
                    ok = run.sim is not None and run.sim.poll() is None
                    return ok and all(p.poll() is None for p in run.onboards.values())

                def flying() -> bool:  # until DURATION of mission time (wall-bounded)
                    wall_ok = time.monotonic() - t0 < duration + TAKEOFF_TIMEOUT_S
                    return clock.now() < duration and wall_ok and alive()

                if headless or not console.is_terminal:  # line per event, and per --every s
                    out = err_console if json_out else console
                    next_line, last = t0, {}
                    while flying():
                        tf = clock.now()
                        for ev in _events(mon, vehicles, last, tf):
                            out.print(ev, highlight=False, soft_wrap=True)
                        if time.monotonic() >= next_line:
                            next_line += every
                            for line in _progress(gs, mon, vehicles, tf):
                                out.print(line, highlight=False, soft_wrap=True)
                        time.sleep(0.1)
                else:
                    from rich.live import Live

                    def view(tf: float) -> Any:
                        return _view(gs, mon, vehicles, tf, duration, console.width)

                    with Live(view(0.0), console=console, refresh_per_second=4,
                              transient=False) as live:  # fmt: skip
                        while flying():
                            time.sleep(0.25)
                            live.update(view(clock.now()))
                for name, p in run.onboards.items():
                    if p.poll() is not None:
                        problems.append(f"onboard {name} ended early (exit {p.returncode}; "
                                        f"log {p.stderr_path})")  # fmt: skip
                if run.sim is not None and run.sim.poll() is not None:
                    problems.append(f"the simulator stopped early (log {run.sim.stderr_path})")
                # land everything: the onboard computers descend on their own estimate
                t_land_sim = run.sim_time()
                t_takeoff_sim = clock.t0
                res = gs.command(sysids, 21, [0, 0, 0, math.nan, math.nan, math.nan, math.nan],
                                 target_component=191, timeout_s=0.5, retries=5)  # fmt: skip
                for s, r in res.items():
                    if not r.ok and run.onboards[NAMES[s - 1]].poll() is None:
                        problems.append(f"vehicle {s}: land: {r.message}")
                err_console.print("demo: landing")
                end = time.monotonic() + 20.0
                while time.monotonic() < end and any(
                    p.poll() is None for p in run.onboards.values()
                ):
                    time.sleep(0.2)
                if headless or not console.is_terminal:
                    for line in _progress(gs, mon, vehicles, clock.now()):
                        (err_console if json_out else console).print(line, highlight=False,
                                                                     soft_wrap=True)  # fmt: skip
                offsets = mon.clock_offsets()
                rejected = gs.rejected()
    except KeyboardInterrupt:
        interrupted = True
    summaries = {}
    man_path = run_dir / "run.json"
    man = json.loads(man_path.read_text()) if man_path.exists() else {}
    for v in man.get("vehicles", []):
        summ = ((v.get("result") or {}).get("summary")) or {}
        summaries[v["name"]] = summ
        if not interrupted and summ.get("final_mode") not in ("landed",):
            problems.append(f"{v['name']}: did not land (final mode {summ.get('final_mode')})")
    if interrupted:
        err_console.print(f"demo: interrupted; every process stopped; logs in {run_dir}")
        raise typer.Exit(130)
    by_name = {c.name: c.sysid for c, *_ in vehicles}
    (run_dir / "clock_offsets.json").write_text(
        json.dumps({n: offsets[s] for n, s in by_name.items() if s in offsets}, indent=2) + "\n"
    )
    if t_ready_sim is not None and t_land_sim is not None:
        truth_csv = run_dir / "sim" / "truth.csv"
        static = spec.world.get("static_patterns", [])
        with contextlib.suppress(OSError, ValueError):
            t_from = (t_takeoff_sim if t_takeoff_sim is not None else t_ready_sim) + SETTLE_S
            formation = formation_errors(truth_csv, static, vehicles, t_from, t_land_sim)
    (run_dir / "formation.json").write_text(json.dumps(formation, indent=2) + "\n")
    rep = write_report(load_run(run_dir))
    result = {
        "out": str(run_dir), "report": str(run_dir / "report.md"), "vehicles": rep["vehicles"],
        "formation": formation, "clock_offsets_s": offsets and {
            n: offsets[s] for n, s in by_name.items() if s in offsets},
        "onboard": [{k: s.get(k) for k in ("vehicle", "final_mode", "frames", "duration_s")}
                    for s in summaries.values()],
        "signing": {"keys": str(keys_dir) if keys_dir else None,
                    "rejected": {n: rejected.get(s, 0) for n, s in by_name.items()}},
        "problems": problems,
    }  # fmt: skip
    if json_out:
        print_json(result)
    else:
        from gcs.cli.tables import Col, print_table

        rows = [[r["vehicle"], r["role"], f"{r['mean_error_m']:.3f}", f"{r['std_m']:.3f}",
                 f"{r['max_error_m']:.3f}", str(r["samples"])]
                for r in formation if r["mean_error_m"] is not None]  # fmt: skip
        if rows:
            print_table(
                ["vehicle", "role", *(Col(c, "right") for c in ("mean m", "std m", "max m",
                                                                 "samples"))],
                rows,
                title="true error (distance from the equilibrium, on the simulator's truth)",
            )  # fmt: skip
        console.print(f"report: {run_dir / 'report.md'}", highlight=False)
    for pr in problems:
        err_console.print(f"[bold red]error:[/] {pr}", highlight=False)
    if problems:
        raise typer.Exit(EXIT_FAILURE)


def register(root: typer.Typer) -> None:
    root.command("demo", rich_help_panel="Ground station")(demo)
