"""Hall coordinates <-> WGS-84, the azimuthal equidistant projection PX4 uses.

The hall has no GNSS: its origin is given a geodetic position (default: PX4 SITL's home,
47.397742 N 8.545594 E 488 m) and every world point (x east, y north, z up, metres) maps to
latitude/longitude by PX4's ``MapProjection`` (``src/lib/geo/geo.cpp``): a sphere of radius
6 371 000 m, distances along the great circle from the origin preserved. Hall +y is taken as
true north. Altitude AMSL = origin altitude + z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

EARTH_RADIUS_M = 6_371_000.0  # PX4 CONSTANTS_RADIUS_OF_EARTH
MAX_ORIGIN_ALTITUDE_M = 10_000.0
DEG_E7 = 1e7
INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1


class GeodeticError(ValueError):
    """A geodetic origin or location outside what the projection accepts."""


def _clamp_int(value: float, low: int, high: int) -> int:
    if not math.isfinite(value):
        return low if value < 0 else high
    return int(min(high, max(low, round(value))))


@dataclass(frozen=True)
class GeodeticOrigin:
    """WGS-84 position of the hall origin: latitude/longitude in degrees, altitude m AMSL."""

    latitude_deg: float = 47.397742
    longitude_deg: float = 8.545594
    altitude_m: float = 488.0

    def __post_init__(self) -> None:
        checks = (
            ("latitude_deg", self.latitude_deg, 90.0),
            ("longitude_deg", self.longitude_deg, 180.0),
            ("altitude_m", self.altitude_m, MAX_ORIGIN_ALTITUDE_M),
        )
        for name, value, bound in checks:
            if not (math.isfinite(value) and abs(value) <= bound):
                raise GeodeticError(
                    f"origin {name} must be finite and within +-{bound:g}, got {value!r}"
                )

    def reproject(self, north_m: float, east_m: float) -> tuple[float, float]:
        """Local (north, east) metres -> (latitude, longitude) degrees."""
        lat0, lon0 = math.radians(self.latitude_deg), math.radians(self.longitude_deg)
        x, y = north_m / EARTH_RADIUS_M, east_m / EARTH_RADIUS_M
        c = math.hypot(x, y)
        if c == 0.0:
            return self.latitude_deg, self.longitude_deg
        if not math.isfinite(c):
            return math.nan, math.nan
        sin_c, cos_c = math.sin(c), math.cos(c)
        sin_lat = cos_c * math.sin(lat0) + x * sin_c * math.cos(lat0) / c
        lat = math.asin(min(1.0, max(-1.0, sin_lat)))  # (rounding may pass +-1 far out)
        lon = lon0 + math.atan2(y * sin_c, c * math.cos(lat0) * cos_c - x * math.sin(lat0) * sin_c)
        lon = (lon + math.pi) % (2.0 * math.pi) - math.pi
        return math.degrees(lat), math.degrees(lon)

    def project(self, latitude_deg: float, longitude_deg: float) -> tuple[float, float]:
        """(latitude, longitude) degrees -> local (north, east) metres."""
        if not (math.isfinite(latitude_deg) and abs(latitude_deg) <= 90.0):
            raise GeodeticError(f"latitude must be within +-90 degrees, got {latitude_deg!r}")
        if not (math.isfinite(longitude_deg) and abs(longitude_deg) <= 180.0):
            raise GeodeticError(f"longitude must be within +-180 degrees, got {longitude_deg!r}")
        lat0, lon0 = math.radians(self.latitude_deg), math.radians(self.longitude_deg)
        lat, lon = math.radians(latitude_deg), math.radians(longitude_deg)
        d_lon = lon - lon0
        cos_c = math.sin(lat0) * math.sin(lat) + math.cos(lat0) * math.cos(lat) * math.cos(d_lon)
        c = math.acos(min(1.0, max(-1.0, cos_c)))
        k = 1.0 if c == 0.0 else c / math.sin(c)
        north = k * (
            math.cos(lat0) * math.sin(lat) - math.sin(lat0) * math.cos(lat) * math.cos(d_lon)
        )
        east = k * math.cos(lat) * math.sin(d_lon)
        return north * EARTH_RADIUS_M, east * EARTH_RADIUS_M

    def world_to_geodetic(
        self, x_east: float, y_north: float, z_up: float
    ) -> tuple[float, float, float]:
        """World point -> (latitude deg, longitude deg, altitude m AMSL)."""
        lat, lon = self.reproject(y_north, x_east)
        return lat, lon, self.altitude_m + z_up

    def geodetic_to_world(
        self, latitude_deg: float, longitude_deg: float, altitude_m: float
    ) -> tuple[float, float, float]:
        """(latitude deg, longitude deg, altitude m AMSL) -> world point (east, north, up)."""
        north, east = self.project(latitude_deg, longitude_deg)
        return east, north, altitude_m - self.altitude_m

    def to_geodetic_int(self, x_east: float, y_north: float, z_up: float) -> tuple[int, int, int]:
        """World point -> (lat degE7, lon degE7, altitude mm AMSL), saturated to int32."""
        lat, lon, alt = self.world_to_geodetic(x_east, y_north, z_up)
        return (
            _clamp_int(lat * DEG_E7, -900_000_000, 900_000_000),
            _clamp_int(lon * DEG_E7, -1_800_000_000, 1_800_000_000),
            _clamp_int(alt * 1000.0, INT32_MIN, INT32_MAX),
        )
