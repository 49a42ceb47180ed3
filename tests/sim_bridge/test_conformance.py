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
from conformance import STREAMS, converse, converse_gcs
from sitl_helpers import ARDUPILOT, free_instance, needs_ardupilot, sitl

pytestmark = [needs_ardupilot, pytest.mark.slow, sitl]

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
    "ekf_origin",
    "ekf_origin_unasked",
    "arm",
    "arm_again",
    "takeoff",
    "land",
)
"""Steps whose answers must be equal."""


SAME_GCS = (
    "clear",
    "list_after_clear",
    "auto_empty",
    "goto_not_guided",
    "upload",
    "download",
    "upload_too_big",
    "upload_bad_lat",
    "fence_list",
    "upload_again",
    "set_current",
    "request_float",
    "reposition_landed",
    "auto_landed",
    "auto_landed_alt_m",
    "auto_landed_state",
    "arm",
    "takeoff",
    "reposition_int",
    "reposition_long",
    "reposition_zero",
    "reposition_bad_frame",
    "goto_item_int",
    "goto_item_float_ints",
    "goto_item_float",
    "change_speed",
    "reposition_loiter_no_flag",
    "reposition_loiter_flag",
    "reposition_loiter_mode",
    "auto",
    "mission_start",
    "mission_start_climbs",
    "mission_start_mode",
)
"""Steps of the ground station's conversation whose answers must be equal."""


def real_transcript(tmp_path: Path, converse=converse) -> dict:
    from sim_bridge.sitl import Launcher, ardupilot_instances, find_binary
    from uavlds.geodesy import GeoOrigin

    binary = find_binary("ardupilot", str(ARDUPILOT / "arducopter"))
    # stock: the emulation answers as ArduCopter does with its own tuning (sitl.ARDUPILOT_TRACKING off)
    (inst,) = ardupilot_instances(binary, 1, tmp_path, GeoOrigin(), None, free_instance(1), tuning="stock")
    inst.argv += ["--speedup", "10"]
    launcher = Launcher([inst])
    launcher.start()
    try:
        return converse(inst.mavlink)
    finally:
        launcher.stop()


def emulated_transcript(converse=converse) -> dict:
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
    assert real["ekf_origin"] == (0, True) and real["ekf_origin_unasked"]  # flightlink's --world-origin
    # the differences that remain, as documented
    assert real["ekf_ready_s"] > 35 and emu["ekf_ready_s"] == pytest.approx(20, abs=1)
    assert real["param_count"] > 1000 and emu["param_count"] < 50
    assert real["takeoff_s"] > 1.5 * emu["takeoff_s"]  # ArduCopter's takeoff ramps its climb rate
    assert real["velocity_rise_s"] > emu["velocity_rise_s"]  # its jerk-limited velocity shaping


def test_ground_station_commands_and_missions_are_answered_as_by_real_arducopter(tmp_path: Path) -> None:
    real, emu = real_transcript(tmp_path, converse_gcs), emulated_transcript(converse_gcs)
    differ = {k: (real[k], emu[k]) for k in SAME_GCS if real[k] != emu[k]}
    assert not differ, f"real vs emulated: {differ}"
    assert real["upload"][1] == 0 and real["reposition_int"] == 0 and real["auto"] == 0  # the script is sane

    def flown(t: dict) -> list[str]:
        texts = [x for x in t["texts"] if x.startswith(("Mission: ", "Reached command"))]
        return texts[: texts.index("Mission: 5 Land") + 1]

    assert flown(real) == flown(emu)
    for t in (real, emu):
        for step in ("reposition_int_s", "goto_item_int_s", "goto_item_float_s", "auto_landed_s"):
            assert t[step] is not None, step
        assert t["change_speed_top_mps"] == pytest.approx(2.0, abs=0.5)
        assert t["auto_end_ned"] == pytest.approx((12.0, 12.0), abs=1.5)
        assert set(real["auto_reached"]) <= set(t["auto_reached"])  # ArduCopter coalesces quick ones
    # the differences that remain, as documented
    assert real["ftp_param"][0] == 128 and emu["ftp_param"] == (129, 10)  # @PARAM: ACK vs NAK "not found"
    assert real["list_after_bad"] == 2 and emu["list_after_bad"] == 6  # a refused upload: mix vs kept
