"""Compiled loops (numba) for the reward's distances, the planner's largest cost.

Only exactly rounded operations are compiled here (IEEE +, -, *, /, sqrt and comparisons,
each done once per element in the order numpy's expression did them, with no fused
multiply-add: numba leaves fast-math off), so every value is bit for bit the one numpy gave
and a batch of N still equals its N single runs. The transcendental functions (exp, arctan2)
stay numpy's: its vectorised versions and the C library's differ in the last bit, and the
paper's CSVs and the recorded flights' replays depend on those bits.

numpy computed these as temporaries of (M, P, B) elements, a dozen passes over memory; a
loop keeps each element in registers.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def _segments_min_d2(
    px: FloatArray, py: FloatArray, ax: FloatArray, ay: FloatArray, abx: FloatArray,
    aby: FloatArray, inv_len2: FloatArray, out: FloatArray,
) -> None:
    """out[p, b] = min over segments s of the squared distance from (px, py)[p, b] to s.

    Segment arrays are (S, 1) for a front shared by the batch or (S, B) per batch row. The
    steps are numpy's: t = clip((ap . ab) * inv_len2, 0, 1), d = ap - t ab, d.d; a NaN
    propagates as numpy's min does.
    """
    n_s, per_row = ax.shape[0], ax.shape[1] > 1
    n_p, n_b = px.shape
    for p in range(n_p):
        for b in range(n_b):
            out[p, b] = math.inf
        for s in range(n_s):
            for b in range(n_b):  # the long axis innermost: the loop vectorises
                j = b if per_row else 0
                apx = px[p, b] - ax[s, j]
                apy = py[p, b] - ay[s, j]
                t = (apx * abx[s, j] + apy * aby[s, j]) * inv_len2[s, j]
                t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
                dx = apx - t * abx[s, j]
                dy = apy - t * aby[s, j]
                d2 = dx * dx + dy * dy
                best = out[p, b]
                out[p, b] = d2 if (d2 < best or d2 != d2) else best  # a NaN stays, as np.min


def _point_distances(
    px: FloatArray, py: FloatArray, ox: FloatArray, oy: FloatArray, out: FloatArray
) -> None:
    """out[m, p, b] = |(px, py)[p, b] - (ox, oy)[m, b]| as sqrt(dx * dx + dy * dy)."""
    n_m, n_b = ox.shape
    n_p = px.shape[0]
    for m in range(n_m):
        for p in range(n_p):
            for b in range(n_b):
                dx = px[p, b] - ox[m, b]
                dy = py[p, b] - oy[m, b]
                out[m, p, b] = math.sqrt(dx * dx + dy * dy)


# cache=True: compiled once per installation into __pycache__, then loaded (a companion
# process starts without compiling); nogil for callers that run batches on threads.
_segments_min_d2_c = numba.njit(cache=True, nogil=True)(_segments_min_d2)
_point_distances_c = numba.njit(cache=True, nogil=True)(_point_distances)


def segments_min_d2(
    px: FloatArray, py: FloatArray, ax: FloatArray, ay: FloatArray, abx: FloatArray,
    aby: FloatArray, inv_len2: FloatArray,
) -> FloatArray:
    """``_segments_min_d2`` compiled, into a new (P, B) array."""
    out = np.empty(px.shape)
    _segments_min_d2_c(_c(px), _c(py), _c(ax), _c(ay), _c(abx), _c(aby), _c(inv_len2), out)
    return out


def point_distances(px: FloatArray, py: FloatArray, ox: FloatArray, oy: FloatArray) -> FloatArray:
    """``_point_distances`` compiled, into a new (M, P, B) array."""
    out = np.empty((ox.shape[0], *px.shape))
    _point_distances_c(_c(px), _c(py), _c(ox), _c(oy), out)
    return out


def _c(a: FloatArray) -> FloatArray:
    """A C-contiguous float64 copy where needed: one compiled signature per loop, the one
    ``warm_up`` compiles (a view of another layout would compile a variant on first use)."""
    return np.ascontiguousarray(a, dtype=np.float64)


def _clip01(x: float) -> float:
    """np.clip(x, 0, 1) of one value (a NaN stays NaN)."""
    return 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)


def _first_argmax(row: FloatArray) -> int:
    """np.argmax of one row: the first maximum, or the first NaN."""
    best, idx = row[0], 0
    if best != best:
        return 0
    for j in range(1, row.shape[0]):
        v = row[j]
        if v != v:
            return j
        if v > best:
            best, idx = v, j
    return idx


_clip01_c = numba.njit(cache=True, inline="always")(_clip01)
_first_argmax_c = numba.njit(cache=True, inline="always")(_first_argmax)


def _planner_update(
    q: FloatArray, p0: FloatArray, phase: NDArray[np.int8], pending: NDArray[np.int8],
    phi_t: FloatArray, phi_prev: FloatArray, u: FloatArray, pos: FloatArray,
    offsets: FloatArray, alpha: float, p0_reset: float, t1: float, t2: float, dp: float,
    adapt_p0: bool, explore_code: int, exploit_code: int, no_action: int, hold: int,
    action_out: NDArray[np.int8], next_phase_out: NDArray[np.int8],
    pending_out: NDArray[np.int8], target_out: FloatArray,
) -> None:
    """Steps 1 and 2 of ``companion.core.planner.step`` for each agent, in its order and
    arithmetic: ``q``, ``p0`` and ``phase`` are updated in place (to the new state's q, p0
    and the decision's phase); phi_t (5, B) is phi at the five targets, phi_prev (B,) at the
    previous cell."""
    keep = 1.0 - alpha
    for b in range(q.shape[0]):
        ph = phase[b]
        p = p0[b]
        a = pending[b]
        if a >= 0:  # 1. the previous S2 move's realised reward, eq 7-9, the S2 -> S1 draw
            q_old = q[b, a]
            q_new = keep * q_old + alpha * (phi_t[0, b] - phi_prev[b])
            q[b, a] = q_new
            if adapt_p0:
                dq = q_new - q_old
                step = -dp if dq >= t1 else (dp if dq <= t2 else 0.0)
                p = _clip01_c(p + step)
            if u[b, 0] < p:
                ph = explore_code
        explore = ph == explore_code
        if explore:  # 2a. S1 explores the four moves from the current cell
            here = phi_t[0, b]
            for j in range(1, 5):
                q[b, j] = keep * q[b, j] + alpha * (phi_t[j, b] - here)
            p = p0_reset
        stay_s1 = u[b, 1] < p
        act = hold if explore else _first_argmax_c(q[b])  # 2b. S2 is greedy
        action_out[b] = act
        target_out[b, 0] = pos[b, 0] + offsets[act, 0]
        target_out[b, 1] = pos[b, 1] + offsets[act, 1]
        next_phase_out[b] = exploit_code if (explore and not stay_s1) else ph
        pending_out[b] = no_action if explore else act
        p0[b] = p
        phase[b] = ph


#: ``_planner_update`` compiled. One signature (the one ``warm_up`` compiles): C-contiguous
#: arrays, Python floats, a bool and ints, as ``companion.core.planner`` passes them.
planner_update = numba.njit(cache=True, nogil=True)(_planner_update)


def _nearest_distances(
    positions: FloatArray, obstacles: FloatArray, near_obs: FloatArray, near_dr: FloatArray
) -> None:
    """Per drone of each episode, the distance to the nearest obstacle and to the nearest
    other drone: sqrt of the minimum of dx * dx + dy * dy (inf when there is none, a NaN
    kept as np.min keeps it); positions (E, N, 2), obstacles (E, M, 2), outputs (E, N)."""
    n_e, n_n = positions.shape[0], positions.shape[1]
    n_m = obstacles.shape[1]
    for e in range(n_e):
        for i in range(n_n):
            x, y = positions[e, i, 0], positions[e, i, 1]
            best = math.inf
            for k in range(n_m):
                dx = x - obstacles[e, k, 0]
                dy = y - obstacles[e, k, 1]
                d2 = dx * dx + dy * dy
                best = d2 if (d2 < best or d2 != d2) else best
            near_obs[e, i] = math.sqrt(best)
            best = math.inf
            for j in range(n_n):
                if j != i:
                    dx = x - positions[e, j, 0]
                    dy = y - positions[e, j, 1]
                    d2 = dx * dx + dy * dy
                    best = d2 if (d2 < best or d2 != d2) else best
            near_dr[e, i] = math.sqrt(best)


_nearest_distances_c = numba.njit(cache=True, nogil=True)(_nearest_distances)


def nearest_distances(
    positions: FloatArray, obstacles: FloatArray, near_obs: FloatArray, near_dr: FloatArray
) -> None:
    """``_nearest_distances`` compiled; the outputs (E, N) must be C-contiguous."""
    _nearest_distances_c(_c(positions), _c(obstacles), near_obs, near_dr)


#: SplitMix64's increment and multipliers: the one definition (companion.core.streams too).
GOLDEN = np.uint64(0x9E3779B97F4A7C15)
M1 = np.uint64(0xBF58476D1CE4E5B9)
M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_TO_UNIT = 1.0 / 9007199254740992.0


def _uniform_pairs(keys: NDArray[np.uint64], mixed_ctr: NDArray[np.uint64],
                   out: FloatArray) -> None:
    """out[i, s] = the uniform of stream keys[i] at the pre-mixed counter mixed_ctr[s]:
    ``companion.core.streams.uniform`` (SplitMix64's finaliser of key ^ mix(counter), its top
    53 bits scaled), integer steps only, all uint64 so they wrap as numpy's do."""
    for i in range(keys.shape[0]):
        for s in range(mixed_ctr.shape[0]):
            z = (keys[i] ^ mixed_ctr[s]) + GOLDEN
            z = (z ^ (z >> _S30)) * M1
            z = (z ^ (z >> _S27)) * M2
            z = z ^ (z >> _S31)
            out[i, s] = np.float64(z >> _S11) * _TO_UNIT


_uniform_pairs_c = numba.njit(cache=True, nogil=True)(_uniform_pairs)


def uniform_pairs(keys: NDArray[np.uint64], mixed_ctr: NDArray[np.uint64],
                  out: FloatArray) -> None:
    """``_uniform_pairs`` compiled; ``out`` must be C-contiguous."""
    _uniform_pairs_c(np.ascontiguousarray(keys, dtype=np.uint64),
                     np.ascontiguousarray(mixed_ctr, dtype=np.uint64), out)


def warm_up() -> None:
    """Compile (or load from the cache) every loop's one signature now, not at a flight's
    first decision (``make venv`` runs it once the package is installed)."""
    b = 2
    f2 = np.zeros((1, b))
    segments_min_d2(f2, f2, *([np.ones((1, 1))] * 5))
    point_distances(f2, f2, f2, f2)
    i8 = np.zeros(b, np.int8)
    planner_update(np.zeros((b, 5)), np.zeros(b), i8.copy(), i8 - 1, np.zeros((5, b)),
                   np.zeros(b), np.zeros((b, 2)), np.zeros((b, 2)), np.zeros((5, 2)), 0.5,
                   0.2, 0.05, -0.05, 0.05, True, 1, 2, -1, 0, i8.copy(), i8.copy(),
                   i8.copy(), np.zeros((b, 2)))
    nearest_distances(np.zeros((1, b, 2)), np.zeros((1, 1, 2)), f2.copy(), f2.copy())
    uniform_pairs(np.zeros(b, np.uint64), np.zeros(2, np.uint64), np.zeros((b, 2)))

