"""Compiled loops (numba) of the core: the reward's distances, the planner's update, the
counter-based uniforms, and the safe variant's path slack, way-out test, choice, routing,
obstacle tracks and spreading along the front.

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
    px: FloatArray, py: FloatArray, off_x: FloatArray, off_y: FloatArray, ax: FloatArray,
    ay: FloatArray, abx: FloatArray, aby: FloatArray, inv_len2: FloatArray, out: FloatArray,
) -> None:
    """out[p, b] = min over segments s of the squared distance from the point (px - off_x,
    py - off_y)[p, b] to s (``off_*`` (B,): the front's perception offset, zeros for none;
    x - 0.0 is x bit for bit, a -0.0 included).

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
                apx = (px[p, b] - off_x[b]) - ax[s, j]
                apy = (py[p, b] - off_y[b]) - ay[s, j]
                t = (apx * abx[s, j] + apy * aby[s, j]) * inv_len2[s, j]
                t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
                dx = apx - t * abx[s, j]
                dy = apy - t * aby[s, j]
                d2 = dx * dx + dy * dy
                best = out[p, b]
                out[p, b] = d2 if (d2 < best or d2 != d2) else best  # a NaN stays, as np.min


#: What ``_point_distances`` writes of each distance d: d itself, c - d (eq 4's exponent,
#: c = d_c) or d / c (eq 5's acot argument, c = r_c), each one rounded operation as numpy's.
DISTANCE, C_MINUS_DISTANCE, DISTANCE_OVER_C = 0, 1, 2


def _distance(x: float, y: float, ox: float, oy: float) -> float:
    dx = x - ox
    dy = y - oy
    return math.sqrt(dx * dx + dy * dy)


_distance_c = numba.njit(cache=True, inline="always")(_distance)


def _point_distances(
    px: FloatArray, py: FloatArray, ox: FloatArray, oy: FloatArray, form: int, c: float,
    out: FloatArray,
) -> None:
    """out[m, p, b] = the ``form`` of d = |(px, py)[p, b] - (ox, oy)[m, b]|, d computed as
    sqrt(dx * dx + dy * dy)."""
    n_m, n_b = ox.shape
    n_p = px.shape[0]
    for m in range(n_m):
        for p in range(n_p):
            # The form chosen outside the long loop, which then vectorises.
            if form == C_MINUS_DISTANCE:
                for b in range(n_b):
                    out[m, p, b] = c - _distance_c(px[p, b], py[p, b], ox[m, b], oy[m, b])
            elif form == DISTANCE_OVER_C:
                for b in range(n_b):
                    out[m, p, b] = _distance_c(px[p, b], py[p, b], ox[m, b], oy[m, b]) / c
            else:
                for b in range(n_b):
                    out[m, p, b] = _distance_c(px[p, b], py[p, b], ox[m, b], oy[m, b])


def _front_term(
    px: FloatArray, py: FloatArray, off_x: FloatArray, off_y: FloatArray, ax: FloatArray,
    ay: FloatArray, abx: FloatArray, aby: FloatArray, inv_len2: FloatArray, margin: float,
    weight: float, out: FloatArray,
) -> None:
    """Eq 3's term times its weight: out = -max(d - R_s, 0) * weight with d the distance to
    the front (``_segments_min_d2``), numpy's steps (sqrt, subtract, maximum with a NaN
    kept, negate, multiply) in one pass. d is never -0.0 (a square root of a sum of
    squares), so np.maximum's choice between signed zeros never arises."""
    _segments_min_d2_c(px, py, off_x, off_y, ax, ay, abx, aby, inv_len2, out)
    n_p, n_b = px.shape
    for p in range(n_p):
        for b in range(n_b):
            d = math.sqrt(out[p, b]) - margin
            d = d if (d >= 0.0 or d != d) else 0.0
            out[p, b] = (-d) * weight


# cache=True: compiled once per installation into __pycache__, then loaded (a companion
# process starts without compiling); nogil for callers that run batches on threads.
_segments_min_d2_c = numba.njit(cache=True, nogil=True)(_segments_min_d2)
_point_distances_c = numba.njit(cache=True, nogil=True)(_point_distances)
_front_term_c = numba.njit(cache=True, nogil=True)(_front_term)


def segments_min_d2(
    px: FloatArray, py: FloatArray, ax: FloatArray, ay: FloatArray, abx: FloatArray,
    aby: FloatArray, inv_len2: FloatArray,
) -> FloatArray:
    """``_segments_min_d2`` compiled, with no offset, into a new (P, B) array."""
    out = np.empty(px.shape)
    zeros = np.zeros(px.shape[1])
    _segments_min_d2_c(_c(px), _c(py), zeros, zeros, _c(ax), _c(ay), _c(abx), _c(aby),
                       _c(inv_len2), out)
    return out


def front_term(
    px: FloatArray, py: FloatArray, offset: FloatArray | None, ax: FloatArray, ay: FloatArray,
    abx: FloatArray, aby: FloatArray, inv_len2: FloatArray, margin: float, weight: float,
) -> FloatArray:
    """``_front_term`` compiled, into a new (P, B) array; ``offset`` (B, 2) or None."""
    out = np.empty(px.shape)
    if offset is None:
        off_x = off_y = np.zeros(px.shape[1])
    else:
        off_x, off_y = _c(offset[:, 0]), _c(offset[:, 1])
    _front_term_c(_c(px), _c(py), off_x, off_y, _c(ax), _c(ay), _c(abx), _c(aby),
                  _c(inv_len2), float(margin), float(weight), out)
    return out


def point_distances(px: FloatArray, py: FloatArray, ox: FloatArray, oy: FloatArray,
                    form: int = DISTANCE, c: float = 1.0) -> FloatArray:
    """``_point_distances`` compiled, into a new (M, P, B) array."""
    out = np.empty((ox.shape[0], *px.shape))
    _point_distances_c(_c(px), _c(py), _c(ox), _c(oy), int(form), float(c), out)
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
    one = np.ones((1, 1))
    front_term(f2, f2, np.zeros((b, 2)), one, one, one, one, one, 1.0, 1.0)
    point_distances(f2, f2, f2, f2)
    i8 = np.zeros(b, np.int8)
    planner_update(np.zeros((b, 5)), np.zeros(b), i8.copy(), i8 - 1, np.zeros((5, b)),
                   np.zeros(b), np.zeros((b, 2)), np.zeros((b, 2)), np.zeros((5, 2)), 0.5,
                   0.2, 0.05, -0.05, 0.05, True, 1, 2, -1, 0, i8.copy(), i8.copy(),
                   i8.copy(), np.zeros((b, 2)))
    nearest_distances(np.zeros((1, b, 2)), np.zeros((1, 1, 2)), f2.copy(), f2.copy())
    uniform_pairs(np.zeros(b, np.uint64), np.zeros(2, np.uint64), np.zeros((b, 2)))
    z1, t1 = np.zeros(b), np.ones((1, b), np.bool_)
    still_slack(z1, z1, f2, f2, f2, f2, t1, 1.0)
    # The moves are read-only where they are used (actions.UNIT_MOVES): numba types a
    # read-only array apart, and a writable one here left the flight's signature to be
    # compiled inside the first safe decision (an 11 s stall of a loaded companion).
    moves_ro = np.zeros((5, 2))
    moves_ro.flags.writeable = False
    escapable(z1, z1, f2, f2, f2, f2, t1, np.zeros(1, np.intp), 1, 1.0, moves_ro)
    close_items(z1, z1, f2, f2, f2, f2, t1, 1.0)
    i32 = np.ones((1, b), np.int32)
    discs(f2, f2, f2, i32, t1, f2, f2, t1, np.ones((b, 1), np.bool_), None, 1.0, 3.0, 0.0,
          0.0, 1.0, math.inf, 1, np.zeros((2, b)), np.zeros((2, b)), np.zeros((2, b), np.bool_))
    f5, t5 = np.zeros((b, 5)), np.ones((b, 5), np.bool_)
    moves = np.zeros(5, np.intp)
    route(i8.copy(), f5, f5, f5, t5, t5, None, z1, i8.copy(), i8.copy(), z1, 1.0, moves,
          moves, moves)
    choose(i8.copy(), f5, f5, t5, t5, None)
    kb = np.zeros((2, b))
    track_update(kb, kb, kb, kb, kb, np.zeros((2, b), np.int32), kb, kb, kb,
                 np.zeros((b, 1, 2)), np.ones((b, 1), np.bool_), z1, z1 + 1.0, np.zeros((b, 2)),
                 math.inf, 1.0, True, 3.0, 3.0, 0.0, 0.5, 1e-3)
    # The spreading's loop through its caller, which lays its arguments out (the front's
    # rings among them); imported here, as companion.core.coverage imports this module.
    from companion.core import coverage
    from companion.core.geometry import ring_segments

    square = ring_segments([np.array([[0.0, 0.0], [0.0, 4.0], [4.0, 4.0], [4.0, 0.0]])])
    coverage.goal(coverage.CoverageParams(), 1.0, np.zeros((b, 2)), np.ones((b, 1, 2)),
                  np.ones((b, 1), np.bool_), np.zeros((b, 1), np.bool_), square, None,
                  np.full((b, 2), np.nan))



