"""Run N simulated vehicles: the world, one flight-board server per vehicle, camera streams and
faults, in real time or k× faster, until stopped (SIGINT/SIGTERM) or a duration elapses.

Addressing follows PX4 SITL (docs/ARCHITECTURE.md): vehicle k (MAVLink system id k, k = 1..N) listens on
UDP ``HOST:bind_base_port+k-1`` (default 14580+k-1), sends to ``HOST:api_base_port+k-1``
(14540+k-1, the API/offboard link) and ``HOST:gcs_port`` (14550), and answers whoever writes
to it.  Its camera stream is at ``sim://HOST:camera_base_port+k-1``.

Board servers are pluggable: :data:`BOARD_FACTORIES` maps a name (``--board``) to a factory
``factory(ctx: BoardContext) -> BoardServer``; :func:`register_board` adds one.  ``mavlink``
is built in; ``mikrokopter`` is wired to :func:`gcs.sim_vehicle.flightctrl.serve_world`.

The loop (one thread): step the world up to the clock's time (boards run their control and
telemetry in world step hooks, so rates are exact in simulated time), service the sockets,
deliver delayed packets, then wait in ``select`` for input or the next step.  When the
machine cannot keep up, the simulated clock slips (it never runs a burst to catch up).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import heapq
import itertools
import math
import selectors
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from gcs.errors import LinkError, UsageError
from gcs.sim_vehicle.endpoints import Endpoint
from gcs.sim_vehicle.faults import FaultPlan
from gcs.sim_vehicle.mavlink_vehicle import MavlinkVehicle, VehicleOptions
from gcs.sim_vehicle.world import World, WorldClock


@dataclass
class SimConfig:
    """Options of one simulator run (ports, speed, seeds, files).

    speed: simulated seconds per wall second (0 = as fast as possible); duration_s: stop after
    this much simulated time (None = until stopped); bind_base_port/api_base_port/gcs_port: the
    UDP ports (gcs_port 0 = none); camera_base_port: first camera stream port (0 = no cameras);
    state_dir: per-vehicle parameter stores and installed signing keys (None = not persisted);
    signing_keys: sysid -> key (a key installed by SETUP_SIGNING and kept in state_dir wins);
    faults: fault strings (:mod:`gcs.sim_vehicle.faults`); truth_log: CSV of ground truth;
    render_workers: camera render processes (None = one per core, at most 4; 0 = render in the
    simulator thread, see :mod:`gcs.sim_vehicle.camera_stream`); camera_supersample: S x S rays
    per boundary pixel of the camera frames (None = the stream's default); camera_model:
    "realistic" / "sharp" for every camera (None = each vehicle config's ``camera.sim``).
    """

    speed: float = 1.0
    duration_s: float | None = None
    host: str = "127.0.0.1"
    bind_base_port: int = 14580
    api_base_port: int = 14540
    gcs_port: int = 14550
    camera_base_port: int = 0
    board: str = "mavlink"
    state_dir: Path | None = None
    signing_keys: dict[int, bytes] = field(default_factory=dict)
    faults: list[str] = field(default_factory=list)
    truth_log: Path | None = None
    rates_hz: dict[str, float] = field(default_factory=dict)
    setpoint_timeout_s: dict[int, float] = field(default_factory=dict)
    mk_tcp_base_port: int | None = None
    render_workers: int | None = None
    camera_supersample: int | None = None
    camera_model: str | None = None


class BoardServer(Protocol):
    """What a board factory returns: endpoints to print, fds to wait on, and I/O to service."""

    def endpoints(self) -> list[Endpoint]: ...

    def filenos(self) -> list[int]: ...

    def poll(self) -> None: ...

    def close(self) -> None: ...


@dataclass
class BoardContext:
    """Everything a board factory may use."""

    world: World
    clock: Any  # gcs.clock.Clock running on simulated time (WorldClock)
    config: SimConfig
    faults: FaultPlan
    vehicle_configs: list[Any] | None = None  # gcs.config.VehicleConfig per vehicle, if known


BoardFactory = Callable[[BoardContext], BoardServer]
BOARD_FACTORIES: dict[str, BoardFactory] = {}


def register_board(name: str, factory: BoardFactory) -> None:
    """Make ``--board NAME`` build its servers with ``factory``."""
    BOARD_FACTORIES[name] = factory


# ------------------------------------------------------------------------------ MAVLink boards


class UdpMavlinkBoards:
    """MAVLink 2 over UDP for every vehicle of the world (the ``mavlink`` board)."""

    def __init__(self, ctx: BoardContext) -> None:
        self.ctx = ctx
        cfg = ctx.config
        w = ctx.world
        self.vehicles: list[MavlinkVehicle] = []
        self.socks: list[socket.socket] = []
        self._delayed: list[tuple[float, int, int, bytes, Any, bool]] = []
        self._seq = itertools.count()
        self.send_errors = 0
        try:
            for i in range(w.n):
                sysid = w.sysids[i]
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
                port = cfg.bind_base_port + i if cfg.bind_base_port else 0
                try:
                    s.bind((cfg.host, port))
                except OSError as e:
                    s.close()
                    raise LinkError(
                        f"udp {cfg.host}:{port} (vehicle {sysid}): cannot bind: {e.strerror}"
                    ) from None
                s.setblocking(False)
                self.socks.append(s)
                dests = [(cfg.host, cfg.api_base_port + i)] if cfg.api_base_port else []
                if cfg.gcs_port:
                    dests.append((cfg.host, cfg.gcs_port))
                opts = VehicleOptions(
                    sysid=sysid,
                    param_file=(
                        cfg.state_dir / f"{w.names[i]}-sysid{sysid}.params.json"
                        if cfg.state_dir
                        else None
                    ),
                    signing_key=cfg.signing_keys.get(sysid),
                    key_file=(
                        cfg.state_dir / f"{w.names[i]}-sysid{sysid}.signing.key"
                        if cfg.state_dir
                        else None
                    ),
                    setpoint_timeout_s=cfg.setpoint_timeout_s.get(sysid, 0.5),
                    rates_hz=dict(cfg.rates_hz),
                )
                v = MavlinkVehicle(
                    w, i, opts, self._sender(i), dests, clock_wall=ctx.clock.wall_time
                )
                self.vehicles.append(v)
        except BaseException:
            self.close()
            raise
        w.add_step_hook(self._on_step)

    def _sender(self, i: int) -> Callable[[bytes, Any], None]:
        sysid = self.ctx.world.sysids[i]

        def send(data: bytes, addr: Any) -> None:
            fate = (
                self.ctx.faults.link_fate(sysid, self.ctx.world.t)
                if self.ctx.faults.faults
                else 0.0
            )
            if fate is None:
                return
            if fate > 0:
                heapq.heappush(
                    self._delayed, (self.ctx.world.t + fate, next(self._seq), i, data, addr, True)
                )
                return
            self._sendto(i, data, addr)

        return send

    def _sendto(self, i: int, data: bytes, addr: Any) -> None:
        try:
            self.socks[i].sendto(data, addr)
        except (BlockingIOError, ConnectionRefusedError, OSError):
            self.send_errors += 1

    def _on_step(self, world: World) -> None:
        faults = self.ctx.faults
        t = world.t
        for v in self.vehicles:
            if faults.faults:
                v.silent = faults.silent(v.opts.sysid, t)
            v.tick()
        self._flush_delayed()

    def _flush_delayed(self) -> None:
        t = self.ctx.world.t
        while self._delayed and self._delayed[0][0] <= t:
            _, _, i, data, addr, outgoing = heapq.heappop(self._delayed)
            if outgoing:
                self._sendto(i, data, addr)
            else:
                self.vehicles[i].receive(data, addr)

    def endpoints(self) -> list[Endpoint]:
        cfg = self.ctx.config
        out = []
        for i, v in enumerate(self.vehicles):
            host, port = self.socks[i].getsockname()
            sends = ", ".join(f"{h}:{p}" for h, p in v.destinations)
            api = cfg.api_base_port + i if cfg.api_base_port else None
            note = f"listens on {host}:{port}, sends to {sends}" + (
                " (signed)" if v.signing else ""
            )
            url = f"udpin://{host}:{api}" if api else f"udpout://{host}:{port}"
            out.append(Endpoint(v.opts.sysid, self.ctx.world.names[i], "mavlink", url, note))
        return out

    def filenos(self) -> list[int]:
        return [s.fileno() for s in self.socks]

    def poll(self) -> None:
        faults = self.ctx.faults
        for i, s in enumerate(self.socks):
            for _ in range(256):
                try:
                    data, addr = s.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break
                if faults.faults:
                    fate = faults.link_fate(self.vehicles[i].opts.sysid, self.ctx.world.t)
                    if fate is None:
                        continue
                    if fate > 0:
                        heapq.heappush(
                            self._delayed,
                            (self.ctx.world.t + fate, next(self._seq), i, data, addr, False),
                        )
                        continue
                self.vehicles[i].receive(data, addr)
        self._flush_delayed()

    def close(self) -> None:
        for s in self.socks:
            with contextlib.suppress(OSError):
                s.close()
        self.socks = []


register_board("mavlink", UdpMavlinkBoards)


class _MkBoards:
    """Adapter from :func:`gcs.sim_vehicle.flightctrl.serve_world` to :class:`BoardServer`."""

    def __init__(self, ctx: BoardContext) -> None:
        from gcs.sim_vehicle import flightctrl

        scalings = None
        if ctx.vehicle_configs:
            scalings = [v.board.mikrokopter for v in ctx.vehicle_configs]
        self.ctx = ctx
        self.eps = flightctrl.serve_world(
            ctx.world, ctx.clock, tcp_base_port=ctx.config.mk_tcp_base_port, scalings=scalings
        )

    def endpoints(self) -> list[Endpoint]:
        out = []
        for e in self.eps:
            for kind, url in e.describe().items():
                out.append(Endpoint(e.sysid, e.name, kind, url))
        return out

    def filenos(self) -> list[int]:
        return []  # polled from the world step hook

    def poll(self) -> None:
        pass

    def close(self) -> None:
        for e in self.eps:
            e.close()


register_board("mikrokopter", _MkBoards)


# ------------------------------------------------------------------------------ the runner


class SimServer:
    """The world plus its board servers, camera streams and logs (see the module docstring)."""

    def __init__(
        self, world: World, config: SimConfig, vehicle_configs: list[Any] | None = None
    ) -> None:
        if config.board not in BOARD_FACTORIES:
            raise UsageError(
                f"--board {config.board}: unknown board (one of {', '.join(sorted(BOARD_FACTORIES))})"
            )
        if config.speed < 0 or not math.isfinite(config.speed):
            raise UsageError(f"--speed {config.speed}: must be >= 0 (0 = as fast as possible)")
        if config.render_workers is not None and not 0 <= config.render_workers <= 64:
            raise UsageError(f"--render-workers {config.render_workers}: must be 0..64")
        if config.camera_supersample is not None and not 1 <= config.camera_supersample <= 16:
            raise UsageError(f"--camera-supersample {config.camera_supersample}: must be 1..16")
        from gcs.sim_vehicle.dynamics import warmup

        warmup()
        self.world = world
        self.config = config
        try:
            self.faults = FaultPlan.parse(config.faults, world.seed)
        except ValueError as e:
            raise UsageError(str(e)) from None
        world.add_step_hook(self.faults.apply_sensors)
        self.clock = WorldClock(world)
        self.ctx = BoardContext(world, self.clock, config, self.faults, vehicle_configs)
        self.boards: BoardServer = BOARD_FACTORIES[config.board](self.ctx)
        self.cameras: Any = None
        self._truth_file = None
        self.stop_event = threading.Event()
        self.stats = {"wall_s": 0.0, "sim_s": 0.0, "slipped_s": 0.0}
        try:
            if config.camera_base_port:
                from gcs.sim_vehicle.camera_stream import CameraStreams

                self.cameras = CameraStreams(
                    world, config.host, config.camera_base_port, self.faults, vehicle_configs,
                    render_workers=config.render_workers, supersample=config.camera_supersample,
                    camera_model=config.camera_model,
                )  # fmt: skip
            if config.truth_log is not None:
                self._open_truth(config.truth_log)
        except BaseException:
            self.close()
            raise

    def _open_truth(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._truth_file = path.open("w", newline="", buffering=1)  # line-buffered: readable live
        wr = csv.writer(self._truth_file)
        wr.writerow(
            ["time_s", "sysid", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s",
             "roll_rad", "pitch_rad", "yaw_rad", "armed", "on_ground", "crashed"]
        )  # fmt: skip
        truth = self.world.sensors.truth

        def log(w: World) -> None:
            for i in range(w.n):
                s = truth.take(i)
                if s is not None:
                    p, v, a = s[1]["pos"], s[1]["vel"], s[1]["att"]
                    wr.writerow(
                        [f"{s[0]:.4f}", w.sysids[i], *(f"{x:.4f}" for x in (*p, *v, *a)),  # type: ignore[misc]
                         int(w.armed[i]), int(w.state.on_ground[i]), int(w.state.crashed[i])]
                    )  # fmt: skip

        self.world.add_step_hook(log)

    def endpoints(self) -> list[Endpoint]:
        eps = list(self.boards.endpoints())
        if self.cameras is not None:
            eps.extend(self.cameras.endpoints())
        if self.faults.faults:
            eps = [
                dataclasses.replace(e, faults=self.faults.describe(e.sysid, e.kind)) for e in eps
            ]
        return sorted(eps, key=lambda e: (e.sysid, e.kind))

    def stop(self) -> None:
        self.stop_event.set()

    def run(self, max_batch_wall_s: float = 0.01) -> None:
        """Run until :meth:`stop` or the configured duration (simulated seconds)."""
        w = self.world
        cfg = self.config
        sel = selectors.DefaultSelector()
        fds: list[int] = []

        def sync_fds() -> list[int]:  # the camera pool's pipes can go away (dead workers)
            cur = list(self.boards.filenos())
            if self.cameras is not None:
                cur += self.cameras.filenos()
            if cur != fds:
                for fd in set(fds) - set(cur):
                    with contextlib.suppress(KeyError, ValueError, OSError):
                        sel.unregister(fd)
                for fd in set(cur) - set(fds):
                    sel.register(fd, selectors.EVENT_READ)
            return cur

        fds = sync_fds()
        wall0 = time.monotonic()
        sim0 = w.t
        slip = 0.0
        try:
            while not self.stop_event.is_set():
                if cfg.duration_s is not None and w.t >= cfg.duration_s - 1e-9:
                    break
                t_start = time.monotonic()
                if cfg.speed > 0:
                    target = sim0 + (t_start - wall0) * cfg.speed - slip
                    if cfg.duration_s is not None:
                        target = min(target, cfg.duration_s)
                    if target - w.t > max(0.25 * cfg.speed, 0.1):  # can't keep up: slip
                        slip += target - w.t - w.dt
                        target = w.t + w.dt
                    while w.t + 0.5 * w.dt <= target:
                        w.step()
                        if time.monotonic() - t_start > max_batch_wall_s:
                            break
                else:
                    while time.monotonic() - t_start < max_batch_wall_s:
                        w.step()
                        if cfg.duration_s is not None and w.t >= cfg.duration_s - 1e-9:
                            break
                self.boards.poll()
                if self.cameras is not None:
                    self.cameras.poll()
                fds = sync_fds()
                if cfg.speed > 0:
                    next_wall = wall0 + (w.t + w.dt - sim0 + slip) / cfg.speed
                    timeout = max(0.0, min(next_wall - time.monotonic(), 0.05))
                else:
                    timeout = 0.0
                if fds:
                    if sel.select(timeout):
                        self.boards.poll()
                        if self.cameras is not None:
                            self.cameras.poll()
                elif timeout > 0:
                    time.sleep(timeout)
        finally:
            sel.close()
            self.stats = {
                "wall_s": time.monotonic() - wall0,
                "sim_s": w.t - sim0,
                "slipped_s": slip,
            }

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.boards.close()
        if self.cameras is not None:
            with contextlib.suppress(Exception):
                self.cameras.close()
        if self._truth_file is not None:
            with contextlib.suppress(OSError):
                self._truth_file.close()
            self._truth_file = None

    def __enter__(self) -> SimServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def build_world(
    n: int | None = None,
    scenario: Any = None,
    *,
    seed: int | None = None,
    dt: float | None = None,
    spacing_m: float = 3.0,
) -> tuple[World, list[Any] | None]:
    """The world for ``gcs sim --vehicles N`` or ``gcs sim SCENARIO.toml``."""
    from gcs.sim_vehicle.world import DEFAULT_DT_S

    step = dt or DEFAULT_DT_S
    if scenario is not None:
        world = World.from_scenario(scenario, dt=step, seed=seed)
        return world, scenario.resolved_vehicles
    if n is None or not 1 <= n <= 250:
        raise UsageError(f"--vehicles {n}: must be 1..250")
    world = World.simple(n, dt=step, seed=seed or 0)
    if spacing_m != 3.0:
        world.state.pos[:] = World.grid_positions(n, spacing_m)
    return world, None
