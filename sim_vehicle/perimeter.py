"""The fire perimeter as a GeoJSON file (RFC 7946), rewritten as the world's fire moves.

A field crew gets perimeters as GeoJSON (NIFC publishes them so); the companion's ``--fire
FILE`` reads one. ``perimeter_geojson(rings_ne, frame, t_s)`` is pure: the world's fire rings
(mission frame, ``world.fire_rings``) as one Feature, a Polygon (one ring) or a MultiPolygon
(several, each its own polygon), WGS84 [lon, lat] with 7 decimals (about 1 cm), each ring
closed and counter-clockwise (RFC 7946's right-hand rule). ``PerimeterWriter`` writes it
atomically (a temp file in the same directory, fsync, rename), so a reader sees the old file
or the new one, never half of one; a moving fire every ``period_s`` of sim time, a static
one once. A ring shrunk to nothing (an ``expand`` fire with a negative rate) is left out; if
no ring is left the file is not rewritten (``skipped`` counts it).
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.frames import LocalFrame
from sim_vehicle.sensors import next_due_s

FloatArray = NDArray[np.float64]
DEFAULT_PERIOD_S = 1.0


def _signed_area(xy: FloatArray) -> float:
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def perimeter_geojson(rings_ne: list[FloatArray], frame: LocalFrame, t_s: float,
                      name: str = "") -> dict[str, Any] | None:
    """The perimeter as a FeatureCollection; None if no ring has an area."""
    polygons = []
    for ring in rings_ne:
        ll = frame.ne_to_latlon(np.asarray(ring, dtype=np.float64))
        lonlat = np.round(ll[:, ::-1], 7)
        area = _signed_area(lonlat)
        if area == 0.0:
            continue
        if area < 0.0:  # clockwise in (lon, lat): the right-hand rule wants it reversed
            lonlat = lonlat[::-1]
        coords = lonlat.tolist()
        coords.append(coords[0])
        polygons.append([coords])
    if not polygons:
        return None
    geometry: dict[str, Any] = (
        {"type": "Polygon", "coordinates": polygons[0]} if len(polygons) == 1
        else {"type": "MultiPolygon", "coordinates": polygons})
    return {"type": "FeatureCollection", "features": [{
        "type": "Feature", "geometry": geometry,
        "properties": {"source": "sim-vehicle", "mission": name, "t_s": round(t_s, 3)}}]}


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that a reader never sees a partial file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class PerimeterWriter:
    """Rewrites ``path`` from the world's fire rings. ``moving``: False writes once."""

    def __init__(self, path: Path, frame: LocalFrame, name: str = "", moving: bool = True,
                 period_s: float = DEFAULT_PERIOD_S) -> None:
        self.path, self.frame, self.name, self.moving = path, frame, name, moving
        self.period_s = period_s
        self.next_s = 0.0
        self.written = 0
        self.skipped = 0
        self._last: list[Any] | None = None

    def next_deadline_s(self) -> float | None:
        return self.next_s if self.moving or self.written == 0 else None

    def poll(self, now_s: float, rings_ne: list[FloatArray]) -> bool:
        """Write if due and changed; whether it wrote."""
        due = self.next_deadline_s()
        if due is None or now_s < due:
            return False
        self.next_s = next_due_s(self.next_s, self.period_s, now_s)
        doc = perimeter_geojson(rings_ne, self.frame, now_s, self.name)
        if doc is None:
            self.skipped += 1
            return False
        geometry = doc["features"][0]["geometry"]["coordinates"]
        if geometry == self._last:
            return False  # the fire has stopped: the file stands
        self._last = geometry
        write_atomic(self.path, json.dumps(doc, separators=(",", ":")) + "\n")
        self.written += 1
        return True
