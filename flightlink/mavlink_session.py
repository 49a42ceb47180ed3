"""The MAVLink session with the autopilot: a link, and the pre-flight checklist as functions.

The flight reads like the checklist (each step one function with a deadline that returns or
raises)::

    link = connect(cfg.link)                 # socket + MAVLink 2 (+ signing) + tlog
    wait_heartbeat(link, timeout)            # autopilot found; our 1 Hz HEARTBEAT starts
    request_telemetry(link, rate_hz)         # MAV_CMD_SET_MESSAGE_INTERVAL per message
    wait_ready(link, timeout)                # EKF_STATUS_REPORT flags (ArduPilot) / pre-arm bit (PX4)
    set_mode(link, link.autopilot.guided)    # confirmed by HEARTBEAT, not by the ACK alone
    arm(link)                                # confirmed by HEARTBEAT's armed flag
    takeoff(link, alt_m, timeout)            # ArduPilot: MAV_CMD_NAV_TAKEOFF; PX4: climb setpoint

Every command waits for its COMMAND_ACK: IN_PROGRESS is pending, TEMPORARILY_REJECTED (and,
for arming, FAILED while pre-arm checks settle) backs off and retries, any other refusal
raises :class:`CommandDenied` naming the MAV_CMD, the MAV_RESULT and the autopilot's latest
STATUSTEXT. Waits are loops over :meth:`Link.pump` on telemetry, never bare sleeps.

One thread reads (the caller of :meth:`Link.pump`); any thread may send (a lock serialises
packing and writing). Garbage on the link (bad CRC, bad prefix, bad signature, other systems)
is dropped and counted in :attr:`Link.counters`, never raised.
"""

from __future__ import annotations

import collections
import logging
import math
import os
import select
import socket
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402  (explicit dialect, MAVLink 2)

from flightlink.config import LinkConfig, parse_link_url  # noqa: E402
from flightlink.errors import (  # noqa: E402
    CommandDenied,
    FlightlinkConfigError,
    LinkTimeout,
)
from uavlds.keyfile import KeyFileError, read_key_file  # noqa: E402
from uavlds.mavlink_signing import ClockSigning, SignedMAVLink  # noqa: E402

log = logging.getLogger(__name__)

TYPE_MASK_VELOCITY = 3527
"""SET_POSITION_TARGET_LOCAL_NED: use vx, vy, vz only (ignore position, accel, yaw, yaw rate)."""
TYPE_MASK_POSITION = 3576
"""SET_POSITION_TARGET_LOCAL_NED: use x, y, z only (ignore velocity, accel, yaw, yaw rate)."""


