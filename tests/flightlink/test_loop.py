"""The decision loop against the scripted autopilot (fast, no JSBSim): vehicle clock, policy
failures -> hover, MAVLink garbage, the CLI's one-line errors, a wrong bundle refused."""

from __future__ import annotations

import collections
import json
import math
import subprocess
import threading
from pathlib import Path

import numpy as np
import pytest
from flhelpers import BIN, StandInWorld, fly_here, free_port, records, start_pilot, wait_for

from flightlink.config import SafetyConfig
from flightlink.loop import staging_waypoint
from flightlink.policy import Policy
from flightlink.safety import Fence, check_move
from flightlink.scripted import PX4_OFFBOARD, Script
from policy_export.bundle import write_manifest

pytestmark = pytest.mark.usefixtures("compiled_kernels")


def fly_and_log(tmp_path: Path, bundle: Path, fleet: str, n: int = 10) -> Path:
    """Fly ``n`` decisions against the scripted pilot and a running stand-in world; the log folder."""
    port, pilot = start_pilot(Script(step_ms=50, period_wall_s=0.005))
    world = StandInWorld(fleet, 1)
    world.phase = "running"
    try:
        fly_here(tmp_path, bundle, port, world, n)
    finally:
        pilot.terminate()
        world.close()
    (run,) = (tmp_path / "logs").iterdir()
    return run


def test_the_state_is_published_between_decisions(tmp_path: Path, bundle3: Path) -> None:
    """Peers hear our state every ``zenoh.state_period_s`` of vehicle time (0.1 s), not only at
    the decisions (0.5 s apart), so the state they decide on is never a whole period old; with
    a period longer than a decision's, only the decisions publish. The scripted clock runs at
    2.5x real time here, one position sample (20 Hz) per 20 ms pump of the loop."""
    for period, at_least in ((0.1, 3), (10.0, 1)):
        port, pilot = start_pilot(Script(step_ms=50, period_wall_s=0.02))
        world = StandInWorld(f"between{at_least}", 1)
        world.phase = "running"
        try:
            zenoh = {"connect": [world.endpoint], "state_period_s": period}
            fly_here(tmp_path / str(period), bundle3, port, world, 8, zenoh=zenoh)
            assert wait_for(lambda w=world: len({s.seq for s in w.history}) >= 7, 10)
        finally:
            pilot.terminate()
            world.close()
        times = [s.time_s for s in world.history]
        assert times == sorted(times) and len(set(times)) == len(times)
        per_seq = collections.Counter(s.seq for s in world.history)
        full = [per_seq[q] for q in range(1, 7)]  # decisions 1..6: whole periods before each
        if at_least == 1:
            assert full == [1] * 6, per_seq
        else:
            assert min(full) >= at_least, per_seq


def test_decisions_follow_the_vehicle_clock(tmp_path: Path, bundle3: Path) -> None:
    """The scripted clock runs 10x real time (50 ms of vehicle time per 5 ms): one decision per
    multiple of dt_s = 0.5 s of vehicle time, on it unless the process stalled (then the first
    sample after it, and wholly missed multiples are counted); MAVLink garbage is counted."""
    port, pilot = start_pilot(Script(step_ms=50, period_wall_s=0.005, garbage_every=30))
    world = StandInWorld("clock", 1)
    world.phase = "running"
    try:
        summary = fly_here(tmp_path, bundle3, port, world, 30)
    finally:
        pilot.terminate()
        world.close()
    ts = [r["t_s"] for r in records(tmp_path) if r.get("kind") == "decision"]
    assert len(ts) == 30
    on_tick = [abs(t / 0.5 - round(t / 0.5)) < 1e-9 for t in ts]
    assert sum(on_tick) >= 15, ts  # a loaded test machine stalls the process now and then
    multiples = math.floor(ts[-1] / 0.5 + 1e-9) - math.ceil(ts[0] / 0.5 - 1e-9) + 1
    assert len(ts) + summary["decisions"].get("skipped_ticks", 0) == multiples, ts
    assert summary["link"]["bad_data"] > 0
    assert summary["decisions"]["phase_running"] == 30


