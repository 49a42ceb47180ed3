"""Fuzz suite, bounded in count and time: the wire decoders, the seal, the plausibility rules,
the vehicle clock and the safety layer take anything; a live flightlink survives a Zenoh storm.

Property tests (hypothesis, fixed example counts, no deadline): any bytes give a value or
:class:`uavlds.wire.WireError`, never another exception; any input of the safety layer, finite
or not, gives a finite move within the speed limit from tracks of bounded length.
"""

from __future__ import annotations

import json
import random
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from flhelpers import Flightlink, StandInWorld, start_pilot, wait_for
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from flightlink import safety
from flightlink.config import SafetyConfig
from flightlink.loop import VehicleClock
from flightlink.plausibility import Bounds, state_problem, world_problem
from flightlink.scripted import Script
from uavlds import wire
from uavlds.config import WorldConfig

pytestmark = pytest.mark.usefixtures("compiled_kernels")

FUZZ = settings(
    max_examples=200,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
BOUNDS = Bounds.of(WorldConfig(n_uavs=5), SafetyConfig(), 5)
KEY = wire.fleet_key(b"fuzz")
PREDICT_TRACKS = safety.predict_tracks
VALID_STATE = wire.VehicleState(1, 7, 12.5, (1.0, 2.0, 3.0), (0.5, 0.0, -0.1), 2).encode()
VALID_WORLD = wire.WorldSnapshot(
    3.0, 1, 6, ((0, 0, 0), (2, 0, 0)), (1, 1, 5), None, ((2, 2, 0, 3, 3, 4),),
    {0: wire.Payload(1, (4, 4, 0)), 1: wire.Payload()}, "running", {0: (0, 0, 3), 1: (1, 1, 3)},
).encode()  # fmt: skip

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12,
)


def mutate(data: bytes, edits: list[tuple[int, int]]) -> bytes:
    out = bytearray(data)
    for pos, value in edits:
        out[pos % len(out)] = value
    return bytes(out)


edits = st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), max_size=6)


def decode_state(payload: bytes) -> None:
    try:
        s = wire.VehicleState.decode(payload)
    except wire.WireError:
        return
    assert all(np.isfinite(s.pos_enu_u)) and all(np.isfinite(s.vel_enu_u_per_s))
    assert 0 <= s.time_s <= wire.MAX_CLOCK_S
    state_problem(s, BOUNDS)  # the plausibility rule takes whatever decodes


def decode_world(payload: bytes) -> None:
    try:
        snap = wire.WorldSnapshot.decode(payload)
    except wire.WireError:
        return
    prev = wire.WorldSnapshot.decode(VALID_WORLD)
    world_problem(snap, prev, BOUNDS)
    world_problem(snap, None, BOUNDS)


@FUZZ
@given(st.binary(max_size=120), edits)
def test_vehicle_state_decoder_takes_any_bytes(raw: bytes, changes) -> None:
    decode_state(raw)
    decode_state(mutate(VALID_STATE, changes))


@FUZZ
@given(st.binary(max_size=300), edits)
@example(b"[" * 100_000, [])  # nesting deeper than the parser's recursion limit
@example(b'{"v": 2, "episode": Infinity}', [])  # int(inf): OverflowError before
def test_world_decoder_takes_any_bytes(raw: bytes, changes) -> None:
    decode_world(raw)
    decode_world(mutate(VALID_WORLD, changes))


@FUZZ
@given(
    st.sampled_from(sorted(json.loads(VALID_WORLD))),
    json_values,
    st.sampled_from([None, "payloads", "spawn"]),
)
def test_world_decoder_takes_any_field_value(name: str, value, nest) -> None:
    doc = json.loads(VALID_WORLD)
    if nest is None:
        doc[name] = value
    else:
        doc[nest][name[:2]] = value
    decode_world(json.dumps(doc).encode())


@FUZZ
@given(st.binary(max_size=120), st.booleans(), edits)
def test_seal_takes_any_bytes(raw: bytes, keyed: bool, changes) -> None:
    key_expr = wire.vehicle_state_key("f", 1)
    for payload in (raw, mutate(wire.seal(VALID_STATE, KEY, key_expr), changes)):
        try:
            body = wire.unseal(payload, KEY if keyed else None, key_expr)
        except wire.WireError:
            continue
        decode_state(body)
    assert wire.unseal(wire.seal(raw, KEY, key_expr), KEY, key_expr) == raw


@FUZZ
@given(st.lists(st.tuples(st.floats(allow_nan=True), st.floats(allow_nan=True)), max_size=20))
def test_vehicle_clock_takes_any_samples(samples) -> None:
    clock = VehicleClock()
    for vehicle_s, wall in samples:
        assert clock.update(vehicle_s, wall) in ("ok", "late", "reboot", "jump")
        assert VehicleClock.RATE_RANGE[0] <= clock.rate <= VehicleClock.RATE_RANGE[1]


any_float = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from(
    [3e38, -3e38, 1e308, 0.0, 1e-300]
)
vec3 = st.tuples(any_float, any_float, any_float)
sane = st.floats(-12, 12)
sane3 = st.tuples(sane, sane, st.floats(0, 10))


