"""Geodetic <-> local NED, with one pyproj Transformer per origin.

The horizontal projection is azimuthal equidistant about the origin, which is what PX4 uses
for its local frame (its map projection), so a geodetic mission lands where PX4 would put it.
Down is minus the height above the origin's altitude (AMSL in, AMSL out).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pyproj import CRS, Transformer


@dataclass(frozen=True, slots=True)
class GeoPoint:
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float = 0.0


@dataclass(frozen=True, slots=True)
class PositionNed:
    north_m: float
    east_m: float
    down_m: float = 0.0


@dataclass(frozen=True)
class LocalFrame:
    """The local NED frame whose origin is ``origin``."""

    origin: GeoPoint

    @cached_property
    def _to_local(self) -> Transformer:
        aeqd = CRS.from_proj4(
            f"+proj=aeqd +lat_0={self.origin.lat_deg!r} +lon_0={self.origin.lon_deg!r} "
            "+x_0=0 +y_0=0 +datum=WGS84 +units=m +no_defs"
        )
        return Transformer.from_crs("EPSG:4326", aeqd, always_xy=True)

    def to_ned(self, point: GeoPoint) -> PositionNed:
        east_m, north_m = self._to_local.transform(point.lon_deg, point.lat_deg)
        return PositionNed(float(north_m), float(east_m), self.origin.alt_amsl_m - point.alt_amsl_m)

    def to_geo(self, pos: PositionNed) -> GeoPoint:
        lon, lat = self._to_local.transform(pos.east_m, pos.north_m, direction="INVERSE")
        return GeoPoint(float(lat), float(lon), self.origin.alt_amsl_m - pos.down_m)

    def latlon_to_ne(self, lat_deg: ArrayLike, lon_deg: ArrayLike) -> NDArray[np.float64]:
        """Arrays of latitude and longitude -> (..., 2) of (north_m, east_m)."""
        east, north = self._to_local.transform(np.asarray(lon_deg), np.asarray(lat_deg))
        return np.stack([np.asarray(north, np.float64), np.asarray(east, np.float64)], -1)

    def ne_to_latlon(self, ne: ArrayLike) -> NDArray[np.float64]:
        """(..., 2) of (north_m, east_m) -> (..., 2) of (lat_deg, lon_deg)."""
        arr = np.asarray(ne, dtype=np.float64)
        lon, lat = self._to_local.transform(arr[..., 1], arr[..., 0], direction="INVERSE")
        return np.stack([np.asarray(lat, np.float64), np.asarray(lon, np.float64)], -1)


ORIGIN_FIT_M = 1e-6  # origin_from_home stops when home lands this close to its x/y


def origin_from_home(home: GeoPoint, x_m: float, y_m: float, z_m: float) -> GeoPoint:
    """The local origin from which ``home`` lies at (north x, east y, down z) (HOME_POSITION).

    The point (-x, -y) about home, refined (pyproj, companion.frames) until home is at (x, y)
    about it (to ``ORIGIN_FIT_M``): the two azimuthal projections differ a little over a
    long baseline.
    """
    alt = home.alt_amsl_m + z_m  # down z below the origin: the origin is z higher
    if x_m == 0.0 and y_m == 0.0:
        return GeoPoint(home.lat_deg, home.lon_deg, alt)
    about_home = LocalFrame(home)
    guess = np.array([-x_m, -y_m])  # the origin, in metres about home
    origin = about_home.to_geo(PositionNed(guess[0], guess[1], 0.0))
    for _ in range(8):
        p = LocalFrame(origin).to_ned(home)
        miss = np.array([p.north_m - x_m, p.east_m - y_m])
        if math.hypot(*miss) < ORIGIN_FIT_M:
            break
        # Home lands too far by ``miss``: move the origin that way (in home's frame, where the
        # step is not next to the projection's centre, which pyproj snaps to at < 1 mm).
        guess = guess + miss
        origin = about_home.to_geo(PositionNed(guess[0], guess[1], 0.0))
    return GeoPoint(origin.lat_deg, origin.lon_deg, alt)


class Geodetic(Protocol):
    """Anything with a latitude, longitude and AMSL altitude (a GeoPoint, the link's
    GlobalOrigin)."""

    @property
    def lat_deg(self) -> float: ...
    @property
    def lon_deg(self) -> float: ...
    @property
    def alt_amsl_m(self) -> float: ...


def vehicle_origin(
    origin: Geodetic | None, home: Geodetic | None,
    home_ned: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> GeoPoint | None:
    """The vehicle's local origin, the point its LOCAL_POSITION_NED is about; None while unknown.

    GPS_GLOBAL_ORIGIN (``origin``, the EKF origin) when it is known. Else HOME_POSITION: its
    point (``home``) lies at its own local ``home_ned`` = (x, y, z), so the origin is the point
    from which home is there (``origin_from_home``), not home itself. The one rule for the
    companion (its frame map) and the world (perception in each vehicle's frame).
    """
    if origin is not None:
        return GeoPoint(origin.lat_deg, origin.lon_deg, origin.alt_amsl_m)
    if home is not None:
        return origin_from_home(GeoPoint(home.lat_deg, home.lon_deg, home.alt_amsl_m), *home_ned)
    return None
