"""The MAVLink endpoint against ArduPilot Copter's behaviour, over real TCP on loopback."""

from __future__ import annotations

import math
import os
import socket
import struct
import time

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from sim_bridge.mavlink_vehicle import RAY_ORIENTATIONS, load_signing_key  # noqa: E402

mavutil.set_dialect("ardupilotmega")
M = mavutil.mavlink

GUIDED, LOITER, RTL, LAND = 4, 5, 6, 9
POS_MASK, VEL_MASK, POSVEL_MASK = 3576, 3527, 3520


def test_only_heartbeat_until_streams_requested(make_fleet, client_factory):
    w0 = time.monotonic()
    fleet = make_fleet()
    c = client_factory(fleet.ports[0])
    hb = c.heartbeat()
    assert (hb.type, hb.autopilot) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.get_srcSystem() == 1 and hb.system_status == M.MAV_STATE_STANDBY
    seen = set()
    deadline = time.monotonic() + 0.6  # ~12 s of vehicle time at 20x
    while time.monotonic() < deadline:
        msg = c.conn.recv_match(blocking=True, timeout=0.1)
        if msg is not None:
            seen.add(msg.get_type())
    assert seen - {"GPS_GLOBAL_ORIGIN"} == {"HEARTBEAT"}  # and the EKF origin, announced as ArduCopter does
    c.stream(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10)
    lp = c.wait("LOCAL_POSITION_NED")
    # time_boot_ms is the vehicle's clock (never ahead of it), which at 20x runs ahead of the wall
    assert lp.time_boot_ms <= fleet.time_s * 1000 + 1
    assert lp.time_boot_ms / 1000 > time.monotonic() - w0


def test_arming_refused_until_ekf_ready_then_guided_arm_takeoff(make_fleet, client_factory):
    fleet = make_fleet(ekf_ready_s=60.0)
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    c.stream(M.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 5)
    ekf = c.wait("EKF_STATUS_REPORT")
    assert not ekf.flags & M.EKF_POS_HORIZ_ABS
    assert c.set_mode(GUIDED) == M.MAV_RESULT_ACCEPTED  # GUIDED is accepted while disarmed
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert c.texts and c.texts[-1].startswith("PreArm:")
    c.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    c.takeoff(5.0)
    hb = c.wait("HEARTBEAT")
    assert hb.custom_mode == GUIDED and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == M.MAV_STATE_ACTIVE
    c.stream(M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 5)
    c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_IN_AIR)
    # already flying: a second takeoff is refused
    assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 8) == M.MAV_RESULT_FAILED
    # disarming in the air is refused, unless forced
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_FAILED


def test_takeoff_refusals(make_fleet, client_factory):
    fleet = make_fleet()
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    c.wait_ekf()
    assert c.set_mode(GUIDED) == M.MAV_RESULT_ACCEPTED
    assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5) == M.MAV_RESULT_FAILED  # disarmed
    assert c.set_mode(LOITER) == M.MAV_RESULT_ACCEPTED
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5) == M.MAV_RESULT_FAILED  # not GUIDED
    assert c.set_mode(GUIDED) == M.MAV_RESULT_ACCEPTED
    assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, -1) == M.MAV_RESULT_FAILED  # downwards
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED  # landed: may disarm


