"""flightlink processes flying sim-bridge's JSBSim vehicles over real MAVLink and Zenoh.

Each vehicle has its own ``flightlink run`` process; a stand-in world server in the test
process publishes the world snapshot (phases, spawn positions, hubs, buildings) and hears the
vehicles' states, and an extra MAVLink client per vehicle gives the ground truth.
"""

from __future__ import annotations

import math
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from flhelpers import Flightlink, Observer, StandInWorld, Vehicles, wait_for

from uavlds.layout import ObservationLayout

pytestmark = pytest.mark.slow

SPEEDUP = 10
PEER_TIMEOUT_S = 1.5  # flightlink's default safety.peer_timeout_s


def near(state, target, tol: float = 0.6) -> bool:
    return state is not None and math.dist(state.pos_enu_u, target) < tol


def peer_slot(obs: list[float], n: int, me: int, peer: int) -> np.ndarray:
    """The 7 floats of ``peer`` in ``me``'s observation (peers in index order, self skipped)."""
    start = ObservationLayout(n).slices["peers"].start
    k = peer if peer < me else peer - 1
    return np.asarray(obs[start + 7 * k : start + 7 * k + 7])


def test_fleet_of_three_flies_a_bundle(tmp_path: Path, bundle3: Path) -> None:
    """Three processes: staging to spawn, policy with peers over Zenoh, garbage payloads,
    a killed peer seen absent after the timeout, SIGTERM -> land, SIGINT -> hold, replay."""
    world = StandInWorld("fa", 3)
    world.spawn = {0: (-2.0, 0.0, 4.0), 1: (0.0, 2.0, 5.0), 2: (2.0, 0.0, 4.0)}
    world.hubs = ((3.0, 3.0, 0.0), (-3.0, -3.0, 0.0))
    vehicles = Vehicles(3, SPEEDUP)
    fls = []
    obs0 = None
    try:
        for i in range(3):
            args = ["--on-exit", "land" if i == 0 else "hold"]
            args += ["--setpoint-mode", "position"] if i == 1 else []  # type_mask 3576 instead of 3527
            fls.append(Flightlink(bundle3, vehicles.url(i), i, "fa", tmp_path, world.zenoh_args(i) + args))
        assert wait_for(lambda: all(near(world.states.get(i), world.spawn[i]) for i in range(3)), 90), (
            f"vehicles did not reach their spawn positions: {world.states}",
            [f.proc.poll() for f in fls],
        )
        world.phase = "running"
        for _ in range(5):  # foreign and malformed payloads on the fleet's keys
            world.put(world.wire.vehicle_state_key("fa", 1), b"not a state")
            world.put(world.wire.world_state_key("fa"), b'{"v": 2, "hubs": "nonsense"}')
        assert wait_for(lambda: all(len(f.decisions("running")) >= 12 for f in fls), 60)

        # every vehicle saw the two others as fresh peers (present in its observation)
        for me, f in enumerate(fls):
            recent = f.decisions("running")[-8:]
            for peer in set(range(3)) - {me}:
                seen = [d for d in recent if d["peer_ages_s"][str(peer)] <= PEER_TIMEOUT_S]
                assert seen, (
                    me,
                    peer,
                    [d["peer_ages_s"] for d in recent],
                )  # (a loaded machine may stall one)
                assert all(np.any(peer_slot(d["obs"], 3, me, peer) != 0) for d in seen)

        # a peer's process dies: after the timeout it is absent from the others' observations
        fls[2].proc.kill()
        fls[2].proc.wait(10)
        for f in fls[:2]:
            assert wait_for(
                lambda f=f: any(
                    d["peer_ages_s"].get("2", 0) > PEER_TIMEOUT_S for d in f.decisions("running")
                ),
                30,
            )
        for me, f in enumerate(fls[:2]):
            for d in f.decisions("running"):
                age = d["peer_ages_s"].get("2")
                if age is not None and age > PEER_TIMEOUT_S:
                    assert not np.any(peer_slot(d["obs"], 3, me, 2)), d["seq"]

        obs0 = Observer(vehicles.port(0))
        fls[0].signal(signal.SIGTERM)  # on_exit land
        fls[1].signal(signal.SIGINT)  # on_exit hold
        for f in fls[:2]:
            code, out, err = f.wait(30)
            assert code == 0, err
            assert "decisions" in out
        assert wait_for(lambda: (obs0.pump(0.1), obs0.link.telemetry.custom_mode == 9)[1], 10)  # LAND
    finally:
        if obs0 is not None:
            obs0.close()
        for f in fls:
            f.close()
        vehicles.close()
        world.close()

    # vehicle 1 flew on position setpoints and went where its moves pointed
    running = fls[1].decisions("running")
    assert {d["setpoint"]["type_mask"] for d in running} == {3576}
    moved = np.subtract(running[-1]["pos_enu"], running[0]["pos_enu"])
    commanded = np.sum([d["vel_enu"] for d in running[:-1]], axis=0) * 0.5
    if np.linalg.norm(commanded) > 1.0:  # each target is one move ahead: the vehicle covers part of it
        cosine = np.dot(moved, commanded) / np.linalg.norm(moved) / np.linalg.norm(commanded)
        assert cosine > 0.8 and np.linalg.norm(moved) > 0.25 * np.linalg.norm(commanded), (moved, commanded)
    assert fls[1].records()[-1]["setpoints"]["echo_ok"] > 0

    summary = fls[0].records()[-1]
    assert summary["kind"] == "summary"
    assert summary["zenoh"]["state_malformed"] + summary["zenoh"]["world_malformed"] >= 5
    assert summary["link"]["messages"] > 100
    assert summary["setpoints"]["echo_ok"] > 0 and "echo_mismatch" not in summary["setpoints"]

    # replay: the logged observations give the logged actions
    from flightlink.log import replay

    (run,) = fls[0].log_dir.iterdir()
    report = replay(run, bundle3)
    assert report.decisions >= 12 and report.differ == [] and report.max_logit_diff == 0.0

    # plot: the tlog's track lines up with the decisions (frames and vehicle clock), the world heard is drawn
    from flightlink.plot import load_flight, plot_flight

    flight = load_flight(run)
    assert flight.hubs == [world.hubs] and flight.achieved is not None
    at = {t: p for t, p in zip(flight.track_t_s, flight.track)}
    placed = [d for d in fls[0].decisions() if d["t_s"] in at]
    assert len(placed) >= 0.9 * len(fls[0].decisions())  # each decision was taken on a logged sample
    for d in placed:
        np.testing.assert_allclose(at[d["t_s"]], d["pos_enu"], atol=1e-5)
    assert plot_flight(flight, tmp_path / "flight.png").stat().st_size > 0


