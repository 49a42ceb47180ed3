"""One scripted MAVLink conversation with a copter autopilot, and what it answered.

:func:`converse` plays the same script against real ArduCopter SITL, against the bridge's
emulation (``sim-bridge vehicles``) and against real PX4 SITL, so that a test can put the
transcripts side by side: stream requests, parameters, modes, arming before and after the
estimator is ready, the auto-disarm of an armed vehicle left on the ground, takeoff, velocity
and position setpoints, what happens when the setpoints stop (ArduPilot's GUID_TIMEOUT, PX4's
offboard loss), a bad command, LAND. Every wait is on the vehicle's own clock
(``time_boot_ms``), so any may run at any speed-up. Where the two families speak differently
(mode numbers, readiness, which parameter, PX4's OFFBOARD that needs a setpoint stream) an
:class:`Autopilot` says how; the script is the same.
"""

from __future__ import annotations

import collections
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

mavutil.set_dialect("ardupilotmega")
M = mavutil.mavlink

GUIDED, LAND = 4, 9
STREAMS = {"ATTITUDE": 10.0, "LOCAL_POSITION_NED": 10.0, "EKF_STATUS_REPORT": 2.0, "SYSTEM_TIME": 2.0}
"""Messages requested by MAV_CMD_SET_MESSAGE_INTERVAL and the rates asked (Hz of vehicle time)."""
EKF_READY = 0x33F
HOLD_HERE = 3576
"""type_mask of a position-only setpoint."""


@dataclass(frozen=True)
class Autopilot:
    """How the script says each step to one autopilot family."""

    guided: tuple[int, int]
    """DO_SET_MODE param2, param3 of the mode flightlink flies in (main mode, sub mode)."""
    guided_mode: int
    """HEARTBEAT.custom_mode of that mode."""
    land_mode: int
    streams: dict[str, float]
    param: tuple[str, float]
    """A REAL32 parameter read, then set to this value (the one it already has)."""
    ready: Callable[[Any], bool]
    """Whether a message says the estimator is ready to fly on a position."""
    offboard: bool = False
    """PX4: we send a GCS HEARTBEAT (PX4 sends STATUSTEXT only then); a setpoint stream runs
    before and during OFFBOARD, which is entered again after a loss; the takeoff is flightlink's,
    a climb setpoint in OFFBOARD (no MAV_CMD_NAV_TAKEOFF)."""


ARDUPILOT = Autopilot(
    guided=(GUIDED, 0),
    guided_mode=GUIDED,
    land_mode=LAND,
    streams=STREAMS,
    param=("GUID_TIMEOUT", 3.0),
    ready=lambda m: m.get_type() == "EKF_STATUS_REPORT" and m.flags & EKF_READY == EKF_READY,
)
PX4_OFFBOARD, PX4_LAND = 6 << 16, (4 << 16) | (6 << 24)
PX4 = Autopilot(
    guided=(6, 0),
    guided_mode=PX4_OFFBOARD,
    land_mode=PX4_LAND,
    streams={"ATTITUDE": 10.0, "LOCAL_POSITION_NED": 10.0, "SYS_STATUS": 2.0, "SYSTEM_TIME": 2.0},
    param=("COM_OF_LOSS_T", 1.0),  # the launcher's, times its speed factor: replace() it
    ready=lambda m: (
        m.get_type() == "SYS_STATUS"
        and bool(m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK)
    ),
    offboard=True,
)
"""PX4 packs main mode << 16 | sub mode << 24: OFFBOARD main 6, AUTO.LAND main 4 sub 6."""


