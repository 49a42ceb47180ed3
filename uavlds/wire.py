"""Zenoh key expressions and payload schemas shared by flightlink and the world server.

Two payloads (docs/flightlink.md), protocol version 2:

* **Vehicle state** (``uavlds/<fleet>/vehicle/<id>/state``): a fixed 50-byte little-endian
  binary record, published by each flightlink at its decision rate.
* **World snapshot** (``uavlds/<fleet>/world/state``): compact JSON, published by the world
  server each step: map, hubs, waiting boxes, every vehicle's payload and destination.

Both carry the sender's wall clock (``sent_unix_s``, UTC seconds) for the receivers' replay
window. With a fleet key, a payload travels **sealed**: ``UZ``, version, algorithm 1 and the
HMAC-SHA256 of (key expression, body), then the body (:func:`seal`, :func:`unseal`), so a
network reachable by others cannot forge a peer or a world, nor move one vehicle's payload
under another key.

Decoders raise :class:`WireError` on anything malformed or foreign (wrong magic, version,
size, field types, non-finite or out-of-range numbers, oversized documents); receivers drop
and count such payloads. Whether a well-formed payload is *plausible* (inside the world, at
an airframe's speed, fresh) is the receiver's check (``flightlink.plausibility``).
Numpy-free: importable by flightlink and sim_bridge without torch.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import struct
import time
from dataclasses import dataclass, field

from uavlds.keyfile import key_from_text

PROTOCOL_VERSION = 2

MAX_CLOCK_S = 2**32 / 1000.0
"""Vehicle times are MAVLink ``time_boot_ms`` (uint32): at most 49.7 days, s."""
MAX_UNIX_S = 1e10
"""Latest wall-clock stamp a decoder accepts (year 2286), s."""
MAX_WORLD_BYTES = 256 * 1024
"""Largest world snapshot accepted (a 5-vehicle world is ~2 kB)."""
MAX_ENTRIES = 1024
"""Most buildings, payloads or spawn points in one snapshot."""
MAX_COUNT = 2**31 - 1
"""Largest episode or step number."""


class WireError(ValueError):
    """A payload that is not a valid message of this protocol version."""


def vehicle_state_key(fleet: str, vehicle_id: int | str) -> str:
    return f"uavlds/{fleet}/vehicle/{vehicle_id}/state"


def vehicle_state_wildcard(fleet: str) -> str:
    return f"uavlds/{fleet}/vehicle/*/state"


def alive_key(fleet: str, vehicle_id: int | str) -> str:
    return f"uavlds/{fleet}/alive/{vehicle_id}"


def alive_wildcard(fleet: str) -> str:
    return f"uavlds/{fleet}/alive/*"


def world_state_key(fleet: str) -> str:
    return f"uavlds/{fleet}/world/state"


# ---------------------------------------------------------------------------------------------
# Sealing: HMAC-SHA256 with the fleet key
# ---------------------------------------------------------------------------------------------

_SEAL_MAGIC = b"UZ"
_SEAL = struct.Struct("<2sBB32s")
"""magic, protocol version, algorithm (1: HMAC-SHA256), tag."""
_HMAC_SHA256 = 1


fleet_key = key_from_text
"""The 32-byte fleet key from a key file's content (:func:`uavlds.keyfile.key_from_text`)."""


def _tag(key: bytes, key_expr: str, body: bytes) -> bytes:
    return hmac.new(
        key, b"uavlds/%d\0%s\0" % (PROTOCOL_VERSION, key_expr.encode()) + body, hashlib.sha256
    ).digest()


def seal(body: bytes, key: bytes, key_expr: str) -> bytes:
    """``body`` with its HMAC over (``key_expr``, body) in front: what goes on ``key_expr``."""
    return _SEAL.pack(_SEAL_MAGIC, PROTOCOL_VERSION, _HMAC_SHA256, _tag(key, key_expr, body)) + body


def unseal(payload: bytes, key: bytes | None, key_expr: str) -> bytes:
    """The body of a payload heard on ``key_expr``.

    With a key the payload must be sealed with it (else :class:`WireError`); without one it
    must be a bare body (a sealed payload cannot be checked, so it is refused too).
    """
    sealed = payload[:2] == _SEAL_MAGIC
    if key is None:
        if sealed:
            raise WireError("signed payload, but no fleet key is configured here")
        return payload
    if not sealed or len(payload) < _SEAL.size:
        raise WireError("unsigned payload (a fleet key is configured: payloads must be signed)")
    _, version, alg, tag = _SEAL.unpack_from(payload)
    if version != PROTOCOL_VERSION or alg != _HMAC_SHA256:
        raise WireError(
            f"signed payload: version {version}, algorithm {alg} (expected {PROTOCOL_VERSION}, 1)"
        )
    body = payload[_SEAL.size :]
    if not hmac.compare_digest(tag, _tag(key, key_expr, body)):
        raise WireError("bad signature (another fleet key, or a forgery)")
    return body


