"""The hall <-> WGS-84 projection: PX4's MapProjection, checked on known points."""

import math

import pytest

from firmware_model.geodesy import EARTH_RADIUS_M, GeodeticError, GeodeticOrigin

LAB = GeodeticOrigin()  # PX4 SITL's home


def test_lab_points_in_deg_e7() -> None:
    assert LAB.to_geodetic_int(0.0, 0.0, 0.0) == (473977420, 85455940, 488000)
    assert LAB.to_geodetic_int(0.0, 2.0, 0.0) == (473977600, 85455940, 488000)  # 2 m north
    assert LAB.to_geodetic_int(2.0, 0.0, 1.5) == (473977420, 85456206, 489500)  # 2 m east, 1.5 up


@pytest.mark.parametrize(
    ("north", "east"), [(10_000.0, 0.0), (0.0, -10_000.0), (7_000.0, 7_000.0), (0.3, -0.2)]
)
def test_round_trip_below_a_millimetre_at_10_km(north: float, east: float) -> None:
    lat, lon = LAB.reproject(north, east)
    assert LAB.project(lat, lon) == pytest.approx((north, east), abs=1e-3)


def test_distance_along_a_meridian_is_the_sphere_arc() -> None:
    lat, lon = LAB.reproject(10_000.0, 0.0)
    assert lat - LAB.latitude_deg == pytest.approx(
        math.degrees(10_000.0 / EARTH_RADIUS_M), rel=1e-12
    )
    assert lon == pytest.approx(LAB.longitude_deg, abs=1e-12)


def test_world_axes_are_east_north_up() -> None:
    world = (3.0, -4.0, 2.0)
    assert LAB.geodetic_to_world(*LAB.world_to_geodetic(*world)) == pytest.approx(world, abs=1e-6)


@pytest.mark.parametrize(
    ("lat", "lon", "alt"),
    [
        (91.0, 0.0, 0.0),
        (0.0, 180.5, 0.0),
        (math.nan, 0.0, 0.0),
        (0.0, 0.0, 1e5),
        (0.0, 0.0, math.inf),
    ],
)
def test_invalid_origin_is_refused_naming_the_field(lat: float, lon: float, alt: float) -> None:
    with pytest.raises(GeodeticError, match="origin (latitude|longitude|altitude)"):
        GeodeticOrigin(lat, lon, alt)


@pytest.mark.parametrize(
    ("lat", "lon"), [(math.nan, 8.5), (47.0, math.inf), (-90.1, 8.5), (47.0, 3.4e38)]
)
def test_invalid_location_is_refused(lat: float, lon: float) -> None:
    with pytest.raises(GeodeticError):
        LAB.project(lat, lon)


def test_absurd_world_points_saturate_to_the_int_fields() -> None:
    lat, lon, alt = LAB.to_geodetic_int(3e38, -3e38, math.nan)
    assert -900_000_000 <= lat <= 900_000_000 and -1_800_000_000 <= lon <= 1_800_000_000
    assert alt == 2**31 - 1
