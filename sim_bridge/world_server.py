"""The world server: uavlds's cargo rules and collision counting on real vehicles' true positions.

:class:`WorldServer` owns one :class:`uavlds.world.World` (the rules live there, once) and an
episode lifecycle for vehicles that fly for real:

- ``staging``: the episode's world is drawn (episode k from ``SeedSequence([seed, k])``, the
  seeds of ``uavlds eval``, so the kinematic and the simulated runs meet the same worlds); the
  vehicles fly to their ``spawn`` positions (flightlink does that on this phase); no rule runs.
  The episode starts once every vehicle is within ``staging_tol_u`` of its spawn point.
- ``running``: every ``dt_s`` of vehicle time the rules run on the true positions
  (``World.step_positions``): rewards, attach, deliver, drop, collisions.
- ``done``: every box shipped or the step limit reached; the metric table is printed
  (``uavlds.evaluation.format_table``), the vehicles hold, and after ``done_hold_s`` the next
  episode stages, until ``episodes`` have run.

Every update publishes a :class:`uavlds.wire.WorldSnapshot` on ``uavlds/<fleet>/world/state``
(Zenoh, peer mode, explicit ``tcp/127.0.0.1`` endpoints, multicast and gossip scouting off).
Vehicle id i = UAV index i = MAVLink sysid i + 1 = flightlink ``--vehicle i``.

Fewer vehicles than the world's UAVs (``n_vehicles`` < ``n_uavs``, e.g. three vehicles for a
five-agent bundle): vehicles 0 .. n_vehicles - 1 fly, the others are *absent*. The observation
layout is unchanged: flightlink sees a peer it never hears as absent (zeros in its slot, as
``peer_present`` masks it in training). For the rules the absent UAVs are parked together at
:data:`PARKED_ENU_U`, far below the map, where no contact of theirs ever changes (so none is
counted) and no box can be reached; their rewards are left out of the returns.

Where the true positions come from (``sim-bridge world --source``):

- ``fleet``: JSBSim vehicles in this process (``--n``; their MAVLink ports as for
  ``sim-bridge vehicles``), read directly each step; buildings of every episode are handed to
  the vehicles' DISTANCE_SENSOR rays;
- ``mavlink``: GLOBAL_POSITION_INT telemetry of vehicles elsewhere (SITL, or a separate
  ``sim-bridge vehicles``), one extra MAVLink client per vehicle (``--connect``), on the
  vehicles' clock (``time_boot_ms``).
"""

from __future__ import annotations

import functools
import logging
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from uavlds import wire, zenoh_net
from uavlds.config import WorldConfig
from uavlds.evaluation import METRICS, EvalResult, episode_record, episode_seeds, format_table
from uavlds.geodesy import GeoOrigin
from uavlds.world import EVENTS, World

log = logging.getLogger(__name__)

PARKED_ENU_U = (0.0, 0.0, -1000.0)
"""World position (u) of every absent UAV: all together (their mutual contact is there from the
start, so it is never counted), out of reach of every vehicle, hub and pad."""


def zenoh_session(
    listen: Sequence[str] = (), connect: Sequence[str] = (), security: Mapping[str, Any] | None = None
) -> Any:
    """A Zenoh peer session on explicit endpoints (e.g. ``tcp/127.0.0.1:7447``), scouting off.

    ``security``: flightlink's Zenoh security fields (``user``, ``password_file``,
    ``password_dictionary_file``, ``tls_root_ca``, ``tls_certificate``, ``tls_private_key``,
    ``fleet_key``, ``insecure``; :func:`uavlds.zenoh_net.security_from_arguments`), under the
    same rule: beyond loopback only with transport authentication and a fleet key, or insecure.
    """
    sec = dict(security or {})
    signed, insecure = sec.pop("fleet_key", None) is not None, bool(sec.pop("insecure", False))
    authenticated = sec.get("tls_certificate") is not None or sec.get("password_file") is not None
    zenoh_net.check_exposure(listen, connect, False, authenticated, signed, insecure)
    return zenoh_net.open_session(zenoh_net.session_config(listen=listen, connect=connect, **sec), listen)


class WorldServerError(Exception):
    """The world server cannot run as asked."""

    user_error = True


@dataclass
class _Episode:
    """Sums over one running episode."""

    returns: np.ndarray
    events: np.ndarray
    wall_start: float = field(default_factory=time.perf_counter)