# ---------------------------------------------------------------------------------------------
# Autopilot variants
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Autopilot:
    """What differs between flight stacks for this checklist."""

    name: str
    guided: int
    """HEARTBEAT.custom_mode of the mode that takes external setpoints (GUIDED / OFFBOARD)."""
    land: int
    """custom_mode of the landing mode (for messages; landing itself uses MAV_CMD_NAV_LAND)."""
    hold: int
    """custom_mode of position hold used on exit (ArduPilot keeps GUIDED holding a position target)."""
    uses_ekf_report: bool
    """Readiness from EKF_STATUS_REPORT (ArduPilot) or from PX4's own arming checks: SYS_STATUS's
    pre-arm bit healthy, with HOME_POSITION and LOCAL_POSITION_NED (PX4)."""
    takeoff_command: bool
    """ArduPilot climbs with MAV_CMD_NAV_TAKEOFF; PX4 offboard climbs on a position setpoint."""
    heartbeat_type: int = mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    """MAV_TYPE of our HEARTBEAT. PX4 sends STATUSTEXT only on links that heard a GCS's HEARTBEAT
    (measured, v1.15), so to PX4 we are a GCS, as MAVSDK is by default."""

    def set_mode_params(self, custom_mode: int) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE params 1-3 for ``custom_mode``."""
        base = float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        if self.name == "px4":  # PX4 packs main mode in bits 16-23, sub mode in bits 24-31
            return base, float((custom_mode >> 16) & 0xFF), float((custom_mode >> 24) & 0xFF)
        return base, float(custom_mode), 0.0


def _px4_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


ARDUPILOT = Autopilot("ardupilot", guided=4, land=9, hold=4, uses_ekf_report=True, takeoff_command=True)
"""ArduCopter: GUIDED = 4, LAND = 9; holds a position target in GUIDED indefinitely."""
PX4 = Autopilot(
    "px4",
    guided=_px4_mode(6),
    land=_px4_mode(4, 6),
    hold=_px4_mode(4, 3),
    uses_ekf_report=False,
    takeoff_command=False,
    heartbeat_type=mavlink.MAV_TYPE_GCS,
)
"""PX4: OFFBOARD = main 6; AUTO.LAND = main 4 sub 6; AUTO.LOITER (hold) = main 4 sub 3."""
AUTOPILOTS = {"ardupilot": ARDUPILOT, "px4": PX4}

# EKF_STATUS_REPORT: the flags ArduPilot's own autotest waits for before arming, and the error bits.
EKF_REQUIRED = (
    mavlink.EKF_ATTITUDE
    | mavlink.EKF_VELOCITY_HORIZ
    | mavlink.EKF_VELOCITY_VERT
    | mavlink.EKF_POS_HORIZ_REL
    | mavlink.EKF_POS_HORIZ_ABS
    | mavlink.EKF_POS_VERT_ABS
    | mavlink.EKF_PRED_POS_HORIZ_REL
    | mavlink.EKF_PRED_POS_HORIZ_ABS
)
EKF_ERRORS = mavlink.EKF_CONST_POS_MODE | mavlink.EKF_UNINITIALIZED | mavlink.EKF_GPS_GLITCHING


def enum_name(enum: str, value: int) -> str:
    """``MAV_RESULT_DENIED`` for (``MAV_RESULT``, 2); the number where the dialect has no name."""
    entry = mavlink.enums.get(enum, {}).get(value)
    return entry.name if entry is not None else f"{enum}({value})"


# ---------------------------------------------------------------------------------------------
# Transports: TCP client, UDP in, UDP out
# ---------------------------------------------------------------------------------------------


class _Transport:
    """Bytes in and out of one socket; ``closed`` once the peer hung up (TCP)."""

    def __init__(self, url: str, deadline: float) -> None:
        scheme, host, port = parse_link_url(url)
        self.url, self.closed = url, False
        addr = (host, port)
        self.peer: tuple[str, int] | None = None
        if scheme == "tcp":
            self.sock = self._connect_tcp(addr, deadline)
        else:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            if scheme == "udpin":
                self.sock.bind(addr)
            else:
                self.peer = addr
        self.stream = scheme == "tcp"
        self.sock.setblocking(False)

    def _connect_tcp(self, addr: tuple[str, int], deadline: float) -> socket.socket:
        """Connect, retrying while the autopilot (or simulator) is still starting."""
        delay = 0.1
        while True:
            try:
                sock = socket.create_connection(addr, timeout=max(deadline - time.monotonic(), 0.1))
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                return sock
            except OSError as exc:
                if time.monotonic() + delay > deadline:
                    raise LinkTimeout(
                        f"cannot connect to {self.url}: {exc.strerror or exc} "
                        "(is the autopilot or `sim-bridge vehicles` running on that port?)"
                    ) from None
                time.sleep(delay)  # not a state wait: nothing to read before the socket exists
                delay = min(delay * 2, 1.0)

    def read(self, timeout_s: float) -> bytes:
        """Whatever arrived within ``timeout_s`` (b"" if nothing)."""
        if self.closed:
            time.sleep(timeout_s)
            return b""
        ready, _, _ = select.select([self.sock], [], [], max(timeout_s, 0.0))
        if not ready:
            return b""
        try:
            if self.stream:
                data = self.sock.recv(65536)
                if not data:
                    self.closed = True
                return data
            data, addr = self.sock.recvfrom(65536)
            if self.peer is None:
                self.peer = addr  # udpin: answer whoever talks to us first
            return data
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            self.closed = True
            return b""

    def write(self, buf: bytes) -> None:
        if self.closed:
            return
        try:
            if self.stream:
                self.sock.sendall(buf)
            elif self.peer is not None:
                self.sock.sendto(buf, self.peer)
        except (BlockingIOError, InterruptedError):
            log.debug("socket buffer full: dropped %d bytes", len(buf))
        except OSError:
            self.closed = True

    def close(self) -> None:
        self.closed = True
        self.sock.close()


# ---------------------------------------------------------------------------------------------
# Telemetry
# ---------------------------------------------------------------------------------------------


@dataclass
class Telemetry:
    """The latest of each message we use, with the wall time (monotonic) it arrived."""

    heartbeat: Any = None
    heartbeat_wall: float = 0.0
    local_position: Any = None
    local_position_wall: float = 0.0
    attitude: Any = None
    ekf_flags: int | None = None
    home: Any = None
    gps_origin: Any = None
    """GPS_GLOBAL_ORIGIN: the EKF origin (where LOCAL_POSITION_NED is zero), latest."""
    landed_state: int | None = None
    prearm_ok: bool | None = None
    """SYS_STATUS: MAV_SYS_STATUS_PREARM_CHECK healthy (PX4 sets it when its arming checks pass)."""
    position_target: Any = None
    distance: dict[int, Any] = field(default_factory=dict)
    """DISTANCE_SENSOR by orientation."""
    statustext: collections.deque = field(default_factory=lambda: collections.deque(maxlen=20))
    """(wall time, severity, text) of recent STATUSTEXT messages (a long one's chunks joined)."""
    statustext_id: int = 0
    """STATUSTEXT.id of the last text: PX4 sends a text over 50 characters in chunks of one id."""
    acks: collections.deque = field(default_factory=lambda: collections.deque(maxlen=50))
    """COMMAND_ACK messages not yet consumed by a command."""
    vehicle_ms: int | None = None
    """The autopilot's clock: the latest ``time_boot_ms`` it sent (any message that carries one)."""
    vehicle_ms_wall: float = 0.0

    @property
    def armed(self) -> bool:
        return bool(self.heartbeat and self.heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def custom_mode(self) -> int | None:
        return None if self.heartbeat is None else self.heartbeat.custom_mode

    def statustext_since(self, wall: float) -> str:
        """The most recent STATUSTEXT that arrived after ``wall`` ('' if none)."""
        texts = [t for w, _, t in self.statustext if w >= wall]
        return texts[-1] if texts else ""


class Link:
    """A MAVLink 2 connection to one autopilot, with signing and a tlog.

    ``pump()`` reads and decodes (one reader thread); ``send(msg)`` may be called from any
    thread. Messages from other systems than the autopilot are counted as ``foreign`` and
    dropped; malformed bytes as ``bad_data``; signature failures as ``bad_signature``; a
    LOCAL_POSITION_NED or ATTITUDE with NaN, inf or absurd numbers as ``implausible_position``
    / ``implausible_attitude`` (the decision loop never sees it).
    """

    def __init__(self, cfg: LinkConfig, tlog_path: Path | None = None) -> None:
        self.cfg = cfg
        self.autopilot = AUTOPILOTS[cfg.autopilot]
        deadline = time.monotonic() + cfg.heartbeat_timeout_wall_s
        self._transport = _Transport(cfg.connect, deadline)
        self.mav = SignedMAVLink(self._transport, srcSystem=cfg.system_id, srcComponent=cfg.component_id)
        self.mav.robust_parsing = True
        self._send_lock = threading.Lock()
        self.telemetry = Telemetry()
        self.counters: collections.Counter[str] = collections.Counter()
        self.target_system = 0
        self.target_component = 0
        self.boot_wall = time.monotonic()
        self._tlog = open(tlog_path, "wb") if tlog_path is not None else None  # noqa: SIM115
        self._tlog_lock = threading.Lock()
        if cfg.signing_key:
            self._setup_signing(Path(cfg.signing_key), cfg.allow_unsigned)
        self.listeners: list = []
        """Callables ``f(msg, wall)`` run by :meth:`pump` for each accepted message."""

    # -- signing ---------------------------------------------------------------------------

    def _setup_signing(self, path: Path, allow_unsigned: bool) -> None:
        """MAVLink 2 signing: sign ours with the clock's timestamps, reject unsigned or forged theirs.

        (:mod:`uavlds.mavlink_signing`: a forged frame cannot move the accepted timestamp.)
        """
        s = self.mav.signing = ClockSigning(load_signing_key(path))
        s.allow_unsigned_callback = (lambda _mav, _msgid: True) if allow_unsigned else None
        log.info("MAVLink 2 signing on (key %s%s)", path, ", unsigned accepted" if allow_unsigned else "")

    # -- I/O --------------------------------------------------------------------------------

    @property
    def closed(self) -> bool:
        return self._transport.closed

    def send(self, msg: Any) -> None:
        """Pack (and sign) and write one message; thread-safe; logged in the tlog."""
        with self._send_lock:
            buf = msg.pack(self.mav)
            self.mav.seq = (self.mav.seq + 1) % 256
            self._transport.write(buf)
        self._log(buf)

    def _log(self, buf: bytes) -> None:
        if self._tlog is not None:
            with self._tlog_lock:
                self._tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + bytes(buf))

    def pump(self, timeout_s: float) -> list[Any]:
        """Read for at most ``timeout_s``; decode, update :attr:`telemetry`; return the accepted messages."""
        data = self._transport.read(timeout_s)
        if not data:
            return []
        wall = time.monotonic()
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:  # robust parsing should catch all; never let garbage stop a flight
            self.counters["bad_data"] += 1
            self.mav.buf, self.mav.buf_index = bytearray(), 0
            return []
        out = []
        for msg in msgs:
            if self._accept(msg, wall):
                out.append(msg)
                for listener in self.listeners:
                    try:
                        listener(msg, wall)
                    except Exception as exc:  # a listener's bug must not stop the link of a flying vehicle
                        self.counters["listener_error"] += 1
                        if self.counters["listener_error"] in (1, 10, 100, 1000):
                            log.warning(
                                "listener %s failed on %s (%d so far): %s: %s",
                                getattr(listener, "__qualname__", listener),
                                msg.get_type(),
                                self.counters["listener_error"],
                                type(exc).__name__,
                                exc,
                            )
        return out

    def _accept(self, msg: Any, wall: float) -> bool:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.counters["bad_signature" if "signature" in str(msg.reason) else "bad_data"] += 1
            return False
        if kind.startswith("UNKNOWN"):
            self.counters["unknown"] += 1
            return False
        src = msg.get_srcSystem()
        if kind == "HEARTBEAT" and self.target_system == 0 and _is_autopilot(msg):
            self.target_system, self.target_component = src, msg.get_srcComponent()
            if self.mav.srcSystem == 0:
                self.mav.srcSystem = src  # a companion computer shares its autopilot's system id
        if src != self.target_system or self.target_system == 0:
            self.counters["foreign"] += 1
            return False
        self._log(msg.get_msgbuf())
        t = self.telemetry
        if kind == "HEARTBEAT":
            if msg.get_srcComponent() == self.target_component:
                t.heartbeat, t.heartbeat_wall = msg, wall
        elif kind == "LOCAL_POSITION_NED":
            if not _plausible(msg, ("x", "y", "z"), MAX_POSITION_M, ("vx", "vy", "vz"), MAX_SPEED_MPS):
                return self._implausible("position", msg)
            t.local_position, t.local_position_wall = msg, wall
        elif kind == "ATTITUDE":
            if not _plausible(msg, ("roll", "pitch", "yaw"), 10.0, (), 0.0):
                return self._implausible("attitude", msg)
            t.attitude = msg
        elif kind == "EKF_STATUS_REPORT":
            t.ekf_flags = msg.flags
        elif kind == "HOME_POSITION":
            t.home = msg
        elif kind == "GPS_GLOBAL_ORIGIN":
            if not _plausible(msg, ("latitude",), 90e7, ("longitude",), 180e7) or abs(msg.altitude) > 1e8:
                return self._implausible("origin", msg)
            t.gps_origin = msg
        elif kind == "EXTENDED_SYS_STATE":
            t.landed_state = msg.landed_state
        elif kind == "SYS_STATUS":
            t.prearm_ok = bool(msg.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK)
        elif kind == "POSITION_TARGET_LOCAL_NED":
            t.position_target = msg
        elif kind == "DISTANCE_SENSOR":
            t.distance[msg.orientation] = msg
        elif kind == "STATUSTEXT":
            text_id = getattr(msg, "id", 0)
            if text_id and getattr(msg, "chunk_seq", 0) and t.statustext and text_id == t.statustext_id:
                wall0, severity, head = t.statustext.pop()  # the rest of a long text
                t.statustext.append((wall0, severity, (head + msg.text).strip()))
            else:
                t.statustext.append((wall, msg.severity, msg.text.strip()))
            t.statustext_id = text_id
            log.info("autopilot: %s", msg.text)
        elif kind == "COMMAND_ACK":
            t.acks.append((wall, msg))
        boot_ms = getattr(msg, "time_boot_ms", None)
        if boot_ms is not None and msg.get_srcComponent() == self.target_component:
            t.vehicle_ms, t.vehicle_ms_wall = boot_ms, wall
        self.counters["messages"] += 1
        return True

    def _implausible(self, what: str, msg: Any) -> bool:
        """Drop and count a message whose numbers cannot be true (NaN, inf, absurd)."""
        name = f"implausible_{what}"
        self.counters[name] += 1
        if self.counters[name] in (1, 10, 100, 1000):
            log.warning("dropped an implausible %s (%d so far): %s", msg.get_type(), self.counters[name], msg)
        return False

    def close(self) -> None:
        self._transport.close()
        if self._tlog is not None:
            with self._tlog_lock:
                self._tlog.close()
                self._tlog = None

    # -- helpers ----------------------------------------------------------------------------

    def time_boot_ms(self) -> int:
        """Our own boot clock for outgoing messages that carry one."""
        return int((time.monotonic() - self.boot_wall) * 1000) & 0xFFFFFFFF

    def heartbeat_age_wall_s(self) -> float:
        return time.monotonic() - self.telemetry.heartbeat_wall

    def send_heartbeat(self) -> None:
        """We are an onboard controller (to PX4: a GCS, see :attr:`Autopilot.heartbeat_type`), active."""
        self.send(
            self.mav.heartbeat_encode(
                self.autopilot.heartbeat_type,
                mavlink.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavlink.MAV_STATE_ACTIVE,
            )
        )

    def send_setpoint(self, type_mask: int, xyz: tuple[float, float, float]) -> None:
        """SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED: ``xyz`` is the position (m) or velocity (m/s) in NED."""
        pos = xyz if type_mask == TYPE_MASK_POSITION else (0.0, 0.0, 0.0)
        vel = xyz if type_mask == TYPE_MASK_VELOCITY else (0.0, 0.0, 0.0)
        self.send(
            self.mav.set_position_target_local_ned_encode(
                self.time_boot_ms(),
                self.target_system,
                self.target_component,
                mavlink.MAV_FRAME_LOCAL_NED,
                type_mask,
                *pos,
                *vel,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            )
        )


MAX_POSITION_M = 1e5
"""LOCAL_POSITION_NED farther than this from the origin (100 km) is not a position: dropped."""
MAX_SPEED_MPS = 300.0
"""LOCAL_POSITION_NED faster than this (per axis) is not a multirotor's velocity: dropped."""


def _plausible(msg: Any, a: tuple[str, ...], a_max: float, b: tuple[str, ...], b_max: float) -> bool:
    """Fields ``a`` within ``a_max`` and ``b`` within ``b_max`` in magnitude (so all finite)."""
    return all(abs(getattr(msg, f)) <= a_max for f in a) and all(abs(getattr(msg, f)) <= b_max for f in b)


def _is_autopilot(msg: Any) -> bool:
    return msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID and msg.type not in (
        mavlink.MAV_TYPE_GCS,
        mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
        mavlink.MAV_TYPE_GIMBAL,
        mavlink.MAV_TYPE_ADSB,
    )


def load_signing_key(path: Path) -> bytes:
    """The 32-byte MAVLink 2 signing key in a file (:mod:`uavlds.keyfile`: 64 hex digits or a
    passphrase, MAVProxy's ``signing setup PASSPHRASE``; the simulated vehicles read it alike)."""
    try:
        return read_key_file(path, "MAVLink signing key (link.signing_key)")
    except KeyFileError as exc:
        raise FlightlinkConfigError(str(exc)) from None


class HeartbeatSender:
    """Our 1 Hz HEARTBEAT, on its own thread, from the moment the autopilot is found."""

    def __init__(self, link: Link, period_wall_s: float = 1.0) -> None:
        self.link, self.period = link, period_wall_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="heartbeat", daemon=True)

    def start(self) -> HeartbeatSender:
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            self.link.send_heartbeat()
            self._stop.wait(self.period)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


