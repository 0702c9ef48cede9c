"""The simulated world: fire front evolution, obstacles, noisy per-drone perception, truth.

Batched over episodes (leading axis E) and drones (N). Every random draw comes from a
counter-based stream (``companion.core.streams``) keyed by (mission seed, episode id, drone,
purpose), so an episode gives the same world whether it runs alone or in a batch of 10,000.
Used two ways: ``episodes.py`` steps thousands of episodes with ideal moves for the sweeps;
``LiveWorld`` runs one episode in sim time around the mock vehicles and feeds each drone's
companion its perception datagram (docs/perception.md).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.core import Observation, ring_segments
from companion.core.actions import UNIT_MOVES
from companion.core.streams import PLANNER_PURPOSE, derive_keys, normal, uniform
from companion.mission import Mission

FloatArray = NDArray[np.float64]

# Stream purposes: one independent stream family each. The planner's is defined in
# companion.core.streams, shared with the onboard companion.
PLANNER, OBSTACLE_NOISE, DRONE_NOISE, FRONT_NOISE, OBSTACLE_WALK, LAYOUT = range(6)
assert PLANNER == PLANNER_PURPOSE
#: The simulated obstacle sensor's range noise (``sensors.py``): its own family, so turning
#: the sensor on leaves every other draw as it was.
SENSOR_NOISE = 6


#: Draws of one random obstacle before the layout is refused: a point within the collision
#: radius of a drone's start is drawn again (a mission file may not start a drone inside an
#: obstacle, so neither may a random layout), from the next counter of its own stream.
LAYOUT_DRAWS_MAX = 64


def obstacle_layout(mission: Mission, episode_ids: NDArray[np.int64]) -> FloatArray:
    """True obstacle positions at t = 0, (E, M, 2): the listed points, then the random ones
    (each redrawn while it lies within the collision radius of a drone's start)."""
    e = episode_ids.shape[0]
    fixed = np.asarray(mission.obstacles.points, dtype=np.float64).reshape(-1, 2)
    parts = [np.broadcast_to(fixed, (e, *fixed.shape))]
    rnd = mission.obstacles.random
    if rnd is not None:
        idx = np.arange(rnd.count)
        keys = derive_keys(mission.seed, episode_ids[:, None, None], idx[None, :, None],
                           np.arange(2)[None, None, :], LAYOUT)
        lo = np.asarray(rnd.region_min)
        hi = np.asarray(rnd.region_max)
        starts = np.asarray([d.start for d in mission.drones], dtype=np.float64)
        radius = mission.obstacles.collision_radius_m

        def on_a_start(p: FloatArray) -> NDArray[np.bool_]:
            d = np.linalg.norm(p[..., None, :] - starts, axis=-1)
            out: NDArray[np.bool_] = (d < radius).any(axis=-1)
            return out

        points = lo + uniform(keys, 0) * (hi - lo)
        bad = on_a_start(points)
        for draw in range(1, LAYOUT_DRAWS_MAX):
            if not bad.any():
                break
            redrawn = lo + uniform(keys[bad], draw) * (hi - lo)
            points[bad] = redrawn
            bad[bad] = on_a_start(redrawn)
        if bad.any():
            raise ValueError(f"{mission.path}: obstacles.random: {LAYOUT_DRAWS_MAX} draws found "
                             "no place away from the drones' starts")
        parts.append(points)
    return np.ascontiguousarray(np.concatenate(parts, axis=1))


def fire_segments(mission: Mission, t_s: float) -> FloatArray:
    """Fire-front segments at sim time t_s, (S, 2, 2), read-only; see ``fire_rings``.

    Read-only as the perception feed's fronts are: ``geometry.segment_arrays`` then derives
    the loops' arrays of the front once, not at every decision of every episode."""
    segments = ring_segments(fire_rings(mission, t_s))
    segments.flags.writeable = False
    return segments


def fire_rings(mission: Mission, t_s: float) -> list[FloatArray]:
    """Fire-front rings at sim time t_s, each (K, 2), from the mission's motion model.

    drift: every ring moves at velocity_m_s. expand: every ring grows about its centroid so
    that its mean vertex distance increases at rate_m_s (a negative rate shrinks it).
    """
    motion = mission.fire.motion
    t_eff = min(max(t_s - motion.start_s, 0.0), motion.stop_s - motion.start_s)
    rings = [np.asarray(r, dtype=np.float64) for r in mission.fire.rings]
    if motion.kind == "drift":
        rings = [r + t_eff * np.asarray(motion.velocity_m_s) for r in rings]
    elif motion.kind == "expand":
        grown = []
        for r in rings:
            c = r.mean(axis=0)
            mean_radius = float(np.linalg.norm(r - c, axis=1).mean())
            k = max(0.0, 1.0 + motion.rate_m_s * t_eff / mean_radius)
            grown.append(c + (r - c) * k)
        rings = grown
    return rings


def walk_keys(seed: int, episode_ids: NDArray[np.int64], n_obstacles: int) -> NDArray[np.uint64]:
    """(E, M) keys of the obstacles' random walks (one stream per episode and obstacle)."""
    return derive_keys(seed, episode_ids[:, None], np.arange(n_obstacles)[None, :],
                       OBSTACLE_WALK)


def walk_obstacles(
    obstacles: FloatArray, seed: int, episode_ids: NDArray[np.int64], step: int, step_m: float,
    keys: NDArray[np.uint64] | None = None,
) -> FloatArray:
    """One random-walk step of every obstacle: stay, E, W, N or S with equal probability.

    keys: ``walk_keys(seed, episode_ids, M)`` when the caller keeps them (they do not change
    from step to step); derived here otherwise."""
    if keys is None:
        keys = walk_keys(seed, episode_ids, obstacles.shape[1])
    choice = np.minimum((uniform(keys, step) * 5).astype(np.intp), 4)
    out: FloatArray = obstacles + step_m * UNIT_MOVES[choice]
    return out


@dataclass(frozen=True, slots=True)
class NoiseDraws:
    """Perception errors, metres. obstacles (E, N, M, 2); drones (E, N, N, 2); front (E, N, 2)."""

    obstacles: FloatArray
    drones: FloatArray
    front: FloatArray


def noise_draws(
    mission: Mission, episode_ids: NDArray[np.int64], n_obstacles: int, sigma_m: FloatArray,
    step: int,
) -> NoiseDraws:
    """Each drone's own errors; ``static`` draws once per episode (counter 0), else per step."""
    n = len(mission.drones)
    ctr = 0 if mission.noise.model == "static" else step
    e_ix = episode_ids[:, None, None, None]
    d_ix = np.arange(n)[None, :, None, None]
    xy = np.arange(2)[None, None, None, :]
    sig = sigma_m[:, None, None, None]
    ko = derive_keys(mission.seed, e_ix, d_ix, np.arange(n_obstacles)[None, None, :, None], xy,
                     OBSTACLE_NOISE)
    kd = derive_keys(mission.seed, e_ix, d_ix, np.arange(n)[None, None, :, None], xy,
                     DRONE_NOISE)
    kf = derive_keys(mission.seed, episode_ids[:, None, None], np.arange(n)[None, :, None],
                     np.arange(2)[None, None, :], FRONT_NOISE)
    return NoiseDraws(
        obstacles=sig * normal(ko, ctr),
        drones=sig * normal(kd, ctr),
        front=sigma_m[:, None, None] * normal(kf, ctr),
    )


@functools.cache
def others_index(n: int) -> NDArray[np.intp]:
    """(N, N-1): row i lists every drone but i, for each decision of every episode."""
    return np.array([[j for j in range(n) if j != i] for i in range(n)],
                    dtype=np.intp).reshape(n, n - 1)


def observe(
    positions: FloatArray, obstacles: FloatArray, front: FloatArray, noise: NoiseDraws
) -> Observation:
    """Each drone's perception as a planner Observation over B = E * N agents.

    positions (E, N, 2) true drone cells; obstacles (E, M, 2) true; front (S, 2, 2) true.
    """
    e, n, _ = positions.shape
    m = obstacles.shape[1]
    seen_obs = obstacles[:, None, :, :] + noise.obstacles  # (E, N, M, 2)
    seen_drones = positions[:, None, :, :] + noise.drones  # (E, N, N, 2): row i = drone i's view
    # Drop each drone's view of itself: (E, N, N-1, 2).
    seen_others = seen_drones[:, np.arange(n)[:, None], others_index(n)]
    return Observation(
        position=positions.reshape(e * n, 2),
        obstacles=seen_obs.reshape(e * n, m, 2),
        obstacle_mask=np.ones((e * n, m), dtype=bool),
        drones=seen_others.reshape(e * n, n - 1, 2),
        drone_mask=np.ones((e * n, n - 1), dtype=bool),
        front=front,
        front_offset=noise.front.reshape(e * n, 2),
    )
