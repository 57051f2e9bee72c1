"""Process orchestration: ``gcs sim`` plus one ``gcs onboard run`` per vehicle, as separate OS
processes over the real protocols, with one run directory and a clean shutdown.

Used by ``gcs experiment hover`` (Table 2), ``gcs bench onboard --processes N``, and meant for
``gcs demo`` / ``gcs mission run`` (docs/ONBOARD.md, "Launcher").

Library API::

    from gcs.experiments.launch import Launch, LaunchSpec, VehicleLaunch

    spec = LaunchSpec(
        name="pair",
        vehicles=[VehicleLaunch(cfg1, (5.0, 0, 0), target="pattern:0@2.5,0,0", role="leader"),
                  VehicleLaunch(cfg2, (2.5, 0, 0), target="pattern:12@2.5,0,-0.25;moving")],
        world={"static_patterns": [{"id": 0, "position_m": (7.6, 0, -1.5), "yaw_deg": 180}]},
        board="mavlink", speed=1.0, duration_s=40.0,
    )
    with Launch(spec) as run:        # writes configs, starts the sim, waits for its endpoints,
        run.wait()                   # starts the onboards, waits until each one is flying;
    run.results                      # wait(): until the onboards end (their --duration)
                                     # leaving the block stops everything (also on error/Ctrl-C)

Run directory ``<runs_root>/<YYYYmmdd-HHMMSS>-<name>/``::

    run.json                  manifest: spec, commands, pids, endpoints, exit codes, files,
                              sim times of readiness and end, status (completed/error/interrupted)
    scenario.toml             the scenario given to gcs sim
    vehicles/<name>.toml      each vehicle as the simulator sees it
    sim/truth.csv             ground truth (gcs sim --truth-log; 100 Hz, world NED)
    sim/endpoints.json        gcs sim --endpoints-file
    sim/sim.log               gcs sim's stderr
    <name>/vehicle.toml       the exact config its onboard process ran (board/camera URLs filled)
    <name>/<name>-<stamp>.tlog, .csv   the onboard logs
    <name>/summary.json       gcs onboard run --json;  <name>/onboard.log its stderr

Ports: vehicle k's MAVLink API link (the onboard listens ``udpin:127.0.0.1:A+k-1``) and camera
(``sim://127.0.0.1:C+k-1``) from blocks of free ports found at start; the simulator's own UDP
ports are ephemeral; ``sim_gcs_port`` / ``ground_url`` connect a ground station (default none).
With ``board="mikrokopter"`` the simulator serves FlightCtrl and PX4Flow on ptys, which the
onboards open (paths from the endpoint file).

Shutdown: every child runs in its own session (process group) with a parent-death signal
(SIGTERM if the launcher itself dies); :meth:`Launch.stop` sends SIGTERM to each group
(onboards first, then the simulator), waits ``term_timeout_s``, then SIGKILLs what is left.

Time: with ``speed`` k the simulator runs k× real time and each onboard clock at rate k
(``gcs onboard run --clock wall``).  ``--clock sim`` (follow the frames' simulated time) is
not the default yet: in one CI run of the FSS flight test a vehicle's estimator then received
no flow or altitude sample and never finished its take-off (docs/ONBOARD.md, "Clock").  The
simulator's current time is read from the tail of the (line-buffered) truth log
(:meth:`Launch.sim_time`) — how readiness and end are put on the truth log's time axis.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs.config import BoardProtocol, VehicleConfig
from gcs.errors import GcsError, UsageError

GCS_CMD = [sys.executable, "-m", "gcs.cli.main"]


class LaunchError(GcsError):
    """A launched process failed to start or to become ready (message names it)."""


@dataclass
class VehicleLaunch:
    """One vehicle of a launch: its config (board/camera URLs are filled in by the launcher),
    initial state (world NED [m], yaw [deg]), target spec (None = the config's), role text,
    and whether it gets an onboard process (False = simulated only, e.g. flown by the ground)."""

    config: VehicleConfig
    initial_position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    target: str | None = None
    role: str = ""
    initial_yaw_deg: float = 0.0
    onboard: bool = True
    extra_args: list[str] = field(default_factory=list)


@dataclass
class LaunchSpec:
    """What to launch (module docstring).

    world: a :class:`gcs.config.WorldConfig` mapping (static_patterns, obstacles, wind, faults);
    board: ``mavlink`` | ``mikrokopter``; speed: simulated seconds per wall second;
    duration_s: each onboard's ``--duration`` [simulated s] (None = until stopped);
    sim_extra_s: the simulator's own duration cap beyond that (it is stopped earlier);
    ready_timeout_s: wall seconds for the simulator's endpoints and for each onboard's start;
    clock: each onboard's ``--clock`` (``wall``, or ``sim``: follow the simulated time of the
    camera frames, so that a simulator slowed by the machine's load does not stretch the
    odometry — docs/ONBOARD.md "Clock").
    """

    name: str
    vehicles: list[VehicleLaunch]
    world: dict[str, Any] = field(default_factory=dict)
    board: str = "mavlink"
    speed: float = 1.0
    duration_s: float | None = None
    seed: int = 0
    runs_root: Path = Path("runs")
    sim_gcs_port: int = 0
    ground_url: str = "none"
    sim_extra_s: float = 120.0
    ready_timeout_s: float = 60.0
    term_timeout_s: float = 5.0
    sim_args: list[str] = field(default_factory=list)
    clock: str = "wall"
    warm_cache: bool = True
    """Build one detector in a helper process while the simulator starts, so that numba's
    on-disk cache is fresh before N onboards start (else each compiles the kernels itself,
    N× the CPU, after a source change)."""

    @classmethod
    def from_scenario(cls, path: str | Path, **kw: Any) -> LaunchSpec:
        """A spec from a scenario TOML (vehicles, initial states, world); ``kw`` overrides."""
        from gcs.config import load_scenario

        sc = load_scenario(path)
        vs = [
            VehicleLaunch(cfg, tuple(sv.initial_position_m), role=sv.role,
                          initial_yaw_deg=sv.initial_yaw_deg)
            for sv, cfg in zip(sc.vehicles, sc.resolved_vehicles, strict=True)
        ]  # fmt: skip
        world = sc.world.model_dump(mode="json", exclude_none=True)
        args: dict[str, Any] = {"name": sc.name, "vehicles": vs, "world": world, "seed": sc.seed}
        args.update(kw)
        return cls(**args)


@dataclass
class Proc:
    """A managed child process."""

    name: str
    argv: list[str]
    popen: subprocess.Popen
    stdout_path: Path | None
    stderr_path: Path
    started: float
    returncode: int | None = None
    ended: float | None = None
    cpu_s: float = 0.0
    """CPU seconds (user + system) of the process, last sampled while it ran."""

    def sample_cpu(self) -> None:
        """Update :attr:`cpu_s` from /proc (Linux; no-op elsewhere or once it has ended)."""
        try:
            stat = Path(f"/proc/{self.pid}/stat").read_text()
        except OSError:
            return
        f = stat[stat.rfind(")") + 2 :].split()
        if f and f[0] != "Z":
            self.cpu_s = (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")

    @property
    def pid(self) -> int:
        return self.popen.pid

    def poll(self) -> int | None:
        if self.returncode is None:
            rc = self.popen.poll()
            if rc is not None:
                self.returncode, self.ended = rc, time.time()
        return self.returncode

    def stderr_tail(self, n: int = 1500) -> str:
        with contextlib.suppress(OSError):
            return self.stderr_path.read_text(errors="replace")[-n:]
        return ""


# ------------------------------------------------------------------------------ helpers


def _port_free(port: int, kind: int) -> bool:
    s = socket.socket(socket.AF_INET, kind)
    try:
        if kind == socket.SOCK_STREAM:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def _ephemeral_range() -> tuple[int, int]:
    """The kernel's range for automatically assigned ports (``bind(port 0)``, ``connect``)."""
    try:
        lo, hi = map(int, Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
        return lo, hi
    except (OSError, ValueError):
        return 32768, 60999  # the Linux default


def free_port_block(n: int, kind: int = socket.SOCK_DGRAM, *, avoid: set[int] | None = None) -> int:
    """First port of ``n`` consecutive free loopback ports (UDP or TCP).

    The ports are picked *below* the kernel's ephemeral range: a port we pick, check and release
    for a child process to bind later can then never be handed out meanwhile to another socket
    that binds port 0 (the simulator's own sockets, a MAVSDK server, …).  That race is real: it
    failed CI once ("Address already in use" on a port the simulator had just been given).
    """
    avoid = avoid or set()
    lo, hi = _ephemeral_range()
    start, stop = (10000, lo) if lo - 10000 > 4 * n + 1000 else (hi + 1, 65535)
    if stop - start <= n:
        start, stop = 1024, 65535
    rng = random.Random()
    for _ in range(200):
        base = rng.randrange(start, stop - n)
        ports = range(base, base + n)
        if not avoid.intersection(ports) and all(_port_free(p, kind) for p in ports):
            return base
    raise LaunchError(f"no block of {n} free loopback ports found")


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """One free loopback port outside the ephemeral range (see :func:`free_port_block`)."""
    return free_port_block(1, kind)


def _plain(v: Any) -> Any:
    """TOML-able value: tuples → lists, Paths → str, None dropped by the caller."""
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items() if x is not None}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if isinstance(v, Path):
        return str(v)
    return v


