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

from companion.core.actions import UNIT_MOVES
from companion.core.geometry import FloatArray, distance_to_segments_pb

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


def _project(px: FloatArray, py: FloatArray, rings: Rings,
             allowed: BoolArray | None = None) -> tuple[NDArray[np.intp], FloatArray, FloatArray]:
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


def _point_at(arc: FloatArray, ring: NDArray[np.intp], rings: Rings) -> FloatArray:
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
    out: FloatArray = rings.start[seg] + t[:, None] * rings.delta[seg]
    return out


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
    b = cell.shape[0]
    rings = rings_of(segments)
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
    front_ok = length > MIN_RING_M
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
    travel = d_front + TRAVEL_AIM_WEIGHT * to_aim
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
        had: BoolArray = np.all(np.isfinite(previous), axis=1)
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
    return CoverageGoal(proposal=proposal, score=score, goal=goal_cell, at_goal=at_goal,
                        front_ok=front_ok, final=final & front_ok)
