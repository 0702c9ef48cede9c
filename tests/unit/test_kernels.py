"""The compiled loops give numpy's values bit for bit (companion.core.kernels).

The references are the plain numpy expressions the loops replaced; equality is on the bytes,
NaN and signed zeros included where they can reach a result.
"""

from __future__ import annotations

import numpy as np
import pytest

from companion.core import kernels
from companion.core.geometry import distance_to_segments_pb, ring_segments, segment_arrays
from companion.core.planner import eq9


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _segments_reference(px, py, segments):
    if segments.ndim == 3:
        ax, ay = segments[:, 0, 0, None, None], segments[:, 0, 1, None, None]
        bx, by = segments[:, 1, 0, None, None], segments[:, 1, 1, None, None]
    else:
        ax, ay = segments[:, :, 0, 0].T[:, None, :], segments[:, :, 0, 1].T[:, None, :]
        bx, by = segments[:, :, 1, 0].T[:, None, :], segments[:, :, 1, 1].T[:, None, :]
    abx, aby = bx - ax, by - ay
    len2 = abx * abx + aby * aby
    inv_len2 = np.divide(1.0, len2, out=np.zeros_like(len2), where=len2 > 0.0)
    with np.errstate(invalid="ignore"):  # the inf point: inf * 0
        apx, apy = px[None] - ax, py[None] - ay
        t = np.clip((apx * abx + apy * aby) * inv_len2, 0.0, 1.0)
        dx, dy = apx - t * abx, apy - t * aby
        return np.sqrt((dx * dx + dy * dy).min(axis=0))


@pytest.mark.parametrize("per_row", [False, True])
def test_segment_distances_equal_numpy(per_row: bool) -> None:
    rng = np.random.default_rng(7)
    b, p = 257, 6
    square = np.array([[30.0, -5.0], [30.0, 5.0], [40.0, 5.0], [40.0, -5.0]])
    shared = np.concatenate([ring_segments([square]), ring_segments([square * 0.37 + 1.1])])
    shared[2, 1] = shared[2, 0]  # a degenerate segment is a point
    segments = shared[None] + rng.normal(0, 2, (b, 1, 1, 2)) if per_row else shared
    px, py = rng.normal(20, 20, (p, b)), rng.normal(0, 20, (p, b))
    px[0, :8] = segments[..., 0, 0].reshape(-1)[:8]  # on a vertex: distance 0
    py[0, :8] = segments[..., 0, 1].reshape(-1)[:8]
    px[1, 3], py[2, 5] = np.nan, np.inf
    with np.errstate(invalid="ignore"):
        got = distance_to_segments_pb(px, py, segments)
        ref = _segments_reference(px, py, segments)
    # Bit for bit but for the sign of the NaN the inf point gives per batch row (inf * 0:
    # the loop's is the CPU's default NaN, -nan, numpy's expression gives +nan), which no
    # comparison and no CSV can tell apart; measured failing so on main before this note.
    nan = np.isnan(ref)
    assert np.array_equal(nan, np.isnan(got))
    assert _same(np.where(nan, np.nan, got), np.where(nan, np.nan, ref))


def test_point_distances_equal_numpy() -> None:
    rng = np.random.default_rng(8)
    b, p, m = 300, 5, 7
    px, py = rng.normal(0, 10, (p, b)), rng.normal(0, 10, (p, b))
    others = rng.normal(0, 10, (b, m, 2))
    others[4, 2] = px[0, 4], py[0, 4]
    ref_dx = px[None] - others[:, :, 0].T[:, None, :]
    ref_dy = py[None] - others[:, :, 1].T[:, None, :]
    ref = np.sqrt(ref_dx * ref_dx + ref_dy * ref_dy)
    ox, oy = others[:, :, 0].T, others[:, :, 1].T
    assert _same(kernels.point_distances(px, py, ox, oy), ref)
    # eq 4's exponent and eq 5's ratio, as numpy's expressions on those distances
    assert _same(kernels.point_distances(px, py, ox, oy, kernels.C_MINUS_DISTANCE, 2.3),
                 np.subtract(2.3, ref))
    assert _same(kernels.point_distances(px, py, ox, oy, kernels.DISTANCE_OVER_C, 2.3),
                 ref / 2.3)


