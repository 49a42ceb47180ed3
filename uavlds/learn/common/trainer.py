"""The training loop every learner shares: rollouts, replay, updates, evaluation, checkpoints.

The trainer needs this of an algorithm (:class:`Algorithm`), nothing more:

* ``act(obs (E, N, D) float32, explore: bool) -> (E, N) int64``: batched inference for
  every world and agent at once (explore: sample; else greedy);
* ``make_buffer(capacity, n_agents, obs_dim, obs_dtype) -> ReplayBuffer``: the replay it wants
  (uniform, or prioritised with a :class:`~uavlds.learn.common.replay.PrioritySpec`);
* ``update(buffer) -> dict[str, float]``: one update round, called every
  ``train.steps_per_update`` env steps; it samples the buffer itself (off-policy learners) or
  reads the latest rollout with ``buffer.last(T, E)`` (on-policy ones), and returns losses to
  log (an empty dict when it did not update, e.g. too few samples yet);
* ``state_dict() -> dict`` / ``load_state_dict(dict)``: everything needed to continue bit for
  bit (networks, optimizers, its RNG states), but not the buffer;
* ``actor``: an ``nn.Module``, ``actor(obs (B, N, D)) -> logits (B, N, 7)``, with
  ``actor.agent(i)`` giving agent i's own ``(B, D) -> (B, 7)`` module (export, eval).

One iteration steps the E worlds once with ``act(obs, explore=True)``, pushes the E
transitions (``next_obs`` is the true last observation of a finished episode, ``done`` only
for termination: a truncated episode is bootstrapped), and runs updates, evaluations and
checkpoints when their step counters come due. With ``train.demo_envs = k`` the first k
worlds take the scripted heuristic's moves instead (demonstrations in the replay); with
``train.init_from`` a fresh run starts from another checkpoint's networks. A
checkpoint holds the env itself (its worlds and RNG streams), the algorithm, the buffer and
the trainer's counters, so ``--resume`` continues as if never stopped; the CSV files are cut
back to the checkpoint's rows and TensorBoard purges the events after the checkpoint's step. With ``train.keep_best``
each evaluation that beats every earlier one's Score also writes the networks to ``best.pt``.
"""

from __future__ import annotations

import csv
import logging
import math
import os
import pickle
import signal
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
import yaml

from uavlds.config import ConfigError
from uavlds.evaluation import METRICS, evaluate
from uavlds.heuristic import HeuristicPolicy
from uavlds.learn.checkpoint import (
    BEST_NAME,
    FORMAT,
    CheckpointError,
    CheckpointPolicy,
    has_checkpoint,
    load_resumable,
    make_meta,
    restore_buffer,
    save_checkpoint,
    save_networks,
    warm_start,
)
from uavlds.learn.common.config import RunConfig, normalised_run_config
from uavlds.learn.common.episodes import EPISODE_FIELDS, EpisodeTracker
from uavlds.learn.common.nets import eval_mode
from uavlds.learn.common.replay import ReplayBuffer

log = logging.getLogger(__name__)

TRAIN_CSV, EVAL_CSV, EVAL_SAMPLED_CSV, DEMO_CSV = "train.csv", "eval.csv", "eval_sampled.csv", "demo.csv"
LOSSES_CSV = "losses.csv"
"""The latest update round's logs (the ``losses/`` scalars), one row per env step at which
an episode ended; its columns are ``env_step`` and the keys of the first round's logs."""
TRAIN_COLUMNS = ("env_step", "episode", *EPISODE_FIELDS, "collect_s", "update_s", "wall_s")
DEMO_COLUMNS = ("env_step", *EPISODE_FIELDS)
EVAL_COLUMNS = ("env_step", "episode", *(key for key, _ in METRICS))


class Algorithm(Protocol):
    """What the trainer calls (see the module docstring)."""

    actor: torch.nn.Module

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray: ...
    def make_buffer(self, capacity: int, n_agents: int, obs_dim: int, obs_dtype: str) -> ReplayBuffer: ...
    def update(self, buffer: ReplayBuffer) -> dict[str, float]: ...
    def state_dict(self) -> dict: ...
    def load_state_dict(self, state: dict) -> None: ...


