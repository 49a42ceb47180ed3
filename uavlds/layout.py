"""Observation layout and action table: the contract between training and deployment.

The layout names the slices of the observation vector in order (docs/environment.md). Its hash goes
into every policy bundle's manifest, and flightlink refuses a bundle whose hash differs from
the one computed here, so any change to the order or sizes below changes the hash.

Importable with numpy alone (no gymnasium, no torch).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import cached_property

import numpy as np

LAYOUT_VERSION = 1
"""Bump when the *meaning* of a slice changes without its size changing."""

ACTIONS: tuple[tuple[str, tuple[int, int, int]], ...] = (
    ("stay", (0, 0, 0)),
    ("forward", (1, 0, 0)),
    ("backward", (-1, 0, 0)),
    ("left", (0, 1, 0)),
    ("right", (0, -1, 0)),
    ("up", (0, 0, 1)),
    ("down", (0, 0, -1)),
)
"""Action index -> (name, unit direction in ENU world axes x east, y north, z up)."""

N_ACTIONS = len(ACTIONS)
ACTION_DIRECTIONS = np.array([d for _, d in ACTIONS], dtype=np.float32)
"""(7, 3) float32: unit direction of each action; a move is ``speed * ACTION_DIRECTIONS[a]``."""


def sample_moves(logits: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Draws from softmax(logits) by inverse CDF: logits (n, 7), uniforms u (n,) in [0, 1) -> (n,) int64.

    One uniform per decision, so a logged u reproduces the move exactly (flightlink replay).
    Every policy that samples its moves outside training draws them here (fleets through
    :func:`sample_fleet_moves`): a checkpoint's ``uavlds eval --sample``, a sampling bundle
    and flightlink draw alike.
    """
    z = np.exp(logits - logits.max(axis=-1, keepdims=True), dtype=np.float64)
    cdf = np.cumsum(z, axis=-1) / z.sum(axis=-1, keepdims=True)
    return np.minimum((cdf <= np.asarray(u)[:, None]).sum(axis=-1), logits.shape[-1] - 1).astype(np.int64)


def sample_fleet_moves(logits: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(E, N, 7) logits of E worlds' N agents -> (E, N) int64 draws by :func:`sample_moves`,
    one uniform per world for agent 0, then agent 1, ...: the draw order every fleet-level
    sampler shares (a checkpoint's ``eval --sample``, ``Bundle.act``)."""
    actions = np.empty(logits.shape[:2], np.int64)
    for i in range(logits.shape[1]):
        actions[:, i] = sample_moves(logits[:, i], rng.random(len(logits)))
    return actions


N_RAYS = 9
RAY_DIRECTIONS = np.array(
    [(np.cos(k * np.pi / 4), np.sin(k * np.pi / 4), 0.0) for k in range(8)] + [(0.0, 0.0, -1.0)],
    dtype=np.float32,
)
"""(9, 3) float32: 8 horizontal rays at 45° steps counter-clockwise from +x, then straight down.

The reference's ninth ray duplicated the backward one; ours looks down (docs/environment.md)."""
RAY_FEATURES = 3
"""Per ray: hit fraction (1 if nothing within range), one-hot (nothing, building)."""

CARGO_NONE, CARGO_SMALL, CARGO_BIG = 0, 1, 2
"""Cargo codes; the observation one-hot order is (none, small, big)."""


@dataclass(frozen=True)
class ObservationLayout:
    """Named slices of the per-agent observation for ``n_agents`` UAVs (84 floats for 5).

    The sensor groups of the paper's Table 1 are ``ray`` (27), ``ins`` (9) and ``radar``
    (everything after: 48 for 5 UAVs); the fusion actor encodes each group separately.
    """

    n_agents: int

    @cached_property
    def fields(self) -> tuple[tuple[str, int], ...]:
        """(name, size) of every slice, in order."""
        return (
            ("ray", N_RAYS * RAY_FEATURES),
            ("ins_pos", 3),
            ("ins_vel", 3),
            ("ins_cargo", 3),
            ("peers", 7 * (self.n_agents - 1)),
            ("hub_pos", 6),
            ("hub_dist", 2),
            ("box_pos", 6),
            ("box_dist", 2),
            ("dest", 4),
        )

    @cached_property
    def slices(self) -> dict[str, slice]:
        """Name -> slice into the observation vector."""
        out, start = {}, 0
        for name, size in self.fields:
            out[name] = slice(start, start + size)
            start += size
        return out

    @property
    def size(self) -> int:
        """Length of the observation vector."""
        return sum(size for _, size in self.fields)

    @cached_property
    def sensor_slices(self) -> dict[str, slice]:
        """The paper's three sensor groups: ray-cast, INS, RADAR."""
        s = self.slices
        return {
            "ray": s["ray"],
            "ins": slice(s["ins_pos"].start, s["ins_cargo"].stop),
            "radar": slice(s["peers"].start, s["dest"].stop),
        }

    def to_dict(self) -> dict:
        """JSON-safe description, as written into a bundle manifest."""
        return {
            "version": LAYOUT_VERSION,
            "n_agents": self.n_agents,
            "size": self.size,
            "fields": [{"name": n, "start": self.slices[n].start, "size": k} for n, k in self.fields],
            "sensors": {k: [v.start, v.stop] for k, v in self.sensor_slices.items()},
            "actions": [
                {"index": i, "name": n, "direction_enu": list(d)} for i, (n, d) in enumerate(ACTIONS)
            ],
            "rays": RAY_DIRECTIONS.round(6).tolist(),
            "hash": self.hash,
        }

    @cached_property
    def hash(self) -> str:
        """Stable sha256 (hex) of the version, the slices, the action table and the rays."""
        canonical = {
            "version": LAYOUT_VERSION,
            "fields": list(self.fields),
            "actions": [[n, list(d)] for n, d in ACTIONS],
            "rays": RAY_DIRECTIONS.round(6).tolist(),
        }
        blob = json.dumps(canonical, sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()
