"""Camera sources from URLs: grey uint8 frames with their capture times.

URLs (docs/ARCHITECTURE.md "Endpoints are URLs")::

    v4l2:/dev/video0?width=640&height=480&fps=60&format=GREY&buffers=4   (gcs.onboard.v4l2)
    path/to/video.avi | .mp4 | .mkv ...   (OpenCV VideoCapture; ?fps=30 overrides the file's rate)
    path/to/folder/                       (images in name order; ?fps=30, ?loop=1)
    sim://HOST:PORT[?vehicle=SYSID]       (the simulator's camera stream, gcs.sim_vehicle)

Each source returns :class:`CameraFrame` (``gray``: HxW uint8; ``time_s``: capture time on the
source's clock [s]; ``seq``: frame counter of the source) from :meth:`CameraSource.read`, or None
at the end of a file/folder.  Every source keeps :class:`SourceStats`: frames read, dropped
(sequence gaps reported by the device/stream, or frames that could not be decoded) and the real
frame rate measured over the last 2 s of capture times.

V4L2 devices: :mod:`gcs.onboard.v4l2` (pixel format, buffers, driver timestamps, retries).
File and folder sources are paced by their nominal rate on the injected clock
(``realtime=True``) or as fast as read (``realtime=False``, for tests and offline runs); their
``time_s`` is then ``index / fps``.

Errors: a URL that cannot be opened raises :class:`gcs.errors.LinkError` (devices, streams) or
:class:`gcs.errors.DataError` (files, folders) naming the URL.
"""

from __future__ import annotations

import logging
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import numpy as np

from gcs.clock import Clock, WallClock
from gcs.errors import DataError, LinkError, UsageError
from gcs.onboard.camera_frame import CameraFrame, CameraSource, SourceStats
from gcs.onboard.sim_camera import SimCameraSource
from gcs.onboard.v4l2 import V4l2Source

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = {".png", ".pgm", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm"}


def _to_gray(img: np.ndarray) -> np.ndarray:
    import cv2

    if img.ndim == 2:
        return img if img.dtype == np.uint8 else np.clip(img, 0, 255).astype(np.uint8)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


def _query(url: str) -> tuple[str, dict[str, str]]:
    base, _, q = url.partition("?")
    opts = {k: v[-1] for k, v in parse_qs(q, keep_blank_values=True).items()}
    return base, opts


def _num(opts: dict[str, str], key: str, url: str, default: float | None = None) -> float | None:
    if key not in opts:
        return default
    try:
        return float(opts[key])
    except ValueError:
        raise UsageError(f"{url}: {key}={opts[key]!r} is not a number") from None


class FileSource:
    """A video file or an image folder, paced at ``fps`` on the clock when ``realtime``."""

    def __init__(self, url: str, clock: Clock, realtime: bool = True) -> None:
        import cv2

        self.url = url
        self.clock = clock
        self.realtime = realtime
        self.stats = SourceStats()
        base, opts = _query(url)
        path = Path(base)
        self.loop = bool(_num(opts, "loop", url, 0.0))
        self._index = 0
        self._files: list[Path] | None = None
        self.cap = None
        fps_opt = _num(opts, "fps", url)
        if path.is_dir():
            self._files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if not self._files:
                raise DataError(f"{url}: no images ({', '.join(sorted(IMAGE_SUFFIXES))}) in folder")
            fps = fps_opt or 30.0
        elif path.is_file():
            self.cap = cv2.VideoCapture(str(path))
            if not self.cap.isOpened():
                raise DataError(f"{url}: not a video file OpenCV can read")
            fps = fps_opt or float(self.cap.get(cv2.CAP_PROP_FPS) or 30.0)
        else:
            raise DataError(f"{url}: no such file or folder")
        if not fps or fps <= 0:
            raise UsageError(f"{url}: fps must be > 0")
        self.fps = float(fps)
        self._t0: float | None = None

    def _next_image(self) -> np.ndarray | None:
        import cv2

        from gcs.vision.frames import decode_image

        if self._files is not None:
            while True:
                if self._index >= len(self._files):
                    if not self.loop:
                        return None
                    self._index = 0
                p = self._files[self._index]
                try:
                    return decode_image(p)  # the input gate: regular file, size, header
                except DataError as e:
                    log.warning("%s: %s; skipped", self.url, e)
                self.stats.dropped += 1  # its time slot stays empty (a dropped frame)
                self._index += 1
        assert self.cap is not None
        ok, img = self.cap.read()
        if not ok and self.loop:
            self.cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, img = self.cap.read()
        return img if ok else None

    def read(self) -> CameraFrame | None:
        img = self._next_image()
        if img is None:
            return None
        k = self._index
        self._index += 1
        t_nominal = k / self.fps
        if self.realtime:
            if self._t0 is None:
                self._t0 = self.clock.now()
            wait = self._t0 + t_nominal - self.clock.now()
            if wait > 0:
                self.clock.sleep(wait)
            t = self.clock.now()
        else:
            t = t_nominal
        self.stats.add(t)
        return CameraFrame(_to_gray(img), t, k)

    def close(self) -> None:
        if self.cap is not None:
            self.cap.release()


def open_camera(
    url: str, clock: Clock | None = None, *, realtime: bool = True, vehicle: int | None = None
) -> CameraSource:
    """Open a camera source URL (module docstring).  ``vehicle``: default sysid for sim://."""
    clock = clock or WallClock()
    scheme = urlsplit(url).scheme if "://" in url or url.startswith("v4l2:") else ""
    if url.startswith("v4l2:"):
        return V4l2Source(url, clock)
    if scheme == "sim":
        return SimCameraSource(url, clock, vehicle=vehicle)
    if scheme in ("http", "https", "rtsp", "udp", "tcp"):
        raise UsageError(f"{url}: network video is not supported (use v4l2:, a file or sim://)")
    return FileSource(url, clock, realtime=realtime)


FIRST_FRAME_TIMEOUT_S = 10.0
"""How long :func:`first_frame` waits for a camera's first frame [s, wall]."""


def first_frame(camera: CameraSource, timeout_s: float = FIRST_FRAME_TIMEOUT_S) -> CameraFrame:
    """The camera's first frame: failed reads (None from a source that has not ended: a camera
    still starting, one bad buffer) are retried for up to ``timeout_s``; a source that ends or
    stays silent raises LinkError naming it."""
    import time

    deadline = time.monotonic() + timeout_s
    while True:
        f = camera.read()
        if f is not None:
            return f
        if getattr(camera, "ended", True) or time.monotonic() > deadline:
            raise LinkError(f"{camera.url}: no frame from the camera within {timeout_s:g} s")
