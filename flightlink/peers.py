"""Zenoh: this vehicle's state out, the fleet's states and the world snapshot in.

Keys (``uavlds.wire``): ``uavlds/<fleet>/vehicle/<id>/state`` (50-byte binary
:class:`~uavlds.wire.VehicleState`, published at the decision rate), a liveliness token
``uavlds/<fleet>/alive/<id>``, and the world server's ``uavlds/<fleet>/world/state``.

Zenoh runs its callbacks on its own threads and swallows their exceptions, so every callback
here catches everything: a malformed or foreign payload is dropped and counted
(:attr:`FleetLink.counters`), never a crash and never a silent loss. Ages are measured from a
payload's arrival on our monotonic clock; the decision loop converts them to vehicle seconds.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import threading
import time
from dataclasses import dataclass
from typing import Any

from flightlink.config import ZenohConfig
from flightlink.errors import FlightlinkConfigError, FlightlinkError
from flightlink.plausibility import Bounds, state_problem, world_problem
from uavlds import wire, zenoh_net

log = logging.getLogger(__name__)


WORLD_PORT = 7447
"""Loopback default: the world server's endpoint (``sim-bridge world`` listens on tcp/127.0.0.1:7447)."""
VEHICLE_BASE_PORT = 7450
"""Loopback default: vehicle i listens on tcp/127.0.0.1:(7450 + i)."""


def with_loopback_defaults(cfg: ZenohConfig, vehicle_id: int, n_vehicles: int) -> ZenohConfig:
    """``cfg`` itself if it names any endpoint; else the one-machine fleet's full mesh on loopback.

    Zenoh peers do not forward for each other, so each vehicle listens on its own port and
    connects to every other vehicle's port and to the world server.
    """
    if cfg.listen or cfg.connect:
        return cfg
    others = [f"tcp/127.0.0.1:{VEHICLE_BASE_PORT + j}" for j in range(n_vehicles) if j != vehicle_id]
    return dataclasses.replace(
        cfg,
        listen=(f"tcp/127.0.0.1:{VEHICLE_BASE_PORT + vehicle_id}",),
        connect=(f"tcp/127.0.0.1:{WORLD_PORT}", *others),
    )


def zenoh_config(cfg: ZenohConfig) -> Any:
    """A ``zenoh.Config`` from ours (:func:`uavlds.zenoh_net.session_config`: explicit endpoints,
    scouting off, mutual TLS and user-password as configured)."""
    try:
        return zenoh_net.session_config(
            mode=cfg.mode,
            listen=cfg.listen,
            connect=cfg.connect,
            multicast_scouting=cfg.multicast_scouting,
            user=cfg.user,
            password_file=cfg.password_file,
            password_dictionary_file=cfg.password_dictionary_file,
            tls_root_ca=cfg.tls_root_ca,
            tls_certificate=cfg.tls_certificate,
            tls_private_key=cfg.tls_private_key,
            options=cfg.options,
        )
    except zenoh_net.ZenohSetupError as exc:
        raise FlightlinkConfigError(str(exc)) from None


def transport_authenticated(cfg: ZenohConfig) -> bool:
    """Whether Zenoh itself authenticates every node (user-password, or mutual TLS)."""
    return (cfg.user is not None and cfg.password_file is not None) or cfg.tls_certificate is not None


def check_exposure(cfg: ZenohConfig) -> None:
    """Refuse endpoints beyond loopback without authentication and a fleet key (unless ``insecure``)."""
    try:
        zenoh_net.check_exposure(
            cfg.listen,
            cfg.connect,
            cfg.multicast_scouting,
            transport_authenticated(cfg),
            cfg.fleet_key is not None,
            cfg.insecure,
        )
    except zenoh_net.ZenohSetupError as exc:
        raise FlightlinkConfigError(str(exc)) from None


