"""``sim://HOST:PORT[?vehicle=SYSID]``: the simulator's camera stream as a camera source.

Reads the wire format documented in :mod:`gcs.sim_vehicle.camera_stream` (TCP; per frame a
36-byte little-endian header ``<4sIddIHHI`` = magic ``GCSF``, seq, exposure time [s, sim
clock], exposure POSIX time, sysid, width, height, nbytes; then width×height grey bytes).  The
client is written here from that description (the onboard package does not import the
simulator: the simulator is the hardware).

Time: a frame's ``time_s`` on the onboard clock is its simulated exposure time plus the
smallest offset ``clock.now() - exposure_time`` seen over the last ``OFFSET_WINDOW`` frames (the
transport latency is counted from the fastest recent frame — documented choice; with
``gcs sim --speed k`` run the onboard clock at rate k).  The window lets the offset follow a
simulator that slips behind real time (it cannot keep up) instead of making every later frame
look older and older to the estimator.  Dropped frames are gaps in ``seq``.  With a
:class:`gcs.clock.ReferenceClock` (``gcs onboard run --clock sim``) every frame's exposure time
is also the clock's reference: onboard time then passes as fast as simulated time, also when
the simulator drops time it cannot keep up with.

A dropout (no frame for ``timeout_s``) is not an error: :meth:`SimCameraSource.read` returns
None and counts it in ``timeouts``, and the next call waits again (the onboard's failsafe
decides what a camera without frames means).  A stream that stalls inside a frame, sends a
corrupt header or closes raises (:class:`~gcs.errors.LinkError`, :class:`~gcs.errors.DataError`).

Reading (documented choice): the socket is blocking with a kernel receive timeout
(``SO_RCVTIMEO``) and each part of a frame (header, pixels) is one ``recv_into(…,
MSG_WAITALL)`` straight into its final buffer — one copy (kernel → the frame's array), two
system calls per frame, and the interpreter lock released while the ~300 KB arrive, instead of a
Python-level loop over socket-sized chunks that re-takes the lock after every chunk (each
re-take can wait a switch interval, 5 ms, for the thread running the control loop).
"""

from __future__ import annotations

import contextlib
import math
import socket
import struct
from collections import deque
from urllib.parse import parse_qs, urlsplit

import numpy as np

from gcs.clock import Clock
from gcs.errors import DataError, LinkError, UsageError
from gcs.onboard.camera_frame import CameraFrame, SourceStats

HEADER = struct.Struct("<4sIddIHHI")
MAGIC = b"GCSF"
OFFSET_WINDOW = 30
"""Frames over which the clock offset is the minimum (1 s at 30 fps)."""


class SimCameraSource:
    """Client of one simulated camera (module docstring)."""

    ended = False

    def __init__(
        self, url: str, clock: Clock, vehicle: int | None = None, timeout_s: float = 1.0
    ) -> None:
        self.url = url
        self.clock = clock
        self.stats = SourceStats()
        u = urlsplit(url)
        if not u.hostname or not u.port:
            raise UsageError(f"{url}: expected sim://HOST:PORT[?vehicle=SYSID]")
        q = parse_qs(u.query)
        if "vehicle" in q:
            try:
                vehicle = int(q["vehicle"][-1])
            except ValueError:
                raise UsageError(f"{url}: vehicle must be an integer") from None
        try:
            self.sock = socket.create_connection((u.hostname, u.port), timeout=timeout_s)
        except OSError as e:
            raise LinkError(f"{url}: cannot connect to the simulator's camera: {e}") from None
        self.timeout_s = timeout_s
        self.sock.settimeout(None)  # blocking; the timeout is the kernel's (SO_RCVTIMEO)
        sec = max(0.0, timeout_s)
        tv = struct.pack("ll", int(sec), min(999_999, round((sec - math.floor(sec)) * 1e6)))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, tv)
        if vehicle is not None:
            self.sock.sendall(f"vehicle={vehicle}\n".encode())
        self.vehicle = vehicle
        self._offsets: deque[float] = deque(maxlen=OFFSET_WINDOW)
        self._last_seq: int | None = None
        self.truth_row = None  # the stream carries no ground truth
        self.timeouts = 0
        """Reads that returned None: no frame began within ``timeout_s``."""

    def _recv_into(self, view: memoryview, *, idle_ok: bool = False) -> bool:
        """Fill ``view`` from the socket (one copy: kernel → the frame's own buffer; one
        ``MSG_WAITALL`` call unless the receive timeout or a signal cuts it short).  False
        when ``idle_ok`` and nothing at all came within the timeout (a frame boundary)."""
        got, n = 0, len(view)
        while got < n:
            try:
                k = self.sock.recv_into(view[got:], n - got, socket.MSG_WAITALL)
            except (TimeoutError, BlockingIOError):  # SO_RCVTIMEO expired without data
                if idle_ok and got == 0:
                    return False
                raise LinkError(
                    f"{self.url}: the stream stalled inside a frame for {self.timeout_s:g} s"
                ) from None
            except OSError as e:
                raise LinkError(f"{self.url}: {e}") from None
            if k == 0:
                raise LinkError(f"{self.url}: the simulator closed the camera stream")
            got += k
        return True

    def read(self) -> CameraFrame | None:
        """The next frame, or None when none began within ``timeout_s`` (module docstring)."""
        head = bytearray(HEADER.size)
        if not self._recv_into(memoryview(head), idle_ok=True):
            self.timeouts += 1
            return None
        magic, seq, t_sim, _wall, _sysid, w, h, nbytes = HEADER.unpack(head)
        if magic != MAGIC or nbytes != w * h:
            raise DataError(f"{self.url}: corrupt frame header (magic {magic!r}, {nbytes} bytes)")
        img = np.empty((h, w), dtype=np.uint8)  # a new array per frame: frames are handed on
        self._recv_into(memoryview(img).cast("B"))
        update = getattr(self.clock, "update", None)  # a ReferenceClock follows the sim time
        now = update(t_sim) if update is not None else self.clock.now()
        self._offsets.append(now - t_sim)
        offset = min(self._offsets)
        gap = 0 if self._last_seq is None else max(0, seq - self._last_seq - 1)
        self._last_seq = seq
        t = t_sim + offset
        self.stats.add(t, gap)
        return CameraFrame(img, t, seq, t_sim)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)  # wakes a reader blocked in recv
        with contextlib.suppress(OSError):
            self.sock.close()
