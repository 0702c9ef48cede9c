"""Batched episodes of world + planners with ideal moves: the Monte-Carlo engine.

Each decision moves a drone exactly to its target cell (vehicle dynamics are the mock
vehicle's job). All episodes of a call step together; an episode that has ended is dropped
from the working arrays, so the cost follows the episodes still flying. The planner is
``companion.core`` itself, called with B = episodes x drones agents.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.core import EXPLORE, PlannerState, initial_state, step
from companion.core.actions import UNIT_MOVES
from companion.core.safe import SafeInputs, initial_safe_state, safe_step
from companion.core.safety import FALLBACK, REPLACED, inside_box
from companion.core.streams import decision_uniforms, planner_keys, uniform
from companion.mission import Mission, safe_params
from sim_vehicle import metrics, world

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class EpisodeResult:
    """Outcome of E episodes of N drones. Per-drone arrays are (E, N)."""

    episode_ids: NDArray[np.int64]
    collided: BoolArray  # with an obstacle or another drone, at least once
    drone_collided: BoolArray  # with another drone, at least once
    reached: BoolArray  # inside the safety zone at least once
    success: BoolArray  # reached and never collided
    time_to_zone_steps: NDArray[np.int64]  # first step inside the zone, -1 if never
    steps: NDArray[np.int64]  # (E,) decisions taken before the episode ended
    min_obstacle_distance_m: FloatArray
    min_drone_distance_m: FloatArray
    exploration_share: FloatArray
    final_positions: FloatArray  # (E, N, 2)
    front_coverage: FloatArray  # (E,) share of the final front within the sensor radius
    believed_obstacles: FloatArray  # (E, N, M, 2): each drone's first view of the obstacles
    paths: FloatArray | None  # (T + 1, E, N, 2) when recorded
    obstacle_paths: FloatArray | None  # (T + 1, E, M, 2) when recorded
    actions: NDArray[np.int8] | None  # (T, E, N), -1 after the end, when recorded
    # The safe variant's own counts (zero for the paper's), (E, N): decisions whose proposal
    # the safety layer replaced by another admissible move, decisions with no admissible move
    # (the widest was flown), obstacle points that jumped.
    replaced: NDArray[np.int64]
    fallbacks: NDArray[np.int64]
    jumps: NDArray[np.int64]
    coverage_over_time: FloatArray | None  # (T + 1, E), the last value held after the end


def _take(state: PlannerState, rows: NDArray[np.intp]) -> PlannerState:
    return PlannerState(
        q=state.q[rows], phase=state.phase[rows], p0=state.p0[rows],
        pending=state.pending[rows], prev_position=state.prev_position[rows],
    )


@dataclass(slots=True)
class _Tally:
    """Per-episode tallies of the episodes still flying, each (E, N)."""

    collided: BoolArray
    drone_collided: BoolArray
    reached: BoolArray
    t_zone: NDArray[np.int64]
    min_obs: FloatArray
    min_dr: FloatArray
    explored: NDArray[np.int64]
    settled: NDArray[np.int64]  # (E,) consecutive steps with every drone in the zone

    @staticmethod
    def start(e: int, n: int) -> _Tally:
        return _Tally(
            collided=np.zeros((e, n), bool), drone_collided=np.zeros((e, n), bool),
            reached=np.zeros((e, n), bool), t_zone=np.full((e, n), -1, np.int64),
            min_obs=np.full((e, n), np.inf), min_dr=np.full((e, n), np.inf),
            explored=np.zeros((e, n), np.int64), settled=np.zeros(e, np.int64))

    def arrays(self) -> list[NDArray[np.generic]]:
        """The per-drone tallies (all but ``settled``), in field order."""
        return [self.collided, self.drone_collided, self.reached, self.t_zone, self.min_obs,
                self.min_dr, self.explored]

    def take(self, keep: BoolArray) -> _Tally:
        return _Tally(
            collided=self.collided[keep], drone_collided=self.drone_collided[keep],
            reached=self.reached[keep], t_zone=self.t_zone[keep], min_obs=self.min_obs[keep],
            min_dr=self.min_dr[keep], explored=self.explored[keep], settled=self.settled[keep])

    def write(self, episodes: NDArray[np.intp], rows: BoolArray | slice,
              outputs: list[NDArray[np.generic]]) -> None:
        """Write the tallies of ``rows`` into the outputs' rows ``episodes``."""
        for out, a in zip(outputs, self.arrays(), strict=True):
            out[episodes] = a[rows]


