"""The emulation (``sim-bridge vehicles``) against real ArduCopter SITL: one scripted conversation
(``conformance.converse``) played against both, answers compared.

What flightlink relies on must be the same: ACK results, mode numbers, the armed flag and mode
in HEARTBEAT, parameter echoes, which messages arrive and at what rate, DISARM_DELAY and
GUID_TIMEOUT. What differs by design or by model is listed in docs/sim_bridge.md ("Conformance
with real ArduCopter") and checked here to stay what it is said to be.
"""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
from conformance import STREAMS, converse
from sitl_helpers import ARDUPILOT, free_instance, needs_ardupilot

pytestmark = [needs_ardupilot, pytest.mark.slow]

SAME = (
    "heartbeat",
    "unrequested",
    "interval",
    "interval_unknown_id",
    "bad_command",
    "param_read",
    "param_set_echo",
    "param_set_unknown_echo",
    "mode_guided",
    "mode_unknown",
    "arm",
    "arm_again",
    "takeoff",
    "land",
)
"""Steps whose answers must be equal."""


def real_transcript(tmp_path: Path) -> dict:
    from sim_bridge.airframe import GeoOrigin
    from sim_bridge.sitl import Launcher, ardupilot_instances, find_binary

    binary = find_binary("ardupilot", str(ARDUPILOT / "arducopter"))
    (inst,) = ardupilot_instances(binary, 1, tmp_path, GeoOrigin(), None, free_instance(1))
    inst.argv += ["--speedup", "10"]
    launcher = Launcher([inst])
    launcher.start()
    try:
        return converse(inst.mavlink)
    finally:
        launcher.stop()


def emulated_transcript() -> dict:
    from sim_bridge.vehicles import Fleet, FleetConfig

    fleet = Fleet(FleetConfig(n=1, speedup=10, base_port=0, ekf_ready_s=20))  # arming before: refused
    stop = threading.Event()
    thread = threading.Thread(target=lambda: fleet.run(should_stop=stop.is_set), daemon=True)
    thread.start()
    try:
        return converse(f"tcp:127.0.0.1:{fleet.ports[0]}")
    finally:
        stop.set()
        thread.join(10)
        fleet.close()


def test_the_emulation_answers_as_real_arducopter(tmp_path: Path) -> None:
    real, emu = real_transcript(tmp_path), emulated_transcript()
    differ = {k: (real[k], emu[k]) for k in SAME if real[k] != emu[k]}
    assert not differ, f"real vs emulated: {differ}"
    assert real["heartbeat"] == (2, 3, 0, True)  # quadrotor, ArduPilotMega, STABILIZE, custom mode
    assert real["mode_guided"] == (0, True) and real["land"] == (0, True, True)
    for t in (real, emu):
        assert t["arm_before_ready"][0] == 4  # MAV_RESULT_FAILED, then retried by flightlink
        assert t["arm_before_ready"][1] and "Arm: " in t["arm_before_ready"][1][0]
        for name, hz in STREAMS.items():
            assert t["rates_hz"][name] == pytest.approx(hz, rel=0.15), (name, t["rates_hz"])
        assert 9.0 <= t["disarm_delay_s"] <= 11.0
        assert 3.0 <= t["guid_timeout_stop_s"] <= 5.0  # GUID_TIMEOUT 3 s, then braking
        assert t["velocity_speed_mps"] == pytest.approx(2.0, abs=0.15)
        assert t["position_s"] is not None
    # the differences that remain, as documented
    assert real["ekf_ready_s"] > 35 and emu["ekf_ready_s"] == pytest.approx(20, abs=1)
    assert real["param_count"] > 1000 and emu["param_count"] < 50
    assert real["takeoff_s"] > 1.5 * emu["takeoff_s"]  # ArduCopter's takeoff ramps its climb rate
    assert real["velocity_rise_s"] > emu["velocity_rise_s"]  # its jerk-limited velocity shaping
