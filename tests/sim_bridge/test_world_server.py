"""The world server on scripted true positions, published over a real Zenoh session."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from sim_bridge.world_server import WorldServer, zenoh_session
from uavlds import wire
from uavlds.config import WorldConfig


def free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Subscriber:
    """A second Zenoh session (as flightlink would have) collecting world snapshots."""

    def __init__(self, endpoint: str, fleet: str) -> None:
        self.session = zenoh_session(connect=[endpoint])
        self.snaps: list[wire.WorldSnapshot] = []
        self.lock = threading.Lock()
        self.sub = self.session.declare_subscriber(wire.world_state_key(fleet), self._on)

    def _on(self, sample) -> None:
        snap = wire.WorldSnapshot.decode(bytes(sample.payload))
        with self.lock:
            self.snaps.append(snap)

    def wait(self, cond, timeout: float = 10.0) -> wire.WorldSnapshot:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                for s in self.snaps:
                    if cond(s):
                        return s
            time.sleep(0.02)
        raise TimeoutError("no matching world snapshot")

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


@pytest.fixture
def zenoh_pair():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    pub_session = zenoh_session(listen=[endpoint])
    sub = Subscriber(endpoint, "test")
    publisher = pub_session.declare_publisher(wire.world_state_key("test"))
    time.sleep(0.5)  # let the two peers connect before the first put
    try:
        yield publisher, sub
    finally:
        sub.close()
        publisher.undeclare()
        pub_session.close()


def test_attach_deliver_and_drop_on_scripted_positions(zenoh_pair):
    publisher, sub = zenoh_pair
    cfg = WorldConfig()
    buildings_seen = []
    tables = []
    server = WorldServer(
        cfg, episodes=1, seed=3, publish=publisher.put, on_episode=buildings_seen.append, report=tables.append
    )
    w = server.world.state
    assert len(buildings_seen) == 1 and np.array_equal(buildings_seen[0], w.buildings[0])
    spawn = server.spawn.copy()
    t = 0.0

    def tick(pos, steps=1):
        nonlocal t
        for _ in range(steps):
            t += cfg.dt_s
            server.update(t, pos)

    # staging: away from the spawn points nothing starts; at them the episode runs
    tick(spawn + np.array([0.0, 0.0, 1.0]), 3)
    assert server.phase == "staging"
    sub.wait(lambda s: s.phase == "staging" and s.spawn[0] == pytest.approx(tuple(spawn[0])))
    pos = spawn.copy()
    tick(pos)
    assert server.phase == "running"
    # UAV 0 flies to the waiting small box: it attaches
    small_box = w.small_box[0].copy()
    pos[0] = small_box
    tick(pos)
    assert w.cargo[0, 0] == 1
    snap = sub.wait(lambda s: s.payloads[0].cargo == 1)
    pad = np.array(snap.payloads[0].dest_enu_u)
    # ... and lowers it onto its pad (holding UAVs stay at >= 1 u; the box hangs 0.5 u below)
    pos[0] = (pad[0], pad[1], 1.0)
    tick(pos)
    assert w.delivered[0, 0] == 1 and w.cargo[0, 0] == 0
    sub.wait(lambda s: s.payloads[0].cargo == 0 and s.step >= 2)
    # UAVs 1 and 2 take the big box together (0.5 u apart: no UAV-UAV contact), then separate
    big = w.big_box[0].copy()
    pos[1], pos[2] = big + (0.25, 0, 0), big - (0.25, 0, 0)
    tick(pos)
    assert w.cargo[0, 1] == 2 and w.cargo[0, 2] == 2
    sub.wait(lambda s: s.payloads[1].cargo == 2 and s.payloads[2].cargo == 2)
    pos[1], pos[2] = big + (3.0, 0, 0), big - (3.0, 0, 0)  # 6 u apart > 5 u: the box drops
    tick(pos)
    assert w.cargo[0, 1] == 0 and w.cargo[0, 2] == 0
    sub.wait(lambda s: s.payloads[1].cargo == 0 and s.big_box is not None)
    # no collision was counted on the way; the episode ends at the step limit
    ep = server._ep
    assert ep.events.sum() > 0
    from uavlds.world import EVENTS

    counts = dict(zip(EVENTS, ep.events))
    assert counts["small_delivered"] == 1 and counts["pair_drop"] == 1
    assert counts["building_collision"] == 0 and counts["uav_collision"] == 0
    while server.phase == "running":
        tick(pos)
    assert server.phase == "done"
    sub.wait(lambda s: s.phase == "done")
    assert tables and "small boxes delivered" in tables[0]
    res = server.result()
    assert res.n_episodes == 1 and res.episodes["small_delivered"][0] == 1
    assert res.episodes["episode_steps"][0] == cfg.episode_steps
    tick(pos, int(server.done_hold_s / cfg.dt_s) + 1)
    assert server.finished


def test_a_collision_is_counted_on_true_positions():
    cfg = WorldConfig()
    server = WorldServer(cfg, episodes=2, seed=1, done_hold_s=0.0)
    w = server.world.state
    pos = server.spawn.copy()
    server.update(0.5, pos)
    assert server.phase == "running"
    b = w.buildings[0, 0]
    pos[3] = ((b[0] + b[3]) / 2, (b[1] + b[4]) / 2, (b[2] + b[5]) / 2)  # into a building
    server.update(1.0, pos)
    from uavlds.world import EVENTS

    assert server._ep.events[EVENTS.index("building_collision")] == 1
    server.update(1.5, pos)  # staying inside is not a new contact
    assert server._ep.events[EVENTS.index("building_collision")] == 1
    # a second episode follows the first with a new world
    first_buildings = w.buildings[0].copy()
    t = 1.5
    while server.episode == 0:
        t += 0.5
        server.update(t, pos)
    assert server.phase == "staging" and not np.array_equal(first_buildings, w.buildings[0])


def test_a_later_part_starts_at_its_episode_of_the_same_seeds():
    """``first_episode`` (a study resumed in parts) meets the world that episode meets in one
    whole run, and its result holds only the episodes it finished."""
    from sim_bridge.world_server import WorldServerError

    cfg = WorldConfig(episode_steps=10)
    whole = WorldServer(cfg, episodes=3, seed=4, done_hold_s=0.0)
    t = 0.0
    while whole.episode < 2:
        t += 0.5
        whole.update(t, whole.spawn.copy() if whole.phase == "staging" else whole._pos[: whole.n])
    part = WorldServer(cfg, episodes=3, seed=4, first_episode=2, done_hold_s=0.0)
    assert part.episode == 2 and np.array_equal(part.world.buildings[0], whole.world.buildings[0])
    assert np.array_equal(part.spawn, whole.spawn)
    t = 0.0
    while not part.finished:
        t += 0.5
        part.update(t, part.spawn.copy())
    assert part.result().n_episodes == 1 and np.isfinite(part.metrics["score"][2])
    with pytest.raises(WorldServerError, match="first episode 3"):
        WorldServer(cfg, episodes=3, first_episode=3)


def test_fewer_vehicles_than_uavs_leave_the_rest_absent():
    """Three vehicles of a five-UAV world: the rules run with UAVs 3 and 4 parked out of reach,
    which count no contact and no reward, even where the flying ones pass their spawn points."""
    from sim_bridge.world_server import PARKED_ENU_U, WorldServerError
    from uavlds.world import EVENTS

    cfg = WorldConfig()
    with pytest.raises(WorldServerError, match="6 vehicles: the world has 5 UAVs"):
        WorldServer(cfg, n_vehicles=6)
    server = WorldServer(cfg, episodes=1, seed=3, n_vehicles=3)
    absent_spawn = server.world.spawn[0, 3:].copy()
    assert server.spawn.shape == (3, 3)
    server.update(0.5, server.spawn.copy())  # the three at their spawn points: it runs
    assert server.phase == "running"
    w = server.world.state
    assert np.allclose(w.pos[0, 3:], PARKED_ENU_U)
    pos = server.spawn.copy()
    pos[0], pos[1] = absent_spawn  # flying through where the absent UAVs would have started
    t = 0.5
    while server.phase == "running":
        t += cfg.dt_s
        server.update(t, pos)
    counts = dict(zip(EVENTS, server._ep.events))
    assert counts["uav_collision"] == 0 and counts["boundary_collision"] == 0
    assert server._ep.returns.shape == (3,)
    assert server.last_snapshot.payloads.keys() == {0, 1, 2, 3, 4}  # the layout keeps every agent


def test_in_process_fleet_stages_then_runs():
    """World server + JSBSim fleet in one process: vehicles flown to their spawn points start the episode."""
    from sim_bridge.mavlink_vehicle import GUIDED, GuidedTarget
    from sim_bridge.vehicles import Fleet, FleetConfig, enu_u_to_ned_m
    from sim_bridge.world_server import run_with_fleet

    cfg = WorldConfig(n_uavs=2)
    server = WorldServer(cfg, episodes=1, seed=5)
    with Fleet(
        FleetConfig(n=2, speedup=0.0, base_port=0, ekf_ready_s=0.0), cfg, server.world.buildings[0]
    ) as fleet:
        for v, spawn in zip(fleet.vehicles, server.spawn):
            v.set_mode(GUIDED)
            assert v.arm() == 0 and v.takeoff(spawn[2] * cfg.unit_m)
        targets = [enu_u_to_ned_m(s, cfg.unit_m) for s in server.spawn]
        give_up_s = fleet.time_s + 60.0

        def stop() -> bool:
            # what flightlink does in staging: once airborne, a position target at the spawn point
            for v, t in zip(fleet.vehicles, targets):
                if v.guided.kind == "pos":
                    v.guided = GuidedTarget(kind="pos", pos=t, updated_s=v.time_s)
            return server.phase == "running" or fleet.time_s > give_up_s

        run_with_fleet(fleet, server, stop)
        assert server.phase == "running", (
            f"staging did not finish: {fleet.positions_enu_u()} vs {server.spawn}"
        )
        assert np.allclose(fleet.positions_enu_u(), server.spawn, atol=server.staging_tol_u)
        # the rules start from where the vehicles really are
        assert np.allclose(server.world.state.pos[0], fleet.positions_enu_u(), atol=1e-9)
        assert server.last_snapshot.phase == "running"


def test_telemetry_positions_from_bridge_vehicles(make_fleet):
    from sim_bridge.world_server import TelemetryPositions

    fleet = make_fleet(n=2)
    src = TelemetryPositions([f"tcp:127.0.0.1:{p}" for p in fleet.ports], unit_m=2.0)
    try:
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and not (src.ready and src.time_s > 1.0):
            src.poll()
            time.sleep(0.01)
        assert src.ready
        assert np.allclose(src.pos, fleet.positions_enu_u(), atol=0.05)
        assert src.time_s > 1.0
    finally:
        src.close()


def test_vehicles_follow_the_world_servers_buildings(zenoh_pair, make_fleet):
    from sim_bridge.world_server import BuildingsFollower

    publisher, sub = zenoh_pair
    fleet = make_fleet(n=1)
    follower = BuildingsFollower(sub.session, "test", fleet)
    try:
        server = WorldServer(WorldConfig(), seed=9, publish=publisher.put)
        server.update(0.5, server.spawn + 3.0)  # staging snapshot, with this episode's buildings
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and follower.updates == 0:
            time.sleep(0.02)
        assert np.array_equal(fleet.buildings, server.world.buildings[0])
        publisher.put(b"garbage")
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and follower.dropped == 0:
            time.sleep(0.02)
        assert follower.dropped == 1
    finally:
        follower.close()


def test_jsbsim_vehicle_picks_up_and_delivers_a_small_box():
    """The rules on true JSBSim positions: a vehicle flown (GUIDED position targets) to the box, then to its pad."""
    from sim_bridge.mavlink_vehicle import GUIDED, GuidedTarget
    from sim_bridge.vehicles import Fleet, FleetConfig, enu_u_to_ned_m
    from sim_bridge.world_server import run_with_fleet

    cfg = WorldConfig(n_uavs=2)
    server = WorldServer(cfg, episodes=1, seed=11)
    s = server.world.state
    with Fleet(FleetConfig(n=2, speedup=0.0, base_port=0, ekf_ready_s=0.0), cfg, s.buildings[0]) as fleet:
        for v, spawn in zip(fleet.vehicles, server.spawn):
            v.set_mode(GUIDED)
            assert v.arm() == 0 and v.takeoff(spawn[2] * cfg.unit_m)
        give_up_s = fleet.time_s + 150.0

        def goal(i: int) -> np.ndarray:
            if server.phase == "staging" or i == 1:
                return server.spawn[i]
            if s.cargo[0, 0] == 1:  # holding: down onto the pad (the box hangs 0.5 u below)
                return np.array([s.dest[0, 0, 0], s.dest[0, 0, 1], 1.0])
            return s.small_box[0]

        def stop() -> bool:
            for i, v in enumerate(fleet.vehicles):
                if v.guided.kind == "pos":
                    v.guided = GuidedTarget(
                        kind="pos", pos=enu_u_to_ned_m(goal(i), cfg.unit_m), updated_s=v.time_s
                    )
            return s.delivered[0, 0] >= 1 or fleet.time_s > give_up_s

        run_with_fleet(fleet, server, stop)
        assert s.delivered[0, 0] == 1, f"not delivered by vehicle time {fleet.time_s:.0f} s"
        assert s.cargo[0, 0] == 0
        assert server._ep.returns[0] > 30  # +20 pickup, +20 delivery, travel
