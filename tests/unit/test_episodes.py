"""sim_vehicle.episodes: a batch equals its episodes run one at a time, bit for bit; seeds.

The issue's claim is "a batch of 1000 episodes equals 1000 runs of batch 1, bit for bit, from
the same seeds". Each scenario below runs a batch of 1000 episodes (mixed noise variances,
scattered ids) and then *every one* of the 1000 one at a time (batch 1), comparing every
recorded array with ``np.array_equal``: actions, paths, obstacle tracks, believed obstacles and
every outcome. Two scenarios are case I, two case II.

A single-episode run costs about 0.4 ms per decision (numpy overhead on tiny arrays), so 4000
full-length runs would take minutes. To keep all 1000 in the unit suite, these scenarios cap
the episodes at ``max_steps`` = 9 or 10 decisions and start the drones 3 m south of the safety
zone (and fig8's drift is moved to t = 1..5 s with a 2-decision settle). Then 29-38 % of the
episodes end inside the cap, at five different steps, and the rest run to the cap: dropping
finished episodes from the working arrays is exercised, as are collisions (2-9 % of drones),
noise, mobile obstacles and a moving fire. The code path does not depend on where the drones
start. The four tests take about 20 s together on the 2-core development machine.

A second test keeps the figure missions as they are (full starts, 70-95 decisions, fig8's
real drift) and compares a spread of the 1000 one at a time.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from companion.mission import Mission, Noise, load
from sim_vehicle import episodes

ROOT = Path(__file__).resolve().parents[2]
FIELDS = [f.name for f in dataclasses.fields(episodes.EpisodeResult)]
PER_EPISODE_AXIS1 = {"paths", "obstacle_paths", "actions", "coverage_over_time"}  # (T, E, ...)
IDS = np.arange(1000, dtype=np.int64) * 7919 + 12345  # scattered, not 0..999


def mission(name: str) -> Mission:
    return load(ROOT / "missions" / f"{name}.toml")


def per_step(m: Mission) -> Mission:
    return dataclasses.replace(m, noise=Noise(variance_m2=m.noise.variance_m2, model="per_step"))


def near_zone(m: Mission) -> Mission:
    """The drones start at north 25 m, east -3 / +3 m: 3 m south of the fire's safety zone."""
    drones = tuple(dataclasses.replace(d, start=(25.0, 3.0 if d.start[1] > 0 else -3.0))
                   for d in m.drones)
    return dataclasses.replace(m, drones=drones)


def early_drift(m: Mission) -> Mission:
    """The fire drifts from t = 1 s to 5 s (1 m east); 2 decisions in the zone end it."""
    motion = dataclasses.replace(m.fire.motion, start_s=1.0, stop_s=5.0)
    return dataclasses.replace(m, fire=dataclasses.replace(m.fire, motion=motion),
                               settle_steps=2)


Scenario = tuple[Callable[[], Mission], str, int, list[float]]
ALL_1000: dict[str, Scenario] = {
    # name: (mission, case, max_steps, variance levels)
    "fig3 static noise, case I": (lambda: near_zone(mission("fig3")), "I", 9,
                                  [0.0, 2.0, 10.0, 50.0]),
    "fig7 mobile obstacles, case I": (lambda: near_zone(mission("fig7")), "I", 9, [0.0, 1.0]),
    "fig2 per_step noise, case II": (lambda: per_step(near_zone(mission("fig2"))), "II", 9,
                                     [0.0, 4.0, 30.0]),
    "fig8 moving fire, mobile obstacles, case II": (
        lambda: early_drift(near_zone(mission("fig8"))), "II", 10, [0.0, 1.0]),
}
# The safe variant on the same footing: its own tracks, right of way and end rule. All 1000
# one at a time without spreading (the paper's end rule, so that episodes end inside the cap);
# per-step noise, and spreading (whose episodes end only once the team has spread, so with a
# longer cap), on a spread of 120 of the 1000: a single safe decision costs about 1 ms.
def no_spread(m: Mission) -> Mission:
    return dataclasses.replace(m, safe=dataclasses.replace(m.safe, spread=False))