class Conversation:
    """A pymavlink client that keeps the vehicle's clock and counts what arrives."""

    def __init__(self, url: str, autopilot: Autopilot = ARDUPILOT, wall_limit_s: float = 300.0) -> None:
        self.m = mavutil.mavlink_connection(
            url, source_system=245, source_component=190, retries=100, reconnect_delay=0.2
        )
        self.autopilot = autopilot
        self.sysid = 1
        """The autopilot's system id (from its first HEARTBEAT): PX4 instance i is i + 1."""
        self.keepalive: tuple[int, tuple, tuple] | None = None
        """A setpoint (type_mask, pos, vel) resent every 0.2 s of vehicle time (PX4's OFFBOARD)."""
        self.next_keepalive_s = 0.0
        self.next_gcs_heartbeat = 0.0
        self.modes: list[tuple[float, int]] = []
        """(vehicle time, custom_mode) at each change shown in HEARTBEAT."""
        self.t_ms: int | None = None
        self.texts: list[tuple[int | None, str]] = []
        self.text_id = 0
        self.counts: collections.Counter[str] = collections.Counter()
        self.last: dict[str, Any] = {}
        self.wall_end = time.monotonic() + wall_limit_s

    def read(self) -> Any:
        self._send_due()
        msg = self.m.recv_match(blocking=True, timeout=0.1)
        if time.monotonic() > self.wall_end:
            raise TimeoutError("conversation: over its wall-clock limit")
        if msg is None or msg.get_type() == "BAD_DATA" or msg.get_srcComponent() != 1:
            return None
        kind = msg.get_type()
        if getattr(msg, "time_boot_ms", None) is not None:
            self.t_ms = msg.time_boot_ms
        self.counts[kind] += 1
        self.last[kind] = msg
        if kind == "STATUSTEXT":
            if getattr(msg, "chunk_seq", 0) and self.texts and msg.id == self.text_id:
                self.texts[-1] = (self.texts[-1][0], (self.texts[-1][1] + msg.text).strip())  # PX4
            else:
                self.texts.append((self.t_ms, msg.text.strip()))
            self.text_id = getattr(msg, "id", 0)
        elif kind == "HEARTBEAT":
            if not self.modes:
                self.sysid = msg.get_srcSystem()
            if not self.modes or self.modes[-1][1] != msg.custom_mode:
                self.modes.append((self.t_s, msg.custom_mode))
        return msg

    def _send_due(self) -> None:
        """PX4 only: our GCS HEARTBEAT once a wall second, the keep-alive setpoint."""
        if not self.autopilot.offboard:
            return
        if time.monotonic() >= self.next_gcs_heartbeat:
            self.next_gcs_heartbeat = time.monotonic() + 1.0
            self.m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        if self.keepalive is not None and self.t_s >= self.next_keepalive_s:
            self.next_keepalive_s = self.t_s + 0.2
            self.setpoint(*self.keepalive)

    @property
    def t_s(self) -> float:
        return (self.t_ms or 0) / 1000.0

    def until(self, cond, vehicle_s: float) -> Any:
        """The first message for which ``cond`` holds within ``vehicle_s`` of vehicle time, else None."""
        start = None
        while True:
            msg = self.read()
            if msg is not None and cond(msg):
                return msg
            if self.t_ms is not None:
                start = self.t_s if start is None else start
                if self.t_s - start > vehicle_s:
                    return None

    def wait_s(self, vehicle_s: float) -> None:
        self.until(lambda m: False, vehicle_s)

    def command(self, cmd: int, *params: float) -> int | None:
        """COMMAND_LONG -> the MAV_RESULT of its COMMAND_ACK (None: no ACK within 3 vehicle s)."""
        p = list(params) + [0.0] * (7 - len(params))
        self.m.mav.command_long_send(self.sysid, 1, cmd, 0, *p)
        ack = self.until(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd, 3.0)
        return None if ack is None else ack.result

    def heartbeat(self, cond=lambda hb: True, vehicle_s: float = 5.0) -> Any:
        return self.until(lambda m: m.get_type() == "HEARTBEAT" and cond(m), vehicle_s)

    def armed(self) -> bool:
        hb = self.last.get("HEARTBEAT")
        return bool(hb and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    def setpoint(self, type_mask: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0)) -> None:
        self.m.mav.set_position_target_local_ned_send(
            0, self.sysid, 1, M.MAV_FRAME_LOCAL_NED, type_mask, *pos, *vel, 0, 0, 0, 0, 0
        )

    def here(self) -> tuple[float, float, float]:
        lp = self.last["LOCAL_POSITION_NED"]
        return (lp.x, lp.y, lp.z)

    def enter_guided(self, pos: tuple[float, float, float] | None = None) -> tuple[int | None, bool]:
        """DO_SET_MODE to the guided mode (PX4: after 1 s of a stream of ``pos``, default here,
        which keeps running); its ACK and whether HEARTBEAT shows it."""
        a = self.autopilot
        if a.offboard:
            self.keepalive = (HOLD_HERE, pos or self.here(), (0.0, 0.0, 0.0))
            self.wait_s(1.0)
        ack = self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *a.guided)
        return ack, self.heartbeat(lambda h: h.custom_mode == a.guided_mode) is not None

    def speed(self) -> float:
        lp = self.last["LOCAL_POSITION_NED"]
        return math.hypot(lp.vx, lp.vy)

    def texts_after(self, n: int) -> list[str]:
        """The STATUSTEXTs that arrived after the first ``n``."""
        return [text for _, text in self.texts[n:]]

    def close(self) -> None:
        self.m.close()


