"""The ``sim-bridge`` command line as a process (how flightlink's tests start it)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

SIM_BRIDGE = [sys.executable, "-m", "sim_bridge.cli"]
ROOT = Path(__file__).resolve().parents[2]


def free_base_port() -> int:
    """A port p with p and p + 10 free (two vehicles)."""
    for _ in range(50):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        p = s.getsockname()[1]
        s.close()
        try:
            t = socket.socket()
            t.bind(("127.0.0.1", p + 10))
            t.close()
            return p
        except OSError:
            continue
    raise RuntimeError("no free port pair")


def test_vehicles_process_serves_mavlink_and_stops_on_sigterm():
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    base = free_base_port()
    proc = subprocess.Popen(
        [*SIM_BRIDGE, "vehicles", "--n", "2", "--speedup", "10", "--base-port", str(base)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        lines = [proc.stdout.readline() for _ in range(3)]
        assert "2 vehicles" in lines[0]
        assert f"vehicle 1: sysid 2  tcp:127.0.0.1:{base + 10}" in lines[2]
        conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{base + 10}", source_system=245)
        hb = conn.wait_heartbeat(timeout=10)
        assert hb is not None and hb.get_srcSystem() == 2
        conn.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(15) == 0
        assert "stopped at vehicle time" in proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["vehicles", "--n", "0"], "--n: need at least one vehicle"),
        (["vehicles", "--world", "/nonexistent.yaml"], "cannot read config"),
        (["vehicles", "--signing-key", "/nonexistent.key"], "cannot read the signing key"),
        (["sitl", "--autopilot", "ardupilot", "--binary", "/nonexistent"], "waf configure"),
        (
            ["world", "--source", "mavlink", "--connect", *["tcp:127.0.0.1:1"] * 6],
            "one MAVLink URL per vehicle, 1 to 5",
        ),
        (["world", "--n", "6"], "--n 6: the world has 5 UAVs; fly 1 to 5 of them"),
        (["world", "--bundle", "/nonexistent"], "no such bundle directory"),
        (
            ["vehicles", "--base-port", "70000"],
            "--base-port 70000: the 5 vehicles need TCP ports 70000..70040",
        ),
    ],
)
def test_user_errors_are_one_line_exit_2(argv, message):
    res = subprocess.run([*SIM_BRIDGE, *argv], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert res.returncode == 2
    assert message in res.stderr and "Traceback" not in res.stderr


def test_port_in_use_is_a_user_error():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    port = s.getsockname()[1]
    try:
        res = subprocess.run(
            [*SIM_BRIDGE, "vehicles", "--n", "1", "--base-port", str(port), "--duration", "1"],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=60,
        )
    finally:
        s.close()
    assert res.returncode == 2 and f"cannot listen on 127.0.0.1:{port}" in res.stderr


def test_help_lists_the_subcommands():
    res = subprocess.run([*SIM_BRIDGE, "--help"], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert res.returncode == 0
    for cmd in ("vehicles", "sitl", "world", "bench"):
        assert cmd in res.stdout
    res = subprocess.run(
        [*SIM_BRIDGE, "vehicles", "--help"], capture_output=True, text=True, cwd=ROOT, timeout=60
    )
    assert "--speedup" in res.stdout and "--signing-key" in res.stdout


@pytest.mark.parametrize("signed", [False, True])
def test_world_process_publishes_staging_snapshots_and_serves_vehicles(tmp_path, signed: bool):
    """``sim-bridge world --source fleet`` (one process: vehicles + world server), as issue 8's
    harness runs it; with ``--fleet-key`` its snapshots are signed with the fleet key."""
    from sim_bridge.world_server import zenoh_session
    from uavlds import wire

    zport = free_base_port()
    base = free_base_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    (tmp_path / "fleet.key").write_text("a fleet passphrase\n")
    key = wire.fleet_key(b"a fleet passphrase") if signed else None
    proc = subprocess.Popen(
        [
            *SIM_BRIDGE, "world", "--source", "fleet", "--n", "5", "--speedup", "5",
            "--base-port", str(base), "--fleet", "clitest", "--zenoh-listen", endpoint, "--seed", "4",
            *(["--fleet-key", str(tmp_path / "fleet.key")] if signed else []),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )  # fmt: skip
    got = []
    session = None
    try:
        assert "publishing uavlds/clitest/world/state" in proc.stdout.readline()
        assert f"tcp:127.0.0.1:{base}" in proc.stdout.readline()
        session = zenoh_session(connect=[endpoint])
        raw = []
        key_expr = wire.world_state_key("clitest")

        def heard(sample) -> None:
            raw.append(bytes(sample.payload))
            got.append(wire.WorldSnapshot.decode(wire.unseal(raw[-1], key, key_expr)))

        sub = session.declare_subscriber(key_expr, heard)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not got:
            time.sleep(0.05)
        assert got and got[-1].phase == "staging" and sorted(got[-1].spawn) == [0, 1, 2, 3, 4]
        if signed:  # without the key (or with another) the same bytes are refused
            with pytest.raises(wire.WireError, match="no fleet key"):
                wire.unseal(raw[-1], None, key_expr)
            with pytest.raises(wire.WireError, match="bad signature"):
                wire.unseal(raw[-1], wire.fleet_key(b"other"), key_expr)
        sub.undeclare()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0
    finally:
        if session is not None:
            session.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


def test_sim_bridge_never_imports_torch_or_flightlink():
    code = (
        "import sys\n"
        "import sim_bridge.cli, sim_bridge.world_server, sim_bridge.bench, sim_bridge.sitl, sim_bridge.vehicles\n"
        "sim_bridge.cli.build_parser()\n"
        "bad = [m for m in sys.modules if m == 'torch' or m.startswith(('torch.', 'flightlink'))]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True, timeout=120)


def test_sitl_command_launches_children_and_stops_them(tmp_path):
    # stand-in for PX4's px4 binary (mock: no SITL here), records its argv and environment, then waits
    (tmp_path / "build" / "bin").mkdir(parents=True)
    fake = tmp_path / "build" / "bin" / "px4"
    fake.write_text(
        f"#!{sys.executable}\n"
        "import json, os, sys, time\n"
        "env = {k: v for k, v in os.environ.items() if k.startswith('PX4_')}\n"
        "open('args.json', 'w').write(json.dumps({'argv': sys.argv[1:], 'env': env, 'pid': os.getpid()}))\n"
        "time.sleep(120)\n"
    )
    fake.chmod(0o755)
    work = tmp_path / "work"
    proc = subprocess.Popen(
        [
            *SIM_BRIDGE,
            "sitl",
            "--autopilot",
            "px4",
            "--binary",
            str(fake),
            "--n",
            "2",
            "--workdir",
            str(work),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        assert "2 px4 SITL instances" in proc.stdout.readline()
        lines = [proc.stdout.readline() for _ in range(2)]  # the lowest free instance numbers
        indices = [int(line.split()[1].rstrip(":")) for line in lines]
        assert f"udpin:127.0.0.1:{14540 + indices[0]}" in lines[0]
        records = [work / f"px4_{i}" / "args.json" for i in indices]
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not all(r.exists() and r.stat().st_size for r in records):
            time.sleep(0.05)
        recs = [json.loads(r.read_text()) for r in records]
        assert recs[1]["argv"][:2] == ["-i", str(indices[1])] and recs[1]["env"]["PX4_SIMULATOR"] == "sihsim"
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0
        for rec in recs:  # the launcher took its children down with it
            with pytest.raises(ProcessLookupError):
                os.kill(rec["pid"], 0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