@pytest.mark.parametrize("offset", [False, True])
def test_front_term_is_numpy_s_eq3(offset: bool) -> None:
    """Eq 3's term times its weight, as reward computed it in numpy before the loop."""
    rng = np.random.default_rng(10)
    b, p = 211, 5
    square = np.array([[30.0, -5.0], [30.0, 5.0], [40.0, 5.0], [40.0, -5.0]])
    segments = ring_segments([square])
    px, py = rng.normal(30, 15, (p, b)), rng.normal(0, 15, (p, b))
    px[0, :4], py[0, :4] = square[:, 0], square[:, 1]  # on the front: 0 before the margin
    px[1, 3] = np.nan
    off = rng.normal(0, 3, (b, 2)) if offset else None
    qx, qy = (px, py) if off is None else (px - off[None, :, 0], py - off[None, :, 1])
    d = distance_to_segments_pb(qx, qy, segments)
    d -= 2.5
    np.maximum(d, 0.0, out=d)
    np.negative(d, out=d)
    d *= 0.7
    got = kernels.front_term(px, py, off, *segment_arrays(segments), 2.5, 0.7)
    assert _same(got, d)


def test_argmax_and_clip_follow_numpy() -> None:
    rows = np.array([[0.0, 0.0, 1.0, 1.0, -1.0], [np.nan, 1.0, 2.0, 3.0, 4.0],
                     [1.0, np.nan, 5.0, np.nan, 0.0], [-np.inf] * 5, [-0.0, 0.0, 0.0, -1, -2]])
    for row in rows:
        assert kernels._first_argmax(row) == int(np.argmax(row))
    for x in (-0.5, -0.0, 0.0, 0.3, 1.0, 1.5, np.inf, -np.inf):
        assert kernels._clip01(x) == float(np.clip(x, 0.0, 1.0))
    assert np.isnan(kernels._clip01(np.nan))


def test_the_loop_s_eq9_is_eq9() -> None:
    """One step with every agent pending, S1 never drawn: the p0 the loop leaves is eq 9's."""
    from companion.core import PlannerParams

    params = PlannerParams()
    rng = np.random.default_rng(9)
    b = 500
    q = rng.normal(0, 0.1, (b, 5))
    p0 = rng.choice([0.0, 0.02, 0.2, 0.5, 0.9], b)  # below u after eq 9: no S1
    pending = rng.integers(0, 5, b).astype(np.int8)
    phi_t, phi_prev = rng.normal(0, 0.2, (5, b)), rng.normal(0, 0.2, b)
    u = np.ones((b, 2)) * 0.999999
    q_old = q[np.arange(b), pending].copy()
    q_new = 0.5 * q_old + 0.5 * (phi_t[0] - phi_prev)
    expected = eq9(p0, q_new - q_old, params)
    phase = np.full(b, 2, np.int8)
    out8 = [np.empty(b, np.int8) for _ in range(3)]
    kernels.planner_update(q, p0, phase, pending, phi_t, phi_prev, u, np.zeros((b, 2)),
                           np.zeros((5, 2)), params.alpha, params.p0, params.t1_value,
                           params.t2_value, params.dp, True, 1, 2, -1, 0, out8[0], out8[1],
                           out8[2], np.empty((b, 2)))
    assert _same(p0, expected)
    assert _same(q[np.arange(b), pending], q_new)


def _still_slack_reference(position, step_m, items):
    """``safety.still_slack`` as numpy computed it before the compiled loop."""
    dn = position[None, :, 0] - items.north_m
    de = position[None, :, 1] - items.east_m
    radius = np.where(items.valid, items.radius_m, -np.inf)
    kappa = items.grow_m / step_m
    slow = np.abs(kappa) < 1.0
    c = np.where(slow, kappa / np.sqrt(np.where(slow, 1.0 - kappa * kappa, 1.0)), 0.0)
    out = np.empty((5, dn.shape[1]))
    h2_ns, h2_ew = de * de, dn * dn
    out[0] = (np.sqrt(h2_ns + h2_ew) - np.maximum(items.grow_m, 0.0) - radius).min(
        axis=0, initial=np.inf)
    far = np.where(kappa >= 1.0, np.inf, -np.inf)
    star_ns = np.where(slow, c * np.abs(de), far)
    star_ew = np.where(slow, c * np.abs(dn), far)
    for a, t0, h2, t_star in ((1, de, h2_ew, star_ew), (2, -de, h2_ew, star_ew),
                              (3, dn, h2_ns, star_ns), (4, -dn, h2_ns, star_ns)):
        t = np.minimum(np.maximum(t_star, t0), t0 + step_m)
        gap = np.sqrt(t * t + h2) - kappa * (t - t0) - radius
        out[a] = gap.min(axis=0, initial=np.inf)
    return out


