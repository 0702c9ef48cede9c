"""sim_vehicle.episodes: a batch equals its episodes run one at a time, bit for bit; seeds.

Each scenario runs a batch of 1000 episodes (mixed noise variances, scattered ids) and then a
spread subset of them one at a time (batch 1), comparing every recorded array with
``np.array_equal``: actions, paths, obstacle tracks, believed obstacles and every outcome.
Episodes end at different steps inside the batch, so dropping finished episodes is exercised.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from companion.mission import Mission, Noise, load
from sim_vehicle import episodes

ROOT = Path(__file__).resolve().parents[2]
FIELDS = [f.name for f in dataclasses.fields(episodes.EpisodeResult)]
PER_EPISODE_AXIS1 = {"paths", "obstacle_paths", "actions"}  # (T, E, ...)


def mission(name: str) -> Mission:
    return load(ROOT / "missions" / f"{name}.toml")


def per_step(m: Mission) -> Mission:
    return dataclasses.replace(m, noise=Noise(variance_m2=m.noise.variance_m2, model="per_step"))


SCENARIOS = {
    # name: (mission, max_steps, variance levels, episodes compared one at a time)
    "fig3 static noise, case I": (lambda: mission("fig3"), 70, [0.0, 2.0, 10.0, 50.0], 80),
    "fig2 per_step noise, case II": (lambda: per_step(mission("fig2")), 70, [0, 4, 30], 60),
    "fig7 mobile obstacles": (lambda: mission("fig7"), 70, [0.0, 1.0], 80),
    "fig8 moving fire": (lambda: mission("fig8"), 95, [0.0], 60),
}


def row(res: episodes.EpisodeResult, name: str, k: int) -> np.ndarray:
    value = getattr(res, name)
    return value[:, k] if name in PER_EPISODE_AXIS1 else value[k]


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_batch_of_1000_equals_runs_of_batch_1(scenario: str) -> None:
    make, max_steps, levels, singles = SCENARIOS[scenario]
    m = make()
    case = "II" if "case II" in scenario else None
    ids = np.arange(1000, dtype=np.int64) * 7919 + 12345  # scattered, not 0..999
    variance = np.resize(np.asarray(levels, dtype=np.float64), 1000)
    batch = episodes.run(m, ids, variance_m2=variance, case=case, record=True,
                         max_steps=max_steps)
    assert len(np.unique(batch.steps)) > 3  # episodes end at different steps
    for k in np.linspace(0, 999, singles).round().astype(int):
        one = episodes.run(m, ids[k:k + 1], variance_m2=variance[k:k + 1], case=case,
                           record=True, max_steps=max_steps)
        for name in FIELDS:
            assert np.array_equal(row(batch, name, k), row(one, name, 0)), (name, k)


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
