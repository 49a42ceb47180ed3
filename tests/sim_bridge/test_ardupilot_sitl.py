"""Real ArduCopter SITL in the loop (``../shared/sitl/ardupilot``; skipped, saying so, without it).

(``sim-bridge eval`` on real ArduCopter, and its clean-up when interrupted or killed, is in
tests/e2e/test_ardupilot_eval.py, beside the other harness tests and their ferry bundle.)

- one vehicle on our JSBSim airframe over the JSON backend (``sim-bridge sitl --physics jsbsim``)
  through flightlink's whole checklist: GUIDED, arm, takeoff, decision loop, land on exit;
- a taken port: refused before the start, and recognised in the log of an instance that lost
  the race for it.

Instance numbers start at 20 and are chosen with all their ports free (other tests on this
machine use the low ones). Every wait is on the vehicles' own clock or generous.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import time
from pathlib import Path

import pytest
from sitl_helpers import ARDUPILOT, REPO, Watched, bin_path, free_instance, needs_ardupilot, sitl

from sim_bridge.eval import free_port

pytestmark = [needs_ardupilot, pytest.mark.slow, sitl]

os.environ["MAVLINK20"] = "1"


def decision_log(log_dir: Path) -> list[dict]:
    (path,) = log_dir.glob("*/decisions.jsonl")
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_an_ardupilot_json_vehicle_flies_the_whole_checklist(tmp_path: Path) -> None:
    from pymavlink import mavutil

    i = free_instance(1, json_backend=True)
    sitl = Watched(
        [
            bin_path("sim-bridge"),
            "sitl",
            "--autopilot",
            "ardupilot",
            "--binary",
            str(ARDUPILOT / "arducopter"),
        ]
        + ["--n", "1", "--instance", str(i), "--speedup", "10", "--workdir", str(tmp_path / "sitl")]
    )
    fleet_yaml = tmp_path / "fleet.yaml"
    fleet_yaml.write_text("link: {link_lost_wall_s: 30}\n")  # a loaded host can stall lock-step physics
    flight = truth = None
    try:
        assert sitl.wait_line(f"instance {i}: sysid 1", 60), sitl.output
        flight = Watched(
            [bin_path("flightlink"), "run", "--bundle", str(REPO / "bundles" / "default"), "--vehicle", "0"]
            + ["--connect", f"tcp:127.0.0.1:{5760 + 10 * i}", "--fleet", f"t{os.getpid()}"]
            + ["--zenoh-listen", f"tcp/127.0.0.1:{free_port()}", "--config", str(fleet_yaml)]
            + ["--log-dir", str(tmp_path / "logs"), "--max-decisions", "20", "--on-exit", "land"]
        )
        # SERIAL1 opens once flightlink is on SERIAL0: retried until then
        truth = mavutil.mavlink_connection(
            f"tcp:127.0.0.1:{5762 + 10 * i}", source_system=250, retries=600, reconnect_delay=0.2
        )
        truth.wait_heartbeat(timeout=60)
        truth.mav.command_long_send(1, 1, 511, 0, 33, 2e5, 0, 0, 0, 0, 0)  # GLOBAL_POSITION_INT, 5 Hz
        top_m, modes = 0.0, []
        deadline = time.monotonic() + 400  # a backstop only: the flight's own waits are on its clock
        while (flight.proc.poll() is None or not modes or modes[-1] != 9) and time.monotonic() < deadline:
            msg = truth.recv_match(type=["GLOBAL_POSITION_INT", "HEARTBEAT"], blocking=True, timeout=1)
            assert flight.proc.poll() in (None, 0), flight.output
            if msg is None:
                continue
            if msg.get_type() == "GLOBAL_POSITION_INT":
                top_m = max(top_m, msg.relative_alt / 1000)
            elif msg.get_srcComponent() == 1:
                modes.append(msg.custom_mode)
        assert flight.wait(30) == 0, flight.output
    finally:
        if truth is not None:
            truth.close()
        for w in (flight, sitl):
            if w is not None and w.proc.poll() is None:
                w.proc.send_signal(signal.SIGTERM)
        assert sitl.wait(30) == 0, sitl.output
        for w in (flight, sitl):
            if w is not None:
                w.close()
    log = decision_log(tmp_path / "logs")
    assert log[0]["kind"] == "header" and log[-1]["kind"] == "summary"
    events = [r for r in log if r["kind"] == "event"]
    assert [e["what"] for e in events] == ["airborne", "waiting_for_world", "exit"]  # no world server here
    assert events[-1]["reason"] == "done" and events[-1]["on_exit"] == "land"
    assert log[-1]["decisions"]["decisions"] == 20
    assert 4 in modes and modes[-1] == 9  # GUIDED, then LAND on exit
    assert top_m > 0.9 * 3 * 2.0  # takeoff_alt_u 3 at 2 m/u (bundles/default's world)
    assert sitl.left_alive() == []


def test_a_taken_port_is_refused_and_recognised_in_the_log(tmp_path: Path) -> None:
    from sim_bridge.sitl import Launcher, SitlError, ardupilot_instances, find_binary
    from uavlds.geodesy import GeoOrigin

    i = free_instance(1)
    binary = find_binary("ardupilot", str(ARDUPILOT / "arducopter"))
    blocker = socket.create_server(("127.0.0.1", 5760 + 10 * i))
    try:
        (inst,) = ardupilot_instances(binary, 1, tmp_path / "a", GeoOrigin(), None, i)
        with pytest.raises(SitlError, match=f"port TCP {5760 + 10 * i} already in use"):
            Launcher([inst]).start()
        inst.ports = []  # as if the port was taken between the check and the start
        launcher = Launcher([inst])
        launcher.start()
        try:
            deadline = time.monotonic() + 30
            while launcher.alive()[0] and time.monotonic() < deadline:
                time.sleep(0.05)
            assert launcher.problem() == (
                f"SITL instance {i}: a port is taken (bind failed on port {5760 + 10 * i} - Address already "
                "in use); choose other instance numbers"
            )
        finally:
            launcher.stop()
    finally:
        blocker.close()