def test_modes_by_set_mode_and_do_set_mode(make_fleet, client_factory):
    fleet = make_fleet()
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    c.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LOITER)
    ack = c.wait("COMMAND_ACK", lambda m: m.command == M.MAVLINK_MSG_ID_SET_MODE)  # ArduPilot acks id 11
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert c.wait("HEARTBEAT", lambda m: m.custom_mode == LOITER).base_mode & M.MAV_MODE_FLAG_GUIDED_ENABLED
    for mode in (RTL, LAND, 0, GUIDED):
        assert c.set_mode(mode) == M.MAV_RESULT_ACCEPTED
        c.wait("HEARTBEAT", lambda m, mode=mode: m.custom_mode == mode)
    assert c.set_mode(42) == M.MAV_RESULT_FAILED
    assert c.texts[-1] == "No such mode 42"
    assert c.command(M.MAV_CMD_DO_SET_MODE, 0, LOITER) == M.MAV_RESULT_DENIED  # no custom-mode flag
    c.mav.set_mode_send(1, 0, LOITER)
    assert c.wait("COMMAND_ACK", lambda m: m.command == 11).result == M.MAV_RESULT_DENIED
    assert c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED) == 0
    # RTL and LAND are not armable
    c.wait_ekf()
    assert c.set_mode(LAND) == M.MAV_RESULT_ACCEPTED
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    # no mission uploaded yet: an empty list
    c.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
    assert c.wait("MISSION_COUNT").count == 0
    # unknown commands, unknown streams
    assert c.command(M.MAV_CMD_DO_DIGICAM_CONTROL) == M.MAV_RESULT_UNSUPPORTED
    assert c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1e5) == M.MAV_RESULT_DENIED


def test_position_and_velocity_setpoints_and_velocity_timeout(make_fleet, client_factory):
    fleet = make_fleet()
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    c.takeoff(4.0)
    c.target_local(POS_MASK, pos=(3.0, -2.0, -6.0))
    lp = c.wait("LOCAL_POSITION_NED", lambda m: math.dist((m.x, m.y, m.z), (3, -2, -6)) < 0.1, timeout=20)
    t_reached = lp.time_boot_ms
    # position targets hold indefinitely: still there 20 vehicle seconds later
    lp = c.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms > t_reached + 20000)
    assert math.dist((lp.x, lp.y, lp.z), (3, -2, -6)) < 0.05
    c.stream(M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 5)
    c.wait("POSITION_TARGET_LOCAL_NED", lambda m: m.type_mask == POS_MASK and abs(m.x - 3) < 1e-3)
    # velocity 1 m/s east, sent once: tracked, then GUID_TIMEOUT (3 s vehicle time) -> brake, hold
    c.target_local(VEL_MASK, vel=(0.0, 1.0, 0.0))
    # when the vehicle took it (vehicle time): the first POSITION_TARGET_LOCAL_NED that shows it
    t_sent = c.wait("POSITION_TARGET_LOCAL_NED", lambda m: m.type_mask == VEL_MASK).time_boot_ms
    lp = c.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms > t_sent + 2000)
    assert abs(lp.vy - 1.0) < 0.1 and abs(lp.vx) < 0.1 and abs(lp.vz) < 0.1
    lp = c.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms > t_sent + 8000)
    assert math.hypot(lp.vx, lp.vy) < 0.1
    y_stop = lp.y
    assert 2.5 < y_stop - (-2.0) < 4.5  # ~3 s at 1 m/s, less the ramp, plus the braking distance
    lp = c.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms > t_sent + 20000)
    assert abs(lp.y - y_stop) < 0.1 and abs(lp.z + 6.0) < 0.1
    # a velocity target refreshed faster than GUID_TIMEOUT keeps going
    t0 = c.wait("LOCAL_POSITION_NED").time_boot_ms
    last = 0
    while True:
        lp = c.wait("LOCAL_POSITION_NED")
        if lp.time_boot_ms - last > 1000:
            c.target_local(VEL_MASK, vel=(-0.5, 0.0, 0.0))
            last = lp.time_boot_ms
        if lp.time_boot_ms > t0 + 6000:
            break
    assert abs(lp.vx + 0.5) < 0.1


def test_position_velocity_target_and_body_frames(make_fleet, client_factory):
    fleet = make_fleet()
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    c.takeoff(3.0)
    here = c.wait("LOCAL_POSITION_NED")
    # position + velocity: the position target advances with the velocity, then holds after the timeout
    c.target_local(POSVEL_MASK, pos=(here.x, here.y, -3.0), vel=(1.0, 0.0, 0.0))
    t = here.time_boot_ms
    lp = c.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms > t + 15000)
    assert 2.0 < lp.x - here.x < 4.0 and abs(lp.vx) < 0.05
    # LOCAL_OFFSET_NED: relative to the current position
    c.target_local(POS_MASK, pos=(0.0, 2.0, 0.0), frame=M.MAV_FRAME_LOCAL_OFFSET_NED)
    lp2 = c.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms > lp.time_boot_ms + 10000)
    assert abs(lp2.y - (lp.y + 2.0)) < 0.1 and abs(lp2.x - lp.x) < 0.1


