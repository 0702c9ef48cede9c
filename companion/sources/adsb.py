"""Manned traffic from ADS-B (ADSB_VEHICLE, MAVLink common): an aircraft inside a window
around this vehicle (``adsb_horizontal_m`` horizontally and ``adsb_vertical_m`` in altitude)
becomes an obstacle with its own clearance, ``adsb_clearance_m``, and the ground station is
told (a STATUSTEXT when it enters and when it leaves).

The planner knows one clearance, the mission's R_o around every obstacle point. An aircraft
is given a wider one by standing for it as its position plus a ring of points at
``adsb_clearance_m - R_o`` around it, no farther apart than R_o: the ring's R_o discs form
a wall the planner will not cross, ``adsb_clearance_m`` from the aircraft.

Used only with ``flags`` ADSB_FLAGS_VALID_COORDS; without ADSB_FLAGS_VALID_ALTITUDE the
aircraft counts as inside the vertical window (its height is unknown, so it may be ours).
An aircraft not heard for ``adsb_stale_s`` (plus the receiver's own ``tslc``, the time since
it last heard it) is gone. The window is measured from this vehicle's own
GLOBAL_POSITION_INT; without a fresh one, every aircraft with valid coordinates counts as
inside. ADS-B silence is not staleness: a receiver reports traffic only when there is some.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pyproj import Geod

from companion.frames import LocalFrame
from companion.sources import SourceBase

FloatArray = NDArray[np.float64]
ADSB_FLAGS_VALID_COORDS = 1
ADSB_FLAGS_VALID_ALTITUDE = 2
MAX_RING_POINTS = 256
OWN_FIX_STALE_S = 2.0
_GEOD = Geod(ellps="WGS84")


@dataclass
class Aircraft:
    icao: int
    callsign: str
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float | None
    heard_s: float
    expires_s: float
    inside: bool = False
    ne: FloatArray | None = None  # its points in our frame, made when it is heard


@dataclass
class AdsbSource(SourceBase):
    own_system_id: int = 1
    clearance_m: float = 30.0
    horizontal_m: float = 2000.0
    vertical_m: float = 300.0
    stale_s: float = 5.0
    obstacle_clearance_m: float = 1.0  # the mission's R_o
    frame: LocalFrame | None = None
    aircraft: dict[int, Aircraft] = field(default_factory=dict)
    _own: tuple[float, float, float, float] | None = None  # lat, lon, alt, heard_s

    def __post_init__(self) -> None:
        self.name = "adsb"

    def set_frame(self, frame: LocalFrame | None) -> None:
        self.frame = frame
        for a in self.aircraft.values():
            a.ne = self._points(a)

    def _points(self, a: Aircraft) -> FloatArray | None:
        """The aircraft's position and its ring, in our frame (None: no frame yet)."""
        if self.frame is None:
            return None
        centre = self.frame.latlon_to_ne(a.lat_deg, a.lon_deg).reshape(2)
        ring = ring_points(centre, self.clearance_m, self.obstacle_clearance_m)
        return np.concatenate([centre[None, :], ring])

    def receive(self, msg: Any, now_s: float) -> None:
        kind = msg.get_type()
        if kind == "GLOBAL_POSITION_INT":
            if msg.get_srcSystem() == self.own_system_id:
                self._own = (msg.lat / 1e7, msg.lon / 1e7,
                             msg.alt / 1000.0, now_s)
            return
        if kind != "ADSB_VEHICLE":
            return
        m = msg
        flags = int(m.flags)
        icao = int(m.ICAO_address)
        if not flags & ADSB_FLAGS_VALID_COORDS:
            self.rejected["no_coords"] += 1
            return
        lat, lon = m.lat / 1e7, m.lon / 1e7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return self._reject(now_s, "range", f"{icao:06X}: lat {lat} lon {lon}")
        alt = m.altitude / 1000.0 if flags & ADSB_FLAGS_VALID_ALTITUDE else None
        callsign = m.callsign
        if isinstance(callsign, bytes):
            callsign = callsign.decode("ascii", "replace")
        callsign = callsign.strip("\x00 ") or f"{icao:06X}"
        tslc = float(m.tslc)
        prev = self.aircraft.get(icao)
        a = Aircraft(icao, callsign, lat, lon, alt, now_s, now_s - tslc + self.stale_s,
                     prev.inside if prev else False)
        a.ne = self._points(a)
        self.aircraft[icao] = a
        self.accepted += 1
        self._update(now_s)

    def _within(self, a: Aircraft, now_s: float) -> tuple[bool, float]:
        own = self._own
        if own is None or now_s - own[3] > OWN_FIX_STALE_S:
            return True, math.nan
        dist = float(_GEOD.inv(own[1], own[0], a.lon_deg, a.lat_deg)[2])
        vertical_ok = a.alt_amsl_m is None or abs(a.alt_amsl_m - own[2]) <= self.vertical_m
        return dist <= self.horizontal_m and vertical_ok, dist

    def _update(self, now_s: float) -> None:
        for icao in [k for k, a in self.aircraft.items() if now_s >= a.expires_s]:
            a = self.aircraft.pop(icao)
            if a.inside:
                self._emit(now_s, "clear", f"ADS-B {a.callsign} gone", notify=True)
        for a in self.aircraft.values():
            inside, dist = self._within(a, now_s)
            if inside and not a.inside:
                where = "" if math.isnan(dist) else f" at {dist:.0f} m"
                self._emit(now_s, "traffic", f"ADS-B traffic {a.callsign}{where}", notify=True)
            elif a.inside and not inside:
                self._emit(now_s, "clear", f"ADS-B {a.callsign} left the window", notify=True)
            a.inside = inside

    def poll(self, now_s: float) -> None:
        self._update(now_s)

    def next_deadline_s(self) -> float | None:
        times = [a.expires_s for a in self.aircraft.values()]
        return min(times) if times else None

    def fresh(self, now_s: float) -> bool:
        return True

    @property
    def traffic(self) -> list[Aircraft]:
        return [a for a in self.aircraft.values() if a.inside]

    def current(self, now_s: float) -> FloatArray:
        """Obstacle points for the aircraft inside the window, (M, 2), in our frame."""
        parts = [a.ne for a in self.traffic if a.ne is not None]
        return np.concatenate(parts) if parts else np.empty((0, 2))


def ring_points(centre: FloatArray, clearance_m: float, point_clearance_m: float) -> FloatArray:
    """Points around ``centre`` whose ``point_clearance_m`` discs keep everything
    ``clearance_m`` from it: a ring at clearance_m - point_clearance_m, the points at most
    point_clearance_m apart (so the discs overlap)."""
    r = clearance_m - point_clearance_m
    if r <= 0.0:
        return np.empty((0, 2))
    n = min(MAX_RING_POINTS, max(3, math.ceil(2.0 * math.pi * r / point_clearance_m)))
    a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    return np.stack([centre[0] + r * np.cos(a), centre[1] + r * np.sin(a)], -1)


__all__ = ["AdsbSource", "Aircraft", "ring_points"]
