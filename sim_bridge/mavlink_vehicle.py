"""One simulated vehicle behind a MAVLink 2 endpoint that behaves like ArduPilot Copter 4.7.

What an onboard process sees here is what it would see on ArduCopter SITL (DESIGN §7), so a
client written against the bridge works on the real autopilot:

- TCP server (ArduPilot SITL's serial0: port 5760 + 10 i), any number of clients at once, a
  client may connect late or reconnect. Only HEARTBEAT (1 Hz) is sent until a client asks for
  streams with MAV_CMD_SET_MESSAGE_INTERVAL or REQUEST_DATA_STREAM; rates belong to the port
  (like an ArduPilot channel) and survive reconnects.
- Modes (custom_mode): STABILIZE 0, GUIDED 4, LOITER 5, RTL 6, LAND 9, by SET_MODE (acked with
  command id 11, as ArduPilot does) or MAV_CMD_DO_SET_MODE. GUIDED, LOITER and RTL need a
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
  unsupported frame, a non-finite or > 1000 velocity or any other combination "stops" the
  vehicle (``mode_guided.init(true)``: hold where it is). No COMMAND_ACK: it is not a command.
  Position targets hold indefinitely; velocity and acceleration targets expire after
  GUID_TIMEOUT seconds of vehicle time, after which the vehicle brakes and holds.
- Parameters over the parameter protocol: SYSID_THISMAV, GUID_TIMEOUT, DISARM_DELAY, FENCE_*,
  WPNAV_SPEED*, RTL_ALT, LAND_SPEED, ANGLE_MAX. SYSID_THISMAV takes effect on restart, as on
  ArduPilot.
- MAVLink 2 signing (``signing_key``): every incoming message must carry a valid signature,
  unsigned ones are dropped; outgoing messages are signed.
- Malformed bytes, garbage and half messages are parsed away and never stop the vehicle.

All MAVLink timestamps are vehicle (simulated) time since the fleet started. The local NED
origin is the world origin; HOME_POSITION is where the vehicle stood when it armed first.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import random
import selectors
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from sim_bridge.airframe import (  # noqa: E402
    SKID_HEIGHT_M,
    Airframe,
    Controller,
    Setpoint,
)

log = logging.getLogger(__name__)

STABILIZE, GUIDED, LOITER, RTL, LAND = 0, 4, 5, 6, 9
MODE_NAMES = {STABILIZE: "STABILIZE", GUIDED: "GUIDED", LOITER: "LOITER", RTL: "RTL", LAND: "LAND"}
POSITION_MODES = {GUIDED, LOITER, RTL}
ARMABLE_MODES = {STABILIZE, GUIDED, LOITER}

SYSID_BASE_PORT = 5760
FORCE_ARM_MAGIC = 2989
FORCE_DISARM_MAGIC = 21196

EKF_READY_FLAGS = (
    mavlink.EKF_ATTITUDE
    | mavlink.EKF_VELOCITY_HORIZ
    | mavlink.EKF_VELOCITY_VERT
    | mavlink.EKF_POS_HORIZ_REL
    | mavlink.EKF_POS_HORIZ_ABS
    | mavlink.EKF_POS_VERT_ABS
    | mavlink.EKF_PRED_POS_HORIZ_REL
    | mavlink.EKF_PRED_POS_HORIZ_ABS
)
"""0x33F: what ArduPilot's EKF3 reports with a 3D GPS fix and a good solution."""
EKF_WAITING_FLAGS = mavlink.EKF_ATTITUDE | mavlink.EKF_CONST_POS_MODE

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

# REQUEST_DATA_STREAM groups -> messages, as ArduPilot's GCS_MAVLINK streams (subset we send).
M = mavlink
STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (
        M.MAVLINK_MSG_ID_SYS_STATUS,
        M.MAVLINK_MSG_ID_GPS_RAW_INT,
        M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    ),
    M.MAV_DATA_STREAM_POSITION: (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    M.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE,),
    M.MAV_DATA_STREAM_EXTRA2: (M.MAVLINK_MSG_ID_VFR_HUD,),
    M.MAV_DATA_STREAM_EXTRA3: (
        M.MAVLINK_MSG_ID_SYSTEM_TIME,
        M.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
        M.MAVLINK_MSG_ID_DISTANCE_SENSOR,
    ),
}
STREAM_GROUPS[M.MAV_DATA_STREAM_ALL] = tuple(m for g in STREAM_GROUPS.values() for m in g)