def open_session(cfg: ZenohConfig) -> Any:
    """Open a Zenoh session, turning Zenoh's errors (bad endpoint, port in use) into one line."""
    try:
        return zenoh_net.open_session(zenoh_config(cfg), cfg.listen)
    except zenoh_net.ZenohSetupError as exc:
        raise FlightlinkError(str(exc)) from None


@dataclass(frozen=True, slots=True)
class Heard:
    """A payload and its arrival (``time.monotonic()``)."""

    value: Any
    wall: float


class FleetLink:
    """This vehicle's Zenoh presence: publishes its state, hears the fleet and the world.

    Every payload heard passes, in order: the seal (with a fleet key: signed with it), the
    decoder, the key's id, plausibility (:mod:`flightlink.plausibility`, with ``bounds``), the
    sender's wall-clock stamp within ``replay_window_wall_s`` of ours, and a stamp newer than
    the same sender's last (replay). Each failure is dropped and counted by its reason.
    """

    def __init__(
        self,
        cfg: ZenohConfig,
        fleet: str,
        vehicle_id: int,
        session: Any | None = None,
        bounds: Bounds | None = None,
        world_timeout_wall_s: float = 10.0,
    ) -> None:
        self.fleet, self.vehicle_id, self.bounds = fleet, vehicle_id, bounds
        self.endpoints = (*cfg.listen, *cfg.connect)
        """The Zenoh endpoints this vehicle listens on and connects to (for messages)."""
        self.key = zenoh_net.load_fleet_key(cfg.fleet_key) if cfg.fleet_key else None
        self.window_s = cfg.replay_window_wall_s
        self.world_timeout_wall_s = world_timeout_wall_s
        self.trusted_world = (
            self.key is not None
            or transport_authenticated(cfg)
            or all(zenoh_net.is_loopback(ep) for ep in (*cfg.listen, *cfg.connect))
        )
        """Whether a world snapshot's sender is authenticated (signed, Zenoh-authenticated, or
        on this machine): only then may its ``done`` phase hold the fleet."""
        self.session = session if session is not None else open_session(cfg)
        self._lock = threading.Lock()
        self._peers: dict[int, Heard] = {}
        self._last_sent: dict[int, float] = {}
        self._world: Heard | None = None
        self.alive: set[int] = set()
        """Vehicle ids whose liveliness token is up (their process is running and reachable)."""
        self.counters: collections.Counter[str] = collections.Counter()
        self._closed = False
        s = self.session
        import zenoh

        self._state_key = wire.vehicle_state_key(fleet, vehicle_id)
        self._world_key = self.world_key = wire.world_state_key(fleet)
        # REMOTE: our own subscriber need not hear our state (a local echo costs a callback per put)
        self._pub = s.declare_publisher(self._state_key, allowed_destination=zenoh.Locality.REMOTE)
        self._token = s.liveliness().declare_token(wire.alive_key(fleet, vehicle_id))
        self._subs = [
            s.declare_subscriber(wire.vehicle_state_wildcard(fleet), self._on_state),
            s.declare_subscriber(self._world_key, self._on_world),
            s.liveliness().declare_subscriber(wire.alive_wildcard(fleet), self._on_alive, history=True),
        ]

    # -- out ---------------------------------------------------------------------------------

    def publish(self, state: wire.VehicleState) -> None:
        body = state.encode()
        self._pub.put(body if self.key is None else wire.seal(body, self.key, self._state_key))

    # -- in ----------------------------------------------------------------------------------

    def _stamp_problem(self, sender: int, sent: float) -> str | None:
        """The freshness and replay rule on a sender's wall-clock stamp (called under the lock)."""
        if abs(sent - time.time()) > self.window_s:
            return "state_stale" if sender >= 0 else "world_stale"
        if sent <= self._last_sent.get(sender, -1.0):
            return "state_replayed" if sender >= 0 else "world_replayed"
        self._last_sent[sender] = sent
        return None

    def _on_state(self, sample: Any) -> None:
        try:
            key = str(sample.key_expr)
            state = wire.VehicleState.decode(wire.unseal(sample.payload.to_bytes(), self.key, key))
            if key.split("/")[-2] != str(state.vehicle_id):
                self.counters["state_foreign"] += 1  # an id in the payload that is not its key's
                return
            if state.vehicle_id == self.vehicle_id:
                self.counters["state_own_id"] += 1  # a second vehicle configured with our id
                return
            why = state_problem(state, self.bounds) if self.bounds is not None else None
            if why is not None:
                self._drop("state_implausible", why)
                return
            with self._lock:
                old = self._peers.get(state.vehicle_id)
                if old is not None and old.value.seq == state.seq and old.value.time_s == state.time_s:
                    self.counters["state_duplicate"] += 1
                    return
                problem = self._stamp_problem(state.vehicle_id, state.sent_unix_s)
                if problem is None:
                    self._peers[state.vehicle_id] = Heard(state, time.monotonic())
            if problem is not None:
                self._drop(problem, f"vehicle {state.vehicle_id} stamped {state.sent_unix_s:.3f}")
                return
            self.counters["state_ok"] += 1
        except Exception as exc:  # WireError, or anything else: never let a payload take the process down
            self._drop("state_malformed", exc)

    def _on_world(self, sample: Any) -> None:
        try:
            snap = wire.WorldSnapshot.decode(
                wire.unseal(sample.payload.to_bytes(), self.key, self._world_key)
            )
            if snap.phase == "done" and not self.trusted_world:
                self._drop("world_untrusted_done", "a 'done' from an unauthenticated source")
                return
            with self._lock:
                prev = self._world
                fresh = prev is not None and time.monotonic() - prev.wall < self.world_timeout_wall_s
                if not fresh:
                    self._last_sent.pop(-1, None)  # a restarted world server's clock may differ
                why = (
                    None
                    if self.bounds is None
                    else world_problem(snap, prev.value if fresh else None, self.bounds)
                )
                problem = (
                    "world_implausible" if why is not None else self._stamp_problem(-1, snap.sent_unix_s)
                )
                if problem is None:
                    self._world = Heard(snap, time.monotonic())
            if problem is not None:
                self._drop(problem, why or f"world stamped {snap.sent_unix_s:.3f}")
                return
            self.counters["world_ok"] += 1
        except Exception as exc:
            self._drop("world_malformed", exc)

    def _on_alive(self, sample: Any) -> None:
        try:
            vid = int(str(sample.key_expr).split("/")[-1])
        except ValueError:
            vid = -1
        if not 0 <= vid < (self.bounds.n_vehicles if self.bounds is not None else 0x10000):
            self.counters["alive_malformed"] += 1  # not a vehicle of this fleet (the set stays bounded)
            return
        if str(sample.kind).endswith("DELETE"):
            self.alive.discard(vid)
            log.info("vehicle %d went away (liveliness token dropped)", vid)
        else:
            self.alive.add(vid)

    def _drop(self, counter: str, why: object) -> None:
        self.counters[counter] += 1
        n = self.counters[counter]
        if n in (1, 10, 100) or n % 1000 == 0:
            log.warning("dropped a %s payload (%s, %d so far): %s", *counter.split("_", 1), n, why)

    # -- reads for the decision loop ---------------------------------------------------------

    def peers(self) -> dict[int, Heard]:
        """Latest state of each peer heard so far, with its arrival time."""
        with self._lock:
            return dict(self._peers)

    def world(self) -> Heard | None:
        with self._lock:
            return self._world

    def close(self) -> None:
        """Undeclare everything (peers see our liveliness token go) and close the session; idempotent."""
        if self._closed:
            return
        self._closed = True
        for sub in self._subs:
            sub.undeclare()
        self._token.undeclare()
        self._pub.undeclare()
        self.session.close()
