"""World ENU units <-> autopilot LOCAL_NED metres, and sensor orientations -> world rays.

The world (training, the world server) is ENU in world units: x east, y north, z up.
The autopilot's LOCAL_NED frame is metres north, east, down from its EKF origin. The vehicle's
origin sits at ``origin_enu_u`` in the world, and 1 u is ``unit_m`` metres:

    north_m = (y_u - oy) * unit_m,  east_m = (x_u - ox) * unit_m,  down_m = -(z_u - oz) * unit_m

Values that cross this boundary travel as the small frame-tagged dataclasses below, so a
NED vector cannot be mistaken for an ENU one.

With a geodetic anchor for the world origin, :func:`ekf_origin_enu_u` places the autopilot's
EKF origin (GPS_GLOBAL_ORIGIN) in the world: that is ``origin_enu_u``, wherever GPS put it at boot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from uavlds.geodesy import GeoOrigin
from uavlds.layout import N_RAYS, RAY_DIRECTIONS


@dataclass(frozen=True, slots=True)
class EnuU:
    """A world-frame vector: ENU axes, world units (a position) or u/s (a velocity)."""

    x_u: float
    y_u: float
    z_u: float

    def array(self) -> np.ndarray:
        """(3,) float32 in ENU order."""
        return np.array((self.x_u, self.y_u, self.z_u), dtype=np.float32)

    @classmethod
    def of(cls, v: np.ndarray | tuple[float, float, float]) -> EnuU:
        return cls(float(v[0]), float(v[1]), float(v[2]))


@dataclass(frozen=True, slots=True)
class NedM:
    """An autopilot-frame vector: LOCAL_NED axes, metres (a position) or m/s (a velocity)."""

    north_m: float
    east_m: float
    down_m: float


@dataclass(frozen=True)
class Frames:
    """The mapping between one vehicle's LOCAL_NED frame and the world."""

    unit_m: float
    """Metres per world unit."""
    origin_enu_u: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """World position of the vehicle's LOCAL_NED origin."""

    def pos_to_ned(self, p: EnuU) -> NedM:
        ox, oy, oz = self.origin_enu_u
        return NedM((p.y_u - oy) * self.unit_m, (p.x_u - ox) * self.unit_m, -(p.z_u - oz) * self.unit_m)

    def pos_to_enu(self, p: NedM) -> EnuU:
        ox, oy, oz = self.origin_enu_u
        return EnuU(ox + p.east_m / self.unit_m, oy + p.north_m / self.unit_m, oz - p.down_m / self.unit_m)

    def vel_to_ned(self, v: EnuU) -> NedM:
        return NedM(v.y_u * self.unit_m, v.x_u * self.unit_m, -v.z_u * self.unit_m)

    def vel_to_enu(self, v: NedM) -> EnuU:
        return EnuU(v.east_m / self.unit_m, v.north_m / self.unit_m, -v.down_m / self.unit_m)


def geodetic_to_ned(anchor: tuple[float, float, float], lat_deg: float, lon_deg: float, alt_m: float) -> NedM:
    """Flat-earth NED metres of (lat deg, lon deg, alt m AMSL) from ``anchor`` (lat, lon, alt alike)."""
    return NedM(*GeoOrigin(*anchor).to_ned(lat_deg, lon_deg, alt_m))


def gps_origin_geo(gps_origin: Any) -> tuple[float, float, float]:
    """(lat deg, lon deg, alt m AMSL) of a GPS_GLOBAL_ORIGIN message (1e-7 degrees, mm)."""
    return gps_origin.latitude * 1e-7, gps_origin.longitude * 1e-7, gps_origin.altitude * 1e-3


def ekf_origin_enu_u(world_origin_geo: tuple[float, float, float], gps_origin: Any, unit_m: float) -> EnuU:
    """World position (ENU, u) of the EKF origin that a GPS_GLOBAL_ORIGIN message reports,
    the world origin being ``world_origin_geo``."""
    ned = geodetic_to_ned(world_origin_geo, *gps_origin_geo(gps_origin))
    return EnuU(ned.east_m / unit_m, ned.north_m / unit_m, -ned.down_m / unit_m)


# MAV_SENSOR_ORIENTATION: yaw offsets (degrees clockwise from the nose) of the horizontal
# orientations, and the one that looks down.
_SENSOR_YAW_DEG = {0: 0, 1: 45, 2: 90, 3: 135, 4: 180, 5: 225, 6: 270, 7: 315}
SENSOR_DOWN = 25  # MAV_SENSOR_ROTATION_PITCH_270


def sensor_ray_index(orientation: int, yaw_rad: float) -> int | None:
    """Which world ray (index into ``uavlds.layout.RAY_DIRECTIONS``) a DISTANCE_SENSOR measures.

    ``yaw_rad`` is the vehicle's heading (ATTITUDE.yaw: clockwise from north). A horizontal
    sensor at ``o`` degrees clockwise from the nose looks at heading ``yaw + o``; world ray k
    points ``45 k`` degrees counter-clockwise from east, i.e. at heading ``90 - 45 k``. Returns
    None for an orientation that is not one of the 9 rays (e.g. up) or that falls between two
    rays by more than 10 degrees (a vehicle whose yaw is not a multiple of 45 degrees).
    """
    if orientation == SENSOR_DOWN:
        return N_RAYS - 1
    if orientation not in _SENSOR_YAW_DEG:
        return None
    heading_deg = math.degrees(yaw_rad) + _SENSOR_YAW_DEG[orientation]
    k_float = ((90.0 - heading_deg) / 45.0) % 8.0
    k = round(k_float) % 8
    if abs((k_float - round(k_float)) * 45.0) > 10.0:
        return None
    assert RAY_DIRECTIONS[k, 2] == 0.0  # internal invariant: rays 0-7 are the horizontal ones
    return k
