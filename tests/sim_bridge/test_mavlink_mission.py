"""Ground-station commands as ArduCopter 4.7 answers them (measured, tests/sim_bridge/conformance.py):
the mission protocol, AUTO flying a mission, DO_REPOSITION and MISSION_ITEM(_INT) guided targets,
DO_CHANGE_SPEED, the MAVFTP refusal; hypothesis properties of the mission handlers.

Real MAVLink over loopback TCP against vehicles in a thread (conftest), vehicle-time waits.
"""

from __future__ import annotations

import math
import os

import pytest
from conformance import AUTO, GUIDED, LOITER, WAYPOINTS, GcsConversation, ftp_open
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from sim_bridge.mavlink_mission import MAX_ITEMS, MAX_TARGET_M, check_item  # noqa: E402
from sim_bridge.mavlink_vehicle import MavlinkVehicle  # noqa: E402

mavutil.set_dialect("ardupilotmega")
M = mavutil.mavlink
REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
CUSTOM = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def _gcs(fleet, fly: bool = False) -> GcsConversation:
    """A GCS conversation with the fleet's vehicle 0: streams on, EKF ready, its start as origin;
    ``fly``: GUIDED, armed and hovering at 8 m."""
    c = GcsConversation(f"tcp:127.0.0.1:{fleet.ports[0]}", wall_limit_s=60)
    c.heartbeat(vehicle_s=30)
    for mid, hz in ((M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10), (M.MAVLINK_MSG_ID_MISSION_CURRENT, 2)):
        assert c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz) == M.MAV_RESULT_ACCEPTED
    c.until(lambda m: m.get_type() == "GLOBAL_POSITION_INT", 10)
    c.origin = c.here()[:2]
    if fly:
        c.until(lambda m: fleet.vehicles[0].ekf_ready, 10)
        assert c.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, GUIDED) == M.MAV_RESULT_ACCEPTED
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 8.0) == M.MAV_RESULT_ACCEPTED
        assert c.until(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and m.relative_alt > 7700, 20)
    return c


def _mission_ack(c: GcsConversation):
    ack = c.reply(("MISSION_ACK",))
    return None if ack is None else ack.type


def test_mission_upload_download_and_clear(make_fleet):
    fleet = make_fleet()
    v = fleet.vehicles[0]
    c = _gcs(fleet)
    try:
        asked, result = c.upload(WAYPOINTS)
        assert result == M.MAV_MISSION_ACCEPTED
        assert asked == [("MISSION_REQUEST", k) for k in range(len(WAYPOINTS))]  # as ArduCopter asks
        count, items = c.download()
        assert count == 6  # home and the five items, read back in ArduCopter's stored frames
        assert items == [
            (16, 0, 0, 1),
            (22, 3, 0, 1),
            (16, 3, 0, 1),
            (178, 0, 0, 1),
            (16, 3, 0, 1),
            (21, 3, 0, 1),
        ]
        c.m.mav.mission_request_int_send(1, 1, 0, 0)
        home = c.until(lambda m: m.get_type() == "MISSION_ITEM_INT", 3)
        x0, y0 = c.offset(0.0, 0.0)
        assert abs(home.x - x0) < 10 and abs(home.y - y0) < 10 and home.frame == M.MAV_FRAME_GLOBAL
        assert "Flight plan received" in c.texts_after(0)
        # refusals name the field; a refused upload leaves the mission that was there
        assert c.upload([WAYPOINTS[2]] * (MAX_ITEMS + 1))[1] == M.MAV_MISSION_NO_SPACE
        wp = M.MAV_CMD_NAV_WAYPOINT
        for item, result in (
            ((wp, REL, (0, 0, 0, 0), 14e6, 0.0, 8.0), M.MAV_MISSION_INVALID_PARAM5_X),  # latitude beyond 90
            (
                (wp, REL, (0, 0, 0, 0), 0.0, 2 * MAX_TARGET_M, 8.0),
                M.MAV_MISSION_INVALID_PARAM6_Y,
            ),  # 20 km away
            ((wp, REL, (0, 0, 0, 0), 1.0, 1.0, 2 * MAX_TARGET_M), M.MAV_MISSION_INVALID_PARAM7),
            ((wp, REL, (math.nan, 0, 0, 0), 1.0, 1.0, 8.0), M.MAV_MISSION_INVALID_PARAM1),
            ((wp, M.MAV_FRAME_LOCAL_NED, (0, 0, 0, 0), 1.0, 1.0, 8.0), M.MAV_MISSION_UNSUPPORTED_FRAME),
            ((31000, REL, (0, 0, 0, 0), 1.0, 1.0, 8.0), M.MAV_MISSION_UNSUPPORTED),
            ((M.MAV_CMD_DO_CHANGE_SPEED, 2, (1, -3, 0, 0), 0.0, 0.0, 0.0), M.MAV_MISSION_INVALID_PARAM2),
        ):
            assert c.upload([WAYPOINTS[0], item])[1] == result, item
        assert len(v.missions.items) == 6
        c.m.mav.mission_count_send(1, 1, 3, 0)
        c.reply(("MISSION_REQUEST",))
        c.m.mav.mission_item_int_send(1, 1, 2, REL, wp, 0, 1, 0, 0, 0, 0, 0, 0, 8.0, 0)  # seq 0 expected
        assert _mission_ack(c) == M.MAV_MISSION_INVALID_SEQUENCE
        # fence and rally lists are empty and stay so
        assert c.upload([], mission_type=M.MAV_MISSION_TYPE_FENCE)[1] == M.MAV_MISSION_ACCEPTED
        assert c.upload(WAYPOINTS[:2], mission_type=M.MAV_MISSION_TYPE_RALLY)[1] == M.MAV_MISSION_UNSUPPORTED
        c.m.mav.mission_clear_all_send(1, 1, 0)
        assert _mission_ack(c) == M.MAV_MISSION_ACCEPTED
        assert c.download()[0] == 0
    finally:
        c.close()


