"""Mission storage, item validation and the MAVLink mission transfer protocol (vehicle side).

Owns `MissionItem` (one stored item, always in the INT encoding: x/y = degrees * 1e7),
`validate_item` (what PX4 would refuse: unsupported commands or frames, NaN/inf or
out-of-range coordinates, waypoints too far from home) and `MissionServer`, the
vehicle side of the protocol for the three mission types (mission, fence, rally):

    upload:   MISSION_COUNT -> MISSION_REQUEST_INT(0) -> MISSION_ITEM_INT(0) -> ... -> MISSION_ACK
    download: MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT(i) -> MISSION_ITEM_INT(i) ...
    MISSION_CLEAR_ALL -> MISSION_ACK;  MISSION_SET_CURRENT -> MISSION_CURRENT

Legacy float MISSION_ITEM / MISSION_REQUEST are accepted and answered in kind. Requests
are re-sent when an item does not come (0.25 s, five times, then the upload is cancelled).
Executing the mission is the autopilot's job (`autopilot.py`); only fence and rally
items are stored without being enforced. Must not: step the vehicle or open sockets.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import common as mavlink

from firmware_sim.sitl.geodesy import Home

__all__ = ["MissionItem", "MissionServer", "validate_item", "NAV_COMMANDS", "GLOBAL_FRAMES", "MAX_ITEMS"]

MAX_ITEMS = 1000
# NAV commands the autopilot flies.
NAV_COMMANDS = {
    mavlink.MAV_CMD_NAV_WAYPOINT,
    mavlink.MAV_CMD_NAV_LOITER_UNLIM,
    mavlink.MAV_CMD_NAV_LOITER_TIME,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_NAV_TAKEOFF,
}
# DO / CONDITION / camera / gimbal items: accepted and passed over instantly (no payloads
# are simulated), except DO_CHANGE_SPEED and DO_JUMP, which the autopilot executes.
PASS_COMMANDS = {
    mavlink.MAV_CMD_DO_CHANGE_SPEED, mavlink.MAV_CMD_DO_JUMP, mavlink.MAV_CMD_DO_SET_HOME,
    mavlink.MAV_CMD_DO_LAND_START, mavlink.MAV_CMD_DO_SET_ROI, mavlink.MAV_CMD_DO_SET_ROI_LOCATION,
    mavlink.MAV_CMD_DO_SET_ROI_NONE, mavlink.MAV_CMD_DO_MOUNT_CONFIGURE, mavlink.MAV_CMD_DO_MOUNT_CONTROL,
    mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
    mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST, mavlink.MAV_CMD_DO_DIGICAM_CONTROL, mavlink.MAV_CMD_IMAGE_START_CAPTURE,
    mavlink.MAV_CMD_IMAGE_STOP_CAPTURE, mavlink.MAV_CMD_VIDEO_START_CAPTURE, mavlink.MAV_CMD_VIDEO_STOP_CAPTURE,
    mavlink.MAV_CMD_SET_CAMERA_MODE, mavlink.MAV_CMD_DO_SET_SERVO, mavlink.MAV_CMD_DO_SET_RELAY,
    mavlink.MAV_CMD_CONDITION_DELAY, mavlink.MAV_CMD_DO_VTOL_TRANSITION, mavlink.MAV_CMD_NAV_DELAY,
}
GLOBAL_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
}
_RELATIVE_FRAMES = {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
_POSITIONLESS_OK = {mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_LOITER_UNLIM,
                    mavlink.MAV_CMD_NAV_LOITER_TIME}
_RETRY_S = 0.25
_RETRIES = 5


@dataclass(frozen=True)
class MissionItem:
    """One mission item in the MISSION_ITEM_INT encoding (x, y: degrees * 1e7; z: metres,
    AMSL or relative to home according to `frame`)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = 0

    @classmethod
    def from_message(cls, msg) -> MissionItem:
        """From MISSION_ITEM_INT, or legacy MISSION_ITEM (float degrees, converted)."""
        if msg.get_type() == "MISSION_ITEM":
            x = msg.x * 1e7 if math.isfinite(msg.x) else 0.0
            y = msg.y * 1e7 if math.isfinite(msg.y) else 0.0
            x, y = int(round(max(-2**31, min(2**31 - 1, x)))), int(round(max(-2**31, min(2**31 - 1, y))))
        else:
            x, y = int(msg.x), int(msg.y)
        return cls(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current), int(msg.autocontinue),
                   float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4),
                   x, y, float(msg.z), int(getattr(msg, "mission_type", 0)))

    @property
    def latitude_deg(self) -> float:
        return self.x * 1e-7

    @property
    def longitude_deg(self) -> float:
        return self.y * 1e-7

    @property
    def has_position(self) -> bool:
        return not (self.x == 0 and self.y == 0)

    def local_target(self, home: Home) -> tuple[float, float, float]:
        """Local NED position [m] of a NAV item (x=y=0 gives NaN north/east: 'here')."""
        if self.frame in _RELATIVE_FRAMES:
            down = -self.z
        else:
            down = home.altitude_m - self.z
        if not self.has_position:
            return (math.nan, math.nan, down)
        n, e, _ = home.to_local(self.latitude_deg, self.longitude_deg, home.altitude_m)
        return (n, e, down)

    def to_int_message(self, target_system: int, target_component: int):
        return mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current, self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z, self.mission_type)

    def to_float_message(self, target_system: int, target_component: int):
        return mavlink.MAVLink_mission_item_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current, self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, self.x * 1e-7, self.y * 1e-7, self.z,
            self.mission_type)


