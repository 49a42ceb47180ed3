"""The checklist's deadlines count on the vehicle's clock, not the wall clock.

A simulator slower than real time (a loaded host, lock-step physics) sends its 1 Hz HEARTBEAT
once per *vehicle* second, which may be many wall seconds: a wall-clock deadline then fails a
healthy vehicle ("armed flag not shown in HEARTBEAT: not within 5 s", seen with ArduCopter
over the JSON backend). Here a scripted autopilot runs its clock at 1 % of real time.
"""

from __future__ import annotations

import multiprocessing as mp
import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager

import pytest
from flhelpers import free_port
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flightlink import mavlink_session as ms
from flightlink.config import LinkConfig
from flightlink.errors import LinkTimeout
from flightlink.scripted import Script, serve

SLOW = Script(step_ms=5, period_wall_s=0.5, duration_wall_s=60)
"""Vehicle clock at 1 % of real time: 5 ms per LOCAL_POSITION_NED every 0.5 wall s, a HEARTBEAT
every 10 of them (5 wall s, 50 ms of vehicle time)."""


@contextmanager
def slow_autopilot() -> Iterator[ms.Link]:
    port = free_port()
    proc = mp.get_context("spawn").Process(target=serve, args=(port, SLOW), daemon=True)
    proc.start()
    link = ms.connect(LinkConfig(connect=f"tcp:127.0.0.1:{port}", command_timeout_wall_s=3))
    try:
        ms.wait_heartbeat(link, 30)
        yield link
    finally:
        link.close()
        proc.terminate()
        proc.join(5)


def test_arming_is_confirmed_within_a_vehicle_time_deadline() -> None:
    """The armed flag comes with the next HEARTBEAT: up to 5 wall s, 50 ms of vehicle time."""
    with slow_autopilot() as link:
        ms.arm(link, timeout_s=1.0)  # vehicle seconds: 100 wall seconds here, a wall second before
        assert link.telemetry.armed


def test_a_deadline_expires_on_the_vehicle_clock() -> None:
    with slow_autopilot() as link:
        ms.wait_altitude(link, 0.0, 1.0)  # the first LOCAL_POSITION_NED (z = 0)
        start_ms = link.telemetry.vehicle_ms
        with pytest.raises(LinkTimeout, match=r"climb to 100.0 m: not within 0.02 s of vehicle time"):
            ms.wait_altitude(link, 100.0, 0.02)  # two wall seconds here
        assert link.telemetry.vehicle_ms - start_ms >= 20


def test_a_clock_that_stands_still_ends_the_wait() -> None:
    """An autopilot that stops sending (the simulation froze) is not waited for forever."""
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]

    def autopilot() -> None:
        conn, _ = server.accept()
        mav = mavlink.MAVLink(conn.makefile("wb", buffering=0), srcSystem=1, srcComponent=1)
        mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 3)
        mav.attitude_send(1000, 0, 0, 0, 0, 0, 0)
        conn.recv(1 << 16)  # then silence until the client leaves
        conn.close()

    threading.Thread(target=autopilot, daemon=True).start()
    link = ms.connect(LinkConfig(connect=f"tcp:127.0.0.1:{port}", heartbeat_timeout_wall_s=1.0))
    try:
        ms.wait_heartbeat(link, 10)
        ms.drain(link, 0.2)
        assert link.telemetry.vehicle_ms == 1000
        with pytest.raises(LinkTimeout, match="the vehicle's clock stood still for 1 wall seconds"):
            ms.wait_altitude(link, 5.0, 600.0)
    finally:
        link.close()
        server.close()
