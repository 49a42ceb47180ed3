"""Real SITL autopilots: launchers, and ArduPilot's JSON physics backend on our JSBSim airframe.

**Launchers** (``sim-bridge sitl --autopilot ardupilot|px4 --binary PATH --n 5``). Facts the
launcher is built on (docs/sim_bridge.md; measured with ArduCopter 4.7, ``../shared/sitl/README.md``):

- every instance gets its own working directory (ArduPilot writes ``eeprom.bin``, logs and
  ``terrain/`` there, under a name that does not depend on the instance; PX4 its parameters
  and logs);
- ArduPilot instance ``i`` (``-I i``) serves MAVLink on TCP 5760 + 10 i (SERIAL0) and, only
  once a first client is connected there, on 5762 + 10 i and 5763 + 10 i (SERIAL1, SERIAL2);
  its simulation starts with that first client; it binds on **all interfaces** and exits at
  once with "bind failed" when a port is taken; with ``--model JSON`` it sends its servo
  packets to UDP 9002 + 10 i;
- ArduPilot's ``copter.parm`` (the simulated sensors' calibration: without it arming is
  refused) comes first in ``--defaults``, the project's parameters after it (later files win);
  the airframe tuning is only for our JSBSim airframe, ArduPilot's own quad keeps its own;
- PX4 instance ``i`` (``-i i``, 0..9) talks to an offboard API on UDP 14540 + i (it listens on
  14580 + i) and to a GCS on UDP 18570 + i (it answers whoever last wrote to that port); the
  bridge starts PX4's built-in SIH quadrotor, which needs no external simulator; PX4 leaves
  ``/tmp/px4-sock-i`` (and, when killed, ``/tmp/px4_lock-i``) behind, which the launcher removes;
- SITL does not exit when the process that launched it goes away, so every child gets its own
  process group and a parent-death signal (:func:`spawn_child`): none outlives the launcher;
- each vehicle's home (and so its EKF origin, which LOCAL_POSITION_NED is relative to) is its
  start position, given from the world origin (ArduPilot: ``--home``; PX4:
  ``PX4_HOME_LAT/LON/ALT``);
- parameters for an unattended GUIDED / OFFBOARD flight: no RC (throttle failsafe off / RC
  loss ignored in offboard), no GCS-loss failsafe, sysid k + 1 for vehicle k (ArduPilot: a
  ``--defaults`` file in the working directory; PX4: a ``px4-rc.params`` that PX4's startup script
  sources from PATH after the airframe's defaults, see :func:`px4_instances`).

**JSON physics backend** (``libraries/SITL/SIM_JSON.cpp``, ``examples/JSON/readme.md``): with
``--model JSON:127.0.0.1`` ArduPilot sends a binary servo packet per physics frame to UDP
9002 + 10 i and waits for the state, which the backend sends back to the packet's source
address as one JSON object preceded and followed by ``"\\n"``:

    servo packet, little-endian: uint16 magic (18458 for 16 channels, 29569 for 32),
    uint16 frame_rate (Hz), uint32 frame_count, uint16 pwm[16 | 32] (us)
    state: {"timestamp": s, "imu": {"gyro": [p, q, r], "accel_body": [x, y, z]},
            "position": [n, e, d], "velocity": [n, e, d], "attitude": [roll, pitch, yaw]}

A repeated frame_count is answered without stepping; a frame_count that goes backwards means
SITL restarted, and the airframe is put back where it started.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import select
import shutil
import signal
import socket
import struct
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from sim_bridge.processes import log_tail, signal_group, spawn_child
from uavlds.geodesy import GeoOrigin

if TYPE_CHECKING:  # jsbsim loads only when a JSON airframe flies: sim-bridge's parser imports this module
    from sim_bridge.airframe import Airframe

log = logging.getLogger(__name__)

SERVO_MAGIC_16 = 18458
SERVO_MAGIC_32 = 29569
_SERVO_HEADER = struct.Struct("<HHI")
SERVO_PACKET_16_SIZE = _SERVO_HEADER.size + 2 * 16
"""40 bytes."""
SERVO_PACKET_32_SIZE = _SERVO_HEADER.size + 2 * 32
"""72 bytes."""
_SERVO_PACKETS = {SERVO_MAGIC_16: struct.Struct("<HHI16H"), SERVO_MAGIC_32: struct.Struct("<HHI32H")}
"""Whole packets by magic: one unpack per frame (the backend answers 800 of them per vehicle second)."""
_STATE_FRAME = (
    '\n{"timestamp":%r,"imu":{"gyro":[%r,%r,%r],"accel_body":[%r,%r,%r]},'
    '"position":[%r,%r,%r],"velocity":[%r,%r,%r],"attitude":[%r,%r,%r]}\n'
)
"""The JSON state frame as a format: for floats the bytes ``json.dumps`` writes, in a third of its time."""
JSON_BASE_PORT = 9002
ARDUPILOT_MAVLINK_BASE_PORT = 5760
PX4_OFFBOARD_BASE_PORT = 14540
PX4_ONBOARD_BASE_PORT = 14580
PX4_GCS_BASE_PORT = 18570
PX4_MAX_INSTANCES = 10
"""PX4 gives instances 10 and up one shared offboard port (14549)."""
PWM_MIN, PWM_MAX = 1000, 2000


class SitlError(Exception):
    """A SITL launch cannot go ahead (missing binary, bad option)."""

    user_error = True


@dataclass(frozen=True)
class ServoPacket:
    """One frame of SITL's servo outputs."""

    frame_rate: int
    frame_count: int
    pwm: tuple[int, ...]
    """16 or 32 values, microseconds."""

    def encode(self) -> bytes:
        """The bytes SITL sends (used by tests and by anything playing SITL's side)."""
        if len(self.pwm) not in (16, 32):
            raise ValueError(f"servo packet: 16 or 32 channels, got {len(self.pwm)}")
        magic = SERVO_MAGIC_16 if len(self.pwm) == 16 else SERVO_MAGIC_32
        return _SERVO_HEADER.pack(magic, self.frame_rate, self.frame_count) + struct.pack(
            f"<{len(self.pwm)}H", *self.pwm
        )

    @classmethod
    def decode(cls, data: bytes) -> ServoPacket:
        """Parse a datagram; raises ValueError on a wrong size or magic."""
        if len(data) < _SERVO_HEADER.size:
            raise ValueError(f"servo packet: {len(data)} bytes is too short")
        magic = data[0] | data[1] << 8
        layout = _SERVO_PACKETS.get(magic)
        if layout is None:
            raise ValueError(f"servo packet: magic {magic}, expected {SERVO_MAGIC_16} or {SERVO_MAGIC_32}")
        if len(data) != layout.size:
            raise ValueError(f"servo packet: magic {magic} needs {layout.size} bytes, got {len(data)}")
        _, rate, count, *pwm = layout.unpack(data)
        return cls(rate, count, tuple(pwm))

    def motor_commands(self, n_motors: int = 4) -> list[float]:
        """First ``n_motors`` channels as ESC commands in [0, 1] (PWM 1000..2000 us)."""
        return [min(1.0, max(0.0, (p - PWM_MIN) / (PWM_MAX - PWM_MIN))) for p in self.pwm[:n_motors]]