def converse(url: str, autopilot: Autopilot = ARDUPILOT) -> dict[str, Any]:
    """Play the script against the vehicle at ``url``; its answers, by step."""
    a = autopilot
    c = Conversation(url, a)
    out: dict[str, Any] = {}
    try:
        hb = c.heartbeat(vehicle_s=30)
        out["heartbeat"] = (hb.type, hb.autopilot, hb.custom_mode, bool(hb.base_mode & 1))
        for _ in range(3):  # three heartbeats: about 3 vehicle seconds before any request
            c.heartbeat()
        out["unrequested"] = sorted(k for k in c.counts if k not in ("HEARTBEAT", "STATUSTEXT"))

        out["interval"] = {
            name: c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, getattr(M, f"MAVLINK_MSG_ID_{name}"), 1e6 / hz)
            for name, hz in a.streams.items()
        }
        out["interval_unknown_id"] = c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1e5)
        out["bad_command"] = c.command(31010)  # MAV_CMD_USER_1: no vehicle implements it

        name, value = a.param
        c.m.mav.param_request_read_send(c.sysid, 1, name.encode(), -1)
        pv = c.until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, 3)
        out["param_read"] = None if pv is None else pv.param_value
        c.m.mav.param_set_send(c.sysid, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
        pv = c.until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, 3)
        out["param_set_echo"] = None if pv is None else pv.param_value
        c.m.mav.param_set_send(c.sysid, 1, b"NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32)
        pv = c.until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "NO_SUCH_PARAM", 2)
        out["param_set_unknown_echo"] = pv is not None
        c.m.mav.param_request_list_send(c.sysid, 1)
        pv = c.until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_index == 0, 3)
        out["param_count"] = None if pv is None else pv.param_count
        if a.offboard and pv is not None:  # PX4 drops ACKs while its link is full of the list
            c.until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_index == pv.param_count - 1, 30)

        mode_ack = c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *a.guided)
        shown = c.heartbeat(lambda h: h.custom_mode == a.guided_mode)  # PX4: disarmed, no stream yet
        out["mode_guided"] = (mode_ack, shown is not None)
        out["mode_unknown"] = c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 42)

        n = len(c.texts)
        result = c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        # the denial's STATUSTEXT can trail the ACK by more than a vehicle second under load
        c.until(lambda m: m.get_type() == "STATUSTEXT" and "Arm" in m.text, 3.0)
        c.wait_s(0.5)  # and the rest of a text PX4 sends in chunks
        out["arm_before_ready"] = (result, [t for t in c.texts_after(n) if "Arm" in t][:1])
        ready = c.until(a.ready, 120)
        out["ekf_ready_s"] = None if ready is None else round(c.t_s, 1)
        if a.offboard:  # PX4 in OFFBOARD without a stream: its checks fail on the mode; stream
            x, y, z = c.here()
            t0 = c.t_s
            out["mode_guided_streamed"] = c.enter_guided((x, y, max(z, 0.0) + 1.0))  # below ground
            ready = c.until(a.ready, 60)
            out["ready_streamed_s"] = (
                None if ready is None else round(c.t_s - t0, 1)
            )  # after the stream began

        unasked = "GPS_GLOBAL_ORIGIN" in c.last  # the EKF origin, sent by itself once set?
        c.last.pop("GPS_GLOBAL_ORIGIN", None)
        ack = c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        got = c.last.get("GPS_GLOBAL_ORIGIN") or c.until(lambda m: m.get_type() == "GPS_GLOBAL_ORIGIN", 3)
        out["ekf_origin"] = (ack, got is not None)
        out["ekf_origin_unasked"] = unasked

        c.counts.clear()
        t0 = c.t_s
        c.wait_s(4.0)
        out["rates_hz"] = {name: round(c.counts[name] / (c.t_s - t0), 1) for name in a.streams}

        # the auto-disarm of an armed vehicle left on the ground, measured up to twice: once in
        # CI, PX4 (SIH at 4x on a starved host) stayed armed for 20 s; its texts say why
        out["disarm_tries"] = []
        for _ in range(2):
            n = len(c.texts)
            out["arm"] = c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            c.heartbeat(lambda h: h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            armed_at = c.t_s
            disarmed = c.heartbeat(lambda h: not h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 20)
            out["disarm_delay_s"] = None if disarmed is None else round(c.t_s - armed_at, 1)
            out["disarm_tries"].append((out["disarm_delay_s"], c.texts_after(n)))
            if disarmed is not None:
                break
            c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)  # forced: PX4 may think it flies
            c.heartbeat(lambda h: not h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

        out["arm_again"] = c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        c.heartbeat(lambda h: h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        if a.offboard:  # flightlink's PX4 takeoff: OFFBOARD climbs on a position setpoint
            out["takeoff"] = None
            c.keepalive = (HOLD_HERE, (*c.here()[:2], -5.0), (0.0, 0.0, 0.0))
        else:
            out["takeoff"] = c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
        t0 = c.t_s
        up = c.until(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < -4.5, 30)
        out["takeoff_s"] = None if up is None else round(c.t_s - t0, 1)
        c.wait_s(2.0)

        # velocity: 2 m/s north streamed at 5 Hz for 3 s, then silence until GUID_TIMEOUT stops it
        c.keepalive = None
        start = c.t_s
        rise = None
        while c.t_s < start + 3.0:
            c.setpoint(3527, vel=(2.0, 0.0, 0.0))
            c.wait_s(0.2)
            if rise is None and c.speed() >= 1.8:
                rise = round(c.t_s - start, 1)
        out["velocity_speed_mps"] = round(c.speed(), 2)
        out["velocity_rise_s"] = rise  # to 90 % of the command, from rest
        last_sp = c.t_s
        moving = c.until(lambda m: m.get_type() == "LOCAL_POSITION_NED" and math.hypot(m.vx, m.vy) < 0.3, 15)
        out["guid_timeout_stop_s"] = None if moving is None else round(c.t_s - last_sp, 1)
        left = [(t, mode) for t, mode in c.modes if t >= last_sp]
        out["stream_lost"] = None if not left else (left[0][1], round(left[0][0] - last_sp, 1))  # mode, s

        if a.offboard:  # PX4 left OFFBOARD: back into it
            out["mode_guided_after_loss"] = c.enter_guided()
        lp = c.last["LOCAL_POSITION_NED"]
        target = (lp.x - 4.0, lp.y, lp.z)
        c.setpoint(HOLD_HERE, pos=target)
        if a.offboard:
            c.keepalive = (HOLD_HERE, target, (0.0, 0.0, 0.0))
        t0 = c.t_s
        there = c.until(
            lambda m: (
                m.get_type() == "LOCAL_POSITION_NED"
                and abs(m.x - target[0]) < 0.5
                and math.hypot(m.vx, m.vy) < 0.3
            ),
            20,
        )
        out["position_s"] = None if there is None else round(c.t_s - t0, 1)

        land = c.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
        c.keepalive = None
        shown = c.heartbeat(lambda h: h.custom_mode == a.land_mode)
        down = c.heartbeat(lambda h: not h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 40)
        out["land"] = (land, shown is not None, down is not None)
    finally:
        c.close()
    return out


AUTO, LOITER = 3, 5
NORTH_M = 1.0 / 111_319.5
"""Degrees of latitude per metre (and of longitude per metre at the equator)."""


class GcsConversation(Conversation):
    """A ground station's conversation: guided targets by latitude/longitude, missions, FTP."""

    def here(self) -> tuple[float, float, float]:
        """Latitude, longitude (deg) and altitude above home (m) from GLOBAL_POSITION_INT."""
        gp = self.last["GLOBAL_POSITION_INT"]
        return gp.lat * 1e-7, gp.lon * 1e-7, gp.relative_alt * 1e-3

    def offset(self, north_m: float, east_m: float) -> tuple[int, int]:
        """lat, lon (deg * 1e7) ``north_m``, ``east_m`` from the first position recorded."""
        lat, lon = self.origin
        return (
            int((lat + north_m * NORTH_M) * 1e7),
            int((lon + east_m * NORTH_M / math.cos(math.radians(lat))) * 1e7),
        )

    def ned(self) -> tuple[float, float]:
        """North, east (m) of the current position from the first one recorded."""
        lat, lon, _ = self.here()
        return (
            (lat - self.origin[0]) / NORTH_M,
            (lon - self.origin[1]) * math.cos(math.radians(self.origin[0])) / NORTH_M,
        )

    def reach(self, north_m: float, east_m: float, vehicle_s: float, tol_m: float = 1.5) -> float | None:
        """Vehicle seconds until within ``tol_m`` of the point (None: not within ``vehicle_s``)."""
        t0 = self.t_s

        def there(m) -> bool:
            if m.get_type() != "GLOBAL_POSITION_INT":
                return False
            n, e = self.ned()
            return math.hypot(n - north_m, e - east_m) < tol_m

        return None if self.until(there, vehicle_s) is None else round(self.t_s - t0, 1)

    def reply(self, kinds: tuple[str, ...], vehicle_s: float = 3.0) -> Any:
        return self.until(lambda m: m.get_type() in kinds, vehicle_s)

    def command_int(self, cmd: int, frame: int, params, x: int, y: int, z: float) -> int | None:
        p = list(params) + [0.0] * (4 - len(params))
        self.m.mav.command_int_send(1, 1, frame, cmd, 0, 0, *p, x, y, z)
        ack = self.until(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd, 3.0)
        return None if ack is None else ack.result

    def upload(self, items: list[tuple], mission_type: int = 0) -> tuple[list, Any]:
        """MISSION_COUNT, then each item the vehicle asks for; (the requests seen, the final ack type)."""
        self.m.mav.mission_count_send(1, 1, len(items), mission_type)
        asked = []
        while True:
            msg = self.reply(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"))
            if msg is None or msg.get_type() == "MISSION_ACK":
                return asked, None if msg is None else msg.type
            asked.append((msg.get_type(), msg.seq))
            if len(asked) > 3 * len(items) or msg.seq >= len(items):
                return asked, "runaway"
            cmd, frame, p, n, e, alt = items[msg.seq]
            x, y = self.offset(n, e) if frame != M.MAV_FRAME_MISSION else (0, 0)
            self.m.mav.mission_item_int_send(1, 1, msg.seq, frame, cmd, 0, 1, *p, x, y, alt, mission_type)

    def download(self) -> tuple[int | None, list]:
        """MISSION_REQUEST_LIST, each item by MISSION_REQUEST_INT, MISSION_ACK; (count, items)."""
        self.m.mav.mission_request_list_send(1, 1, 0)
        count = self.reply(("MISSION_COUNT",))
        if count is None:
            return None, []
        items = []
        for seq in range(count.count):
            self.m.mav.mission_request_int_send(1, 1, seq, 0)
            it = self.until(lambda m, seq=seq: m.get_type() == "MISSION_ITEM_INT" and m.seq == seq, 3.0)
            items.append(None if it is None else (it.command, it.frame, it.current, it.autocontinue))
        self.m.mav.mission_ack_send(1, 1, 0, 0)
        return count.count, items


def ftp_open(c: Conversation, path: bytes) -> tuple[int, int] | None:
    """FILE_TRANSFER_PROTOCOL OpenFileRO ``path``: (opcode, first payload byte) of the reply, None: none."""
    payload = bytes([0, 0, 0, 4, len(path), 0, 0, 0]) + bytes(4) + path  # seq 0, session 0, OpenFileRO
    c.m.mav.file_transfer_protocol_send(0, 1, 1, list(payload.ljust(251, b"\0")))
    msg = c.until(lambda m: m.get_type() == "FILE_TRANSFER_PROTOCOL", 3.0)
    if msg is None:
        return None
    return msg.payload[3], msg.payload[12]


WAYPOINTS = [
    (M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL, (0, 0, 0, 0), 0.0, 0.0, 0.0),  # home
    (M.MAV_CMD_NAV_TAKEOFF, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 0, 0, 0), 0.0, 0.0, 8.0),
    (M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 0, 0, 0), 12.0, 0.0, 8.0),
    (M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_FRAME_MISSION, (1, 3.0, -1, 0), 0.0, 0.0, 0.0),
    (M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 0, 0, 0), 12.0, 12.0, 8.0),
    (M.MAV_CMD_NAV_LAND, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 0, 0, 0), 12.0, 12.0, 0.0),
]
"""A mission as a GCS writes one: home, takeoff to 8 m, two waypoints with a speed change, land."""


