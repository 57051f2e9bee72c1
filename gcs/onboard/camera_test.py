"""``gcs camera test``: open a camera source, read frames and measure what it delivers.

Reported: size, pixel format (V4L2: the driver's FOURCC; files and streams: their kind), frames
read and dropped, the measured frame rate (from the frames' capture times), the latency from
capture to the moment the frame was in hand (V4L2 with driver timestamps, sim:// streams;
None where the capture time is not a clock reading, e.g. files), the exposure where the driver
reports it, and the ring detector's hits and time per frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcs.clock import WallClock
from gcs.errors import DataError, LinkError
from gcs.onboard.camera_source import first_frame, open_camera


@dataclass
class CameraTest:
    """The report (``report``: JSON-ready dict) and the last frame with its detections."""

    report: dict[str, Any]
    last_gray: np.ndarray
    detections: list
    camera: Any
    geometry: Any


def camera_test(
    url: str, frames: int, calibration: Path | None, outer_diameter_m: float
) -> CameraTest:
    """Read ``frames`` frames from ``url`` (module docstring)."""
    from gcs.vision.camera import CameraModel
    from gcs.vision.detector import RingDetector
    from gcs.vision.pattern import PatternGeometry

    clock = WallClock()
    cam_src = open_camera(url, clock, realtime=False)
    try:
        f = first_frame(cam_src)
        h, w = f.gray.shape
        model = (
            CameraModel.load(calibration) if calibration is not None
            else CameraModel.ideal(w, h, math.radians(70.0))
        )  # fmt: skip
        if (model.width, model.height) != (w, h):
            raise LinkError(
                f"{url}: frames are {w}x{h} but the calibration {calibration} is "
                f"{model.width}x{model.height}"
            )
        geo = PatternGeometry(outer_diameter_m)
        det = RingDetector(model, geo, max_patterns=None)
        times, lat, det_ms, hits, exposure = [], [], [], 0, None
        dets: list = []
        live = url.startswith(("v4l2:", "sim://"))
        n = 0
        while f is not None:
            n += 1
            now = clock.now()
            times.append(f.time_s)
            if live:
                lat.append(now - f.time_s)
            exposure = f.exposure_s if f.exposure_s is not None else exposure
            if f.gray.shape != (h, w):
                raise DataError(
                    f"{url}: frame {n} is {f.gray.shape[1]}x{f.gray.shape[0]}, the first was "
                    f"{w}x{h}"
                )
            dets = det.detect(f.gray)
            det_ms.append(det.last_elapsed_ms)
            hits += bool(dets)
            last = f.gray
            if n >= frames:
                break
            f = cam_src.read()
            while f is None and not getattr(cam_src, "ended", True):
                f = cam_src.read()
        info = getattr(cam_src, "info", {})
        t = np.asarray(times)
        fps = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else math.nan
        timestamps = info.get("timestamps", "stream" if url.startswith("sim://") else "file")
        use_lat = live and timestamps != "read"
        report = {
            "url": url,
            "width": w,
            "height": h,
            "format": info.get("format") or ("sim" if url.startswith("sim://") else "file"),
            "frames": n,
            "dropped": cam_src.stats.dropped,
            "fps": float(fps),
            "nominal_fps": info.get("fps"),
            "buffers": info.get("buffers"),
            "timestamps": timestamps,
            "latency_ms_median": float(1e3 * np.median(lat)) if use_lat and lat else None,
            "latency_ms_max": float(1e3 * np.max(lat)) if use_lat and lat else None,
            "exposure_s": exposure,
            "frames_with_detections": hits,
            "detect_ms_median": float(np.median(det_ms)),
            "detections_last_frame": len(dets),
        }
        return CameraTest(report, last, dets, model, geo)
    finally:
        cam_src.close()
