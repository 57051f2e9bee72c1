"""The mission protocol of the simulated autopilot (vehicle side of PX4's mavlink_mission):
MISSION_COUNT → MISSION_REQUEST_INT per item (retried) → MISSION_ACK, downloads, clear, set
current; mission, fence and rally lists."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mv

from gcs.sim_vehicle.autopilot import AUTO_LOITER, AUTO_MISSION, PX4_AUTO, MissionItem
from gcs.sim_vehicle.mav_core import Addr, VehicleCore


@dataclass
class _Upload:
    peer: Addr
    sysid: int
    compid: int
    mission_type: int
    count: int
    items: list[MissionItem | None]
    next_seq: int = 0
    last_t: float = 0.0
    retries: int = 0


class MissionService(VehicleCore):
    """The mission protocol of :class:`gcs.sim_vehicle.mavlink_vehicle.MavlinkVehicle`."""

    def _mission_list(self, mission_type: int) -> list[MissionItem] | None:
        ap = self.ap
        return {
            mv.MAV_MISSION_TYPE_MISSION: ap.mission,
            mv.MAV_MISSION_TYPE_FENCE: ap.fence,
            mv.MAV_MISSION_TYPE_RALLY: ap.rally,
        }.get(mission_type)

    def _set_mission_list(self, mission_type: int, items: list[MissionItem]) -> None:
        ap = self.ap
        if mission_type == mv.MAV_MISSION_TYPE_MISSION:
            ap.mission = items
            ap.mission_current = 0
            if ap.main == PX4_AUTO and ap.sub == AUTO_MISSION:
                ap._enter(PX4_AUTO, AUTO_LOITER)
        elif mission_type == mv.MAV_MISSION_TYPE_FENCE:
            ap.fence = items
        else:
            ap.rally = items

    def _mack(self, m: Any, addr: Addr, result: int, mission_type: int) -> None:
        self.send(
            self.mav.mission_ack_encode(
                m.get_srcSystem(), m.get_srcComponent(), result, mission_type
            ),
            addr,
        )

    def _on_MISSION_COUNT(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        mt = getattr(m, "mission_type", 0)
        if self._mission_list(mt) is None:
            self._mack(m, addr, mv.MAV_MISSION_UNSUPPORTED, mt)
            return
        if m.count > 1000:
            self._mack(m, addr, mv.MAV_MISSION_NO_SPACE, mt)
            return
        if m.count == 0:
            self._set_mission_list(mt, [])
            self._mack(m, addr, mv.MAV_MISSION_ACCEPTED, mt)
            return
        up = _Upload(addr, m.get_srcSystem(), m.get_srcComponent(), mt, m.count, [None] * m.count)
        up.last_t = self.world.t
        self._uploads[(addr, mt)] = up
        self._request_item(up)

    def _request_item(self, up: _Upload) -> None:
        self.send(
            self.mav.mission_request_int_encode(up.sysid, up.compid, up.next_seq, up.mission_type),
            up.peer,
        )

    def _store_item(self, m: Any, addr: Addr, item: MissionItem) -> None:
        up = self._uploads.get((addr, item.mission_type))
        if up is None:
            return
        if item.seq != up.next_seq:
            if item.seq >= up.count:
                self._mack(m, addr, mv.MAV_MISSION_INVALID_SEQUENCE, item.mission_type)
                del self._uploads[(addr, item.mission_type)]
            else:
                self._request_item(up)  # out of order: ask again for the one we need
            return
        up.items[item.seq] = item
        up.next_seq += 1
        up.last_t = self.world.t
        up.retries = 0
        if up.next_seq < up.count:
            self._request_item(up)
            return
        del self._uploads[(addr, item.mission_type)]
        self._set_mission_list(item.mission_type, [x for x in up.items if x is not None])
        self._mack(m, addr, mv.MAV_MISSION_ACCEPTED, item.mission_type)

    def _on_MISSION_ITEM_INT(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        vals = [m.param1, m.param2, m.param3, m.param4, m.z]
        if not all(math.isfinite(v) or math.isnan(v) for v in vals) or not math.isfinite(m.z):
            self._mack(m, addr, mv.MAV_MISSION_INVALID, getattr(m, "mission_type", 0))
            self._uploads.pop((addr, getattr(m, "mission_type", 0)), None)
            return
        item = MissionItem(
            m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2,
            m.param3, m.param4, m.x, m.y, m.z, getattr(m, "mission_type", 0),
        )  # fmt: skip
        self._store_item(m, addr, item)

    def _on_MISSION_ITEM(self, m: Any, addr: Addr) -> None:
        """Legacy float items: converted to the INT form (lat/lon ×1e7, local x/y ×1e4)."""
        if not self._for_me(m):
            return
        if not (math.isfinite(m.x) and math.isfinite(m.y) and math.isfinite(m.z)):
            self._mack(m, addr, mv.MAV_MISSION_INVALID, getattr(m, "mission_type", 0))
            return
        scale = 1e4 if m.frame in (mv.MAV_FRAME_LOCAL_NED, mv.MAV_FRAME_LOCAL_ENU) else 1e7
        item = MissionItem(
            m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2,
            m.param3, m.param4, round(m.x * scale), round(m.y * scale), m.z,
            getattr(m, "mission_type", 0),
        )  # fmt: skip
        self._store_item(m, addr, item)

    def _on_MISSION_REQUEST_LIST(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        mt = getattr(m, "mission_type", 0)
        items = self._mission_list(mt)
        if items is None:
            self._mack(m, addr, mv.MAV_MISSION_UNSUPPORTED, mt)
            return
        self.send(
            self.mav.mission_count_encode(m.get_srcSystem(), m.get_srcComponent(), len(items), mt),
            addr,
        )

    def _on_MISSION_REQUEST_INT(self, m: Any, addr: Addr) -> None:
        self._send_item(m, addr, as_int=True)

    def _on_MISSION_REQUEST(self, m: Any, addr: Addr) -> None:
        """The float variant, answered as PX4 does: MISSION_ITEM (lat/lon in degrees, local
        x/y in metres)."""
        self._send_item(m, addr, as_int=False)

    def _send_item(self, m: Any, addr: Addr, *, as_int: bool) -> None:
        if not self._for_me(m):
            return
        mt = getattr(m, "mission_type", 0)
        items = self._mission_list(mt)
        if items is None or not 0 <= m.seq < len(items):
            self._mack(m, addr, mv.MAV_MISSION_INVALID_SEQUENCE, mt)
            return
        it = items[m.seq]
        current = int(it.seq == self.ap.mission_current)
        if as_int:
            encode, x, y = self.mav.mission_item_int_encode, it.x, it.y
        else:
            scale = 1e4 if it.frame in (mv.MAV_FRAME_LOCAL_NED, mv.MAV_FRAME_LOCAL_ENU) else 1e7
            encode, x, y = self.mav.mission_item_encode, it.x / scale, it.y / scale
        self.send(
            encode(
                m.get_srcSystem(), m.get_srcComponent(), it.seq, it.frame, it.command, current,
                it.autocontinue, it.param1, it.param2, it.param3, it.param4, x, y, it.z, mt,
            ),
            addr,
        )  # fmt: skip

    def _on_MISSION_CLEAR_ALL(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        mt = getattr(m, "mission_type", 0)
        if mt == mv.MAV_MISSION_TYPE_ALL:
            for k in (0, 1, 2):
                self._set_mission_list(k, [])
        elif self._mission_list(mt) is None:
            self._mack(m, addr, mv.MAV_MISSION_UNSUPPORTED, mt)
            return
        else:
            self._set_mission_list(mt, [])
        self._mack(m, addr, mv.MAV_MISSION_ACCEPTED, mt)

    def _on_MISSION_SET_CURRENT(self, m: Any, addr: Addr) -> None:
        if not self._for_me(m):
            return
        if 0 <= m.seq < len(self.ap.mission):
            self.ap.mission_current = m.seq
            self.ap._wp_arrived_t = None
        else:
            self.counters["rx_bad_values"] += 1
        self._send_mission_current()

    def _on_MISSION_ACK(self, m: Any, addr: Addr) -> None:
        pass

    def _send_mission_current(self, addr: Addr | None = None) -> None:
        ap = self.ap
        n = len(ap.mission)
        if n == 0:
            state = mv.MISSION_STATE_NO_MISSION
        elif ap.mission_current >= n:
            state = mv.MISSION_STATE_COMPLETE
        elif ap.main == PX4_AUTO and ap.sub == AUTO_MISSION:
            state = mv.MISSION_STATE_ACTIVE
        else:
            state = (
                mv.MISSION_STATE_PAUSED if ap.mission_current > 0 else mv.MISSION_STATE_NOT_STARTED
            )
        mode = 1 if ap.main == PX4_AUTO and ap.sub == AUTO_MISSION else 2
        self.send(self.mav.mission_current_encode(min(ap.mission_current, max(n - 1, 0)), n,
                                                  state, mode), addr)  # fmt: skip
