"""companion.core.safety: path slack, the right of way between drones, choosing the move.

The properties the safe variant is built on are checked against brute force: the closed-form
slack against a sampled path, and "an admissible move never comes closer than the collision
radius" against every way the obstacle or the other drone can move.
"""

from __future__ import annotations

import numpy as np
import pytest

from companion.core import safety
from companion.core.actions import UNIT_MOVES
from sim_vehicle import metrics

RNG_SEED = 7


def items(rng: np.random.Generator, j: int, b: int, moving: bool) -> safety.Items:
    z = np.zeros((j, b))
    return safety.Items(
        north_m=rng.uniform(-5, 5, (j, b)), east_m=rng.uniform(-5, 5, (j, b)),
        move_north_m=rng.uniform(-1.5, 1.5, (j, b)) if moving else z,
        move_east_m=rng.uniform(-1.5, 1.5, (j, b)) if moving else z.copy(),
        radius_m=rng.uniform(0.0, 3.0, (j, b)),
        # Negative: a disc that shrinks over the move (a vehicle that trails its cell,
        # ``Items.with_lag``), slowly or faster than the drone moves.
        grow_m=rng.choice([0.0, 0.5, 1.0, 2.5, -0.3, -1.5, -20.0], (j, b)),
        valid=rng.random((j, b)) < 0.8,
    )


def sampled_slack(position: np.ndarray, step_m: float, it: safety.Items) -> np.ndarray:
    """(5, B) the slack on 1001 points of each move: what the closed form must not exceed."""
    s = np.linspace(0.0, 1.0, 1001)[:, None, None]
    out = np.empty((5, position.shape[0]))
    for a in range(5):
        pn = position[None, None, :, 0] + s * step_m * UNIT_MOVES[a, 0]
        pe = position[None, None, :, 1] + s * step_m * UNIT_MOVES[a, 1]
        cn = it.north_m[None] + s * it.move_north_m[None]
        ce = it.east_m[None] + s * it.move_east_m[None]
        gap = np.hypot(pn - cn, pe - ce) - it.radius_m[None] - s * it.grow_m[None]
        out[a] = np.where(it.valid[None], gap, np.inf).min(axis=(0, 1))
    return out


@pytest.mark.parametrize("moving", [False, True])
@pytest.mark.parametrize("step_m", [1.0, 2.0, 15.0])
def test_closed_form_slack_is_the_minimum_over_the_move(moving: bool, step_m: float) -> None:
    rng = np.random.default_rng(RNG_SEED)
    pos = rng.uniform(-5, 5, (600, 2))
    it = items(rng, 6, 600, moving)
    exact = safety.slack(pos, step_m, it).min(axis=1)
    sampled = sampled_slack(pos, step_m, it)
    finite = np.isfinite(sampled)
    assert np.array_equal(finite, np.isfinite(exact))
    # Never above the sampled minimum (it is the minimum), and below it by no more than the
    # sampling step can hide (a point moves at most step + |w| between samples).
    assert np.all(exact[finite] <= sampled[finite] + 1e-12)
    assert np.all(sampled[finite] - exact[finite] <= 2.0 * (step_m + 3.0) / 1000)
    if not moving:
        assert np.allclose(safety.still_slack(pos, step_m, it), exact, atol=1e-12, rtol=0)


def test_an_admissible_move_never_meets_an_obstacle_that_moves_within_its_reach() -> None:
    # Obstacles that may step up to 1 m in any direction during the move, drones that step
    # 1 m on the grid, collision radius 1 m: every admissible move keeps >= 1 m from every way
    # the obstacle can go (a straight line to any point of its reach, here the lattice walk's
    # five and eight more on the circle), all along the path.
    rng = np.random.default_rng(3)
    b = 4000
    pos = rng.uniform(-3, 3, (b, 2)).round()
    obst = rng.uniform(-4, 4, (1, b, 2))
    reach = 1.0
    it = safety.Items(obst[..., 0], obst[..., 1], np.zeros((1, b)), np.zeros((1, b)),
                      np.full((1, b), 1.0), np.full((1, b), reach), np.ones((1, b), bool))
    sl = safety.still_slack(pos, 1.0, it)  # (5, B)
    angles = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    steps = np.concatenate([UNIT_MOVES, np.stack([np.cos(angles), np.sin(angles)], 1)])
    checked = 0
    for a in range(5):
        ok = sl[a] >= 0.0
        p0 = pos[ok][:, None, :]
        p1 = p0 + UNIT_MOVES[a]
        for d in steps:
            o0 = obst[0, ok][:, None, :]
            near, _ = metrics.min_path_distances(p0, p1, o0, o0 + reach * d)
            assert np.all(near >= 1.0 - 1e-9)
        checked += int(ok.sum())
    assert checked > 5000  # the property was exercised, not vacuous


