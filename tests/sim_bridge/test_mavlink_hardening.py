"""The vehicle's MAVLink endpoint against a hostile or careless network (issue 22, items 7-9).

Real TCP on loopback against vehicles in a thread (conftest) or `sim-bridge vehicles` as a
process; the handlers' properties with hypothesis on a vehicle in this process.
"""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mavfuzz import frames

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from sim_bridge.eval import free_port  # noqa: E402
from sim_bridge.mavlink_vehicle import (  # noqa: E402
    ACCEL_XY_MAX_MSS,
    ACCEL_Z_MAX_MSS,
    GUIDED,
    MAX_TARGET_M,
    YAW_RATE_MAX_RPS,
    MavlinkVehicle,
)
from uavlds.mavlink_signing import ClockSigning, SignedMAVLink, timestamp_now  # noqa: E402

mavutil.set_dialect("ardupilotmega")
M = mavutil.mavlink
LOITER, POS_MASK, VEL_MASK = 5, 3576, 3527
KEY = bytes(range(32))


def _stamp(msg) -> int:
    """The signing timestamp of a received signed message (10 us units since 2015)."""
    buf = msg.get_msgbuf()
    low, high = int.from_bytes(buf[-12:-8], "little"), int.from_bytes(buf[-8:-6], "little")
    return low + (high << 32)


def _acks(sock: socket.socket, until_command: int, timeout_s: float = 10.0) -> list:
    """COMMAND_ACKs read from a raw client socket, up to and including the one for ``until_command``."""
    parser = M.MAVLink(None)
    parser.robust_parsing = True
    out, deadline = [], time.monotonic() + timeout_s
    sock.settimeout(0.2)
    while time.monotonic() < deadline:
        try:
            data = sock.recv(65536)
        except TimeoutError:
            continue
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == "COMMAND_ACK":
                out.append(msg)
                if msg.command == until_command:
                    return out
    raise TimeoutError(f"no COMMAND_ACK for {until_command}")


def test_signing_timestamp_follows_the_clock(make_fleet, client_factory):
    fleet = make_fleet(signing_key=KEY)
    c = client_factory(fleet.ports[0], signing_key=KEY)
    first = _stamp(c.heartbeat())
    time.sleep(2.0)  # ~40 heartbeats at 20x: pymavlink's +1 per message would add ~40, the clock 200000
    later = c.wait("HEARTBEAT", lambda m: _stamp(m) > first + 100_000)
    assert _stamp(later) <= timestamp_now() + 1  # never ahead of the clock


def test_replayed_signed_command_is_refused_on_a_new_connection(make_fleet, client_factory):
    """A signed command captured on one connection and replayed on another is as old there."""
    fleet = make_fleet(signing_key=KEY)
    good = client_factory(fleet.ports[0], signing_key=KEY)
    good.heartbeat()
    mav = SignedMAVLink(None, srcSystem=245, srcComponent=190)
    mav.signing = ClockSigning(KEY, link_id=7)
    captured = mav.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, LOITER, 0, 0, 0, 0, 0).pack(mav)
    with socket.create_connection(("127.0.0.1", fleet.ports[0])) as first:
        first.sendall(captured)
        assert _acks(first, M.MAV_CMD_DO_SET_MODE)[-1].result == M.MAV_RESULT_ACCEPTED
    assert good.set_mode(GUIDED) == M.MAV_RESULT_ACCEPTED
    fresh = mav.command_long_encode(
        1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0
    )
    with socket.create_connection(("127.0.0.1", fleet.ports[0])) as second:
        second.sendall(captured + fresh.pack(mav))  # the replay, then a genuine newer message
        acks = _acks(second, M.MAV_CMD_REQUEST_MESSAGE)
    assert [a.command for a in acks] == [M.MAV_CMD_REQUEST_MESSAGE]  # the replay got nothing
    assert fleet.vehicles[0].mode == GUIDED