def test_global_position_int_is_asked_for_and_streamed_for_map_tools() -> None:
    """Ground stations and map tools on flightlink's link show the track: flightlink asks for
    GLOBAL_POSITION_INT at 4 Hz of vehicle time (it flies on LOCAL_POSITION_NED only), and the
    emulation streams it on that connection, at the vehicle's home."""
    from flightlink import mavlink_session as ms
    from flightlink.config import LinkConfig

    vehicles = Vehicles(1, SPEEDUP)
    link = ms.connect(
        LinkConfig(connect=vehicles.url(0), heartbeat_timeout_wall_s=15, command_timeout_wall_s=5)
    )
    got: dict[str, list] = {"GLOBAL_POSITION_INT": [], "LOCAL_POSITION_NED": [], "HOME_POSITION": []}
    try:
        ms.wait_heartbeat(link, 10)
        ms.request_telemetry(link, 20)
        end = time.monotonic() + 60

        def enough() -> bool:
            for msg in link.pump(0.05):
                got.get(msg.get_type(), []).append(msg)
            return len(got["GLOBAL_POSITION_INT"]) >= 20 and got["HOME_POSITION"]

        while not enough() and time.monotonic() < end:
            pass
    finally:
        link.close()
        vehicles.close()
    gpi = got["GLOBAL_POSITION_INT"]
    assert len(gpi) >= 20, {k: len(v) for k, v in got.items()}
    rate_hz = (len(gpi) - 1) / ((gpi[-1].time_boot_ms - gpi[0].time_boot_ms) / 1000.0)
    assert 3.0 <= rate_hz <= 5.0, rate_hz  # 4 Hz of vehicle time, not the 20 Hz position stream
    home = got["HOME_POSITION"][-1]
    local = got["LOCAL_POSITION_NED"]
    for g in gpi:  # the position of LOCAL_POSITION_NED at about the same time (at rest on the ground)
        lp = min(local, key=lambda m: abs(m.time_boot_ms - g.time_boot_ms))
        assert abs(lp.time_boot_ms - g.time_boot_ms) <= 100
        assert abs(g.relative_alt / 1000.0 + (lp.z - home.z)) < 0.05  # height above home, mm
        assert abs((g.lat - home.latitude) * 1e-7 * 111_000.0 - (lp.x - home.x)) < 0.1  # degrees north


