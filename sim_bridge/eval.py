"""SITL-in-the-loop evaluation: ``sim-bridge eval`` flies a policy bundle on simulated airframes.

One command runs the whole deployment chain and the kinematic evaluation of the same bundle on
the same seeds, and puts them side by side:

    world server + N vehicles  <-- MAVLink (TCP) -->  N x ``flightlink run`` processes
                (this process)  <----- Zenoh ----->   (one per vehicle, own process group)

- **Vehicles**: ``--airframe jsbsim`` runs the bridge's JSBSim quadrotors in this process
  (:class:`sim_bridge.vehicles.Fleet`, each behind its own MAVLink TCP port); ``ardupilot``,
  ``ardupilot-json`` (ArduPilot flying our JSBSim airframe over the JSON backend) and ``px4``
  launch real SITL instances (:mod:`sim_bridge.sitl`) when their binaries are present.
- **World server**: :class:`sim_bridge.world_server.WorldServer` runs the uavlds rules on the
  vehicles' true positions and publishes the world over Zenoh; its episodes are seeded as
  ``uavlds eval``'s (``episode_seeds``), so both sides meet the same worlds.
- **flightlink**: one ``flightlink run`` per vehicle, started as a process with only MAVLink
  and Zenoh between it and the rest (this module never imports flightlink or torch).

The kinematic side is :func:`uavlds.evaluation.evaluate` of the bundle (ONNX Runtime, via the
torch-free bundle loader of ``policy_export``). Written under ``--out``: ``table.txt`` (both
metric tables side by side plus flightlink's safety interventions), ``metrics.json``
(summaries, per-episode values, process events), ``top_view.png`` and ``trajectory_3d.png``
(episode 0, simulated tracks solid, kinematic tracks dashed), ``tracks.npz`` and ``logs/``
(each flightlink's decision log, MAVLink tlog and console output).

Robustness: every wait has a deadline (start-up, staging, each episode, the whole run); a
process that dies is reported with the tail of its output and ends the run (exit code 1,
finished episodes are still written); SIGINT/SIGTERM end it cleanly (exit 130); every process
started here is stopped (SIGTERM to its process group, then SIGKILL), also on exceptions and
at interpreter exit.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import json
import logging
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sim_bridge.processes import log_tail, signal_group, spawn_child
from uavlds.config import WorldConfig, config_from_dict, config_to_dict, load_config
from uavlds.evaluation import EvalResult, format_table

log = logging.getLogger(__name__)

AIRFRAMES = ("jsbsim", "ardupilot", "ardupilot-json", "px4")
FIRST_STAGING_SPEEDUP = 2.0
"""Vehicle clock rate (x real time) until every vehicle first reaches its spawn point: the
flightlink processes start, connect, arm and take off on the wall clock, and a vehicle that
is armed but not flying disarms after 10 s of vehicle time (DISARM_DELAY)."""
STARTUP_TIMEOUT_WALL_S = 180.0
"""Wall seconds for start-up with the bridge's vehicles (paced by the harness): processes up,
vehicles armed, airborne and at their spawn points; also the wait for SITL's truth links."""
SITL_STARTUP_TIMEOUT_S = 180.0
"""The same for SITL, in vehicle seconds (SITL keeps its own clock, which lock-step physics on a
loaded host can slow far below real time; ArduCopter's EKF alone takes 42 s of it)."""
STAGING_TIMEOUT_S = 90.0
"""Vehicle seconds for the vehicles to reach the spawn points of a later episode."""
STOP_GRACE_WALL_S = 10.0
"""Wall seconds a process gets to exit after SIGTERM before it is killed."""
PX4_STAGING_TOL_M = 1.2
"""Distance (m) from its spawn point at which a PX4 vehicle counts as there: PX4's SIH quadrotor
wanders in a position hold (horizontal p95 0.55-0.8 m from the setpoint, measured) and its EKF
origin, which GLOBAL_POSITION_INT is relative to, sits up to 0.5 m from the SIH home."""
PX4_EVAL_PARAMS = {"COM_DISARM_LAND": -1.0}
"""PX4 parameters for evaluation only: a policy that touches the ground near a pad (the world
server counts a ground collision) flies on, as in the kinematic world, instead of being disarmed
2 s later by PX4's land detector (measured with the shipped bundle) and lost to the episode."""
TRACK_HZ = 10.0
"""Rate (vehicle time) at which true positions are recorded for the figures."""


class EvalError(Exception):
    """The evaluation cannot run as asked (bad bundle, options, missing SITL binary)."""

    user_error = True


# ---------------------------------------------------------------------------------------------
# Processes: started in their own process group, always stopped
# ---------------------------------------------------------------------------------------------


@dataclass
class Child:
    """A process this harness started; its console output goes to ``log_path``."""

    name: str
    popen: subprocess.Popen
    log_path: Path

    def tail(self, lines: int = 5) -> str:
        """The last lines of its output (for a death report)."""
        return log_tail(self.log_path, lines)