def test_right_of_way_keeps_two_drones_apart_when_both_move() -> None:
    # The yielder keeps R + s r from the other's cell, the other keeps R from the yielder's
    # cell; whatever admissible pair of moves they make together, they stay >= R apart.
    rng = np.random.default_rng(5)
    b = 3000
    radius = 1.0
    first = rng.integers(-3, 4, (b, 2)).astype(float)  # has the right of way
    yielder = rng.integers(-3, 4, (b, 2)).astype(float)
    keep = np.linalg.norm(first - yielder, axis=1) >= radius
    first, yielder, b = first[keep], yielder[keep], int(keep.sum())

    def disc(centre: np.ndarray, grow: float) -> safety.Items:
        z = np.zeros((1, b))
        return safety.Items(centre[None, :, 0], centre[None, :, 1], z, z,
                            np.full((1, b), radius), np.full((1, b), grow), np.ones((1, b), bool))

    s_first = safety.still_slack(first, 1.0, disc(yielder, 0.0))
    s_yield = safety.still_slack(yielder, 1.0, disc(first, 1.0))
    pairs = 0
    for a in range(5):
        for c in range(5):
            both = (s_first[a] >= 0.0) & (s_yield[c] >= 0.0)
            f0, y0 = first[both][:, None, :], yielder[both][:, None, :]
            none = np.zeros((int(both.sum()), 0, 2))
            _, apart = metrics.min_path_distances(
                np.concatenate([f0, y0], 1),
                np.concatenate([f0 + UNIT_MOVES[a], y0 + UNIT_MOVES[c]], 1), none, none)
            assert np.all(apart >= radius - 1e-9)
            pairs += int(both.sum())
    assert pairs > 10000


def test_facing_each_other_the_one_with_the_right_of_way_goes_the_other_does_not() -> None:
    # Two drones 2.5 m apart on a line, 1 m grid, R = 1: the first may step towards the other
    # (1.5 m from the yielder's cell remain), the yielder may not (it keeps R + 1 m from the
    # first's cell all along, and stepping closer leaves 1.5 m).
    radius = 1.0
    first = np.array([[0.0, 0.0]])
    yielder = np.array([[0.0, 2.5]])
    z = np.zeros((1, 1))

    def disc(c: np.ndarray, grow: float) -> safety.Items:
        return safety.Items(c[:, None, 0].T, c[:, None, 1].T, z, z, z + radius, z + grow,
                            np.ones((1, 1), bool))

    s_first = safety.still_slack(first, 1.0, disc(yielder, 0.0))[:, 0]
    s_yield = safety.still_slack(yielder, 1.0, disc(first, 1.0))[:, 0]
    east, west = 1, 2
    assert s_first[east] >= 0.0  # the first goes on
    assert s_yield[west] < 0.0  # the yielder does not come closer
    assert s_yield[east] >= 0.0  # it may back away


def test_choose_keeps_an_admissible_proposal_else_the_best_admissible_else_the_widest() -> None:
    allowed = np.ones((4, 5), bool)
    slack = np.array([
        [1.0, 1.0, 1.0, 1.0, 1.0],  # everything admissible
        [1.0, -1.0, 0.5, -0.2, 0.3],  # the proposal (east) refused
        [-3.0, -1.0, -0.5, -2.0, -0.1],  # nothing admissible: the widest (south)
        [1.0, 1.0, 1.0, 1.0, 1.0],
    ])
    allowed[3, 3] = False  # north would leave the geofence
    score = np.array([[0, 5, 1, 2, 3], [0, 5, 1, 4, 3], [0, 1, 2, 3, 4], [0, 1, 2, 9, 3]], float)
    proposal = np.array([1, 1, 3, 3], np.int8)
    action, how = safety.choose(proposal, score, slack, allowed)
    assert action.tolist() == [1, 4, 4, 4]  # row 1: S has the best score of the admissible
    assert how.tolist() == [safety.KEPT, safety.REPLACED, safety.FALLBACK, safety.REPLACED]