RAY_ORIENTATIONS = (
    M.MAV_SENSOR_ROTATION_YAW_90,  # ray 0: +x east
    M.MAV_SENSOR_ROTATION_YAW_45,  # ray 1: north-east
    M.MAV_SENSOR_ROTATION_NONE,  # ray 2: +y north
    M.MAV_SENSOR_ROTATION_YAW_315,  # ray 3: north-west
    M.MAV_SENSOR_ROTATION_YAW_270,  # ray 4: -x west
    M.MAV_SENSOR_ROTATION_YAW_225,  # ray 5: south-west
    M.MAV_SENSOR_ROTATION_YAW_180,  # ray 6: -y south
    M.MAV_SENSOR_ROTATION_YAW_135,  # ray 7: south-east
    M.MAV_SENSOR_ROTATION_PITCH_270,  # ray 8: down
)
"""DISTANCE_SENSOR orientation of each observation ray (uavlds.layout.RAY_DIRECTIONS, ENU) at yaw 0.

The rays are world-aligned (as the policy's are). MAV_SENSOR_ROTATION is relative to the
vehicle's nose, so each ray is labelled with the rotation nearest to its direction seen from
the nose (:func:`ray_orientation`): exact while the yaw is a multiple of 45 degrees, as for our
vehicles, which take off facing north and hold that yaw. ``id`` = ray index."""


def ray_orientation(k: int, yaw_rad: float) -> int:
    """MAV_SENSOR_ROTATION of world ray ``k`` for a vehicle heading ``yaw_rad`` (clockwise from north)."""
    if k == len(RAY_ORIENTATIONS) - 1:
        return M.MAV_SENSOR_ROTATION_PITCH_270
    heading_deg = 90.0 - 45.0 * k  # ray k is 45 k degrees counter-clockwise from east
    return round((heading_deg - math.degrees(yaw_rad)) / 45.0) % 8  # NONE=0, YAW_45=1, ... YAW_315=7


def default_params(index: int) -> dict[str, float]:
    """Parameter defaults of instance ``index`` (ArduCopter 4.7 names and defaults)."""
    return {
        "SYSID_THISMAV": float(index + 1),
        "GUID_TIMEOUT": 3.0,
        "DISARM_DELAY": 10.0,
        "FENCE_ENABLE": 0.0,
        "FENCE_TYPE": 7.0,
        "FENCE_ACTION": 1.0,
        "FENCE_ALT_MAX": 100.0,
        "FENCE_RADIUS": 300.0,
        "FENCE_MARGIN": 2.0,
        "WPNAV_SPEED": 500.0,
        "WPNAV_SPEED_UP": 250.0,
        "WPNAV_SPEED_DN": 150.0,
        "RTL_ALT": 1500.0,
        "LAND_SPEED": 50.0,
        "ANGLE_MAX": 3000.0,
        "ARMING_CHECK": 1.0,
    }


_INT_PARAMS = {"SYSID_THISMAV", "DISARM_DELAY", "FENCE_ENABLE", "FENCE_TYPE", "FENCE_ACTION", "ARMING_CHECK"}


