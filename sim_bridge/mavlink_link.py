"""The MAVLink side of one simulated autopilot: TCP clients, their streams, signing, replies.

:class:`MavlinkEndpoint` is what ArduPilot's GCS_MAVLINK channels are to the autopilot: it
accepts any number of TCP clients on one port (a client may connect late or reconnect),
parses each client's bytes on its own (garbage, bad CRCs and half frames are parsed away and
counted, never raised), and hands every accepted message to the vehicle. What it sends goes

- to every client: HEARTBEAT, STATUSTEXT, a changed parameter (:meth:`send`);
- to the client whose message is being handled: COMMAND_ACK, requested messages, parameter
  lists (:meth:`reply`); a third client never sees another client's ACK;
- per client, at the rates that client asked for: streams (:meth:`set_interval`,
  :meth:`due`). One client's SET_MESSAGE_INTERVAL never changes what another one receives; a
  new connection starts with HEARTBEAT only.

Signing (``signing_key``): every incoming message must carry a valid signature, unsigned and
forged ones are dropped (``stats["bad"]``); outgoing ones are signed with the clock
(:mod:`uavlds.mavlink_signing`). All clients share one signing state, so the replay window of a
stream (link id, system, component) belongs to the vehicle, not to a TCP connection: a
captured frame replayed on a new connection is as old as it was on the first.
"""

from __future__ import annotations

import logging
import os
import selectors
import socket
from collections.abc import Callable
from dataclasses import dataclass, field

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from uavlds.mavlink_signing import ClockSigning, SignedMAVLink  # noqa: E402

log = logging.getLogger(__name__)

MAX_PENDING_BYTES = 1 << 18
"""Per-client output queue limit (256 KiB, ~10 s of a full telemetry set); beyond it messages drop."""
MIN_INTERVAL_S = 1e-3
"""Shortest stream interval (vehicle s); in practice a stream is sent at most once per control tick."""


@dataclass
class _Client:
    sock: socket.socket
    mav: mavlink.MAVLink
    """Parses this client's bytes and packs what it is sent (its own sequence numbers)."""
    addr: str
    pending: bytearray = field(default_factory=bytearray)
    dropped: int = 0
    intervals: dict[int, float] = field(default_factory=dict)
    """Stream message id -> interval (vehicle s) this client asked for."""
    next_due: dict[int, float] = field(default_factory=dict)


