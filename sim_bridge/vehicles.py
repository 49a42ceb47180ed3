"""N simulated vehicles in one process, stepped in lock-step (``sim-bridge vehicles``).

Every control tick (50 Hz of vehicle time) each airframe runs its physics steps (250 Hz), then
each vehicle services its MAVLink port, runs its modes and controller and sends due telemetry.
All vehicles share one clock, so they stay in lock-step whatever the load; ``speedup`` paces
that clock against the wall (1 = real time, 20 = twenty times faster, 0 = as fast as the CPU
goes). Every MAVLink timestamp is vehicle time, so a client scheduled on telemetry time sees
the same flight at any speed-up.

Frames: the world is ENU in units u (``WorldConfig.unit_m`` metres each); the vehicles' local
NED origin is the world origin: north = y * unit_m, east = x * unit_m, down = -z * unit_m.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from sim_bridge.airframe import Airframe
from sim_bridge.mavlink_vehicle import SYSID_BASE_PORT, MavlinkVehicle, SensorNoise
from uavlds.config import WorldConfig
from uavlds.geodesy import GeoOrigin
from uavlds.geometry import cast_rays

log = logging.getLogger(__name__)


def enu_u_to_ned_m(pos_enu_u: Sequence[float], unit_m: float) -> tuple[float, float, float]:
    """World ENU (u) -> local NED (m): north = y, east = x, down = -z."""
    x, y, z = pos_enu_u
    return (y * unit_m, x * unit_m, -z * unit_m)


def ned_m_to_enu_u(pos_ned_m: Sequence[float], unit_m: float) -> tuple[float, float, float]:
    """Local NED (m) -> world ENU (u)."""
    n, e, d = pos_ned_m
    return (e / unit_m, n / unit_m, -d / unit_m)


def ground_positions(n: int, buildings: np.ndarray, cfg: WorldConfig) -> np.ndarray:
    """(n, 3) ENU start positions on the ground: free cell centres nearest the origin.

    A cell is free when no building covers its centre; cells are 1 u apart, four times the
    collision radius between UAVs, so the vehicles start clear of each other.
    """
    half = cfg.map_size // 2
    cells = [(x, y) for x in range(-half, half + 1) for y in range(-half, half + 1)]
    cells.sort(key=lambda c: (c[0] ** 2 + c[1] ** 2, c[1], c[0]))
    out = []
    for x, y in cells:
        covered = any(b[0] <= x <= b[3] and b[1] <= y <= b[4] for b in buildings)
        if not covered:
            out.append((float(x), float(y), 0.0))
        if len(out) == n:
            return np.array(out)
    raise ValueError(f"only {len(out)} free cells for {n} vehicles")


@dataclass
class Wind:
    """Steady wind plus Ornstein-Uhlenbeck gusts (per vehicle, seeded). Air velocity, NED m/s."""

    steady_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_mps: float = 0.0
    gust_tau_s: float = 2.0
    seed: int = 0
    _state: np.ndarray | None = field(default=None, repr=False)
    _rng: np.random.Generator | None = field(default=None, repr=False)

    def sample(self, n: int, dt_s: float) -> np.ndarray:
        """(n, 3) wind for each vehicle after ``dt_s`` more seconds."""
        if self._state is None:
            self._state = np.zeros((n, 3))
            self._rng = np.random.default_rng(self.seed)
        if self.gust_std_mps > 0:
            a = math.exp(-dt_s / self.gust_tau_s)
            noise = self._rng.standard_normal((n, 3)) * self.gust_std_mps * math.sqrt(1 - a * a)
            self._state = a * self._state + noise
            self._state[:, 2] *= 0.3  # vertical gusts are weaker
        return np.asarray(self.steady_ned_mps) + self._state


@dataclass
class FleetConfig:
    """Everything about a fleet that is not the world itself."""

    n: int = 5
    speedup: float = 1.0
    """Vehicle seconds per wall second; 0 runs as fast as possible."""
    base_port: int = SYSID_BASE_PORT
    """Vehicle i listens on TCP base_port + 10 i (ArduPilot SITL's convention)."""
    bind: str = "127.0.0.1"
    physics_hz: float = 250.0
    control_hz: float = 50.0
    ekf_ready_s: float = 5.0
    """Vehicle seconds before the simulated EKF reports a position (arming refused before)."""
    signing_key: bytes | None = None
    wind: Wind = field(default_factory=Wind)
    origin: GeoOrigin = field(default_factory=GeoOrigin)
    noise: SensorNoise = field(default_factory=SensorNoise)
    """Noise on reported position / velocity (telemetry only)."""
    params: dict[str, float] = field(default_factory=dict)
    """Parameter overrides for every vehicle (SYSID_THISMAV stays i + 1 unless given)."""


class Fleet:
    """N MAVLink vehicles on JSBSim airframes, one clock.

    ``buildings`` (M, 6) ENU boxes in u feed the DISTANCE_SENSOR rays; ``start_enu_u`` (N, 3)
    where each vehicle stands (default: :func:`ground_positions`).
    """

    def __init__(
        self,
        config: FleetConfig | None = None,
        world: WorldConfig | None = None,
        buildings: np.ndarray | None = None,
        start_enu_u: np.ndarray | None = None,
    ) -> None:
        self.config = config or FleetConfig()
        self.world = world or WorldConfig(n_uavs=max(2, self.config.n))
        c = self.config
        self.unit_m = self.world.unit_m
        self.buildings = (
            np.zeros((0, 6)) if buildings is None else np.asarray(buildings, float).reshape(-1, 6)
        )
        if start_enu_u is None:
            start_enu_u = ground_positions(c.n, self.buildings, self.world)
        self.substeps = max(1, round(c.physics_hz / c.control_hz))
        self.dt_s = self.substeps / c.physics_hz
        self.time_s = 0.0
        self.vehicles: list[MavlinkVehicle] = []
        epoch = time.time()
        try:
            for i in range(c.n):
                af = Airframe(c.origin, enu_u_to_ned_m(start_enu_u[i], self.unit_m), 0.0, c.physics_hz)
                params = dict(c.params)
                params.setdefault("SYSID_THISMAV", float(i + 1))
                self.vehicles.append(
                    MavlinkVehicle(
                        i,
                        af,
                        c.base_port + 10 * i if c.base_port else 0,
                        bind=c.bind,
                        signing_key=c.signing_key,
                        ekf_ready_s=c.ekf_ready_s,
                        ray_source=self._ray_source,
                        ray_max_m=self.world.ray_length_u * self.unit_m,
                        params=params,
                        wall_clock_epoch_s=epoch,
                        noise=c.noise,
                    )
                )
        except BaseException:
            self.close()
            raise
        self._wall0: float | None = None
        self._sim0 = 0.0
        self._rays_ready = threading.Event()
        threading.Thread(target=self._warm_rays, name="ray-caster-warmup", daemon=True).start()

    @property
    def ports(self) -> list[int]:
        return [v.port for v in self.vehicles]

    def set_buildings(self, buildings: np.ndarray) -> None:
        """New building boxes (M, 6) in u (e.g. a new episode's, from the world server)."""
        self.buildings = np.asarray(buildings, float).reshape(-1, 6)

    def _warm_rays(self) -> None:
        """Compile the ray caster off the fleet's thread: numba's first compile takes seconds (25 s
        on a loaded host), and a GCS asking for every stream at start would see the link stall."""
        cast_rays(np.zeros((1, 3)), np.zeros((0, 6)), 1.0)
        self._rays_ready.set()

    def _ray_source(self, pos_ned_m: tuple[float, float, float]) -> list[float] | None:
        """Distances (m) along the 9 observation rays from ``pos_ned_m`` to the buildings, or
        None (no DISTANCE_SENSOR sent) while the ray caster is still being compiled."""
        if not self._rays_ready.is_set():
            return None
        pos = np.array(ned_m_to_enu_u(pos_ned_m, self.unit_m))
        frac = cast_rays(pos[None, :], self.buildings, self.world.ray_length_u)[0]
        return (frac * self.world.ray_length_u * self.unit_m).tolist()

    def positions_enu_u(self) -> np.ndarray:
        """(N, 3) true positions in the world frame."""
        return np.array([ned_m_to_enu_u(v.airframe.state.pos_ned_m, self.unit_m) for v in self.vehicles])

    def velocities_enu_u(self) -> np.ndarray:
        """(N, 3) true velocities in the world frame (u/s)."""
        return np.array([ned_m_to_enu_u(v.airframe.state.vel_ned_mps, self.unit_m) for v in self.vehicles])

    def step(self) -> None:
        """One control tick of every vehicle: physics, then MAVLink, modes and controller."""
        wind = self.config.wind
        if wind.gust_std_mps > 0 or any(wind.steady_ned_mps):
            for v, w in zip(self.vehicles, wind.sample(len(self.vehicles), self.dt_s)):
                v.airframe.set_wind(tuple(w))
        for v in self.vehicles:
            step = v.airframe.step
            for _ in range(self.substeps):
                step()
        self.time_s += self.dt_s
        for v in self.vehicles:
            v.poll()
            v.tick(self.time_s, self.dt_s)

    def pace(self) -> None:
        """Sleep so that vehicle time runs at ``speedup`` times the wall clock."""
        speedup = self.config.speedup
        now = time.monotonic()
        if self._wall0 is None:
            self._wall0, self._sim0 = now, self.time_s
        if speedup <= 0:
            return
        ahead = (self.time_s - self._sim0) / speedup - (now - self._wall0)
        if ahead > 0:
            time.sleep(ahead)
        elif ahead < -1.0:  # fell behind by more than a second: do not try to catch up in a burst
            self._wall0, self._sim0 = now, self.time_s

    def run(
        self,
        duration_s: float | None = None,
        should_stop: Callable[[], bool] | None = None,
        on_tick: Callable[[Fleet], None] | None = None,
    ) -> None:
        """Step and pace until ``duration_s`` of vehicle time has passed or ``should_stop()``."""
        end = None if duration_s is None else self.time_s + duration_s
        while end is None or self.time_s < end - 1e-9:
            if should_stop is not None and should_stop():
                break
            self.step()
            if on_tick is not None:
                on_tick(self)
            self.pace()

    def close(self) -> None:
        for v in self.vehicles:
            v.close()

    def __enter__(self) -> Fleet:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