def test_a_stalled_upload_is_asked_again_then_given_up_and_a_second_gcs_waits(make_fleet, client_factory):
    fleet = make_fleet()
    v = fleet.vehicles[0]
    c = _gcs(fleet)
    other = client_factory(fleet.ports[0], source_system=200)
    try:
        c.m.mav.mission_count_send(1, 1, 3, 0)
        assert c.reply(("MISSION_REQUEST",)).seq == 0
        other.heartbeat()
        other.mav.mission_count_send(1, 1, 2, 0)
        assert other.wait("MISSION_ACK").type == M.MAV_MISSION_DENIED  # one upload at a time
        assert c.reply(("MISSION_REQUEST",), vehicle_s=2.0).seq == 0  # asked again after 1 s
        assert c.until(lambda m: m.get_type() == "MISSION_ACK", 10).type == M.MAV_MISSION_OPERATION_CANCELLED
        assert v.missions.items == []
    finally:
        c.close()


def test_auto_flies_the_uploaded_mission_and_lands(make_fleet):
    fleet = make_fleet()
    v = fleet.vehicles[0]
    c = _gcs(fleet)
    try:
        c.until(lambda m: v.ekf_ready, 10)
        assert c.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, GUIDED) == M.MAV_RESULT_ACCEPTED
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert c.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, AUTO) == M.MAV_RESULT_FAILED  # no mission
        assert c.upload([WAYPOINTS[0], WAYPOINTS[2]])[1] == M.MAV_MISSION_ACCEPTED
        assert (
            c.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, AUTO) == M.MAV_RESULT_FAILED
        )  # on the ground, no takeoff
        assert "Auto: Missing Takeoff Cmd" in c.texts_after(0)
        assert c.upload(WAYPOINTS)[1] == M.MAV_MISSION_ACCEPTED
        assert c.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, AUTO) == M.MAV_RESULT_ACCEPTED
        c.wait_s(3.0)  # armed and landed in AUTO: no RC throttle, so no takeoff (as ArduCopter)
        assert c.here()[2] < 0.5 and v.mode == AUTO
        assert c.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, GUIDED) == M.MAV_RESULT_ACCEPTED
        assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 8.0) == M.MAV_RESULT_ACCEPTED
        c.until(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and m.relative_alt > 7700, 20)
        n = len(c.texts)
        assert c.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, AUTO) == M.MAV_RESULT_ACCEPTED
        reached, top = [], 0.0
        while "Disarming motors" not in c.texts_after(n) and c.t_s < 200:  # as the GCS hears it, not v.armed
            m = c.read()
            if m is not None and m.get_type() == "MISSION_ITEM_REACHED":
                reached.append(m.seq)
            if m is not None and m.get_type() == "GLOBAL_POSITION_INT" and 4.0 < c.ned()[1] < 8.0:
                top = max(top, math.hypot(m.vx, m.vy) / 100.0)  # mid-way along the leg after the speed change
        assert [t for t in c.texts_after(n) if t.startswith(("Mission", "Reached"))] == [
            "Mission: 1 Takeoff",
            "Mission: 2 WP",
            "Reached command #2",
            "Mission: 3 ChangeSpeed",
            "Mission: 4 WP",
            "Reached command #4",
            "Mission: 5 Land",
        ]
        assert reached == [1, 2, 3, 4] and 2.0 < top < 3.4  # the mission's DO_CHANGE_SPEED 3 m/s
        assert not v.armed
        c.until(lambda m: m.get_type() == "GLOBAL_POSITION_INT", 2)
        n_m, e_m = c.ned()
        assert math.hypot(n_m - 12.0, e_m - 12.0) < 1.5 and c.here()[2] < 0.3
        assert c.until(lambda m: m.get_type() == "MISSION_CURRENT" and m.seq == 1, 3)  # ready to fly again
    finally:
        c.close()


