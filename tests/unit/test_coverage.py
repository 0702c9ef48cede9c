"""companion.core.coverage: the message-free split of the front and the goal cell."""

from __future__ import annotations

import numpy as np

from companion.core import coverage, ring_segments
from companion.core.actions import UNIT_MOVES
from companion.core.geometry import distance_to_segments_pb

SQUARE = ring_segments([[(0.0, 0.0), (0.0, 40.0), (40.0, 40.0), (40.0, 0.0)]])  # 160 m
PARAMS = coverage.CoverageParams(lookahead_m=4.0, search_cells=1, aim_weight=0.25)


def arc(p: np.ndarray) -> float:
    """Arc coordinate of a point on SQUARE's boundary (ring_segments order: east along
    north = 0, north along east = 40, west along north = 40, south along east = 0)."""
    n, e = p
    if n == 0.0:
        return float(e)
    if e == 40.0:
        return 40.0 + float(n)
    if n == 40.0:
        return 80.0 + 40.0 - float(e)
    return 120.0 + 40.0 - float(n)


def test_rings_of_finds_each_ring_and_its_length() -> None:
    two = ring_segments([[(0, 0), (0, 1), (1, 1), (1, 0)], [(5, 5), (5, 7), (7, 7)]])
    r = coverage.rings_of(two)
    assert r.ring.tolist() == [0, 0, 0, 0, 1, 1, 1]
    assert r.ring_length[:4].tolist() == [4.0] * 4
    assert np.isclose(r.ring_length[4], 4.0 + np.hypot(2, 2))
    assert r.arc0[:4].tolist() == [0.0, 1.0, 2.0, 3.0]


def test_alone_a_drone_keeps_its_place() -> None:
    cell = np.array([[0.0, 12.0]])
    g = coverage.goal(PARAMS, 2.0, cell, np.zeros((1, 1, 2)), np.zeros((1, 1), bool),
                      np.zeros((1, 1), bool), SQUARE, None)
    assert g.goal.tolist() == [[0.0, 12.0]]
    assert g.at_goal.tolist() == [True]
    assert g.proposal.tolist() == [0]


def test_drones_that_meet_on_the_front_spread_evenly_by_lloyd_iteration() -> None:
    # Four drones start bunched on one edge; each decision every drone moves to its goal cell
    # (teleported there: the grid walk is the safety layer's business). They end a quarter of
    # the ring apart.
    pos = np.array([[0.0, 10.0], [0.0, 12.0], [0.0, 14.0], [0.0, 16.0]])
    n = len(pos)
    for _ in range(200):
        others = np.stack([np.delete(pos, i, axis=0) for i in range(n)])
        g = coverage.goal(PARAMS, 2.0, pos, others, np.ones((n, n - 1), bool),
                          np.zeros((n, n - 1), bool), SQUARE, None)
        pos = g.goal
    arcs = np.sort([arc(p) for p in pos])
    gaps = np.diff(np.concatenate([arcs, arcs[:1] + 160.0]))
    assert np.all(np.abs(gaps - 40.0) <= 4.0)  # even, to the grid and the lookahead


def test_the_goal_cell_prefers_a_cell_on_the_front() -> None:
    # A coarse grid (15 m) whose lattice misses the aim point: the goal is the cell nearest the
    # front near the aim, not the one nearest the aim.
    front = ring_segments([[(100.0, -500.0), (100.0, 500.0), (400.0, 500.0), (400.0, -500.0)]])
    cell = np.array([[91.0, 0.0]])  # 9 m south of the front; the lattice is 91 + 15 k
    g = coverage.goal(coverage.CoverageParams(lookahead_m=30.0), 15.0, cell,
                      np.zeros((1, 1, 2)), np.zeros((1, 1), bool), np.zeros((1, 1), bool),
                      front, None)
    assert g.goal[0, 0] == 106.0  # 6 m north of the front beats 9 m south of it


def test_an_exact_tie_is_broken_by_the_right_of_way() -> None:
    cell = np.array([[0.0, 20.0], [0.0, 20.0]])
    others = cell[::-1, None, :]
    first = np.array([[False], [True]])  # drone 1 yields to drone 0
    g = coverage.goal(PARAMS, 2.0, cell, others, np.ones((2, 1), bool), first, SQUARE, None)
    assert not np.array_equal(g.goal[0], g.goal[1])  # they leave in opposite directions