@pytest.mark.parametrize(
    ("frame", "mask", "vel"),
    [
        (M.MAV_FRAME_GLOBAL, VEL_MASK, (1.0, 0.0, 0.0)),  # unsupported frame
        (M.MAV_FRAME_LOCAL_NED, 0b110111111111, (0.0, 0.0, 0.0)),  # everything ignored
        (M.MAV_FRAME_LOCAL_NED, 3647, (0.0, 0.0, 0.0)),  # force set with acceleration
        (M.MAV_FRAME_LOCAL_NED, VEL_MASK, (float("nan"), 0.0, 0.0)),  # insane velocity
    ],
)
def test_unsupported_target_stops_the_vehicle(make_fleet, client_factory, frame, mask, vel):
    fleet = make_fleet()
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    c.takeoff(3.0)
    c.stream(M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 10)
    c.target_local(VEL_MASK, vel=(0.0, 1.5, 0.0))
    moving = c.wait("LOCAL_POSITION_NED", lambda m: m.vy > 1.0)
    c.target_local(mask, vel=vel, frame=frame)
    # the vehicle stops: it now holds a position target, its stopping point (3576)
    pt = c.wait("POSITION_TARGET_LOCAL_NED", lambda m: m.type_mask == POS_MASK)
    lp = c.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms > pt.time_boot_ms + 2500)
    # stopped and holding there well before GUID_TIMEOUT would have expired the velocity command
    assert math.hypot(lp.vx, lp.vy) < 0.2
    assert math.dist((lp.x, lp.y), (pt.x, pt.y)) < 0.3
    assert pt.y - moving.y < 3.0  # it stopped at once: 3 s more at 1.5 m/s would be 4.5 m


def test_setpoints_ignored_outside_guided(make_fleet, client_factory):
    fleet = make_fleet()
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    c.takeoff(3.0)
    assert c.set_mode(LOITER) == M.MAV_RESULT_ACCEPTED
    start = c.wait("LOCAL_POSITION_NED")
    c.target_local(POS_MASK, pos=(5.0, 5.0, -3.0))
    lp = c.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms > start.time_boot_ms + 8000)
    assert math.dist((lp.x, lp.y), (start.x, start.y)) < 0.1


def test_land_disarms_on_touchdown_and_rtl_returns_home(make_fleet, client_factory):
    fleet = make_fleet()
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    home = fleet.vehicles[0].airframe.state.pos_ned_m
    c.takeoff(3.0)
    c.target_local(POS_MASK, pos=(home[0] + 4.0, home[1], -3.0))
    c.wait("LOCAL_POSITION_NED", lambda m: abs(m.x - home[0] - 4.0) < 0.2, timeout=20)
    assert c.set_mode(RTL) == M.MAV_RESULT_ACCEPTED
    c.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=30)
    lp = c.wait("LOCAL_POSITION_NED")
    assert math.dist((lp.x, lp.y), home[:2]) < 0.5 and lp.z > -0.3
    c.stream(M.MAVLINK_MSG_ID_HOME_POSITION, 2)
    hp = c.wait("HOME_POSITION")
    assert math.dist((hp.x, hp.y), home[:2]) < 0.01
    assert c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN) == M.MAV_RESULT_ACCEPTED
    origin = c.wait("GPS_GLOBAL_ORIGIN")  # the local NED origin: the world origin
    assert (origin.latitude, origin.longitude) == (-353632610, 1491652300)
    # and NAV_LAND from GUIDED
    c.takeoff(2.0)
    assert c.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    c.wait("HEARTBEAT", lambda m: m.custom_mode == LAND)
    c.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=30)


