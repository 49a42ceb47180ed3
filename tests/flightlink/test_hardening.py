"""Nothing on the network or the link hangs, blinds or steers a vehicle (issue 22, items 1-5).

Against the scripted autopilot (its own process, faults injected on cue) with real Zenoh
sessions: a forged peer at 3e38 u/s, position telemetry switched off while HEARTBEAT goes on,
NaN positions and a vehicle clock that jumps, a forged world, unsigned and replayed payloads,
an unauthenticated fleet beyond loopback.
"""

from __future__ import annotations

import json
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from flhelpers import BIN, CTX, Flightlink, StandInWorld, fly_here, free_port, records, start_pilot, wait_for

from flightlink.config import SafetyConfig, ZenohConfig
from flightlink.mavlink_session import TELEMETRY
from flightlink.peers import FleetLink
from flightlink.plausibility import Bounds, state_problem, world_problem
from flightlink.safety import Fence, check_move
from flightlink.scripted import Script
from uavlds import wire
from uavlds.config import WorldConfig

pytestmark = pytest.mark.usefixtures("compiled_kernels")

FORGED = dict(pos=(0.5, 0.0, 3.0), vel=(3e38, -3e38, 3e38))
"""The audit's forged peer: in the world, at ~5e38 u/s."""


def forge_state(vid: int, seq: int, pos=FORGED["pos"], vel=FORGED["vel"], **kw) -> wire.VehicleState:
    return wire.VehicleState(vid, seq, 1.0 + seq, pos, vel, 0, **kw)


def zero_velocity(ev) -> bool:
    return ev[0] == "setpoint" and ev[2][0] == 3527 and ev[2][4:] == (0.0, 0.0, 0.0)


def drain(events) -> list:
    out = []
    while not events.empty():
        out.append(events.get())
    return out


# ---------------------------------------------------------------------------------------------
# Item 1: a forged peer state cannot hang the decision loop
# ---------------------------------------------------------------------------------------------


def test_safety_layer_is_bounded_for_the_forged_peer() -> None:
    """The forged peer's velocity (which made predict_tracks loop for ~1e40 steps) gives a
    finite move within the limits at once; a NaN peer is ignored."""
    cfg = SafetyConfig()
    fence = Fence.from_world(10.0, 10.0, cfg.fence_margin_u)
    peers = np.array([FORGED["pos"], (np.nan, 0.0, 3.0)])
    peer_vel = np.array([FORGED["vel"], (0.0, 0.0, 0.0)])
    out = check_move(
        np.array((0.0, 0.0, 3.0)), np.array((1.0, 0.0, 0.0)), np.zeros(3), 0.5, 0.5, fence, np.zeros((0, 6)),
        peers, cfg, peer_vel=peer_vel, own_vel=np.zeros(3),
    )  # fmt: skip
    assert np.all(np.isfinite(out.vel)) and np.linalg.norm(out.vel) <= cfg.max_speed_u_per_s + 1e-6
    assert "separation" in out.interventions  # the peer 0.5 u ahead, coming at us: the move is refused


def test_forged_peer_is_dropped_and_flightlink_keeps_deciding(tmp_path: Path, bundle3: Path) -> None:
    """A real `flightlink run` process hears forged states of vehicle 1 at 3e38 u/s (and with an
    absurd timestamp, and from an id outside the fleet) throughout its flight: it drops and
    counts them, decides all its decisions, and stops on SIGTERM. Before the fix it never
    returned from its first decision with the forged peer (the wait below timed out)."""
    port, pilot = start_pilot(Script(step_ms=50, period_wall_s=0.005))
    world = StandInWorld("forged", 3)
    world.phase = "running"
    stop = threading.Event()

    def forge() -> None:
        seq = 0
        while not stop.is_set():
            seq += 1
            world.put(wire.vehicle_state_key("forged", 1), forge_state(1, seq).encode())
            world.put(wire.vehicle_state_key("forged", 7), forge_state(7, seq, vel=(0.0, 0.0, 0.0)).encode())
            bad_time = bytearray(forge_state(2, seq, vel=(0.0, 0.0, 0.0)).encode())
            bad_time[10:18] = np.float64(1e300).tobytes()  # vehicle time 1e300 s
            world.put(wire.vehicle_state_key("forged", 2), bytes(bad_time))
            time.sleep(0.01)

    forger = threading.Thread(target=forge, daemon=True)
    forger.start()
    fl = Flightlink(bundle3, f"tcp:127.0.0.1:{port}", 0, "forged", tmp_path, [
        *world.zenoh_args(0), "--max-decisions", "40"])  # fmt: skip
    try:
        rc, out, err = fl.wait(120)
    finally:
        stop.set()
        forger.join(2)
        fl.close()
        pilot.terminate()
        world.close()
    assert rc == 0, err
    assert "Traceback" not in err and "40 decisions" in out
    summary = fl.records()[-1]
    assert summary["kind"] == "summary"
    zenoh = summary["zenoh"]
    assert zenoh["state_implausible"] > 10 and zenoh["state_malformed"] > 10, zenoh  # speed, id 7; time
    assert "state_ok" not in zenoh
    decisions = [r for r in fl.records() if r.get("kind") == "decision"]
    assert all(r["peer_ages_s"] == {} for r in decisions if r["phase"] == "running")