def load_signing_key(path: str | Path) -> bytes:
    """32-byte MAVLink signing key from a file.

    The file holds 64 hex digits (the key itself) or a passphrase, whose SHA-256 is the key
    (MAVProxy's ``signing setup PASSPHRASE`` convention). Surrounding whitespace is ignored.
    """
    try:
        text = Path(path).read_bytes().strip()
    except OSError as exc:
        raise SigningKeyError(f"{path}: cannot read signing key ({exc.strerror})") from None
    if not text:
        raise SigningKeyError(f"{path}: signing key file is empty")
    try:
        if len(text) == 64:
            return bytes.fromhex(text.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        pass
    return hashlib.sha256(text).digest()


def signing_timestamp() -> int:
    """MAVLink 2 signing timestamp now: 10 us units since 2015-01-01 (wall time, not vehicle time)."""
    return int((time.time() - 1420070400) * 100_000)


class SigningKeyError(ValueError):
    """The signing key file cannot be used."""

    user_error = True


@dataclass
class _Client:
    sock: socket.socket
    parser: mavlink.MAVLink
    addr: str
    pending: bytearray = field(default_factory=bytearray)
    dropped: int = 0


MAX_PENDING_BYTES = 1 << 18
"""Per-client output queue limit (256 KiB, ~10 s of a full telemetry set); beyond it messages drop."""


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
        self.params.update(params or {})
        self.sysid = int(self.params["SYSID_THISMAV"])
        self.port = port
        self.ekf_ready_s = ekf_ready_s
        self.ray_source = ray_source
        self.ray_max_m = ray_max_m
        self.signing_key = signing_key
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
        self.fence_breached = False
        self._landed_since: float | None = 0.0
        self._armed_landed_since: float | None = None
        self._after_ack: list[Callable[[MavlinkVehicle], None]] = []
        self._intervals: dict[int, float] = {}
        self._next_due: dict[int, float] = {}
        self._next_heartbeat = 0.0
        self.stats = {"rx": 0, "bad": 0, "clients": 0}
        self._tx = mavlink.MAVLink(self, srcSystem=self.sysid, srcComponent=1)
        self._tx.robust_parsing = True
        if signing_key is not None:
            self._tx.signing.secret_key = signing_key
            self._tx.signing.sign_outgoing = True
            self._tx.signing.link_id = 0
            # signing timestamps are wall time (10 us units since 2015), as receivers require
            self._tx.signing.timestamp = signing_timestamp()
        self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._server.bind((bind, port))
        except OSError as exc:
            self._server.close()
            raise PortInUseError(
                f"vehicle {index}: cannot listen on {bind}:{port} ({exc.strerror})"
            ) from None
        self._server.listen(4)
        self._server.setblocking(False)
        self.port = self._server.getsockname()[1]
        self._clients: list[_Client] = []
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._server, selectors.EVENT_READ, None)
        self.controller.reset(airframe.state.euler_rad[2])

    # ------------------------------------------------------------------ sockets
    def write(self, buf: bytes) -> None:
        """pymavlink's output file: queue for every client; :meth:`flush` sends (one syscall a tick)."""
        for c in self._clients:
            if len(c.pending) < MAX_PENDING_BYTES:
                c.pending += buf
            else:
                c.dropped += 1  # a client that does not read loses messages, as over a UART

    def flush(self) -> None:
        """Send what is queued; keep what the kernel did not take; drop a dead client."""
        for c in list(self._clients):
            if not c.pending:
                continue
            try:
                sent = c.sock.send(c.pending)
            except BlockingIOError:
                continue
            except OSError:
                self._drop(c)
                continue
            del c.pending[:sent]

    def poll(self) -> None:
        """Accept new clients and handle whatever arrived (non-blocking; one epoll call when idle)."""
        ready = {key.fileobj for key, _ in self._sel.select(0)}
        if not ready:
            return
        if self._server in ready:
            self._accept()
        for c in list(self._clients):
            if c.sock in ready:
                self._receive(c)
        self.flush()  # ACKs and replies go out at once

    def _accept(self) -> None:
        while True:
            try:
                sock, addr = self._server.accept()
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            parser = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=1)
            parser.robust_parsing = True
            if self.signing_key is not None:
                parser.signing.secret_key = self.signing_key
                parser.signing.timestamp = signing_timestamp()
                parser.signing.allow_unsigned_callback = None  # unsigned -> "Invalid signature"
            client = _Client(sock, parser, f"{addr[0]}:{addr[1]}")
            self._clients.append(client)
            self._sel.register(sock, selectors.EVENT_READ, client)
            self.stats["clients"] += 1
            log.info("vehicle %d: client %s connected on port %d", self.index, addr, self.port)

    def _receive(self, c: _Client) -> None:
        try:
            data = c.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop(c)
            return
        if not data:
            self._drop(c)
            return
        try:
            msgs = c.parser.parse_buffer(data) or []
        except Exception as exc:  # pymavlink can raise on pathological input; never stop
            log.debug("vehicle %d: parser error %s", self.index, exc)
            self.stats["bad"] += 1
            c.parser.buf = bytearray()
            c.parser.buf_index = 0
            return
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.stats["bad"] += 1
                continue
            self.stats["rx"] += 1
            try:
                self.handle(msg)
            except Exception:  # a handler bug must not ground the fleet
                log.exception("vehicle %d: error handling %s", self.index, msg.get_type())

    def _drop(self, c: _Client) -> None:
        if c in self._clients:
            self._clients.remove(c)
            self._sel.unregister(c.sock)
        c.sock.close()
        log.info("vehicle %d: client %s gone", self.index, c.addr)

    def close(self) -> None:
        for c in list(self._clients):
            self._drop(c)
        self._sel.close()
        self._server.close()

    # ------------------------------------------------------------------ helpers
    @property
    def time_boot_ms(self) -> int:
        return int(self.time_s * 1000.0) & 0xFFFFFFFF

    @property
    def ekf_ready(self) -> bool:
        return self.time_s >= self.ekf_ready_s

    def send(self, msg: mavlink.MAVLink_message) -> None:
        if self._clients:
            self._tx.send(msg)

    def text(self, severity: int, text: str) -> None:
        log.info("vehicle %d: %s", self.index, text)
        self.send(self._tx.statustext_encode(severity, text.encode()[:50]))

    def ack(self, command: int, result: int, msg: mavlink.MAVLink_message | None = None) -> None:
        ts = getattr(msg, "get_srcSystem", lambda: 0)() if msg is not None else 0
        tc = getattr(msg, "get_srcComponent", lambda: 0)() if msg is not None else 0
        self.send(self._tx.command_ack_encode(command, result, 0, 0, ts, tc))

    def _for_me(self, msg: mavlink.MAVLink_message) -> bool:
        """Addressed to this autopilot (or broadcast): target system and component, where present."""
        system = getattr(msg, "target_system", 0)
        component = getattr(msg, "target_component", 0)
        return system in (0, self.sysid) and component in (0, M.MAV_COMP_ID_AUTOPILOT1)

    # ------------------------------------------------------------------ incoming
    def handle(self, msg: mavlink.MAVLink_message) -> None:
        """Dispatch one incoming message (already signature-checked)."""
        t = msg.get_type()
        if t == "HEARTBEAT" or not self._for_me(msg):
            return
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            self.ack(msg.command, self.command(msg.command, msg), msg)
            for send in self._after_ack:  # requested messages follow the ACK, as on ArduPilot
                send(self)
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
        elif t == "MISSION_REQUEST_LIST":  # no missions (GUIDED only): an empty list, so a GCS stops asking
            self.send(
                self._tx.mission_count_encode(
                    msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type
                )
            )
        elif t == "PARAM_REQUEST_LIST":
            for i, name in enumerate(self.params):
                self.send_param(name, i)
        elif t == "PARAM_REQUEST_READ":
            names = list(self.params)
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
            if msg.param_index >= 0 and msg.param_index < len(names):
                name = names[msg.param_index]
            if name in self.params:
                self.send_param(name, names.index(name))
        elif t == "PARAM_SET":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
            if name in self.params and math.isfinite(msg.param_value):
                value = float(round(msg.param_value)) if name in _INT_PARAMS else float(msg.param_value)
                self.params[name] = value
                self.send_param(name, list(self.params).index(name))

    def send_param(self, name: str, index: int) -> None:
        ptype = M.MAV_PARAM_TYPE_INT8 if name in _INT_PARAMS else M.MAV_PARAM_TYPE_REAL32
        self.send(
            self._tx.param_value_encode(name.encode(), self.params[name], ptype, len(self.params), index)
        )

    def command(self, cmd: int, msg: mavlink.MAVLink_message) -> int:
        """Execute a COMMAND_LONG/INT; returns the MAV_RESULT to ack."""
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 > 0.5:
                return self.arm(force=int(msg.param2) == FORCE_ARM_MAGIC)
            return self.disarm(force=int(msg.param2) == FORCE_DISARM_MAGIC)
        if cmd == M.MAV_CMD_DO_SET_MODE:
            if not int(msg.param1) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return M.MAV_RESULT_DENIED
            return M.MAV_RESULT_ACCEPTED if self.set_mode(int(msg.param2)) else M.MAV_RESULT_FAILED
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            alt = msg.z if msg.get_type() == "COMMAND_INT" else msg.param7
            return M.MAV_RESULT_ACCEPTED if self.takeoff(float(alt)) else M.MAV_RESULT_FAILED
        if cmd == M.MAV_CMD_NAV_LAND:
            return M.MAV_RESULT_ACCEPTED if self.set_mode(LAND) else M.MAV_RESULT_FAILED
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return M.MAV_RESULT_ACCEPTED if self.set_mode(RTL) else M.MAV_RESULT_FAILED
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid, interval_us = int(msg.param1), msg.param2
            if mid not in _SENDERS:
                return M.MAV_RESULT_DENIED  # as ArduCopter 4.7 SITL (test_conformance.py)
            if interval_us == 0:
                interval = _DEFAULT_INTERVAL_S
            elif interval_us < 0:
                interval = -1.0
            else:
                interval = interval_us * 1e-6
            self.set_interval(mid, interval)
            return M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            mid = int(msg.param1)
            if mid not in _SENDERS:
                return M.MAV_RESULT_FAILED
            self._after_ack.append(_SENDERS[mid])
            return M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._after_ack.append(_send_autopilot_version)
            return M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_GET_HOME_POSITION:
            self._after_ack.append(_send_home)
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_UNSUPPORTED

    def set_interval(self, msg_id: int, interval_s: float) -> None:
        """Stream ``msg_id`` every ``interval_s`` of vehicle time (negative: stop)."""
        if interval_s < 0:
            self._intervals.pop(msg_id, None)
            self._next_due.pop(msg_id, None)
        else:
            self._intervals[msg_id] = max(interval_s, 1e-3)
            self._next_due[msg_id] = self.time_s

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
        s = self.airframe.state
        self.mode = mode
        if mode == GUIDED:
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
        self.landed = False
        self._landed_since = None
        self._armed_landed_since = None
        return True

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
        """SET_POSITION_TARGET_LOCAL_NED, as ArduCopter's handler treats it."""
        if self.mode != GUIDED:
            return
        s = self.airframe.state
        here = s.pos_ned_m
        mask, frame = msg.type_mask, msg.coordinate_frame
        if frame not in SUPPORTED_FRAMES:
            self._stop()
            return
        pos_ignore, vel_ignore = bool(mask & POS_IGNORE), bool(mask & VEL_IGNORE)
        acc_ignore = bool(mask & ACC_IGNORE)
        if mask & FORCE_SET and not acc_ignore:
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
        vel = (0.0, 0.0, 0.0)
        if not vel_ignore:
            v = (msg.vx, msg.vy, msg.vz)
            if not all(math.isfinite(c) and abs(c) <= 1000 for c in v):
                self._stop()
                return
            vel = (*rotate(v[0], v[1]), v[2])
        accel = (0.0, 0.0, 0.0)
        if not acc_ignore:
            accel = (*rotate(msg.afx, msg.afy), msg.afz)
        target_yaw = None
        if not mask & YAW_IGNORE:
            target_yaw = msg.yaw + (yaw if body else 0.0)
        yaw_rate = 0.0 if mask & YAW_RATE_IGNORE else msg.yaw_rate
        if not pos_ignore and not vel_ignore:
            kind = "posvel"
        elif pos_ignore and not vel_ignore:
            kind = "vel"
        elif pos_ignore and vel_ignore and not acc_ignore:
            kind = "accel"
        elif not pos_ignore and vel_ignore and acc_ignore:
            kind = "pos"
        else:
            self._stop()
            return
        if pos is not None and not all(math.isfinite(c) for c in pos):
            self._stop()
            return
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
        self._telemetry()
        self.flush()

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
        if self.guided.kind == "takeoff" and self.mode == GUIDED:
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
            if self.mode in (LAND, RTL) and self.armed:
                self.disarm(force=True, reason="Disarming motors")

    def _setpoint(self, s, dt_s: float) -> Setpoint | None:
        """The controller's setpoint for the current mode (None: motors idle)."""
        if self.mode == GUIDED:
            return self._guided_setpoint(s, dt_s)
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
        """Speed limits from WPNAV_SPEED / _UP / _DN (cm/s), as Setpoint keyword arguments."""
        p = self.params
        return {
            "speed_xy_max_mps": p["WPNAV_SPEED"] / 100.0,
            "speed_up_mps": p["WPNAV_SPEED_UP"] / 100.0,
            "speed_down_mps": p["WPNAV_SPEED_DN"] / 100.0,
        }

    def _guided_setpoint(self, s, dt_s: float) -> Setpoint:
        g = self.guided
        timeout = self.params["GUID_TIMEOUT"]
        expired = self.time_s - g.updated_s > timeout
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
                if g.kind == "accel":
                    g.vel = tuple(v + a * dt_s for v, a in zip(g.vel, g.accel))
                return Setpoint(
                    vel_ned_mps=g.vel, accel_ned_mss=g.accel, yaw_rad=g.yaw, yaw_rate_rps=g.yaw_rate, **lim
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
        if not self._clients:
            return
        t = self.time_s
        if t >= self._next_heartbeat:
            _send_heartbeat(self)
            self._next_heartbeat = max(self._next_heartbeat + 1.0, t - 1.0)
        for mid, due in self._next_due.items():
            if t + 1e-9 >= due:
                interval = self._intervals[mid]
                self._next_due[mid] = due + interval if due + interval > t else t + interval
                _SENDERS[mid](self)

    def landed_state(self) -> int:
        if self.landed:
            return M.MAV_LANDED_STATE_ON_GROUND
        if self.mode == LAND or (self.mode == RTL and self.rtl_stage == "land"):
            return M.MAV_LANDED_STATE_LANDING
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


class PortInUseError(OSError):
    """A vehicle's TCP port is taken."""

    user_error = True


_DEFAULT_INTERVAL_S = 0.25


def _send_heartbeat(v: MavlinkVehicle) -> None:
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
    base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if v.mode in POSITION_MODES:
        base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
    if v.armed:
        base |= M.MAV_MODE_FLAG_SAFETY_ARMED
    status = M.MAV_STATE_ACTIVE if v.armed else M.MAV_STATE_STANDBY
    v.send(
        v._tx.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, v.mode, status, 3)
    )


