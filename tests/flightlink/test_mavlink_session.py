"""The checklist against a scripted autopilot over real TCP (see flightlink.scripted).

The scripted endpoint gives the answers ArduPilot gives, and on purpose the refusals, delays
and lost ACKs that the simulated vehicles do not produce at will. The same checklist against
the JSBSim vehicles of sim-bridge is in test_flight.py.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import socket
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from flhelpers import free_port
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flightlink import mavlink_session as ms
from flightlink.config import LinkConfig
from flightlink.errors import CommandDenied, LinkTimeout
from flightlink.scripted import Script, serve

CTX = mp.get_context("spawn")


@contextmanager
def autopilot(script: Script) -> Iterator[tuple[int, mp.Queue]]:
    port = free_port()
    events = CTX.Queue()
    proc = CTX.Process(target=serve, args=(port, script, events), daemon=True)
    proc.start()
    try:
        yield port, events
    finally:
        proc.terminate()
        proc.join(5)


def link_to(port: int, **kw) -> ms.Link:
    cfg = LinkConfig(
        connect=f"tcp:127.0.0.1:{port}", command_timeout_wall_s=0.5, heartbeat_timeout_wall_s=15, **kw
    )
    return ms.connect(cfg)


def commands(events: mp.Queue) -> list[int]:
    """The commands the autopilot logged. A put to an mp.Queue reaches the reader a moment
    later (a feeder thread writes it), so ``empty()`` can miss the last ones on a loaded
    machine: read until nothing has come for half a second."""
    out = []
    while True:
        try:
            name, _, detail = events.get(timeout=0.5)
        except queue.Empty:
            return out
        if name == "command":
            out.append(detail)


def test_full_checklist(tmp_path: Path) -> None:
    with autopilot(Script()) as (port, events):
        tlog = tmp_path / "x.tlog"
        link = ms.connect(LinkConfig(connect=f"tcp:127.0.0.1:{port}"), tlog)
        try:
            ms.wait_heartbeat(link, 10)
            hb = ms.HeartbeatSender(link).start()
            ms.request_telemetry(link, 20)
            ms.wait_ready(link, 10)
            ms.set_mode(link, ms.ARDUPILOT.guided)
            ms.arm(link)
            ms.takeoff(link, 6.0, 10)
            assert link.telemetry.armed and link.telemetry.custom_mode == 4
            assert -link.telemetry.local_position.z >= 5.4
            hb.stop()
        finally:
            link.close()
        cmds = commands(events)
        assert mavlink.MAV_CMD_SET_MESSAGE_INTERVAL in cmds
        order = [c for c in cmds if c != mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]
        assert order == [
            mavlink.MAV_CMD_DO_SET_MODE,
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
            mavlink.MAV_CMD_NAV_TAKEOFF,
        ]
    # the tlog holds both directions: our COMMAND_LONGs and the autopilot's ACKs
    kinds = _tlog_kinds(tlog)
    assert {"COMMAND_LONG", "COMMAND_ACK", "HEARTBEAT", "LOCAL_POSITION_NED"} <= kinds


def _tlog_kinds(path: Path) -> set[str]:
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    kinds = set()
    while (msg := m.recv_match()) is not None:
        kinds.add(msg.get_type())
    return kinds


def test_arm_retries_while_prearm_checks_fail() -> None:
    refusals = [(mavlink.MAV_RESULT_FAILED, "PreArm: EKF not ready")] * 2
    with autopilot(Script(answers={mavlink.MAV_CMD_COMPONENT_ARM_DISARM: refusals})) as (port, events):
        link = link_to(port)
        try:
            ms.wait_heartbeat(link, 10)
            ms.arm(link)
            assert link.telemetry.armed
        finally:
            link.close()
        assert commands(events).count(mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == 3


def test_refusal_names_command_result_and_statustext() -> None:
    answers = {mavlink.MAV_CMD_NAV_TAKEOFF: [(mavlink.MAV_RESULT_DENIED, "Takeoff: not in GUIDED")]}
    with autopilot(Script(answers=answers)) as (port, _):
        link = link_to(port)
        try:
            ms.wait_heartbeat(link, 10)
            with pytest.raises(CommandDenied) as info:
                ms.takeoff(link, 5.0, 5)
        finally:
            link.close()
    text = str(info.value)
    assert "MAV_CMD_NAV_TAKEOFF" in text and "MAV_RESULT_DENIED" in text and "not in GUIDED" in text


def test_a_wait_that_times_out_names_the_statustext() -> None:
    """Accepted, but the climb never comes (as a PX4 whose takeoff stalls): the timeout says
    what the autopilot said meanwhile."""
    answers = {mavlink.MAV_CMD_NAV_TAKEOFF: [(mavlink.MAV_RESULT_ACCEPTED, "Takeoff: motors spooling")]}
    with autopilot(Script(answers=answers)) as (port, _):
        link = link_to(port)
        try:
            ms.wait_heartbeat(link, 10)
            with pytest.raises(LinkTimeout) as info:
                ms.takeoff(link, 5.0, 2.0)
        finally:
            link.close()
    assert str(info.value) == (
        "climb to 4.5 m: not within 2 s of vehicle time (autopilot says: Takeoff: motors spooling)"
    )


def test_in_progress_is_pending_and_lost_acks_are_resent() -> None:
    answers = {
        mavlink.MAV_CMD_DO_SET_MODE: [(mavlink.MAV_RESULT_IN_PROGRESS, "")],
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM: [(-1, ""), (-1, "")],  # two tries without an ACK
    }
    with autopilot(Script(answers=answers)) as (port, events):
        link = link_to(port)
        try:
            ms.wait_heartbeat(link, 10)
            ms.set_mode(link, 4)
            ms.arm(link)
        finally:
            link.close()
        cmds = commands(events)
        assert cmds.count(mavlink.MAV_CMD_DO_SET_MODE) == 1
        assert cmds.count(mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == 3


def test_temporarily_rejected_backs_off_then_gives_up() -> None:
    answers = {mavlink.MAV_CMD_NAV_LAND: [(mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "busy")] * 9}
    with autopilot(Script(answers=answers)) as (port, events):
        link = link_to(port, command_retries=3)
        try:
            ms.wait_heartbeat(link, 10)
            with pytest.raises(CommandDenied, match="MAV_RESULT_TEMPORARILY_REJECTED"):
                ms.land(link)
        finally:
            link.close()
        assert commands(events).count(mavlink.MAV_CMD_NAV_LAND) == 3


def test_no_autopilot_is_a_clear_timeout() -> None:
    with pytest.raises(LinkTimeout, match="cannot connect to tcp:127.0.0.1"):
        ms.connect(LinkConfig(connect=f"tcp:127.0.0.1:{free_port()}", heartbeat_timeout_wall_s=0.5))
    silent = socket.create_server(("127.0.0.1", 0))
    try:
        link = link_to(silent.getsockname()[1])
        with pytest.raises(LinkTimeout, match="no autopilot HEARTBEAT"):
            ms.wait_heartbeat(link, 0.5)
        link.close()
    finally:
        silent.close()


def test_garbage_on_the_link_is_dropped_and_counted() -> None:
    with autopilot(Script(garbage_every=40)) as (port, _):
        link = link_to(port)
        try:
            ms.wait_heartbeat(link, 10)
            ms.set_mode(link, 4)
            ms.drain(link, 1.0)
            assert link.counters["bad_data"] > 0
            assert link.counters["messages"] > 10
        finally:
            link.close()


def test_a_failing_listener_is_counted_and_the_link_goes_on() -> None:
    """reports/fidelity default-maac: an exception in a message listener (the setpoint echo
    check) ended a flying vehicle's flightlink; now it is counted and the pump goes on."""
    calls = []

    def broken(msg, wall):
        calls.append(msg.get_type())
        raise RuntimeError("deque mutated during iteration")

    with autopilot(Script()) as (port, _):
        link = link_to(port)
        try:
            link.listeners.append(broken)
            ms.wait_heartbeat(link, 10)
            ms.drain(link, 1.0)
            assert link.counters["listener_error"] == len(calls) > 3
            assert link.counters["messages"] > 3 and link.telemetry is not None
        finally:
            link.close()