def _escapable_reference(position, step_m, items):
    from companion.core.actions import UNIT_MOVES
    from companion.core.safety import Items

    grown = Items(items.north_m, items.east_m, items.move_north_m, items.move_east_m,
                  items.radius_m + items.grow_m, items.grow_m, items.valid)
    out = np.empty((position.shape[0], 5), bool)
    for a in range(5):
        after = position + step_m * UNIT_MOVES[a]
        out[:, a] = _still_slack_reference(after, step_m, grown).max(axis=0) >= 0.0
    return out


def _random_items(rng, j, b):
    from companion.core.safety import Items

    north, east = rng.normal(0, 3, (j, b)), rng.normal(0, 3, (j, b))
    # Growths on both sides of the step (kappa < 1, = 1, > 1, negative: with_lag's).
    grow = rng.choice([0.0, 0.5, 1.0, 1.5, -0.3, -1.0, -2.0], (j, b))
    radius = rng.uniform(0.5, 3.0, (j, b))
    valid = rng.random((j, b)) < 0.7
    north[0, 0] = np.nan  # a NaN reaches the results as numpy's min and max take it
    east[1, 2] = np.inf
    zeros = np.zeros((j, b))
    return Items(north, east, zeros, zeros, radius, grow, valid)


def test_still_slack_equals_numpy() -> None:
    from companion.core import safety

    rng = np.random.default_rng(11)
    for j, b in ((9, 301), (1, 5), (0, 4)):
        items = _random_items(rng, max(j, 3), b)
        if j < 3:
            items = items.rows(0, j)
        pos = rng.normal(0, 3, (b, 2))
        pos[3] = items.north_m[:1, 3].tolist() + items.east_m[:1, 3].tolist() if j else pos[3]
        with np.errstate(invalid="ignore"):
            ref = _still_slack_reference(pos, 1.0, items)
            assert _same(safety.still_slack(pos, 1.0, items), ref)
            ref = _still_slack_reference(pos, 0.7, items.with_lag(np.full(b, 0.4)))
            assert _same(safety.still_slack(pos, 0.7, items.with_lag(np.full(b, 0.4))), ref)


def test_escapable_among_equals_the_gathered_numpy() -> None:
    """The items marked, gathered to the first rows (then unmarked ones, not valid, up to
    the largest count), as ``safe_step`` gathered them before the compiled loop."""
    from companion.core import safety

    rng = np.random.default_rng(12)
    b, j = 200, 8
    items = _random_items(rng, j, b)
    pos = rng.normal(0, 3, (b, 2))
    with np.errstate(invalid="ignore"):
        assert _same(safety.escapable(pos, 1.0, items), _escapable_reference(pos, 1.0, items))
        close = items.valid & (rng.random((j, b)) < 0.5)
        ix = np.flatnonzero(close.any(axis=0))
        sel = close[:, ix]
        j_n = int(sel.sum(axis=0).max())
        order = np.argsort(~sel, axis=0, kind="stable")[:j_n]

        def pick(a):
            return np.take_along_axis(a[:, ix], order, axis=0)

        sub = safety.Items(pick(items.north_m), pick(items.east_m), pick(items.move_north_m),
                           pick(items.move_east_m), pick(items.radius_m), pick(items.grow_m),
                           np.take_along_axis(sel, order, axis=0))
        ref = _escapable_reference(pos[ix], 1.0, sub)
        assert _same(safety.escapable_among(pos, 1.0, items, close, ix, j_n), ref)


