"""``[safe] obstacle_term = "depth"``: what the safe variant's planner learns from one look
beside an obstacle is bounded by a step's worth; with eq 4's f2 (the paper's, the default)
it fills Q for dozens of decisions (docs/safe-planner.md, "The obstacle term")."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from companion.core.actions import Action
from companion.core.planner import EXPLORE
from companion.core.reward import Observation
from companion.core.safe import SafeInputs, initial_safe_state, safe_step
from companion.mission import load, safe_params
from sim_vehicle import world

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


def _one_look(term: str) -> np.ndarray:
    """GOODSON's uav3 where the sensors fleet first saw a mast (README): an S1 decision at
    (150, 35) with the disc at (161.7, 42.1), 13.7 m away, inside R_o = 20 m. Q after it."""
    mission = load(MISSIONS / "goodson.toml")
    params = mission.planner
    sp = dataclasses.replace(safe_params(mission), obstacle_term=term)
    cell = np.array([[150.0, 35.0]])
    state = initial_safe_state(params, sp, cell, np.array([0.0]), 0)  # u < p0: S1 first
    assert state.planner.phase[0] == EXPLORE
    obs = Observation(position=cell, obstacles=np.array([[[161.7, 42.1]]]),
                      obstacle_mask=np.ones((1, 1), bool), drones=np.zeros((1, 0, 2)),
                      drone_mask=np.zeros((1, 0), bool), front=world.fire_segments(mission, 0.0))
    inputs = SafeInputs(sigma_m=np.array([0.05]), dt_s=np.array([mission.decision_period_s]),
                        right_of_way=np.zeros((1, 0), bool), allowed=np.ones((1, 5), bool),
                        anonymous=np.zeros((1, 0, 2)), anonymous_mask=np.zeros((1, 0), bool))
    _, dec = safe_step(params, sp, state, obs, inputs, np.array([[0.9, 0.9]]))
    return dec.q[0]


def test_with_the_papers_term_one_look_beside_a_mast_fills_q() -> None:
    q = _one_look("paper")
    assert q[Action.NORTH] < -10_000.0  # north to 7.8 m of the centre: about -e^12 / 2


def test_with_the_depth_term_a_look_learns_at_most_a_step_and_still_steers() -> None:
    mission = load(MISSIONS / "goodson.toml")
    assert mission.safe.obstacle_term == "depth"  # goodson flies it
    q = _one_look("depth")
    r = mission.step_m
    # Q = alpha R, |R| within one step of progress plus one step of depth (the team's 1 more)
    assert np.all(np.abs(q) <= 0.5 * (2.0 * r + 1.0))
    # A metre deeper inside R_o costs what a metre nearer the zone gains: north (7.8 m from
    # the centre, which the safety layer refuses) gains 15 m for 5.9 m of depth; of the
    # sideways moves the one away from the mast (west, out of R_o) beats the one along it
    # (east, 14.1 m); back south loses the most.
    assert q[Action.EAST] < q[Action.WEST] < q[Action.NORTH]
    assert q[Action.SOUTH] == q.min()
