"""One vehicle's flight: the checklist, then the decision loop on the vehicle's clock.

:func:`fly` reads like the checklist: bundle -> Zenoh -> connect -> heartbeat -> telemetry ->
ready -> mode -> arm -> takeoff -> decision loop -> hold or land.

The decision loop (:class:`DecisionLoop`) is driven by telemetry: each LOCAL_POSITION_NED
carries the vehicle's ``time_boot_ms``, and a decision is taken when that clock reaches the
next multiple of the world's decision period ``dt_s``. A simulator running 10x faster than real
time thus gets decisions 10x faster in wall time, at exactly the same vehicle times.

Per decision, by the world server's phase: ``staging`` flies to this vehicle's spawn position
through the safety layer, ``running`` builds the observation, runs the policy, passes the move
through the safety layer and commands it, ``done`` holds position, as do ``no_world`` (none
heard yet: said once, with the key and endpoints it listens for) and ``world_lost`` (none for
``safety.world_timeout_s``). Any exception in a
decision holds (zero velocity).
The setpoint goes on the wire at once; the stream thread repeats it until the next decision
(a velocity at most ``setpoints.velocity_valid_s``). Without fresh position telemetry
(``safety.position_timeout_s``) the loop holds with zero velocity, says so once and asks for
the stream again; hold never flies back to an old position.

The loop stops commanding for good, says so and raises when the autopilot's heartbeat stops
(:class:`LinkLost`) or the mode is taken away or the vehicle disarmed (:class:`ModeTakenAway`).
SIGINT/SIGTERM end it cleanly with hold or land (``safety.on_exit``).
"""

from __future__ import annotations

import collections
import logging
import math
import shutil
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flightlink import mavlink_session as ms
from flightlink.config import FlightlinkConfig, config_to_dict
from flightlink.errors import LinkLost, ModeTakenAway, OriginRefused
from flightlink.frames import EnuU, Frames, NedM, ekf_origin_enu_u, geodetic_to_ned, gps_origin_geo
from flightlink.ground import RangefinderFloor
from flightlink.log import DECISIONS, TLOG, DecisionLog, run_dir
from flightlink.observe import Observer, rays_from_distance_sensors
from flightlink.peers import FleetLink, check_exposure, with_loopback_defaults
from flightlink.plausibility import Bounds
from flightlink.policy import Policy
from flightlink.safety import Fence, big_box_partners, check_move, clearance
from flightlink.setpoints import HOVER, Setpoint, SetpointStreamer
from uavlds.config import config_to_dict as world_to_dict
from uavlds.wire import VehicleState

log = logging.getLogger(__name__)

STAGING_ARRIVE_U = 0.2
"""Staging: closer than this to the spawn point, a position setpoint on it finishes the approach."""
ORIGIN_MOVED_M = 0.1
"""A GPS_GLOBAL_ORIGIN this far (m) from the one flown on: the autopilot moved its local frame."""


def place_origin(cfg: FlightlinkConfig, gps_origin: Any, unit_m: float) -> tuple[float, float, float]:
    """World ENU (u) of the LOCAL_NED origin that GPS_GLOBAL_ORIGIN reports, given the fleet's
    ``world_origin_geo``; refused (:class:`OriginRefused`) beyond ``link.origin_max_offset_m``
    of ``origin_enu_u``."""
    at = ekf_origin_enu_u(cfg.world_origin_geo, gps_origin, unit_m).array().astype(float)
    off_m = float(np.linalg.norm(at - np.array(cfg.origin_enu_u))) * unit_m
    if off_m > cfg.link.origin_max_offset_m:
        raise OriginRefused(
            "GPS_GLOBAL_ORIGIN ({:.7f}, {:.7f}, {:.2f} m)".format(*gps_origin_geo(gps_origin))
            + f" lies {off_m:.1f} m from origin_enu_u {list(cfg.origin_enu_u)} "
            f"(link.origin_max_offset_m {cfg.link.origin_max_offset_m:g}): wrong world_origin_geo or a bad GPS fix"
        )
    log.info("LOCAL_NED origin at %s u (EKF origin, %.2f m from origin_enu_u)", at.round(3).tolist(), off_m)
    return (float(at[0]), float(at[1]), float(at[2]))


STAGING_CLEAR_U = 0.25
"""Staging: a straight line to the spawn point that passes a building closer than its keep-out
margin and this is flown over the building instead, this far above the margin."""
STAGING_LINE_SAMPLES = 64
"""Points on the straight line to the spawn point tested against the buildings (every 0.2 u of
a 12.7 u diagonal of a 9 u map)."""


