"""The messages a simulated autopilot sends, built from its state (streams and replies).

Each builder turns a :class:`sim_bridge.mavlink_vehicle.MavlinkVehicle`'s state into the
message(s) ArduPilot Copter would send; :data:`BUILDERS` maps message ids to them (what a client
may stream or request). Who receives a message is :mod:`sim_bridge.mavlink_link`'s business.
Timestamps are vehicle time; positions come from the reported (optionally noisy) state.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import TYPE_CHECKING

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

if TYPE_CHECKING:
    from sim_bridge.mavlink_vehicle import MavlinkVehicle

M = mavlink

EKF_READY_FLAGS = (
    mavlink.EKF_ATTITUDE
    | mavlink.EKF_VELOCITY_HORIZ
    | mavlink.EKF_VELOCITY_VERT
    | mavlink.EKF_POS_HORIZ_REL
    | mavlink.EKF_POS_HORIZ_ABS
    | mavlink.EKF_POS_VERT_ABS
    | mavlink.EKF_PRED_POS_HORIZ_REL
    | mavlink.EKF_PRED_POS_HORIZ_ABS
)
"""0x33F: what ArduPilot's EKF3 reports with a 3D GPS fix and a good solution."""
EKF_WAITING_FLAGS = mavlink.EKF_ATTITUDE | mavlink.EKF_CONST_POS_MODE


# REQUEST_DATA_STREAM groups -> messages, as ArduPilot's GCS_MAVLINK streams (subset we send).
STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (
        M.MAVLINK_MSG_ID_SYS_STATUS,
        M.MAVLINK_MSG_ID_GPS_RAW_INT,
        M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
        M.MAVLINK_MSG_ID_MISSION_CURRENT,
    ),
    M.MAV_DATA_STREAM_POSITION: (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    M.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE,),
    M.MAV_DATA_STREAM_EXTRA2: (M.MAVLINK_MSG_ID_VFR_HUD,),
    M.MAV_DATA_STREAM_EXTRA3: (
        M.MAVLINK_MSG_ID_SYSTEM_TIME,
        M.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
        M.MAVLINK_MSG_ID_DISTANCE_SENSOR,
    ),
}
STREAM_GROUPS[M.MAV_DATA_STREAM_ALL] = tuple(m for g in STREAM_GROUPS.values() for m in g)

RAY_ORIENTATIONS = (
    M.MAV_SENSOR_ROTATION_YAW_90,  # ray 0: +x east
    M.MAV_SENSOR_ROTATION_YAW_45,  # ray 1: north-east
    M.MAV_SENSOR_ROTATION_NONE,  # ray 2: +y north
    M.MAV_SENSOR_ROTATION_YAW_315,  # ray 3: north-west
    M.MAV_SENSOR_ROTATION_YAW_270,  # ray 4: -x west
    M.MAV_SENSOR_ROTATION_YAW_225,  # ray 5: south-west
    M.MAV_SENSOR_ROTATION_YAW_180,  # ray 6: -y south
    M.MAV_SENSOR_ROTATION_YAW_135,  # ray 7: south-east
    M.MAV_SENSOR_ROTATION_PITCH_270,  # ray 8: down
)
"""DISTANCE_SENSOR orientation of each observation ray (uavlds.layout.RAY_DIRECTIONS, ENU) at yaw 0.

The rays are world-aligned (as the policy's are). MAV_SENSOR_ROTATION is relative to the
vehicle's nose, so each ray is labelled with the rotation nearest to its direction seen from
the nose (:func:`ray_orientation`): exact while the yaw is a multiple of 45 degrees, as for our
vehicles, which take off facing north and hold that yaw. ``id`` = ray index."""


def ray_orientation(k: int, yaw_rad: float) -> int:
    """MAV_SENSOR_ROTATION of world ray ``k`` for a vehicle heading ``yaw_rad`` (clockwise from north)."""
    if k == len(RAY_ORIENTATIONS) - 1:
        return M.MAV_SENSOR_ROTATION_PITCH_270
    heading_deg = 90.0 - 45.0 * k  # ray k is 45 k degrees counter-clockwise from east
    return round((heading_deg - math.degrees(yaw_rad)) / 45.0) % 8  # NONE=0, YAW_45=1, ... YAW_315=7


MavMessages = mavlink.MAVLink_message | list[mavlink.MAVLink_message]
"""What a message builder returns: one message, or several (the 9 DISTANCE_SENSOR rays)."""


def as_list(built: MavMessages) -> list[mavlink.MAVLink_message]:
    """A builder's result as a list."""
    return built if isinstance(built, list) else [built]