def encode_state(
    timestamp_s: float,
    gyro_rps: tuple[float, float, float],
    accel_body_mss: tuple[float, float, float],
    position_ned_m: tuple[float, float, float],
    velocity_ned_mps: tuple[float, float, float],
    attitude_rad: tuple[float, float, float],
) -> bytes:
    """The JSON state frame ArduPilot expects: compact, preceded and followed by a newline."""
    values = (timestamp_s, *gyro_rps, *accel_body_mss, *position_ned_m, *velocity_ned_mps, *attitude_rad)
    return (_STATE_FRAME % tuple(map(float, values))).encode()


class JsonBackend:
    """Serves one ArduPilot SITL instance's JSON physics link with a JSBSim airframe.

    Binds UDP ``port`` (9002 + 10 i). Each new servo packet drives the ESCs from the first four
    PWM channels and steps the airframe by one physics step of ``physics_hz``, and the state is
    sent back to the sender. The packet's frame_rate (SIM_RATE_HZ, 1200 Hz by default) is only
    a suggestion ("the physics backend is free to ignore this value": SITL's clock follows the
    state's timestamp, and its simulated IMU samples at our rate); 800 Hz needs two thirds of the
    round trips and passes ArduCopter's arming check "gyro rate >= 1.8 x loop rate" (400 Hz:
    "Arm: Gyro 0 rate 400Hz < loop ratex1.8 720Hz").
    """

    def __init__(
        self,
        origin: GeoOrigin,
        start_ned_m: tuple[float, float, float],
        port: int,
        bind: str = "127.0.0.1",
        physics_hz: float = 800.0,
    ) -> None:
        self.origin = origin
        self.start_ned_m = start_ned_m
        self.physics_hz = physics_hz
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((bind, port))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.airframe: Airframe | None = None
        self.frame_rate = 0
        """SITL's suggested rate, from the latest packet (Hz)."""
        self.last_frame: int | None = None
        self.time_s = 0.0
        self.stats = {"frames": 0, "duplicates": 0, "lost": 0, "restarts": 0, "bad": 0}
        self._last_reply = b""

    def _reset(self) -> None:
        from sim_bridge.airframe import Airframe

        self.airframe = Airframe(self.origin, self.start_ned_m, 0.0, physics_hz=self.physics_hz)
        self.airframe.command_escs((0.0,) * 4)
        self.time_s = 0.0

    def handle(self, data: bytes) -> bytes | None:
        """One datagram in, the reply out (None for a datagram that is not a servo packet)."""
        try:
            pkt = ServoPacket.decode(data)
        except ValueError as exc:
            self.stats["bad"] += 1
            log.debug("json backend %d: %s", self.port, exc)
            return None
        if pkt.frame_rate <= 0:
            self.stats["bad"] += 1
            return None
        restarted = self.last_frame is not None and pkt.frame_count < self.last_frame
        if restarted:
            self.stats["restarts"] += 1
            log.info("json backend %d: frame count went back: SITL restarted, resetting", self.port)
        self.frame_rate = pkt.frame_rate
        if self.airframe is None or restarted:
            self._reset()
            self.last_frame = None
        if self.last_frame is not None and pkt.frame_count == self.last_frame:
            self.stats["duplicates"] += 1
            return self._last_reply
        if self.last_frame is not None and pkt.frame_count > self.last_frame + 1:
            self.stats["lost"] += pkt.frame_count - self.last_frame - 1
        self.last_frame = pkt.frame_count
        af = self.airframe
        af.command_escs(pkt.motor_commands(4))
        af.step()
        self.time_s += af.dt_s
        s = af.read()
        self.stats["frames"] += 1
        self._last_reply = encode_state(
            self.time_s, s.rates_rps, s.accel_body_mss, s.pos_ned_m, s.vel_ned_mps, s.euler_rad
        )
        return self._last_reply

    def poll(self, max_datagrams: int = 16, until_s: float = math.inf) -> int:
        """Answer the datagrams waiting on the socket, at most ``max_datagrams`` and none once the
        clock has passed ``until_s`` (simulated s); returns how many were served. Bounded because
        SITL answers each reply with its next packet at once: on a loaded host that packet is
        often there before this loop looks again, and an unbounded loop then serves one instance
        for ever (a harness once never got back to its checks)."""
        served = 0
        for _ in range(max_datagrams):
            if self.time_s > until_s:
                return served
            try:
                data, addr = self.sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                return served
            except OSError:
                return served
            reply = self.handle(data)
            if reply is not None:
                try:
                    self.sock.sendto(reply, addr)
                except OSError as exc:
                    log.debug("json backend %d: send failed: %s", self.port, exc)
                served += 1
        return served

    def close(self) -> None:
        self.sock.close()


