"""Mission files (TOML) -> a validated, frozen ``Mission``.

Every problem is a ``MissionError`` that names the file, the line (when it can be found), the
dotted key and the reason. Unknown keys are errors: a typo must not silently fall back to a
default. Positions are ``[north_m, east_m]`` in the local frame unless the key ends in ``_geo``
(``[lat_deg, lon_deg]``, which needs ``[frame] origin``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import Polygon

from companion.core import PlannerParams, RewardParams
from companion.core.coverage import CoverageParams
from companion.core.safe import SafeParams
from companion.core.safety import SafetyParams
from companion.core.tracking import TrackerParams
from companion.frames import GeoPoint, LocalFrame
from companion.wire.bringup import ABORT_AFTER_S

T = TypeVar("T")
Point = tuple[float, float]


class MissionError(ValueError):
    """A mission file problem: ``file:line: key: reason``."""

    def __init__(self, path: str, key: str, reason: str, line: int | None = None) -> None:
        self.path, self.key, self.reason, self.line = path, key, reason, line
        where = f"{path}:{line}" if line else path
        super().__init__(f"{where}: {key}: {reason}")


@dataclass(frozen=True, slots=True)
class FireMotion:
    kind: str = "static"  # "static" | "drift" | "expand"
    velocity_m_s: Point = (0.0, 0.0)  # drift, (north, east)
    rate_m_s: float = 0.0  # expand: outward speed of the front
    start_s: float = 0.0
    stop_s: float = math.inf


@dataclass(frozen=True, slots=True)
class Fire:
    safety_margin_m: float  # R_s
    rings: tuple[tuple[Point, ...], ...]  # local NED, each ring closed implicitly
    motion: FireMotion
    source: str  # "polygon" or the GeoJSON file name


@dataclass(frozen=True, slots=True)
class RandomObstacles:
    count: int
    region_min: Point
    region_max: Point


@dataclass(frozen=True, slots=True)
class Obstacles:
    clearance_m: float  # R_o = d_c = r_c
    collision_radius_m: float
    mobile: bool
    points: tuple[Point, ...]
    random: RandomObstacles | None
    #: The obstacles' speed bound, for the safe variant's tracking and prediction. No fixed
    #: default: it follows the grid (``default_max_speed_m_s``).
    max_speed_m_s: float = field(default=0.0, kw_only=True)
    #: Their acceleration bound; None (the default): unbounded, as the random walk's.
    max_accel_m_s2: float | None = field(default=None, kw_only=True)

    @property
    def count(self) -> int:
        """How many obstacles an episode has: the listed and the random ones."""
        return len(self.points) + (self.random.count if self.random else 0)

    @staticmethod
    def default_max_speed_m_s(mobile: bool, step_m: float, decision_period_s: float) -> float:
        """Mobile obstacles walk one grid step per decision period (docs/paper.md, G20);
        static ones do not move."""
        return step_m / decision_period_s if mobile else 0.0


@dataclass(frozen=True, slots=True)
class Safe:
    """The safe variant's own keys (``[safe]``, docs/safe-planner.md); the paper variant
    ignores them."""

    #: k: margin = k * sigma of the perception. 3: a fixed offset per obstacle persists all
    #: episode, so it must be covered with high confidence (docs/safe-planner.md, measured).
    margin_sigmas: float = 3.0
    margin_m: float = 0.0  # a fixed margin on top of the collision radius
    gate_sigmas: float = 3.0  # association gate, in sigmas of the noise (per-step noise)
    forget_after_decisions: int = 3  # a track unseen this many decision periods is dropped
    #: No fixed default: the mission's obstacle count plus four (``default_track_capacity``).
    track_capacity: int = field(default=0, kw_only=True)
    spread: bool = True  # spread along the front once in the zone
    lookahead_steps: float = 2.0  # arc of front aimed at per decision while spreading
    goal_search_cells: int = 1  # cells around the aim point considered for the goal
    settle_span_steps: int = 3  # at the middle: cells up to this many steps of arc either side
    aim_weight: float = 0.05  # there: distance to the front + this x distance to the middle
    #: How long a move's clearance must hold (s); None: one decision period, the engine's
    #: ideal moves. Onboard a move lasts longer: the next decision can wait up to
    #: ``stale_after_s`` more for a datagram, and the vehicle takes time to turn
    #: (docs/safe-planner.md).
    horizon_s: float | None = field(default=None, kw_only=True)
    #: The perception sends every obstacle within its range (the simulated worlds do; a real
    #: sensor only if its detection within range is certain): where nothing was in view is
    #: then clear ground (docs/safe-planner.md). Used only with obstacles that do not move.
    complete_view: bool = field(default=False, kw_only=True)
    #: What the safe variant's planner learns from the obstacles: "paper", eq 4's f2;
    #: "depth", log(1 + f2) (docs/safe-planner.md, "The obstacle term").
    obstacle_term: str = field(default="paper", kw_only=True)

    @staticmethod
    def default_track_capacity(obstacle_count: int) -> int:
        """Room for every obstacle and two more (a spare while tracks swap or are about to
        be forgotten); at least 8, for a feed with more points than the mission lists."""
        return max(8, obstacle_count + 2)


@dataclass(frozen=True, slots=True)
class Drone:
    id: str
    start: Point
    system_id: int


@dataclass(frozen=True, slots=True)
class Geofence:
    min_ne: Point
    max_ne: Point
    max_alt_m: float

    def contains(self, north_m: float, east_m: float) -> bool:
        return (
            self.min_ne[0] <= north_m <= self.max_ne[0]
            and self.min_ne[1] <= east_m <= self.max_ne[1]
        )

    def clamp(self, north_m: float, east_m: float) -> Point:
        return (
            min(max(north_m, self.min_ne[0]), self.max_ne[0]),
            min(max(east_m, self.min_ne[1]), self.max_ne[1]),
        )


@dataclass(frozen=True, slots=True)
class Companion:
    """Onboard behaviour around the planner: product decisions the paper leaves open."""

    setpoint_rate_hz: float = 20.0
    stale_after_s: float = 1.0
    #: No fixed default: it follows the grid (``default_arrival_tolerance_m``).
    arrival_tolerance_m: float = field(kw_only=True)
    component_id: int = 191
    link_timeout_s: float = 3.0
    #: How long a transient may last before the companion gives up (bring-up fails, or in
    #: flight the end action is commanded): the vehicle link down, perception stale or
    #: invalid, a bring-up command lost or refused again and again. Shorter ones are held
    #: through (the last safe setpoint streamed) and the flight resumes when they clear.
    abort_after_s: float = ABORT_AFTER_S
    monitor_s: float = 10.0  # hold over the zone this long once settled, then end_action
    end_action: str = "land"  # "land" | "return"
    on_signal: str = "land"  # what SIGINT/SIGTERM does after holding: "land" | "return"
    retake_control: bool = False  # take the vehicle back after a pilot changed its mode
    settle_decisions: int = 5  # decisions in the zone (and of its view) before "settled"
    perception_port_base: int = 15540  # drone i listens on base + i by default

    @staticmethod
    def default_arrival_tolerance_m(step_m: float) -> float:
        """A quarter of the grid step, at most 0.5 m: the default every mission without
        ``arrival_tolerance_m`` has flown (0.25 m on the 1 m grids of the figures)."""
        return min(0.5, step_m / 4)


@dataclass(frozen=True, slots=True)
class VehicleSpec:
    max_speed_m_s: float = 5.0
    max_accel_m_s2: float = 3.0
    max_climb_m_s: float = 2.0


@dataclass(frozen=True, slots=True)
class ObstacleSensor:
    """The simulated obstacle sensor of every mock vehicle (``[world.obstacle_sensor]``,
    docs/sim-sensors.md): what sim-vehicle's OBSTACLE_DISTANCE reports. The companion reads
    the message's own fields, not these."""

    min_distance_m: float = 0.2
    max_distance_m: float = 12.0
    fov_deg: float = 360.0  # horizontal field of view, centred on the vehicle's front
    increment_deg: float = 5.0  # sector width; fov_deg / increment_deg sectors, at most 72
    noise_sigma_m: float = 0.05  # range noise, one seeded draw per sector per scan
    rate_hz: float = 10.0  # PX4 and ArduPilot drop a sensor silent for 0.5 s
    frame: str = "body_frd"  # "body_frd" | "local_ned": the message's frame field
    sees_drones: bool = False  # other drones reflect too (discs of sensors.DRONE_RADIUS_M)

    @property
    def sectors(self) -> int:
        return round(self.fov_deg / self.increment_deg)


