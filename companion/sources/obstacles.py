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

import numba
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
    on = np.ascontiguousarray(returns.from_ne[:, 0])
    oe = np.ascontiguousarray(returns.from_ne[:, 1])
    theta, half, rho = returns.bearing_rad, returns.half_width_rad, returns.range_m
    out = np.empty((n, 3))  # a group's discs: (north, east, sigma), at most one per return
    parts = []
    for g in np.unique(label):
        ix = np.flatnonzero(label == g)
        k = _fit_group_c(on[ix], oe[ix], theta[ix], half[ix], rho[ix], float(radius_m),
                         FIT_ITERATIONS, FIT_TOLERANCE_M, PRIOR_WEIGHT, PRIOR_RANGE_SIGMA_M,
                         OUTLIER_M, out)
        parts.append(out[:k].copy())
    discs = np.concatenate(parts)
    return np.ascontiguousarray(discs[:, :2]), np.ascontiguousarray(discs[:, 2])


# The fit's loops, compiled: a composed observation fits a disc per obstacle about every
# 100 ms, and numpy's per-call cost on a dozen returns made a scanned tree line 4.9 ms a
# composition (p99, tools.bench_sensors), five times the 1 ms the 20 Hz loop allows. The
# composed obstacles are logged, so replays do not depend on these bits.
@numba.njit(cache=True)
def _residuals_c(cn: float, ce: float, on: FloatArray, oe: FloatArray, theta: FloatArray,
                 half: FloatArray, rho: FloatArray, radius_m: float, resid: FloatArray,
                 jn: FloatArray, je: FloatArray, inside: NDArray[np.bool_]) -> None:
    """For the centre (cn, ce), each return's point lies on its wedge's ray nearest the
    centre's bearing: its distance from the circle (``resid``), that distance's gradient in
    the centre (``jn``, ``je``; 0 where the point is the centre) and whether the centre's
    bearing is inside the wedge (``inside``)."""
    for i in range(rho.shape[0]):
        vn = cn - on[i]
        ve = ce - oe[i]
        off = (math.atan2(ve, vn) - theta[i] + math.pi) % (2.0 * math.pi) - math.pi
        ray = theta[i] + min(max(off, -half[i]), half[i])
        wn = cn - (on[i] + rho[i] * math.cos(ray))
        we = ce - (oe[i] + rho[i] * math.sin(ray))
        dist = math.hypot(wn, we)
        jn[i] = wn / dist if dist > 0.0 else 0.0
        je[i] = we / dist if dist > 0.0 else 0.0
        resid[i] = dist - radius_m
        # Within a rounding residue: the bearing of a centre seeded on a ray of width 0
        # (DISTANCE_SENSOR without horizontal_fov) comes back off it by an ulp or two.
        inside[i] = abs(off) <= half[i] + 1e-9


@numba.njit(cache=True)
def _fit_disc_c(on: FloatArray, oe: FloatArray, theta: FloatArray, half: FloatArray,
                rho: FloatArray, radius_m: float, cn: float, ce: float, iterations: int,
                tolerance_m: float, prior_weight: float, prior_sigma_m: float,
                resid: FloatArray, out: FloatArray) -> None:
    """Gauss-Newton from (cn, ce); out = (centre north, east, sigma), ``resid`` the final
    residuals. The step solves the 2x2 normal equations; where they are singular (a single
    return: nothing across its ray) the minimum-norm step, so that an unconstrained
    direction stays where it was. The covariance is ``s^2 (J'J)^-1`` with ``s`` the range
    noise the residuals show, pooled with ``prior_sigma_m``, plus, across the ray of a return
    whose wedge holds the centre's bearing, the wedge's width as a prior (uniform: variance
    width^2 / 12 at the centre's distance; a single ray of unknown width meets the disc
    anywhere across it); the sigma is its larger axis."""
    m = rho.shape[0]
    jn = np.empty(m)
    je = np.empty(m)
    inside = np.empty(m, np.bool_)
    for _ in range(iterations):
        _residuals_c(cn, ce, on, oe, theta, half, rho, radius_m, resid, jn, je, inside)
        a = b = d = g0 = g1 = 0.0
        for i in range(m):
            a += jn[i] * jn[i]
            b += jn[i] * je[i]
            d += je[i] * je[i]
            g0 += jn[i] * resid[i]
            g1 += je[i] * resid[i]
        trace = a + d
        if trace <= 0.0:
            break
        det = a * d - b * b
        if det > 1e-9 * trace * trace:
            sn, se = -(d * g0 - b * g1) / det, -(a * g1 - b * g0) / det
        else:  # rank one: A = trace * e e', its pseudo-inverse A / trace^2
            sn, se = -(a * g0 + b * g1) / (trace * trace), -(b * g0 + d * g1) / (trace * trace)
        cn += sn
        ce += se
        if math.hypot(sn, se) < tolerance_m:
            break
    _residuals_c(cn, ce, on, oe, theta, half, rho, radius_m, resid, jn, je, inside)
    rr = 0.0
    for i in range(m):
        rr += resid[i] * resid[i]
    s2 = (rr + prior_weight * prior_sigma_m ** 2) / (max(m - 2, 0) + prior_weight)
    i00 = i01 = i11 = 0.0
    for i in range(m):
        i00 += jn[i] * jn[i] / s2
        i01 += jn[i] * je[i] / s2
        i11 += je[i] * je[i] / s2
        if inside[i]:
            vn = cn - on[i]
            ve = ce - oe[i]
            dist = math.hypot(vn, ve)
            scale = dist if dist > 0.0 else 1.0
            an, ae = -ve / scale, vn / scale
            lateral_var = ((dist * 2.0 * half[i]) ** 2 / 12.0 if half[i] > 0.0
                           else (2.0 * radius_m) ** 2 / 12.0)
            w = 1.0 / max(lateral_var, 1e-12)
            i00 += w * an * an
            i01 += w * an * ae
            i11 += w * ae * ae
    weakest = (i00 + i11) / 2.0 - math.hypot((i00 - i11) / 2.0, i01)  # smaller eigenvalue
    out[0] = cn
    out[1] = ce
    out[2] = math.inf if weakest <= 0.0 else math.sqrt(1.0 / weakest)


