"""uavlds.mavlink_signing: pymavlink's signing, closed against forged frames and stale clocks."""

from __future__ import annotations

import os

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from uavlds.mavlink_signing import MAX_TIMESTAMP, ClockSigning, SignedMAVLink, timestamp_now

KEY = bytes(range(32))


def _sender(key: bytes, link_id: int = 0) -> mavlink.MAVLink:
    mav = SignedMAVLink(None, srcSystem=1, srcComponent=1)
    mav.signing = ClockSigning(key, link_id=link_id)
    return mav


def _heartbeat(mav: mavlink.MAVLink) -> bytes:
    return mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, 3, 0, 0, 4).pack(mav)


def _types(receiver: mavlink.MAVLink, frame: bytes) -> list[str]:
    return [m.get_type() for m in receiver.parse_buffer(frame) or []]


def _receiver() -> SignedMAVLink:
    rx = SignedMAVLink(None, srcSystem=255, srcComponent=190)
    rx.robust_parsing = True
    rx.signing = ClockSigning(KEY, sign_outgoing=False)
    return rx


def test_timestamps_follow_the_clock_and_always_increase() -> None:
    mav = _sender(KEY)
    before = timestamp_now()
    stamps = [int.from_bytes(_heartbeat(mav)[-12:-6], "little") for _ in range(1000)]
    assert stamps[0] >= before
    assert all(b > a for a, b in zip(stamps, stamps[1:]))  # strictly increasing, even within a tick
    mav.signing.timestamp = before - 10**9  # lowering it is ignored: never behind the clock or the last one
    now = timestamp_now()
    assert mav.signing.timestamp >= max(now, stamps[-1] + 1)


def test_a_forged_frame_leaves_the_stream_state_alone() -> None:
    """pymavlink stored the forged timestamp (2^48 - 1) first, and every genuine frame after it was "old"."""
    rx, genuine = _receiver(), _sender(KEY)
    assert _types(rx, _heartbeat(genuine)) == ["HEARTBEAT"]
    forger = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    forger.signing.secret_key, forger.signing.sign_outgoing = os.urandom(32), True
    forger.signing.timestamp = MAX_TIMESTAMP
    assert _types(rx, _heartbeat(forger)) == ["BAD_DATA"]
    assert max(rx.signing.stream_timestamps.values()) < MAX_TIMESTAMP
    assert _types(rx, _heartbeat(genuine)) == ["HEARTBEAT"]


def test_a_replay_is_refused_and_shared_state_refuses_it_on_every_connection() -> None:
    genuine = _sender(KEY)
    frame = _heartbeat(genuine)
    first = _receiver()
    assert _types(first, frame) == ["HEARTBEAT"]
    assert _types(first, frame) == ["BAD_DATA"]  # the same timestamp again
    second = SignedMAVLink(None, srcSystem=255, srcComponent=190)
    second.robust_parsing = True
    second.signing = first.signing  # another connection of the same endpoint
    assert _types(second, frame) == ["BAD_DATA"]
    assert _types(second, _heartbeat(genuine)) == ["HEARTBEAT"]