def _send_sys_status(v: MavlinkVehicle) -> None:
    sensors = (
        M.MAV_SYS_STATUS_SENSOR_3D_GYRO
        | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | M.MAV_SYS_STATUS_SENSOR_3D_MAG
        | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        | M.MAV_SYS_STATUS_SENSOR_GPS
        | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
        | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
        | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
        | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
        | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        | M.MAV_SYS_STATUS_AHRS
        | M.MAV_SYS_STATUS_PREARM_CHECK
    )
    health = sensors if v.ekf_ready else sensors & ~(M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_PREARM_CHECK)
    fence = M.MAV_SYS_STATUS_GEOFENCE
    enabled = sensors | (fence if v.params["FENCE_ENABLE"] else 0)
    health |= 0 if v.fence_breached else fence
    v.send(v._tx.sys_status_encode(sensors | fence, enabled, health, 100, 12600, 0, 100, 0, 0, 0, 0, 0, 0))


def _geodetic(v: MavlinkVehicle) -> tuple[int, int, int]:
    lat, lon, alt = v.airframe.origin.to_geodetic(*v.reported_pos_ned_m)
    return int(lat * 1e7), int(lon * 1e7), int(alt * 1000)


def _send_gps_raw(v: MavlinkVehicle) -> None:
    lat, lon, alt = _geodetic(v)
    vn, ve, _ = v.reported_vel_ned_mps
    cog = int((math.degrees(math.atan2(ve, vn)) % 360) * 100)
    fix = M.GPS_FIX_TYPE_3D_FIX if v.ekf_ready else M.GPS_FIX_TYPE_NO_FIX
    usec = int((v.epoch_s + v.time_s) * 1e6)
    v.send(
        v._tx.gps_raw_int_encode(usec, fix, lat, lon, alt, 121, 200, int(math.hypot(vn, ve) * 100), cog, 10)
    )