def test_a_collapsed_front_gives_no_stretch_and_the_proposal_is_to_hold() -> None:
    point = np.array([[[5.0, 5.0], [5.0, 5.0]]] * 3)  # every vertex in one place
    g = coverage.goal(PARAMS, 2.0, np.array([[0.0, 0.0]]), np.zeros((1, 1, 2)),
                      np.zeros((1, 1), bool), np.zeros((1, 1), bool), point, None)
    assert g.front_ok.tolist() == [False]
    assert g.proposal.tolist() == [0]
    assert g.at_goal.tolist() == [False]


def test_an_agent_on_its_way_gets_the_same_goal_beside_one_at_its_middle() -> None:
    # A batch equals its agents run one at a time: the cells searched around the middle for an
    # agent that has reached it must not move the window an agent on its way searches.
    params = coverage.CoverageParams(lookahead_m=4.0, search_cells=1, aim_weight=0.25,
                                     settle_span_steps=3)
    cells = np.array([[0.0, 12.0], [0.0, 10.0]])
    # Agent 0 knows of nobody (at its middle: final); agent 1 has a neighbour 2 m away, so its
    # stretch's middle is far along the ring (on its way).
    others = np.array([[[0.0, 0.0]], [[0.0, 12.0]]])
    known = np.array([[False], [True]])
    first = np.zeros((2, 1), bool)
    both = coverage.goal(params, 2.0, cells, others, known, first, SQUARE, None)
    assert both.final.tolist() == [True, False]  # the mix this is about
    for i in range(2):
        one = coverage.goal(params, 2.0, cells[i:i + 1], others[i:i + 1], known[i:i + 1],
                            first[i:i + 1], SQUARE, None)
        assert both.goal[i].tolist() == one.goal[0].tolist()
        assert both.proposal[i] == one.proposal[0]
        assert both.score[i].tolist() == one.score[0].tolist()


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def test_the_compiled_goal_equals_the_numpy_steps_bit_for_bit() -> None:
    rng = np.random.default_rng(3)
    two = np.concatenate([SQUARE, ring_segments([np.array([[0.0, 20.0], [3.0, 24.0],
                                                           [-2.0, 27.0]])])])
    collapsed = ring_segments([np.array([[1.0, 1.0], [1.0, 1.0], [1.0, 1.0]])])
    fronts = (SQUARE, two, collapsed)
    events = np.zeros(4, int)  # at the middle, at the goal, collapsed, moving
    for trial in range(150):
        segs = fronts[trial % 3]
        lo, hi = segs[:, 0].min(0) - 10.0, segs[:, 0].max(0) + 10.0
        b, k = int(rng.integers(1, 20)), int(rng.integers(0, 4))
        step = float(rng.choice([0.5, 1.0, 2.0]))
        cell = np.round(rng.uniform(lo, hi, (b, 2)) / step) * step
        if rng.random() < 0.5:  # near the front
            i, t = rng.integers(0, len(segs), b), rng.random((b, 1))
            near = segs[i, 0] + t * (segs[i, 1] - segs[i, 0]) + rng.normal(0, 2, (b, 2))
            cell = np.round(near / step) * step
        others = cell[rng.integers(0, b, (b, k))] + rng.integers(-2, 3, (b, k, 2)) * step
        if k and rng.random() < 0.3:
            others[:, 0] = cell  # exactly shared places: the right of way breaks the tie
        known, first = rng.random((b, k)) < 0.7, rng.random((b, k)) < 0.5
        offset = None if rng.random() < 0.5 else rng.normal(0, 1, (b, 2))
        previous = None
        if rng.random() < 0.7:
            previous = np.where(rng.random((b, 1)) < 0.5, np.nan,
                                cell + rng.integers(-3, 4, (b, 2)) * step)
        params = coverage.CoverageParams(
            lookahead_m=float(rng.choice([2.0, 4.0, 30.0])), search_cells=int(rng.choice([1, 2])),
            settle_span_steps=int(rng.choice([0, 3])), aim_weight=float(rng.choice([0.05, 0.25])))
        args = (params, step, cell, others, known, first, segs, offset, previous)
        ref, got = _goal_reference(*args), coverage.goal(*args)
        for name in ("proposal", "score", "goal", "at_goal", "front_ok", "final"):
            assert _same(getattr(got, name), getattr(ref, name)), (trial, name)
        events += [ref.final.sum(), ref.at_goal.sum(), (~ref.front_ok).sum(),
                   (ref.proposal != 0).sum()]
    assert (events > 0).all()


# The numpy expressions ``coverage.goal`` was before its steps became one compiled loop per
# agent (``companion.core.kernels._coverage_goal``): the reference it equals bit for bit.


