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

from companion.core import kernels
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

    A compiled loop per agent (``companion.core.kernels._track_update``) of these steps, in
    this arithmetic:

    1. The gate of a track: window = max(dt + unseen, min_window_s), motion = max_speed *
       window + ``GATE_SLACK_M``; with independent noise gate_sigmas * sqrt(variance +
       sigma^2) + motion, else motion alone (a fixed offset moves with the obstacle: frame
       to frame only the motion shows). A pair is allowed when the squared distance is <=
       gate^2 (squares throughout: the same order, no square root per pair), the track is
       active and the point real. Association: a pair alone in its row and its column is
       mutual and conflicts with nothing, taken at once (most pairs are, when obstacles are
       farther apart than their gates); then rounds of mutual nearest neighbours (the
       lexicographically smallest (distance, k, m) pair is always mutual, so each round
       assigns at least one pair where any is left, and the result is the greedy
       closest-pair-first assignment), at most min(K, M) rounds.
    2. The filter. Independent noise: a random-walk Kalman filter (process noise q = (speed
       bound x dt)^2; none for a static obstacle, whose estimate then is the running mean):
       p = variance + q, gain = p / (p + sigma^2) (1 where that is not > 0), estimate +=
       gain (z - estimate), variance = (1 - gain) p. What a track claims for the safety
       margin has two parts: ``doubt_m2``, the same error propagation ((1 - gain)^2 (doubt +
       q) + gain^2 sigma^2: the noise averaging out), and ``bias_m``, what ambiguous updates
       may have added: (1 - gain) bias + gain x confusion. An update is ambiguous unless its
       track had one point in its gate and that point one track in its own: the point it
       took may then be the neighbour's, off by about the distance between the two
       (nearest-neighbour association even prefers such points, so the innovations cannot
       show it); the confusion is min(nearest other active track, gate), 0 when unambiguous.
       Such errors repeat rather than average out, so they add up linearly with the gain.
       Fixed noise: the newest point itself, variance and doubt sigma^2, bias 0.
    3. The velocity (with a speed bound > 0), from two successive estimates over
       max(dt, 1e-9): the raw one at the second observation, then smoothed by
       ``velocity_gain``; none (0) for a static obstacle. A track that took no point keeps
       its estimate, its time unseen grows by dt, and with independent noise and a speed
       bound its variance and doubt grow by (speed bound x dt)^2.
    4. Jumps: min(points no track took, active tracks that took none though in view: their
       distance plus gate < view_range_m); where there is one, those tracks are ``suspect``.
       A track unseen longer than ``forget_after_s`` is dropped.
    5. New tracks for the points nobody took: the j-th such point to the j-th free slot; with
       more new points than free slots (rare), the longest-unseen tracks that took nothing
       now are evicted for them (ties in slot order); what is left is ``unstored``. Free
       slots carry zeros, so that a track's history never leaks into its successor.

    Each column alone: a batch equals its columns run one at a time, bit for bit.
    """
    (north, east, vel_n, vel_e, variance, count, unseen, doubt, bias, jumps, suspect,
     unstored) = kernels.track_update(
        tracks.north_m, tracks.east_m, tracks.vel_north_m_s, tracks.vel_east_m_s,
        tracks.variance_m2, tracks.count, tracks.unseen_s, tracks.doubt_m2, tracks.bias_m,
        points, mask, sigma_m, dt_s, position, view_range_m, params.max_speed_m_s,
        params.independent_noise, params.gate_sigmas, params.forget_after_s,
        params.min_window_s, params.velocity_gain, GATE_SLACK_M)
    out = Tracks(north_m=north, east_m=east, vel_north_m_s=vel_n, vel_east_m_s=vel_e,
                 variance_m2=variance, count=count, unseen_s=unseen, doubt_m2=doubt,
                 bias_m=bias)
    return out, TrackUpdate(jumps=jumps, suspect=suspect, unstored=unstored)