def _send_global_position(v: MavlinkVehicle) -> None:
    s = v.airframe.state
    lat, lon, alt = _geodetic(v)
    rel = int((v.home_ned_m[2] - v.reported_pos_ned_m[2]) * 1000)
    hdg = int((math.degrees(s.euler_rad[2]) % 360) * 100)
    vn, ve, vd = (int(c * 100) for c in v.reported_vel_ned_mps)
    v.send(v._tx.global_position_int_encode(v.time_boot_ms, lat, lon, alt, rel, vn, ve, vd, hdg))


def _send_local_position(v: MavlinkVehicle) -> None:
    v.send(v._tx.local_position_ned_encode(v.time_boot_ms, *v.reported_pos_ned_m, *v.reported_vel_ned_mps))


def _send_attitude(v: MavlinkVehicle) -> None:
    s = v.airframe.state
    v.send(v._tx.attitude_encode(v.time_boot_ms, *s.euler_rad, *s.rates_rps))


def _send_vfr_hud(v: MavlinkVehicle) -> None:
    s = v.airframe.state
    speed = math.hypot(s.vel_ned_mps[0], s.vel_ned_mps[1])
    hdg = int(math.degrees(s.euler_rad[2]) % 360)
    alt = v.airframe.origin.alt_m - s.pos_ned_m[2]
    throttle = 0 if not v.armed else (10 if v.landed else 50)
    v.send(v._tx.vfr_hud_encode(speed, speed, hdg, throttle, alt, -s.vel_ned_mps[2]))


