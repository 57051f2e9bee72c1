"""Missions from the ground (the client side of PX4's mavlink_mission): upload
(MISSION_COUNT / MISSION_REQUEST_INT / MISSION_ITEM_INT / MISSION_ACK), download
(MISSION_REQUEST_LIST), MISSION_CLEAR_ALL — MISSION_REQUEST / MISSION_ITEM accepted from
vehicles that still use the float variants.  The items and file formats are
:mod:`gcs.links.missions`."""

from __future__ import annotations

import queue
from collections.abc import Sequence
from typing import Any

from gcs.errors import LinkError
from gcs.links.mav.dialect import mavlink
from gcs.links.mav.station import StationCore
from gcs.links.missions import MissionItem, from_int_xy


def mission_result(code: int) -> str:
    e = mavlink.enums.get("MAV_MISSION_RESULT", {}).get(code)
    return e.name if e is not None else str(code)


class MissionClient(StationCore):
    """The mission operations of a ground station."""

    def mission_upload(
        self,
        sysid: int,
        items: Sequence[MissionItem],
        *,
        timeout_s: float = 1.0,
        retries: int = 4,
        mission_type: int = 0,
    ) -> None:
        """Upload a mission (MISSION_COUNT → item requests → MISSION_ACK); LinkError on failure."""
        v = self._require_vehicle(sysid)
        n = len(items)
        types = ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"]
        with self.subscribe(types, [sysid]) as q:
            last_sent: Any = mavlink.MAVLink_mission_count_message(sysid, 0, n, mission_type)
            self._send(v, last_sent)
            tries = 0
            highest = -1
            while True:
                try:
                    _, m = q.get(timeout=timeout_s)
                except queue.Empty:
                    tries += 1
                    if tries > retries:
                        step = "MISSION_COUNT" if highest < 0 else f"item {highest}"
                        raise LinkError(
                            f"vehicle {sysid}: mission upload timed out after {step} "
                            f"({tries} attempts, {timeout_s:g} s each)"
                        ) from None
                    self._send(v, last_sent)
                    continue
                mt = m.get_type()
                if getattr(m, "mission_type", 0) != mission_type:
                    continue
                if mt == "MISSION_ACK":
                    if m.type == mavlink.MAV_MISSION_ACCEPTED and (highest == n - 1 or n == 0):
                        return
                    if m.type == mavlink.MAV_MISSION_ACCEPTED:
                        continue  # a stale ack of an earlier transfer
                    raise LinkError(
                        f"vehicle {sysid}: mission refused: {mission_result(m.type)}"
                        + (f" at item {highest}" if highest >= 0 else "")
                    )
                seq = int(m.seq)
                if not 0 <= seq < n:
                    raise LinkError(f"vehicle {sysid}: asked for item {seq} of a {n}-item mission")
                tries = 0
                highest = max(highest, seq)
                it = items[seq]
                if mt == "MISSION_REQUEST_INT":
                    x, y = it.int_xy()
                    last_sent = mavlink.MAVLink_mission_item_int_message(
                        sysid, 0, seq, it.frame, it.command, int(it.current),
                        int(it.autocontinue), it.param1, it.param2, it.param3, it.param4,
                        x, y, it.z, mission_type,
                    )  # fmt: skip
                else:
                    last_sent = mavlink.MAVLink_mission_item_message(
                        sysid, 0, seq, it.frame, it.command, int(it.current),
                        int(it.autocontinue), it.param1, it.param2, it.param3, it.param4,
                        it.x, it.y, it.z, mission_type,
                    )  # fmt: skip
                self._send(v, last_sent)

    def mission_download(
        self, sysid: int, *, timeout_s: float = 1.0, retries: int = 4, mission_type: int = 0
    ) -> list[MissionItem]:
        """Download a mission (MISSION_REQUEST_LIST → MISSION_COUNT → items → MISSION_ACK)."""
        v = self._require_vehicle(sysid)
        with self.subscribe(["MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM"], [sysid]) as q:
            req: Any = mavlink.MAVLink_mission_request_list_message(sysid, 0, mission_type)
            count = None
            items: dict[int, MissionItem] = {}
            tries = 0
            self._send(v, req)
            while count is None or len(items) < count:
                try:
                    _, m = q.get(timeout=timeout_s)
                except queue.Empty:
                    tries += 1
                    if tries > retries:
                        what = "MISSION_COUNT" if count is None else f"item {len(items)}"
                        raise LinkError(
                            f"vehicle {sysid}: mission download timed out waiting for {what} "
                            f"({tries} attempts)"
                        ) from None
                    self._send(v, req)
                    continue
                if getattr(m, "mission_type", 0) != mission_type:
                    continue
                mt = m.get_type()
                if mt == "MISSION_COUNT":
                    if count is None:
                        count = int(m.count)
                        tries = 0
                else:
                    if count is None or m.seq != len(items):
                        continue
                    if mt == "MISSION_ITEM_INT":
                        x, y = from_int_xy(m.frame, m.x, m.y)
                    else:
                        x, y = float(m.x), float(m.y)
                    items[int(m.seq)] = MissionItem(
                        command=int(m.command), frame=int(m.frame), param1=m.param1,
                        param2=m.param2, param3=m.param3, param4=m.param4, x=x, y=y, z=m.z,
                        current=bool(m.current), autocontinue=bool(m.autocontinue),
                    )  # fmt: skip
                    tries = 0
                if count is not None and len(items) < count:
                    req = mavlink.MAVLink_mission_request_int_message(
                        sysid, 0, len(items), mission_type
                    )
                    self._send(v, req)
            self._send(
                v,
                mavlink.MAVLink_mission_ack_message(
                    sysid, 0, mavlink.MAV_MISSION_ACCEPTED, mission_type
                ),
            )
        return [items[i] for i in range(count or 0)]

    def mission_clear(
        self, sysid: int, *, timeout_s: float = 1.0, retries: int = 4, mission_type: int = 0
    ) -> None:
        """MISSION_CLEAR_ALL, retried until MISSION_ACK; LinkError if refused or silent."""
        v = self._require_vehicle(sysid)
        with self.subscribe(["MISSION_ACK"], [sysid]) as q:
            for _ in range(retries + 1):
                self._send(v, mavlink.MAVLink_mission_clear_all_message(sysid, 0, mission_type))
                try:
                    _, m = q.get(timeout=timeout_s)
                except queue.Empty:
                    continue
                if m.type == mavlink.MAV_MISSION_ACCEPTED:
                    return
                raise LinkError(f"vehicle {sysid}: mission clear refused: {mission_result(m.type)}")
        raise LinkError(
            f"vehicle {sysid}: no MISSION_ACK to MISSION_CLEAR_ALL ({retries + 1} tries)"
        )
