"""A scripted MAVLink autopilot endpoint: for the benchmark and for protocol tests.

Not a simulator (``sim-bridge vehicles`` is the simulated vehicle): it answers the checklist's
commands as ArduPilot Copter does at the message level (COMMAND_ACK per command, mode and
armed flag in HEARTBEAT, EKF_STATUS_REPORT flags, altitude after takeoff) and streams
LOCAL_POSITION_NED with a vehicle clock that advances ``step_ms`` per message, so that a
benchmark can run decisions back to back. Scripted answers (``script``) make it refuse,
delay or ignore chosen commands, which the sim-bridge vehicles never do on purpose.

It runs in its own process (:func:`serve` via multiprocessing "spawn") so that timing it
does not compete for the measured process's interpreter lock.
"""

from __future__ import annotations

import contextlib
import os
import random
import socket
import time
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from flightlink.mavlink_session import EKF_REQUIRED, load_signing_key  # noqa: E402


@dataclass
class Script:
    """How the scripted autopilot behaves."""

    step_ms: int = 50
    """Vehicle-clock advance per LOCAL_POSITION_NED."""
    period_wall_s: float = 0.05
    """Wall time between LOCAL_POSITION_NED messages."""
    answers: dict[int, list[tuple[int, str]]] = field(default_factory=dict)
    """MAV_CMD -> results to give the first tries, with a STATUSTEXT each ('' for none); then ACCEPTED.
    A result of -1 means: send no ACK at all for that try."""
    signing_key: str | None = None
    """Require signed messages (and sign ours) with this key file."""
    garbage_every: int = 0
    """Inject this many random bytes before every 10th message (0: none)."""
    duration_wall_s: float = 60.0
    """Exit after this long."""
    px4: bool = False
    """Behave like PX4 instead: PX4 mode packing (main << 16 | sub << 24), HOME_POSITION
    and SYS_STATUS's pre-arm bit instead of EKF_STATUS_REPORT, OFFBOARD refused unless setpoints have streamed for 1 s,
    and no takeoff command: an armed OFFBOARD vehicle goes to the position setpoint's altitude.
    As real PX4 v1.15, the pre-arm bit stays unhealthy while it is disarmed in OFFBOARD with no
    setpoint in the last second (its checks include the mode's)."""
    start_mode: int = 0
    """HEARTBEAT.custom_mode at start (e.g. :data:`PX4_OFFBOARD`: left so by an earlier run)."""
    faults: dict[int, str] = field(default_factory=dict)
    """LOCAL_POSITION_NED number, counted from the first setpoint received (the flight's start),
    -> a fault injected there: ``nan`` (that message's position is NaN), ``clock_max`` (that
    message's time_boot_ms is 2^32 - 1), ``clock_back`` (the clock steps back 60 s for good),
    ``position_off`` (LOCAL_POSITION_NED stops while HEARTBEAT goes on, as after a third party's
    SET_MESSAGE_INTERVAL(32, -1), until it is asked for again), ``position_dead`` (stops for good),
    ``origin_moves`` (GPS_GLOBAL_ORIGIN, sent unasked, moves 1 m north for good: an EKF origin reset)."""
    start_ms: int = 0
    """The vehicle clock's first value (a clock that can step back 60 s starts later)."""
    gps_origin_e7: tuple[int, int, int] | None = None
    """GPS_GLOBAL_ORIGIN (latitude, longitude 1e-7 deg, altitude mm AMSL) answered to
    MAV_CMD_REQUEST_MESSAGE after its ACK, as ArduCopter does; None: the request is ACKed, no origin sent."""
    drift_north_m_per_s: float = 0.0
    """LOCAL_POSITION_NED's north grows at this rate of vehicle time (a vehicle that drifts,
    whatever it is told)."""
    rangefinder_m: float | None = None
    """With every LOCAL_POSITION_NED, a downward DISTANCE_SENSOR (range 0.1-40 m) reading this
    many metres, whatever the altitude: the ground nearer than the position estimate says."""


PX4_OFFBOARD = 6 << 16