def test_auto_disarm_after_disarm_delay(make_fleet, client_factory):
    fleet = make_fleet(params={"DISARM_DELAY": 10.0})
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    c.wait_ekf()
    assert c.set_mode(GUIDED) == M.MAV_RESULT_ACCEPTED
    c.stream(M.MAVLINK_MSG_ID_ATTITUDE, 10)  # its time_boot_ms dates the heartbeats around it
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    t_armed = c.wait("ATTITUDE").time_boot_ms  # the ACK came right after arming
    armed = c.wait("HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    c.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=10)
    t_seen = c.wait("ATTITUDE").time_boot_ms  # at most one heartbeat period after the disarm
    assert 9.9 < (t_seen - t_armed) / 1000 < 11.5
    assert armed.custom_mode == GUIDED
    assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5) == M.MAV_RESULT_FAILED


def test_parameters(make_fleet, client_factory):
    fleet = make_fleet()
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    c.mav.param_request_list_send(1, 1)
    names = {}
    while True:
        pv = c.wait("PARAM_VALUE")
        names[pv.param_id] = pv.param_value
        if len(names) == pv.param_count:
            break
    assert names["GUID_TIMEOUT"] == 3.0 and names["SYSID_THISMAV"] == 1 and names["DISARM_DELAY"] == 0
    assert {"FENCE_ENABLE", "FENCE_ALT_MAX", "FENCE_RADIUS"} <= set(names)
    c.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 1.0, M.MAV_PARAM_TYPE_REAL32)
    assert c.wait("PARAM_VALUE", lambda m: m.param_id == "GUID_TIMEOUT").param_value == 1.0
    c.mav.param_request_read_send(1, 1, b"FENCE_RADIUS", -1)
    assert c.wait("PARAM_VALUE", lambda m: m.param_id == "FENCE_RADIUS").param_value == 300.0
    # the new timeout applies: 1 s of 1 m/s
    c.takeoff(3.0)
    x0 = c.wait("LOCAL_POSITION_NED").x
    c.target_local(VEL_MASK, vel=(1.0, 0.0, 0.0))
    t = c.wait("LOCAL_POSITION_NED").time_boot_ms
    lp = c.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms > t + 6000)
    assert 0.7 < lp.x - x0 < 2.0 and abs(lp.vx) < 0.05


def test_two_vehicles_own_ports_and_sysids(make_fleet, client_factory):
    fleet = make_fleet(n=2)
    assert fleet.ports[0] != fleet.ports[1]
    c0, c1 = client_factory(fleet.ports[0]), client_factory(fleet.ports[1])
    assert c0.heartbeat().get_srcSystem() == 1
    assert c1.heartbeat().get_srcSystem() == 2
    c1.takeoff(2.0)  # only vehicle 2 flies
    assert fleet.vehicles[0].time_s == fleet.vehicles[1].time_s  # one clock: lock-step
    assert fleet.vehicles[1].airframe.state.height_agl_m > 1.5
    assert fleet.vehicles[0].airframe.state.height_agl_m < 0.2
    # a command addressed to sysid 1 on vehicle 2's port is not for it: no ACK
    c1.mav.command_long_send(1, 1, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
    with pytest.raises(TimeoutError):
        c1.wait("COMMAND_ACK", timeout=0.5)


def test_default_ports_follow_sitl_convention():
    from sim_bridge.vehicles import Fleet, FleetConfig

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    base = s.getsockname()[1]
    s.close()
    with Fleet(FleetConfig(n=3, base_port=base)) as fleet:
        assert fleet.ports == [base, base + 10, base + 20]
        assert [v.sysid for v in fleet.vehicles] == [1, 2, 3]


def test_signing_drops_unsigned_messages(make_fleet, client_factory, tmp_path):
    key_file = tmp_path / "key"
    key_file.write_text("correct horse battery staple\n")
    key = load_signing_key(key_file)
    assert len(key) == 32
    fleet = make_fleet(signing_key=key)
    unsigned = client_factory(fleet.ports[0])
    hb = unsigned.heartbeat()  # the vehicle's own messages are signed (incompat flag 0x01)
    assert hb.get_msgbuf()[2] & M.MAVLINK_IFLAG_SIGNED
    unsigned.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, LOITER, 0, 0, 0, 0, 0)
    with pytest.raises(TimeoutError):
        unsigned.wait("COMMAND_ACK", timeout=0.5)
    wrong = client_factory(fleet.ports[0], signing_key=bytes(32))  # cannot verify the vehicle either
    wrong.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, LOITER, 0, 0, 0, 0, 0)
    with pytest.raises(TimeoutError):
        wrong.wait("COMMAND_ACK", timeout=0.5)
    signed = client_factory(fleet.ports[0], signing_key=key)
    signed.heartbeat()
    assert signed.set_mode(LOITER) == M.MAV_RESULT_ACCEPTED
    assert fleet.vehicles[0].mode == LOITER
    # hex form of the key file
    key_file.write_text(key.hex())
    assert load_signing_key(key_file) == key