def test_mission_start_lifts_off_loiters_and_returns_home(make_fleet):
    fleet = make_fleet(params={"RTL_ALT": 600.0, "LAND_SPEED": 150.0})  # a short return
    v = fleet.vehicles[0]
    c = _gcs(fleet)
    try:
        plan = [
            WAYPOINTS[0],
            (M.MAV_CMD_NAV_TAKEOFF, REL, (0, 0, 0, 0), 0.0, 0.0, 5.0),
            (M.MAV_CMD_NAV_LOITER_TIME, REL, (2.0, 0, 0, 0), 6.0, 0.0, 5.0),  # 2 s there
            (M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_FRAME_MISSION, (0, 0, 0, 0), 0.0, 0.0, 0.0),
        ]
        assert c.upload(plan)[1] == M.MAV_MISSION_ACCEPTED
        c.until(lambda m: v.ekf_ready, 10)
        assert c.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, GUIDED) == M.MAV_RESULT_ACCEPTED
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert c.command(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_ACCEPTED  # AUTO, off the ground
        assert c.reach(6.0, 0.0, 30, tol_m=1.0) is not None
        t0 = c.t_s
        c.until(lambda m: m.get_type() == "MISSION_ITEM_REACHED" and m.seq == 2, 20)
        assert c.t_s - t0 >= 1.5  # held there for the loiter time
        c.until(lambda m: not v.armed, 60)  # RTL: climbs to RTL_ALT, returns, lands, disarms
        n, e = c.ned()
        assert math.hypot(n, e) < 1.0 and v.mode == AUTO
    finally:
        c.close()


def test_guided_targets_by_reposition_and_mission_item(make_fleet):
    fleet = make_fleet()
    v = fleet.vehicles[0]
    c = _gcs(fleet, fly=True)
    try:
        x, y = c.offset(6.0, 0.0)
        assert c.command_int(M.MAV_CMD_DO_REPOSITION, REL, (-1, 1, 0, 0), x, y, 8.0) == M.MAV_RESULT_ACCEPTED
        assert c.reach(6.0, 0.0, 20, tol_m=0.5) is not None
        assert (
            c.command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, 0, x * 1e-7, y * 1e-7, 8.0)
            == M.MAV_RESULT_UNSUPPORTED
        )
        assert c.command_int(M.MAV_CMD_DO_REPOSITION, REL, (-1, 1), 0, 0, 8.0) == M.MAV_RESULT_DENIED
        assert (
            c.command_int(M.MAV_CMD_DO_REPOSITION, REL, (-1, 1), x, y, 2 * MAX_TARGET_M)
            == M.MAV_RESULT_DENIED
        )
        assert c.command_int(M.MAV_CMD_DO_REPOSITION, REL, (-1, 1), x, y, math.nan) == M.MAV_RESULT_DENIED
        assert c.command_int(M.MAV_CMD_DO_REPOSITION, 1, (-1, 1), x, y, 8.0) == M.MAV_RESULT_DENIED
        assert "Unknown mavlink coordinate frame 1" in c.texts_after(0)

        x, y = c.offset(6.0, 6.0)  # MISSION_ITEM_INT current = 2: "fly to"
        c.m.mav.mission_item_int_send(1, 1, 0, REL, M.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0, 0, x, y, 10.0)
        assert _mission_ack(c) == M.MAV_MISSION_ACCEPTED
        assert c.reach(6.0, 6.0, 20, tol_m=0.5) is not None and abs(c.here()[2] - 10.0) < 0.5
        lat, lon = (k * 1e-7 for k in c.offset(0.0, 6.0))  # MISSION_ITEM: degrees
        c.m.mav.mission_item_send(1, 1, 0, 3, M.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0, 0, lat, lon, 8.0)
        assert _mission_ack(c) == M.MAV_MISSION_ACCEPTED
        assert c.reach(0.0, 6.0, 20, tol_m=0.5) is not None
        c.m.mav.mission_item_send(1, 1, 0, 3, M.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0, 0, x, y, 8.0)
        assert _mission_ack(c) == M.MAV_MISSION_INVALID_PARAM5_X  # degrees * 1e7 given as degrees

        assert c.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 2.0, -1, 0) == M.MAV_RESULT_ACCEPTED
        assert c.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, math.nan, -1, 0) == M.MAV_RESULT_DENIED
        assert c.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 0.0, -1, 0) == M.MAV_RESULT_FAILED
        x, y = c.offset(16.0, 6.0)
        assert c.command_int(M.MAV_CMD_DO_REPOSITION, REL, (-1, 1), x, y, 8.0) == M.MAV_RESULT_ACCEPTED
        top, t0 = 0.0, c.t_s
        while c.t_s < t0 + 6.0:
            m = c.read()
            if m is not None and m.get_type() == "GLOBAL_POSITION_INT":
                top = max(top, math.hypot(m.vx, m.vy) / 100.0)
        assert 1.5 < top < 2.4  # DO_CHANGE_SPEED, not WPNAV_SPEED's 5 m/s

        assert c.command(M.MAV_CMD_DO_SET_MODE, CUSTOM, LOITER) == M.MAV_RESULT_ACCEPTED
        assert c.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 2.0, -1, 0) == M.MAV_RESULT_FAILED
        c.m.mav.mission_item_int_send(1, 1, 0, REL, M.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0, 0, x, y, 8.0)
        assert _mission_ack(c) == M.MAV_MISSION_ERROR  # guided goto outside GUIDED
        x, y = c.offset(0.0, 0.0)
        assert c.command_int(M.MAV_CMD_DO_REPOSITION, REL, (-1, 0), x, y, 8.0) == M.MAV_RESULT_DENIED
        assert c.command_int(M.MAV_CMD_DO_REPOSITION, REL, (-1, 1), x, y, 8.0) == M.MAV_RESULT_ACCEPTED
        assert c.heartbeat(lambda h: h.custom_mode == GUIDED) is not None  # CHANGE_MODE switched to GUIDED
        assert c.reach(0.0, 0.0, 30, tol_m=0.5) is not None and v.mode == GUIDED
    finally:
        c.close()


