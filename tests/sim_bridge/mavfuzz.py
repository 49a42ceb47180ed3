"""Random and mutated MAVLink 2 frames with valid CRCs, for the live fuzz tests of both ends.

Every frame parses (right length, right CRC extra), so it reaches the handlers: random fields,
NaN / infinity / huge floats on purpose, target ids that are mostly the victim's, and now and
then a signature that is forged (random bytes, a timestamp up to 2^48 - 1).
"""

from __future__ import annotations

import os
import random
import re
import struct

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

SPECIAL_FLOATS = (float("nan"), float("inf"), float("-inf"), 1e30, -1e30, 3.4e38, -0.0, 1e-45, 1000.5)
HANDLED = (
    "COMMAND_LONG",
    "COMMAND_INT",
    "SET_MODE",
    "SET_POSITION_TARGET_LOCAL_NED",
    "PARAM_SET",
    "PARAM_REQUEST_READ",
    "PARAM_REQUEST_LIST",
    "REQUEST_DATA_STREAM",
    "MISSION_REQUEST_LIST",
    "MISSION_COUNT",
    "MISSION_ITEM_INT",
    "MISSION_ITEM",
    "MISSION_REQUEST_INT",
    "MISSION_SET_CURRENT",
    "MISSION_CLEAR_ALL",
    "FILE_TRANSFER_PROTOCOL",
    "HEARTBEAT",
    "COMMAND_ACK",
    "LOCAL_POSITION_NED",
    "EKF_STATUS_REPORT",
    "STATUSTEXT",
    "DISTANCE_SENSOR",
)
"""Messages one end or the other acts on: most fuzz frames are of these types."""
COMMANDS = (
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
    mavlink.MAV_CMD_DO_SET_MODE,
    mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    mavlink.MAV_CMD_DO_REPOSITION,
    mavlink.MAV_CMD_DO_CHANGE_SPEED,
    mavlink.MAV_CMD_MISSION_START,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
    mavlink.MAV_CMD_REQUEST_MESSAGE,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    mavlink.MAV_CMD_GET_HOME_POSITION,
)
_BY_NAME = {cls.msgname: cls for cls in mavlink.mavlink_map.values()}
_ALL = list(mavlink.mavlink_map.values())


def _value(rng: random.Random, ftype: str, name: str, target: tuple[int, int]):
    if name == "target_system" and rng.random() < 0.8:
        return target[0]
    if name == "target_component" and rng.random() < 0.8:
        return target[1]
    if name == "command" and rng.random() < 0.8:
        return rng.choice(COMMANDS)
    if ftype in ("float", "double"):
        return rng.choice(SPECIAL_FLOATS) if rng.random() < 0.3 else rng.uniform(-2000.0, 2000.0)
    if ftype == "char":
        return bytes(rng.randrange(32, 127) for _ in range(rng.randrange(1, 4)))
    bits = int(re.search(r"\d+", ftype).group())
    if ftype.startswith("u"):
        return rng.randrange(1 << bits)
    return rng.randrange(-(1 << (bits - 1)), 1 << (bits - 1))


def random_message(rng: random.Random, target: tuple[int, int]) -> mavlink.MAVLink_message:
    """A message of a (mostly handled) type with random field values."""
    cls = _BY_NAME[rng.choice(HANDLED)] if rng.random() < 0.85 else rng.choice(_ALL)
    args = []
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # (in wire order)
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
        n = lengths[name]
        if ftype == "char" and n:
            args.append(bytes(rng.randrange(32, 127) for _ in range(rng.randrange(0, n + 1))))
        elif n:
            args.append([_value(rng, ftype, name, target) for _ in range(n)])
        else:
            args.append(_value(rng, ftype, name, target))
    return cls(*args)


def mutate(rng: random.Random, frame: bytes) -> bytes:
    """``frame`` (unsigned MAVLink 2) with random payload bytes changed and its CRC made right again."""
    buf = bytearray(frame)
    plen = buf[1]
    for _ in range(rng.randrange(1, 4)):
        if plen:
            buf[10 + rng.randrange(plen)] = rng.randrange(256)
    msgid = buf[7] | buf[8] << 8 | buf[9] << 16
    crc = mavlink.x25crc(bytes(buf[1 : 10 + plen]))
    crc.accumulate(struct.pack("B", mavlink.mavlink_map[msgid].crc_extra))
    buf[10 + plen : 12 + plen] = struct.pack("<H", crc.crc)
    return bytes(buf)


def forge_signature(rng: random.Random, frame: bytes, link_id: int = 0) -> bytes:
    """``frame`` marked signed, with a signature block that no key made (timestamp up to 2^48 - 1)."""
    buf = bytearray(frame)
    buf[2] |= mavlink.MAVLINK_IFLAG_SIGNED
    msgid = buf[7] | buf[8] << 8 | buf[9] << 16
    plen = buf[1]
    crc = mavlink.x25crc(bytes(buf[1 : 10 + plen]))  # the flag is inside the CRC
    crc.accumulate(struct.pack("B", mavlink.mavlink_map[msgid].crc_extra))
    buf[10 + plen : 12 + plen] = struct.pack("<H", crc.crc)
    stamp = rng.choice(((1 << 48) - 1, rng.randrange(1 << 48)))
    return bytes(buf) + struct.pack("<BQ", link_id, stamp)[:7] + bytes(rng.randrange(256) for _ in range(6))


def frames(
    seed: int, n: int, src: tuple[int, int], target: tuple[int, int], forge_share: float = 0.2
) -> list[bytes]:
    """``n`` fuzz frames from system/component ``src`` to ``target``: random fields, then half of
    them mutated, a ``forge_share`` of them with a forged signature."""
    rng = random.Random(seed)
    mav = mavlink.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    out = []
    for _ in range(n):
        try:
            frame = random_message(rng, target).pack(mav)
        except (struct.error, OverflowError, ValueError):  # a value its field cannot carry
            continue
        if rng.random() < 0.5:
            frame = mutate(rng, frame)
        if rng.random() < forge_share:
            frame = forge_signature(rng, frame, link_id=rng.choice((0, 0, rng.randrange(256))))
        out.append(frame)
    return out
