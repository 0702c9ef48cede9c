"""Spreading a team along the fire front without messages (the safe variant), batched.

Each drone places itself and every other drone it knows of on the front by arc length (the
nearest point of the ring nearest to it), and takes the stretch of that ring between the
midpoints to its two neighbours along the ring (a one-dimensional Voronoi split: the part of
the front nearer to it, by arc, than to any drone it knows of). It heads for the middle of its
stretch: every drone doing so is Lloyd's iteration on the ring, which converges to an even
spread. A drone that knows of nobody keeps its own place. The way there follows the front:
the drone aims at the point of its ring at most ``lookahead_m`` of arc ahead, so it goes
around a concave front instead of across the fire.

On the grid, the aim is a lattice cell: of the cells within ``search_cells`` steps of the
cell nearest the aim point (and, once the aim is the middle itself, of those near points of
the front up to ``settle_span_steps`` steps of arc either side of it), the one nearest the
front, then the aim, because a drone watches the front best from right above it and a coarse
grid may have no cell near the middle itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.core import kernels
from companion.core.actions import UNIT_MOVES
from companion.core.geometry import FloatArray

BoolArray = NDArray[np.bool_]

#: A ring shorter than this (metres) cannot be split: the front has collapsed.
MIN_RING_M = 1e-6


#: On the way along the front: distance to the aim point against distance to the front.
TRAVEL_AIM_WEIGHT = 0.25


@dataclass(frozen=True, slots=True)
class CoverageParams:
    lookahead_m: float = 2.0  # arc aimed at per decision, ahead of the drone's place
    search_cells: int = 1  # cells around the aim point considered as the goal cell
    settle_span_steps: int = 3  # at the middle: candidates this many steps of arc either side
    aim_weight: float = 0.05  # at the middle: distance to it against distance to the front
    stay_bonus_steps: float = 0.1  # the own cell needs another this much nearer to leave it


@dataclass(frozen=True, slots=True)
class Rings:
    """Arc-length bookkeeping of a front's segments (S, 2, 2) as ``ring_segments`` lays them
    out: consecutive segments of one ring, each ring closed."""

    start: FloatArray  # (S, 2)
    delta: FloatArray  # (S, 2)
    length: FloatArray  # (S,)
    arc0: FloatArray  # (S,) arc coordinate of each segment's start within its ring
    ring: NDArray[np.intp]  # (S,) ring of each segment
    ring_length: FloatArray  # (S,) length of the segment's ring


def rings_of(segments: FloatArray) -> Rings:
    """Ring structure of shared segments (S, 2, 2): a new ring starts wherever a segment does
    not begin at the previous one's end."""
    start = segments[:, 0, :]
    end = segments[:, 1, :]
    delta = end - start
    length = np.sqrt((delta * delta).sum(axis=1))
    new_ring = np.ones(len(segments), bool)
    new_ring[1:] = np.any(start[1:] != end[:-1], axis=1)
    ring = np.cumsum(new_ring) - 1
    arc0 = np.empty(len(segments))
    totals = np.zeros(int(ring[-1]) + 1 if len(ring) else 0)
    for s in range(len(segments)):
        arc0[s] = totals[ring[s]]
        totals[ring[s]] += length[s]
    return Rings(start=start, delta=delta, length=length, arc0=arc0, ring=ring,
                 ring_length=totals[ring])


@dataclass(frozen=True, slots=True)
class CoverageGoal:
    """Per agent (B,): the proposed action, the score of each action (B, 5), the goal cell
    (B, 2), whether the drone is at its goal (the aim is the middle itself and the goal cell
    is its cell), and whether the front was usable (a collapsed front cannot be split)."""

    proposal: NDArray[np.int8]
    score: FloatArray
    goal: FloatArray
    at_goal: BoolArray
    front_ok: BoolArray
    final: BoolArray  # the aim is the middle of the stretch itself