def _project(px: np.ndarray, py: np.ndarray, rings: coverage.Rings,
             allowed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points (P, B) -> nearest segment, arc coordinate and distance, each (P, B).
    ``allowed`` (S, P, B) restricts the segments a point may project onto."""
    ax = rings.start[:, 0, None, None]
    ay = rings.start[:, 1, None, None]
    dx = rings.delta[:, 0, None, None]
    dy = rings.delta[:, 1, None, None]
    len2 = (rings.length * rings.length)[:, None, None]
    inv = np.divide(1.0, len2, out=np.zeros_like(len2), where=len2 > 0.0)
    rx = px[None] - ax
    ry = py[None] - ay
    t = np.clip((rx * dx + ry * dy) * inv, 0.0, 1.0)
    ex = rx - t * dx
    ey = ry - t * dy
    d2 = ex * ex + ey * ey  # (S, P, B)
    if allowed is not None:
        d2 = np.where(allowed, d2, np.inf)
    seg = np.argmin(d2, axis=0)
    pick = np.take_along_axis
    t_best = pick(t, seg[None], axis=0)[0]
    dist = np.sqrt(pick(d2, seg[None], axis=0)[0])
    arc = rings.arc0[seg] + t_best * rings.length[seg]
    return seg, arc, dist


def _point_at(arc: np.ndarray, ring: np.ndarray, rings: coverage.Rings) -> np.ndarray:
    """The point at arc coordinate ``arc`` (B,) of ring ``ring`` (B,), as (B, 2)."""
    inside = ((rings.ring[:, None] == ring[None, :])
              & (rings.arc0[:, None] <= arc[None, :])
              & (arc[None, :] < (rings.arc0 + rings.length)[:, None]))
    # The last segment of the ring takes an arc at (or rounded past) the ring's end.
    last = np.zeros(len(rings.ring), bool)
    last[:-1] = rings.ring[1:] != rings.ring[:-1]
    last[-1] = True
    inside |= (last[:, None] & (rings.ring[:, None] == ring[None, :])
               & ~inside.any(axis=0, keepdims=True))
    seg = np.argmax(inside, axis=0)
    length = rings.length[seg]
    t = np.clip(np.divide(arc - rings.arc0[seg], length, out=np.zeros_like(arc),
                          where=length > 0.0), 0.0, 1.0)
    out: np.ndarray = rings.start[seg] + t[:, None] * rings.delta[seg]
    return out


def _goal_reference(params: coverage.CoverageParams, step_m: float, cell: np.ndarray,
                    others: np.ndarray, others_known: np.ndarray, others_first: np.ndarray,
                    segments: np.ndarray, offset: np.ndarray | None,
                    previous: np.ndarray | None = None) -> coverage.CoverageGoal:
    """``coverage.goal`` as numpy expressions."""
    b = cell.shape[0]
    rings = coverage.rings_of(segments)
    shift = np.zeros((b, 2)) if offset is None else offset
    # Work in each agent's front frame: points minus its perceived shift.
    pts = np.concatenate([cell[:, None, :], others], axis=1) - shift[:, None, :]  # (B, 1+K, 2)
    px = np.ascontiguousarray(pts[:, :, 0].T)
    py = np.ascontiguousarray(pts[:, :, 1].T)
    seg_self, arc_self, _ = _project(px[:1], py[:1], rings)
    my_ring = rings.ring[seg_self[0]]  # (B,)
    same_ring = rings.ring[:, None, None] == my_ring[None, None, :]  # (S, 1, B)
    _, arc_all, _ = _project(px[1:], py[1:], rings,
                             np.broadcast_to(same_ring, (len(rings.ring), px.shape[0] - 1, b)))
    length = rings.ring_length[seg_self[0]]  # (B,)
    front_ok = length > coverage.MIN_RING_M
    safe_len = np.where(front_ok, length, 1.0)
    s_i = arc_self[0]
    known = np.ascontiguousarray(others_known.T)  # (K, B)
    ahead = np.mod(arc_all - s_i[None, :], safe_len[None, :])
    tie = ahead == 0.0
    ahead = np.where(tie & ~others_first.T, safe_len[None, :], ahead)
    behind = safe_len[None, :] - ahead
    nxt = np.where(known, ahead, np.inf).min(axis=0, initial=np.inf)
    prv = np.where(known, behind, np.inf).min(axis=0, initial=np.inf)
    nobody = ~known.any(axis=0)
    nxt = np.where(nobody, safe_len, nxt)
    prv = np.where(nobody, safe_len, prv)
    shift_arc = (nxt - prv) / 4.0  # from my place to the middle of my stretch
    step_arc = np.clip(shift_arc, -params.lookahead_m, params.lookahead_m)
    final = np.abs(shift_arc) <= params.lookahead_m
    aim_arc = np.mod(s_i + step_arc, safe_len)
    aim = _point_at(aim_arc, my_ring, rings) + shift  # (B, 2) back in the perceived frame

    # The goal cell. On the way: of the lattice cells around the aim, the one nearest the
    # front, then the aim. At the middle: cells along the front around it too (the nearest
    # lattice cells to points one step of arc apart, and their neighbours), because on a
    # coarse grid the cell nearest the front may be a few steps of arc off the middle and that
    # costs no coverage; the drone's own cell is kept unless another is clearly nearer.
    w = params.search_cells
    span = np.arange(-w, w + 1, dtype=np.float64) * step_m
    grid_n, grid_e = np.meshgrid(span, span, indexing="ij")
    offs = np.stack([grid_n.reshape(-1), grid_e.reshape(-1)], axis=1)  # (C, 2)
    along = np.arange(-params.settle_span_steps, params.settle_span_steps + 1) * step_m
    centres = [aim]
    aim_at = 0  # which of the centres is the aim
    if params.settle_span_steps and final.any():
        centres = [_point_at(np.mod(s_i + shift_arc + a, safe_len), my_ring, rings) + shift
                   if a else aim for a in along]
        aim_at = params.settle_span_steps
    cand = np.concatenate(
        [(cell + step_m * np.round((c - cell) / step_m))[None, :, :] + offs[:, None, :]
         for c in centres] + [cell[None]], axis=0)  # (C', B, 2), the own cell last
    cx = np.ascontiguousarray(cand[:, :, 0] - shift[None, :, 0])
    cy = np.ascontiguousarray(cand[:, :, 1] - shift[None, :, 1])
    d_front = distance_to_segments_pb(cx, cy, segments)  # (C', B)
    to_aim = np.sqrt(((cand - aim[None]) ** 2).sum(axis=-1))
    n_window = len(offs)
    # The window around the aim only, wherever it is in the list: the centres are only
    # spread where some agent of the batch is at the middle, and an agent on its way must
    # not see its goal change with that (a batch equals its agents run one at a time).
    slot = np.arange(len(cand))
    on_way = (slot >= aim_at * n_window) & (slot < (aim_at + 1) * n_window)
    travel = d_front + coverage.TRAVEL_AIM_WEIGHT * to_aim
    # On the way, the own cell is no goal: the aim is ahead, and staying would be a stop
    # short of the middle that never counts as having reached it.
    here = np.all(cand == cell[None], axis=-1)
    travel = np.where(here, np.inf, travel)
    settle = d_front + params.aim_weight * to_aim
    settle[-1] -= params.stay_bonus_steps * step_m  # the own cell
    score_c = np.where(final[None, :], settle, np.where(on_way[:, None], travel, np.inf))
    best = np.argmin(score_c, axis=0)
    goal_cell = cand[best, np.arange(b)]  # (B, 2)
    if previous is not None and np.isfinite(previous).any():
        had: np.ndarray = np.all(np.isfinite(previous), axis=1)
        prev = np.where(had[:, None], previous, cell)
        qx = np.ascontiguousarray((prev - shift)[None, :, 0])
        qy = np.ascontiguousarray((prev - shift)[None, :, 1])
        allowed = np.broadcast_to(same_ring, (len(rings.ring), 1, b))
        _, arc_prev, _ = _project(qx, qy, rings, allowed)
        middle = np.mod(s_i + shift_arc, safe_len)
        off = np.abs(np.mod(arc_prev[0] - middle + safe_len / 2.0, safe_len) - safe_len / 2.0)
        # Kept even where the drone's place has just jumped to the far side of a corner and
        # the middle looks out of reach: that is the swing this prevents.
        keep = had & (off <= params.settle_span_steps * step_m + params.lookahead_m)
        goal_cell = np.where(keep[:, None], prev, goal_cell)
        final = final | keep

    targets = cell[:, None, :] + step_m * UNIT_MOVES[None, :, :]  # (B, 5, 2)
    dist = np.sqrt(((targets - goal_cell[:, None, :]) ** 2).sum(axis=-1))
    score = -dist
    proposal = np.argmax(score, axis=1).astype(np.int8)  # ties: hold first
    at_goal = final & (proposal == 0) & front_ok
    # A collapsed front gives no stretch: propose holding (the safety layer still applies).
    proposal = np.where(front_ok, proposal, 0).astype(np.int8)
    score = np.where(front_ok[:, None], score, np.where(np.arange(5) == 0, 0.0, -1.0)[None])
    goal_cell = np.where(front_ok[:, None], goal_cell, cell)
    return coverage.CoverageGoal(proposal=proposal, score=score, goal=goal_cell, at_goal=at_goal,
                        front_ok=front_ok, final=final & front_ok)
