"""companion.core.coverage: the message-free split of the front and the goal cell."""

from __future__ import annotations

import numpy as np

from companion.core import coverage, ring_segments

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