def test_garbage_and_malformed_frames_never_stop_a_vehicle(make_fleet, client_factory):
    fleet = make_fleet()
    port = fleet.ports[0]
    rng = np.random.default_rng(0)
    raw = socket.create_connection(("127.0.0.1", port))
    good = M.MAVLink(None, srcSystem=245, srcComponent=190)
    frame = good.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, LOITER, 0, 0, 0, 0, 0).pack(good)
    bad_crc = bytearray(frame)
    bad_crc[-1] ^= 0xFF
    bad_len = bytearray(frame)
    bad_len[1] = 255  # claims a 255-byte payload
    raw.sendall(rng.integers(0, 256, 20000, dtype=np.uint8).tobytes())
    raw.sendall(bytes(bad_crc) + frame[:7] + b"\xfd" * 300 + bytes(bad_len))
    raw.sendall(struct.pack("<B", 0xFE) * 100)  # MAVLink 1 start bytes with nothing after
    raw.sendall(rng.integers(0, 256, 5000, dtype=np.uint8).tobytes())
    raw.close()
    t = fleet.time_s
    c = client_factory(port)
    c.heartbeat()
    assert c.set_mode(LOITER) == M.MAV_RESULT_ACCEPTED
    assert fleet.time_s > t
    assert fleet.vehicles[0].stats["bad"] > 0
    # a client that vanishes mid-frame, and one that reconnects
    raw = socket.create_connection(("127.0.0.1", port))
    raw.sendall(frame[:10])
    raw.close()
    c.close()
    c2 = client_factory(port)
    c2.heartbeat()
    assert c2.set_mode(GUIDED) == M.MAV_RESULT_ACCEPTED


def test_distance_sensor_against_a_hand_placed_building(make_fleet, client_factory):
    # a 1x4 u building east of the vehicle: its west face at x = 1.5 u, vehicle at x = 0 on the ground
    building = np.array([[1.5, -2.0, 0.0, 2.5, 2.0, 3.0]])
    fleet = make_fleet(buildings=building, start_enu_u=np.array([[0.0, 0.0, 0.0]]))
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    c.takeoff(2.0)  # 1 u up, beside the building
    c.stream(M.MAVLINK_MSG_ID_DISTANCE_SENSOR, 5)
    got = {}
    while len(got) < 9:
        ds = c.wait("DISTANCE_SENSOR")
        got[ds.id] = ds
    unit_m, length_u = 2.0, 2.5
    for k, ds in got.items():
        assert ds.orientation == RAY_ORIENTATIONS[k]
        assert ds.max_distance == int(length_u * unit_m * 100)
    assert got[0].orientation == M.MAV_SENSOR_ROTATION_YAW_90  # east
    assert got[8].orientation == M.MAV_SENSOR_ROTATION_PITCH_270
    east = fleet.vehicles[0].airframe.state.pos_ned_m[1] / unit_m
    assert got[0].current_distance == pytest.approx((1.5 - east) * unit_m * 100, abs=3)
    for k in (2, 3, 4, 5, 6, 8):  # away from the building, and down (the ground is not a hit)
        assert got[k].current_distance == got[k].max_distance
    # NE and SE rays reach the building's corner region: hit at 1.5 * sqrt(2) u
    assert got[1].current_distance == pytest.approx((1.5 - east) * math.sqrt(2) * unit_m * 100, abs=5)