def test_acks_go_to_the_sender_only(make_fleet, client_factory):
    fleet = make_fleet()
    a = client_factory(fleet.ports[0], source_system=200)
    b = client_factory(fleet.ports[0], source_system=201)
    a.heartbeat(), b.heartbeat()
    assert a.command(M.MAV_CMD_DO_SET_MODE, 0, LOITER) == M.MAV_RESULT_DENIED  # no custom-mode flag
    with pytest.raises(TimeoutError):
        b.wait("COMMAND_ACK", timeout=1.0)
    b.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, LOITER, 0, 0, 0, 0, 0)
    ack = b.wait("COMMAND_ACK")
    assert (ack.result, ack.target_system, ack.target_component) == (M.MAV_RESULT_ACCEPTED, 201, 190)


def test_stream_rates_belong_to_each_client(make_fleet, client_factory):
    fleet = make_fleet()
    a, b = client_factory(fleet.ports[0]), client_factory(fleet.ports[0], source_system=246)
    a.heartbeat(), b.heartbeat()
    a.stream(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10)
    t0 = a.wait("LOCAL_POSITION_NED").time_boot_ms
    assert b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, -1) == 0
    a.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms > t0 + 5000)  # a's stream goes on
    with pytest.raises(TimeoutError):  # and b, which never asked, gets none
        b.wait("LOCAL_POSITION_NED", timeout=0.5)
    c = client_factory(fleet.ports[0], source_system=247)  # a new connection starts with HEARTBEAT only
    c.heartbeat()
    with pytest.raises(TimeoutError):
        c.wait("LOCAL_POSITION_NED", timeout=0.5)


def test_param_set_out_of_range_is_refused_with_the_old_value(make_fleet, client_factory):
    fleet = make_fleet()
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    for name, bad in ((b"WPNAV_SPEED", -500.0), (b"GUID_TIMEOUT", 1e30), (b"GUID_TIMEOUT", float("nan"))):
        old = fleet.vehicles[0].params[name.decode()]
        c.mav.param_set_send(1, 1, name, bad, M.MAV_PARAM_TYPE_REAL32)
        assert c.wait("PARAM_VALUE", lambda m, n=name: m.param_id == n.decode()).param_value == old
        assert c.texts[-1].startswith("Param write denied")  # (sent just before the value)
    assert (
        fleet.vehicles[0].params["WPNAV_SPEED"] == 500.0 and fleet.vehicles[0].params["GUID_TIMEOUT"] == 3.0
    )
    c.mav.param_set_send(1, 1, b"WPNAV_SPEED", 300.0, M.MAV_PARAM_TYPE_REAL32)
    assert c.wait("PARAM_VALUE", lambda m: m.param_id == "WPNAV_SPEED").param_value == 300.0


@pytest.mark.parametrize(
    "cmd, params",
    [
        (M.MAV_CMD_DO_SET_MODE, (1, math.nan)),
        (M.MAV_CMD_DO_SET_MODE, (math.inf, 4)),
        (M.MAV_CMD_COMPONENT_ARM_DISARM, (math.nan, 0)),
        (M.MAV_CMD_COMPONENT_ARM_DISARM, (1, math.nan)),
        (M.MAV_CMD_SET_MESSAGE_INTERVAL, (math.nan, 1e5)),
        (M.MAV_CMD_SET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_ATTITUDE, math.nan)),
        (M.MAV_CMD_REQUEST_MESSAGE, (math.inf,)),
        (M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 1e30)),
    ],
)
def test_a_bad_command_gets_an_ack_never_a_traceback(make_fleet, client_factory, caplog, cmd, params):
    fleet = make_fleet()
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    result = c.command(cmd, *params)
    if (
        cmd == M.MAV_CMD_COMPONENT_ARM_DISARM and params[0] == 1
    ):  # NaN magic: an ordinary arm (EKF not ready yet)
        assert result in (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_FAILED)
    else:
        assert result == M.MAV_RESULT_DENIED
    assert fleet.vehicles[0].stats["handler_error"] == 0
    assert not [r for r in caplog.records if r.exc_info or r.levelname in ("WARNING", "ERROR")]