# ---------------------------------------------------------------------------------------------
# Vehicle state: binary
# ---------------------------------------------------------------------------------------------

_STATE_MAGIC = b"UV"
_STATE = struct.Struct("<2sBBHIdd3f3f")
"""magic, version, cargo, vehicle id, sequence, vehicle time (s), sent (UTC s), pos ENU (u), vel ENU (u/s)."""
STATE_SIZE = _STATE.size


@dataclass(frozen=True, slots=True)
class VehicleState:
    """One vehicle's state as its peers hear it. World ENU units; ``time_s`` on the vehicle's clock."""

    vehicle_id: int
    seq: int
    time_s: float
    pos_enu_u: tuple[float, float, float]
    vel_enu_u_per_s: tuple[float, float, float]
    cargo: int  # 0 none, 1 small, 2 big
    sent_unix_s: float | None = None
    """Sender's wall clock (UTC s) when encoded; None: stamped by :meth:`encode`."""

    def encode(self) -> bytes:
        return _STATE.pack(
            _STATE_MAGIC,
            PROTOCOL_VERSION,
            self.cargo,
            self.vehicle_id,
            self.seq & 0xFFFFFFFF,
            self.time_s,
            time.time() if self.sent_unix_s is None else self.sent_unix_s,
            *self.pos_enu_u,
            *self.vel_enu_u_per_s,
        )

    @classmethod
    def decode(cls, payload: bytes) -> VehicleState:
        if len(payload) != STATE_SIZE:
            raise WireError(f"vehicle state: expected {STATE_SIZE} bytes, got {len(payload)}")
        magic, version, cargo, vid, seq, t, sent, *vals = _STATE.unpack(payload)
        if magic != _STATE_MAGIC:
            raise WireError(f"vehicle state: bad magic {magic!r}")
        if version != PROTOCOL_VERSION:
            raise WireError(f"vehicle state: protocol version {version}, expected {PROTOCOL_VERSION}")
        if cargo > 2:
            raise WireError(f"vehicle state: cargo code {cargo} is not 0, 1 or 2")
        if not all(math.isfinite(v) for v in vals):
            raise WireError("vehicle state: non-finite position or velocity")
        if not 0.0 <= t <= MAX_CLOCK_S:
            raise WireError(f"vehicle state: vehicle time {t!r} s outside 0-{MAX_CLOCK_S:g}")
        if not 0.0 <= sent <= MAX_UNIX_S:
            raise WireError(f"vehicle state: sent time {sent!r} is not a wall-clock time")
        return cls(vid, seq, t, tuple(vals[:3]), tuple(vals[3:]), cargo, sent)


# ---------------------------------------------------------------------------------------------
# World snapshot: JSON
# ---------------------------------------------------------------------------------------------

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Payload:
    """What one vehicle holds: cargo code and the held box's destination pad (None when free)."""

    cargo: int = 0
    dest_enu_u: Vec3 | None = None