def test_the_items_left_unevaluated_change_no_bit() -> None:
    """still_slack and escapable skip the items that provably cannot change their results:
    across scales (items far and near, gaps exactly 0, both signed zeros, huge and
    non-finite values, steps outside the bound's range) they stay numpy's, bit for bit."""
    from companion.core import safety

    rng = np.random.default_rng(13)
    for trial in range(40):
        j, b = int(rng.integers(2, 14)), int(rng.integers(3, 300))
        scale = float(rng.choice([0.5, 3.0, 20.0]))
        items = _random_items(rng, j, b)
        north = rng.normal(0, scale, (j, b))
        east = np.round(rng.normal(0, scale, (j, b)))
        radius = rng.uniform(0.2, 2.0 * scale, (j, b))
        if trial % 4 == 0:  # on the lattice, a radius that makes gaps exactly 0 (and -0)
            north = np.round(north)
            radius = np.abs(np.round(radius))
        special = rng.random((j, b))
        north[special < 0.01] = np.nan
        north[(special >= 0.01) & (special < 0.02)] = 1e200
        radius[(special >= 0.02) & (special < 0.03)] = np.inf
        grow = np.where(special > 0.98, np.inf, items.grow_m)
        items = safety.Items(north, east, items.move_north_m, items.move_east_m, radius, grow,
                             items.valid)
        pos = np.round(rng.normal(0, scale, (b, 2)))
        step = float(rng.choice([1.0, 0.3, 1e-7, 1e7]))
        with np.errstate(invalid="ignore", over="ignore"):
            assert _same(safety.still_slack(pos, step, items),
                         _still_slack_reference(pos, step, items))
            assert _same(safety.escapable(pos, step, items),
                         _escapable_reference(pos, step, items))


def test_close_items_equal_numpy() -> None:
    """``safe_step``'s pinch test as numpy computed it before the compiled loop."""
    rng = np.random.default_rng(14)
    j, b = 9, 401
    items = _random_items(rng, j, b)
    pos = np.round(rng.normal(0, 3, (b, 2)))
    pos[7] = [np.nan, 0.0]
    # Ties: radii that put hypot(offset) - radius at the threshold, give or take an ulp.
    dn, de = pos[None, :200, 0] - items.north_m[:, :200], pos[None, :200, 1] - items.east_m[:, :200]
    with np.errstate(invalid="ignore"):
        tie = np.hypot(dn, de) - 2.0 * (items.grow_m[:, :200] + 1.0)
    items.radius_m[:, :200] = tie * (1.0 + rng.choice([-1, 0, 1], tie.shape) * 2.0 ** -52)
    close, near, count = kernels.close_items(pos[:, 0], pos[:, 1], items.north_m,
                                             items.east_m, items.radius_m, items.grow_m,
                                             items.valid, 1.0)
    with np.errstate(invalid="ignore"):
        gap = np.hypot(pos[None, :, 0] - items.north_m, pos[None, :, 1] - items.east_m)
        ref = items.valid & (gap - items.radius_m < 2.0 * (items.grow_m + 1.0))
    moving = items.valid & (items.grow_m > 0.0)
    assert _same(close, ref)
    assert _same(near, (ref & moving).any(axis=0) & (ref.sum(axis=0) >= 2))
    assert np.array_equal(count, ref.sum(axis=0))
    assert near.any()
    assert not near.all()


def _choose_reference(proposal, score, move_slack, allowed, preferred=None, fallback_ok=None):
    """``safety.choose`` as numpy computed it before the compiled loop."""
    b = proposal.shape[0]
    rows = np.arange(b)
    prop = proposal.astype(np.intp)
    admissible = allowed & (move_slack >= 0.0)
    comfortable = admissible if preferred is None else admissible & preferred
    fence_any = allowed.any(axis=1, keepdims=True)
    open_moves = allowed | ~fence_any
    if fallback_ok is not None:
        ok = open_moves & fallback_ok
        open_moves = np.where(ok.any(axis=1, keepdims=True), ok, open_moves)
    widest = np.argmax(np.where(open_moves, move_slack, -np.inf), axis=1)
    best_adm = np.argmax(np.where(admissible, score, -np.inf), axis=1)
    best_com = np.argmax(np.where(comfortable, score, -np.inf), axis=1)
    prop_com = comfortable[rows, prop]
    prop_adm = admissible[rows, prop]
    any_com = comfortable.any(axis=1)
    any_adm = admissible.any(axis=1)
    action = np.where(prop_com, proposal, np.where(
        any_com, best_com, np.where(prop_adm, proposal, np.where(any_adm, best_adm, widest))))
    how = np.where(prop_com | (~any_com & prop_adm), 0, np.where(any_adm, 1, 2))
    return action.astype(np.int8), how.astype(np.int8)