def test_absurd_acceleration_and_yaw_never_reach_the_controller(make_fleet, client_factory):
    fleet = make_fleet()
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    c.takeoff(3.0)
    c.stream(M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 10)
    c.stream(M.MAVLINK_MSG_ID_ATTITUDE, 10)
    # 1e30 m/s^2 up (once made the vehicle climb at 23 m/s): refused, the vehicle holds
    c.target_local(3135, acc=(0.0, 0.0, -1e30))
    c.wait("POSITION_TARGET_LOCAL_NED", lambda m: m.type_mask == POS_MASK)
    # 900 m/s^2 up is "sane" to ArduCopter: limited, the climb stays within WPNAV_SPEED_UP
    c.target_local(3135, acc=(0.0, 0.0, -900.0))
    t = c.wait("POSITION_TARGET_LOCAL_NED", lambda m: m.type_mask == 3135).time_boot_ms
    climb = [-c.wait("LOCAL_POSITION_NED").vz]
    while (lp := c.wait("LOCAL_POSITION_NED")).time_boot_ms < t + 4000:
        climb.append(-lp.vz)
    assert max(climb) < 3.5  # WPNAV_SPEED_UP 2.5 m/s and the controller's lag
    # a NaN yaw with a position target (once spun the vehicle at 90 deg/s for good): refused
    c.mav.set_position_target_local_ned_send(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, POS_MASK & ~1024, 0, 0, -3, 0, 0, 0, 0, 0, 0, math.nan, 0
    )
    t = c.wait("POSITION_TARGET_LOCAL_NED", lambda m: m.type_mask == POS_MASK).time_boot_ms
    att = c.wait("ATTITUDE", lambda m: m.time_boot_ms > t + 3000)
    assert abs(att.yawspeed) < 0.05 and math.isfinite(att.yaw)


# ----------------------------------------------------------------------------- properties


@pytest.fixture(scope="module")
def vehicle():
    """One vehicle in this process, GUIDED, armed and in the air (its handlers called directly)."""
    from sim_bridge.airframe import Airframe
    from uavlds.geodesy import GeoOrigin

    v = MavlinkVehicle(0, Airframe(GeoOrigin()), port=0, ekf_ready_s=0.0)
    v.set_mode(GUIDED)
    v.arm(force=True)
    v.landed = False
    yield v
    v.close()


