"""One clock abstraction for the whole system (docs/ARCHITECTURE.md, "Conventions": time).

Control, estimation and planning code never reads the wall clock and never sleeps on it: it
takes a :class:`Clock` and asks it for the time.  Processes that talk to real hardware use
:class:`WallClock`; deterministic tests and the faster-than-real-time simulator use
:class:`SimClock`, which only advances when told to; an onboard process flying against the
simulator uses :class:`ReferenceClock`, which follows the simulated time carried by its camera
frames (``gcs onboard run --clock sim``).

All times are seconds (float).  ``now()`` is monotonic; ``wall_time()`` is the POSIX time used
for log file names and MAVLink ``time_unix_usec`` fields.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from typing import Protocol, runtime_checkable


@runtime_checkable
class Clock(Protocol):
    """What every time-aware component takes as a parameter."""

    def now(self) -> float:
        """Monotonic time in seconds since the clock's epoch."""
        ...

    def wall_time(self) -> float:
        """POSIX time in seconds corresponding to ``now()``."""
        ...

    def sleep(self, seconds: float) -> None:
        """Block until ``now()`` has advanced by ``seconds`` (simulated: until advanced)."""
        ...

    async def asleep(self, seconds: float) -> None:
        """Async variant of :meth:`sleep`."""
        ...


class WallClock:
    """Real time: ``time.monotonic`` relative to construction, scaled by ``rate``.

    ``rate`` > 1 runs a simulation k× faster than real time: ``now()`` advances ``rate``
    seconds per wall second and ``sleep(s)`` blocks ``s / rate`` wall seconds.
    """

    def __init__(self, rate: float = 1.0) -> None:
        if not rate > 0:
            raise ValueError(f"clock rate must be > 0, got {rate}")
        self.rate = float(rate)
        self._t0 = time.monotonic()
        self._wall0 = time.time()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.rate

    def wall_time(self) -> float:
        return self._wall0 + self.now()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds / self.rate)

    async def asleep(self, seconds: float) -> None:
        await asyncio.sleep(max(0.0, seconds) / self.rate)


class SimClock:
    """Simulated time that moves only through :meth:`advance` (thread-safe).

    ``sleep`` blocks until another thread advanced the clock far enough; with a single thread,
    call :meth:`advance` instead.  ``epoch`` is the POSIX time that ``now() == 0`` maps to.
    """

    def __init__(self, start: float = 0.0, epoch: float = 1.7e9) -> None:
        self._t = float(start)
        self._epoch = float(epoch)
        self._cond = threading.Condition()

    def now(self) -> float:
        return self._t

    def wall_time(self) -> float:
        return self._epoch + self._t

    def advance(self, dt: float) -> float:
        """Move time forward by ``dt`` seconds (``dt`` >= 0) and wake sleepers; returns now."""
        if dt < 0:
            raise ValueError(f"cannot move a clock backwards (dt={dt})")
        with self._cond:
            self._t += dt
            self._cond.notify_all()
        return self._t

    def sleep(self, seconds: float) -> None:
        deadline = self._t + max(0.0, seconds)
        with self._cond:
            while self._t < deadline:
                self._cond.wait(timeout=1.0)

    async def asleep(self, seconds: float) -> None:
        deadline = self._t + max(0.0, seconds)
        while self._t < deadline:
            await asyncio.sleep(0)


