"""MAVLink 2 signing for both ends of a link: flightlink and the simulated vehicles of sim_bridge.

pymavlink's signing has two gaps that someone on the link *without* the key can use, closed here:

- ``MAVLink.check_signature`` stores a stream's timestamp before it compares the signature, so
  one frame with the signed flag, a known stream id (link id, system, component), timestamp
  2^48 - 1 and any signature makes every later genuine frame of that stream "old": the link is
  lost for good. The MAVLink C library (``mavlink_signature_check``) compares the signature
  first; :class:`SignedMAVLink` does the same, so only genuinely signed frames move the state.
- pymavlink sets a sender's timestamp once and adds one (10 us) per message, so it falls behind
  the clock, and a receiver refuses a new stream more than a minute behind its own clock.
  :class:`ClockSigning` signs with the clock instead: 10 us units since 2015-01-01 UTC, and never
  less than the last timestamp + 1.

Replay protection is pymavlink's: per stream, a timestamp must be above the last one accepted
(``signing.stream_timestamps``), and a stream not seen before must be at most a minute behind
our clock. An endpoint with several connections (a vehicle's TCP clients) shares one
:class:`ClockSigning` between them, so a new connection does not open a fresh replay window.

Needs pymavlink (the ``flight`` and ``sim`` extras); nothing else in uavlds imports it.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

EPOCH_2015_S = 1420070400
"""2015-01-01 00:00 UTC in Unix seconds: the origin of MAVLink 2 signing timestamps."""
MAX_TIMESTAMP = (1 << 48) - 1
"""The largest timestamp the 48-bit field can carry."""


def timestamp_now() -> int:
    """The signing timestamp of this instant: 10 us units since 2015-01-01 UTC (wall clock)."""
    return int((time.time() - EPOCH_2015_S) * 100_000)


class ClockSigning(mavlink.MAVLinkSigning):
    """pymavlink's signing state whose ``timestamp`` follows the clock.

    pymavlink reads ``timestamp`` to sign a message and then adds one; it raises it to a
    genuine received timestamp. Both keep working: the value read is the larger of the clock
    and the largest value set, so successive signatures are strictly increasing.
    """

    def __init__(self, secret_key: bytes, link_id: int = 0, sign_outgoing: bool = True) -> None:
        self._last = 0
        super().__init__()
        self.secret_key = secret_key
        self.link_id = link_id
        self.sign_outgoing = sign_outgoing

    @property  # type: ignore[override]
    def timestamp(self) -> int:
        return max(self._last, timestamp_now())

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        self._last = max(self._last, value)  # never back: a stream's timestamps only increase


class SignedMAVLink(mavlink.MAVLink):
    """pymavlink's MAVLink with signatures compared before any signing state changes."""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:  # noqa: N803
        key = self.signing.secret_key
        expected = hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(msgbuf[-6:])):
            return False  # forged or corrupted: the stream's timestamp stays where it was
        return super().check_signature(msgbuf, srcSystem, srcComponent)