#: OBSTACLE_DISTANCE carries 72 sectors, distances in uint16 cm (max_distance + 1 must fit).
OBSTACLE_DISTANCE_SECTORS = 72
OBSTACLE_DISTANCE_MAX_M = 655.33


@dataclass(frozen=True, slots=True)
class Adsb:
    """An ADS-B aircraft crossing the area in a straight line (``[world.adsb]``,
    docs/sim-sensors.md)."""

    start: Point  # [north_m, east_m] at start_s, mission frame
    heading_deg: float = 90.0  # course over ground, clockwise from north
    speed_m_s: float = 50.0
    altitude_m: float = 150.0  # above the mission origin
    climb_m_s: float = 0.0
    start_s: float = 0.0  # sim time it starts to be heard
    icao_address: int = 0xADF7C8  # 24 bits
    callsign: str = "TANKER12"  # at most 8 characters
    squawk: int = 1200


@dataclass(frozen=True, slots=True)
class World:
    perception_rate_hz: float = 10.0
    sensor_radius_m: float = 5.0  # front coverage: front within this radius of a drone
    #: What the simulated world gives a ``--perception sensors`` companion (sim-vehicle).
    obstacle_sensor: ObstacleSensor = field(default_factory=ObstacleSensor)
    adsb: Adsb | None = None


@dataclass(frozen=True, slots=True)
class Sensors:
    """``[sensors]``: the rules of the onboard perception sources (``--perception sensors``,
    docs/perception.md "Sensor sources"). Each source's staleness is its own."""

    observation_rate_hz: float = 10.0  # how often the sources are composed into an observation
    peer_stale_s: float = 2.0  # a peer silent this long leaves the observation
    #: A peer fix implying a faster horizontal speed than this is a jump: dropped.
    peer_max_speed_m_s: float = 40.0
    obstacle_memory_s: float = 1.0  # an obstacle point not seen again fades after this
    #: The vehicle has an obstacle sensor (OBSTACLE_DISTANCE / DISTANCE_SENSOR): its silence
    #: for ``obstacle_stale_s`` makes the observation stale.
    obstacle_sensor: bool = True
    obstacle_stale_s: float = 1.0
    pose_stale_s: float = 1.0  # the vehicle's own position older than this places no point
    adsb_clearance_m: float = 30.0  # an aircraft inside the window keeps drones this far
    adsb_horizontal_m: float = 2000.0  # the window: horizontal distance from this vehicle
    adsb_vertical_m: float = 300.0  # and altitude difference
    adsb_stale_s: float = 5.0  # an aircraft not heard for this long is gone
    fire_check_s: float = 1.0  # how often the perimeter file is checked for a change
    #: A perimeter file older than this (since its last good update) is stale; inf: never.
    fire_stale_s: float = math.inf


@dataclass(frozen=True, slots=True)
class Noise:
    variance_m2: float = 0.0
    model: str = "static"  # "static" | "per_step"


