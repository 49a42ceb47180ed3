"""Missions of one simulated vehicle as ArduCopter 4.7 keeps and flies them.

The mission protocol (upload, download, clear, set current), guided "goto" targets given by
latitude and longitude (MISSION_ITEM(_INT) with current = 2, and the vehicle's
MAV_CMD_DO_REPOSITION), and AUTO, which flies the stored items one after the other. What each
message is answered with was measured on real ArduCopter 4.7 SITL
(``tests/sim_bridge/conformance.py``, ``converse_gcs``; docs/sim_bridge.md, "Missions"):

- Upload: MISSION_COUNT n -> MISSION_REQUEST 0 .. n-1 (ArduCopter asks with MISSION_REQUEST;
  the GCS may answer with MISSION_ITEM_INT or MISSION_ITEM) -> MISSION_ACK ACCEPTED and
  "Flight plan received". More than :data:`MAX_ITEMS`: MISSION_ACK NO_SPACE. An item that
  cannot be flown ends the upload with the MAV_MISSION_RESULT saying which field
  (:func:`check_item`). The stored mission changes only when an upload completes.
- Download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT (or MISSION_REQUEST) i
  -> MISSION_ITEM_INT (MISSION_ITEM) i. Item 0 is home. MISSION_CLEAR_ALL -> ACCEPTED, count 0.
- Fence and rally lists (mission_type 1, 2) are always empty: they list as 0 items, an empty
  upload or a clear is accepted, anything else is MAV_MISSION_UNSUPPORTED.
- AUTO flies NAV_TAKEOFF, NAV_WAYPOINT (param1 hold s), NAV_LOITER_TIME, NAV_LAND,
  NAV_RETURN_TO_LAUNCH and DO_CHANGE_SPEED items, announcing each ("Mission: 2 WP"), sending
  MISSION_ITEM_REACHED for each item done and "Reached command #N" for waypoints. Landed and
  armed in AUTO the vehicle waits (no throttle from RC), as ArduCopter without RC does, until
  MAV_CMD_MISSION_START, which lets the takeoff item lift off.

Every coordinate is checked before it is stored or flown: finite, a real latitude and
longitude, within :data:`MAX_TARGET_M` of the local origin, so hostile input cannot send the
vehicle anywhere absurd or stop it. An upload that stalls is abandoned after
:data:`UPLOAD_TIMEOUT_S` of vehicle time.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from sim_bridge.airframe import Setpoint  # noqa: E402

if TYPE_CHECKING:
    from sim_bridge.mavlink_link import _Client
    from sim_bridge.mavlink_vehicle import MavlinkVehicle

M = mavlink

MAX_ITEMS = 650
"""Mission size limit (ArduCopter 4.7 SITL: "Only 650 items are supported")."""
AUTO, GUIDED = 3, 4
"""ArduCopter's mode numbers (custom_mode) this module needs."""
MAX_TARGET_M = 10_000.0
"""Largest position or altitude target (m from the local origin) a setpoint, takeoff or mission
item may ask for. Beyond it a local NED target means nothing to this small-area autopilot (the
flat-earth mapping alone is off by d^2 / 2R, 8 m at 10 km), so it is refused, not flown towards."""
MAX_SPEED_MPS = 20.0
"""Largest DO_CHANGE_SPEED speed (WPNAV_SPEED's upper limit, 2000 cm/s)."""
MAX_HOLD_S = 3600.0
"""Longest waypoint hold or loiter time an item may ask for."""
UPLOAD_RETRY_S = 1.0
"""An item not received within this (vehicle s) is asked for again."""
UPLOAD_TIMEOUT_S = 8.0
"""An upload with no item for this long (vehicle s) is abandoned (MISSION_ACK OPERATION_CANCELLED)."""

