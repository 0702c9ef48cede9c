"""sim_vehicle.world: random walk, noise models, independence, fire motion, accounting."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from companion.mission import FireMotion, Mission, Noise, load, loads
from sim_vehicle import episodes, world
from tests import MISSIONS

ROOT = Path(__file__).resolve().parents[2]
FIG2 = load(ROOT / "missions" / "fig2.toml")


def with_noise(mission: Mission, model: str) -> Mission:
    return dataclasses.replace(mission, noise=Noise(variance_m2=1.0, model=model))


def with_motion(mission: Mission, motion: FireMotion) -> Mission:
    return dataclasses.replace(mission, fire=dataclasses.replace(mission.fire, motion=motion))


# --- random walk -----------------------------------------------------------------------------


def test_random_walk_moves_are_the_five_equally_likely_steps() -> None:
    e, r = 20_000, 1.5
    ids = np.arange(e, dtype=np.int64)
    start = np.zeros((e, 1, 2))
    moved = world.walk_obstacles(start, seed=7, episode_ids=ids, step=3, step_m=r)
    d = moved[:, 0]
    expected = {"stay": (0, 0), "east": (0, r), "west": (0, -r), "north": (r, 0),
                "south": (-r, 0)}
    sd = math.sqrt(e * 0.2 * 0.8)
    total = 0
    for name, (dn, de) in expected.items():
        count = int(np.count_nonzero((d[:, 0] == dn) & (d[:, 1] == de)))
        total += count
        assert abs(count - e / 5) < 5 * sd, (name, count)
    assert total == e  # nothing but those five moves


def test_random_walk_draws_differ_by_step_and_obstacle() -> None:
    ids = np.arange(2000, dtype=np.int64)
    start = np.zeros((2000, 2, 2))
    a = world.walk_obstacles(start, 7, ids, 0, 1.0)
    b = world.walk_obstacles(start, 7, ids, 1, 1.0)
    assert not np.array_equal(a, b)
    assert not np.array_equal(a[:, 0], a[:, 1])
    # Same key and step: the same move (a pure function of its inputs).
    assert np.array_equal(a, world.walk_obstacles(start, 7, ids, 0, 1.0))


# --- noise -----------------------------------------------------------------------------------


def test_static_noise_is_constant_over_steps() -> None:
    m = with_noise(FIG2, "static")
    ids = np.arange(50, dtype=np.int64)
    sig = np.full(50, 1.0)
    a = world.noise_draws(m, ids, 6, sig, 0)
    b = world.noise_draws(m, ids, 6, sig, 17)
    for field in ("obstacles", "drones", "front"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field


def test_per_step_noise_changes_every_step() -> None:
    m = with_noise(FIG2, "per_step")
    ids = np.arange(50, dtype=np.int64)
    sig = np.full(50, 1.0)
    draws = [world.noise_draws(m, ids, 6, sig, t) for t in range(4)]
    for t in range(1, 4):
        for field in ("obstacles", "drones", "front"):
            prev, cur = getattr(draws[t - 1], field), getattr(draws[t], field)
            # Every single coordinate differs (continuous draws).
            assert np.all(prev != cur), (field, t)


def test_noise_variance_and_mean_match_sigma() -> None:
    e = 20_000
    ids = np.arange(e, dtype=np.int64)
    sigma2 = 9.0
    d = world.noise_draws(FIG2, ids, 6, np.full(e, math.sqrt(sigma2)), 0)
    for field in ("obstacles", "drones", "front"):
        x = getattr(d, field).reshape(-1)
        n = x.size
        # var of a sample variance of normals: 2 sigma^4 / n.
        assert abs(x.var() - sigma2) < 5 * sigma2 * math.sqrt(2 / n), field
        assert abs(x.mean()) < 5 * math.sqrt(sigma2 / n), field


def test_noise_follows_each_episodes_own_sigma() -> None:
    ids = np.arange(4, dtype=np.int64)
    sig = np.array([0.0, 1.0, 0.0, 3.0])
    d = world.noise_draws(FIG2, ids, 6, sig, 0)
    assert np.all(d.obstacles[[0, 2]] == 0.0)
    assert np.all(d.front[[0, 2]] == 0.0)
    unit = world.noise_draws(FIG2, ids, 6, np.ones(4), 0)
    assert np.allclose(d.obstacles[3], 3.0 * unit.obstacles[3])


def test_each_drones_errors_are_independent() -> None:
    e = 20_000
    ids = np.arange(e, dtype=np.int64)
    d = world.noise_draws(FIG2, ids, 6, np.ones(e), 0)
    lim = 5 / math.sqrt(e)  # sd of a sample correlation of independent variables ~ 1/sqrt(n)
    o = d.obstacles  # (E, N, M, 2)
    assert not np.array_equal(o[:, 0], o[:, 1])
    for j in range(6):
        for k in range(2):
            c = np.corrcoef(o[:, 0, j, k], o[:, 1, j, k])[0, 1]
            assert abs(c) < lim, (j, k, c)
    c = np.corrcoef(d.front[:, 0, 0], d.front[:, 1, 0])[0, 1]
    assert abs(c) < lim
    # Drone 0's view of drone 1 and drone 1's view of drone 0.
    c = np.corrcoef(d.drones[:, 0, 1, 0], d.drones[:, 1, 0, 0])[0, 1]
    assert abs(c) < lim


def test_observe_gives_each_drone_its_own_view() -> None:
    ids = np.arange(3, dtype=np.int64)
    m = 6
    obstacles = world.obstacle_layout(FIG2, ids)
    pos = np.array([[[0.0, -4.0], [0.0, 4.0]]] * 3)
    noise = world.noise_draws(FIG2, ids, m, np.ones(3), 0)
    obs = world.observe(pos, obstacles, world.fire_segments(FIG2, 0.0), noise)
    assert obs.obstacles.shape == (6, m, 2)
    # Agent 1 of episode 2 is row 5: true obstacles plus drone 1's errors.
    assert np.array_equal(obs.obstacles[5], obstacles[2] + noise.obstacles[2, 1])
    # Its view of the other drone is drone 0's true position plus its own error on it.
    assert np.array_equal(obs.drones[5, 0], pos[2, 0] + noise.drones[2, 1, 0])
    assert np.array_equal(obs.position[5], pos[2, 1])


# --- fire motion -----------------------------------------------------------------------------


def test_drift_moves_the_front_between_start_and_stop() -> None:
    v = (0.5, -0.25)
    m = with_motion(FIG2, FireMotion(kind="drift", velocity_m_s=v, start_s=10.0, stop_s=30.0))
    ring0 = np.asarray(FIG2.fire.rings[0])
    for t, shift in [(0.0, 0.0), (10.0, 0.0), (18.0, 8.0), (30.0, 20.0), (99.0, 20.0)]:
        got = world.fire_rings(m, t)[0]
        assert np.allclose(got, ring0 + shift * np.asarray(v)), t
    segs = world.fire_segments(m, 18.0)
    assert np.allclose(segs[0, 0], ring0[0] + 8.0 * np.asarray(v))


def test_expand_grows_the_mean_radius_at_the_rate_about_the_centroid() -> None:
    rate = 0.5
    m = with_motion(FIG2, FireMotion(kind="expand", rate_m_s=rate, start_s=0.0, stop_s=20.0))
    ring0 = np.asarray(FIG2.fire.rings[0])
    c0 = ring0.mean(axis=0)
    r0 = np.linalg.norm(ring0 - c0, axis=1).mean()
    for t, grown in [(0.0, 0.0), (8.0, 4.0), (20.0, 10.0), (50.0, 10.0)]:
        ring = world.fire_rings(m, t)[0]
        c = ring.mean(axis=0)
        assert np.allclose(c, c0)
        assert math.isclose(np.linalg.norm(ring - c, axis=1).mean(), r0 + grown), t
        # Same shape: every vertex on its ray from the centroid.
        k = (r0 + grown) / r0
        assert np.allclose(ring - c, k * (ring0 - c0))


def test_static_fire_never_moves() -> None:
    ring0 = np.asarray(FIG2.fire.rings[0])
    assert np.array_equal(world.fire_rings(FIG2, 1e6)[0], ring0)


# --- accounting ------------------------------------------------------------------------------


HAND = """
[mission]
name = "hand"
seed = 3
max_steps = 5
settle_steps = 1
[grid]
step_m = 1.0
[fire]
safety_margin_m = 2.0
polygon = [[10.0, -5.0], [10.0, 5.0], [20.0, 5.0], [20.0, -5.0]]
[obstacles]
clearance_m = 2.0
collision_radius_m = 1.0
points = [[0.0, 30.0]]
[[drones]]
id = "a"
start = [9.0, 0.0]
system_id = 1
[[drones]]
id = "b"
start = [9.0, %s]
system_id = 2
"""


def hand_mission(b_east: float, obstacle: tuple[float, float]) -> Mission:
    m = loads(HAND % b_east)
    # Placed after loading: the loader refuses a drone starting inside an obstacle.
    return dataclasses.replace(m, obstacles=dataclasses.replace(m.obstacles, points=(obstacle,)))


def test_collision_accounting_hand_case() -> None:
    # Both drones start 1 m south of the front (inside the zone); the first decision is a
    # hold (S1 holds; S2 with Q = 0 takes the first of the tied actions, hold), so after one
    # step both are still at their starts, the episode ends (settle_steps = 1) and the
    # obstacle 0.5 m from drone a is its collision; b is 2.5 m from it.
    res = episodes.run(hand_mission(3.0, (9.0, 0.5)), np.arange(20), variance_m2=0.0)
    assert np.all(res.steps == 1)
    assert np.all(res.collided == [True, False])
    assert not res.drone_collided.any()
    assert res.reached.all()
    assert np.all(res.success == [False, True])
    assert np.allclose(res.min_obstacle_distance_m, [0.5, 2.5])
    assert np.allclose(res.min_drone_distance_m, 3.0)
    assert np.all(res.time_to_zone_steps == 1)


def test_drone_drone_collision_hand_case() -> None:
    res = episodes.run(hand_mission(0.8, (0.0, 30.0)), np.arange(20), variance_m2=0.0)
    assert np.all(res.steps == 1)
    assert res.collided.all()
    assert res.drone_collided.all()
    assert not res.success.any()
    assert np.allclose(res.min_drone_distance_m, 0.8)


@pytest.mark.parametrize("name", ["fig4", "fig7"])
def test_collisions_recounted_from_the_recorded_paths(name: str) -> None:
    m = load(ROOT / "missions" / f"{name}.toml")
    res = episodes.run(m, np.arange(60), record=True, max_steps=120)
    assert res.paths is not None
    assert res.obstacle_paths is not None
    radius = m.obstacles.collision_radius_m
    n = len(m.drones)
    for e in range(60):
        steps = int(res.steps[e])
        p = res.paths[1:steps + 1, e]  # positions after each decision
        o = res.obstacle_paths[1:steps + 1, e]
        d_obs = np.linalg.norm(p[:, :, None] - o[:, None], axis=-1).min(axis=(0, 2))
        d_dr = np.full(n, np.inf)
        for i in range(n):
            for j in range(n):
                if i != j:
                    d_dr[i] = min(d_dr[i], np.linalg.norm(p[:, i] - p[:, j], axis=-1).min())
        assert np.array_equal(res.collided[e], (d_obs < radius) | (d_dr < radius)), e
        assert np.allclose(res.min_obstacle_distance_m[e], d_obs)
    assert res.collided.any()  # the check saw some collisions


def test_path_checking_only_adds_collisions_on_the_same_flights() -> None:
    mission = load(str(MISSIONS / "fig2.toml"))
    ids = np.arange(200)
    at_decisions = episodes.run(mission, ids, variance_m2=60.0)
    on_paths = episodes.run(mission, ids, variance_m2=60.0, collision_check="path")
    # Same decisions (the check does not steer), so the same final places...
    np.testing.assert_array_equal(at_decisions.final_positions, on_paths.final_positions)
    # ...and every collision at a decision is one on the path; the path sees closer passes.
    assert not (at_decisions.collided & ~on_paths.collided).any()
    assert (on_paths.min_obstacle_distance_m <= at_decisions.min_obstacle_distance_m).all()
    assert on_paths.collided.sum() > at_decisions.collided.sum()
    with pytest.raises(ValueError, match="collision_check"):
        episodes.run(mission, ids[:1], collision_check="sometimes")


RANDOM_OVER_THE_STARTS = """
[mission]
name = "crowded"
seed = 4
[fire]
polygon = [[20.0, -10.0], [20.0, 10.0], [30.0, 10.0], [30.0, -10.0]]
[obstacles]
collision_radius_m = 1.0
random = { count = 12, region = [[-2.0, -5.0], [2.0, 5.0]] }
[[drones]]
id = "a"
start = [0.0, -2.0]
[[drones]]
id = "b"
start = [0.0, 2.0]
"""


def test_random_obstacles_are_never_placed_on_a_drones_start() -> None:
    mission = loads(RANDOM_OVER_THE_STARTS)
    ids = np.arange(500, dtype=np.int64)
    layout = world.obstacle_layout(mission, ids)
    starts = np.array([[0.0, -2.0], [0.0, 2.0]])
    d = np.linalg.norm(layout[:, :, None, :] - starts, axis=-1)
    assert d.min() >= 1.0
    # The region is crowded (two 1 m discs in 4 m x 10 m): first draws do land on the starts,
    # so the rule really redrew some; and a redraw is the episode's own, batch or not.
    assert (layout >= [-2.0, -5.0]).all()
    assert (layout <= [2.0, 5.0]).all()
    np.testing.assert_array_equal(world.obstacle_layout(mission, ids[123:124]), layout[123:124])
    unchecked = dataclasses.replace(
        mission, drones=tuple(dataclasses.replace(dr, start=(50.0, 50.0))
                              for dr in mission.drones))
    first = world.obstacle_layout(unchecked, ids)  # far-away starts: every first draw stands
    d_first = np.linalg.norm(first[:, :, None, :] - starts, axis=-1)
    assert (d_first < 1.0).any()
    assert np.array_equal(first[d_first.min(-1) >= 1.0], layout[d_first.min(-1) >= 1.0])
