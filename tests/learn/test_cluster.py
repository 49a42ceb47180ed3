"""``--backend ray`` on a real two-node Ray cluster that shares no disk.

The head node runs where the study's driver runs. The second node runs in its own mount and
pid namespaces (``unshare``) with an empty tmpfs over the test's directory (the driver's
``--out`` and the head's scratch) and over the installed ``uavlds`` package: it can read
neither the study's files nor its code, so a whole report proves that files and code
travel through Ray. Killing the namespace kills that node outright, mid-run. Token
authentication is on, with the token given to every node and the driver by environment.
"""

import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest
import yaml

import uavlds
from uavlds.learn.backends import Job, source_hash
from uavlds.learn.cluster import (
    ShipError,
    changed_files,
    manifest,
    node_problem,
    pinned_packages,
    task_resources,
    write_files,
)

pytest.importorskip("ray", reason="--backend ray needs ray (pip install '.[cluster]')")

RAY = str(Path(sys.executable).with_name("ray"))
GCS_PORT = 6437
WORLD = {"n_uavs": 2, "map_size": 7, "n_buildings": 1, "max_small": 2, "max_big": 0, "episode_steps": 60}
CONFIG = {
    "train": {
        "n_envs": 2,
        "steps_per_update": 20,
        "buffer_size": 4000,
        "eval_episodes": 2,
        "checkpoint_every": 200,
    },
    "ddpg": {"batch_size": 32, "num_updates": 1, "critic_hidden": 16, "pol_hidden": 16},
    "world": WORLD,
}


def ports(first: int) -> list[str]:
    """Ray's per-node ports, all fixed (20000-20999) so that nothing collides with other tests."""
    names = ("node-manager", "object-manager", "metrics-export", "runtime-env-agent", "dashboard-agent-grpc")
    flags = [f"--{n}-port={first + i}" for i, n in enumerate(names)]
    flags += [f"--dashboard-agent-listen-port={first + 5}"]
    return [*flags, f"--min-worker-port={first + 10}", f"--max-worker-port={first + 39}"]