# The safety layer's path slack (companion.core.safety). numpy's np.maximum / np.minimum and
# their reductions propagate a NaN; these do too, so a NaN reaches the same results.


def _nmax(a: float, b: float) -> float:
    """np.maximum of two values: a NaN in either is the result."""
    return a if (a >= b or a != a) else b


def _nmin(a: float, b: float) -> float:
    """np.minimum of two values: a NaN in either is the result."""
    return a if (a <= b or a != a) else b


_nmax_c = numba.njit(cache=True, inline="always")(_nmax)
_nmin_c = numba.njit(cache=True, inline="always")(_nmin)


def _still_gaps(dn: float, de: float, radius: float, grow: float, step_m: float
                ) -> tuple[float, float, float, float, float]:
    """Of one item (its offset dn, de from the drone, its radius, -inf when not valid, and
    growth), the five actions' slack: ``safety.still_slack``'s expressions for one element,
    in its order."""
    kappa = grow / step_m
    slow = abs(kappa) < 1.0
    c = kappa / math.sqrt(1.0 - kappa * kappa) if slow else 0.0
    h2_ns = de * de
    h2_ew = dn * dn
    hold = math.sqrt(h2_ns + h2_ew) - _nmax_c(grow, 0.0) - radius
    far = math.inf if kappa >= 1.0 else -math.inf
    star_ns = c * abs(de) if slow else far
    star_ew = c * abs(dn) if slow else far
    east = _along_c(de, star_ew, h2_ew, kappa, step_m, radius)  # h: the north offset
    west = _along_c(-de, star_ew, h2_ew, kappa, step_m, radius)
    north = _along_c(dn, star_ns, h2_ns, kappa, step_m, radius)  # h: the east offset
    south = _along_c(-dn, star_ns, h2_ns, kappa, step_m, radius)
    return hold, east, west, north, south


def _along(t0: float, star: float, h2: float, kappa: float, step_m: float,
           radius: float) -> float:
    """One move's slack: the item's offset t0 along the move and h2 across it (squared)."""
    t = _nmin_c(_nmax_c(star, t0), t0 + step_m)
    return math.sqrt(t * t + h2) - kappa * (t - t0) - radius


_along_c = numba.njit(cache=True, inline="always")(_along)
_still_gaps_c = numba.njit(cache=True, inline="always")(_still_gaps)


def _bound_ok(r: float, grow: float, radius: float, step_m: float) -> bool:
    """Whether an item's five gaps are provably none below ``_lower_bound`` and none a NaN:
    its distance, growth and radius (-inf for an item not valid) far from overflowing, and
    a step of sane size (then every intermediate of ``_still_gaps`` is finite, and an item
    not valid has five gaps of +inf)."""
    return (1e-6 <= step_m <= 1e6 and r < 1e150 and abs(grow) < 1e150
            and (radius == -math.inf or abs(radius) < 1e150))


def _lower_bound(r: float, grow: float, radius: float, step_m: float) -> float:
    """Below every one of the item's five gaps, as computed (``_still_gaps``): the distance
    during any move is at least r - step and the disc grows by at most max(grow, 0), less
    a tolerance 10^3 times the rounding of the closed forms (a few ulps of the magnitudes,
    more when the growth is large against the step). -inf where ``_bound_ok`` is not."""
    if not _bound_ok_c(r, grow, radius, step_m):
        return -math.inf
    if radius == -math.inf:
        return math.inf
    kappa = abs(grow) / step_m
    tol = 1e-12 * (r + step_m + abs(grow) + abs(radius)) * (1.0 + kappa)
    return r - _nmax_c(grow, 0.0) - radius - step_m - tol


_bound_ok_c = numba.njit(cache=True, inline="always")(_bound_ok)
_lower_bound_c = numba.njit(cache=True, inline="always")(_lower_bound)


def _still_slack(px: FloatArray, py: FloatArray, north_m: FloatArray, east_m: FloatArray,
                 radius_m: FloatArray, grow_m: FloatArray, valid: NDArray[np.bool_],
                 step_m: float, out: FloatArray) -> None:
    """out (5, B): ``safety.still_slack`` of the drones at (px, py) (B,) against the items
    (J, B): per action the smallest slack over the items (inf with none).

    An item whose gaps all provably exceed the largest of the five minima so far
    (``_lower_bound``: never a NaN then) cannot change any of them (a strictly larger value
    leaves np.minimum's result as it was, bit for bit) and is not evaluated."""
    n_j, n_b = north_m.shape
    for b in range(n_b):
        g0 = g1 = g2 = g3 = g4 = math.inf
        top = math.inf  # the largest of the five minima
        x, y = px[b], py[b]
        for j in range(n_j):
            radius = radius_m[j, b] if valid[j, b] else -math.inf
            dn, de = x - north_m[j, b], y - east_m[j, b]
            grow = grow_m[j, b]
            if _lower_bound_c(math.sqrt(de * de + dn * dn), grow, radius, step_m) > top:
                continue
            s0, s1, s2, s3, s4 = _still_gaps_c(dn, de, radius, grow, step_m)
            g0, g1, g2 = _nmin_c(g0, s0), _nmin_c(g1, s1), _nmin_c(g2, s2)
            g3, g4 = _nmin_c(g3, s3), _nmin_c(g4, s4)
            top = _nmax_c(_nmax_c(_nmax_c(g0, g1), _nmax_c(g2, g3)), g4)
        out[0, b], out[1, b], out[2, b], out[3, b], out[4, b] = g0, g1, g2, g3, g4