def goal(params: CoverageParams, step_m: float, cell: FloatArray, others: FloatArray,
         others_known: BoolArray, others_first: BoolArray, segments: FloatArray,
         offset: FloatArray | None, previous: FloatArray | None = None) -> CoverageGoal:
    """Where each drone goes to spread along the front.

    cell (B, 2); others (B, K, 2) the other drones as last known, others_known (B, K);
    others_first (B, K): at an exactly shared place, whether the other counts as ahead (a
    deterministic tie-break by right of way). segments (S, 2, 2) the front, shared; offset
    (B, 2) each agent's perceived shift of it, or None. previous (B, 2): the goal cell chosen
    at the middle last time (NaN: none); it is kept while it stays within the settle span of
    the middle, because the drone's own place on the front jumps where it passes a corner and
    the middle with it, and a fresh choice each decision can then swing between two cells.
    """
    # A compiled loop per agent (``companion.core.kernels._coverage_goal``) of these steps.
    # Each agent works in its front frame (points minus its perceived shift): its own place
    # on the front is the nearest point of the nearest segment (np.clip of the projection),
    # its ring the one of that segment; the others' places are their nearest points on that
    # ring. Of the known others, the arc ahead (np.mod by the ring's length; an exactly
    # shared place counts as a whole ring ahead unless the other goes first) and behind; the
    # stretch's middle is (next - previous) / 4 of arc away (a ring of nobody else: its own
    # place), the aim at most ``lookahead_m`` of arc towards it, back in the perceived frame.
    b = cell.shape[0]
    rings = rings_of(segments)
    shift = np.zeros((b, 2)) if offset is None else offset
    last = np.zeros(len(rings.ring), bool)
    last[:-1] = rings.ring[1:] != rings.ring[:-1]
    last[-1] = True
    # The segments as ``geometry.distance_to_segments_pb`` lays out a shared front.
    ax, ay = segments[:, 0, 0], segments[:, 0, 1]
    abx, aby = segments[:, 1, 0] - ax, segments[:, 1, 1] - ay
    len2 = abx * abx + aby * aby
    inv_len2 = np.divide(1.0, len2, out=np.zeros_like(len2), where=len2 > 0.0)
    # The goal cell. On the way: of the lattice cells around the aim (the nearest lattice
    # cell to it, cell + step round((aim - cell) / step), and its neighbours within
    # ``search_cells``), the one nearest the front, then the aim (distance to the front plus
    # ``TRAVEL_AIM_WEIGHT`` times that to the aim; the own cell is no goal: the aim is ahead,
    # and staying would be a stop short of the middle that never counts as having reached
    # it). At the middle: cells along the front around it too (around the points up to
    # ``settle_span_steps`` steps of arc either side), because on a coarse grid the cell
    # nearest the front may be a few steps of arc off the middle and that costs no coverage;
    # scored by distance to the front plus ``aim_weight`` times that to the middle, the own
    # cell ``stay_bonus_steps`` steps better. The centres are only spread where some agent of
    # the batch is at the middle, and an agent on its way scores only the window around its
    # aim, so that its goal does not change with that (a batch equals its agents run one at
    # a time). A previous goal is kept where it is within the settle span (plus the
    # lookahead) of arc from the middle. The proposal: the move whose target is nearest the
    # goal cell (ties: hold first); a collapsed front proposes holding.
    w = params.search_cells
    span = np.arange(-w, w + 1, dtype=np.float64) * step_m
    grid_n, grid_e = np.meshgrid(span, span, indexing="ij")
    offs = np.stack([grid_n.reshape(-1), grid_e.reshape(-1)], axis=1)  # (C, 2)
    along = np.arange(-params.settle_span_steps, params.settle_span_steps + 1) * step_m
    prev = np.full((b, 2), np.nan) if previous is None else previous
    proposal = np.empty(b, np.int8)
    score = np.empty((b, 5))
    goal_cell = np.empty((b, 2))
    at_goal = np.empty(b, bool)
    front_ok = np.empty(b, bool)
    final = np.empty(b, bool)
    c = np.ascontiguousarray
    kernels.coverage_goal(
        c(cell, np.float64), c(others, np.float64), c(others_known, np.bool_),
        c(others_first, np.bool_), c(shift, np.float64), c(prev, np.float64),
        c(rings.start), c(rings.delta), c(rings.length), c(rings.arc0),
        c(rings.ring, np.intp), c(rings.ring_length), last, c(ax), c(ay), c(abx), c(aby),
        c(inv_len2), offs, c(along, np.float64), float(step_m), float(params.lookahead_m),
        int(params.settle_span_steps), float(params.aim_weight), TRAVEL_AIM_WEIGHT,
        float(params.stay_bonus_steps * step_m),
        float(params.settle_span_steps * step_m + params.lookahead_m), MIN_RING_M,
        UNIT_MOVES, proposal, score, goal_cell, at_goal, front_ok, final)
    return CoverageGoal(proposal=proposal, score=score, goal=goal_cell, at_goal=at_goal,
                        front_ok=front_ok, final=final)
