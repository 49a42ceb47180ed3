"""One simulated vehicle behind a MAVLink 2 endpoint that behaves like ArduPilot Copter 4.7.

What an onboard process sees here is what it would see on ArduCopter SITL (docs/sim_bridge.md), so a
client written against the bridge works on the real autopilot:

- TCP server (ArduPilot SITL's serial0: port 5760 + 10 i), any number of clients at once, a
  client may connect late or reconnect (:mod:`sim_bridge.mavlink_link`). Only HEARTBEAT (1 Hz)
  is sent until a client asks for streams with MAV_CMD_SET_MESSAGE_INTERVAL or
  REQUEST_DATA_STREAM; rates belong to the client that asked. COMMAND_ACKs and replies go to
  the client that sent the command.
- Modes (custom_mode): STABILIZE 0, AUTO 3, GUIDED 4, LOITER 5, RTL 6, LAND 9, by SET_MODE (acked with
  command id 11, as ArduPilot does) or MAV_CMD_DO_SET_MODE. AUTO, GUIDED, LOITER and RTL need a
  position estimate ("Mode change to GUIDED failed: requires position"); GUIDED is accepted
  while disarmed once the EKF is ready.
- Arming (MAV_CMD_COMPONENT_ARM_DISARM) is refused with MAV_RESULT_FAILED and a
  "PreArm: ..." STATUSTEXT until the EKF is ready (EKF_STATUS_REPORT flags; ready after
  ``ekf_ready_s`` of vehicle time); param2 = 2989 forces it, as on ArduPilot. Disarming in the
  air is refused unless param2 = 21196. An armed vehicle that stays landed for DISARM_DELAY
  seconds disarms itself.
- MAV_CMD_NAV_TAKEOFF (param7 = altitude above home, m) fails when disarmed, not in a mode with
  user takeoff (GUIDED), already flying, or below the current altitude. MAV_CMD_NAV_LAND
  switches to LAND. Unknown commands: MAV_RESULT_UNSUPPORTED.
- SET_POSITION_TARGET_LOCAL_NED is handled exactly like ArduCopter's
  ``handle_message_set_position_target_local_ned``: ignored outside GUIDED; frames LOCAL_NED,
  LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED; position, velocity, position+velocity or
  acceleration by the ignore bits (3576, 3527, 3520, ...); force set with acceleration, an
  unsupported frame, any other combination, or a used field that is not sane (not finite, a
  velocity or acceleration above 1000 as in ArduCopter's ``sane_vel_or_acc_vector``, a position
  beyond :data:`MAX_TARGET_M`, a yaw beyond 2 pi) "stops" the vehicle (``mode_guided.init(true)``:
  hold where it is). No COMMAND_ACK: it is not a command. Acceleration targets are limited
  to what the position controller may command; a yaw rate to the vehicle's maximum.
  Position targets hold indefinitely; velocity and acceleration targets (and any yaw rate)
  expire after GUID_TIMEOUT seconds of vehicle time, after which the vehicle brakes and holds.
- Ground-station commands and missions (:mod:`sim_bridge.mavlink_mission`): DO_REPOSITION,
  MISSION_ITEM(_INT) guided "fly to", the mission protocol, AUTO, MISSION_START;
  DO_CHANGE_SPEED sets GUIDED's or AUTO's speed until the next mode change; MAVFTP is refused
  at once (no files), so a GCS lists parameters with the parameter protocol.
- Parameters over the parameter protocol: SYSID_THISMAV, GUID_TIMEOUT, DISARM_DELAY, FENCE_*,
  WPNAV_SPEED*, RTL_ALT, LAND_SPEED, ANGLE_MAX, each with ArduPilot's documented range
  (:data:`PARAM_RANGES`); a PARAM_SET outside it is refused with the old value echoed.
  SYSID_THISMAV takes effect on restart, as on ArduPilot.
- Commands with a parameter that is not a number the command can use (NaN where an integer is
  needed, an altitude beyond :data:`MAX_TARGET_M`) are refused with MAV_RESULT_DENIED.
- MAVLink 2 signing (``signing_key``): every incoming message must carry a valid signature,
  unsigned and forged ones are dropped; outgoing messages are signed (:mod:`sim_bridge.mavlink_link`).
- Malformed bytes, garbage and half messages are parsed away and never stop the vehicle.

The MAVLink side is in two modules: :mod:`sim_bridge.mavlink_link` (clients, per-client
streams, signing, who gets which reply) and :mod:`sim_bridge.mavlink_messages` (the messages
built from this vehicle's state). All MAVLink timestamps are vehicle (simulated) time since
the fleet started. The local NED origin is the world origin (GPS_GLOBAL_ORIGIN, sent to every
client once the EKF is ready, as ArduCopter announces its EKF origin, and on request);
HOME_POSITION is where the vehicle stood when it armed first.
"""

from __future__ import annotations

