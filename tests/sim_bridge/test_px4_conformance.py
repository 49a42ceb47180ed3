"""Real PX4 v1.15 SITL (SIH, lock-step at 4x) through the conversation that real ArduCopter and
the emulation get (``conformance.converse``, with :data:`conformance.PX4`'s way of saying each
step): what PX4 answers, recorded and checked against the differences that docs/sim_bridge.md
("Conformance with real PX4") lists, each with how flightlink handles it.

PX4 comes from ``../shared/sitl/px4`` next to the repository (``UAVLDS_SITL_DIR`` names another
``sitl`` folder); without it this test skips. Instance numbers start at 5 and skip any whose
lock file exists or whose ports are taken.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import pytest
from conformance import ARDUPILOT, PX4, STREAMS, converse
from sitl_helpers import PX4_BIN, needs_px4, sitl

pytestmark = [pytest.mark.slow, needs_px4, sitl]
SPEED = 4.0
"""PX4_SIM_SPEED_FACTOR; COM_OF_LOSS_T is SPEED s of vehicle time (1 s of wall time)."""
LOITER = (4 << 16) | (3 << 24)


def px4_transcript(workroot: Path) -> dict:
    from sim_bridge.sitl import Launcher, free_px4_indices, px4_instances
    from uavlds.geodesy import GeoOrigin

    (index,) = free_px4_indices(1, first=5)
    (inst,) = px4_instances(PX4_BIN.resolve(), 1, workroot, GeoOrigin(), SPEED, [index])
    launcher = Launcher([inst])
    launcher.start()
    try:
        # PX4 answers no command before its startup script ends (seconds to tens of seconds here)
        log = inst.workdir / "sitl.log"
        deadline = time.monotonic() + 120
        while "Startup script returned successfully" not in log.read_text(errors="replace"):
            assert time.monotonic() < deadline and all(launcher.alive()), log.read_text()[-2000:]
            time.sleep(0.2)
        return converse(inst.mavlink, dataclasses.replace(PX4, param=("COM_OF_LOSS_T", SPEED)))
    finally:
        launcher.stop()


def test_real_px4_answers_the_conversation_as_documented(tmp_path: Path) -> None:
    px4 = px4_transcript(tmp_path)
    print(json.dumps(px4))  # the transcript, for docs/sim_bridge.md
    # the same as ArduCopter's answers (test_conformance.py), where flightlink relies on them
    assert px4["heartbeat"][:2] == (2, 12) and px4["heartbeat"][3]  # quadrotor, PX4, custom modes
    assert px4["interval"] == dict.fromkeys(PX4.streams, 0)  # every SET_MESSAGE_INTERVAL ACCEPTED
    for name, hz in PX4.streams.items():
        assert px4["rates_hz"][name] == pytest.approx(hz, rel=0.15), (name, px4["rates_hz"])
    assert px4["bad_command"] == 3  # UNSUPPORTED
    assert px4["param_read"] == SPEED and px4["param_set_echo"] == SPEED
    assert px4["param_set_unknown_echo"] is False
    assert px4["mode_guided"] == (0, True)  # OFFBOARD, disarmed and with no stream yet
    assert px4["arm"] == 0 and px4["arm_again"] == 0
    delay = px4["disarm_delay_s"]  # COM_DISARM_PRFLT 10 s, as DISARM_DELAY
    assert delay is not None and 9.0 <= delay <= 11.0, px4["disarm_tries"]
    assert px4["takeoff_s"] is not None and px4["velocity_speed_mps"] > 1.2
    assert px4["position_s"] is not None
    assert px4["land"] == (0, True, True)  # AUTO.LAND shown, disarmed by landing
    # the differences, as documented
    assert set(STREAMS) - set(PX4.streams) == {"EKF_STATUS_REPORT"}  # ArduPilot's readiness message
    assert {"LOCAL_POSITION_NED", "SYS_STATUS", "HOME_POSITION"} <= set(px4["unrequested"])
    assert px4["param_count"] > 800
    result, texts = px4["arm_before_ready"]
    assert result == 1  # TEMPORARILY_REJECTED (ArduCopter: FAILED); flightlink retries both
    assert texts == ["Arming denied: Resolve system health failures first"]  # after our GCS HEARTBEAT
    assert px4["ekf_ready_s"] is None  # in OFFBOARD with no stream, PX4's checks never pass ...
    assert px4["mode_guided_streamed"] == (0, True) and px4["ready_streamed_s"] < 5.0  # ... until one runs
    assert px4["takeoff"] is None  # flightlink climbs on a setpoint (ARDUPILOT sends NAV_TAKEOFF)
    mode, after_s = px4["stream_lost"]  # no GUID_TIMEOUT: PX4 leaves OFFBOARD and holds
    assert mode == LOITER and SPEED - 0.5 <= after_s <= SPEED + 2.0, px4["stream_lost"]
    assert px4["mode_guided_after_loss"] == (0, True)
    assert not ARDUPILOT.offboard and PX4.offboard