def staging_waypoint(
    pos: np.ndarray, target: np.ndarray, buildings: np.ndarray, margin_u: float
) -> np.ndarray:
    """Where staging flies next, (3,) ENU u: ``target`` (3,) itself, unless the straight line
    from ``pos`` (3,) to it passes a building of ``buildings`` (M, 6) closer than the keep-out
    margin ``margin_u`` and :data:`STAGING_CLEAR_U`, and closer than either end does (a spawn
    point beside a wall is reached). Then up to the blocking buildings' highest roof plus both
    (straight up first, so that keep-out never faces a move into a wall), then level to over
    the target; past the building the straight line is clear again. A vehicle parked low beside
    a building, its spawn point beyond it, otherwise hovers there for good (keep-out refuses the
    straight line: ardupilot-default-backup, before episode 5)."""
    if len(buildings) == 0:
        return target
    line = pos + np.linspace(0.0, 1.0, STAGING_LINE_SAMPLES)[:, None] * (target - pos)
    gaps = clearance(line, buildings)  # (S, M)
    ends = np.minimum(gaps[0], gaps[-1])
    blocking = gaps.min(axis=0) < np.minimum(margin_u + STAGING_CLEAR_U, ends) - 1e-6
    if not np.any(blocking):
        return target
    over = float(buildings[blocking, 5].max()) + margin_u + STAGING_CLEAR_U
    if pos[2] < over - STAGING_ARRIVE_U:
        return np.array((pos[0], pos[1], over + STAGING_ARRIVE_U))
    return np.array((target[0], target[1], max(over, pos[2])))


class VehicleClock:
    """The vehicle's clock (telemetry ``time_boot_ms``) and its rate against our wall clock.

    The rate (vehicle seconds per wall second: 1 on a real vehicle, the speedup in a fast
    simulator) turns wall-clock ages, such as a peer state's, into vehicle seconds. The clock
    must run forwards at about that rate: :meth:`update` says when a sample does not.
    """

    RATE_RANGE = (0.01, 1000.0)
    """Bounds on the estimated rate (a wild clock never makes every age zero or infinite)."""

    def __init__(self, window_wall_s: float = 2.0, jump_s: float = 10.0) -> None:
        self._samples: collections.deque[tuple[float, float]] = collections.deque()
        self.window = window_wall_s
        self.jump_s = jump_s
        self.rate = 1.0

    def update(self, vehicle_s: float, wall: float) -> str:
        """Take a sample; returns ``ok``, ``late`` (up to 1 s older than the last one: a reordered
        sample, or not a number; not used), ``reboot`` (further back: the autopilot's clock started again) or
        ``jump`` (forward by more than ``jump_s`` beyond what the wall clock allows). After a
        reboot or a jump the rate estimate starts again from the new time (the old rate kept)."""
        s = self._samples
        if not (np.isfinite(vehicle_s) and np.isfinite(wall)):
            return "late"
        if s:
            last_wall, last_s = s[-1]
            step = vehicle_s - last_s
            if -1.0 <= step < 0.0:
                return "late"
            if step < 0.0 or step > self.jump_s + 4.0 * self.rate * max(wall - last_wall, 0.0):
                s.clear()
                s.append((wall, vehicle_s))
                return "reboot" if step < 0.0 else "jump"
        s.append((wall, vehicle_s))
        while len(s) > 2 and wall - s[0][0] > self.window:
            s.popleft()
        dw = s[-1][0] - s[0][0]
        if dw > 0.2:
            self.rate = float(np.clip((s[-1][1] - s[0][1]) / dw, *self.RATE_RANGE))
        return "ok"


@dataclass(frozen=True)
class Tick:
    """A telemetry sample that triggers a decision."""

    t_ms: int
    wall: float
    """Arrival of the LOCAL_POSITION_NED message (monotonic), the start of the latency budget."""
    pos: np.ndarray
    vel: np.ndarray


