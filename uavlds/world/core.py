"""The batched world, :class:`World`: the API over the kernels of :mod:`uavlds.world.physics`
(episode draw, kinematics, contacts) and :mod:`uavlds.world.rules` (cargo rules, rewards),
the arrays of :mod:`uavlds.world.state`, and the sensors of :mod:`uavlds.observation`."""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np

from uavlds._jit import compiled
from uavlds.config import WorldConfig
from uavlds.geometry import RAY_DIRECTIONS_F64, _ray_rows
from uavlds.layout import ACTION_DIRECTIONS, N_ACTIONS, N_RAYS
from uavlds.observation import _observation_rows
from uavlds.wire import Payload, WorldSnapshot
from uavlds.world.physics import _contact_kernel, _kinematics_kernel, _layout_kernel
from uavlds.world.rules import _rules_kernel, _start_kernel
from uavlds.world.state import EVENTS, REWARD_TERMS, Params, StepResult, WorldState

log = logging.getLogger(__name__)

_ray_kernel = compiled(_ray_rows)
_obs_kernel = compiled(_observation_rows)


class World:
    """E independent UAV-LDS worlds.

    Args:
        config: the world's numbers.
        n_envs: E, the number of worlds.
        seed: seeds every world's stream through ``numpy.random.SeedSequence(seed)``;
            None draws fresh entropy. :meth:`reset` takes a new seed too.
    """

    def __init__(self, config: WorldConfig | None = None, n_envs: int = 1, seed: int | None = None) -> None:
        self.config = config or WorldConfig()
        if not isinstance(n_envs, int) or n_envs < 1:
            raise ValueError(f"n_envs: must be a positive integer, got {n_envs!r}")
        self.n_envs = n_envs
        self.n_agents = self.config.n_uavs
        self.params = Params.from_config(self.config)
        self._p = self.params.record()
        self.state = WorldState(self.config, n_envs)
        self._all = np.arange(n_envs, dtype=np.int64)
        self._prev_pos = np.zeros_like(self.state.pos)
        self._hit = np.zeros((n_envs, self.n_agents), np.int64)
        self._directions = ACTION_DIRECTIONS.astype(np.float64)
        self._rays = np.ones((n_envs, self.n_agents, N_RAYS), np.float64)
        self._peer_present = np.ones((n_envs, self.n_agents), np.bool_)
        self.seed(seed)
        self.reset()

    def __getstate__(self) -> dict:
        """Pickled (checkpoints hold their worlds) without the kernel parameters, which
        :meth:`__setstate__` derives from the config again: a checkpoint written before a
        parameter was added loads into this version with that parameter's default."""
        state = self.__dict__.copy()
        del state["params"], state["_p"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        if "rules" not in self.config.__dict__:  # pickled before the variants: uavlds-v1's rules
            object.__setattr__(self.config, "rules", "uavlds-v1")
        fresh = WorldState(self.config, self.n_envs)
        for name, array in fresh.__dict__.items():
            self.state.__dict__.setdefault(name, array)
        self.params = Params.from_config(self.config)
        self._p = self.params.record()

    # -- lifecycle ------------------------------------------------------------------------------

    def seed(self, seed: int | None) -> None:
        """Reseed every world's stream (takes effect at the next reset)."""
        words = np.random.SeedSequence(seed).generate_state(self.n_envs, dtype=np.uint64)
        self.state.rng[:] = words

    def reset(self, mask: np.ndarray | None = None, seed: int | None = None) -> None:
        """Start a new episode in every world, or in those where ``mask`` (E,) bool is set."""
        if seed is not None:
            self.seed(seed)
        rows = self._all if mask is None else np.flatnonzero(mask).astype(np.int64)
        self.reset_rows(rows)

    def reset_rows(self, rows: np.ndarray, seeds: np.ndarray | None = None) -> None:
        """Start a new episode in the worlds ``rows`` (int64 indices).

        With ``seeds`` (one int per row), each of those worlds first gets a fresh stream from
        ``SeedSequence(seed)``: the episode then depends on its seed alone, not on the batch.
        """
        s = self.state
        if seeds is not None:
            for row, seed in zip(rows, seeds, strict=True):
                s.rng[row] = np.random.SeedSequence(int(seed)).generate_state(1, dtype=np.uint64)[0]
        _layout_kernel(
            rows,
            s.rng,
            self._p,
            s.buildings,
            s.hubs,
            s.small_dest,
            s.big_dest,
            s.pos,
            s.vel,
            s.cargo,
            s.held,
            s.partner,
            s.dest,
            s.spawn,
        )
        _start_kernel(
            rows,
            self._p,
            s.steps,
            s.hubs,
            s.small_status,
            s.big_status,
            s.small_wait,
            s.big_wait,
            s.small_next,
            s.big_next,
            s.big_first,
            s.small_box,
            s.big_box,
            s.small_present,
            s.big_present,
            s.delivered,
            s.shipped_at,
            s.contact,
            s.travel_dist,
        )

    # -- the two halves of a step ---------------------------------------------------------------

    def step(self, actions: np.ndarray) -> StepResult:
        """Kinematics then rules for every world; ``actions`` (E, N) int in [0, 7)."""
        actions = np.asarray(actions)
        if actions.shape != (self.n_envs, self.n_agents):
            raise ValueError(f"actions: expected shape {(self.n_envs, self.n_agents)}, got {actions.shape}")
        if actions.dtype != np.int64:
            actions = actions.astype(np.int64)
        if actions.size and (actions.min() < 0 or actions.max() >= N_ACTIONS):
            raise ValueError(
                f"actions: must be integers in [0, {N_ACTIONS}), got {actions.min()}..{actions.max()}"
            )
        s = self.state
        _kinematics_kernel(
            self._all,
            actions,
            self._directions,
            self._p,
            s.buildings,
            s.pos,
            s.vel,
            s.cargo,
            self._prev_pos,
            self._hit,
        )
        return self._rules()

    def step_positions(self, new_pos: np.ndarray, new_vel: np.ndarray | None = None) -> StepResult:
        """Rules alone on positions from elsewhere (a flight simulator); new_pos (E, N, 3) or (N, 3).

        A collision is a contact at ``new_pos`` that was not there before (the move is not
        undone: the vehicles are where they are). ``new_vel`` only feeds the observation.
        """
        new_pos = np.asarray(new_pos, dtype=np.float64).reshape(self.state.pos.shape)
        s = self.state
        self._prev_pos[...] = s.pos
        _contact_kernel(self._all, self._p, s.buildings, self._prev_pos, new_pos, self._hit)
        s.pos[...] = new_pos
        if new_vel is not None:
            s.vel[...] = np.asarray(new_vel, dtype=np.float64).reshape(s.vel.shape)
        return self._rules()

    def _rules(self) -> StepResult:
        e, n = self.n_envs, self.n_agents
        res = StepResult(
            rewards=np.empty((e, n), np.float32),
            terms=np.empty((e, n, len(REWARD_TERMS)), np.float32),
            events=np.empty((e, len(EVENTS)), np.int64),
            terminated=np.empty(e, np.bool_),
            truncated=np.empty(e, np.bool_),
            shipped_at=np.empty(e, np.int64),
        )
        _rules_kernel(
            self._all,
            self._p,
            self._prev_pos,
            self._hit,
            res.terms,
            res.events,
            res.rewards,
            res.terminated,
            res.truncated,
            *self.state.world_arrays(),
        )
        res.shipped_at[:] = self.state.shipped_at
        return res

    # -- sensing --------------------------------------------------------------------------------

    def observe(self, rows: np.ndarray | None = None, out: np.ndarray | None = None) -> np.ndarray:
        """Observations (E, N, D) float32 (rays, then :func:`uavlds.observation.build_observation`'s kernel).

        With ``rows``, only those worlds' rows of ``out`` are written.
        """
        s = self.state
        rows = self._all if rows is None else rows
        if out is None:
            alloc = np.empty if rows is self._all else np.zeros
            out = alloc((self.n_envs, self.n_agents, self.obs_size), np.float32)
        _ray_kernel(rows, s.pos, s.buildings, RAY_DIRECTIONS_F64, self.config.ray_length_u, self._rays)
        _obs_kernel(
            rows,
            s.pos,
            s.vel,
            s.cargo,
            self._rays,
            s.hubs,
            s.big_box,
            s.big_present,
            s.small_box,
            s.small_present,
            s.dest,
            self._peer_present,
            self.config.box_visible_range_u,
            out,
        )
        return out

    @property
    def obs_size(self) -> int:
        return 36 + 7 * (self.n_agents - 1) + 20

    # -- accessors for the world server ---------------------------------------------------------

    @property
    def buildings(self) -> np.ndarray:
        """(E, M, 6) boxes (x_min, y_min, z_min, x_max, y_max, z_max)."""
        return self.state.buildings

    @property
    def hubs(self) -> np.ndarray:
        """(E, 2, 3) big hub, small hub."""
        return self.state.hubs

    def waiting_boxes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(big_box (E, 3), big_present (E,), small_box (E, 3), small_present (E,))."""
        s = self.state
        return s.big_box, s.big_present, s.small_box, s.small_present

    def payloads(self) -> tuple[np.ndarray, np.ndarray]:
        """(cargo (E, N) codes, dest (E, N, 3) pad of the held box, zeros when free)."""
        return self.state.cargo, self.state.dest

    def pads(self) -> tuple[np.ndarray, np.ndarray]:
        """Pads of every box of the episode: (small (E, S, 3), big (E, B, 3))."""
        return self.state.small_dest, self.state.big_dest

    @property
    def spawn(self) -> np.ndarray:
        """(E, N, 3) spawn positions of this episode."""
        return self.state.spawn

    def snapshot(
        self,
        env: int = 0,
        time_s: float = 0.0,
        episode: int = 0,
        phase: str = "running",
        vehicle_ids: Sequence[int] | None = None,
    ) -> WorldSnapshot:
        """World ``env`` as the world server publishes it (:class:`uavlds.wire.WorldSnapshot`).

        ``vehicle_ids[i]`` is the vehicle id of UAV i (default: i).
        """
        s = self.state
        ids = list(range(self.n_agents)) if vehicle_ids is None else list(vehicle_ids)

        def vec(a: np.ndarray) -> tuple[float, float, float]:
            return (float(a[0]), float(a[1]), float(a[2]))

        return WorldSnapshot(
            time_s=float(time_s),
            episode=int(episode),
            step=int(s.steps[env]),
            hubs=(vec(s.hubs[env, 0]), vec(s.hubs[env, 1])),
            big_box=vec(s.big_box[env]) if s.big_present[env] else None,
            small_box=vec(s.small_box[env]) if s.small_present[env] else None,
            buildings=tuple(tuple(float(v) for v in b) for b in s.buildings[env]),
            payloads={
                vid: Payload(int(s.cargo[env, i]), vec(s.dest[env, i]) if s.cargo[env, i] else None)
                for i, vid in enumerate(ids)
            },
            phase=phase,
            spawn={vid: vec(s.spawn[env, i]) for i, vid in enumerate(ids)},
        )

    @property
    def delivered(self) -> np.ndarray:
        """(E, 2) small and big boxes delivered this episode."""
        return self.state.delivered


__all__ = ["World"]
