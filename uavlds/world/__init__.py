"""The UAV-LDS world, batched over many independent worlds (docs/environment.md).

State lives in flat numpy arrays shaped ``(n_envs, ...)`` (:class:`WorldState`); numba kernels
loop over the worlds, so a step costs the same per world at 1 and at 16,384 worlds, with no
Python loop over worlds or agents. A step has two halves that can run apart:

* **kinematics** (:meth:`World.step`, :mod:`uavlds.world.physics`): commanded velocity
  ``speed * direction``, first-order lag, integration over ``dt``; a move into a building, a
  peer, the ground, a wall or the ceiling does not happen (and is a contact); a holding UAV
  stays above ``min_hold_alt_u``;
* **rules** (:meth:`World.step_positions` runs them alone, on positions from elsewhere, e.g.
  a flight simulator; :mod:`uavlds.world.rules`): travel reward, collisions, delivery, pair
  drop, single release, attach and lift, new boxes, episode end.

Every random draw of an episode (buildings, hubs, destination pads of every box, spawn
positions) is made at reset from the world's own splitmix64 stream, seeded from
``numpy.random.SeedSequence(seed)``; a step draws nothing. Same seed, same trajectory, bit
for bit.

Modules: :mod:`~uavlds.world.state` (names, codes, parameters, arrays; no numba),
:mod:`~uavlds.world.physics`, :mod:`~uavlds.world.rules` (kernels), :mod:`~uavlds.world.core`
(:class:`World`).
"""

from uavlds.world.core import World
from uavlds.world.state import (
    BOX_DELIVERED,
    BOX_HELD,
    BOX_SUPPLY,
    BOX_WAITING,
    EVENTS,
    HIT_BOUNDARY,
    HIT_BUILDING,
    HIT_NONE,
    HIT_UAV,
    REWARD_TERMS,
    Params,
    StepResult,
    WorldState,
)

__all__ = [
    "BOX_DELIVERED",
    "BOX_HELD",
    "BOX_SUPPLY",
    "BOX_WAITING",
    "EVENTS",
    "HIT_BOUNDARY",
    "HIT_BUILDING",
    "HIT_NONE",
    "HIT_UAV",
    "REWARD_TERMS",
    "Params",
    "StepResult",
    "World",
    "WorldState",
]
