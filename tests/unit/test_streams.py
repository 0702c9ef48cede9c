"""Counter-based random streams: range, distribution, independence, batch independence.

Statistical tolerances are 5 standard errors of the estimator for n draws, so a correct
generator fails one of these checks with probability well below 1e-5.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.core.streams import (
    decision_uniforms,
    derive_keys,
    mix64,
    normal,
    planner_keys,
    uniform,
)

N = 1_000_000
MASK64 = (1 << 64) - 1


def _splitmix64_reference(x: int) -> int:
    """SplitMix64's output function in plain Python integers (Steele, Lea and Flood 2014)."""
    z = (x + 0x9E3779B97F4A7C15) & MASK64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
    return z ^ (z >> 31)


def test_mix64_is_splitmix64() -> None:
    # First output of the reference splitmix64 generator seeded with 0.
    assert int(mix64(np.array([0], dtype=np.uint64))[0]) == 0xE220A8397B1DCDAF
    xs = [1, 2, 12345, 2**63, MASK64, 0xDEADBEEFCAFEF00D]
    got = mix64(np.array(xs, dtype=np.uint64))
    assert [int(v) for v in got] == [_splitmix64_reference(x) for x in xs]


def _many_uniforms(slot: int = 0) -> np.ndarray:
    keys = derive_keys(7, np.arange(1000))
    return uniform(keys[:, None], np.arange(N // 1000)[None, :], slot).ravel()


def test_uniform_range_and_moments() -> None:
    u = _many_uniforms()
    assert u.dtype == np.float64
    assert u.min() >= 0.0
    assert u.max() < 1.0
    # Mean 1/2, standard error sqrt(1/12 / n).
    assert abs(u.mean() - 0.5) < 5 * math.sqrt(1 / 12 / N)
    # Variance 1/12; the sample variance's standard error is sqrt((mu4 - sigma^4) / n) with
    # mu4 = 1/80 and sigma^4 = 1/144 for U(0, 1).
    assert abs(u.var() - 1 / 12) < 5 * math.sqrt((1 / 80 - 1 / 144) / N)


def test_uniform_histogram_is_flat() -> None:
    u = _many_uniforms(slot=3)
    counts = np.bincount((u * 20).astype(int), minlength=20)
    # Each of 20 bins holds Binomial(n, 1/20): mean n/20, sd sqrt(n * 1/20 * 19/20).
    sd = math.sqrt(N * (1 / 20) * (19 / 20))
    assert np.all(np.abs(counts - N / 20) < 5 * sd)


def test_normal_moments() -> None:
    keys = derive_keys(11, np.arange(1000))
    z = normal(keys[:, None], np.arange(N // 1000)[None, :]).ravel()
    assert np.all(np.isfinite(z))
    # Mean 0 (se 1/sqrt(n)); variance 1 (se sqrt(2/n) for a normal sample variance).
    assert abs(z.mean()) < 5 / math.sqrt(N)
    assert abs(z.var() - 1.0) < 5 * math.sqrt(2 / N)
    # Symmetric, and P(|z| < 1) = erf(1/sqrt 2) = 0.6827 (binomial se).
    p = math.erf(1 / math.sqrt(2))
    assert abs(np.mean(np.abs(z) < 1.0) - p) < 5 * math.sqrt(p * (1 - p) / N)


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a.ravel(), b.ravel())[0, 1])


def test_slots_counters_and_keys_are_uncorrelated() -> None:
    keys = derive_keys(3, np.arange(1000))
    ctr = np.arange(N // 1000)[None, :]
    base = uniform(keys[:, None], ctr, 0)
    # The sample correlation of independent variables has standard error 1/sqrt(n).
    tol = 5 / math.sqrt(N)
    assert abs(_corr(base, uniform(keys[:, None], ctr, 1))) < tol  # next slot
    assert abs(_corr(base, uniform(keys[:, None], ctr + 1, 0))) < tol  # next counter
    assert abs(_corr(base, uniform(np.roll(keys, 1)[:, None], ctr, 0))) < tol  # other key
    # Seeds: the same index under another seed.
    other = uniform(derive_keys(4, np.arange(1000))[:, None], ctr, 0)
    assert abs(_corr(base, other)) < tol


def test_normal_slots_are_independent() -> None:
    keys = derive_keys(8, np.arange(1000))
    ctr = np.arange(N // 1000)[None, :]
    z0 = normal(keys[:, None], ctr, 0)
    z1 = normal(keys[:, None], ctr, 1)
    tol = 5 / math.sqrt(N)
    # Uncorrelated, and so are their squares (shared uniforms would show up there).
    assert abs(_corr(z0, z1)) < tol
    assert abs(_corr(z0**2, z1**2)) < tol
    assert abs(_corr(z0**2, normal(keys[:, None], ctr + 1, 0) ** 2)) < tol


def test_slot_pairs_fall_evenly_on_a_grid() -> None:
    # Joint uniformity of two slots: a 10 x 10 grid of cells, each Binomial(n, 1/100).
    keys = derive_keys(5, np.arange(1000))
    ctr = np.arange(N // 1000)[None, :]
    a = (uniform(keys[:, None], ctr, 0) * 10).astype(int).ravel()
    b = (uniform(keys[:, None], ctr, 1) * 10).astype(int).ravel()
    counts = np.bincount(a * 10 + b, minlength=100)
    sd = math.sqrt(N * 0.01 * 0.99)
    assert np.all(np.abs(counts - N / 100) < 5 * sd)


def test_draws_do_not_depend_on_the_batch() -> None:
    seed = 2024
    episodes = np.arange(500)
    batch_keys = derive_keys(seed, episodes[:, None], np.arange(2)[None, :])  # (500, 2)
    assert batch_keys.shape == (500, 2)
    # A key is a function of (seed, indices) alone, not of its neighbours.
    for e in (0, 1, 250, 499):
        for d in (0, 1):
            assert derive_keys(seed, e, d) == batch_keys[e, d]
    flat = batch_keys.ravel()
    for t in (0, 1, 17):
        for slot in (0, 1, 7):
            whole = uniform(flat, t, slot)
            singles = np.concatenate([uniform(flat[i : i + 1], t, slot) for i in range(flat.size)])
            assert np.array_equal(whole, singles)
            # A reordered batch gives the same draw for each key.
            perm = np.random.default_rng(0).permutation(flat.size)
            assert np.array_equal(uniform(flat[perm], t, slot), whole[perm])
    whole_n = normal(flat, 5, 1)
    assert np.array_equal(whole_n[123:124], normal(flat[123:124], 5, 1))


def test_draws_are_deterministic_and_distinct() -> None:
    keys = derive_keys(1, np.arange(100))
    assert np.array_equal(uniform(keys, 3, 2), uniform(keys.copy(), 3, 2))
    # Different seeds, indices, counters and slots give different streams.
    assert len(np.unique(keys)) == 100
    assert not np.array_equal(derive_keys(1, 0), derive_keys(2, 0))
    assert not np.array_equal(derive_keys(1, 0, 1), derive_keys(1, 1, 0))
    assert not np.array_equal(uniform(keys, 3, 2), uniform(keys, 4, 2))
    assert not np.array_equal(uniform(keys, 3, 2), uniform(keys, 3, 1))


@pytest.mark.parametrize("slot", range(8))
def test_every_slot_is_in_range(slot: int) -> None:
    keys = derive_keys(9, np.arange(10_000))
    u = uniform(keys, 0, slot)
    assert u.min() >= 0.0
    assert u.max() < 1.0


def test_decision_k_draws_counter_k_plus_1_after_the_initial_phase() -> None:
    keys = planner_keys(7, np.arange(3), 2)  # (E, N)
    u = decision_uniforms(keys, 4)
    assert u.shape == (3, 2, 2)
    assert np.array_equal(u[..., 0], uniform(keys, 5, 0))
    assert np.array_equal(u[..., 1], uniform(keys, 5, 1))
    # Decision 0 never reuses the initial phase's draw (counter 0).
    assert not np.array_equal(decision_uniforms(keys, 0)[..., 0], uniform(keys, 0))
