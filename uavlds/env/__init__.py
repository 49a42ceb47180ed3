"""Env APIs over :mod:`uavlds.world`: a batched :class:`VectorEnv` for learners and a PettingZoo
``ParallelEnv`` (:func:`parallel_env`, ``uavlds_logistics_v0``) for users."""

from uavlds.env.vector import VectorEnv

__all__ = ["VectorEnv", "parallel_env"]


def __getattr__(name: str):
    # The PettingZoo adapter imports gymnasium/pettingzoo: only on request.
    if name in ("parallel_env", "ParallelEnv", "uavlds_logistics_v0"):
        from uavlds.env import uavlds_logistics_v0

        return uavlds_logistics_v0 if name == "uavlds_logistics_v0" else getattr(uavlds_logistics_v0, name)
    raise AttributeError(name)