def write_toml(path: Path, data: dict[str, Any]) -> None:
    import tomli_w

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(tomli_w.dumps(_plain(data)))


def vehicle_dict(cfg: VehicleConfig) -> dict[str, Any]:
    """A vehicle config as a TOML mapping (paths absolute)."""
    return cfg.model_dump(mode="json", exclude_none=True, exclude={"source_file"})


_TRAMPOLINE = (
    "import ctypes,os,signal,sys\n"
    "try: ctypes.CDLL(None).prctl(1, signal.SIGTERM)\n"  # PR_SET_PDEATHSIG
    "except Exception: pass\n"
    "if os.getppid() != int(sys.argv[1]): sys.exit(143)\n"  # the launcher died already
    "os.execvp(sys.argv[2], sys.argv[2:])"
)
"""Runs in the child before the real command: asks the kernel for SIGTERM when the launcher
dies (Linux PR_SET_PDEATHSIG; kept across exec), then execs the command.  Done in the child
instead of ``preexec_fn``, which is unsafe when the launching program has threads (a ground
station).  The signal follows the *thread* that started the child: create the Launch on a
thread that lives as long as the run (normally the main thread)."""


def run_dir_for(name: str, root: Path) -> Path:
    """A fresh ``root/<YYYYmmdd-HHMMSS>-<name>/`` (suffixed if it exists)."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    d = Path(root) / f"{stamp}-{name}"
    k = 1
    while d.exists():
        k += 1
        d = Path(root) / f"{stamp}-{name}-{k}"
    d.mkdir(parents=True)
    return d


# ------------------------------------------------------------------------------ the launch


class Launch:
    """Start, watch and stop one run (module docstring).  Use as a context manager."""

    def __init__(self, spec: LaunchSpec, run_dir: Path | None = None) -> None:
        if spec.board not in ("mavlink", "mikrokopter"):
            raise UsageError(f"board {spec.board!r}: expected mavlink or mikrokopter")
        if not spec.vehicles:
            raise UsageError("a launch needs at least one vehicle")
        names = [v.config.name for v in spec.vehicles]
        if len(set(names)) != len(names):
            raise UsageError(f"vehicle names must be unique: {names}")
        self.spec = spec
        self.run_dir = Path(run_dir) if run_dir else run_dir_for(spec.name, spec.runs_root)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.sim: Proc | None = None
        self.onboards: dict[str, Proc] = {}
        self.extra: dict[str, Proc] = {}
        self.endpoints: list[dict[str, Any]] = []
        self.results: dict[str, dict[str, Any]] = {}
        self.ready_info: dict[str, dict[str, Any]] = {}
        self.status = "created"
        self.error = ""
        self.sim_time_ready: float | None = None
        self.sim_time_end: float | None = None
        self.wall_end: float | None = None  # time.monotonic() when sim_time_end was read
        self.created = time.time()
        self.api_base = 0
        self.camera_base = 0
        self.truth_path = self.run_dir / "sim" / "truth.csv"

    # ---------------------------------------------------------------- context manager
    def __enter__(self) -> Launch:
        try:
            self.start()
        except BaseException as e:
            self._finish(e)
            raise
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self._finish(exc)

    def _finish(self, exc: BaseException | None) -> None:
        if exc is None:
            self.status = "completed" if self.status in ("running", "done") else self.status
        elif isinstance(exc, KeyboardInterrupt):
            self.status, self.error = "interrupted", "Ctrl-C"
        else:
            self.status, self.error = "error", str(exc) or type(exc).__name__
        self.stop()
        self.write_manifest()

    # ---------------------------------------------------------------- processes
    def spawn(
        self, name: str, argv: list[str], *, stdout: Path | None = None, log_name: str = ""
    ) -> Proc:
        """Start a managed child (own session, parent-death signal); its stderr goes to
        ``<run_dir>/<name>/<log_name or name>.log``."""
        d = self.run_dir / name
        d.mkdir(parents=True, exist_ok=True)
        err_path = d / f"{log_name or name}.log"
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        env.setdefault("OMP_NUM_THREADS", "1")  # many small processes on few cores
        with err_path.open("wb") as err, (
            stdout.open("wb") if stdout else open(os.devnull, "wb")
        ) as out:  # fmt: skip
            p = subprocess.Popen(
                [sys.executable, "-S", "-c", _TRAMPOLINE, str(os.getpid()), *argv],
                stdout=out, stderr=err, stdin=subprocess.DEVNULL, env=env,
                start_new_session=True,  # own session = own process group
            )  # fmt: skip
        proc = Proc(name, argv, p, stdout, err_path, time.time())
        return proc

    def _write_scenario(self) -> Path:
        sp = self.spec
        vdir = self.run_dir / "vehicles"
        vehicles = []
        for v in sp.vehicles:
            cfg = self._sim_vehicle_config(v)
            vpath = vdir / f"{cfg.name}.toml"
            write_toml(vpath, vehicle_dict(cfg))
            vehicles.append(
                {
                    "config": str(vpath.resolve()),
                    "initial_position_m": list(v.initial_position_m),
                    "initial_yaw_deg": v.initial_yaw_deg,
                    "role": v.role,
                }
            )
        scen = {
            "name": sp.name,
            "duration_s": (sp.duration_s or 3600.0) + sp.sim_extra_s,
            "seed": sp.seed,
            "vehicles": vehicles,
            "world": sp.world,
        }
        path = self.run_dir / "scenario.toml"
        write_toml(path, scen)
        return path

    def _sim_vehicle_config(self, v: VehicleLaunch) -> VehicleConfig:
        k = self.spec.vehicles.index(v)
        cfg = v.config
        board = cfg.board.model_copy(
            update={
                "protocol": BoardProtocol(self.spec.board),
                "url": f"udpin:127.0.0.1:{self.api_base + k}"
                if self.spec.board == "mavlink"
                else "pty",
            }
        )
        camera = cfg.camera.model_copy(update={"source": f"sim://127.0.0.1:{self.camera_base + k}"})
        upd: dict[str, Any] = {"board": board, "camera": camera}
        if v.target is not None:
            upd["onboard"] = cfg.onboard.model_copy(update={"target": v.target})
        return cfg.model_copy(update=upd)

    def start(self) -> None:
        """Write the configs, start the simulator, then the onboards; wait until all are ready."""
        sp = self.spec
        n = len(sp.vehicles)
        self.api_base = free_port_block(n, socket.SOCK_DGRAM)
        self.camera_base = free_port_block(n, socket.SOCK_STREAM)
        self.status = "starting"
        scen = self._write_scenario()
        eps_path = self.run_dir / "sim" / "endpoints.json"
        (self.run_dir / "sim").mkdir(exist_ok=True)
        # a reused run_dir: no stale readiness files from an earlier run
        stale = [eps_path, self.truth_path]
        stale += [self.run_dir / v.config.name / "ready.json" for v in sp.vehicles]
        for f in stale:
            f.unlink(missing_ok=True)
        argv = [
            *GCS_CMD, "sim", str(scen), "--speed", f"{sp.speed:g}", "--board", sp.board,
            "--bind-port", "0", "--api-port", str(self.api_base if sp.board == "mavlink" else 0),
            "--gcs-port", str(sp.sim_gcs_port), "--camera-port", str(self.camera_base),
            "--truth-log", str(self.truth_path), "--endpoints-file", str(eps_path),
            "--seed", str(sp.seed), *sp.sim_args,
        ]  # fmt: skip
        self.sim = self.spawn("sim", argv)
        warm = None
        if sp.warm_cache and any(v.onboard for v in sp.vehicles):
            vt = self.run_dir / "vehicles" / f"{sp.vehicles[0].config.name}.toml"
            code = (
                "from gcs.config import load_vehicle; from gcs.onboard.process import "
                f"make_detector; make_detector(load_vehicle({str(vt)!r}))"
            )
            warm = self.spawn("warmup", [sys.executable, "-c", code])
            self.extra["warmup"] = warm
        self._wait_file(eps_path, self.sim, "gcs sim endpoints")
        if warm is not None:
            end = time.monotonic() + 4 * sp.ready_timeout_s
            while warm.poll() is None and time.monotonic() < end:
                time.sleep(0.05)
        self.endpoints = json.loads(eps_path.read_text())["vehicles"]
        procs = {}
        for k, v in enumerate(sp.vehicles):
            if not v.onboard:
                continue
            procs[v.config.name] = self._start_onboard(k, v)
        self.onboards = procs
        for name, p in procs.items():
            ready = self.run_dir / name / "ready.json"
            self._wait_file(ready, p, f"onboard {name}")
            self.ready_info[name] = json.loads(ready.read_text())
        self.sim_time_ready = self.sim_time()
        self.status = "running"
        self.write_manifest()

    def _endpoint(self, sysid: int, kind: str) -> str | None:
        for e in self.endpoints:
            if e["sysid"] == sysid and e["kind"] == kind:
                return e["url"]
        return None

    def _start_onboard(self, k: int, v: VehicleLaunch) -> Proc:
        sp = self.spec
        cfg = self._sim_vehicle_config(v)
        upd: dict[str, Any] = {}
        if sp.board == "mikrokopter":
            fc = self._endpoint(cfg.sysid, "flightctrl")
            flow = self._endpoint(cfg.sysid, "px4flow")
            if fc is None:
                raise LaunchError(f"gcs sim: no flightctrl endpoint for vehicle {cfg.sysid}")
            upd["board"] = cfg.board.model_copy(update={"url": fc})
            upd["px4flow"] = cfg.px4flow.model_copy(update={"url": flow or ""})
        else:
            upd["px4flow"] = cfg.px4flow.model_copy(update={"url": ""})  # through the board
        upd["ground"] = cfg.ground.model_copy(update={"url": sp.ground_url})
        d = self.run_dir / cfg.name
        upd["onboard"] = cfg.onboard.model_copy(update={"log_dir": d.resolve()})
        cfg = cfg.model_copy(update=upd)
        vpath = d / "vehicle.toml"
        write_toml(vpath, vehicle_dict(cfg))
        argv = [
            *GCS_CMD, "onboard", "run", "--vehicle", str(vpath), "--clock-rate", f"{sp.speed:g}",
            "--clock", sp.clock, "--ready-file", str(d / "ready.json"), "--json", *v.extra_args,
        ]  # fmt: skip
        if sp.duration_s is not None:
            argv += ["--duration", f"{sp.duration_s:g}"]
        return self.spawn(cfg.name, argv, stdout=d / "summary.json", log_name="onboard")

    def _wait_file(self, path: Path, proc: Proc, what: str) -> None:
        end = time.monotonic() + self.spec.ready_timeout_s
        while not path.exists():
            if proc.poll() is not None:
                last = (proc.stderr_tail(600).strip().splitlines() or [""])[-1]
                raise LaunchError(
                    f"{what}: process exited ({proc.returncode}) before ready: {last}"
                    f" (log: {proc.stderr_path})"
                )
            if self.sim is not None and proc is not self.sim and self.sim.poll() is not None:
                raise LaunchError(f"gcs sim exited ({self.sim.returncode}) while {what} started")
            if time.monotonic() > end:
                raise LaunchError(f"{what}: not ready within {self.spec.ready_timeout_s:g} s")
            time.sleep(0.05)

    def sim_time(self) -> float | None:
        """The simulator's current time [s]: the last line of its truth log."""
        try:
            with self.truth_path.open("rb") as f:
                f.seek(0, os.SEEK_END)
                size = f.tell()
                f.seek(max(0, size - 4096))
                tail = f.read().decode(errors="replace")
        except OSError:
            return None
        lines = tail.split("\n")[:-1]  # the last element is an incomplete line (or "")
        for line in reversed(lines):
            with contextlib.suppress(ValueError, IndexError):
                return float(line.split(",", 1)[0])
        return None

    def wait(self, timeout_s: float | None = None) -> dict[str, dict[str, Any]]:
        """Wait until every onboard process has ended (their ``--duration``); collect results.

        Raises LaunchError when the simulator dies first or the timeout (wall s) passes."""
        sp = self.spec
        if timeout_s is None and sp.duration_s is not None:
            timeout_s = sp.duration_s / max(sp.speed, 1e-3) * 2.0 + 60.0
        end = None if timeout_s is None else time.monotonic() + timeout_s
        next_cpu = 0.0
        while True:
            if time.monotonic() >= next_cpu:  # CPU use of every child, for the benchmarks
                next_cpu = time.monotonic() + 0.5
                for p in [*self.onboards.values(), *self.extra.values(), self.sim]:
                    if p is not None and p.returncode is None:
                        p.sample_cpu()
            running = [p for p in self.onboards.values() if p.poll() is None]
            if self.sim_time_end is None and len(running) < len(self.onboards):
                self.sim_time_end = self.sim_time()  # the first onboard has finished
                self.wall_end = time.monotonic()
            if not running:
                break
            if self.sim is not None and self.sim.poll() is not None:
                raise LaunchError(
                    f"gcs sim exited ({self.sim.returncode}) during the run: "
                    + self.sim.stderr_tail(400)
                )
            if end is not None and time.monotonic() > end:
                raise LaunchError(f"onboard processes still running after {timeout_s:g} s")
            time.sleep(0.05)
        self.status = "done"
        self._collect()
        return self.results

    def _collect(self) -> None:
        for name, p in self.onboards.items():
            res: dict[str, Any] = {"returncode": p.returncode}
            if p.stdout_path is not None and p.stdout_path.exists():
                with contextlib.suppress(ValueError):
                    res["summary"] = json.loads(p.stdout_path.read_text() or "null")
            if p.returncode not in (0, None):
                res["error"] = p.stderr_tail(600)
            self.results[name] = res

    def stop(self) -> None:
        """Terminate every child (onboards, extras, then the simulator); no process stays."""
        groups = [*self.onboards.values(), *self.extra.values()]
        for batch in (groups, [self.sim] if self.sim else []):
            live = [p for p in batch if p.poll() is None]
            for p in live:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(p.pid, signal.SIGTERM)
            end = time.monotonic() + self.spec.term_timeout_s
            for p in live:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.popen.wait(max(0.0, end - time.monotonic()))
                if p.poll() is None:
                    with contextlib.suppress(ProcessLookupError, PermissionError):
                        os.killpg(p.pid, signal.SIGKILL)
                    p.popen.wait(5.0)
                    p.poll()
            # anything else left in the groups (grandchildren)
            for p in batch:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(p.pid, signal.SIGKILL)
        if self.onboards and not self.results:
            self._collect()

    def alive_pids(self) -> list[int]:
        """Live processes (not zombies) in the children's process groups (must end empty)."""
        groups = [*self.onboards.values(), *self.extra.values(), *([self.sim] if self.sim else [])]
        return [pid for p in groups for pid in live_group_members(p.pid)]

    # ---------------------------------------------------------------- manifest
    def manifest(self) -> dict[str, Any]:
        def proc(p: Proc | None) -> dict[str, Any] | None:
            if p is None:
                return None
            return {
                "argv": p.argv, "pid": p.pid, "returncode": p.returncode,
                "started": p.started, "ended": p.ended, "cpu_s": round(p.cpu_s, 3),
                "stdout": str(p.stdout_path) if p.stdout_path else None,
                "stderr": str(p.stderr_path),
            }  # fmt: skip

        sp = self.spec
        vehicles = []
        for v in sp.vehicles:
            name = v.config.name
            info = self.ready_info.get(name, {})
            summ = self.results.get(name, {}).get("summary") or {}
            vehicles.append(
                {
                    "name": name, "sysid": v.config.sysid, "role": v.role,
                    "target": v.target or v.config.onboard.target,
                    "initial_position_m": list(v.initial_position_m),
                    "initial_yaw_deg": v.initial_yaw_deg,
                    "pattern_id": v.config.pattern.id,
                    "sim_config": str(self.run_dir / "vehicles" / f"{name}.toml"),
                    "onboard_config": str(self.run_dir / name / "vehicle.toml") if v.onboard else None,
                    "tlog": summ.get("tlog") or info.get("tlog"),
                    "csv": summ.get("csv") or info.get("csv"),
                    "process": proc(self.onboards.get(name)),
                    "result": self.results.get(name),
                }
            )  # fmt: skip
        return {
            "name": sp.name,
            "status": self.status,
            "error": self.error,
            "created": self.created,
            "run_dir": str(self.run_dir),
            "spec": {
                "board": sp.board,
                "speed": sp.speed,
                "duration_s": sp.duration_s,
                "seed": sp.seed,
                "world": _plain(sp.world),
                "ground_url": sp.ground_url,
                "sim_gcs_port": sp.sim_gcs_port,
            },
            "sim": {
                "process": proc(self.sim),
                "scenario": str(self.run_dir / "scenario.toml"),
                "truth_csv": str(self.truth_path),
                "endpoints": self.endpoints,
                "time_ready_s": self.sim_time_ready,
                "time_end_s": self.sim_time_end,
            },
            "vehicles": vehicles,
            "extra": {k: proc(p) for k, p in self.extra.items()},
        }

    def write_manifest(self) -> Path:
        path = self.run_dir / "run.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(self.manifest(), indent=2, default=str) + "\n")
        tmp.replace(path)
        return path

    def add_process(self, name: str, argv: list[str], *, stdout: Path | None = None) -> Proc:
        """Start another managed process of this run (e.g. the ground station of ``gcs demo``);
        it is stopped with the rest and listed in run.json under ``extra``."""
        p = self.spawn(name, argv, stdout=stdout)
        self.extra[name] = p
        return p