FLOATS = st.floats(width=32) | st.sampled_from([math.nan, math.inf, -math.inf, 1e30, -1e30, 999.0])


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    mask=st.integers(0, 0xFFFF) | st.sampled_from([POS_MASK, VEL_MASK, 3520, 3135, POS_MASK & ~1024, 0]),
    frame=st.sampled_from([M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED, 9, 0]),
    values=st.lists(FLOATS, min_size=11, max_size=11),
)
def test_any_setpoint_gives_the_controller_finite_bounded_targets(vehicle, mask, frame, values):
    vehicle.set_mode(GUIDED)
    msg = M.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, *values)
    vehicle.set_position_target(msg)
    sp = vehicle._guided_setpoint(vehicle.airframe.state, 0.02)
    numbers = [*(sp.pos_ned_m or ()), *sp.vel_ned_mps, *sp.accel_ned_mss, sp.yaw_rate_rps]
    numbers += [sp.yaw_rad] if sp.yaw_rad is not None else []
    assert all(math.isfinite(x) for x in numbers)
    assert all(abs(p) <= MAX_TARGET_M + 1000 * 0.02 for p in sp.pos_ned_m or ())  # (+ one tick of velocity)
    assert all(abs(v) <= 1000 for v in sp.vel_ned_mps)
    assert math.hypot(*sp.accel_ned_mss[:2]) <= ACCEL_XY_MAX_MSS + 1e-9
    assert abs(sp.accel_ned_mss[2]) <= ACCEL_Z_MAX_MSS
    assert abs(sp.yaw_rate_rps) <= YAW_RATE_MAX_RPS and abs(sp.yaw_rad or 0.0) <= 4 * math.pi
    assert all(math.isfinite(a) for a in vehicle.controller.update(vehicle.airframe, sp, 0.02))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    cmd=st.sampled_from(
        [
            M.MAV_CMD_COMPONENT_ARM_DISARM,
            M.MAV_CMD_DO_SET_MODE,
            M.MAV_CMD_NAV_TAKEOFF,
            M.MAV_CMD_SET_MESSAGE_INTERVAL,
            M.MAV_CMD_REQUEST_MESSAGE,
            M.MAV_CMD_NAV_LAND,
            M.MAV_CMD_DO_REPOSITION,
            M.MAV_CMD_DO_CHANGE_SPEED,
            M.MAV_CMD_MISSION_START,
        ]
    )
    | st.integers(0, 0xFFFF),
    params=st.lists(FLOATS, min_size=7, max_size=7),
    kind=st.sampled_from(["COMMAND_LONG", "COMMAND_INT"]),
)
def test_any_command_gets_a_result(vehicle, cmd, params, kind):
    if kind == "COMMAND_LONG":
        msg = M.MAVLink_command_long_message(1, 1, cmd, 0, *params)
    else:
        xy = [int(p) if math.isfinite(p) and abs(p) < 2**31 else 0 for p in params[4:6]]
        msg = M.MAVLink_command_int_message(1, 1, 0, cmd, 0, 0, *params[:4], *xy, params[6])
    result = vehicle.command(cmd, msg)
    assert result in M.enums["MAV_RESULT"]
    vehicle._after_ack.clear()
    vehicle.set_mode(GUIDED)
    vehicle.arm(force=True)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    name=st.sampled_from(["WPNAV_SPEED", "GUID_TIMEOUT", "FENCE_RADIUS", "SYSID_THISMAV", "NOPE"]),
    value=FLOATS,
)
def test_any_param_set_leaves_every_parameter_in_range(vehicle, name, value):
    from sim_bridge.mavlink_vehicle import PARAM_RANGES

    vehicle.set_param(name, value)
    for n, (lo, hi) in PARAM_RANGES.items():
        assert lo <= vehicle.params[n] <= hi, n


# ----------------------------------------------------------------------------- live fuzz


def test_fuzzed_vehicle_process_still_serves_a_well_behaved_client(client_factory, tmp_path):
    """2000 random and mutated frames (valid CRC, NaN/inf fields, forged signatures) at a
    `sim-bridge vehicles` process; afterwards a client still gets telemetry and ACKs, and the
    process printed no traceback."""
    port = free_port()
    log = tmp_path / "vehicles.log"
    with log.open("w") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "sim_bridge.cli", "vehicles", "--n", "1", "--speedup", "20"]
            + ["--base-port", str(port), "--ekf-ready-s", "1", "--duration", "120"],
            stdout=out,
            stderr=subprocess.STDOUT,
            env={**os.environ, "UAVLDS_NO_JIT": "1"},  # rays without importing numba: a faster start
        )
    try:
        deadline = time.monotonic() + 60
        while "vehicle 0:" not in log.read_text():
            assert proc.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.1)
        fuzz = frames(seed=22, n=2000, src=(250, 190), target=(1, 1))
        with socket.create_connection(("127.0.0.1", port)) as raw:
            for k in range(0, len(fuzz), 100):
                raw.sendall(b"".join(fuzz[k : k + 100]))
                time.sleep(0.02)  # let the vehicle read as it goes (its socket buffer is finite)
        c = client_factory(port)
        c.heartbeat()
        c.stream(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10)
        t = c.wait("LOCAL_POSITION_NED").time_boot_ms
        c.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms > t + 2000)
        assert (
            c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
        )
        assert c.set_mode(GUIDED) == M.MAV_RESULT_ACCEPTED
        assert proc.poll() is None
    finally:
        proc.terminate()
        proc.wait(10)
    text = log.read_text()
    assert "Traceback" not in text and "error handling" not in text, text[-3000:]
