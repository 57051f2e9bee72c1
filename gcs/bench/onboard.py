"""``gcs bench onboard``: frame-to-setpoint latency of the onboard loop (target: median
≤ 2 ms at 640×480).

Frames: a 640×480 sequence rendered once by :func:`gcs.sim_vehicle.render.render` (the Caspa
calibration, a 0.18 m pattern with ID 0 at 2.5 m drifting by a few cm and degrees, additive sensor noise
of ``--noise`` grey levels: default 2, as the simulator's camera stream renders).
Timed per frame, on one thread: :meth:`gcs.onboard.loop.OnboardLoop.on_frame` — detection
(:class:`gcs.vision.detector.RingDetector` through the process's
:class:`gcs.onboard.process.TargetFirstDetector`), the N-consecutive rule, the estimator (with its
delay replay), the failsafe step, eq. (9), and ``send_setpoint`` to an in-memory board — i.e.
from a grey frame in memory to a setpoint handed to the board.  Camera capture and the serial /
UDP write are outside (they are I/O, measured by the link benchmarks).

``--processes N``: the target "N onboard processes plus the simulator in real time without
missed frames" — ``gcs sim`` and N ``gcs onboard run`` processes through
:mod:`gcs.experiments.launch` (:func:`gcs.experiments.hover.bench_processes`).
"""

from __future__ import annotations

import math


class _MemBoard:
    def __init__(self, clock) -> None:
        from gcs.types import BoardTelemetry

        self.clock = clock
        self.sp = None
        self._tel = BoardTelemetry
        self.n = 0

    def send_setpoint(self, sp) -> None:
        self.sp = sp

    def telemetry(self):
        self.n += 1
        return self._tel(self.clock.now(), 0.01, -0.01, 0.0, 1.5)

    def is_alive(self) -> bool:
        return True

    def close(self) -> None:
        pass


def cpu_summary(r: dict) -> dict:
    """CPU per camera frame of each part of a ``--processes`` run (docs/BENCHMARKS.md "##
    Onboard": process CPU time over frames — robust on a shared machine, unlike missed-frame
    counts): the simulator's main process and its render workers per frame rendered, the
    onboards per frame received (min / median / max), and the cores each part used."""
    import statistics

    out: dict = {}
    ren = r.get("sim_render") or {}
    rms, rcores, sim_cores = (
        ren.get("cpu_ms_per_frame"),
        ren.get("cpu_cores"),
        r.get("sim_cpu_cores"),
    )
    if rms is not None:
        out["render_workers_ms"] = rms
    if sim_cores is not None and rms and rcores:
        # wall = render CPU / render cores: sim main CPU per rendered frame
        out["sim_main_ms"] = round(sim_cores * rms / rcores, 3)
    per = [v["cpu_ms_per_frame"] for v in r.get("vehicles", []) if v.get("frames")]
    if per:
        out["onboard_ms_min"] = min(per)
        out["onboard_ms_median"] = round(statistics.median(per), 3)
        out["onboard_ms_max"] = max(per)
    out["cores"] = {
        "sim_main": sim_cores,
        "render_workers": rcores,
        "onboards": r.get("onboard_cpu_cores_total"),
        "total": round(
            sum(x for x in (sim_cores, rcores, r.get("onboard_cpu_cores_total")) if x), 3
        ),
    }
    return out


def run_bench(frames: int = 300, unique: int = 30, seed: int = 0, noise_std: float = 2.0) -> dict:
    import numpy as np

    from gcs.clock import SimClock
    from gcs.experiments.hover import default_vehicle
    from gcs.geometry import rotation_zyx
    from gcs.onboard.camera_frame import CameraFrame
    from gcs.onboard.failsafe import Mode
    from gcs.onboard.loop import OnboardLoop
    from gcs.onboard.process import TargetFirstDetector, make_detector
    from gcs.onboard.targets import TargetManager, parse_target
    from gcs.sim_vehicle.render import PatternPose, RenderOptions, render
    from gcs.vision.camera import CameraModel
    from gcs.vision.pattern import PatternGeometry

    cfg = default_vehicle()
    cfg = cfg.model_copy(
        update={
            "camera": cfg.camera.model_copy(
                update={"calibration": cfg.camera.calibration.parent / "caspa_640x480.yaml"}
            )
        }
    )
    cam = CameraModel.load(cfg.camera.calibration)
    geo = PatternGeometry(0.18)
    rng = np.random.default_rng(seed)
    imgs = []
    # pattern facing the camera (its +z towards the camera: optical -z)
    base = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    for k in range(unique):
        a = 0.05 * math.sin(k / 5)
        R = rotation_zyx(0.0, a, 0.0) @ base
        t = np.array([0.05 * math.sin(k / 7), 0.03 * math.cos(k / 9), 2.5 + 0.05 * math.sin(k / 4)])
        imgs.append(
            render(cam, [PatternPose(geo, 0, R, t)], RenderOptions(noise_std=noise_std), rng)
        )
    clock = SimClock()
    det = make_detector(cfg, max_patterns=4)
    loop = OnboardLoop(
        cfg,
        _MemBoard(clock),
        TargetFirstDetector(det, lambda: 0).detect,  # as gcs onboard run does
        clock,
        TargetManager(parse_target("pattern:0@2.62,0,0")),
        start_mode=Mode.TRACK,
    )
    lat, used = [], 0
    for k in range(frames + 10):
        clock.advance(1 / 30)
        info = loop.on_frame(CameraFrame(imgs[k % unique], clock.now(), k))
        if k >= 10:  # after warm-up (numba compilation, first full-image search)
            lat.append(info.latency_s)
            used += info.used is not None
    lat_ms = np.asarray(lat) * 1e3
    return {
        "case": f"640x480 frame (noise {noise_std:g} grey levels) -> setpoint",
        "frames": len(lat),
        "median_ms": float(np.median(lat_ms)),
        "p99_ms": float(np.percentile(lat_ms, 99)),
        "max_ms": float(np.max(lat_ms)),
        "detections_used": used,
        "target_median_ms": 2.0,
        "ok": bool(np.median(lat_ms) <= 2.0),
    }