def test_policy_failure_and_missed_deadline_become_hover(tmp_path: Path, bundle3: Path, monkeypatch) -> None:
    """A policy that raises every third call (the one stand-in here: an ONNX model cannot be
    made to raise on cue) and a deadline no decision can meet: hover, counted, flying on."""
    real = Policy.decide
    calls = {"n": 0}

    def flaky(self, obs):
        calls["n"] += 1
        if calls["n"] % 3 == 0:
            raise RuntimeError("inference failed")
        return real(self, obs)

    monkeypatch.setattr(Policy, "decide", flaky)
    port, pilot = start_pilot(Script(step_ms=50, period_wall_s=0.005))
    world = StandInWorld("fail", 1)
    world.phase = "running"
    try:
        summary = fly_here(tmp_path, bundle3, port, world, 12, safety={"decision_deadline_wall_ms": 1e-6})
    finally:
        pilot.terminate()
        world.close()
    d = summary["decisions"]
    assert d["safety_policy_error"] == 4
    assert d["safety_deadline"] == 8  # every decision whose policy ran was too late
    recs = [r for r in records(tmp_path) if r.get("kind") == "decision"]
    assert all(r["vel_enu"] == [0.0, 0.0, 0.0] for r in recs)
    assert sum("inference failed" in r.get("error", "") for r in recs) == 4