class Children:
    """Every process the harness starts. :meth:`stop` ends them all; it also runs at exit, and
    the kernel kills them if the harness itself dies (:func:`sim_bridge.processes.spawn_child`)."""

    def __init__(self) -> None:
        self.items: list[Child] = []
        atexit.register(self.kill)

    def start(self, name: str, argv: list[str], log_path: Path, env: dict[str, str] | None = None) -> Child:
        try:
            popen = spawn_child(argv, log_path, env=env)
        except OSError as exc:
            raise EvalError(f"cannot start {name} ({argv[0]}): {exc.strerror or exc}") from None
        child = Child(name, popen, log_path)
        self.items.append(child)
        log.info("started %s (pid %d): %s", name, popen.pid, " ".join(argv))
        return child

    def dead(self) -> list[Child]:
        return [c for c in self.items if c.popen.poll() is not None]

    def stop(self, keep_alive: Callable[[], None] = lambda: None) -> None:
        """SIGTERM every group, call ``keep_alive`` (step the vehicles) while they exit, then SIGKILL."""
        for c in self.items:
            signal_group(c.popen, signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE_WALL_S
        while time.monotonic() < deadline and any(c.popen.poll() is None for c in self.items):
            keep_alive()
        self.kill()

    def kill(self) -> None:
        for c in self.items:
            signal_group(c.popen, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                c.popen.wait(5)


def free_port() -> int:
    """A TCP port that is free on loopback now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_port_block(n: int, stride: int = 10) -> int:
    """A base port with ``base + stride * i`` (i < n) all free now (the vehicles' convention)."""
    for _ in range(100):
        base = free_port()
        if base + stride * n > 65535:
            continue
        socks = []
        try:
            for i in range(n):
                s = socket.socket()
                socks.append(s)
                s.bind(("127.0.0.1", base + stride * i))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise EvalError(f"no block of {n} free TCP ports on 127.0.0.1")


def _bin(name: str) -> str:
    """A console script of this installation (next to the running interpreter), else from PATH."""
    here = Path(sys.executable).parent / name
    return str(here) if here.exists() else name


# ---------------------------------------------------------------------------------------------
# The simulated flight
# ---------------------------------------------------------------------------------------------


@dataclass
class Flight:
    """What the flown episodes left behind."""

    result: EvalResult
    windows: list[tuple[float, float]] = field(default_factory=list)
    """Per finished episode: vehicle time (s) when it started running and when it was done."""
    tracks: list[np.ndarray] = field(default_factory=list)
    """Per finished episode: (T, N, 3) true positions (ENU, u) at ``TRACK_HZ`` while running."""
    events: list[str] = field(default_factory=list)
    """What went wrong, one line each (dead processes, missed deadlines, interruption)."""
    interrupted: bool = False
    wall_s: float = 0.0
    running_vehicle_s: float = 0.0
    running_wall_s: float = 0.0
    """Vehicle and wall seconds spent in the running phase (their ratio: the achieved speed-up)."""
    max_tick_gap_wall_s: float = 0.0
    """Longest wall time between two control ticks (a stall of the host, seen by every vehicle)."""


class Pacer:
    """Keeps vehicle time at ``speedup`` x the wall clock (0: as fast as possible); re-anchors on change."""

    def __init__(self) -> None:
        self._anchor: tuple[float, float, float] | None = None  # (speedup, wall, vehicle time)

    def pace(self, time_s: float, speedup: float) -> None:
        now = time.monotonic()
        if self._anchor is None or self._anchor[0] != speedup:
            self._anchor = (speedup, now, time_s)
        if speedup <= 0:
            return
        _, wall0, sim0 = self._anchor
        ahead = (time_s - sim0) / speedup - (now - wall0)
        if ahead > 0:
            time.sleep(ahead)
        elif ahead < -1.0:  # fell behind (a loaded machine): carry on from here, no burst
            self._anchor = (speedup, now, time_s)


class HarnessRun:
    """World server, vehicles and flightlink processes for one ``sim-bridge eval`` run."""

    def __init__(self, args: argparse.Namespace, bundle: Path, world: WorldConfig, out: Path) -> None:
        self.args, self.bundle, self.world, self.out = args, bundle, world, out
        self.n = world.n_uavs
        self.fleet_name = f"eval{os.getpid()}"
        self.children = Children()
        self.stop_requested = False

    # -- signals --------------------------------------------------------------------------------

    def _install_signals(self) -> dict[int, Any]:
        def handler(signum: int, _frame: Any) -> None:
            self.stop_requested = True

        return {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}

    # -- flightlink processes ---------------------------------------------------------------------

    def start_flightlinks(self, source: _Source, world_endpoint: str) -> None:
        self.flightlink_config = write_flightlink_config(
            self.args.flightlink_config, self.out, self.args.airframe
        )
        ports = [free_port() for _ in range(self.n)]
        for i, url in enumerate(source.urls):
            argv = [_bin("flightlink"), "run", "--bundle", str(self.bundle), "--connect", url]
            argv += ["--origin", *(f"{c:g}" for c in source.origins_enu_u[i])]
            argv += ["--vehicle", str(i), "--fleet", self.fleet_name, "--autopilot", source.autopilot]
            argv += ["--log-dir", str(self.out / "logs"), "--zenoh-listen", f"tcp/127.0.0.1:{ports[i]}"]
            argv += ["--zenoh-connect", world_endpoint]
            argv += ["--config", str(self.flightlink_config)]
            for j, p in enumerate(ports):
                if j != i:
                    argv += ["--zenoh-connect", f"tcp/127.0.0.1:{p}"]
            self.children.start(f"flightlink vehicle {i}", argv, self.out / "logs" / f"flightlink-v{i}.out")

    # -- the run --------------------------------------------------------------------------------

    def fly(self) -> Flight:
        """Fly every episode (or until a process dies, a deadline passes or a signal arrives)."""
        from sim_bridge.world_server import WorldServer, zenoh_session
        from uavlds import wire

        endpoint = f"tcp/127.0.0.1:{free_port()}"
        session = zenoh_session([endpoint])
        publisher = session.declare_publisher(wire.world_state_key(self.fleet_name))
        self.fleet = None
        server = WorldServer(
            self.world,
            episodes=self.args.episodes,
            seed=self.args.seed,
            publish=publisher.put,
            on_episode=lambda b: self.fleet.set_buildings(b) if self.fleet is not None else None,
            name=self.args.airframe,
        )
        old_handlers = self._install_signals()
        flight = Flight(server.result())
        t0 = time.monotonic()
        try:
            if self.args.airframe == "jsbsim":
                source = _JsbsimSource(self, server)
            else:
                source = _SitlSource(self, server)
            with source:
                self.start_flightlinks(source, endpoint)
                self._loop(source, server, flight)
                self.children.stop(keep_alive=source.step)
        finally:
            self.children.kill()
            publisher.undeclare()
            session.close()
            for s, h in old_handlers.items():
                signal.signal(s, h)
        flight.result = server.result()
        flight.wall_s = time.monotonic() - t0
        return flight

    def _loop(self, source: _Source, server: Any, flight: Flight) -> None:
        """Step the vehicles and the rules; watch processes and deadlines; record tracks."""
        args = self.args
        pacer = Pacer()
        wall0 = time.monotonic()
        next_check = 0.0
        phase, episode = server.phase, server.episode
        phase_since_s = source.time_s
        started_once = False
        track: list[np.ndarray] = []
        next_track_s = 0.0
        run_start_s = run_start_wall = 0.0
        episode_limit_s = self.world.episode_steps * self.world.dt_s + 30.0
        last_tick = time.monotonic()
        while not server.finished:
            source.step()
            tick = time.monotonic()
            flight.max_tick_gap_wall_s = max(flight.max_tick_gap_wall_s, tick - last_tick)
            last_tick = tick
            pos, vel = source.state()
            if pos is not None:
                server.update(source.time_s, pos, vel)
            t = source.time_s
            if (server.phase, server.episode) != (phase, episode):  # a phase change
                if phase == "running":
                    flight.windows.append((run_start_s, t))
                    flight.running_vehicle_s += t - run_start_s
                    flight.running_wall_s += time.monotonic() - run_start_wall
                    flight.tracks.append(np.array(track))
                    self._report_episode(server, len(flight.windows) - 1, time.monotonic() - wall0)
                if server.phase == "running":
                    started_once = True
                    run_start_s, track, next_track_s = t, [], t
                    run_start_wall = time.monotonic()
                    print(f"episode {server.episode}: running at vehicle time {t:.1f} s", flush=True)
                phase, episode, phase_since_s = server.phase, server.episode, t
            if phase == "running" and t >= next_track_s and pos is not None:
                track.append(np.array(pos, np.float32))
                next_track_s += 1.0 / TRACK_HZ
            now = time.monotonic()
            if now >= next_check:  # processes, deadlines, signals: a few times a wall second
                next_check = now + 0.2
                problem = self._check(source, phase, t - phase_since_s, started_once, now - wall0)
                if episode_limit_s and phase == "running" and t - phase_since_s > episode_limit_s:
                    problem = (
                        f"episode {episode} ran {t - phase_since_s:.0f} s of vehicle time without ending"
                    )
                if problem:
                    flight.events.append(problem)
                    flight.interrupted = self.stop_requested
                    print(f"sim-bridge eval: {problem}", file=sys.stderr, flush=True)
                    return
            if source.paced:
                pacer.pace(t, args.speedup if started_once else first_staging_speedup(args.speedup))

    def _check(
        self, source: _Source, phase: str, phase_age_s: float, started_once: bool, wall_s: float
    ) -> str | None:
        """A line saying why the run must end now, or None."""
        if self.stop_requested:
            return "interrupted (SIGINT/SIGTERM): stopping every process"
        problem = source.check()  # first: a dead SITL instance takes its flightlink with it
        if problem:
            return problem
        for c in self.children.dead():
            code = c.popen.returncode
            how = f"was killed by {signal.Signals(-code).name}" if code < 0 else f"exited with code {code}"
            return (
                f"{c.name} (pid {c.popen.pid}) {how} at vehicle time {source.time_s:.1f} s "
                f"({phase}); its last output ({c.log_path}):\n{c.tail()}"
            )
        if not started_once and source.paced and wall_s > STARTUP_TIMEOUT_WALL_S:
            return (
                f"start-up took over {STARTUP_TIMEOUT_WALL_S:.0f} wall seconds: the vehicles did not all "
                f"reach their spawn points (see {self.out / 'logs'})"
            )
        if not started_once and not source.paced and source.time_s > SITL_STARTUP_TIMEOUT_S:
            return (
                f"start-up took over {SITL_STARTUP_TIMEOUT_S:.0f} s of vehicle time: the vehicles did not "
                f"all reach their spawn points (see {self.out / 'logs'})"
            )
        if started_once and phase == "staging" and phase_age_s > STAGING_TIMEOUT_S:
            return f"staging took over {STAGING_TIMEOUT_S:.0f} s of vehicle time (see {self.out / 'logs'})"
        if self.args.timeout_s and wall_s > self.args.timeout_s:
            return f"the run took over --timeout-s {self.args.timeout_s:g} wall seconds"
        return None

    def _report_episode(self, server: Any, k: int, wall_s: float) -> None:
        m = server.metrics
        ship = m["ship_time_s"][k]
        print(
            f"episode {k}: done: score {m['score'][k]:.1f} (small {m['small_delivered'][k]:.0f}, "
            f"big {m['big_delivered'][k]:.0f}), collisions building {m['building_collisions'][k]:.0f} / "
            f"UAV {m['uav_collisions'][k]:.0f}, {m['episode_steps'][k]:.0f} steps"
            + (f", shipped all in {ship:.0f} s" if math.isfinite(ship) else "")
            + f"  [{wall_s:.0f} s wall so far]",
            flush=True,
        )


SIM_LINK_LOST_WALL_S = {"jsbsim": 15.0, "ardupilot": 15.0, "ardupilot-json": 60.0, "px4": 15.0}
"""flightlink's heartbeat-loss limit in the harness (its default, 3 s, is for a real link): the
simulated vehicles send HEARTBEAT once per *vehicle* second, and on a loaded host their clock
can run slower than the wall clock for a while (seen here: a 3 s limit ended a flight). Longer
for ArduPilot over the JSON backend: its physics is lock-step UDP round trips with this
process, and a host at load average ~19 once held two such vehicles below a vehicle second in
15 wall seconds."""


EMULATION_BRAKING = {
    "reaction_s": 0.25,
    "brake_accel_u_per_s2": 2.0,
    "reaction_z_s": 0.25,
    "brake_accel_z_u_per_s2": 2.0,
}
"""flightlink's braking model for ``--airframe jsbsim``: the emulation's velocity target ramps
at 2.5 u/s^2 on every axis (90 % of a 2 m/s step in 0.8 s), quicker than the real ArduCopter
whose response is flightlink's default (docs/sim_bridge.md, "Conformance with real ArduCopter")."""


SIM_HEARTBEAT_TIMEOUT_WALL_S = 60.0
"""flightlink's wait for the first HEARTBEAT (and for a vehicle clock that stands still) in the
harness: N flightlinks and N SITL instances start at once on a shared host."""


def write_flightlink_config(user: Path | None, out: Path, airframe: str = "jsbsim") -> Path:
    """The fleet YAML every flightlink gets: ``user``'s, with the harness's link limits for
    ``airframe`` (and the emulation's braking model for ``jsbsim``) where it sets none."""
    import yaml

    data: dict[str, Any] = {}
    if user is not None:
        try:
            data = yaml.safe_load(Path(user).read_text()) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise EvalError(f"--flightlink-config {user}: cannot read it ({exc})") from None
        if not isinstance(data, dict):
            raise EvalError(f"--flightlink-config {user}: must hold a mapping at top level")
    link = data.setdefault("link", {})
    link.setdefault("link_lost_wall_s", SIM_LINK_LOST_WALL_S[airframe])
    link.setdefault("heartbeat_timeout_wall_s", SIM_HEARTBEAT_TIMEOUT_WALL_S)
    if airframe == "jsbsim":
        safety = data.setdefault("safety", {})
        for key, value in EMULATION_BRAKING.items():
            safety.setdefault(key, value)
    path = out / "flightlink.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def first_staging_speedup(speedup: float) -> float:
    """The clock rate of the first staging: at most :data:`FIRST_STAGING_SPEEDUP`."""
    return FIRST_STAGING_SPEEDUP if speedup <= 0 else min(speedup, FIRST_STAGING_SPEEDUP)


class _Source:
    """Where the vehicles are: MAVLink URLs for flightlink, the clock and the true state."""

    urls: list[str]
    origins_enu_u: list[tuple[float, float, float]]
    """World position (u) of each vehicle's local NED origin (flightlink ``--origin``)."""
    autopilot: str = "ardupilot"
    paced: bool = True
    """Whether the harness paces the clock (SITL keeps its own, set by its ``--speedup``)."""

    @property
    def time_s(self) -> float:
        raise NotImplementedError

    def step(self) -> None:
        raise NotImplementedError

    def state(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        raise NotImplementedError

    def check(self) -> str | None:
        return None

    def __enter__(self) -> _Source:
        return self

    def __exit__(self, *exc: object) -> None:
        pass


class _JsbsimSource(_Source):
    """The bridge's JSBSim vehicles in this process, stepped in lock-step (50 Hz control ticks)."""

    def __init__(self, run: HarnessRun, server: Any) -> None:
        from sim_bridge.vehicles import Fleet, FleetConfig

        base = free_port_block(run.n)
        config = FleetConfig(n=run.n, speedup=0.0, base_port=base)  # paced by the harness
        self.fleet = Fleet(config, run.world, server.world.buildings[0])
        run.fleet = self.fleet
        self.urls = [f"tcp:127.0.0.1:{p}" for p in self.fleet.ports]
        self.origins_enu_u = [(0.0, 0.0, 0.0)] * run.n  # the bridge's vehicles share the world origin

    @property
    def time_s(self) -> float:
        return self.fleet.time_s

    def step(self) -> None:
        self.fleet.step()

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.fleet.positions_enu_u(), self.fleet.velocities_enu_u()

    def __exit__(self, *exc: object) -> None:
        self.fleet.close()


class _SitlSource(_Source):
    """Real SITL instances (ArduPilot, ArduPilot over the JSON backend with our airframe, PX4).

    Each ArduPilot vehicle starts (home, EKF origin) on its own free ground cell, as the
    bridge's vehicles do, and its flightlink gets that cell as ``--origin``. Positions come from
    each instance's telemetry on a second MAVLink link (ArduPilot: SERIAL1, TCP 5762 + 10 i,
    which ArduPilot opens once flightlink is on SERIAL0; PX4: its GCS link, UDP 18570 + i, which
    answers the address that last sent to it: we send a GCS HEARTBEAT each wall second); the
    clock is the slowest instance's. The JSON backends are served between the truth polls. PX4
    instances take the lowest free instance numbers and run at ``--speedup`` in lock-step.
    """

    paced = False
    MAX_SPEEDUP = 100.0
    """``--speedup max`` for SITL, which always paces itself: this factor (ArduPilot then runs
    as fast as the CPU, and lock-step JSON physics as fast as the backends answer)."""

    def __init__(self, run: HarnessRun, server: Any) -> None:
        import selectors
        import tempfile

        from sim_bridge.airframe import GeoOrigin
        from sim_bridge.sitl import (
            PX4_GCS_BASE_PORT,
            JsonBackend,
            Launcher,
            SitlError,
            ardupilot_instances,
            find_binary,
            first_free_ardupilot_index,
            free_px4_indices,
            px4_instances,
        )
        from sim_bridge.vehicles import enu_u_to_ned_m, ground_positions
        from sim_bridge.world_server import TelemetryPositions

        autopilot = "px4" if run.args.airframe == "px4" else "ardupilot"
        binary = find_binary(autopilot, run.args.binary)  # checked by run_eval already
        origin = GeoOrigin()
        workroot = Path(tempfile.mkdtemp(prefix="uavlds-eval-sitl-", dir=run.out))
        speedup = run.args.speedup or self.MAX_SPEEDUP
        self.backends: list[Any] = []
        try:
            if autopilot == "ardupilot":
                json_backend = run.args.airframe == "ardupilot-json"
                first = run.args.sitl_instance
                if first is None:
                    first = first_free_ardupilot_index(run.n, json_backend)
                starts = ground_positions(run.n, server.world.buildings[0], run.world)
                instances = ardupilot_instances(
                    binary,
                    run.n,
                    workroot,
                    origin,
                    "127.0.0.1" if json_backend else None,
                    first,
                    [enu_u_to_ned_m(s, run.world.unit_m) for s in starts],
                )
                for inst in instances:
                    inst.argv += ["--speedup", f"{speedup:g}"]
                    if json_backend:  # the airframe starts at the instance's home
                        self.backends.append(JsonBackend(inst.home, (0.0, 0.0, 0.0), inst.json_port))
                self.origins_enu_u = [tuple(float(c) for c in s) for s in starts]
                truth = [f"tcp:127.0.0.1:{5762 + 10 * inst.index}" for inst in instances]
            else:
                speed = run.args.speedup if run.args.speedup > 0 else 1.0  # lock-step SIH has no 'max'
                indices = free_px4_indices(run.n)
                instances = px4_instances(binary, run.n, workroot, origin, speed, indices, PX4_EVAL_PARAMS)
                self.origins_enu_u = [(0.0, 0.0, 0.0)] * run.n
                truth = [f"udpout:127.0.0.1:{PX4_GCS_BASE_PORT + inst.index}" for inst in instances]
                tol_u = PX4_STAGING_TOL_M / run.world.unit_m
                server.staging_tol_u = max(server.staging_tol_u, tol_u)
            self.autopilot = autopilot
            self.urls = [inst.mavlink for inst in instances]
            self.launcher = Launcher(instances)
            self.launcher.start()
        except (SitlError, OSError) as exc:  # OSError: a JSON backend's UDP port is taken
            for b in self.backends:
                b.close()
            raise EvalError(str(exc) if isinstance(exc, SitlError) else f"JSON backend: {exc}") from None
        self.truth = TelemetryPositions(
            truth, run.world.unit_m, origin, connect_timeout_wall_s=STARTUP_TIMEOUT_WALL_S
        )
        self._selector = selectors.DefaultSelector()
        for b in self.backends:
            self._selector.register(b.sock, selectors.EVENT_READ, b)
        self._last = -1.0
        self._next_hello = 0.0 if autopilot == "px4" else math.inf
        if autopilot == "px4":
            self._wait_px4_streaming(run)

    def _wait_px4_streaming(self, run: HarnessRun) -> None:
        """Step until every PX4 instance speaks on its GCS link, which PX4 starts at the end of
        its startup script: before, it answers no command (tens of seconds on a loaded machine),
        and flightlink's first command (SET_MESSAGE_INTERVAL) would time out."""
        deadline = time.monotonic() + STARTUP_TIMEOUT_WALL_S
        while not self.truth.heard:
            problem = self.check() or ("interrupted (SIGINT/SIGTERM)" if run.stop_requested else None)
            if problem is None and time.monotonic() > deadline:
                problem = (
                    f"PX4 did not answer on its GCS link within {STARTUP_TIMEOUT_WALL_S:.0f} wall seconds"
                )
            if problem:
                self.__exit__()
                raise EvalError(problem)
            self.step()

    @property
    def time_s(self) -> float:
        return self.truth.time_s

    def step(self) -> None:
        """Serve the JSON backends for a few milliseconds (lock-step: SITL waits for each
        answer), say hello on PX4's GCS links, then read the truth links."""
        if self.backends:
            end = time.monotonic() + 0.005
            while (left := end - time.monotonic()) > 0:
                for key, _ in self._selector.select(left):
                    key.data.poll()
        else:
            time.sleep(0.002)
        if time.monotonic() >= self._next_hello:  # PX4's GCS link streams to whoever wrote last
            self._next_hello = time.monotonic() + 1.0
            for c in self.truth.conns:
                if c is not None:  # a link not yet open has nobody to greet
                    c.mav.heartbeat_send(6, 8, 0, 0, 0)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
        self.truth.poll()

    def state(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        if not self.truth.ready or self.truth.time_s <= self._last:
            return None, None
        self._last = self.truth.time_s
        return self.truth.pos.copy(), self.truth.vel.copy()

    def check(self) -> str | None:
        return self.launcher.problem() or self.truth.problem()

    def __exit__(self, *exc: object) -> None:
        self.truth.close()
        self.launcher.stop()
        self._selector.close()
        for b in self.backends:
            b.close()


# ---------------------------------------------------------------------------------------------
# Safety interventions from the decision logs
# ---------------------------------------------------------------------------------------------


def interventions(log_root: Path, windows: list[tuple[float, float]]) -> dict[str, np.ndarray]:
    """Safety-layer overrides per episode, by rule: name -> (K,) counts summed over vehicles.

    A decision counts for episode k when its phase was ``running`` and its vehicle time lies in
    episode k's window. ``total`` sums the rules.
    """
    counts: dict[str, np.ndarray] = {"total": np.zeros(len(windows))}
    if not windows:
        return counts
    starts = np.array([w[0] for w in windows])
    ends = np.array([w[1] for w in windows])
    for path in sorted(log_root.glob("*/decisions.jsonl")):
        for line in path.read_text().splitlines():
            if '"kind":"decision"' not in line or '"phase":"running"' not in line:
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:  # the last line of a killed process
                continue
            k = int(np.searchsorted(starts, rec["t_s"], side="right")) - 1
            if k < 0 or rec["t_s"] > ends[k] or not rec.get("overrides"):
                continue
            for name in rec["overrides"]:
                counts.setdefault(name, np.zeros(len(windows)))[k] += 1
                counts["total"][k] += 1
    return counts


def decision_stats(log_root: Path, dt_s: float) -> dict[str, float]:
    """Decision timing and tracking, from every vehicle's decision log.

    - ``decisions``, ``skipped_ticks``: decisions taken and decision periods the vehicle's
      clock passed without one (flightlink fell behind the simulator);
    - ``latency_p99_ms``: the worst vehicle's 99th percentile (telemetry in to setpoint out);
    - ``tracking_err_u_per_s``: mean |achieved - commanded| velocity over a decision period
      (running phase, consecutive decisions one period apart within 10 %: PX4's telemetry
      times fall a few ms off the period; the kinematic world's own lag model makes this
      non-zero too), and its 95th percentile ``tracking_err_p95``;
    - ``decision_errors``, ``position_lost``: decisions that failed (held instead) and times
      position telemetry went stale (held), summed over the vehicles; ``inputs_dropped``:
      Zenoh payloads and telemetry messages flightlink refused (malformed, implausible, badly
      signed, untrusted): a fleet that flew on through a faulty input says so here.
    """
    skipped = decisions = decision_errors = position_lost = dropped = 0
    p99s: list[float] = []
    errs: list[float] = []
    for path in sorted(log_root.glob("*/decisions.jsonl")):
        prev = None
        for line in path.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if rec.get("kind") == "summary":
                decisions += rec["decisions"].get("decisions", 0)
                skipped += rec["decisions"].get("skipped_ticks", 0)
                decision_errors += rec["decisions"].get("decision_error", 0)
                position_lost += rec["decisions"].get("position_lost", 0)
                counters = {**rec.get("zenoh", {}), **rec.get("link", {})}
                dropped += sum(n for name, n in counters.items() if _REFUSED.search(name))
                p99s.append(rec["latency_ms"]["p99"])
            if rec.get("kind") != "decision" or rec.get("phase") != "running" or "vel_enu" not in rec:
                prev = None
                continue
            gap_s = rec["t_s"] - prev["t_s"] if prev is not None else math.nan
            if abs(gap_s - dt_s) < 0.1 * dt_s:
                achieved = (np.array(rec["pos_enu"]) - np.array(prev["pos_enu"])) / gap_s
                errs.append(float(np.linalg.norm(achieved - np.array(prev["vel_enu"]))))
            prev = rec
    e = np.array(errs) if errs else np.full(1, np.nan)
    return {
        "decisions": float(decisions),
        "skipped_ticks": float(skipped),
        "latency_p99_ms": max(p99s, default=math.nan),
        "tracking_err_u_per_s": float(np.mean(e)),
        "tracking_err_p95": float(np.percentile(e, 95)),
        "decision_errors": float(decision_errors),
        "position_lost": float(position_lost),
        "inputs_dropped": float(dropped),
    }


_REFUSED = re.compile(r"malformed|implausible|untrusted|foreign|bad_signature|bad_data")
"""flightlink's counters of inputs it refused (its summary's ``zenoh`` and ``link`` sections)."""


class ActionRecorder:
    """Wraps a policy and keeps every action it took (for the kinematic tracking figure)."""

    def __init__(self, policy: Any) -> None:
        self.policy, self.actions = policy, []

    def act(self, obs: np.ndarray) -> np.ndarray:
        a = self.policy.act(obs)
        self.actions.append(a[0].copy())
        return a


def kinematic_tracking(rec: Any, actions: list[np.ndarray]) -> float:
    """Mean |achieved - commanded| velocity (u/s) of a kinematic recording: the world's own lag."""
    from uavlds.layout import ACTION_DIRECTIONS

    cfg = rec.config
    steps = min(len(actions), rec.steps)
    if not steps:
        return math.nan
    achieved = np.diff(rec.pos[: steps + 1], axis=0) / cfg.dt_s
    commanded = ACTION_DIRECTIONS[np.stack(actions[:steps])] * cfg.speed_u_per_s
    return float(np.linalg.norm(achieved - commanded, axis=-1).mean())


def timing_line(timing: dict[str, float]) -> str:
    """The decision-timing and tracking line of the table (no figure where nothing was measured)."""
    if not timing["decisions"]:
        return "decision timing (flightlink): no decision taken"
    if timing["decision_errors"] or timing["position_lost"] or timing["inputs_dropped"]:
        log.warning(
            "flightlink held through faults: %d failed decisions, %d position-telemetry losses, "
            "%d refused inputs (see each vehicle's decisions.jsonl summary)",
            timing["decision_errors"],
            timing["position_lost"],
            timing["inputs_dropped"],
        )
    line = (
        f"decision timing (flightlink): {timing['decisions']:.0f} decisions, {timing['skipped_ticks']:.0f} "
        f"periods skipped, latency p99 {timing['latency_p99_ms']:.1f} ms (worst vehicle); "
    )
    if not math.isfinite(timing["tracking_err_u_per_s"]):
        return line + "velocity tracking: no decision of a running episode"
    return line + (
        f"velocity tracking |achieved - commanded| mean {timing['tracking_err_u_per_s']:.2f} u/s "
        f"(p95 {timing['tracking_err_p95']:.2f}; the kinematic lag alone: "
        f"{timing['kinematic_tracking_err_u_per_s']:.2f})"
    )


def interventions_table(counts: dict[str, np.ndarray]) -> str:
    """Lines under the metric table: mean overrides per episode, by rule."""
    k = len(counts["total"])
    if not k:
        return "safety interventions (flightlink): no finished episode"
    parts = [f"{name} {v.mean():.1f}" for name, v in sorted(counts.items()) if name != "total"]
    return (
        f"safety interventions (flightlink, per episode, all vehicles): {counts['total'].mean():.1f}"
        + (f"  ({', '.join(parts)})" if parts else "")
        + "; kinematic: none (no safety layer)"
    )


# ---------------------------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------------------------


def plot_episode(rec: Any, track: np.ndarray, name: str, out: Path) -> tuple[Path, Path]:
    """Top view and 3-D view of episode 0: ``track`` (T, N, 3) solid, the kinematic ``rec`` dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    cfg = rec.config
    h = cfg.half_extent_u
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    n = rec.pos.shape[1]
    top_path, path_3d = out / "top_view.png", out / "trajectory_3d.png"

    fig, ax = plt.subplots(figsize=(7.5, 7))
    ax.set(xlim=(-h, h), ylim=(-h, h), aspect="equal", xlabel="x east (u)", ylabel="y north (u)")
    ax.set_title(f"episode 0: {name} (solid) vs kinematic (dashed)")
    for b in rec.buildings:
        ax.add_patch(Rectangle((b[0], b[1]), b[3] - b[0], b[4] - b[1], color="0.6", zorder=1))
    for k, (label, color) in enumerate((("B", "darkred"), ("S", "darkgreen"))):
        x, y = rec.hubs[k, :2]
        ax.add_patch(Rectangle((x - 0.5, y - 0.5), 1, 1, fill=False, ec=color, lw=2, zorder=2))
        ax.text(x, y, label, ha="center", va="center", color=color, fontweight="bold")
    for pads, marker, color in ((rec.small_pads, "o", "darkgreen"), (rec.big_pads, "s", "darkred")):
        if len(pads):
            ax.scatter(pads[:, 0], pads[:, 1], marker=marker, s=30, facecolor="none", ec=color, zorder=2)
    for i in range(n):
        c = colors[i % len(colors)]
        ax.plot(rec.pos[:, i, 0], rec.pos[:, i, 1], "--", color=c, lw=0.8, alpha=0.6)
        if len(track):
            ax.plot(track[:, i, 0], track[:, i, 1], color=c, lw=1.2, label=f"UAV {i}")
            ax.scatter(*track[0, i, :2], color=c, marker="^", s=40, ec="k", zorder=5)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(top_path, dpi=110)
    plt.close(fig)

    fig = plt.figure(figsize=(8, 7))
    ax3 = fig.add_subplot(projection="3d")
    ax3.set(xlim=(-h, h), ylim=(-h, h), zlim=(0, cfg.ceiling_u))
    ax3.set(xlabel="x east (u)", ylabel="y north (u)", zlabel="z up (u)")
    ax3.set_title(f"episode 0: {name} (solid) vs kinematic (dashed)")
    for b in rec.buildings:
        ax3.bar3d(b[0], b[1], b[2], b[3] - b[0], b[4] - b[1], b[5] - b[2], color="0.6", alpha=0.5)
    for i in range(n):
        c = colors[i % len(colors)]
        ax3.plot(rec.pos[:, i, 0], rec.pos[:, i, 1], rec.pos[:, i, 2], "--", color=c, lw=0.8, alpha=0.6)
        if len(track):
            ax3.plot(track[:, i, 0], track[:, i, 1], track[:, i, 2], color=c, lw=1.2, label=f"UAV {i}")
    ax3.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path_3d, dpi=110)
    plt.close(fig)
    return top_path, path_3d


# ---------------------------------------------------------------------------------------------
# The command
# ---------------------------------------------------------------------------------------------


def bundle_world(bundle: Path, config: Path | None, n_vehicles: int | None) -> WorldConfig:
    """The world to fly: the bundle's own (the world it was trained in), with the fields that
    ``config`` sets replacing its values (e.g. only ``episode_steps: 400``), checked against
    what the bundle fixes."""
    import yaml

    from policy_export.bundle import read_manifest  # torch-free: checks hashes and layout

    manifest = read_manifest(bundle)
    own = config_from_dict(manifest["world"])
    world = own
    if config:
        load_config(config)  # a clear error for an unreadable file or a bad field
        raw = yaml.safe_load(Path(config).read_text()) or {}
        raw = raw.get("world") or {} if "world" in raw else raw
        merged = {**config_to_dict(own), **raw}
        merged["rewards"] = {**config_to_dict(own)["rewards"], **(raw.get("rewards") or {})}
        world = config_from_dict(merged)
    fixed = ("n_uavs", "dt_s", "speed_u_per_s", "unit_m")
    for name in fixed:
        if getattr(world, name) != getattr(own, name):
            raise EvalError(
                f"--config {config}: {name} = {getattr(world, name)}, but the bundle was trained with "
                f"{getattr(own, name)} (flightlink flies the bundle's); change only the other fields"
            )
    if n_vehicles is not None and n_vehicles != world.n_uavs:
        raise EvalError(
            f"--n-vehicles {n_vehicles}: the bundle has {world.n_uavs} actors (one per vehicle); "
            f"pass --n-vehicles {world.n_uavs} or a bundle trained for {n_vehicles} UAVs"
        )
    return world


def run_eval(args: argparse.Namespace) -> int:
    """``sim-bridge eval``: kinematic evaluation, the simulated flight, the table and the figures."""
    from policy_export.bundle import load_bundle
    from uavlds.evaluation import evaluate
    from uavlds.render import record_episode

    if args.episodes < 1:
        raise EvalError(f"--episodes: must be at least 1, got {args.episodes}")
    bundle = Path(args.bundle)
    world = bundle_world(bundle, args.config, args.n_vehicles)
    if args.airframe != "jsbsim":  # before any work: say how to get a missing SITL binary
        from sim_bridge.sitl import find_binary

        args.binary = str(find_binary("px4" if args.airframe == "px4" else "ardupilot", args.binary))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    _clear_logs(out / "logs")
    speed = "as fast as possible" if args.speedup == 0 else f"{args.speedup:g}x real time"
    print(
        f"sim-bridge eval: {bundle} on {world.n_uavs} {args.airframe} vehicles, {args.episodes} episode(s) "
        f"from seed {args.seed}, {world.episode_steps} steps of {world.dt_s:g} s, {speed}; output in {out}",
        flush=True,
    )
    policy = load_bundle(bundle)
    kinematic = evaluate(policy, world, args.episodes, args.seed, name="kinematic")
    recorder = ActionRecorder(policy)
    recording = record_episode(recorder, world, seed=args.seed)

    flight = HarnessRun(args, bundle, world, out).fly()
    counts = interventions(out / "logs", flight.windows)
    timing = decision_stats(out / "logs", world.dt_s)
    timing["kinematic_tracking_err_u_per_s"] = kinematic_tracking(recording, recorder.actions)
    results = {"kinematic": kinematic}
    if flight.result.n_episodes:
        results[args.airframe] = flight.result
    lines = [
        f"{bundle}: seed {args.seed}, mean ± 95 % CI over episodes "
        f"({flight.result.n_episodes} of {args.episodes} flown)",
        format_table(results),
        interventions_table(counts),
        timing_line(timing),
    ]
    achieved = flight.running_vehicle_s / flight.running_wall_s if flight.running_wall_s else math.nan
    lines.append(
        f"clock: {achieved:.1f}x real time achieved while running (asked {args.speedup:g}x; 0 = max); "
        f"longest stall between control ticks {flight.max_tick_gap_wall_s * 1000:.0f} ms wall"
        if math.isfinite(achieved)
        else "clock: not measured (no episode finished)"
    )
    lines += [f"problem: {e}" for e in flight.events]
    table = "\n".join(lines)
    (out / "table.txt").write_text(table + "\n")
    figures: list[Path] = []
    if flight.tracks:
        figures = list(plot_episode(recording, flight.tracks[0], args.airframe, out))
        np.savez_compressed(
            out / "tracks.npz",
            kinematic_episode0=recording.pos,
            **{f"{args.airframe}_episode{k}": t for k, t in enumerate(flight.tracks)},
        )
    doc = {
        "bundle": str(bundle),
        "airframe": args.airframe,
        "seed": args.seed,
        "episodes_asked": args.episodes,
        "speedup": args.speedup,
        "world": config_to_dict(world),
        "wall_s": round(flight.wall_s, 1),
        "achieved_speedup": achieved if math.isfinite(achieved) else None,
        "max_tick_gap_wall_s": flight.max_tick_gap_wall_s,
        "results": {n: r.to_dict() for n, r in results.items()},
        "per_episode": {n: {k: _nulls(v) for k, v in r.episodes.items()} for n, r in results.items()},
        "safety_interventions": {k: _nulls(v) for k, v in counts.items()},
        "decision_stats": {k: (v if math.isfinite(v) else None) for k, v in timing.items()},
        "windows_s": flight.windows,
        "problems": flight.events,
    }
    (out / "metrics.json").write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    print()
    print(table)
    print(f"\nwritten: {out / 'table.txt'}, {out / 'metrics.json'}, logs in {out / 'logs'}")
    for f in figures:
        print(f"picture: {f}")
    if args.json:
        print(json.dumps({k: doc[k] for k in ("airframe", "seed", "wall_s", "results", "problems")}))
    if flight.interrupted:
        return 130
    return 1 if flight.events else 0


def _clear_logs(logs: Path) -> None:
    """Remove the logs of an earlier run in the same ``--out`` (they would be counted again)."""
    if not logs.exists():
        return
    ours = [p for p in logs.iterdir() if (p.is_dir() and "-v" in p.name) or p.name.startswith("flightlink-v")]
    if len(ours) != len(list(logs.iterdir())):
        raise EvalError(f"--out: {logs} holds files this harness did not write; choose another --out")
    shutil.rmtree(logs)


def _nulls(x: np.ndarray) -> list[float | None]:
    """Per-episode values for JSON: NaN (e.g. no ship time) becomes null."""
    return [float(v) if math.isfinite(v) else None for v in x]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``sim-bridge eval`` (called by :mod:`sim_bridge.cli`)."""
    from sim_bridge.cli import parse_speedup

    p = sub.add_parser(
        "eval",
        help="SITL-in-the-loop evaluation: fly a bundle through flightlink, side by side with the kinematic run",
        description=(
            "Start the world server, N simulated vehicles and one flightlink process per vehicle (only "
            "MAVLink and Zenoh between them), fly K episodes from the same seeds as a kinematic "
            "evaluation of the same bundle, and write both metric tables side by side, a top-view and "
            "a 3-D figure of episode 0 with the kinematic tracks overlaid, and every vehicle's logs."
        ),
    )
    p.add_argument("--bundle", required=True, metavar="DIR", help="policy bundle directory (uavlds export)")
    p.add_argument(
        "--airframe",
        choices=AIRFRAMES,
        default="jsbsim",
        help="jsbsim: the bridge's JSBSim quadrotors (default); ardupilot: ArduCopter SITL; "
        "ardupilot-json: ArduCopter flying our JSBSim airframe; px4: PX4 SITL (SIH)",
    )
    p.add_argument("--episodes", type=int, default=1, metavar="K", help="episodes on each side (default 1)")
    p.add_argument(
        "--speedup",
        type=parse_speedup,
        default=10.0,
        metavar="X",
        help="vehicle seconds per wall second; 'max' = as fast as possible (default 10)",
    )
    p.add_argument("--out", default="out/eval", metavar="DIR", help="output directory (default out/eval)")
    p.add_argument(
        "--n-vehicles", type=int, metavar="N", help="vehicles (default and only choice: the bundle's UAVs)"
    )
    p.add_argument(
        "--config",
        type=Path,
        metavar="FILE",
        help="world YAML whose fields replace the bundle's world (e.g. just 'episode_steps: 400'); "
        "n_uavs, dt_s, speed_u_per_s and unit_m must stay the bundle's",
    )
    p.add_argument(
        "--seed", type=int, default=0, metavar="S", help="seed of the episodes (as uavlds eval --seed)"
    )
    p.add_argument(
        "--flightlink-config",
        type=Path,
        metavar="FILE",
        help="fleet YAML passed to every flightlink (--config), e.g. other safety settings",
    )
    p.add_argument(
        "--binary", metavar="PATH", help="SITL executable for ardupilot/px4 (default: looked up on PATH)"
    )
    p.add_argument(
        "--sitl-instance",
        type=int,
        metavar="I",
        help="ArduPilot: first SITL instance number (vehicle k is -I I+k: TCP 5760+10(I+k)...); "
        "default: the first from 0 whose ports are free",
    )
    p.add_argument(
        "--timeout-s", type=float, default=None, metavar="S", help="end the run after this many wall seconds"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    p.set_defaults(func=run_eval)
