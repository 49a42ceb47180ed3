"""Where the runs of a study execute: a process pool on this machine, or a Ray cluster
(:mod:`uavlds.learn.cluster`).

A :class:`Job` is one training run (algorithm, seed, config, directory) followed by the
final evaluation of its checkpoint; :func:`train_job` does both and is idempotent: it resumes
the run from its last checkpoint (the trainer's ``--resume``) and returns the saved result
of a run that is already finished. That is what makes a run survive the death of its
worker: whoever runs the job again (the cluster backend's retry, the local pool's
resubmission, or the user re-running ``uavlds compare``) continues from the checkpoint.

Both backends take the jobs, a ``tick`` callable (called about once a second while waiting,
for the progress display) and a ``note`` callable (one line for the user: placement,
retries, workers' warnings), and yield ``(job, result, error)`` as runs finish, at most
``workers`` at a time. Every attempt and every result records the code that ran it
(:func:`code_version`).
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import socket
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from uavlds.learn.cluster import RayBackend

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
    """Absolute run directory on the study's machine (checkpoints, CSVs, result.json)."""
    eval_episodes: int
    """Final evaluation episodes, on the fixed seeds of ``eval_seed``."""
    eval_seed: int
    eval_sample: bool = False
    """Final evaluation with moves drawn from the policy (``uavlds eval --sample``, seeded by
    ``eval_seed``) instead of its greedy moves."""
    threads: int = 1
    """torch threads of the run (one per worker keeps K workers on K cores; a Ray task
    reserves this many CPUs)."""
    device: str = "cpu"
    """Where the run's networks train (``uavlds train --device``); a Ray task on ``cuda``
    reserves one GPU."""
    code: dict[str, str] = field(default_factory=dict)
    """The study's :func:`code_version`; a cluster node that would run other code refuses the job."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Anything the study wants back in the result (not used by the run)."""

    @property
    def name(self) -> str:
        return Path(self.run_dir).name


@functools.cache
def source_hash() -> str:
    """16 hex digits of SHA-256 over the package's Python sources (path and content): what
    :mod:`uavlds.learn.cluster` ships to the nodes, so equal hashes mean the same code."""
    import uavlds

    root = Path(uavlds.__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


def code_version() -> dict[str, str]:
    """The code that trains: the package ``version``, its :func:`source_hash` and the ``git``
    commit of the source tree ("unknown" where there is none, e.g. code shipped to a node)."""
    import uavlds
    from uavlds.learn.checkpoint import code_revision

    return {"version": uavlds.__version__, "hash": source_hash(), "git": code_revision()}


def read_result(job: Job, run_dir: Path | None = None) -> dict[str, Any] | None:
    """The saved result of a finished ``job`` in ``run_dir`` (default: the job's), None when
    absent or from another config."""
    path = Path(run_dir or job.run_dir) / RESULT_NAME
    try:
        result = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return result if result.get("job") == _job_key(job) else None


def _job_key(job: Job) -> dict[str, Any]:
    """What a result must match to count as this job's (JSON round-tripped)."""
    key = asdict(job)
    for volatile in ("threads", "device", "code", "extra", "run_dir"):
        key.pop(volatile)
    return json.loads(json.dumps(key))


def run_job(job: Job) -> dict[str, Any]:
    """:func:`train_job` in the job's own directory (the local backend's task)."""
    return train_job(job, Path(job.run_dir))


def train_job(
    job: Job,
    run_dir: Path,
    where: dict[str, Any] | None = None,
    on_start: Callable[[dict[str, Any]], None] | None = None,
    on_checkpoint: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Train ``job`` in ``run_dir`` (resuming its checkpoint), evaluate the final checkpoint,
    save and return the result (see :func:`_result`). A finished job returns its saved result.

    ``where`` (e.g. the Ray node) goes into the attempt's record in ``attempts.jsonl``, which
    ``on_start`` gets once the run has resumed; ``on_checkpoint(env_step)`` is called after
    every complete checkpoint (the cluster backend ships the run's files then).
    """
    done = read_result(job, run_dir)
    if done is not None:
        return done
    from uavlds.learn.checkpoint import load_policy
    from uavlds.learn.common.config import run_config_from_dict
    from uavlds.learn.common.nets import resolve_device, setup_cpu
    from uavlds.learn.common.trainer import Trainer

    setup_cpu(job.threads)
    run = run_config_from_dict(job.algo, job.config)
    trainer = Trainer(run, job.seed, run_dir, resume=True, progress=False, device=resolve_device(job.device))
    attempt = {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        **(where or {}),
        "start_step": trainer.env_step,
        "time": time.time(),
        "code": source_hash(),
    }
    with open(run_dir / ATTEMPTS_NAME, "a") as f:  # who ran it, from which step (resume tests, forensics)
        f.write(json.dumps(attempt) + "\n")
    if on_start:
        on_start(attempt)
    if on_checkpoint:
        save = trainer.save

        def save_and_report() -> None:  # the trainer's loop calls self.save() for every checkpoint
            save()
            on_checkpoint(trainer.env_step)

        trainer.save = save_and_report
    try:
        trainer.train()
    finally:
        trainer.close()
    timing = {k: getattr(trainer, k) for k in ("env_step", "episode", "collect_s", "update_s", "wall_s")}
    policy = load_policy(run_dir, sample_seed=job.eval_seed if job.eval_sample else None)
    episodes = final_evaluation(policy, run.world, job.eval_episodes, job.eval_seed, job.label)
    result = _result(job, timing, run.world.episode_steps, episodes)
    tmp = run_dir / (RESULT_NAME + ".tmp")
    tmp.write_text(json.dumps(result))
    os.replace(tmp, run_dir / RESULT_NAME)
    return result


def final_evaluation(policy, world, episodes: int, seed: int, name: str) -> dict[str, list]:
    """``policy`` (a policy or a factory of one per env, as :func:`uavlds.evaluation.evaluate`
    takes) on a study's ``episodes`` evaluation worlds of ``seed``: per-episode values of each
    metric, None where undefined (JSON-safe, as a result's ``eval``)."""
    from uavlds.evaluation import evaluate

    ev = evaluate(policy, world, episodes, seed, n_envs=min(16, episodes), name=name)
    return {k: [x if math.isfinite(x) else None for x in v.tolist()] for k, v in ev.episodes.items()}


def _result(
    job: Job, timing: dict[str, float], episode_steps: int, episodes: dict[str, list]
) -> dict[str, Any]:
    """The saved result: the job, training time per episode, per-episode evaluation metrics
    (lists per metric key of :data:`uavlds.evaluation.METRICS`; None where undefined, e.g. the
    ship time of an episode that did not ship everything) and the code that trained it.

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
        "code": code_version(),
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

    def run(
        self, jobs: list[Job], tick: Callable[[], None], note: Callable[[str], None] = print
    ) -> Iterator[Outcome]:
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
                                note(f"{job.name}: its worker process died; resubmitted, it resumes")
                                queue.append(job)
                        except Exception as exc:  # a failed run must not stop the study
                            yield job, None, _one_line(exc)


def make_backend(name: str, workers: int | None, address: str | None = None) -> LocalBackend | RayBackend:
    """The backend ``name``; ``workers`` None: this machine's CPUs (local) or the cluster's
    CPUs over each run's threads (ray)."""
    if name == "local":
        return LocalBackend(workers or os.cpu_count() or 1)
    if name == "ray":
        from uavlds.learn.cluster import RayBackend

        return RayBackend(address, workers)
    from uavlds.cli import UserError

    raise UserError(f"--backend: unknown backend {name!r} (local or ray)")
