"""Evaluation: run a policy for K seeded episodes and report the metrics of docs/learning.md.

Episode ``k`` of a run with seed ``S`` is seeded with ``SeedSequence([S, k])`` whatever the
number of parallel worlds, so a table is reproducible and two policies meet the same worlds.
:func:`format_table` prints results side by side (the SITL harness uses it too).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from uavlds.config import WorldConfig
from uavlds.env.vector import VectorEnv
from uavlds.world import EVENTS

log = logging.getLogger(__name__)


class Policy(Protocol):
    def act(self, obs: np.ndarray) -> np.ndarray:
        """(E, N, D) float32 observations -> (E, N) int64 actions."""
        ...


PolicyOrFactory = Policy | Callable[[VectorEnv], Policy]
"""A policy, or a function that builds one for the env (the heuristic reads the env's world)."""

METRICS: tuple[tuple[str, str], ...] = (
    ("return_per_agent", "return per agent"),
    ("return_sum", "return, summed over agents"),
    ("small_delivered", "small boxes delivered"),
    ("big_delivered", "big boxes delivered"),
    ("score", "Score = N_small + 1.5 N_big"),
    ("all_shipped", "episodes that shipped every box"),
    ("ship_time_s", "sim. time to ship every box (s)"),
    ("building_collisions", "building collisions"),
    ("uav_collisions", "UAV-UAV collisions"),
    ("boundary_collisions", "ground/wall collisions"),
    ("pair_drops", "big-box pair drops"),
    ("episode_steps", "episode length (steps)"),
    ("wall_s_per_episode", "wall-clock per episode (s)"),
)
"""(key, label) of every metric, in table order. ``ship_time_s`` counts only the episodes
that shipped everything (NaN when none did)."""


@dataclass
class EvalResult:
    """Per-episode metrics of one policy: ``episodes[key]`` is a (K,) float array per metric key."""

    name: str
    episodes: dict[str, np.ndarray]
    seed: int
    config: WorldConfig = field(default_factory=WorldConfig)

    @classmethod
    def from_records(
        cls, name: str, records: list[dict[str, float]], seed: int = 0, config: WorldConfig | None = None
    ) -> EvalResult:
        """Build a result from per-episode dicts (e.g. :func:`episode_record` of SITL episodes);
        a metric missing from the records reads as NaN ("-" in the table)."""
        episodes = {key: np.array([r.get(key, math.nan) for r in records], dtype=float) for key, _ in METRICS}
        return cls(name=name, episodes=episodes, seed=seed, config=config or WorldConfig())

    @property
    def n_episodes(self) -> int:
        return len(self.episodes["score"])

    def summary(self) -> dict[str, dict[str, float]]:
        """Metric key -> {"mean", "ci95", "n"}: mean and 95 % confidence half-width (Student t)."""
        out = {}
        for key, _ in METRICS:
            x = self.episodes[key]
            x = x[np.isfinite(x)]
            n = len(x)
            mean = float(x.mean()) if n else math.nan
            ci = float(_t95(n - 1) * x.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan
            if key == "wall_s_per_episode":  # one measurement per run, not per episode
                ci = math.nan
            out[key] = {"mean": mean, "ci95": ci, "n": n}
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe summary (NaN, e.g. no episode shipped everything, becomes null)."""
        metrics = {
            k: {f: (None if isinstance(v, float) and not math.isfinite(v) else v) for f, v in m.items()}
            for k, m in self.summary().items()
        }
        return {"name": self.name, "seed": self.seed, "episodes": self.n_episodes, "metrics": metrics}


def episode_record(
    returns: np.ndarray,
    event_counts: np.ndarray,
    steps: int,
    shipped_all: bool,
    dt_s: float,
    ship_steps: int | None = None,
) -> dict[str, float]:
    """The metrics of one finished episode (all of :data:`METRICS` but the wall-clock).

    Args:
        returns: (N,) each UAV's summed reward.
        event_counts: (len(EVENTS),) the episode's summed ``StepResult.events``.
        steps: episode length; ``shipped_all``: every box delivered; ``dt_s``: step period;
        ``ship_steps``: the step at which the last box was delivered (default ``steps``: an
        episode that ends when everything is shipped).
    """
    c = dict(zip(EVENTS, np.asarray(event_counts, dtype=float), strict=True))
    return {
        "return_per_agent": float(np.mean(returns)),
        "return_sum": float(np.sum(returns)),
        "small_delivered": c["small_delivered"],
        "big_delivered": c["big_delivered"],
        "score": c["small_delivered"] + 1.5 * c["big_delivered"],
        "all_shipped": float(shipped_all),
        "ship_time_s": (steps if ship_steps is None else ship_steps) * dt_s if shipped_all else math.nan,
        "building_collisions": c["building_collision"],
        "uav_collisions": c["uav_collision"],
        "boundary_collisions": c["boundary_collision"],
        "pair_drops": c["pair_drop"],
        "episode_steps": float(steps),
    }


def _t95(df: int) -> float:
    """Two-sided 95 % quantile of Student's t with ``df`` degrees of freedom."""
    table = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228)
    if df < 1:
        return math.nan
    if df <= len(table):
        return table[df - 1]
    return 1.96 + 2.4 / df  # within 0.2 % of the exact quantile for df > 10


def episode_seeds(seed: int, episodes: int) -> np.ndarray:
    """The seed of each episode of a run: independent of how many worlds run at once."""
    return np.array(
        [np.random.SeedSequence([seed, k]).generate_state(1, dtype=np.uint32)[0] for k in range(episodes)],
        dtype=np.int64,
    )


def evaluate(
    policy: PolicyOrFactory,
    config: WorldConfig | None = None,
    episodes: int = 10,
    seed: int = 0,
    n_envs: int = 16,
    name: str = "policy",
    progress: bool = False,
) -> EvalResult:
    """Run ``episodes`` seeded episodes of ``policy`` in up to ``n_envs`` parallel worlds.

    Wall-clock per episode is the run's time divided by its episodes (worlds run together).
    """
    if episodes < 1:
        raise ValueError(f"episodes: must be at least 1, got {episodes}")
    config = config or WorldConfig()
    e = min(n_envs, episodes)
    env = VectorEnv(e, config, seed=seed)
    pol = policy if hasattr(policy, "act") else policy(env)
    seeds = episode_seeds(seed, episodes)
    rows = np.arange(e, dtype=np.int64)
    env.world.reset_rows(rows, seeds[:e])
    obs = env.world.observe()
    episode_of = rows.copy()  # which episode each world runs, -1 when idle
    next_episode = e
    ret = np.zeros((e, env.n_agents))
    counts = np.zeros((e, len(EVENTS)), np.int64)
    per_episode: dict[str, np.ndarray] = {k: np.full(episodes, np.nan) for k, _ in METRICS}
    bar = _progress(episodes, progress)
    t0 = time.perf_counter()
    while (episode_of >= 0).any():
        obs, rew, term, trunc, info = env.step(pol.act(obs))
        ret += rew
        counts += np.stack([info["events"][n] for n in EVENTS], axis=-1)
        done = np.flatnonzero((term | trunc) & (episode_of >= 0))
        for row in done:
            shipped_at = int(info["shipped_at"][row])
            record = episode_record(
                ret[row],
                counts[row],
                int(info["episode_steps"][row]),
                shipped_at >= 0,
                config.dt_s,
                shipped_at,
            )
            for key, value in record.items():
                per_episode[key][episode_of[row]] = value
            ret[row] = 0.0
            counts[row] = 0
            bar.update(1)
        if len(done):
            fresh = done[: max(0, episodes - next_episode)]
            episode_of[done] = -1
            if len(fresh):
                ids = np.arange(next_episode, next_episode + len(fresh))
                next_episode += len(fresh)
                episode_of[fresh] = ids
                env.world.reset_rows(fresh, seeds[ids])
                env.world.observe(fresh, out=obs)
    wall = time.perf_counter() - t0
    bar.close()
    per_episode["wall_s_per_episode"][:] = wall / episodes
    log.info("evaluated %s: %d episodes in %.1f s", name, episodes, wall)
    return EvalResult(name=name, episodes=per_episode, seed=seed, config=config)


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, enabled: bool) -> Any:
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc="episodes", unit="ep", leave=False)


