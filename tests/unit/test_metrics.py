"""The world's measures (sim_vehicle.metrics): distances, collisions, zone, coverage."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.core import all_in_zone, in_zone, ring_segments
from sim_vehicle import metrics

SQUARE = ring_segments([[(0.0, 0.0), (0.0, 10.0), (10.0, 10.0), (10.0, 0.0)]])


def test_min_distances_hand_case() -> None:
    pos = np.array([[[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]]])
    obstacles = np.array([[[0.0, 0.5], [10.0, 10.0]]])
    near_obs, near_dr = metrics.min_distances(pos, obstacles)
    assert np.allclose(near_obs, [[0.5, math.hypot(3.0, 0.5), math.hypot(3.0, 3.5)]])
    assert np.allclose(near_dr, [[3.0, 3.0, 4.0]])
    near_obs, _ = metrics.min_distances(pos, np.zeros((1, 0, 2)))
    assert np.all(np.isinf(near_obs))


def test_front_coverage_hand_case() -> None:
    # A 10 m x 10 m square (40 m of front). A drone on the middle of one side with radius 2
    # covers 4 m of it: 10 %. Two drones on the same spot count once; one far away adds 0.
    front = SQUARE
    one = np.array([[[0.0, 5.0]]])
    assert math.isclose(metrics.front_coverage(one, front, 2.0)[0], 0.1)
    both = np.array([[[0.0, 5.0], [0.0, 5.0]], [[0.0, 5.0], [50.0, 50.0]]])
    assert np.allclose(metrics.front_coverage(both, front, 2.0), [0.1, 0.1])
    # At a corner, 2 m along each side: 4 m again; two opposite mid-sides: 20 %.
    corner = np.array([[[0.0, 0.0]]])
    assert math.isclose(metrics.front_coverage(corner, front, 2.0)[0], 0.1)
    two = np.array([[[0.0, 5.0], [10.0, 5.0]]])
    assert math.isclose(metrics.front_coverage(two, front, 2.0)[0], 0.2)
    assert metrics.front_coverage(np.array([[[50.0, 50.0]]]), front, 2.0)[0] == 0.0


def test_path_distances_see_what_passes_between_the_cells() -> None:
    p0 = np.array([[[0.0, 0.0], [2.0, 4.0]]])
    p1 = np.array([[[2.0, 0.0], [0.0, 4.0]]])
    static = np.array([[[1.0, 0.5]]])  # beside the first drone's move, half-way
    near_obs, near_dr = metrics.min_path_distances(p0, p1, static, static)
    end_obs, _ = metrics.min_distances(p1, static)
    assert near_obs[0, 0] == pytest.approx(0.5)
    assert end_obs[0, 0] == pytest.approx(np.hypot(1.0, 0.5))
    assert near_dr[0, 0] == pytest.approx(4.0)  # parallel-ish: never closer than 4 m apart


def test_path_distances_catch_a_swap_of_cells() -> None:
    drones0 = np.array([[[0.0, 0.0], [2.0, 0.0]]])
    drones1 = drones0[:, ::-1].copy()  # the two drones trade places
    walker0 = np.array([[[0.0, 2.0]]])
    walker1 = np.array([[[0.0, 0.0]]])  # walks onto the first drone's old cell as it leaves
    near_obs, near_dr = metrics.min_path_distances(drones0, drones1, walker0, walker1)
    assert near_dr[0].tolist() == pytest.approx([0.0, 0.0])
    assert metrics.min_distances(drones1, walker1)[1][0].tolist() == pytest.approx([2.0, 2.0])
    # drone at (2s, 0), walker at (0, 2 - 2s): closest at s = 1/2, sqrt(2) apart
    assert near_obs[0, 0] == pytest.approx(np.sqrt(2.0))
    still0 = np.array([[[5.0, 5.0], [9.0, 9.0]]])
    near_obs, near_dr = metrics.min_path_distances(still0, still0, walker0, walker0)
    assert near_obs[0].tolist() == pytest.approx(metrics.min_distances(still0, walker0)[0][0])


def test_a_drone_on_the_ground_neither_collides_nor_comes_close() -> None:
    pos = np.array([[[0.0, 0.0], [0.5, 0.0], [0.0, 3.0]]])
    obstacles = np.array([[[0.0, 0.2]]])
    flying = metrics.airborne(np.array([[-10.0, 0.0, -10.0]]))
    assert flying.tolist() == [[True, False, True]]
    d_obs, d_dr = metrics.distances(pos, obstacles, flying)
    assert np.isinf(d_obs[0, 1]).all()
    assert np.isinf(d_dr[0, 1]).all()
    assert np.isinf(d_dr[0, :, 1]).all()
    near_obs, near_dr = metrics.min_distances(pos, obstacles, flying)
    assert near_obs[0].tolist() == pytest.approx([0.2, math.inf, 2.8])
    assert near_dr[0].tolist() == pytest.approx([3.0, math.inf, 3.0])
    # Left out, every drone counts: the engine's drones are always flying.
    assert metrics.min_distances(pos, obstacles)[1][0].tolist() == pytest.approx([0.5, 0.5, 3.0])


def test_touching_the_collision_radius_is_not_a_collision() -> None:
    assert metrics.colliding(np.array([0.99, 1.0, 1.01]), 1.0).tolist() == [True, False, False]


def test_the_zone_rule_is_one_rule_for_a_drone_and_for_a_team() -> None:
    pos = np.array([[[-2.0, 5.0], [-2.5, 5.0]], [[5.0, 5.0], [12.0, 5.0]]])  # (E, N, 2)
    each = metrics.drones_in_zone(pos, SQUARE, 2.0)
    assert each.tolist() == [[True, False], [False, True]]
    assert np.array_equal(each, in_zone(pos, SQUARE, 2.0))
    assert all_in_zone(pos, SQUARE, 2.0).tolist() == [False, False]
    assert all_in_zone(pos[:, :1], SQUARE, 2.0).tolist() == [True, False]