class MavlinkEndpoint:
    """MAVLink 2 over TCP for the autopilot with system id ``sysid`` (component 1) on ``port``.

    ``on_message(msg)`` is called for every accepted message (already signature-checked); an
    exception it raises is logged on one line and counted (``stats["handler_error"]``).
    Call :meth:`poll` to service the sockets and :meth:`flush` once per tick.
    """

    def __init__(
        self,
        sysid: int,
        port: int,
        on_message: Callable[[mavlink.MAVLink_message], None],
        bind: str = "127.0.0.1",
        signing_key: bytes | None = None,
        name: str = "vehicle",
    ) -> None:
        self.sysid = sysid
        self.on_message = on_message
        self.name = name
        self.signing = ClockSigning(signing_key) if signing_key is not None else None
        self.stats = {"rx": 0, "bad": 0, "clients": 0, "handler_error": 0}
        self.clients: list[_Client] = []
        self._serving: _Client | None = None
        self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._server.bind((bind, port))
        except OSError as exc:
            self._server.close()
            raise PortInUseError(f"{name}: cannot listen on {bind}:{port} ({exc.strerror})") from None
        self._server.listen(4)
        self._server.setblocking(False)
        self.port = self._server.getsockname()[1]
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._server, selectors.EVENT_READ, None)

    @property
    def serving(self) -> _Client | None:
        """The client whose message is being handled (None outside a handler)."""
        return self._serving

    # ------------------------------------------------------------------ sending
    def send(self, msg: mavlink.MAVLink_message) -> None:
        """To every client."""
        for c in self.clients:
            self.send_to(c, msg)

    def reply(self, msg: mavlink.MAVLink_message) -> None:
        """To the client whose message is being handled (every client outside a handler)."""
        if self._serving is None:
            self.send(msg)
        elif self._serving in self.clients:
            self.send_to(self._serving, msg)

    def send_to(self, c: _Client, msg: mavlink.MAVLink_message) -> None:
        """Pack (and sign) for ``c`` and queue; :meth:`flush` sends (one syscall a tick)."""
        if len(c.pending) >= MAX_PENDING_BYTES:
            c.dropped += 1  # a client that does not read loses messages, as over a UART
            return
        c.pending += msg.pack(c.mav)
        c.mav.seq = (c.mav.seq + 1) % 256

    def flush(self) -> None:
        """Send what is queued; keep what the kernel did not take; drop a dead client."""
        for c in list(self.clients):
            if not c.pending:
                continue
            try:
                sent = c.sock.send(c.pending)
            except BlockingIOError:
                continue
            except OSError:
                self._drop(c)
                continue
            del c.pending[:sent]

    # ------------------------------------------------------------------ streams
    def set_interval(self, msg_id: int, interval_s: float, time_s: float) -> None:
        """Stream ``msg_id`` every ``interval_s`` of vehicle time from ``time_s`` (negative: stop).

        For the client being served; called outside a handler (in-process use), for every
        client connected now.
        """
        for c in self.clients if self._serving is None else [self._serving]:
            if interval_s < 0:
                c.intervals.pop(msg_id, None)
                c.next_due.pop(msg_id, None)
            else:
                c.intervals[msg_id] = max(interval_s, MIN_INTERVAL_S)
                c.next_due[msg_id] = time_s

    def due(self, time_s: float) -> list[tuple[_Client, int]]:
        """(client, message id) of every stream due at ``time_s``; their next times move on."""
        out = []
        for c in self.clients:
            for mid, due in c.next_due.items():
                if time_s + 1e-9 >= due:
                    interval = c.intervals[mid]
                    c.next_due[mid] = due + interval if due + interval > time_s else time_s + interval
                    out.append((c, mid))
        return out

    # ------------------------------------------------------------------ receiving
    def poll(self) -> None:
        """Accept new clients and handle whatever arrived (non-blocking; one epoll call when idle)."""
        ready = {key.fileobj for key, _ in self._sel.select(0)}
        if not ready:
            return
        if self._server in ready:
            self._accept()
        for c in list(self.clients):
            if c.sock in ready:
                self._receive(c)
        self.flush()  # ACKs and replies go out at once

    def _accept(self) -> None:
        while True:
            try:
                sock, addr = self._server.accept()
            except OSError:  # BlockingIOError: no more waiting
                break
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            mav = SignedMAVLink(None, srcSystem=self.sysid, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
            mav.robust_parsing = True
            if self.signing is not None:
                mav.signing = self.signing  # one replay window per stream for the whole vehicle
            client = _Client(sock, mav, f"{addr[0]}:{addr[1]}")
            self.clients.append(client)
            self._sel.register(sock, selectors.EVENT_READ, client)
            self.stats["clients"] += 1
            log.info("%s: client %s connected on port %d", self.name, client.addr, self.port)

    def _receive(self, c: _Client) -> None:
        try:
            data = c.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop(c)
            return
        if not data:
            self._drop(c)
            return
        try:
            msgs = c.mav.parse_buffer(data) or []
        except Exception as exc:  # pymavlink can raise on pathological input; never stop
            log.debug("%s: parser error %s", self.name, exc)
            self.stats["bad"] += 1
            c.mav.buf, c.mav.buf_index = bytearray(), 0
            return
        for msg in msgs:
            if msg.get_type() == "BAD_DATA" or msg.get_type().startswith("UNKNOWN"):
                self.stats["bad"] += 1
                continue
            self.stats["rx"] += 1
            self._serving = c
            try:
                self.on_message(msg)
            except Exception as exc:  # a handler bug must not ground the fleet
                self.stats["handler_error"] += 1
                log.warning(
                    "%s: error handling %s: %s: %s", self.name, msg.get_type(), type(exc).__name__, exc
                )
            finally:
                self._serving = None

    def _drop(self, c: _Client) -> None:
        if c in self.clients:
            self.clients.remove(c)
            self._sel.unregister(c.sock)
        c.sock.close()
        log.info("%s: client %s gone", self.name, c.addr)

    def close(self) -> None:
        for c in list(self.clients):
            self._drop(c)
        self._sel.close()
        self._server.close()


class PortInUseError(OSError):
    """A vehicle's TCP port is taken."""

    user_error = True