# ---------------------------------------------------------------------------------------------
# The checklist
# ---------------------------------------------------------------------------------------------


def connect(cfg: LinkConfig, tlog_path: Path | None = None) -> Link:
    """Open the transport (retrying until ``heartbeat_timeout_wall_s``); MAVLink 2; signing if configured."""
    link = Link(cfg, tlog_path)
    log.info("connected to %s (%s)", cfg.connect, cfg.autopilot)
    return link


class VehicleTimer:
    """Seconds on the vehicle's clock since it was made: the checklist's deadlines.

    The clock is the autopilot's ``time_boot_ms`` (:attr:`Telemetry.vehicle_ms`); until it has
    sent one, the wall clock. A simulator slower than real time (a loaded host, lock-step
    physics) thus gets the whole timeout, a faster one ends sooner, a real vehicle is the same.
    """

    def __init__(self, link: Link) -> None:
        self.t = link.telemetry
        self.wall0 = time.monotonic()
        self.ms0 = self.t.vehicle_ms

    @property
    def on_vehicle_clock(self) -> bool:
        return self.t.vehicle_ms is not None

    def elapsed_s(self) -> float:
        ms = self.t.vehicle_ms
        if ms is None:
            return time.monotonic() - self.wall0
        if self.ms0 is None or ms < self.ms0:  # first timed message, or the autopilot rebooted
            self.ms0 = ms
        return (ms - self.ms0) / 1000.0

    def stalled_wall_s(self) -> float:
        """Wall seconds since the vehicle's clock last moved (0 while it has none)."""
        if self.t.vehicle_ms is None:
            return 0.0
        return time.monotonic() - max(self.t.vehicle_ms_wall, self.wall0)


