"""One MAVLink component's endpoint on a URL: its encoder, a parser, and the link.

:class:`ComponentEndpoint` is what a component that is not a ground station (the onboard
process's component 191) talks through: :meth:`~ComponentEndpoint.send` packs with the
component's one encoder (so sequence numbers are real) and returns the bytes sent (for a .tlog);
:meth:`~ComponentEndpoint.poll` returns the messages received since the last call.  The link is
:func:`gcs.links.transport.open_link` (``udpout:`` sends to its address; ``udpin:`` answers
whoever wrote last); URL ``""`` or ``"none"`` is no link (messages are only encoded).
"""

from __future__ import annotations

import logging
from typing import Any

from pymavlink.dialects.v20 import common

from gcs.errors import LinkError, UsageError
from gcs.links.transport import PacketLink, open_link

log = logging.getLogger(__name__)


class ComponentEndpoint:
    """The MAVLink 2 endpoint of component ``compid`` of system ``sysid`` (module docstring)."""

    def __init__(self, url: str, sysid: int, compid: int) -> None:
        self.url = url
        self.sysid = sysid
        self.compid = compid
        self.mav = common.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._parser = common.MAVLink(None)
        self._parser.robust_parsing = True
        self.link: PacketLink | None = None
        self.peer: Any = None
        """Where replies go on a link without a fixed destination (the last sender)."""
        self.bad_data = 0
        if url and url != "none":
            try:
                self.link = open_link(url)
            except UsageError as e:  # a malformed URL: the link cannot be opened
                raise LinkError(str(e)) from None

    def sign_with(self, signer: Any) -> None:
        """Sign what is sent and check what is received with ``signer``
        (:class:`gcs.links.signing.Signer`; refused frames read as BAD_DATA)."""
        signer.attach(self.mav)
        signer.attach(self._parser)

    def encode(self, msg: Any) -> bytes:
        """Pack ``msg`` with this component's encoder (next sequence number) without sending."""
        buf = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def send(self, msg: Any) -> bytes:
        """Pack and send ``msg``; the bytes sent."""
        buf = self.encode(msg)
        if self.link is not None:
            self.link.send(buf, self.peer)
        return buf

    def poll(self) -> list[Any]:
        """Every message received since the last call (BAD_DATA counted, not returned)."""
        if self.link is None:
            return []
        out = []
        for data, addr in self.link.recv():
            if addr is not None and self.link.default_dest is None:
                self.peer = addr
            try:
                msgs = self._parser.parse_buffer(data) or []
            except Exception:  # pymavlink raises on some malformed input despite robust_parsing
                self.bad_data += 1
                continue
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    self.bad_data += 1
                else:
                    out.append(m)
        return out

    def close(self) -> None:
        if self.link is not None:
            self.link.close()
            self.link = None