class _Csv:
    """Append-only CSV whose length can be cut back to a checkpoint's row count."""

    def __init__(self, path: Path, columns: tuple[str, ...], keep_rows: int | None) -> None:
        self.path, self.columns = path, columns
        lines = path.read_text().splitlines() if path.exists() else []
        if keep_rows is None or not lines:
            lines = [",".join(columns)]
        else:
            lines = lines[: keep_rows + 1]
        path.write_text("".join(line + "\n" for line in lines))  # "\n" only, older rows' "\r\n" too
        self.rows = len(lines) - 1
        self._f = open(path, "a", newline="")  # noqa: SIM115 - open for the whole run
        self._w = csv.DictWriter(self._f, fieldnames=columns, extrasaction="ignore", lineterminator="\n")

    def write(self, row: dict[str, Any]) -> None:
        self._w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
        self._f.flush()
        self.rows += 1

    def close(self) -> None:
        self._f.close()


def _lock_run_dir(out: Path):
    """Create ``out`` and hold an exclusive lock on ``out/.lock`` for this trainer's life.

    Two trainers in one run directory would interleave their CSV rows and overwrite each
    other's checkpoints; the second gets a clear error instead. The lock goes with the
    process (flock), so a run killed with -9 leaves nothing to clean up."""
    import fcntl

    out.mkdir(parents=True, exist_ok=True)
    f = open(out / ".lock", "a+")  # noqa: SIM115 - held open for the trainer's life
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        holder = f.read().strip() or "?"
        f.close()
        raise CheckpointError(
            f"{out}: another process (pid {holder}) is training in this run directory; "
            "wait for it to finish or stop it, or pick another --out"
        ) from None
    f.truncate(0)
    f.write(f"{os.getpid()}\n")
    f.flush()
    return f


def _differences(saved: Any, current: Any, where: str = "") -> list[str]:
    """``"FIELD: A in the run, B now"`` for every leaf where two run configs differ."""
    if isinstance(saved, dict) and isinstance(current, dict):
        out = []
        for key in [*saved, *(k for k in current if k not in saved)]:
            out += _differences(saved.get(key), current.get(key), f"{where}{key}.")
        return out
    if saved == current:
        return []
    return [f"{where.rstrip('.')}: {saved!r} in the run, {current!r} now"]


class _Greedy:
    """The algorithm's greedy policy, in the shape ``uavlds.evaluation`` takes."""

    def __init__(self, algo: Algorithm) -> None:
        self.algo = algo

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.algo.act(obs, explore=False)


