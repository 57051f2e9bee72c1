"""The onboard process of one vehicle: builds the loop from a vehicle config and runs it.

``run_onboard(cfg, …)`` opens, in this order: the flight board (``board.protocol``:
``mikrokopter`` → :class:`gcs.links.mk_board.MikroKopterBoard`, ``mavlink`` →
:class:`gcs.links.mavlink.MavlinkBoard` started by :meth:`~gcs.links.mavlink.MavlinkBoard.start_offboard`
as component 191 of the vehicle's system id), the PX4Flow (``px4flow.url``; empty = the
OPTICAL_FLOW messages the MAVLink board forwards, through its listener), the camera (``camera.source``), the
detector (:class:`gcs.vision.detector.RingDetector` for the calibration and the pattern size of
``[pattern]`` — the swarm's patterns share one size, documented choice), the logs
(``<log_dir>/<name>-<YYYYmmdd-HHMMSS>.tlog`` and ``.csv``; a MAVLink board's link also
``.board.mavlink``, :mod:`gcs.onboard.logs`) and the ground relay.  Both MAVLink
links sign with the vehicle's key (:func:`vehicle_key`; docs/ONBOARD.md, "Signing").

Order: detector (warmed up), camera (one frame read), board (armed), PX4Flow, relay.

Threads: a camera thread reads frames into a two-slot mailbox (taken oldest first; a frame
arriving when two wait pushes out the oldest, counted as dropped by the loop — so a loop
descheduled for up to a frame period processes the frame late instead of losing it, and never
runs more than a frame behind); the main thread takes frames
(camera rate) or, after a control period without one, runs a control step on odometry, so the
board sees setpoints at ≥ 20 Hz whatever the camera does.  A camera that fails (a read
error, a stream that closes, a device that stops) ends the camera thread only: the loop goes on
on odometry and its failsafe lands the vehicle after ``failsafe.camera_lost_s`` without a frame
(a source that merely times out keeps its thread waiting for frames).

End: the run ends at ``duration_s``, on ``stop``, at STOPPED, or ``LANDED_END_S`` after
LANDED — then the board is disarmed (:meth:`~gcs.links.mavlink.MavlinkBoard.disarm`, where it
has one) and :class:`RunSummary` is returned in every case.

Time: one clock (``clock``): ``wall`` = :class:`gcs.clock.WallClock` (``clock_rate`` k runs k×
faster, to pair with ``gcs sim --speed k``); ``sim`` = :class:`gcs.clock.ReferenceClock` at the
same rate, following the simulated exposure times of the ``sim://`` camera's frames (the
simulator drops time it cannot keep up with; a wall clock would not) — opt-in, see
docs/ONBOARD.md "Clock"; ``auto`` = ``wall``.  Every time stamp (frames, telemetry,
logs) comes from it.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs.clock import Clock, ReferenceClock, WallClock
from gcs.config import BoardProtocol, VehicleConfig
from gcs.errors import GcsError, LinkError, UsageError
from gcs.links.signing import VehicleKey, read_key
from gcs.onboard.camera_frame import CameraFrame, CameraSource
from gcs.onboard.camera_source import first_frame, open_camera
from gcs.onboard.failsafe import Mode
from gcs.onboard.logs import ExperimentLog, TlogWriter
from gcs.onboard.loop import OnboardLoop
from gcs.onboard.params import OnboardParams
from gcs.onboard.px4flow import Px4FlowReader
from gcs.onboard.relay import COMPID, GroundRelay
from gcs.onboard.targets import PatternHold, TargetManager, parse_target
from gcs.types import FlightBoard

log = logging.getLogger(__name__)

LANDED_END_S = 1.0
"""Minimum thrust after LANDED before the process disarms the board and ends [s]."""
CAMERA_JOIN_S = 2.0
"""Wait for the camera thread at the end [s, wall]."""
BOARD_CONNECT_S = 3.0
"""MikroKopter: wait for the version reply [s, wall]."""
OFFBOARD_START_S = 5.0
"""MAVLink: wait for the autopilot and each acknowledged start step [s, wall]."""
COMPANION_HEARTBEAT_HZ = 1.0
"""HEARTBEAT rate of the process on the board's link [Hz]."""
FIRST_FRAME_S = 30.0
"""Wait for the camera's first frame before the board is armed [s, wall] (a simulator on a
loaded machine renders its first frame late)."""