def _heartbeat(v: MavlinkVehicle) -> mavlink.MAVLink_message:
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
    base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if v.in_position_mode:
        base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
    if v.armed:
        base |= M.MAV_MODE_FLAG_SAFETY_ARMED
    status = M.MAV_STATE_ACTIVE if v.armed else M.MAV_STATE_STANDBY
    return v.mav.heartbeat_encode(
        M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, v.mode, status, 3
    )


def _sys_status(v: MavlinkVehicle) -> mavlink.MAVLink_message:
    sensors = (
        M.MAV_SYS_STATUS_SENSOR_3D_GYRO
        | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | M.MAV_SYS_STATUS_SENSOR_3D_MAG
        | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        | M.MAV_SYS_STATUS_SENSOR_GPS
        | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
        | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
        | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
        | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
        | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        | M.MAV_SYS_STATUS_AHRS
        | M.MAV_SYS_STATUS_PREARM_CHECK
    )
    health = sensors if v.ekf_ready else sensors & ~(M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_PREARM_CHECK)
    fence = M.MAV_SYS_STATUS_GEOFENCE
    enabled = sensors | (fence if v.params["FENCE_ENABLE"] else 0)
    health |= 0 if v.fence_breached else fence
    return v.mav.sys_status_encode(sensors | fence, enabled, health, 100, 12600, 0, 100, 0, 0, 0, 0, 0, 0)


def _geodetic(v: MavlinkVehicle) -> tuple[int, int, int]:
    lat, lon, alt = v.airframe.origin.to_geodetic(*v.reported_pos_ned_m)
    return int(lat * 1e7), int(lon * 1e7), int(alt * 1000)


def _gps_raw(v: MavlinkVehicle) -> mavlink.MAVLink_message:
    lat, lon, alt = _geodetic(v)
    vn, ve, _ = v.reported_vel_ned_mps
    cog = int((math.degrees(math.atan2(ve, vn)) % 360) * 100)
    fix = M.GPS_FIX_TYPE_3D_FIX if v.ekf_ready else M.GPS_FIX_TYPE_NO_FIX
    usec = int((v.epoch_s + v.time_s) * 1e6)
    return v.mav.gps_raw_int_encode(
        usec, fix, lat, lon, alt, 121, 200, int(math.hypot(vn, ve) * 100), cog, 10
    )


def _global_position(v: MavlinkVehicle) -> mavlink.MAVLink_message:
    s = v.airframe.state
    lat, lon, alt = _geodetic(v)
    rel = int((v.home_ned_m[2] - v.reported_pos_ned_m[2]) * 1000)
    hdg = int((math.degrees(s.euler_rad[2]) % 360) * 100)
    vn, ve, vd = (int(c * 100) for c in v.reported_vel_ned_mps)
    return v.mav.global_position_int_encode(v.time_boot_ms, lat, lon, alt, rel, vn, ve, vd, hdg)


def _local_position(v: MavlinkVehicle) -> mavlink.MAVLink_message:
    return v.mav.local_position_ned_encode(v.time_boot_ms, *v.reported_pos_ned_m, *v.reported_vel_ned_mps)


def _attitude(v: MavlinkVehicle) -> mavlink.MAVLink_message:
    s = v.airframe.state
    return v.mav.attitude_encode(v.time_boot_ms, *s.euler_rad, *s.rates_rps)


def _vfr_hud(v: MavlinkVehicle) -> mavlink.MAVLink_message:
    s = v.airframe.state
    speed = math.hypot(s.vel_ned_mps[0], s.vel_ned_mps[1])
    hdg = int(math.degrees(s.euler_rad[2]) % 360)
    alt = v.airframe.origin.alt_m - s.pos_ned_m[2]
    throttle = 0 if not v.armed else (10 if v.landed else 50)
    return v.mav.vfr_hud_encode(speed, speed, hdg, throttle, alt, -s.vel_ned_mps[2])


def _extended_sys_state(v: MavlinkVehicle) -> mavlink.MAVLink_message:
    return v.mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, v.landed_state())


def _position_target(v: MavlinkVehicle) -> mavlink.MAVLink_message:
    g = v.guided
    pos = g.pos or (0.0, 0.0, 0.0)
    yaw = g.yaw if g.yaw is not None else v.airframe.state.euler_rad[2]
    return v.mav.position_target_local_ned_encode(
        v.time_boot_ms, M.MAV_FRAME_LOCAL_NED, g.type_mask, *pos, *g.vel, *g.accel, yaw, g.yaw_rate
    )


