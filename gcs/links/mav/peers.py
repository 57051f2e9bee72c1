"""The telemetry peers of a vehicle: alive, bounded, and not made by spoofed datagrams.

A vehicle that "answers whoever writes to it" streams its telemetry to every peer; a peer that
costs nothing to create (one datagram from a new source port) would let anyone stall it.  So a
:class:`PeerTable` admits an address only when a valid MAVLink frame came from it (garbage and
frames refused by signing do not count), keeps it while it is heard within ``timeout_s``
(GCSs send HEARTBEAT at 1 Hz), and holds at most ``max_peers``: when full, a new address waits
until a peer expires (the peers that are there keep their stream; an address the vehicle was
configured with is not a peer and is never dropped).  Datagrams from addresses that are not
peers are parsed by one shared parser (:meth:`PeerTable.parser_for`), so they cost no memory
per address.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from typing import Any

DEFAULT_TIMEOUT_S = 5.0
DEFAULT_MAX_PEERS = 8


class PeerTable:
    """Live telemetry peers (module docstring).  ``new_parser()`` builds a MAVLink parser;
    times are seconds of one clock (the caller's)."""

    def __init__(
        self,
        new_parser: Callable[[], Any],
        *,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        max_peers: int = DEFAULT_MAX_PEERS,
    ) -> None:
        self.new_parser = new_parser
        self.timeout_s = timeout_s
        self.max_peers = max_peers
        self.last_heard: dict[Hashable, float] = {}
        self._parsers: dict[Hashable, Any] = {}
        self._stranger: Any = None
        self.refused = 0
        """Addresses turned away because the table was full."""
        self.on_expire: Callable[[Hashable], None] | None = None

    def __contains__(self, addr: Hashable) -> bool:
        return addr in self.last_heard

    def __len__(self) -> int:
        return len(self.last_heard)

    def addresses(self) -> list[Hashable]:
        return list(self.last_heard)

    def parser_for(self, addr: Hashable) -> Any:
        """The parser for a datagram from ``addr``: the peer's own, or the shared one."""
        p = self._parsers.get(addr)
        if p is not None:
            return p
        if self._stranger is None:
            self._stranger = self.new_parser()
        return self._stranger

    def parsed(self, addr: Hashable, parser: Any, valid: bool, now: float) -> None:
        """After ``parser`` (from :meth:`parser_for`) parsed a datagram from ``addr``:
        ``valid`` when it held an accepted frame.  Admits or refreshes the peer."""
        stranger = parser is self._stranger
        if valid and addr in self.last_heard:
            self.last_heard[addr] = now
        elif valid and (len(self.last_heard) < self.max_peers or self.expire(now)):
            self.last_heard[addr] = now
            self._parsers[addr] = parser  # a stranger's parser becomes the new peer's own
            if stranger:
                self._stranger = None
            return
        elif valid:
            self.refused += 1
        if stranger and parser.buf_len():  # a stranger's partial frame must not prefix another's
            self._stranger = None

    def replace_parser(self, addr: Hashable) -> None:
        """Drop ``addr``'s parser state (after a codec error)."""
        if addr in self._parsers:
            self._parsers[addr] = self.new_parser()
        else:
            self._stranger = None

    def expire(self, now: float) -> list[Hashable]:
        """Drop peers not heard for ``timeout_s``; the addresses dropped."""
        gone = [a for a, t in self.last_heard.items() if now - t > self.timeout_s]
        for a in gone:
            del self.last_heard[a]
            self._parsers.pop(a, None)
            if self.on_expire is not None:
                self.on_expire(a)
        return gone

    def clear(self) -> None:
        self.last_heard.clear()
        self._parsers.clear()
