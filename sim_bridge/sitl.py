"""Real SITL autopilots: launchers, and ArduPilot's JSON physics backend on our JSBSim airframe.

**Launchers** (``sim-bridge sitl --autopilot ardupilot|px4 --binary PATH --n 5``). Facts the
launcher is built on (DESIGN §7):

- every instance gets its own working directory (ArduPilot writes ``eeprom.bin``, logs and
  ``terrain/`` there; PX4 its parameters and logs);
- ArduPilot instance ``i`` (``-I i``) serves MAVLink on TCP 5760 + 10 i and sends its servo
  packets to UDP 9002 + 10 i; its simulation starts only once the first MAVLink client has
  connected; it binds its TCP ports on **all interfaces** (say so to the user);
- PX4 instance ``i`` (``-i i``, 0..9) talks to an offboard API on UDP 14540 + i (it listens on
  14580 + i) and to a GCS on UDP 18570 + i (it answers whoever last wrote to that port); the
  bridge starts PX4's built-in SIH quadrotor, which needs no external simulator; PX4 leaves
  ``/tmp/px4-sock-i`` (and, when killed, ``/tmp/px4_lock-i``) behind, which the launcher removes;
- SITL exits when the process that launched it goes away, so the launcher stays the parent
  until it is stopped, and then stops its children;
- the home of every instance is the world origin, so every vehicle's local NED origin is the
  world's (ArduPilot: ``--home``; PX4: ``PX4_HOME_LAT/LON/ALT``);
- parameters for an unattended GUIDED / OFFBOARD flight: no RC (throttle failsafe off / RC
  loss ignored in offboard), no GCS-loss failsafe, sysid i + 1 (ArduPilot: a ``--defaults``
  file in the working directory; PX4: a ``px4-rc.params`` that PX4's startup script sources
  from PATH after the airframe's defaults, see :func:`px4_instances`).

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

import json
import logging
import os
import selectors
import shutil
import signal
import socket
import struct
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from sim_bridge.airframe import Airframe, GeoOrigin

log = logging.getLogger(__name__)

SERVO_MAGIC_16 = 18458
SERVO_MAGIC_32 = 29569
_SERVO_HEADER = struct.Struct("<HHI")
SERVO_PACKET_16_SIZE = _SERVO_HEADER.size + 2 * 16
"""40 bytes."""
SERVO_PACKET_32_SIZE = _SERVO_HEADER.size + 2 * 32
"""72 bytes."""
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
        magic, rate, count = _SERVO_HEADER.unpack_from(data)
        n = {SERVO_MAGIC_16: 16, SERVO_MAGIC_32: 32}.get(magic)
        if n is None:
            raise ValueError(f"servo packet: magic {magic}, expected {SERVO_MAGIC_16} or {SERVO_MAGIC_32}")
        if len(data) != _SERVO_HEADER.size + 2 * n:
            raise ValueError(
                f"servo packet: magic {magic} needs {_SERVO_HEADER.size + 2 * n} bytes, got {len(data)}"
            )
        return cls(rate, count, struct.unpack_from(f"<{n}H", data, _SERVO_HEADER.size))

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
    doc = {
        "timestamp": timestamp_s,
        "imu": {"gyro": list(gyro_rps), "accel_body": list(accel_body_mss)},
        "position": list(position_ned_m),
        "velocity": list(velocity_ned_mps),
        "attitude": list(attitude_rad),
    }
    return b"\n" + json.dumps(doc, separators=(",", ":")).encode() + b"\n"


class JsonBackend:
    """Serves one ArduPilot SITL instance's JSON physics link with a JSBSim airframe.

    Binds UDP ``port`` (9002 + 10 i). Each servo packet steps the airframe by one SITL frame
    (1 / frame_rate s; the airframe is rebuilt at that physics rate) with the ESCs driven from
    the first four PWM channels, and the state is sent back to the sender.
    """

    def __init__(
        self,
        origin: GeoOrigin,
        start_ned_m: tuple[float, float, float],
        port: int,
        bind: str = "127.0.0.1",
    ) -> None:
        self.origin = origin
        self.start_ned_m = start_ned_m
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((bind, port))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.airframe: Airframe | None = None
        self.frame_rate = 0
        self.last_frame: int | None = None
        self.time_s = 0.0
        self.stats = {"frames": 0, "duplicates": 0, "lost": 0, "restarts": 0, "bad": 0}
        self._last_reply = b""

    def _reset(self, frame_rate: int) -> None:
        self.airframe = Airframe(self.origin, self.start_ned_m, 0.0, physics_hz=float(frame_rate))
        self.airframe.command_escs((0.0,) * 4)
        self.frame_rate = frame_rate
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
        if self.airframe is None or restarted or pkt.frame_rate != self.frame_rate:
            self._reset(pkt.frame_rate)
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

    def poll(self) -> int:
        """Answer every datagram waiting on the socket; returns how many were served."""
        served = 0
        while True:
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

    def close(self) -> None:
        self.sock.close()


def serve_backends(
    backends: list[JsonBackend], should_stop: Callable[[], bool], timeout_s: float = 0.2
) -> None:
    """Serve every backend until ``should_stop()``: SITL runs lock-step, so this just answers."""
    sel = selectors.DefaultSelector()
    for b in backends:
        sel.register(b.sock, selectors.EVENT_READ, b)
    try:
        while not should_stop():
            for key, _ in sel.select(timeout_s):
                key.data.poll()
    finally:
        sel.close()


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
    "  git clone --recursive https://github.com/PX4/PX4-Autopilot && cd PX4-Autopilot\n"
    "  bash Tools/setup/ubuntu.sh && make px4_sitl\n"
    "then pass --binary PX4-Autopilot/build/px4_sitl_default/bin/px4"
)

ARDUPILOT_PARAMS = {
    "FRAME_CLASS": 1,  # quad
    "FRAME_TYPE": 1,  # X
    "FS_THR_ENABLE": 0,  # no RC: no throttle failsafe
    "FS_GCS_ENABLE": 0,
    "GUID_TIMEOUT": 3,
    "DISARM_DELAY": 10,
    "MOT_THST_EXPO": 1.0,  # our rotors: thrust = T_MAX * c^2
    "MOT_THST_HOVER": 0.49,  # 1.5 kg * g / (4 * 7.5 N)
    "MOT_PWM_MIN": 1000,
    "MOT_PWM_MAX": 2000,
    "MOT_SPIN_ARM": 0.1,
    "MOT_SPIN_MIN": 0.15,
}
"""Extra defaults for ArduCopter flying the bridge's airframe over the JSON backend, unattended."""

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
    workdir: Path
    argv: list[str]
    env: dict[str, str] = field(default_factory=dict)
    mavlink: str = ""
    """How a client connects (``tcp:127.0.0.1:5760`` / ``udpin:0.0.0.0:14540``)."""
    json_port: int | None = None
    leftovers: list[Path] = field(default_factory=list)
    """Files the process leaves behind, removed by :meth:`Launcher.stop` once it has ended."""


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
        raise SitlError(f"--binary {binary}: not an executable file.\n{howto}")
    found = shutil.which("arducopter" if autopilot == "ardupilot" else "px4")
    if found:
        return Path(found)
    raise SitlError(howto)