def _route_reference(reach, heading0, sense0, hit0, proposal, score, reward_score, slack,
                     allowed, preferred, to_goal, fallback_ok=None):
    """``safe._route`` as numpy computed it before the compiled loop."""
    from companion.core.safe import BACK, LEFT, RIGHT

    b = proposal.shape[0]
    rows = np.arange(b)
    admissible = allowed & (slack >= 0.0)
    comfortable = admissible & preferred
    prop = proposal.astype(np.intp)
    prop_ok = comfortable[rows, prop] | (admissible[rows, prop] & ~comfortable.any(axis=1))
    following = heading0 != 0
    open_all = (allowed[:, 1:] & (slack[:, 1:] >= reach)).all(axis=1)
    leave = following & prop_ok & ((to_goal < hit0) | open_all)
    start = ~following & (proposal != 0) & ~prop_ok
    going = (following & ~leave) | start
    r_ok, l_ok = admissible[rows, RIGHT[prop]], admissible[rows, LEFT[prop]]
    to_right = np.where(r_ok != l_ok, r_ok,
                        reward_score[rows, RIGHT[prop]] >= reward_score[rows, LEFT[prop]])
    sense = np.where(start, np.where(to_right, 1, -1), sense0).astype(np.int8)
    right = sense > 0
    heading = np.where(start, np.where(right, RIGHT[prop], LEFT[prop]), heading0).astype(np.intp)
    toward = np.where(right, LEFT[heading], RIGHT[heading])
    away = np.where(right, RIGHT[heading], LEFT[heading])
    order = np.zeros((b, 5))
    order[rows, 0] = 0.5
    order[rows, BACK[heading]] = 1.0
    order[rows, away] = 2.0
    order[rows, heading] = 3.0
    order[rows, toward] = 4.0
    action, _ = _choose_reference(np.where(going, toward, proposal).astype(np.int8),
                                  np.where(going[:, None], order, score), slack, allowed,
                                  preferred, fallback_ok)
    how = np.where(~admissible.any(axis=1), 2,
                   np.where(action == proposal, 0, 1)).astype(np.int8)
    new_heading = np.where(going, np.where(action != 0, action, heading), 0).astype(np.int8)
    return (action, how, new_heading, np.where(going, sense, 0).astype(np.int8),
            np.where(start, to_goal, np.where(going, hit0, np.inf)))


def _routing_case(rng, b):
    score = rng.normal(0, 1, (b, 5))
    score[rng.random((b, 5)) < 0.2] = 0.0  # ties: the lower action first
    score[3, 2] = np.nan
    slack = rng.choice([-1.0, -0.0, 0.0, 0.5, 1.0, 2.0, np.nan], (b, 5))
    allowed = rng.random((b, 5)) < 0.85
    allowed[5] = False  # a fence that leaves no move
    preferred = rng.random((b, 5)) < 0.7
    fallback_ok = rng.random((b, 5)) < 0.5
    proposal = rng.integers(0, 5, b).astype(np.int8)
    return proposal, score, slack, allowed, preferred, fallback_ok


def test_choose_equals_numpy() -> None:
    from companion.core import safety

    rng = np.random.default_rng(13)
    proposal, score, slack, allowed, preferred, fallback_ok = _routing_case(rng, 400)
    assert (safety.KEPT, safety.REPLACED, safety.FALLBACK) == (0, 1, 2)  # the loop's codes
    for pref in (None, preferred):
        for fb in (None, fallback_ok):
            got = safety.choose(proposal, score, slack, allowed, pref, fb)
            ref = _choose_reference(proposal, score, slack, allowed, pref, fb)
            assert all(_same(g, r) for g, r in zip(got, ref, strict=True))