def test_ftp_is_refused_at_once(make_fleet):
    fleet = make_fleet()
    c = _gcs(fleet)
    try:
        assert ftp_open(c, b"@PARAM/param.pck?withdefaults=1") == (129, 10)  # NAK, file not found
        c.m.mav.file_transfer_protocol_send(0, 1, 1, [7, 0, 0, 1] + [0] * 247)  # TerminateSession, seq 7
        reply = c.until(lambda m: m.get_type() == "FILE_TRANSFER_PROTOCOL", 3)
        assert list(reply.payload[:6]) == [8, 0, 0, 128, 0, 1]  # seq + 1, session, ACK, size 0, req_opcode
    finally:
        c.close()


# ----------------------------------------------------------------------------- properties


@pytest.fixture(scope="module")
def flying():
    """One vehicle in this process, in the air in GUIDED (its handlers called directly)."""
    from sim_bridge.airframe import Airframe
    from uavlds.geodesy import GeoOrigin

    v = MavlinkVehicle(0, Airframe(GeoOrigin()), port=0, ekf_ready_s=0.0)
    v.set_mode(GUIDED)
    v.arm(force=True)
    v.landed = False
    yield v
    v.close()


FLOATS = st.floats(width=32) | st.sampled_from([math.nan, math.inf, -math.inf, 1e30, 0.0, 3.0, 8.0])
INTS = st.integers(-(2**31), 2**31 - 1) | st.sampled_from([0, -353632610, 1491652300, 900000000])
COMMANDS = st.sampled_from([16, 19, 20, 21, 22, 178, 31000]) | st.integers(0, 0xFFFF)
FRAMES = st.sampled_from([0, 2, 3, 5, 6, 1, 10]) | st.integers(0, 255)


