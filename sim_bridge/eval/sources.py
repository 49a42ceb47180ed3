"""Where the vehicles are: the bridge's JSBSim fleet or real SITL instances, with their clock and truth."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sim_bridge.eval.children import EvalError, free_port_block
from sim_bridge.eval.harness import STARTUP_TIMEOUT_WALL_S
from sim_bridge.sitl import serve_in_step

if TYPE_CHECKING:
    from sim_bridge.eval.harness import HarnessRun

PX4_STAGING_TOL_M = 1.2
"""Distance (m) from its spawn point at which a PX4 vehicle counts as there: PX4's SIH quadrotor
wanders in a position hold (horizontal p95 0.55-0.8 m from the setpoint, measured) and its EKF
origin, which GLOBAL_POSITION_INT is relative to, sits up to 0.5 m from the SIH home."""
PX4_EVAL_PARAMS = {"COM_DISARM_LAND": -1.0, "SDLOG_MODE": -1}
"""PX4 parameters for evaluation only: a policy that touches the ground near a pad (the world
server counts a ground collision) flies on, as in the kinematic world, instead of being disarmed
2 s later by PX4's land detector (measured with the shipped bundle) and lost to the episode; and
no PX4 flight log (SITL's logging profile wrote 800 MB per instance in a 30-minute run: 4 GB in
``--out`` for five vehicles)."""


class Source:
    """Where the vehicles are: MAVLink URLs for flightlink, the clock and the true state."""

    urls: list[str]
    origins_enu_u: list[tuple[float, float, float]]
    """World position (u) of each vehicle's local NED origin (flightlink ``--origin``)."""
    world_origin_geo: tuple[float, float, float] | None = None
    """(lat deg, lon deg, alt m AMSL) of the world origin (flightlink ``--world-origin``) where a
    vehicle's EKF origin is set by its own GPS at boot (SITL); None: ``origins_enu_u`` are exact."""
    autopilot: str = "ardupilot"
    paced: bool = True
    """Whether the harness paces the clock (SITL keeps its own, set by its ``--speedup``)."""

    @property
    def time_s(self) -> float:
        raise NotImplementedError

    def step(self) -> None:
        raise NotImplementedError

    def state(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        raise NotImplementedError

    def check(self) -> str | None:
        return None

    def __enter__(self) -> Source:
        return self

    def __exit__(self, *exc: object) -> None:
        pass


class JsbsimSource(Source):
    """The bridge's JSBSim vehicles in this process, stepped in lock-step (50 Hz control ticks)."""

    def __init__(self, run: HarnessRun, server: Any) -> None:
        from sim_bridge.vehicles import Fleet, FleetConfig

        base = free_port_block(run.n)
        config = FleetConfig(n=run.n, speedup=0.0, base_port=base)  # paced by the harness
        self.fleet = Fleet(config, run.world, server.world.buildings[0])
        run.fleet = self.fleet
        self.urls = [f"tcp:127.0.0.1:{p}" for p in self.fleet.ports]
        self.origins_enu_u = [(0.0, 0.0, 0.0)] * run.n  # the bridge's vehicles share the world origin

    @property
    def time_s(self) -> float:
        return self.fleet.time_s

    def step(self) -> None:
        self.fleet.step()

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.fleet.positions_enu_u(), self.fleet.velocities_enu_u()

    def __exit__(self, *exc: object) -> None:
        self.fleet.close()


class SitlSource(Source):
    """Real SITL instances (ArduPilot, ArduPilot over the JSON backend with our airframe, PX4).

    Each ArduPilot vehicle starts (home, EKF origin) on its own free ground cell, as the
    bridge's vehicles do, and its flightlink gets that cell as ``--origin``. Positions come from
    each instance's telemetry on a second MAVLink link (ArduPilot: SERIAL1, TCP 5762 + 10 i,
    which ArduPilot opens once flightlink is on SERIAL0; PX4: its GCS link, UDP 18570 + i, which
    answers the address that last sent to it: we send a GCS HEARTBEAT each wall second); the
    clock is the slowest instance's. The JSON backends are served between the truth polls. PX4
    instances take the lowest free instance numbers and run at ``--speedup`` in lock-step.
    """

    paced = False
    MAX_SPEEDUP = 100.0
    """``--speedup max`` for SITL, which always paces itself: this factor (ArduPilot then runs
    as fast as the CPU, and lock-step JSON physics as fast as the backends answer)."""

    def __init__(self, run: HarnessRun, server: Any) -> None:
        import tempfile

        from sim_bridge.sitl import (
            PX4_GCS_BASE_PORT,
            JsonBackend,
            Launcher,
            SitlError,
            ardupilot_instances,
            find_binary,
            first_free_ardupilot_index,
            free_px4_indices,
            px4_instances,
        )
        from sim_bridge.vehicles import enu_u_to_ned_m, ground_positions
        from sim_bridge.world_server import TelemetryPositions
        from uavlds.geodesy import GeoOrigin

        autopilot = "px4" if run.args.airframe == "px4" else "ardupilot"
        binary = find_binary(autopilot, run.args.binary)  # checked by run_eval already
        origin = GeoOrigin()
        workroot = Path(tempfile.mkdtemp(prefix="uavlds-eval-sitl-", dir=run.out))
        speedup = run.args.speedup or self.MAX_SPEEDUP
        self.backends: list[Any] = []
        try:
            if autopilot == "ardupilot":
                json_backend = run.args.airframe == "ardupilot-json"
                first = run.args.sitl_instance
                if first is None:
                    first = first_free_ardupilot_index(run.n, json_backend)
                starts = ground_positions(run.n, server.world.buildings[0], run.world)
                instances = ardupilot_instances(
                    binary,
                    run.n,
                    workroot,
                    origin,
                    "127.0.0.1" if json_backend else None,
                    first,
                    [enu_u_to_ned_m(s, run.world.unit_m) for s in starts],
                    tuning=run.args.tuning,
                )
                for inst in instances:
                    inst.argv += ["--speedup", f"{speedup:g}"]
                    if json_backend:  # the airframe starts at the instance's home
                        self.backends.append(JsonBackend(inst.home, (0.0, 0.0, 0.0), inst.json_port))
                self.origins_enu_u = [tuple(float(c) for c in s) for s in starts]
                truth = [f"tcp:127.0.0.1:{5762 + 10 * inst.index}" for inst in instances]
            else:
                speed = run.args.speedup if run.args.speedup > 0 else 1.0  # lock-step SIH has no 'max'
                indices = free_px4_indices(run.n)
                instances = px4_instances(
                    binary,
                    run.n,
                    workroot,
                    origin,
                    speed,
                    indices,
                    PX4_EVAL_PARAMS,
                    run.args.tuning,
                )
                self.origins_enu_u = [(0.0, 0.0, 0.0)] * run.n
                truth = [f"udpout:127.0.0.1:{PX4_GCS_BASE_PORT + inst.index}" for inst in instances]
                tol_u = PX4_STAGING_TOL_M / run.world.unit_m
                server.staging_tol_u = max(server.staging_tol_u, tol_u)
            self.autopilot = autopilot
            self.world_origin_geo = (origin.lat_deg, origin.lon_deg, origin.alt_m)
            self.urls = [inst.mavlink for inst in instances]
            self.launcher = Launcher(instances)
            self.launcher.start()
        except (SitlError, OSError) as exc:  # OSError: a JSON backend's UDP port is taken
            for b in self.backends:
                b.close()
            raise EvalError(str(exc) if isinstance(exc, SitlError) else f"JSON backend: {exc}") from None
        self.truth = TelemetryPositions(
            truth, run.world.unit_m, origin, connect_timeout_wall_s=STARTUP_TIMEOUT_WALL_S
        )
        self._last = -1.0
        self._next_hello = 0.0 if autopilot == "px4" else math.inf
        if autopilot == "px4":
            self._wait_px4_streaming(run)

    def _wait_px4_streaming(self, run: HarnessRun) -> None:
        """Step until every PX4 instance speaks on its GCS link, which PX4 starts at the end of
        its startup script: before, it answers no command (tens of seconds on a loaded machine),
        and flightlink's first command (SET_MESSAGE_INTERVAL) would time out."""
        deadline = time.monotonic() + STARTUP_TIMEOUT_WALL_S
        while not self.truth.heard:
            problem = self.check() or ("interrupted (SIGINT/SIGTERM)" if run.stop_requested else None)
            if problem is None and time.monotonic() > deadline:
                problem = (
                    f"PX4 did not answer on its GCS link within {STARTUP_TIMEOUT_WALL_S:.0f} wall seconds"
                )
            if problem:
                self.__exit__()
                raise EvalError(problem)
            self.step()

    @property
    def time_s(self) -> float:
        return self.truth.time_s

    def step(self) -> None:
        """Serve the JSON backends for a few milliseconds (lock-step: SITL waits for each
        answer), say hello on PX4's GCS links, then read the truth links."""
        if self.backends:
            serve_in_step(self.backends, 0.005)
        else:
            time.sleep(0.002)
        if time.monotonic() >= self._next_hello:  # PX4's GCS link streams to whoever wrote last
            self._next_hello = time.monotonic() + 1.0
            for c in self.truth.conns:
                if c is not None:  # a link not yet open has nobody to greet
                    c.mav.heartbeat_send(6, 8, 0, 0, 0)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
        self.truth.poll()

    def state(self) -> tuple[np.ndarray | None, np.ndarray | None]:
        if not self.truth.ready or self.truth.time_s <= self._last:
            return None, None
        self._last = self.truth.time_s
        return self.truth.pos.copy(), self.truth.vel.copy()

    def check(self) -> str | None:
        return self.launcher.problem() or self.truth.problem()

    def __exit__(self, *exc: object) -> None:
        self.truth.close()
        self.launcher.stop()
        for b in self.backends:
            b.close()