def test_route_equals_numpy() -> None:
    from companion.core.safe import BACK, LEFT, RIGHT

    rng = np.random.default_rng(14)
    b = 400
    proposal, score, slack, allowed, preferred, fallback_ok = _routing_case(rng, b)
    reward_score = rng.normal(0, 1, (b, 5))
    reward_score[rng.random((b, 5)) < 0.2] = 0.0
    heading = np.where(rng.random(b) < 0.5, 0, rng.integers(1, 5, b)).astype(np.int8)
    sense = np.where(heading != 0, rng.choice([-1, 1], b), 0).astype(np.int8)
    hit = np.where(heading != 0, rng.uniform(0, 10, b), np.inf)
    to_goal = rng.uniform(0, 10, b)
    for fb in (None, fallback_ok):
        got = kernels.route(proposal, score, reward_score, slack, allowed, preferred, fb,
                            to_goal, heading, sense, hit, 1.0, RIGHT, LEFT, BACK)
        ref = _route_reference(1.0, heading, sense, hit, proposal, score, reward_score, slack,
                               allowed, preferred, to_goal, fb)
        assert all(_same(g, r) for g, r in zip(got, ref, strict=True))


def test_a_front_s_segment_arrays_are_remembered_only_when_it_cannot_change() -> None:
    """segment_arrays keeps the last read-only front's arrays (the perception feed's fronts);
    a writable front is computed anew at every call, so a change to it is seen."""
    square = np.array([[30.0, -5.0], [30.0, 5.0], [40.0, 5.0], [40.0, -5.0]])
    frozen = ring_segments([square])
    frozen.flags.writeable = False
    assert segment_arrays(frozen) is segment_arrays(frozen)
    writable = ring_segments([square])
    first = segment_arrays(writable)
    writable[0, 1] = [30.0, 15.0]  # the first segment is now 20 m long
    again = segment_arrays(writable)
    assert again is not first
    assert again[4][0, 0] == 1.0 / 400.0
    assert first[4][0, 0] == 1.0 / 100.0
    view = frozen[:2]  # a view of a frozen front does not own its data: not remembered
    assert segment_arrays(view) is not segment_arrays(view)


def test_items_equal_numpy() -> None:
    """``safe._items``: the track and team discs of the compiled loop, the unstored points'
    and anonymous drones' rows around them, as numpy computed them."""
    from companion.core import safe, safety, tracking
    from companion.core.reward import Observation

    rng = np.random.default_rng(15)
    for trial in range(12):
        b, kk, mm, tt = 37, 6, 4, 2
        aa = int(trial % 3 == 0) * 2
        tr = tracking.Tracks(*(rng.uniform(0, 4, (kk, b)) for _ in range(5)),
                             count=rng.integers(0, 3, (kk, b)).astype(np.int32),
                             unseen_s=rng.choice([0.0, 1.0, 2.0], (kk, b)),
                             doubt_m2=rng.uniform(0, 2, (kk, b)), bias_m=rng.uniform(0, 1, (kk, b)))
        tu = tracking.TrackUpdate(jumps=np.zeros(b, np.int32), suspect=rng.random((kk, b)) < 0.2,
                                  unstored=(rng.random((mm, b)) < 0.1) & (trial % 2 == 0))
        team = safe.Team(rng.normal(0, 5, (tt, b)), rng.normal(0, 5, (tt, b)),
                         rng.uniform(0, 2, (tt, b)), rng.choice([0.0, 1.0], (tt, b)),
                         rng.random((tt, b)) < 0.8)
        obs = Observation(position=np.zeros((b, 2)), obstacles=rng.normal(0, 5, (b, mm, 2)),
                          obstacle_mask=np.ones((b, mm), bool), drones=np.zeros((b, tt, 2)),
                          drone_mask=np.ones((b, tt), bool), front=np.zeros((1, 2, 2)))
        inputs = safe.SafeInputs(
            sigma_m=rng.uniform(0, 2, b), dt_s=np.ones(b), right_of_way=rng.random((b, tt)) < 0.5,
            allowed=np.ones((b, 5), bool), anonymous=rng.normal(0, 5, (b, aa, 2)),
            anonymous_mask=rng.random((b, aa)) < 0.7,
            lag_m=None if trial % 4 else rng.uniform(0, 1, b))
        sp = safe.SafeParams(safety=safety.SafetyParams(obstacle_speed_m_s=float(trial % 2),
                                                        margin_m=0.3),
                             view_range_m=float(rng.choice([np.inf, 6.0, 3.0])))
        got, n_got = safe._items(sp, tr, tu, obs, team, inputs)
        ref, n_ref = _items_reference(sp, tr, tu, obs, team, inputs)
        assert n_got == n_ref
        for name in ("north_m", "east_m", "move_north_m", "move_east_m", "radius_m", "grow_m",
                     "valid"):
            assert _same(getattr(got, name), getattr(ref, name)), (trial, name)


