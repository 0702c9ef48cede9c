"""Eqs 6-9 and Algorithm 1: the Q update, the S1/S2 chain, eq 9, determinism, batching.

Rewards in the hand-computed tests come from f1 alone (one drone, no obstacles): with the fire
square north 0..10, east 0..10 and R_s = 2, a point at (-k, 5) is k m south of the front, so
f1 = -(k - 2); a step north gains +r, a step south loses r, east and west change nothing.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.core import (
    EXPLOIT,
    EXPLORE,
    NO_ACTION,
    Action,
    Observation,
    PlannerParams,
    PlannerState,
    RewardParams,
    eq9,
    initial_state,
    ring_segments,
    step,
)
from companion.core.streams import derive_keys, normal, uniform

SQUARE = [(0.0, 0.0), (0.0, 10.0), (10.0, 10.0), (10.0, 0.0)]
FRONT = ring_segments([SQUARE])
ALONE = RewardParams(safety_margin_m=2.0, n_team=1)


def lone_obs(position: np.ndarray | list[list[float]], front: np.ndarray = FRONT) -> Observation:
    pos = np.asarray(position, dtype=np.float64).reshape(-1, 2)
    b = pos.shape[0]
    return Observation(
        position=pos,
        obstacles=np.zeros((b, 0, 2)),
        obstacle_mask=np.zeros((b, 0), bool),
        drones=np.zeros((b, 0, 2)),
        drone_mask=np.zeros((b, 0), bool),
        front=front,
    )


def state(
    q: list[float] | list[list[float]],
    phase: int,
    position: list[float] | list[list[float]],
    p0: float = 0.2,
    pending: int = NO_ACTION,
) -> PlannerState:
    qa = np.atleast_2d(np.asarray(q, dtype=np.float64))
    b = qa.shape[0]
    return PlannerState(
        q=qa,
        phase=np.full(b, phase, np.int8),
        p0=np.full(b, p0),
        pending=np.full(b, pending, np.int8),
        prev_position=np.asarray(position, dtype=np.float64).reshape(b, 2).copy(),
    )


def u(first: float, second: float, b: int = 1) -> np.ndarray:
    return np.tile([first, second], (b, 1)).astype(np.float64)


# --- S1 ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(("alpha", "r"), [(0.5, 1.0), (0.3, 1.0), (0.25, 2.0)])
def test_s1_holds_and_updates_the_four_moves(alpha: float, r: float) -> None:
    params = PlannerParams(step_m=r, alpha=alpha, reward=ALONE)
    q0 = [0.1, 0.2, 0.3, 0.4, 0.5]
    s = state(q0, EXPLORE, [-5.0, 5.0])
    new, dec = step(params, s, lone_obs([[-5.0, 5.0]]), u(0.9, 0.9))
    # Rewards of the four moves from (-5, 5): E 0, W 0, N +r, S -r (f1 only).
    rewards = {Action.EAST: 0.0, Action.WEST: 0.0, Action.NORTH: r, Action.SOUTH: -r}
    expected = list(q0)
    for a, rew in rewards.items():
        expected[a] = (1 - alpha) * q0[a] + alpha * rew  # eq 7 with gamma = 0
    np.testing.assert_allclose(dec.q[0], expected, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(new.q, dec.q)
    assert dec.q[0, Action.HOLD] == 0.1  # hold is not explored
    assert dec.action[0] == Action.HOLD
    assert dec.phase[0] == EXPLORE
    np.testing.assert_array_equal(dec.target[0], [-5.0, 5.0])  # S1 does not move
    assert new.pending[0] == NO_ACTION  # nothing to realise after a hover


def test_s1_stays_with_probability_p0() -> None:
    params = PlannerParams(p0=0.2, reward=ALONE)
    s = state([0.0] * 5, EXPLORE, [-5.0, 5.0])
    stay, _ = step(params, s, lone_obs([[-5.0, 5.0]]), u(0.9, 0.19))
    leave, _ = step(params, s, lone_obs([[-5.0, 5.0]]), u(0.9, 0.21))
    assert stay.phase[0] == EXPLORE
    assert leave.phase[0] == EXPLOIT


def test_completed_s1_resets_p0() -> None:
    params = PlannerParams(p0=0.2, reward=ALONE)
    s = state([0.0] * 5, EXPLORE, [-5.0, 5.0], p0=0.65)
    new, dec = step(params, s, lone_obs([[-5.0, 5.0]]), u(0.9, 0.9))
    assert new.phase[0] == EXPLOIT
    assert new.p0[0] == 0.2
    assert dec.p0[0] == 0.2


# --- S2 ----------------------------------------------------------------------------------------


def test_s2_argmax_with_tie_order_hold_e_w_n_s() -> None:
    qs = [
        [0.0, 0.0, 0.0, 0.0, 0.0],  # all tied: hold
        [-1.0, 0.0, 0.0, 0.0, 0.0],  # E, W, N, S tied: east
        [-1.0, -1.0, 0.0, 0.0, 0.0],  # W, N, S tied: west
        [-1.0, -1.0, -1.0, 0.0, 0.0],  # N, S tied: north
        [-1.0, -1.0, -1.0, -1.0, 0.0],  # south
        [0.3, 0.3, 0.3, 0.3, 0.3],  # all tied, non-zero: hold
        [0.0, 0.5, 0.2, 0.9, 0.9],  # N and S tied at the top: north
        [0.0, 0.5, 0.7, 0.1, 0.2],  # plain maximum: west
    ]
    expected = [Action.HOLD, Action.EAST, Action.WEST, Action.NORTH, Action.SOUTH,
                Action.HOLD, Action.NORTH, Action.WEST]
    b = len(qs)
    pos = np.array([[-5.0, 5.0]] * b)
    params = PlannerParams(step_m=2.0, reward=ALONE)
    new, dec = step(params, state(qs, EXPLOIT, pos.tolist()), lone_obs(pos), u(0.0, 0.0, b))
    assert dec.action.tolist() == [int(a) for a in expected]
    assert np.all(dec.phase == EXPLOIT)
    # Each move is one step r = 2 m: east is +east, north is +north.
    steps = {Action.HOLD: (0, 0), Action.EAST: (0, 2), Action.WEST: (0, -2),
             Action.NORTH: (2, 0), Action.SOUTH: (-2, 0)}
    np.testing.assert_array_equal(dec.target, pos + np.array([steps[a] for a in expected]))
    np.testing.assert_array_equal(dec.q, np.array(qs))  # no reward realised yet
    assert new.pending.tolist() == dec.action.tolist()
    # No reward pending, so the S2 -> S1 draw is not taken even with u = 0.
    assert np.all(new.phase == EXPLOIT)


def test_realised_reward_updates_q_at_the_next_decision() -> None:
    params = PlannerParams(alpha=0.5, adapt_p0=False, reward=ALONE)
    s = state([0.0, 0.0, 0.0, 0.4, 0.0], EXPLOIT, [-5.0, 5.0])
    s, dec = step(params, s, lone_obs([[-5.0, 5.0]]), u(0.9, 0.9))
    assert dec.action[0] == Action.NORTH
    np.testing.assert_array_equal(dec.target[0], [-4.0, 5.0])
    # The drone reached (-4, 5): R = f1(-4, 5) - f1(-5, 5) = -(4 - 2) + (5 - 2) = 1.
    s2, dec2 = step(params, s, lone_obs([[-4.0, 5.0]]), u(0.9, 0.9))
    assert dec2.q[0, Action.NORTH] == pytest.approx(0.5 * 0.4 + 0.5 * 1.0, abs=1e-12)
    np.testing.assert_array_equal(np.delete(dec2.q[0], Action.NORTH), [0.0, 0.0, 0.0, 0.0])
    assert dec2.phase[0] == EXPLOIT
    assert dec2.action[0] == Action.NORTH
    np.testing.assert_array_equal(dec2.target[0], [-3.0, 5.0])
    # If it only got to (-4.5, 5), the realised reward is what happened: 0.5.
    _, dec3 = step(params, s, lone_obs([[-4.5, 5.0]]), u(0.9, 0.9))
    assert dec3.q[0, Action.NORTH] == pytest.approx(0.5 * 0.4 + 0.5 * 0.5, abs=1e-12)
    assert s2.p0[0] == 0.2  # eq 9 off


def test_s2_to_s1_then_explores_in_the_same_decision() -> None:
    params = PlannerParams(alpha=0.5, p0=0.2, adapt_p0=False, reward=ALONE)
    s = state([0.0, 0.0, 0.0, 0.4, 0.0], EXPLOIT, [-5.0, 5.0])
    s, _ = step(params, s, lone_obs([[-5.0, 5.0]]), u(0.9, 0.9))
    # u[0] = 0.1 < p0: back to S1. First the move's reward: Q(N) = 0.5*0.4 + 0.5*1 = 0.7;
    # then S1 from (-4, 5): N +1, S -1, E and W 0.
    new, dec = step(params, s, lone_obs([[-4.0, 5.0]]), u(0.1, 0.9))
    assert dec.phase[0] == EXPLORE
    assert dec.action[0] == Action.HOLD
    expected = [0.0, 0.0, 0.0, 0.5 * 0.7 + 0.5 * 1.0, 0.5 * 0.0 + 0.5 * -1.0]
    np.testing.assert_allclose(dec.q[0], expected, rtol=0, atol=1e-12)
    assert new.phase[0] == EXPLOIT  # u[1] = 0.9 >= p0: leaves S1 afterwards


# --- eq 9 ----------------------------------------------------------------------------------------


def test_eq9_thresholds_and_clamp() -> None:
    params = PlannerParams(step_m=1.0, dp=0.05)  # T1 = 0.05, T2 = -0.05
    p0 = np.array([0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.03, 0.98, 0.0, 1.0])
    dq = np.array([0.3, 0.05, 0.049, 0.0, -0.049, -0.05, 0.2, -0.2, 1.0, -1.0])
    expected = [
        0.5 - 0.05,  # DeltaQ >= T1 lowers p0
        0.5 - 0.05,  # DeltaQ == T1 lowers p0
        0.5,  # T2 < DeltaQ < T1: unchanged
        0.5,
        0.5,
        0.5 + 0.05,  # DeltaQ == T2 raises p0
        0.0,  # 0.03 - 0.05 clamps at 0
        1.0,  # 0.98 + 0.05 clamps at 1
        0.0,  # already 0: stays 0
        1.0,  # already 1: stays 1
    ]
    np.testing.assert_allclose(eq9(p0, dq, params), expected, rtol=0, atol=1e-12)


def test_eq9_default_thresholds_scale_with_the_step() -> None:
    assert PlannerParams().t1_value == pytest.approx(0.05)
    assert PlannerParams().t2_value == pytest.approx(-0.05)
    big = PlannerParams(step_m=4.0)
    assert big.t1_value == pytest.approx(0.05 * 4.0)
    assert big.t2_value == pytest.approx(-0.05 * 4.0)
    # With r = 4, DeltaQ = 0.1 is between the thresholds.
    np.testing.assert_allclose(eq9(np.array([0.5]), np.array([0.1]), big), [0.5])
    custom = PlannerParams(t1=0.5, t2=-0.01, dp=0.1)
    np.testing.assert_allclose(
        eq9(np.array([0.5, 0.5, 0.5]), np.array([0.4, 0.5, -0.01]), custom), [0.5, 0.4, 0.6]
    )


@pytest.mark.parametrize(
    ("q_north", "arrived", "expected_p0"),
    [
        # Q(N) 0.4, R 1: Q 0.7, DeltaQ +0.3 >= T1: p0 0.2 - 0.05.
        (0.4, -4.0, 0.2 - 0.05),
        # Q(N) 2.0, R 1: Q 1.5, DeltaQ -0.5 <= T2: p0 0.2 + 0.05.
        (2.0, -4.0, 0.2 + 0.05),
        # Q(N) 1.0, R 1.05 (arrived at -3.95): Q 1.025, DeltaQ +0.025: unchanged.
        (1.0, -3.95, 0.2),
    ],
)
def test_eq9_inside_the_planner(q_north: float, arrived: float, expected_p0: float) -> None:
    params = PlannerParams(alpha=0.5, p0=0.2, dp=0.05, reward=ALONE)
    s = state([0.0, 0.0, 0.0, q_north, 0.0], EXPLOIT, [-5.0, 5.0])
    s, _ = step(params, s, lone_obs([[-5.0, 5.0]]), u(0.99, 0.99))
    new, dec = step(params, s, lone_obs([[arrived, 5.0]]), u(0.99, 0.99))
    assert dec.p0[0] == pytest.approx(expected_p0, abs=1e-12)
    assert new.p0[0] == pytest.approx(expected_p0, abs=1e-12)
    # The lowered or raised p0 is the S2 -> S1 probability: a draw just below it goes to S1.
    _, dec_s1 = step(params, s, lone_obs([[arrived, 5.0]]), u(expected_p0 - 1e-9, 0.99))
    _, dec_s2 = step(params, s, lone_obs([[arrived, 5.0]]), u(expected_p0 + 1e-9, 0.99))
    assert dec_s1.phase[0] == EXPLORE
    assert dec_s2.phase[0] == EXPLOIT


# --- the chain's steady state -------------------------------------------------------------------


def _draws(keys: np.ndarray, t: int) -> np.ndarray:
    return np.stack([uniform(keys, t, 0), uniform(keys, t, 1)], axis=1)


@pytest.mark.parametrize("p0", [0.2, 0.35])
def test_steady_state_share_of_s1_is_p0(p0: float) -> None:
    """With p1 = 1 - p0 both rows of the chain are (p0, 1 - p0), so every decision's phase is
    an independent Bernoulli(p0) draw: over n = 1000 agents x 100 decisions = 10^5 the share
    of S1 has the binomial standard error sqrt(p0 (1 - p0) / n) (0.0013 for p0 = 0.2); we
    allow 5 of them."""
    agents, steps = 1000, 100
    params = PlannerParams(p0=p0, adapt_p0=False, reward=ALONE)
    keys = derive_keys(42, np.arange(agents))
    pos = np.column_stack([np.full(agents, -5.0), np.linspace(-20.0, 30.0, agents)])
    s = initial_state(params, pos, uniform(keys, 0, 7))
    phases = np.empty((steps, agents), np.int8)
    for t in range(steps):
        s, dec = step(params, s, lone_obs(pos), _draws(keys, t))
        phases[t] = dec.phase
        pos = dec.target  # ideal moves
    n = agents * steps
    se = math.sqrt(p0 * (1 - p0) / n)
    s1 = phases == EXPLORE
    assert abs(s1.mean() - p0) < 5 * se
    # Both transition probabilities into S1 are p0 (P11 = p0, P21 = 1 - p1 = p0).
    after_s1 = s1[1:][s1[:-1]]
    after_s2 = s1[1:][~s1[:-1]]
    assert abs(after_s1.mean() - p0) < 5 * math.sqrt(p0 * (1 - p0) / after_s1.size)
    assert abs(after_s2.mean() - p0) < 5 * math.sqrt(p0 * (1 - p0) / after_s2.size)
    # The first phase is S1 with probability p0 as well.
    assert abs(s1[0].mean() - p0) < 5 * math.sqrt(p0 * (1 - p0) / agents)


def test_initial_state() -> None:
    params = PlannerParams(p0=0.2)
    pos = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    s = initial_state(params, pos, np.array([0.1, 0.2, 0.9]))
    assert s.phase.tolist() == [EXPLORE, EXPLOIT, EXPLOIT]
    np.testing.assert_array_equal(s.q, np.zeros((3, 5)))
    np.testing.assert_array_equal(s.p0, [0.2, 0.2, 0.2])
    assert s.pending.tolist() == [NO_ACTION] * 3
    np.testing.assert_array_equal(s.prev_position, pos)
    pos[0, 0] = 99.0
    assert s.prev_position[0, 0] == 1.0  # the state owns its copy


# --- learning ------------------------------------------------------------------------------------


def test_a_lone_drone_learns_to_fly_north_to_the_fire() -> None:
    """50 independent lone drones at (0, 0), fire north 10..30 x east -10..10, R_s = 2: the
    zone starts 8 m north. Each must head north first, never step south before reaching the
    zone, reach it, and stay within one step of it afterwards."""
    fire = ring_segments([[(10.0, -10.0), (10.0, 10.0), (30.0, 10.0), (30.0, -10.0)]])
    agents = 50
    params = PlannerParams(reward=ALONE)
    keys = derive_keys(7, np.arange(agents))
    pos = np.zeros((agents, 2))
    s = initial_state(params, pos, uniform(keys, 0, 7))
    path = [pos]
    actions = []
    for t in range(200):
        s, dec = step(params, s, lone_obs(pos, fire), _draws(keys, t))
        actions.append(dec.action)
        pos = dec.target
        path.append(pos)
    north = np.array(path)[:, :, 0]  # (T + 1, agents)
    east = np.array(path)[:, :, 1]
    acts = np.array(actions)
    np.testing.assert_array_equal(east, 0.0)  # east-west moves never pay here
    for i in range(agents):
        moves = acts[:, i][acts[:, i] != Action.HOLD]
        assert moves[0] == Action.NORTH
        reached = int(np.argmax(north[:, i] >= 8.0))
        assert north[reached, i] >= 8.0, "never reached the safety zone"
        assert np.all(np.diff(north[: reached + 1, i]) >= 0), "stepped south before the zone"
        # Zone: north 8..12 (within 2 m of the edge at 10). One step r = 1 either side.
        assert np.all((north[reached:, i] >= 7.0) & (north[reached:, i] <= 13.0))


# --- determinism and batching ------------------------------------------------------------------

B_EQ, T_EQ, M_EQ, K_EQ = 1000, 12, 4, 2


def _world(agent: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-agent obstacles, their masks, drones and masks: functions of the agent index only."""
    k = derive_keys(99, agent)
    obstacles = np.stack(
        [np.stack([3.0 * normal(k, m, 0) - 4.0, 3.0 * normal(k, m, 1) + 5.0], -1)
         for m in range(M_EQ)], axis=1)
    n_obs = (uniform(k, 50, 0) * (M_EQ + 1)).astype(int)  # 0..M real obstacles
    obstacle_mask = np.arange(M_EQ)[None, :] < n_obs[:, None]
    drones = np.stack(
        [np.stack([2.0 * normal(k, 60 + j, 0) - 6.0, 2.0 * normal(k, 60 + j, 1) + 5.0], -1)
         for j in range(K_EQ)], axis=1)
    drone_mask = uniform(k, 70, 0)[:, None] < np.array([[0.9, 0.5]])
    return obstacles, obstacle_mask, drones, drone_mask


