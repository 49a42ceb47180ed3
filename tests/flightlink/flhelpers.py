"""Helpers shared by the flightlink tests (a module of its own: conftest is not importable by name)."""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from sim_bridge.eval import free_port, free_port_block

CTX = mp.get_context("spawn")


def wait_for(cond: Callable[[], object], timeout_s: float = 10.0, step_s: float = 0.02) -> bool:
    """Poll ``cond`` until it is truthy or the timeout passes; returns its last truthiness."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(step_s)
    return bool(cond())


# ---------------------------------------------------------------------------------------------
# Real processes: sim-bridge vehicles, flightlink runs, a stand-in world server
# ---------------------------------------------------------------------------------------------

BIN = Path(sys.executable).parent


class Vehicles:
    """``sim-bridge vehicles`` as a subprocess; ``port(i)`` is vehicle i's MAVLink TCP port."""

    def __init__(
        self, n: int, speedup: float, signing_key: Path | None = None, extra: list[str] | None = None
    ):
        self.n, self.base = n, free_port_block(n)
        cmd = [str(BIN / "sim-bridge"), "vehicles", "--n", str(n), "--speedup", str(speedup)]
        cmd += ["--base-port", str(self.base), "--ekf-ready-s", "2"] + (extra or [])
        if signing_key is not None:
            cmd += ["--signing-key", str(signing_key)]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        lines = []
        for line in self.proc.stdout:
            lines.append(line)
            if line.strip().startswith(f"vehicle {n - 1}:"):
                break
        else:
            raise RuntimeError("sim-bridge vehicles did not start:\n" + "".join(lines))
        threading.Thread(target=self.proc.stdout.read, daemon=True).start()  # keep the pipe drained

    def port(self, i: int) -> int:
        return self.base + 10 * i

    def url(self, i: int) -> str:
        return f"tcp:127.0.0.1:{self.port(i)}"

    def close(self) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGCONT)
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


class Flightlink:
    """One ``flightlink run`` process; its stderr is kept for the assertions."""

    def __init__(self, bundle: Path, url: str, vehicle: int, fleet: str, log_dir: Path, args: list[str] = ()):
        cmd = [
            str(BIN / "flightlink"),
            "run",
            "--bundle",
            str(bundle),
            "--connect",
            url,
            "--vehicle",
            str(vehicle),
        ]
        cmd += ["--fleet", fleet, "--log-dir", str(log_dir / f"v{vehicle}"), *args]
        self.log_dir = log_dir / f"v{vehicle}"
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def wait(self, timeout: float = 60) -> tuple[int, str, str]:
        out, err = self.proc.communicate(timeout=timeout)
        return self.proc.returncode, out, err

    def signal(self, sig: int) -> None:
        self.proc.send_signal(sig)

    def records(self) -> list[dict]:
        """Every record of this run's decision log so far (header first)."""
        (run,) = self.log_dir.iterdir()
        lines = (run / "decisions.jsonl").read_text().splitlines()
        out = []
        for line in lines:
            with contextlib.suppress(json.JSONDecodeError):  # a line being written
                out.append(json.loads(line))
        return out

    def decisions(self, phase: str | None = None) -> list[dict]:
        recs = []
        try:
            recs = self.records()
        except (FileNotFoundError, ValueError):
            return []
        return [r for r in recs if r.get("kind") == "decision" and (phase is None or r["phase"] == phase)]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