def _send_extended_sys_state(v: MavlinkVehicle) -> None:
    v.send(v._tx.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, v.landed_state()))


def _send_position_target(v: MavlinkVehicle) -> None:
    g = v.guided
    pos = g.pos or (0.0, 0.0, 0.0)
    yaw = g.yaw if g.yaw is not None else v.airframe.state.euler_rad[2]
    v.send(
        v._tx.position_target_local_ned_encode(
            v.time_boot_ms, M.MAV_FRAME_LOCAL_NED, g.type_mask, *pos, *g.vel, *g.accel, yaw, g.yaw_rate
        )
    )


def _send_home(v: MavlinkVehicle) -> None:
    lat, lon, alt = v.airframe.origin.to_geodetic(*v.home_ned_m)
    v.send(
        v._tx.home_position_encode(
            int(lat * 1e7),
            int(lon * 1e7),
            int(alt * 1000),
            *v.home_ned_m,
            (1.0, 0.0, 0.0, 0.0),
            0.0,
            0.0,
            0.0,
            int(v.time_s * 1e6),
        )
    )


def _send_gps_global_origin(v: MavlinkVehicle) -> None:
    """The EKF origin: the world origin for every bridge vehicle (its LOCAL_POSITION_NED origin)."""
    o = v.airframe.origin
    v.send(
        v._tx.gps_global_origin_encode(
            int(o.lat_deg * 1e7), int(o.lon_deg * 1e7), int(o.alt_m * 1000), int(v.time_s * 1e6)
        )
    )


