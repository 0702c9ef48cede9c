"""Which grid moves are admissible, and which one to fly (the safe variant), batched.

A move from the current cell ``p`` to ``p + a`` (one of the five actions, ``a = 0`` for hold)
is flown in a straight line during one decision period. Every perceived thing that could be hit
is an *item*: a disc whose centre moves uniformly by ``w`` during the move and whose radius
grows linearly from ``r0`` to ``r0 + g``:

- an obstacle track: centre its estimate, ``r0`` = collision radius + margin (+ how far it may
  have gone while unseen), ``g`` = how far it may go during the move (its speed bound times the
  horizon), ``w`` = 0; with an acceleration bound and a velocity, a second, tighter disc
  centred on the constant-velocity prediction (``w`` = velocity x horizon);
- another drone: centre where it is perceived, ``g`` = one grid step when it has the right of
  way over us (or we cannot tell), 0 when we have it over it (it yields to us: see below).

The *slack* of a move against an item is the smallest, over the move, of the distance between
the drone and the item's centre minus the item's radius; a move is admissible when its slack
against every item is >= 0 and its target lies inside the geofence (a box, so the whole
straight path does). The smallest of a moving point's distance to a moving point minus a
linearly growing radius is convex in time, so it has a closed form (``_min_gap``).

Right of way between drones. The drone that yields keeps ``collision radius + margin +
step`` from the other's perceived cell along its whole move; the one with the right of way
only keeps ``collision radius + margin`` from the yielder's cell. Two drones deciding at the
same moment then stay apart even when both move: at any time s of the move, |y(s) - h(s)| >=
|y(s) - h| - |h(s) - h| >= (R + s r) - s r = R. Two drones facing each other: the one with
the right of way goes, the other steps aside, so they neither both wait nor both go.

Choosing. The planner proposes an action and a score for each of the five; the proposal is
flown when admissible, else the best-scored admissible move, else (nothing admissible) the
move with the largest slack: the one that keeps farthest from what is predicted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.core import kernels
from companion.core.actions import UNIT_MOVES
from companion.core.geometry import FloatArray

BoolArray = NDArray[np.bool_]
ActionArray = NDArray[np.int8]

KEPT = 0  # the proposal was admissible and is flown
REPLACED = 1  # another admissible move is flown
FALLBACK = 2  # nothing admissible: the move of largest slack


@dataclass(frozen=True, slots=True)
class SafetyParams:
    """What the safety layer keeps clear of; built from the mission by
    ``companion.mission.safe_params`` (docs/safe-planner.md has the keys)."""

    collision_radius_m: float = 1.0
    margin_sigmas: float = 3.0  # k: the margin is k * sigma of the perception
    margin_m: float = 0.0  # a fixed margin on top
    obstacle_speed_m_s: float = 0.0  # the obstacles' speed bound
    obstacle_accel_m_s2: float | None = None  # None: unbounded (the velocity cannot help)
    horizon_s: float = 1.0  # how long a move lasts at most: one decision period
    drone_reach_m: float = 1.0  # how far another drone gets during one move: one step


def _min_gap(dn: FloatArray, de: FloatArray, vn: FloatArray, ve: FloatArray,
             grow: FloatArray) -> FloatArray:
    """min over s in [0, 1] of |d + s v| - s * grow, elementwise.

    d: the drone's offset from the item's centre at the start; v: their relative motion over
    the move; grow: how much the item's radius grows over it. Along v, with t the coordinate
    of the closest point, the gap is sqrt(t^2 + h^2) - kappa (t - t0) (kappa = grow / |v|):
    convex, stationary at t = kappa h / sqrt(1 - kappa^2) when kappa < 1, else decreasing.
    """
    speed = np.sqrt(vn * vn + ve * ve)
    moving = speed > 0.0
    inv = np.divide(1.0, speed, out=np.zeros_like(speed), where=moving)
    t0 = (dn * vn + de * ve) * inv
    h = np.abs(dn * ve - de * vn) * inv
    kappa = grow * inv
    slow = np.abs(kappa) < 1.0
    root = np.sqrt(np.where(slow, 1.0 - kappa * kappa, 1.0))
    # kappa >= 1: the disc grows as fast as the drone closes, the minimum is at the end;
    # kappa <= -1 (a disc shrinking that fast: ``Items.with_lag``), at the start.
    t_star = np.where(slow, kappa * h / root, np.where(kappa >= 1.0, np.inf, -np.inf))
    t = np.clip(t_star, t0, t0 + speed)
    along = np.sqrt(t * t + h * h) - kappa * (t - t0)
    # Not moving relative to the item: the radius changes linearly, so the gap is smallest
    # at the end when it grows, at the start when it shrinks.
    still = np.sqrt(dn * dn + de * de) - np.maximum(grow, 0.0)
    out: FloatArray = np.where(moving, along, still)
    return out


@dataclass(frozen=True, slots=True)
class Items:
    """J discs per agent, each (J, B): centre, its motion over the move, radius, growth."""

    north_m: FloatArray
    east_m: FloatArray
    move_north_m: FloatArray
    move_east_m: FloatArray
    radius_m: FloatArray
    grow_m: FloatArray
    valid: BoolArray

    def with_lag(self, lag_m: FloatArray) -> Items:
        """The items for a drone that starts the move ``lag_m`` (B,) away from its cell and
        ends it on the target: the real path is within (1 - s) lag of the straight one at the
        move's fraction s, so each disc starts ``lag_m`` wider and its growth is ``lag_m``
        less (it may shrink: the closed forms take a negative growth)."""
        lag = lag_m[None, :]
        return Items(self.north_m, self.east_m, self.move_north_m, self.move_east_m,
                     self.radius_m + lag, self.grow_m - lag, self.valid)

    def rows(self, start: int, stop: int | None) -> Items:
        """The items of rows ``start:stop``."""
        sl = slice(start, stop)
        return Items(self.north_m[sl], self.east_m[sl], self.move_north_m[sl],
                     self.move_east_m[sl], self.radius_m[sl], self.grow_m[sl], self.valid[sl])


def cleared_slack(position: FloatArray, step_m: float, north_m: FloatArray, east_m: FloatArray,
                  clear_m: FloatArray, keep_m: float | FloatArray) -> FloatArray:
    """(5, B): each action's slack against obstacles that do not move, proven by clear views.

    A clear view is a cell q from which no obstacle was within ``clear_m`` (C, B; NaN: no
    view). Every point x of the move lies within rho = max(|q - p|, |q - p'|) of q (a disc
    holds the segment between two of its points), so it keeps at least clear_m - rho from
    every obstacle, and the move's slack is at least clear_m - rho - keep_m (``keep_m``: the
    collision radius and the margins). The best view counts; -inf without one.
    """
    dn = north_m - position[None, :, 0]  # (C, B): the view's offset from the cell
    de = east_m - position[None, :, 1]
    from_cell = np.sqrt(dn * dn + de * de)
    out = np.empty((5, position.shape[0]))
    for a in range(5):
        tn = dn - step_m * UNIT_MOVES[a, 0]
        te = de - step_m * UNIT_MOVES[a, 1]
        rho = np.maximum(from_cell, np.sqrt(tn * tn + te * te))
        best = np.where(np.isnan(clear_m), -np.inf, clear_m - rho).max(axis=0, initial=-np.inf)
        out[a] = best - keep_m
    return out


def slack(position: FloatArray, step_m: float, items: Items) -> FloatArray:
    """(5, J, B): each action's slack against each item (inf for invalid items).

    position (B, 2): the current cell.
    """
    dn = position[None, :, 0] - items.north_m  # (J, B)
    de = position[None, :, 1] - items.east_m
    out = np.empty((5, *dn.shape))
    for a in range(5):
        vn = step_m * UNIT_MOVES[a, 0] - items.move_north_m
        ve = step_m * UNIT_MOVES[a, 1] - items.move_east_m
        out[a] = _min_gap(dn, de, vn, ve, items.grow_m) - items.radius_m
    out[:, ~items.valid] = np.inf
    return out


def still_slack(position: FloatArray, step_m: float, items: Items) -> FloatArray:
    """(5, B): each action's smallest slack over items whose centres do not move (``w`` = 0,
    every item but the constant-velocity discs): ``slack(...).min(axis=1)``, specialised to
    the axis-aligned moves of one step, where t0 and h are one offset component each.

    A compiled loop (``companion.core.kernels._still_gaps``, the closed form per item): with
    kappa = g / r, a move along an axis has t0 = the offset along it, h = the offset across,
    and t* = kappa h / sqrt(1 - kappa^2) when |kappa| < 1; a disc that grows as fast as the
    drone moves (kappa >= 1) leaves the minimum at the end of the move (t* = inf), one that
    shrinks that fast (``Items.with_lag``) at its start. Invalid items count as radius -inf.
    """
    return kernels.still_slack(position[:, 0], position[:, 1], items.north_m, items.east_m,
                               items.radius_m, items.grow_m, items.valid, step_m)


def inside_box(targets: FloatArray, lo: tuple[float, float],
               hi: tuple[float, float]) -> BoolArray:
    """(B, 5, 2) targets -> (B, 5): inside the axis-aligned geofence (edges included)."""
    n, e = targets[..., 0], targets[..., 1]
    out: BoolArray = (n >= lo[0]) & (n <= hi[0]) & (e >= lo[1]) & (e <= hi[1])
    return out


def escapable(position: FloatArray, step_m: float, items: Items) -> BoolArray:
    """(B, 5): after each action, whether some action of the next decision is still admissible
    against what may have come one move closer meanwhile (each disc grown by its reach).

    One admissible move can end where the next has no way out (two walkers closing in from
    both sides); the moves from which there is one are preferred (``choose``). Against things
    that do not move this is plain admissibility.
    """
    b = position.shape[0]
    return escapable_among(position, step_m, items, items.valid,
                           np.arange(b, dtype=np.intp), items.north_m.shape[0])


def escapable_among(position: FloatArray, step_m: float, items: Items, sel: BoolArray,
                    cols: NDArray[np.intp], n_rows: int) -> BoolArray:
    """(C, 5): ``escapable`` of the drones ``cols`` (of the B in ``position``) against the
    items ``sel`` (J, B) marks only, as if they had been gathered to the first rows of a
    (``n_rows``, C) array (each column's marked items, then its first unmarked ones as not
    valid): the same values without the gather. ``still_slack`` after each move, per drone
    (a compiled loop, ``companion.core.kernels._escapable``)."""
    return kernels.escapable(position[:, 0], position[:, 1], items.north_m, items.east_m,
                             items.radius_m, items.grow_m, sel, cols, n_rows, step_m,
                             UNIT_MOVES)


def choose(proposal: ActionArray, score: FloatArray, move_slack: FloatArray,
           allowed: BoolArray, preferred: BoolArray | None = None,
           fallback_ok: BoolArray | None = None) -> tuple[ActionArray, NDArray[np.int8]]:
    """The action to fly and how it was chosen (KEPT, REPLACED, FALLBACK), each (B,).

    proposal (B,); score, move_slack, allowed (B, 5) (allowed: the geofence). Ties go to the
    lower action number (hold first), as the paper's argmax. ``preferred`` (B, 5): among the
    admissible moves these come first (``escapable``): the proposal if it is one, else the
    best scored of them; only then the proposal or the best of the merely admissible.
    ``fallback_ok`` (B, 5): with nothing admissible, the widest move is taken among these when
    there are any (the moves clear of what does not move out of the way: ``safe_step``).
    """
    # A compiled loop per agent (``companion.core.kernels._choose``): admissible = allowed
    # and slack >= 0, comfortable = admissible and preferred; the proposal if comfortable,
    # else the best scored comfortable move, else the proposal if admissible, else the best
    # scored admissible move, else the widest of the moves inside the fence (of all moves
    # when the fence leaves none), among those ``fallback_ok`` marks when it marks any.
    return kernels.choose(proposal, score, move_slack, allowed,
                          allowed if preferred is None else preferred, fallback_ok)