class ReferenceClock:
    """A clock that follows a reference time carried by the data (simulation: the camera
    frames' simulated exposure times), so that onboard time passes as fast as simulated time.

    Why: a simulator that cannot keep up drops the time it is behind (``gcs sim``, more than
    0.25 s × speed behind real time); a wall clock scaled by ``rate`` then keeps running, and an
    estimator integrates velocities over time that was never simulated.

    Rule (documented choice).  Each :meth:`update` ``(ref)`` is a reference time [s] received
    now.  The clock follows the reference's *differences*, not its value: the first update, and
    the first one after a stale period, anchor it (``offset = now() - ref``, no jump), so its
    epoch stays the construction time as for :class:`WallClock`.  Between updates it advances at
    ``rate`` clock seconds per wall second, but never more than ``lead_s`` past the last
    reference (``ref + offset + lead_s``); it never goes backwards (a reference that arrives
    later than expected holds it until the reference passes it).  References older than the
    newest are ignored.  When no update came for ``stale_s`` wall seconds the reference is
    taken as lost and the clock runs on at ``rate`` from where it stands (so link-loss timeouts
    still fire, ``stale_s`` late at most); the next update re-anchors it there.  For
    ``stale_s`` after a (re-)anchor, a reference that would move the clock forward anchors it
    again instead (``settled``): the frames read after a pause are ones that waited in the
    socket, then a current one, all in a burst, and following them would count the pause twice
    (once running on, once in the burst); while settling the clock runs at ``rate``.  Before the
    first update it runs like ``WallClock(rate)``.

    ``lead_s`` must cover the gap between two references at the expected rate (1/30 s frames:
    0.1 s leaves room for a missed frame or two without a hold).  ``stale_s`` (wall seconds)
    bounds a hold: when the reference comes back after a hold the clock jumps to it, and that
    jump (≤ ``stale_s × rate − lead_s``) must stay below the shortest link-loss timeout (the
    board's ``silent_timeout_s``, 0.5 s); 0.3 s is a stall, not a slow simulator (``gcs sim``
    slips when 0.25 s behind, and a simulator running slowly still sends frames every
    1/30 s of its time).  Documented choices.
    """

    def __init__(
        self,
        rate: float = 1.0,
        *,
        lead_s: float = 0.1,
        stale_s: float = 0.3,
        monotonic=time.monotonic,
    ) -> None:
        if not rate > 0:
            raise ValueError(f"clock rate must be > 0, got {rate}")
        if not lead_s >= 0 or not stale_s > 0:
            raise ValueError(f"lead_s must be >= 0 and stale_s > 0 (got {lead_s}, {stale_s})")
        self.rate = float(rate)
        self.lead_s = float(lead_s)
        self.stale_s = float(stale_s)
        self._mono = monotonic
        self._t0 = monotonic()
        self._wall0 = time.time()
        self._lock = threading.Lock()
        self._last = 0.0
        self._ref: float | None = None  # newest reference
        self._base = 0.0  # clock value the newest reference maps to (ref + offset)
        self._ref_mono = self._t0
        self._offset = 0.0
        self._settle_until = -math.inf
        self.stats = {"updates": 0, "anchors": 0, "settled": 0, "ignored": 0}

    def _target(self, m: float) -> float:
        if self._ref is None:
            return (m - self._t0) * self.rate
        age = m - self._ref_mono
        if age <= self.stale_s:
            return self._base + min(age * self.rate, self.lead_s)
        return (
            self._base
            + min(self.stale_s * self.rate, self.lead_s)
            + (age - self.stale_s) * self.rate
        )

    def _now(self, m: float) -> float:
        v = self._target(m)
        if v > self._last:
            self._last = v
        return self._last

    def now(self) -> float:
        with self._lock:
            return self._now(self._mono())

    def update(self, ref: float) -> float:
        """A reference time ``ref`` [s] received now; returns ``now()`` after it."""
        ref = float(ref)
        with self._lock:
            m = self._mono()
            now = self._now(m)
            if self._ref is None or m - self._ref_mono > self.stale_s:
                self._offset = now - ref  # (re-)anchor: continue from the current value
                self.stats["anchors"] += 1
                self._settle_until = m + self.stale_s
            elif ref <= self._ref:
                self.stats["ignored"] += 1
                return now
            elif m < self._settle_until and ref + self._offset > now:
                # settling after an anchor: the frames queued while nobody read come in a
                # burst, and the clock already ran on over their time: anchor on each newer
                # one instead of moving with it (the clock runs at ``rate`` while settling)
                self._offset = now - ref
                self.stats["settled"] += 1
            self.stats["updates"] += 1
            self._ref, self._ref_mono = ref, m
            self._base = ref + self._offset
            return self._now(m)

    def wall_time(self) -> float:
        return self._wall0 + self.now()

    def sleep(self, seconds: float) -> None:
        deadline = self.now() + max(0.0, seconds)
        while (left := deadline - self.now()) > 0:
            time.sleep(min(max(left / self.rate, 1e-4), 0.02))

    async def asleep(self, seconds: float) -> None:
        deadline = self.now() + max(0.0, seconds)
        while (left := deadline - self.now()) > 0:
            await asyncio.sleep(min(max(left / self.rate, 1e-4), 0.02))