def _rollout(agent: np.ndarray, params: PlannerParams, seed: int) -> list[tuple[np.ndarray, ...]]:
    keys = derive_keys(seed, agent)
    obstacles, omask, drones, dmask = _world(agent)
    pos = np.stack([-8.0 + uniform(keys, 1000, 0) * 4.0, uniform(keys, 1000, 1) * 10.0], -1)
    s = initial_state(params, pos, uniform(keys, 0, 7))
    out = []
    for t in range(T_EQ):
        # Per-step perception noise on everything, from the agent's own streams.
        noise = 0.3 * np.stack([normal(keys, 2000 + t, 0), normal(keys, 2000 + t, 1)], -1)
        obs = Observation(
            position=pos,
            obstacles=obstacles + noise[:, None, :],
            obstacle_mask=omask,
            drones=drones - noise[:, None, :],
            drone_mask=dmask,
            front=FRONT,
            front_offset=0.5 * noise,
        )
        s, dec = step(params, s, obs, _draws(keys, t))
        out.append((dec.action, dec.phase, dec.target, dec.q, dec.p0))
        # The vehicle lands near the target, not exactly on it.
        pos = dec.target + 0.05 * np.stack([normal(keys, 3000 + t, 0),
                                            normal(keys, 3000 + t, 1)], -1)
    return out


