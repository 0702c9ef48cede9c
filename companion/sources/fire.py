"""The fire front from a perimeter file: GeoJSON, a Polygon or MultiPolygon in WGS84
(lon, lat), as fire agencies publish perimeters (NIFC), re-read when the file changes.

When it is checked. Not on a fixed period of its own and not from a watcher thread: the
source's deadline (``fire_check_s`` after the last check, 1 s by default, the order of a
decision period) is one of the companion's timer deadlines, and at it one ``os.stat`` says
whether the file changed (modification time, size, inode: an editor or a publisher that
replaces the file by a rename changes the inode). A perimeter read between two decisions
would not be used earlier anyway, the stat costs microseconds, and it works on every file
system (inotify does not see changes made over NFS or SMB, where a field crew's published
perimeter may well land; watchdog would add a thread and a dependency for the same result).

A bad update keeps the last good perimeter and says so (counted by reason, an event in the
log, a STATUSTEXT): not JSON (``json``), a ``crs`` member naming another CRS or coordinates
outside longitude/latitude range, the mark of a projected file (``crs``), no Polygon or
MultiPolygon (``none``), a polygon without rings (``rings``), non-finite coordinates
(``non_finite``), a ring that is not a valid polygon boundary to shapely, self-intersecting
or with fewer than three distinct points (``invalid``). Until a first good perimeter (and
this vehicle's frame) is known, the source is not fresh: the drone holds. The file being
unreadable later (``read``) keeps the last good one too.

The rings go out in this vehicle's local NED frame (`companion.frames.LocalFrame`), the
outer ring of each polygon (holes are not a front the drones can reach), last point not
repeated, as the datagram's ``front``.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray

from companion.frames import LocalFrame
from companion.mission import GeoJsonError, geojson_outer_rings
from companion.sources import SourceBase

FloatArray = NDArray[np.float64]
#: The names GeoJSON (RFC 7946 and the 2008 draft's ``crs`` member) gives to WGS84 lon/lat.
WGS84_NAMES = frozenset({
    "urn:ogc:def:crs:OGC:1.3:CRS84", "urn:ogc:def:crs:OGC::CRS84", "EPSG:4326",
    "urn:ogc:def:crs:EPSG::4326", "urn:ogc:def:crs:EPSG:4326", "CRS84", "OGC:CRS84",
})
Stat = tuple[int, int, int]  # mtime_ns, size, inode


def stat_file(path: Path) -> Stat | None:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_mtime_ns, st.st_size, st.st_ino)


class _Bad(Exception):
    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason, self.detail = reason, detail


def parse_perimeter(data: bytes) -> list[FloatArray]:
    """A perimeter file's bytes -> the outer rings, each (N, 2) of (lat_deg, lon_deg), last
    point not repeated; raise `_Bad` with a reason code."""
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _Bad("json", f"not UTF-8 JSON: {exc}") from None
    crs = doc.get("crs") if isinstance(doc, dict) else None
    if crs is not None:
        name = crs.get("properties", {}).get("name") if isinstance(crs, dict) else None
        if name not in WGS84_NAMES:
            raise _Bad("crs", f"crs {name!r}: the perimeter must be WGS84 longitude/latitude")
    try:
        outers = geojson_outer_rings(doc)
    except GeoJsonError as exc:
        raise _Bad(exc.reason, exc.detail) from None
    rings = []
    for where, outer in outers:
        lon, lat = outer[:, 0], outer[:, 1]
        if np.any(np.abs(lon) > 180.0) or np.any(np.abs(lat) > 90.0):
            raise _Bad("crs", f"{where}: coordinates outside longitude/latitude range "
                              "(a projected CRS?)")
        poly = shapely.Polygon(outer[:, :2]) if len(outer) >= 4 else None
        if poly is None or not poly.is_valid:
            why = "fewer than 4 positions" if poly is None else shapely.is_valid_reason(poly)
            raise _Bad("invalid", f"{where}: not a valid ring ({why})")
        pts = outer[:, :2]
        if np.array_equal(pts[0], pts[-1]):
            pts = pts[:-1]
        rings.append(np.stack([pts[:, 1], pts[:, 0]], -1))
    return rings


@dataclass
class FireSource(SourceBase):
    path: Path = Path("fire.geojson")
    check_s: float = 1.0
    stale_s: float = math.inf
    frame: LocalFrame | None = None
    stat: Callable[[Path], Stat | None] = stat_file
    read: Callable[[Path], bytes] = Path.read_bytes
    rings_geo: list[FloatArray] | None = None  # the last good perimeter, (lat, lon)
    rings_ne: list[FloatArray] | None = None
    good_s: float = -math.inf
    _seen: Stat | None = None
    _next_check_s: float = -math.inf
    _file_missing: bool = False

    def __post_init__(self) -> None:
        self.name = "fire"

    def set_frame(self, frame: LocalFrame | None) -> None:
        self.frame = frame
        self._convert()

    def _convert(self) -> None:
        if self.frame is None or self.rings_geo is None:
            self.rings_ne = None
            return
        frame = self.frame
        self.rings_ne = [frame.latlon_to_ne(r[:, 0], r[:, 1]) for r in self.rings_geo]

    def receive(self, msg: Any, now_s: float) -> None:
        """No MAVLink input."""

    def poll(self, now_s: float) -> None:
        if now_s < self._next_check_s:
            return
        self._next_check_s = now_s + self.check_s
        st = self.stat(self.path)
        if st is None:
            if not self._file_missing:
                self._file_missing = True
                keep = " (the last good perimeter is kept)" if self.rings_geo else ""
                self._reject(now_s, "read", f"{self.path.name} missing or unreadable{keep}")
            return
        self._file_missing = False
        if st == self._seen:
            return
        self._seen = st
        try:
            data = self.read(self.path)
        except OSError as exc:
            return self._reject(now_s, "read", f"{self.path.name}: {exc.strerror or exc}")
        self.receive_file(data, now_s)

    def receive_file(self, data: bytes, now_s: float) -> None:
        """One version of the perimeter file."""
        try:
            rings = parse_perimeter(data)
        except _Bad as exc:
            kept = ("; the last good perimeter is kept" if self.rings_geo is not None
                    else "; no perimeter yet")
            self.rejected[exc.reason] += 1
            self._emit(now_s, "rejected", f"{exc.reason}: {exc.detail}{kept}", notify=True)
            return
        self.rings_geo = rings
        self.good_s = now_s
        self.accepted += 1
        self._convert()
        self._emit(now_s, "updated", f"{len(rings)} ring(s), "
                   f"{sum(len(r) for r in rings)} points")

    def next_deadline_s(self) -> float | None:
        return self._next_check_s if math.isfinite(self._next_check_s) else None

    def fresh(self, now_s: float) -> bool:
        return self.rings_ne is not None and now_s - self.good_s <= self.stale_s

    def why_stale(self) -> str:
        if self.rings_geo is None:
            return "no good fire perimeter yet"
        if self.rings_ne is None:
            return "no vehicle frame for the fire perimeter"
        return f"fire perimeter older than {self.stale_s:g} s"

    def current(self, now_s: float) -> list[FloatArray]:
        """The rings (the same list object until the next good update)."""
        return [] if self.rings_ne is None else self.rings_ne

    def counters(self) -> dict[str, Any]:
        return {**super().counters(), "good": self.rings_geo is not None}


__all__ = ["FireSource", "parse_perimeter", "stat_file"]
