"""Where the runs of a study execute: a process pool on this machine, or a Ray cluster.

A :class:`Job` is one training run (algorithm, seed, config, directory) followed by the
final evaluation of its checkpoint; :func:`run_job` does both and is idempotent: it resumes
the run from its last checkpoint (the trainer's ``--resume``) and returns the saved result
of a run that is already finished. That is what makes a run survive the death of its
worker: whoever runs the job again (Ray's task retry, the local pool's resubmission, or the
user re-running ``uavlds compare``) continues from the checkpoint.

Both backends take the jobs and a ``tick`` callable (called about once a second while
waiting, for the progress display) and yield ``(job, result, error)`` as runs finish, at
most ``workers`` at a time. With Ray every node must see the study's directory at the same
path (a shared filesystem) and have this package installed (docs/baselines.md).
"""

from __future__ import annotations

import json
import logging
import math
import os
import socket
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

RESULT_NAME = "result.json"
ATTEMPTS_NAME = "attempts.jsonl"

Outcome = tuple["Job", dict[str, Any] | None, str | None]
"""(job, result or None, one-line error or None)."""


@dataclass(frozen=True)
class Job:
    """One run of a study."""

    label: str
    """The study's row: an algorithm name or an ablation variant (``imahac-no_tt_per``)."""
    algo: str
    """Registered algorithm name (``uavlds train --algo``)."""
    seed: int
    config: dict[str, Any]
    """Run config (train/algo/world sections; ``train.total_steps`` is the budget)."""
    run_dir: str
    """Absolute run directory (checkpoints, CSVs, result.json)."""
    eval_episodes: int
    """Final evaluation episodes, on the fixed seeds of ``eval_seed``."""
    eval_seed: int
    eval_sample: bool = False
    """Final evaluation with moves drawn from the policy (``uavlds eval --sample``, seeded by
    ``eval_seed``) instead of its greedy moves."""
    threads: int = 1
    """torch threads of the run (one per worker keeps K workers on K cores)."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Anything the study wants back in the result (not used by the run)."""

    @property
    def name(self) -> str:
        return Path(self.run_dir).name


def read_result(job: Job) -> dict[str, Any] | None:
    """The saved result of a finished ``job`` (None when absent or from another config)."""
    path = Path(job.run_dir) / RESULT_NAME
    try:
        result = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return result if result.get("job") == _job_key(job) else None


def _job_key(job: Job) -> dict[str, Any]:
    """What a result must match to count as this job's (JSON round-tripped)."""
    key = asdict(job)
    for volatile in ("threads", "extra", "run_dir"):
        key.pop(volatile)
    return json.loads(json.dumps(key))


def run_job(job: Job) -> dict[str, Any]:
    """Train ``job`` (resuming its checkpoint), evaluate the final checkpoint, save and
    return the result (see :func:`_result`). A finished job returns its saved result."""
    done = read_result(job)
    if done is not None:
        return done
    from uavlds.evaluation import evaluate
    from uavlds.learn.checkpoint import load_policy
    from uavlds.learn.common.config import run_config_from_dict
    from uavlds.learn.common.nets import setup_cpu
    from uavlds.learn.common.trainer import Trainer

    setup_cpu(job.threads)
    run_dir = Path(job.run_dir)
    run = run_config_from_dict(job.algo, job.config)
    trainer = Trainer(run, job.seed, run_dir, resume=True, progress=False)
    attempt = {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "start_step": trainer.env_step,
        "time": time.time(),
    }
    with open(run_dir / ATTEMPTS_NAME, "a") as f:  # who ran it, from which step (resume tests, forensics)
        f.write(json.dumps(attempt) + "\n")
    try:
        trainer.train()
    finally:
        trainer.close()
    timing = {k: getattr(trainer, k) for k in ("env_step", "episode", "collect_s", "update_s", "wall_s")}
    ev = evaluate(
        load_policy(run_dir, sample_seed=job.eval_seed if job.eval_sample else None),
        run.world,
        job.eval_episodes,
        job.eval_seed,
        n_envs=min(16, job.eval_episodes),
        name=job.label,
    )
    result = _result(
        job,
        timing,
        run.world.episode_steps,
        {k: [x if math.isfinite(x) else None for x in v.tolist()] for k, v in ev.episodes.items()},
    )
    tmp = run_dir / (RESULT_NAME + ".tmp")
    tmp.write_text(json.dumps(result))
    os.replace(tmp, run_dir / RESULT_NAME)
    return result