def _send_ekf_status(v: MavlinkVehicle) -> None:
    flags = EKF_READY_FLAGS if v.ekf_ready else EKF_WAITING_FLAGS
    var = 0.05 if v.ekf_ready else 1.0
    v.send(v._tx.ekf_status_report_encode(flags, var, var, var, var, 0.0))


def _send_system_time(v: MavlinkVehicle) -> None:
    v.send(v._tx.system_time_encode(int((v.epoch_s + v.time_s) * 1e6), v.time_boot_ms))


def _send_distance_sensors(v: MavlinkVehicle) -> None:
    if v.ray_source is None:
        return
    dists = v.ray_source(v.airframe.state.pos_ned_m)
    if dists is None:
        return
    max_cm = int(v.ray_max_m * 100)
    yaw = v.airframe.state.euler_rad[2]
    for k, d in enumerate(dists):
        v.send(
            v._tx.distance_sensor_encode(
                v.time_boot_ms,
                1,
                max_cm,
                int(round(d * 100)),
                M.MAV_DISTANCE_SENSOR_LASER,
                k,
                ray_orientation(k, yaw),
                0,
            )
        )


def _send_autopilot_version(v: MavlinkVehicle) -> None:
    caps = (
        M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
        | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    )
    version = (4 << 24) | (7 << 16) | (0 << 8) | 255  # 4.7.0 official
    v.send(v._tx.autopilot_version_encode(caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, v.sysid))


_SENDERS: dict[int, Callable[[MavlinkVehicle], None]] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: _send_heartbeat,
    M.MAVLINK_MSG_ID_SYS_STATUS: _send_sys_status,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: _send_gps_raw,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _send_global_position,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _send_local_position,
    M.MAVLINK_MSG_ID_ATTITUDE: _send_attitude,
    M.MAVLINK_MSG_ID_VFR_HUD: _send_vfr_hud,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _send_extended_sys_state,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: _send_position_target,
    M.MAVLINK_MSG_ID_HOME_POSITION: _send_home,
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: _send_gps_global_origin,
    M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: _send_ekf_status,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: _send_system_time,
    M.MAVLINK_MSG_ID_DISTANCE_SENSOR: _send_distance_sensors,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: _send_autopilot_version,
}
"""Messages a client may stream or request, and how each is built."""
