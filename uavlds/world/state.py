"""The world's data, without numba: reward and event names, contact and box codes, the kernels'
parameters (:class:`Params`), the arrays of a batch of worlds (:class:`WorldState`) and what a
step returns (:class:`StepResult`)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from uavlds.config import WorldConfig

REWARD_TERMS = (
    "travel",
    "small_pickup",
    "small_deliver",
    "big_attach",
    "big_deliver",
    "pair_drop",
    "single_release",
    "collision",
)
"""Names of the reward terms, in the order of ``StepResult.terms[..., k]``; they sum to the reward."""
(
    T_TRAVEL,
    T_SMALL_PICKUP,
    T_SMALL_DELIVER,
    T_BIG_ATTACH,
    T_BIG_DELIVER,
    T_PAIR_DROP,
    T_SINGLE_RELEASE,
    T_COLLISION,
) = range(8)

EVENTS = (
    "small_pickup",
    "small_delivered",
    "big_first_attach",
    "big_lift",
    "big_delivered",
    "pair_drop",
    "single_release",
    "building_collision",
    "boundary_collision",
    "uav_collision",
)
"""Names of the per-step event counts, in the order of ``StepResult.events[..., k]``.

Collisions count UAVs (two UAVs flying into each other are two UAV collisions); a boundary
collision is one with the ground, a wall or the ceiling."""
(
    E_SMALL_PICKUP,
    E_SMALL_DELIVERED,
    E_BIG_FIRST_ATTACH,
    E_BIG_LIFT,
    E_BIG_DELIVERED,
    E_PAIR_DROP,
    E_SINGLE_RELEASE,
    E_BUILDING_COLLISION,
    E_BOUNDARY_COLLISION,
    E_UAV_COLLISION,
) = range(10)

HIT_NONE, HIT_BUILDING, HIT_BOUNDARY, HIT_UAV = 0, 1, 2, 3
"""Contact codes of a UAV's move."""

BOX_SUPPLY, BOX_WAITING, BOX_HELD, BOX_DELIVERED = 0, 1, 2, 3
"""Status of each box of an episode."""


class Params(NamedTuple):
    """The config's numbers as the kernels take them (float64 / int)."""

    map_size: int
    half_extent: float
    ceiling: float
    height_min: float
    height_max: float
    box_height: float
    episode_steps: int
    dt: float
    speed: float
    lag_alpha: float
    radius: float
    attach_radius: float
    tether: float
    min_hold_alt: float
    deliver_radius: float
    deliver_height: float
    pair_max_sep: float
    single_release_dist: float
    spawn_xy: float
    spawn_z_min: float
    spawn_z_max: float
    r_small_pickup: float
    r_small_deliver: float
    r_big_first: float
    r_big_second_first: float
    r_big_second_second: float
    r_big_deliver: float
    r_pair_drop: float
    r_single_release: float
    r_travel_scale: float
    r_collision: float
    r_travel_to_box: int = 0
    """1: a free UAV's travel target is the nearer waiting box (``travel_target: box``).
    Fields added later go last, with a default, so worlds pickled before still load."""
    reference: int = 0
    """1: ``rules: reference``, 0: ``rules: uavlds-v1`` (the switches of docs/environment.md)."""
    small_half: float = 0.25
    big_half: float = 0.5
    small_pad_half: float = 0.35
    big_pad_half: float = 0.7
    hang_drop: float = 1.2
    hang_min: float = 0.3
    pad_reach: float = 0.1

    def record(self) -> np.ndarray:
        """The same numbers as a 1-element structured array: what the kernels take (numba
        dispatches an array in well under a microsecond, a 31-field tuple in several)."""
        dtype = np.dtype(
            [(name, np.int64 if isinstance(v, int) else np.float64) for name, v in self._asdict().items()]
        )
        return np.array([tuple(self)], dtype=dtype)

    @classmethod
    def from_config(cls, c: WorldConfig) -> Params:
        r = c.rewards
        return cls(
            c.map_size,
            c.half_extent_u,
            c.ceiling_u,
            c.building_height_min_u,
            c.building_height_max_u,
            c.box_spawn_height_u,
            c.episode_steps,
            c.dt_s,
            c.speed_u_per_s,
            1.0 - math.exp(-c.dt_s / c.lag_tau_s),
            c.uav_radius_u,
            c.attach_radius_u,
            c.tether_u,
            c.min_hold_alt_u,
            c.deliver_radius_u,
            c.deliver_height_u,
            c.pair_max_sep_u,
            c.single_release_dist_u,
            c.spawn_xy_u,
            c.spawn_z_min_u,
            c.spawn_z_max_u,
            r.small_pickup,
            r.small_deliver,
            r.big_first_attach,
            r.big_second_attach_first,
            r.big_second_attach_second,
            r.big_deliver,
            r.pair_drop,
            r.single_release,
            r.travel_scale,
            r.collision,
            int(r.travel_target == "box"),
            int(c.rules == "reference"),
            c.small_box_size_u / 2,
            c.big_box_size_u / 2,
            c.small_pad_size_u / 2,
            c.big_pad_size_u / 2,
            c.hang_drop_u,
            c.hang_min_u,
            c.pad_reach_u,
        )


