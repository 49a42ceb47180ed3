"""Fixtures: an in-process fleet on OS-assigned loopback ports, and a small pymavlink client.

The fleet runs in a background thread at a high speed-up, so that a test sees tens of seconds of
vehicle time in about a second. Clients talk real MAVLink 2 over TCP to it.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

mavutil.set_dialect("ardupilotmega")
M = mavutil.mavlink

from sim_bridge.vehicles import Fleet, FleetConfig  # noqa: E402


class FleetThread:
    """A :class:`Fleet` stepping in a daemon thread until :meth:`stop`."""

    def __init__(self, fleet: Fleet) -> None:
        self.fleet = fleet
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            self.fleet.run(should_stop=self._stop.is_set)
        except BaseException as exc:  # surfaced by the fixture
            self.error = exc

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(10)
        self.fleet.close()


@pytest.fixture
def make_fleet() -> Iterator:
    """``make_fleet(n=1, speedup=20, **FleetConfig fields, buildings=..., start_enu_u=...)``."""
    started: list[FleetThread] = []

    def make(n: int = 1, speedup: float = 20.0, buildings=None, start_enu_u=None, world=None, **kw) -> Fleet:
        kw.setdefault("ekf_ready_s", 2.0)
        params = {"DISARM_DELAY": 0.0}  # auto-disarm has its own test; keep slow CI runs safe
        params.update(kw.pop("params", {}))
        config = FleetConfig(n=n, speedup=speedup, base_port=0, params=params, **kw)
        fleet = Fleet(config, world=world, buildings=buildings, start_enu_u=start_enu_u)
        started.append(FleetThread(fleet))
        return fleet

    yield make
    for ft in started:
        ft.stop()
        assert ft.error is None, f"fleet thread failed: {ft.error!r}"


class Client:
    """A GCS/onboard-style client: commands with their ACK, waits on telemetry with deadlines."""

    def __init__(self, port: int, source_system: int = 245, signing_key: bytes | None = None) -> None:
        self.conn = mavutil.mavlink_connection(
            f"tcp:127.0.0.1:{port}", source_system=source_system, source_component=190, autoreconnect=False
        )
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        self.mav = self.conn.mav
        self.target = 1
        self.texts: list[str] = []
        """Every STATUSTEXT received so far, whatever was waited for."""

    def close(self) -> None:
        self.conn.close()

    def wait(self, mtype: str | list[str], cond=lambda m: True, timeout: float = 10.0):
        """The first message of ``mtype`` for which ``cond`` holds; raises on the deadline."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            if msg.get_type() == "STATUSTEXT":
                self.texts.append(msg.text)
            if msg.get_type() in ((mtype,) if isinstance(mtype, str) else mtype) and cond(msg):
                return msg
        raise TimeoutError(f"no {mtype} matching within {timeout} s")

    def heartbeat(self, timeout: float = 10.0):
        hb = self.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, timeout)
        self.target = hb.get_srcSystem()
        return hb

    def command(self, cmd: int, *params: float, timeout: float = 5.0) -> int:
        """COMMAND_LONG -> MAV_RESULT of the matching COMMAND_ACK."""
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(self.target, 1, cmd, 0, *p)
        return self.wait("COMMAND_ACK", lambda m: m.command == cmd, timeout).result

    def stream(self, msg_id: int, hz: float = 20.0) -> None:
        assert self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz) == M.MAV_RESULT_ACCEPTED

    def set_mode(self, mode: int) -> int:
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)

    def target_local(self, type_mask: int, pos=(0, 0, 0), vel=(0, 0, 0), acc=(0, 0, 0), frame=None) -> None:
        frame = M.MAV_FRAME_LOCAL_NED if frame is None else frame
        self.mav.set_position_target_local_ned_send(
            0, self.target, 1, frame, type_mask, *pos, *vel, *acc, 0, 0
        )

    def wait_ekf(self, timeout: float = 10.0) -> None:
        self.stream(M.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 5)
        self.wait("EKF_STATUS_REPORT", lambda m: m.flags & M.EKF_POS_HORIZ_ABS, timeout)

    def takeoff(self, alt_m: float = 5.0) -> None:
        """GUIDED, arm, takeoff, wait until at altitude (streams LOCAL_POSITION_NED)."""
        self.stream(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
        self.wait_ekf()
        assert self.set_mode(4) == M.MAV_RESULT_ACCEPTED
        assert self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert self.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m) == M.MAV_RESULT_ACCEPTED
        self.wait("LOCAL_POSITION_NED", lambda m: m.z < -(alt_m - 0.15), timeout=20)


@pytest.fixture
def client_factory() -> Iterator:
    clients: list[Client] = []

    def make(port: int, **kw) -> Client:
        c = Client(port, **kw)
        clients.append(c)
        return c

    yield make
    for c in clients:
        c.close()
