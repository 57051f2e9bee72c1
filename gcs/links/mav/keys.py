"""Signing keys from the ground: SETUP_SIGNING, confirmed by a HEARTBEAT signed with the new
key (MAVLink has no acknowledgement for it).  Keys, packers and checks: :mod:`gcs.links.signing`."""

from __future__ import annotations

import queue
import time

from gcs.errors import LinkError
from gcs.links import signing as sg
from gcs.links.mav.dialect import mavlink
from gcs.links.mav.station import StationCore


class KeyClient(StationCore):
    """:meth:`install_key` of a ground station."""

    def install_key(
        self, sysid: int, key: bytes, *, timeout_s: float = 1.0, retries: int = 3
    ) -> None:
        """Send SETUP_SIGNING with ``key`` to every component of the vehicle and confirm: a
        HEARTBEAT signed with it must follow from each component heard (the autopilot and an
        onboard computer behind its own socket install it alike).

        SETUP_SIGNING has no acknowledgement in MAVLink; the signed heartbeat is the proof.
        From then on the station signs to, and requires signatures from, this vehicle — also
        when only some components confirmed (they now sign); LinkError names the others.
        """
        v = self._require_vehicle(sysid)
        checker = sg.make_packer(mavlink, *self.src, key)
        with v.lock:
            comps = set(v.routes) or {1}
        confirmed: set[int] = set()
        with self.subscribe(["HEARTBEAT"], [sysid]) as q:
            for _ in range(retries + 1):
                self._send(v, sg.setup_signing_message(mavlink, sysid, key))
                end = time.monotonic() + timeout_s
                while not comps <= confirmed and (left := end - time.monotonic()) > 0:
                    try:
                        _, m = q.get(timeout=left)
                    except queue.Empty:
                        break
                    if sg.check_signed(checker, m):
                        confirmed.add(m.get_srcComponent())
                if comps <= confirmed:
                    break
        if confirmed:
            with v.lock:
                v.key = key
                v.packer = sg.make_packer(mavlink, *self.src, key, link_id=sysid)
                v.checker = checker
                v.state.signed = True
            self._keys[sysid] = key
            self._accept_unsigned.discard(sysid)
        missing = sorted(comps - confirmed)
        if not missing:
            return
        which = "" if not confirmed else f" from component {', '.join(map(str, missing))}"
        raise LinkError(
            f"vehicle {sysid}: no heartbeat signed with the new key{which} after {retries + 1} "
            "SETUP_SIGNING messages (does it support signing?)"
        )
