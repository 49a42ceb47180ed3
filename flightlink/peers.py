"""Zenoh: this vehicle's state out, the fleet's states and the world snapshot in.

Keys (``uavlds.wire``): ``uavlds/<fleet>/vehicle/<id>/state`` (48-byte binary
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
import json
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flightlink.config import ZenohConfig
from flightlink.errors import FlightlinkConfigError, FlightlinkError
from uavlds import wire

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
    """A ``zenoh.Config`` from ours: explicit endpoints, scouting off, TLS and user-password passed through."""
    import zenoh

    entries: dict[str, Any] = {
        "mode": cfg.mode,
        "listen/endpoints": list(cfg.listen),
        "connect/endpoints": list(cfg.connect),
        "scouting/multicast/enabled": cfg.multicast_scouting,
        "scouting/gossip/enabled": False,
    }
    if cfg.user is not None or cfg.password_file is not None:
        if cfg.user is None or cfg.password_file is None:
            raise FlightlinkConfigError("zenoh.user/zenoh.password_file: give both or neither")
        try:
            password = Path(cfg.password_file).read_text().strip()
        except OSError as exc:
            raise FlightlinkConfigError(
                f"zenoh.password_file: cannot read {cfg.password_file} ({exc.strerror})"
            ) from None
        entries["transport/auth/usrpwd/user"] = cfg.user
        entries["transport/auth/usrpwd/password"] = password
    if cfg.password_dictionary_file is not None:
        entries["transport/auth/usrpwd/dictionary_file"] = cfg.password_dictionary_file
    tls = {
        "root_ca_certificate": cfg.tls_root_ca,
        "listen_certificate": cfg.tls_certificate,
        "listen_private_key": cfg.tls_private_key,
        "connect_certificate": cfg.tls_certificate if cfg.tls_mutual else None,
        "connect_private_key": cfg.tls_private_key if cfg.tls_mutual else None,
    }
    for key, value in tls.items():
        if value is not None:
            entries[f"transport/link/tls/{key}"] = value
    if cfg.tls_mutual:
        entries["transport/link/tls/enable_mtls"] = True
    entries.update(cfg.options)
    conf = zenoh.Config()
    for key, value in entries.items():
        try:
            conf.insert_json5(key, json.dumps(value))
        except Exception as exc:  # zenoh.ZError: unknown key or bad value
            raise FlightlinkConfigError(f"zenoh: {key} = {value!r} rejected by Zenoh ({exc})") from None
    return conf


def open_session(cfg: ZenohConfig) -> Any:
    """Open a Zenoh session, turning Zenoh's errors (bad endpoint, port in use) into one line."""
    import zenoh

    conf = zenoh_config(cfg)
    try:
        return zenoh.open(conf)
    except Exception as exc:
        raise FlightlinkError(f"zenoh: cannot open a session (listen {list(cfg.listen)}): {exc}") from None


@dataclass(frozen=True, slots=True)
class Heard:
    """A payload and its arrival (``time.monotonic()``)."""

    value: Any
    wall: float


class FleetLink:
    """This vehicle's Zenoh presence: publishes its state, hears the fleet and the world."""

    def __init__(self, cfg: ZenohConfig, fleet: str, vehicle_id: int, session: Any | None = None) -> None:
        self.fleet, self.vehicle_id = fleet, vehicle_id
        self.session = session if session is not None else open_session(cfg)
        self._lock = threading.Lock()
        self._peers: dict[int, Heard] = {}
        self._world: Heard | None = None
        self.alive: set[int] = set()
        """Vehicle ids whose liveliness token is up (their process is running and reachable)."""
        self.counters: collections.Counter[str] = collections.Counter()
        self._closed = False
        s = self.session
        import zenoh

        # REMOTE: our own subscriber need not hear our state (a local echo costs a callback per put)
        self._pub = s.declare_publisher(
            wire.vehicle_state_key(fleet, vehicle_id), allowed_destination=zenoh.Locality.REMOTE
        )
        self._token = s.liveliness().declare_token(wire.alive_key(fleet, vehicle_id))
        self._subs = [
            s.declare_subscriber(wire.vehicle_state_wildcard(fleet), self._on_state),
            s.declare_subscriber(wire.world_state_key(fleet), self._on_world),
            s.liveliness().declare_subscriber(wire.alive_wildcard(fleet), self._on_alive, history=True),
        ]

    # -- out ---------------------------------------------------------------------------------

    def publish(self, state: wire.VehicleState) -> None:
        self._pub.put(state.encode())

    # -- in ----------------------------------------------------------------------------------

    def _on_state(self, sample: Any) -> None:
        try:
            state = wire.VehicleState.decode(sample.payload.to_bytes())
            key_id = str(sample.key_expr).split("/")[-2]
            if key_id != str(state.vehicle_id):
                self.counters["state_foreign"] += 1  # an id in the payload that is not its key's
                return
            if state.vehicle_id == self.vehicle_id:
                self.counters["state_own_id"] += 1  # a second vehicle configured with our id
                return
            with self._lock:
                old = self._peers.get(state.vehicle_id)
                if old is not None and old.value.seq == state.seq and old.value.time_s == state.time_s:
                    self.counters["state_duplicate"] += 1
                    return
                self._peers[state.vehicle_id] = Heard(state, time.monotonic())
            self.counters["state_ok"] += 1
        except wire.WireError as exc:
            self._drop("state_malformed", exc)
        except Exception as exc:  # never let a payload take the process down
            self._drop("state_malformed", exc)

    def _on_world(self, sample: Any) -> None:
        try:
            snap = wire.WorldSnapshot.decode(sample.payload.to_bytes())
            with self._lock:
                self._world = Heard(snap, time.monotonic())
            self.counters["world_ok"] += 1
        except Exception as exc:
            self._drop("world_malformed", exc)

    def _on_alive(self, sample: Any) -> None:
        try:
            vid = int(str(sample.key_expr).split("/")[-1])
        except ValueError:
            self.counters["alive_malformed"] += 1
            return
        if str(sample.kind).endswith("DELETE"):
            self.alive.discard(vid)
            log.info("vehicle %d went away (liveliness token dropped)", vid)
        else:
            self.alive.add(vid)

    def _drop(self, counter: str, exc: Exception) -> None:
        self.counters[counter] += 1
        n = self.counters[counter]
        if n in (1, 10, 100) or n % 1000 == 0:
            log.warning("dropped a %s payload (%d so far): %s", counter.split("_")[0], n, exc)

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