def _message(kind: str, d) -> object:
    seq = d.draw(st.integers(0, 0xFFFF) | st.integers(0, 8))
    if kind == "count":
        return M.MAVLink_mission_count_message(1, 1, d.draw(st.integers(0, 0xFFFF) | st.integers(0, 8)), 0)
    if kind == "clear":
        return M.MAVLink_mission_clear_all_message(1, 1, d.draw(st.sampled_from([0, 1, 2, 255])))
    if kind == "set_current":
        return M.MAVLink_mission_set_current_message(1, 1, seq)
    if kind == "request":
        return M.MAVLink_mission_request_int_message(1, 1, seq, d.draw(st.sampled_from([0, 1])))
    fields = (seq, d.draw(FRAMES), d.draw(COMMANDS), d.draw(st.sampled_from([0, 1, 2, 3])), 1)
    params = [d.draw(FLOATS) for _ in range(4)]
    if kind == "item_int":
        return M.MAVLink_mission_item_int_message(
            1, 1, *fields, *params, d.draw(INTS), d.draw(INTS), d.draw(FLOATS), 0
        )
    return M.MAVLink_mission_item_message(
        1, 1, *fields, *params, d.draw(FLOATS), d.draw(FLOATS), d.draw(FLOATS), 0
    )


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    data=st.data(),
    kinds=st.lists(
        st.sampled_from(["count", "item_int", "item", "clear", "set_current", "request"]), max_size=30
    ),
)
def test_any_mission_messages_leave_a_bounded_mission_that_auto_flies_safely(flying, data, kinds):
    v = flying
    v.set_mode(GUIDED)
    for kind in kinds:
        v.handle(_message(kind, data))
    assert len(v.missions.items) <= MAX_ITEMS
    for it in v.missions.items[1:]:
        lat, lon = it.lat_e7 * 1e-7, it.lon_e7 * 1e-7
        assert check_item(it.command, it.frame, it.params, lat, lon, it.alt_m, v) == M.MAV_MISSION_ACCEPTED
    for sp in (
        v._guided_setpoint(v.airframe.state, 0.02),
        v.missions.setpoint(v.airframe.state, v._limits()),
    ):
        numbers = [*(sp.pos_ned_m or ()), *sp.vel_ned_mps, sp.speed_xy_max_mps or 0.0]
        assert all(math.isfinite(x) for x in numbers)
        assert all(abs(p) <= MAX_TARGET_M for p in sp.pos_ned_m or ())
    v.mode = AUTO  # every item in turn, as AUTO would take them
    for _ in range(len(v.missions.items) + 1):
        sp = v.missions.setpoint(v.airframe.state, v._limits())
        assert all(math.isfinite(x) and abs(x) <= MAX_TARGET_M for x in sp.pos_ned_m or (0.0,))
        assert 0.0 < (sp.speed_xy_max_mps or 1.0) <= 20.0
        v.missions._next()
    v.speed_override = {}
