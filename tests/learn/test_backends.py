"""The local backend: runs in spawned processes, idempotent, no orphans (Ray: test_cluster.py)."""

import json
import os
from pathlib import Path

from uavlds.learn.backends import ATTEMPTS_NAME, Job, LocalBackend, read_result, run_job, source_hash
from uavlds.learn.common.config import run_config_from_dict

WORLD = {"n_uavs": 2, "map_size": 7, "n_buildings": 1, "max_small": 2, "max_big": 0, "episode_steps": 60}


def tiny_job(tmp_path: Path, name: str, steps: int, seed: int = 0, checkpoint_every: int = 400) -> Job:
    data = {
        "train": {
            "total_steps": steps,
            "n_envs": 2,
            "steps_per_update": 20,
            "buffer_size": 5000,
            "eval_every": 0,
            "eval_episodes": 0,
            "checkpoint_every": checkpoint_every,
        },
        "algo": {"batch_size": 32, "num_updates": 1, "critic_hidden": 16, "pol_hidden": 16},
        "world": WORLD,
    }
    config = run_config_from_dict("ddpg", data).to_dict()
    return Job("ddpg", "ddpg", seed, config, str(tmp_path / name), eval_episodes=2, eval_seed=7)


def attempts(job: Job) -> list[dict]:
    path = Path(job.run_dir) / ATTEMPTS_NAME
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def test_run_job_is_idempotent_and_results_are_tied_to_the_config(tmp_path):
    job = tiny_job(tmp_path, "a", 200, checkpoint_every=100)
    result = run_job(job)
    assert result["env_steps"] == 200 and len(result["eval"]["score"]) == 2
    assert result["code"]["hash"] == source_hash() == attempts(job)[0]["code"]
    assert run_job(job) == result and len(attempts(job)) == 1  # finished: not run again
    other = Job(**{**job.__dict__, "eval_episodes": 3})
    assert read_result(job) is not None and read_result(other) is None


def test_local_backend_runs_jobs_in_spawned_processes(tmp_path):
    jobs = [tiny_job(tmp_path, f"r{s}", 120, seed=s, checkpoint_every=60) for s in range(2)]
    ticks = []
    outcomes = list(LocalBackend(workers=2).run(jobs, lambda: ticks.append(1)))
    assert sorted(o[0].seed for o in outcomes) == [0, 1] and all(o[2] is None for o in outcomes)
    assert {a["pid"] for j in jobs for a in attempts(j)}.isdisjoint({os.getpid()}) and ticks


def test_a_failing_run_is_reported_not_raised(tmp_path):
    job = tiny_job(tmp_path, "bad", 100)
    bad = Job(**{**job.__dict__, "algo": "nope"})
    [(_, result, error)] = list(LocalBackend(workers=1).run([bad], lambda: None))
    assert result is None and "nope" in error


def test_a_killed_study_leaves_no_worker_training_on(tmp_path):
    """kill -9 of the process running the local backend: its pool worker gets SIGTERM from
    the kernel instead of training on as an orphan (which would then race the next attempt)."""
    import subprocess
    import sys
    import time

    job = tiny_job(tmp_path, "long", 10**7, checkpoint_every=10**6)
    code = (
        "import json, sys; from uavlds.learn.backends import Job, LocalBackend;"
        "job = Job(**json.loads(sys.argv[1])); list(LocalBackend(1).run([job], lambda: None))"
    )
    parent = subprocess.Popen([sys.executable, "-c", code, json.dumps(job.__dict__)])
    try:
        deadline = time.monotonic() + 120
        while not attempts(job) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert attempts(job), "the worker never started"
        worker = attempts(job)[0]["pid"]
        parent.kill()
        parent.wait()
        deadline = time.monotonic() + 30
        while Path(f"/proc/{worker}").exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        gone = (
            not Path(f"/proc/{worker}").exists() or "Z" in Path(f"/proc/{worker}/stat").read_text().split()[2]
        )
        assert gone, "the worker outlived its parent"
    finally:
        parent.kill()
