"""Algorithms by name: what ``uavlds train --algo NAME`` builds.

An entry gives the config dataclass, the preset that distinguishes the name (IMAHAC is MAAC's
class with its four switches on) and a builder ``(cfg, n_agents, obs_dim, n_actions, seed, device=) ->
Algorithm``. The baselines add their own entries here.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, get_args, get_origin, get_type_hints

from uavlds.config import ConfigError


@dataclass(frozen=True)
class AlgoSpec:
    """How to build one algorithm."""

    config_cls: type
    preset: dict[str, Any]
    build: Callable[..., Any]
    description: str


def _maac_spec(preset: dict[str, Any], description: str) -> AlgoSpec:
    from uavlds.learn.maac import MAAC, MAACConfig

    return AlgoSpec(MAACConfig, preset, MAAC, description)


def _specs() -> dict[str, Callable[[], AlgoSpec]]:
    from uavlds.learn.imahac import IMAHAC_SWITCHES

    return {
        "maac": lambda: _maac_spec({}, "MAAC (Iqbal & Sha 2019), ported from the reference code"),
        "imahac": lambda: _maac_spec(
            dict(IMAHAC_SWITCHES), "IMAHAC: MAAC + fusion actor, dissimilarity, Pre-LN, TT-PER"
        ),
        **_baseline_specs(),
    }


def _baseline_specs() -> dict[str, Callable[[], AlgoSpec]]:
    """The paper's baselines (docs/baselines.md)."""

    def ddpg() -> AlgoSpec:
        from uavlds.learn.ddpg import DDPG, DDPGConfig

        return AlgoSpec(DDPGConfig, {}, DDPG, "DDPG: independent learners, Gumbel-softmax actors")

    def maddpg() -> AlgoSpec:
        from uavlds.learn.maddpg import MADDPG, MADDPGConfig

        return AlgoSpec(MADDPGConfig, {}, MADDPG, "MADDPG: centralised critics, Gumbel-softmax actors")

    def mappo() -> AlgoSpec:
        from uavlds.learn.mappo import MAPPO, MAPPOConfig

        return AlgoSpec(MAPPOConfig, {}, MAPPO, "MAPPO: PPO with a shared centralised value function")

    def masac() -> AlgoSpec:
        from uavlds.learn.masac import MASAC, MASACConfig

        return AlgoSpec(MASACConfig, {}, MASAC, "MASAC: discrete SAC, centralised twin critics, auto α")

    return {"ddpg": ddpg, "maddpg": maddpg, "mappo": mappo, "masac": masac}


ALGORITHMS = ("imahac", "maac", "masac", "mappo", "maddpg", "ddpg")
"""Names accepted by ``--algo`` (torch is imported only when one is built)."""


def get_spec(name: str) -> AlgoSpec:
    specs = _specs()
    if name not in specs:
        raise ConfigError(f"algo: unknown algorithm {name!r} (known: {', '.join(sorted(specs))})")
    return specs[name]()


def algo_config(name: str, overrides: dict[str, Any] | None = None) -> Any:
    """The named algorithm's config: defaults, then its preset, then ``overrides`` (which
    raise :class:`ConfigError` naming an unknown or badly typed field)."""
    spec = get_spec(name)
    values = {**spec.preset, **(overrides or {})}
    fields = {f.name: f for f in dataclasses.fields(spec.config_cls)}
    types = get_type_hints(spec.config_cls)
    for key, value in values.items():
        if key not in fields:
            raise ConfigError(
                f"algo.{key}: unknown field for {name} (known: {', '.join(sorted(fields))}); an algo: "
                "section applies to every algorithm, so a field only some have goes in their own "
                "sections (maac:, masac:, ...)"
            )
        if get_origin(types[key]) is Literal and value not in get_args(types[key]):
            choices = ", ".join(map(str, get_args(types[key])))
            raise ConfigError(f"algo.{key}: must be one of {choices}, got {value!r}")
        default = fields[key].default
        if isinstance(default, bool) and not isinstance(value, bool):
            raise ConfigError(f"algo.{key}: must be true or false, got {value!r}")
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            values[key] = float(value)
        elif isinstance(default, (int, float)) and not isinstance(default, bool):
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise ConfigError(f"algo.{key}: must be a number, got {value!r}")
            if isinstance(default, int) and not isinstance(value, int):
                raise ConfigError(f"algo.{key}: must be an integer, got {value!r}")
    return spec.config_cls(**values)


def build(
    name: str, cfg: Any, n_agents: int, obs_dim: int, n_actions: int, seed: int, device: Any = "cpu"
) -> Any:
    """The named learner with its networks, optimisers and generator on ``device``."""
    return get_spec(name).build(cfg, n_agents, obs_dim, n_actions, seed, device=device)