class StandInWorld:
    """A stand-in for the world server: publishes a WorldSnapshot over Zenoh at ~20 Hz (wall).

    The test sets ``phase``, ``spawn``, ``hubs``, ``buildings`` as it goes; vehicle states are
    heard on the same session (``states``: latest per id).
    """

    def __init__(self, fleet: str, n_vehicles: int, key: bytes | None = None) -> None:
        from flightlink.config import ZenohConfig
        from flightlink.peers import open_session
        from uavlds import wire

        self.wire, self.fleet, self.key = wire, fleet, key
        """``key``: the fleet key: snapshots go out signed, states are heard only signed."""
        self.ports = [free_port() for _ in range(n_vehicles + 1)]
        self.endpoint = f"tcp/127.0.0.1:{self.ports[-1]}"
        self.session = open_session(ZenohConfig(listen=(self.endpoint,)))
        self.phase = "staging"
        self.spawn: dict[int, tuple[float, float, float]] = {}
        self.hubs = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        self.buildings: tuple = ()
        self.states: dict[int, object] = {}
        self.history: list = []
        """Every state heard, in order of arrival."""
        self._sub = self.session.declare_subscriber(wire.vehicle_state_wildcard(fleet), self._on_state)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def zenoh_args(self, vehicle: int) -> list[str]:
        """flightlink options for vehicle i: listen on its own port, connect to the others and to us."""
        args = ["--zenoh-listen", f"tcp/127.0.0.1:{self.ports[vehicle]}"]
        for j, p in enumerate(self.ports):
            if j != vehicle:
                args += ["--zenoh-connect", f"tcp/127.0.0.1:{p}"]
        return args

    def _on_state(self, sample) -> None:
        try:
            body = self.wire.unseal(sample.payload.to_bytes(), self.key, str(sample.key_expr))
            s = self.wire.VehicleState.decode(body)
            self.states[s.vehicle_id] = s
            self.history.append(s)
        except Exception:
            pass

    def snapshot(self):
        return self.wire.WorldSnapshot(
            time_s=0.0, episode=0, step=0, hubs=self.hubs, big_box=None, small_box=None,
            buildings=self.buildings, phase=self.phase, spawn=dict(self.spawn),
        )  # fmt: skip

    def put(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload)

    def _run(self) -> None:
        while not self._stop.is_set():
            key_expr, body = self.wire.world_state_key(self.fleet), self.snapshot().encode()
            self.session.put(key_expr, body if self.key is None else self.wire.seal(body, self.key, key_expr))
            self._stop.wait(0.05)

    def close(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(2)
        self._sub.undeclare()
        self.session.close()


class Observer:
    """A second MAVLink client on a vehicle's port: ground truth for the tests (NED, m).

    It asks for its own LOCAL_POSITION_NED (a vehicle's streams belong to the client that
    asked for them) and is ready once the first one arrived."""

    def __init__(self, port: int, signing_key: Path | None = None) -> None:
        from flightlink import mavlink_session as ms
        from flightlink.config import LinkConfig

        self.ms = ms
        self.link = ms.connect(
            LinkConfig(
                connect=f"tcp:127.0.0.1:{port}",
                component_id=190,
                signing_key=signing_key and str(signing_key),
            ),
        )
        ms.wait_heartbeat(self.link, 10)
        ms.command(
            self.link,
            ms.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            (ms.mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 5e4),
        )
        deadline = time.monotonic() + 10
        while self.link.telemetry.local_position is None:
            assert time.monotonic() < deadline, "observer: no LOCAL_POSITION_NED"
            self.link.pump(0.05)

    def pump(self, seconds: float) -> None:
        self.ms.drain(self.link, seconds)

    @property
    def ned(self) -> tuple[float, float, float]:
        lp = self.link.telemetry.local_position
        return (lp.x, lp.y, lp.z)

    @property
    def vel(self) -> tuple[float, float, float]:
        lp = self.link.telemetry.local_position
        return (lp.vx, lp.vy, lp.vz)

    def close(self) -> None:
        self.link.close()


# ---------------------------------------------------------------------------------------------
# In-process flights against the scripted autopilot (its own spawned process)
# ---------------------------------------------------------------------------------------------


def start_pilot(script, events=None) -> tuple[int, mp.Process]:
    """The scripted autopilot (``flightlink.scripted.serve``) in a spawned process; its port."""
    from flightlink.scripted import serve

    port = free_port()
    proc = CTX.Process(target=serve, args=(port, script, events), daemon=True)
    proc.start()
    return port, proc


def fly_here(tmp_path: Path, bundle: Path, port: int, world: StandInWorld, n: int, stop=None, **cfg) -> dict:
    """``flightlink.loop.fly`` in this process for ``n`` decisions (``cfg``: config overrides)."""
    from flightlink import loop
    from flightlink.config import load_fleet_config

    overrides = {
        "fleet": world.fleet,
        "log_dir": str(tmp_path / "logs"),
        "link": {"connect": f"tcp:127.0.0.1:{port}"},
        "zenoh": {"connect": [world.endpoint]},
        **cfg,
    }
    return loop.fly(load_fleet_config(None, 0, overrides), bundle, stop or threading.Event(), max_decisions=n)


def records(tmp_path: Path) -> list[dict]:
    """Every record of the one decision log under ``tmp_path / "logs"``."""
    (run,) = (tmp_path / "logs").iterdir()
    return [json.loads(line) for line in (run / "decisions.jsonl").read_text().splitlines()]


def closest_approach(vehicle, building, want, cfg, decisions: int = 16) -> float:
    """Fly ``vehicle`` (a response model: ``pos``, ``vel``, ``step(cmd)`` at 100 Hz) through the
    safety layer, the policy asking for ``want`` every 0.5 s period from its present velocity:
    its closest approach to ``building`` (6,), u (a UAV's contact: below 0.2 u)."""
    import numpy as np

    from flightlink.safety import Fence, check_move, clearance

    fence = Fence.from_world(half_extent_u=6.5, ceiling_u=10.0, margin_u=0.5)
    cmd, closest = np.array(vehicle.vel, float), np.inf
    for _ in range(decisions):
        out = check_move(
            vehicle.pos, np.array(want, float), cmd, 0.5, 0.5, fence, building[None], np.zeros((0, 3)), cfg,
            own_vel=vehicle.vel.copy(),
        )  # fmt: skip
        cmd = out.vel.astype(float)
        for _ in range(50):
            vehicle.step(cmd)
            closest = min(closest, float(clearance(vehicle.pos[None], building[None])[0, 0]))
    return closest
