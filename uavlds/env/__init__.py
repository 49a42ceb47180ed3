"""Env APIs over :mod:`uavlds.world`: a batched :class:`VectorEnv` for learners and a PettingZoo
``ParallelEnv`` (:func:`parallel_env`, ``uavlds_logistics_v0``) for users, also as an AEC env
(:func:`env`)."""

import importlib

from uavlds.env.vector import VectorEnv

__all__ = ["UAVLDSLogisticsEnv", "VectorEnv", "env", "parallel_env"]


def __getattr__(name: str):
    # The PettingZoo adapter imports gymnasium and pettingzoo: only on request.
    if name in ("env", "parallel_env", "UAVLDSLogisticsEnv"):
        return getattr(importlib.import_module("uavlds.env.uavlds_logistics_v0"), name)
    raise AttributeError(f"module 'uavlds.env' has no attribute {name!r}")
