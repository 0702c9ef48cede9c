"""Counter-based random streams: the same draws whatever the batch size.

A numpy ``Generator`` per episode cannot be vectorised, and one ``Generator`` for a whole batch
makes an episode's draws depend on its neighbours. Both break "a batch of 1000 episodes equals
1000 runs of batch 1". Here a draw is a pure function of a 64-bit key (one per episode and
drone and purpose) and a counter (the step), hashed with SplitMix64's finaliser, so every
episode owns its stream and a batch computes them all at once.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.core import kernels

_GOLDEN, _M1, _M2 = kernels.GOLDEN, kernels.M1, kernels.M2
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)


def mix64(x: NDArray[np.uint64]) -> NDArray[np.uint64]:
    """SplitMix64 finaliser: a bijective avalanche of 64-bit words."""
    with np.errstate(over="ignore"):
        z = x + _GOLDEN
        z = (z ^ (z >> _S30)) * _M1
        z = (z ^ (z >> _S27)) * _M2
        out: NDArray[np.uint64] = z ^ (z >> _S31)
    return out


def derive_keys(seed: int, *indices: ArrayLike) -> NDArray[np.uint64]:
    """Keys for (seed, i, j, ...): each index array is mixed in turn (broadcast together)."""
    key = mix64(np.asarray(np.uint64(seed & 0xFFFFFFFFFFFFFFFF)))
    for idx in indices:
        arr = np.asarray(idx).astype(np.uint64)
        key = mix64(key ^ mix64(arr))
    return key


def uniform(
    keys: NDArray[np.uint64], counter: ArrayLike, slot: ArrayLike = 0
) -> NDArray[np.float64]:
    """Uniforms in [0, 1) of stream ``keys`` at ``counter`` (broadcast), sub-draw ``slot`` < 8
    (keys, counter and slot broadcast together)."""
    ctr = np.asarray(counter).astype(np.uint64) * np.uint64(8) + np.asarray(slot).astype(np.uint64)
    bits = mix64(keys ^ mix64(ctr))
    out: NDArray[np.float64] = (bits >> _S11).astype(np.float64) * (1.0 / 9007199254740992.0)
    return out


def normal(keys: NDArray[np.uint64], counter: ArrayLike, slot: int = 0) -> NDArray[np.float64]:
    """Standard normal draws (Box-Muller over two uniform sub-draws ``2*slot``, ``2*slot+1``)."""
    u1 = uniform(keys, counter, 2 * slot)
    u2 = uniform(keys, counter, 2 * slot + 1)
    r = np.sqrt(-2.0 * np.log1p(-u1))  # log1p(-u1): u1 in [0, 1) keeps it finite
    out: NDArray[np.float64] = r * np.cos(2.0 * np.pi * u2)
    return out


_DECISION_SLOTS = np.arange(2, dtype=np.uint64)

#: Stream purpose of the planners' draws (the first of sim_vehicle.world's purposes).
PLANNER_PURPOSE = 0


def planner_keys(seed: int, episode_ids: ArrayLike, n_drones: int) -> NDArray[np.uint64]:
    """(E, N) keys of the planners' streams; the onboard companion uses episode 0.

    Initial phase: ``uniform(key, 0)``; decision k: ``decision_uniforms(key, k)``. One
    definition for the sweep engine and the live drone.
    """
    ids = np.asarray(episode_ids).reshape(-1)
    return derive_keys(seed, ids[:, None], np.arange(n_drones)[None, :], PLANNER_PURPOSE)


def decision_uniforms(keys: NDArray[np.uint64], k: int) -> NDArray[np.float64]:
    """The two uniforms of decision ``k`` (k = 0, 1, ...) of each planner stream, (..., 2).

    Counter k + 1, sub-draws 0 and 1 (counter 0 is the initial phase's): the one definition
    the engine, the live drone and the replay draw from, so their decisions stay identical.
    """
    # uniform(keys, k + 1, 0) and uniform(keys, k + 1, 1), both in one compiled pass.
    keys = np.asarray(keys, dtype=np.uint64)
    ctr = np.uint64(k + 1) * np.uint64(8) + _DECISION_SLOTS
    out = np.empty((keys.size, 2))
    kernels.uniform_pairs(keys.reshape(-1), mix64(ctr), out)
    return out.reshape(*keys.shape, 2)
