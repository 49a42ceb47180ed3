"""Per-episode bookkeeping over a VectorEnv, and deterministic evaluation episodes.

:class:`EpisodeTracker` sums each world's rewards and event counts and hands back one row
per finished episode; :func:`evaluate` plays fixed-seed episodes with a greedy policy and
averages those rows (Score = N_small + 1.5 N_big, paper eq. 5).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from uavlds.config import WorldConfig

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
        """Add one step; returns a row (see :data:`EPISODE_FIELDS`) per world that finished."""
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
                    "completed": int(term[e]),
                }
            )
            self.ret[e] = 0.0
            self.events[e] = 0
        return rows

    def state(self) -> dict:
        return {"ret": self.ret.copy(), "events": self.events.copy()}

    def load_state(self, state: dict) -> None:
        self.ret[:], self.events[:] = state["ret"], state["events"]


def evaluate(
    act: Callable[[np.ndarray], np.ndarray], world: WorldConfig, episodes: int, seed: int
) -> dict[str, float]:
    """Mean episode row of ``episodes`` greedy episodes, one per world of a VectorEnv seeded
    with ``seed`` (the same worlds every call). ``act``: (E, N, D) -> (E, N) int64."""
    from uavlds.env import VectorEnv

    env = VectorEnv(episodes, world, seed=seed)
    tracker = EpisodeTracker(episodes, env.n_agents)
    obs = env.reset()
    finished: dict[int, dict[str, float]] = {}
    for _ in range(world.episode_steps):
        obs, rew, term, trunc, info = env.step(act(obs))
        done = term | trunc
        rows = iter(tracker.step(rew, info, term, trunc))
        for e in np.flatnonzero(done):
            row = next(rows)
            finished.setdefault(int(e), row)
        if len(finished) == episodes:
            break
    return {k: float(np.mean([r[k] for r in finished.values()])) for k in EPISODE_FIELDS}
