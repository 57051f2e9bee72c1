"""V4L2 cameras through OpenCV's capture API (``cv2.VideoCapture(device, cv2.CAP_V4L2)``).

URL (docs/ARCHITECTURE.md "Endpoints are URLs")::

    v4l2:/dev/video0?width=640&height=480&fps=60&format=GREY&buffers=4
         [&exposure=..&auto_exposure=..&gain=..&retries=3]
    v4l2:0                                   (device index)

* ``format``: the pixel format asked of the driver (``GREY``, ``YUYV`` or ``MJPG``; default:
  the driver's choice).  Frames are taken from OpenCV unconverted (``CAP_PROP_CONVERT_RGB``
  off) and reduced to grey here: GREY as is, YUYV's luma plane, MJPG decoded straight to grey
  (no colour decode).  Whatever comes back in another layout (BGR) is converted.
* ``buffers``: the driver's queue of capture buffers (``CAP_PROP_BUFFERSIZE``, 1..32): fewer
  buffers, staler frames dropped sooner; more, fewer drops under load.
* ``width``, ``height``, ``fps``: requested; the values the driver settled on are read back
  (:attr:`V4l2Source.info`).  ``exposure``, ``auto_exposure``, ``gain``: set only when given,
  in the driver's units (a refusal is logged, not fatal).
* ``retries``: how often a device that cannot be opened, or that stopped delivering frames, is
  (re)opened before giving up (one try per ``RETRY_WAIT_S``).

Time: each frame's ``time_s`` is the driver's buffer timestamp (``CAP_PROP_POS_MSEC``; V4L2
drivers stamp buffers on ``CLOCK_MONOTONIC``, the clock :class:`gcs.clock.WallClock` runs on)
mapped onto the source's clock, when the timestamps are on that clock (within
``DRIVER_CLOCK_TOLERANCE_S`` of ``time.monotonic()``); otherwise the time the frame was read
(``info["timestamps"]`` says which).  ``exposure_s`` is the exposure the driver reports
(``CAP_PROP_EXPOSURE``, UVC units of 100 us), when it reports one.  Sequence gaps estimated
from the timestamps and the nominal rate count as dropped frames.

Failures: a read that fails returns None (a dropout, counted); ``STALL_READS`` failed reads in a
row reopen the device (``retries`` times); after that :class:`gcs.errors.LinkError` says, in one
line, that the camera stopped.  OpenCV's own ``[ WARN ]`` lines are kept off stderr
(:func:`quiet_opencv`): every failure is reported here, once, in our words.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcs.clock import Clock
from gcs.errors import LinkError, UsageError
from gcs.onboard.camera_frame import CameraFrame, SourceStats

log = logging.getLogger(__name__)

FORMATS = ("GREY", "YUYV", "MJPG")
STALL_READS = 30
"""Failed reads in a row after which the device is reopened (1 s at 30 fps)."""
RETRY_WAIT_S = 0.5
DRIVER_CLOCK_TOLERANCE_S = 10.0
UVC_EXPOSURE_UNIT_S = 1e-4
"""V4L2_CID_EXPOSURE_ABSOLUTE's unit (100 us), in which OpenCV's V4L2 backend reports
``CAP_PROP_EXPOSURE``."""
OPTIONS = ("width", "height", "fps", "format", "buffers", "exposure", "auto_exposure", "gain",
           "retries")  # fmt: skip


@dataclass(frozen=True)
class V4l2Options:
    """A parsed ``v4l2:`` URL (module docstring)."""

    device: str
    width: int | None = None
    height: int | None = None
    fps: float | None = None
    format: str | None = None
    buffers: int | None = None
    exposure: float | None = None
    auto_exposure: float | None = None
    gain: float | None = None
    retries: int = 3

    @property
    def target(self) -> int | str:
        """What OpenCV opens: a device index or a path."""
        return int(self.device) if self.device.isascii() and self.device.isdigit() else self.device

    def url(self) -> str:
        """The canonical URL of these options (parse_v4l2_url(o.url()) == o)."""
        q = [
            f"{k}={_fmt(getattr(self, k))}"
            for k in OPTIONS
            if getattr(self, k) is not None and not (k == "retries" and self.retries == 3)
        ]
        return f"v4l2:{self.device}" + ("?" + "&".join(q) if q else "")


def _fmt(v: object) -> str:
    return repr(v) if isinstance(v, float) else str(v)


def parse_v4l2_url(url: str) -> V4l2Options:
    """Parse ``v4l2:DEVICE?key=value&...``; a bad part raises UsageError naming it."""
    if not url.startswith("v4l2:"):
        raise UsageError(f"{url}: not a v4l2: URL")
    base, _, query = url[len("v4l2:") :].partition("?")
    if not base:
        raise UsageError(f"{url}: expected v4l2:/dev/videoN or v4l2:N")
    vals: dict[str, Any] = {}
    for part in query.split("&") if query else []:
        key, eq, value = part.partition("=")
        if key not in OPTIONS:
            raise UsageError(f"{url}: unknown option {key!r} (one of {', '.join(OPTIONS)})")
        if not eq or not value:
            raise UsageError(f"{url}: {key}: needs a value")
        vals[key] = _value(url, key, value)
    return V4l2Options(base, **vals)


def _value(url: str, key: str, value: str) -> object:
    if key == "format":
        v = value.upper()
        if v not in FORMATS:
            raise UsageError(f"{url}: format={value}: one of {', '.join(FORMATS)}")
        return v
    if key in ("width", "height", "buffers", "retries"):
        lo, hi = {"width": (1, 16384), "height": (1, 16384), "buffers": (1, 32),
                  "retries": (0, 100)}[key]  # fmt: skip
        if not (value.isascii() and value.isdigit()) or not lo <= int(value) <= hi:
            raise UsageError(f"{url}: {key}={value}: an integer {lo}..{hi}")
        return int(value)
    try:
        x = float(value)
    except ValueError:
        raise UsageError(f"{url}: {key}={value}: not a number") from None
    if not math.isfinite(x) or (key == "fps" and not 0 < x <= 1000):
        raise UsageError(f"{url}: {key}={value}: out of range")
    return x


def quiet_opencv() -> None:
    """Keep OpenCV's ``[ WARN ]`` / ``[ INFO ]`` lines off stderr (errors still show)."""
    import cv2

    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)