import logging
import math
import os
import random
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from sim_bridge.airframe import (  # noqa: E402
    SKID_HEIGHT_M,
    Airframe,
    Controller,
    ControllerGains,
    Setpoint,
)
from sim_bridge.mavlink_link import MavlinkEndpoint, PortInUseError  # noqa: E402, F401  (PortInUseError: re-exported)
from sim_bridge.mavlink_messages import (  # noqa: E402, F401  (RAY_ORIENTATIONS: re-exported)
    BUILDERS,
    RAY_ORIENTATIONS,
    STREAM_GROUPS,
    M,
    MavMessages,
    as_list,
    ftp_nak,
    ray_orientation,
)
from sim_bridge.mavlink_mission import (  # noqa: E402, F401  (MAX_TARGET_M: re-exported)
    AUTO,
    GUIDED,
    MAX_SPEED_MPS,
    MAX_TARGET_M,
    Missions,
)
from sim_bridge.mavlink_params import (  # noqa: E402, F401  (PARAM_RANGES, ParamError, default_params: re-exported)
    INT_PARAMS,
    PARAM_RANGES,
    ParamError,
    default_params,
    param_refusal,
)
from uavlds.keyfile import KeyFileError, read_key_file  # noqa: E402

log = logging.getLogger(__name__)

STABILIZE, LOITER, RTL, LAND = 0, 5, 6, 9
MODE_NAMES = {
    STABILIZE: "STABILIZE",
    AUTO: "AUTO",
    GUIDED: "GUIDED",
    LOITER: "LOITER",
    RTL: "RTL",
    LAND: "LAND",
}
POSITION_MODES = {AUTO, GUIDED, LOITER, RTL}
ARMABLE_MODES = {STABILIZE, GUIDED, LOITER}

SYSID_BASE_PORT = 5760
FORCE_ARM_MAGIC = 2989
FORCE_DISARM_MAGIC = 21196

POS_IGNORE = 0b111
VEL_IGNORE = 0b111 << 3
ACC_IGNORE = 0b111 << 6
FORCE_SET = 1 << 9
YAW_IGNORE = 1 << 10
YAW_RATE_IGNORE = 1 << 11
HOLD_MASK = VEL_IGNORE | ACC_IGNORE | YAW_IGNORE | YAW_RATE_IGNORE
"""3576: what POSITION_TARGET_LOCAL_NED reports while GUIDED holds a position."""
BRAKE_ACCEL_MSS = 2.5
SUPPORTED_FRAMES = {
    mavlink.MAV_FRAME_LOCAL_NED,
    mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
    mavlink.MAV_FRAME_BODY_NED,
    mavlink.MAV_FRAME_BODY_OFFSET_NED,
}


SANE_VEL_ACC = 1000.0
"""ArduCopter's ``sane_vel_or_acc_vector``: a velocity (m/s) or acceleration (m/s^2) component above it is refused."""
_GAINS = ControllerGains()
ACCEL_XY_MAX_MSS = _GAINS.accel_xy_max_mss
"""A setpoint's horizontal acceleration is limited to what the position controller commands (5 m/s^2)."""
ACCEL_Z_MAX_MSS = 2.5
"""...and its vertical acceleration to what the altitude loop commands (the z sqrt controller's 2.5 m/s^2)."""
YAW_RATE_MAX_RPS = _GAINS.yaw_rate_max_rps
"""A setpoint's yaw rate is limited to the attitude controller's (90 deg/s)."""


def _finite_int(x: float) -> int | None:
    """``int(x)`` for a command parameter (a float on the wire), None when it is not finite."""
    return int(x) if math.isfinite(x) else None


def load_signing_key(path: str | Path) -> bytes:
    """32-byte MAVLink signing key from a file (:mod:`uavlds.keyfile`: 64 hex digits or a
    passphrase, MAVProxy's ``signing setup PASSPHRASE`` convention)."""
    try:
        return read_key_file(path, "signing key")
    except KeyFileError as exc:
        raise SigningKeyError(str(exc)) from None


class SigningKeyError(ValueError):
    """The signing key file cannot be used."""

    user_error = True


@dataclass
class GuidedTarget:
    """GUIDED's current target (NED, SI). ``kind``: takeoff, pos, posvel, vel, accel, brake, hold."""

    kind: str = "hold"
    pos: tuple[float, float, float] | None = None
    vel: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float | None = None
    yaw_rate: float = 0.0
    type_mask: int = HOLD_MASK
    """As POSITION_TARGET_LOCAL_NED reports it: the client's mask, or 3576 while holding a position."""
    updated_s: float = 0.0