class Trainer:
    """Runs one training run into ``out`` (see the module docstring for what it needs)."""

    def __init__(
        self,
        run: RunConfig,
        seed: int,
        out: str | Path,
        resume: bool = False,
        progress: bool = True,
        device: str | torch.device = "cpu",
    ):
        from uavlds.env import VectorEnv
        from uavlds.learn.registry import build

        self.run, self.seed, self.out, self.progress = run, seed, Path(out), progress
        t = run.train
        self.env = VectorEnv(t.n_envs, run.world, seed=seed)
        n, d = self.env.n_agents, self.env.obs_size
        # The networks, optimisers and sampled batches on ``device``, the worlds on the CPU.
        self.algo: Algorithm = build(run.algo, run.algo_cfg, n, d, self.env.n_actions, seed, device=device)
        if t.demo_envs and getattr(self.algo, "on_policy", False):
            raise ConfigError(
                f"train.demo_envs: {run.algo} learns on-policy and cannot use demonstrations; "
                f"set it to 0 (for {run.algo} alone: `{run.algo}: {{train: {{demo_envs: 0}}}}` in the "
                "config) or pick an off-policy algorithm"
            )
        self.buffer = self.algo.make_buffer(t.buffer_size, n, d, t.buffer_obs_dtype)
        self.tracker = EpisodeTracker(t.n_envs, n)
        self.obs = self.env.reset()
        self.env_step = self.episode = 0
        self.next_update = t.steps_per_update
        self.next_eval = t.eval_every or t.total_steps
        self.next_ckpt = t.checkpoint_every or t.total_steps
        self.collect_s = self.update_s = self.wall_s = 0.0
        self.best_score = -math.inf
        """The Score of the evaluation in best.pt (train.keep_best)."""
        self.losses: dict[str, float] = {}
        self.chunks: list = []
        self.stop_requested = False
        """Set it (e.g. from a signal handler) to end :meth:`train` after the current step
        with a checkpoint of that step: nothing trained is lost and ``--resume`` continues."""
        created = not self.out.exists()
        self._lock = _lock_run_dir(self.out)
        try:
            rows = self._start(resume)
        except BaseException:
            self._lock.close()
            if created:  # a run that could not start leaves no directory behind
                (self.out / ".lock").unlink()
                self.out.rmdir()
            raise
        if self.env_step == 0 or not (self.out / "config.yaml").exists():  # a resumed run keeps its record
            recorded = {**run.to_dict(), "seed": seed, "threads": torch.get_num_threads()}
            (self.out / "config.yaml").write_text(yaml.safe_dump(recorded, sort_keys=False))
        self.train_csv = _Csv(self.out / TRAIN_CSV, TRAIN_COLUMNS, rows["train"])
        self.eval_csv = _Csv(self.out / EVAL_CSV, EVAL_COLUMNS, rows["eval"])
        self.eval_sampled_csv = (
            _Csv(self.out / EVAL_SAMPLED_CSV, EVAL_COLUMNS, rows.get("eval_sampled"))
            if t.eval_sampled
            else None
        )
        # Demonstration worlds: the heuristic reads the (possibly restored) env's true state.
        self.demo = HeuristicPolicy(self.env.world) if t.demo_envs else None
        self.demo_csv = _Csv(self.out / DEMO_CSV, DEMO_COLUMNS, rows.get("demo")) if self.demo else None
        self.losses_csv = self._losses_csv(rows.get("losses"))
        from torch.utils.tensorboard import SummaryWriter

        # Events after the checkpoint's step are a killed run's and go; those at it (the update
        # round, the evaluation just before the save) are on disk (save() flushes) and stay.
        self.tb = SummaryWriter(str(self.out / "tb"), purge_step=self.env_step + 1 if resume else None)

    def _start(self, resume: bool) -> dict[str, int | None]:
        """Restore the checkpoint (``resume``), or start afresh, warm-started with
        ``train.init_from``; returns the CSV rows to keep."""
        t = self.run.train
        rows: dict[str, int | None] = {"train": None, "eval": None, "eval_sampled": None, "demo": None}
        if resume and has_checkpoint(self.out):
            rows = self._restore()
        elif resume:
            log.info("no checkpoint in %s: starting afresh", self.out)
        elif has_checkpoint(self.out):
            raise CheckpointError(
                f"{self.out}: holds a run already; pass --resume to continue it or pick a new --out"
            )
        if t.init_from and self.env_step == 0:  # a resumed run has its networks already
            src = warm_start(self.algo, t.init_from, self.run.algo, self.env.n_agents)
            log.info("networks from %s (%d env steps of %s)", t.init_from, src["steps"], src["algo"])
        return rows

    # --- checkpoints

    def _networks(self) -> dict[str, Any]:
        """What evaluation, export and warm starts read from a checkpoint."""
        return {
            "format": FORMAT,
            "meta": make_meta(self.run.algo, self.seed, self.env_step, self.run.world),
            "run_config": self.run.to_dict(),
            "algo_state": self.algo.state_dict(),
        }

    def _payload(self) -> dict[str, Any]:
        return {
            **self._networks(),
            "trainer": {
                "env": pickle.dumps(self.env),
                "obs": self.obs,
                "tracker": self.tracker.state(),
                "counters": {
                    k: getattr(self, k)
                    for k in (
                        "env_step",
                        "episode",
                        "next_update",
                        "next_eval",
                        "next_ckpt",
                        "collect_s",
                        "update_s",
                        "wall_s",
                        "best_score",
                    )
                },
                "losses": dict(self.losses),
                "torch_rng": torch.get_rng_state(),
                "csv_rows": {
                    "train": self.train_csv.rows,
                    "eval": self.eval_csv.rows,
                    "eval_sampled": self.eval_sampled_csv.rows if self.eval_sampled_csv else None,
                    "demo": self.demo_csv.rows if self.demo_csv else None,
                    "losses": self.losses_csv.rows if self.losses_csv else None,
                },
            },
        }

    def save(self) -> None:
        self.tb.flush()  # TensorBoard holds what the checkpoint holds, for a resume after kill -9
        self.chunks = save_checkpoint(self.out, self._payload(), self.buffer, self.chunks)
        log.info("checkpoint at %d steps", self.env_step)

    def _restore(self) -> dict[str, int]:
        payload = load_resumable(self.out)
        saved = normalised_run_config(payload["run_config"]) or payload["run_config"]
        differ = _differences(saved, self.run.to_dict())
        if differ:
            more = f" (and {len(differ) - 3} more)" if len(differ) > 3 else ""
            raise CheckpointError(
                f"{self.out}: the run was trained with another config: {'; '.join(differ[:3])}{more}; "
                "resume it with its own (uavlds train --resume --out DIR reads it from the run)"
            )
        if payload["meta"]["seed"] != self.seed:
            raise CheckpointError(
                f"{self.out}: the run was trained with seed {payload['meta']['seed']}, not {self.seed}; "
                "resume it with its own (omit --seed)"
            )
        self.algo.load_state_dict(payload["algo_state"])
        tr = payload["trainer"]
        self.env = pickle.loads(tr["env"])
        self.obs = tr["obs"]
        self.tracker.load_state(tr["tracker"])
        for k, v in tr["counters"].items():
            setattr(self, k, v)
        self.losses = tr["losses"]
        torch.set_rng_state(tr["torch_rng"])
        self.chunks = restore_buffer(self.out, payload, self.buffer)
        log.info("resumed %s at %d steps", self.out, self.env_step)
        return tr["csv_rows"]

    # --- the loop

    def train(self, total_steps: int | None = None) -> dict[str, float]:
        """Train until ``total_steps`` env steps (default: the config's); returns the last evaluation."""
        from tqdm import tqdm

        total = total_steps or self.run.train.total_steps
        t = self.run.train
        bar = tqdm(
            total=total, initial=self.env_step, unit="step", disable=not self.progress, dynamic_ncols=True
        )
        last_eval: dict[str, float] = {}
        start = time.perf_counter() - self.wall_s
        try:
            while self.env_step < total:
                t0 = time.perf_counter()
                actions = self.algo.act(self.obs, explore=True)
                if self.demo is not None:
                    actions[: t.demo_envs] = self.demo.act(worlds=t.demo_envs)
                next_obs, rew, term, trunc, info = self.env.step(actions)
                self.buffer.push(self.obs, actions, rew, info["final_obs"], term, trunc)
                self.obs = next_obs
                self.env_step += t.n_envs
                finished = self.tracker.step(rew, info, term, trunc)
                t1 = time.perf_counter()
                self.collect_s += t1 - t0
                if self.env_step >= self.next_update:
                    self.next_update += t.steps_per_update
                    losses = self.algo.update(self.buffer)
                    self.update_s += time.perf_counter() - t1
                    if losses:
                        self.losses = losses
                        for k, v in losses.items():
                            self.tb.add_scalar(f"losses/{k}", v, self.env_step)
                self.wall_s = time.perf_counter() - start
                if finished and self.losses:
                    self._log_losses()
                for row in finished:
                    if row["world"] < t.demo_envs:
                        self.demo_csv.write({"env_step": self.env_step, **row})
                    else:
                        self._log_episode(row, bar)
                bar.update(t.n_envs)
                if self.env_step >= self.next_eval or self.env_step >= total:
                    self.next_eval += t.eval_every or total
                    last_eval = self.evaluate()
                saved = self.env_step >= self.next_ckpt or self.env_step >= total
                if saved:
                    self.next_ckpt += t.checkpoint_every or total
                    self.save()
                if self.stop_requested:
                    if not saved:
                        self.save()
                    log.info("stopped at %d steps, checkpoint saved: continue with --resume", self.env_step)
                    break
        finally:
            bar.close()
            self.tb.flush()
        return last_eval

    def _losses_csv(self, keep_rows: int | None) -> _Csv | None:
        """losses.csv of a resumed run, cut back to the checkpoint's rows, with the columns
        its header has; None until the first row (which sets the columns)."""
        path = self.out / LOSSES_CSV
        if keep_rows is None or not path.exists():
            return None
        with open(path) as f:
            columns = tuple(f.readline().strip().split(","))
        return _Csv(path, columns, keep_rows)

    def _log_losses(self) -> None:
        if self.losses_csv is None:
            self.losses_csv = _Csv(self.out / LOSSES_CSV, ("env_step", *self.losses), None)
        self.losses_csv.write({"env_step": self.env_step, **self.losses})

    def _log_episode(self, row: dict[str, float], bar) -> None:
        self.episode += 1
        full = {
            "env_step": self.env_step,
            "episode": self.episode,
            **row,
            "collect_s": self.collect_s,
            "update_s": self.update_s,
            "wall_s": self.wall_s,
        }
        self.train_csv.write(full)
        for k in ("return_sum", "return_per_agent", "score"):
            self.tb.add_scalar(f"charts/{k}", row[k], self.env_step)
        for k in (
            "small_delivered",
            "big_delivered",
            "building_collisions",
            "uav_collisions",
            "boundary_collisions",
            "steps",
        ):
            self.tb.add_scalar(f"env/{k}", row[k], self.env_step)
        self.tb.add_scalar("charts/steps_per_s", self.env_step / max(self.wall_s, 1e-9), self.env_step)
        bar.set_postfix(
            ret=f"{row['return_sum']:.1f}",
            deliv=f"{row['small_delivered']}+{row['big_delivered']}",
            coll=row["building_collisions"] + row["uav_collisions"],
            refresh=False,
        )

    def evaluate(self) -> dict[str, float]:
        """Greedy episodes on the fixed evaluation worlds (``uavlds.evaluation.evaluate`` with
        ``eval_seed``), their means to eval.csv and TB ``eval/``; with ``train.eval_sampled``
        the same worlds again with sampled moves, to eval_sampled.csv and TB ``eval_sampled/``.
        Then best.pt (``train.keep_best``). Returns the greedy means."""
        t = self.run.train
        if t.eval_episodes == 0:
            return {}
        metrics = chosen = self._evaluate_with(_Greedy(self.algo), self.eval_csv, "eval")
        if self.eval_sampled_csv is not None:
            # The policy of ``uavlds eval --checkpoint --sample --seed eval_seed``: its draws come
            # from their own generator, so evaluating leaves training's random streams alone.
            meta = {"n_agents": self.env.n_agents, "obs_dim": self.env.obs_size}
            with eval_mode(self.algo.actor):
                sampled = CheckpointPolicy(self.algo.actor, meta, sample_seed=t.eval_seed)
                chosen = self._evaluate_with(sampled, self.eval_sampled_csv, "eval_sampled")
        if t.keep_best and chosen["score"] > self.best_score:
            self.best_score = chosen["score"]
            best = self._networks()
            best["meta"]["chosen_on"] = {
                "score": chosen["score"],
                "sampled": self.eval_sampled_csv is not None,
                "eval_seed": t.eval_seed,
                "episodes": t.eval_episodes,
            }
            save_networks(self.out / BEST_NAME, best)
            log.info("best evaluation so far (score %.2f): networks in %s", chosen["score"], BEST_NAME)
        return metrics

    def _evaluate_with(self, policy: _Greedy | CheckpointPolicy, out: _Csv, tag: str) -> dict[str, float]:
        t = self.run.train
        result = evaluate(policy, self.run.world, t.eval_episodes, t.eval_seed, name=self.run.algo)
        metrics = {k: v["mean"] for k, v in result.summary().items()}
        out.write({"env_step": self.env_step, "episode": self.episode, **metrics})
        for k, v in metrics.items():
            if np.isfinite(v):
                self.tb.add_scalar(f"{tag}/{k}", v, self.env_step)
        log.info(
            "%s at %d steps: return %.1f, score %.1f",
            tag.replace("_", " "),
            self.env_step,
            metrics["return_sum"],
            metrics["score"],
        )
        return metrics

    def close(self) -> None:
        self.train_csv.close()
        self.eval_csv.close()
        if self.eval_sampled_csv:
            self.eval_sampled_csv.close()
        if self.demo_csv:
            self.demo_csv.close()
        if self.losses_csv:
            self.losses_csv.close()
        self.tb.close()
        self._lock.close()


@contextmanager
def stop_on_signals(trainer: Trainer) -> Iterator[None]:
    """Ctrl-C or SIGTERM inside the block ends ``trainer.train`` after the current step with a
    checkpoint of it (``Trainer.stop_requested``); a second one stops at once (the last
    checkpoint stays). The process's handlers are restored after the block."""

    def stop(signum, frame) -> None:
        if trainer.stop_requested:
            raise KeyboardInterrupt
        trainer.stop_requested = True
        print("\nstopping after this step with a checkpoint (again to abort at once)", file=sys.stderr)

    before = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)
