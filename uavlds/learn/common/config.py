"""A training config file: the trainer's schedule, the algorithm's hyper-parameters, the world.

```yaml
train: {total_steps: 200000, n_envs: 1, steps_per_update: 250, ...}   # TrainConfig
algo:  {batch_size: 1024, q_lr: 0.001, ...}   # the --algo's config (e.g. MAACConfig)
world: {n_uavs: 5, ...}                       # uavlds.config.WorldConfig
```

Every section is optional (defaults apply); an unknown key anywhere raises
:class:`uavlds.config.ConfigError` naming it. A section named after an algorithm (``ddpg:``,
``imahac:``, ...) overrides ``algo:`` for that algorithm only and is ignored by the others,
so one file can configure every run of a comparison (``uavlds compare``). Its ``train:`` key,
if any, overrides ``train:`` for that algorithm the same way (``mappo: {train: {demo_envs:
0}}``: an on-policy learner cannot learn from demonstrations).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from uavlds.config import ConfigError, WorldConfig, config_from_dict, read_config_file


@dataclass(frozen=True)
class TrainConfig:
    """The trainer's schedule. Steps are env steps summed over the parallel envs."""

    total_steps: int = 1_000_000
    """Env steps to train for (``--steps`` overrides)."""
    n_envs: int = 1
    """Parallel worlds in the VectorEnv; each step adds n_envs transitions."""
    steps_per_update: int = 250
    """Env steps between update rounds (paper Table 2: steps per update)."""
    buffer_size: int = 1_000_000
    """Replay capacity in joint transitions (paper Table 2: buffer length)."""
    eval_every: int = 20_000
    """Env steps between deterministic evaluations (0: only at the end)."""
    eval_episodes: int = 3
    """Episodes per evaluation, on the same fixed worlds every time (those of
    ``uavlds eval --seed eval_seed``)."""
    eval_seed: int = 1_000_000
    """Seed of the evaluation worlds (apart from training seeds)."""
    eval_sampled: bool = True
    """Also run each evaluation with moves drawn from the policies (the same worlds; the draws
    from a generator seeded with eval_seed, so every evaluation sees the same ones) into
    eval_sampled.csv. Stochastic policies (MAAC, IMAHAC) often deliver only when sampling:
    their greedy moves can repeat a blocked move forever."""
    keep_best: bool = True
    """Keep the networks of the best evaluation so far in ``best.pt`` in the run directory:
    the highest Score, of the sampled evaluation if eval_sampled, else of the greedy one. A
    run that learns and then forgets keeps what it learned. The evaluation worlds chose it,
    so its Score on them is optimistic: report it on others (``uavlds eval --seed`` other than
    eval_seed)."""
    checkpoint_every: int = 20_000
    """Env steps between checkpoints (and one at the end)."""
    buffer_obs_dtype: str = "float32"
    """Storage type of observations in replay: float32, or float16 (half the memory)."""
    demo_envs: int = 0
    """Worlds, of the n_envs, flown by the scripted heuristic (uavlds.heuristic) instead of the
    policy: their transitions fill the replay as demonstrations (off-policy learners only);
    their episodes go to demo.csv, not train.csv. 0: none, as the paper."""
    init_from: str = ""
    """A checkpoint (file or run directory) of the same algorithm and number of UAVs whose
    networks start this run (warm start, e.g. from a smaller world: a curriculum). Only the
    networks are copied; optimisers, replay and counters start fresh. "": random init."""

    def validate(self) -> None:
        if self.buffer_obs_dtype not in ("float32", "float16"):
            raise ConfigError(
                f"train.buffer_obs_dtype: must be float32 or float16, got {self.buffer_obs_dtype!r}"
            )
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name in ("buffer_obs_dtype", "init_from"):
                continue
            if isinstance(f.default, bool):
                if not isinstance(value, bool):
                    raise ConfigError(f"train.{f.name}: must be true or false, got {value!r}")
                continue
            if not isinstance(value, int) or isinstance(value, bool):
                raise ConfigError(f"train.{f.name}: must be an integer, got {value!r}")
            if value < 0 or (
                value == 0 and f.name in ("total_steps", "n_envs", "steps_per_update", "buffer_size")
            ):
                raise ConfigError(f"train.{f.name}: must be positive, got {value!r}")
        if not isinstance(self.init_from, str):
            raise ConfigError(f"train.init_from: must be a checkpoint path, got {self.init_from!r}")
        if self.demo_envs >= self.n_envs:
            raise ConfigError(
                f"train.demo_envs: {self.demo_envs} of {self.n_envs} worlds leaves none to the "
                "policy; it must be below train.n_envs"
            )


@dataclass(frozen=True)
class RunConfig:
    """Everything a run is built from."""

    algo: str
    train: TrainConfig
    algo_cfg: Any
    world: WorldConfig

    def to_dict(self) -> dict[str, Any]:
        from uavlds.config import config_to_dict

        return {
            "algo_name": self.algo,
            "train": dataclasses.asdict(self.train),
            "algo": dataclasses.asdict(self.algo_cfg),
            "world": config_to_dict(self.world),
        }


def run_config_from_dict(algo: str, data: dict[str, Any]) -> RunConfig:
    """Build and validate a :class:`RunConfig` for ``algo`` from a parsed file."""
    from uavlds.learn.registry import ALGORITHMS, algo_config

    if not isinstance(data, dict):
        raise ConfigError(f"config: expected a mapping, got {type(data).__name__}")
    unknown = sorted(set(data) - {"train", "algo", "world", "algo_name", *ALGORITHMS})
    if unknown:
        raise ConfigError(
            f"{unknown[0]}: unknown section (known: algo, train, world, or an algorithm's name)"
        )
    section = data.get(algo) or {}
    if not isinstance(section, dict):
        raise ConfigError(f"{algo}: expected a mapping of {algo}'s fields, got {type(section).__name__}")
    section = dict(section)
    own_train = section.pop("train", None) or {}
    if not isinstance(own_train, dict):
        raise ConfigError(f"{algo}.train: expected a mapping of train fields, got {type(own_train).__name__}")
    train_data = {**(data.get("train") or {}), **own_train}
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    bad = sorted(set(train_data) - fields)
    if bad:
        raise ConfigError(f"train.{bad[0]}: unknown field (known: {', '.join(sorted(fields))})")
    train = TrainConfig(**train_data)
    train.validate()
    world = config_from_dict(data.get("world") or {})
    try:
        algo_cfg = algo_config(algo, {**(data.get("algo") or {}), **section})
    except TypeError as exc:  # pragma: no cover - dataclass signature mismatch
        raise ConfigError(f"algo: {exc}") from None
    return RunConfig(algo, train, algo_cfg, world)


def normalised_run_config(run_config: dict[str, Any]) -> dict[str, Any] | None:
    """A run's saved config (a checkpoint's or config.yaml's ``algo_name``, ``train``, ``algo``,
    ``world``) as this version of the code reads it: fields added since it was written take
    their defaults (which is what they were then), so an upgrade does not stop a run from
    resuming, nor split its seeds in a plot. None if this code cannot read it."""
    try:
        sections = {k: run_config[k] for k in ("train", "algo", "world")}
        return run_config_from_dict(run_config["algo_name"], sections).to_dict()
    except (KeyError, TypeError, ConfigError):
        return None


def load_run_config(path: str | Path, algo: str) -> RunConfig:
    """The run config in the YAML file ``path``. A file may start from another one with
    ``base: other.yaml`` (relative to it) and change only what it lists."""
    path = Path(path)
    data = read_config_file(path)
    try:
        return run_config_from_dict(algo, data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