@dataclass
class RunSummary:
    """What ``gcs onboard run`` reports at the end (``--json``)."""

    vehicle: str
    sysid: int
    duration_s: float
    frames: int
    dropped_frames: int
    camera_fps: float
    steps: int
    setpoint_rate_hz: float
    final_mode: str
    transitions: list[str] = field(default_factory=list)
    tlog: str = ""
    csv: str = ""
    estimator: dict[str, int] = field(default_factory=dict)
    latency_ms_median: float = 0.0
    clock: dict[str, Any] = field(default_factory=dict)
    """``kind`` (class name), ``rate``; a ReferenceClock adds its ``updates``, ``anchors``,
    ``ignored`` counts."""
    camera_error: str = ""
    """Why the camera thread ended during the run ("" = it did not)."""
    disarmed: bool | None = None
    """The board acknowledged the disarm after LANDED (None: not landed, or a board without
    a disarm command)."""


def make_detector(cfg: VehicleConfig, max_patterns: int | None = 4):
    """The ring detector for this vehicle's camera calibration and pattern size."""
    from gcs.vision.camera import CameraModel
    from gcs.vision.detector import DetectorParams, RingDetector
    from gcs.vision.pattern import PatternGeometry

    cam = CameraModel.load(cfg.camera.calibration)
    geo = PatternGeometry(cfg.pattern.outer_diameter_m, cfg.pattern.inner_diameter_m)
    det = RingDetector(cam, geo, DetectorParams(), max_patterns=max_patterns)
    # warm up (numba compilation / cache load) before the loop runs, on a blank frame and on a
    # frame with a pattern (the ring/ID code paths compile only when a ring is examined), that
    # frame again (the tracking path: the search starts from the pattern found) and once asking
    # for one pattern (as TargetFirstDetector does), so the first frames do not stall the
    # process while its board expects setpoints (a path first compiled in flight cost ~2 s)
    import numpy as np

    det.detect(np.full((cam.height, cam.width), 200, dtype=np.uint8))
    frame = warmup_frame(cam.width, cam.height, geo)
    det.detect(frame)
    det.detect(frame)
    det.max_patterns = 1
    det.detect(frame)
    det.max_patterns = max_patterns
    det.reset()
    return det


class TargetFirstDetector:
    """The ring detector asked for as few patterns as find the target (documented choice).

    The detector (WhyCon-like) re-finds tracked patterns cheaply from their last positions but
    scans the whole image whenever it has found fewer patterns than asked for — with sensor
    noise a full 640×480 scan costs several ms.  A vehicle only needs its target pattern, so:
    ask for ``want`` patterns (start 1); if the target ID is among them, keep ``want`` = its
    rank + 1 for the next frame; if not, search the *same* frame again for up to
    ``max_patterns`` and set ``want`` from where the target came.  In steady state every
    pattern up to the target is re-found by tracking and nothing is scanned in full.  With no
    target ID (hover, path) one pattern is asked for.  ``target_id`` is read each frame from
    ``target_fn`` (the ground may change the target).
    """

    def __init__(self, detector: Any, target_fn: Callable[[], int | None], max_patterns: int = 4):
        self.det = detector
        self.target_fn = target_fn
        self.max_patterns = max_patterns
        self.want = 1
        self.full_searches = 0

    def detect(self, gray: Any) -> list[Any]:
        target = self.target_fn()
        self.det.max_patterns = self.want
        dets = self.det.detect(gray)
        if target is None:
            return dets
        rank = next((k for k, d in enumerate(dets) if d.pattern_id == target), None)
        if rank is None and self.want < self.max_patterns:
            self.full_searches += 1
            self.det.max_patterns = self.max_patterns
            dets = self.det.detect(gray)
            rank = next((k for k, d in enumerate(dets) if d.pattern_id == target), None)
        self.want = 1 if rank is None else rank + 1
        return dets