@dataclass(frozen=True, slots=True)
class Mission:
    path: str
    name: str
    seed: int
    max_steps: int
    decision_period_s: float
    altitude_m: float
    settle_steps: int
    origin: GeoPoint | None
    step_m: float
    planner: PlannerParams
    noise: Noise
    fire: Fire
    obstacles: Obstacles
    drones: tuple[Drone, ...]
    geofence: Geofence
    companion: Companion
    vehicle: VehicleSpec
    world: World
    comment: str = field(default="")
    safe: Safe = field(default_factory=lambda: Safe(track_capacity=8))
    sensors: Sensors = field(default_factory=Sensors)

    def drone(self, drone_id: str) -> Drone:
        for d in self.drones:
            if d.id == drone_id:
                return d
        ids = [d.id for d in self.drones]
        raise KeyError(f"{self.path}: no drone {drone_id!r}; drones are {ids}")

    def drone_index(self, drone_id: str) -> int:
        return self.drones.index(self.drone(drone_id))

    @property
    def frame(self) -> LocalFrame | None:
        return None if self.origin is None else LocalFrame(self.origin)

    @property
    def variant(self) -> str:
        return self.planner.variant

    def perception_range_m(self, case: str | None = None) -> float:
        """How far a drone perceives obstacles and drones: everything in case I; in case II
        what lies within the sensing range of any cell the planner evaluates (its own and
        one step further), the range the live world sends (docs/perception.md)."""
        p = self.planner
        if (case or p.reward.case) == "I":
            return math.inf
        return p.reward.sensing_range_m + 2.0 * p.step_m

    def fire_segments(self) -> NDArray[np.float64]:
        from companion.core import ring_segments

        return ring_segments([np.asarray(r) for r in self.fire.rings])

    def summary(self) -> str:
        obstacles = (
            f"{self.obstacles.random.count} random" if self.obstacles.random else
            str(len(self.obstacles.points))
        )
        geo = "geodetic" if self.origin else "local"
        return (
            f"{self.name}: {len(self.drones)} drones, {obstacles} "
            f"{'mobile' if self.obstacles.mobile else 'static'} obstacles, "
            f"fire {self.fire.motion.kind} ({len(self.fire.rings)} ring(s)), "
            f"case {self.planner.reward.case}, sigma^2 {self.noise.variance_m2:g} m^2, "
            f"step {self.step_m:g} m, {geo} frame"
        )


def _defaults(cls: type) -> dict[str, Any]:
    """Each field's default, read from the dataclass: the one home of a key's default (the
    loader writes none of its own, except those that follow other keys)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            out[f.name] = f.default_factory()
    return out


# --- parsing helpers ------------------------------------------------------------------------


class _Reader:
    """Reads one table, remembering which keys were consumed so leftovers are errors."""

    def __init__(self, ctx: _Ctx, table: Mapping[str, Any], prefix: str) -> None:
        self.ctx, self.table, self.prefix = ctx, table, prefix
        self.used: set[str] = set()
        self.asked: set[str] = set()  # every key this table accepts, for the error message

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def fail(self, name: str, reason: str) -> MissionError:
        return self.ctx.error(self.key(name), reason)

    def has(self, name: str) -> bool:
        self.asked.add(name)
        return name in self.table

    def raw(self, name: str) -> Any:
        self.used.add(name)
        self.asked.add(name)
        return self.table[name]

    def get(self, name: str, conv: Callable[[_Reader, str, Any], T], default: T | None = None) -> T:
        self.asked.add(name)
        if name not in self.table:
            if default is None:
                raise self.fail(name, "missing (required)")
            return default
        self.used.add(name)
        return conv(self, name, self.table[name])

    def opt(self, name: str, conv: Callable[[_Reader, str, Any], T]) -> T | None:
        self.asked.add(name)
        if name not in self.table:
            return None
        self.used.add(name)
        return conv(self, name, self.table[name])

    def sub(self, name: str) -> _Reader:
        value = self.table.get(name, {})
        self.used.add(name)
        self.asked.add(name)
        if not isinstance(value, dict):
            raise self.fail(name, f"expected a table, got {type(value).__name__}")
        return _Reader(self.ctx, value, self.key(name))

    def done(self) -> None:
        extra = sorted(set(self.table) - self.used)
        if extra:
            known = ", ".join(sorted(self.asked)) or "none"
            raise self.fail(extra[0], f"unknown key (accepted here: {known})")


@dataclass
class _Ctx:
    path: str
    text: str

    def error(self, key: str, reason: str) -> MissionError:
        return MissionError(self.path, key, reason, _locate(self.text, key))


# One component of a TOML key: bare, or quoted (a study's labels and dotted names).
_KEY_PART = r"""(?:[\w-]+|"[^"]*"|'[^']*')"""
_DOTTED = rf"{_KEY_PART}(?:\s*\.\s*{_KEY_PART})*"


def _key_parts(dotted: str) -> list[str]:
    return [p.strip("\"'") for p in re.findall(_KEY_PART, dotted)]