class WorldState:
    """Arrays of a batch of worlds; E worlds, N UAVs, M buildings, S small and B big boxes.

    Per world: ``rng`` (E,) uint64 stream state; ``steps`` (E,) steps into the episode;
    ``buildings`` (E, M, 6); ``hubs`` (E, 2, 3) big hub then small hub (ground level);
    ``small_dest`` (E, S, 3) and ``big_dest`` (E, B, 3) pad of every box; ``small_status``,
    ``big_status`` (E, S|B) one of ``BOX_*``; ``small_wait``, ``big_wait`` (E,) index of the
    waiting box or -1; ``small_next``, ``big_next`` (E,) boxes taken from the supply so far;
    ``big_first`` (E,) UAV attached alone to the waiting big box or -1; ``small_box``,
    ``big_box`` (E, 3) waiting box positions and ``small_present``, ``big_present`` (E,);
    ``delivered`` (E, 2) small and big boxes delivered this episode; ``shipped_at`` (E,) the
    step at which the episode's last box was delivered, -1 before.

    Per UAV: ``pos``, ``vel`` (E, N, 3); ``cargo`` (E, N) ``CARGO_*`` (big from the first
    attach on); ``held`` (E, N) index of the held box or -1; ``partner`` (E, N) the other UAV
    of a lifted big box or -1; ``dest`` (E, N, 3) pad of the held box; ``spawn`` (E, N, 3);
    ``contact`` (E, N) the contact code of the UAV's last step (``reference``: a collision is
    paid when a contact begins); ``travel_dist`` (E, N) distance to the travel target at the
    last decision (``reference``: the travel reward pays the previous move; 0 before the first).
    """

    def __init__(self, cfg: WorldConfig, n_envs: int) -> None:
        e, n, m, s, b = n_envs, cfg.n_uavs, cfg.n_buildings, cfg.max_small, cfg.max_big
        f64, i64 = np.float64, np.int64
        self.rng = np.zeros(e, np.uint64)
        self.steps = np.zeros(e, i64)
        self.buildings = np.zeros((e, m, 6), f64)
        self.hubs = np.zeros((e, 2, 3), f64)
        self.small_dest = np.zeros((e, s, 3), f64)
        self.big_dest = np.zeros((e, b, 3), f64)
        self.small_status = np.zeros((e, s), np.int8)
        self.big_status = np.zeros((e, b), np.int8)
        self.small_wait = np.full(e, -1, i64)
        self.big_wait = np.full(e, -1, i64)
        self.small_next = np.zeros(e, i64)
        self.big_next = np.zeros(e, i64)
        self.big_first = np.full(e, -1, i64)
        self.small_box = np.zeros((e, 3), f64)
        self.big_box = np.zeros((e, 3), f64)
        self.small_present = np.zeros(e, np.bool_)
        self.big_present = np.zeros(e, np.bool_)
        self.delivered = np.zeros((e, 2), i64)
        self.shipped_at = np.full(e, -1, i64)
        self.pos = np.zeros((e, n, 3), f64)
        self.vel = np.zeros((e, n, 3), f64)
        self.cargo = np.zeros((e, n), i64)
        self.held = np.full((e, n), -1, i64)
        self.partner = np.full((e, n), -1, i64)
        self.dest = np.zeros((e, n, 3), f64)
        self.spawn = np.zeros((e, n, 3), f64)
        self.contact = np.zeros((e, n), i64)
        self.travel_dist = np.zeros((e, n), f64)

    def world_arrays(self) -> tuple[np.ndarray, ...]:
        """The arrays the rule kernels take, in their argument order."""
        return (
            self.steps,
            self.buildings,
            self.hubs,
            self.small_dest,
            self.big_dest,
            self.small_status,
            self.big_status,
            self.small_wait,
            self.big_wait,
            self.small_next,
            self.big_next,
            self.big_first,
            self.small_box,
            self.big_box,
            self.small_present,
            self.big_present,
            self.delivered,
            self.shipped_at,
            self.pos,
            self.vel,
            self.cargo,
            self.held,
            self.partner,
            self.dest,
            self.contact,
            self.travel_dist,
        )


@dataclass
class StepResult:
    """What one step of E worlds produced.

    ``rewards`` (E, N) float32, the sum of ``terms`` (E, N, len(REWARD_TERMS)) float32;
    ``events`` (E, len(EVENTS)) int64 counts; ``terminated`` (E,) every box delivered
    (``uavlds-v1``; never under ``reference``); ``truncated`` (E,) step limit reached without
    that; ``shipped_at`` (E,) int64 the step at which the episode's last box was delivered,
    -1 while one is left.
    """

    rewards: np.ndarray
    terms: np.ndarray
    events: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    shipped_at: np.ndarray

    def term_dict(self) -> dict[str, np.ndarray]:
        """Reward term name -> (E, N) float32 view."""
        return {name: self.terms[..., k] for k, name in enumerate(REWARD_TERMS)}

    def event_dict(self) -> dict[str, np.ndarray]:
        """Event name -> (E,) int64 view."""
        return {name: self.events[..., k] for k, name in enumerate(EVENTS)}