class WorldServer:
    """Rules on externally given true positions, with the staging/running/done lifecycle.

    ``publish(payload: bytes)`` gets every snapshot (None: nothing is published);
    ``n_vehicles``: how many vehicles fly (default: one per UAV of ``config``; the rest are absent);
    ``first_episode``: fly episodes ``first_episode`` .. ``episodes - 1`` of the run's seeds (a
    study continued in parts; ``metrics`` keeps one slot per episode of the whole run);
    ``on_episode(buildings (M, 6))`` is called when an episode's world is drawn (to update
    ray casting elsewhere); ``report(text)`` gets the metric table after each episode.
    """

    def __init__(
        self,
        config: WorldConfig,
        episodes: int = 1,
        seed: int = 0,
        publish: Callable[[bytes], None] | None = None,
        on_episode: Callable[[np.ndarray], None] | None = None,
        report: Callable[[str], None] | None = None,
        staging_tol_u: float = 0.3,
        done_hold_s: float = 5.0,
        name: str = "jsbsim",
        n_vehicles: int | None = None,
        first_episode: int = 0,
    ) -> None:
        self.config = config
        self.n = config.n_uavs if n_vehicles is None else n_vehicles
        if not 1 <= self.n <= config.n_uavs:
            raise WorldServerError(
                f"{self.n} vehicles: the world has {config.n_uavs} UAVs; fly 1 to {config.n_uavs} of them"
            )
        self._pos = np.tile(np.array(PARKED_ENU_U), (config.n_uavs, 1))
        self._vel = np.zeros((config.n_uavs, 3))
        if not 0 <= first_episode < episodes:
            raise WorldServerError(f"first episode {first_episode}: the run has episodes 0 to {episodes - 1}")
        self.episodes = episodes
        self.seeds = episode_seeds(seed, episodes)
        self.seed = seed
        self.publish = publish
        self.on_episode = on_episode
        self.report = report
        self.staging_tol_u = staging_tol_u
        self.done_hold_s = done_hold_s
        self.name = name
        self.world = World(config, n_envs=1, seed=int(self.seeds[first_episode]))
        self.episode = first_episode - 1
        self.phase = "staging"
        self.finished = False
        self.next_step_s: float | None = None
        self.done_at_s = 0.0
        self.metrics: dict[str, np.ndarray] = {k: np.full(episodes, np.nan) for k, _ in METRICS}
        self._ep: _Episode | None = None
        self.last_snapshot: wire.WorldSnapshot | None = None
        self._published_key: tuple | None = None
        self._next_publish_s = 0.0
        self._begin_episode()

    def _begin_episode(self) -> None:
        self.episode += 1
        self.world.reset_rows(np.array([0], np.int64), self.seeds[self.episode : self.episode + 1])
        self.phase = "staging"
        self.next_step_s = None
        log.info("episode %d: staging (world seed %d)", self.episode, self.seeds[self.episode])
        if self.on_episode is not None:
            self.on_episode(self.world.buildings[0].copy())

    @property
    def spawn(self) -> np.ndarray:
        """(n_vehicles, 3) ENU spawn positions of the current episode's flying vehicles."""
        return self.world.spawn[0, : self.n]

    def update(self, time_s: float, pos_enu_u: np.ndarray, vel_enu_u: np.ndarray | None = None) -> None:
        """Feed the vehicles' true state at vehicle time ``time_s``; runs due rule steps, publishes.

        ``pos_enu_u`` (n_vehicles, 3) world frame, u; ``vel_enu_u`` (n_vehicles, 3) u/s
        (observation only). The absent UAVs stay parked.
        """
        if self.finished:
            return
        self._pos[: self.n] = np.asarray(pos_enu_u, dtype=np.float64).reshape(self.n, 3)
        pos, vel = self._pos, None
        if vel_enu_u is not None:
            self._vel[: self.n] = np.asarray(vel_enu_u, dtype=np.float64).reshape(self.n, 3)
            vel = self._vel
        if self.phase == "staging":
            if np.all(np.linalg.norm(pos[: self.n] - self.spawn, axis=1) <= self.staging_tol_u):
                self._start_running(time_s, pos, vel)
        elif self.phase == "running":
            while self.next_step_s is not None and time_s + 1e-9 >= self.next_step_s:
                self._rule_step(pos, vel)
                self.next_step_s += self.config.dt_s
                if self.phase != "running":
                    self.done_at_s = time_s
                    break
        elif self.phase == "done" and time_s - self.done_at_s >= self.done_hold_s:
            if self.episode + 1 < self.episodes:
                self._begin_episode()
            else:
                self.finished = True
        self._publish(time_s)

    def _start_running(self, time_s: float, pos: np.ndarray, vel: np.ndarray | None) -> None:
        s = self.world.state
        s.pos[0] = pos  # the episode starts from where the vehicles really are
        if vel is not None:
            s.vel[0] = vel
        self._ep = _Episode(np.zeros(self.n), np.zeros(len(EVENTS), np.int64))
        self.phase = "running"
        self.next_step_s = time_s + self.config.dt_s
        log.info("episode %d: running at vehicle time %.1f s", self.episode, time_s)

    def _rule_step(self, pos: np.ndarray, vel: np.ndarray | None) -> None:
        res = self.world.step_positions(pos[None], None if vel is None else vel[None])
        ep = self._ep
        ep.returns += res.rewards[0, : self.n]
        ep.events += res.events[0]
        if res.terminated[0] or res.truncated[0]:
            self._finish_episode(int(res.shipped_at[0]))

    def _finish_episode(self, shipped_at: int) -> None:
        k, ep = self.episode, self._ep
        steps = int(self.world.state.steps[0])
        shipped_all = shipped_at >= 0
        record = episode_record(ep.returns, ep.events, steps, shipped_all, self.config.dt_s, shipped_at)
        record["wall_s_per_episode"] = time.perf_counter() - ep.wall_start
        for name, value in record.items():
            self.metrics[name][k] = value
        self.phase = "done"
        log.info("episode %d: done after %d steps (shipped all: %s)", k, steps, shipped_all)
        if self.report is not None:
            self.report(format_table({self.name: self.result()}))

    def result(self) -> EvalResult:
        """The finished episodes so far, as the kinematic evaluation reports them."""
        done = np.isfinite(self.metrics["score"])
        episodes = {k: v[done] for k, v in self.metrics.items()}
        return EvalResult(name=self.name, episodes=episodes, seed=self.seed, config=self.config)

    def _publish(self, time_s: float) -> None:
        """Publish after every rule step and phase change, else every ``dt_s`` of vehicle time."""
        key = (self.phase, self.episode, int(self.world.state.steps[0]))
        if key == self._published_key and time_s < self._next_publish_s:
            return
        self._published_key = key
        self._next_publish_s = time_s + self.config.dt_s
        snap = self.world.snapshot(time_s=time_s, episode=self.episode, phase=self.phase)
        self.last_snapshot = snap
        if self.publish is not None:
            self.publish(snap.encode())


