"""The core of a ground station: links, the reader and ticker threads, vehicles, routing.

One :class:`StationCore` listens on one or more links (:func:`gcs.links.transport.open_link`)
and tracks every vehicle it hears, keyed by MAVLink system id.  A single reader thread parses
every link with pymavlink's MAVLink 2 codec (:mod:`gcs.links.mav.dialect`); a ticker thread sends
the station's HEARTBEAT (1 Hz) and TIMESYNC probes (1 Hz, for latency).

Replies go back to the address each vehicle was last heard from, so many vehicles can share one
``udpin`` socket (PX4 SITL addressing: vehicle k sends to 14540+k-1 and to 14550).  A source
address gets a parser of its own once a valid frame came from it (at most
:data:`MAX_SENDERS`, forgotten after :data:`SENDER_TIMEOUT_S` of silence); everything else is
parsed by one shared parser, so datagrams from spoofed source ports cost no memory.  Signing: per
vehicle keys (:mod:`gcs.links.signing`); for a vehicle with a key every message to it is signed
and every message from it must carry a valid signature — unsigned or badly signed messages are
dropped and counted.

The services (:mod:`~gcs.links.mav.commands`, :mod:`~gcs.links.mav.param_client`,
:mod:`~gcs.links.mav.missions`, :mod:`~gcs.links.mav.keys`) are classes over this core that
:class:`gcs.links.ground.GroundStation` composes.  Times are ``time.monotonic()`` seconds.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import selectors
import threading
import time
from collections import deque
from collections.abc import Iterable, Iterator, Sequence
from typing import Any

from gcs.errors import LinkError, UsageError
from gcs.links import signing as sg
from gcs.links.mav import timesync
from gcs.links.mav.dialect import mavlink
from gcs.links.mav.params import Param, ParamEncoding
from gcs.links.mav.peers import PeerTable
from gcs.links.mav.telemetry import StreamStats, VehicleState, refresh_detections, update_state
from gcs.links.mav.timesync import TimesyncProbe
from gcs.links.transport import PacketLink, open_link

log = logging.getLogger(__name__)

GCS_SYSID = 255
GCS_COMPID = mavlink.MAV_COMP_ID_MISSIONPLANNER  # 190
DEFAULT_URL = "udpin:0.0.0.0:14550"
MAX_SENDERS = 1024
"""Source addresses with a parser of their own (module docstring)."""
SENDER_TIMEOUT_S = 30.0


def _new_parser() -> Any:
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    return p


class _Vehicle:
    """Internal per-vehicle record: state, routing, packer/checker, caches."""

    def __init__(self, sysid: int, key: bytes | None, src: tuple[int, int]):
        self.sysid = sysid
        self.state = VehicleState(sysid=sysid, signed=key is not None)
        self.link: PacketLink | None = None
        self.addr: Any = None
        self.key = key
        self.packer = sg.make_packer(mavlink, src[0], src[1], key, link_id=sysid & 0xFF)
        self.checker = sg.make_packer(mavlink, src[0], src[1], key) if key else None
        self.lock = threading.Lock()
        self.streams: dict[int, StreamStats] = {}
        self.routes: dict[int, tuple[PacketLink, Any]] = {}
        self.detections: deque[tuple[float, int, float]] = deque()
        self.params: dict[tuple[int, str], Param] = {}
        self.param_encoding: dict[int, ParamEncoding] = {}
        self.capabilities: dict[int, int | None] = {}
        self.timesync = TimesyncProbe()


class _Sub:
    def __init__(self, sysids: set[int] | None, types: set[str]):
        self.sysids = sysids
        self.types = types
        self.q: queue.Queue[Any] = queue.Queue()


class StationCore:
    """Links, vehicles and routing of a ground station (its services build on this).

    Args:
        urls: connection strings (see :func:`gcs.links.transport.parse_mavlink_url`).
        keys: signing keys per sysid (a :class:`KeyStore`, a dict, or None for no signing).
        accept_unsigned: sysids whose unsigned traffic is accepted although a key exists
            (used while installing that key).
        param_encoding: force the integer-parameter encoding for every vehicle; None =
            per vehicle from AUTOPILOT_VERSION capabilities, else the values seen, else the
            heartbeat's autopilot (PX4 → bytewise, others → cast).
        heartbeat_hz: the station's HEARTBEAT and TIMESYNC rate [Hz].
    """

    def __init__(
        self,
        urls: Sequence[str] = (DEFAULT_URL,),
        *,
        keys: sg.KeyStore | dict[int, bytes] | None = None,
        accept_unsigned: Iterable[int] = (),
        param_encoding: ParamEncoding | None = None,
        source_system: int = GCS_SYSID,
        source_component: int = GCS_COMPID,
        heartbeat_hz: float = 1.0,
        timesync: bool = True,
    ):
        if not urls:
            raise UsageError("no connection URL given")
        self.urls = list(urls)
        self.src = (source_system, source_component)
        if isinstance(keys, sg.KeyStore):
            self._keys: dict[int, bytes] = keys.all()
        else:
            self._keys = dict(keys or {})
        self._accept_unsigned = set(accept_unsigned)
        self.param_encoding = param_encoding
        self.heartbeat_hz = heartbeat_hz
        self.timesync = timesync
        self._links: list[PacketLink] = []
        # a parser per sender that sent a valid frame (bounded, expiring); any other datagram
        # (garbage, spoofed source ports) goes through one shared parser: no state per address
        self._senders = PeerTable(_new_parser, timeout_s=SENDER_TIMEOUT_S, max_peers=MAX_SENDERS)
        self._vehicles: dict[int, _Vehicle] = {}
        self._subs: list[_Sub] = []
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._heard = threading.Condition(self._lock)
        self._link_packer = sg.make_packer(mavlink, *self.src)
        self._tx_seq: dict[tuple[int, Any], int] = {}
        self._tx_lock = threading.Lock()
        self.bad_data = 0

    # ---- lifecycle -------------------------------------------------------------------------

    def start(self) -> StationCore:
        try:
            for u in self.urls:
                self._links.append(open_link(u))
        except Exception:
            self.close()
            raise
        self._sel = selectors.DefaultSelector()
        for i, link in enumerate(self._links):
            self._sel.register(link.fileno(), selectors.EVENT_READ, i)
        for name, target in (("gcs-rx", self._rx_loop), ("gcs-tick", self._tick_loop)):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=1.0)
        self._threads.clear()
        for link in self._links:
            link.close()
        self._links.clear()

    def __enter__(self) -> StationCore:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- receive ---------------------------------------------------------------------------

    def _rx_loop(self) -> None:
        while not self._stop.is_set():
            try:
                events = self._sel.select(timeout=0.1)
            except (OSError, ValueError):
                return
            for key, _ in events:
                idx = key.data
                link = self._links[idx] if idx < len(self._links) else None
                if link is None:
                    continue
                for data, addr in link.recv():
                    parser = self._senders.parser_for((idx, addr))
                    try:
                        msgs = parser.parse_buffer(data) or []
                    except Exception:  # a codec error must not kill the reader
                        self.bad_data += 1
                        self._senders.replace_parser((idx, addr))
                        continue
                    valid = any(m.get_type() != "BAD_DATA" for m in msgs)
                    self._senders.parsed((idx, addr), parser, valid, time.monotonic())
                    for m in msgs:
                        try:
                            self._handle(m, link, addr)
                        except Exception:
                            log.exception("handling %s", m)

    def _handle(self, msg: Any, link: PacketLink, addr: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.bad_data += 1
            return
        sysid = msg.get_srcSystem()
        if sysid == self.src[0] or sysid == 0:
            return
        now = time.monotonic()
        with self._lock:
            v = self._vehicles.get(sysid)
            if v is None:
                v = _Vehicle(sysid, self._keys.get(sysid), self.src)
                self._vehicles[sysid] = v
        if v.key is not None and sysid not in self._accept_unsigned:
            with v.lock:
                ok = v.checker is not None and sg.check_signed(v.checker, msg)
            if not ok:
                v.state.rejected_unsigned += 1
                return
        st = v.state
        comp = msg.get_srcComponent()
        stats = v.streams.setdefault(comp, StreamStats())
        stats.update(msg.get_seq())
        tot_r = sum(s.received for s in v.streams.values())
        tot_l = sum(s.lost for s in v.streams.values())
        st.link_loss_pct = 100.0 * tot_l / (tot_r + tot_l) if tot_r + tot_l else 0.0
        v.link, v.addr = link, addr
        v.routes[comp] = (link, addr)
        st.link = link.url
        st.address = f"{addr[0]}:{addr[1]}" if isinstance(addr, tuple) else "stream"
        st.messages += 1
        if st.first_heard is None:
            st.first_heard = now
        st.last_heard = now
        self._update_state(v, msg, mtype, comp, now)
        with self._lock:
            subs = [
                s
                for s in self._subs
                if mtype in s.types and (s.sysids is None or sysid in s.sysids)
            ]
            if st.messages == 1 or mtype == "HEARTBEAT":
                self._heard.notify_all()
        for s in subs:
            s.q.put((now, msg))

    def _update_state(self, v: _Vehicle, msg: Any, mtype: str, comp: int, now: float) -> None:
        st = v.state
        update_state(st, msg, mtype, comp)
        if mtype == "HEARTBEAT":
            if st.last_heartbeat is None and self.timesync:
                self._send(v, v.timesync.request())
            st.last_heartbeat = now
        elif mtype == "LANDING_TARGET":
            v.detections.append((now, int(msg.target_num), float(msg.distance)))
            refresh_detections(st, v.detections, now)
        elif mtype == "TIMESYNC":
            reply = timesync.answer(msg, time.monotonic_ns())
            if reply is not None:  # a request from the vehicle
                self._send(v, reply)
            else:
                rtt = v.timesync.round_trip_s(msg, now)
                if rtt is not None:
                    st.latency_s = rtt
        elif mtype == "AUTOPILOT_VERSION":
            v.capabilities[comp] = int(msg.capabilities)

    # ---- send ------------------------------------------------------------------------------

    def _send(self, v: _Vehicle, msg: Any) -> None:
        """Pack (and sign) ``msg`` for ``v``; route it by its target component.

        A vehicle's components may sit behind different addresses (autopilot and onboard
        computer each send from their own socket): a message for component c goes to where
        c was last heard (else the autopilot, else the last address heard); messages for
        component 0 or without a target go to every address of the vehicle.
        """
        if v.link is None:
            raise LinkError(f"vehicle {v.sysid}: no link (never heard)")
        tc = getattr(msg, "target_component", 0)
        if tc and tc in v.routes:
            dests = [v.routes[tc]]
        elif tc:
            dests = [v.routes.get(1, (v.link, v.addr))]
        else:
            dests = list({(id(lk), a): (lk, a) for lk, a in v.routes.values()}.values())
            dests = dests or [(v.link, v.addr)]
        with v.lock:
            for link, addr in dests:
                link.send(self._encode(v.packer, msg, link, addr), addr)

    def _encode(self, packer: Any, msg: Any, link: PacketLink, addr: Any) -> bytes:
        """``msg`` packed (and signed) by ``packer`` with the next sequence number of the
        destination ``(link, addr)``: each destination's frames are numbered on their own (as
        a MAVLink channel's), so a component sent only what is addressed to it — the onboard
        computer behind its own socket — sees a gap only where a frame was lost."""
        key = (id(link), addr)
        with self._tx_lock:
            seq = self._tx_seq.get(key, 0)
            packer.seq = seq
            buf = bytes(msg.pack(packer))
            self._tx_seq[key] = (seq + 1) % 256
        return buf

    def send(self, sysid: int, msg: Any) -> None:
        """Send one pymavlink message object to a vehicle (signed if it has a key)."""
        self._send(self._require_vehicle(sysid), msg)

    def _heartbeat_msg(self) -> Any:
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
        )

    def _tick_loop(self) -> None:
        period = 1.0 / self.heartbeat_hz if self.heartbeat_hz > 0 else 1.0
        while not self._stop.is_set():
            # links with a fixed destination (udpout, tcp, serial) get a heartbeat so that the
            # vehicle learns our address ("answers whoever writes to it")
            with self._lock:
                vehicles = list(self._vehicles.values())
            for link in list(self._links):
                if link.default_dest is not None:
                    hb = self._heartbeat_msg()
                    link.send(self._encode(self._link_packer, hb, link, link.default_dest))
            for v in vehicles:
                if v.link is None:
                    continue
                try:
                    self._send(v, self._heartbeat_msg())
                    if self.timesync:
                        self._send(v, v.timesync.request())
                    refresh_detections(v.state, v.detections, time.monotonic())
                except Exception:
                    log.debug("tick send to %d failed", v.sysid, exc_info=True)
            self._stop.wait(period)

    # ---- discovery -------------------------------------------------------------------------

    @contextlib.contextmanager
    def subscribe(self, types: Iterable[str], sysids: Iterable[int] | None = None) -> Iterator[Any]:
        """Queue of ``(time, msg)`` for the given message types (and sysids) while open."""
        s = _Sub(None if sysids is None else set(sysids), set(types))
        with self._lock:
            self._subs.append(s)
        try:
            yield s.q
        finally:
            with self._lock:
                self._subs.remove(s)

    def vehicles(self, include_silent: bool = False) -> dict[int, VehicleState]:
        """Snapshot of every vehicle heard — any valid message — (sorted by sysid)."""
        with self._lock:
            return {
                k: v.state
                for k, v in sorted(self._vehicles.items())
                if include_silent or v.state.last_heard is not None
            }

    def rejected(self) -> dict[int, int]:
        """sysid → messages dropped because they were unsigned or badly signed."""
        with self._lock:
            return {
                k: v.state.rejected_unsigned
                for k, v in self._vehicles.items()
                if v.state.rejected_unsigned
            }

    def wait_for(
        self, sysids: Iterable[int] | None = None, timeout_s: float = 3.0, count: int | None = None
    ) -> dict[int, VehicleState]:
        """Wait until every sysid in ``sysids`` (or ``count`` vehicles) was heard.

        Any valid message counts (telemetry usually arrives before the 1 Hz heartbeat); the
        mode and armed state are known once a heartbeat came.

        With neither given, wait the whole ``timeout_s`` and return whatever answered.
        Never raises; check the result.
        """
        want = None if sysids is None else set(sysids)
        deadline = time.monotonic() + timeout_s
        with self._heard:
            while True:
                heard = {k for k, v in self._vehicles.items() if v.state.last_heard is not None}
                if want is not None and want <= heard:
                    break
                if count is not None and len(heard) >= count:
                    break
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._heard.wait(min(left, 0.05))
        return self.vehicles()

    def require(self, sysids: Iterable[int], timeout_s: float = 3.0) -> dict[int, VehicleState]:
        """Like :meth:`wait_for` but raise LinkError naming each vehicle that did not answer."""
        want = sorted(set(sysids))
        got = self.wait_for(want, timeout_s)
        missing = [s for s in want if s not in got]
        if missing:
            raise LinkError(self.missing_message(missing, timeout_s))
        return got

    def missing_message(self, missing: Sequence[int], timeout_s: float) -> str:
        heard = sorted(self.vehicles())
        rej = self.rejected()
        names = ", ".join(str(s) for s in missing)
        msg = f"nothing heard from vehicle {names} within {timeout_s:g} s on {', '.join(self.urls)}"
        msg += f" (heard: {', '.join(map(str, heard))})" if heard else " (heard nothing)"
        bad = [s for s in missing if s in rej]
        if bad:
            msg += (
                f"; dropped {sum(rej[s] for s in bad)} unsigned/badly signed messages from "
                f"{', '.join(map(str, bad))} (install the key: gcs keys install)"
            )
        return msg

    def _require_vehicle(self, sysid: int) -> _Vehicle:
        with self._lock:
            v = self._vehicles.get(sysid)
        if v is None or v.link is None:
            raise LinkError(f"vehicle {sysid}: not heard on {', '.join(self.urls)}")
        return v