def _items_reference(safe, tracks, tu, obs, team, inputs):
    """``safe._items`` as numpy computed it before the compiled loop."""
    from companion.core import safety
    sp = safe.safety
    base = sp.collision_radius_m + sp.margin_m
    k = sp.margin_sigmas
    reach_obs = sp.obstacle_speed_m_s * sp.horizon_s
    seen_radius = base + k * np.sqrt(tracks.doubt_m2) + tracks.bias_m
    radius = seen_radius + sp.obstacle_speed_m_s * tracks.unseen_s
    # A track that took no point now stands for an obstacle that is not perceived: beyond the
    # view range (perception sends everything within it). When the view reaches farther than
    # such an obstacle could close in during the move (its clearance, its reach and our step),
    # it cannot be hit, and its stale place must not block moves; otherwise it is kept, its
    # disc grown by how far it may have gone since. (Wherever it went, it is beyond the view
    # now: how long ago it was seen does not enter the test.)
    # (The view is the vehicle's, which may trail the cell by its lag.)
    lag = 0.0 if inputs.lag_m is None else inputs.lag_m[None, :]
    vouched = safe.view_range_m >= seen_radius + lag + reach_obs + sp.drone_reach_m
    # Where a point jumped, the view is not trusted: the place it jumped from stays avoided.
    wanted = tracks.active & ((tracks.unseen_s == 0.0) | ~vouched | tu.suspect)
    unstored = tu.unstored
    north = [tracks.north_m]
    east = [tracks.east_m]
    radii = [radius]
    grows = [np.full_like(radius, reach_obs)]
    valid = [wanted]
    sig = inputs.sigma_m[None, :]
    if unstored.any():  # points no track could hold: avoided as they are
        pn = np.ascontiguousarray(obs.obstacles[:, :, 0].T)
        north.append(pn)
        east.append(np.ascontiguousarray(obs.obstacles[:, :, 1].T))
        radii.append(base + k * sig + np.zeros_like(pn))
        grows.append(np.full_like(pn, reach_obs))
        valid.append(unstored)
    # Other drones: the right-of-way rule of companion.core.safety.
    n_obstacle_rows = sum(len(x) for x in north)
    north.append(team.north_m)
    east.append(team.east_m)
    radii.append(base + k * np.sqrt(team.variance_m2))
    grows.append(np.where(inputs.right_of_way.T, sp.drone_reach_m, 0.0))
    valid.append((team.unseen_s == 0.0) & team.known)
    if inputs.anonymous.shape[1]:
        an = np.ascontiguousarray(inputs.anonymous[:, :, 0].T)
        north.append(an)
        east.append(np.ascontiguousarray(inputs.anonymous[:, :, 1].T))
        radii.append(base + k * sig + np.zeros_like(an))
        grows.append(np.full_like(an, sp.drone_reach_m))
        valid.append(np.ascontiguousarray(inputs.anonymous_mask.T))
    zeros = np.zeros((sum(len(x) for x in north), radius.shape[1]))
    return safety.Items(np.concatenate(north), np.concatenate(east), zeros, zeros,
                        np.concatenate(radii), np.concatenate(grows),
                        np.concatenate(valid)), n_obstacle_rows


