"""``sim-bridge eval`` end to end: real processes, real MAVLink, real Zenoh, real JSBSim.

The flown bundle is the scripted ferry of ``e2e_helpers`` on its easy world (2 UAVs, a 7 x 7
map, two small boxes hanging 1 u above their hub): it ships both boxes in every kinematic
episode, so a flight that delivers nothing means the chain is broken somewhere (frames,
setpoints, the world server's cargo rules or its snapshots, flightlink's observation). The
delivery assertion can still fail on a healthy chain if the machine is so loaded that
flightlink misses most decisions (its decision deadline turns them into hover), which is why
the speed-up is a modest 10.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import psutil
import pytest
from e2e_helpers import EASY_WORLD, write_world
from sitl_helpers import Watched, bin_path

pytestmark = pytest.mark.slow


def watched(args: list[str]) -> Watched:
    """``sim-bridge eval ARGS`` as a watched subprocess (its lines and descendants collected)."""
    return Watched([bin_path("sim-bridge"), "eval", *args])


def flightlinks(w: Watched) -> list[psutil.Process]:
    return [p for p in w.descendants() if "flightlink" in " ".join(p.cmdline())]


def test_boxes_are_delivered_through_the_whole_chain(tmp_path: Path, ferry_bundle: Path) -> None:
    out = tmp_path / "report"
    w = watched(["--bundle", str(ferry_bundle), "--episodes", "1", "--speedup", "10", "--out", str(out)])
    try:
        assert w.wait_line("episode 0: running", 180), w.output
        assert len(flightlinks(w)) == EASY_WORLD.n_uavs, w.output  # one process per vehicle
        code = w.wait(240)
    finally:
        w.close()
    assert code == 0, w.output
    doc = json.loads((out / "metrics.json").read_text())
    flown = doc["per_episode"]["jsbsim"]
    assert flown["small_delivered"][0] >= 1, w.output
    assert doc["per_episode"]["kinematic"]["small_delivered"][0] == 2
    assert doc["problems"] == []
    table = (out / "table.txt").read_text()
    assert "kinematic (1 ep)" in table and "jsbsim (1 ep)" in table and "safety interventions" in table
    assert "Score retained: " in table and "mean over 16 draws" in table
    assert len(doc["kinematic_draws"]) == 16
    for name in ("top_view.png", "trajectory_3d.png", "tracks.npz"):
        assert (out / name).stat().st_size > 1000, name
    runs = sorted((out / "logs").glob("*-v*-*"))
    assert len(runs) == EASY_WORLD.n_uavs
    for run in runs:
        assert (run / "mavlink.tlog").stat().st_size > 0
        kinds = [json.loads(line)["kind"] for line in (run / "decisions.jsonl").read_text().splitlines()]
        assert kinds[0] == "header" and kinds[-1] == "summary" and "decision" in kinds
    assert w.pids, "no child processes were seen"
    assert w.left_alive() == []


def test_a_flightlink_killed_mid_episode_is_reported_and_everything_stops(
    tmp_path: Path, ferry_bundle: Path
) -> None:
    out = tmp_path / "report"
    args = ["--bundle", str(ferry_bundle), "--episodes", "3", "--speedup", "10", "--out", str(out)]
    w = watched(args)
    try:
        assert w.wait_line("episode 0: running", 180), w.output
        (victim,) = [p for p in flightlinks(w) if "--vehicle 1 " in " ".join(p.cmdline()) + " "]
        victim.kill()
        code = w.wait(60)  # no hang: the harness notices within a fraction of a second
    finally:
        w.close()
    assert code == 1, w.output
    assert f"flightlink vehicle 1 (pid {victim.pid}) was killed by SIGKILL" in w.output, w.output
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["problems"] and "killed by SIGKILL" in doc["problems"][0]
    assert doc["results"]["kinematic"]["episodes"] == 3
    assert w.left_alive() == []


def test_sigint_stops_the_run_and_every_process(tmp_path: Path, ferry_bundle: Path) -> None:
    out = tmp_path / "report"
    w = watched(["--bundle", str(ferry_bundle), "--episodes", "3", "--speedup", "10", "--out", str(out)])
    try:
        assert w.wait_line("episode 0: running", 180), w.output
        assert flightlinks(w)
        w.proc.send_signal(signal.SIGINT)
        code = w.wait(60)
    finally:
        w.close()
    assert code == 130, w.output
    assert "interrupted" in w.output
    assert w.left_alive() == []


@pytest.mark.parametrize("airframe", ["ardupilot", "ardupilot-json", "px4"])
def test_sitl_airframes_say_how_to_get_the_binary(
    tmp_path: Path, ferry_bundle: Path, airframe: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """No SITL binary on this machine (PATH emptied to be sure): one line saying how to build it."""
    monkeypatch.setenv("PATH", str(tmp_path))
    proc = subprocess.run(
        [sys.executable, "-m", "sim_bridge.cli", "eval", "--bundle", str(ferry_bundle)]
        + ["--airframe", airframe, "--out", str(tmp_path / "r")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    autopilot = "PX4" if airframe == "px4" else "ArduPilot"
    assert f"{autopilot} SITL binary not found. Build it with" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_options_that_do_not_fit_the_bundle_are_refused(tmp_path: Path, ferry_bundle: Path) -> None:
    import dataclasses

    from sim_bridge.eval import EvalError, bundle_world

    with pytest.raises(EvalError, match="--n-vehicles 5: the bundle has 2 actors"):
        bundle_world(ferry_bundle, None, 5)
    other = write_world(tmp_path / "w.yaml", dataclasses.replace(EASY_WORLD, dt_s=0.25))
    with pytest.raises(EvalError, match="dt_s = 0.25, but the bundle was trained with 0.5"):
        bundle_world(ferry_bundle, other, None)
    shorter = tmp_path / "s.yaml"
    shorter.write_text("episode_steps: 40\n")  # only this field changes: the rest is the bundle's world
    world = bundle_world(ferry_bundle, shorter, 2)
    assert world == dataclasses.replace(EASY_WORLD, episode_steps=40)


def test_the_harness_imports_neither_torch_nor_flightlink() -> None:
    code = (
        "import sys, sim_bridge.cli, sim_bridge.eval, sim_bridge.world_server, sim_bridge.vehicles;"
        "import policy_export.bundle, uavlds.evaluation, uavlds.render;"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('torch', 'flightlink')];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_interventions_are_counted_per_episode_window(tmp_path: Path) -> None:
    from sim_bridge.eval import interventions, interventions_table

    def rec(t: float, phase: str, overrides: list[str]) -> str:
        return json.dumps(
            {"kind": "decision", "t_s": t, "phase": phase, "overrides": overrides}, separators=(",", ":")
        )

    for v, lines in enumerate(
        (
            [
                rec(1.0, "running", ["separation"]),
                rec(5.0, "staging", ["geofence"]),
                rec(12.0, "running", []),
            ],
            [
                rec(2.0, "running", ["separation", "accel"]),
                rec(15.0, "running", ["keepout"]),
                '{"kind":"deci',
            ],
        )
    ):
        run = tmp_path / f"f-v{v}-x"
        run.mkdir()
        (run / "decisions.jsonl").write_text("\n".join(lines) + "\n")
    counts = interventions(tmp_path, [(0.0, 4.0), (10.0, 20.0)])
    assert counts["total"].tolist() == [3, 1]
    assert counts["separation"].tolist() == [2, 0] and counts["keepout"].tolist() == [0, 1]
    assert "geofence" not in counts  # staging decisions are not the policy's
    assert "2.0" in interventions_table(counts)


def test_a_study_flown_in_parts_resumes_and_sums_up_as_one_run(tmp_path: Path, ferry_bundle: Path) -> None:
    """Two parts of one episode each (``--stop-after 1``, then ``--resume``): the second flies only
    episode 1, keeps episode 0 as the first part wrote it, and writes the tables over both."""
    out = tmp_path / "study"
    world = write_world(tmp_path / "short.yaml", dataclasses.replace(EASY_WORLD, episode_steps=20))
    args = ["--bundle", str(ferry_bundle), "--episodes", "2", "--speedup", "10", "--config", str(world)]
    args += ["--out", str(out)]
    first = watched([*args, "--stop-after", "1"])
    assert first.wait(120) == 0, first.output
    part1 = json.loads((out / "metrics.json").read_text())
    assert len(part1["per_episode"]["jsbsim"]["score"]) == 1
    assert "episode 1: running" not in first.output

    second = watched([*args, "--resume"])
    assert second.wait(120) == 0, second.output
    assert "episode 1: running" in second.output and "episode 0: running" not in second.output
    doc = json.loads((out / "metrics.json").read_text())
    flown = doc["per_episode"]["jsbsim"]
    assert len(flown["score"]) == 2 and flown["score"][0] == part1["per_episode"]["jsbsim"]["score"][0]
    kinematic = [
        {k: v for k, v in d["per_episode"]["kinematic"].items() if k != "wall_s_per_episode"}
        for d in (part1, doc)
    ]
    assert kinematic[0] == kinematic[1]  # the same K worlds, the same draws
    assert [p["episodes_flown"] for p in doc["parts"]] == [[0], [1]]
    assert len(doc["safety_interventions"]["total"]) == 2 and doc["decision_stats"]["decisions"] > 0
    assert "jsbsim (2 ep)" in (out / "table.txt").read_text()
    assert len({p["fleet"] for p in doc["parts"]}) == 2  # both parts' logs are kept
    assert all(any((out / "logs").glob(f"{p['fleet']}-v*")) for p in doc["parts"])

    # resumed from episodes copied without their logs (as from reports/fidelity): part 1's
    # interventions are unknown, not zero, and the table says over which episodes it counted
    for folder in (out / "logs").glob(f"{doc['parts'][0]['fleet']}-v*"):
        shutil.rmtree(folder)
    again = watched([*args, "--resume"])
    assert again.wait(120) == 0, again.output
    kept = json.loads((out / "metrics.json").read_text())["safety_interventions"]
    assert kept["total"][0] is None and kept["total"][1] == doc["safety_interventions"]["total"][1]
    assert "over the 1 of 2 episodes whose logs are here" in (out / "table.txt").read_text()

    from sim_bridge.eval import EvalError
    from sim_bridge.eval.study import STUDY, Study

    asked = json.loads((out / STUDY).read_text())["identity"]
    with pytest.raises(EvalError, match="another seed"):  # a resumed run must ask the same study
        Study(out, {**asked, "seed": 7}).open(resume=True)


def test_a_study_names_its_autopilot_tuning_unless_stock(tmp_path: Path) -> None:
    """Studies flown before the velocity-response tuning existed flew stock autopilots and
    have no ``autopilot_tuning``: a stock run still resumes them, a tuned one is another study."""
    from sim_bridge.eval.study import identity, sitl_tuning

    (tmp_path / "manifest.json").write_text("{}")

    def ident(airframe: str, tuning: str | None = None) -> dict:
        args = argparse.Namespace(
            airframe=airframe, tuning=tuning, seed=0, episodes=1, flightlink_config=None
        )
        return identity(args, tmp_path, {})

    assert sitl_tuning(argparse.Namespace(airframe="jsbsim", tuning=None)) is None
    assert ident("ardupilot-json")["autopilot_tuning"] == "tracking"  # ArduPilot's default
    assert "autopilot_tuning" not in ident("ardupilot", "stock")
    # PX4's default is tracking too (since flightlink's floor follows the rangefinder)
    assert ident("px4")["autopilot_tuning"] == "tracking"
    assert "autopilot_tuning" not in ident("px4", "stock")
    assert ident("px4", "tracking")["autopilot_tuning"] == "tracking"
    assert "autopilot_tuning" not in ident("jsbsim")