def _finite_or_nan(value: float) -> bool:
    return math.isnan(value) or math.isfinite(value)


def validate_item(item: MissionItem, home: Home, max_distance_m: float) -> int:
    """MAV_MISSION_RESULT for one item of the mission (type 0): ACCEPTED or the reason.

    NaN params mean "default" in MAVLink and are allowed; inf never is.
    """
    params = (item.param1, item.param2, item.param3, item.param4)
    for i, value in enumerate(params):
        if not _finite_or_nan(value):
            return mavlink.MAV_MISSION_INVALID_PARAM1 + i
    if item.command in NAV_COMMANDS:
        if item.command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return mavlink.MAV_MISSION_ACCEPTED
        if item.frame not in GLOBAL_FRAMES:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        if not (-900_000_000 <= item.x <= 900_000_000):
            return mavlink.MAV_MISSION_INVALID_PARAM5_X
        if not (-1_800_000_000 <= item.y <= 1_800_000_000):
            return mavlink.MAV_MISSION_INVALID_PARAM6_Y
        if not (math.isfinite(item.z) and -1000.0 <= item.z <= 10000.0):
            return mavlink.MAV_MISSION_INVALID_PARAM7
        if not item.has_position and item.command not in _POSITIONLESS_OK:
            return mavlink.MAV_MISSION_INVALID_PARAM5_X
        if item.has_position and max_distance_m > 0:
            n, e, _ = item.local_target(home)
            if math.hypot(n, e) > max_distance_m:
                return mavlink.MAV_MISSION_INVALID_PARAM5_X
        if item.command == mavlink.MAV_CMD_NAV_WAYPOINT:
            if not (math.isnan(item.param1) or item.param1 >= 0):
                return mavlink.MAV_MISSION_INVALID_PARAM1
            if not (math.isnan(item.param2) or item.param2 >= 0):
                return mavlink.MAV_MISSION_INVALID_PARAM2
        if item.command == mavlink.MAV_CMD_NAV_LOITER_TIME and not (math.isfinite(item.param1) and item.param1 >= 0):
            return mavlink.MAV_MISSION_INVALID_PARAM1
        return mavlink.MAV_MISSION_ACCEPTED
    if item.command in PASS_COMMANDS:
        if item.command == mavlink.MAV_CMD_DO_CHANGE_SPEED and not (
                math.isnan(item.param2) or -2.0 <= item.param2 <= 20.0):
            return mavlink.MAV_MISSION_INVALID_PARAM2
        if item.command == mavlink.MAV_CMD_DO_JUMP and not (
                math.isfinite(item.param1) and item.param1 >= 0 and math.isfinite(item.param2)):
            return mavlink.MAV_MISSION_INVALID_PARAM1
        return mavlink.MAV_MISSION_ACCEPTED
    return mavlink.MAV_MISSION_UNSUPPORTED