def _escapable(px: FloatArray, py: FloatArray, north_m: FloatArray, east_m: FloatArray,
               radius_m: FloatArray, grow_m: FloatArray, sel: NDArray[np.bool_],
               cols: NDArray[np.intp], n_rows: int, step_m: float, moves: FloatArray,
               out: NDArray[np.bool_]) -> None:
    """out (C, 5): ``safety.escapable`` of the drones ``cols`` against, per drone, the items
    ``sel`` marks (J, B) followed by the first unmarked ones, ``n_rows`` in all (unmarked
    items enter as not valid: the padding of a gather to the batch's largest count). moves
    (5, 2): the unit moves.

    Per action, the largest over the next moves of the smallest slack over the items is
    compared with 0 (a NaN anywhere: False). Only the signs of the minima matter: an item
    whose gaps are provably all >= 0 (``_lower_bound``, never a NaN then) changes none and
    is not evaluated, and once all five minima are < 0 the answer is False whatever
    follows (a minimum only falls, or becomes a NaN: False too)."""
    n_j = north_m.shape[0]
    rows = np.empty(n_j, np.intp)
    for i in range(cols.shape[0]):
        b = cols[i]
        n_take = 0
        for marked in (True, False):
            for j in range(n_j):
                if n_take < n_rows and sel[j, b] == marked:
                    rows[n_take] = j
                    n_take += 1
        for a in range(5):
            x = px[b] + step_m * moves[a, 0]
            y = py[b] + step_m * moves[a, 1]
            m0 = m1 = m2 = m3 = m4 = math.inf
            lost = False
            for q in range(n_take):
                j = rows[q]
                grown = radius_m[j, b] + grow_m[j, b] if sel[j, b] else -math.inf
                g = grow_m[j, b]
                dn, de = x - north_m[j, b], y - east_m[j, b]
                if _lower_bound_c(math.sqrt(de * de + dn * dn), g, grown, step_m) >= 0.0:
                    continue
                s0, s1, s2, s3, s4 = _still_gaps_c(dn, de, grown, g, step_m)
                m0, m1, m2 = _nmin_c(m0, s0), _nmin_c(m1, s1), _nmin_c(m2, s2)
                m3, m4 = _nmin_c(m3, s3), _nmin_c(m4, s4)
                if m0 < 0.0 and m1 < 0.0 and m2 < 0.0 and m3 < 0.0 and m4 < 0.0:
                    lost = True
                    break
            if lost:
                out[i, a] = False
            else:
                best = _nmax_c(_nmax_c(_nmax_c(_nmax_c(m0, m1), m2), m3), m4)
                out[i, a] = best >= 0.0


def _close_items(px: FloatArray, py: FloatArray, north_m: FloatArray, east_m: FloatArray,
                 radius_m: FloatArray, grow_m: FloatArray, valid: NDArray[np.bool_],
                 step_m: float, close_out: NDArray[np.bool_], near_out: NDArray[np.bool_],
                 count_out: NDArray[np.int64]) -> None:
    """``safe_step``'s which things are close enough to pinch, per drone (B,) against the
    items (J, B): close (J, B) = valid and hypot(offset) - radius < 2 (grow + step); near
    (B,) = some close item moves (grow > 0) and at least two are close; count (B,) the close
    items. math.hypot is the C library's hypot, the function np.hypot calls (measured equal
    bit for bit, NaN and inf included); it is slow, so it is only called where the
    comparison is within 10^-12 of the magnitudes of a tie with sqrt(dn^2 + de^2) in its
    place (which is within a few ulps of it wherever that is finite): elsewhere both give
    the same answer."""
    n_j, n_b = north_m.shape
    for b in range(n_b):
        n_close = 0
        any_moving = False
        for j in range(n_j):
            if not valid[j, b]:
                close_out[j, b] = False
                continue
            dn, de = px[b] - north_m[j, b], py[b] - east_m[j, b]
            radius = radius_m[j, b]
            thr = 2.0 * (grow_m[j, b] + step_m)
            s = math.sqrt(dn * dn + de * de)
            diff = (s - radius) - thr
            tol = 1e-12 * (s + abs(radius) + abs(thr)) + 1e-150
            sure = (s < 1e300) & (abs(radius) < 1e300) & (abs(thr) < 1e300) & (abs(diff) > tol)
            # (Branch-free but for the rare tie: which items are close is not predictable.)
            c = diff < 0.0 if sure else math.hypot(dn, de) - radius < thr
            close_out[j, b] = c
            n_close += c
            any_moving |= c & (grow_m[j, b] > 0.0)
        count_out[b] = n_close
        near_out[b] = any_moving and n_close >= 2


_close_items_c = numba.njit(cache=True, nogil=True)(_close_items)


def close_items(px: FloatArray, py: FloatArray, north_m: FloatArray, east_m: FloatArray,
                radius_m: FloatArray, grow_m: FloatArray, valid: NDArray[np.bool_],
                step_m: float) -> tuple[NDArray[np.bool_], NDArray[np.bool_], NDArray[np.int64]]:
    """``_close_items`` compiled: (close (J, B), near (B,), count (B,))."""
    close = np.empty(north_m.shape, np.bool_)
    near = np.empty(px.shape[0], np.bool_)
    count = np.empty(px.shape[0], np.int64)
    _close_items_c(_c(px), _c(py), _c(north_m), _c(east_m), _c(radius_m), _c(grow_m),
                   _cb(valid), float(step_m), close, near, count)
    return close, near, count


def _discs(doubt: FloatArray, bias: FloatArray, unseen: FloatArray, count: NDArray[np.int32],
           suspect: NDArray[np.bool_], team_var: FloatArray, team_unseen: FloatArray,
           team_known: NDArray[np.bool_], right_of_way: NDArray[np.bool_], lag: FloatArray,
           use_lag: bool, base: float, k: float, obstacle_speed: float, reach_obs: float,
           drone_reach: float, view_range: float, team_row: int, radius_out: FloatArray,
           grow_out: FloatArray, valid_out: NDArray[np.bool_]) -> None:
    """``safe._items``'s discs of the tracks (rows 0..K-1) and of the team (rows team_row..),
    its expressions element for element: a track's radius (base + k sqrt(doubt) + bias)
    + speed x unseen, growth reach_obs, kept where active and (seen now, or not vouched for
    by the view: view < radius seen + lag + reach_obs + drone_reach, or suspect); a drone's
    radius base + k sqrt(variance), growth drone_reach where it goes first (right_of_way
    (B, T)) else 0, kept where seen now and known."""
    n_k, n_b = doubt.shape
    n_t = team_var.shape[0]
    for j in range(n_k):
        for b in range(n_b):
            seen = base + k * math.sqrt(doubt[j, b]) + bias[j, b]
            radius_out[j, b] = seen + obstacle_speed * unseen[j, b]
            grow_out[j, b] = reach_obs
            lag_b = lag[b] if use_lag else 0.0
            vouched = view_range >= seen + lag_b + reach_obs + drone_reach
            valid_out[j, b] = count[j, b] > 0 and (
                unseen[j, b] == 0.0 or not vouched or suspect[j, b])
    for t in range(n_t):
        row = team_row + t
        for b in range(n_b):
            radius_out[row, b] = base + k * math.sqrt(team_var[t, b])
            grow_out[row, b] = drone_reach if right_of_way[b, t] else 0.0
            valid_out[row, b] = team_unseen[t, b] == 0.0 and team_known[t, b]


_discs_c = numba.njit(cache=True, nogil=True)(_discs)


def discs(doubt: FloatArray, bias: FloatArray, unseen: FloatArray, count: NDArray[np.int32],
          suspect: NDArray[np.bool_], team_var: FloatArray, team_unseen: FloatArray,
          team_known: NDArray[np.bool_], right_of_way: NDArray[np.bool_],
          lag: FloatArray | None, base: float, k: float, obstacle_speed: float,
          reach_obs: float, drone_reach: float, view_range: float, team_row: int,
          radius_out: FloatArray, grow_out: FloatArray, valid_out: NDArray[np.bool_]) -> None:
    """``_discs`` compiled, into the (J, B) outputs' track and team rows (C-contiguous)."""
    use_lag = lag is not None
    _discs_c(_c(doubt), _c(bias), _c(unseen), np.ascontiguousarray(count, dtype=np.int32),
             _cb(suspect), _c(team_var), _c(team_unseen), _cb(team_known),
             np.array(right_of_way, dtype=np.bool_),  # a writable copy: a broadcast view is
             # read-only, which numba would compile apart
             _c(np.zeros(doubt.shape[1]) if lag is None else lag), use_lag, float(base),
             float(k), float(obstacle_speed), float(reach_obs), float(drone_reach),
             float(view_range), int(team_row), radius_out, grow_out, valid_out)