def _wait(link: Link, timeout_s: float, what: str, done, timer: VehicleTimer | None = None) -> None:
    """Pump telemetry until ``done()``, else :class:`LinkTimeout` naming ``what``.

    ``timeout_s`` counts on the vehicle's clock (:class:`VehicleTimer`, from ``timer`` when given,
    else from now). A clock that stands still for the link's ``heartbeat_timeout_wall_s``
    ends the wait as well: the autopilot stopped.
    """
    timer = timer or VehicleTimer(link)
    stall_s = link.cfg.heartbeat_timeout_wall_s
    while not done():
        if timer.elapsed_s() >= timeout_s:
            clock = " of vehicle time" if timer.on_vehicle_clock else ""
            raise LinkTimeout(
                f"{what}: not within {timeout_s:g} s{clock}{autopilot_says(link, timer.wall0 - 5.0)}"
            )
        if timer.stalled_wall_s() > stall_s:
            raise LinkTimeout(f"{what}: the vehicle's clock stood still for {stall_s:g} wall seconds")
        if link.closed:
            raise LinkTimeout(f"{what}: the autopilot closed the link ({link.cfg.connect})")
        link.pump(0.05)


def autopilot_says(link: Link, since_wall: float) -> str:
    """`` (autopilot says: TEXT)`` for its latest STATUSTEXT since ``since_wall``, else ''."""
    why = link.telemetry.statustext_since(since_wall)
    return f" (autopilot says: {why})" if why else ""


