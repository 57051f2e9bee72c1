"""What every camera source gives: :class:`CameraFrame` (a grey image with its capture time),
:class:`SourceStats` and the :class:`CameraSource` protocol (:mod:`gcs.onboard.camera_source`
opens them from URLs)."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class CameraFrame:
    """One camera frame: ``gray`` HxW uint8, ``time_s`` capture time on the onboard clock [s],
    ``seq`` the source's frame counter (gaps are dropped frames), ``source_time_s`` the same
    instant on the source's own clock where it has one (the simulated exposure time of
    ``sim://``; None otherwise), ``exposure_s`` the exposure time [s] where the source reports
    it."""

    gray: np.ndarray
    time_s: float
    seq: int
    source_time_s: float | None = None
    exposure_s: float | None = None


@dataclass
class SourceStats:
    """Frames read and dropped, and the measured frame rate [Hz] (last ~2 s of capture times)."""

    frames: int = 0
    dropped: int = 0
    _times: deque = field(default_factory=lambda: deque(maxlen=120))

    def add(self, t: float, gap: int = 0) -> None:
        self.frames += 1
        self.dropped += max(0, gap)
        self._times.append(t)
        while len(self._times) > 2 and self._times[-1] - self._times[0] > 2.0:
            self._times.popleft()

    @property
    def fps(self) -> float:
        if len(self._times) < 2 or self._times[-1] <= self._times[0]:
            return math.nan
        return (len(self._times) - 1) / (self._times[-1] - self._times[0])

    def as_dict(self) -> dict[str, float]:
        return {"frames": self.frames, "dropped": self.dropped, "fps": self.fps}


class CameraSource(Protocol):
    url: str
    stats: SourceStats

    def read(self) -> CameraFrame | None: ...

    def close(self) -> None: ...