class MavlinkVehicle:
    """ArduCopter-like behaviour of one airframe, served on ``port`` (TCP, ``bind`` address).

    Call :meth:`poll` to service the sockets (cheap when idle) and :meth:`tick` once per control
    period with the vehicle time; the airframe is stepped by the caller (the fleet, in
    lock-step). ``ray_source(pos_ned_m) -> 9 distances in m or None`` feeds DISTANCE_SENSOR.
    """

    def __init__(
        self,
        index: int,
        airframe: Airframe,
        port: int,
        bind: str = "127.0.0.1",
        signing_key: bytes | None = None,
        ekf_ready_s: float = 5.0,
        ray_source: Callable[[tuple[float, float, float]], list[float] | None] | None = None,
        ray_max_m: float = 5.0,
        params: dict[str, float] | None = None,
        wall_clock_epoch_s: float = 0.0,
        noise: SensorNoise | None = None,
    ) -> None:
        self.index = index
        self.airframe = airframe
        self.controller = Controller()
        self.params = default_params(index)
        for name, value in (params or {}).items():
            if name not in self.params:
                raise ParamError(f"unknown parameter {name} (known: {', '.join(self.params)})")
            if why := param_refusal(name, value):
                raise ParamError(f"parameter {why}")
            self.params[name] = value
        self.sysid = int(self.params["SYSID_THISMAV"])
        self.ekf_ready_s = ekf_ready_s
        self.ray_source = ray_source
        self.ray_max_m = ray_max_m
        self.epoch_s = wall_clock_epoch_s
        self.noise = noise or SensorNoise()
        self._noise_rng = random.Random(self.noise.seed * 1000 + index)
        self._pos_err = [0.0, 0.0, 0.0]
        self.reported_pos_ned_m = airframe.state.pos_ned_m
        self.reported_vel_ned_mps = airframe.state.vel_ned_mps
        self.time_s = 0.0
        self.mode = STABILIZE
        self.armed = False
        self.landed = True
        self.guided = GuidedTarget()
        self.loiter_pos: tuple[float, float, float] | None = None
        self.rtl_stage = ""
        self._rtl_d = 0.0
        self.home_ned_m = airframe.state.pos_ned_m
        self.home_set = False
        self.origin_sent = False
        """GPS_GLOBAL_ORIGIN announced to every client (once the EKF is ready, as ArduCopter does
        when it sets its EKF origin)."""
        self.fence_breached = False
        self._landed_since: float | None = 0.0
        self._armed_landed_since: float | None = None
        self.speed_override: dict[str, float] = {}
        """DO_CHANGE_SPEED's limits (Setpoint keyword -> m/s) until the next mode change."""
        self.missions = Missions(self)
        self._after_ack: list[Callable[[MavlinkVehicle], MavMessages]] = []
        self._next_heartbeat = 0.0
        self.link = MavlinkEndpoint(self.sysid, port, self.handle, bind, signing_key, name=f"vehicle {index}")
        self.port = self.link.port
        self.stats = self.link.stats
        self.mav = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=1)
        """Builds messages (``*_encode``); the link packs and signs them per client."""
        self.controller.reset(airframe.state.euler_rad[2])

    def poll(self) -> None:
        """Accept new clients and handle what arrived (see :meth:`MavlinkEndpoint.poll`)."""
        self.link.poll()

    def close(self) -> None:
        self.link.close()

    # ------------------------------------------------------------------ helpers
    @property
    def time_boot_ms(self) -> int:
        return int(self.time_s * 1000.0) & 0xFFFFFFFF

    @property
    def ekf_ready(self) -> bool:
        return self.time_s >= self.ekf_ready_s

    @property
    def in_position_mode(self) -> bool:
        """GUIDED, LOITER or RTL: HEARTBEAT shows MAV_MODE_FLAG_GUIDED_ENABLED."""
        return self.mode in POSITION_MODES

    def send(self, msg: mavlink.MAVLink_message) -> None:
        """To every client."""
        self.link.send(msg)

    def text(self, severity: int, text: str) -> None:
        log.info("vehicle %d: %s", self.index, text)
        self.send(self.mav.statustext_encode(severity, text.encode()[:50]))

    def ack(self, command: int, result: int, msg: mavlink.MAVLink_message) -> None:
        """COMMAND_ACK to the command's sender only, addressed to it (as ArduPilot fills it in)."""
        self.link.reply(
            self.mav.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        )

    def _for_me(self, msg: mavlink.MAVLink_message) -> bool:
        """Addressed to this autopilot (or broadcast): target system and component, where present."""
        system = getattr(msg, "target_system", 0)
        component = getattr(msg, "target_component", 0)
        return system in (0, self.sysid) and component in (0, M.MAV_COMP_ID_AUTOPILOT1)

    # ------------------------------------------------------------------ incoming
    def handle(self, msg: mavlink.MAVLink_message) -> None:
        """Dispatch one incoming message (already signature-checked); replies go to its sender."""
        t = msg.get_type()
        if t == "HEARTBEAT" or not self._for_me(msg):
            return
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            try:
                result = self.command(msg.command, msg)
            except Exception as exc:  # a command this code did not foresee still gets its answer
                log.warning(
                    "vehicle %d: command %d failed: %s: %s", self.index, msg.command, type(exc).__name__, exc
                )
                result = M.MAV_RESULT_FAILED
                self._after_ack.clear()
            self.ack(msg.command, result, msg)
            for build in self._after_ack:  # requested messages follow the ACK, as on ArduPilot
                for m in as_list(build(self)):
                    self.link.reply(m)
            self._after_ack.clear()
        elif t == "SET_MODE":
            if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                result = M.MAV_RESULT_ACCEPTED if self.set_mode(msg.custom_mode) else M.MAV_RESULT_FAILED
            else:
                result = M.MAV_RESULT_DENIED
            self.ack(M.MAVLINK_MSG_ID_SET_MODE, result, msg)
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            self.set_position_target(msg)
        elif t == "REQUEST_DATA_STREAM":
            ids = STREAM_GROUPS.get(msg.req_stream_id, ())
            for mid in ids:
                self.set_interval(
                    mid, 1.0 / msg.req_message_rate if msg.start_stop and msg.req_message_rate else -1
                )
        elif t.startswith("MISSION_"):
            self.missions.handle(msg)
        elif t == "FILE_TRANSFER_PROTOCOL":  # no files: a NAK at once, so a GCS falls back to PARAM_*
            self.link.reply(ftp_nak(self, msg))
        elif t == "PARAM_REQUEST_LIST":
            for name in self.params:
                self.link.reply(self._param_value(name))
        elif t == "PARAM_REQUEST_READ":
            names = list(self.params)
            name = _param_name(msg.param_id)
            if 0 <= msg.param_index < len(names):
                name = names[msg.param_index]
            if name in self.params:
                self.link.reply(self._param_value(name))
        elif t == "PARAM_SET":
            self.set_param(_param_name(msg.param_id), msg.param_value)

    def set_param(self, name: str, value: float) -> None:
        """PARAM_SET: within the parameter's range it is set and every client hears the new
        value; outside it is refused, the sender hears the old value and why (as ArduPilot
        answers a refused write). Unknown names are ignored."""
        if name not in self.params:
            return
        if why := param_refusal(name, value):
            self.text(M.MAV_SEVERITY_WARNING, f"Param write denied: {why}")
            self.link.reply(self._param_value(name))
            return
        self.params[name] = float(round(value)) if name in INT_PARAMS else float(value)
        self.send(self._param_value(name))

    def _param_value(self, name: str) -> mavlink.MAVLink_message:
        ptype = M.MAV_PARAM_TYPE_INT8 if name in INT_PARAMS else M.MAV_PARAM_TYPE_REAL32
        index = list(self.params).index(name)
        return self.mav.param_value_encode(name.encode(), self.params[name], ptype, len(self.params), index)

    def command(self, cmd: int, msg: mavlink.MAVLink_message) -> int:
        """Execute a COMMAND_LONG/INT; returns the MAV_RESULT to ack.

        A parameter the command needs that is not a usable number (NaN where an integer or an
        altitude is needed) is MAV_RESULT_DENIED, before anything changes.
        """
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = _finite_int(msg.param2)
            if msg.param1 == 1:
                return self.arm(force=force == FORCE_ARM_MAGIC)
            if msg.param1 == 0:
                return self.disarm(force=force == FORCE_DISARM_MAGIC)
            return M.MAV_RESULT_DENIED
        if cmd == M.MAV_CMD_DO_SET_MODE:
            base, mode = _finite_int(msg.param1), _finite_int(msg.param2)
            if base is None or mode is None or not base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return M.MAV_RESULT_DENIED
            return M.MAV_RESULT_ACCEPTED if self.set_mode(mode) else M.MAV_RESULT_FAILED
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            alt = float(msg.z if msg.get_type() == "COMMAND_INT" else msg.param7)
            if not (math.isfinite(alt) and abs(alt) <= MAX_TARGET_M):
                return M.MAV_RESULT_DENIED
            return M.MAV_RESULT_ACCEPTED if self.takeoff(alt) else M.MAV_RESULT_FAILED
        if cmd == M.MAV_CMD_DO_REPOSITION:
            return self.missions.reposition(msg)
        if cmd == M.MAV_CMD_MISSION_START:  # AUTO, and a takeoff item may lift off without RC throttle
            if not self.set_mode(AUTO):
                return M.MAV_RESULT_FAILED
            if self.armed and self.landed and self.missions.taking_off:
                self._lift_off()
            return M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            kind = _finite_int(msg.param1)
            if kind is None or not math.isfinite(msg.param2):
                return M.MAV_RESULT_DENIED
            if self.mode not in (GUIDED, AUTO) or not 0.0 < msg.param2 <= MAX_SPEED_MPS:
                return M.MAV_RESULT_FAILED
            self.change_speed(kind, msg.param2)
            return M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_NAV_LAND:
            return M.MAV_RESULT_ACCEPTED if self.set_mode(LAND) else M.MAV_RESULT_FAILED
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return M.MAV_RESULT_ACCEPTED if self.set_mode(RTL) else M.MAV_RESULT_FAILED
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid, interval_us = _finite_int(msg.param1), msg.param2
            if mid is None or not math.isfinite(interval_us) or mid not in BUILDERS:
                return (
                    M.MAV_RESULT_DENIED
                )  # an unknown message id: as ArduCopter 4.7 SITL (test_conformance.py)
            if interval_us == 0:
                interval = _DEFAULT_INTERVAL_S
            elif interval_us < 0:
                interval = -1.0
            else:
                interval = interval_us * 1e-6
            self.set_interval(mid, interval)
            return M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            mid = _finite_int(msg.param1)
            if mid is None:
                return M.MAV_RESULT_DENIED
            if mid not in BUILDERS:
                return M.MAV_RESULT_FAILED
            self._after_ack.append(BUILDERS[mid])
            return M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._after_ack.append(BUILDERS[M.MAVLINK_MSG_ID_AUTOPILOT_VERSION])
            return M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_GET_HOME_POSITION:
            self._after_ack.append(BUILDERS[M.MAVLINK_MSG_ID_HOME_POSITION])
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_UNSUPPORTED

    def fly_to(self, pos_ned_m: tuple[float, float, float]) -> None:
        """A GCS's "fly to" (DO_REPOSITION, MISSION_ITEM current = 2): GUIDED's position target."""
        self.guided = GuidedTarget(kind="pos", pos=pos_ned_m, updated_s=self.time_s)

    def change_speed(self, kind: int, speed_mps: float) -> None:
        """DO_CHANGE_SPEED (command or mission item): param1 0/1 horizontal, 2 climb, 3 descent."""
        key = {2: "speed_up_mps", 3: "speed_down_mps"}.get(kind, "speed_xy_max_mps")
        self.speed_override[key] = speed_mps

    def set_interval(self, msg_id: int, interval_s: float) -> None:
        """Stream ``msg_id`` every ``interval_s`` of vehicle time (negative: stop) to the client
        that asked (called in-process, outside a message: to every client connected now)."""
        self.link.set_interval(msg_id, interval_s, self.time_s)

    # ------------------------------------------------------------------ modes, arming
    def set_mode(self, mode: int) -> bool:
        if mode not in MODE_NAMES:
            self.text(M.MAV_SEVERITY_WARNING, f"No such mode {mode}")
            return False
        # ArduPilot allows any mode while disarmed and relies on the arming checks.
        if mode in POSITION_MODES and self.armed and not self.ekf_ready:
            self.text(M.MAV_SEVERITY_WARNING, f"Mode change to {MODE_NAMES[mode]} failed: requires position")
            return False
        if mode == self.mode:
            return True
        if mode == AUTO and self.armed and (why := self.missions.can_start()):
            self.text(M.MAV_SEVERITY_CRITICAL, why)
            return False
        s = self.airframe.state
        self.mode = mode
        self.speed_override = {}
        if mode == AUTO:
            self.missions.start()
        elif mode == GUIDED:
            self._guided_hold(s.pos_ned_m)
        elif mode == LOITER:
            self.loiter_pos = s.pos_ned_m
        elif mode == RTL:
            self.rtl_stage = "climb"
        self.controller.reset(s.euler_rad[2])
        return True

    def arm(self, force: bool = False) -> int:
        if self.armed:
            return M.MAV_RESULT_ACCEPTED
        if not force:
            if not self.ekf_ready:
                self.text(M.MAV_SEVERITY_CRITICAL, "PreArm: Need Position Estimate")
                return M.MAV_RESULT_FAILED
            if self.mode not in ARMABLE_MODES:
                self.text(M.MAV_SEVERITY_CRITICAL, "Arm: Mode not armable")
                return M.MAV_RESULT_FAILED
        self.armed = True
        self._armed_landed_since = self.time_s
        if not self.home_set:
            self.home_ned_m = self.airframe.state.pos_ned_m
            self.home_set = True
        if self.mode == GUIDED:
            self._guided_hold(self.airframe.state.pos_ned_m)
        self.controller.reset(self.airframe.state.euler_rad[2])
        log.info("vehicle %d: armed", self.index)
        return M.MAV_RESULT_ACCEPTED

    def disarm(self, force: bool = False, reason: str = "") -> int:
        if not self.armed:
            return M.MAV_RESULT_ACCEPTED
        if not force and not self.landed:
            return M.MAV_RESULT_FAILED
        self.armed = False
        self._armed_landed_since = None
        if reason:
            self.text(M.MAV_SEVERITY_INFO, reason)
        log.info("vehicle %d: disarmed %s", self.index, reason)
        return M.MAV_RESULT_ACCEPTED

    def takeoff(self, alt_m: float) -> bool:
        s = self.airframe.state
        current_alt = self.home_ned_m[2] - s.pos_ned_m[2]
        if not self.armed or not self.landed or self.mode != GUIDED or not math.isfinite(alt_m):
            return False
        if alt_m <= current_alt:
            return False
        n, e, _ = s.pos_ned_m
        self.guided = GuidedTarget(
            kind="takeoff", pos=(n, e, self.home_ned_m[2] - alt_m), updated_s=self.time_s
        )
        self._lift_off()
        return True

    def _lift_off(self) -> None:
        self.landed = False
        self._landed_since = None
        self._armed_landed_since = None

    def _guided_hold(self, pos: tuple[float, float, float]) -> None:
        """Hold ``pos`` (a position target, as POSITION_TARGET_LOCAL_NED then reports)."""
        self.guided = GuidedTarget(kind="hold", pos=pos, updated_s=self.time_s)

    def _stop(self) -> None:
        """ArduPilot's ``mode_guided.init(true)``: brake at WPNAV_ACCEL and hold the stopping point."""
        s = self.airframe.state
        a = BRAKE_ACCEL_MSS
        stop = tuple(p + v * abs(v) / (2 * a) for p, v in zip(s.pos_ned_m, s.vel_ned_mps))
        self._guided_hold(stop)  # type: ignore[arg-type]

    # ------------------------------------------------------------------ setpoints
    def set_position_target(self, msg: mavlink.MAVLink_message) -> None:
        """SET_POSITION_TARGET_LOCAL_NED, as ArduCopter's handler treats it, stricter on values.

        ArduCopter refuses (stops on) a velocity that is not finite or above 1000; here every
        field the mask uses must be sane (:func:`_insane_fields`), so that no NaN, infinity or
        absurd number reaches the controller. Acceleration and yaw rate are then limited to
        what the controller may command (as ArduPilot's position and attitude controllers do).
        """
        if self.mode != GUIDED:
            return
        s = self.airframe.state
        here = s.pos_ned_m
        mask, frame = msg.type_mask, msg.coordinate_frame
        pos_ignore, vel_ignore = bool(mask & POS_IGNORE), bool(mask & VEL_IGNORE)
        acc_ignore = bool(mask & ACC_IGNORE)
        if not pos_ignore and not vel_ignore:
            kind = "posvel"
        elif pos_ignore and not vel_ignore:
            kind = "vel"
        elif pos_ignore and vel_ignore and not acc_ignore:
            kind = "accel"
        elif not pos_ignore and vel_ignore and acc_ignore:
            kind = "pos"
        else:
            kind = ""  # no supported combination
        if frame not in SUPPORTED_FRAMES or (mask & FORCE_SET and not acc_ignore) or not kind:
            self._stop()
            return
        if bad := _insane_fields(msg, mask):
            log.info("vehicle %d: setpoint refused (%s): stopping", self.index, bad)
            self._stop()
            return
        body = frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED)
        offset = frame != mavlink.MAV_FRAME_LOCAL_NED
        yaw = s.euler_rad[2]

        def rotate(x: float, y: float) -> tuple[float, float]:
            if not body:
                return x, y
            return x * math.cos(yaw) - y * math.sin(yaw), x * math.sin(yaw) + y * math.cos(yaw)

        pos = None
        if not pos_ignore:
            x, y = rotate(msg.x, msg.y)
            pos = (x + here[0], y + here[1], msg.z + here[2]) if offset else (x, y, msg.z)
            if any(abs(c) > MAX_TARGET_M for c in pos):
                log.info(
                    "vehicle %d: setpoint refused (position beyond %g m): stopping", self.index, MAX_TARGET_M
                )
                self._stop()
                return
        vel = (0.0, 0.0, 0.0)
        if not vel_ignore:
            vel = (*rotate(msg.vx, msg.vy), msg.vz)
        accel = (0.0, 0.0, 0.0)
        if not acc_ignore:
            accel = _limit_accel((*rotate(msg.afx, msg.afy), msg.afz))
        target_yaw = None
        if not mask & YAW_IGNORE:
            target_yaw = msg.yaw + (yaw if body else 0.0)
        yaw_rate = 0.0
        if not mask & YAW_RATE_IGNORE:
            yaw_rate = max(-YAW_RATE_MAX_RPS, min(YAW_RATE_MAX_RPS, msg.yaw_rate))
        self.guided = GuidedTarget(kind, pos, vel, accel, target_yaw, yaw_rate, mask, self.time_s)

    # ------------------------------------------------------------------ the control tick
    def tick(self, time_s: float, dt_s: float) -> None:
        """Advance modes and controller to vehicle time ``time_s`` and send due telemetry."""
        self.time_s = time_s
        af = self.airframe
        s = af.read()
        self._land_detector(s)
        sp = self._setpoint(s, dt_s) if self.armed and not self.landed else None
        if sp is None:
            af.command_escs((0.1,) * 4 if self.armed else (0.0,) * 4)  # MOT_SPIN_ARM idle / stopped
            self.controller.reset(s.euler_rad[2])
        else:
            self.controller.update(af, sp, dt_s)
        self._check_fence(s)
        self._report_state(s, dt_s)
        self.missions.tick()
        if self.ekf_ready and not self.origin_sent:
            self.origin_sent = True
            self.send(BUILDERS[M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN](self))
        self._telemetry()
        self.link.flush()

    def _report_state(self, s, dt_s: float) -> None:
        """Position/velocity as telemetry reports them: true, plus the optional GPS-like noise."""
        n = self.noise
        if not (n.pos_std_m or n.vel_std_mps):
            self.reported_pos_ned_m, self.reported_vel_ned_mps = s.pos_ned_m, s.vel_ned_mps
            return
        a = math.exp(-dt_s / n.pos_tau_s)
        b = n.pos_std_m * math.sqrt(1.0 - a * a)
        g = self._noise_rng.gauss
        self._pos_err = [a * e + b * g(0.0, 1.0) for e in self._pos_err]
        self.reported_pos_ned_m = tuple(p + e for p, e in zip(s.pos_ned_m, self._pos_err))
        self.reported_vel_ned_mps = tuple(v + n.vel_std_mps * g(0.0, 1.0) for v in s.vel_ned_mps)

    def _land_detector(self, s) -> None:
        """ArduPilot's land_complete: on the skids and still for 1 s (except while taking off)."""
        if self.landed:
            if self.armed and self._armed_landed_since is not None:
                delay = self.params["DISARM_DELAY"]
                if delay > 0 and self.time_s - self._armed_landed_since >= delay:
                    self.disarm(force=True, reason="Disarming motors")
            return
        if (self.guided.kind == "takeoff" and self.mode == GUIDED) or (
            self.mode == AUTO and self.missions.taking_off
        ):
            return
        on_ground = s.height_agl_m < SKID_HEIGHT_M + 0.08 and abs(s.vel_ned_mps[2]) < 0.3
        if not on_ground:
            self._landed_since = None
            return
        if self._landed_since is None:
            self._landed_since = self.time_s
        elif self.time_s - self._landed_since >= 1.0:
            self.landed = True
            self._armed_landed_since = self.time_s
            if self.armed and (self.mode in (LAND, RTL) or self.mode == AUTO and self.missions.landing):
                self.disarm(force=True, reason="Disarming motors")
                if self.mode == AUTO:
                    self.missions.landed()

    def _setpoint(self, s, dt_s: float) -> Setpoint | None:
        """The controller's setpoint for the current mode (None: motors idle)."""
        if self.mode == GUIDED:
            return self._guided_setpoint(s, dt_s)
        if self.mode == AUTO:
            return self.missions.setpoint(s, self._limits())
        if self.mode == LOITER:
            return Setpoint(pos_ned_m=self.loiter_pos or s.pos_ned_m)
        if self.mode == LAND:
            return self._descend(s, s.pos_ned_m[0], s.pos_ned_m[1])
        if self.mode == RTL:
            return self._rtl(s)
        return None  # STABILIZE with no RC input: throttle at zero, as on SITL without RC

    def _descend(self, s, n: float, e: float) -> Setpoint:
        speed = self.params["LAND_SPEED"] / 100.0
        if s.height_agl_m > 10.0:
            speed = self.params["WPNAV_SPEED_DN"] / 100.0
        return Setpoint(pos_ned_m=(n, e, s.pos_ned_m[2]), vel_ned_mps=(0.0, 0.0, speed))

    def _rtl(self, s) -> Setpoint:
        hn, he, hd = self.home_ned_m
        rtl_d = min(s.pos_ned_m[2], hd - self.params["RTL_ALT"] / 100.0)
        if self.rtl_stage == "climb":
            if s.pos_ned_m[2] <= rtl_d + 0.3:
                self.rtl_stage, self._rtl_d = "return", rtl_d
            return Setpoint(pos_ned_m=(s.pos_ned_m[0], s.pos_ned_m[1], rtl_d))
        if self.rtl_stage == "return":
            target = (hn, he, self._rtl_d)
            if math.hypot(s.pos_ned_m[0] - hn, s.pos_ned_m[1] - he) < 0.5:
                self.rtl_stage = "land"
            return Setpoint(pos_ned_m=target)
        return self._descend(s, hn, he)

    def _limits(self) -> dict[str, float]:
        """Speed limits from WPNAV_SPEED / _UP / _DN (cm/s) or DO_CHANGE_SPEED, as Setpoint keyword arguments."""
        p = self.params
        return {
            "speed_xy_max_mps": p["WPNAV_SPEED"] / 100.0,
            "speed_up_mps": p["WPNAV_SPEED_UP"] / 100.0,
            "speed_down_mps": p["WPNAV_SPEED_DN"] / 100.0,
        } | self.speed_override

    def _guided_setpoint(self, s, dt_s: float) -> Setpoint:
        g = self.guided
        timeout = self.params["GUID_TIMEOUT"]
        expired = self.time_s - g.updated_s > timeout
        if expired:
            g.yaw_rate = 0.0  # ArduPilot stops rotating after GUID_TIMEOUT, whatever the target
        lim = self._limits()
        if g.kind == "takeoff":
            if s.pos_ned_m[2] <= g.pos[2] + 0.25:  # takeoff complete: hold the target
                self.guided = GuidedTarget(kind="pos", pos=g.pos, updated_s=self.time_s)
            return Setpoint(pos_ned_m=g.pos, **lim)
        if g.kind in ("pos", "hold"):
            return Setpoint(pos_ned_m=g.pos, yaw_rad=g.yaw, yaw_rate_rps=g.yaw_rate, **lim)
        if g.kind == "posvel":
            if expired:
                g.vel, g.accel = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
            else:  # ArduPilot advances the position target with the velocity target
                g.pos = tuple(p + v * dt_s for p, v in zip(g.pos, g.vel))
            return Setpoint(pos_ned_m=g.pos, vel_ned_mps=g.vel, accel_ned_mss=g.accel, yaw_rad=g.yaw, **lim)
        if g.kind in ("vel", "accel"):
            if expired:
                g.kind, g.vel, g.accel = "brake", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
                log.info("vehicle %d: velocity target expired (GUID_TIMEOUT %.1f s)", self.index, timeout)
            else:
                accel = g.accel
                if g.kind == "accel":  # the velocity follows the acceleration up to the speed limits
                    g.vel, accel = _within_speed_limits(
                        tuple(v + a * dt_s for v, a in zip(g.vel, g.accel)), g.accel, lim
                    )
                return Setpoint(
                    vel_ned_mps=g.vel, accel_ned_mss=accel, yaw_rad=g.yaw, yaw_rate_rps=g.yaw_rate, **lim
                )
        # brake: stop, then hold where it stopped
        if math.hypot(*s.vel_ned_mps) < 0.2:
            self._guided_hold(s.pos_ned_m)
            return Setpoint(pos_ned_m=self.guided.pos, **lim)
        return Setpoint(vel_ned_mps=(0.0, 0.0, 0.0), **lim)

    def _check_fence(self, s) -> None:
        if not self.params["FENCE_ENABLE"] or not self.armed or self.landed or self.mode in (RTL, LAND):
            return
        hn, he, hd = self.home_ned_m
        alt = hd - s.pos_ned_m[2]
        dist = math.hypot(s.pos_ned_m[0] - hn, s.pos_ned_m[1] - he)
        fence_type = int(self.params["FENCE_TYPE"])
        breach = (fence_type & 1 and alt > self.params["FENCE_ALT_MAX"]) or (
            fence_type & 2 and dist > self.params["FENCE_RADIUS"]
        )
        self.fence_breached = bool(breach)
        if breach and self.params["FENCE_ACTION"]:
            self.text(M.MAV_SEVERITY_CRITICAL, "Fence breach: RTL")
            self.mode, self.rtl_stage = RTL, "climb"

    # ------------------------------------------------------------------ telemetry
    def _telemetry(self) -> None:
        """HEARTBEAT to everyone at 1 Hz, then each client's due streams (vehicle time)."""
        t = self.time_s
        if t >= self._next_heartbeat:
            self.send(BUILDERS[M.MAVLINK_MSG_ID_HEARTBEAT](self))
            self._next_heartbeat = max(self._next_heartbeat + 1.0, t - 1.0)
        built: dict[int, list[mavlink.MAVLink_message]] = {}  # one build per message per tick
        for client, mid in self.link.due(t):
            if mid not in built:
                built[mid] = as_list(BUILDERS[mid](self))
            for msg in built[mid]:
                self.link.send_to(client, msg)

    def landed_state(self) -> int:
        if self.landed:
            return M.MAV_LANDED_STATE_ON_GROUND
        if self.mode == LAND or (self.mode == RTL and self.rtl_stage == "land"):
            return M.MAV_LANDED_STATE_LANDING
        if self.mode == AUTO and self.missions.landing:
            return M.MAV_LANDED_STATE_LANDING
        if self.mode == AUTO and self.missions.taking_off:
            return M.MAV_LANDED_STATE_TAKEOFF
        if self.mode == GUIDED and self.guided.kind == "takeoff":
            return M.MAV_LANDED_STATE_TAKEOFF
        return M.MAV_LANDED_STATE_IN_AIR