def run(
    mission: Mission,
    episode_ids: ArrayLike,
    variance_m2: ArrayLike | None = None,
    case: str | None = None,
    record: bool = False,
    max_steps: int | None = None,
    collision_check: str = "decision",
    variant: str | None = None,
) -> EpisodeResult:
    """Run episodes ``episode_ids`` of ``mission`` (ids fix each episode's random streams).

    variance_m2: noise variance per episode ((E,) or scalar); default the mission's.
    case: "I" or "II" to override the mission's planner case.
    collision_check: "decision" (the paper's grid: distances at each decision's positions) or
        "path" (the closest approach during each step's straight-line moves, as a real
        flight between cell centres would meet it); the minimum distances follow it too.
    variant: "paper" or "safe" to override the mission's planner variant. The safe variant
        perceives what the live world would send it (in case II only what lies within
        ``Mission.perception_range_m``), keeps its targets inside the geofence, and an episode
        of it ends when every drone has held at its goal on the front (its own view, as the
        onboard pilot settles) for ``settle_steps`` decisions and the fire has stopped.
    """
    if collision_check not in ("decision", "path"):
        raise ValueError(f"collision_check must be 'decision' or 'path', got {collision_check!r}")
    ids = np.asarray(episode_ids, dtype=np.int64).reshape(-1)
    e_total = ids.shape[0]
    n = len(mission.drones)
    var = mission.noise.variance_m2 if variance_m2 is None else variance_m2
    sigma = np.sqrt(np.broadcast_to(np.asarray(var, dtype=np.float64), (e_total,))).copy()
    params = mission.planner
    if case is not None:
        params = replace(params, reward=replace(params.reward, case=case))
    safe = (mission.variant if variant is None else variant) == "safe"
    limit = mission.max_steps if max_steps is None else max_steps
    period = mission.decision_period_s
    r = mission.step_m
    radius = mission.obstacles.collision_radius_m
    margin = mission.fire.safety_margin_m

    obstacles = world.obstacle_layout(mission, ids)  # (E, M, 2)
    m = obstacles.shape[1]
    starts = np.asarray([d.start for d in mission.drones], dtype=np.float64)
    pos = np.broadcast_to(starts, (e_total, n, 2)).copy()
    keys = planner_keys(mission.seed, ids, n)  # (E, N)
    state = initial_state(params, pos.reshape(-1, 2), uniform(keys, 0).reshape(-1))
    if safe:
        sp = safe_params(mission, case=params.reward.case)
        sstate = initial_safe_state(params, sp, pos.reshape(-1, 2),
                                    uniform(keys, 0).reshape(-1), n - 1)
        others = world.others_index(n)  # (N, N-1)
        sysid = np.asarray([d.system_id for d in mission.drones])
        right_of_way = sysid[others] < sysid[:, None]  # (N, N-1): the other goes first
        view_m = sp.view_range_m
        fence = mission.geofence
        step_moves = r * UNIT_MOVES  # (5, 2): each action's move
        replaced = np.zeros((e_total, n), np.int64)
        fallbacks = np.zeros((e_total, n), np.int64)
        jumps = np.zeros((e_total, n), np.int64)
        at_goal = np.zeros((e_total, n), np.int32)
    else:
        replaced = fallbacks = jumps = np.zeros((e_total, n), np.int64)

    # Outputs, indexed by episode (the tallies' fields in _Tally's order).
    outputs = _Tally.start(e_total, n).arrays()
    steps_out = np.full(e_total, limit, np.int64)
    final_pos = pos.copy()
    coverage = np.zeros(e_total)
    sensor_m = mission.world.sensor_radius_m
    first_noise = world.noise_draws(mission, ids, m, sigma, 0)
    believed = obstacles[:, None, :, :] + first_noise.obstacles
    paths = np.empty((limit + 1, e_total, n, 2)) if record else None
    obs_paths = np.empty((limit + 1, e_total, m, 2)) if record else None
    actions = np.full((limit, e_total, n), -1, np.int8) if record else None
    cover_t = np.empty((limit + 1, e_total)) if record else None
    if paths is not None and obs_paths is not None and cover_t is not None:
        paths[0], obs_paths[0] = pos, obstacles
        cover_t[0] = metrics.front_coverage(pos, world.fire_segments(mission, 0.0), sensor_m)

    # A moving fire must have stopped before an episode can end (then it must be re-found).
    motion = mission.fire.motion
    moving = motion.kind != "static"
    end_earliest = int(np.ceil(motion.stop_s / period)) if moving and np.isfinite(motion.stop_s) \
        else (limit if moving else 0)
    act = np.arange(e_total)  # episodes still flying, as indices into the outputs
    # The tallies of the episodes still flying, row for row with ``act`` (compacted with it
    # when episodes end and written to the outputs then): elementwise updates instead of a
    # gather and a scatter through ``act`` for each tally at every step.
    tally = _Tally.start(e_total, n)
    keys_now = keys
    # The walks' keys, derived once and compacted with the episodes (not at every step).
    walk_now = world.walk_keys(mission.seed, ids, m) if mission.obstacles.mobile else None
    noise = first_noise
    front = world.fire_segments(mission, 0.0)
    for t in range(limit):
        if mission.noise.model == "per_step" and t > 0:
            noise = world.noise_draws(mission, ids[act], m, sigma[act], t)
        obs = world.observe(pos, obstacles, front, noise)
        u = decision_uniforms(keys_now, t)
        if safe:
            e_now = act.size
            if np.isfinite(view_m):
                # What the live world sends: what lies within the perception range.
                d_obs, d_dr = metrics.distances(pos, obstacles)
                obs = replace(
                    obs, obstacle_mask=(d_obs <= view_m).reshape(e_now * n, m),
                    drone_mask=(d_dr[:, np.arange(n)[:, None], others] <= view_m
                                ).reshape(e_now * n, n - 1))
            cells = pos.reshape(-1, 2)
            # Each action's target, cell + r move, summed (B, 5) per axis: the same sums,
            # without numpy's broadcast loops of length 2.
            targets = np.stack([cells[:, 0:1] + step_moves[None, :, 0],
                                cells[:, 1:2] + step_moves[None, :, 1]], axis=-1)
            inputs = SafeInputs(
                sigma_m=np.repeat(sigma[act], n), dt_s=np.full(e_now * n, period),
                right_of_way=np.broadcast_to(right_of_way, (e_now, n, n - 1)).reshape(
                    e_now * n, n - 1),
                allowed=inside_box(targets, fence.min_ne, fence.max_ne),
                anonymous=np.zeros((e_now * n, 0, 2)),
                anonymous_mask=np.zeros((e_now * n, 0), bool))
            sstate, dec = safe_step(params, sp, sstate, obs, inputs, u.reshape(-1, 2))
            # While no episode has ended, ``act`` is every row in order: the counts are
            # updated in place, without a gather and a scatter through it.
            rows_act = slice(None) if e_now == e_total else act
            replaced[rows_act] += (dec.how == REPLACED).reshape(-1, n)
            fallbacks[rows_act] += (dec.how == FALLBACK).reshape(-1, n)
            jumps[rows_act] += dec.jumps.reshape(-1, n)
            at_goal[rows_act] = sstate.at_goal.reshape(-1, n)
        else:
            state, dec = step(params, state, obs, u.reshape(-1, 2))
        tally.explored += (dec.phase == EXPLORE).reshape(-1, n)
        pos0, obstacles0 = pos, obstacles
        pos = dec.target.reshape(-1, n, 2)
        if mission.obstacles.mobile:
            obstacles = world.walk_obstacles(obstacles, mission.seed, ids[act], t, r,
                                             keys=walk_now)
        if moving:  # a static fire's segments stay those of t = 0
            front = world.fire_segments(mission, (t + 1) * period)

        if collision_check == "path":
            near_obs, near_dr = metrics.min_path_distances(pos0, pos, obstacles0, obstacles)
        else:
            near_obs, near_dr = metrics.min_distances(pos, obstacles)
        np.minimum(tally.min_obs, near_obs, out=tally.min_obs)
        np.minimum(tally.min_dr, near_dr, out=tally.min_dr)
        hit_drone = metrics.colliding(near_dr, radius)
        tally.collided |= metrics.colliding(near_obs, radius) | hit_drone
        tally.drone_collided |= hit_drone
        inside = metrics.drones_in_zone(pos, front, margin)
        first = inside & ~tally.reached
        tally.t_zone[first] = t + 1
        tally.reached |= inside
        tally.settled = np.where(inside.all(axis=1), tally.settled + 1, 0)  # the whole team
        if paths is not None and obs_paths is not None and actions is not None:
            paths[t + 1:, act], obs_paths[t + 1:, act] = pos[None], obstacles[None]
            actions[t, act] = dec.action.reshape(-1, n)
        if cover_t is not None:
            cover_t[t + 1:, act] = metrics.front_coverage(pos, front, sensor_m)[None]

        done = (tally.settled >= mission.settle_steps) & (t + 1 >= end_earliest)
        if safe and sp.spread:
            # As onboard: every drone has held at its goal on the front (its own view) for
            # settle_steps decisions. A goal on a front perceived with an offset may lie outside
            # the true zone, where the paper's rule would keep a settled team flying to the cap.
            done = (at_goal[rows_act].min(axis=1) >= mission.settle_steps) & (
                t + 1 >= end_earliest)
        if t + 1 == limit:
            coverage[act] = metrics.front_coverage(pos, front, sensor_m)
        elif done.any():
            steps_out[act[done]] = t + 1
            coverage[act[done]] = metrics.front_coverage(pos[done], front, sensor_m)
            final_pos[act[done]] = pos[done]
            tally.write(act[done], done, outputs)
            keep = ~done
            act, pos, obstacles = act[keep], pos[keep], obstacles[keep]
            keys_now = keys_now[keep]
            if walk_now is not None:
                walk_now = walk_now[keep]
            tally = tally.take(keep)
            rows = (np.flatnonzero(keep)[:, None] * n + np.arange(n)[None, :]).reshape(-1)
            if safe:
                sstate = sstate.take(rows)
            else:
                state = _take(state, rows)
            noise = world.NoiseDraws(noise.obstacles[keep], noise.drones[keep], noise.front[keep])
            if act.size == 0:
                break
    final_pos[act] = pos
    tally.write(act, slice(None), outputs)
    collided, drone_collided, reached, t_zone, min_obs, min_dr, explored = outputs

    return EpisodeResult(
        episode_ids=ids,
        collided=collided,
        drone_collided=drone_collided,
        reached=reached,
        success=reached & ~collided,
        time_to_zone_steps=t_zone,
        steps=steps_out,
        min_obstacle_distance_m=min_obs,
        min_drone_distance_m=min_dr,
        exploration_share=explored / np.maximum(steps_out, 1)[:, None],
        final_positions=final_pos,
        front_coverage=coverage,
        believed_obstacles=believed,
        paths=paths,
        obstacle_paths=obs_paths,
        actions=actions,
        replaced=replaced,
        fallbacks=fallbacks,
        jumps=jumps,
        coverage_over_time=cover_t,
    )
