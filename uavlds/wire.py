"""Zenoh key expressions and payload schemas shared by flightlink and the world server.

Two payloads (DESIGN §6):

* **Vehicle state** (``uavlds/<fleet>/vehicle/<id>/state``): a fixed 48-byte little-endian
  binary record, published by each flightlink at its decision rate.
* **World snapshot** (``uavlds/<fleet>/world/state``): compact JSON, published by the world
  server each step: map, hubs, waiting boxes, every vehicle's payload and destination.

Decoders raise :class:`WireError` on anything malformed or foreign (wrong magic, version,
size, field types, non-finite numbers); receivers drop and count such payloads.
Numpy-only: importable by flightlink and sim_bridge without torch.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field

PROTOCOL_VERSION = 1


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
# Vehicle state: binary
# ---------------------------------------------------------------------------------------------

_STATE_MAGIC = b"UV"
_STATE = struct.Struct("<2sBBHxxIxxxxd3f3f")
"""magic, version, cargo, vehicle id, sequence, vehicle time (s), pos ENU (u), vel ENU (u/s)."""
STATE_SIZE = _STATE.size


@dataclass(frozen=True, slots=True)
class VehicleState:
    """One vehicle's state as its peers hear it. World ENU units; time on the vehicle's clock."""

    vehicle_id: int
    seq: int
    time_s: float
    pos_enu_u: tuple[float, float, float]
    vel_enu_u_per_s: tuple[float, float, float]
    cargo: int  # 0 none, 1 small, 2 big

    def encode(self) -> bytes:
        return _STATE.pack(
            _STATE_MAGIC,
            PROTOCOL_VERSION,
            self.cargo,
            self.vehicle_id,
            self.seq & 0xFFFFFFFF,
            self.time_s,
            *self.pos_enu_u,
            *self.vel_enu_u_per_s,
        )

    @classmethod
    def decode(cls, payload: bytes) -> VehicleState:
        if len(payload) != STATE_SIZE:
            raise WireError(f"vehicle state: expected {STATE_SIZE} bytes, got {len(payload)}")
        magic, version, cargo, vid, seq, t, *vals = _STATE.unpack(payload)
        if magic != _STATE_MAGIC:
            raise WireError(f"vehicle state: bad magic {magic!r}")
        if version != PROTOCOL_VERSION:
            raise WireError(f"vehicle state: protocol version {version}, expected {PROTOCOL_VERSION}")
        if cargo > 2:
            raise WireError(f"vehicle state: cargo code {cargo} is not 0, 1 or 2")
        if not all(math.isfinite(v) for v in (t, *vals)):
            raise WireError("vehicle state: non-finite number")
        return cls(vid, seq, t, tuple(vals[:3]), tuple(vals[3:]), cargo)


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

    def encode(self) -> bytes:
        doc = {
            "v": PROTOCOL_VERSION,
            "t": self.time_s,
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
        try:
            doc = json.loads(payload)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise WireError(f"world snapshot: not JSON ({exc})") from None
        if not isinstance(doc, dict):
            raise WireError("world snapshot: not a JSON object")
        if doc.get("v") != PROTOCOL_VERSION:
            raise WireError(f"world snapshot: protocol version {doc.get('v')!r}, expected {PROTOCOL_VERSION}")
        try:
            hubs = tuple(_vec3(h, "hubs") for h in doc["hubs"])
            if len(hubs) != 2:
                raise WireError("world snapshot: hubs must hold 2 positions")
            buildings = tuple(_floats(b, 6, "buildings") for b in doc["buildings"])
            payloads = {}
            for k, p in doc["payloads"].items():
                cargo = p["cargo"]
                if cargo not in (0, 1, 2):
                    raise WireError(f"world snapshot: payload {k} cargo {cargo!r}")
                dest = None if p["dest"] is None else _vec3(p["dest"], "dest")
                payloads[int(k)] = Payload(cargo, dest)
            return cls(
                time_s=_finite(doc["t"], "t"),
                episode=int(doc["episode"]),
                step=int(doc["step"]),
                hubs=hubs,
                big_box=None if doc["big_box"] is None else _vec3(doc["big_box"], "big_box"),
                small_box=None if doc["small_box"] is None else _vec3(doc["small_box"], "small_box"),
                buildings=buildings,
                payloads=payloads,
                phase=_phase(doc["phase"]),
                spawn={int(k): _vec3(v, "spawn") for k, v in doc["spawn"].items()},
            )
        except WireError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise WireError(f"world snapshot: malformed ({type(exc).__name__}: {exc})") from None


PHASES = ("staging", "running", "done")


def _phase(x: object) -> str:
    if x not in PHASES:
        raise WireError(f"world snapshot: phase {x!r} is not one of {PHASES}")
    return x  # type: ignore[return-value]


def _finite(x: object, name: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise WireError(f"world snapshot: {name} is not a finite number ({x!r})")
    return float(x)


def _floats(seq: object, n: int, name: str) -> tuple[float, ...]:
    if not isinstance(seq, list) or len(seq) != n:
        raise WireError(f"world snapshot: {name} entry must be a list of {n} numbers")
    return tuple(_finite(v, name) for v in seq)


def _vec3(seq: object, name: str) -> Vec3:
    return _floats(seq, 3, name)  # type: ignore[return-value]
