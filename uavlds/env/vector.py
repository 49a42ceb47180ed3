"""The batched env for learners: ``(n_envs, n_agents, ...)`` arrays and per-env auto-reset.

Thin over :class:`uavlds.world.World`: a step is the world's kinematics and rules, then
the observation of every world; worlds that finished (every box delivered, or the step
limit) start their next episode at once.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from uavlds.config import WorldConfig
from uavlds.layout import N_ACTIONS, ObservationLayout
from uavlds.world import World


class VectorEnv:
    """``n_envs`` UAV-LDS worlds stepped together.

    Args:
        n_envs: E, the number of worlds.
        config: the world (defaults of docs/environment.md).
        seed: seeds every world's stream; the same seed gives the same trajectories bit for bit.

    Attributes: ``n_envs``, ``n_agents`` (N), ``obs_size`` (D), ``n_actions`` (7), ``layout``
    (:class:`~uavlds.layout.ObservationLayout`), ``config``, ``world``.
    """

    def __init__(self, n_envs: int, config: WorldConfig | None = None, seed: int | None = 0) -> None:
        self.world = World(config, n_envs, seed)
        self.config = self.world.config
        self.n_envs = n_envs
        self.n_agents = self.world.n_agents
        self.layout = ObservationLayout(self.n_agents)
        self.obs_size = self.layout.size
        self.n_actions = N_ACTIONS
        self._obs = self.world.observe()

    def reset(self, seed: int | None = None) -> np.ndarray:
        """New episodes in every world (reseeded when ``seed`` is given); returns obs (E, N, D) float32."""
        self.world.reset(seed=seed)
        self._obs = self.world.observe()
        return self._obs

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Advance every world by one step.

        Args:
            actions: (E, N) int action indices (see :data:`uavlds.layout.ACTIONS`).

        Returns:
            obs (E, N, D) float32 (for finished worlds: the first observation of the next
            episode), rewards (E, N) float32, terminated (E,) bool (every box delivered),
            truncated (E,) bool (step limit), and info with:

            * ``final_obs`` (E, N, D): the observation the step reached, before any reset
              (equal to ``obs`` in the worlds that did not finish);
            * ``reward_terms``: name -> (E, N) float32, the terms that sum to the reward;
            * ``events``: name -> (E,) int64 counts of this step (deliveries, collisions, ...);
            * ``episode_steps`` (E,) int64: steps into the episode the step reached;
            * ``shipped_at`` (E,) int64: the step at which the episode's last box was
              delivered, -1 while one is left (``rules: reference`` episodes run on after it).

        Arrays are new each step (keep them without copying).
        """
        res = self.world.step(actions)
        episode_steps = self.world.state.steps.copy()
        final_obs = self.world.observe()
        obs = final_obs
        done = res.terminated | res.truncated
        if done.any():
            rows = np.flatnonzero(done).astype(np.int64)
            obs = final_obs.copy()
            self.world.reset_rows(rows)
            self.world.observe(rows, out=obs)
        self._obs = obs
        info = {
            "final_obs": final_obs,
            "reward_terms": res.term_dict(),
            "events": res.event_dict(),
            "episode_steps": episode_steps,
            "shipped_at": res.shipped_at,
        }
        return obs, res.rewards, res.terminated, res.truncated, info

    def state(self) -> np.ndarray:
        """(E, N * D) float32 global state for centralised critics: every agent's observation."""
        return self._obs.reshape(self.n_envs, -1).copy()