def warmup_frame(width: int, height: int, geo: Any, radius_px: float = 40.0) -> Any:
    """A grey frame with one ring pattern (ID 0 code) drawn in its centre (detector warm-up;
    the geometry's radii as fractions of the outer radius ``radius_px``)."""
    import numpy as np

    from gcs.vision.pattern import code_bits

    y, x = np.mgrid[0:height, 0:width].astype(float)
    dx, dy = x - width / 2, y - height / 2
    r = np.hypot(dx, dy) / radius_px
    ang = np.mod(np.arctan2(dy, dx), 2 * np.pi)
    bits = code_bits(0)
    cell = (ang / (2 * np.pi) * len(bits)).astype(int) % len(bits)
    img = np.full((height, width), 210, dtype=np.uint8)
    img[r <= 1.0] = 20
    code = (r >= geo.code_r0) & (r <= geo.code_r1) & bits[cell]
    img[code] = 230
    img[r <= geo.inner_diameter_m / geo.outer_diameter_m] = 230
    return img


def vehicle_key(cfg: VehicleConfig, log_dir: Path) -> VehicleKey:
    """Component 191's signing key: one installed by SETUP_SIGNING and kept in
    ``<log_dir>/<name>.signing.key`` (0600), else ``ground.signing_key`` (a missing file is an
    error: the process would otherwise run unsigned), else none."""
    key = None
    if cfg.ground.signing_key is not None:
        key = read_key(cfg.ground.signing_key)
    return VehicleKey(cfg.sysid, COMPID, key, stored=log_dir / f"{cfg.name}.signing.key")


def open_board(
    cfg: VehicleConfig,
    clock: Clock,
    signing_key: bytes | None = None,
    record: Callable[[bytes], None] | None = None,
    link_log: Callable[[bytes], None] | None = None,
) -> Any:
    """Open (and start) the flight board named by ``cfg.board``; LinkError names the URL.
    A MAVLink board signs with ``signing_key`` (the vehicle's key) and requires it, hands
    every frame it receives to ``record`` (the .tlog) and every frame it sends or receives to
    ``link_log`` (the board link's own tlog).

    A MAVLink board gets a ``px4flow`` attribute: a :class:`Px4FlowReader` fed with the
    OPTICAL_FLOW messages the autopilot forwards."""
    if cfg.board.protocol == BoardProtocol.MIKROKOPTER:
        from gcs.links.mk_board import MikroKopterBoard

        board = MikroKopterBoard.open(cfg.board.url, clock, cfg.board)
        try:
            board.connect(timeout_s=BOARD_CONNECT_S, debug=True)
        except GcsError:
            board.close(release=False)
            raise
        return board
    from gcs.links.mavlink import MavlinkBoard

    def received(buf: bytes) -> None:
        for fn in (record, link_log):
            if fn is not None:
                fn(buf)

    mb = MavlinkBoard(
        cfg.board.url,
        cfg.sysid,
        clock=clock,
        keepalive_hz=cfg.board.keepalive_hz,
        silent_timeout_s=cfg.board.silent_timeout_s,
        source_system=cfg.sysid,
        source_component=COMPID,
        heartbeat_hz=COMPANION_HEARTBEAT_HZ,
        signing_key=signing_key,
        record=received,
        record_sent=link_log,
    )
    flow = Px4FlowReader(None, clock)
    mb.add_listener("OPTICAL_FLOW", flow.feed)
    mb.px4flow = flow  # type: ignore[attr-defined]
    try:
        mb.start_offboard(timeout_s=OFFBOARD_START_S)
    except GcsError:
        mb.close()
        raise
    # CPU per frame: of the ~110 telemetry messages/s a PX4-class autopilot streams, the process
    # reads ATTITUDE, DISTANCE_SENSOR, OPTICAL_FLOW, SYS_STATUS and HEARTBEAT; the rest is
    # turned off on this link (the ground station's streams are its own)
    res = mb.stop_unread_streams()
    refused = [n for n, r in res.items() if r != 0]  # MAV_RESULT_ACCEPTED = 0
    if refused:
        log.info("autopilot kept streams the process does not read: %s", ", ".join(refused))
    return mb


CLOCKS = ("wall", "sim", "auto")


def make_clock(mode: str, rate: float, camera_source: str) -> Clock:
    """The onboard clock for ``--clock`` ``mode`` (module docstring); UsageError names a bad
    mode, or ``sim`` without a ``sim://`` camera (nothing would carry the simulated time)."""
    is_sim = str(camera_source).startswith("sim://")
    if mode not in CLOCKS:
        raise UsageError(f"--clock {mode}: expected one of {', '.join(CLOCKS)}")
    if mode == "sim" and not is_sim:
        raise UsageError(
            f"--clock sim: camera.source {camera_source!r} is not a sim:// stream "
            "(the simulated time comes with its frames)"
        )
    if mode == "sim":
        return ReferenceClock(rate)
    return WallClock(rate)