@numba.njit(cache=True)
def _fit_group_c(on: FloatArray, oe: FloatArray, theta: FloatArray, half: FloatArray,
                 rho: FloatArray, radius_m: float, iterations: int, tolerance_m: float,
                 prior_weight: float, prior_sigma_m: float, outlier_m: float,
                 out: FloatArray) -> int:
    """One group's discs (``fit_discs``) into ``out`` rows (north, east, sigma); how many.

    A disc is grown from the group's nearest return, pushed one radius along its sector's
    centre ray: fitted to all the group's returns, and kept when every residual is within
    ``outlier_m`` (one disc, the usual case); else refitted to the returns within the gate of
    the disc fitted so far (at first the sector's width there: the seed is that far off)
    until they stay the same, and the group's other returns make the next disc."""
    left = np.arange(rho.shape[0])
    k = 0
    fit = np.empty(3)
    while left.shape[0]:
        s_on, s_oe, s_th, s_h, s_r = on[left], oe[left], theta[left], half[left], rho[left]
        m = left.shape[0]
        near = int(np.argmin(s_r))
        b = s_th[near]
        cn = s_on[near] + (s_r[near] + radius_m) * math.cos(b)
        ce = s_oe[near] + (s_r[near] + radius_m) * math.sin(b)
        resid = np.empty(m)
        _fit_disc_c(s_on, s_oe, s_th, s_h, s_r, radius_m, cn, ce, iterations, tolerance_m,
                    prior_weight, prior_sigma_m, resid, fit)
        if np.all(np.abs(resid) <= outlier_m):
            out[k] = fit
            return k + 1
        gate = max(outlier_m, (s_r[near] + radius_m) * 2.0 * s_h[near])
        mine = np.zeros(m, np.bool_)
        jn, je, ins = np.empty(m), np.empty(m), np.empty(m, np.bool_)
        for _ in range(iterations):
            _residuals_c(cn, ce, s_on, s_oe, s_th, s_h, s_r, radius_m, resid, jn, je, ins)
            now = np.abs(resid) <= gate
            now[near] = True
            if np.array_equal(now, mine):
                break
            mine = now
            sel = np.flatnonzero(mine)
            _fit_disc_c(s_on[sel], s_oe[sel], s_th[sel], s_h[sel], s_r[sel], radius_m, cn, ce,
                        iterations, tolerance_m, prior_weight, prior_sigma_m,
                        np.empty(sel.shape[0]), fit)
            cn, ce = fit[0], fit[1]
            gate = outlier_m
        sel = np.flatnonzero(mine)
        _fit_disc_c(s_on[sel], s_oe[sel], s_th[sel], s_h[sel], s_r[sel], radius_m, cn, ce,
                    iterations, tolerance_m, prior_weight, prior_sigma_m,
                    np.empty(sel.shape[0]), fit)
        out[k] = fit
        k += 1
        left = left[~mine]
    return k


def warm_up() -> None:
    """Compile (or load from the cache) the fit's loops now, not inside a flight's first
    composed observation (``companion.app``, ``make venv``)."""
    one = np.ones(1)
    _fit_group_c(one, one, one, one, one, 1.0, 1, 1e-4, 2.0, 0.05, 0.3, np.empty((1, 3)))


def _boot_s(time_usec: int) -> float | None:
    """A reading's stamp on the autopilot's boot clock, seconds; None when it is not (0:
    unset, or UNIX time)."""
    if time_usec <= 0 or time_usec >= UNIX_STAMP_US:
        return None
    return time_usec / 1e6


__all__ = ["ObstacleSource", "Return", "Returns", "cluster_labels", "disc_centres", "fit_discs",
           "nearest_per_cluster"]