def test_choose_prefers_a_move_with_a_way_out() -> None:
    slack = np.array([[0.2, 0.1, 1.5, 0.3, 0.0]])
    allowed = np.ones((1, 5), bool)
    score = np.array([[0.0, 3.0, 1.0, 2.0, 0.0]])
    only_west = np.array([[False, False, True, False, False]])
    # East is proposed and admissible but leads nowhere: west, which has a way out.
    action, _ = safety.choose(np.array([1], np.int8), score, slack, allowed, only_west)
    assert action.tolist() == [2]
    # With no move that has a way out, the admissible proposal stands.
    action, how = safety.choose(np.array([1], np.int8), score, slack, allowed,
                                np.zeros((1, 5), bool))
    assert action.tolist() == [1]
    assert how.tolist() == [safety.KEPT]


def test_escapable_sees_the_pinch_between_two_walkers() -> None:
    # Walkers at east -2.6 and +2.6 (reach 1 m, R = 1 m), the drone at 0 on a 1 m grid: holding
    # is admissible now (2.6 - 1 - 1 >= 0) but they may both close in by a step, and then no
    # move escapes both; north or south, away from the line between them, keeps a way out.
    b = 1
    z = np.zeros((2, b))
    it = safety.Items(z, np.array([[-2.6], [2.6]]), z, z, z + 1.0, z + 1.0, np.ones((2, b), bool))
    pos = np.zeros((b, 2))
    sl = safety.still_slack(pos, 1.0, it)[:, 0]
    esc = safety.escapable(pos, 1.0, it)[0]
    assert sl[0] >= 0.0  # holding is admissible now
    assert not esc[0]  # but leads nowhere
    assert esc[3]  # north and south lead out of the pinch
    assert esc[4]


def test_the_geofence_box_includes_its_edges() -> None:
    t = np.array([[[0.0, 0.0], [10.0, 5.0], [10.1, 0.0], [0.0, -0.1], [5.0, 5.0]]])
    assert safety.inside_box(t, (0.0, -0.0), (10.0, 5.0)).tolist() == [
        [True, True, False, False, True]]


def test_clear_views_prove_a_move_clear_of_every_obstacle_beyond_their_range() -> None:
    # Random obstacles; clear views are cells farther than the view range from all of them.
    # Wherever cleared_slack says a move has slack s >= 0, every sampled point of the move keeps
    # at least keep_m + s from every obstacle.
    rng = np.random.default_rng(5)
    view_m, keep_m, step_m = 4.0, 1.0, 1.0
    checked = 0
    for _ in range(200):
        obstacles = rng.uniform(-10.0, 10.0, size=(6, 2))
        candidates = rng.uniform(-12.0, 12.0, size=(40, 2))
        far = np.hypot(*(candidates[:, None, :] - obstacles[None]).transpose(2, 0, 1)).min(
            axis=1) > view_m
        views = candidates[far][:16]
        c = 16
        north = np.full((c, 1), np.nan)
        east = np.full((c, 1), np.nan)
        clear = np.full((c, 1), np.nan)
        north[:len(views), 0], east[:len(views), 0] = views[:, 0], views[:, 1]
        clear[:len(views), 0] = view_m
        cell = rng.uniform(-10.0, 10.0, size=(1, 2))
        s = safety.cleared_slack(cell, step_m, north, east, clear, keep_m)[:, 0]
        for a in range(5):
            if not s[a] >= 0.0:
                continue
            checked += 1
            path = cell[0] + np.linspace(0.0, 1.0, 21)[:, None] * step_m * UNIT_MOVES[a]
            gap = np.hypot(*(path[:, None, :] - obstacles[None]).transpose(2, 0, 1)).min()
            assert gap >= keep_m + s[a] - 1e-9
    assert checked > 50  # the bound is not vacuous: many moves were proven


def test_without_a_clear_view_nothing_is_proven() -> None:
    nan = np.full((4, 1), np.nan)
    s = safety.cleared_slack(np.zeros((1, 2)), 1.0, nan, nan, nan, 1.0)
    assert np.all(s == -np.inf)


def test_a_fallback_keeps_clear_of_obstacles_first_when_it_can() -> None:
    # Nothing admissible (a drone too near); the widest move overall goes east, but east is
    # where an obstacle is: among the moves clear of obstacles the widest is taken instead.
    slack = np.array([[-3.0, -1.0, -4.0, -2.0, -2.5]])
    allowed = np.ones((1, 5), bool)
    clear = np.array([[True, False, True, True, True]])
    proposal = np.array([3], np.int8)
    score = np.zeros((1, 5))
    plain, how = safety.choose(proposal, score, slack, allowed)
    kept, how2 = safety.choose(proposal, score, slack, allowed, fallback_ok=clear)
    assert plain.tolist() == [1]
    assert how.tolist() == [safety.FALLBACK]
    assert kept.tolist() == [3]
    assert how2.tolist() == [safety.FALLBACK]