class _Mailbox:
    """Frame hand-over from the camera thread: up to ``slots`` frames, oldest taken first; a
    frame arriving when all slots are full pushes out the oldest (counted in ``replaced``
    unless it was captured before ``t_start``, the loop's start: the backlog that queued in the
    socket while the process opened its board is stale, not a frame the loop missed)."""

    def __init__(self, slots: int = 2, t_start: float = -math.inf) -> None:
        self.cond = threading.Condition()
        self.frames: deque[CameraFrame] = deque()
        self.slots = slots
        self.t_start = t_start
        self.replaced = 0
        self.ended = False
        self.error: BaseException | None = None

    def put(self, f: CameraFrame) -> None:
        with self.cond:
            if len(self.frames) >= self.slots:
                old = self.frames.popleft()
                self.replaced += old.time_s >= self.t_start
            self.frames.append(f)
            self.cond.notify()

    def take(self, timeout: float) -> CameraFrame | None:
        """The oldest frame, waiting up to ``timeout`` [s, wall] for one (also after the
        camera ended: the wait paces the loop's odometry steps)."""
        with self.cond:
            if not self.frames:
                self.cond.wait(timeout)
            return self.frames.popleft() if self.frames else None


def _camera_thread(cam: CameraSource, box: _Mailbox, stop: threading.Event) -> None:
    """Read frames into ``box`` until ``stop`` or the camera's end; a failure ends the thread
    only (kept in ``box.error``, logged): the loop's failsafe lands without frames."""
    try:
        while not stop.is_set():
            f = cam.read()
            if f is None:
                if getattr(cam, "ended", True):
                    break
                continue
            box.put(f)
    except GcsError as e:
        box.error = e
        log.warning("camera: %s", e)
    except Exception as e:  # a bug in a source must not take the flight down with it
        box.error = e
        log.exception("camera thread failed")
    finally:
        with box.cond:
            box.ended = True
            box.cond.notify()


def _disarm(board: Any) -> bool | None:
    """Disarm a landed vehicle's board (None: the board has no disarm command); a refusal or
    no answer is logged and returned as False."""
    disarm = getattr(board, "disarm", None)
    if disarm is None:
        return None
    try:
        res = disarm()
    except GcsError as e:
        log.warning("disarm after landing: %s", e)
        return False
    if res != 0:  # MAV_RESULT_ACCEPTED = 0
        log.warning("disarm after landing: refused (MAV_RESULT %s)", res)
    return res == 0


