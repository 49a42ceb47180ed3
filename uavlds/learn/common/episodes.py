"""Per-episode bookkeeping of the training worlds (evaluation is :mod:`uavlds.evaluation`).

:class:`EpisodeTracker` sums each world's rewards and event counts and hands back one row
per finished episode (Score = N_small + 1.5 N_big, paper eq. 5).
"""

from __future__ import annotations

import numpy as np

EPISODE_FIELDS = (
    "return_sum",
    "return_per_agent",
    "small_delivered",
    "big_delivered",
    "score",
    "building_collisions",
    "uav_collisions",
    "boundary_collisions",
    "steps",
    "completed",
)
"""Columns of an episode row: returns (summed over agents / mean per agent), deliveries,
Score, collisions by kind, episode length, whether every box was delivered (0/1)."""


class EpisodeTracker:
    """Running sums of E worlds' current episodes."""

    def __init__(self, n_envs: int, n_agents: int) -> None:
        self.ret = np.zeros((n_envs, n_agents), np.float64)
        self.events = np.zeros((n_envs, 5), np.int64)  # small, big, building, uav, boundary

    def step(
        self, rew: np.ndarray, info: dict, term: np.ndarray, trunc: np.ndarray
    ) -> list[dict[str, float]]:
        """Add one step; returns a row (see :data:`EPISODE_FIELDS`, plus ``world``, the world's
        index) per world that finished."""
        ev = info["events"]
        self.ret += rew
        self.events += np.stack(
            [
                ev["small_delivered"],
                ev["big_delivered"],
                ev["building_collision"],
                ev["uav_collision"],
                ev["boundary_collision"],
            ],
            axis=1,
        )
        done = term | trunc
        rows = []
        for e in np.flatnonzero(done):
            small, big, building, uav, boundary = (int(x) for x in self.events[e])
            rows.append(
                {
                    "return_sum": float(self.ret[e].sum()),
                    "return_per_agent": float(self.ret[e].mean()),
                    "small_delivered": small,
                    "big_delivered": big,
                    "score": small + 1.5 * big,
                    "building_collisions": building,
                    "uav_collisions": uav,
                    "boundary_collisions": boundary,
                    "steps": int(info["episode_steps"][e]),
                    "completed": int(
                        info["shipped_at"][e] >= 0
                    ),  # every box delivered (reference rules never terminate)
                    "world": int(e),
                }
            )
            self.ret[e] = 0.0
            self.events[e] = 0
        return rows

    def state(self) -> dict:
        return {"ret": self.ret.copy(), "events": self.events.copy()}

    def load_state(self, state: dict) -> None:
        self.ret[:], self.events[:] = state["ret"], state["events"]