def test_wrong_layout_bundle_is_refused_at_start(tmp_path: Path, bundle3_copy: Path) -> None:
    manifest = bundle3_copy / "manifest.json"
    m = json.loads(manifest.read_text())
    m["layout"]["hash"] = "0" * 64
    write_manifest(bundle3_copy, m)  # re-hashed: the layout check, not the manifest hash, refuses it
    port = free_port()  # nothing listens: the bundle must be refused before any connection
    out = subprocess.run(
        [str(BIN / "flightlink"), "run", "--bundle", str(bundle3_copy), "--connect", f"tcp:127.0.0.1:{port}",
         "--vehicle", "0", "--fleet", "x", "--log-dir", str(tmp_path)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 2
    assert "observation layout mismatch" in out.stderr and "Traceback" not in out.stderr
    assert out.stderr.count("\n") == 1


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--vehicle", "7"], "vehicle 7 has no actor in this bundle"),
        (["--vehicle", "0", "--connect", "serial:/dev/ttyS0"], "link.connect: 'serial:/dev/ttyS0' is not"),
        (
            ["--vehicle", "0", "--connect", "tcp:127.0.0.1:99999"],
            "link.connect: 'tcp:127.0.0.1:99999' is not",
        ),
        (["--vehicle", "0", "--connect", ""], "link.connect: '' is not"),
        (["--vehicle", "0", "--config", "/nonexistent.yaml"], "cannot read fleet config"),
    ],
)
def test_user_errors_are_one_line(tmp_path: Path, bundle3: Path, args: list[str], message: str) -> None:
    cmd = [
        str(BIN / "flightlink"),
        "run",
        "--bundle",
        str(bundle3),
        "--fleet",
        "x",
        "--log-dir",
        str(tmp_path),
    ]
    out = subprocess.run(cmd + args, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out.stderr
    assert message in out.stderr and "Traceback" not in out.stderr
    assert not list(tmp_path.iterdir())  # a failed start leaves no log folder with only a header


def test_replay_cli_reports_differences(tmp_path: Path, bundle3: Path) -> None:
    """Replaying the log of a flight: identical (exit 0); a log whose recorded actions were
    changed: the differing decisions listed (exit 1)."""
    run = fly_and_log(tmp_path, bundle3, "replay")
    replay = [str(BIN / "flightlink"), "replay", str(run), "--bundle", str(bundle3)]
    same = subprocess.run(replay, capture_output=True, text=True, timeout=60)
    assert same.returncode == 0, same.stderr
    assert "replayed 10 decisions" in same.stdout and "every decision is the same" in same.stdout

    lines = (run / "decisions.jsonl").read_text().splitlines()
    tampered = []
    for line in lines:
        r = json.loads(line)
        if r.get("kind") == "decision" and r["seq"] in (3, 7):
            r["action"] = (r["action"] + 1) % 7
        tampered.append(json.dumps(r))
    (run / "decisions.jsonl").write_text("\n".join(tampered) + "\n")
    other = subprocess.run(replay, capture_output=True, text=True, timeout=60)
    assert other.returncode == 1 and "2 decisions differ" in other.stdout, other.stdout
    rows = [r for r in (line.split() for line in other.stdout.splitlines()) if len(r) == 4 and r[0].isdigit()]
    assert [int(r[0]) for r in rows] == [3, 7]


def test_px4_sequence_streams_before_offboard(tmp_path: Path, bundle3: Path) -> None:
    """PX4: setpoints stream for over a second before OFFBOARD (the scripted PX4 refuses
    earlier), then arm, climb on the position setpoint, fly; exit switches to AUTO.LOITER."""
    port, pilot = start_pilot(Script(step_ms=50, period_wall_s=0.005, px4=True))
    world = StandInWorld("px4", 1)
    try:
        summary = fly_here(
            tmp_path, bundle3, port, world, 5, link={"connect": f"tcp:127.0.0.1:{port}", "autopilot": "px4"}
        )
    finally:
        pilot.terminate()
        world.close()
    assert summary["decisions"]["decisions"] == 5
    events = [r["what"] for r in records(tmp_path) if r.get("kind") == "event"]
    assert events == ["airborne", "world", "exit"]  # the world heard once per episode


def test_px4_left_disarmed_in_offboard_is_switched_to_loiter_first(tmp_path: Path, bundle3: Path) -> None:
    """Disarmed in OFFBOARD with no setpoint stream (an earlier run's), PX4's arming checks never
    pass (real PX4 v1.15: 70 s and more); flightlink switches it to AUTO.LOITER, then flies."""
    port, pilot = start_pilot(Script(step_ms=50, period_wall_s=0.005, px4=True, start_mode=PX4_OFFBOARD))
    world = StandInWorld("px4off", 1)
    try:
        link = {"connect": f"tcp:127.0.0.1:{port}", "autopilot": "px4", "ready_timeout_s": 20.0}
        summary = fly_here(tmp_path, bundle3, port, world, 5, link=link)
    finally:
        pilot.terminate()
        world.close()
    assert summary["decisions"]["decisions"] == 5


def test_world_server_gone_means_hold(tmp_path: Path, bundle3: Path) -> None:
    """When the world snapshots stop, the policy stops too: hold (position setpoints) where
    the hold began, however the vehicle drifts (here 1 m/s north), not wherever it is now."""
    port, pilot = start_pilot(Script(step_ms=50, period_wall_s=0.005, drift_north_m_per_s=1.0))
    world = StandInWorld("gone", 1)
    world.phase = "running"
    stopper = threading.Timer(1.5, world.close)
    stopper.start()
    try:
        summary = fly_here(tmp_path, bundle3, port, world, 60, safety={"world_timeout_s": 2.0})
    finally:
        stopper.cancel()
        pilot.terminate()
        world.close()
    phases = [r["phase"] for r in records(tmp_path) if r.get("kind") == "decision"]
    assert "running" in phases and phases[-1] == "world_lost"
    first_lost = phases.index("world_lost")
    assert set(phases[first_lost:]) == {"world_lost"}
    lost = [r for r in records(tmp_path) if r.get("phase") == "world_lost"]
    assert all(r["setpoint"]["type_mask"] == 3576 for r in lost)
    assert summary["decisions"]["phase_world_lost"] == len(lost)
    assert lost[-1]["pos_enu"][1] - lost[0]["pos_enu"][1] > 0.1  # it drifted north (ENU y), u
    assert all(r["setpoint"]["ned"] == lost[0]["setpoint"]["ned"] for r in lost)


def test_a_rangefinder_nearer_than_the_estimate_raises_the_floor_in_the_loop(
    tmp_path: Path, bundle3: Path
) -> None:
    """The scripted vehicle's rangefinder reads 0.3 m whatever its altitude: every running
    decision raises the fence's floor by the gap, and the vehicle is held up, never sent down.
    Without a rangefinder the fence stays plain."""
    logs = {}
    for name, reading in (("near", 0.3), ("none", None)):
        port, pilot = start_pilot(Script(step_ms=50, period_wall_s=0.01, rangefinder_m=reading))
        world = StandInWorld(f"floor{name}", 1)
        world.phase = "running"
        try:
            summary = fly_here(tmp_path / name, bundle3, port, world, 10)
        finally:
            pilot.terminate()
            world.close()
        running = [
            r for r in records(tmp_path / name) if r.get("kind") == "decision" and r["phase"] == "running"
        ]
        logs[name] = (summary, running)
    summary, running = logs["near"]
    assert len(running) == 10 and summary["rangefinder_floor"]["used"] >= 5
    lifted = [r for r in running if r.get("floor_lift_u", 0) > 0]
    assert len(lifted) >= 8
    for r in lifted:  # the gap: the estimated height over the ground less 0.3 m, capped at 2 u
        assert r["floor_lift_u"] == pytest.approx(min(r["pos_enu"][2] - 0.15, 2.0), abs=0.01)
        assert r["vel_enu"][2] >= 0.0
    summary, running = logs["none"]
    assert summary["rangefinder_floor"] == {} and not any("floor_lift_u" in r for r in running)


def test_speed_and_acceleration_limits_in_the_loop(tmp_path: Path, steer2: Path) -> None:
    """Moves at 1 u/s against a 0.4 u/s limit and a 0.2 u/s^2 slew: both rules fire, the
    commanded velocity ramps up by at most 0.1 u/s per 0.5 s decision and never exceeds 0.4."""
    port, pilot = start_pilot(Script(step_ms=50, period_wall_s=0.005))
    world = StandInWorld("limits", 1)
    world.phase = "running"
    world.hubs = ((1.0, 0.0, 0.0), (0.0, 0.0, 0.0))  # the steering bundle: forward
    try:
        limits = {"max_speed_u_per_s": 0.4, "max_accel_u_per_s2": 0.2}
        summary = fly_here(tmp_path, steer2, port, world, 12, safety=limits)
    finally:
        pilot.terminate()
        world.close()
    recs = [r for r in records(tmp_path) if r.get("kind") == "decision" and r["phase"] == "running"]
    speeds = [r["vel_enu"][0] for r in recs]
    assert all(r["action"] == 1 for r in recs)
    assert max(speeds) <= 0.4 + 1e-6 and speeds[-1] == pytest.approx(0.4, abs=1e-6)
    assert all(b - a <= 0.1 + 1e-6 for a, b in zip(speeds, speeds[1:]))
    assert summary["decisions"]["safety_accel"] >= 3 and summary["decisions"]["safety_speed"] >= 3


def test_a_sampling_bundle_draws_its_moves_and_replays_them_exactly(
    tmp_path: Path, bundle3_sampling: Path
) -> None:
    """A bundle exported with action_selection 'sample': flightlink logs each decision's draw u,
    the moves follow the policy's distribution, and replay reproduces every one from its u."""
    import numpy as np

    from uavlds.layout import sample_moves

    bundle = bundle3_sampling
    policy = Policy(bundle, 1)
    assert policy.sampled
    obs = np.zeros(policy.bundle.layout.size, np.float32)
    draws = [policy.decide(obs) for _ in range(3000)]
    logits = draws[0].logits.astype(np.float64)
    p = np.exp(logits - logits.max())
    p /= p.sum()
    freq = np.bincount([d.action for d in draws], minlength=7) / len(draws)
    assert np.all(np.abs(freq - p) < 4 * np.sqrt(p * (1 - p) / len(draws)) + 1e-3), (freq, p)
    assert all(d.action == sample_moves(d.logits[None], np.array([d.u]))[0] for d in draws[:50])

    run = fly_and_log(tmp_path, bundle, "sampled")
    decisions = [r for r in records(tmp_path) if r.get("kind") == "decision"]
    assert len(decisions) == 10 and all(0 <= r["u"] < 1 for r in decisions)
    replay = subprocess.run(
        [str(BIN / "flightlink"), "replay", str(run), "--bundle", str(bundle)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert replay.returncode == 0 and "every decision is the same" in replay.stdout, replay.stdout


def test_staging_flies_over_a_building_between_a_low_vehicle_and_its_spawn_point() -> None:
    """A vehicle parked low 0.46 u west of a building, its spawn point beyond it (ardupilot-default-
    backup, before episode 5): keep-out refuses the straight line, so staging climbs first
    (straight up, which keep-out lets it), then on over the roof; a spawn point beside a
    wall is flown to directly."""
    cfg = SafetyConfig()
    building = np.array(((-3.5, -3.5, 0.0, -2.5, -2.5, 1.591),))
    pos, target = np.array((-3.96, -3.17, 0.5)), np.array((1.332, -1.605, 1.972))
    fence = Fence.from_world(4.5, 10.0, 0.5)

    def staged(aim: np.ndarray, at: np.ndarray) -> np.ndarray:
        move = (aim - at) / np.linalg.norm(aim - at)
        return check_move(at, move, np.zeros(3), 0.5, 0.5, fence, building, np.zeros((0, 3)), cfg).vel

    assert not np.any(staged(target, pos))  # the straight line: hover
    up = staging_waypoint(pos, target, building, cfg.keepout_margin_u)
    assert up[:2] == pytest.approx(pos[:2]) and up[2] > 1.591 + cfg.keepout_margin_u
    assert staged(up, pos)[2] > 0.5
    above = np.array((-3.96, -3.17, up[2] - 0.1))
    over = staging_waypoint(above, target, building, cfg.keepout_margin_u)
    assert over == pytest.approx(target)  # from up there the straight line clears the roof
    assert staged(over, above)[0] > 0.5
    low = np.array((0.5, -3.0, 0.6))  # a low spawn point beyond: level over the roof, then down
    level = staging_waypoint(np.array((-3.96, -3.0, 2.0)), low, building, cfg.keepout_margin_u)
    assert level[:2] == pytest.approx(low[:2]) and level[2] > 1.591 + cfg.keepout_margin_u
    beside = np.array((-3.7, -3.0, 1.0))  # 0.2 u west of the wall, in its margin
    assert staging_waypoint(np.array((-4.0, 1.0, 1.0)), beside, building, 0.25) == pytest.approx(beside)
