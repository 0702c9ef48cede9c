"""Geodetic <-> local NED, checked against pyproj's geodesics (Karney's algorithm)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pyproj import Geod

from companion.frames import GeoPoint, LocalFrame, PositionNed, origin_from_home, vehicle_origin

GEOD = Geod(ellps="WGS84")
ORIGINS = [GeoPoint(47.3977, 8.5456, 488.0), GeoPoint(-33.9, 151.2, 20.0), GeoPoint(0.0, 0.0)]


def _distance_m(a: GeoPoint, b: GeoPoint) -> float:
    _, _, d = GEOD.inv(a.lon_deg, a.lat_deg, b.lon_deg, b.lat_deg)
    return float(d)


@pytest.mark.parametrize("origin", ORIGINS, ids=["zurich", "sydney", "null-island"])
def test_geodetic_ned_geodetic_round_trip(origin: GeoPoint) -> None:
    frame = LocalFrame(origin)
    for dlat, dlon, dalt in [(0.0, 0.0, 0.0), (0.001, 0.0, 5.0), (-0.02, 0.03, -12.5),
                             (0.05, -0.05, 100.0)]:
        p = GeoPoint(origin.lat_deg + dlat, origin.lon_deg + dlon, origin.alt_amsl_m + dalt)
        back = frame.to_geo(frame.to_ned(p))
        # Horizontal error on the ellipsoid, in metres; vertical error directly.
        assert _distance_m(p, back) < 1e-6
        assert back.alt_amsl_m == pytest.approx(p.alt_amsl_m, abs=1e-9)


@pytest.mark.parametrize("origin", ORIGINS, ids=["zurich", "sydney", "null-island"])
def test_ned_geodetic_ned_round_trip(origin: GeoPoint) -> None:
    frame = LocalFrame(origin)
    for ned in [PositionNed(0.0, 0.0, 0.0), PositionNed(120.0, -45.0, -10.0),
                PositionNed(-2500.0, 3100.0, 3.0)]:
        back = frame.to_ned(frame.to_geo(ned))
        assert math.hypot(back.north_m - ned.north_m, back.east_m - ned.east_m) < 1e-6
        assert back.down_m == pytest.approx(ned.down_m, abs=1e-9)


@pytest.mark.parametrize("origin", ORIGINS, ids=["zurich", "sydney", "null-island"])
def test_a_thousandth_of_a_degree_north_is_about_111_m_north(origin: GeoPoint) -> None:
    frame = LocalFrame(origin)
    p = GeoPoint(origin.lat_deg + 0.001, origin.lon_deg, origin.alt_amsl_m)
    ned = frame.to_ned(p)
    expected = _distance_m(origin, p)  # along the meridian, WGS84
    assert 110.5 < expected < 111.8  # the meridian degree is 110.57..111.69 km
    assert ned.north_m == pytest.approx(expected, abs=1e-6)
    assert abs(ned.east_m) < 1e-6
    assert ned.down_m == 0.0


def test_east_and_bearing_against_geodesics() -> None:
    origin = ORIGINS[0]
    frame = LocalFrame(origin)
    p = GeoPoint(origin.lat_deg + 0.003, origin.lon_deg + 0.004, origin.alt_amsl_m - 7.0)
    ned = frame.to_ned(p)
    az, _, dist = GEOD.inv(origin.lon_deg, origin.lat_deg, p.lon_deg, p.lat_deg)
    # Azimuthal equidistant: distance and bearing from the origin are the geodesic's.
    assert math.hypot(ned.north_m, ned.east_m) == pytest.approx(dist, abs=1e-6)
    assert math.degrees(math.atan2(ned.east_m, ned.north_m)) == pytest.approx(az, abs=1e-9)
    assert ned.east_m > 0  # east of the origin
    assert ned.down_m == pytest.approx(7.0)  # 7 m below the origin


def test_array_conversions_match_the_scalar_ones() -> None:
    origin = ORIGINS[1]
    frame = LocalFrame(origin)
    lat = origin.lat_deg + np.array([0.0, 0.001, -0.002])
    lon = origin.lon_deg + np.array([0.0, 0.002, 0.001])
    ne = frame.latlon_to_ne(lat, lon)
    assert ne.shape == (3, 2)
    for i in range(3):
        one = frame.to_ned(GeoPoint(float(lat[i]), float(lon[i]), origin.alt_amsl_m))
        assert ne[i, 0] == pytest.approx(one.north_m, abs=1e-9)
        assert ne[i, 1] == pytest.approx(one.east_m, abs=1e-9)
    latlon = frame.ne_to_latlon(ne)
    np.testing.assert_allclose(latlon[:, 0], lat, rtol=0, atol=1e-11)  # ~1 micrometre
    np.testing.assert_allclose(latlon[:, 1], lon, rtol=0, atol=1e-11)


def test_the_vehicle_origin_is_gps_global_origin_else_where_home_puts_it() -> None:
    from companion.wire.link import GlobalOrigin

    ekf = GlobalOrigin(47.3977, 8.5456, 488.0, "GPS_GLOBAL_ORIGIN")
    home = GeoPoint(47.3979, 8.5450, 490.0)
    assert vehicle_origin(ekf, home, (10.0, -20.0, -2.0)) == GeoPoint(47.3977, 8.5456, 488.0)
    got = vehicle_origin(None, home, (10.0, -20.0, -2.0))
    assert got == origin_from_home(home, 10.0, -20.0, -2.0)
    assert got is not None
    at_home = LocalFrame(got).to_ned(home)  # home lies at its own x, y, z about the origin
    assert (at_home.north_m, at_home.east_m) == pytest.approx((10.0, -20.0), abs=1e-5)
    assert vehicle_origin(None, home) == home  # home at (0, 0, 0): the origin is home
    assert vehicle_origin(None, None, (1.0, 2.0, 3.0)) is None