def run_onboard(
    cfg: VehicleConfig,
    *,
    target: str | None = None,
    duration_s: float | None = None,
    clock_rate: float = 1.0,
    clock_mode: str = "wall",
    log_dir: Path | None = None,
    stop: threading.Event | None = None,
    board: FlightBoard | None = None,
    camera: CameraSource | None = None,
    on_ready: Callable[[dict[str, Any]], None] | None = None,
) -> RunSummary:
    """Run one vehicle's onboard loop until ``duration_s`` (clock seconds), ``stop``, or a
    latched end (STOPPED; LANDED, then disarmed) — module docstring, *End*.

    ``on_ready(info)`` is called once everything is open, the board started and the loop is
    about to run (``info``: sysid, name, tlog, csv paths) — a launcher's readiness signal.
    ``clock_mode``: ``wall`` | ``sim`` | ``auto`` (module docstring, *Time*)."""
    clock = make_clock(clock_mode, clock_rate, cfg.camera.source)
    stop = stop or threading.Event()
    tm = TargetManager(parse_target(target or cfg.onboard.target))
    out_dir = Path(log_dir or cfg.onboard.log_dir)
    params = OnboardParams.open(cfg, tm, out_dir)  # stored values (gcs vehicle configure) win
    cfg = params.config
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(clock.wall_time()))
    base = out_dir / f"{cfg.name}-{stamp}"
    keys = vehicle_key(cfg, out_dir)
    tlog = TlogWriter(base.with_suffix(".tlog"), clock)
    exp = ExperimentLog(base.with_suffix(".csv"))
    opened: list[Any] = []
    det = make_detector(cfg)
    try:
        # the camera first: no arming without frames (and a simulator renders its first frame)
        if camera is None:
            camera = open_camera(cfg.camera.source, clock, vehicle=cfg.sysid)
            opened.append(camera)
        first_frame(camera, FIRST_FRAME_S)
        if board is None:
            link_log = None
            if cfg.board.protocol == BoardProtocol.MAVLINK:
                board_tlog = TlogWriter(base.with_suffix(".board.mavlink"), clock)
                opened.append(board_tlog)
                link_log = board_tlog.write_packet
            board = open_board(cfg, clock, keys.key, record=tlog.write_packet, link_log=link_log)
            opened.append(board)
        flow = None
        if cfg.px4flow.url:
            flow = Px4FlowReader(cfg.px4flow.url, clock, baud=cfg.px4flow.baud)
            opened.append(flow)
        else:
            flow = getattr(board, "px4flow", None)
        relay = GroundRelay(
            cfg.ground.url,
            cfg.sysid,
            clock,
            tlog,
            tm,
            lost_after_s=cfg.failsafe.ground_link_lost_s,
            params=params,
            keys=keys,
            on_key=getattr(board, "set_signing_key", None),
        )
        opened.append(relay)
        if params.corrupt:
            relay.statustext("params: stored file corrupt, kept aside; defaults", 3)
        truth_fn = getattr(camera, "truth_row", None)

        def target_id() -> int | None:
            t = tm.target
            return t.pattern_id if isinstance(t, PatternHold) else None

        loop = OnboardLoop(
            cfg,
            board,
            TargetFirstDetector(det, target_id).detect,
            clock,
            tm,
            flow=flow,
            relay=relay,
            exp_log=exp,
            truth_fn=truth_fn,
            watch_camera=True,
        )
        params.attach(loop)
        box = _Mailbox(t_start=clock.now())
        th = threading.Thread(target=_camera_thread, args=(camera, box, stop), daemon=True)
        th.start()
        t0 = clock.now()
        if on_ready is not None:
            on_ready(
                {"name": cfg.name, "sysid": cfg.sysid, "tlog": str(tlog.path), "csv": str(exp.path)}
            )
        latencies: list[float] = []
        period_wall = loop.period / clock_rate
        while not stop.is_set():
            if duration_s is not None and clock.now() - t0 >= duration_s:
                break
            f = box.take(timeout=period_wall)
            if f is not None:
                info = loop.on_frame(f)
                latencies.append(info.latency_s)
            else:
                loop.tick()
            if loop.fs.mode == Mode.STOPPED or (
                loop.fs.mode == Mode.LANDED
                and clock.now() - loop.fs.transitions[-1].time_s > LANDED_END_S
            ):
                break
        stop.set()
        disarmed = _disarm(board) if loop.fs.mode == Mode.LANDED else None
        th.join(timeout=CAMERA_JOIN_S)
        elapsed = max(clock.now() - t0, 1e-9)
        stats = camera.stats
        lat_sorted = sorted(latencies)
        return RunSummary(
            vehicle=cfg.name,
            sysid=cfg.sysid,
            duration_s=elapsed,
            frames=stats.frames,
            dropped_frames=stats.dropped + box.replaced,
            camera_fps=stats.fps,
            steps=loop.steps,
            setpoint_rate_hz=loop.steps / elapsed,
            final_mode=str(loop.fs.mode),
            transitions=[str(t) for t in loop.fs.transitions],
            tlog=str(tlog.path),
            csv=str(exp.path),
            estimator=dict(loop.est.stats),
            latency_ms_median=1e3 * lat_sorted[len(lat_sorted) // 2] if lat_sorted else 0.0,
            clock={
                "kind": type(clock).__name__,
                "rate": clock_rate,
                **dict(getattr(clock, "stats", {})),
            },
            camera_error=str(box.error or ""),
            disarmed=disarmed,
        )
    finally:
        stop.set()
        for obj in reversed(opened):
            with contextlib.suppress(GcsError, OSError):
                obj.close()
        tlog.close()
        exp.close()


__all__ = [
    "LinkError",
    "RunSummary",
    "TargetFirstDetector",
    "make_clock",
    "make_detector",
    "open_board",
    "run_onboard",
]