def start_node(name: str, flags: list[str], env: dict, mounts: tuple[Path, ...] = ()) -> subprocess.Popen:
    """``ray start --block`` in its own pid namespace (and mount namespace, with an empty
    tmpfs over each of ``mounts``): killing the returned process kills the whole node.
    Returns once the node says it is up; fails the test with its output otherwise."""
    setup = "".join(f"mount -t tmpfs none {m} && " for m in mounts)
    command = f"{setup}exec {RAY} start --block --node-ip-address=127.0.0.1 --num-cpus=1 "
    command += "--object-store-memory=80000000 --include-log-monitor=false " + " ".join(flags)
    node = subprocess.Popen(
        # setsid: a session of its own, so the node gets a machine's share of the CPU (autogroups)
        [
            "setsid",
            "unshare",
            "--user",
            "--map-root-user",
            "--mount",
            "--pid",
            "--fork",
            "--kill-child=SIGKILL",
        ]
        + ["sh", "-c", command],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    output = []
    for line in node.stdout:  # "Ray runtime started." once the node has registered
        output.append(line)
        if "Ray runtime started" in line:
            threading.Thread(target=node.stdout.read, daemon=True).start()  # keep its pipe drained
            return node
    node.kill()
    node.wait()
    pytest.fail(f"the {name} did not start:\n" + "".join(output[-5:]))


@pytest.fixture(scope="module")
def cluster():
    """(root, env, the second node's process, its scratch root); both nodes are killed at the end."""
    if subprocess.run(
        ["unshare", "--user", "--map-root-user", "--mount", "true"], capture_output=True
    ).returncode:
        pytest.skip("needs unshare with user and mount namespaces, for the node without a shared disk")
    root = Path(tempfile.mkdtemp(prefix="uvray", dir="/tmp"))  # short: Ray's socket paths are limited
    env = {
        **os.environ,
        "RAY_AUTH_MODE": "token",
        "RAY_AUTH_TOKEN": secrets.token_hex(16),
        "RAY_health_check_period_ms": "500",
        "RAY_health_check_timeout_ms": "500",
        "RAY_health_check_failure_threshold": "3",
        "RAY_USAGE_STATS_ENABLED": "0",
        "PYTHONPATH": str(Path(uavlds.__file__).parents[1]),
    }
    clean = {k: v for k, v in env.items() if k != "PYTHONPATH"}  # the second node: no checkout
    installed = subprocess.check_output(
        [sys.executable, "-c", "import uavlds; print(uavlds.__file__)"], cwd="/", env=clean, text=True
    )
    nodes = []
    try:
        head = [
            "--head",
            f"--port={GCS_PORT}",
            "--include-dashboard=false",
            "--ray-client-server-port=20390",
        ]
        head += [f"--temp-dir={root / 'h'}", *ports(20400)]
        nodes.append(start_node("head node", head, {**env, "UAVLDS_SCRATCH": str(root / "head-scratch")}))
        private = root / "n"  # inside the second node's tmpfs over root
        second = [f"--address=127.0.0.1:{GCS_PORT}", f"--temp-dir={private / 't'}"]
        second_env = {**clean, "UAVLDS_SCRATCH": str(private / "scratch")}
        nodes.append(
            start_node(
                "second node", [*second, *ports(20450)], second_env, (root, Path(installed.strip()).parent)
            )
        )
        yield root, env, nodes[1], private / "scratch"
    finally:
        for node in nodes:
            node.kill()
            node.wait()
        shutil.rmtree(root, ignore_errors=True)


def attempts(run: Path) -> list[dict]:
    path = run / "attempts.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


@pytest.mark.slow
def test_a_study_is_whole_on_the_driver_after_its_node_died(cluster):
    root, env, node, node_scratch = cluster
    config = root / "study.yaml"
    config.write_text(yaml.safe_dump(CONFIG))
    out = root / "study"
    argv = [
        sys.executable,
        "-m",
        "uavlds.cli",
        "compare",
        "--backend",
        "ray",
        "--address",
        f"127.0.0.1:{GCS_PORT}",
    ]
    argv += [
        "--algos",
        "ddpg",
        "--seeds",
        "2",
        "--budget",
        "1800",
        "--out",
        str(out),
        "--config",
        str(config),
    ]
    argv += ["--eval-episodes", "2"]
    driver = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    victim = None
    try:
        deadline = time.monotonic() + 240
        while victim is None and driver.poll() is None and time.monotonic() < deadline:
            for run in (out / "runs").glob("*") if (out / "runs").exists() else ():
                tries = attempts(run)  # on the driver's disk only once the node sent its files
                on_node = tries and tries[0]["dir"].startswith(str(node_scratch))
                if on_node and (run / "checkpoint.pt").exists() and not (run / "result.json").exists():
                    victim = run
            time.sleep(0.2)
        if victim is None:
            driver.kill()
            said = driver.communicate()[0]
            pytest.fail(f"no run of the second node had sent a checkpoint; the driver said:\n{said[-3000:]}")
        os.kill(node.pid, signal.SIGKILL)  # the node, all its processes, its disk: gone
        node.wait()
        log, _ = driver.communicate(timeout=240)
    finally:
        driver.kill()
    print(log)  # what the user saw (pytest -s, or with a failure)
    assert driver.returncode == 0, log[-3000:]
    readme = (out / "README.md").read_text()
    assert "| ddpg | 2 |" in readme and "no result yet" not in readme
    tries = attempts(victim)
    assert len(tries) == 2 and tries[0]["node"] != tries[1]["node"]
    assert tries[1]["dir"].startswith(str(root / "head-scratch"))
    assert 200 <= tries[1]["start_step"] < 1800  # resumed from the checkpoint the driver held
    rows = (victim / "train.csv").read_text().splitlines()[1:]
    assert [int(r.split(",")[1]) for r in rows] == list(range(1, 1800 // 120 * 2 + 1))  # every episode once
    for run in (out / "runs").glob("*"):
        result = json.loads((run / "result.json").read_text())
        assert result["env_steps"] == 1800 and result["code"]["hash"] == source_hash()
        assert all(a["code"] == source_hash() for a in attempts(run))
    assert f"{victim.name}: node " in log and "retrying from the driver's checkpoint" in log
    assert not any((root / "head-scratch").glob("*"))  # scratch is removed once the files are home
    # the same command again: nothing is retrained, nothing runs
    again = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "2 already finished; 0 to train" in again.stdout
    assert len(attempts(victim)) == 2


def test_files_are_written_atomically_in_order_and_stale_ones_go(tmp_path):
    src, dst = tmp_path / "src", tmp_path / "dst"
    (src / "buffer").mkdir(parents=True)
    (src / "buffer" / "rows_1.npz").write_bytes(b"a" * 10)
    (src / "checkpoint.pt").write_bytes(b"c")
    (src / ".lock").write_bytes(b"")
    (src / "x.tmp").write_bytes(b"half")
    files, now = changed_files(src, {}, limit_mb=1)
    assert set(files) == {"buffer/rows_1.npz", "checkpoint.pt"}  # no lock, no half-written file
    (dst / "buffer").mkdir(parents=True)
    (dst / "buffer" / "rows_0.npz").write_bytes(b"old")
    write_files(dst, files, list(now))
    assert set(manifest(dst)) == {"buffer/rows_1.npz", "checkpoint.pt"}  # the stale chunk went
    assert changed_files(src, now, limit_mb=1)[0] == {}  # nothing changed: nothing to send
    (src / "big.csv").write_bytes(b"x" * 2**20)
    with pytest.raises(ShipError, match="over the 0 MiB limit.*big.csv"):
        changed_files(src, now, limit_mb=0.5)


def test_what_ray_prints_to_the_driver_is_cut_to_one_line():
    import io

    from uavlds.learn.cluster import _Brief

    out = io.StringIO()
    brief = _Brief(out)
    brief.write(
        "ddpg_s1: node 94fa435f (10.0.0.7, vm), from step 0\n\x1b[33m(raylet)\x1b[0m Raylet is terminated."
    )
    brief.write(" Last 20 lines of the Raylet logs:\n    [state-dump] Event stats:\n\t(2) lagging\n\n")
    brief.write("ddpg_s1: its node died on node 94fa435f; retrying from the driver's checkpoint\n")
    assert out.getvalue().splitlines() == [
        "ddpg_s1: node 94fa435f (10.0.0.7, vm), from step 0",
        "Ray: Raylet is terminated. Last 20 lines of the Raylet logs:",
        "ddpg_s1: its node died on node 94fa435f; retrying from the driver's checkpoint",
    ]


def test_a_node_with_other_code_or_packages_says_what_differs():
    packages = pinned_packages()
    assert {"python", "torch", "numpy", "ray"} <= set(packages) and "pytest" not in packages
    assert node_problem(source_hash(), packages) is None
    assert "source hash" in node_problem("0" * 16, packages)
    why = node_problem(source_hash(), {**packages, "torch": "9.9"})
    assert why == f"other packages than the driver's: torch {packages['torch']} (driver 9.9)"


def test_every_job_of_a_study_carries_the_code_version(tmp_path):
    from tests.learn.test_study import args
    from uavlds.learn.study import plan

    jobs = plan(args(tmp_path))
    assert all(isinstance(j, Job) and j.code["hash"] == source_hash() for j in jobs)


def test_a_run_reserves_its_threads_and_a_gpu_only_on_cuda(tmp_path):
    from tests.learn.test_study import args
    from uavlds.learn.study import plan

    a = args(tmp_path)
    a.threads, a.device = 3, "cuda"
    (job, *_) = plan(a)
    assert job.device == "cuda" and task_resources(job) == {"num_cpus": 3, "num_gpus": 1}
    a.device = "cpu"
    assert task_resources(plan(a)[0]) == {"num_cpus": 3, "num_gpus": 0}


def test_an_address_where_no_head_answers_is_one_user_error(tmp_path):
    from tests.learn.test_study import args
    from uavlds.cli import UserError
    from uavlds.learn.cluster import RayBackend
    from uavlds.learn.study import plan

    with pytest.raises(UserError, match="--address 127.0.0.1:6498: no Ray head answers there"):
        next(RayBackend("127.0.0.1:6498").run(plan(args(tmp_path)), lambda: None))