def _default_capture(opts: V4l2Options) -> Any:
    import cv2

    if isinstance(opts.target, str) and not Path(opts.target).exists():
        raise LinkError(f"v4l2:{opts.device}: no such device {opts.device}")
    return cv2.VideoCapture(opts.target, cv2.CAP_V4L2)


def fourcc_name(code: float) -> str:
    """The four characters of a ``CAP_PROP_FOURCC`` value ("" for none)."""
    c = int(code)
    s = "".join(chr((c >> (8 * i)) & 0xFF) for i in range(4))
    return s if c and s.isprintable() else ""


def to_gray(img: np.ndarray, width: int, height: int) -> np.ndarray | None:
    """A frame as OpenCV returned it (unconverted: GREY (H, W), YUYV (H, W, 2), MJPG bytes
    (1, N) or (N,); or converted: BGR (H, W, 3)) as uint8 grey (None: undecodable)."""
    import cv2

    if img.ndim == 3 and img.shape[2] == 2:
        return np.ascontiguousarray(img[:, :, 0])
    if img.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        return cv2.cvtColor(img, code)
    if img.ndim == 1 or (img.ndim == 2 and img.shape[0] == 1 and img.shape != (height, width)):
        return cv2.imdecode(img.reshape(-1), cv2.IMREAD_GRAYSCALE)  # MJPG
    return img if img.dtype == np.uint8 else np.clip(img, 0, 255).astype(np.uint8)


