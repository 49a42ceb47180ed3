"""``flightlink bench``: the onboard runtime's numbers on this machine.

* **Decision latency**: a real ``flightlink run`` process flies against a scripted autopilot
  (:mod:`flightlink.scripted`, in its own process) whose vehicle clock advances one decision
  period per LOCAL_POSITION_NED, so every message triggers a decision; a running-phase world
  snapshot comes over Zenoh. Measured inside flightlink from the telemetry message's arrival
  (socket read) to the setpoint written to the socket: observation, ONNX inference, safety.
* **Setpoint-stream jitter**: deviation of the stream thread's send intervals from its period.
* **Start-up**: from spawning ``flightlink run`` to its first HEARTBEAT at the autopilot
  (interpreter, imports, bundle verification, Zenoh session, connection). **RSS**: the
  process's peak resident memory (VmHWM).
* **Peer-state latency**: 5 and 50 vehicles, each its own Zenoh session (spread over spawned
  processes), publish VehicleState at 10 Hz; one vehicle's session hears them all and
  measures publish-to-callback latency (same machine, same clock).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from flightlink.config import ZenohConfig
from flightlink.log import read_log
from uavlds import wire

DEFAULT_BUNDLE = Path("bundles/default")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _vm(pid: int, field: str) -> float:
    """VmRSS / VmHWM of a process in MB (0 if gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def bench_decisions(bundle: Path, n_decisions: int) -> dict:
    """Latency, jitter, start-up and RSS of one real ``flightlink run`` process (see the module docstring)."""
    from flightlink.peers import open_session
    from flightlink.policy import Policy
    from flightlink.scripted import Script, serve

    world = Policy(bundle, 0).world
    ctx = mp.get_context("spawn")
    port, zport = _free_port(), _free_port()
    events = ctx.Queue()
    script = Script(step_ms=round(world.dt_s * 1000), period_wall_s=0.004, duration_wall_s=120.0)
    pilot = ctx.Process(target=serve, args=(port, script, events), daemon=True)
    pilot.start()
    session = open_session(ZenohConfig(listen=(f"tcp/127.0.0.1:{zport}",)))
    half = world.half_extent_u - 1.0
    snap = wire.WorldSnapshot(
        0.0,
        0,
        0,
        ((half, half, 0.0), (-half, -half, 0.0)),
        (half, half, world.waiting_box_height_u(big=True)),
        (-half, -half, world.waiting_box_height_u(big=False)),
        ((2.0, 2.0, 0.0, 3.0, 3.0, 1.5),),
        phase="running",
    )
    logs = Path(tempfile.mkdtemp(prefix="flightlink-bench-"))
    cmd = [
        sys.executable, "-m", "flightlink.cli", "run", "--bundle", str(bundle), "--connect", f"tcp:127.0.0.1:{port}",
        "--vehicle", "0", "--fleet", "bench", "--zenoh-connect", f"tcp/127.0.0.1:{zport}",
        "--max-decisions", str(n_decisions), "--log-dir", str(logs),
    ]  # fmt: skip
    time.sleep(0.5)  # let the scripted autopilot's port open before timing the start-up
    t0 = time.time()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    hwm = 0.0
    startup_s = None
    try:
        while proc.poll() is None:
            session.put(wire.world_state_key("bench"), snap.encode())
            hwm = max(hwm, _vm(proc.pid, "VmHWM"))
            while not events.empty():
                name, t, _ = events.get()
                if name == "first_heartbeat" and startup_s is None:
                    startup_s = t - t0
            time.sleep(0.05)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        pilot.terminate()
        session.close()
    if proc.returncode != 0:
        raise RuntimeError(f"flightlink run failed ({proc.returncode}): {err.strip().splitlines()[-1:]}")
    while not events.empty():  # the first heartbeat may be read only after the process ended
        name, t, _ = events.get()
        if name == "first_heartbeat" and startup_s is None:
            startup_s = t - t0
    (run,) = logs.iterdir()
    _, records = read_log(run)
    summary = records[-1]
    lat = np.array(
        [r["latency_ms"] for r in records if r.get("kind") == "decision" and r.get("phase") == "running"]
    )
    return {
        "decision_latency_ms": {
            "median": float(np.median(lat)),
            "p99": float(np.percentile(lat, 99)),
            "n": len(lat),
        },
        "setpoint_jitter_ms": summary["stream"],
        "startup_s": startup_s,
        "rss_mb": hwm,
        "safety": {k: v for k, v in summary["decisions"].items() if k.startswith("safety_")},
    }


def _publish(endpoint: str, fleet: str, ids: list[int], rate_hz: float, duration_s: float) -> None:
    """Spawned process: one Zenoh session per vehicle id, each publishing at ``rate_hz`` with wall timestamps."""
    from flightlink.peers import open_session

    sessions = [open_session(ZenohConfig(connect=(endpoint,))) for _ in ids]
    pubs = [s.declare_publisher(wire.vehicle_state_key(fleet, i)) for s, i in zip(sessions, ids)]
    period = 1.0 / rate_hz
    start = time.monotonic() + 1.0  # connections settle
    due = [start + period * k / len(ids) for k in range(len(ids))]  # spread the phases
    seq = [0] * len(ids)
    end = start + duration_s
    while time.monotonic() < end:
        k = int(np.argmin(due))
        delay = due[k] - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        state = wire.VehicleState(
            ids[k], seq[k], 0.1 * seq[k], (0.0, 0.0, 3.0), (0.0, 0.0, 0.0), 0
        )  # sent: now
        pubs[k].put(state.encode())
        seq[k] += 1
        due[k] += period
    for s in sessions:
        s.close()


def bench_peers(n_vehicles: int, seconds: float, rate_hz: float = 10.0) -> dict:
    """Publish-to-callback latency of VehicleState heard by one vehicle from ``n_vehicles`` others."""
    from flightlink.peers import open_session

    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    session = open_session(ZenohConfig(listen=(endpoint,)))
    lat: list[float] = []

    def on_state(sample) -> None:
        try:
            s = wire.VehicleState.decode(sample.payload.to_bytes())
            lat.append((time.time() - s.sent_unix_s) * 1000.0)
        except Exception:  # a bench sample that does not decode is just not counted
            pass

    sub = session.declare_subscriber(wire.vehicle_state_wildcard("peerbench"), on_state)
    ctx = mp.get_context("spawn")
    n_proc = min(n_vehicles, 5)
    groups = [list(range(n_vehicles))[k::n_proc] for k in range(n_proc)]
    procs = [
        ctx.Process(target=_publish, args=(endpoint, "peerbench", g, rate_hz, seconds), daemon=True)
        for g in groups
    ]
    for p in procs:
        p.start()
    for p in procs:
        p.join(seconds + 60)
    sub.undeclare()
    session.close()
    a = np.array(lat[len(lat) // 10 :] or [np.nan])  # drop the first tenth (connections warming up)
    expected = n_vehicles * rate_hz * seconds
    return {
        "p50": float(np.median(a)),
        "p99": float(np.percentile(a, 99)),
        "max": float(np.max(a)),
        "received": len(lat),
        "expected": int(expected),
    }


def run_bench(args: argparse.Namespace) -> int:
    from flightlink.errors import FlightlinkError

    bundle = Path(args.bundle) if args.bundle else DEFAULT_BUNDLE
    if not (bundle / "manifest.json").is_file():
        raise FlightlinkError(
            f"{bundle}: no policy bundle there; pass --bundle DIR (e.g. one made by `uavlds export`)"
        )
    load = os.getloadavg()[0]
    print(f"flightlink bench: bundle {bundle}, {os.cpu_count()} CPUs, load average {load:.1f}", flush=True)
    d = bench_decisions(bundle, args.decisions)
    lat = d["decision_latency_ms"]
    jit = d["setpoint_jitter_ms"]
    print(
        f"{'decision latency (telemetry in -> setpoint out)':<50} median {lat['median']:.3f} ms  p99 {lat['p99']:.3f} ms  (n={lat['n']})"
    )
    print(
        f"{'setpoint stream jitter':<50} p50 {jit['jitter_p50']:.3f} ms  p99 {jit['jitter_p99']:.3f} ms  (period {jit['period']:.0f} ms)"
    )
    print(f"{'start-up (spawn -> first HEARTBEAT)':<50} {d['startup_s']:.3f} s")
    print(f"{'peak resident memory':<50} {d['rss_mb']:.1f} MB")
    peers = {}
    for n in (5, 50):
        peers[str(n)] = p = bench_peers(n, args.peer_seconds)
        print(
            f"{f'peer-state latency, {n} vehicles at 10 Hz':<50} p50 {p['p50']:.3f} ms  p99 {p['p99']:.3f} ms  ({p['received']}/{p['expected']} samples)"
        )
    result = {
        "decision_latency_ms": {"median": lat["median"], "p99": lat["p99"]},
        "setpoint_jitter_ms": {"p50": jit["jitter_p50"], "p99": jit["jitter_p99"]},
        "startup_s": d["startup_s"],
        "rss_mb": d["rss_mb"],
        "peer_latency_ms": {k: {"p50": v["p50"], "p99": v["p99"]} for k, v in peers.items()},
        "load_average": load,
    }
    if args.json:
        print(json.dumps(result))
    return 0
