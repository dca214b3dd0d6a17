"""The vehicle side of the MAVLink mission protocol (missions and geofences, mission_type 0 / 1).

Upload: MISSION_COUNT -> we request each item with MISSION_REQUEST_INT -> MISSION_ITEM_INT ->
MISSION_ACK. Download: MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT -> item ->
MISSION_ACK. Requests are re-sent after 0.5 s (5 tries), as PX4 does.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mav

from onboard.vehicle.sitl_lite.mav_message import MavMessage

RETRY_S = 0.5
MAX_RETRIES = 5
FENCE_COMMANDS = {
    mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
    mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
    mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
    mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
}


@dataclass
class _Upload:
    mission_type: int
    count: int
    partner: tuple[int, int]
    items: list[MavMessage] = field(default_factory=list)
    last_request_wall: float = 0.0
    retries: int = 0


class MissionTransfer:
    """Stores uploaded item lists per mission_type; `send` puts a message on the link."""

    def __init__(
        self, send: Callable[[MavMessage], None], on_stored: Callable[[int, list[MavMessage]], None]
    ) -> None:
        self._send = send
        self._on_stored = on_stored
        self.stored: dict[int, list[MavMessage]] = {
            mav.MAV_MISSION_TYPE_MISSION: [],
            mav.MAV_MISSION_TYPE_FENCE: [],
        }
        self._upload: _Upload | None = None
        self._last_done: tuple[int, int, tuple[int, int]] | None = None

    def handle(self, msg: MavMessage, wall_now: float) -> None:
        kind = msg.get_type()
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = getattr(msg, "mission_type", 0)
        if kind == "MISSION_COUNT":
            self._start_upload(mtype, msg.count, partner, wall_now)
        elif kind == "MISSION_ITEM_INT":
            self._item(msg, wall_now)
        elif kind == "MISSION_REQUEST_LIST":
            items = self.stored.get(mtype, [])
            self._send(mav.MAVLink_mission_count_message(partner[0], partner[1], len(items), mtype))
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            items = self.stored.get(mtype, [])
            if 0 <= msg.seq < len(items):
                item = items[msg.seq]
                item.target_system, item.target_component = partner
                self._send(item)
        elif kind == "MISSION_CLEAR_ALL":
            for t in self.stored if mtype == mav.MAV_MISSION_TYPE_ALL else [mtype]:
                self.stored[t] = []
                self._on_stored(t, [])
            self._ack(partner, mav.MAV_MISSION_ACCEPTED, mtype)

    def tick(self, wall_now: float) -> None:
        up = self._upload
        if up is None or wall_now - up.last_request_wall < RETRY_S:
            return
        if up.retries >= MAX_RETRIES:
            self._upload = None
            self._ack(up.partner, mav.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)
            return
        up.retries += 1
        self._request(up, wall_now)

    def _start_upload(self, mtype: int, count: int, partner: tuple[int, int], wall_now: float) -> None:
        if mtype not in self.stored:
            self._ack(partner, mav.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if count == 0:
            self.stored[mtype] = []
            self._on_stored(mtype, [])
            self._ack(partner, mav.MAV_MISSION_ACCEPTED, mtype)
            return
        self._upload = _Upload(mtype, count, partner)
        self._request(self._upload, wall_now)

    def _request(self, up: _Upload, wall_now: float) -> None:
        up.last_request_wall = wall_now
        seq = len(up.items)
        self._send(
            mav.MAVLink_mission_request_int_message(up.partner[0], up.partner[1], seq, up.mission_type)
        )

    def _item(self, msg: MavMessage, wall_now: float) -> None:
        up = self._upload
        if up is None:
            done = self._last_done
            if done and done[0] == msg.mission_type and msg.seq == done[1] - 1:
                self._ack(done[2], mav.MAV_MISSION_ACCEPTED, done[0])  # our ACK was lost: say it again
            return
        if msg.mission_type != up.mission_type:
            return
        if msg.seq != len(up.items):
            self._request(up, wall_now)  # duplicate or out of order: ask again for the one we need
            return
        if up.mission_type == mav.MAV_MISSION_TYPE_FENCE and msg.command not in FENCE_COMMANDS:
            self._upload = None
            self._ack(up.partner, mav.MAV_MISSION_UNSUPPORTED, up.mission_type)
            return
        up.items.append(msg)
        up.retries = 0
        if len(up.items) < up.count:
            self._request(up, wall_now)
            return
        self._upload = None
        self._last_done = (up.mission_type, up.count, up.partner)
        self.stored[up.mission_type] = up.items
        self._on_stored(up.mission_type, up.items)
        self._ack(up.partner, mav.MAV_MISSION_ACCEPTED, up.mission_type)

    def _ack(self, partner: tuple[int, int], result: int, mtype: int) -> None:
        self._send(mav.MAVLink_mission_ack_message(partner[0], partner[1], result, mtype))


def fence_polygons(items: list[MavMessage]) -> list[list[tuple[float, float]]]:
    """Inclusion polygons (lat, lon vertices) from uploaded fence items, in upload order."""
    polygons: list[list[tuple[float, float]]] = []
    remaining = 0
    for item in items:
        if item.command != mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION:
            remaining = 0
            continue
        if remaining == 0:
            polygons.append([])
            remaining = int(item.param1)
        polygons[-1].append((item.x / 1e7, item.y / 1e7))
        remaining -= 1
    return polygons