LOCKSTEP_SLACK_S = 0.01
"""How far (simulated s) one JSON instance's clock may run ahead of the slowest's: 8 frames at 800 Hz."""


def serve_in_step(backends: list[JsonBackend], timeout_s: float) -> int:
    """Answer the backends' SITL instances for ``timeout_s`` wall seconds, holding back any whose
    clock is more than :data:`LOCKSTEP_SLACK_S` ahead of the slowest's; returns the frames served.

    Each instance waits for our answer to each frame (lock-step), but nothing ties one
    instance's clock to another's: answered as they asked, five instances sharing two loaded
    cores drifted up to 300 simulated seconds apart in 25 minutes, so the fastest vehicles flew
    a fifth more of their own seconds per second of the world's rules than the slowest did
    (a paper-world flight on d1d8eed, read from the vehicles' telemetry logs). Held back, an
    instance waits (re-sending its frame after 1 s) and is answered once the others have caught
    up: all of them share one simulated clock, as vehicles in one physics engine do. An
    instance that restarts goes back to 0 s, and the others wait for it."""
    if not backends:  # PX4, or ArduPilot's own model: nothing to serve
        time.sleep(timeout_s)
        return 0
    end = time.monotonic() + timeout_s
    served = 0
    while (left := end - time.monotonic()) > 0:
        floor = min(b.time_s for b in backends) + LOCKSTEP_SLACK_S
        behind = [b for b in backends if b.time_s <= floor]
        ready, _, _ = select.select([b.sock for b in behind], [], [], left)
        for b in behind:
            if b.sock in ready:
                served += b.poll(until_s=floor)
    return served