def live_group_members(pgid: int) -> list[int]:
    """PIDs of the live (not zombie) processes of process group ``pgid`` (Linux /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rfind(")") + 2 :].split()  # after "pid (comm) "
        if len(fields) > 2 and fields[0] != "Z" and int(fields[2]) == pgid:
            out.append(int(d.name))
    return out


def read_truth(path: Path) -> dict[int, dict[str, Any]]:
    """The simulator's truth CSV per sysid: arrays t [s], pos (n,3) NED [m], att (n,3) [rad]."""
    import numpy as np

    data = np.genfromtxt(path, delimiter=",", names=True)
    if data.size == 0:
        return {}
    data = np.atleast_1d(data)
    out: dict[int, dict[str, Any]] = {}
    for sid in np.unique(data["sysid"]).astype(int):
        d = data[data["sysid"] == sid]
        out[int(sid)] = {
            "t": d["time_s"],
            "pos": np.column_stack([d["north_m"], d["east_m"], d["down_m"]]),
            "vel": np.column_stack([d["vn_m_s"], d["ve_m_s"], d["vd_m_s"]]),
            "att": np.column_stack([d["roll_rad"], d["pitch_rad"], d["yaw_rad"]]),
            "crashed": bool(d["crashed"].max() > 0),
        }
    return out


__all__ = [
    "Launch",
    "LaunchError",
    "LaunchSpec",
    "Proc",
    "VehicleLaunch",
    "free_port",
    "free_port_block",
    "live_group_members",
    "read_truth",
    "run_dir_for",
]
