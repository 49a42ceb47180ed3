"""The ground where the downward rangefinder sees it: how much higher the geofence's floor must sit.

The geofence keeps a vehicle ``fence_margin_u`` above the ground *as the autopilot's estimate
places it*, and an estimate's height can be wrong by metres. On PX4's SIH quadrotor, in lock-step
at 2x, the EKF2 height of one vehicle stayed level at 1.7–1.9 m while its downward rangefinder
fell from 2.6 m to 0.56 m, and later read 0 (on the ground) while the estimate said 3.7 m
(``reports/fidelity``, ``px4-paper-maac-quiet``, episode 6). The vehicle, flying by the estimate,
touched SIH's ground at a 26° roll and stayed there: SIH freezes a grounded vehicle's attitude.
A downward rangefinder measures the clearance that matters, so where a vehicle has one,
:class:`RangefinderFloor` compares its latest reading with the clearance the map predicts under
the estimated position (the roof of a building below, else the ground) and raises the fence's
floor by the difference.

Only the floor moves, and only up: an estimate that is too *low* keeps the vehicle higher than it
believes, which is safe, and the observation keeps the estimated position (the world's rules
judge the same estimate). One reading decides, not an average: the difference can open within
seconds, and a wrong reading (a box or a bird under the sensor) costs a short climb. Readings
older than ``max_age_ms``, beyond the sensor's range, or taken tilted more than
:data:`MAX_TILT_RAD` are not used; the lift is capped at ``max_u``.
"""

from __future__ import annotations

import collections
import math
from typing import Any

import numpy as np

from flightlink.frames import SENSOR_DOWN

MAX_TILT_RAD = 0.35
"""Readings taken at a larger roll or pitch are not used: the beam no longer points at the ground
below the vehicle (20°; flying the policy's moves tilts a quadrotor under 20°)."""
NO_READING_CM = 65535
"""DISTANCE_SENSOR.current_distance for "unknown" (MAVLink: UINT16_MAX)."""


def surface_u(x: float, y: float, buildings: np.ndarray) -> float:
    """Height of what lies under (x, y): the highest roof of a building box
    ``(xmin, ymin, zmin, xmax, ymax, zmax)`` (M, 6) containing the point, else the ground, 0."""
    if len(buildings) == 0:
        return 0.0
    b = np.asarray(buildings, np.float64)
    over = (b[:, 0] <= x) & (x <= b[:, 3]) & (b[:, 1] <= y) & (y <= b[:, 4])
    return float(b[over, 5].max()) if over.any() else 0.0


class RangefinderFloor:
    """How much closer the surface below is than the position estimate says, u (0 to ``max_u``).

    :meth:`update` at every decision returns the floor's lift from the latest usable reading (0
    without one). ``counters`` tallies the new readings used and why others were not (``stale``,
    ``range``, ``tilt``, ``nonfinite``) and the decisions with a lift (``lifted``).
    """

    def __init__(self, unit_m: float, max_u: float) -> None:
        self.unit_m, self.max_u = unit_m, max_u
        self._last_ms: int | None = None
        self.value = 0.0
        self.counters: collections.Counter[str] = collections.Counter()

    def update(
        self,
        pos_u: np.ndarray,
        sensors: dict[int, Any],
        attitude: Any,
        buildings: np.ndarray,
        now_ms: int,
        max_age_ms: int,
    ) -> float:
        """The lift for this decision, from the downward DISTANCE_SENSOR reading in ``sensors``."""
        msg = sensors.get(SENSOR_DOWN)
        if self.max_u <= 0 or msg is None:
            self.value = 0.0
            return self.value
        new = msg.time_boot_ms != self._last_ms
        self._last_ms = msg.time_boot_ms
        self.value = 0.0
        why = self._unusable(msg, attitude, now_ms, max_age_ms)
        if why is None:
            x, y, z = (float(v) for v in pos_u)
            tilt = math.cos(attitude.roll) * math.cos(attitude.pitch) if attitude is not None else 1.0
            measured = msg.current_distance / 100.0 * tilt / self.unit_m
            lift = z - surface_u(x, y, buildings) - measured
            if math.isfinite(lift):
                self.value = min(max(lift, 0.0), self.max_u)
            else:
                why = "nonfinite"
        if new:
            self.counters[why or "used"] += 1
        if self.value > 0:
            self.counters["lifted"] += 1
        return self.value

    @staticmethod
    def _unusable(msg: Any, attitude: Any, now_ms: int, max_age_ms: int) -> str | None:
        """Why the reading says nothing about the clearance now, or None if it does."""
        if abs(now_ms - msg.time_boot_ms) > max_age_ms:
            return "stale"
        if (
            msg.current_distance == NO_READING_CM
            or not msg.min_distance <= msg.current_distance < msg.max_distance
        ):
            return "range"
        if attitude is not None and not (
            abs(attitude.roll) < MAX_TILT_RAD and abs(attitude.pitch) < MAX_TILT_RAD
        ):
            return "tilt"  # (also for a NaN attitude)
        return None
