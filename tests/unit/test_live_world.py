"""The live world: perception datagrams, collision events, and agreement with episodes."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np

from companion.mission import load
from sim_vehicle import episodes
from sim_vehicle.live_world import LiveWorld


def _positions(mission, down_m=-10.0):
    return np.array([[d.start[0], d.start[1], down_m] for d in mission.drones])


def test_datagram_follows_schema_1():
    m = load("missions/fig2.toml")
    w = LiveWorld(m)
    out = w.step(0.0, _positions(m))
    assert [i for i, _ in out] == [0, 1]
    rec = json.loads(out[0][1])
    assert rec["schema"] == 1
    assert rec["drone_id"] == "uav1"
    assert rec["seq"] == 1
    assert len(rec["obstacles"]) == len(m.obstacles.points)
    assert rec["drones"] == [[0.0, 4.0]]  # the other drone only, no noise in fig2
    assert len(rec["front"]) == 1
    assert len(rec["front"][0]) == 4


def test_perception_rate_follows_sim_time():
    m = load("missions/fig2.toml")  # 10 Hz perception
    w = LiveWorld(m)
    sent = sum(len(w.step(t * 0.01, _positions(m))) for t in range(100))  # 1 s in 10 ms steps
    assert sent == 2 * 10


def test_static_noise_matches_the_episode_engine():
    m = replace(load("missions/fig4.toml"))
    w = LiveWorld(m, episode_id=0)
    r = episodes.run(m, [0], max_steps=1)
    np.testing.assert_array_equal(w.believed_t0, r.believed_obstacles[0])
    rec = json.loads(w.step(0.0, _positions(m))[1][1])
    np.testing.assert_allclose(rec["obstacles"], r.believed_obstacles[0, 1], atol=1e-4)


def test_case_ii_sends_only_what_is_near():
    m = load("missions/fig7.toml")  # case II, sensing 2 m, step 1 m: send range 4 m
    w = LiveWorld(m)
    pos = _positions(m)
    pos[0, :2] = [8.5, -5.0]  # 2.3 m from the obstacle at (8.5, -2.7)
    rec = json.loads(w.step(0.0, pos)[0][1])
    truth = np.asarray(m.obstacles.points)
    near = np.linalg.norm(truth - pos[0, :2], axis=1) <= 4.0
    assert len(rec["obstacles"]) == int(near.sum()) >= 1
    assert rec["drones"] == []  # the other drone is 9 m away


def test_collision_counted_once_per_contact_and_only_airborne():
    m = load("missions/fig2.toml")
    w = LiveWorld(m)
    pos = _positions(m)
    ob = m.obstacles.points[0]
    pos[0, :2] = [ob[0] + 0.5, ob[1]]  # inside the 1 m collision radius
    pos[0, 2] = 0.0  # on the ground: not counted
    w.step(0.0, pos)
    assert w.collisions == []
    pos[0, 2] = -10.0
    for t in (0.1, 0.2, 0.3):
        w.step(t, pos)
    assert len(w.collisions) == 1
    c = w.collisions[0]
    assert (c.drone, c.kind, c.other) == ("uav1", "obstacle", 0)
    assert math.isclose(c.distance_m, 0.5, abs_tol=1e-9)
    pos[0, :2] = [ob[0] + 3.0, ob[1]]  # leave, then touch again: a second event
    w.step(0.4, pos)
    pos[0, :2] = [ob[0] - 0.2, ob[1]]
    w.step(0.5, pos)
    assert len(w.collisions) == 2
    assert math.isclose(w.min_obstacle_m[0], 0.2, abs_tol=1e-9)


def test_mobile_obstacles_walk_once_per_decision_period():
    m = load("missions/fig7.toml")  # decision period 1 s
    w = LiveWorld(m)
    start = w.obstacles.copy()
    w.step(0.5, _positions(m))
    np.testing.assert_array_equal(w.obstacles, start)
    w.step(3.2, _positions(m))
    assert w.walk_steps == 3
    moved = np.abs(w.obstacles - start).sum(axis=-1)
    # Each step moves 0 or 1 m along one axis: after 3 steps, at most 3 m (L1), on the grid.
    assert np.all(moved <= 3.0 + 1e-9)
    np.testing.assert_allclose(moved, np.round(moved))