def _home_position(v: MavlinkVehicle) -> mavlink.MAVLink_message:
    lat, lon, alt = v.airframe.origin.to_geodetic(*v.home_ned_m)
    return v.mav.home_position_encode(
        int(lat * 1e7),
        int(lon * 1e7),
        int(alt * 1000),
        *v.home_ned_m,
        (1.0, 0.0, 0.0, 0.0),
        0.0,
        0.0,
        0.0,
        int(v.time_s * 1e6),
    )


def _gps_global_origin(v: MavlinkVehicle) -> mavlink.MAVLink_message:
    """The EKF origin: the world origin for every bridge vehicle (its LOCAL_POSITION_NED origin)."""
    o = v.airframe.origin
    return v.mav.gps_global_origin_encode(
        int(o.lat_deg * 1e7), int(o.lon_deg * 1e7), int(o.alt_m * 1000), int(v.time_s * 1e6)
    )


def _ekf_status(v: MavlinkVehicle) -> mavlink.MAVLink_message:
    flags = EKF_READY_FLAGS if v.ekf_ready else EKF_WAITING_FLAGS
    var = 0.05 if v.ekf_ready else 1.0
    return v.mav.ekf_status_report_encode(flags, var, var, var, var, 0.0)


def _system_time(v: MavlinkVehicle) -> mavlink.MAVLink_message:
    return v.mav.system_time_encode(int((v.epoch_s + v.time_s) * 1e6), v.time_boot_ms)


def _distance_sensors(v: MavlinkVehicle) -> list[mavlink.MAVLink_message]:
    if v.ray_source is None:
        return []
    dists = v.ray_source(v.airframe.state.pos_ned_m)
    if dists is None:
        return []
    max_cm = int(v.ray_max_m * 100)
    yaw = v.airframe.state.euler_rad[2]
    return [
        v.mav.distance_sensor_encode(
            v.time_boot_ms,
            1,
            max_cm,
            int(round(d * 100)),
            M.MAV_DISTANCE_SENSOR_LASER,
            k,
            ray_orientation(k, yaw),
            0,
        )
        for k, d in enumerate(dists)
    ]


def _autopilot_version(v: MavlinkVehicle) -> mavlink.MAVLink_message:
    caps = (
        M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
        | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    )
    version = (4 << 24) | (7 << 16) | (0 << 8) | 255  # 4.7.0 official
    return v.mav.autopilot_version_encode(caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, v.sysid)


def _mission_current(v: MavlinkVehicle) -> mavlink.MAVLink_message:
    return v.missions.current_message()


FTP_OPEN_FILE_RO, FTP_TERMINATE_SESSION, FTP_RESET_SESSIONS = 4, 1, 2
FTP_ACK, FTP_NAK, FTP_ERR_FILE_NOT_FOUND = 128, 129, 10


def ftp_nak(v: MavlinkVehicle, msg: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    """The answer to a MAVFTP request: there are no files (``@PARAM/param.pck`` included).

    FILE_TRANSFER_PROTOCOL payload: seq (uint16, the request's + 1), session, opcode, size,
    req_opcode, burst_complete, padding, offset (uint32), data. Ending or resetting sessions is
    acknowledged; everything else is NAK "file not found", at once, so that a GCS (MAVProxy's
    parameter download) falls back to the parameter protocol without waiting for a timeout.
    """
    req = bytes(msg.payload)
    seq = (int.from_bytes(req[0:2], "little") + 1) & 0xFFFF
    opcode = req[3]
    ok = opcode in (FTP_TERMINATE_SESSION, FTP_RESET_SESSIONS)
    head = seq.to_bytes(2, "little") + bytes(
        [req[2], FTP_ACK if ok else FTP_NAK, 0 if ok else 1, opcode, 0, 0]
    )
    payload = head + bytes(4) + (b"" if ok else bytes([FTP_ERR_FILE_NOT_FOUND]))
    return v.mav.file_transfer_protocol_encode(
        0, msg.get_srcSystem(), msg.get_srcComponent(), payload.ljust(251, b"\0")
    )


BUILDERS: dict[int, Callable[[MavlinkVehicle], MavMessages]] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: _heartbeat,
    M.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: _gps_raw,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position,
    M.MAVLINK_MSG_ID_ATTITUDE: _attitude,
    M.MAVLINK_MSG_ID_VFR_HUD: _vfr_hud,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: _position_target,
    M.MAVLINK_MSG_ID_HOME_POSITION: _home_position,
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: _gps_global_origin,
    M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: _ekf_status,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: _system_time,
    M.MAVLINK_MSG_ID_DISTANCE_SENSOR: _distance_sensors,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: _autopilot_version,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: _mission_current,
}
"""Messages a client may stream or request, and how each is built (sent by the caller)."""