def test_the_setpoint_echo_check_is_safe_against_the_stream_thread() -> None:
    """The echo check (pump thread) reads the recent setpoints while the stream thread adds
    to them: it must never see the deque change under it."""
    import threading
    import types

    from flightlink.frames import NedM
    from flightlink.setpoints import Setpoint, SetpointStreamer

    class Sink:
        listeners: list = []

        def send_setpoint(self, *_):
            pass

    streamer = SetpointStreamer(Sink(), rate_wall_hz=1000.0)
    echo = types.SimpleNamespace(get_type=lambda: "POSITION_TARGET_LOCAL_NED", type_mask=0, x=0, y=0, z=0)
    echo.vx = echo.vy = echo.vz = 9.0  # matches none: the check walks the whole deque
    done = threading.Event()

    def command():
        k = 0
        while not done.is_set():
            streamer.command(Setpoint.velocity(NedM(k % 7 * 0.1, 0.0, 0.0)))
            k += 1

    streamer.command(Setpoint.velocity(NedM(0.0, 0.0, 0.0)))
    writer = threading.Thread(target=command)
    writer.start()
    try:
        for _ in range(20000):
            streamer._on_message(echo, 0.0)
    finally:
        done.set()
        writer.join()
    assert streamer.counters["echo_mismatch"] == 20000


def test_signing_both_sides_and_unsigned_sender_ignored(tmp_path: Path) -> None:
    key = tmp_path / "key"
    key.write_text("correct horse battery staple\n")
    with autopilot(Script(signing_key=str(key))) as (port, _):
        link = link_to(port, signing_key=str(key))
        try:
            ms.wait_heartbeat(link, 10)
            ms.set_mode(link, 4)  # our signed command is accepted
            assert link.counters["bad_signature"] == 0
        finally:
            link.close()
    with autopilot(Script(signing_key=str(key))) as (port, _):
        link = link_to(port, command_retries=2)  # we do not sign: the autopilot ignores us
        try:
            ms.wait_heartbeat(link, 10)  # (its signed messages parse fine without a key)
            with pytest.raises(LinkTimeout, match="no COMMAND_ACK"):
                ms.set_mode(link, 4)
        finally:
            link.close()
    with autopilot(Script()) as (port, _):
        link = link_to(port, signing_key=str(key))  # it does not sign: we ignore it
        try:
            with pytest.raises(LinkTimeout, match="signing key mismatch"):
                ms.wait_heartbeat(link, 1.5)
            assert link.counters["bad_signature"] > 0
        finally:
            link.close()


def test_signing_key_file_forms(tmp_path: Path) -> None:
    hexkey = tmp_path / "hex"
    hexkey.write_text("ab" * 32 + "\n")
    assert ms.load_signing_key(hexkey) == bytes([0xAB] * 32)
    empty = tmp_path / "empty"
    empty.write_text("  \n")
    with pytest.raises(Exception, match="is empty"):
        ms.load_signing_key(empty)