SAFE_1000: dict[str, Scenario] = {
    "safe, fig3 static noise, case I": (lambda: no_spread(near_zone(mission("fig3"))), "I", 9,
                                        [0.0, 2.0, 10.0, 50.0]),
}
SAFE_SPREADING: dict[str, Scenario] = {
    "safe, fig2 per_step noise, case II, no spreading": (
        lambda: no_spread(per_step(near_zone(mission("fig2")))), "II", 9, [0.0, 4.0, 30.0]),
    "safe spreading, fig7 mobile obstacles, case II": (lambda: near_zone(mission("fig7")), "II",
                                                      40, [0.0, 1.0]),
    "safe spreading, fig8 moving fire, case II": (
        lambda: early_drift(near_zone(mission("fig8"))), "II", 40, [0.0, 1.0]),
}
FULL_LENGTH: dict[str, Scenario] = {
    "fig3 static noise, case I": (lambda: mission("fig3"), "I", 70, [0.0, 2.0, 10.0, 50.0]),
    "fig2 per_step noise, case II": (lambda: per_step(mission("fig2")), "II", 70, [0, 4, 30]),
    "fig7 mobile obstacles, case II": (lambda: mission("fig7"), "II", 70, [0.0, 1.0]),
    "fig8 moving fire, case II": (lambda: mission("fig8"), "II", 95, [0.0]),
}


def row(res: episodes.EpisodeResult, name: str, k: int) -> np.ndarray:
    value = getattr(res, name)
    return value[:, k] if name in PER_EPISODE_AXIS1 else value[k]


def _compare(scenario: Scenario, singles: np.ndarray,
             variant: str = "paper") -> episodes.EpisodeResult:
    make, case, max_steps, levels = scenario
    m = make()
    variance = np.resize(np.asarray(levels, dtype=np.float64), IDS.size)
    batch = episodes.run(m, IDS, variance_m2=variance, case=case, record=True,
                         max_steps=max_steps, variant=variant)
    for k in singles:
        one = episodes.run(m, IDS[k:k + 1], variance_m2=variance[k:k + 1], case=case,
                           record=True, max_steps=max_steps, variant=variant)
        for name in FIELDS:
            assert np.array_equal(row(batch, name, k), row(one, name, 0)), (name, k)
    return batch


@pytest.mark.slow  # 1000 single runs: in make test, not in make check
@pytest.mark.parametrize("scenario", list(ALL_1000))
def test_batch_of_1000_equals_1000_runs_of_batch_1(scenario: str) -> None:
    _, _, max_steps, _ = ALL_1000[scenario]
    batch = _compare(ALL_1000[scenario], np.arange(IDS.size))
    # Episodes end at different steps inside the batch (so some are dropped mid-batch) ...
    ended = batch.steps[batch.steps < max_steps]
    assert ended.size >= 200
    assert len(np.unique(ended)) >= 4
    # ... and the runs are not trivial: moves, both phases, collisions, zone reached.
    assert batch.actions is not None
    assert (batch.actions > 0).any()
    assert 0.0 < batch.exploration_share.mean() < 1.0
    assert batch.collided.any()
    assert batch.reached.any()


@pytest.mark.slow  # 1000 single runs: in make test, not in make check
@pytest.mark.parametrize("scenario", list(SAFE_1000))
def test_safe_batch_of_1000_equals_1000_runs_of_batch_1(scenario: str) -> None:
    _, _, max_steps, _ = SAFE_1000[scenario]
    batch = _compare(SAFE_1000[scenario], np.arange(IDS.size), variant="safe")
    ended = batch.steps[batch.steps < max_steps]
    assert ended.size >= 100
    assert len(np.unique(ended)) >= 3
    # Not trivial: the safety layer refused moves, the team spread (phase COVER), moved.
    assert batch.actions is not None
    assert (batch.actions > 0).any()
    assert batch.replaced.any()
    assert batch.reached.any()


@pytest.mark.slow  # 1000 single runs: in make test, not in make check
@pytest.mark.parametrize("scenario", list(SAFE_SPREADING))
def test_safe_spreading_batch_equals_a_spread_of_single_runs(scenario: str) -> None:
    _, _, max_steps, _ = SAFE_SPREADING[scenario]
    batch = _compare(SAFE_SPREADING[scenario], np.linspace(0, 999, 120).round().astype(int),
                     variant="safe")
    assert (batch.steps < max_steps).sum() >= 100  # teams that ended inside the cap
    assert batch.replaced.any()
    assert batch.front_coverage.mean() > 0.0


@pytest.mark.parametrize("scenario", list(FULL_LENGTH))
def test_full_length_batch_of_1000_equals_a_spread_run_one_at_a_time(scenario: str) -> None:
    batch = _compare(FULL_LENGTH[scenario], np.linspace(0, 999, 12).round().astype(int))
    assert len(np.unique(batch.steps)) > 3  # episodes end at different steps