def ardupilot_instances(
    binary: Path, n: int, workroot: Path, origin: GeoOrigin, json_host: str | None = "127.0.0.1"
) -> list[SitlInstance]:
    """ArduCopter SITL instances 0..n-1; ``json_host`` None uses SITL's own quad model."""
    out = []
    for i in range(n):
        wd = workroot / f"ardupilot_{i}"
        wd.mkdir(parents=True, exist_ok=True)
        params = dict(ARDUPILOT_PARAMS, SYSID_THISMAV=i + 1)
        (wd / "uavlds.parm").write_text("".join(f"{k} {v}\n" for k, v in params.items()))
        argv = [
            str(binary),
            "-I",
            str(i),
            "--model",
            f"JSON:{json_host}" if json_host else "quad",
            "--home",
            f"{origin.lat_deg},{origin.lon_deg},{origin.alt_m},0",
            "--defaults",
            str(wd / "uavlds.parm"),
            "--sysid",
            str(i + 1),
        ]
        out.append(
            SitlInstance(
                i,
                wd,
                argv,
                mavlink=f"tcp:127.0.0.1:{ARDUPILOT_MAVLINK_BASE_PORT + 10 * i}",
                json_port=JSON_BASE_PORT + 10 * i if json_host else None,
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
    ``extra_params`` are written after :data:`PX4_PARAMS`.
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
        **(extra_params or {}),
    )
    clients = sorted(p.name for p in binary.parent.glob("px4-*") if p.name != "px4-alias.sh")
    out = []
    for i in indices:
        wd = workroot / f"px4_{i}"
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
        for inst in self.instances:
            log_file = open(inst.workdir / "sitl.log", "wb")  # noqa: SIM115 - lives as long as the child
            self.procs.append(
                subprocess.Popen(
                    inst.argv,
                    cwd=inst.workdir,
                    env={**os.environ, **inst.env},
                    stdin=subprocess.DEVNULL,
                    stdout=log_file,
                    stderr=subprocess.STDOUT,
                    start_new_session=True,  # PX4 -d: a daemon with no terminal; Ctrl-C reaches the launcher only
                )
            )
            log_file.close()  # the child holds its own copy
            log.info("started %s (pid %d) in %s", " ".join(inst.argv), self.procs[-1].pid, inst.workdir)

    def alive(self) -> list[bool]:
        return [p.poll() is None for p in self.procs]

    def stop(self, timeout_s: float = 10.0) -> None:
        """SIGTERM each child, then SIGKILL what is still there after ``timeout_s``."""
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        for p in self.procs:
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        for inst, _ in zip(self.instances, self.procs):  # only those started here
            for path in inst.leftovers:
                path.unlink(missing_ok=True)