def enu(ned: tuple[float, float, float], unit_m: float = 2.0) -> np.ndarray:
    """Ground truth NED metres -> world ENU units (the vehicles' origin is the world origin)."""
    return np.array((ned[1], ned[0], -ned[2])) / unit_m


def wait_decisions(
    f: Flightlink, n: int, since_seq: int, cond=lambda d: True, timeout: float = 30
) -> list[dict]:
    """Wait for ``n`` running decisions after ``since_seq`` that satisfy ``cond``; return them."""
    got: list[dict] = []

    def enough() -> bool:
        nonlocal got
        got = [d for d in f.decisions("running") if d["seq"] > since_seq and cond(d)]
        return len(got) >= n

    assert wait_for(enough, timeout, 0.02), f"only {len(got)} decisions: {f.proc.poll()} {f.decisions()[-1:]}"
    return got


def last_seq(f: Flightlink) -> int:
    ds = f.decisions()
    return ds[-1]["seq"] if ds else -1


def test_moves_go_the_right_way_and_safety_rules_fire(tmp_path: Path, steer2: Path) -> None:
    """One vehicle steered through every move (world-frame direction from ground truth), then
    NaN logits, the ceiling geofence, a building keep-out, and finally its flightlink killed
    mid-move: the vehicle's own velocity timeout stops it."""
    world = StandInWorld("fb", 1)
    world.spawn = {0: (0.0, 0.0, 5.0)}
    vehicles = Vehicles(1, SPEEDUP)
    f = Flightlink(steer2, vehicles.url(0), 0, "fb", tmp_path, world.zenoh_args(0))
    obs = None
    try:
        assert wait_for(lambda: near(world.states.get(0), world.spawn[0], 0.3), 90), world.states
        obs = Observer(vehicles.port(0))

        def steer(action: float) -> None:
            world.hubs = ((float(action), 0.0, 0.0), (0.0, 0.0, 0.0))

        steer(0)
        world.phase = "running"
        wait_decisions(f, 2, -1)
        axes = {1: (0, 1), 2: (0, -1), 3: (1, 1), 4: (1, -1), 5: (2, 1), 6: (2, -1)}
        for action, (axis, sign) in axes.items():
            seq = last_seq(f)
            steer(action)
            first = wait_decisions(f, 1, seq, lambda d, a=action: d["action"] == a)[0]
            obs.pump(0.05)
            p0 = enu(obs.ned)
            wait_decisions(f, 4, first["seq"] - 1, lambda d, a=action: d["action"] == a)
            obs.pump(0.05)
            d = enu(obs.ned) - p0
            assert d[axis] * sign > 0.4, (action, d)
            assert np.all(np.abs(np.delete(d, axis)) < 0.5 * abs(d[axis])), (action, d)
            assert first["overrides"] == [] or first["overrides"] == ["accel"], first["overrides"]

        seq = last_seq(f)
        steer(8.0)  # NaN logits -> hover
        nan = wait_decisions(f, 3, seq, lambda d: "nan" in d["overrides"])
        assert all(d["vel_enu"] == [0.0, 0.0, 0.0] for d in nan)

        seq = last_seq(f)
        steer(5)  # up, into the ceiling's geofence (10 u - 0.5 u margin)
        wait_decisions(f, 3, seq, lambda d: "geofence" in d["overrides"], timeout=60)
        obs.pump(0.5)
        assert enu(obs.ned)[2] < 9.5 + 0.3

        steer(0)
        obs.pump(0.3)
        x, y, z = enu(obs.ned)
        world.buildings = ((x + 0.9, y - 0.5, 0.0, x + 1.9, y + 0.5, 9.9),)  # 0.65 u ahead after the margin
        seq = last_seq(f)
        steer(1)  # forward into the building: slowed to stop at the margin, then held there
        wait_decisions(f, 4, seq, lambda d: "keepout" in d["overrides"])
        obs.pump(0.3)
        assert enu(obs.ned)[0] < x + 0.9 - 0.2  # the UAV (radius 0.2 u) does not touch the wall

        world.buildings = ()
        steer(4)  # right (-y), then kill flightlink mid-move
        assert wait_for(lambda: (obs.pump(0.02), obs.vel[0] < -1.2)[1], 30), obs.vel
        f.proc.kill()
        f.proc.wait(10)
        killed_ms = obs.link.telemetry.local_position.time_boot_ms
        assert wait_for(lambda: (obs.pump(0.02), math.hypot(*obs.vel) < 0.2)[1], 30), obs.vel
        stopped_s = (obs.link.telemetry.local_position.time_boot_ms - killed_ms) / 1000
        assert 2.0 < stopped_s < 3.0 + 3.0, stopped_s  # GUID_TIMEOUT 3 s, then braking
    finally:
        if obs is not None:
            obs.close()
        f.close()
        vehicles.close()
        world.close()