def wait_heartbeat(link: Link, timeout_s: float) -> None:
    """Wait for the autopilot's HEARTBEAT; we then know its system and component ids."""
    try:
        _wait(
            link, timeout_s, f"no autopilot HEARTBEAT on {link.cfg.connect}", lambda: link.telemetry.heartbeat
        )
    except LinkTimeout as exc:
        hint = " (wrong port, or a signing key mismatch?)" if link.counters["bad_signature"] else ""
        raise LinkTimeout(f"{exc}{hint}") from None
    hb = link.telemetry.heartbeat
    log.info(
        "autopilot sysid %d comp %d (%s, %s)",
        link.target_system,
        link.target_component,
        enum_name("MAV_AUTOPILOT", hb.autopilot),
        enum_name("MAV_TYPE", hb.type),
    )


def command(
    link: Link,
    cmd: int,
    params: tuple[float, ...],
    retry_on: tuple[int, ...] = (mavlink.MAV_RESULT_TEMPORARILY_REJECTED,),
) -> None:
    """COMMAND_LONG and its COMMAND_ACK.

    Resends on timeout (confirmation counter up) and after a result in ``retry_on`` (with a
    doubling back-off); IN_PROGRESS extends the wait; other refusals raise :class:`CommandDenied`.
    """
    name = enum_name("MAV_CMD", cmd)
    cfg = link.cfg
    p = tuple(params) + (0.0,) * (7 - len(params))
    backoff = 0.25
    last = "no COMMAND_ACK"
    for attempt in range(cfg.command_retries):
        sent = time.monotonic()
        link.send(link.mav.command_long_encode(link.target_system, link.target_component, cmd, attempt, *p))
        deadline = sent + cfg.command_timeout_wall_s
        result = None
        while time.monotonic() < deadline and result is None:
            if link.closed:
                raise LinkTimeout(f"{name}: the autopilot closed the link")
            link.pump(0.05)
            acks = link.telemetry.acks
            for item in list(acks):
                wall, ack = item
                if ack.command != cmd or wall < sent or not _ack_for_us(link, ack):
                    continue
                acks.remove(item)
                if ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                    deadline = time.monotonic() + cfg.command_timeout_wall_s
                    continue
                result = ack.result
                break
        if result == mavlink.MAV_RESULT_ACCEPTED:
            log.debug("%s accepted", name)
            return
        if result is None:
            log.warning(
                "%s: no COMMAND_ACK within %g s (try %d)", name, cfg.command_timeout_wall_s, attempt + 1
            )
            continue
        last = enum_name("MAV_RESULT", result)
        why = link.telemetry.statustext_since(sent)
        if result not in retry_on or attempt == cfg.command_retries - 1:
            if not why:  # PX4 sends the reason after the ACK, in its next STATUSTEXT slot
                drain(link, 0.5)
                why = link.telemetry.statustext_since(sent)
            raise CommandDenied(name, last, why)
        log.info("%s: %s%s; retrying in %.2g s", name, last, f" ({why})" if why else "", backoff)
        drain(link, backoff)
        backoff *= 2
    raise LinkTimeout(f"{name}: {last} after {cfg.command_retries} tries of {cfg.command_timeout_wall_s:g} s")