@dataclass(frozen=True)
class WorldSnapshot:
    """The world as the world server sees it after a step.

    ``buildings`` are axis-aligned boxes ``(x_min, y_min, z_min, x_max, y_max, z_max)`` in u.
    ``hubs`` is ``(big hub, small hub)``. A waiting box is None when none of its kind waits.
    ``phase`` is the episode's lifecycle on real vehicles: ``"staging"`` (vehicles fly to their
    ``spawn`` positions, no rules run), ``"running"`` (the policy flies, rules run) and ``"done"``
    (every box shipped or the step limit reached: hold).
    """

    time_s: float
    episode: int
    step: int
    hubs: tuple[Vec3, Vec3]
    big_box: Vec3 | None
    small_box: Vec3 | None
    buildings: tuple[tuple[float, ...], ...]
    payloads: dict[int, Payload] = field(default_factory=dict)
    phase: str = "running"
    spawn: dict[int, Vec3] = field(default_factory=dict)
    sent_unix_s: float | None = None
    """Sender's wall clock (UTC s) when encoded; None: stamped by :meth:`encode`."""

    def encode(self) -> bytes:
        doc = {
            "v": PROTOCOL_VERSION,
            "t": self.time_s,
            "sent": time.time() if self.sent_unix_s is None else self.sent_unix_s,
            "episode": self.episode,
            "step": self.step,
            "hubs": [list(h) for h in self.hubs],
            "big_box": list(self.big_box) if self.big_box is not None else None,
            "small_box": list(self.small_box) if self.small_box is not None else None,
            "buildings": [list(b) for b in self.buildings],
            "payloads": {
                str(k): {"cargo": p.cargo, "dest": list(p.dest_enu_u) if p.dest_enu_u is not None else None}
                for k, p in self.payloads.items()
            },
            "phase": self.phase,
            "spawn": {str(k): list(v) for k, v in self.spawn.items()},
        }
        return json.dumps(doc, separators=(",", ":")).encode()

    @classmethod
    def decode(cls, payload: bytes) -> WorldSnapshot:
        if len(payload) > MAX_WORLD_BYTES:
            raise WireError(f"world snapshot: {len(payload)} bytes, more than {MAX_WORLD_BYTES}")
        try:
            doc = json.loads(payload)
        except (UnicodeDecodeError, ValueError, RecursionError) as exc:  # ValueError: JSON, huge ints
            raise WireError(f"world snapshot: not JSON ({type(exc).__name__})") from None
        if not isinstance(doc, dict):
            raise WireError("world snapshot: not a JSON object")
        if doc.get("v") != PROTOCOL_VERSION:
            raise WireError(
                f"world snapshot: protocol version {doc.get('v')!r:.20}, expected {PROTOCOL_VERSION}"
            )
        try:
            hubs = tuple(_vec3(h, "hubs") for h in _list(doc["hubs"], "hubs"))
            if len(hubs) != 2:
                raise WireError("world snapshot: hubs must hold 2 positions")
            buildings = tuple(_floats(b, 6, "buildings") for b in _list(doc["buildings"], "buildings"))
            payloads = {}
            for k, p in _mapping(doc["payloads"], "payloads").items():
                cargo = p["cargo"]
                if type(cargo) is not int or cargo not in (0, 1, 2):
                    raise WireError(f"world snapshot: payload {k!r:.20} cargo {cargo!r:.20}")
                dest = None if p["dest"] is None else _vec3(p["dest"], "dest")
                payloads[_id(k)] = Payload(cargo, dest)
            t = _finite(doc["t"], "t")
            sent = _finite(doc["sent"], "sent")
            if not 0.0 <= t <= MAX_CLOCK_S or not 0.0 <= sent <= MAX_UNIX_S:
                raise WireError(f"world snapshot: time {t!r} s or sent {sent!r} out of range")
            return cls(
                time_s=t,
                episode=_count(doc["episode"], "episode"),
                step=_count(doc["step"], "step"),
                hubs=hubs,
                big_box=None if doc["big_box"] is None else _vec3(doc["big_box"], "big_box"),
                small_box=None if doc["small_box"] is None else _vec3(doc["small_box"], "small_box"),
                buildings=buildings,
                payloads=payloads,
                phase=_phase(doc["phase"]),
                spawn={_id(k): _vec3(v, "spawn") for k, v in _mapping(doc["spawn"], "spawn").items()},
                sent_unix_s=sent,
            )
        except WireError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as exc:
            raise WireError(f"world snapshot: malformed ({type(exc).__name__})") from None


PHASES = ("staging", "running", "done")


def _phase(x: object) -> str:
    if not isinstance(x, str) or x not in PHASES:
        raise WireError(f"world snapshot: phase {x!r:.20} is not one of {PHASES}")
    return x


def _finite(x: object, name: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise WireError(f"world snapshot: {name} is not a finite number ({x!r:.20})")
    return float(x)


def _count(x: object, name: str) -> int:
    if isinstance(x, bool) or not isinstance(x, int) or not 0 <= x <= MAX_COUNT:
        raise WireError(f"world snapshot: {name} is not an integer in 0-{MAX_COUNT} ({x!r:.20})")
    return x


def _id(k: str) -> int:
    """A vehicle id key: decimal digits, 0-65535 (the range of VehicleState's id)."""
    if not (isinstance(k, str) and k.isdigit() and k.isascii() and len(k) <= 5 and int(k) <= 0xFFFF):
        raise WireError(f"world snapshot: vehicle id {k!r:.20} is not 0-65535")
    return int(k)


def _list(x: object, name: str) -> list:
    if not isinstance(x, list) or len(x) > MAX_ENTRIES:
        raise WireError(f"world snapshot: {name} must be a list of at most {MAX_ENTRIES}")
    return x


def _mapping(x: object, name: str) -> dict:
    if not isinstance(x, dict) or len(x) > MAX_ENTRIES:
        raise WireError(f"world snapshot: {name} must be an object of at most {MAX_ENTRIES} entries")
    return x


def _floats(seq: object, n: int, name: str) -> tuple[float, ...]:
    if not isinstance(seq, list) or len(seq) != n:
        raise WireError(f"world snapshot: {name} entry must be a list of {n} numbers")
    return tuple(_finite(v, name) for v in seq)


def _vec3(seq: object, name: str) -> Vec3:
    return _floats(seq, 3, name)  # type: ignore[return-value]
