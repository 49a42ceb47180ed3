"""UAV-LDS logistics: cooperative delivery of small and big boxes by a fleet of UAVs.

A PettingZoo ``ParallelEnv`` over one :class:`uavlds.world.World` (the same kinematics,
rules and observation as the batched :class:`uavlds.env.VectorEnv`; no second copy).

=================  =====================================================
Import             ``from uavlds.env import parallel_env`` (``env`` for the AEC API)
Name               ``uavlds_logistics_v0``
Agents             ``uav_0`` ... ``uav_{N-1}`` (N = ``config.n_uavs``, 5 by default)
Action space       ``Discrete(7)``
Observation space  ``Box(-inf, inf, (D,), float32)``, D = 84 for 5 UAVs
State space        ``Box(-inf, inf, (N * D,), float32)`` (every agent's observation)
Parallel API       yes (``parallel_env()``; ``env()`` is the same under the AEC API)
=================  =====================================================

Observations
    In the order of :class:`uavlds.layout.ObservationLayout` (docs/environment.md): ray-cast 27
    (9 rays: hit fraction, one-hot nothing/building), INS 9 (position, velocity, cargo
    one-hot), RADAR: peers 7 each (position, distance, cargo), hubs 6 + 2, waiting boxes
    6 + 2 (zeros beyond 15 u), destination 4 (zeros when not holding). World units, ENU.

Actions
    0 stay, 1 +x, 2 -x, 3 +y, 4 -y, 5 up, 6 down: a commanded velocity of
    ``speed_u_per_s`` followed with a first-order lag.

Rewards (defaults, ``rules: reference``; every term comes back separately in
``infos[agent]["reward_terms"]``; docs/environment.md gives ``rules: uavlds-v1``)
    travel ``0.5 (d_prev - d_curr)`` towards the held box's pad or else the nearest hub,
    measured at each decision (a step pays the previous move); small pickup +20, small
    delivery +20; big box first attach +10, second attach +10 to the first and +20 to the
    second, delivery +30 each; pair separation over 5 u -15 each (the box goes back to its
    hub); lone holder farther than 5 u from its box -8; collision with a building or a peer
    -10 to each UAV in the contact, once when it begins; the ground, walls and ceiling block
    a move and cost nothing.

Episode end
    Truncated at ``episode_steps`` (1000) for every agent (``uavlds-v1`` also terminates
    once every box is delivered). Agents leave ``agents`` together.

AEC API
    ``env()``: PettingZoo's ``parallel_to_aec`` over ``parallel_env()``. Agents act in turn
    (``agent_selection``: ``uav_0`` ... ``uav_{N-1}``); the world steps once, with every
    agent's move, when the last one has acted, so ``env()`` and ``parallel_env()`` fly the
    same episode from the same seed and moves. Rewards and observations change only then.

Arguments
    ``parallel_env(config=None, render_mode=None)`` and ``env(...)``: ``config`` a
    :class:`uavlds.config.WorldConfig` (or a path to its YAML); ``render_mode`` None or
    ``"rgb_array"`` (top and side view, :mod:`uavlds.render`).

Infos
    ``reward_terms`` (name -> float), ``events`` (name -> int, this step), ``cargo``.

Version history
    v0: first release.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import AECEnv, ParallelEnv

from uavlds.config import WorldConfig, load_config
from uavlds.layout import N_ACTIONS, ObservationLayout
from uavlds.world import EVENTS, REWARD_TERMS, World


class UAVLDSLogisticsEnv(ParallelEnv):
    """The UAV-LDS logistics env (see the module docstring)."""

    metadata = {"name": "uavlds_logistics_v0", "render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(
        self, config: WorldConfig | str | Path | None = None, render_mode: str | None = None
    ) -> None:
        if isinstance(config, (str, Path)):
            config = load_config(config)
        self.config = config or WorldConfig()
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.possible_agents = [f"uav_{i}" for i in range(self.config.n_uavs)]
        self.agents: list[str] = []
        self.layout = ObservationLayout(self.config.n_uavs)
        self.world = World(self.config, n_envs=1, seed=None)
        self._obs = self.world.observe()
        self._track: list[np.ndarray] = []

    @cache  # noqa: B019 - PettingZoo requires the same space object on every call
    def observation_space(self, agent: str) -> spaces.Box:
        return spaces.Box(-np.inf, np.inf, (self.layout.size,), np.float32)

    @cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Discrete:
        return spaces.Discrete(N_ACTIONS)

    @property
    def state_space(self) -> spaces.Box:
        return spaces.Box(-np.inf, np.inf, (self.layout.size * self.config.n_uavs,), np.float32)

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        self.agents = list(self.possible_agents)
        self.world.reset(seed=seed)
        self._obs = self.world.observe()
        self._track = [self.world.state.pos[0].copy()]
        obs = {a: self._obs[0, i] for i, a in enumerate(self.agents)}
        return obs, {a: {} for a in self.agents}

    def step(self, actions: dict[str, int]) -> tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            raise RuntimeError("step() after the episode ended: call reset()")
        a = np.array([[actions.get(agent, 0) for agent in self.possible_agents]], dtype=np.int64)
        res = self.world.step(a)
        self._obs = self.world.observe()
        self._track.append(self.world.state.pos[0].copy())
        term, trunc = bool(res.terminated[0]), bool(res.truncated[0])
        events = {name: int(res.events[0, k]) for k, name in enumerate(EVENTS)}
        agents = self.agents
        obs = {ag: self._obs[0, i] for i, ag in enumerate(agents)}
        rewards = {ag: float(res.rewards[0, i]) for i, ag in enumerate(agents)}
        infos: dict[str, Any] = {
            ag: {
                "reward_terms": {name: float(res.terms[0, i, k]) for k, name in enumerate(REWARD_TERMS)},
                "events": events,
                "cargo": int(self.world.state.cargo[0, i]),
            }
            for i, ag in enumerate(agents)
        }
        terminations = {ag: term for ag in agents}
        truncations = {ag: trunc for ag in agents}
        if term or trunc:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """(N * D,) float32: every agent's observation, in agent order."""
        return self._obs[0].reshape(-1).copy()

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        from uavlds.render import draw_world_rgb

        return draw_world_rgb(self.world, np.stack(self._track))

    def close(self) -> None:
        pass


def parallel_env(
    config: WorldConfig | str | Path | None = None, render_mode: str | None = None
) -> UAVLDSLogisticsEnv:
    """The UAV-LDS logistics ParallelEnv (see the module docstring)."""
    return UAVLDSLogisticsEnv(config, render_mode)


def env(config: WorldConfig | str | Path | None = None, render_mode: str | None = None) -> AECEnv:
    """The same env under PettingZoo's AEC API (see the module docstring)."""
    from pettingzoo.utils import parallel_to_aec

    return parallel_to_aec(parallel_env(config, render_mode))