def serve(port: int, script: Script, events: Any = None) -> None:
    """Accept one client on 127.0.0.1:``port`` and play the autopilot until the client leaves.

    ``events`` (a multiprocessing queue, optional) receives ``(name, time.time(), detail)``:
    ``first_heartbeat`` when the client's first HEARTBEAT arrives, ``setpoint`` per
    SET_POSITION_TARGET_LOCAL_NED (with its type mask and values), ``command`` per COMMAND_LONG.
    """
    server = socket.create_server(("127.0.0.1", port))
    server.settimeout(script.duration_wall_s)
    try:
        conn, _ = server.accept()
    except TimeoutError:
        return
    conn.setblocking(False)
    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    class _Out:
        def write(self, buf: bytes) -> None:
            with contextlib.suppress(OSError):
                conn.sendall(buf)

    mav = mavlink.MAVLink(_Out(), srcSystem=1, srcComponent=1)
    mav.robust_parsing = True
    if script.signing_key:
        mav.signing.secret_key = load_signing_key(script.signing_key)
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)  # 10 us units since 2015
    state = {
        "mode": script.start_mode,
        "armed": False,
        "z": 0.0,
        "t_ms": script.start_ms,
        "position_on": True,
    }
    tries: dict[int, int] = {}
    seen_heartbeat = False
    end = time.monotonic() + script.duration_wall_s
    next_send = time.monotonic()
    n_sent = 0
    rng = random.Random(0)

    def emit(name: str, detail: Any = None) -> None:
        if events is not None:
            events.put((name, time.time(), detail))

    while time.monotonic() < end:
        now = time.monotonic()
        if now >= next_send:
            next_send = max(next_send + script.period_wall_s, now - 2 * script.period_wall_s)  # no bursts
            state["t_ms"] += script.step_ms
            if script.garbage_every and n_sent % 10 == 0:
                _Out().write(bytes(rng.randrange(256) for _ in range(script.garbage_every)))
            state["since_heartbeat_ms"] = state.get("since_heartbeat_ms", 0) + script.step_ms
            if n_sent % 10 == 0 or state["since_heartbeat_ms"] >= 1000:  # and at least 1 Hz of vehicle time
                state["since_heartbeat_ms"] = 0
                base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                    mavlink.MAV_MODE_FLAG_SAFETY_ARMED if state["armed"] else 0
                )
                autopilot = mavlink.MAV_AUTOPILOT_PX4 if script.px4 else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
                mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, autopilot, base, state["mode"], 4)
                if script.px4:
                    mav.home_position_send(0, 0, 0, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
                    unstreamed = now - state.get("last_setpoint", -1e9) > 1.0
                    offboard_unfed = state["mode"] == PX4_OFFBOARD and not state["armed"] and unstreamed
                    prearm = 0 if offboard_unfed else mavlink.MAV_SYS_STATUS_PREARM_CHECK
                    mav.sys_status_send(0, 0, prearm, 0, 0, -1, -1, 0, 0, 0, 0, 0, 0)
                else:
                    mav.ekf_status_report_send(EKF_REQUIRED, 0, 0, 0, 0, 0)
            fault = None
            if "first_setpoint" in state:
                state["n_flying"] = state.get("n_flying", -1) + 1
                fault = script.faults.get(state["n_flying"])
            if fault == "clock_back":
                state["t_ms"] -= 60_000
            elif fault == "origin_moves" and script.gps_origin_e7 is not None:
                lat, lon, alt = script.gps_origin_e7
                script.gps_origin_e7 = (lat + 90, lon, alt)  # 90e-7 deg: 1.0 m north
                mav.gps_global_origin_send(*script.gps_origin_e7, 0)
            elif fault in ("position_off", "position_dead"):
                state["position_on"], state["position_dead"] = False, fault == "position_dead"
            t_ms = 2**32 - 1 if fault == "clock_max" else state["t_ms"]
            x = float("nan") if fault == "nan" else script.drift_north_m_per_s * state["t_ms"] / 1000.0
            if state["position_on"]:
                mav.local_position_ned_send(t_ms, x, 0.0, state["z"], 0.0, 0.0, 0.0)
            if script.rangefinder_m is not None:
                cm = round(script.rangefinder_m * 100)
                mav.distance_sensor_send(t_ms, 10, 4000, cm, 0, 0, mavlink.MAV_SENSOR_ROTATION_PITCH_270, 0)
            n_sent += 1
        try:
            data = conn.recv(65536)
            if not data:
                break
        except BlockingIOError:
            time.sleep(min(max(next_send - time.monotonic(), 0.0), 0.001))
            continue
        except OSError:
            break
        for msg in mav.parse_buffer(data) or []:
            kind = msg.get_type()
            if kind == "HEARTBEAT" and not seen_heartbeat:
                seen_heartbeat = True
                emit("first_heartbeat")
            elif kind == "SET_POSITION_TARGET_LOCAL_NED":
                emit("setpoint", (msg.type_mask, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz))
                state.setdefault("first_setpoint", time.monotonic())
                state["last_setpoint"] = time.monotonic()
                offboard = script.px4 and state["mode"] == PX4_OFFBOARD
                if offboard and state["armed"] and msg.type_mask == 3576:
                    state["z"] = msg.z  # (the scripted vehicle jumps to the target altitude)
            elif kind == "COMMAND_LONG":
                emit("command", msg.command)
                _answer(mav, msg, state, tries, script)
    conn.close()
    server.close()


def _answer(mav: Any, msg: Any, state: dict, tries: dict[int, int], script: Script) -> None:
    """COMMAND_LONG -> scripted result or ACCEPTED (with the state change it implies)."""
    cmd = msg.command
    n = tries.get(cmd, 0)
    tries[cmd] = n + 1
    planned = script.answers.get(cmd, [])
    if n < len(planned):
        result, text = planned[n]
        if text:
            mav.statustext_send(mavlink.MAV_SEVERITY_CRITICAL, text.encode())
        if result >= 0:
            mav.command_ack_send(cmd, result)
        if result != mavlink.MAV_RESULT_IN_PROGRESS:
            return
    lp = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL and msg.param1 == lp and not state.get("position_dead"):
        state["position_on"] = msg.param2 > 0
    if cmd == mavlink.MAV_CMD_DO_SET_MODE:
        mode = (int(msg.param2) << 16 | int(msg.param3) << 24) if script.px4 else int(msg.param2)
        streamed = time.monotonic() - state.get("first_setpoint", time.monotonic())
        if script.px4 and mode == PX4_OFFBOARD and streamed < 1.0:
            mav.statustext_send(
                mavlink.MAV_SEVERITY_CRITICAL, b"Switching to Offboard is currently not available"
            )
            mav.command_ack_send(cmd, mavlink.MAV_RESULT_DENIED)
            return
        state["mode"] = mode
    elif cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
        state["armed"] = msg.param1 == 1
    elif cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
        if script.px4:  # not the offboard way up
            mav.command_ack_send(cmd, mavlink.MAV_RESULT_UNSUPPORTED)
            return
        state["z"] = -msg.param7
    mav.command_ack_send(cmd, mavlink.MAV_RESULT_ACCEPTED)
    origin = mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
    if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE and msg.param1 == origin and script.gps_origin_e7 is not None:
        mav.gps_global_origin_send(*script.gps_origin_e7, 0)
