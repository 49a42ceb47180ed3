"""Geodetic coordinates and the flat-earth local frame of the world origin.

One mapping between (lat, lon, alt) and local NED metres for every part: the simulated
vehicles and SITL homes (sim_bridge), and flightlink placing the autopilot's EKF origin in the
world. WGS84 meridional and normal radii at the origin's latitude: within millimetres over the
few hundred metres between a vehicle and its world origin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True)
class GeoOrigin:
    """Geodetic position of the local NED origin (the world origin). Default: ArduPilot's CMAC."""

    lat_deg: float = -35.363261
    lon_deg: float = 149.165230
    alt_m: float = 584.0
    """Ground elevation above mean sea level at the origin."""

    def radii_m(self) -> tuple[float, float]:
        """(metres per radian of latitude, metres per radian of longitude) at the origin."""
        s = math.sin(math.radians(self.lat_deg))
        w = math.sqrt(1.0 - _WGS84_E2 * s * s)
        meridional = _WGS84_A * (1.0 - _WGS84_E2) / w**3
        normal = _WGS84_A / w
        return meridional, normal * math.cos(math.radians(self.lat_deg))

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m AMSL) -> local NED (m); the inverse of :meth:`to_geodetic`."""
        m_lat, m_lon = self.radii_m()
        return (
            math.radians(lat_deg - self.lat_deg) * m_lat,
            math.radians(lon_deg - self.lon_deg) * m_lon,
            self.alt_m - alt_m,
        )

    def to_geodetic(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """Local NED -> (lat deg, lon deg, alt m AMSL)."""
        m_lat, m_lon = self.radii_m()
        return (
            self.lat_deg + math.degrees(north_m / m_lat),
            self.lon_deg + math.degrees(east_m / m_lon),
            self.alt_m - down_m,
        )