@dataclass(frozen=True)
class SensorNoise:
    """Noise on the reported position (first-order Gauss-Markov, like GPS) and velocity (white).

    Only telemetry is perturbed: the autopilot's own control uses the true state (a perfect EKF).
    """

    pos_std_m: float = 0.0
    pos_tau_s: float = 2.0
    vel_std_mps: float = 0.0
    seed: int = 0


_DEFAULT_INTERVAL_S = 0.25


def _param_name(param_id: bytes | str) -> str:
    return param_id if isinstance(param_id, str) else param_id.decode(errors="replace")


def _insane_fields(msg: mavlink.MAVLink_message, mask: int) -> str:
    """Which fields of a SET_POSITION_TARGET_LOCAL_NED that ``mask`` uses are not sane ('' if none)."""
    checks = (
        (POS_IGNORE, "position", (msg.x, msg.y, msg.z), MAX_TARGET_M),
        (VEL_IGNORE, "velocity", (msg.vx, msg.vy, msg.vz), SANE_VEL_ACC),
        (ACC_IGNORE, "acceleration", (msg.afx, msg.afy, msg.afz), SANE_VEL_ACC),
        (YAW_IGNORE, "yaw", (msg.yaw,), 2 * math.pi),
        (YAW_RATE_IGNORE, "yaw rate", (msg.yaw_rate,), SANE_VEL_ACC),
    )
    bad = [
        name
        for bits, name, values, limit in checks
        if not mask & bits and not all(math.isfinite(c) and abs(c) <= limit for c in values)
    ]
    return ", ".join(bad)


