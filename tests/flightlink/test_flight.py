"""flightlink processes flying sim-bridge's JSBSim vehicles over real MAVLink and Zenoh.

Each vehicle has its own ``flightlink run`` process; a stand-in world server in the test
process publishes the world snapshot (phases, spawn positions, hubs, buildings) and hears the
vehicles' states, and an extra MAVLink client per vehicle gives the ground truth.
"""

from __future__ import annotations

import math
import signal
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
            exit_args = ["--on-exit", "land" if i == 0 else "hold"]
            fls.append(
                Flightlink(bundle3, vehicles.url(i), i, "fa", tmp_path, world.zenoh_args(i) + exit_args)
            )
        assert wait_for(lambda: all(near(world.states.get(i), world.spawn[i]) for i in range(3)), 90), (
            f"vehicles did not reach their spawn positions: {world.states}",
            [f.proc.poll() for f in fls],
        )
        world.phase = "running"
        for _ in range(5):  # foreign and malformed payloads on the fleet's keys
            world.put(world.wire.vehicle_state_key("fa", 1), b"not a state")
            world.put(world.wire.world_state_key("fa"), b'{"v": 1, "hubs": "nonsense"}')
        assert wait_for(lambda: all(len(f.decisions("running")) >= 12 for f in fls), 60)

        # every vehicle saw the two others as fresh peers
        for me, f in enumerate(fls):
            last = f.decisions("running")[-1]
            for peer in set(range(3)) - {me}:
                assert last["peer_ages_s"][str(peer)] <= PEER_TIMEOUT_S
                assert np.any(peer_slot(last["obs"], 3, me, peer) != 0)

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

    summary = fls[0].records()[-1]
    assert summary["kind"] == "summary"
    assert summary["zenoh"]["state_malformed"] + summary["zenoh"]["world_malformed"] >= 5
    assert summary["link"]["messages"] > 100

    # replay: the logged observations give the logged actions
    from flightlink.log import replay

    (run,) = fls[0].log_dir.iterdir()
    report = replay(run, bundle3)
    assert report.decisions >= 12 and report.differ == [] and report.max_logit_diff == 0.0
