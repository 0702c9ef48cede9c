"""What the world measures of a flight: distances, collisions, the safety zone, front coverage.

Batched over episodes (leading axis E) and drones (N), because the Monte-Carlo engine
(``episodes.py``) needs them vectorised: that form is the one definition, and the live world
and the fleet summary call it with a batch of one. Positions are ``(north_m, east_m)`` in the
mission frame, true (never a drone's noisy view). The zone rule itself lives in
``companion.core.geometry.in_zone``, next to the planner that aims for it, because the onboard
companion applies it too and may not import the simulator.
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import NDArray

from companion.core import in_zone, kernels

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: A drone counts as flying (its collisions and distances count) once it is this far above
#: its take-off point: NED down, so below -0.5 m. On the pad it sits where the mission put it,
#: which may be close to another drone's pad or to an obstacle: no collision there.
AIRBORNE_DOWN_M = -0.5


def airborne(down_m: FloatArray) -> BoolArray:
    """Whether each drone is off the ground, from its true NED down."""
    out: BoolArray = np.asarray(down_m) < AIRBORNE_DOWN_M
    return out


def distances(
    positions: FloatArray, obstacles: FloatArray, flying: BoolArray | None = None
) -> tuple[FloatArray, FloatArray]:
    """True distance of each drone to each obstacle, (E, N, M), and to each drone, (E, N, N).

    A drone's distance to itself is inf; so, when ``flying`` (E, N) is given, is every distance
    from or to a drone on the ground (it can neither collide nor come close).
    """
    n = positions.shape[1]
    d_obs: FloatArray = np.linalg.norm(
        positions[:, :, None, :] - obstacles[:, None, :, :], axis=-1)
    d_dr: FloatArray = np.linalg.norm(
        positions[:, :, None, :] - positions[:, None, :, :], axis=-1)
    d_dr[:, np.arange(n), np.arange(n)] = np.inf
    if flying is not None:
        grounded = ~flying
        d_obs[grounded] = np.inf
        d_dr[grounded[:, :, None] | grounded[:, None, :]] = np.inf
    return d_obs, d_dr


def nearest(d: FloatArray) -> FloatArray:
    """Min over the last axis of a distance array; inf when there is nothing to be near."""
    if d.shape[-1] == 0:
        return np.full(d.shape[:-1], np.inf)
    out: FloatArray = d.min(axis=-1)
    return out


def min_distances(
    positions: FloatArray, obstacles: FloatArray, flying: BoolArray | None = None
) -> tuple[FloatArray, FloatArray]:
    """Nearest-obstacle and nearest-other-drone distance of each drone, each (E, N).

    positions (E, N, 2); obstacles (E, M, 2). ``flying``: as in ``distances``.
    """
    if flying is not None:
        d_obs, d_dr = distances(positions, obstacles, flying)
        return nearest(d_obs), nearest(d_dr)
    # The values of ``distances`` (sqrt(dx * dx + dy * dy) is what np.linalg.norm computes
    # of two coordinates) without its (E, N, M) arrays: a compiled loop takes the minimum of
    # the squares and one root of it (sqrt is monotonic and exactly rounded, so that is the
    # minimum of the roots).
    near_obs = np.empty(positions.shape[:2])
    near_dr = np.empty(positions.shape[:2])
    kernels.nearest_distances(np.asarray(positions, dtype=np.float64),
                              np.asarray(obstacles, dtype=np.float64), near_obs, near_dr)
    return near_obs, near_dr


def _closest_approach(rel0: FloatArray, drel: FloatArray) -> FloatArray:
    """min over s in [0, 1] of |rel0 + s drel|, over the last axis (the relative motion of two
    points that move uniformly in a straight line during one step)."""
    dd = (drel * drel).sum(-1)
    moving = dd > 0.0
    s = np.clip(-(rel0 * drel).sum(-1) / np.where(moving, dd, 1.0), 0.0, 1.0)
    s = np.where(moving, s, 0.0)
    out: FloatArray = np.linalg.norm(rel0 + s[..., None] * drel, axis=-1)
    return out


def min_path_distances(
    positions0: FloatArray, positions1: FloatArray, obstacles0: FloatArray,
    obstacles1: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """As `min_distances`, but over one step's moves instead of at its end: each drone and
    obstacle goes in a straight line from its place at the decision to the next one, and the
    closest approach on the way counts (a drone that passes an obstacle between two cells,
    or swaps cells with a walking one, comes closer than either end shows). Each (E, N)."""
    n = positions0.shape[1]
    step = positions1 - positions0  # (E, N, 2)
    if obstacles0.shape[1]:
        rel0 = positions0[:, :, None, :] - obstacles0[:, None, :, :]
        drel = step[:, :, None, :] - (obstacles1 - obstacles0)[:, None, :, :]
        near_obs = _closest_approach(rel0, drel).min(axis=-1)
    else:
        near_obs = np.full(positions0.shape[:2], np.inf)
    if n > 1:
        rel0 = positions0[:, :, None, :] - positions0[:, None, :, :]
        drel = step[:, :, None, :] - step[:, None, :, :]
        d_dr = _closest_approach(rel0, drel)
        d_dr[:, np.arange(n), np.arange(n)] = np.inf
        near_dr = d_dr.min(axis=-1)
    else:
        near_dr = np.full(positions0.shape[:2], np.inf)
    return near_obs, near_dr


def colliding(distance_m: FloatArray, collision_radius_m: float) -> BoolArray:
    """A collision: closer than the collision radius (touching it exactly is not one)."""
    out: BoolArray = distance_m < collision_radius_m
    return out


def drones_in_zone(
    positions: FloatArray, front: FloatArray, safety_margin_m: float
) -> BoolArray:
    """Whether each drone is within R_s of the true fire front, (E, N); the team is in the
    zone where every drone is (``.all(axis=1)``, as ``companion.core.all_in_zone``)."""
    e, n, _ = positions.shape
    # One point per row, episodes x drones rows: the batch axis long, as the geometry is fastest.
    inside: BoolArray = in_zone(positions.reshape(e * n, 1, 2), front, safety_margin_m)
    return inside.reshape(e, n)


def front_coverage(
    positions: FloatArray, front: FloatArray, radius_m: float, samples_per_m: float = 2.0
) -> FloatArray:
    """Share of the front's length within radius_m of some drone, per episode (E,)."""
    front = np.ascontiguousarray(front, dtype=np.float64)
    p, w = _front_samples(front.tobytes(), front.shape, samples_per_m)
    d = np.linalg.norm(positions[:, :, None, :] - p[None, None, :, :], axis=-1).min(axis=1)
    out: FloatArray = ((d <= radius_m) * w).sum(axis=-1) / w.sum()
    return out


@functools.lru_cache(maxsize=64)
def _front_samples(
    front_bytes: bytes, shape: tuple[int, ...], samples_per_m: float
) -> tuple[FloatArray, FloatArray]:
    """Sample points (Q, 2) along a front's segments and the length each stands for (Q,).
    Cached by value: the engine asks for the same front at every episode's end."""
    front = np.frombuffer(front_bytes, dtype=np.float64).reshape(shape)
    seg_len = np.linalg.norm(front[:, 1] - front[:, 0], axis=1)
    pts, weights = [], []
    for s, length in enumerate(seg_len):
        k = max(1, int(np.ceil(length * samples_per_m)))
        t = (np.arange(k) + 0.5) / k
        pts.append(front[s, 0] + t[:, None] * (front[s, 1] - front[s, 0]))
        weights.append(np.full(k, length / k))
    p, w = np.concatenate(pts), np.concatenate(weights)
    p.setflags(write=False)
    w.setflags(write=False)
    return p, w
