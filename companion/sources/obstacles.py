"""Obstacle points from the vehicle's range sensors: OBSTACLE_DISTANCE and DISTANCE_SENSOR
(MAVLink common), placed in the vehicle's local NED frame from its position and yaw at the
reading's time (`companion.sources.pose`).

OBSTACLE_DISTANCE, as the message definition has it: ``distances[i]`` (cm) is the range in
the direction ``angle_offset + i * increment`` degrees, clockwise, from the vehicle's front
(``frame`` MAV_FRAME_BODY_FRD) or from north (MAV_FRAME_GLOBAL, the default, and
MAV_FRAME_LOCAL_NED); ``increment_f`` (degrees, float) replaces the integer ``increment``
when it is non-zero. UINT16_MAX: no reading for this sector (unknown / not used: an earlier
point there is kept until it fades); ``max_distance + 1`` (or more): nothing within range
(the sector is clear: its point goes). A range below ``min_distance`` is a fault: counted,
the sector left as it was.

DISTANCE_SENSOR: one ray, ``orientation`` a MAV_SENSOR_ROTATION; the eight yaw rotations
(0 forward .. 7 yaw 315) are horizontal and kept; pitch 90/270 (up, down) and the others are
not obstacles around the vehicle (counted as ``orientation``). ``covariance`` (cm^2,
UINT8_MAX unknown) gives the reading's sigma.

Memory: each point belongs to its (sensor, sector); a new reading of that sector replaces
it; a point not seen again fades ``obstacle_memory_s`` after it was. Staleness: with
``obstacle_sensor`` true (the default), the observation is stale while no valid reading came
within ``obstacle_stale_s``: a sensor that stops must not look like open air.

Malformed messages (counted by reason, logged, never a point): increment not a positive
finite number (``increment``), the used sectors spanning more than a full turn
(``sectors``), a non-finite angle_offset (``non_finite``), min_distance >= max_distance
(``range``), a frame other than the three above (``frame``), no fresh vehicle position to
place it from, or no fresh yaw to turn a body-frame reading with (``no_pose``): an unknown
yaw is never taken as north.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.sources import SourceBase
from companion.sources.pose import PoseHistory

UINT16_MAX = 65535
UINT8_MAX = 255
MAV_FRAME_GLOBAL = 0
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
#: Stamps above this many microseconds are UNIX time, not time since the autopilot's boot
#: (1e15 us is 31 years of uptime).
UNIX_STAMP_US = 10**15
HORIZONTAL_ROTATIONS = range(8)  # MAV_SENSOR_ROTATION_NONE .. YAW_315, 45 degrees apart
FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Return:
    """One sector's reading: the hit placed on the sector's centre ray, and what the disc fit
    needs of it (where it was seen from, the ray, the wedge's half width, the range)."""

    north_m: float
    east_m: float
    seen_s: float
    sigma_m: float  # the reading's own sigma (DISTANCE_SENSOR covariance), nan: unknown
    from_north_m: float
    from_east_m: float
    bearing_rad: float  # the sector's centre, clockwise from north
    half_width_rad: float  # half the sector's width (0: a single ray)
    range_m: float


@dataclass(frozen=True, slots=True)
class Returns:
    """Returns as arrays, (M,) each (``hit_ne`` and ``from_ne`` (M, 2))."""

    hit_ne: FloatArray
    from_ne: FloatArray
    bearing_rad: FloatArray
    half_width_rad: FloatArray
    range_m: FloatArray

    @staticmethod
    def of(returns: list[Return]) -> Returns:
        a = np.asarray([(r.north_m, r.east_m, r.from_north_m, r.from_east_m, r.bearing_rad,
                         r.half_width_rad, r.range_m) for r in returns],
                       dtype=np.float64).reshape(-1, 7)
        return Returns(a[:, 0:2], a[:, 2:4], a[:, 4], a[:, 5], a[:, 6])

    def __len__(self) -> int:
        return len(self.range_m)

    def take(self, ix: NDArray[np.intp]) -> Returns:
        return Returns(self.hit_ne[ix], self.from_ne[ix], self.bearing_rad[ix],
                       self.half_width_rad[ix], self.range_m[ix])


@dataclass
class ObstacleSource(SourceBase):
    own_system_id: int = 1
    pose: PoseHistory = field(default_factory=PoseHistory)
    memory_s: float = 1.0
    stale_s: float = 1.0
    required: bool = True
    #: (sensor key, sector) -> the return (``Return``: where it hit, when, from where, how)
    points: dict[tuple[object, int], Return] = field(default_factory=dict)
    last_valid_s: float = -math.inf
    readings_below_min: int = 0
    _was_fresh: bool = True

    def __post_init__(self) -> None:
        self.name = "obstacles"

    # ------------------------------------------------------------------ input
    def receive(self, msg: Any, now_s: float) -> None:
        kind = msg.get_type()
        if kind not in ("OBSTACLE_DISTANCE", "DISTANCE_SENSOR"):
            return
        if msg.get_srcSystem() != self.own_system_id:
            return  # another vehicle's sensor (a shared network): not ours to place
        if kind == "OBSTACLE_DISTANCE":
            self._obstacle_distance(msg, now_s)
        else:
            self._distance_sensor(msg, now_s)

    def _obstacle_distance(self, msg: Any, now_s: float) -> None:
        m = msg
        inc_f = float(getattr(m, "increment_f", 0.0) or 0.0)
        inc = inc_f if inc_f != 0.0 or math.isnan(inc_f) else float(m.increment)
        offset = float(getattr(m, "angle_offset", 0.0) or 0.0)
        frame = int(getattr(m, "frame", MAV_FRAME_GLOBAL) or 0)
        dist = list(m.distances)
        lo, hi = int(m.min_distance), int(m.max_distance)
        if not math.isfinite(inc) or inc <= 0.0:
            return self._reject(now_s, "increment", f"increment {inc!r} deg")
        if not math.isfinite(offset):
            return self._reject(now_s, "non_finite", f"angle_offset {offset!r}")
        used = max((i + 1 for i, d in enumerate(dist) if d != UINT16_MAX), default=0)
        if used * inc > 360.0 + 1e-6:
            return self._reject(now_s, "sectors",
                                f"{used} sectors of {inc:g} deg span more than a full turn")
        if lo >= hi:
            return self._reject(now_s, "range", f"min_distance {lo} >= max_distance {hi} cm")
        if frame not in (MAV_FRAME_GLOBAL, MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD):
            return self._reject(now_s, "frame", f"frame {frame}")
        pose = self.pose.at(_boot_s(int(m.time_usec)), now_s)
        if pose is None:
            return self._reject(now_s, "no_pose", "no fresh vehicle position")
        if frame == MAV_FRAME_BODY_FRD and pose.yaw_rad is None:
            return self._reject(now_s, "no_pose", "no fresh vehicle yaw for a body-frame scan")
        base_deg = offset + (math.degrees(pose.yaw_rad)
                             if frame == MAV_FRAME_BODY_FRD and pose.yaw_rad is not None else 0.0)
        key = ("od", m.get_srcComponent(), int(m.sensor_type))
        below = 0
        for i in range(used):
            d = dist[i]
            if d == UINT16_MAX:
                continue  # no reading: what was there fades by itself
            if d > hi:
                self.points.pop((key, i), None)  # nothing within range that way
                continue
            if d < lo:
                below += 1
                continue
            self._place(key, i, pose.north_m, pose.east_m, base_deg + i * inc, inc / 2.0,
                        d / 100.0, math.nan, now_s)
        if below:
            self.readings_below_min += below
            self._reject(now_s, "below_min", f"{below} sector(s) below min_distance {lo} cm")
        self._valid(now_s)

    def _distance_sensor(self, msg: Any, now_s: float) -> None:
        m = msg
        rot = int(m.orientation)
        if rot not in HORIZONTAL_ROTATIONS:
            self.rejected["orientation"] += 1  # up/down/custom: not an obstacle around us
            return
        lo, hi = int(m.min_distance), int(m.max_distance)
        d = int(m.current_distance)
        if lo >= hi:
            return self._reject(now_s, "range", f"min_distance {lo} >= max_distance {hi} cm")
        pose = self.pose.at(m.time_boot_ms / 1000.0, now_s)
        if pose is None or pose.yaw_rad is None:
            return self._reject(now_s, "no_pose", "no fresh vehicle position and yaw")
        key = ("ds", m.get_srcComponent(), int(m.id), rot)
        if d < lo:
            self.readings_below_min += 1
            return self._reject(now_s, "below_min", f"{d} cm below min_distance {lo} cm")
        if d > hi:
            self.points.pop((key, 0), None)
        else:
            cov = int(m.covariance)
            sigma = math.nan if cov == UINT8_MAX else math.sqrt(cov) / 100.0
            fov = float(getattr(m, "horizontal_fov", 0.0) or 0.0)  # rad; 0: unknown
            half = math.degrees(fov) / 2.0 if math.isfinite(fov) and fov > 0.0 else 0.0
            self._place(key, 0, pose.north_m, pose.east_m,
                        math.degrees(pose.yaw_rad) + 45.0 * rot, half, d / 100.0, sigma, now_s)
        self._valid(now_s)

    def _place(self, key: object, sector: int, north_m: float, east_m: float,
               bearing_deg: float, half_width_deg: float, range_m: float, sigma_m: float,
               now_s: float) -> None:
        b = math.radians(bearing_deg)
        self.points[(key, sector)] = Return(
            north_m + range_m * math.cos(b), east_m + range_m * math.sin(b), now_s, sigma_m,
            north_m, east_m, b, math.radians(half_width_deg), range_m)

    def _valid(self, now_s: float) -> None:
        self.accepted += 1
        self.last_valid_s = now_s
        if not self._was_fresh:
            self._was_fresh = True
            self._emit(now_s, "resumed", "obstacle sensor back")

    # ------------------------------------------------------------------ time
    def poll(self, now_s: float) -> None:
        cutoff = now_s - self.memory_s
        for k in [k for k, p in self.points.items() if p.seen_s <= cutoff]:
            del self.points[k]  # faded: memory_s since it was seen
        fresh = self.fresh(now_s)
        if self._was_fresh and not fresh and self.last_valid_s > -math.inf:
            self._emit(now_s, "stale", f"no valid reading for {self.stale_s:g} s", notify=True)
        self._was_fresh = fresh or self.last_valid_s == -math.inf

    def next_deadline_s(self) -> float | None:
        times = [p.seen_s + self.memory_s for p in self.points.values()]
        if self.required and self._was_fresh and self.last_valid_s > -math.inf:
            # Stale strictly after stale_s (fresh() is <=): the next float up.
            times.append(math.nextafter(self.last_valid_s + self.stale_s, math.inf))
        return min(times) if times else None

    def fresh(self, now_s: float) -> bool:
        return not self.required or now_s - self.last_valid_s <= self.stale_s

    def why_stale(self) -> str:
        return ("no obstacle sensor reading yet" if self.last_valid_s == -math.inf
                else f"obstacle sensor silent > {self.stale_s:g} s")

    # ------------------------------------------------------------------ output
    def current(self, now_s: float) -> tuple[FloatArray, float | None]:
        """The points not yet faded, (M, 2), and the largest known reading sigma (None)."""
        live = self._live(now_s)
        pts = [(p.north_m, p.east_m) for p in live]
        sig = [p.sigma_m for p in live if not math.isnan(p.sigma_m)]
        arr = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        return arr, (max(sig) if sig else None)

    def returns(self, now_s: float) -> Returns:
        """The returns not yet faded, as arrays (``Returns``), in the order ``current``
        gives their points."""
        return Returns.of(self._live(now_s))

    def _live(self, now_s: float) -> list[Return]:
        cutoff = now_s - self.memory_s
        return [p for p in self.points.values() if p.seen_s > cutoff]


def cluster_labels(points: FloatArray, link_m: float) -> NDArray[np.intp]:
    """(M,) a group label per point: single linkage, points joined by neighbours closer than
    ``link_m``; each group labelled by its first point's index."""
    n = len(points)
    label = np.arange(n)
    if n < 2 or link_m <= 0.0:
        return label
    d = np.hypot(points[:, None, 0] - points[None, :, 0], points[:, None, 1] - points[None, :, 1])
    near = d <= link_m
    changed = True
    while changed:  # single linkage: spread the smallest label over each connected group
        spread = np.where(near, label[None, :], n).min(axis=1)
        changed = bool((spread < label).any())
        label = np.minimum(label, spread)
    return label


def nearest_per_cluster(points: FloatArray, here_ne: tuple[float, float], link_m: float
                        ) -> FloatArray:
    """A range sensor sees one obstacle as many surface points (a point per sector, and the
    ones remembered from earlier viewpoints), and they slide along its surface as the vehicle
    moves; the planner's obstacles are points, tracked with a speed bound. So every group of
    points joined by neighbours closer than ``link_m`` becomes one point: its point nearest
    the vehicle (``here_ne``), the surface it would meet first. (Left as they were, goodson's
    tracks took the sliding points for jumps and two drones boxed themselves in.) The start
    of ``fit_discs``, which replaced it in the composed observation."""
    n = len(points)
    if n < 2 or link_m <= 0.0:
        return points
    label = cluster_labels(points, link_m)
    r = np.hypot(points[:, 0] - here_ne[0], points[:, 1] - here_ne[1])
    keep = [int(np.flatnonzero(label == g)[np.argmin(r[label == g])]) for g in np.unique(label)]
    out: FloatArray = points[sorted(keep)]
    return out


def disc_centres(points: FloatArray, here_ne: tuple[float, float], radius_m: float
                 ) -> FloatArray:
    """Surface points as the centres of the discs the mission models obstacles as: each
    pushed ``radius_m`` (``[obstacles] collision_radius_m``) further along its ray from the
    vehicle. The planner keeps the collision radius from an obstacle's centre; kept from its
    surface instead, the radius counts twice (goodson's drones, 10 m discs, held outside
    gaps the datagram mode flies through)."""
    if not len(points) or radius_m <= 0.0:
        return points
    dn = points[:, 0] - here_ne[0]
    de = points[:, 1] - here_ne[1]
    r = np.hypot(dn, de)
    scale = np.where(r > 0.0, (r + radius_m) / np.where(r > 0.0, r, 1.0), 1.0)
    out: FloatArray = np.stack([here_ne[0] + dn * scale, here_ne[1] + de * scale], axis=1)
    return out


#: The range noise assumed of a scanner before its returns show theirs (metres, one sigma): a
#: prior worth ``PRIOR_WEIGHT`` returns, pooled with the fit's residuals (OBSTACLE_DISTANCE
#: carries no accuracy). 5 cm is a typical 2D lidar's and the simulated scanner's default.
PRIOR_RANGE_SIGMA_M = 0.05
PRIOR_WEIGHT = 2.0
#: A return farther than this from the fitted circle is not this disc's: it is fitted as
#: another one (two obstacles closer than the link distance). Well above the range noise
#: and the pose's error, well below a disc's size.
OUTLIER_M = 0.3
FIT_ITERATIONS = 12
FIT_TOLERANCE_M = 1e-4  # 0.1 mm: far below the cm the ranges come in


def fit_discs(returns: Returns, radius_m: float) -> tuple[FloatArray, FloatArray]:
    """Each obstacle's centre from its returns, and its per-axis sigma: (N, 2), (N,).

    The measurement model of a scanned disc of the mission's radius (``[obstacles]
    collision_radius_m``, the disc the mission models an obstacle as and the world scans): a
    sector reports the nearest point of the disc inside its wedge, which lies on the wedge's
    ray nearest the centre's bearing (the centre ray when that bearing is inside the wedge,
    else the edge towards it; OBSTACLE_DISTANCE's bins are a minimum over the wedge). So for a
    candidate centre c each return is a point on a known ray at its measured range, and its
    residual is that point's distance from the circle of radius R about c. c is the
    least-squares solution (Gauss-Newton), and its covariance ``s^2 (J'J)^-1`` with ``s``
    the range noise the residuals show (pooled with ``PRIOR_RANGE_SIGMA_M``) and, across
    the ray of the return whose wedge holds the centre's bearing, the wedge's width as a
    prior (a single return says nothing else across its ray). The sigma is the
    covariance's larger axis.

    Before this, an obstacle was its nearest return pushed one radius along the sector's
    centre ray (``nearest_per_cluster`` and ``disc_centres``): that return's sector flips
    between neighbours with the range noise, and its centre ray is up to half a sector off
    the disc's bearing, so the centre moved by up to a sector's width at the disc's distance
    from scan to scan (``python -m tools.scan_fit``: 1 m and more on goodson's 10 m discs).

    Returns are grouped as ``nearest_per_cluster`` groups points, but by neighbours closer
    than the disc's diameter (one disc's returns are farther apart than its radius at the
    scanner's far range: a 1 m disc at 12 m, 5 degree sectors). In a group, a disc is grown
    from the nearest return (pushed one radius along its ray): refitted to the returns
    within ``OUTLIER_M`` of its circle until they stay the same; the group's other returns
    make the next disc (two obstacles closer than a diameter).
    """
    n = len(returns)
    if n == 0:
        return np.zeros((0, 2)), np.zeros(0)
    label = cluster_labels(returns.hit_ne, 2.0 * radius_m)
    centres: list[FloatArray] = []
    sigmas: list[float] = []
    for g in np.unique(label):
        ix = np.flatnonzero(label == g)
        while len(ix):
            sub = returns.take(ix)
            near = int(np.argmin(sub.range_m))
            c = _seed(sub, near, radius_m)
            whole, sig, resid = _fit_disc(sub, radius_m, c)
            if np.all(np.abs(resid) <= OUTLIER_M):  # one disc (the usual case)
                centres.append(whole)
                sigmas.append(sig)
                break
            # Grown from the nearest return's disc: the returns within the gate of the disc
            # fitted so far (at first the sector's width there: the seed is that far off).
            gate = max(OUTLIER_M, float((sub.range_m[near] + radius_m)
                                        * 2.0 * sub.half_width_rad[near]))
            mine = np.zeros(len(ix), dtype=bool)
            for _ in range(FIT_ITERATIONS):
                resid = _residuals(c, sub.from_ne, sub.bearing_rad, sub.half_width_rad,
                                   sub.range_m, radius_m)[1]
                now = np.abs(resid) <= gate
                now[near] = True
                if np.array_equal(now, mine):
                    break
                mine = now
                c, sig, _ = _fit_disc(sub.take(np.flatnonzero(mine)), radius_m, c)
                gate = OUTLIER_M
            c, sig, _ = _fit_disc(sub.take(np.flatnonzero(mine)), radius_m, c)
            centres.append(c)
            sigmas.append(sig)
            ix = ix[~mine]
    return np.asarray(centres).reshape(-1, 2), np.asarray(sigmas)


def _seed(r: Returns, j: int, radius_m: float) -> FloatArray:
    """Return j pushed one radius along its sector's centre ray (``disc_centres``)."""
    b = r.bearing_rad[j]
    out: FloatArray = r.from_ne[j] + (r.range_m[j] + radius_m) * np.array(
        [math.cos(b), math.sin(b)])
    return out


def _fit_disc(r: Returns, radius_m: float, c: FloatArray
              ) -> tuple[FloatArray, float, FloatArray]:
    """One disc's centre (from ``c``), its per-axis sigma and the returns' residuals (see
    fit_discs)."""
    o, theta, half, rho = r.from_ne, r.bearing_rad, r.half_width_rad, r.range_m
    for _ in range(FIT_ITERATIONS):
        _, resid, jac, _ = _residuals(c, o, theta, half, rho, radius_m)
        step = _gauss_newton_step(jac, resid)
        c = c + step
        if float(np.hypot(step[0], step[1])) < FIT_TOLERANCE_M:
            break
    _, resid, jac, inside = _residuals(c, o, theta, half, rho, radius_m)
    dof = max(len(rho) - 2, 0)
    s2 = (float(resid @ resid) + PRIOR_WEIGHT * PRIOR_RANGE_SIGMA_M ** 2) / (dof + PRIOR_WEIGHT)
    # Across the ray of a return whose wedge holds the centre's bearing, the bearing is
    # anywhere in the wedge (uniform: variance width^2 / 12 at the centre's distance); a
    # single ray of unknown width (DISTANCE_SENSOR without horizontal_fov) meets the disc
    # anywhere across it.
    v = c[None, :] - o
    d = np.hypot(v[:, 0], v[:, 1])
    across = np.stack([-v[:, 1], v[:, 0]], axis=1) / np.where(d > 0.0, d, 1.0)[:, None]
    lateral_var = np.where(half > 0.0, (d * 2.0 * half) ** 2 / 12.0, (2.0 * radius_m) ** 2 / 12.0)
    w = np.where(inside, 1.0 / np.maximum(lateral_var, 1e-12), 0.0)
    info = jac.T @ jac / s2 + (across * w[:, None]).T @ across
    i00, i01, i11 = float(info[0, 0]), float(info[0, 1]), float(info[1, 1])
    weakest = (i00 + i11) / 2.0 - math.hypot((i00 - i11) / 2.0, i01)  # smaller eigenvalue
    sigma = math.inf if weakest <= 0.0 else math.sqrt(1.0 / weakest)
    return c, sigma, resid


def _gauss_newton_step(jac: FloatArray, resid: FloatArray) -> FloatArray:
    """The least-squares step of the linearised residuals, by the 2x2 normal equations; the
    minimum-norm one where they are singular (a single return: nothing across its ray), so
    that an unconstrained direction stays where it was."""
    a, b, d = (float(jac[:, 0] @ jac[:, 0]), float(jac[:, 0] @ jac[:, 1]),
               float(jac[:, 1] @ jac[:, 1]))
    g0, g1 = float(jac[:, 0] @ resid), float(jac[:, 1] @ resid)
    trace = a + d
    if trace <= 0.0:
        return np.zeros(2)
    det = a * d - b * b
    if det > 1e-9 * trace * trace:
        return np.array([-(d * g0 - b * g1) / det, -(a * g1 - b * g0) / det])
    # rank one: A = trace * e e', its pseudo-inverse A / trace^2
    out: FloatArray = np.array([-(a * g0 + b * g1), -(b * g0 + d * g1)]) / (trace * trace)
    return out


def _residuals(c: FloatArray, o: FloatArray, theta: FloatArray, half: FloatArray,
               rho: FloatArray, radius_m: float
               ) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.bool_]]:
    """Each return's point for the centre c (on its wedge's ray nearest c's bearing), its
    distance from the circle, that distance's gradient in c, and whether c's bearing is
    inside the return's wedge: (M, 2), (M,), (M, 2), (M,)."""
    v = c[None, :] - o
    phi = np.arctan2(v[:, 1], v[:, 0])
    off = (phi - theta + math.pi) % (2.0 * math.pi) - math.pi
    ray = theta + np.minimum(np.maximum(off, -half), half)
    p = np.empty_like(o)
    p[:, 0] = o[:, 0] + rho * np.cos(ray)
    p[:, 1] = o[:, 1] + rho * np.sin(ray)
    w = c[None, :] - p
    dist = np.hypot(w[:, 0], w[:, 1])
    jac = w / np.where(dist > 0.0, dist, np.inf)[:, None]  # 0 where the point is the centre
    inside = np.abs(off) <= half
    return p, dist - radius_m, jac, inside

def _boot_s(time_usec: int) -> float | None:
    """A reading's stamp on the autopilot's boot clock, seconds; None when it is not (0:
    unset, or UNIX time)."""
    if time_usec <= 0 or time_usec >= UNIX_STAMP_US:
        return None
    return time_usec / 1e6


__all__ = ["ObstacleSource", "Return", "Returns", "cluster_labels", "disc_centres", "fit_discs",
           "nearest_per_cluster"]
