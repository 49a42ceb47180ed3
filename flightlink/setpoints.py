"""The setpoint stream: SET_POSITION_TARGET_LOCAL_NED at 10-20 Hz, repeating the last command.

Autopilots drop out of guided/offboard control when setpoints stop (PX4 needs > 2 Hz; ArduPilot
stops a velocity command after GUID_TIMEOUT), so the stream runs on its own thread, apart from
the decision loop. A new command (:meth:`SetpointStreamer.command`) goes on the wire at once,
so decision latency does not include the stream period; the thread then repeats it, a
velocity only until it expires (``valid_wall_s``): then zero velocity (hover), so a decision
loop that stops deciding never leaves an old velocity flying.

The autopilot's POSITION_TARGET_LOCAL_NED echo, where it sends one, is checked against what
we sent: a mismatch (a setpoint the autopilot read differently) is counted and logged.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from dataclasses import dataclass
from typing import Any

from flightlink.frames import NedM
from flightlink.mavlink_session import TYPE_MASK_POSITION, TYPE_MASK_VELOCITY, Link

log = logging.getLogger(__name__)

ECHO_TOLERANCE = 1e-3
"""Metres or m/s: the echo carries float32 values of what we sent."""


@dataclass(frozen=True, slots=True)
class Setpoint:
    """One command: a NED position (m, ``type_mask`` 3576) or velocity (m/s, 3527)."""

    type_mask: int
    ned: NedM

    @classmethod
    def velocity(cls, v: NedM) -> Setpoint:
        return cls(TYPE_MASK_VELOCITY, v)

    @classmethod
    def position(cls, p: NedM) -> Setpoint:
        return cls(TYPE_MASK_POSITION, p)

    def values(self) -> tuple[float, float, float]:
        return (self.ned.north_m, self.ned.east_m, self.ned.down_m)


HOVER = Setpoint.velocity(NedM(0.0, 0.0, 0.0))
"""Zero velocity: the autopilot brakes and holds where its own estimate says it is."""


class SetpointStreamer:
    """Sends the current :class:`Setpoint` every ``1 / rate_wall_hz`` s until stopped."""

    def __init__(self, link: Link, rate_wall_hz: float) -> None:
        self.link, self.period = link, 1.0 / rate_wall_hz
        self._lock = threading.Lock()
        self._current: Setpoint | None = None
        self._expires: float | None = None
        self._recent: collections.deque[Setpoint] = collections.deque(maxlen=8)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="setpoints", daemon=True)
        self.counters: collections.Counter[str] = collections.Counter()
        self.send_walls: collections.deque[float] = collections.deque(maxlen=2000)
        """Wall times (monotonic) of the stream's repeats, for the jitter benchmark."""
        link.listeners.append(self._on_message)

    def start(self) -> SetpointStreamer:
        self._thread.start()
        return self

    def command(self, sp: Setpoint, valid_wall_s: float | None = None) -> None:
        """Make ``sp`` the current command and send it now; repeat it for ``valid_wall_s`` (None: for good)."""
        with self._lock:
            self._current = sp
            self._expires = None if valid_wall_s is None else time.monotonic() + valid_wall_s
            self._send(sp)

    def stop(self) -> None:
        """Stop commanding (no more setpoints, ever, from this streamer)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        with self._lock:
            self._current = None

    def _send(self, sp: Setpoint) -> None:
        self.link.send_setpoint(sp.type_mask, sp.values())
        self._recent.append(sp)
        self.counters["sent"] += 1

    def _run(self) -> None:
        next_wall = time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                if self._expires is not None and time.monotonic() > self._expires:
                    self._expire()
                if self._current is not None and not self._stop.is_set():
                    self._send(self._current)
                    self.send_walls.append(time.monotonic())
            next_wall += self.period
            delay = next_wall - time.monotonic()
            if delay < 0:  # fell behind (machine overloaded): resume the rhythm from now
                self.counters["late"] += 1
                next_wall, delay = time.monotonic(), 0.0
            self._stop.wait(delay)

    def _expire(self) -> None:
        """The current setpoint outlived its validity: zero velocity from now on (under the lock)."""
        self._current, self._expires = HOVER, None
        self.counters["expired"] += 1
        if self.counters["expired"] in (1, 10, 100, 1000):
            log.warning(
                "no new setpoint in time: the stream sends zero velocity (hover) (%d times so far)",
                self.counters["expired"],
            )

    def _on_message(self, msg: Any, _wall: float) -> None:
        """Compare a POSITION_TARGET_LOCAL_NED echo with the setpoints sent lately."""
        if msg.get_type() != "POSITION_TARGET_LOCAL_NED":
            return
        with self._lock:  # the stream thread appends to it (iterating it unlocked raised mid-flight)
            recent = list(self._recent)
        if not recent:
            return
        for sp in reversed(recent):
            echo = (msg.x, msg.y, msg.z) if sp.type_mask == TYPE_MASK_POSITION else (msg.vx, msg.vy, msg.vz)
            if all(abs(a - b) <= ECHO_TOLERANCE for a, b in zip(echo, sp.values())):
                self.counters["echo_ok"] += 1
                return
        self.counters["echo_mismatch"] += 1
        if self.counters["echo_mismatch"] in (1, 10, 100, 1000):
            log.warning(
                "autopilot's POSITION_TARGET_LOCAL_NED (mask %d, pos %.2f %.2f %.2f, vel %.2f %.2f %.2f) "
                "matches none of the last setpoints sent (%d mismatches so far)",
                msg.type_mask,
                msg.x,
                msg.y,
                msg.z,
                msg.vx,
                msg.vy,
                msg.vz,
                self.counters["echo_mismatch"],
            )