def test_signing_key_errors(tmp_path):
    from sim_bridge.mavlink_vehicle import SigningKeyError

    with pytest.raises(SigningKeyError, match="cannot read"):
        load_signing_key(tmp_path / "missing")
    (tmp_path / "empty").write_text("  \n")
    with pytest.raises(SigningKeyError, match="empty"):
        load_signing_key(tmp_path / "empty")


def test_client_reads_timestamps_in_vehicle_time(make_fleet, client_factory):
    fleet = make_fleet(speedup=40.0)
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    c.stream(M.MAVLINK_MSG_ID_ATTITUDE, 10)
    a = c.wait("ATTITUDE")
    w0 = time.monotonic()
    b = c.wait("ATTITUDE", lambda m: m.time_boot_ms > a.time_boot_ms + 10000)
    # 10 vehicle seconds passed in fewer wall seconds: the stamps are vehicle time, not wall time
    assert time.monotonic() - w0 < (b.time_boot_ms - a.time_boot_ms) / 1000


def test_ray_orientation_is_nose_relative():
    from sim_bridge.mavlink_vehicle import ray_orientation

    assert [ray_orientation(k, 0.0) for k in range(9)] == list(RAY_ORIENTATIONS)
    # facing east, the east ray (0) is straight ahead and the north ray (2) is to the left (270)
    assert ray_orientation(0, math.pi / 2) == M.MAV_SENSOR_ROTATION_NONE
    assert ray_orientation(2, math.pi / 2) == M.MAV_SENSOR_ROTATION_YAW_270
    assert ray_orientation(8, 1.0) == M.MAV_SENSOR_ROTATION_PITCH_270


def test_sensor_noise_perturbs_telemetry_only(make_fleet, client_factory):
    from sim_bridge.mavlink_vehicle import SensorNoise

    fleet = make_fleet(noise=SensorNoise(pos_std_m=0.5, vel_std_mps=0.1, seed=1))
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    c.stream(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10)
    true = fleet.vehicles[0].airframe.state.pos_ned_m  # standing still on the ground
    xs = [c.wait("LOCAL_POSITION_NED") for _ in range(150)]  # 15 s of vehicle time
    err = np.array([(m.x - true[0], m.y - true[1]) for m in xs])
    assert 0.1 < err.std() < 1.5
    assert 0.02 < np.std([m.vx for m in xs]) < 0.3
    assert fleet.vehicles[0].airframe.state.pos_ned_m[:2] == pytest.approx(true[:2], abs=1e-3)


def test_acceleration_target_and_yaw_target(make_fleet, client_factory):
    fleet = make_fleet()
    c = client_factory(fleet.ports[0])
    c.heartbeat()
    c.takeoff(3.0)
    c.stream(M.MAVLINK_MSG_ID_ATTITUDE, 10)
    c.stream(M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 10)
    # acceleration only (position and velocity ignored, 3135): 0.5 m/s^2 north, expiring after GUID_TIMEOUT
    c.target_local(3135, acc=(0.5, 0.0, 0.0))
    t = c.wait("POSITION_TARGET_LOCAL_NED", lambda m: m.type_mask == 3135).time_boot_ms
    lp = c.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms > t + 2000)
    assert 0.6 < lp.vx < 1.4
    lp = c.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms > t + 9000)
    assert abs(lp.vx) < 0.1  # expired: braked and holding
    # a position target with yaw used (3576 without YAW_IGNORE): the vehicle turns to face east
    c.mav.set_position_target_local_ned_send(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 3576 & ~1024, lp.x, lp.y, -3.0, 0, 0, 0, 0, 0, 0, math.pi / 2, 0
    )
    att = c.wait("ATTITUDE", lambda m: abs(m.yaw - math.pi / 2) < 0.02, timeout=10)
    assert abs(att.roll) < 0.05
    # the DISTANCE_SENSOR labels follow the nose: facing east, the east ray is straight ahead
    from sim_bridge.mavlink_vehicle import ray_orientation

    assert ray_orientation(0, att.yaw) == M.MAV_SENSOR_ROTATION_NONE