GLOBAL_FRAMES = {
    M.MAV_FRAME_GLOBAL: False,
    M.MAV_FRAME_GLOBAL_INT: False,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT: True,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: True,
}
"""Frames a position may be given in -> whether its altitude is above home (else above sea level)."""
STORED_FRAMES = {
    M.MAV_FRAME_GLOBAL_INT: M.MAV_FRAME_GLOBAL,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    M.MAV_FRAME_MISSION: M.MAV_FRAME_GLOBAL,
}
"""The frame an item is read back in: ArduCopter stores the _INT frames as their float twins
and a DO item's frame as GLOBAL (and reads every item back with current = 0)."""
NAV_NAMES = {
    M.MAV_CMD_NAV_WAYPOINT: "WP",
    M.MAV_CMD_NAV_LOITER_TIME: "LoiterTime",
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: "RTL",
    M.MAV_CMD_NAV_LAND: "Land",
    M.MAV_CMD_NAV_TAKEOFF: "Takeoff",
}
DO_NAMES = {M.MAV_CMD_DO_CHANGE_SPEED: "ChangeSpeed"}
"""Mission commands AUTO flies, by their name in ArduCopter's "Mission: N NAME" text."""


@dataclass(frozen=True)
class MissionItem:
    """One stored item, as MISSION_ITEM_INT carries it (lat/lon in degrees * 1e7, altitude in m)."""

    command: int
    frame: int
    params: tuple[float, float, float, float]
    lat_e7: int
    lon_e7: int
    alt_m: float
    autocontinue: int = 1


def check_item(
    command: int,
    frame: int,
    params: tuple[float, ...],
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
    v: MavlinkVehicle,
) -> int:
    """MAV_MISSION_ACCEPTED if AUTO (or a guided goto) can fly this item, else the result naming
    the first field that it cannot: the command, the frame, a parameter, x, y or z."""
    if command not in NAV_NAMES and command not in DO_NAMES:
        return M.MAV_MISSION_UNSUPPORTED
    for k, p in enumerate(params):
        if not math.isfinite(p):
            return M.MAV_MISSION_INVALID_PARAM1 + k
    if command == M.MAV_CMD_DO_CHANGE_SPEED:
        return M.MAV_MISSION_ACCEPTED if 0.0 < params[1] <= MAX_SPEED_MPS else M.MAV_MISSION_INVALID_PARAM2
    if command in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME) and not 0.0 <= params[0] <= MAX_HOLD_S:
        return M.MAV_MISSION_INVALID_PARAM1
    if command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        return M.MAV_MISSION_ACCEPTED  # no position: any frame
    if frame not in GLOBAL_FRAMES:
        return M.MAV_MISSION_UNSUPPORTED_FRAME
    if not (math.isfinite(lat_deg) and abs(lat_deg) <= 90.0):
        return M.MAV_MISSION_INVALID_PARAM5_X
    if not (math.isfinite(lon_deg) and abs(lon_deg) <= 180.0):
        return M.MAV_MISSION_INVALID_PARAM6_Y
    if not math.isfinite(alt_m):
        return M.MAV_MISSION_INVALID_PARAM7
    n, e, d = target_ned(frame, lat_deg, lon_deg, alt_m, v)
    if abs(n) > MAX_TARGET_M:
        return M.MAV_MISSION_INVALID_PARAM5_X
    if abs(e) > MAX_TARGET_M:
        return M.MAV_MISSION_INVALID_PARAM6_Y
    if abs(d) > MAX_TARGET_M:
        return M.MAV_MISSION_INVALID_PARAM7
    return M.MAV_MISSION_ACCEPTED


def target_ned(
    frame: int, lat_deg: float, lon_deg: float, alt_m: float, v: MavlinkVehicle
) -> tuple[float, float, float]:
    """Local NED (m) of a checked position; latitude and longitude both 0 mean "where it is now"."""
    if lat_deg == 0.0 and lon_deg == 0.0:
        n, e, _ = v.airframe.state.pos_ned_m
    else:
        n, e, _ = v.airframe.origin.to_ned(lat_deg, lon_deg, 0.0)
    d = v.home_ned_m[2] - alt_m if GLOBAL_FRAMES.get(frame, True) else v.airframe.origin.alt_m - alt_m
    return n, e, d