def serve_backends(
    backends: list[JsonBackend], should_stop: Callable[[], bool], timeout_s: float = 0.2
) -> None:
    """Serve every backend until ``should_stop()``, on one simulated clock (:func:`serve_in_step`)."""
    while not should_stop():
        serve_in_step(backends, timeout_s)


# ---------------------------------------------------------------------------------------------
# Launchers
# ---------------------------------------------------------------------------------------------

ARDUPILOT_HOWTO = (
    "ArduPilot SITL binary not found. Build it with:\n"
    "  git clone --recursive https://github.com/ArduPilot/ardupilot && cd ardupilot\n"
    "  Tools/environment_install/install-prereqs-ubuntu.sh -y && . ~/.profile\n"
    "  ./waf configure --board sitl && ./waf copter\n"
    "then pass --binary ardupilot/build/sitl/bin/arducopter"
)
PX4_HOWTO = (
    "PX4 SITL binary not found. Build it with:\n"
    "  git clone --recursive --branch v1.15.2 https://github.com/PX4/PX4-Autopilot && cd PX4-Autopilot\n"
    "  bash Tools/setup/ubuntu.sh --no-nuttx --no-sim-tools && make px4_sitl_default\n"
    "then pass --binary PX4-Autopilot/build/px4_sitl_default/bin/px4"
)

ARDUPILOT_UNATTENDED = {
    "FS_THR_ENABLE": 0,  # no RC transmitter: no throttle failsafe
    "FS_GCS_ENABLE": 0,  # flightlink is not a ground station: no GCS-loss failsafe
    "GUID_TIMEOUT": 3,  # s: a GUIDED velocity setpoint expires (flightlink streams them)
    "DISARM_DELAY": 10,  # s: armed and landed this long -> disarms (ArduPilot's default)
}
"""Parameters every instance gets for an unattended GUIDED flight (on top of copter.parm)."""

ARDUPILOT_TRACKING = {
    "WPNAV_ACCEL": 500,  # cm/s^2 (250): the kinematic lag starts at 2 u/s^2 = 4 m/s^2
    "PSC_JERK_XY": 30,  # m/s^3 (5): that acceleration within 0.2 s, not 1
    "WPNAV_ACCEL_Z": 500,  # cm/s^2 (100): a climb reversed into a descent took 2.6 s to 63 %
    "PSC_JERK_Z": 30,  # m/s^3 (5)
    "WPNAV_SPEED_DN": 250,  # cm/s (150): a move down is 1 u/s = 2 m/s
}
"""Velocity-response tuning for the policy's moves (ArduPilot's default, :data:`DEFAULT_TUNING`):
the kinematic world follows a commanded velocity with a first-order lag of 0.5 s (63 % after
0.5 s); ArduCopter's stock shaping took 0.85 s level, 1.3 s reversed and 2.6 s from a climb
into a descent, and descends at 1.5 m/s. Measured with ``reports/fidelity/step_response.py`` (docs/sim_bridge.md,
"Velocity response")."""

ARDUPILOT_JSON_AIRFRAME = {
    "FRAME_CLASS": 1,  # quad
    "FRAME_TYPE": 1,  # X (copter.parm's 0 is SITL's own "+" model)
    "MOT_THST_EXPO": 1.0,  # our rotors: thrust = T_MAX * c^2
    "MOT_THST_HOVER": 0.49,  # 1.5 kg * g / (4 * 7.5 N)
    "MOT_PWM_MIN": 1000,
    "MOT_PWM_MAX": 2000,
    "MOT_SPIN_ARM": 0.1,
    "MOT_SPIN_MIN": 0.15,
}
"""Airframe tuning for our JSBSim quadrotor over the JSON backend, only there: ArduPilot's own
model keeps copter.parm's tuning (MOT_THST_HOVER 0.39, MOT_THST_EXPO 0.65, FRAME_TYPE 0)."""

COPTER_PARM = "copter.parm"
COPTER_PARM_IN_SOURCE = Path("Tools/autotest/default_params/copter.parm")
"""ArduPilot's SITL defaults for a copter (the simulated sensors' calibration among them), the
file ``sim_vehicle.py`` passes; this path in the source tree of ``build/sitl/bin/arducopter``."""

