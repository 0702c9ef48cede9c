"""The safe variant: the paper's planner behind a safety layer, spreading along the front.

One decision for B agents (docs/safe-planner.md):

1. the perceived obstacles (unlabelled points) update the obstacle tracks
   (``companion.core.tracking``), the perceived drones their team slots (filtered the same way
   when the noise is drawn per observation);
2. outside the safety zone, the paper's planner (``companion.core.planner``, unchanged) learns
   and proposes an action from the tracked world; once a drone has been in the zone (its own
   view), it spreads along the front instead (``companion.core.coverage``);
3. the proposal is checked against the newest observation (``companion.core.safety``): flown
   when admissible, else the admissible move the proposer ranks best (for the paper's planner:
   the reward on the newest observation, not the Q it learned on older ones), else the move of
   largest slack.

The paper's learning state is kept exactly as the paper updates it, except that the action
whose reward is realised at the next decision is the one flown and, with ``[safe]
obstacle_term = "depth"``, that its rewards take log(1 + f2) for eq 4's f2. Like the rest of
the core it reads no clock, draws nothing itself (the caller passes the paper's two
uniforms) and is a per-agent function, so a batch equals its agents run one at a time.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from companion.core import coverage, kernels, safety, tracking
from companion.core.actions import UNIT_MOVES, Action
from companion.core.geometry import FloatArray, distance_to_segments_pb
from companion.core.planner import (
    EXPLORE,
    NO_ACTION,
    PlannerParams,
    PlannerState,
    initial_state,
    step_with_potential,
)
from companion.core.reward import Observation

BoolArray = NDArray[np.bool_]
CountArray = NDArray[np.int32]

COVER = 3  # the phase of a decision taken to spread along the front (S1 = 1, S2 = 2)

# Of each action (hold, E, W, N, S): the move to its right, to its left, and back.
RIGHT = np.array([0, Action.SOUTH, Action.NORTH, Action.EAST, Action.WEST], np.intp)
LEFT = np.array([0, Action.NORTH, Action.SOUTH, Action.WEST, Action.EAST], np.intp)
BACK = np.array([0, Action.WEST, Action.EAST, Action.SOUTH, Action.NORTH], np.intp)


@dataclass(frozen=True, slots=True)
class SafeParams:
    """Everything the safe variant adds to the paper's planner; mission keys in
    docs/safe-planner.md."""

    safety: safety.SafetyParams = field(default_factory=safety.SafetyParams)
    tracker: tracking.TrackerParams = field(default_factory=tracking.TrackerParams)
    coverage: coverage.CoverageParams = field(default_factory=coverage.CoverageParams)
    spread: bool = True  # spread along the front once in the zone
    drone_speed_m_s: float = 1.0  # another drone's speed bound: one step per period
    view_range_m: float = np.inf  # beyond this, an unseen obstacle or drone is no surprise
    #: The view is complete: every obstacle within ``view_range_m`` is perceived (the
    #: simulated worlds' rule). Then where nothing was seen is clear ground
    #: (``safety.cleared_slack``); only with obstacles that do not move.
    complete_view: bool = False
    cleared_capacity: int = 64  # clear views remembered per agent (the oldest go first)
    #: "paper": the planner learns from eq 4's f2; "depth": from log(1 + f2), the same far
    #: from the obstacles and the depth inside R_o (metres) near them (docs/safe-planner.md).
    obstacle_term: str = "paper"


@dataclass(frozen=True, slots=True)
class Team:
    """The other drones of the team, one slot each (team order without the agent), (K, B)."""

    north_m: FloatArray
    east_m: FloatArray
    variance_m2: FloatArray
    unseen_s: FloatArray
    known: BoolArray  # seen at least once

    def take(self, columns: NDArray[np.intp]) -> Team:
        return Team(self.north_m[:, columns], self.east_m[:, columns],
                    self.variance_m2[:, columns], self.unseen_s[:, columns],
                    self.known[:, columns])


@dataclass(frozen=True, slots=True)
class Follow:
    """Going around an obstacle after a refused move, per agent (B,): the heading (the last
    move made while going around; 0: not going around), the sense (+1: the obstacle on the
    left, -1: on the right) and how far from its goal the drone was when the move was refused
    (it leaves the obstacle's edge only once the proposal is admissible and it is closer)."""

    heading: NDArray[np.int8]
    sense: NDArray[np.int8]
    hit_m: FloatArray


@dataclass(frozen=True, slots=True)
class SafeState:
    planner: PlannerState
    tracks: tracking.Tracks
    team: Team
    spreading: BoolArray  # (B,) has been in the zone: spreads along the front
    at_goal: CountArray  # (B,) consecutive decisions holding at the goal
    follow: Follow  # going around what refused a move (``_route``)
    goal: FloatArray  # (B, 2) the goal cell chosen at the middle of its stretch (NaN: none)
    #: Clear views (``SafeParams.complete_view``): (C, B) cells from which nothing was in view,
    #: each with how far it is known clear (the view range less the vehicle's lag), NaN for
    #: none yet; newest in slot ``cleared_next - 1`` (a ring).
    cleared_north_m: FloatArray = field(default_factory=lambda: np.zeros((0, 0)))
    cleared_east_m: FloatArray = field(default_factory=lambda: np.zeros((0, 0)))
    cleared_radius_m: FloatArray = field(default_factory=lambda: np.zeros((0, 0)))
    cleared_next: CountArray = field(default_factory=lambda: np.zeros(0, np.int32))

    def take(self, rows: NDArray[np.intp]) -> SafeState:
        """The agents ``rows`` (the engine drops finished episodes)."""
        p = self.planner
        return SafeState(
            planner=PlannerState(q=p.q[rows], phase=p.phase[rows], p0=p.p0[rows],
                                 pending=p.pending[rows], prev_position=p.prev_position[rows]),
            tracks=self.tracks.take(rows), team=self.team.take(rows),
            spreading=self.spreading[rows], at_goal=self.at_goal[rows],
            follow=Follow(self.follow.heading[rows], self.follow.sense[rows],
                          self.follow.hit_m[rows]),
            goal=self.goal[rows],
            cleared_north_m=self.cleared_north_m[:, rows],
            cleared_east_m=self.cleared_east_m[:, rows],
            cleared_radius_m=self.cleared_radius_m[:, rows],
            cleared_next=self.cleared_next[rows],
        )


@dataclass(frozen=True, slots=True)
class SafeInputs:
    """What a safe decision needs besides the observation, per agent.

    sigma_m (B,): the perception's per-axis sigma; dt_s (B,): time since the previous
    decision's observation; right_of_way (B, K): the other drone in slot k goes first (so we
    yield to it); allowed (B, 5): each action's target inside the geofence; anonymous (B, A, 2)
    and anonymous_mask (B, A): drones perceived with no identity (treated as going first,
    unfiltered); lag_m (B,) or None (none): how far the vehicle is from the cell it decides
    from. Onboard a vehicle trails its setpoint; its real path, from where it is to the
    target, stays within (1 - s) ``lag_m`` of the straight one from the cell at the move's
    fraction s, so every disc starts ``lag_m`` wider and shrinks back over the move
    (``safety.Items.with_lag``): the slack from the cell bounds the real path's.
    """

    sigma_m: FloatArray
    dt_s: FloatArray
    right_of_way: BoolArray
    allowed: BoolArray
    anonymous: FloatArray
    anonymous_mask: BoolArray
    lag_m: FloatArray | None = None


@dataclass(frozen=True, slots=True)
class SafeDecision:
    """One safe decision for B agents; the first five fields as ``planner.Decision``."""

    action: NDArray[np.int8]
    phase: NDArray[np.int8]  # EXPLORE, EXPLOIT or COVER
    target: FloatArray
    q: FloatArray
    p0: FloatArray
    proposal: NDArray[np.int8]  # what the planner (or the spreading) proposed
    how: NDArray[np.int8]  # safety.KEPT, REPLACED or FALLBACK
    slack_m: FloatArray  # (B, 5) each action's slack (>= 0: admissible but for the fence)
    goal: FloatArray  # (B, 2) the spreading goal cell (the cell itself when not spreading)
    at_goal: BoolArray
    jumps: CountArray  # obstacle points this decision that jumped (tracking.update)
    front_ok: BoolArray  # False: the front collapsed (no stretch to take)


def initial_safe_state(params: PlannerParams, safe: SafeParams, position: FloatArray,
                       u: FloatArray, n_others: int) -> SafeState:
    """Fresh state for B agents at ``position`` (B, 2): the paper's (``initial_state``) and
    empty tracks."""
    b = position.shape[0]
    z = np.zeros((n_others, b))
    c = safe.cleared_capacity if safe.complete_view else 0
    return SafeState(
        planner=initial_state(params, position, u),
        tracks=tracking.empty_tracks(safe.tracker.capacity, b),
        team=Team(z, z.copy(), z.copy(), z.copy(), np.zeros((n_others, b), bool)),
        spreading=np.zeros(b, bool),
        at_goal=np.zeros(b, np.int32),
        follow=Follow(np.zeros(b, np.int8), np.zeros(b, np.int8), np.full(b, np.inf)),
        goal=np.full((b, 2), np.nan),
        cleared_north_m=np.full((c, b), np.nan), cleared_east_m=np.full((c, b), np.nan),
        cleared_radius_m=np.full((c, b), np.nan), cleared_next=np.zeros(b, np.int32),
    )


def _update_team(safe: SafeParams, team: Team, obs: Observation, sigma_m: FloatArray,
                 dt_s: FloatArray) -> Team:
    """The other drones' slots: the newest view where a drone is seen (filtered as obstacles
    are when the noise is independent), the last estimate where it is not."""
    zn = np.ascontiguousarray(obs.drones[:, :, 0].T)  # (K, B)
    ze = np.ascontiguousarray(obs.drones[:, :, 1].T)
    seen = np.ascontiguousarray(obs.drone_mask.T)
    var_obs = (sigma_m * sigma_m)[None, :]
    if safe.tracker.independent_noise:
        move = safe.drone_speed_m_s * dt_s
        p_pred = team.variance_m2 + (move * move)[None, :]
        denom = p_pred + var_obs
        gain = np.divide(p_pred, denom, out=np.ones_like(p_pred), where=denom > 0.0)
        gain = np.where(team.known, gain, 1.0)  # the first view is taken as it is
        new_n = team.north_m + gain * (zn - team.north_m)
        new_e = team.east_m + gain * (ze - team.east_m)
        new_var = np.where(team.known, (1.0 - gain) * p_pred, var_obs)
        grown = team.variance_m2 + (move * move)[None, :]
    else:
        new_n, new_e = zn, ze
        new_var = np.broadcast_to(var_obs, zn.shape)
        grown = team.variance_m2
    return Team(
        north_m=np.where(seen, new_n, team.north_m),
        east_m=np.where(seen, new_e, team.east_m),
        variance_m2=np.where(seen, new_var, grown),
        unseen_s=np.where(seen, 0.0, team.unseen_s + dt_s[None, :]),
        known=team.known | seen,
    )


def _items(safe: SafeParams, tracks: tracking.Tracks, tu: tracking.TrackUpdate,
           obs: Observation, team: Team, inputs: SafeInputs) -> tuple[safety.Items, int]:
    """Everything to keep clear of, as discs that do not move (``safety.Items``), (J, B), and
    how many of the rows (the first) are obstacles."""
    sp = safe.safety
    base = sp.collision_radius_m + sp.margin_m
    k = sp.margin_sigmas
    reach_obs = sp.obstacle_speed_m_s * sp.horizon_s
    # A track: radius (base + k sqrt(doubt) + bias) + speed x unseen, growth reach_obs. A
    # track that took no point now stands for an obstacle that is not perceived: beyond the
    # view range (perception sends everything within it). When the view reaches farther than
    # such an obstacle could close in during the move (its clearance, its reach and our step),
    # it cannot be hit, and its stale place must not block moves; otherwise it is kept, its
    # disc grown by how far it may have gone since. (Wherever it went, it is beyond the view
    # now: how long ago it was seen does not enter the test.) (The view is the vehicle's,
    # which may trail the cell by its lag.) Where a point jumped, the view is not trusted:
    # the place it jumped from stays avoided. Other drones: radius base + k sqrt(variance),
    # the right-of-way rule of companion.core.safety for the growth, kept where seen now.
    # A compiled loop (``companion.core.kernels._discs``) fills those rows.
    unstored = tu.unstored
    extra = unstored.any()  # points no track could hold: avoided as they are
    n_k = tracks.north_m.shape[0]
    n_obstacle_rows = n_k + (unstored.shape[0] if extra else 0)
    n_any = inputs.anonymous.shape[1]
    n_rows = n_obstacle_rows + team.north_m.shape[0] + n_any
    b = tracks.north_m.shape[1]
    radius = np.empty((n_rows, b))
    grow = np.empty((n_rows, b))
    valid = np.empty((n_rows, b), bool)
    kernels.discs(tracks.doubt_m2, tracks.bias_m, tracks.unseen_s, tracks.count, tu.suspect,
                  team.variance_m2, team.unseen_s, team.known, inputs.right_of_way,
                  inputs.lag_m, base, k, sp.obstacle_speed_m_s, reach_obs, sp.drone_reach_m,
                  safe.view_range_m, n_obstacle_rows, radius, grow, valid)
    north = [tracks.north_m]
    east = [tracks.east_m]
    sig = inputs.sigma_m[None, :]
    if extra:
        pn = np.ascontiguousarray(obs.obstacles[:, :, 0].T)
        north.append(pn)
        east.append(np.ascontiguousarray(obs.obstacles[:, :, 1].T))
        radius[n_k:n_obstacle_rows] = base + k * sig + np.zeros_like(pn)
        grow[n_k:n_obstacle_rows] = reach_obs
        valid[n_k:n_obstacle_rows] = unstored
    north.append(team.north_m)
    east.append(team.east_m)
    if n_any:
        an = np.ascontiguousarray(inputs.anonymous[:, :, 0].T)
        north.append(an)
        east.append(np.ascontiguousarray(inputs.anonymous[:, :, 1].T))
        radius[n_rows - n_any:] = base + k * sig + np.zeros_like(an)
        grow[n_rows - n_any:] = sp.drone_reach_m
        valid[n_rows - n_any:] = inputs.anonymous_mask.T
    zeros = np.zeros((n_rows, b))
    return safety.Items(np.concatenate(north), np.concatenate(east), zeros, zeros, radius,
                        grow, valid), n_obstacle_rows


def _cleared(safe: SafeParams, state: SafeState, obs: Observation, cell: FloatArray,
             lag_m: FloatArray | None
             ) -> tuple[FloatArray, FloatArray, FloatArray, CountArray]:
    """The clear views after this observation: the cell is added (in the ring's next slot)
    where nothing is in view now, known clear to the view range less the vehicle's lag."""
    north, east, radius = state.cleared_north_m, state.cleared_east_m, state.cleared_radius_m
    nxt = state.cleared_next
    if not safe.complete_view:
        return north, east, radius, nxt
    c = north.shape[0]
    empty = ~obs.obstacle_mask.any(axis=1)
    clear_m = safe.view_range_m - (0.0 if lag_m is None else lag_m)
    add = empty & (clear_m > 0.0)
    if not add.any():
        return north, east, radius, nxt
    # A cell already the newest clear view is not stored again (a hover fills no ring).
    last = (nxt - 1) % c
    cols = np.arange(cell.shape[0])
    same = ((north[last, cols] == cell[:, 0]) & (east[last, cols] == cell[:, 1])
            & (radius[last, cols] >= clear_m))
    add &= ~same
    ix = np.flatnonzero(add)
    slot = nxt[ix] % c
    north, east, radius = north.copy(), east.copy(), radius.copy()
    north[slot, ix] = cell[ix, 0]
    east[slot, ix] = cell[ix, 1]
    radius[slot, ix] = np.broadcast_to(clear_m, cell.shape[:1])[ix]
    nxt = np.where(add, (nxt + 1) % c, nxt).astype(np.int32)
    return north, east, radius, nxt


def _cv_slack(safe: SafeParams, tracks: tracking.Tracks, position: FloatArray, step_m: float,
              dt_s: FloatArray, lag_m: FloatArray | None) -> FloatArray | None:
    """With an acceleration bound, a track with a velocity also lies in a disc around its
    constant-velocity prediction: (5, K, B) slack against that disc, or None."""
    sp = safe.safety
    if sp.obstacle_accel_m_s2 is None or not tracks.has_velocity.any():
        return None
    horizon = sp.horizon_s
    k = sp.margin_sigmas
    # The velocity from two estimates is off by up to k sigma sqrt(2) / dt, and by a dt / 2
    # of acceleration; over the horizon the obstacle deviates by a T^2 / 2 more (the
    # quadratic growth bounded by a linear one: s^2 <= s on [0, 1]).
    dt = np.maximum(dt_s, 1e-9)[None, :]
    sigma, bias = tracks.uncertainty
    v_err = (k * np.sqrt(2.0) * sigma + 2.0 * bias) / dt + sp.obstacle_accel_m_s2 * dt / 2.0
    grow = v_err * horizon + 0.5 * sp.obstacle_accel_m_s2 * horizon * horizon
    base = sp.collision_radius_m + sp.margin_m + k * sigma + bias
    items = safety.Items(
        tracks.north_m, tracks.east_m, tracks.vel_north_m_s * horizon,
        tracks.vel_east_m_s * horizon, base, grow, tracks.has_velocity)
    return safety.slack(position, step_m, items if lag_m is None else items.with_lag(lag_m))


def _route(safe: SafeParams, state: SafeState, proposal: NDArray[np.int8], score: FloatArray,
           reward_score: FloatArray, slack: FloatArray, allowed: BoolArray,
           preferred: BoolArray, to_goal: FloatArray, fallback_ok: BoolArray | None = None
           ) -> tuple[NDArray[np.int8], NDArray[np.int8], Follow]:
    """The move to fly: the proposal when admissible, else around what refuses it.

    A refused move starts going around the obstacle's edge (the Bug2 rule on the grid): turn
    to the side whose move the newest reward prefers, then keep the obstacle on that side,
    trying at each decision to turn towards it, go straight, turn away, go back, in that
    order. The drone leaves the edge when the proposal is admissible again and it is closer to
    its goal than where it was refused, so it does not swing back into the same pocket, or
    when no move is constrained any more (the edge is lost). A
    refused hold (something closing in) takes the admissible move of best reward. With nothing
    admissible, the move of largest slack (``safety.choose``).
    """
    # Per agent, a compiled loop (``companion.core.kernels._route``) of these steps:
    # admissible = allowed and slack >= 0, comfortable = admissible and preferred; the
    # proposal is fine when comfortable, or admissible with nothing comfortable. Following
    # an edge (heading != 0), the drone leaves it when the proposal is fine and it is closer
    # to its goal than where it was refused, or when every move has a step of room to spare
    # (the edge was lost, as when what refused the move was another drone that has moved
    # on). A refused move (not hold) starts going around: to the side that is open (the
    # better rewarded if both are, or neither), then trying the moves in the order toward
    # the obstacle, straight on, away, back (``safety.choose`` of that order as the score).
    # An agent not going around takes ``safety.choose`` of its proposal. How: FALLBACK with
    # nothing admissible, else KEPT when the proposal is flown, else REPLACED.
    action, how, heading, sense, hit_m = kernels.route(
        proposal, score, reward_score, slack, allowed, preferred, fallback_ok, to_goal,
        state.follow.heading, state.follow.sense, state.follow.hit_m,
        safe.safety.drone_reach_m, RIGHT, LEFT, BACK)
    return action, how, Follow(heading=heading, sense=sense, hit_m=hit_m)


@lru_cache(maxsize=16)
def _with_obstacle_depth(params: PlannerParams) -> PlannerParams:
    """``params`` with the reward's ``obstacle_depth`` on: derived once per parameter set,
    not at every decision (two ``dataclasses.replace``, ~10 us)."""
    return replace(params, reward=replace(params.reward, obstacle_depth=True))


def front_distance(cell: FloatArray, obs: Observation) -> FloatArray:
    """(B,) each agent's distance to the front as it perceives it."""
    px = cell[None, :, 0].copy()
    py = cell[None, :, 1].copy()
    if obs.front_offset is not None:
        px = px - obs.front_offset[None, :, 0]
        py = py - obs.front_offset[None, :, 1]
    out: FloatArray = distance_to_segments_pb(px, py, obs.front)[0]
    return out


def safe_step(
    params: PlannerParams, safe: SafeParams, state: SafeState, obs: Observation,
    inputs: SafeInputs, u: FloatArray,
) -> tuple[SafeState, SafeDecision]:
    """One safe decision for every agent. u: (B, 2) the paper's uniforms."""
    cell = obs.position
    b = cell.shape[0]
    r = params.step_m
    tracks, tu = tracking.update(safe.tracker, state.tracks, obs.obstacles, obs.obstacle_mask,
                                 inputs.sigma_m, inputs.dt_s, cell, safe.view_range_m)
    team = _update_team(safe, state.team, obs, inputs.sigma_m, inputs.dt_s)

    # 2. The proposal. With noise drawn per observation the paper's planner learns on the
    # tracked world (the filtered obstacle tracks, the drones seen now at their filtered
    # place, those without identity); otherwise on the observation itself, which then is
    # what the tracks hold for everything in view (and, without noise, the truth: the
    # paper's own inputs, so that its proposals are the paper's decisions).
    if safe.tracker.independent_noise:
        seen_now = (team.unseen_s == 0.0) & team.known
        planner_obs = Observation(
            position=cell,
            obstacles=np.stack([tracks.north_m.T, tracks.east_m.T], axis=-1),
            obstacle_mask=np.ascontiguousarray(tracks.active.T),
            drones=np.concatenate([np.stack([team.north_m.T, team.east_m.T], axis=-1),
                                   inputs.anonymous], axis=1),
            drone_mask=np.concatenate([seen_now.T, inputs.anonymous_mask], axis=1),
            front=obs.front, front_offset=obs.front_offset,
        )
    elif inputs.anonymous.shape[1]:
        planner_obs = Observation(
            position=cell, obstacles=obs.obstacles, obstacle_mask=obs.obstacle_mask,
            drones=np.concatenate([obs.drones, inputs.anonymous], axis=1),
            drone_mask=np.concatenate([obs.drone_mask, inputs.anonymous_mask], axis=1),
            front=obs.front, front_offset=obs.front_offset)
    else:
        planner_obs = obs
    if safe.obstacle_term == "depth":
        # The paper's Q is one vector for every place, and eq 4's exp(R_o - d) reaches
        # thousands of steps' progress beside an obstacle: learned once there, it outweighs
        # the zone's pull for dozens of decisions after the drone has left. log(1 + f2) is
        # eq 4 where that is small and the depth inside R_o where it is large, so a move
        # learns at most a step's worth from the obstacles; the safety layer keeps the
        # clearance.
        params = _with_obstacle_depth(params)
    paper_state, paper, phi = step_with_potential(params, state.planner, planner_obs, u)
    d_front = front_distance(cell, obs)
    in_zone = d_front <= params.reward.safety_margin_m
    spreading = state.spreading | in_zone if safe.spread else state.spreading
    reward_score = phi[:, 0:5] - phi[:, 0:1]  # the move's reward on the newest observation
    proposal = paper.action
    score = reward_score
    goal_cell = cell.copy()
    at_goal = np.zeros(b, bool)
    front_ok = np.ones(b, bool)
    settling = np.zeros(b, bool)  # spreading, aimed at the middle of its stretch itself
    if spreading.any():
        # Only the spreading agents: the front split costs (S x drones) per agent.
        ix = np.flatnonzero(spreading)
        if obs.front.ndim != 3:
            raise ValueError("spreading needs one front shared by the batch, (S, 2, 2)")
        first = np.ascontiguousarray(inputs.right_of_way[ix])
        cg = coverage.goal(
            safe.coverage, r, cell[ix], np.stack([team.north_m.T, team.east_m.T], -1)[ix],
            team.known.T[ix], first, obs.front,
            None if obs.front_offset is None else obs.front_offset[ix], state.goal[ix])
        proposal = proposal.copy()
        score = score.copy()
        proposal[ix] = cg.proposal
        score[ix] = cg.score
        goal_cell[ix] = cg.goal
        at_goal[ix] = cg.at_goal
        front_ok[ix] = cg.front_ok
        settling[ix] = cg.final

    # 3. The safety layer, on the newest observation.
    items, n_obstacle_rows = _items(safe, tracks, tu, obs, team, inputs)
    # Onboard the vehicle trails its cell: the move is judged from where it really starts
    # (``Items.with_lag``); what comes after the move (``escapable``) starts at the target.
    lagged = items if inputs.lag_m is None else items.with_lag(inputs.lag_m)
    cv = _cv_slack(safe, tracks, cell, r, inputs.dt_s, inputs.lag_m)
    cleared = _cleared(safe, state, obs, cell, inputs.lag_m)
    if cv is None and safe.complete_view:
        # Against obstacles the better of two proofs holds: the tracks', or clear ground
        # (where nothing was in view, nothing is within the view range).
        lag = 0.0 if inputs.lag_m is None else inputs.lag_m
        by_view = safety.cleared_slack(
            cell, r, cleared[0], cleared[1], cleared[2],
            safe.safety.collision_radius_m + safe.safety.margin_m + lag)
        # The tracks' proof only where the perception's margin is narrower than the view:
        # wider, a point says less than being in view does, and among neighbours closer than
        # the noise the tracks' claims fail (measured: fig2, case II, per-step sigma^2 = 100,
        # a track claimed 0.98 m of slack where an obstacle stood 0.58 m away).
        trusted = safe.safety.margin_sigmas * inputs.sigma_m < safe.view_range_m  # (B,)
        by_tracks = safety.still_slack(cell, r, lagged.rows(0, n_obstacle_rows))
        against_obstacles = np.where(trusted[None, :], np.maximum(by_tracks, by_view), by_view)
        slack = np.minimum(against_obstacles,
                           safety.still_slack(cell, r, lagged.rows(n_obstacle_rows, None))).T
        # With nothing admissible, what does not move out of the way (obstacles) is kept
        # clear first: the other drones run the same layer and yield by right of way.
        fallback_ok: BoolArray | None = against_obstacles.T >= 0.0
    elif cv is None:
        slack = safety.still_slack(cell, r, lagged).T  # (B, 5)
        fallback_ok = None
    else:
        fallback_ok = None
        # A track in two sound discs lies in their intersection: against it the larger of
        # the two slacks holds.
        per = safety.slack(cell, r, lagged)
        k_n = tracks.north_m.shape[0]
        per[:, :k_n] = np.maximum(per[:, :k_n], cv)
        slack = per.min(axis=1, initial=np.inf).T
    # Where the drone is heading: the zone (paper's planner) or its goal cell (spreading).
    to_zone = np.maximum(d_front - params.reward.safety_margin_m, 0.0)
    to_goal = np.where(spreading, np.sqrt(((cell - goal_cell) ** 2).sum(axis=1)), to_zone)
    # Moves with a way out at the next decision come first; only where something that moves
    # is near enough to matter (the test costs five more slack evaluations; against what does
    # not move, a way out is admissibility itself).
    preferred = np.ones((b, 5), bool)
    # One thing alone cannot pinch: away from it is always a way out (what the fence or
    # another thing may block); so only where a moving thing and another are close: close =
    # valid and hypot(offset) - radius < 2 (grow + step), near = some close thing moves
    # (grow > 0) and two are close (a compiled loop, ``companion.core.kernels._close_items``).
    close, near, n_close = kernels.close_items(cell[:, 0], cell[:, 1], items.north_m,
                                               items.east_m, items.radius_m, items.grow_m,
                                               items.valid, r)
    if near.any():
        # Only the close things can close a way out within two moves (a farther one keeps
        # >= 0 slack after both): the test counts them alone, as if gathered to the first
        # rows, the rest left out.
        ix = np.flatnonzero(near)
        j_n = int(n_close[ix].max())
        preferred[ix] = safety.escapable_among(cell, r, items, close, ix, j_n)
    action, how, follow = _route(safe, state, proposal, score, reward_score, slack,
                                 inputs.allowed, preferred, to_goal, fallback_ok)
    act_ix = action.astype(np.intp)
    target = cell + r * UNIT_MOVES[act_ix]
    at_goal &= action == Action.HOLD

    # The paper's state, except that the reward realised next is the flown action's. A
    # spreading agent no longer learns: its state stays as it was when it reached the zone.
    explore = paper.phase == EXPLORE
    pending = np.where(explore & (action == Action.HOLD), NO_ACTION, action).astype(np.int8)
    learned = PlannerState(q=paper_state.q, phase=paper_state.phase, p0=paper_state.p0,
                           pending=pending, prev_position=paper_state.prev_position)
    keep = state.spreading
    planner = PlannerState(
        q=np.where(keep[:, None], state.planner.q, learned.q),
        phase=np.where(keep, state.planner.phase, learned.phase).astype(np.int8),
        p0=np.where(keep, state.planner.p0, learned.p0),
        pending=np.where(keep, NO_ACTION, learned.pending).astype(np.int8),
        prev_position=np.where(keep[:, None], state.planner.prev_position,
                               learned.prev_position),
    )
    phase = np.where(spreading, COVER, paper.phase).astype(np.int8)
    new_state = SafeState(
        planner=planner, tracks=tracks, team=team, spreading=spreading,
        at_goal=np.where(at_goal, state.at_goal + 1, 0).astype(np.int32),
        follow=follow, goal=np.where(settling[:, None], goal_cell, np.nan),
        cleared_north_m=cleared[0], cleared_east_m=cleared[1], cleared_radius_m=cleared[2],
        cleared_next=cleared[3],
    )
    decision = SafeDecision(
        action=action, phase=phase, target=target,
        q=np.where(keep[:, None], state.planner.q, paper.q),
        p0=np.where(keep, state.planner.p0, paper.p0),
        proposal=proposal.astype(np.int8), how=how, slack_m=slack, goal=goal_cell,
        at_goal=at_goal, jumps=tu.jumps, front_ok=front_ok,
    )
    return new_state, decision