def test_peer_plausibility_rules() -> None:
    world = WorldConfig(n_uavs=3)
    b = Bounds.of(world, SafetyConfig(), 3)
    h = world.half_extent_u
    ok = forge_state(1, 1, vel=(1.0, 0.0, 0.0))
    assert state_problem(ok, b) is None
    assert "not in this fleet" in state_problem(forge_state(3, 1, vel=(0.0, 0.0, 0.0)), b)
    assert "outside the world" in state_problem(forge_state(1, 1, pos=(h + 5.5, 0, 3), vel=(0, 0, 0)), b)
    assert "speed" in state_problem(forge_state(1, 1, vel=(9.0, 5.0, 0.0)), b)


# ---------------------------------------------------------------------------------------------
# Items 2-3: telemetry loss, NaN telemetry, clock jumps
# ---------------------------------------------------------------------------------------------


def test_position_switched_off_holds_and_asks_again(tmp_path: Path, steer2: Path) -> None:
    """LOCAL_POSITION_NED stops (as after a third party's SET_MESSAGE_INTERVAL(32, -1)) while
    HEARTBEAT goes on, mid-flight with the policy flying east at full speed: flightlink says so,
    sends zero velocity (not the old one), asks for the stream again, and decides on once it
    is back."""
    events = CTX.Queue()
    port, pilot = start_pilot(Script(step_ms=50, period_wall_s=0.005, faults={100: "position_off"}), events)
    world = StandInWorld("blind", 1)
    world.phase = "running"
    world.hubs = ((1.0, 0.0, 0.0), (0.0, 0.0, 0.0))  # the steering bundle: east
    try:
        summary = fly_here(tmp_path, steer2, port, world, 60)
    finally:
        pilot.terminate()
        world.close()
    d = summary["decisions"]
    assert d["position_lost"] == 1 and d["telemetry_rerequest"] >= 1, d
    kinds = [r["what"] for r in records(tmp_path) if r.get("kind") == "event"]
    assert kinds.index("position_lost") < kinds.index("position_back")
    evs = drain(events)
    # every setpoint the policy sent was a velocity east; the hover is the watchdog's
    running = [e for e in evs if e[0] == "setpoint" and e[2][0] == 3527]
    assert any(zero_velocity(e) for e in running)
    cmds = [e[2] for e in evs if e[0] == "command"]
    started = len(TELEMETRY) + 1  # the start's SET_MESSAGE_INTERVALs (+ EKF_STATUS_REPORT)
    assert cmds.count(511) >= started + 1  # and at least one more


