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
    _segments_min_d2_c(px, py, ax, ay, abx, aby, inv_len2, out)
    return out


def point_distances(px: FloatArray, py: FloatArray, ox: FloatArray, oy: FloatArray) -> FloatArray:
    """``_point_distances`` compiled, into a new (M, P, B) array."""
    out = np.empty((ox.shape[0], *px.shape))
    _point_distances_c(px, py, np.ascontiguousarray(ox), np.ascontiguousarray(oy), out)
    return out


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


#: ``_planner_update`` compiled.
planner_update = numba.njit(cache=True, nogil=True)(_planner_update)
