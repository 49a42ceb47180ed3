"""Helpers of the end-to-end tests: an easy world and a scripted bundle that delivers in it.

The scripted bundle is exported by the project's own exporter (ONNX, manifest, parity), so the
whole chain (bundle -> flightlink -> MAVLink -> JSBSim -> world server -> metrics) is the one a
trained bundle goes through; only the actor's weights are replaced by a rule a test can rely on.
A trained policy on a world this small would deliver only most of the time.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uavlds.config import WorldConfig, config_to_dict, save_config
from uavlds.layout import ObservationLayout

EASY_WORLD = WorldConfig(
    rules="uavlds-v1",
    n_uavs=2,
    map_size=7,
    n_buildings=1,
    max_small=2,
    max_big=0,
    episode_steps=160,
    box_spawn_height_u=1.0,
    spawn_z_min_u=1.5,
    spawn_z_max_u=3.0,
)
"""Two UAVs, a 7 x 7 map with one building, two small boxes hanging 1 u above their hub
(the ``uavlds-v1`` rules, which the scripted ferry's geometry follows), 80 s episodes: a box
is picked up and delivered in ~25 s of flight."""

CRUISE_Z_U = 3.0
"""Height of the horizontal legs: above every building (at most 2 u) and its keep-out margin."""


def greedy_actor(n_agents: int, cruise_z_u: float = CRUISE_Z_U):
    """Agent 0 ferries small boxes; every other agent climbs straight up out of the way and hovers.

    Agent 0's target is the waiting small box, or its pad (0.9 u above it: the box hangs 0.5 u
    below) while it holds one. Far from the target (over 0.4 u horizontally) it first climbs or
    descends to ``cruise_z_u``, then flies level, then descends. Logits are the move direction
    dotted with the remaining error, stay scoring 0.15: argmax picks the axis with the largest
    error until every axis is within 0.15 u.
    """
    import torch
    from torch import nn

    s = ObservationLayout(n_agents).slices
    pos, cargo, small_box, dest = (
        s["ins_pos"].start,
        s["ins_cargo"].start,
        s["box_pos"].start + 3,
        s["dest"].start,
    )
    directions = torch.tensor(
        [[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=torch.float32
    )

    class Ferry(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.register_buffer("directions", directions)

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            p = obs[:, pos : pos + 3]
            holding = obs[:, cargo + 1 : cargo + 2] > 0.5
            box = obs[:, small_box : small_box + 3]
            pad = obs[:, dest : dest + 3] + torch.tensor([0.0, 0.0, 0.9])
            target = torch.where(holding, pad, box)
            no_target = (~holding) & (box.abs().sum(dim=1, keepdim=True) == 0)
            target = torch.where(no_target, p, target)
            err = target - p
            far = err[:, :2].norm(dim=1, keepdim=True) > 0.4
            off_cruise = (cruise_z_u - p[:, 2:3]).abs() > 0.3
            ez = torch.where(far, cruise_z_u - p[:, 2:3], err[:, 2:3])
            exy = torch.where(far & off_cruise, torch.zeros_like(err[:, :2]), err[:, :2])
            logits = torch.cat([exy, ez], dim=1) @ self.directions.T
            return logits + torch.tensor([0.15, 0, 0, 0, 0, 0, 0])

    peers = s["peers"].start

    class Parked(nn.Module):
        """Climb straight up to 6 + 0.8 r u, r = how many of the other parked agents are lower now
        (peer slot 0 is always agent 0, the ferry): the climbers keep their order, none has to pass another."""

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            z = obs[:, pos + 2 : pos + 3]
            others = [obs[:, peers + 7 * k + 2 : peers + 7 * k + 3] for k in range(1, n_agents - 1)]
            rank = sum(((o < z).float() for o in others), torch.zeros_like(z))
            up = 6.0 + 0.8 * rank - z
            stay = torch.full_like(up, 0.15)
            rest = torch.full((obs.shape[0], 4), -10.0)
            return torch.cat([stay, rest, up, -up], dim=1)

    class Fleet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.agents = nn.ModuleList([Ferry(), *(Parked() for _ in range(1, n_agents))])

        def agent(self, i: int) -> nn.Module:
            return self.agents[i]

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            return torch.stack([a(obs[:, i]) for i, a in enumerate(self.agents)], dim=1)

    return Fleet().eval()


def export_greedy(out: Path, world: WorldConfig = EASY_WORLD, cruise_z_u: float = CRUISE_Z_U) -> Path:
    """Export :func:`greedy_actor` for ``world`` as a bundle at ``out``."""
    pytest.importorskip("torch", reason="exporting a bundle needs torch (uavlds[export], Python 3.11)")
    from policy_export.export import export_bundle

    layout = ObservationLayout(world.n_uavs)
    meta = {
        "algo": "scripted-ferry",
        "seed": 0,
        "steps": 0,
        "world": config_to_dict(world),
        "code_revision": "test",
        "layout_hash": layout.hash,
    }
    obs = np.random.default_rng(0).uniform(-3, 3, size=(300, layout.size)).astype(np.float32)
    export_bundle(greedy_actor(world.n_uavs, cruise_z_u), meta, out, parity_obs={"random": obs})
    return out


def write_world(path: Path, world: WorldConfig = EASY_WORLD) -> Path:
    save_config(world, path)
    return path
