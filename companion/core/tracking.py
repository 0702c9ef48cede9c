"""Tracks of point obstacles from unlabelled observations, batched (the safe variant).

Perception hands each agent a list of points with no identities, in no meaningful order. The
tracker keeps up to ``capacity`` tracks per agent and, at every decision,

1. associates the new points with the tracks by gated nearest neighbour: a pair is allowed only
   if the point lies within the track's gate (the farthest the obstacle can have moved since
   it was last seen, plus what the noise allows), and pairs are taken in rounds of mutual
   nearest neighbours, which gives exactly the greedy "closest pair first" assignment;
2. updates the associated tracks: when the noise is drawn anew at every observation, a scalar
   Kalman filter per axis (a static obstacle's estimate is the running mean of its points);
   the uncertainty a track claims tightens with it only on unambiguous updates (among
   neighbours closer than the noise, the point a track takes may be a neighbour's, and
   nearest-neighbour association even prefers such points, so nothing in the innovations
   shows it); when the noise is a fixed offset per obstacle, the newest point itself
   (repeating a biased view adds no information, so the uncertainty stays the perception's);
3. estimates a velocity from two successive estimates (no velocity before the second
   observation) and smooths it;
4. starts a track for every point no track took, and forgets a track unseen for
   ``forget_after_s``.

A point with no track in reach while a track that should have been in view went unseen is a
*jump*: the same obstacle, displaced faster than ``max_speed_m_s`` allows (or a corrupt
sender). It is counted; the point starts its own track and the old track is kept until it is
forgotten, so the safety layer avoids both places.

Arrays are laid out (K, B): the track axis first, the long batch axis last (numpy is fastest
along a long trailing axis, as in ``companion.core.reward``). Every step is a per-column
function, so a batch equals its columns run one at a time, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.core.geometry import FloatArray

BoolArray = NDArray[np.bool_]
CountArray = NDArray[np.int32]

#: Distances are compared with this slack (metres): a walker that moves exactly its bound
#: must stay associated despite rounding (the live world rounds points to 0.1 mm).
GATE_SLACK_M = 1e-3


@dataclass(frozen=True, slots=True)
class TrackerParams:
    """How obstacles are tracked; built from the mission by ``companion.mission.safe_params``
    (docs/safe-planner.md has the keys)."""

    capacity: int = 16  # tracks per agent
    max_speed_m_s: float = 0.0  # the obstacles' speed bound (0: they do not move)
    independent_noise: bool = False  # the noise is drawn anew at every observation
    gate_sigmas: float = 3.0  # gate = this many sigmas of the noise, plus the motion bound
    forget_after_s: float = 3.0  # a track unseen this long is dropped
    #: The shortest window the speed bound is counted over: obstacles that walk a whole step
    #: at once (the simulated world's, every decision period) move that far even between two
    #: observations closer together than the period.
    min_window_s: float = 0.0
    velocity_gain: float = 0.5  # smoothing of the velocity after the second observation


@dataclass(frozen=True, slots=True)
class Tracks:
    """K track slots for B agents; every array is (K, B). ``count`` 0 marks a free slot."""

    north_m: FloatArray
    east_m: FloatArray
    vel_north_m_s: FloatArray
    vel_east_m_s: FloatArray
    variance_m2: FloatArray  # per-axis variance of the position estimate
    count: CountArray  # observations absorbed
    unseen_s: FloatArray  # time since the track last took a point
    doubt_m2: FloatArray  # per-axis variance of the estimate's averaged-out error (update)
    bias_m: FloatArray  # what ambiguous updates may have displaced the estimate by (update)

    @property
    def uncertainty(self) -> tuple[FloatArray, FloatArray]:
        """(sigma_m, bias_m): the safety margin of a track is k * sigma_m + bias_m."""
        return np.sqrt(self.doubt_m2), self.bias_m

    @property
    def active(self) -> BoolArray:
        out: BoolArray = self.count > 0
        return out

    @property
    def has_velocity(self) -> BoolArray:
        """A velocity needs at least two observations."""
        out: BoolArray = self.count >= 2
        return out

    def take(self, columns: NDArray[np.intp]) -> Tracks:
        """The tracks of the agents ``columns`` (the engine drops finished episodes)."""
        return Tracks(
            north_m=self.north_m[:, columns], east_m=self.east_m[:, columns],
            vel_north_m_s=self.vel_north_m_s[:, columns],
            vel_east_m_s=self.vel_east_m_s[:, columns],
            variance_m2=self.variance_m2[:, columns], count=self.count[:, columns],
            unseen_s=self.unseen_s[:, columns], doubt_m2=self.doubt_m2[:, columns],
            bias_m=self.bias_m[:, columns],
        )


@dataclass(frozen=True, slots=True)
class TrackUpdate:
    """What one update saw. jumps: (B,) points that appeared as an expected track vanished;
    suspect: (K, B) those vanished tracks where there was a jump (the safety layer keeps
    clear of their old place too, whatever the view says); unstored: (M, B) points no slot
    could hold (the safety layer still avoids them)."""

    jumps: CountArray
    suspect: BoolArray
    unstored: BoolArray


def empty_tracks(capacity: int, b: int) -> Tracks:
    zeros = np.zeros((capacity, b))
    return Tracks(
        north_m=zeros, east_m=zeros.copy(), vel_north_m_s=zeros.copy(),
        vel_east_m_s=zeros.copy(), variance_m2=zeros.copy(),
        count=np.zeros((capacity, b), np.int32), unseen_s=zeros.copy(),
        doubt_m2=zeros.copy(), bias_m=zeros.copy(),
    )


def gate_m(params: TrackerParams, tracks: Tracks, sigma_m: FloatArray,
           dt_s: FloatArray) -> FloatArray:
    """(K, B): how far from a track a point may lie and still be that obstacle: as far as it
    can have moved since the track last took a point, plus what the noise allows."""
    window = np.maximum(dt_s[None, :] + tracks.unseen_s, params.min_window_s)
    motion = params.max_speed_m_s * window + GATE_SLACK_M
    if not params.independent_noise:
        # A fixed offset moves with the obstacle: frame to frame only the motion shows.
        out: FloatArray = np.broadcast_to(motion, tracks.north_m.shape).copy()
        return out
    spread = np.sqrt(tracks.variance_m2 + (sigma_m * sigma_m)[None, :])
    out = params.gate_sigmas * spread + motion
    return out


def _associate(d: FloatArray, valid: BoolArray) -> BoolArray:
    """(K, M, B) distances (or their squares) and allowed pairs -> a one-to-one assignment,
    (K, M, B).

    Rounds of mutual nearest neighbours: the lexicographically smallest (distance, k, m) pair
    is always mutual, so each round assigns at least one pair where any is left, and the
    result is the greedy closest-pair-first assignment. A column with nothing left is not
    changed by further rounds, so stopping when no column has a pair left keeps every column
    independent of the others.
    """
    k_n, m_n, _ = d.shape
    # A pair alone in its row and its column is mutual and conflicts with nothing: taken at
    # once (most pairs are, when obstacles are farther apart than their gates).
    alone: BoolArray = (valid & (valid.sum(axis=1) == 1)[:, None, :]
                        & (valid.sum(axis=0) == 1)[None, :, :])
    assigned = alone.copy()
    rows_done: BoolArray = np.any(alone, axis=1)
    cols_done: BoolArray = np.any(alone, axis=0)
    valid = valid & ~rows_done[:, None, :] & ~cols_done[None, :, :]
    k_ix = np.arange(k_n)[:, None, None]
    m_ix = np.arange(m_n)[None, :, None]
    for _ in range(min(k_n, m_n)):
        if not valid.any():
            break
        dm = np.where(valid, d, np.inf)
        best_k = np.argmin(dm, axis=0)  # (M, B) nearest track of each point
        best_m = np.argmin(dm, axis=1)  # (K, B) nearest point of each track
        mutual = valid & (best_k[None, :, :] == k_ix) & (best_m[:, None, :] == m_ix)
        assigned |= mutual
        row_used = mutual.any(axis=1)
        col_used = mutual.any(axis=0)
        valid &= ~row_used[:, None, :] & ~col_used[None, :, :]
    return assigned


def update(
    params: TrackerParams,
    tracks: Tracks,
    points: FloatArray,
    mask: BoolArray,
    sigma_m: FloatArray,
    dt_s: FloatArray,
    position: FloatArray,
    view_range_m: float,
) -> tuple[Tracks, TrackUpdate]:
    """Absorb one observation per agent.

    points (B, M, 2), mask (B, M) (rows beyond an agent's count are padding); sigma_m (B,) the
    perception's per-axis sigma; dt_s (B,) time since the previous observation; position (B, 2)
    the agent's cell (a track farther than ``view_range_m`` may go unseen without a jump).
    """
    zn = np.ascontiguousarray(points[:, :, 0].T)  # (M, B)
    ze = np.ascontiguousarray(points[:, :, 1].T)
    obs = np.ascontiguousarray(mask.T)
    active = tracks.active
    var_obs = sigma_m * sigma_m  # (B,)

    dn = zn[None, :, :] - tracks.north_m[:, None, :]  # (K, M, B)
    de = ze[None, :, :] - tracks.east_m[:, None, :]
    d2 = dn * dn + de * de
    gate = gate_m(params, tracks, sigma_m, dt_s)
    # Squared distances throughout: the same order, no square root of (K, M, B).
    valid = (d2 <= (gate * gate)[:, None, :]) & active[:, None, :] & obs[None, :, :]
    assigned = _associate(d2, valid)
    matched: BoolArray = np.any(assigned, axis=1)  # (K, B)
    taken: BoolArray = np.any(assigned, axis=0)  # (M, B)
    # The point each track took (0 where none): gathered, not summed over a one-hot.
    if zn.shape[0]:
        took = np.argmax(assigned, axis=1)  # (K, B)
        z_n = np.where(matched, np.take_along_axis(zn, took, axis=0), 0.0)
        z_e = np.where(matched, np.take_along_axis(ze, took, axis=0), 0.0)
    else:  # nothing perceived: nothing taken
        took = np.zeros(matched.shape, np.intp)
        z_n = z_e = np.zeros(matched.shape)

    # 2. The filter. Independent noise: a random-walk Kalman filter (process noise from the
    # speed bound; none for a static obstacle, whose estimate then is the running mean).
    # Its variance sets the gain. What a track claims for the safety margin has two parts:
    # ``doubt_m2``, the same error propagation (the noise averaging out), and ``bias_m``, what
    # ambiguous updates may have added. An update is ambiguous when another point was in the
    # track's gate or its point in another track's gate: the point it took may then be the
    # neighbour's, off by about the distance between the two (nearest-neighbour association
    # even prefers such points, so the innovations cannot show it), and such errors repeat
    # rather than average out, so they add up linearly with the filter's gain.
    bias = tracks.bias_m
    if params.independent_noise:
        step_m = params.max_speed_m_s * dt_s
        q = (step_m * step_m)[None, :]
        p_pred = tracks.variance_m2 + q
        c_pred = tracks.doubt_m2 + q
        denom = p_pred + var_obs[None, :]
        gain = np.divide(p_pred, denom, out=np.ones_like(p_pred), where=denom > 0.0)
        new_n = tracks.north_m + gain * (z_n - tracks.north_m)
        new_e = tracks.east_m + gain * (z_e - tracks.east_m)
        new_var = (1.0 - gain) * p_pred
        kept = 1.0 - gain
        new_doubt = kept * kept * c_pred + gain * gain * var_obs[None, :]
        per_track = valid.sum(axis=1)  # (K, B)
        per_point = valid.sum(axis=0)  # (M, B)
        clear = (per_track == 1) & matched & (
            np.take_along_axis(per_point == 1, took, axis=0) if zn.shape[0] else False)
        sep_n = tracks.north_m[:, None, :] - tracks.north_m[None, :, :]
        sep_e = tracks.east_m[:, None, :] - tracks.east_m[None, :, :]
        others = active[None, :, :] & ~np.eye(len(active), dtype=bool)[:, :, None]
        neighbour = np.where(others, np.sqrt(sep_n * sep_n + sep_e * sep_e), np.inf).min(
            axis=1, initial=np.inf)
        confusion = np.minimum(neighbour, gate)
        new_bias = kept * tracks.bias_m + gain * np.where(clear, 0.0, confusion)
    else:
        new_n, new_e = z_n, z_e
        new_var = np.broadcast_to(var_obs[None, :], tracks.north_m.shape).copy()
        new_doubt = new_var
        new_bias = np.zeros_like(new_var)
    # 3. The velocity, from two successive estimates; none for a static obstacle.
    if params.max_speed_m_s > 0.0:
        inv_dt = 1.0 / np.maximum(dt_s, 1e-9)[None, :]
        raw_vn = (new_n - tracks.north_m) * inv_dt
        raw_ve = (new_e - tracks.east_m) * inv_dt
        first = tracks.count == 1
        g = params.velocity_gain
        vn = np.where(first, raw_vn, tracks.vel_north_m_s + g * (raw_vn - tracks.vel_north_m_s))
        ve = np.where(first, raw_ve, tracks.vel_east_m_s + g * (raw_ve - tracks.vel_east_m_s))
    else:
        vn = ve = np.zeros_like(new_n)

    north = np.where(matched, new_n, tracks.north_m)
    east = np.where(matched, new_e, tracks.east_m)
    vel_n = np.where(matched, vn, tracks.vel_north_m_s)
    vel_e = np.where(matched, ve, tracks.vel_east_m_s)
    unseen = np.where(matched, 0.0, tracks.unseen_s + dt_s[None, :])
    variance = np.where(matched, new_var, tracks.variance_m2)
    doubt = np.where(matched, new_doubt, tracks.doubt_m2)
    bias = np.where(matched, new_bias, bias)
    if params.independent_noise and params.max_speed_m_s > 0.0:
        grow = params.max_speed_m_s * dt_s
        variance = np.where(matched | ~active, variance, variance + (grow * grow)[None, :])
        doubt = np.where(matched | ~active, doubt, doubt + (grow * grow)[None, :])
    count = np.where(matched, tracks.count + 1, tracks.count).astype(np.int32)
    unseen = np.where(active | matched, unseen, 0.0)

    # Jumps: a point no track took while a track that should have been in view went unseen.
    fresh = obs & ~taken  # (M, B)
    far_n = tracks.north_m - position[None, :, 0]
    far_e = tracks.east_m - position[None, :, 1]
    in_view = np.sqrt(far_n * far_n + far_e * far_e) + gate < view_range_m
    vanished = active & ~matched & in_view
    jumps = np.minimum(fresh.sum(axis=0), vanished.sum(axis=0)).astype(np.int32)
    suspect = vanished & (jumps > 0)[None, :]

    # Forget what has been unseen too long (a static obstacle is never forgotten while seen).
    count = np.where(unseen > params.forget_after_s, 0, count).astype(np.int32)

    # 4. New tracks for the points nobody took: the j-th such point goes to the j-th free slot.
    # (Nothing to do where no point is new, as in the steady state: skipped then, which
    # changes no column.)
    unstored: BoolArray = np.zeros_like(fresh)
    if fresh.any():
        free = count == 0
        rank_m = np.cumsum(fresh, axis=0) - 1  # (M, B)
        rank_k = np.cumsum(free, axis=0) - 1  # (K, B)
        place = fresh[None, :, :] & free[:, None, :] & (rank_m[None, :, :] == rank_k[:, None, :])
        spawned: BoolArray = np.any(place, axis=1)  # (K, B)
        unstored = fresh & ~np.any(place, axis=0)
        if unstored.any():
            # More new points than free slots (rare): evict the longest-unseen tracks that
            # took nothing now, column by column. Each column alone: batching changes nothing.
            for b in np.flatnonzero(unstored.any(axis=0)):
                spare = np.flatnonzero(~matched[:, b] & ~spawned[:, b])
                order = spare[np.argsort(-unseen[spare, b], kind="stable")]
                for m, k in zip(np.flatnonzero(unstored[:, b]), order, strict=False):
                    place[k, m, b] = True
                    spawned[k, b] = True
                    unstored[m, b] = False
        put = place.astype(np.float64)
        north = np.where(spawned, (put * zn[None, :, :]).sum(axis=1), north)
        east = np.where(spawned, (put * ze[None, :, :]).sum(axis=1), east)
        vel_n = np.where(spawned, 0.0, vel_n)
        vel_e = np.where(spawned, 0.0, vel_e)
        variance = np.where(spawned, var_obs[None, :], variance)
        doubt = np.where(spawned, var_obs[None, :], doubt)
        bias = np.where(spawned, 0.0, bias)
        count = np.where(spawned, 1, count).astype(np.int32)
        unseen = np.where(spawned, 0.0, unseen)
    # Free slots carry zeros, so that a track's history never leaks into its successor.
    live = count > 0
    out = Tracks(
        north_m=np.where(live, north, 0.0), east_m=np.where(live, east, 0.0),
        vel_north_m_s=np.where(live, vel_n, 0.0), vel_east_m_s=np.where(live, vel_e, 0.0),
        variance_m2=np.where(live, variance, 0.0), count=count,
        unseen_s=np.where(live, unseen, 0.0), doubt_m2=np.where(live, doubt, 0.0),
        bias_m=np.where(live, bias, 0.0),
    )
    return out, TrackUpdate(jumps=jumps, suspect=suspect & live, unstored=unstored)