def test_a_batch_split_in_chunks_equals_the_whole() -> None:
    m = mission("fig4")
    ids = np.arange(300, dtype=np.int64)
    var = np.linspace(0.0, 100.0, 300)
    whole = episodes.run(m, ids, variance_m2=var, record=True, max_steps=80)
    parts = [episodes.run(m, ids[a:b], variance_m2=var[a:b], record=True, max_steps=80)
             for a, b in [(0, 7), (7, 150), (150, 300)]]
    for name in FIELDS:
        axis = 1 if name in PER_EPISODE_AXIS1 else 0
        joined = np.concatenate([getattr(p, name) for p in parts], axis=axis)
        assert np.array_equal(getattr(whole, name), joined), name


def test_same_seed_same_run_and_other_seeds_or_ids_differ() -> None:
    m = mission("fig3")
    ids = np.arange(200)
    a = episodes.run(m, ids, record=True)
    b = episodes.run(m, ids, record=True)
    for name in FIELDS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    other_seed = episodes.run(dataclasses.replace(m, seed=m.seed + 1), ids, record=True)
    other_ids = episodes.run(m, ids + 200, record=True)
    for other in (other_seed, other_ids):
        assert not np.array_equal(a.believed_obstacles, other.believed_obstacles)
        assert not np.array_equal(a.steps, other.steps)


def test_episodes_in_one_batch_are_not_copies_of_each_other() -> None:
    res = episodes.run(mission("fig3"), np.arange(100), record=True)
    assert res.actions is not None
    distinct = {res.actions[:, e].tobytes() for e in range(100)}
    assert len(distinct) > 90


def test_variance_override_and_case_override_take_effect() -> None:
    m = mission("fig2")  # the file says sigma^2 = 0
    ids = np.arange(50)
    quiet = episodes.run(m, ids)
    noisy = episodes.run(m, ids, variance_m2=50.0)
    starts = np.asarray([d.start for d in m.drones])
    truth = np.asarray(m.obstacles.points)
    assert np.array_equal(quiet.believed_obstacles, np.broadcast_to(truth, (50, 2, 6, 2)))
    assert not np.allclose(noisy.believed_obstacles, truth)
    assert quiet.final_positions.shape == (50, 2, 2)
    assert not np.array_equal(quiet.final_positions[0], starts)
    case2 = episodes.run(m, ids, case="II", record=True)
    case1 = episodes.run(m, ids, case="I", record=True)
    assert not np.array_equal(case1.actions, case2.actions)


def test_safe_variant_runs_without_obstacles_and_with_a_lone_drone() -> None:
    from companion.mission import with_variant

    m = with_variant(mission("fig2"), "safe")
    empty = dataclasses.replace(m, obstacles=dataclasses.replace(m.obstacles, points=()))
    for scene in (empty, per_step(empty), dataclasses.replace(empty, drones=m.drones[:1])):
        res = episodes.run(scene, np.arange(40), variance_m2=0.5)
        assert not res.collided.any()
        assert res.success.mean() >= 0.9  # (noise on the front may hide the true zone)
        # Most teams settle at their goals before the cap (measured 89 %, 100 %, 100 %).
        assert (res.steps < scene.max_steps).mean() >= 0.8


def complete_view(m: Mission) -> Mission:
    return dataclasses.replace(m, safe=dataclasses.replace(m.safe, complete_view=True))


def test_clear_views_let_the_safe_variant_through_heavy_noise_without_hitting_an_obstacle(
) -> None:
    # fig2, case II (a 4 m view), static noise sigma^2 = 10: the tracks' margins (3 sigma =
    # 9.5 m) shut every way; where nothing was in view is clear ground whatever the noise.
    m = dataclasses.replace(mission("fig2"), noise=Noise(variance_m2=10.0, model="static"))
    ids = np.arange(100)
    plain = episodes.run(m, ids, case="II", variant="safe")
    seen = episodes.run(complete_view(m), ids, case="II", variant="safe")
    hit_obstacle = seen.collided & ~seen.drone_collided
    assert not hit_obstacle.any()
    assert seen.min_obstacle_distance_m.min() >= m.obstacles.collision_radius_m
    assert seen.success.mean() >= plain.success.mean() + 0.3


def test_a_batch_with_clear_views_equals_its_episodes_run_one_at_a_time() -> None:
    m = complete_view(per_step(near_zone(mission("fig2"))))
    variance = np.resize(np.asarray([0.0, 10.0, 100.0]), 60)
    ids = IDS[:60]
    batch = episodes.run(m, ids, variance_m2=variance, case="II", record=True, max_steps=40,
                         variant="safe")
    for k in range(0, 60, 7):
        one = episodes.run(m, ids[k:k + 1], variance_m2=variance[k:k + 1], case="II",
                           record=True, max_steps=40, variant="safe")
        for name in FIELDS:
            assert np.array_equal(row(batch, name, k), row(one, name, 0)), (name, k)
