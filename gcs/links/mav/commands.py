"""Commands from the ground: COMMAND_LONG to many vehicles at once, each retried until its
COMMAND_ACK (the client side of PX4's mavlink_command_sender), and MAV_CMD_REQUEST_MESSAGE."""

from __future__ import annotations

import queue
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from gcs.links.mav.dialect import mavlink
from gcs.links.mav.station import StationCore, _Vehicle

MAV_RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
    7: "COMMAND_LONG_ONLY",
    8: "COMMAND_INT_ONLY",
}


@dataclass
class CommandResult:
    sysid: int
    ok: bool
    result: int | None = None
    message: str = ""
    attempts: int = 0
    first_sent: float | None = None
    """Monotonic time the first copy left [s] (spread across vehicles = concurrency)."""
    rtt_s: float | None = None

    @property
    def result_name(self) -> str:
        if self.result is None:
            return "NO_ACK" if self.attempts else "NOT_HEARD"
        return MAV_RESULT_NAMES.get(self.result, str(self.result))


def spread_s(results: dict[int, CommandResult]) -> float:
    """Time between the first and last first-copy of a command burst [s]."""
    ts = [r.first_sent for r in results.values() if r.first_sent is not None]
    return max(ts) - min(ts) if ts else 0.0


class CommandClient(StationCore):
    """:meth:`command` and :meth:`request_message` of a :class:`StationCore`."""

    def command(
        self,
        sysids: Iterable[int],
        command: int,
        params: Sequence[float] = (),
        *,
        timeout_s: float = 0.5,
        retries: int = 3,
        in_progress_timeout_s: float = 10.0,
        target_component: int = 1,
    ) -> dict[int, CommandResult]:
        """Send COMMAND_LONG to every vehicle at once; wait for each COMMAND_ACK, retrying.

        All first copies leave in one burst; a vehicle that has not acknowledged after
        ``timeout_s`` gets the command again (``confirmation`` incremented), up to ``retries``
        times.  IN_PROGRESS acks extend the wait up to ``in_progress_timeout_s``.  Returns one
        result per sysid (ok only for MAV_RESULT_ACCEPTED).
        """
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        targets = sorted(set(sysids))
        results = {s: CommandResult(sysid=s, ok=False) for s in targets}
        vs: dict[int, _Vehicle] = {}
        for s in targets:
            with self._lock:
                v = self._vehicles.get(s)
            if v is None or v.link is None:
                results[s].message = "not heard (no heartbeat)"
            else:
                vs[s] = v
        if not vs:
            return results
        pending = set(vs)
        deadline: dict[int, float] = {}
        progress_until: dict[int, float] = {}

        def send(s: int) -> None:
            r = results[s]
            msg = mavlink.MAVLink_command_long_message(
                s, target_component, command, min(r.attempts, 255), *p
            )
            now = time.monotonic()
            if r.first_sent is None:
                r.first_sent = now
            r.attempts += 1
            deadline[s] = now + timeout_s
            self._send(vs[s], msg)

        with self.subscribe(["COMMAND_ACK"], pending) as q:
            for s in sorted(pending):  # one burst
                send(s)
            while pending:
                now = time.monotonic()
                wait = max(0.0, min(deadline[s] for s in pending) - now)
                try:
                    t, ack = q.get(timeout=wait)
                except queue.Empty:
                    ack = None
                if ack is not None:
                    s = ack.get_srcSystem()
                    if s in pending and ack.command == command:
                        r = results[s]
                        r.result = int(ack.result)
                        if r.result == mavlink.MAV_RESULT_IN_PROGRESS:
                            progress_until.setdefault(s, t + in_progress_timeout_s)
                            deadline[s] = min(t + timeout_s * 4, progress_until[s])
                            continue
                        r.rtt_s = t - (r.first_sent or t)
                        vs[s].state.latency_s = vs[s].state.latency_s or r.rtt_s
                        r.ok = r.result == mavlink.MAV_RESULT_ACCEPTED
                        r.message = "accepted" if r.ok else f"refused: {r.result_name}"
                        pending.discard(s)
                    continue
                now = time.monotonic()
                for s in sorted(pending):
                    if deadline[s] > now:
                        continue
                    if s in progress_until:
                        if now >= progress_until[s]:
                            results[s].message = "IN_PROGRESS, never finished"
                            pending.discard(s)
                        else:
                            deadline[s] = min(now + timeout_s * 4, progress_until[s])
                        continue
                    if results[s].attempts <= retries:
                        send(s)
                    else:
                        results[s].message = (
                            f"no COMMAND_ACK after {results[s].attempts} attempts "
                            f"({timeout_s:g} s each)"
                        )
                        pending.discard(s)
        return results

    def request_message(
        self, sysid: int, msgid: int, msgtype: str, *, timeout_s: float = 1.0, component: int = 1
    ) -> Any:
        """MAV_CMD_REQUEST_MESSAGE ``msgid``; the message (type name ``msgtype``) or None."""
        v = self._require_vehicle(sysid)
        with self.subscribe([msgtype, "COMMAND_ACK"], [sysid]) as q:
            for attempt in range(2):
                self._send(
                    v,
                    mavlink.MAVLink_command_long_message(
                        sysid, component, mavlink.MAV_CMD_REQUEST_MESSAGE, attempt, msgid,
                        0, 0, 0, 0, 0, 0,
                    ),
                )  # fmt: skip
                end = time.monotonic() + timeout_s / 2
                while (left := end - time.monotonic()) > 0:
                    try:
                        _, m = q.get(timeout=left)
                    except queue.Empty:
                        break
                    if m.get_type() == msgtype:
                        return m
                    if m.command == mavlink.MAV_CMD_REQUEST_MESSAGE and m.result not in (0, 5):
                        return None
        return None