PX4_PARAMS = {
    "NAV_RCL_ACT": 0,  # RC loss: no action (there is no RC)
    "COM_RCL_EXCEPT": 4,  # ignore RC loss in offboard
    "NAV_DLL_ACT": 0,  # GCS data-link loss: no action
    "COM_RC_IN_MODE": 4,  # no RC: none needed to arm
    "COM_OF_LOSS_T": 1.0,  # offboard stream lost after 1 s (of wall time: scaled by the speed factor)
    "COM_OBL_RC_ACT": 5,  # offboard loss: hold position (AUTO.LOITER)
    "COM_DISARM_PRFLT": 10.0,  # disarm 10 s after arming without a takeoff
}
"""PX4 parameters for an unattended OFFBOARD flight, written to each instance's ``px4-rc.params``."""

PX4_TRACKING = {
    "MPC_XY_VEL_P_ACC": 3.0,  # 1/s (1.8)
    "MPC_XY_VEL_I_ACC": 1.5,  # 1/s^2 (0.4): SIH's drag held a 2 m/s command at 1.6 m/s for seconds
    "MPC_Z_VEL_MAX_DN": 2.5,  # m/s (1.5): a move down is 1 u/s = 2 m/s
}
"""Velocity-response tuning for the policy's moves, as :data:`ARDUPILOT_TRACKING` (the default,
:data:`DEFAULT_TUNING`): PX4's stock gains reached 63 % of a level step after 0.75-0.9 s and
flew a 1 u/s command at 0.7-0.8 u/s three seconds on; tuned, 0.4-0.5 s and 0.92-0.94 u/s.
With flightlink's geofence floor from the rangefinder, tuned PX4 kept 105 % (paper-world
bundle) and 103 % (shipped bundle) of the kinematic Score against 82 % and 92 % stock, no
collision added (reports/fidelity, "px4-paper-maac-tuned-rangefinder",
"px4-default-tuned-rangefinder"); before that floor SIH's vehicles, descending faster, were
left on the ground more often ("px4-paper-maac-tuned")."""

TUNINGS = ("tracking", "stock")
"""``--tuning``: tracking (:data:`ARDUPILOT_TRACKING` / :data:`PX4_TRACKING`) or the autopilot's own."""
DEFAULT_TUNING = {"ardupilot": "tracking", "px4": "tracking"}
"""The velocity-response tuning each launcher applies unless asked otherwise (``--tuning``)."""


def resolved_tuning(autopilot: str, tuning: str | None) -> str:
    """``tuning``, or (None) the autopilot's default in :data:`DEFAULT_TUNING`."""
    return tuning or DEFAULT_TUNING[autopilot]


PX4_RC_MAVLINK = """#!/bin/sh
# uavlds: PX4's SITL MAVLink links, lean (PX4's own: etc/init.d-posix/px4-rc.mavlink)
offboard_local=$((14580+px4_instance))
offboard_remote=$((14540+px4_instance))
gcs_local=$((18570+px4_instance))

# GCS link (true positions for the world server, observers): answers whoever writes to it
mavlink start -x -u $gcs_local -r 4000000 -m minimal
mavlink stream -u $gcs_local -s GLOBAL_POSITION_INT -r 10

# API/offboard link (flightlink): PX4's onboard set without the high-rate streams flightlink does not read
mavlink start -x -u $offboard_local -r 4000000 -m onboard -o $offboard_remote
for s in HIGHRES_IMU ATTITUDE_QUATERNION ODOMETRY GLOBAL_POSITION_INT ALTITUDE ATTITUDE_TARGET \\
        SERVO_OUTPUT_RAW_0 VFR_HUD GPS_RAW_INT SCALED_PRESSURE
do
    mavlink stream -u $offboard_local -s $s -r 0
done
"""
"""Replaces PX4's ``px4-rc.mavlink`` (found first on PATH): only the offboard and GCS links, at
rates that a lock-step PX4 running several times faster than real time does not multiply into
thousands of messages per wall second (the SIH display, camera and gimbal links are left out).
The GCS link streams GLOBAL_POSITION_INT unasked: PX4 drops commands that arrive before its
startup script ends, which is when that link starts."""


