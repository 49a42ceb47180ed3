"""One scripted MAVLink conversation with an ArduCopter-like vehicle, and what it answered.

:func:`converse` plays the same script against real ArduCopter SITL and against the bridge's
emulation (``sim-bridge vehicles``), so that a test can put the two transcripts side by side:
stream requests, parameters, modes, arming before and after the EKF is ready, DISARM_DELAY,
takeoff, velocity and position setpoints, GUID_TIMEOUT, a bad command, LAND. Every wait is on
the vehicle's own clock (``time_boot_ms``), so both may run at any speed-up.
"""

from __future__ import annotations

import collections
import math
import os
import time
from typing import Any

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

mavutil.set_dialect("ardupilotmega")
M = mavutil.mavlink

GUIDED, LAND = 4, 9
STREAMS = {"ATTITUDE": 10.0, "LOCAL_POSITION_NED": 10.0, "EKF_STATUS_REPORT": 2.0, "SYSTEM_TIME": 2.0}
"""Messages requested by MAV_CMD_SET_MESSAGE_INTERVAL and the rates asked (Hz of vehicle time)."""
EKF_READY = 0x33F


class Conversation:
    """A pymavlink client that keeps the vehicle's clock and counts what arrives."""

    def __init__(self, url: str, wall_limit_s: float = 300.0) -> None:
        self.m = mavutil.mavlink_connection(
            url, source_system=245, source_component=190, retries=100, reconnect_delay=0.2
        )
        self.t_ms: int | None = None
        self.texts: list[tuple[int | None, str]] = []
        self.counts: collections.Counter[str] = collections.Counter()
        self.last: dict[str, Any] = {}
        self.wall_end = time.monotonic() + wall_limit_s

    def read(self) -> Any:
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
            self.texts.append((self.t_ms, msg.text))
        return msg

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
        self.m.mav.command_long_send(1, 1, cmd, 0, *p)
        ack = self.until(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd, 3.0)
        return None if ack is None else ack.result

    def heartbeat(self, cond=lambda hb: True, vehicle_s: float = 5.0) -> Any:
        return self.until(lambda m: m.get_type() == "HEARTBEAT" and cond(m), vehicle_s)

    def armed(self) -> bool:
        hb = self.last.get("HEARTBEAT")
        return bool(hb and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    def setpoint(self, type_mask: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0)) -> None:
        self.m.mav.set_position_target_local_ned_send(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, type_mask, *pos, *vel, 0, 0, 0, 0, 0
        )

    def speed(self) -> float:
        lp = self.last["LOCAL_POSITION_NED"]
        return math.hypot(lp.vx, lp.vy)

    def texts_after(self, n: int) -> list[str]:
        """The STATUSTEXTs that arrived after the first ``n``."""
        return [text for _, text in self.texts[n:]]

    def close(self) -> None:
        self.m.close()


def converse(url: str) -> dict[str, Any]:
    """Play the script against the vehicle at ``url``; its answers, by step."""
    c = Conversation(url)
    out: dict[str, Any] = {}
    try:
        hb = c.heartbeat(vehicle_s=30)
        out["heartbeat"] = (hb.type, hb.autopilot, hb.custom_mode, bool(hb.base_mode & 1))
        for _ in range(3):  # three heartbeats: about 3 vehicle seconds before any request
            c.heartbeat()
        out["unrequested"] = sorted(k for k in c.counts if k not in ("HEARTBEAT", "STATUSTEXT"))

        out["interval"] = {
            name: c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, getattr(M, f"MAVLINK_MSG_ID_{name}"), 1e6 / hz)
            for name, hz in STREAMS.items()
        }
        out["interval_unknown_id"] = c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1e5)
        out["bad_command"] = c.command(31010)  # MAV_CMD_USER_1: no vehicle implements it

        c.m.mav.param_request_read_send(1, 1, b"GUID_TIMEOUT", -1)
        pv = c.until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "GUID_TIMEOUT", 3)
        out["param_read"] = None if pv is None else pv.param_value
        c.m.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 3.0, M.MAV_PARAM_TYPE_REAL32)
        pv = c.until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "GUID_TIMEOUT", 3)
        out["param_set_echo"] = None if pv is None else pv.param_value
        c.m.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32)
        pv = c.until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "NO_SUCH_PARAM", 2)
        out["param_set_unknown_echo"] = pv is not None
        c.m.mav.param_request_list_send(1, 1)
        pv = c.until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_index == 0, 3)
        out["param_count"] = None if pv is None else pv.param_count

        mode_ack = c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)
        shown = c.heartbeat(lambda h: h.custom_mode == GUIDED)
        out["mode_guided"] = (mode_ack, shown is not None)
        out["mode_unknown"] = c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 42)

        n = len(c.texts)
        result = c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        c.wait_s(0.5)
        out["arm_before_ready"] = (result, [t for t in c.texts_after(n) if "Arm" in t][:1])
        ready = c.until(
            lambda m: m.get_type() == "EKF_STATUS_REPORT" and m.flags & EKF_READY == EKF_READY, 120
        )
        out["ekf_ready_s"] = None if ready is None else round(c.t_s, 1)

        c.counts.clear()
        t0 = c.t_s
        c.wait_s(4.0)
        out["rates_hz"] = {name: round(c.counts[name] / (c.t_s - t0), 1) for name in STREAMS}

        out["arm"] = c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        c.heartbeat(lambda h: h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        armed_at = c.t_s
        disarmed = c.heartbeat(lambda h: not h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 20)
        out["disarm_delay_s"] = None if disarmed is None else round(c.t_s - armed_at, 1)

        out["arm_again"] = c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        c.heartbeat(lambda h: h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        out["takeoff"] = c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
        t0 = c.t_s
        up = c.until(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < -4.5, 30)
        out["takeoff_s"] = None if up is None else round(c.t_s - t0, 1)
        c.wait_s(2.0)

        # velocity: 2 m/s north streamed at 5 Hz for 3 s, then silence until GUID_TIMEOUT stops it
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

        lp = c.last["LOCAL_POSITION_NED"]
        target = (lp.x - 4.0, lp.y, lp.z)
        c.setpoint(3576, pos=target)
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
        shown = c.heartbeat(lambda h: h.custom_mode == LAND)
        down = c.heartbeat(lambda h: not h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 40)
        out["land"] = (land, shown is not None, down is not None)
    finally:
        c.close()
    return out
