"""The simulated flight: world server, vehicles and flightlink processes, stepped episode by episode."""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sim_bridge.eval.children import Children, EvalError, free_port, script_path
from uavlds.config import WorldConfig
from uavlds.evaluation import EvalResult

if TYPE_CHECKING:
    from sim_bridge.eval.sources import Source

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
TRACK_HZ = 10.0
"""Rate (vehicle time) at which true positions are recorded for the figures."""


@dataclass
class Flight:
    """What the flown episodes left behind."""

    result: EvalResult
    windows: list[tuple[float, float]] = field(default_factory=list)
    """Per finished episode: vehicle time (s) when it started running and when it was done."""
    tracks: list[np.ndarray] = field(default_factory=list)
    """Per finished episode: (T, N, 3) true positions (ENU, u) at ``TRACK_HZ`` while running."""
    episodes: list[int] = field(default_factory=list)
    """Per finished episode: its index in the study."""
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


EpisodeDone = Callable[[int, dict[str, Any], np.ndarray], None]
"""Called as each episode ends: (episode, record, (T, N, 3) track); the record holds the world
server's metrics, the vehicle-time window, the fleet name and the clock figures."""


class HarnessRun:
    """World server, vehicles and flightlink processes for one ``sim-bridge eval`` run, flying
    episodes ``first`` .. ``last - 1`` of the study's seeds (default: all of ``args.episodes``)."""

    def __init__(
        self,
        args: argparse.Namespace,
        bundle: Path,
        world: WorldConfig,
        out: Path,
        first: int = 0,
        last: int | None = None,
        on_episode_done: EpisodeDone | None = None,
    ) -> None:
        self.args, self.bundle, self.world, self.out = args, bundle, world, out
        self.first, self.last = first, last
        self.on_episode_done = on_episode_done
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

    def start_flightlinks(self, source: Source, world_endpoint: str) -> None:
        self.flightlink_config = write_flightlink_config(
            self.args.flightlink_config, self.out, self.args.airframe
        )
        ports = [free_port() for _ in range(self.n)]
        for i, url in enumerate(source.urls):
            argv = [script_path("flightlink"), "run", "--bundle", str(self.bundle), "--connect", url]
            argv += ["--origin", *(f"{c:g}" for c in source.origins_enu_u[i])]
            if source.world_origin_geo is not None:  # the EKF origin GPS set at boot places LOCAL_NED
                argv += ["--world-origin", *(repr(c) for c in source.world_origin_geo)]
            argv += ["--vehicle", str(i), "--fleet", self.fleet_name, "--autopilot", source.autopilot]
            argv += ["--log-dir", str(self.out / "logs"), "--zenoh-listen", f"tcp/127.0.0.1:{ports[i]}"]
            argv += ["--zenoh-connect", world_endpoint]
            argv += ["--config", str(self.flightlink_config)]
            for j, p in enumerate(ports):
                if j != i:
                    argv += ["--zenoh-connect", f"tcp/127.0.0.1:{p}"]
            console = self.out / "logs" / f"{self.fleet_name}-flightlink-v{i}.out"
            self.children.start(f"flightlink vehicle {i}", argv, console)

    # -- the run --------------------------------------------------------------------------------

    def fly(self) -> Flight:
        """Fly every episode (or until a process dies, a deadline passes or a signal arrives)."""
        from sim_bridge.eval.sources import JsbsimSource, SitlSource  # they import this module
        from sim_bridge.world_server import WorldServer, zenoh_session
        from uavlds import wire

        endpoint = f"tcp/127.0.0.1:{free_port()}"
        session = zenoh_session([endpoint])
        publisher = session.declare_publisher(wire.world_state_key(self.fleet_name))
        self.fleet = None
        server = WorldServer(
            self.world,
            episodes=self.args.episodes if self.last is None else self.last,
            seed=self.args.seed,
            first_episode=self.first,
            publish=publisher.put,
            on_episode=lambda b: self.fleet.set_buildings(b) if self.fleet is not None else None,
            name=self.args.airframe,
        )
        old_handlers = self._install_signals()
        flight = Flight(server.result())
        t0 = time.monotonic()
        try:
            if self.args.airframe == "jsbsim":
                source = JsbsimSource(self, server)
            else:
                source = SitlSource(self, server)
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

    def _loop(self, source: Source, server: Any, flight: Flight) -> None:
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
                    self._episode_done(server, flight, episode, (run_start_s, t), run_start_wall, track)
                    self._report_episode(server, episode, time.monotonic() - wall0)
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

    def _episode_done(
        self,
        server: Any,
        flight: Flight,
        k: int,
        window: tuple[float, float],
        start_wall: float,
        track: list[np.ndarray],
    ) -> None:
        """Keep episode ``k``'s window, clock and track, and hand them to ``on_episode_done``."""
        wall = time.monotonic() - start_wall
        flight.windows.append(window)
        flight.episodes.append(k)
        flight.running_vehicle_s += window[1] - window[0]
        flight.running_wall_s += wall
        flight.tracks.append(np.array(track, np.float32).reshape(-1, self.n, 3))
        if self.on_episode_done is not None:
            record = {
                "metrics": {
                    n: float(v[k]) if math.isfinite(v[k]) else None for n, v in server.metrics.items()
                },
                "window_s": list(window),
                "fleet": self.fleet_name,
                "running_vehicle_s": window[1] - window[0],
                "running_wall_s": wall,
                "max_tick_gap_wall_s": flight.max_tick_gap_wall_s,
            }
            self.on_episode_done(k, record, flight.tracks[-1])

    def _check(
        self, source: Source, phase: str, phase_age_s: float, started_once: bool, wall_s: float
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
