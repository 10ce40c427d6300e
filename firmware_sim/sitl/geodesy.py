"""Local NED <-> geodetic (latitude, longitude, altitude AMSL) around a home point.

Owns the tangent-plane mapping used for GLOBAL_POSITION_INT, GPS_RAW_INT, HOME_POSITION
and mission items: north/east offsets are scaled by the WGS84 meridian and prime-vertical
radii of curvature at the home latitude (error < 1 mm per km of offset, far below GPS
noise), down is minus the altitude change. Must not: do I/O or hold vehicle state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from uav.errors import InputError

__all__ = ["Home", "PX4_SITL_HOME"]

_WGS84_A = 6378137.0  # m, semi-major axis
_WGS84_E2 = 6.69437999014e-3  # first eccentricity squared


@dataclass(frozen=True)
class Home:
    """Home point: latitude, longitude [deg] and altitude above mean sea level [m].
    The local frame's origin: NED (0, 0, 0) is home, z down."""

    latitude_deg: float = 47.397742
    longitude_deg: float = 8.545594
    altitude_m: float = 488.0

    def __post_init__(self):
        if not (math.isfinite(self.latitude_deg) and -89.0 <= self.latitude_deg <= 89.0):
            raise InputError(f"home latitude must be in [-89, 89] deg, got {self.latitude_deg!r}")
        if not (math.isfinite(self.longitude_deg) and -180.0 <= self.longitude_deg <= 180.0):
            raise InputError(f"home longitude must be in [-180, 180] deg, got {self.longitude_deg!r}")
        if not (math.isfinite(self.altitude_m) and -500.0 <= self.altitude_m <= 9000.0):
            raise InputError(f"home altitude must be in [-500, 9000] m AMSL, got {self.altitude_m!r}")
        phi = math.radians(self.latitude_deg)
        s2 = 1.0 - _WGS84_E2 * math.sin(phi) ** 2
        meridian = _WGS84_A * (1.0 - _WGS84_E2) / s2**1.5  # m per rad of latitude
        prime = _WGS84_A / math.sqrt(s2) * math.cos(phi)  # m per rad of longitude
        object.__setattr__(self, "_m_per_deg_lat", meridian * math.pi / 180.0)
        object.__setattr__(self, "_m_per_deg_lon", prime * math.pi / 180.0)

    @classmethod
    def parse(cls, text: str) -> Home:
        """'lat,lon,alt' (degrees, degrees, metres AMSL) -> Home; InputError if malformed."""
        parts = [p.strip() for p in str(text).split(",")]
        if len(parts) != 3:
            raise InputError(f"home must be 'lat,lon,alt', got {text!r}")
        try:
            lat, lon, alt = (float(p) for p in parts)
        except ValueError:
            raise InputError(f"home must be three numbers 'lat,lon,alt', got {text!r}") from None
        return cls(lat, lon, alt)

    def to_geodetic(self, north: float, east: float, down: float) -> tuple[float, float, float]:
        """Local NED [m] -> (latitude [deg], longitude [deg], altitude AMSL [m])."""
        return (self.latitude_deg + north / self._m_per_deg_lat,
                self.longitude_deg + east / self._m_per_deg_lon,
                self.altitude_m - down)

    def to_local(self, latitude_deg: float, longitude_deg: float, altitude_m: float) -> tuple[float, float, float]:
        """(latitude [deg], longitude [deg], altitude AMSL [m]) -> local NED [m]."""
        dlon = (longitude_deg - self.longitude_deg + 180.0) % 360.0 - 180.0
        return ((latitude_deg - self.latitude_deg) * self._m_per_deg_lat,
                dlon * self._m_per_deg_lon,
                self.altitude_m - altitude_m)


PX4_SITL_HOME = Home()  # PX4 SITL's default home (Zurich, 488 m AMSL)