PARAMS_EQ = PlannerParams(
    p0=0.3, reward=RewardParams(case="II", sensing_range_m=3.0, n_team=K_EQ + 1)
)


def test_seeded_determinism() -> None:
    agents = np.arange(200)
    a = _rollout(agents, PARAMS_EQ, seed=5)
    b = _rollout(agents, PARAMS_EQ, seed=5)
    for da, db in zip(a, b, strict=True):
        for x, y in zip(da, db, strict=True):
            assert np.array_equal(x, y)
    c = _rollout(agents, PARAMS_EQ, seed=6)
    assert any(not np.array_equal(da[0], dc[0]) for da, dc in zip(a, c, strict=True))


@pytest.mark.slow  # 1000 single runs: in make test, not in make check
@pytest.mark.parametrize("case", ["I", "II"])
def test_batch_of_1000_equals_1000_runs_of_one(case: str) -> None:
    params = PlannerParams(
        p0=0.3, reward=RewardParams(case=case, sensing_range_m=3.0, n_team=K_EQ + 1)
    )
    agents = np.arange(B_EQ)  # all 1000, in both cases
    batch = _rollout(agents, params, seed=11)
    # The rollout exercises both phases, moves and realised rewards.
    phases = np.array([d[1] for d in batch])
    actions = np.array([d[0] for d in batch])
    assert (phases == EXPLORE).any()
    assert (phases == EXPLOIT).any()
    assert (actions != Action.HOLD).any()
    for i, agent in enumerate(agents):
        single = _rollout(np.array([agent]), params, seed=11)
        for t in range(T_EQ):
            for x_batch, x_single in zip(batch[t], single[t], strict=True):
                assert np.array_equal(x_batch[i : i + 1], x_single), (agent, t)