def _locate(text: str, key: str) -> int | None:
    """Best-effort line of a dotted key (``drones[1].start``, ``axis.layout[1].set.noise``)
    in the TOML text: the line that sets it (or the value holding it), else its table's
    header. ``[i]`` after an array of tables picks its i-th element."""
    target: list[str] = []
    wanted: dict[int, int] = {}  # position in target -> wanted element of that array
    for p in re.findall(r"[^.\[\]]+|\[\d+\]", key):
        if p.startswith("["):
            if target:
                wanted[len(target) - 1] = int(p[1:-1])
        else:
            target.append(p)
    element: dict[tuple[str, ...], int] = {}  # current element of each array of tables
    section: list[str] = []

    def at_wanted_elements(path: list[str]) -> bool:
        return all(element.get(tuple(path[: i + 1]), 0) == wanted.get(i, 0)
                   for i in range(len(path)))

    best: int | None = None
    for lineno, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        m = re.match(rf"^\[\[\s*({_DOTTED})\s*\]\]", s) or re.match(rf"^\[\s*({_DOTTED})\s*\]", s)
        if m:
            section = _key_parts(m.group(1))
            if s.startswith("[["):
                here = tuple(section)
                element[here] = element.get(here, -1) + 1
                for inner in [k for k in element if len(k) > len(here) and k[: len(here)] == here]:
                    del element[inner]  # a new element starts its own inner arrays
            ok = section == target[: len(section)] and at_wanted_elements(section)
            if ok and best is None and len(section) == len(target):
                best = lineno
            continue
        m = re.match(rf"^({_DOTTED})\s*=", s)
        if m and section == target[: len(section)] and at_wanted_elements(section):
            parts, rest = _key_parts(m.group(1)), target[len(section):]
            if rest and parts[: len(rest)] == rest[: len(parts)]:
                return lineno
    return best