def test_sigterm_while_blind_does_not_fly_back(tmp_path: Path, steer2: Path) -> None:
    """Position telemetry gone for good; the stop signal then: hold is zero velocity, never a
    position setpoint at the 30-40 s old position; and a decision that never returns leaves
    the stream sending zero velocity once the last velocity expires."""
    events = CTX.Queue()
    script = Script(step_ms=50, period_wall_s=0.005, faults={100: "position_dead"})
    port, pilot = start_pilot(script, events)
    world = StandInWorld("blind2", 1)
    world.phase = "running"
    world.hubs = ((1.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    stop = threading.Event()
    seen: list = []
    blind = {}

    def peek() -> list:
        seen.extend(drain(events))
        return seen

    def lost() -> bool:
        logs = list((tmp_path / "logs").glob("*/decisions.jsonl"))
        return bool(logs) and '"position_lost"' in logs[0].read_text()

    def watch() -> None:  # once the watchdog holds, stop the flight (as SIGTERM does)
        blind["hovering"] = wait_for(lost, 60) and wait_for(lambda: any(zero_velocity(e) for e in peek()))
        blind["n"] = len(seen)
        stop.set()

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        summary = fly_here(tmp_path, steer2, port, world, 10_000, stop=stop)
    finally:
        watcher.join(5)
        pilot.terminate()
        world.close()
    time.sleep(0.2)
    assert blind["hovering"]
    after = peek()[blind["n"] :]
    assert summary["decisions"]["position_lost"] == 1
    setpoints = [e[2] for e in after if e[0] == "setpoint"]
    assert setpoints and all(sp[0] == 3527 and sp[4:] == (0.0, 0.0, 0.0) for sp in setpoints), setpoints[:5]


def test_stale_velocity_expires_in_the_stream(tmp_path: Path, steer2: Path, monkeypatch) -> None:
    """A decision that stalls (here: 1.5 wall s, 15 vehicle s at 10x) leaves the stream repeating
    the last velocity only for velocity_valid_s, then zero velocity."""
    from flightlink.policy import Policy

    real, calls = Policy.decide, {"n": 0}

    def stalls(self, obs):
        calls["n"] += 1
        if calls["n"] == 6:
            time.sleep(1.5)
        return real(self, obs)

    monkeypatch.setattr(Policy, "decide", stalls)
    events = CTX.Queue()
    port, pilot = start_pilot(Script(step_ms=50, period_wall_s=0.005), events)
    world = StandInWorld("stall", 1)
    world.phase = "running"
    world.hubs = ((1.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    try:
        summary = fly_here(tmp_path, steer2, port, world, 10)
    finally:
        pilot.terminate()
        world.close()
    assert summary["setpoints"]["expired"] >= 1
    assert any(zero_velocity(e) for e in drain(events))


def test_any_exception_in_a_decision_holds(tmp_path: Path, steer2: Path, monkeypatch, caplog) -> None:
    """The safety layer itself raising (the one stand-in here: it cannot be made to fail on cue)
    on every other decision: each of those holds with zero velocity, the first is logged once,
    the rest counted, and the flight goes on to its last decision."""
    from flightlink import loop

    real, calls = loop.check_move, {"n": 0}

    def flaky(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] % 2 == 0:
            raise FloatingPointError("overflow in the safety layer")
        return real(*args, **kwargs)

    monkeypatch.setattr(loop, "check_move", flaky)
    events = CTX.Queue()
    port, pilot = start_pilot(Script(step_ms=50, period_wall_s=0.005), events)
    world = StandInWorld("raise", 1)
    world.phase = "running"
    world.hubs = ((1.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    try:
        summary = fly_here(tmp_path, steer2, port, world, 12)
    finally:
        pilot.terminate()
        world.close()
    d = summary["decisions"]
    assert d["decisions"] == 12 and d["decision_error"] == 6, d
    assert caplog.text.count("decision failed, holding (zero velocity)") == 1  # not 6 (not a log flood)
    assert any(zero_velocity(e) for e in drain(events))


def test_nan_position_and_clock_jumps_are_dropped_and_logged(tmp_path: Path, bundle3: Path, caplog) -> None:
    """One NaN LOCAL_POSITION_NED: dropped and counted, no NaN decision; time_boot_ms jumping to
    2^32 - 1 and back, and later 60 s back: logged as a jump and as reboots, the schedule
    restarted, no millions of skipped ticks."""
    faults = {100: "nan", 120: "clock_max", 200: "clock_back"}
    port, pilot = start_pilot(Script(step_ms=50, period_wall_s=0.005, faults=faults, start_ms=100_000))
    world = StandInWorld("clock", 1)
    world.phase = "running"
    try:
        summary = fly_here(tmp_path, bundle3, port, world, 45)
    finally:
        pilot.terminate()
        world.close()
    d = summary["decisions"]
    assert summary["link"]["implausible_position"] == 1
    assert d["clock_jump"] == 1 and d["clock_reboot"] == 2, d
    assert d.get("skipped_ticks", 0) < 20
    recs = records(tmp_path)
    assert all(np.all(np.isfinite(r["pos_enu"])) for r in recs if r.get("kind") == "decision")
    assert all(np.all(np.isfinite(r["setpoint"]["ned"])) for r in recs if r.get("kind") == "decision")
    assert {"clock_jump", "clock_reboot"} <= {r["what"] for r in recs if r.get("kind") == "event"}
    assert "went back (autopilot reboot?)" in caplog.text and "jumped forward" in caplog.text


# ---------------------------------------------------------------------------------------------
# Items 4-5: staging, forged worlds, signed payloads, authentication
# ---------------------------------------------------------------------------------------------


def test_staging_keeps_separation(tmp_path: Path, bundle3: Path) -> None:
    """Staging flies to the spawn point through the safety layer: a peer hovering on the way
    (0.8 u east, the spawn point 3 u east) refuses the approach; the move never heads at it."""
    port, pilot = start_pilot(Script(step_ms=50, period_wall_s=0.005))
    world = StandInWorld("stage", 3)
    world.spawn = {0: (3.0, 0.0, 3.0), 1: (0.8, 0.0, 3.0), 2: (-3.0, 0.0, 3.0)}
    stop = threading.Event()

    def peer() -> None:
        seq = 0
        while not stop.is_set():
            seq += 1
            world.put(
                wire.vehicle_state_key("stage", 1),
                forge_state(1, seq, pos=(0.8, 0.0, 3.0), vel=(0, 0, 0)).encode(),
            )
            time.sleep(0.01)

    t = threading.Thread(target=peer, daemon=True)
    t.start()
    try:
        summary = fly_here(tmp_path, bundle3, port, world, 20)
    finally:
        stop.set()
        t.join(2)
        pilot.terminate()
        world.close()
    staging = [r for r in records(tmp_path) if r.get("kind") == "decision" and r["phase"] == "staging"]
    assert len(staging) == 20 and summary["decisions"]["safety_separation"] >= 10
    for r in staging:
        towards = np.array((0.8, 0.0, 3.0)) - np.array(r["pos_enu"])
        assert np.dot(r["vel_enu"], towards) <= 1e-6, r


def test_forged_world_is_dropped() -> None:
    """One spawn point for all, a spawn point outside the world, a phase going back, an older
    episode: implausible; the genuine snapshots before and after pass."""
    world = WorldConfig(n_uavs=3)
    b = Bounds.of(world, SafetyConfig(), 3)

    def snap(phase="staging", episode=1, step=0, spawn=None) -> wire.WorldSnapshot:
        spawn = spawn or {0: (-1.0, 0.0, 3.0), 1: (0.0, 1.0, 3.0), 2: (1.0, 0.0, 3.0)}
        return wire.WorldSnapshot(
            1.0, episode, step, ((0, 0, 0), (1, 1, 0)), None, None, (), {}, phase, spawn
        )

    genuine = snap()
    assert world_problem(genuine, None, b) is None
    assert "apart" in world_problem(snap(spawn={i: (0.0, 0.0, 4.0) for i in range(3)}), None, b)
    assert "outside the world" in world_problem(snap(spawn={0: (0.0, 0.0, -1.0)}), None, b)
    assert "not in this fleet" in world_problem(snap(spawn={5: (0.0, 0.0, 3.0)}), None, b)
    running = snap("running", step=4)
    assert world_problem(running, genuine, b) is None
    assert "phase staging after running" in world_problem(snap("staging", step=4), running, b)
    assert "episode 0 after episode 1" in world_problem(snap(episode=0), running, b)
    assert world_problem(snap("staging", episode=2), running, b) is None  # the next episode


def fleet_pair(tmp_path: Path, key: str | None, **kw):
    port = free_port()
    key_file = None
    if key is not None:
        key_file = tmp_path / "fleet.key"
        key_file.write_text(key)
    common = {"fleet_key": str(key_file) if key_file else None, **kw}
    bounds = Bounds.of(WorldConfig(n_uavs=3), SafetyConfig(), 3)
    a = FleetLink(ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",), **common), "s", 0, bounds=bounds)
    b = FleetLink(ZenohConfig(connect=(f"tcp/127.0.0.1:{port}",), **common), "s", 1, bounds=bounds)
    return a, b


def test_signed_fleet_refuses_forgeries_and_replays(tmp_path: Path) -> None:
    """With a fleet key: a signed state is heard; an unsigned one, one signed with another key,
    one moved to another vehicle's key, a replayed one and one stamped outside the window are
    dropped; a world from a node without the key too."""
    a, b = fleet_pair(tmp_path, "correct horse battery staple", replay_window_wall_s=1.0)
    s = b.session
    try:
        assert wait_for(lambda: (b.publish(forge_state(1, 1, vel=(0, 0, 0))), 1 in a.peers())[1])
        good = wire.seal(forge_state(1, 2, vel=(0, 0, 0)).encode(), b.key, wire.vehicle_state_key("s", 1))
        other = wire.fleet_key(b"another fleet")
        forged = [
            (wire.vehicle_state_key("s", 2), forge_state(2, 1, vel=(0, 0, 0)).encode()),  # unsigned
            (wire.vehicle_state_key("s", 2),
             wire.seal(forge_state(2, 1, vel=(0, 0, 0)).encode(), other, wire.vehicle_state_key("s", 2))),
            (wire.vehicle_state_key("s", 2), good),  # vehicle 1's signed state under vehicle 2's key
            (wire.world_state_key("s"), wire.WorldSnapshot(1.0, 0, 0, ((0, 0, 0), (1, 1, 0)), None, None, (),
             phase="done").encode()),
        ]  # fmt: skip
        for key, payload in forged:
            s.put(key, payload)
        s.put(wire.vehicle_state_key("s", 1), good)
        assert wait_for(lambda: a.peers()[1].value.seq == 2)
        s.put(wire.vehicle_state_key("s", 1), good)  # the same signed bytes again: a replay
        time.sleep(1.2)
        s.put(
            wire.vehicle_state_key("s", 1),
            wire.seal(
                forge_state(1, 3, vel=(0, 0, 0), sent_unix_s=time.time() - 1.5).encode(),
                b.key,
                wire.vehicle_state_key("s", 1),
            ),
        )  # fmt: skip  (signed, but stamped too long ago)
        assert wait_for(
            lambda: (
                a.counters["state_malformed"] >= 3
                and a.counters["world_malformed"] >= 1
                and a.counters["state_duplicate"] + a.counters["state_replayed"] >= 1
                and a.counters["state_stale"] >= 1
            )
        ), a.counters
        assert set(a.peers()) == {1} and a.peers()[1].value.seq == 2 and a.world() is None
    finally:
        b.close()
        a.close()


def test_done_from_an_unauthenticated_source_is_ignored(tmp_path: Path) -> None:
    """A fleet beyond loopback run --insecure (no key, no Zenoh authentication): a world's
    'done' cannot freeze it; the other phases are still heard."""
    port = free_port()
    listener = FleetLink(ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",)), "u", 1)
    exposed = ZenohConfig(connect=("tcp/192.0.2.1:7447",), insecure=True)  # (TEST-NET: not dialled)
    import zenoh

    from flightlink.peers import zenoh_config

    session = zenoh.open(zenoh_config(ZenohConfig(connect=(f"tcp/127.0.0.1:{port}",))))
    a = FleetLink(exposed, "u", 0, session=session)
    assert not a.trusted_world
    try:
        for phase in ("done", "running"):
            snap = wire.WorldSnapshot(1.0, 0, 0, ((0, 0, 0), (1, 1, 0)), None, None, (), phase=phase)
            counter = "world_untrusted_done" if phase == "done" else "world_ok"

            def heard(snap=snap, counter=counter) -> bool:
                listener.session.put(wire.world_state_key("u"), snap.encode())
                return a.counters[counter] > 0

            assert wait_for(heard)
        assert a.world().value.phase == "running"
    finally:
        a.close()
        listener.close()


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["flightlink", "run", "--bundle", "{bundle}", "--vehicle", "0", "--fleet", "x",
          "--zenoh-connect", "tcp/192.0.2.1:7447"], "flightlink: error: Zenoh reaches beyond loopback (tcp/192.0.2.1:7447)"),
        (["sim-bridge", "world", "--zenoh-listen", "tcp/0.0.0.0:{port}"], "sim-bridge: error: Zenoh reaches beyond loopback"),
        (["sim-bridge", "vehicles", "--n", "1", "--base-port", "{port}", "--zenoh-connect", "tcp/192.0.2.1:7447",
          "--zenoh-user", "u", "--zenoh-password-file", "{pw}"], "without a fleet key (payload signing)"),
    ],
)  # fmt: skip
def test_beyond_loopback_without_authentication_is_refused(
    tmp_path: Path, bundle3: Path, argv, needle
) -> None:
    """One clear line and exit 2 before anything is opened; --insecure gets past the rule."""
    (tmp_path / "pw").write_text("pw\n")
    fill = {"bundle": str(bundle3), "port": str(free_port()), "pw": str(tmp_path / "pw")}
    cmd = [
        str(BIN / argv[0]),
        *(a.format(**fill) for a in argv[1:]),
        *(["--log-dir", str(tmp_path)] if argv[0] == "flightlink" else []),
    ]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out.stderr
    assert needle in out.stderr and "--insecure" in out.stderr, out.stderr
    assert "Traceback" not in out.stderr and out.stderr.strip().count("\n") == 0, out.stderr
    if argv[0] == "flightlink":  # past the rule: fails later, at the autopilot nobody runs
        cmd += ["--insecure", "--connect", f"tcp:127.0.0.1:{free_port()}", "--config", str(_quick(tmp_path))]
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        assert out.returncode == 2 and "beyond loopback" not in out.stderr and "cannot connect" in out.stderr


def _quick(tmp_path: Path) -> Path:
    path = tmp_path / "quick.yaml"
    path.write_text(json.dumps({"link": {"heartbeat_timeout_wall_s": 1.0}}))
    return path