def converse_gcs(url: str, out: dict[str, Any] | None = None) -> dict[str, Any]:
    """A ground station's script: mission upload/download/clear, guided goto by DO_REPOSITION and
    MISSION_ITEM(_INT) current=2, DO_CHANGE_SPEED, AUTO through the mission, FTP; answers by step
    (into ``out`` as they come, so that a failure keeps the steps before it)."""
    c = GcsConversation(url)
    out = {} if out is None else out
    rel = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    try:
        c.heartbeat(vehicle_s=30)
        for name, hz in (("GLOBAL_POSITION_INT", 10), ("MISSION_CURRENT", 2), ("EKF_STATUS_REPORT", 2)):
            c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, getattr(M, f"MAVLINK_MSG_ID_{name}"), 1e6 / hz)
        c.until(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and m.lat != 0, 60)
        c.until(lambda m: m.get_type() == "EKF_STATUS_REPORT" and m.flags & EKF_READY == EKF_READY, 120)
        c.wait_s(1.0)
        c.origin = c.here()[:2]

        c.m.mav.mission_clear_all_send(1, 1, 0)
        ack = c.reply(("MISSION_ACK",))
        out["clear"] = None if ack is None else ack.type
        out["list_after_clear"] = c.download()[0]
        out["auto_empty"] = c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, AUTO)
        c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0)
        x, y = c.offset(0.0, 10.0)
        c.m.mav.mission_item_int_send(1, 1, 0, rel, M.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0, 0, x, y, 8.0)
        ack = c.reply(("MISSION_ACK",))
        out["goto_not_guided"] = None if ack is None else ack.type
        out["upload"] = c.upload(WAYPOINTS)
        out["download"] = c.download()
        out["upload_too_big"] = c.upload([WAYPOINTS[2]] * 5000)[1]
        out["upload_bad_lat"] = c.upload([WAYPOINTS[0], (16, rel, (0, 0, 0, 0), 14e6, 0.0, 8.0)])[1]
        out["list_after_bad"] = c.download()[0]
        out["fence_list"] = c.upload([], mission_type=1)[1]
        out["ftp_param"] = ftp_open(c, b"@PARAM/param.pck?withdefaults=1")
        out["ftp_missing"] = ftp_open(c, b"/no/such/file")
        out["upload_again"] = c.upload(WAYPOINTS)[1]
        c.m.mav.mission_set_current_send(1, 1, 2)
        cur = c.until(lambda m: m.get_type() == "MISSION_CURRENT" and m.seq == 2, 3)
        out["set_current"] = (
            None if cur is None else (cur.seq, cur.total, cur.mission_state, cur.mission_mode)
        )
        c.m.mav.mission_set_current_send(1, 1, 1)
        c.m.mav.mission_request_send(1, 1, 2, 0)
        it = c.reply(("MISSION_ITEM", "MISSION_ITEM_INT"))
        out["request_float"] = None if it is None else (it.get_type(), it.seq, round(it.x, 4) != 0)

        c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)
        out["reposition_landed"] = c.command_int(M.MAV_CMD_DO_REPOSITION, rel, (-1, 1, 0, 0), x, y, 8.0)
        c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        out["auto_landed"] = c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, AUTO)
        c.wait_s(4.0)
        out["auto_landed_alt_m"] = round(c.here()[2], 1)
        hb = c.heartbeat()
        out["auto_landed_state"] = None if hb is None else (hb.custom_mode, bool(hb.base_mode & 128))

        c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)
        out["arm"] = c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        out["takeoff"] = c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 8.0)
        c.until(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and m.relative_alt > 7500, 30)

        x, y = c.offset(10.0, 0.0)
        out["reposition_int"] = c.command_int(M.MAV_CMD_DO_REPOSITION, rel, (-1, 1, 0, 0), x, y, 8.0)
        out["reposition_int_s"] = c.reach(10.0, 0.0, 30)
        x, y = c.offset(0.0, 0.0)
        out["reposition_long"] = c.command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, 0, x * 1e-7, y * 1e-7, 8.0)
        out["reposition_long_s"] = c.reach(0.0, 0.0, 20)
        out["reposition_zero"] = c.command_int(M.MAV_CMD_DO_REPOSITION, rel, (-1, 1, 0, 0), 0, 0, 8.0)

        out["reposition_bad_frame"] = c.command_int(M.MAV_CMD_DO_REPOSITION, 1, (-1, 1), x, y, 8.0)

        x, y = c.offset(0.0, 10.0)
        c.m.mav.mission_item_int_send(1, 1, 0, rel, M.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0, 0, x, y, 8.0)
        ack = c.reply(("MISSION_ACK",))
        out["goto_item_int"] = None if ack is None else ack.type
        out["goto_item_int_s"] = c.reach(0.0, 10.0, 20)
        c.m.mav.mission_item_send(
            1, 1, 0, rel, M.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0, 0, *c.offset(0.0, 0.0), 8.0
        )
        ack = c.reply(("MISSION_ACK",))
        out["goto_item_float_ints"] = None if ack is None else ack.type  # lat/lon given as deg*1e7 floats
        lat, lon = (v * 1e-7 for v in c.offset(0.0, 0.0))
        c.m.mav.mission_item_send(1, 1, 0, 3, M.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0, 0, lat, lon, 8.0)
        ack = c.reply(("MISSION_ACK",))
        out["goto_item_float"] = None if ack is None else ack.type
        out["goto_item_float_s"] = c.reach(0.0, 0.0, 20)

        out["change_speed"] = c.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 2.0, -1, 0)
        x, y = c.offset(16.0, 0.0)
        c.command_int(M.MAV_CMD_DO_REPOSITION, rel, (-1, 1, 0, 0), x, y, 8.0)
        top = 0.0
        t0 = c.t_s
        while c.t_s < t0 + 12.0:
            m = c.read()
            if m is not None and m.get_type() == "GLOBAL_POSITION_INT":
                top = max(top, math.hypot(m.vx, m.vy) / 100.0)
        out["change_speed_top_mps"] = round(top, 2)

        c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LOITER)
        x, y = c.offset(0.0, 0.0)
        out["reposition_loiter_no_flag"] = c.command_int(M.MAV_CMD_DO_REPOSITION, rel, (-1, 0), x, y, 8.0)
        out["reposition_loiter_flag"] = c.command_int(M.MAV_CMD_DO_REPOSITION, rel, (-1, 1), x, y, 8.0)
        hb = c.heartbeat()
        out["reposition_loiter_mode"] = None if hb is None else hb.custom_mode
        c.reach(0.0, 0.0, 30)

        out["auto"] = c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, AUTO)
        reached, current = [], []
        t0 = c.t_s
        down = None
        while c.t_s < t0 + 90.0 and down is None:
            m = c.read()
            if m is None:
                continue
            if m.get_type() == "MISSION_ITEM_REACHED" and m.seq not in reached:
                reached.append(m.seq)
            if m.get_type() == "MISSION_CURRENT" and m.seq not in current:
                current.append(m.seq)
            if m.get_type() == "HEARTBEAT" and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED:
                down = round(c.t_s - t0, 1)
        out["auto_reached"], out["auto_current"], out["auto_landed_s"] = reached, current, down
        out["auto_end_ned"] = tuple(round(v, 1) for v in c.ned())

        # MISSION_START on the ground: AUTO, and its takeoff lifts off without RC throttle
        c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)
        c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        out["mission_start"] = c.command(M.MAV_CMD_MISSION_START, 0, 0)
        up = c.until(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and m.relative_alt > 3000, 15)
        out["mission_start_climbs"] = up is not None
        hb = c.heartbeat()
        out["mission_start_mode"] = None if hb is None else hb.custom_mode
        c.command(M.MAV_CMD_NAV_LAND)
        out["texts"] = [t for _, t in c.texts]
    finally:
        c.close()
    return out