def _num(r: _Reader, name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise r.fail(name, f"expected a number, got {type(v).__name__} {v!r}")
    if not math.isfinite(v):
        raise r.fail(name, f"must be finite, got {v!r}")
    return float(v)


def _pos(r: _Reader, name: str, v: Any) -> float:
    x = _num(r, name, v)
    if x <= 0:
        raise r.fail(name, f"must be > 0, got {x:g}")
    return x


def _nonneg(r: _Reader, name: str, v: Any) -> float:
    x = _num(r, name, v)
    if x < 0:
        raise r.fail(name, f"must be >= 0, got {x:g}")
    return x


def _prob(r: _Reader, name: str, v: Any) -> float:
    x = _num(r, name, v)
    if not 0.0 <= x <= 1.0:
        raise r.fail(name, f"must be in [0, 1], got {x:g}")
    return x


def _int(r: _Reader, name: str, v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise r.fail(name, f"expected an integer, got {type(v).__name__} {v!r}")
    return v


def _posint(r: _Reader, name: str, v: Any) -> int:
    x = _int(r, name, v)
    if x <= 0:
        raise r.fail(name, f"must be > 0, got {x}")
    return x


def _nonnegint(r: _Reader, name: str, v: Any) -> int:
    x = _int(r, name, v)
    if x < 0:
        raise r.fail(name, f"must be >= 0, got {x}")
    return x


def _str(r: _Reader, name: str, v: Any) -> str:
    if not isinstance(v, str):
        raise r.fail(name, f"expected a string, got {type(v).__name__} {v!r}")
    return v


def _bool(r: _Reader, name: str, v: Any) -> bool:
    if not isinstance(v, bool):
        raise r.fail(name, f"expected true or false, got {v!r}")
    return v


def _choice(*options: str) -> Callable[[_Reader, str, Any], str]:
    def conv(r: _Reader, name: str, v: Any) -> str:
        s = _str(r, name, v)
        if s not in options:
            raise r.fail(name, f"must be one of {', '.join(map(repr, options))}, got {s!r}")
        return s

    return conv


def _pair(r: _Reader, name: str, v: Any) -> Point:
    if not isinstance(v, list) or len(v) != 2:
        raise r.fail(name, f"expected a pair [north_m, east_m], got {v!r}")
    return (_num(r, name, v[0]), _num(r, name, v[1]))


def _pairs(r: _Reader, name: str, v: Any) -> tuple[Point, ...]:
    if not isinstance(v, list):
        raise r.fail(name, f"expected a list of [north_m, east_m] pairs, got {v!r}")
    return tuple(_pair(r, f"{name}[{i}]", p) for i, p in enumerate(v))


def _ring(r: _Reader, name: str, pts: tuple[Point, ...]) -> tuple[Point, ...]:
    if len(pts) >= 2 and pts[0] == pts[-1]:
        pts = pts[:-1]
    if len(pts) < 3:
        raise r.fail(name, f"a polygon needs at least 3 distinct points, got {len(pts)}")
    poly = Polygon(pts)
    if not poly.is_valid or not shapely.is_simple(poly.exterior):
        raise r.fail(name, "polygon is self-intersecting (or degenerate)")
    return pts


def _geo_to_local(r: _Reader, name: str, frame: LocalFrame | None, v: Any) -> Point:
    if frame is None:
        raise r.fail(name, "a _geo position needs [frame] origin")
    lat, lon = _pair(r, name, v)
    ne = frame.latlon_to_ne(lat, lon)
    return (float(ne[0]), float(ne[1]))


class GeoJsonError(ValueError):
    """A GeoJSON perimeter that is not one: ``reason`` is a short code (``json``, ``rings``,
    ``none``, ``non_finite``), ``detail`` the readable part."""

    def __init__(self, reason: str, detail: str, sep: str = ": ") -> None:
        super().__init__(detail)
        self.reason, self.detail, self.sep = reason, detail, sep


def geojson_outer_rings(doc: Any) -> list[tuple[str, NDArray[np.float64]]]:
    """The outer ring of every Polygon and MultiPolygon part of a GeoJSON document (a
    FeatureCollection, a Feature or a bare geometry), as (where in the file, (N, >=2) array
    of [lon, lat, ...]). The one reader of perimeter files: the mission's fire and the
    onboard fire source (companion.sources.fire) both use it."""
    geoms: list[tuple[str, Any]] = []  # (where in the file, polygon coordinates)
    features = doc.get("features", [doc]) if isinstance(doc, dict) else []
    if not isinstance(features, list):
        raise GeoJsonError("json", "\"features\" is not a list")
    for k, feat in enumerate(features):
        geom = feat.get("geometry", feat) if isinstance(feat, dict) else None
        if not isinstance(geom, dict):
            continue
        kind = geom.get("type")
        if kind not in ("Polygon", "MultiPolygon"):
            continue
        where = f"feature {k} {kind}"
        if "coordinates" not in geom:
            raise GeoJsonError("rings", f"{where} has no \"coordinates\"")
        coords = geom["coordinates"]
        if not isinstance(coords, list):
            raise GeoJsonError("rings", f"{where} \"coordinates\" is not a list")
        if kind == "Polygon":
            geoms.append((where, coords))
        else:
            geoms.extend((f"{where} polygon {j}", poly) for j, poly in enumerate(coords))
    if not geoms:
        raise GeoJsonError("none", "holds no Polygon or MultiPolygon", sep=" ")
    out = []
    for where, poly in geoms:
        try:
            outer = np.asarray(poly[0], dtype=np.float64)  # GeoJSON: [lon, lat]
        except (TypeError, ValueError, IndexError, KeyError):
            outer = np.empty(0)
        if outer.ndim != 2 or outer.shape[1] < 2:
            raise GeoJsonError("rings", f"{where} \"coordinates\": expected a list of "
                                        "rings of [lon, lat] positions")
        if not np.all(np.isfinite(outer[:, :2])):
            raise GeoJsonError("non_finite", f"{where}: coordinates must be finite")
        out.append((where, outer))
    return out


def _geojson_rings(
    r: _Reader, name: str, path: Path, frame: LocalFrame | None
) -> list[list[Point]]:
    if frame is None:
        raise r.fail(name, "a GeoJSON fire needs [frame] origin")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise r.fail(name, f"cannot read {path.name}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise r.fail(name, f"{path.name} is not JSON: {exc}") from None
    except UnicodeDecodeError:
        raise r.fail(name, f"{path.name} is not UTF-8 text") from None
    try:
        outers = geojson_outer_rings(doc)
    except GeoJsonError as exc:
        raise r.fail(name, f"{path.name}{exc.sep}{exc.detail}") from None
    rings = []
    for _where, outer in outers:
        ne = frame.latlon_to_ne(outer[:, 1], outer[:, 0])
        rings.append([(float(a), float(b)) for a, b in ne])
    return rings


# --- the loader -----------------------------------------------------------------------------


def read_text(path: Path) -> str:
    """A mission file's text (or a study file's, tools.study); a file that cannot be read is
    a MissionError naming it."""
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise MissionError(str(path), "(file)", f"cannot read: {exc.strerror}") from None


def parse_toml(text: str, path: str) -> dict[str, Any]:
    """TOML text -> tables; a syntax error is a MissionError naming its line."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise MissionError(path, "(syntax)", str(exc), int(m.group(1)) if m else None) from None


def load(path: str | Path) -> Mission:
    p = Path(path)
    return loads(read_text(p), str(p), base_dir=p.parent)


def loads(text: str, path: str = "<mission>", base_dir: Path | None = None) -> Mission:
    data = parse_toml(text, path)
    ctx = _Ctx(path, text)
    root = _Reader(ctx, data, "")
    base = base_dir or Path(".")
    planner_d, reward_d = _defaults(PlannerParams), _defaults(RewardParams)

    m = root.sub("mission")
    name = m.get("name", _str)
    seed = m.get("seed", _int, 0)
    max_steps = m.get("max_steps", _posint, 500)
    period = m.get("decision_period_s", _pos, 1.0)
    altitude = m.get("altitude_m", _pos, 10.0)
    settle = m.get("settle_steps", _posint, 1)
    comment = m.get("comment", _str, "")
    m.done()

    fr = root.sub("frame")
    origin = None
    if fr.has("origin"):
        o = fr.sub("origin")
        lat = o.get("lat_deg", _num)
        lon = o.get("lon_deg", _num)
        if not -90 <= lat <= 90:
            raise o.fail("lat_deg", f"must be in [-90, 90], got {lat:g}")
        if not -180 <= lon <= 180:
            raise o.fail("lon_deg", f"must be in [-180, 180], got {lon:g}")
        origin = GeoPoint(lat, lon, o.get("alt_amsl_m", _num, 0.0))
        o.done()
    fr.done()
    frame = None if origin is None else LocalFrame(origin)

    g = root.sub("grid")
    step_m = g.get("step_m", _pos, planner_d["step_m"])
    g.done()

    ob = root.sub("obstacles")
    clearance = ob.get("clearance_m", _pos, reward_d["clearance_m"])
    collision_radius = ob.get("collision_radius_m", _pos, clearance / 2.0)
    mobile = ob.get("mobile", _bool, False)
    points = ob.get("points", _pairs, ())
    if ob.has("points_geo"):
        raw = ob.raw("points_geo")
        if not isinstance(raw, list):
            raise ob.fail("points_geo", "expected a list of [lat_deg, lon_deg] pairs")
        points = points + tuple(
            _geo_to_local(ob, f"points_geo[{i}]", frame, v) for i, v in enumerate(raw)
        )
    max_speed = ob.opt("max_speed_m_s", _nonneg)
    max_accel = ob.opt("max_accel_m_s2", _pos)
    rnd = None
    if ob.has("random"):
        rr = ob.sub("random")
        count = rr.get("count", _posint)
        region = rr.get("region", _pairs)
        if len(region) != 2 or not all(region[0][k] < region[1][k] for k in (0, 1)):
            raise rr.fail("region", "expected [[north_min, east_min], [north_max, east_max]]")
        rnd = RandomObstacles(count, region[0], region[1])
        rr.done()
    ob.done()
    if max_speed is None:
        max_speed = Obstacles.default_max_speed_m_s(mobile, step_m, period)
    obstacles = Obstacles(clearance, collision_radius, mobile, points, rnd,
                          max_speed_m_s=max_speed, max_accel_m_s2=max_accel)

    pl = root.sub("planner")
    case = pl.get("case", _choice("I", "II"), reward_d["case"])
    sensing = pl.get("sensing_range_m", _pos, clearance)
    alpha = pl.get("alpha", _prob, planner_d["alpha"])
    p0 = pl.get("p0", _prob, planner_d["p0"])
    t1 = pl.opt("T1", _num)
    t2 = pl.opt("T2", _num)
    dp = pl.get("dp", _prob, planner_d["dp"])
    weights: tuple[float, float, float] = reward_d["weights"]
    if pl.has("weights"):
        w = pl.raw("weights")
        if not isinstance(w, list) or len(w) != 3:
            raise pl.fail("weights", f"expected three numbers [a1, a2, a3], got {w!r}")
        weights = (
            _num(pl, "weights", w[0]), _num(pl, "weights", w[1]), _num(pl, "weights", w[2])
        )
    rate = pl.get("rate_m", _pos, clearance)
    variant = pl.get("variant", _choice("paper", "safe"), planner_d["variant"])
    pl.done()
    if t1 is not None and t1 <= 0:
        raise ctx.error("planner.T1", f"must be > 0, got {t1:g}")
    if t2 is not None and t2 >= 0:
        raise ctx.error("planner.T2", f"must be < 0, got {t2:g}")

    nz = root.sub("noise")
    noise_d = _defaults(Noise)
    noise = Noise(nz.get("variance_m2", _nonneg, noise_d["variance_m2"]),
                  nz.get("model", _choice("static", "per_step"), noise_d["model"]))
    nz.done()

    fi = root.sub("fire")
    margin = fi.get("safety_margin_m", _pos, reward_d["safety_margin_m"])
    rings: list[tuple[Point, ...]] = []
    source = "polygon"
    if fi.has("polygon"):
        raw = fi.raw("polygon")
        # One ring [[n, e], ...] or several [[[n, e], ...], ...].
        many = isinstance(raw, list) and raw and isinstance(raw[0], list) and raw[0] and \
            isinstance(raw[0][0], list)
        if many:
            for i, ring in enumerate(raw):
                rings.append(_ring(fi, f"polygon[{i}]", _pairs(fi, f"polygon[{i}]", ring)))
        else:
            rings.append(_ring(fi, "polygon", _pairs(fi, "polygon", raw)))
    if fi.has("polygon_geo"):
        raw = fi.raw("polygon_geo")
        if not isinstance(raw, list):
            raise fi.fail("polygon_geo", "expected a list of [lat_deg, lon_deg] pairs")
        pts = tuple(_geo_to_local(fi, f"polygon_geo[{i}]", frame, v) for i, v in enumerate(raw))
        rings.append(_ring(fi, "polygon_geo", pts))
    if fi.has("geojson"):
        fname = fi.get("geojson", _str)
        source = fname
        for i, ring in enumerate(_geojson_rings(fi, "geojson", base / fname, frame)):
            rings.append(_ring(fi, f"geojson ring {i}", tuple(ring)))
    if not rings:
        raise fi.fail("polygon", "missing: give polygon, polygon_geo or geojson")
    motion = FireMotion()
    if fi.has("motion"):
        mo = fi.sub("motion")
        motion_d = _defaults(FireMotion)
        motion = FireMotion(
            kind=mo.get("kind", _choice("static", "drift", "expand"), motion_d["kind"]),
            velocity_m_s=mo.get("velocity_m_s", _pair, motion_d["velocity_m_s"]),
            rate_m_s=mo.get("rate_m_s", _num, motion_d["rate_m_s"]),
            start_s=mo.get("start_s", _nonneg, motion_d["start_s"]),
            stop_s=mo.get("stop_s", _pos, motion_d["stop_s"]),
        )
        mo.done()
    fi.done()
    fire = Fire(margin, tuple(rings), motion, source)

    raw_drones = data.get("drones")
    root.used.add("drones")
    root.asked.add("drones")
    if not isinstance(raw_drones, list) or not raw_drones:
        raise ctx.error("drones", "missing: at least one [[drones]] table is required")
    drones: list[Drone] = []
    start_keys: list[str] = []  # "start" or "start_geo", so that errors name the file's key
    for i, td in enumerate(raw_drones):
        if not isinstance(td, dict):
            raise ctx.error(f"drones[{i}]", "expected a table")
        dr = _Reader(ctx, td, f"drones[{i}]")
        did = dr.get("id", _str)
        start_key = "start_geo" if dr.has("start_geo") else "start"
        if start_key == "start_geo":
            start = _geo_to_local(dr, "start_geo", frame, dr.raw("start_geo"))
        else:
            start = dr.get("start", _pair)
        sysid = dr.get("system_id", _posint, i + 1)
        if sysid > 255:
            raise dr.fail("system_id", f"must be 1..255, got {sysid}")
        dr.done()
        if any(d.id == did for d in drones):
            raise dr.fail("id", f"duplicate drone id {did!r}")
        if any(d.system_id == sysid for d in drones):
            raise dr.fail("system_id", f"duplicate system id {sysid}")
        for j, o in enumerate(points):
            if math.dist(start, o) < collision_radius:
                raise dr.fail(
                    start_key,
                    f"starts inside obstacle {j} at {o} (within collision radius "
                    f"{collision_radius:g} m)",
                )
        drones.append(Drone(did, start, sysid))
        start_keys.append(start_key)

    co = root.sub("companion")
    companion_d = _defaults(Companion)
    companion = Companion(
        setpoint_rate_hz=co.get("setpoint_rate_hz", _pos, companion_d["setpoint_rate_hz"]),
        stale_after_s=co.get("stale_after_s", _pos, companion_d["stale_after_s"]),
        arrival_tolerance_m=co.get("arrival_tolerance_m", _pos,
                                   Companion.default_arrival_tolerance_m(step_m)),
        component_id=co.get("component_id", _posint, companion_d["component_id"]),
        link_timeout_s=co.get("link_timeout_s", _pos, companion_d["link_timeout_s"]),
        abort_after_s=co.get("abort_after_s", _pos, companion_d["abort_after_s"]),
        monitor_s=co.get("monitor_s", _nonneg, companion_d["monitor_s"]),
        end_action=co.get("end_action", _choice("land", "return"), companion_d["end_action"]),
        on_signal=co.get("on_signal", _choice("land", "return"), companion_d["on_signal"]),
        retake_control=co.get("retake_control", _bool, companion_d["retake_control"]),
        settle_decisions=co.get("settle_decisions", _posint, companion_d["settle_decisions"]),
        perception_port_base=co.get("perception_port_base", _posint,
                                    companion_d["perception_port_base"]),
    )
    co.done()
    if companion.setpoint_rate_hz < 5.0:
        raise ctx.error("companion.setpoint_rate_hz", "must be >= 5 Hz (PX4 needs > 2 Hz)")

    ve = root.sub("vehicle")
    vehicle_d = _defaults(VehicleSpec)
    vehicle = VehicleSpec(
        max_speed_m_s=ve.get("max_speed_m_s", _pos, vehicle_d["max_speed_m_s"]),
        max_accel_m_s2=ve.get("max_accel_m_s2", _pos, vehicle_d["max_accel_m_s2"]),
        max_climb_m_s=ve.get("max_climb_m_s", _pos, vehicle_d["max_climb_m_s"]),
    )
    ve.done()

    sa = root.sub("safe")
    safe_d = _defaults(Safe)
    safe = Safe(
        margin_sigmas=sa.get("margin_sigmas", _nonneg, safe_d["margin_sigmas"]),
        margin_m=sa.get("margin_m", _nonneg, safe_d["margin_m"]),
        gate_sigmas=sa.get("gate_sigmas", _pos, safe_d["gate_sigmas"]),
        forget_after_decisions=sa.get("forget_after_decisions", _posint,
                                      safe_d["forget_after_decisions"]),
        track_capacity=sa.get("track_capacity", _posint,
                              Safe.default_track_capacity(obstacles.count)),
        spread=sa.get("spread", _bool, safe_d["spread"]),
        lookahead_steps=sa.get("lookahead_steps", _pos, safe_d["lookahead_steps"]),
        goal_search_cells=sa.get("goal_search_cells", _nonnegint, safe_d["goal_search_cells"]),
        settle_span_steps=sa.get("settle_span_steps", _nonnegint, safe_d["settle_span_steps"]),
        aim_weight=sa.get("aim_weight", _nonneg, safe_d["aim_weight"]),
        horizon_s=sa.opt("horizon_s", _pos),
        complete_view=sa.get("complete_view", _bool, False),
        obstacle_term=sa.get("obstacle_term", _choice("paper", "depth"), "paper"),
    )
    sa.done()

    se = root.sub("sensors")
    sensors_d = _defaults(Sensors)
    sensors = Sensors(**{
        name: se.get(name, _bool if isinstance(default, bool) else _pos, default)
        for name, default in sensors_d.items()
    })
    se.done()

    wo = root.sub("world")
    world_d = _defaults(World)
    world = World(
        perception_rate_hz=wo.get("perception_rate_hz", _pos, world_d["perception_rate_hz"]),
        sensor_radius_m=wo.get("sensor_radius_m", _pos, world_d["sensor_radius_m"]),
        obstacle_sensor=_obstacle_sensor(wo.sub("obstacle_sensor")),
        adsb=_adsb(wo.sub("adsb")) if wo.has("adsb") else None,
    )
    wo.done()

    # Mission area: everything named in the file, with a margin of 20 steps; the default fence.
    pts = [p for ring in rings for p in ring] + list(points) + [d.start for d in drones]
    if rnd:
        pts += [rnd.region_min, rnd.region_max]
    arr = np.asarray(pts)
    pad = max(20.0 * step_m, margin + clearance)
    gf = root.sub("geofence")
    fmin = gf.get("min", _pair, (float(arr[:, 0].min() - pad), float(arr[:, 1].min() - pad)))
    fmax = gf.get("max", _pair, (float(arr[:, 0].max() + pad), float(arr[:, 1].max() + pad)))
    fence_alt = gf.get("max_alt_m", _pos, max(2.0 * altitude, altitude + 10.0))
    gf.done()
    if not (fmin[0] < fmax[0] and fmin[1] < fmax[1]):
        raise ctx.error("geofence.max", "must be north and east of geofence.min")
    geofence = Geofence(fmin, fmax, fence_alt)
    if fence_alt < altitude:
        raise ctx.error("geofence.max_alt_m", f"below mission.altitude_m {altitude:g}")
    for i, d in enumerate(drones):
        if not geofence.contains(*d.start):
            raise ctx.error(f"drones[{i}].{start_keys[i]}", f"outside the geofence {fmin}..{fmax}")

    root.done()

    reward = RewardParams(
        safety_margin_m=margin,
        clearance_m=clearance,
        rate_m=rate,
        case=case,
        sensing_range_m=sensing,
        weights=weights,
        n_team=len(drones),
    )
    planner = PlannerParams(step_m=step_m, alpha=alpha, p0=p0, t1=t1, t2=t2, dp=dp, reward=reward,
                            variant=variant)
    return Mission(
        path=path, name=name, seed=seed, max_steps=max_steps, decision_period_s=period,
        altitude_m=altitude, settle_steps=settle, origin=origin, step_m=step_m, planner=planner,
        noise=noise, fire=fire, obstacles=obstacles, drones=tuple(drones), geofence=geofence,
        companion=companion, vehicle=vehicle, world=world, comment=comment, safe=safe,
        sensors=sensors,
    )


def _obstacle_sensor(se: _Reader) -> ObstacleSensor:
    d = _defaults(ObstacleSensor)
    sensor = ObstacleSensor(
        min_distance_m=se.get("min_distance_m", _nonneg, d["min_distance_m"]),
        max_distance_m=se.get("max_distance_m", _pos, d["max_distance_m"]),
        fov_deg=se.get("fov_deg", _pos, d["fov_deg"]),
        increment_deg=se.get("increment_deg", _pos, d["increment_deg"]),
        noise_sigma_m=se.get("noise_sigma_m", _nonneg, d["noise_sigma_m"]),
        rate_hz=se.get("rate_hz", _pos, d["rate_hz"]),
        frame=se.get("frame", _choice("body_frd", "local_ned"), d["frame"]),
        sees_drones=se.get("sees_drones", _bool, d["sees_drones"]),
    )
    se.done()
    if sensor.max_distance_m > OBSTACLE_DISTANCE_MAX_M:
        raise se.fail("max_distance_m", f"must be <= {OBSTACLE_DISTANCE_MAX_M:g} m "
                      "(OBSTACLE_DISTANCE: uint16 cm, max + 1 means no obstacle)")
    if sensor.min_distance_m >= sensor.max_distance_m:
        raise se.fail("min_distance_m", f"must be below max_distance_m "
                      f"{sensor.max_distance_m:g}, got {sensor.min_distance_m:g}")
    if sensor.fov_deg > 360.0:
        raise se.fail("fov_deg", f"must be <= 360, got {sensor.fov_deg:g}")
    ratio = sensor.fov_deg / sensor.increment_deg
    if abs(ratio - sensor.sectors) > 1e-6:
        raise se.fail("increment_deg", f"fov_deg {sensor.fov_deg:g} is not a whole number of "
                      f"{sensor.increment_deg:g} degree sectors")
    if not 1 <= sensor.sectors <= OBSTACLE_DISTANCE_SECTORS:
        raise se.fail("increment_deg", f"gives {sensor.sectors} sectors; OBSTACLE_DISTANCE "
                      f"carries 1..{OBSTACLE_DISTANCE_SECTORS}")
    return sensor


def _adsb(ad: _Reader) -> Adsb:
    d = _defaults(Adsb)
    adsb = Adsb(
        start=ad.get("start", _pair),
        heading_deg=ad.get("heading_deg", _num, d["heading_deg"]),
        speed_m_s=ad.get("speed_m_s", _nonneg, d["speed_m_s"]),
        altitude_m=ad.get("altitude_m", _num, d["altitude_m"]),
        climb_m_s=ad.get("climb_m_s", _num, d["climb_m_s"]),
        start_s=ad.get("start_s", _nonneg, d["start_s"]),
        icao_address=ad.get("icao_address", _nonnegint, d["icao_address"]),
        callsign=ad.get("callsign", _str, d["callsign"]),
        squawk=ad.get("squawk", _nonnegint, d["squawk"]),
    )
    ad.done()
    if adsb.icao_address >= 1 << 24:
        raise ad.fail("icao_address", f"must fit in 24 bits, got {adsb.icao_address:#x}")
    if not adsb.callsign or len(adsb.callsign) > 8 or not adsb.callsign.isascii():
        raise ad.fail("callsign", f"expected 1..8 ASCII characters, got {adsb.callsign!r}")
    if adsb.squawk > 7777 or any(c not in "01234567" for c in str(adsb.squawk)):
        raise ad.fail("squawk", f"expected four octal digits (0000..7777), got {adsb.squawk}")
    return adsb


def with_variant(mission: Mission, variant: str) -> Mission:
    """The same mission flown by another planner variant ("paper" or "safe")."""
    if variant not in ("paper", "safe"):
        raise ValueError(f"variant must be 'paper' or 'safe', got {variant!r}")
    return dataclasses.replace(
        mission, planner=dataclasses.replace(mission.planner, variant=variant))


def safe_params(mission: Mission, case: str | None = None,
                noise_model: str | None = None) -> SafeParams:
    """The safe variant's core parameters for ``mission`` (``case`` and ``noise_model``
    override the mission's, as the sweeps do): one construction for the engine, the onboard
    pilot and the replay."""
    sa = mission.safe
    ob = mission.obstacles
    period = mission.decision_period_s
    step = mission.step_m
    return SafeParams(
        safety=SafetyParams(
            collision_radius_m=ob.collision_radius_m, margin_sigmas=sa.margin_sigmas,
            margin_m=sa.margin_m, obstacle_speed_m_s=ob.max_speed_m_s,
            obstacle_accel_m_s2=ob.max_accel_m_s2,
            horizon_s=period if sa.horizon_s is None else sa.horizon_s, drone_reach_m=step),
        tracker=TrackerParams(
            capacity=sa.track_capacity, max_speed_m_s=ob.max_speed_m_s,
            independent_noise=(noise_model or mission.noise.model) == "per_step",
            gate_sigmas=sa.gate_sigmas, forget_after_s=sa.forget_after_decisions * period,
            min_window_s=period),
        coverage=CoverageParams(lookahead_m=sa.lookahead_steps * step,
                                search_cells=sa.goal_search_cells,
                                settle_span_steps=sa.settle_span_steps, aim_weight=sa.aim_weight),
        spread=sa.spread,
        drone_speed_m_s=step / period,
        view_range_m=mission.perception_range_m(case),
        complete_view=(sa.complete_view and not ob.mobile and ob.max_speed_m_s == 0.0
                       and math.isfinite(mission.perception_range_m(case))),
        obstacle_term=sa.obstacle_term,
    )