class BuildingsFollower:
    """Keeps a fleet's DISTANCE_SENSOR buildings equal to the world server's (separate processes).

    Subscribes to ``uavlds/<fleet>/world/state``; every snapshot whose buildings differ from the
    fleet's replaces them. Malformed payloads, and with a fleet ``key`` unsigned or badly signed
    ones, are dropped and counted.
    """

    def __init__(self, session: Any, fleet_name: str, fleet: Any, key: bytes | None = None) -> None:
        self.fleet = fleet
        self.key = key
        self.dropped = 0
        self.updates = 0
        self._key_expr = wire.world_state_key(fleet_name)
        self._sub = session.declare_subscriber(self._key_expr, self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        try:
            snap = wire.WorldSnapshot.decode(wire.unseal(bytes(sample.payload), self.key, self._key_expr))
        except wire.WireError:
            self.dropped += 1
            return
        buildings = np.array(snap.buildings, dtype=np.float64).reshape(-1, 6)
        if not np.array_equal(buildings, self.fleet.buildings):
            self.fleet.set_buildings(buildings)  # one reference swap: safe from Zenoh's thread
            self.updates += 1

    def close(self) -> None:
        self._sub.undeclare()


def run_with_fleet(fleet: Any, server: WorldServer, should_stop: Callable[[], bool]) -> None:
    """Step an in-process :class:`sim_bridge.vehicles.Fleet` and feed the server every tick."""

    def on_tick(f: Any) -> None:
        server.update(f.time_s, f.positions_enu_u(), f.velocities_enu_u())

    fleet.run(should_stop=lambda: should_stop() or server.finished, on_tick=on_tick)


class TelemetryPositions:
    """Positions of vehicles elsewhere, from their GLOBAL_POSITION_INT (one MAVLink client each).

    Geodetic positions are turned into the world frame with the world origin's geodetic
    position (``origin``), so it does not matter where each autopilot put its own local NED
    origin (ArduPilot SITL: where its EKF first had GPS). SITL's simulated GPS is exact; a
    vehicle run with ``--noise-pos`` reports noisy positions. Time is the slowest vehicle's
    ``time_boot_ms``.

    A TCP link is opened by :meth:`poll`, retried every ``retry_wall_s`` until it is accepted:
    ArduPilot SITL opens its SERIAL1 (5762 + 10 i) only once a first client is on SERIAL0.
    :meth:`problem` says when one was not accepted within ``connect_timeout_wall_s`` or was
    closed by the vehicle.
    """

    def __init__(
        self,
        urls: Sequence[str],
        unit_m: float,
        origin: GeoOrigin | None = None,
        rate_hz: float = 20.0,
        connect_timeout_wall_s: float = 120.0,
        retry_wall_s: float = 0.25,
    ) -> None:
        os.environ["MAVLINK20"] = "1"
        from pymavlink import mavutil

        mavutil.set_dialect("ardupilotmega")
        self._mavutil = mavutil
        self.origin = origin or GeoOrigin()
        self.unit_m = unit_m
        self.urls = list(urls)
        self.conns: list[Any] = [None] * len(self.urls)
        self.pos = np.full((len(urls), 3), np.nan)
        self.vel = np.zeros((len(urls), 3))
        self.time_ms = np.zeros(len(urls))
        self._rate_hz = rate_hz
        self._requested = [False] * len(urls)
        self.closed: set[int] = set()
        """Indices of links the vehicle closed (its process ended)."""
        self._refused: str | None = None
        self._connect_by = time.monotonic() + connect_timeout_wall_s
        self._connect_timeout = connect_timeout_wall_s
        self._retry_wall_s = retry_wall_s
        self._next_try = 0.0

    def _connect(self) -> None:
        """Try the links not open yet (one attempt each, at most every ``retry_wall_s``)."""
        now = time.monotonic()
        if now < self._next_try:
            return
        self._next_try = now + self._retry_wall_s
        for i, url in enumerate(self.urls):
            if self.conns[i] is not None:
                continue
            try:
                conn = self._mavutil.mavlink_connection(
                    url, source_system=250, source_component=191, retries=0
                )
            except OSError as exc:
                if now > self._connect_by:
                    self._refused = f"truth link {url}: not accepted within {self._connect_timeout:g} s ({exc.strerror or exc})"
                continue
            # pymavlink prints on every read of a closed TCP link: note it once instead
            conn.handle_eof = conn.handle_disconnect = functools.partial(self._closed, i)
            self.conns[i] = conn

    def _closed(self, i: int) -> None:
        if i not in self.closed:
            log.warning("truth link %s closed by the vehicle", self.urls[i])
            self.closed.add(i)

    def poll(self) -> None:
        """Open links, read what arrived; request the stream once a vehicle's heartbeat is heard."""
        if None in self.conns:
            self._connect()
        for i, c in enumerate(self.conns):
            while c is not None and i not in self.closed and (m := self._recv(c)) is not None:
                t = m.get_type()
                if t == "HEARTBEAT" and not self._requested[i] and m.get_srcComponent() == 1:
                    c.target_system = m.get_srcSystem()
                    c.mav.command_long_send(
                        c.target_system, 1, 511, 0, 33, 1e6 / self._rate_hz, 0, 0, 0, 0, 0
                    )  # MAV_CMD_SET_MESSAGE_INTERVAL GLOBAL_POSITION_INT
                    self._requested[i] = True
                elif t == "GLOBAL_POSITION_INT":
                    n, e, d = self.origin.to_ned(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3)
                    u = self.unit_m
                    self.pos[i] = (e / u, n / u, -d / u)
                    self.vel[i] = (m.vy / 100 / u, m.vx / 100 / u, -m.vz / 100 / u)
                    self.time_ms[i] = m.time_boot_ms

    def problem(self) -> str | None:
        """Why positions cannot come (a link never accepted, or closed by its vehicle), or None."""
        if self._refused:
            return self._refused
        if self.closed:
            return (
                f"truth link(s) {', '.join(self.urls[i] for i in sorted(self.closed))} closed by the vehicle"
            )
        return None

    @staticmethod
    def _recv(conn: Any) -> Any:
        try:
            return conn.recv_match(blocking=False)
        except OSError:  # connection reset: already noted by _closed
            return None

    @property
    def ready(self) -> bool:
        return bool(np.isfinite(self.pos).all())

    @property
    def heard(self) -> bool:
        """Every vehicle's HEARTBEAT has been heard on its link."""
        return all(self._requested)

    @property
    def time_s(self) -> float:
        return float(self.time_ms.min()) / 1000.0

    def close(self) -> None:
        for c in self.conns:
            if c is not None:
                c.close()


def run_with_telemetry(
    source: TelemetryPositions, server: WorldServer, should_stop: Callable[[], bool]
) -> None:
    """Feed the server from telemetry until it finishes or ``should_stop()``."""
    last = -1.0
    while not should_stop() and not server.finished:
        source.poll()
        if source.problem():
            raise WorldServerError(source.problem())
        if source.ready and source.time_s > last:
            last = source.time_s
            server.update(last, source.pos, source.vel)
        time.sleep(0.002)
