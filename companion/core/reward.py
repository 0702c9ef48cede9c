"""The location reward of eqs 2-5, as docs/paper.md reads them.

R(s, a) = phi(p') - phi(p) with the potential phi = a1*f1 - a2*f2 - a3*f3, so every reward
the planner needs is a difference of phi at two points. All functions are batched: points
(B, P, 2) for B agents (episodes x drones, flattened) and P points per agent.

Inside, coordinates are laid out (P, B) and pairwise arrays (M, P, B): the reduced axis first,
the long batch axis last, where numpy's loops are fastest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.core import kernels
from companion.core.geometry import FloatArray, segment_arrays

BoolArray = NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class Observation:
    """What B agents perceive at one decision, in the local NED frame (metres).

    position: (B, 2) the agent's own cell, (north_m, east_m).
    obstacles: (B, M, 2) perceived point obstacles; obstacle_mask (B, M) marks real rows
        (rows beyond an agent's count are padding).
    drones: (B, K, 2) perceived other drones (never the agent itself); drone_mask (B, K).
    front: fire-front segments, (S, 2, 2) shared or (B, S, 2, 2) per agent.
    front_offset: (B, 2) perception error of the front as a rigid shift, or None.
    """

    position: FloatArray
    obstacles: FloatArray
    obstacle_mask: BoolArray
    drones: FloatArray
    drone_mask: BoolArray
    front: FloatArray
    front_offset: FloatArray | None = None


@dataclass(frozen=True, slots=True)
class RewardParams:
    """Reward constants. Defaults as in docs/paper.md; every one is a mission parameter."""

    safety_margin_m: float = 2.0  # R_s
    clearance_m: float = 2.0  # R_o = d_c
    rate_m: float = 2.0  # r_c, read as R_o (the paper's "d_c = R_o" here is a typo)
    case: str = "I"  # "I": everything visible; "II": only within sensing_range_m
    sensing_range_m: float = 2.0  # the paper sets it to d_c
    weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    n_team: int = 2  # N of eq 5
    #: The potential takes log(1 + f2) for f2: False, the paper's eq 4 (the paper variant
    #: never sets it); the safe variant's ``[safe] obstacle_term = "depth"``
    #: (companion.core.safe).
    obstacle_depth: bool = False


def _split(points: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(B, P, 2) -> x and y, each (P, B) contiguous."""
    return (
        np.ascontiguousarray(points[:, :, 0].T),
        np.ascontiguousarray(points[:, :, 1].T),
    )


def _f1(px: FloatArray, py: FloatArray, obs: Observation, p: RewardParams,
        weight: float = 1.0) -> FloatArray:
    """Eq 3 times ``weight`` (x * 1.0 is x), one compiled pass (companion.core.kernels):
    minus the distance, beyond R_s, from the point less the front's perception offset."""
    return kernels.front_term(px, py, obs.front_offset, *segment_arrays(obs.front),
                              p.safety_margin_m, weight)


def _distances(px: FloatArray, py: FloatArray, others: FloatArray,
               form: int = kernels.DISTANCE, c: float = 1.0) -> FloatArray:
    """(P, B) points, others (B, M, 2) -> (M, P, B): the distances, or ``form`` of them (a
    compiled loop, companion.core.kernels)."""
    return kernels.point_distances(px, py, others[:, :, 0].T, others[:, :, 1].T, form, c)


def _visible(d: FloatArray, mask: BoolArray, p: RewardParams) -> BoolArray:
    vis: BoolArray = np.broadcast_to(mask.T[:, None, :], d.shape)
    if p.case == "II":
        vis = vis & (d <= p.sensing_range_m)
    return vis


def _all_visible(mask: BoolArray, p: RewardParams) -> bool:
    """Case I with every row real: each term counts, so the mask's product can be skipped
    (a product by True is exact)."""
    return p.case == "I" and bool(mask.all())


def _f2(px: FloatArray, py: FloatArray, obs: Observation, p: RewardParams) -> FloatArray:
    if obs.obstacles.shape[1] == 0:
        return np.zeros(px.shape)
    n_obstacles = obs.obstacles.shape[1]
    if _all_visible(obs.obstacle_mask, p):
        # Everything visible: d_c - d straight from the loop, the mask's cost skipped (the
        # same sum and divisor as below).
        terms = _distances(px, py, obs.obstacles, kernels.C_MINUS_DISTANCE, p.clearance_m)
        np.exp(terms, out=terms)
        out: FloatArray = terms.sum(axis=0)
        out /= n_obstacles
        return out
    d = _distances(px, py, obs.obstacles)
    vis = _visible(d, obs.obstacle_mask, p)
    terms = np.subtract(p.clearance_m, d, out=d)  # d is not needed past the mask
    np.exp(terms, out=terms)
    terms *= vis  # a product beats np.where here
    total = terms.sum(axis=0)
    count = vis.sum(axis=0)
    mean: FloatArray = total / np.maximum(count, 1)
    return mean


def _f3(px: FloatArray, py: FloatArray, obs: Observation, p: RewardParams) -> FloatArray:
    if p.n_team <= 1 or obs.drones.shape[1] == 0:
        return np.zeros(px.shape)
    # acot(x) = atan2(1, x) for x >= 0: pi/2 at d = 0, finite everywhere.
    if _all_visible(obs.drone_mask, p):
        ratio = _distances(px, py, obs.drones, kernels.DISTANCE_OVER_C, p.rate_m)
        acot = np.arctan2(1.0, ratio, out=ratio)
    else:
        d = _distances(px, py, obs.drones)
        vis = _visible(d, obs.drone_mask, p)
        d /= p.rate_m
        acot = np.arctan2(1.0, d, out=d)
        acot *= vis
    out: FloatArray = acot.sum(axis=0)
    out *= 2.0 / ((p.n_team - 1) * np.pi)
    return out


def f1_zone(points: FloatArray, obs: Observation, p: RewardParams) -> FloatArray:
    """Eq 3 on the safety zone: minus the distance to the band within R_s of the front. (B, P)."""
    return _f1(*_split(points), obs, p).T


def f2_obstacles(points: FloatArray, obs: Observation, p: RewardParams) -> FloatArray:
    """Eq 4: mean over the M obstacles visible from each point of exp(d_c - d). 0 if none."""
    return _f2(*_split(points), obs, p).T


def f3_drones(points: FloatArray, obs: Observation, p: RewardParams) -> FloatArray:
    """Eq 5: 2/((N-1) pi) * sum over visible other drones of acot(d / r_c). 0 when N = 1."""
    return _f3(*_split(points), obs, p).T


def potential(points: FloatArray, obs: Observation, p: RewardParams) -> FloatArray:
    """phi = a1*f1 - a2*f2 - a3*f3 at each point, (B, P); R(p -> p') = phi(p') - phi(p)."""
    out: FloatArray = potential_pb(*_split(points), obs, p).T
    return out


def potential_pb(px: FloatArray, py: FloatArray, obs: Observation, p: RewardParams) -> FloatArray:
    """``potential`` on coordinates laid out (P, B) (``px``, ``py``); returns (P, B)."""
    a1, a2, a3 = p.weights
    phi = _f1(px, py, obs, p, a1)
    f2 = _f2(px, py, obs, p)
    if p.obstacle_depth:
        np.log1p(f2, out=f2)
    f2 *= a2
    phi -= f2
    f3 = _f3(px, py, obs, p)
    f3 *= a3
    phi -= f3
    return phi


def take_rows(obs: Observation, rows: NDArray[np.intp]) -> Observation:
    """The observation of the agents ``rows`` only (a shared front stays shared)."""
    return Observation(
        position=obs.position[rows], obstacles=obs.obstacles[rows],
        obstacle_mask=obs.obstacle_mask[rows], drones=obs.drones[rows],
        drone_mask=obs.drone_mask[rows],
        front=obs.front if obs.front.ndim == 3 else obs.front[rows],
        front_offset=None if obs.front_offset is None else obs.front_offset[rows],
    )
