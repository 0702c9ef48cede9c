"""The perception feed (docs/perception.md, schema 1): decoding, validation, staleness.

Optional keys: ``sigma_m`` (the sender's position uncertainty, which sizes the safe
variant's margins) and ``drone_ids`` (which drone each entry of ``drones`` is, for the safe
variant's right of way). A malformed one rejects the datagram, like any bad key.

Sans-I/O: `PerceptionFeed.receive(datagram, now_s)` takes the bytes of one datagram and the
companion's clock at receipt, and returns a `Percept` (accepted) or a `Rejection` (counted,
never a setpoint). `fresh(now_s)` says whether the newest accepted observation is younger
than the staleness limit, measured from its receipt on our clock (the sender's `stamp_s`
is logged, never trusted for staleness: its clock may be sim time or skewed).

Positions are `(north_m, east_m)` in the vehicle's local NED frame. `Area` is the box in
that frame outside which a position is "far outside the mission area": a sign of a frame
mix-up or a corrupted sender, not of a real obstacle.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.core import ring_segments

SCHEMA_VERSION = 1
FloatArray = NDArray[np.float64]
#: Up to this many coordinates a check loops in Python: numpy's per-call cost is larger.
_LOOP_MAX = 64


@dataclass(frozen=True, slots=True)
class Area:
    """An axis-aligned box in the local frame, (north_m, east_m) corners."""

    min_ne: tuple[float, float]
    max_ne: tuple[float, float]

    def contains_all(self, points: FloatArray) -> bool:
        """points: (..., 2)."""
        if points.size == 0:
            return True
        if points.size > _LOOP_MAX:
            lo = np.asarray(self.min_ne)
            hi = np.asarray(self.max_ne)
            return bool(np.all((points >= lo) & (points <= hi)))
        # The same comparisons on the same float64 values, without numpy's per-call cost.
        lo_n, lo_e = self.min_ne
        hi_n, hi_e = self.max_ne
        return all(lo_n <= n <= hi_n and lo_e <= e <= hi_e
                   for n, e in points.reshape(-1, 2).tolist())


@dataclass(frozen=True, slots=True)
class Percept:
    """One accepted observation.

    obstacles: (M, 2); drones: (K, 2); rings: tuple of (R_i, 2); front: segments (S, 2, 2).
    """

    drone_id: str
    seq: int
    stamp_s: float
    receive_time_s: float
    obstacles: FloatArray
    drones: FloatArray
    rings: tuple[FloatArray, ...]
    front: FloatArray
    #: The sender's per-axis sigma of every position (optional ``sigma_m``), metres.
    sigma_m: float | None = None
    #: The MAVLink system id of each entry of ``drones`` (optional ``drone_ids``, as Remote ID
    #: broadcasts it); None when the sender cannot tell the drones apart.
    drone_ids: tuple[int, ...] | None = None


@dataclass(frozen=True, slots=True)
class Rejection:
    """A datagram dropped, with the reason (a short code) and a readable detail."""

    receive_time_s: float
    reason: str  # json | schema | key | type | non_finite | drone_id | area | front | sigma
    #              | drone_ids | seq
    detail: str
    seq: int | None = None


class _Invalid(Exception):
    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason, self.detail = reason, detail


def _points(doc: dict[str, Any], key: str) -> FloatArray:
    raw = doc[key]
    if not isinstance(raw, list):
        raise _Invalid("type", f"{key}: expected a list of [north_m, east_m]")
    return _pairs(raw, key)


_isfinite = math.isfinite


def _pairs(raw: list[Any], key: str) -> FloatArray:
    # Fast path, the same rule as _pairs_checked: every entry a list of two JSON numbers
    # (exact types: json.loads makes nothing else, and bool is not one of them). A plain loop:
    # the lists are short (a few obstacles, a ring of tens of points), where numpy's calls
    # cost more than the work.
    finite = True
    for p in raw:
        if type(p) is not list or len(p) != 2:
            return _pairs_checked(raw, key)
        a, b = p
        ta, tb = type(a), type(b)
        if (ta is not float and ta is not int) or (tb is not float and tb is not int):
            return _pairs_checked(raw, key)
        if (ta is float and not _isfinite(a)) or (tb is float and not _isfinite(b)):
            finite = False  # a type error further on is still the one reported
    if not finite:
        raise _Invalid("non_finite", f"{key}: non-finite coordinate")
    if not raw:
        return np.empty((0, 2))
    return np.array(raw, dtype=np.float64)


def _pairs_checked(raw: list[Any], key: str) -> FloatArray:
    """The element-by-element check: the error names the first bad entry."""
    out = np.empty((len(raw), 2))
    for i, p in enumerate(raw):
        if not isinstance(p, list) or len(p) != 2:
            raise _Invalid("type", f"{key}[{i}]: expected [north_m, east_m]")
        for j, x in enumerate(p):
            if isinstance(x, bool) or not isinstance(x, int | float):
                raise _Invalid("type", f"{key}[{i}][{j}]: expected a number, got {x!r}")
            out[i, j] = x
    if not np.all(np.isfinite(out)):
        raise _Invalid("non_finite", f"{key}: non-finite coordinate")
    return out


def _distinct_at_least_3(pts: FloatArray) -> bool:
    """len(np.unique(pts, axis=0)) >= 3: the points as floats, -0.0 the same as 0.0 (as
    numpy's comparison has it), the first three distinct places found."""
    seen: set[tuple[float, float]] = set()
    for n, e in pts.tolist():
        seen.add((n, e))
        if len(seen) >= 3:
            return True
    return False


def _parse(data: bytes) -> dict[str, Any]:
    try:
        # NaN and Infinity parse (Python's json accepts them) and are then rejected by name.
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _Invalid("json", f"not UTF-8 JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise _Invalid("json", "not a JSON object")
    return doc


def _validate(doc: dict[str, Any], drone_id: str, area: Area | None, now_s: float,
              segments: Callable[[list[FloatArray]], FloatArray] = ring_segments) -> Percept:
    """Validate one parsed datagram; raise `_Invalid` with a reason code. `seq` order is the
    feed's. `segments`: the front's segments of its rings (`ring_segments`, or the feed's
    cache of it)."""
    for key in ("schema", "drone_id", "seq", "stamp_s", "obstacles", "drones", "front"):
        if key not in doc:
            raise _Invalid("key", f"missing key {key!r}")
    schema = doc["schema"]
    if isinstance(schema, bool) or schema != SCHEMA_VERSION:
        raise _Invalid("schema", f"schema {schema!r}, expected {SCHEMA_VERSION}")
    if doc["drone_id"] != drone_id:
        raise _Invalid("drone_id", f"for drone {doc['drone_id']!r}, we are {drone_id!r}")
    seq = doc["seq"]
    if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0:
        raise _Invalid("type", f"seq must be an integer >= 0, got {seq!r}")
    stamp = doc["stamp_s"]
    if isinstance(stamp, bool) or not isinstance(stamp, int | float):
        raise _Invalid("type", f"stamp_s must be a number, got {stamp!r}")
    if not math.isfinite(stamp):
        raise _Invalid("non_finite", "stamp_s is not finite")
    obstacles = _points(doc, "obstacles")
    drones = _points(doc, "drones")
    front_raw = doc["front"]
    if not isinstance(front_raw, list) or not front_raw:
        raise _Invalid("type", "front: expected a non-empty list of rings")
    rings = []
    for i, ring in enumerate(front_raw):
        if not isinstance(ring, list) or len(ring) < 3:
            raise _Invalid("type", f"front[{i}]: a ring needs >= 3 points")
        pts = _pairs(ring, f"front[{i}]")
        # A ring whose points collapse to fewer than three distinct places has no inside and
        # no length to split: a sender fault, never a front to fly to.
        if not _distinct_at_least_3(pts):
            raise _Invalid("front", f"front[{i}]: fewer than 3 distinct points")
        rings.append(pts)
    sigma = doc.get("sigma_m")
    if sigma is not None:
        if isinstance(sigma, bool) or not isinstance(sigma, int | float):
            raise _Invalid("sigma", f"sigma_m must be a number, got {sigma!r}")
        if not math.isfinite(sigma) or sigma < 0.0:
            raise _Invalid("sigma", f"sigma_m must be finite and >= 0, got {sigma!r}")
        sigma = float(sigma)
    ids = doc.get("drone_ids")
    if ids is not None:
        if (not isinstance(ids, list) or len(ids) != len(drones)
                or any(isinstance(x, bool) or not isinstance(x, int) or not 1 <= x <= 255
                       for x in ids) or len(set(ids)) != len(ids)):
            raise _Invalid("drone_ids", "drone_ids must list one distinct system id (1..255) "
                                        f"per entry of drones, got {ids!r}")
        ids = tuple(ids)
    if area is not None:
        for name, arr in (("obstacles", obstacles), ("drones", drones),
                          *((f"front[{i}]", r) for i, r in enumerate(rings))):
            if not area.contains_all(arr):
                raise _Invalid("area", f"{name}: a position far outside the mission area")
    return Percept(
        drone_id=drone_id, seq=seq, stamp_s=float(stamp), receive_time_s=now_s,
        obstacles=obstacles, drones=drones, rings=tuple(rings), front=segments(rings),
        sigma_m=sigma, drone_ids=ids,
    )


@dataclass
class PerceptionFeed:
    """The feed of one drone. Mutable: it keeps the newest accepted percept and counters."""

    drone_id: str
    stale_after_s: float = 1.0
    area: Area | None = None
    latest: Percept | None = None
    accepted: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    last_rejection: Rejection | None = None
    # The JSON object of the last datagram, accepted or not; None when it did not parse.
    # Kept so that the mission log records it without parsing the datagram a second time.
    last_document: dict[str, Any] | None = None

    # The front of the last datagram whose rings were split into segments: (the rings'
    # float64 bytes, their segments). A sender's front changes seldom; a front of the same
    # values (bit for bit) has the same segments.
    _front_cache: tuple[tuple[bytes, ...], FloatArray] | None = field(
        default=None, init=False, repr=False, compare=False)

    def receive(self, data: bytes, now_s: float) -> Percept | Rejection:
        self.last_document = None
        try:
            self.last_document = _parse(data)
            percept = _validate(self.last_document, self.drone_id, self.area, now_s,
                                self._segments)
        except _Invalid as exc:
            return self._reject(Rejection(now_s, exc.reason, exc.detail))
        except OverflowError:  # an integer beyond any float (json.loads takes any length)
            return self._reject(Rejection(now_s, "non_finite",
                                          "a number too large for a float"))
        last = self.latest
        if last is not None and percept.seq <= last.seq:
            return self._reject(Rejection(
                now_s, "seq", f"seq {percept.seq} not above {last.seq}", percept.seq))
        self.latest = percept
        self.accepted += 1
        return percept

    def _segments(self, rings: list[FloatArray]) -> FloatArray:
        key = tuple(r.tobytes() for r in rings)
        cached = self._front_cache
        if cached is not None and cached[0] == key:
            return cached[1]
        front = ring_segments(rings)
        front.flags.writeable = False  # shared by the percepts of the same front
        self._front_cache = (key, front)
        return front

    def _reject(self, rejection: Rejection) -> Rejection:
        self.rejected[rejection.reason] += 1
        self.last_rejection = rejection
        return rejection

    def age_s(self, now_s: float) -> float:
        return math.inf if self.latest is None else now_s - self.latest.receive_time_s

    def fresh(self, now_s: float) -> bool:
        return self.age_s(now_s) <= self.stale_after_s


def _tolist(x: Any) -> Any:
    return np.asarray(x, dtype=np.float64).tolist()


def _dumps(value: Any) -> str:
    return json.dumps(value, allow_nan=True, separators=(",", ":"))


def front_json(front: Any) -> str:
    """The ``front`` value of a datagram, encoded: a sender whose front changes seldom (a
    perimeter file) encodes it once and passes it to `datagram` as ``front_encoded``."""
    return _dumps([_tolist(r) for r in front])


def datagram(
    drone_id: str,
    seq: int,
    stamp_s: float,
    obstacles: Any,
    drones: Any,
    front: Any,
    schema: int = SCHEMA_VERSION,
    sigma_m: float | None = None,
    drone_ids: Any = None,
    front_encoded: str | None = None,
) -> bytes:
    """Encode one schema-1 datagram: the one encoder of every sender (the live world, tools,
    tests). Compact JSON (no spaces), as it goes on the wire in one UDP datagram. The optional
    keys are written only when given, so a datagram without them is what it always was.
    ``front_encoded`` (`front_json` of the front) replaces the encoding of ``front``; the
    bytes are the same either way (json.dumps of the whole object, key by key)."""
    head = {
        "schema": schema, "drone_id": drone_id, "seq": seq, "stamp_s": stamp_s,
        "obstacles": _tolist(obstacles) if len(obstacles) else [],
        "drones": _tolist(drones) if len(drones) else [],
    }
    tail: dict[str, Any] = {}
    if sigma_m is not None:
        tail["sigma_m"] = sigma_m
    if drone_ids is not None:
        tail["drone_ids"] = [int(x) for x in drone_ids]
    fr = front_json(front) if front_encoded is None else front_encoded
    text = _dumps(head)[:-1] + ',"front":' + fr + (("," + _dumps(tail)[1:]) if tail else "}")
    return text.encode("utf-8")