@dataclass
class SitlInstance:
    """One autopilot process to start: its command line, environment and ports."""

    index: int
    """The instance number (``-I`` / ``-i``): it picks the ports."""
    workdir: Path
    argv: list[str]
    env: dict[str, str] = field(default_factory=dict)
    mavlink: str = ""
    """How a client connects (``tcp:127.0.0.1:5760`` / ``udpin:0.0.0.0:14540``)."""
    json_port: int | None = None
    home: GeoOrigin | None = None
    """Where the vehicle starts (its home and EKF origin)."""
    ports: list[tuple[str, int]] = field(default_factory=list)
    """(``"tcp"`` | ``"udp"``, port) the instance binds: checked free before it starts."""
    leftovers: list[Path] = field(default_factory=list)
    """Files outside ``workdir`` that :meth:`Launcher.stop` removes once the process has ended."""


def find_binary(autopilot: str, binary: str | None) -> Path:
    """The SITL executable, or :class:`SitlError` telling how to get one."""
    howto = ARDUPILOT_HOWTO if autopilot == "ardupilot" else PX4_HOWTO
    if binary:
        path = Path(binary)
        if path.is_file() and os.access(path, os.X_OK):
            return path.resolve()
        found = shutil.which(binary)
        if found:
            return Path(found)
        why = "not executable" if path.is_file() else "no such file"
        raise SitlError(f"--binary {binary}: {why}.\n{howto}")
    found = shutil.which("arducopter" if autopilot == "ardupilot" else "px4")
    if found:
        return Path(found)
    raise SitlError(howto)


def find_copter_parm(binary: Path) -> Path:
    """ArduPilot's copter.parm: beside the binary, else in the source tree the binary was built in."""
    for path in (binary.parent / COPTER_PARM, binary.parent.parent.parent.parent / COPTER_PARM_IN_SOURCE):
        if path.is_file():
            return path.resolve()
    raise SitlError(
        f"{binary}: ArduPilot's {COPTER_PARM} is neither beside it nor in its source tree "
        f"({COPTER_PARM_IN_SOURCE}); copy that file next to the binary (without it arming is refused: "
        "'3D Accel calibration needed')"
    )


def ardupilot_ports(index: int, json_backend: bool) -> list[tuple[str, int]]:
    """The ports of instance ``index``: TCP 5760..5763 + 10 i, bound by SITL on all interfaces, and
    with ``json_backend`` UDP 9002 + 10 i, which the backend binds."""
    base = ARDUPILOT_MAVLINK_BASE_PORT + 10 * index
    ports = [("tcp", base + k) for k in range(4)]
    return ports + ([("udp", JSON_BASE_PORT + 10 * index)] if json_backend else [])


def ports_in_use(ports: list[tuple[str, int]]) -> list[tuple[str, int]]:
    """The ones of ``ports`` that cannot be bound on all interfaces now (as SITL binds them)."""
    taken = []
    for kind, port in ports:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM if kind == "tcp" else socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as SITL: TIME_WAIT is no conflict
            sock.bind(("0.0.0.0", port))
        except OSError:
            taken.append((kind, port))
        finally:
            sock.close()
    return taken


def first_free_ardupilot_index(n: int, json_backend: bool, first: int = 0) -> int:
    """The lowest instance number >= ``first`` whose ``n`` consecutive instances have all ports free."""
    for i in range(first, 500):
        if not ports_in_use([p for k in range(i, i + n) for p in ardupilot_ports(k, json_backend)]):
            return i
    raise SitlError(f"no {n} consecutive ArduPilot SITL instance numbers from {first} have their ports free")