def format_table(results: dict[str, EvalResult]) -> str:
    """A text table: one row per metric, one column per result, ``mean ± ci95``."""
    names = list(results)
    summaries = {n: results[n].summary() for n in names}
    header = ["metric", *[f"{n} ({results[n].n_episodes} ep)" for n in names]]
    rows = [header]
    for key, label in METRICS:
        cells = [label]
        for n in names:
            s = summaries[n][key]
            if not math.isfinite(s["mean"]):
                cells.append("-")
            elif key == "all_shipped":
                cells.append(f"{100 * s['mean']:.0f} %")
            elif math.isfinite(s["ci95"]):
                cells.append(f"{_num(s['mean'], key)} ± {_num(s['ci95'], key)}")
            else:
                cells.append(_num(s["mean"], key))
        rows.append(cells)
    widths = [max(len(r[c]) for r in rows) for c in range(len(header))]
    lines = [
        "  ".join(cell.ljust(w) if c == 0 else cell.rjust(w) for c, (cell, w) in enumerate(zip(r, widths)))
        for r in rows
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _num(x: float, key: str) -> str:
    return f"{x:.4f}" if key == "wall_s_per_episode" else f"{x:.1f}"


class RandomPolicy:
    """Uniform random actions from its own generator (the lower bound of every table)."""

    def __init__(self, seed: int = 0, n_actions: int = 7) -> None:
        self.rng = np.random.default_rng(seed)
        self.n_actions = n_actions

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.rng.integers(0, self.n_actions, size=obs.shape[:2], dtype=np.int64)


__all__ = [
    "METRICS",
    "EvalResult",
    "Policy",
    "RandomPolicy",
    "episode_record",
    "episode_seeds",
    "evaluate",
    "format_table",
]