def _result(
    job: Job, timing: dict[str, float], episode_steps: int, episodes: dict[str, list]
) -> dict[str, Any]:
    """The saved result: the job, training time per episode, per-episode evaluation metrics
    (lists per metric key of :data:`uavlds.evaluation.METRICS`; None where undefined, e.g. the
    ship time of an episode that did not ship everything).

    Training time per episode is the run's collection and update seconds scaled to one
    episode of ``episode_steps`` env steps (the paper's "runtime per episode").
    """
    per_episode = episode_steps / max(timing["env_step"], 1)
    return {
        "job": _job_key(job),
        "label": job.label,
        "algo": job.algo,
        "seed": job.seed,
        "env_steps": int(timing["env_step"]),
        "train_episodes": int(timing["episode"]),
        "collect_s_per_episode": timing["collect_s"] * per_episode,
        "update_s_per_episode": timing["update_s"] * per_episode,
        "train_s_per_episode": timing["wall_s"] * per_episode,
        "eval": episodes,
        "extra": job.extra,
    }


def _one_line(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {str(exc).strip().splitlines()[0] if str(exc).strip() else ''}"


def _die_with_parent() -> None:
    """Pool initializer: the kernel sends this worker SIGTERM when the study's process dies
    (Linux ``PR_SET_PDEATHSIG``), so a killed ``uavlds compare`` leaves no orphan training on
    (its runs resume from their checkpoints next time). Elsewhere a no-op."""
    import ctypes
    import signal
    import sys

    if sys.platform.startswith("linux"):
        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)


class LocalBackend:
    """A pool of ``workers`` spawned processes on this machine (spawn: no fork of a process
    that may hold threads or sockets). A job whose worker died is resubmitted, up to
    ``max_retries`` times, and resumes from its checkpoint."""

    def __init__(self, workers: int, max_retries: int = 2) -> None:
        self.workers, self.max_retries = max(1, workers), max_retries

    def run(self, jobs: list[Job], tick: Callable[[], None]) -> Iterator[Outcome]:
        import multiprocessing as mp

        queue, tries = list(jobs), {j.run_dir: 0 for j in jobs}
        while queue:
            with ProcessPoolExecutor(
                min(self.workers, len(queue)),
                mp_context=mp.get_context("spawn"),
                initializer=_die_with_parent,
            ) as pool:
                futures = {pool.submit(run_job, j): j for j in queue}
                queue = []
                pending = set(futures)
                while pending:
                    done, pending = wait(pending, timeout=1.0, return_when=FIRST_COMPLETED)
                    tick()
                    for fut in done:
                        job = futures[fut]
                        try:
                            yield job, fut.result(), None
                        except BrokenProcessPool:
                            tries[job.run_dir] += 1
                            if tries[job.run_dir] > self.max_retries:
                                yield job, None, "its worker process died (retries exhausted)"
                            else:
                                log.warning("%s: worker died, resubmitting (it resumes)", job.name)
                                queue.append(job)
                        except Exception as exc:  # a failed run must not stop the study
                            yield job, None, _one_line(exc)


class RayBackend:
    """Runs jobs as Ray tasks (one CPU each) on the cluster at ``address``, or on a local Ray
    instance when no address is given and none is running. A task whose worker dies is
    retried by Ray (``max_retries``) and resumes from its checkpoint."""

    def __init__(self, address: str | None = None, workers: int | None = None, max_retries: int = 3) -> None:
        self.address, self.workers, self.max_retries = address, workers, max_retries

    def run(self, jobs: list[Job], tick: Callable[[], None]) -> Iterator[Outcome]:
        try:
            import ray
        except ModuleNotFoundError:
            from uavlds.cli import UserError

            raise UserError("--backend ray needs Ray: pip install '.[cluster]'") from None
        started = not ray.is_initialized()
        if started:
            kwargs = (
                {"address": self.address}
                if self.address
                else {"num_cpus": self.workers, "include_dashboard": False}
            )
            ray.init(log_to_driver=False, **kwargs)
        task = ray.remote(num_cpus=1, max_retries=self.max_retries)(run_job)
        queue, running = list(jobs), {}
        limit = self.workers or len(jobs)
        try:
            while queue or running:
                while queue and len(running) < limit:
                    job = queue.pop(0)
                    running[task.remote(job)] = job
                ready, _ = ray.wait(list(running), num_returns=1, timeout=1.0)
                tick()
                for ref in ready:
                    job = running.pop(ref)
                    try:
                        yield job, ray.get(ref), None
                    except Exception as exc:  # RayTaskError wraps the run's own exception
                        cause = getattr(exc, "cause", None) or exc
                        yield job, None, _one_line(cause)
        finally:
            if started:
                ray.shutdown()


def make_backend(name: str, workers: int, address: str | None = None) -> LocalBackend | RayBackend:
    if name == "local":
        return LocalBackend(workers)
    if name == "ray":
        return RayBackend(address, workers)
    from uavlds.cli import UserError

    raise UserError(f"--backend: unknown backend {name!r} (local or ray)")