def _limit_accel(a: tuple[float, float, float]) -> tuple[float, float, float]:
    """An acceleration target within what the position controller commands (NED m/s^2)."""
    xy = math.hypot(a[0], a[1])
    k = ACCEL_XY_MAX_MSS / xy if xy > ACCEL_XY_MAX_MSS else 1.0
    return a[0] * k, a[1] * k, max(-ACCEL_Z_MAX_MSS, min(ACCEL_Z_MAX_MSS, a[2]))


def _within_speed_limits(
    vel: tuple[float, float, float], accel: tuple[float, float, float], lim: dict[str, float]
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """``vel`` held within WPNAV_SPEED / _UP / _DN; the acceleration feed-forward dropped on an axis at its limit."""
    vn, ve, vd = vel
    an, ae, ad = accel
    xy, xy_max = math.hypot(vn, ve), lim["speed_xy_max_mps"]
    if xy > xy_max:
        vn, ve, an, ae = vn * xy_max / xy, ve * xy_max / xy, 0.0, 0.0
    if not -lim["speed_up_mps"] <= vd <= lim["speed_down_mps"]:
        vd, ad = max(-lim["speed_up_mps"], min(lim["speed_down_mps"], vd)), 0.0
    return (vn, ve, vd), (an, ae, ad)