class DecisionLoop:
    """The decision loop of one flying vehicle (see the module docstring)."""

    def __init__(
        self,
        cfg: FlightlinkConfig,
        policy: Policy,
        link: ms.Link,
        fleet: FleetLink,
        streamer: SetpointStreamer,
        dlog: DecisionLog | None,
        origin_enu_u: tuple[float, float, float] | None = None,
    ) -> None:
        """``origin_enu_u``: where the LOCAL_NED origin is (:func:`place_origin`); default the config's."""
        self.cfg, self.policy, self.link, self.fleet, self.streamer, self.dlog = (
            cfg,
            policy,
            link,
            fleet,
            streamer,
            dlog,
        )
        w = policy.world
        self.world = w
        self.me = cfg.vehicle_id
        self.frames = Frames(w.unit_m, origin_enu_u or cfg.origin_enu_u)
        self._flown_origin = link.telemetry.gps_origin if cfg.world_origin_geo is not None else None
        """The GPS_GLOBAL_ORIGIN the frames were placed by; None: not watched."""
        self.origin_moved = False
        self.observer = Observer(
            w, policy.n_agents, self.me, cfg.safety.peer_timeout_s, cfg.safety.stale_wall_s
        )
        self.fence = Fence.from_world(w.half_extent_u, w.ceiling_u, cfg.safety.fence_margin_u)
        self.ground = RangefinderFloor(w.unit_m, cfg.safety.rangefinder_floor_max_u)
        """The floor's lift from the downward rangefinder (:mod:`flightlink.ground`)."""
        self.dt_ms = round(w.dt_s * 1000)
        self.clock = VehicleClock(jump_s=cfg.link.clock_jump_s)
        self._blind_since: float | None = None
        """Wall time (monotonic) the position telemetry went stale; None while it is fresh."""
        self._rerequested = 0.0
        self._world_lost = False
        self._waiting_for_world = False
        self._world_episode: int | None = None
        """The episode of the last world logged as a ``world`` event (its buildings and hubs)."""
        self._hold_at: np.ndarray | None = None
        """Where a hold (no world, done, world lost) began, ENU u; None while moving."""
        self.counters: collections.Counter[str] = collections.Counter()
        """Decisions, each safety intervention, skipped ticks, phases."""
        self.seq = 0
        self._next_ms: int | None = None
        self._last_ms = -1
        self._prev_vel = np.zeros(3, np.float32)
        self._prev_t_ms: int | None = None
        self._cargo = 0
        """Own cargo at the last decision, for the states published between decisions."""
        self._state_due_ms = -1
        """Vehicle time (ms) from which a position sample is published as our state again."""
        self.latencies_ms: collections.deque[float] = collections.deque(maxlen=10000)

    # -- the loop ------------------------------------------------------------------------------

    def run(self, stop: threading.Event, max_decisions: int | None = None) -> str:
        """Decide until ``stop`` is set (returns "signal") or ``max_decisions`` (returns "done").

        Raises LinkLost / ModeTakenAway after stopping the setpoint stream.
        """
        t = self.link.telemetry
        guided = self.link.autopilot.guided
        while not stop.is_set():
            msgs = self.link.pump(0.02)
            if self.link.closed or self.link.heartbeat_age_wall_s() > self.cfg.link.link_lost_wall_s:
                self._give_up(
                    LinkLost(
                        f"autopilot heartbeat lost for {self.link.cfg.link_lost_wall_s:g} s "
                        f"({'link closed' if self.link.closed else 'no HEARTBEAT'}): stopped commanding"
                    )
                )
            if t.custom_mode != guided:
                self._give_up(
                    ModeTakenAway(
                        f"autopilot left mode {guided} (now {t.custom_mode}): stopped commanding{self._says()}"
                    )
                )
            if not t.armed:
                self._give_up(
                    ModeTakenAway(
                        f"vehicle disarmed (by a pilot or its failsafe): stopped commanding{self._says()}"
                    )
                )
            self._watch_position()
            self._watch_origin()
            tick = self._tick(msgs)
            if tick is not None and not self.origin_moved:
                self.decide(tick)
                if max_decisions is not None and self.counters["decisions"] >= max_decisions:
                    return "done"
            elif not self.origin_moved:
                self._publish_between()
        return "signal"

    def _publish_between(self) -> None:
        """Publish the latest position sample as our state when ``zenoh.state_period_s`` of
        vehicle time has passed since the last one. Published at the decisions alone, a state
        reached the peers just after their own decision at the same instant, so each decided on
        states one whole period old (0.5 s), extrapolated with a velocity from before the peer's
        last move (two vehicles without cargo came within 0.19 u under a 1 u separation limit,
        ardupilot-json-paper-maac-backoff episode 3)."""
        lp = self.link.telemetry.local_position
        if lp is None or lp.time_boot_ms < self._state_due_ms:
            return
        pos = self.frames.pos_to_enu(NedM(lp.x, lp.y, lp.z)).array()
        vel = self.frames.vel_to_enu(NedM(lp.vx, lp.vy, lp.vz)).array()
        if np.all(np.isfinite(pos)) and np.all(np.isfinite(vel)):
            self._publish_state(lp.time_boot_ms, pos, vel)

    def _publish_state(self, t_ms: int, pos: np.ndarray, vel: np.ndarray) -> None:
        """Our state to the peers; the next between decisions is due ``zenoh.state_period_s`` later."""
        self.fleet.publish(
            VehicleState(
                self.me, self.seq, t_ms / 1000.0, tuple(pos.tolist()), tuple(vel.tolist()), self._cargo
            )
        )
        self._state_due_ms = t_ms + round(1000.0 * self.cfg.zenoh.state_period_s)

    def _says(self) -> str:
        """The autopilot's latest STATUSTEXT of the last 5 wall seconds (PX4: "Failsafe activated")."""
        return ms.autopilot_says(self.link, time.monotonic() - 5.0)

    def _give_up(self, exc: Exception) -> None:
        self.streamer.stop()
        log.error("%s", exc)
        if self.dlog is not None:
            self.dlog.write({"kind": "event", "what": type(exc).__name__, "message": str(exc)})
        raise exc

    def _tick(self, msgs: list[Any]) -> Tick | None:
        """The first LOCAL_POSITION_NED of ``msgs`` whose time reaches the next decision, if any.

        Decisions fall on multiples of ``dt_s`` of the vehicle clock: the first sample at or
        after each multiple triggers one (exactly on it when the telemetry rate divides it).
        Multiples passed without a sample are counted (``skipped_ticks``); a clock jump or an
        autopilot reboot (:meth:`VehicleClock.update`) restarts the schedule instead.
        """
        wall = self.link.telemetry.local_position_wall
        tick = None
        for lp in msgs:
            if lp.get_type() != "LOCAL_POSITION_NED":
                continue
            t_ms = lp.time_boot_ms
            event = self.clock.update(t_ms / 1000.0, wall)
            if event == "late":
                self.counters["telemetry_late"] += 1
                continue
            if event != "ok":
                self._clock_event(event, self._last_ms, t_ms)
            if event != "ok" or self._next_ms is None:  # first sample, a reboot or a jump
                self._next_ms = -(-t_ms // self.dt_ms) * self.dt_ms
            self._last_ms = t_ms
            if tick is not None or t_ms < self._next_ms:
                continue
            skipped = (t_ms - self._next_ms) // self.dt_ms
            if skipped:
                self.counters["skipped_ticks"] += skipped
            self._next_ms += self.dt_ms * (skipped + 1)
            pos = self.frames.pos_to_enu(NedM(lp.x, lp.y, lp.z)).array()
            vel = self.frames.vel_to_enu(NedM(lp.vx, lp.vy, lp.vz)).array()
            tick = Tick(t_ms, wall, pos, vel)
        return tick

    def _clock_event(self, event: str, old_ms: int, new_ms: int) -> None:
        """Log (the first few of each kind) and count a vehicle clock that jumped or went back."""
        name = f"clock_{event}"
        self.counters[name] += 1
        what = "went back (autopilot reboot?)" if event == "reboot" else "jumped forward"
        if self.counters[name] in (1, 10, 100) or self.counters[name] % 1000 == 0:
            log.warning(
                "vehicle clock %s from %.3f s to %.3f s: decision schedule restarted (%d so far)",
                what,
                old_ms / 1000.0,
                new_ms / 1000.0,
                self.counters[name],
            )
        self._event(name, from_s=old_ms / 1000.0, to_s=new_ms / 1000.0)

    # -- watchdogs -----------------------------------------------------------------------------

    def position_stale(self) -> bool:
        """No LOCAL_POSITION_NED for ``position_timeout_s`` (vehicle s, at the clock's rate) or ``stale_wall_s``."""
        t = self.link.telemetry
        if t.local_position is None:
            return True
        age_wall = time.monotonic() - t.local_position_wall
        safety = self.cfg.safety
        return age_wall * self.clock.rate > safety.position_timeout_s or age_wall > safety.stale_wall_s

    def _watch_position(self) -> None:
        """Blind (position stale, HEARTBEAT still coming): hover once, say so once, ask for the stream again."""
        now = time.monotonic()
        if not self.position_stale():
            if self._blind_since is not None:
                log.warning(
                    "position telemetry back after %.1f s (wall): deciding again", now - self._blind_since
                )
                self._event("position_back")
                self._blind_since = None
            return
        if self._blind_since is None:
            self._blind_since = now
            self.counters["position_lost"] += 1
            log.warning(
                "no LOCAL_POSITION_NED for %.1f s of vehicle time while HEARTBEAT goes on: holding with "
                "zero velocity (no decisions, no old setpoint) and asking for the stream again",
                self.cfg.safety.position_timeout_s,
            )
            self._event("position_lost")
            self.streamer.command(HOVER)
        if now - self._rerequested >= self.cfg.link.telemetry_rerequest_wall_s:
            self._rerequested = now
            self.counters["telemetry_rerequest"] += 1
            self._request_position_streams()

    def _watch_origin(self) -> None:
        """An EKF origin that moves in flight shifts every position: hold for good, say so once."""
        now = self.link.telemetry.gps_origin
        if self._flown_origin is None or self.origin_moved or now is self._flown_origin:
            return
        moved = geodetic_to_ned(gps_origin_geo(self._flown_origin), *gps_origin_geo(now))
        moved_m = math.hypot(moved.north_m, moved.east_m, moved.down_m)
        if moved_m <= ORIGIN_MOVED_M:
            return
        self.origin_moved = True
        self.counters["origin_moved"] += 1
        log.error(
            "the autopilot moved its EKF origin by %.2f m in flight (GPS_GLOBAL_ORIGIN): holding with "
            "zero velocity, no more decisions",
            moved_m,
        )
        self._event("origin_moved", moved_m=moved_m)
        self.streamer.command(HOVER)

    def _request_position_streams(self) -> None:
        """SET_MESSAGE_INTERVAL for LOCAL_POSITION_NED and ATTITUDE, not waiting for the ACKs
        (this thread keeps watching the link; :func:`mavlink_session.command` would block it)."""
        link, m = self.link, ms.mavlink
        rates = {
            m.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.cfg.link.telemetry_rate_hz,
            m.MAVLINK_MSG_ID_ATTITUDE: ms.TELEMETRY["ATTITUDE"],
        }
        for msg_id, hz in rates.items():
            link.send(
                link.mav.command_long_encode(
                    link.target_system,
                    link.target_component,
                    m.MAV_CMD_SET_MESSAGE_INTERVAL,
                    0,
                    *(msg_id, 1e6 / hz, 0, 0, 0, 0, 0),
                )
            )

    def _event(self, what: str, **fields: Any) -> None:
        if self.dlog is not None:
            self.dlog.write({"kind": "event", "what": what, **fields})

    # -- one decision --------------------------------------------------------------------------

    def decide(self, tick: Tick) -> None:
        """One decision (:meth:`_decide`); any exception on the way holds the vehicle (zero velocity).

        Failures are counted (``decision_error``) and logged the 1st, 10th, 100th... time.
        """
        try:
            self._decide(tick)
        except Exception as exc:
            self.streamer.command(HOVER)
            self.counters["decision_error"] += 1
            self.counters["decisions"] += 1
            self.seq += 1
            self._prev_vel = np.zeros(3, np.float32)
            n = self.counters["decision_error"]
            if n in (1, 10, 100) or n % 1000 == 0:
                log.warning(
                    "decision failed, holding (zero velocity) (%d so far): %s: %s", n, type(exc).__name__, exc
                )

    def _world_phase(self) -> tuple[Any, str]:
        """The latest snapshot and its phase, or ``no_world`` / ``world_lost`` (say so once)."""
        heard = self.fleet.world()
        if heard is None:
            if not self._waiting_for_world:
                self._waiting_for_world = True
                log.warning(
                    "waiting for a world: no snapshot on %s yet (Zenoh endpoints %s); holding position. "
                    "Start the world server, e.g. sim-bridge world --fleet %s --bundle BUNDLE",
                    self.fleet.world_key,
                    ", ".join(self.fleet.endpoints) or "none",
                    self.cfg.fleet,
                )
                self._event("waiting_for_world", key=self.fleet.world_key)
            return None, "no_world"
        if self._waiting_for_world:
            self._waiting_for_world = False
            log.warning("world heard on %s: flying the policy", self.fleet.world_key)
            self._event("world_heard")
        if heard.value.episode != self._world_episode:  # once per episode: its map, for flightlink plot
            self._world_episode = heard.value.episode
            self._event(
                "world", episode=heard.value.episode, hubs=heard.value.hubs, buildings=heard.value.buildings
            )
        age_wall = time.monotonic() - heard.wall
        lost = (
            age_wall * self.clock.rate > self.cfg.safety.world_timeout_s
            or age_wall > self.cfg.safety.stale_wall_s
        )
        if lost != self._world_lost:
            self._world_lost = lost
            if lost:
                log.warning("no world snapshot for %.1f s (wall): holding position", age_wall)
            else:
                log.warning("world snapshots back")
            self._event("world_lost" if lost else "world_back")
        # world_lost: the world server stopped publishing: its boxes and phase are stale
        return heard.value, "world_lost" if lost else heard.value.phase

    def _decide(self, tick: Tick) -> None:
        """Observe, decide, check, command; publish our state; log the record."""
        snap, phase = self._world_phase()
        elapsed_s = (tick.t_ms - self._prev_t_ms) / 1000.0 if self._prev_t_ms is not None else self.world.dt_s
        self._prev_t_ms = tick.t_ms
        rec: dict[str, Any] = {"kind": "decision", "seq": self.seq, "t_s": tick.t_ms / 1000.0, "phase": phase}
        overrides: list[str] = []
        buildings = np.array(getattr(snap, "buildings", ()) or (), np.float64).reshape(-1, 6)
        fence = self._fence_now(tick, buildings)
        if fence is not self.fence:
            rec["floor_lift_u"] = round(self.ground.value, 3)
        cargo = 0
        vel = np.zeros(3, np.float32)
        if phase == "running":
            self._hold_at = None
            vel, cargo = self._policy_move(tick, snap, fence, buildings, elapsed_s, rec, overrides)
            sp = self._move_setpoint(tick.pos, vel)
        elif phase == "staging" and self.me in snap.spawn:
            self._hold_at = None
            target, move = self._staging_move(tick, snap, fence, buildings, elapsed_s, overrides)
            if move is None:
                sp = Setpoint.position(self.frames.pos_to_ned(EnuU.of(target)))
            else:
                vel, sp = move, self._move_setpoint(tick.pos, move)
        else:  # no world, done, world lost: hold where the hold began (not wherever we drift to)
            if self._hold_at is None:
                self._hold_at = tick.pos.copy()
            sp = Setpoint.position(self.frames.pos_to_ned(EnuU.of(self._hold_at)))
        self.streamer.command(sp, self._valid_wall_s(sp))
        latency_ms = (time.monotonic() - tick.wall) * 1000.0
        self.latencies_ms.append(latency_ms)
        self._prev_vel = vel

        self._cargo = cargo
        self._publish_state(tick.t_ms, tick.pos, tick.vel)
        self.counters["decisions"] += 1
        self.counters[f"phase_{phase}"] += 1
        for name in overrides:
            self.counters[f"safety_{name}"] += 1
        if self.dlog is not None:
            rec.update(
                overrides=overrides,
                vel_enu=vel,
                setpoint={"type_mask": sp.type_mask, "ned": sp.values()},
                pos_enu=tick.pos,
                latency_ms=round(latency_ms, 3),
            )
            self.dlog.write(rec)
        self.seq += 1

    def _valid_wall_s(self, sp: Setpoint) -> float | None:
        """How long the stream may repeat ``sp``: a velocity ``velocity_valid_s`` (in wall seconds
        at the clock's rate, at most ``stale_wall_s``), a position for good."""
        if sp.type_mask != ms.TYPE_MASK_VELOCITY:
            return None
        return min(self.cfg.setpoints.velocity_valid_s / self.clock.rate, self.cfg.safety.stale_wall_s)

    def _fence_now(self, tick: Tick, buildings: np.ndarray) -> Fence:
        """The geofence for this decision: its floor raised by :attr:`ground`'s lift, if any."""
        t = self.link.telemetry
        lift = self.ground.update(tick.pos, t.distance, t.attitude, buildings, tick.t_ms, 2 * self.dt_ms)
        return self.fence.with_floor_raised(lift) if lift > 0 else self.fence

    def _staging_move(
        self,
        tick: Tick,
        snap: Any,
        fence: Fence,
        buildings: np.ndarray,
        elapsed_s: float,
        overrides: list[str],
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Towards this vehicle's spawn point: (target, velocity through the safety layer), or
        (target, None) once within :data:`STAGING_ARRIVE_U` (then a position setpoint on it).

        The approach runs at up to the world's speed, slowing over the last unit (1 u/s per u),
        through the same rules as a policy move; the separation limit towards a peer is at most
        how far apart the two spawn points are (less 0.05 u, at least UAV contact), so that
        every vehicle can reach its own."""
        spawn = snap.spawn
        target = np.clip(np.array(spawn[self.me], np.float64), fence.lo, fence.hi)
        d = target - tick.pos
        dist = float(np.linalg.norm(d))
        if dist < STAGING_ARRIVE_U:
            return target, None
        aim = staging_waypoint(tick.pos, target, buildings, self.cfg.safety.keepout_margin_u) - tick.pos
        want = aim / max(float(np.linalg.norm(aim)), 1e-9) * min(self.world.speed_u_per_s, dist)
        fresh = self.observer.fresh_peers(self.fleet.peers(), time.monotonic(), self.clock.rate)
        mine = np.array(spawn[self.me], np.float64)
        gaps = np.array(
            [np.linalg.norm(mine - np.array(spawn[int(j)])) if int(j) in spawn else np.inf for j in fresh.ids]
        )
        contact = 2.0 * self.world.uav_radius_u
        checked = check_move(
            tick.pos,
            want,
            self._prev_vel,
            elapsed_s,
            self.world.dt_s,
            fence,
            buildings,
            fresh.pos,
            self.cfg.safety,
            peer_vel=fresh.vel,
            own_vel=tick.vel,
            separation_u=np.maximum(gaps - 0.05, contact),
        )
        overrides.extend(checked.interventions)
        return target, checked.vel

    def _policy_move(
        self,
        tick: Tick,
        snap: Any,
        fence: Fence,
        buildings: np.ndarray,
        elapsed_s: float,
        rec: dict[str, Any],
        overrides: list[str],
    ) -> tuple[np.ndarray, int]:
        """Observation -> policy -> safety layer: the velocity to command (ENU u/s) and own cargo."""
        wall = time.monotonic()
        cargo = 0
        vel = np.zeros(3, np.float32)
        fresh, fresh_vel, fresh_ids = np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64)
        try:
            t = self.link.telemetry
            sensor_rays = rays_from_distance_sensors(
                t.distance,
                t.attitude.yaw if t.attitude is not None else 0.0,
                self.world.ray_length_u * self.world.unit_m,
                tick.t_ms,
                max_age_ms=2 * self.dt_ms,
            )
            seen = self.observer.observe(
                tick.pos, tick.vel, snap, self.fleet.peers(), wall, self.clock.rate, sensor_rays
            )
            cargo, fresh, fresh_vel, fresh_ids = (
                seen.cargo,
                seen.fresh_peers,
                seen.fresh_peer_vel,
                seen.fresh_peer_ids,
            )
            rec.update(obs=seen.obs, peer_ages_s=seen.peer_ages_s, rays_from=seen.rays_from)
            decision = self.policy.decide(seen.obs)
            rec.update(logits=decision.logits, action=decision.action)
            if decision.u is not None:
                rec.update(u=decision.u)
            if not np.all(np.isfinite(decision.logits)):
                overrides.append("nan")
            elif (time.monotonic() - tick.wall) * 1000.0 > self.cfg.safety.decision_deadline_wall_ms:
                overrides.append("deadline")
            else:
                vel = self.policy.velocity(decision.action)
        except Exception as exc:  # a policy or observation failure never stops the vehicle: hover
            log.warning("decision %d failed, hovering: %s: %s", self.seq, type(exc).__name__, exc)
            rec.update(error=f"{type(exc).__name__}: {exc}")
            overrides.append("policy_error")
        checked = check_move(
            tick.pos,
            vel,
            self._prev_vel,
            elapsed_s,
            self.world.dt_s,
            fence,
            buildings,
            fresh,
            self.cfg.safety,
            peer_vel=fresh_vel,
            own_vel=tick.vel,
            partner=big_box_partners(self.me, snap.payloads, fresh_ids),
        )
        overrides.extend(checked.interventions)
        if overrides:
            log.debug("decision %d: safety %s", self.seq, overrides)
        return checked.vel, cargo

    def _move_setpoint(self, pos: np.ndarray, vel: np.ndarray) -> Setpoint:
        """Velocity mode: the velocity; position mode: where the move ends after one decision period."""
        if self.cfg.setpoints.mode == "velocity":
            return Setpoint.velocity(self.frames.vel_to_ned(EnuU.of(vel)))
        return Setpoint.position(self.frames.pos_to_ned(EnuU.of(pos + vel * self.world.dt_s)))

    def hold_here(self) -> None:
        """Hold: a position setpoint at the current position if it is fresh (ArduPilot GUIDED
        holds it indefinitely), else zero velocity (never a flight back to an old position)."""
        lp = self.link.telemetry.local_position
        if lp is not None and not self.position_stale():
            self.streamer.command(Setpoint.position(NedM(lp.x, lp.y, lp.z)))
        else:
            self.streamer.command(HOVER)

    def summary(self) -> dict[str, Any]:
        """Every counter, the latency percentiles and the setpoint stream's jitter."""
        lat = np.array(self.latencies_ms) if self.latencies_ms else np.zeros(1)
        period_ms = self.streamer.period * 1000.0
        gaps = np.diff(np.array(self.streamer.send_walls)) * 1000.0
        jitter = np.abs(gaps - period_ms) if len(gaps) else np.zeros(1)
        return {
            "kind": "summary",
            "decisions": dict(self.counters),
            "rangefinder_floor": dict(self.ground.counters),
            "link": dict(self.link.counters),
            "setpoints": dict(self.streamer.counters),
            "zenoh": dict(self.fleet.counters),
            "latency_ms": {"median": float(np.median(lat)), "p99": float(np.percentile(lat, 99))},
            "stream": {
                "period": period_ms,
                "jitter_p50": float(np.median(jitter)),
                "jitter_p99": float(np.percentile(jitter, 99)),
            },
        }


# ---------------------------------------------------------------------------------------------
# The flight
# ---------------------------------------------------------------------------------------------


def install_stop_signals() -> threading.Event:
    """SIGINT and SIGTERM set the returned event (the loop then holds or lands and exits)."""
    stop = threading.Event()

    def handler(signum: int, _frame: Any) -> None:
        log.info("%s: ending the flight (%s)", signal.Signals(signum).name, "hold/land per safety.on_exit")
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def fly(
    cfg: FlightlinkConfig, bundle: str | Path, stop: threading.Event, max_decisions: int | None = None
) -> dict:
    """The whole flight of one vehicle; returns the summary (also the last line of the decision log)."""
    policy = Policy(bundle, cfg.vehicle_id, key_file=cfg.bundle_key)  # refuse a wrong bundle first
    out = run_dir(cfg.log_dir, cfg.fleet, cfg.vehicle_id)
    log.info("logs in %s", out)
    dlog = DecisionLog(
        out / DECISIONS,
        {
            "bundle": str(bundle),
            "layout_hash": policy.layout_hash,
            "vehicle_id": cfg.vehicle_id,
            "n_agents": policy.n_agents,
            "config": config_to_dict(cfg),
            "world": world_to_dict(policy.world),
        },
    )
    fleet = link = heartbeat = streamer = loop = None
    try:
        zenoh = with_loopback_defaults(cfg.zenoh, cfg.vehicle_id, policy.n_agents)
        check_exposure(zenoh)  # refuse an unauthenticated fleet beyond loopback before anything opens
        fleet = FleetLink(
            zenoh,
            cfg.fleet,
            cfg.vehicle_id,
            bounds=Bounds.of(policy.world, cfg.safety, policy.n_agents),
            world_timeout_wall_s=cfg.safety.stale_wall_s,
        )
        link = ms.connect(cfg.link, out / TLOG if cfg.link.tlog else None)
        ms.wait_heartbeat(link, cfg.link.heartbeat_timeout_wall_s)
        heartbeat = ms.HeartbeatSender(link).start()
        ms.request_telemetry(link, cfg.link.telemetry_rate_hz)
        ms.wait_ready(link, cfg.link.ready_timeout_s)
        if stop.is_set():  # a signal before arming: nothing to undo
            log.info("stopped before arming")
            return {"kind": "summary", "stopped": "before arming"}
        origin = None
        if cfg.world_origin_geo is not None:
            gps_origin = ms.wait_ekf_origin(link, cfg.link.origin_timeout_s)
            origin = place_origin(cfg, gps_origin, policy.world.unit_m)
            dlog.write({"kind": "event", "what": "ekf_origin", "origin_enu_u": list(origin)})
        streamer = SetpointStreamer(link, cfg.setpoints.rate_wall_hz)
        loop = DecisionLoop(cfg, policy, link, fleet, streamer, dlog, origin)
        takeoff_alt_m = cfg.takeoff_alt_u * policy.world.unit_m
        if link.autopilot.takeoff_command:  # ArduPilot: GUIDED, arm, MAV_CMD_NAV_TAKEOFF, then stream
            ms.set_mode(link, link.autopilot.guided)
            ms.arm(link)
            ms.takeoff(link, takeoff_alt_m, cfg.link.takeoff_timeout_s)
            loop.hold_here()
            streamer.start()
        else:  # PX4: stream the climb setpoint for over a second, then OFFBOARD, arm, climb
            lp = link.telemetry.local_position
            streamer.command(Setpoint.position(NedM(lp.x, lp.y, -takeoff_alt_m)))
            streamer.start()
            ms.drain(link, 1.2)
            ms.set_mode(link, link.autopilot.guided)
            ms.arm(link)
            ms.wait_altitude(link, 0.9 * takeoff_alt_m, cfg.link.takeoff_timeout_s)
        dlog.write({"kind": "event", "what": "airborne"})
        reason = loop.run(stop, max_decisions)
        _finish(cfg, link, loop, reason)
        return loop.summary()
    finally:
        if loop is not None:
            dlog.write(loop.summary())
        if streamer is not None:
            streamer.stop()
        if heartbeat is not None:
            heartbeat.stop()
        if link is not None:
            link.close()
        if fleet is not None:
            fleet.close()
        dlog.close()
        if loop is None:
            _drop_if_silent(out)


def _drop_if_silent(out: Path) -> None:
    """Remove the run folder of a start that ended before any MAVLink was logged (refused
    connection, no heartbeat, a Zenoh error): it would hold nothing but the log's header."""
    tlog = out / TLOG
    if not tlog.exists() or tlog.stat().st_size == 0:
        shutil.rmtree(out, ignore_errors=True)


def _finish(cfg: FlightlinkConfig, link: ms.Link, loop: DecisionLoop, reason: str) -> None:
    """End of the flight on our terms: hold position or land (``safety.on_exit``), then stop streaming."""
    loop.dlog.write({"kind": "event", "what": "exit", "reason": reason, "on_exit": cfg.safety.on_exit})
    if cfg.safety.on_exit == "land":
        loop.streamer.stop()
        ms.land(link)
    elif link.autopilot.name == "px4":  # PX4 leaves offboard when the stream stops: switch to hold first
        ms.set_mode(link, link.autopilot.hold)
        loop.streamer.stop()
    else:  # ArduPilot GUIDED holds a position target indefinitely
        loop.hold_here()
        ms.drain(link, 0.3)
        loop.streamer.stop()
    log.info("flight ended (%s): %s", reason, cfg.safety.on_exit)