_still_slack_c = numba.njit(cache=True, nogil=True)(_still_slack)
_escapable_c = numba.njit(cache=True, nogil=True)(_escapable)


def still_slack(px: FloatArray, py: FloatArray, north_m: FloatArray, east_m: FloatArray,
                radius_m: FloatArray, grow_m: FloatArray, valid: NDArray[np.bool_],
                step_m: float) -> FloatArray:
    """``_still_slack`` compiled, into a new (5, B) array."""
    out = np.empty((5, px.shape[0]))
    _still_slack_c(_c(px), _c(py), _c(north_m), _c(east_m), _c(radius_m), _c(grow_m),
                   _cb(valid), float(step_m), out)
    return out


def escapable(px: FloatArray, py: FloatArray, north_m: FloatArray, east_m: FloatArray,
              radius_m: FloatArray, grow_m: FloatArray, sel: NDArray[np.bool_],
              cols: NDArray[np.intp], n_rows: int, step_m: float, moves: FloatArray
              ) -> NDArray[np.bool_]:
    """``_escapable`` compiled, into a new (C, 5) array."""
    out = np.empty((cols.shape[0], 5), np.bool_)
    _escapable_c(_c(px), _c(py), _c(north_m), _c(east_m), _c(radius_m), _c(grow_m), _cb(sel),
                 np.ascontiguousarray(cols, dtype=np.intp), int(n_rows), float(step_m),
                 _c(moves), out)
    return out


