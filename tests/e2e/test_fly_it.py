"""The README's "fly it" recipe with real processes: ``sim-bridge world`` for fewer vehicles than
the bundle has agents, ``flightlink run`` per vehicle, ``flightlink replay`` and ``flightlink plot``
of its log.

The bundle is the scripted two-agent ferry of ``e2e_helpers``; only vehicle 0 (the ferry) flies,
agent 1 is absent. A short episode (40 steps, 20 s of vehicle time) keeps the test brief: it
checks that the policy runs, not that it delivers (``test_harness`` does that).
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from sitl_helpers import Watched, bin_path

from sim_bridge.eval import free_port, free_port_block

pytestmark = pytest.mark.slow


def flightlink(bundle: Path, base_port: int, world_port: int, fleet: str, log_dir: Path) -> Watched:
    return Watched(
        [bin_path("flightlink"), "run", "--bundle", str(bundle), "--vehicle", "0", "--fleet", fleet]
        + ["--connect", f"tcp:127.0.0.1:{base_port}", "--log-dir", str(log_dir)]
        + ["--zenoh-listen", f"tcp/127.0.0.1:{free_port()}", "--zenoh-connect", f"tcp/127.0.0.1:{world_port}"]
    )


def decisions(log_dir: Path) -> list[dict]:
    (run,) = log_dir.glob("*-v0-*")
    lines = (run / "decisions.jsonl").read_text().splitlines()
    return [r for r in map(json.loads, lines) if r.get("kind") == "decision"]


def replay_first_log(logs: Path, bundle: Path) -> subprocess.CompletedProcess:
    """``flightlink replay`` of vehicle 0's log in ``logs`` against ``bundle``."""
    cmd = [bin_path("flightlink"), "replay", str(next(logs.glob("*-v0-*"))), "--bundle", str(bundle)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def test_one_vehicle_of_a_two_agent_bundle_flies_the_policy(tmp_path: Path, ferry_bundle: Path) -> None:
    short = tmp_path / "short.yaml"
    short.write_text("episode_steps: 40\n")  # only this field replaces the bundle's world
    base, world_port = free_port_block(1), free_port()
    world = Watched(
        [bin_path("sim-bridge"), "world", "--bundle", str(ferry_bundle), "--world", str(short), "--n", "1"]
        + ["--speedup", "3", "--fleet", "fly1", "--base-port", str(base), "--ekf-ready-s", "2"]
        + ["--zenoh-listen", f"tcp/127.0.0.1:{world_port}"]
    )
    fl = None
    try:
        assert world.wait_line("vehicle 0:", 60), world.output
        assert "1 of the world's 2 UAVs fly (vehicles 1..1 absent)" in world.output
        fl = flightlink(ferry_bundle, base, world_port, "fly1", tmp_path / "logs")
        assert world.wait(150) == 0, world.output
        assert "episode finished" in world.output
        fl.wait(60)  # its vehicle is gone with the world server: the link closes
    finally:
        for w in (world, fl):
            if w is not None and w.proc.poll() is None:
                w.proc.kill()
                w.proc.wait(10)
    if "waiting for a world" in fl.output:  # started before the first snapshot reached it
        assert "world heard on uavlds/fly1/world/state" in fl.output
    ran = [r for r in decisions(tmp_path / "logs") if r.get("phase") == "running"]
    assert ran and all(r.get("action") is not None for r in ran), fl.output
    replay = replay_first_log(tmp_path / "logs", ferry_bundle)
    assert replay.returncode == 0 and "every decision is the same" in replay.stdout, replay.stdout
    run = next((tmp_path / "logs").glob("*-v0-*"))
    plot = subprocess.run(
        [bin_path("flightlink"), "plot", str(run)], capture_output=True, text=True, timeout=120
    )
    assert plot.returncode == 0 and (run / "flight.png").stat().st_size > 0, plot.stderr


def test_without_a_world_flightlink_says_so_once_and_replay_finds_nothing(
    tmp_path: Path, ferry_bundle: Path
) -> None:
    """The recipe's old mistake: vehicles and flightlink, no world server."""
    base = free_port_block(1)
    vehicles = Watched(
        [bin_path("sim-bridge"), "vehicles", "--n", "1", "--speedup", "3", "--base-port", str(base)]
        + ["--ekf-ready-s", "2"]
    )
    fl = None
    try:
        assert vehicles.wait_line("vehicle 0:", 60), vehicles.output
        fl = Watched(
            [
                bin_path("flightlink"),
                "run",
                "--bundle",
                str(ferry_bundle),
                "--vehicle",
                "0",
                "--fleet",
                "noworld",
            ]
            + [
                "--connect",
                f"tcp:127.0.0.1:{base}",
                "--log-dir",
                str(tmp_path / "logs"),
                "--max-decisions",
                "8",
            ]
            + ["--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"]
        )
        assert fl.wait(180) == 0, fl.output
    finally:
        for w in (vehicles, fl):
            if w is not None and w.proc.poll() is None:
                w.proc.terminate()
                w.proc.wait(20)
    assert fl.output.count("waiting for a world") == 1, fl.output
    assert "8 decisions, 0 by the policy (no world server was heard)" in fl.output
    assert "uavlds/noworld/world/state" in fl.output
    assert {r["phase"] for r in decisions(tmp_path / "logs")} == {"no_world"}
    replay = replay_first_log(tmp_path / "logs", ferry_bundle)
    assert replay.returncode == 1, replay.stdout + replay.stderr
    assert "replayed 0 decisions" in replay.stdout and "no_world 8" in replay.stdout
    assert "every decision is the same" not in replay.stdout
