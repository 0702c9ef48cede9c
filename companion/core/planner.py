"""Q-learning with gamma = 0 and the S1/S2 Markov switch (eqs 6-9, Algorithm 1).

One decision per call for B agents at once. A decision is
1. finish the previous S2 move: its realised reward (phi at the new cell minus phi at the old
   one, both on the new observation) updates Q(a) by eq 7; DeltaQ (eq 8) moves p0 by eq 9;
   then the chain goes to S1 with probability p0 (= 1 - p1);
2. act in the current phase: S1 evaluates the four moves from the current cell, updates their
   Q, holds, resets p0 and stays in S1 with probability p0; S2 takes argmax Q (ties: hold, E,
   W, N, S) and moves one step r.
The caller supplies two uniforms per agent and decision (``u``): the planner owns no random
state, reads no clock and does no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from companion.core import kernels
from companion.core.actions import N_ACTIONS, UNIT_MOVES, Action
from companion.core.geometry import FloatArray
from companion.core.reward import Observation, RewardParams, potential_pb, take_rows

EXPLORE = 1  # S1
EXPLOIT = 2  # S2
NO_ACTION = -1

IntArray = NDArray[np.int8]


@dataclass(frozen=True, slots=True)
class PlannerParams:
    """Learning and phase-chain constants; defaults from docs/paper.md."""

    step_m: float = 1.0  # r
    alpha: float = 0.5
    p0: float = 0.2  # P11 at start and after each completed S1; steady-state P(S1)
    t1: float | None = None  # None: 0.05 * r
    t2: float | None = None  # None: -0.05 * r
    dp: float = 0.05
    adapt_p0: bool = True  # eq 9 on/off (off: the plain chain, for its steady-state test)
    reward: RewardParams = field(default_factory=RewardParams)
    #: "paper" (this module alone) or "safe" (behind companion.core.safe); the step itself is
    #: the same for both, so the paper's decisions do not depend on this field.
    variant: str = "paper"

    @property
    def t1_value(self) -> float:
        return 0.05 * self.step_m if self.t1 is None else self.t1

    @property
    def t2_value(self) -> float:
        return -0.05 * self.step_m if self.t2 is None else self.t2


@dataclass(frozen=True, slots=True)
class PlannerState:
    """Per-agent learning state. q: (B, 5); phase, pending: (B,); p0: (B,); prev: (B, 2)."""

    q: FloatArray
    phase: IntArray  # phase of the next decision: EXPLORE or EXPLOIT
    p0: FloatArray
    pending: IntArray  # S2 action whose reward is not yet realised, or NO_ACTION
    prev_position: FloatArray


@dataclass(frozen=True, slots=True)
class Decision:
    """One decision for B agents. action, phase: (B,); target: (B, 2); q: (B, 5); p0: (B,)."""

    action: IntArray
    phase: IntArray  # the phase this decision was taken in
    target: FloatArray
    q: FloatArray
    p0: FloatArray


def initial_state(params: PlannerParams, position: FloatArray, u: FloatArray) -> PlannerState:
    """Fresh state for B agents at ``position`` (B, 2); first phase S1 with probability p0.

    u: (B,) uniforms in [0, 1).
    """
    b = position.shape[0]
    phase = np.where(u < params.p0, EXPLORE, EXPLOIT).astype(np.int8)
    return PlannerState(
        q=np.zeros((b, N_ACTIONS)),
        phase=phase,
        p0=np.full(b, params.p0),
        pending=np.full(b, NO_ACTION, dtype=np.int8),
        prev_position=np.array(position, dtype=np.float64, copy=True),
    )


def eq9(p0: FloatArray, delta_q: FloatArray, params: PlannerParams) -> FloatArray:
    """Eq 9 with its clamp read as [0, 1]: DeltaQ >= T1 lowers p0, DeltaQ <= T2 raises it."""
    step = np.where(
        delta_q >= params.t1_value, -params.dp, np.where(delta_q <= params.t2_value, params.dp, 0.0)
    )
    out: FloatArray = np.clip(p0 + step, 0.0, 1.0)
    return out


def step(
    params: PlannerParams, state: PlannerState, obs: Observation, u: FloatArray
) -> tuple[PlannerState, Decision]:
    """One decision for every agent. u: (B, 2) uniforms in [0, 1)."""
    new_state, decision, _ = _step(params, state, obs, u, with_potential=False)
    return new_state, decision


def step_with_potential(
    params: PlannerParams, state: PlannerState, obs: Observation, u: FloatArray
) -> tuple[PlannerState, Decision, FloatArray]:
    """``step``, also returning phi (B, 6) at the five targets and the previous cell: the
    safe variant ranks the alternatives to a refused move by their reward on the newest
    observation (``companion.core.safe``)."""
    new_state, decision, phi = _step(params, state, obs, u, with_potential=True)
    assert phi is not None
    return new_state, decision, phi


#: For the pending action (NO_ACTION = -1 reads the last entry: an S1 hold), the index of the
#: target that is the cell the agent came from: HOLD -> HOLD, E <-> W, N <-> S.
_BACK = np.array([Action.HOLD, Action.WEST, Action.EAST, Action.SOUTH, Action.NORTH,
                  Action.HOLD], dtype=np.intp)


def _step(
    params: PlannerParams, state: PlannerState, obs: Observation, u: FloatArray,
    with_potential: bool,
) -> tuple[PlannerState, Decision, FloatArray | None]:
    pos = obs.position
    b = pos.shape[0]
    rows = np.arange(b)
    offsets = params.step_m * UNIT_MOVES  # (5, 2)
    # The five targets laid out (5, B), the layout the reward computes in.
    mx = pos[:, 0][None, :] + offsets[:, 0, None]
    my = pos[:, 1][None, :] + offsets[:, 1, None]
    # phi at the previous cell: after a grid move (or a hold) that cell is the move's
    # opposite target, coordinate for coordinate, so its phi is the one computed there. Only
    # an agent whose previous cell is not (a target clamped by the geofence, a cell off the
    # lattice where x + r - r != x, an observation that did not follow the target) needs a
    # sixth point. phi is a function of the point alone, so the values are the ones six
    # points for every agent would give.
    prev = state.prev_position
    back = _BACK[state.pending]  # the target that is the previous cell, if the grid holds
    missing = np.flatnonzero((mx[back, rows] != prev[:, 0]) | (my[back, rows] != prev[:, 1]))
    if missing.size * 8 > b:  # many: one evaluation of six points for everyone
        phi6 = potential_pb(np.concatenate([mx, prev[:, 0][None, :]]),
                            np.concatenate([my, prev[:, 1][None, :]]), obs, params.reward)
        phi_t, phi_prev = phi6[:5], phi6[5]
    else:
        phi_t = potential_pb(mx, my, obs, params.reward)  # (5, B)
        phi_prev = phi_t[back, rows]
        if missing.size:  # few: a sixth point for those agents only
            phi_prev[missing] = potential_pb(
                prev[missing, 0][None, :], prev[missing, 1][None, :], take_rows(obs, missing),
                params.reward)[0]

    # Steps 1 and 2 per agent, a compiled loop of the same arithmetic (companion.core.kernels):
    # 1. the previous S2 move's realised reward updates Q(a) (eq 7) and p0 (eqs 8-9), then the
    #    S2 -> S1 draw u[:, 0] < p0;
    # 2a. S1 updates the Q of the four moves from the current cell, holds, resets p0 and stays
    #    in S1 with probability p0 (u[:, 1]);
    # 2b. S2 takes argmax Q, the first maximum being the tie order hold, E, W, N, S.
    q = state.q.copy()
    p0 = state.p0.copy()
    phase = state.phase.copy()
    action = np.empty(b, np.int8)
    next_phase = np.empty(b, np.int8)
    pending = np.empty(b, np.int8)
    target = np.empty((b, 2))
    kernels.planner_update(
        q, p0, phase, np.ascontiguousarray(state.pending, dtype=np.int8),
        np.ascontiguousarray(phi_t), np.ascontiguousarray(phi_prev),
        np.ascontiguousarray(u, dtype=np.float64), np.ascontiguousarray(pos, dtype=np.float64),
        offsets, float(params.alpha), float(params.p0), float(params.t1_value),
        float(params.t2_value), float(params.dp), bool(params.adapt_p0), EXPLORE, EXPLOIT,
        NO_ACTION, int(Action.HOLD), action, next_phase, pending, target)
    new_state = PlannerState(
        q=q,
        phase=next_phase,
        p0=p0,
        pending=pending,
        prev_position=np.array(pos, dtype=np.float64, copy=True),
    )
    decision = Decision(action=action, phase=phase, target=target, q=q.copy(), p0=p0.copy())
    if not with_potential:
        return new_state, decision, None
    phi = np.empty((b, 6))
    phi[:, :5] = phi_t.T
    phi[:, 5] = phi_prev
    return new_state, decision, phi