def _ack_for_us(link: Link, ack: Any) -> bool:
    """A COMMAND_ACK from the autopilot's own component, addressed to us.

    ArduPilot and PX4 address an ACK to the command's sender (``target_system``/``_component``,
    MAVLink 2 extension fields); an autopilot that leaves them 0 addresses no one in particular
    and is taken at its word. An ACK for another client (a ground station's refused command) is
    not ours and must not end our checklist.
    """
    target = (ack.target_system, ack.target_component)
    ours = (link.mav.srcSystem, link.mav.srcComponent)
    return ack.get_srcComponent() == link.target_component and target in ((0, 0), ours)


def drain(link: Link, seconds: float) -> None:
    """Keep reading telemetry for ``seconds`` (a back-off that still drains the link)."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        link.pump(min(end - time.monotonic(), 0.05))


TELEMETRY = {
    "LOCAL_POSITION_NED": None,  # at the telemetry rate: it clocks the decisions
    "ATTITUDE": 4.0,  # yaw, for the DISTANCE_SENSOR orientations
    "DISTANCE_SENSOR": 4.0,
    "POSITION_TARGET_LOCAL_NED": 4.0,  # the setpoint echo
    "EXTENDED_SYS_STATE": 2.0,
    "HOME_POSITION": 1.0,
    "GLOBAL_POSITION_INT": 4.0,  # not read: for ground stations and map tools on the same link
}
"""Messages we ask for and their rates (Hz of vehicle time; None: the configured telemetry rate)."""


def request_telemetry(link: Link, rate_hz: float) -> None:
    """MAV_CMD_SET_MESSAGE_INTERVAL for each message we read (an autopilot sends only HEARTBEAT before).

    LOCAL_POSITION_NED (and EKF_STATUS_REPORT on ArduPilot) are required; a refusal of the
    others (e.g. no DISTANCE_SENSOR on this vehicle) is logged and flying goes on without them.
    """
    wanted = dict(TELEMETRY)
    if link.autopilot.uses_ekf_report:
        wanted["EKF_STATUS_REPORT"] = 2.0
    else:
        wanted["SYS_STATUS"] = 2.0  # PX4's pre-arm bit
    for name, hz in wanted.items():
        msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
        try:
            command(link, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, 1e6 / (hz or rate_hz)))
        except CommandDenied as exc:
            if name in ("LOCAL_POSITION_NED", "EKF_STATUS_REPORT"):
                raise
            log.info("optional telemetry %s not available: %s", name, exc)


def ekf_ready(flags: int | None) -> bool:
    """EKF_STATUS_REPORT flags good enough to fly on a local position."""
    return flags is not None and flags & EKF_REQUIRED == EKF_REQUIRED and not flags & EKF_ERRORS


def wait_ready(link: Link, timeout_s: float) -> None:
    """Wait until the autopilot can fly on a position: ArduPilot's EKF flags; PX4's pre-arm bit.

    PX4 (v1.14+) sets SYS_STATUS's MAV_SYS_STATUS_PREARM_CHECK healthy once its arming checks
    pass (EKF2 settled: about 36 s of vehicle time in SIH). Those checks include the current
    mode's: disarmed in OFFBOARD with no setpoint stream (left so by an earlier run) they never
    pass (measured, v1.15), so PX4 is first switched to AUTO.LOITER, which it accepts at once.
    """
    t = link.telemetry
    if link.autopilot.uses_ekf_report:
        what = "EKF not ready (EKF_STATUS_REPORT flags)"
        _wait(link, timeout_s, what, lambda: ekf_ready(t.ekf_flags) and t.local_position is not None)
    else:
        if t.custom_mode == link.autopilot.guided and not t.armed:
            log.info("PX4 is disarmed in OFFBOARD with no setpoint stream: switching to AUTO.LOITER")
            set_mode(link, link.autopilot.hold)
        what = "PX4 arming checks not passed (SYS_STATUS pre-arm bit, HOME_POSITION, LOCAL_POSITION_NED)"
        _wait(
            link, timeout_s, what, lambda: t.prearm_ok and t.local_position is not None and t.home is not None
        )
    log.info("estimator ready")


def wait_ekf_origin(link: Link, timeout_s: float) -> Any:
    """GPS_GLOBAL_ORIGIN, asked for with MAV_CMD_REQUEST_MESSAGE every 2 s (not waiting for the
    ACK: an autopilot may send it unasked, ArduCopter once its EKF has an origin) within
    ``timeout_s`` of vehicle time."""
    t, asked = link.telemetry, [-math.inf]

    def arrived() -> bool:
        if t.gps_origin is not None:
            return True
        if time.monotonic() - asked[0] >= 2.0:
            asked[0] = time.monotonic()
            link.send(
                link.mav.command_long_encode(
                    link.target_system,
                    link.target_component,
                    mavlink.MAV_CMD_REQUEST_MESSAGE,
                    0,
                    *(mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 0),
                )
            )
        return False

    _wait(link, timeout_s, "no GPS_GLOBAL_ORIGIN (the EKF origin) from the autopilot", arrived)
    return t.gps_origin


def set_mode(link: Link, custom_mode: int, timeout_s: float = 5.0) -> None:
    """MAV_CMD_DO_SET_MODE, confirmed by HEARTBEAT.custom_mode (resent until it shows), within
    ``timeout_s`` of vehicle time."""
    t = link.telemetry
    timer = VehicleTimer(link)
    while t.custom_mode != custom_mode:
        if timer.elapsed_s() > timeout_s:
            raise LinkTimeout(
                f"mode {custom_mode} not shown in HEARTBEAT within {timeout_s:g} s (now {t.custom_mode})"
            )
        command(link, mavlink.MAV_CMD_DO_SET_MODE, link.autopilot.set_mode_params(custom_mode))
        seen = t.heartbeat_wall
        _wait(
            link,
            2.5,
            f"no HEARTBEAT after setting mode {custom_mode}",
            lambda seen=seen: t.heartbeat_wall > seen,
        )
    log.info("mode %d confirmed by HEARTBEAT", custom_mode)


def arm(link: Link, timeout_s: float = 20.0) -> None:
    """MAV_CMD_COMPONENT_ARM_DISARM(1), confirmed by HEARTBEAT's armed flag, within ``timeout_s``
    of vehicle time: FAILED (pre-arm checks still settling: ArduPilot's "Accels inconsistent")
    and TEMPORARILY_REJECTED are retried until then, once a vehicle second."""
    timer = VehicleTimer(link)
    retry_on = (mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_FAILED)
    while True:
        try:
            command(link, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), retry_on=retry_on)
            break
        except CommandDenied as exc:
            if exc.result not in [enum_name("MAV_RESULT", r) for r in retry_on]:
                raise
            if timer.elapsed_s() + 1.0 > timeout_s:
                raise CommandDenied(
                    exc.command, f"{exc.result} for {timeout_s:g} s", exc.statustext
                ) from None
            log.info("arming refused (%s); retrying", exc.statustext or exc.result)
            wait_vehicle_s(link, 1.0)
    _wait(link, timeout_s, "armed flag not shown in HEARTBEAT", lambda: link.telemetry.armed, timer)
    log.info("armed")


def wait_vehicle_s(link: Link, seconds: float) -> None:
    """Keep reading telemetry for ``seconds`` of vehicle time."""
    timer = VehicleTimer(link)
    _wait(link, float("inf"), "wait", lambda: timer.elapsed_s() >= seconds)


def takeoff(link: Link, alt_m: float, timeout_s: float) -> None:
    """ArduPilot: MAV_CMD_NAV_TAKEOFF to ``alt_m`` above the origin, then wait for 90% of it.

    (PX4 climbs on the position setpoint that the setpoint stream already sends; see
    :func:`flightlink.loop.fly`.) Must follow arming within ArduPilot's DISARM_DELAY (10 s).
    """
    if link.autopilot.takeoff_command:
        command(link, mavlink.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, float("nan"), 0, 0, alt_m))
    wait_altitude(link, 0.9 * alt_m, timeout_s)


def wait_altitude(link: Link, alt_m: float, timeout_s: float) -> None:
    """Wait until LOCAL_POSITION_NED shows at least ``alt_m`` above the origin (z = -alt)."""
    t = link.telemetry
    _wait(
        link,
        timeout_s,
        f"climb to {alt_m:.1f} m",
        lambda: t.local_position is not None and -t.local_position.z >= alt_m,
    )
    log.info("at %.1f m", -t.local_position.z)


def land(link: Link) -> None:
    """MAV_CMD_NAV_LAND at the current position (both stacks switch to their landing mode)."""
    command(link, mavlink.MAV_CMD_NAV_LAND, (0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan")))
    log.info("landing")