def ardupilot_instances(
    binary: Path,
    n: int,
    workroot: Path,
    origin: GeoOrigin,
    json_host: str | None = "127.0.0.1",
    first_index: int = 0,
    starts_ned_m: list[tuple[float, float, float]] | None = None,
    tuning: str | None = None,
) -> list[SitlInstance]:
    """ArduCopter SITL for vehicles 0..n-1 as instances ``first_index + k``; ``json_host`` None
    uses ArduPilot's own quad model. Vehicle k starts (home) at ``starts_ned_m[k]`` from
    ``origin`` (default: all at the origin) and is sysid k + 1. ``tuning``: ``tracking`` adds
    :data:`ARDUPILOT_TRACKING`, ``stock`` keeps ArduCopter's velocity response (None: the default,
    :func:`resolved_tuning`)."""
    copter_parm = find_copter_parm(binary)
    out = []
    for k in range(n):
        i = first_index + k
        wd = workroot.resolve() / f"ardupilot_{i}"  # absolute: SITL runs inside it
        wd.mkdir(parents=True, exist_ok=True)
        params = dict(
            ARDUPILOT_UNATTENDED,
            **(ARDUPILOT_TRACKING if resolved_tuning("ardupilot", tuning) == "tracking" else {}),
            SYSID_THISMAV=k + 1,
        )
        if json_host:
            params |= ARDUPILOT_JSON_AIRFRAME
        (wd / "uavlds.parm").write_text("".join(f"{name} {v}\n" for name, v in params.items()))
        lat, lon, alt = origin.to_geodetic(
            *(starts_ned_m[k] if starts_ned_m is not None else (0.0, 0.0, 0.0))
        )
        home = GeoOrigin(round(lat, 9), round(lon, 9), round(alt, 3))  # as written on the command line
        argv = [
            str(binary),
            "-I",
            str(i),
            "-w",  # wipe the eeprom: the defaults files, not an earlier run's parameters, apply
            "--model",
            f"JSON:{json_host}" if json_host else "+",
            "--home",
            f"{home.lat_deg},{home.lon_deg},{home.alt_m},0",
            "--defaults",
            f"{copter_parm},{wd / 'uavlds.parm'}",  # later files win
            "--sysid",
            str(k + 1),
        ]
        out.append(
            SitlInstance(
                i,
                wd,
                argv,
                mavlink=f"tcp:127.0.0.1:{ARDUPILOT_MAVLINK_BASE_PORT + 10 * i}",
                json_port=JSON_BASE_PORT + 10 * i if json_host else None,
                home=home,
                ports=ardupilot_ports(i, json_backend=False),  # 9002 + 10 i is the backend's
            )
        )
    return out


def px4_instances(
    binary: Path,
    n: int,
    workroot: Path,
    origin: GeoOrigin,
    speed_factor: float = 1.0,
    indices: list[int] | None = None,
    extra_params: dict[str, float] | None = None,
    tuning: str | None = None,
) -> list[SitlInstance]:
    """PX4 SITL instances (``indices``, default 0..n-1) with PX4's SIH quadrotor, airframe 10040.

    Each working directory gets a ``bin/`` holding links to the server as ``px4`` and as every
    ``px4-<command>`` client next to it (PX4's startup script runs its commands through those
    clients, found on PATH, which starts with the directory of the server it was started as; a
    copied build can have lost those links), ``px4-alias.sh``, and ``px4-rc.params``: PX4's rcS
    sources that file from PATH after the airframe's defaults, so the parameters there win
    (:data:`PX4_PARAMS`, the SIH home at ``origin``). PX4 v1.15 does not read ``PX4_PARAM_*``
    environment variables. ``speed_factor`` (``PX4_SIM_SPEED_FACTOR``) runs SIH in lock-step that
    many times faster than real time; COM_OF_LOSS_T is scaled with it (it counts vehicle time).
    ``tuning`` ``tracking`` adds :data:`PX4_TRACKING` (None: the default, :func:`resolved_tuning`);
    ``extra_params`` are written after both.
    """
    indices = list(range(n)) if indices is None else indices
    if len(indices) != n or not all(0 <= i < PX4_MAX_INSTANCES for i in indices):
        raise SitlError(f"PX4: up to {PX4_MAX_INSTANCES} instances, numbered 0-9 (asked {n}: {indices})")
    if speed_factor <= 0:
        raise SitlError(f"PX4: the speed factor must be positive, got {speed_factor:g}")
    params = dict(
        PX4_PARAMS,
        COM_OF_LOSS_T=PX4_PARAMS["COM_OF_LOSS_T"] * max(speed_factor, 1.0),
        SIH_LOC_LAT0=round(origin.lat_deg * 1e7),  # integer, 1e-7 degrees
        SIH_LOC_LON0=round(origin.lon_deg * 1e7),
        SIH_LOC_H0=origin.alt_m,
        **(PX4_TRACKING if resolved_tuning("px4", tuning) == "tracking" else {}),
        **(extra_params or {}),
    )
    clients = sorted(p.name for p in binary.parent.glob("px4-*") if p.name != "px4-alias.sh")
    out = []
    for i in indices:
        wd = workroot.resolve() / f"px4_{i}"  # absolute: PX4 runs inside it, started by a path in it
        bin_dir = wd / "bin"
        bin_dir.mkdir(parents=True, exist_ok=True)
        for name in ["px4", *clients]:
            (bin_dir / name).unlink(missing_ok=True)
            (bin_dir / name).symlink_to(binary)
        (bin_dir / "px4-alias.sh").unlink(missing_ok=True)
        (bin_dir / "px4-alias.sh").symlink_to(binary.parent / "px4-alias.sh")
        (bin_dir / "px4-rc.params").write_text("".join(f"param set {k} {v}\n" for k, v in params.items()))
        (bin_dir / "px4-rc.mavlink").write_text(PX4_RC_MAVLINK)
        env = {"PX4_SYS_AUTOSTART": "10040", "PX4_SIMULATOR": "sihsim"}  # MAV_SYS_ID: i + 1, set by rcS
        if speed_factor != 1.0:
            env["PX4_SIM_SPEED_FACTOR"] = f"{speed_factor:g}"
        argv = [str(bin_dir / "px4"), "-i", str(i), "-d", str(binary.parent.parent / "etc"), "-w", str(wd)]
        argv += ["-s", "etc/init.d-posix/rcS"]
        tmp = [Path(f"/tmp/px4-sock-{i}"), Path(f"/tmp/px4_lock-{i}")]
        out.append(
            SitlInstance(
                i, wd, argv, env, mavlink=f"udpin:127.0.0.1:{PX4_OFFBOARD_BASE_PORT + i}", leftovers=tmp
            )
        )
    return out