def _cb(a: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``_c`` for boolean arrays."""
    return np.ascontiguousarray(a, dtype=np.bool_)


def _admissible(allowed: NDArray[np.bool_], slack: FloatArray, preferred: NDArray[np.bool_],
                row: int, proposal: int) -> tuple[bool, bool, bool, bool]:
    """Of one agent's five moves: is any inside the fence, any admissible (inside and slack
    >= 0), any admissible and preferred ("comfortable"); and is the proposal admissible."""
    any_fence = any_adm = any_com = False
    for a in range(5):
        any_fence |= allowed[row, a]
        adm = allowed[row, a] and slack[row, a] >= 0.0
        any_adm |= adm
        any_com |= adm and preferred[row, a]
    return any_fence, any_adm, any_com, allowed[row, proposal] and slack[row, proposal] >= 0.0


_admissible_c = numba.njit(cache=True, inline="always")(_admissible)


def _choose(proposal: int, score: FloatArray, slack: FloatArray, allowed: NDArray[np.bool_],
            preferred: NDArray[np.bool_], fallback_ok: NDArray[np.bool_], use_fallback: bool,
            row: int) -> int:
    """``companion.core.safety.choose`` of one agent (row ``row`` of the (B, 5) arrays): the
    action to fly."""
    any_fence, any_adm, any_com, prop_adm = _admissible_c(allowed, slack, preferred, row,
                                                          proposal)
    if prop_adm and preferred[row, proposal]:
        return proposal
    if any_com or any_adm:  # the best scored comfortable move, else the proposal, else ...
        if not any_com and prop_adm:
            return proposal
        values = np.empty(5)  # np.argmax over where(mask, score, -inf)
        for a in range(5):
            adm = allowed[row, a] and slack[row, a] >= 0.0
            values[a] = (score[row, a] if (adm and (preferred[row, a] or not any_com))
                         else -math.inf)
        return _first_argmax_c(values)
    # Nothing admissible: the widest open move (among those clear of what does not move out
    # of the way, when there are any).
    any_ok = False
    if use_fallback:
        for a in range(5):
            any_ok |= (allowed[row, a] or not any_fence) and fallback_ok[row, a]
    values = np.empty(5)
    for a in range(5):
        open_a = allowed[row, a] or not any_fence
        if any_ok:
            open_a = open_a and fallback_ok[row, a]
        values[a] = slack[row, a] if open_a else -math.inf
    return _first_argmax_c(values)


_choose_c = numba.njit(cache=True, inline="always")(_choose)

def _route(proposal: NDArray[np.int8], score: FloatArray, reward_score: FloatArray,
           slack: FloatArray, allowed: NDArray[np.bool_], preferred: NDArray[np.bool_],
           fallback_ok: NDArray[np.bool_], use_fallback: bool, to_goal: FloatArray,
           heading_in: NDArray[np.int8], sense_in: NDArray[np.int8], hit_in: FloatArray,
           drone_reach_m: float, right_of: NDArray[np.intp], left_of: NDArray[np.intp],
           back_of: NDArray[np.intp], action_out: NDArray[np.int8], how_out: NDArray[np.int8],
           heading_out: NDArray[np.int8], sense_out: NDArray[np.int8],
           hit_out: FloatArray) -> None:
    """``companion.core.safe._route`` per agent: the move to fly, how it was chosen (0 kept,
    1 replaced, 2 fallback: ``companion.core.safety``'s codes) and the new Follow.
    right_of, left_of, back_of (5,): of each action the move to its right, left, back."""
    order = np.empty((1, 5))
    for b in range(proposal.shape[0]):
        prop = int(proposal[b])
        _, any_adm, any_com, prop_adm = _admissible_c(allowed, slack, preferred, b, prop)
        prop_ok = (prop_adm and preferred[b, prop]) or (prop_adm and not any_com)
        following = heading_in[b] != 0
        open_all = True
        for a in range(1, 5):
            open_all &= allowed[b, a] and slack[b, a] >= drone_reach_m
        leave = following and prop_ok and (to_goal[b] < hit_in[b] or open_all)
        start = (not following) and prop != 0 and not prop_ok
        going = (following and not leave) or start
        if not going:
            act = _choose_c(prop, score, slack, allowed, preferred, fallback_ok, use_fallback, b)
            heading_out[b] = 0
            sense_out[b] = 0
            hit_out[b] = math.inf
        else:
            r_move, l_move = right_of[prop], left_of[prop]
            r_ok = allowed[b, r_move] and slack[b, r_move] >= 0.0
            l_ok = allowed[b, l_move] and slack[b, l_move] >= 0.0
            to_right = r_ok if r_ok != l_ok else reward_score[b, r_move] >= reward_score[b, l_move]
            sense = (1 if to_right else -1) if start else np.int64(sense_in[b])
            right = sense > 0
            heading = (r_move if right else l_move) if start else np.intp(heading_in[b])
            toward = left_of[heading] if right else right_of[heading]
            away = right_of[heading] if right else left_of[heading]
            for a in range(5):
                order[0, a] = 0.0
            order[0, 0] = 0.5
            order[0, back_of[heading]] = 1.0
            order[0, away] = 2.0
            order[0, heading] = 3.0
            order[0, toward] = 4.0
            act = _choose_c(toward, order, slack[b:b + 1], allowed[b:b + 1],
                            preferred[b:b + 1], fallback_ok[b:b + 1], use_fallback, 0)
            heading_out[b] = act if act != 0 else heading
            sense_out[b] = sense
            hit_out[b] = to_goal[b] if start else hit_in[b]
        action_out[b] = act
        how_out[b] = 2 if not any_adm else (0 if act == prop else 1)


_route_c = numba.njit(cache=True, nogil=True)(_route)


def route(proposal: NDArray[np.int8], score: FloatArray, reward_score: FloatArray,
          slack: FloatArray, allowed: NDArray[np.bool_], preferred: NDArray[np.bool_],
          fallback_ok: NDArray[np.bool_] | None, to_goal: FloatArray,
          heading: NDArray[np.int8], sense: NDArray[np.int8], hit_m: FloatArray,
          drone_reach_m: float, right_of: NDArray[np.intp], left_of: NDArray[np.intp],
          back_of: NDArray[np.intp]) -> tuple[NDArray[np.int8], NDArray[np.int8],
                                         NDArray[np.int8], NDArray[np.int8], FloatArray]:
    """``_route`` compiled: (action, how, heading, sense, hit_m), each (B,)."""
    b = proposal.shape[0]
    outs = (np.empty(b, np.int8), np.empty(b, np.int8), np.empty(b, np.int8),
            np.empty(b, np.int8), np.empty(b))
    use_fallback = fallback_ok is not None
    fb = _cb(allowed if fallback_ok is None else fallback_ok)
    _route_c(np.ascontiguousarray(proposal, dtype=np.int8), _c(score), _c(reward_score),
             _c(slack), _cb(allowed), _cb(preferred), fb, use_fallback, _c(to_goal),
             np.ascontiguousarray(heading, dtype=np.int8),
             np.ascontiguousarray(sense, dtype=np.int8), _c(hit_m), float(drone_reach_m),
             right_of, left_of, back_of, *outs)
    return outs


def _choose_all(proposal: NDArray[np.int8], score: FloatArray, slack: FloatArray,
                allowed: NDArray[np.bool_], preferred: NDArray[np.bool_],
                fallback_ok: NDArray[np.bool_], use_fallback: bool,
                action_out: NDArray[np.int8], how_out: NDArray[np.int8]) -> None:
    """``_choose`` of every agent, and how (0 kept: the proposal, comfortable or admissible
    with nothing comfortable; 1 replaced: something admissible; 2 fallback)."""
    for b in range(proposal.shape[0]):
        prop = int(proposal[b])
        action_out[b] = _choose_c(prop, score, slack, allowed, preferred, fallback_ok,
                                  use_fallback, b)
        _, any_adm, any_com, prop_adm = _admissible_c(allowed, slack, preferred, b, prop)
        if (prop_adm and preferred[b, prop]) or (not any_com and prop_adm):
            how_out[b] = 0
        else:
            how_out[b] = 1 if any_adm else 2


_choose_all_c = numba.njit(cache=True, nogil=True)(_choose_all)


def choose(proposal: NDArray[np.int8], score: FloatArray, slack: FloatArray,
           allowed: NDArray[np.bool_], preferred: NDArray[np.bool_],
           fallback_ok: NDArray[np.bool_] | None
           ) -> tuple[NDArray[np.int8], NDArray[np.int8]]:
    """``_choose_all`` compiled: (action, how), each (B,)."""
    b = proposal.shape[0]
    action, how = np.empty(b, np.int8), np.empty(b, np.int8)
    fb = _cb(allowed if fallback_ok is None else fallback_ok)
    _choose_all_c(np.ascontiguousarray(proposal, dtype=np.int8), _c(score), _c(slack),
                  _cb(allowed), _cb(preferred), fb, fallback_ok is not None, action, how)
    return action, how


# The obstacle tracks' update (companion.core.tracking.update), one column at a time.

#: What ``track_update`` returns: north, east, vel_n, vel_e, variance (K, B), count (K, B),
#: unseen, doubt, bias (K, B), jumps (B,), suspect (K, B), unstored (M, B).
TrackArrays = tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray,
                    NDArray[np.int32], FloatArray, FloatArray, FloatArray, NDArray[np.int32],
                    NDArray[np.bool_], NDArray[np.bool_]]


def _nearest_available(d2: FloatArray, avail: NDArray[np.bool_], i: int, n: int,
                       down_column: bool) -> int:
    """The index j of the smallest available d2 in column i (``down_column``: d2[j, i]) or in
    row i (d2[i, j]), j < n; the first of equals, 0 when none is available (np.argmin of the
    row with the unavailable ones at inf)."""
    best, ix = math.inf, 0
    for j in range(n):
        r = j if down_column else i
        c = i if down_column else j
        v = d2[r, c] if avail[r, c] else math.inf
        if v < best:
            best, ix = v, j
    return ix


_nearest_available_c = numba.njit(cache=True, inline="always")(_nearest_available)


def _track_update(
    north: FloatArray, east: FloatArray, vel_n: FloatArray, vel_e: FloatArray,
    variance: FloatArray, count: NDArray[np.int32], unseen: FloatArray, doubt: FloatArray,
    bias: FloatArray, points: FloatArray, mask: NDArray[np.bool_], sigma_m: FloatArray,
    dt_s: FloatArray, position: FloatArray, view_range_m: float, max_speed_m_s: float,
    independent_noise: bool, gate_sigmas: float, forget_after_s: float, min_window_s: float,
    velocity_gain: float, gate_slack_m: float,
    north_o: FloatArray, east_o: FloatArray, vel_n_o: FloatArray, vel_e_o: FloatArray,
    variance_o: FloatArray, count_o: NDArray[np.int32], unseen_o: FloatArray,
    doubt_o: FloatArray, bias_o: FloatArray, jumps_o: NDArray[np.int32],
    suspect_o: NDArray[np.bool_], unstored_o: NDArray[np.bool_],
) -> None:
    """``companion.core.tracking.update`` per agent (column b): the tracks (K, B) in, the new
    tracks (K, B), jumps (B,), suspect (K, B) and unstored (M, B) out; points (B, M, 2),
    mask (B, M). Its steps and arithmetic, element for element: the gate, the gated pairs,
    the rounds of mutual nearest neighbours (argmin: the first minimum; only finite and inf
    distances compete, a NaN never passes the gate), the filter, the velocity, the jumps,
    the forgetting, the new tracks (the j-th new point to the j-th free slot, then the
    longest-unseen eviction, sorted as numpy's stable argsort of -unseen, NaN last) and the
    zeroing of free slots. A new track's place is numpy's sum over the points of
    one-hot x point: 0.0 plus each product in point order."""
    n_k, n_b = north.shape
    n_m = points.shape[1]
    d2 = np.empty((n_k, n_m))
    valid = np.zeros((n_k, n_m), np.bool_)
    avail = np.zeros((n_k, n_m), np.bool_)
    place = np.zeros((n_k, n_m), np.bool_)
    gate = np.empty(n_k)
    row_n = np.zeros(n_k, np.int64)
    col_n = np.zeros(n_m, np.int64)
    best_k = np.zeros(n_m, np.int64)
    best_m = np.zeros(n_k, np.int64)
    matched = np.zeros(n_k, np.bool_)
    took = np.zeros(n_k, np.int64)
    taken = np.zeros(n_m, np.bool_)
    spawned = np.zeros(n_k, np.bool_)
    fresh = np.zeros(n_m, np.bool_)
    unstored = np.zeros(n_m, np.bool_)
    order = np.zeros(n_k, np.int64)
    rounds = min(n_k, n_m)
    for b in range(n_b):
        var_obs = sigma_m[b] * sigma_m[b]
        dt = dt_s[b]
        # 1. The gates and the gated pairs.
        for k in range(n_k):  # (only an active track's gate is ever used)
            if count[k, b] <= 0:
                continue
            window = _nmax_c(dt + unseen[k, b], min_window_s)
            motion = max_speed_m_s * window + gate_slack_m
            if independent_noise:
                gate[k] = gate_sigmas * math.sqrt(variance[k, b] + var_obs) + motion
            else:
                gate[k] = motion
        n_valid = 0
        for m in range(n_m):
            col_n[m] = 0
            taken[m] = False
        for k in range(n_k):
            n_row = 0
            if count[k, b] <= 0:  # no pair: nothing of the row is read again
                for m in range(n_m):
                    valid[k, m] = False
                row_n[k] = 0
                continue
            g2 = gate[k] * gate[k]
            tn, te = north[k, b], east[k, b]
            last_m = 0
            for m in range(n_m):  # branch-free: which point passes is not predictable
                dn = points[b, m, 0] - tn
                de = points[b, m, 1] - te
                d = dn * dn + de * de
                d2[k, m] = d
                v = (d <= g2) & mask[b, m]
                valid[k, m] = v
                n_row += v
                col_n[m] += v
                last_m = m if v else last_m
            best_m[k] = last_m  # the row's last valid point
            row_n[k] = n_row
            n_valid += n_row
        # The association (its numpy reference: test_tracking._associate_reference): a pair
        # alone in its row and its column at once; then rounds of mutual nearest neighbours
        # among the other pairs (none of them shares a row or a column with an alone pair).
        n_alone = 0
        for k in range(n_k):
            matched[k] = False
            took[k] = 0
            if row_n[k] == 1 and col_n[best_m[k]] == 1:
                m = best_m[k]
                matched[k] = True
                took[k] = m
                taken[m] = True
                n_alone += 1
        if n_valid > n_alone:
            for k in range(n_k):
                for m in range(n_m):
                    avail[k, m] = valid[k, m] and not matched[k] and not taken[m]
            left = True
            for _ in range(rounds):
                if not left:
                    break
                for m in range(n_m):
                    best_k[m] = _nearest_available_c(d2, avail, m, n_k, True)
                for k in range(n_k):
                    best_m[k] = _nearest_available_c(d2, avail, k, n_m, False)
                for k in range(n_k):
                    m = best_m[k]
                    if avail[k, m] and best_k[m] == k:
                        matched[k] = True
                        took[k] = m
                        taken[m] = True
                left = False
                for k in range(n_k):
                    for m in range(n_m):
                        a = avail[k, m] and not matched[k] and not taken[m]
                        avail[k, m] = a
                        left |= a
        # 2.-3. The filter and the velocity of the matched tracks; the unmatched ones' grown
        # uncertainty and time unseen.
        n_vanished = 0
        for k in range(n_k):
            act = count[k, b] > 0
            n_old, e_old = north[k, b], east[k, b]
            if matched[k]:
                z_n = points[b, took[k], 0]
                z_e = points[b, took[k], 1]
                if independent_noise:
                    step = max_speed_m_s * dt
                    q = step * step
                    p_pred = variance[k, b] + q
                    c_pred = doubt[k, b] + q
                    denom = p_pred + var_obs
                    gain = p_pred / denom if denom > 0.0 else 1.0
                    new_n = n_old + gain * (z_n - n_old)
                    new_e = e_old + gain * (z_e - e_old)
                    new_var = (1.0 - gain) * p_pred
                    kept = 1.0 - gain
                    new_doubt = kept * kept * c_pred + gain * gain * var_obs
                    clear = row_n[k] == 1 and col_n[took[k]] == 1
                    if clear:
                        off = 0.0
                    else:
                        neighbour = math.inf
                        for j in range(n_k):
                            if j != k and count[j, b] > 0:
                                sn = n_old - north[j, b]
                                se = e_old - east[j, b]
                                neighbour = _nmin_c(neighbour, math.sqrt(sn * sn + se * se))
                        off = _nmin_c(neighbour, gate[k])
                    new_bias = kept * bias[k, b] + gain * off
                else:
                    new_n, new_e = z_n, z_e
                    new_var = var_obs
                    new_doubt = var_obs
                    new_bias = 0.0
                if max_speed_m_s > 0.0:
                    inv_dt = 1.0 / _nmax_c(dt, 1e-9)
                    raw_vn = (new_n - n_old) * inv_dt
                    raw_ve = (new_e - e_old) * inv_dt
                    if count[k, b] == 1:
                        vn, ve = raw_vn, raw_ve
                    else:
                        vn = vel_n[k, b] + velocity_gain * (raw_vn - vel_n[k, b])
                        ve = vel_e[k, b] + velocity_gain * (raw_ve - vel_e[k, b])
                else:
                    vn = ve = 0.0
                north_o[k, b], east_o[k, b] = new_n, new_e
                vel_n_o[k, b], vel_e_o[k, b] = vn, ve
                unseen_o[k, b] = 0.0
                variance_o[k, b], doubt_o[k, b], bias_o[k, b] = new_var, new_doubt, new_bias
                count_o[k, b] = count[k, b] + 1
            else:
                north_o[k, b], east_o[k, b] = n_old, e_old
                vel_n_o[k, b], vel_e_o[k, b] = vel_n[k, b], vel_e[k, b]
                unseen_o[k, b] = unseen[k, b] + dt if act else 0.0
                var_k, doubt_k = variance[k, b], doubt[k, b]
                if independent_noise and max_speed_m_s > 0.0 and act:
                    grow = max_speed_m_s * dt
                    var_k = var_k + grow * grow
                    doubt_k = doubt_k + grow * grow
                variance_o[k, b], doubt_o[k, b], bias_o[k, b] = var_k, doubt_k, bias[k, b]
                count_o[k, b] = count[k, b]
            # Jumps: a track that should have been in view went unseen.
            vanished = False
            if act and not matched[k]:
                fn = n_old - position[b, 0]
                fe = e_old - position[b, 1]
                vanished = math.sqrt(fn * fn + fe * fe) + gate[k] < view_range_m
            suspect_o[k, b] = vanished
            n_vanished += vanished
        n_fresh = 0
        for m in range(n_m):
            f = mask[b, m] and not taken[m]
            fresh[m] = f
            n_fresh += f
        jumps = min(n_fresh, n_vanished)
        jumps_o[b] = jumps
        for k in range(n_k):
            suspect_o[k, b] = suspect_o[k, b] and jumps > 0
            # Forget what has been unseen too long.
            if unseen_o[k, b] > forget_after_s:
                count_o[k, b] = 0
        # 4. New tracks for the points nobody took.
        for m in range(n_m):
            unstored[m] = False
        if n_fresh > 0:
            for k in range(n_k):
                spawned[k] = False
                for m in range(n_m):
                    place[k, m] = False
            k = 0
            for m in range(n_m):
                if not fresh[m]:
                    continue
                while k < n_k and count_o[k, b] != 0:
                    k += 1
                if k < n_k:
                    place[k, m] = True
                    spawned[k] = True
                    k += 1
                else:
                    unstored[m] = True
            n_spare = 0
            for k in range(n_k):
                if not matched[k] and not spawned[k]:
                    # Insertion by -unseen, stable, NaN last (numpy's argsort).
                    key = -unseen_o[k, b]
                    i = n_spare
                    while i > 0:
                        prev = -unseen_o[order[i - 1], b]
                        if (key < prev) or (prev != prev and key == key):
                            order[i] = order[i - 1]
                            i -= 1
                        else:
                            break
                    order[i] = k
                    n_spare += 1
            i = 0
            for m in range(n_m):
                if unstored[m] and i < n_spare:
                    k = order[i]
                    place[k, m] = True
                    spawned[k] = True
                    unstored[m] = False
                    i += 1
            for k in range(n_k):
                if spawned[k]:
                    acc_n = 0.0
                    acc_e = 0.0
                    for m in range(n_m):
                        one = 1.0 if place[k, m] else 0.0
                        acc_n += one * points[b, m, 0]
                        acc_e += one * points[b, m, 1]
                    north_o[k, b], east_o[k, b] = acc_n, acc_e
                    vel_n_o[k, b] = vel_e_o[k, b] = 0.0
                    variance_o[k, b] = var_obs
                    doubt_o[k, b] = var_obs
                    bias_o[k, b] = 0.0
                    count_o[k, b] = 1
                    unseen_o[k, b] = 0.0
        for m in range(n_m):
            unstored_o[m, b] = unstored[m]
        # Free slots carry zeros.
        for k in range(n_k):
            if count_o[k, b] <= 0:
                north_o[k, b] = east_o[k, b] = 0.0
                vel_n_o[k, b] = vel_e_o[k, b] = 0.0
                variance_o[k, b] = unseen_o[k, b] = doubt_o[k, b] = bias_o[k, b] = 0.0
                suspect_o[k, b] = False


_track_update_c = numba.njit(cache=True, nogil=True)(_track_update)


def track_update(
    north: FloatArray, east: FloatArray, vel_n: FloatArray, vel_e: FloatArray,
    variance: FloatArray, count: NDArray[np.int32], unseen: FloatArray, doubt: FloatArray,
    bias: FloatArray, points: FloatArray, mask: NDArray[np.bool_], sigma_m: FloatArray,
    dt_s: FloatArray, position: FloatArray, view_range_m: float, max_speed_m_s: float,
    independent_noise: bool, gate_sigmas: float, forget_after_s: float, min_window_s: float,
    velocity_gain: float, gate_slack_m: float,
) -> TrackArrays:
    """``_track_update`` compiled: the nine new track arrays (K, B) in ``Tracks``' field
    order (count int32), then jumps (B,) int32, suspect (K, B) and unstored (M, B)."""
    shape = north.shape
    count_o = np.empty(shape, np.int32)
    jumps_o = np.empty(shape[1], np.int32)
    suspect_o = np.empty(shape, np.bool_)
    unstored_o = np.empty((points.shape[1], shape[1]), np.bool_)
    n_o, e_o, vn_o, ve_o, var_o, un_o, dq_o, bi_o = (np.empty(shape) for _ in range(8))
    _track_update_c(_c(north), _c(east), _c(vel_n), _c(vel_e), _c(variance),
                    np.ascontiguousarray(count, dtype=np.int32), _c(unseen), _c(doubt),
                    _c(bias), _c(points), _cb(mask), _c(sigma_m), _c(dt_s), _c(position),
                    float(view_range_m), float(max_speed_m_s), bool(independent_noise),
                    float(gate_sigmas), float(forget_after_s), float(min_window_s),
                    float(velocity_gain), float(gate_slack_m), n_o, e_o, vn_o, ve_o, var_o,
                    count_o, un_o, dq_o, bi_o, jumps_o, suspect_o, unstored_o)
    return (n_o, e_o, vn_o, ve_o, var_o, count_o, un_o, dq_o, bi_o, jumps_o, suspect_o,
            unstored_o)


# The spreading along the front (companion.core.coverage.goal), one agent at a time.


def _npclip(x: float, lo: float, hi: float) -> float:
    """np.clip of one value: lo below lo, hi above hi, else x itself (a NaN, or a -0.0
    clipped at 0, stays: measured on numpy 2.4)."""
    return lo if x < lo else (hi if x > hi else x)


def _npmod(a: float, b: float) -> float:
    """np.mod of two values (numpy's npy_divmod): fmod, moved to b's sign, a zero with b's
    sign."""
    mod: float = np.fmod(a, b)
    if b == 0.0:
        return mod
    if mod != 0.0:
        if (b < 0.0) != (mod < 0.0):
            mod += b
    else:
        mod = math.copysign(0.0, b)
    return mod


_npclip_c = numba.njit(cache=True, inline="always")(_npclip)
_npmod_c = numba.njit(cache=True, inline="always")(_npmod)


def _ring_project(px: float, py: float, start: FloatArray, delta: FloatArray,
                  length: FloatArray, arc0: FloatArray, ring: NDArray[np.intp],
                  only_ring: int) -> tuple[int, float]:
    """The projection of one point (its numpy reference: test_coverage._project): the
    nearest segment (of ring ``only_ring``; -1: any) and the arc coordinate there. argmin:
    the first minimum, or the first NaN."""
    best, seg, best_t, nan = math.inf, 0, 0.0, False
    for s in range(start.shape[0]):
        dx, dy = delta[s, 0], delta[s, 1]
        len2 = length[s] * length[s]
        inv = 1.0 / len2 if len2 > 0.0 else 0.0
        rx = px - start[s, 0]
        ry = py - start[s, 1]
        t = _npclip_c((rx * dx + ry * dy) * inv, 0.0, 1.0)
        ex = rx - t * dx
        ey = ry - t * dy
        d2 = ex * ex + ey * ey
        if only_ring >= 0 and ring[s] != only_ring:
            d2 = math.inf
        if s == 0:
            best, seg, best_t = d2, 0, t
            nan = d2 != d2
        elif not nan and (d2 < best or d2 != d2):
            best, seg, best_t = d2, s, t
            nan = d2 != d2
    return seg, arc0[seg] + best_t * length[seg]


def _ring_point(arc: float, r: int, start: FloatArray, delta: FloatArray, length: FloatArray,
                arc0: FloatArray, ring: NDArray[np.intp], last: NDArray[np.bool_]
                ) -> tuple[float, float]:
    """The point at one arc coordinate on ring r (its numpy reference: test_coverage._point_at)."""
    seg = -1
    for s in range(start.shape[0]):
        if ring[s] == r and arc0[s] <= arc and arc < arc0[s] + length[s]:
            seg = s
            break
    if seg < 0:
        for s in range(start.shape[0]):
            if last[s] and ring[s] == r:
                seg = s
                break
    if seg < 0:
        seg = 0
    n = length[seg]
    t = _npclip_c((arc - arc0[seg]) / n if n > 0.0 else 0.0, 0.0, 1.0)
    return start[seg, 0] + t * delta[seg, 0], start[seg, 1] + t * delta[seg, 1]


def _front_d(px: float, py: float, ax: FloatArray, ay: FloatArray, abx: FloatArray,
             aby: FloatArray, inv_len2: FloatArray) -> float:
    """``geometry.distance_to_segments_pb`` of one point (``_segments_min_d2``'s steps)."""
    best = math.inf
    for s in range(ax.shape[0]):
        apx = px - ax[s]
        apy = py - ay[s]
        t = (apx * abx[s] + apy * aby[s]) * inv_len2[s]
        t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
        dx = apx - t * abx[s]
        dy = apy - t * aby[s]
        d2 = dx * dx + dy * dy
        best = d2 if (d2 < best or d2 != d2) else best
    return math.sqrt(best)


_ring_project_c = numba.njit(cache=True, inline="always")(_ring_project)
_ring_point_c = numba.njit(cache=True, inline="always")(_ring_point)
_front_d_c = numba.njit(cache=True, inline="always")(_front_d)


def _centre_at(c: int, b: int, s_i: FloatArray, shift_arc: FloatArray, safe_len: FloatArray,
               my_ring: NDArray[np.intp], aim: FloatArray, shift: FloatArray,
               along: FloatArray, start: FloatArray, delta: FloatArray, length: FloatArray,
               arc0: FloatArray, ring: NDArray[np.intp], last: NDArray[np.bool_],
               centres: FloatArray) -> None:
    """centres[c] of agent b: the point ``along[c]`` of arc from the middle of its stretch
    (in the perceived frame), the aim itself where that offset is 0."""
    a = along[c]
    if a != 0.0:
        px, py = _ring_point_c(_npmod_c(s_i[b] + shift_arc[b] + a, safe_len[b]), my_ring[b],
                               start, delta, length, arc0, ring, last)
        centres[c, 0], centres[c, 1] = px + shift[b, 0], py + shift[b, 1]
    else:
        centres[c, 0], centres[c, 1] = aim[b, 0], aim[b, 1]


_centre = numba.njit(cache=True, inline="always")(_centre_at)


def _coverage_goal(
    cell: FloatArray, others: FloatArray, known: NDArray[np.bool_], first: NDArray[np.bool_],
    shift: FloatArray, previous: FloatArray, start: FloatArray, delta: FloatArray,
    length: FloatArray, arc0: FloatArray, ring: NDArray[np.intp], ring_length: FloatArray,
    last: NDArray[np.bool_], ax: FloatArray, ay: FloatArray, abx: FloatArray, aby: FloatArray,
    inv_len2: FloatArray, offs: FloatArray, along: FloatArray, step_m: float,
    lookahead_m: float, settle_span_steps: int, aim_weight: float, travel_weight: float,
    stay_m: float, keep_m: float, min_ring_m: float, moves: FloatArray,
    proposal_o: NDArray[np.int8], score_o: FloatArray, goal_o: FloatArray,
    at_goal_o: NDArray[np.bool_], front_ok_o: NDArray[np.bool_], final_o: NDArray[np.bool_],
) -> None:
    """``companion.core.coverage.goal`` per agent, its steps and arithmetic element for
    element (np.mod, np.clip and np.rint of one value; argmin and argmax: the first extreme
    or the first NaN). cell, shift, previous (B, 2) (shift zeros for no offset, previous NaN
    for none); others (B, K, 2), known and first (B, K); the rings' arrays as
    ``coverage.rings_of`` (last: the last segment of its ring) and the segments' as
    ``geometry.distance_to_segments_pb`` (shared, (S,)); offs (C, 2) the window around a
    centre, along (A,) the settle span's arc offsets; stay_m the own cell's bonus, keep_m
    how far from the middle a previous goal is kept. Two passes, as the batch: the first
    finds where each agent aims and whether any is at its middle (then the candidates of
    every agent are the centres along the front, of which an agent on its way scores only
    the window around its aim)."""
    n_b, n_k = known.shape
    n_w = offs.shape[0]
    n_a = along.shape[0]
    s_i = np.empty(n_b)
    shift_arc = np.empty(n_b)
    safe_len = np.empty(n_b)
    my_ring = np.empty(n_b, np.intp)
    aim = np.empty((n_b, 2))
    final = np.empty(n_b, np.bool_)
    ok = np.empty(n_b, np.bool_)
    any_final = False
    for b in range(n_b):
        sx, sy = shift[b, 0], shift[b, 1]
        seg, arc = _ring_project_c(cell[b, 0] - sx, cell[b, 1] - sy, start, delta, length,
                                   arc0, ring, -1)
        r = ring[seg]
        total = ring_length[seg]
        ok[b] = total > min_ring_m
        n = total if ok[b] else 1.0
        nxt, prv, nobody = math.inf, math.inf, True
        for k in range(n_k):
            if not known[b, k]:
                continue
            nobody = False
            _, arc_k = _ring_project_c(others[b, k, 0] - sx, others[b, k, 1] - sy, start,
                                       delta, length, arc0, ring, r)
            ahead = _npmod_c(arc_k - arc, n)
            if ahead == 0.0 and not first[b, k]:
                ahead = n
            nxt = _nmin_c(nxt, ahead)
            prv = _nmin_c(prv, n - ahead)
        if nobody:
            nxt = prv = n
        sa = (nxt - prv) / 4.0
        step_arc = _npclip_c(sa, -lookahead_m, lookahead_m)
        final[b] = abs(sa) <= lookahead_m
        any_final |= final[b]
        px, py = _ring_point_c(_npmod_c(arc + step_arc, n), r, start, delta, length, arc0,
                               ring, last)
        aim[b, 0], aim[b, 1] = px + sx, py + sy
        s_i[b], shift_arc[b], safe_len[b], my_ring[b] = arc, sa, n, r
    spread = settle_span_steps != 0 and any_final
    n_c = n_a if spread else 1
    aim_at = settle_span_steps if spread else 0
    centres = np.empty((n_c, 2))
    done = np.zeros(n_c, np.bool_)
    for b in range(n_b):
        sx, sy = shift[b, 0], shift[b, 1]
        cx, cy = cell[b, 0], cell[b, 1]
        for c in range(n_c):
            done[c] = False
        centres[aim_at, 0], centres[aim_at, 1] = aim[b, 0], aim[b, 1]
        done[aim_at] = True
        best, best_slot = math.inf, 0
        n_slots = n_c * n_w + 1
        for slot in range(n_slots):
            c = slot // n_w
            if not final[b] and c != aim_at:
                continue  # scored inf: never below the best, never a NaN
            if slot == n_slots - 1:
                qx, qy = cx, cy
            else:
                if not done[c]:
                    _centre(c, b, s_i, shift_arc, safe_len, my_ring, aim, shift, along, start,
                            delta, length, arc0, ring, last, centres)
                    done[c] = True
                o = slot % n_w
                qx = (cx + step_m * np.rint((centres[c, 0] - cx) / step_m)) + offs[o, 0]
                qy = (cy + step_m * np.rint((centres[c, 1] - cy) / step_m)) + offs[o, 1]
            d_front = _front_d_c(qx - sx, qy - sy, ax, ay, abx, aby, inv_len2)
            ex, ey = qx - aim[b, 0], qy - aim[b, 1]
            to_aim = math.sqrt(ex * ex + ey * ey)
            if final[b]:
                v = d_front + aim_weight * to_aim
                if slot == n_slots - 1:
                    v -= stay_m
            elif qx == cx and qy == cy:
                v = math.inf
            else:
                v = d_front + travel_weight * to_aim
            if v != v:
                best_slot = slot
                break
            if v < best:
                best, best_slot = v, slot
        # The chosen cell (the first slot, unscored, when every score is inf).
        if best_slot == n_slots - 1:
            gx, gy = cx, cy
        else:
            c = best_slot // n_w
            if not done[c]:
                _centre(c, b, s_i, shift_arc, safe_len, my_ring, aim, shift, along, start,
                        delta, length, arc0, ring, last, centres)
            o = best_slot % n_w
            gx = (cx + step_m * np.rint((centres[c, 0] - cx) / step_m)) + offs[o, 0]
            gy = (cy + step_m * np.rint((centres[c, 1] - cy) / step_m)) + offs[o, 1]
        fin = final[b]
        if previous[b, 0] == previous[b, 0] and abs(previous[b, 0]) != math.inf and \
                previous[b, 1] == previous[b, 1] and abs(previous[b, 1]) != math.inf:
            _, arc_prev = _ring_project_c(previous[b, 0] - sx, previous[b, 1] - sy, start,
                                          delta, length, arc0, ring, my_ring[b])
            n = safe_len[b]
            middle = _npmod_c(s_i[b] + shift_arc[b], n)
            off = abs(_npmod_c(arc_prev - middle + n / 2.0, n) - n / 2.0)
            if off <= keep_m:
                gx, gy = previous[b, 0], previous[b, 1]
                fin = True
        prop, top, nan = 0, -math.inf, False
        for a in range(5):
            tx = cx + step_m * moves[a, 0]
            ty = cy + step_m * moves[a, 1]
            dx, dy = tx - gx, ty - gy
            sc = -math.sqrt(dx * dx + dy * dy)
            score_o[b, a] = sc
            if not nan and (sc != sc or (a == 0 or sc > top)):
                prop, top = a, sc
                nan = sc != sc
        at_goal_o[b] = fin and prop == 0 and ok[b]
        front_ok_o[b] = ok[b]
        final_o[b] = fin and ok[b]
        if ok[b]:
            proposal_o[b] = prop
            goal_o[b, 0], goal_o[b, 1] = gx, gy
        else:
            proposal_o[b] = 0
            score_o[b, 0] = 0.0
            for a in range(1, 5):
                score_o[b, a] = -1.0
            goal_o[b, 0], goal_o[b, 1] = cx, cy


#: ``_coverage_goal`` compiled. One signature (the one ``warm_up`` compiles through
#: ``coverage.goal``): C-contiguous arrays, Python floats and ints, as that passes them.
coverage_goal = numba.njit(cache=True, nogil=True)(_coverage_goal)