def test_separation_mode_taken_away_and_link_loss(tmp_path: Path, steer2: Path) -> None:
    """Two vehicles sent at each other hover at the separation limit; a pilot's mode change
    ends one flightlink, a frozen autopilot (no heartbeat) the other; both stop commanding."""
    world = StandInWorld("fc", 2)
    world.spawn = {0: (-1.5, 0.0, 4.0), 1: (1.5, 0.0, 4.0)}
    vehicles = Vehicles(2, 2)  # slower: at 4x a loaded CI machine (CPU stolen by its host) let them meet
    fls = [Flightlink(steer2, vehicles.url(i), i, "fc", tmp_path, world.zenoh_args(i)) for i in range(2)]
    obs: list[Observer] = []
    try:
        assert wait_for(lambda: all(near(world.states.get(i), world.spawn[i], 0.3) for i in range(2)), 90)
        obs = [Observer(vehicles.port(i)) for i in range(2)]
        world.hubs = ((1.0, 0.0, 0.0), (2.0, 0.0, 0.0))  # vehicle 0 forward (+x), vehicle 1 backward (-x)
        world.phase = "running"
        closest = math.inf
        obs[0].pump(0.05)
        start_ms = obs[0].link.telemetry.local_position.time_boot_ms
        while obs[0].link.telemetry.local_position.time_boot_ms - start_ms < 6000:  # 6 vehicle seconds
            for o in obs:
                o.pump(0.005)
            closest = min(closest, float(np.linalg.norm(enu(obs[0].ned) - enu(obs[1].ned))))
        for f in fls:
            assert any("separation" in d["overrides"] for d in f.decisions("running")), f.decisions()[-3:]
        assert closest > 0.5, closest  # limit 1.0 u; contact at 0.5 u (twice the UAV radius)

        # a pilot takes vehicle 0 away (LOITER): its flightlink stops commanding and says so
        from flightlink import mavlink_session as ms

        ms.command(obs[0].link, ms.mavlink.MAV_CMD_DO_SET_MODE, ms.ARDUPILOT.set_mode_params(5))
        code, _, err = fls[0].wait(30)
        assert code == 3 and "left mode 4 (now 5): stopped commanding" in err, err
        assert err.strip().count("\n") == 0 or "Traceback" not in err

        # the autopilot freezes (no heartbeat, the socket stays open): link loss
        vehicles.proc.send_signal(signal.SIGSTOP)
        t0 = time.monotonic()
        code, _, err = fls[1].wait(30)
        assert code == 3 and "heartbeat lost" in err, err
        assert time.monotonic() - t0 < 3.0 + 5.0
        assert "Traceback" not in err
        events = [r for r in fls[1].records() if r.get("kind") == "event"]
        assert events[-1]["what"] == "LinkLost"
    finally:
        vehicles.proc.send_signal(signal.SIGCONT)
        for o in obs:
            o.close()
        for f in fls:
            f.close()
        vehicles.close()
        world.close()


def test_signing_on_both_sides_and_an_unsigned_sender_ignored(tmp_path: Path, steer2: Path) -> None:
    """Signed vehicle + signed flightlink fly; an unsigned flightlink is ignored by the vehicle."""
    key = tmp_path / "fleet.key"
    key.write_text("ab12" * 16 + "\n")
    vehicles = Vehicles(1, SPEEDUP, signing_key=key)
    fast = tmp_path / "fast.yaml"
    fast.write_text("link: {command_timeout_wall_s: 0.3, command_retries: 2}\n")
    try:
        signed = Flightlink(
            steer2, vehicles.url(0), 0, "fe", tmp_path, ["--signing-key", str(key), "--max-decisions", "4"]
        )
        code, out, err = signed.wait(90)
        assert code == 0, err
        assert "4 decisions" in out
        summary = signed.records()[-1]
        assert summary["link"].get("bad_signature", 0) == 0

        unsigned = Flightlink(steer2, vehicles.url(0), 0, "fe", tmp_path / "u", ["--config", str(fast)])
        code, _, err = unsigned.wait(60)
        assert code == 2 and "no COMMAND_ACK" in err and "Traceback" not in err, err
    finally:
        vehicles.close()