def free_px4_indices(n: int, first: int = 0) -> list[int]:
    """The lowest ``n`` PX4 instance numbers from ``first`` whose lock file is absent and whose UDP ports are free."""
    found = []
    for i in range(first, PX4_MAX_INSTANCES):
        ports = (PX4_OFFBOARD_BASE_PORT + i, PX4_ONBOARD_BASE_PORT + i, PX4_GCS_BASE_PORT + i)
        if not Path(f"/tmp/px4_lock-{i}").exists() and all(_udp_free(p) for p in ports):
            found.append(i)
            if len(found) == n:
                return found
    raise SitlError(f"PX4: {n} free instance number(s) needed, found only {found} (see /tmp/px4_lock-*)")


def _udp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


class Launcher:
    """Starts the instances as children and stays their parent; :meth:`stop` ends them."""

    def __init__(self, instances: list[SitlInstance]) -> None:
        self.instances = instances
        self.procs: list[subprocess.Popen] = []

    def start(self) -> None:
        """Check every instance's ports, then start them all; :class:`SitlError` if one cannot start."""
        for inst in self.instances:
            taken = ports_in_use(inst.ports)
            if taken:
                names = ", ".join(f"{kind.upper()} {port}" for kind, port in taken)
                raise SitlError(
                    f"SITL instance {inst.index}: port {names} already in use (another SITL or program); "
                    "choose other instance numbers"
                )
        for inst in self.instances:
            try:
                popen = spawn_child(
                    inst.argv, inst.workdir / "sitl.log", inst.workdir, inst.env, inst.leftovers
                )
            except OSError as exc:
                self.stop()
                raise SitlError(f"cannot start {inst.argv[0]}: {exc.strerror or exc}") from None
            self.procs.append(popen)
            log.info("started %s (pid %d) in %s", " ".join(inst.argv), popen.pid, inst.workdir)

    def alive(self) -> list[bool]:
        return [p.poll() is None for p in self.procs]

    def problem(self) -> str | None:
        """One paragraph on the first instance that exited (a taken port named as such), or None."""
        for inst, p in zip(self.instances, self.procs):
            code = p.poll()
            if code is None:
                continue
            log_path = inst.workdir / "sitl.log"
            try:
                text = log_path.read_text(errors="replace")
            except OSError:
                text = ""
            bind = [line for line in text.splitlines() if "bind failed" in line]
            if bind:
                return f"SITL instance {inst.index}: a port is taken ({bind[0].strip()}); choose other instance numbers"
            how = f"was killed by {signal.Signals(-code).name}" if code < 0 else f"exited with code {code}"
            return f"SITL instance {inst.index} (pid {p.pid}) {how}; its last output ({log_path}):\n{log_tail(log_path)}"
        return None

    def stop(self, timeout_s: float = 10.0) -> None:
        """SIGTERM each child's group, SIGKILL what is still there after ``timeout_s``, remove leftovers.

        Every group gets both signals, also one whose leader has already exited: PX4's startup
        script and its clients outlive a PX4 that died.
        """
        for p in self.procs:
            signal_group(p, signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        for p in self.procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(max(0.0, deadline - time.monotonic()))
            signal_group(p, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(5)
        for inst, _ in zip(self.instances, self.procs):  # only those started here
            for path in inst.leftovers:
                path.unlink(missing_ok=True)
