"""flightlink's MAVLink link against a hostile link and other clients (issue 22, items 6 and 8).

The autopilot is played by the test on a real TCP socket (:class:`TinyAutopilot`) where it
must send what no real autopilot sends on purpose (forged signatures, ACKs for other clients,
fuzz); the last test runs the checklist against a JSBSim vehicle of sim_bridge.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from mavfuzz import frames
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flightlink import mavlink_session as ms
from flightlink.config import LinkConfig
from uavlds.mavlink_signing import MAX_TIMESTAMP, ClockSigning, SignedMAVLink

KEY = bytes(range(32))


class TinyAutopilot:
    """An autopilot on a real socket: HEARTBEAT and LOCAL_POSITION_NED every 50 ms (signed with
    ``key``), a COMMAND_ACK addressed to the sender for every COMMAND_LONG (``foreign_ack``:
    preceded by a DENIED one addressed to another client, as an autopilot that broadcasts ACKs
    would pass on a ground station's refusal), and any raw bytes the test injects."""

    def __init__(self, key: bytes | None = None, foreign_ack: bool = False) -> None:
        self._server = socket.create_server(("127.0.0.1", 0))
        self.port = self._server.getsockname()[1]
        self.mav = SignedMAVLink(self, srcSystem=1, srcComponent=1)
        if key is not None:
            self.mav.signing = ClockSigning(key)
        self.foreign_ack = foreign_ack
        self._conn: socket.socket | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def write(self, buf: bytes) -> None:
        """pymavlink's output file, and :meth:`inject`."""
        with self._lock:
            if self._conn is not None:
                self._conn.sendall(buf)

    inject = write

    def _run(self) -> None:
        self._server.settimeout(20)
        self._conn, _ = self._server.accept()
        self._conn.settimeout(0.02)
        next_send, t_ms = 0.0, 0
        while not self._stop.is_set():
            if time.monotonic() >= next_send:
                next_send, t_ms = time.monotonic() + 0.05, t_ms + 50
                self.mav.heartbeat_send(
                    mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4
                )
                self.mav.local_position_ned_send(t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            try:
                data = self._conn.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            if not data:
                return
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_type() == "COMMAND_LONG":
                    if self.foreign_ack:
                        self.mav.command_ack_send(msg.command, mavlink.MAV_RESULT_DENIED, 0, 0, 99, 190)
                    src = msg.get_srcSystem(), msg.get_srcComponent()
                    self.mav.command_ack_send(msg.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, *src)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        if self._conn is not None:
            self._conn.close()
        self._server.close()


def _link(port: int, tmp_path: Path, signed: bool) -> ms.Link:
    kw = {}
    if signed:
        (tmp_path / "key").write_text(KEY.hex())
        kw["signing_key"] = str(tmp_path / "key")
    cfg = LinkConfig(
        connect=f"tcp:127.0.0.1:{port}", command_timeout_wall_s=1.0, heartbeat_timeout_wall_s=15, **kw
    )
    return ms.connect(cfg)


def pump_until(link: ms.Link, cond: Callable[[], object], timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, "condition not met"
        link.pump(0.05)


def test_a_forged_signed_frame_cannot_break_signing(tmp_path: Path) -> None:
    """Signed flag, the autopilot's stream id, timestamp 2^48 - 1, a random signature: dropped,
    and the genuine messages after it are still accepted (pymavlink alone took its timestamp)."""
    ap = TinyAutopilot(key=KEY)
    link = _link(ap.port, tmp_path, signed=True)
    try:
        ms.wait_heartbeat(link, 10)
        forger = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        forger.signing.secret_key, forger.signing.sign_outgoing = os.urandom(32), True
        forger.signing.timestamp = MAX_TIMESTAMP
        ap.inject(forger.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, 3, 0, 0, 4).pack(forger))
        pump_until(link, lambda: link.counters["bad_signature"] >= 1)
        seen = link.telemetry.heartbeat_wall
        pump_until(link, lambda: link.telemetry.heartbeat_wall > seen)
        assert max(link.mav.signing.stream_timestamps.values()) < MAX_TIMESTAMP
        ms.command(link, mavlink.MAV_CMD_REQUEST_MESSAGE, (mavlink.MAVLINK_MSG_ID_HOME_POSITION,))
    finally:
        link.close()
        ap.close()


def test_an_ack_for_another_client_does_not_end_the_checklist(tmp_path: Path) -> None:
    ap = TinyAutopilot(foreign_ack=True)
    link = _link(ap.port, tmp_path, signed=False)
    try:
        ms.wait_heartbeat(link, 10)
        ms.request_telemetry(link, 20)  # each command first sees another client's DENIED
        ms.command(link, mavlink.MAV_CMD_DO_SET_MODE, ARDUPILOT_GUIDED)
    finally:
        link.close()
        ap.close()


ARDUPILOT_GUIDED = ms.ARDUPILOT.set_mode_params(ms.ARDUPILOT.guided)


@pytest.mark.parametrize("signed", [False, True])
def test_fuzzed_link_still_serves(tmp_path: Path, caplog: pytest.LogCaptureFixture, signed: bool) -> None:
    """2000 random and mutated frames (valid CRC, NaN/inf fields, forged signatures), most from
    the autopilot's own ids: the link counts what it drops, never raises, and the autopilot's
    genuine messages and ACKs still get through."""
    caplog.set_level(logging.WARNING)
    ap = TinyAutopilot(key=KEY if signed else None)
    link = _link(ap.port, tmp_path, signed=signed)
    try:
        ms.wait_heartbeat(link, 10)
        fuzz = frames(seed=6, n=1000, src=(1, 1), target=(0, 0), forge_share=0.5)
        fuzz += frames(seed=7, n=1000, src=(77, 1), target=(1, 1), forge_share=0.2)
        for k in range(0, len(fuzz), 100):
            ap.inject(b"".join(fuzz[k : k + 100]))
            link.pump(0.01)
        ms.drain(link, 0.2)
        seen = link.telemetry.heartbeat_wall
        pump_until(link, lambda: link.telemetry.heartbeat_wall > seen)
        ms.command(link, mavlink.MAV_CMD_REQUEST_MESSAGE, (mavlink.MAVLINK_MSG_ID_HOME_POSITION,))
        if signed:
            assert link.counters["bad_signature"] > 500
        else:
            assert link.counters["foreign"] > 100
    finally:
        link.close()
        ap.close()
    assert not [r for r in caplog.records if r.exc_info or "failed" in r.getMessage()]


def test_a_third_clients_refused_commands_do_not_stop_start_up() -> None:
    """Against a JSBSim vehicle: a ground station's refused commands while flightlink starts."""
    from pymavlink import mavutil

    from sim_bridge.vehicles import Fleet, FleetConfig

    fleet = Fleet(FleetConfig(n=1, speedup=20.0, base_port=0, ekf_ready_s=1.0))
    fleet._ray_source((0.0, 0.0, 0.0))  # compile the ray caster now, not while commands wait for ACKs
    stop = threading.Event()
    runner = threading.Thread(target=fleet.run, kwargs={"should_stop": stop.is_set}, daemon=True)
    runner.start()
    gcs = mavutil.mavlink_connection(
        f"tcp:127.0.0.1:{fleet.ports[0]}", source_system=255, autoreconnect=False
    )

    def refused_commands() -> None:
        refused = gcs.mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 0, 4, 0, 0, 0, 0, 0)
        while not stop.is_set():  # DO_SET_MODE without the custom-mode flag: MAV_RESULT_DENIED
            gcs.write(refused.pack(gcs.mav) * 5)  # in every control tick of the vehicle
            stop.wait(0.001)

    spammer = threading.Thread(target=refused_commands, daemon=True)
    spammer.start()
    cfg = LinkConfig(
        connect=f"tcp:127.0.0.1:{fleet.ports[0]}", heartbeat_timeout_wall_s=15, command_timeout_wall_s=5
    )
    link = ms.connect(cfg)
    try:
        ms.wait_heartbeat(link, 10)
        ms.request_telemetry(link, 20)
        ms.wait_ready(link, 30)
        ms.set_mode(link, ms.ARDUPILOT.guided)
    finally:
        stop.set()
        spammer.join(5)
        runner.join(10)
        link.close()
        gcs.close()
        fleet.close()


class FuzzProxy:
    """A man in the middle between flightlink and the vehicle: it forwards both directions frame
    by frame and slips fuzz frames in between the vehicle's, towards flightlink."""

    def __init__(self, vehicle_port: int, fuzz: list[bytes], per_frame: int = 3) -> None:
        self._server = socket.create_server(("127.0.0.1", 0))
        self.port = self._server.getsockname()[1]
        self._vehicle_port, self._fuzz, self._per_frame = vehicle_port, list(fuzz), per_frame
        self.injected = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import selectors

        self._server.settimeout(60)
        client, _ = self._server.accept()
        vehicle = socket.create_connection(("127.0.0.1", self._vehicle_port))
        parser = mavlink.MAVLink(None)  # no key: finds frame boundaries, signed or not
        parser.robust_parsing = True
        sel = selectors.DefaultSelector()
        sel.register(client, selectors.EVENT_READ)
        sel.register(vehicle, selectors.EVENT_READ)
        with client, vehicle:
            while not self._stop.is_set():
                for key, _ in sel.select(0.05):
                    try:
                        data = key.fileobj.recv(65536)
                    except OSError:  # one side gone
                        return
                    if not data:
                        return
                    if key.fileobj is client:
                        vehicle.sendall(data)
                        continue
                    out = bytearray()
                    for msg in parser.parse_buffer(data) or []:
                        out += msg.get_msgbuf()
                        for _ in range(self._per_frame):
                            if self._fuzz:
                                out += self._fuzz.pop()
                                self.injected += 1
                    client.sendall(out)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self._server.close()


def test_a_signed_flightlink_flies_on_through_a_fuzzed_link(tmp_path: Path, steer2: Path) -> None:
    """A running `flightlink run` whose link carries 3000 fuzz frames between the vehicle's own
    (valid CRC, NaN/inf fields, the autopilot's ids, forged signatures): with signing on, none
    of them is taken, the checklist and the decisions go on, and no traceback is printed."""
    from flhelpers import Flightlink, Vehicles

    key = tmp_path / "fleet.key"
    key.write_text(KEY.hex())
    vehicles = Vehicles(1, 10, signing_key=key)
    fuzz = frames(seed=9, n=3000, src=(1, 1), target=(255, 190), forge_share=0.5)
    proxy = FuzzProxy(vehicles.port(0), fuzz)
    try:
        fl = Flightlink(
            steer2,
            f"tcp:127.0.0.1:{proxy.port}",
            0,
            "fz",
            tmp_path,
            ["--signing-key", str(key), "--max-decisions", "6"],
        )
        code, out, err = fl.wait(120)
        assert code == 0 and "6 decisions" in out, err
        assert "Traceback" not in err and "Traceback" not in out
        assert fl.records()[-1]["link"]["bad_signature"] >= min(proxy.injected, 500)
    finally:
        proxy.close()
        vehicles.close()