class MissionServer:
    """Vehicle side of the mission protocol, for mission types 0 (mission), 1 (fence), 2 (rally).

    `reply(msg, peer)` sends a pymavlink message to the peer that started the exchange;
    `on_commit(mission_type, items)` is called when an upload completes (or a clear).
    `home` and `max_distance` (a callable returning MIS_DIST_WPS) are used for validation.
    Counters: uploads, downloads, rejected_items.
    """

    def __init__(self, system_id: int, component_id: int, home: Home,
                 reply: Callable, on_commit: Callable, max_distance: Callable[[], float],
                 clock: Callable[[], float] = time.monotonic):
        self.system_id, self.component_id = system_id, component_id
        self.home = home
        self.plans: dict[int, list[MissionItem]] = {0: [], 1: [], 2: []}
        self._reply, self._on_commit, self._max_distance, self._clock = reply, on_commit, max_distance, clock
        self._upload: dict | None = None
        self.counters = {"uploads": 0, "downloads": 0, "rejected_items": 0, "upload_timeouts": 0}

    # ------------------------------------------------------------------ helpers
    def _ack(self, peer, src, mission_type: int, result: int) -> None:
        self._reply(mavlink.MAVLink_mission_ack_message(src[0], src[1], result, mission_type), peer)

    def _request(self, up: dict) -> None:
        cls = (mavlink.MAVLink_mission_request_int_message if up["int"] else mavlink.MAVLink_mission_request_message)
        self._reply(cls(up["src"][0], up["src"][1], up["expected"], up["type"]), up["peer"])
        up["deadline"] = self._clock() + _RETRY_S

    # ------------------------------------------------------------------ handlers
    def handle(self, msg, peer) -> bool:
        """Process a mission-protocol message; True if it was one."""
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        mission_type = int(getattr(msg, "mission_type", 0))
        if kind == "MISSION_COUNT":
            if mission_type not in self.plans:
                self._ack(peer, src, mission_type, mavlink.MAV_MISSION_UNSUPPORTED)
            elif msg.count > MAX_ITEMS:
                self._ack(peer, src, mission_type, mavlink.MAV_MISSION_NO_SPACE)
            elif msg.count == 0:
                self._commit(mission_type, [])
                self._ack(peer, src, mission_type, mavlink.MAV_MISSION_ACCEPTED)
            else:
                self._upload = {"type": mission_type, "count": int(msg.count), "expected": 0, "items": [],
                                "peer": peer, "src": src, "retries": 0, "int": True, "deadline": 0.0}
                self._request(self._upload)
            return True
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            up = self._upload
            if up is None or mission_type != up["type"]:
                self._ack(peer, src, mission_type, mavlink.MAV_MISSION_ERROR)
                return True
            up["int"] = kind == "MISSION_ITEM_INT"
            if msg.seq != up["expected"]:
                self._request(up)  # duplicate or skipped: ask again for the one we need
                return True
            item = replace(MissionItem.from_message(msg), seq=up["expected"])
            result = (validate_item(item, self.home, self._max_distance()) if mission_type == 0
                      else mavlink.MAV_MISSION_ACCEPTED)
            if result != mavlink.MAV_MISSION_ACCEPTED:
                self.counters["rejected_items"] += 1
                self._upload = None
                self._ack(peer, src, mission_type, result)
                return True
            up["items"].append(item)
            up["expected"] += 1
            up["retries"] = 0
            if up["expected"] == up["count"]:
                self._upload = None
                self._commit(mission_type, up["items"])
                self.counters["uploads"] += 1
                self._ack(peer, src, mission_type, mavlink.MAV_MISSION_ACCEPTED)
            else:
                self._request(up)
            return True
        if kind == "MISSION_REQUEST_LIST":
            count = len(self.plans.get(mission_type, []))
            self._reply(mavlink.MAVLink_mission_count_message(src[0], src[1], count, mission_type), peer)
            self.counters["downloads"] += 1
            return True
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            plan = self.plans.get(mission_type)
            if plan is None or not (0 <= msg.seq < len(plan)):
                self._ack(peer, src, mission_type, mavlink.MAV_MISSION_INVALID_SEQUENCE)
                return True
            item = plan[msg.seq]
            out = (item.to_int_message(*src) if kind == "MISSION_REQUEST_INT" else item.to_float_message(*src))
            self._reply(out, peer)
            return True
        if kind == "MISSION_CLEAR_ALL":
            types = list(self.plans) if mission_type == mavlink.MAV_MISSION_TYPE_ALL else [mission_type]
            if any(t not in self.plans for t in types):
                self._ack(peer, src, mission_type, mavlink.MAV_MISSION_UNSUPPORTED)
                return True
            for t in types:
                self._commit(t, [])
            self._ack(peer, src, mission_type, mavlink.MAV_MISSION_ACCEPTED)
            return True
        if kind == "MISSION_ACK":
            return True  # end of a download (or a client's complaint): nothing to do
        return False

    def _commit(self, mission_type: int, items: list[MissionItem]) -> None:
        self.plans[mission_type] = list(items)
        self._on_commit(mission_type, self.plans[mission_type])

    def poll(self) -> None:
        """Re-send an unanswered item request; cancel the upload after five tries."""
        up = self._upload
        if up is None or self._clock() < up["deadline"]:
            return
        up["retries"] += 1
        if up["retries"] > _RETRIES:
            self._upload = None
            self.counters["upload_timeouts"] += 1
            self._ack(up["peer"], up["src"], up["type"], mavlink.MAV_MISSION_OPERATION_CANCELLED)
            return
        self._request(up)