class V4l2Source:
    """A V4L2 camera (module docstring).  ``capture``: how the capture is opened (tests feed
    OpenCV's capture API from a video file instead of a device)."""

    ended = False  # a camera has no end: it delivers, drops frames, or fails

    def __init__(
        self,
        url: str,
        clock: Clock,
        capture: Callable[[V4l2Options], Any] = _default_capture,
    ) -> None:
        quiet_opencv()
        self.url = url
        self.clock = clock
        self.opts = parse_v4l2_url(url)
        self._open_capture = capture
        self.stats = SourceStats()
        self.info: dict[str, Any] = {}
        self.cap: Any = None
        self._seq = 0
        self._failures = 0
        self._reopens = 0
        self._last_t: float | None = None
        self._open(first=True)

    # ------------------------------------------------------------------ opening
    def _open(self, first: bool) -> None:
        tries = self.opts.retries + 1
        for k in range(tries):
            cap = self._open_capture(self.opts)
            if cap is not None and cap.isOpened():
                self.cap = cap
                self._configure()
                return
            if cap is not None:
                cap.release()
            if k + 1 < tries:
                time.sleep(RETRY_WAIT_S)
        what = "cannot open the V4L2 device (busy, or not a camera?)" if first else (
            f"the camera stopped delivering frames ({STALL_READS} failed reads) and could not "
            "be reopened")  # fmt: skip
        raise LinkError(f"{self.url}: {what}; {tries} tries")

    def _configure(self) -> None:
        import cv2

        cap, o = self.cap, self.opts
        cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
        wanted: list[tuple[str, int, float]] = []
        if o.format:
            wanted.append(("format", cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*o.format)))
        for key, prop in (
            ("buffers", cv2.CAP_PROP_BUFFERSIZE), ("width", cv2.CAP_PROP_FRAME_WIDTH),
            ("height", cv2.CAP_PROP_FRAME_HEIGHT), ("fps", cv2.CAP_PROP_FPS),
            ("auto_exposure", cv2.CAP_PROP_AUTO_EXPOSURE), ("exposure", cv2.CAP_PROP_EXPOSURE),
            ("gain", cv2.CAP_PROP_GAIN),
        ):  # fmt: skip
            val = getattr(o, key)
            if val is not None:
                wanted.append((key, prop, float(val)))
        for key, prop, val in wanted:
            if not cap.set(prop, val):
                log.warning("%s: the device refused %s=%s", self.url, key, getattr(o, key))
        self.width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        self.height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self.nominal_fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.info = {
            "url": self.url,
            "backend": cap.getBackendName() if hasattr(cap, "getBackendName") else "",
            "width": self.width,
            "height": self.height,
            "fps": self.nominal_fps,
            "format": fourcc_name(cap.get(cv2.CAP_PROP_FOURCC)),
            "buffers": int(cap.get(cv2.CAP_PROP_BUFFERSIZE) or 0),
            "timestamps": self.info.get("timestamps", "unknown"),
        }

    # ------------------------------------------------------------------ reading
    def read(self) -> CameraFrame | None:
        """The next frame, or None for a failed read (module docstring, failures)."""
        import cv2

        ok, img = self.cap.read()
        t_read = self.clock.now()
        gray = to_gray(img, self.width, self.height) if ok and img is not None else None
        if gray is None:
            self._failures += 1
            self.stats.dropped += 1
            if self._failures >= STALL_READS:
                self._reopen()
            return None
        self._failures = 0
        t = self._frame_time(float(self.cap.get(cv2.CAP_PROP_POS_MSEC)), t_read)
        gap = 0
        if self.nominal_fps > 0 and self._last_t is not None:
            gap = max(0, round((t - self._last_t) * self.nominal_fps) - 1)
        self._last_t = t
        self._seq += 1 + gap
        self.stats.add(t, gap)
        exp = float(self.cap.get(cv2.CAP_PROP_EXPOSURE) or 0.0)
        return CameraFrame(
            gray, t, self._seq, exposure_s=exp * UVC_EXPOSURE_UNIT_S if exp > 0 else None
        )

    def _frame_time(self, pos_ms: float, t_read: float) -> float:
        """The driver's timestamp on the source's clock, when it is on CLOCK_MONOTONIC (module
        docstring), else the read time."""
        mono = time.monotonic()
        driver_s = pos_ms * 1e-3
        if pos_ms > 0 and abs(mono - driver_s) < DRIVER_CLOCK_TOLERANCE_S:
            self.info["timestamps"] = "driver"
            rate = getattr(self.clock, "rate", 1.0)
            return t_read - (mono - driver_s) * rate
        self.info["timestamps"] = "read"
        return t_read

    def _reopen(self) -> None:
        self._reopens += 1
        log.warning("%s: %d failed reads in a row; reopening the device", self.url, STALL_READS)
        self.cap.release()
        self._failures = 0
        self._open(first=False)

    def close(self) -> None:
        if self.cap is not None:
            self.cap.release()


def list_devices(
    root: Path = Path("/dev"), sysfs: Path = Path("/sys/class/video4linux")
) -> list[dict]:
    """The V4L2 video devices: ``[{"device", "name", "url"}]`` in device order (names from
    sysfs, where the kernel exposes them)."""
    out = []
    devs = sorted(
        root.glob("video[0-9]*"), key=lambda p: int(p.name[5:]) if p.name[5:].isdigit() else 1 << 30
    )
    for dev in devs:
        name_file = sysfs / dev.name / "name"
        try:
            name = name_file.read_text().strip()
        except OSError:
            name = ""
        out.append({"device": str(dev), "name": name, "url": f"v4l2:{dev}"})
    return out