def item_fields(msg: mavlink.MAVLink_message) -> tuple[tuple[float, ...], float, float]:
    """(params, lat deg, lon deg) of a MISSION_ITEM_INT (x, y in deg * 1e7) or MISSION_ITEM (deg)."""
    scale = 1e-7 if msg.get_type() == "MISSION_ITEM_INT" else 1.0
    return (msg.param1, msg.param2, msg.param3, msg.param4), msg.x * scale, msg.y * scale


@dataclass
class _Upload:
    client: _Client
    source: tuple[int, int]
    """The uploading GCS's (system, component): where a repeated request goes."""
    count: int
    items: list[MissionItem]
    asked_s: float
    received_s: float


class Missions:
    """The stored mission of vehicle ``v``, its protocol, and AUTO's progress through it.

    :meth:`handle` takes the mission messages, :meth:`tick` retries or abandons a stalled
    upload, :meth:`setpoint` is AUTO's controller setpoint.
    """

    def __init__(self, v: MavlinkVehicle) -> None:
        self.v = v
        self.items: list[MissionItem] = []
        """Item 0 is home (its stored position is not used: it is read back as the current home)."""
        self.current = 0
        self.stage = ""
        """AUTO's progress on the current item: "" (not started), "fly", "hold", "descend", "done"."""
        self._target: tuple[float, float, float] | None = None
        self._hold_until = 0.0
        self._upload: _Upload | None = None

    # ------------------------------------------------------------------ protocol
    def handle(self, msg: mavlink.MAVLink_message) -> None:
        """One MISSION_* message (replies go to its sender)."""
        t = msg.get_type()
        mission_type = getattr(msg, "mission_type", M.MAV_MISSION_TYPE_MISSION)
        if t == "MISSION_ACK":
            return  # the end of a download: nothing to do
        if mission_type != M.MAV_MISSION_TYPE_MISSION and t != "MISSION_CLEAR_ALL":
            self._other_list(msg, mission_type)
        elif t == "MISSION_COUNT":
            self._start_upload(msg)
        elif t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            if msg.current == 2:
                self._ack(msg, self.goto(msg))
            else:
                self._receive_item(msg)
        elif t == "MISSION_REQUEST_LIST":
            self.v.link.reply(self.v.mav.mission_count_encode(*_source(msg), len(self.items), mission_type))
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if t == "MISSION_REQUEST":
                self.v.text(M.MAV_SEVERITY_WARNING, "got MISSION_REQUEST; use MISSION_REQUEST_INT!")
            if 0 <= msg.seq < len(self.items):
                self.v.link.reply(self._item_message(msg, msg.seq, as_int=t == "MISSION_REQUEST_INT"))
            else:
                self._ack(msg, M.MAV_MISSION_INVALID_SEQUENCE)
        elif t == "MISSION_CLEAR_ALL":
            if mission_type in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_ALL):
                self.items, self.current, self.stage = [], 0, ""
            self._ack(msg, M.MAV_MISSION_ACCEPTED, mission_type)
        elif t == "MISSION_SET_CURRENT" and 0 < msg.seq < len(self.items):
            self.current, self.stage = msg.seq, ""
            self.v.link.reply(self.current_message())

    def _other_list(self, msg: mavlink.MAVLink_message, mission_type: int) -> None:
        """Fence and rally lists: empty, and they stay empty."""
        t = msg.get_type()
        if t == "MISSION_REQUEST_LIST":
            self.v.link.reply(self.v.mav.mission_count_encode(*_source(msg), 0, mission_type))
        elif t == "MISSION_COUNT":
            ok = msg.count == 0
            self._ack(msg, M.MAV_MISSION_ACCEPTED if ok else M.MAV_MISSION_UNSUPPORTED, mission_type)
        elif t in ("MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._ack(msg, M.MAV_MISSION_UNSUPPORTED, mission_type)

    def _ack(self, msg: mavlink.MAVLink_message, result: int, mission_type: int = 0) -> None:
        self.v.link.reply(self.v.mav.mission_ack_encode(*_source(msg), result, mission_type))

    def _start_upload(self, msg: mavlink.MAVLink_message) -> None:
        up = self._upload
        if up is not None and up.client is not self.v.link.serving and up.client in self.v.link.clients:
            self._ack(msg, M.MAV_MISSION_DENIED)  # another GCS is uploading
            return
        self._upload = None
        if msg.count > MAX_ITEMS:
            self.v.text(M.MAV_SEVERITY_WARNING, f"Only {MAX_ITEMS} items are supported")
            self._ack(msg, M.MAV_MISSION_NO_SPACE)
            return
        if msg.count == 0:
            self.items, self.current, self.stage = [], 0, ""
            self._ack(msg, M.MAV_MISSION_ACCEPTED)
            return
        now = self.v.time_s
        self._upload = _Upload(self.v.link.serving, _source(msg), msg.count, [], now, now)
        self.v.link.reply(self.v.mav.mission_request_encode(*_source(msg), 0))

    def _receive_item(self, msg: mavlink.MAVLink_message) -> None:
        up = self._upload
        if up is None or up.client is not self.v.link.serving:
            return  # not asked for
        if msg.seq != len(up.items):
            self._ack(msg, M.MAV_MISSION_INVALID_SEQUENCE)
            return
        params, lat, lon = item_fields(msg)
        if msg.seq == 0:  # home: read back as the current home, never flown
            result = M.MAV_MISSION_ACCEPTED
        else:
            result = check_item(msg.command, msg.frame, params, lat, lon, msg.z, self.v)
        if result != M.MAV_MISSION_ACCEPTED:
            self._upload = None
            self._ack(msg, result)
            return
        item = MissionItem(
            msg.command,
            msg.frame,
            params,  # type: ignore[arg-type]
            int(round(lat * 1e7)) if math.isfinite(lat) else 0,
            int(round(lon * 1e7)) if math.isfinite(lon) else 0,
            float(msg.z) if math.isfinite(msg.z) else 0.0,
            msg.autocontinue,
        )
        up.items.append(item)
        up.received_s = up.asked_s = self.v.time_s
        if len(up.items) < up.count:
            self.v.link.reply(self.v.mav.mission_request_encode(*_source(msg), len(up.items)))
            return
        self.items, self.current, self.stage = up.items, 1, ""
        self._upload = None
        self._ack(msg, M.MAV_MISSION_ACCEPTED)
        self.v.text(M.MAV_SEVERITY_INFO, "Flight plan received")

    def tick(self) -> None:
        """Ask again for an item that did not come; give a silent upload up."""
        up = self._upload
        if up is None:
            return
        now, v = self.v.time_s, self.v
        if up.client not in v.link.clients or now - up.received_s > UPLOAD_TIMEOUT_S:
            self._upload = None
            if up.client in v.link.clients:
                cancelled = v.mav.mission_ack_encode(*up.source, M.MAV_MISSION_OPERATION_CANCELLED, 0)
                v.link.send_to(up.client, cancelled)
        elif now - up.asked_s > UPLOAD_RETRY_S:
            up.asked_s = now
            v.link.send_to(up.client, v.mav.mission_request_encode(*up.source, len(up.items)))

    def _item_message(self, msg: mavlink.MAVLink_message, seq: int, as_int: bool) -> mavlink.MAVLink_message:
        it = self.items[seq]
        v = self.v
        if seq == 0:  # home, as ArduCopter reads it back: frame GLOBAL, altitude above sea level
            lat, lon, alt = v.airframe.origin.to_geodetic(*v.home_ned_m)
            it = MissionItem(
                M.MAV_CMD_NAV_WAYPOINT,
                M.MAV_FRAME_GLOBAL,
                (0.0,) * 4,
                round(lat * 1e7),
                round(lon * 1e7),
                alt,
            )
        frame = STORED_FRAMES.get(it.frame, it.frame)
        fields = (*_source(msg), seq, frame, it.command, 0, it.autocontinue, *it.params)
        if as_int:
            return v.mav.mission_item_int_encode(*fields, it.lat_e7, it.lon_e7, it.alt_m, 0)
        return v.mav.mission_item_encode(*fields, it.lat_e7 * 1e-7, it.lon_e7 * 1e-7, it.alt_m, 0)

    def current_message(self) -> mavlink.MAVLink_message:
        """MISSION_CURRENT: current item, total (items after home), state, whether AUTO flies it."""
        if len(self.items) <= 1:
            state = M.MISSION_STATE_NO_MISSION
        elif self.stage == "done":
            state = M.MISSION_STATE_COMPLETE
        elif self.v.mode == AUTO and self.stage:
            state = M.MISSION_STATE_ACTIVE
        else:
            state = M.MISSION_STATE_NOT_STARTED
        flying = int(self.v.mode == AUTO and state == M.MISSION_STATE_ACTIVE)
        return self.v.mav.mission_current_encode(self.current, max(len(self.items) - 1, 0), state, flying)

    # ------------------------------------------------------------------ guided targets
    def reposition(self, msg: mavlink.MAVLink_message) -> int:
        """MAV_CMD_DO_REPOSITION as ArduCopter's handler (returns the MAV_RESULT): COMMAND_INT
        only (COMMAND_LONG is UNSUPPORTED), a global frame, a real position (latitude and
        longitude both 0 are DENIED); outside GUIDED only with
        MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, which switches to GUIDED. Speed and yaw (param1,
        param4) are not used, as on Copter."""
        v = self.v
        if msg.get_type() != "COMMAND_INT":
            return M.MAV_RESULT_UNSUPPORTED
        flags = int(msg.param2) if math.isfinite(msg.param2) else 0
        if v.mode != GUIDED and not flags & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
            return M.MAV_RESULT_DENIED
        if msg.frame not in GLOBAL_FRAMES:
            v.text(M.MAV_SEVERITY_WARNING, f"Unknown mavlink coordinate frame {msg.frame}")
            return M.MAV_RESULT_DENIED
        lat, lon = msg.x * 1e-7, msg.y * 1e-7
        checked = check_item(M.MAV_CMD_NAV_WAYPOINT, msg.frame, (0.0,) * 4, lat, lon, msg.z, v)
        if (msg.x == 0 and msg.y == 0) or checked != M.MAV_MISSION_ACCEPTED:
            return M.MAV_RESULT_DENIED
        if not v.ekf_ready or (v.mode != GUIDED and not v.set_mode(GUIDED)):
            return M.MAV_RESULT_FAILED
        v.fly_to(target_ned(msg.frame, lat, lon, msg.z, v))
        return M.MAV_RESULT_ACCEPTED

    def goto(self, msg: mavlink.MAVLink_message) -> int:
        """MISSION_ITEM(_INT) with current = 2, ArduCopter's guided "fly to" (returns the
        MAV_MISSION_RESULT): a NAV_WAYPOINT in GUIDED (else MAV_MISSION_ERROR), checked like a
        mission item."""
        v = self.v
        if v.mode != GUIDED or msg.command != M.MAV_CMD_NAV_WAYPOINT:
            return M.MAV_MISSION_ERROR
        params, lat, lon = item_fields(msg)
        result = check_item(msg.command, msg.frame, params, lat, lon, msg.z, v)
        if result == M.MAV_MISSION_ACCEPTED:
            v.fly_to(target_ned(msg.frame, lat, lon, msg.z, v))
        return result

    # ------------------------------------------------------------------ AUTO
    def can_start(self) -> str:
        """Why AUTO cannot start now ('' if it can), as ArduCopter's ModeAuto::init refuses."""
        v = self.v
        if len(self.items) <= 1:
            return "Mode change to AUTO failed: init failed"
        if (
            v.armed
            and v.landed
            and self.items[min(max(self.current, 1), len(self.items) - 1)].command != M.MAV_CMD_NAV_TAKEOFF
        ):
            return "Auto: Missing Takeoff Cmd"
        return ""

    def start(self) -> None:
        """Enter AUTO: resume at the current item (the first after home if none), announced at
        once when armed (on the ground too, where a takeoff then waits for MISSION_START)."""
        if not 0 < self.current < len(self.items) or self.stage == "done":
            self.current = 1
        self.stage = ""
        if self.v.armed and (it := self._item()) is not None:
            self._begin(it, self.v.airframe.state)

    @property
    def landing(self) -> bool:
        """AUTO is descending onto a NAV_LAND or the landing of an RTL item."""
        it = self._item()
        if it is None:
            return False
        if it.command == M.MAV_CMD_NAV_LAND:
            return self.stage == "descend"
        return it.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH and self.v.rtl_stage == "land"

    @property
    def taking_off(self) -> bool:
        it = self._item()
        return it is not None and it.command == M.MAV_CMD_NAV_TAKEOFF and self.stage in ("", "fly")

    def _item(self) -> MissionItem | None:
        return self.items[self.current] if 0 < self.current < len(self.items) else None

    def setpoint(self, s, lim: dict[str, float]) -> Setpoint:
        """AUTO's setpoint this tick: start, fly and finish items in order (any number of DO items at once)."""
        v = self.v
        for _ in range(len(self.items) + 1):  # bounded: each pass finishes one item or returns
            it = self._item()
            if it is None or self.stage == "done":
                self.stage = "done"
                return Setpoint(pos_ned_m=self._target or s.pos_ned_m, **lim)
            if self.stage == "":
                self._begin(it, s)
            if it.command == M.MAV_CMD_DO_CHANGE_SPEED:
                self._next()
                continue
            if it.command == M.MAV_CMD_NAV_LAND:  # there at the same altitude, then down (and stay down)
                if self.stage == "fly" and self._over(s, 2):
                    self.stage = "descend"
                return v._descend(s, *self._target[:2]) if self.stage == "descend" else self._fly(lim)
            if it.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                return v._rtl(s)
            if self.stage == "fly":
                if not self._over(s, 3):
                    return self._fly(lim)
                self.stage, self._hold_until = (
                    "hold",
                    v.time_s + (it.params[0] if it.command != M.MAV_CMD_NAV_TAKEOFF else 0.0),
                )
                if it.command == M.MAV_CMD_NAV_WAYPOINT:
                    v.text(M.MAV_SEVERITY_INFO, f"Reached command #{self.current}")
            if v.time_s < self._hold_until:
                return self._fly(lim)
            self._next()
        return self._fly(lim)

    def _begin(self, it: MissionItem, s) -> None:
        v = self.v
        name = NAV_NAMES.get(it.command) or DO_NAMES[it.command]
        v.text(M.MAV_SEVERITY_INFO, f"Mission: {self.current} {name}")
        self.stage = "fly"
        if it.command == M.MAV_CMD_DO_CHANGE_SPEED:
            v.change_speed(int(it.params[0]), it.params[1])
            return
        if it.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            v.rtl_stage = "climb"
            return
        n, e, d = target_ned(it.frame, it.lat_e7 * 1e-7, it.lon_e7 * 1e-7, it.alt_m, v)
        if it.command == M.MAV_CMD_NAV_TAKEOFF:  # straight up, never down
            n, e, _ = s.pos_ned_m
            d = min(d, s.pos_ned_m[2])
        elif it.command == M.MAV_CMD_NAV_LAND:
            d = s.pos_ned_m[2]  # fly there at the current altitude, then descend
        self._target = (n, e, d)

    def _over(self, s, axes: int) -> bool:
        """Within WPNAV_RADIUS of the target (horizontally for ``axes`` = 2, in 3-D for 3)."""
        radius = self.v.params["WPNAV_RADIUS"] / 100.0
        d = [p - t for p, t in zip(s.pos_ned_m, self._target)][:axes]
        return math.hypot(*d) <= radius

    def _fly(self, lim: dict[str, float]) -> Setpoint:
        return Setpoint(pos_ned_m=self._target or self.v.airframe.state.pos_ned_m, **lim)

    def _next(self) -> None:
        v = self.v
        v.link.send(v.mav.mission_item_reached_encode(self.current))
        if self.current + 1 < len(self.items):
            self.current, self.stage = self.current + 1, ""
        else:
            self.stage = "done"

    def landed(self) -> None:
        """Touchdown in AUTO (NAV_LAND or RTL done): the mission ends and starts over at item 1."""
        self.current, self.stage = 1, ""


def _source(msg: mavlink.MAVLink_message) -> tuple[int, int]:
    """(system, component) of the sender: the target of the reply."""
    return msg.get_srcSystem(), msg.get_srcComponent()
