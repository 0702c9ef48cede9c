"""Eqs 2-5 (f1, f2, f3, phi and R) against values computed by hand in each test."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.core.geometry import ring_segments
from companion.core.reward import (
    Observation,
    RewardParams,
    f1_zone,
    f2_obstacles,
    f3_drones,
    potential,
)

# Fire: the square north 0..10, east 0..10. Its front is the square's boundary.
SQUARE = [(0.0, 0.0), (0.0, 10.0), (10.0, 10.0), (10.0, 0.0)]
FRONT = ring_segments([SQUARE])


def acot(x: float) -> float:
    return math.pi / 2 if x == 0 else math.atan(1.0 / x)


def obs(
    position: tuple[float, float] = (-20.0, 5.0),
    obstacles: list[tuple[float, float]] | None = None,
    obstacle_mask: list[bool] | None = None,
    drones: list[tuple[float, float]] | None = None,
    drone_mask: list[bool] | None = None,
    front: np.ndarray = FRONT,
    front_offset: tuple[float, float] | None = None,
) -> Observation:
    """An observation for a batch of one agent."""
    o = np.array([obstacles or []], dtype=np.float64).reshape(1, -1, 2)
    d = np.array([drones or []], dtype=np.float64).reshape(1, -1, 2)
    om = np.ones(o.shape[:2], bool) if obstacle_mask is None else np.array([obstacle_mask])
    dm = np.ones(d.shape[:2], bool) if drone_mask is None else np.array([drone_mask])
    return Observation(
        position=np.array([position], dtype=np.float64),
        obstacles=o,
        obstacle_mask=om,
        drones=d,
        drone_mask=dm,
        front=front,
        front_offset=None if front_offset is None else np.array([front_offset], np.float64),
    )


def pts(*points: tuple[float, float]) -> np.ndarray:
    return np.array([points], dtype=np.float64)


# --- f1: eq 3 on the safety zone ----------------------------------------------------------


def test_f1_outside_the_zone_is_minus_the_distance_to_it() -> None:
    p = RewardParams(safety_margin_m=2.0)
    f1 = f1_zone(pts((-5.0, 5.0), (5.0, 15.0), (-3.0, -4.0), (5.0, 5.0)), obs(), p)
    expected = [
        -(5.0 - 2.0),  # 5 m south of the south edge
        -(5.0 - 2.0),  # 5 m east of the east edge
        -(5.0 - 2.0),  # sqrt(3^2 + 4^2) = 5 m from the corner (0, 0)
        -(5.0 - 2.0),  # centre of the fire: 5 m from every edge, inside D but outside Z
    ]
    np.testing.assert_allclose(f1[0], expected, rtol=0, atol=1e-12)


def test_f1_is_zero_inside_the_zone() -> None:
    p = RewardParams(safety_margin_m=2.0)
    # 1 m outside, on the front, 2 m outside (the zone's edge), 1.5 m inside the fire.
    f1 = f1_zone(pts((-1.0, 5.0), (0.0, 3.0), (5.0, 12.0), (8.5, 5.0)), obs(), p)
    np.testing.assert_array_equal(f1[0], [0.0, 0.0, 0.0, 0.0])


def test_f1_uses_the_safety_margin() -> None:
    # 5 m from the front with R_s = 3.5: -(5 - 3.5).
    f1 = f1_zone(pts((-5.0, 5.0)), obs(), RewardParams(safety_margin_m=3.5))
    assert f1[0, 0] == pytest.approx(-1.5, abs=1e-12)


def test_f1_several_rings_takes_the_nearest_front() -> None:
    second = [(0.0, 20.0), (0.0, 30.0), (10.0, 30.0), (10.0, 20.0)]  # east 20..30
    front = ring_segments([SQUARE, second])
    p = RewardParams(safety_margin_m=2.0)
    # (5, 16): 6 m from the first fire's east edge, 4 m from the second's west edge.
    # (5, 40): 10 m from the second fire.
    f1 = f1_zone(pts((5.0, 16.0), (5.0, 40.0)), obs(front=front), p)
    np.testing.assert_allclose(f1[0], [-(4.0 - 2.0), -(10.0 - 2.0)], rtol=0, atol=1e-12)


def test_f1_front_offset_shifts_the_perceived_front() -> None:
    p = RewardParams(safety_margin_m=2.0)
    # The agent believes the front is 1 m further north and 2 m further east than it is:
    # the south edge is then at north 1, so (-5, 5) is 6 m away; the east edge at east 12,
    # so (5, 18) is 6 m away.
    o = obs(front_offset=(1.0, 2.0))
    f1 = f1_zone(pts((-5.0, 5.0), (5.0, 18.0)), o, p)
    np.testing.assert_allclose(f1[0], [-(6.0 - 2.0), -(6.0 - 2.0)], rtol=0, atol=1e-12)


def test_f1_per_agent_front() -> None:
    # Two agents at the same point, each with its own front (B, S, 2, 2): the second fire is
    # the first moved 3 m south, so the point (-5, 5) is 5 m and 2 m from them.
    moved = ring_segments([[(n - 3.0, e) for n, e in SQUARE]])
    front = np.stack([FRONT, moved])
    o = Observation(
        position=np.zeros((2, 2)),
        obstacles=np.zeros((2, 0, 2)),
        obstacle_mask=np.zeros((2, 0), bool),
        drones=np.zeros((2, 0, 2)),
        drone_mask=np.zeros((2, 0), bool),
        front=front,
    )
    f1 = f1_zone(np.array([[[-5.0, 5.0]], [[-5.0, 5.0]]]), o, RewardParams(safety_margin_m=1.0))
    np.testing.assert_allclose(f1[:, 0], [-(5.0 - 1.0), -(2.0 - 1.0)], rtol=0, atol=1e-12)


# --- f2: eq 4 --------------------------------------------------------------------------------


def test_f2_one_obstacle() -> None:
    p = RewardParams(clearance_m=2.0)
    # Obstacle 3 m north of the point, d_c = 2: exp(2 - 3).
    f2 = f2_obstacles(pts((0.0, 0.0)), obs(obstacles=[(3.0, 0.0)]), p)
    assert f2[0, 0] == pytest.approx(math.exp(2 - 3), rel=1e-12)


def test_f2_is_the_mean_over_obstacles() -> None:
    p = RewardParams(clearance_m=2.0)
    # Obstacles at 1 m (east) and 5 m (3-4-5 triangle): (exp(2 - 1) + exp(2 - 5)) / 2.
    o = obs(obstacles=[(0.0, 1.0), (-3.0, -4.0)])
    f2 = f2_obstacles(pts((0.0, 0.0)), o, p)
    assert f2[0, 0] == pytest.approx((math.exp(1.0) + math.exp(-3.0)) / 2, rel=1e-12)
    # d_c = 1.5 changes the exponent, not the averaging.
    f2b = f2_obstacles(pts((0.0, 0.0)), o, RewardParams(clearance_m=1.5))
    assert f2b[0, 0] == pytest.approx((math.exp(0.5) + math.exp(-3.5)) / 2, rel=1e-12)
    # At the obstacle itself: exp(d_c - 0) for it, exp(2 - sqrt(3^2 + 5^2)) for the other.
    f2c = f2_obstacles(pts((0.0, 1.0)), o, p)
    assert f2c[0, 0] == pytest.approx((math.exp(2.0) + math.exp(2 - math.sqrt(34))) / 2)


def test_f2_no_obstacle_is_zero() -> None:
    p = RewardParams()
    assert f2_obstacles(pts((0.0, 0.0), (1.0, 1.0)), obs(), p).tolist() == [[0.0, 0.0]]
    # Obstacles that are all padding count as none.
    o = obs(obstacles=[(0.0, 1.0), (0.0, 2.0)], obstacle_mask=[False, False])
    assert f2_obstacles(pts((0.0, 0.0)), o, p).tolist() == [[0.0]]


def test_f2_padding_rows_are_ignored() -> None:
    p = RewardParams(clearance_m=2.0)
    # The padding row sits on the point; were it counted, it would dominate.
    o = obs(obstacles=[(0.0, 3.0), (0.0, 0.0)], obstacle_mask=[True, False])
    f2 = f2_obstacles(pts((0.0, 0.0)), o, p)
    assert f2[0, 0] == pytest.approx(math.exp(2 - 3), rel=1e-12)


def test_f2_case_two_sees_only_within_sensing_range() -> None:
    p = RewardParams(clearance_m=2.0, case="II", sensing_range_m=2.0)
    o = obs(obstacles=[(1.5, 0.0), (0.0, 3.0), (0.0, -1.8)])
    f2 = f2_obstacles(pts((0.0, 0.0), (0.0, 10.0)), o, p)
    # From (0, 0): 1.5 m and 1.8 m are in range (M = 2), 3 m is not.
    assert f2[0, 0] == pytest.approx((math.exp(2 - 1.5) + math.exp(2 - 1.8)) / 2, rel=1e-12)
    # From (0, 10): nothing within 2 m, f2 = 0.
    assert f2[0, 1] == 0.0
    # Case I averages over all three from (0, 0).
    f2_case1 = f2_obstacles(pts((0.0, 0.0)), o, RewardParams(clearance_m=2.0, case="I"))
    expected = (math.exp(2 - 1.5) + math.exp(2 - 3) + math.exp(2 - 1.8)) / 3
    assert f2_case1[0, 0] == pytest.approx(expected, rel=1e-12)


# --- f3: eq 5 --------------------------------------------------------------------------------


def test_f3_sum_over_other_drones() -> None:
    p = RewardParams(rate_m=2.0, n_team=3)
    # Two other drones at 2 m and 4 m, r_c = 2: 2/((3-1) pi) * (acot(1) + acot(2)).
    o = obs(drones=[(2.0, 0.0), (0.0, -4.0)])
    f3 = f3_drones(pts((0.0, 0.0)), o, p)
    assert f3[0, 0] == pytest.approx(2 / (2 * math.pi) * (acot(1.0) + acot(2.0)), rel=1e-12)
    # acot(1) = pi/4, so with one drone at r_c and N = 2: 2/pi * pi/4 = 1/2.
    f3_pair = f3_drones(pts((0.0, 0.0)), obs(drones=[(2.0, 0.0)]), RewardParams(n_team=2))
    assert f3_pair[0, 0] == pytest.approx(0.5, rel=1e-12)


def test_f3_at_zero_distance_is_finite() -> None:
    # acot(0) = pi/2: 2/pi * pi/2 = 1 for N = 2.
    f3 = f3_drones(pts((0.0, 0.0)), obs(drones=[(0.0, 0.0)]), RewardParams(n_team=2))
    assert f3[0, 0] == pytest.approx(1.0, rel=1e-12)


def test_f3_single_drone_is_zero() -> None:
    p = RewardParams(n_team=1)
    assert f3_drones(pts((0.0, 0.0)), obs(), p).tolist() == [[0.0]]
    # Even if something is handed in as a drone, N = 1 means no team term.
    assert f3_drones(pts((0.0, 0.0)), obs(drones=[(1.0, 0.0)]), p).tolist() == [[0.0]]


def test_f3_padding_and_case_two() -> None:
    p = RewardParams(rate_m=2.0, n_team=3)
    o = obs(drones=[(0.0, 1.0), (0.0, 0.5)], drone_mask=[True, False])
    f3 = f3_drones(pts((0.0, 0.0)), o, p)
    assert f3[0, 0] == pytest.approx(2 / (2 * math.pi) * acot(1.0 / 2.0), rel=1e-12)
    p2 = RewardParams(rate_m=2.0, n_team=3, case="II", sensing_range_m=2.0)
    o2 = obs(drones=[(0.0, 1.0), (0.0, 3.0)])
    f3_2 = f3_drones(pts((0.0, 0.0)), o2, p2)
    # Only the drone 1 m away is within 2 m; N stays the team size.
    assert f3_2[0, 0] == pytest.approx(2 / (2 * math.pi) * acot(0.5), rel=1e-12)


# --- phi and R --------------------------------------------------------------------------------


def test_potential_combines_the_three_terms() -> None:
    p = RewardParams(safety_margin_m=2.0, clearance_m=2.0, rate_m=2.0, n_team=2,
                     weights=(1.0, 2.0, 3.0))
    o = obs(obstacles=[(-5.0, 8.0)], drones=[(-9.0, 5.0)])
    phi = potential(pts((-5.0, 5.0)), o, p)
    f1 = -(5.0 - 2.0)  # 5 m south of the front
    f2 = math.exp(2 - 3)  # obstacle 3 m east
    f3 = 2 / math.pi * acot(4.0 / 2.0)  # drone 4 m south
    assert phi[0, 0] == pytest.approx(1.0 * f1 - 2.0 * f2 - 3.0 * f3, rel=1e-12)


def test_reward_is_the_difference_of_potentials() -> None:
    p = RewardParams(safety_margin_m=2.0, clearance_m=2.0, n_team=1)
    o = obs(obstacles=[(-5.0, 8.0)])
    phi = potential(pts((-5.0, 5.0), (-4.0, 5.0), (-5.0, 6.0)), o, p)
    # North from (-5, 5) to (-4, 5): f1 -3 -> -2; obstacle 3 m -> sqrt(1 + 9) m.
    r_north = (-2.0 - -3.0) - (math.exp(2 - math.sqrt(10)) - math.exp(2 - 3))
    assert phi[0, 1] - phi[0, 0] == pytest.approx(r_north, rel=1e-12)
    # East to (-5, 6): f1 unchanged, obstacle 3 m -> 2 m: R = -(exp(0) - exp(-1)).
    r_east = 0.0 - (math.exp(0.0) - math.exp(-1.0))
    assert phi[0, 2] - phi[0, 0] == pytest.approx(r_east, rel=1e-12)


def test_batched_terms_keep_agents_apart() -> None:
    # Two agents with different obstacle counts (padding) in one batch equal two batches of one.
    p = RewardParams(clearance_m=2.0, n_team=2)
    o = Observation(
        position=np.array([[-5.0, 5.0], [-6.0, 5.0]]),
        obstacles=np.array([[[-5.0, 8.0], [0.0, 0.0]], [[-6.0, 6.0], [-7.0, 5.0]]]),
        obstacle_mask=np.array([[True, False], [True, True]]),
        drones=np.array([[[-9.0, 5.0]], [[-6.0, 7.0]]]),
        drone_mask=np.array([[True], [True]]),
        front=FRONT,
    )
    phi = potential(o.position[:, None, :], o, p)
    phi0 = -(5.0 - 2.0) - math.exp(2 - 3) - 2 / math.pi * acot(4 / 2)
    phi1 = -(6.0 - 2.0) - (math.exp(2 - 1) + math.exp(2 - 1)) / 2 - 2 / math.pi * acot(2 / 2)
    np.testing.assert_allclose(phi[:, 0], [phi0, phi1], rtol=1e-12)


def test_the_depth_obstacle_term_is_log1p_of_f2_and_off_is_the_paper_bit_for_bit() -> None:
    o = obs(obstacles=[(-5.0, 6.0)], drones=[(-9.0, 5.0)])
    kw = {"safety_margin_m": 2.0, "clearance_m": 2.0, "rate_m": 2.0, "n_team": 2}
    points = pts((-5.0, 5.0), (-20.0, 5.0))  # 1 m from the obstacle; far from it
    paper = potential(points, o, RewardParams(**kw))
    assert potential(points, o, RewardParams(**kw, obstacle_depth=False)).tobytes() \
        == paper.tobytes()
    depth = potential(points, o, RewardParams(**kw, obstacle_depth=True))
    f2 = f2_obstacles(points, o, RewardParams(**kw))
    assert f2[0, 0] == pytest.approx(math.e, rel=1e-12)  # exp(2 - 1)
    np.testing.assert_allclose(depth, paper + f2 - np.log1p(f2), rtol=1e-12)
    # Inside R_o it is about the depth: 1 m inside here (log(1 + e) = 1.31)
    assert math.log1p(math.e) == pytest.approx(1.0 + math.log1p(math.exp(-1.0)))