@settings(FUZZ, max_examples=150)
@given(
    pos=vec3 | sane3,
    cmd=vec3 | sane3,
    prev=vec3 | sane3,
    own=vec3 | sane3,
    elapsed=any_float,
    peers=st.lists(st.tuples(vec3 | sane3, vec3 | sane3), max_size=4),
    buildings=st.lists(st.tuples(*[any_float] * 6) | st.just((1.0, 1.0, 0.0, 2.0, 2.0, 3.0)), max_size=3),
)
def test_safety_layer_takes_any_input(monkeypatch, pos, cmd, prev, own, elapsed, peers, buildings) -> None:
    """A finite move within the speed limit, whatever comes in, from tracks of bounded length."""
    cfg = SafetyConfig()
    fence = safety.Fence.from_world(10.0, 10.0, cfg.fence_margin_u)
    steps: list[int] = []

    def counted(*args, **kwargs):
        steps.append(args[5])  # n_steps
        return PREDICT_TRACKS(*args, **kwargs)

    monkeypatch.setattr(safety, "predict_tracks", counted)
    p = np.array([q for q, _ in peers], np.float64).reshape(-1, 3)
    pv = np.array([v for _, v in peers], np.float64).reshape(-1, 3)
    with np.errstate(all="ignore"):
        out = safety.check_move(
            np.array(pos), np.array(cmd), np.array(prev), elapsed, 0.5, fence,
            np.array(buildings, np.float64).reshape(-1, 6), p, cfg, peer_vel=pv, own_vel=np.array(own),
        )  # fmt: skip
    assert out.vel.shape == (3,) and np.all(np.isfinite(out.vel))
    assert np.linalg.norm(out.vel) <= cfg.max_speed_u_per_s * (1 + 1e-6)
    assert all(n <= safety.MAX_TRACK_STEPS for n in steps)


# ---------------------------------------------------------------------------------------------
# Live: a Zenoh storm on a flying flightlink process
# ---------------------------------------------------------------------------------------------


def storm(world: StandInWorld, fleet: str, n: int, seed: int = 0) -> None:
    """``n`` hostile payloads on the fleet's keys: random bytes, mutated and unsigned states and
    worlds, and, signed with the fleet key (past the seal, for the plausibility rules), forged
    states (3e38 or 50 u/s, ids outside the fleet) and worlds with one spawn point for all."""
    rng = random.Random(seed)
    state_keys = [wire.vehicle_state_key(fleet, k) for k in ("1", "2", "0", "99", "x", "1e3", "-1")]
    keys = [*state_keys, wire.world_state_key(fleet), wire.alive_key(fleet, "junk")]
    valid_world = json.loads(VALID_WORLD)
    for i in range(n):
        kind = i % 5
        key = rng.choice(keys)
        if kind == 0:
            payload = rng.randbytes(rng.randrange(0, 200))
        elif kind == 1:
            payload = mutate(VALID_STATE, [(rng.randrange(64), rng.randrange(256)) for _ in range(3)])
            key = rng.choice(state_keys)
        elif kind == 2:
            vel, vid = rng.choice([(3e38, 3e38, -3e38), (50.0, 0.0, 0.0)]), rng.choice([1, 2])
            if rng.random() < 0.3:
                vel, vid = (0.0, 0.0, 0.0), 200  # not in this fleet
            key = wire.vehicle_state_key(fleet, vid)
            payload = wire.seal(
                wire.VehicleState(vid, i, 1.0, (0.5, 0.0, 3.0), vel, 0).encode(), world.key, key
            )
        elif kind == 3:
            doc = dict(valid_world, phase=rng.choice(["staging", "done", "running"]), sent=time.time())
            doc["spawn"] = {str(j): [0.0, 0.0, 4.0] for j in range(3)}
            key = wire.world_state_key(fleet)
            payload = wire.seal(json.dumps(doc).encode(), world.key, key)
        else:
            doc = dict(
                valid_world, **{rng.choice(sorted(valid_world)): rng.choice([None, "x", [1e308], {}, -1])}
            )
            payload, key = json.dumps(doc).encode(), wire.world_state_key(fleet)
        world.put(key, payload)


def test_flightlink_survives_a_zenoh_storm(tmp_path: Path, bundle3: Path) -> None:
    """A `flightlink run` process of a signed fleet, in the running phase, gets 3000 hostile
    payloads; afterwards it still decides (new running decisions), still publishes its state,
    has dropped and counted every forgery, and ends on SIGTERM with exit 0 and no traceback."""
    port, pilot = start_pilot(Script(step_ms=50, period_wall_s=0.005, duration_wall_s=120))
    (tmp_path / "fleet.key").write_text("storm fleet passphrase")
    world = StandInWorld("storm", 3, key=wire.fleet_key(b"storm fleet passphrase"))
    world.phase = "running"
    args = [*world.zenoh_args(0), "--fleet-key", str(tmp_path / "fleet.key")]
    fl = Flightlink(bundle3, f"tcp:127.0.0.1:{port}", 0, "storm", tmp_path, args)
    try:
        assert wait_for(lambda: len(fl.decisions("running")) >= 5, 60), fl.proc.poll()
        stormer = threading.Thread(target=storm, args=(world, "storm", 3000), daemon=True)
        stormer.start()
        stormer.join(60)
        before, seq = len(fl.decisions()), world.states[0].seq
        assert wait_for(lambda: len(fl.decisions("running")) >= before + 10, 30)
        assert wait_for(lambda: world.states[0].seq >= seq + 10, 30)
        fl.signal(signal.SIGTERM)
        rc, _, err = fl.wait(60)
    finally:
        fl.close()
        pilot.terminate()
        world.close()
    assert rc == 0 and "Traceback" not in err, err[-2000:]
    summary = fl.records()[-1]
    z = summary["zenoh"]
    assert z.get("state_ok", 0) == 0, z  # not one forged peer accepted
    assert z["state_malformed"] > 100 and z["state_implausible"] > 100 and z["world_implausible"] > 100, z
    assert summary["decisions"].get("decision_error", 0) == 0
    assert all(r["phase"] == "running" for r in fl.decisions()[-5:])
