"""The figure missions show what their files and the paper say.

Zone membership and separation are recomputed here with shapely, independently of the
engine's own geometry. The rates are the ones the mission files state as their claim.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Point, Polygon

from companion.mission import Mission, load
from sim_vehicle import episodes

ROOT = Path(__file__).resolve().parents[2]


def mission(name: str) -> Mission:
    return load(ROOT / "missions" / f"{name}.toml")


def test_fig2_episode_0_no_collision_both_in_the_zone_and_apart() -> None:
    m = mission("fig2")
    res = episodes.run(m, [0])
    assert not res.collided[0].any()
    assert res.steps[0] < m.max_steps  # ended because both settled, not at the limit
    front = Polygon(m.fire.rings[0]).exterior
    final = res.final_positions[0]
    for p in final:
        assert front.distance(Point(p[0], p[1])) <= m.fire.safety_margin_m
    apart = math.dist(final[0], final[1])
    assert apart > m.obstacles.collision_radius_m
    assert np.all(res.min_drone_distance_m[0] > m.obstacles.collision_radius_m)
    # No obstacle within the collision radius (1 m) along the way. The paper says its Fig 2
    # drones "keep clearance d_c" (2 m); ours do not: episode 0 passes 1.39 m (UAV-1, obstacle
    # (8.5, -2.7)) and 1.49 m (UAV-2, obstacle (20.5, 2.6)) from an obstacle, because the file
    # puts four obstacles 1.3-1.4 m beside the straight lines north and the drones fly those
    # lines without deviating (the same minima in all 500 seeds of the claim test below).
    # Asserted as measured, so a change in either direction shows up here.
    near = res.min_obstacle_distance_m[0]
    assert np.all(near >= m.obstacles.collision_radius_m)
    assert np.all(near < m.obstacles.clearance_m)  # d_c is not kept
    np.testing.assert_allclose(near, [1.39, 1.49], atol=0.01)


def test_fig4_episode_0_both_drones_hit_an_obstacle() -> None:
    m = mission("fig4")
    assert m.noise.variance_m2 == 50.0
    res = episodes.run(m, [0], record=True)
    assert res.collided[0].all()
    assert not res.drone_collided[0].any()  # with an obstacle, not with each other
    assert np.all(res.min_obstacle_distance_m[0] < m.obstacles.collision_radius_m)


@pytest.mark.parametrize("variance", [0.0, 2.0])
def test_fig2_file_claim_no_collision_over_500_seeds(variance: float) -> None:
    res = episodes.run(mission("fig2"), np.arange(500), variance_m2=variance)
    assert res.collided.sum() == 0
    assert res.success.all()


def test_fig2_file_claim_about_16_percent_at_variance_50() -> None:
    res = episodes.run(mission("fig2"), np.arange(500), variance_m2=50.0)
    rate = res.collided.mean(axis=0)
    sd = math.sqrt(0.16 * 0.84 / 500)
    assert np.all(np.abs(rate - 0.16) < 4 * sd), rate


@pytest.mark.parametrize(("name", "claim"), [("fig7", 0.57), ("fig8", 0.60)])
def test_mobile_figures_file_claims_collision_rate(name: str, claim: float) -> None:
    res = episodes.run(mission(name), np.arange(500))
    rate = res.collided.mean(axis=0)
    sd = math.sqrt(claim * (1 - claim) / 500)
    assert np.all(np.abs(rate - claim) < 4 * sd), rate


def test_fig8_drones_relocate_onto_the_moved_fire() -> None:
    m = mission("fig8")
    res = episodes.run(m, [0])
    assert not res.collided[0].any()  # the file says its episode 0 is collision-free
    motion = m.fire.motion
    moved = np.asarray(m.fire.rings[0]) + (motion.stop_s - motion.start_s) * np.asarray(
        motion.velocity_m_s)
    front = Polygon(moved).exterior
    for p in res.final_positions[0]:
        assert front.distance(Point(p[0], p[1])) <= m.fire.safety_margin_m
