"""Benchmarks: ``make bench`` = ``python -m tools.bench``. Prints a (name, value, unit) table.

- planner drone-decisions per second (``companion.core.step`` alone, on fixed observations
  of the fig2 scene) at batch 1 and at batch 1000, per second of wall time and per second of
  this process's CPU time (the figure a shared machine disturbs least); at batch 1000 also
  with the drones flying their decisions (``planner_rate(follow=True)``), and the same of the
  safe variant (``companion.core.safe.safe_step``);
- the full Fig 5 sweep (51 levels x 10 reps x 100 episodes, 2 drones, case I) batched as
  ``tools.sweep`` runs it, wall time and CPU time;
- the same sweep one episode at a time (batch 1): measured on a subset of episodes spread
  over all levels and extrapolated (the row name says so), and the ratio of the two;
- the full Fig 5 sweep flown by the safe variant, batched, wall time and CPU time;
- the rows of ``tools.bench_mock.run()``, ``tools.bench_companion.run()``,
  ``tools.fleet_bench.run()`` (the largest fleet flown in real time),
  ``tools.bench_sensors.run()`` (observation assembly from the sensor sources),
  ``tools.bench_sim_sensors.run()`` (the world's simulated sensors, CPU per call) and
  ``tools.bench_study.run()`` (a study on 2 workers against 1) when they exist.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import time
from collections.abc import Callable, Sequence

import numpy as np

from companion.core import Observation, initial_state, step
from companion.core.actions import UNIT_MOVES
from companion.core.safe import SafeInputs, initial_safe_state, safe_step
from companion.core.safety import inside_box
from companion.mission import Mission, load, safe_params
from sim_vehicle import episodes, world
from tools import sweep
from tools._runtime import tune_allocator

Row = tuple[str, float | str, str]
MISSION = "missions/fig2.toml"
OTHER_BENCHES = ("tools.bench_mock", "tools.bench_companion", "tools.fleet_bench",
                 "tools.bench_sensors", "tools.bench_sim_sensors", "tools.bench_study")


def _observation(mission: Mission, b: int) -> Observation:
    """Fixed observations for ``b`` agents: the fig2 scene at t = 0 with sigma^2 = 2 noise."""
    n = len(mission.drones)
    e = -(-b // n)
    ids = np.arange(e, dtype=np.int64)
    obstacles = world.obstacle_layout(mission, ids)
    starts = np.asarray([d.start for d in mission.drones], dtype=np.float64)
    pos = np.broadcast_to(starts, (e, n, 2)).copy()
    noise = world.noise_draws(mission, ids, obstacles.shape[1], np.full(e, np.sqrt(2.0)), 0)
    obs = world.observe(pos, obstacles, world.fire_segments(mission, 0.0), noise)
    assert obs.front_offset is not None
    return Observation(
        position=obs.position[:b].copy(), obstacles=obs.obstacles[:b].copy(),
        obstacle_mask=obs.obstacle_mask[:b].copy(), drones=obs.drones[:b].copy(),
        drone_mask=obs.drone_mask[:b].copy(), front=obs.front,
        front_offset=obs.front_offset[:b].copy(),
    )


def planner_rate(
    mission: Mission, b: int, budget_s: float = 1.0, clock: Callable[[], float] = time.perf_counter,
    follow: bool = False,
) -> float:
    """Drone-decisions per second of ``companion.core.step`` at batch ``b``; per second of
    ``clock``: wall time by default, ``time.process_time`` for this process's CPU time (what a
    shared machine disturbs least).

    ``follow``: each decision's targets become the next observation's positions (the drones
    fly their decisions, as in the engine and in flight; obstacles and front stay fixed). Else
    the positions stay those of t = 0 while the state moves on, so every agent whose pending
    move left its cell also needs phi at a sixth point, its previous cell (about a quarter of
    them here): the figure this bench gave before."""
    params = mission.planner
    obs = _observation(mission, b)
    rng = np.random.default_rng(0)
    u_all = rng.random((64, b, 2))
    state = initial_state(params, obs.position, rng.random(b))

    def one(k: int) -> None:
        nonlocal state, obs
        state, decision = step(params, state, obs, u_all[k % 64])
        if follow:
            obs = dataclasses.replace(obs, position=decision.target)

    for k in range(5):  # warm-up
        one(k)
    calls = 0
    t0 = clock()
    while True:
        for _ in range(16):
            one(calls)
            calls += 1
        elapsed = clock() - t0
        if elapsed >= budget_s:
            return b * calls / elapsed


def safe_rate(mission: Mission, b: int, budget_s: float = 1.0,
              clock: Callable[[], float] = time.perf_counter) -> float:
    """Drone-decisions per second of the safe variant (``companion.core.safe.safe_step``:
    tracking, the paper's step, the safety layer) on the same fixed observations, the team
    slots filled, the geofence tested; per second of ``clock`` as ``planner_rate``."""
    params = mission.planner
    sp = safe_params(mission)
    obs = _observation(mission, b)
    rng = np.random.default_rng(0)
    u_all = rng.random((64, b, 2))
    n = len(mission.drones)
    sysid = np.asarray([d.system_id for d in mission.drones])
    others = world.others_index(n)
    right = np.resize(sysid[others] < sysid[:, None], (b, n - 1))
    targets = obs.position[:, None, :] + mission.step_m * UNIT_MOVES[None]
    inputs = SafeInputs(
        sigma_m=np.full(b, np.sqrt(2.0)), dt_s=np.full(b, mission.decision_period_s),
        right_of_way=right, allowed=inside_box(targets, mission.geofence.min_ne,
                                               mission.geofence.max_ne),
        anonymous=np.zeros((b, 0, 2)), anonymous_mask=np.zeros((b, 0), bool))
    state = initial_safe_state(params, sp, obs.position, rng.random(b), n - 1)
    for k in range(5):  # warm-up (and the tracks take their first points)
        state, _ = safe_step(params, sp, state, obs, inputs, u_all[k])
    calls = 0
    t0 = clock()
    while True:
        for _ in range(16):
            state, _ = safe_step(params, sp, state, obs, inputs, u_all[calls % 64])
            calls += 1
        elapsed = clock() - t0
        if elapsed >= budget_s:
            return b * calls / elapsed


def safe_sweep_rows(mission: Mission) -> list[Row]:
    """The full Fig 5 sweep flown by the safe variant, batched as ``tools.sweep`` runs it:
    wall time and this process's CPU time."""
    levels = sweep.parse_levels("0:100:2")
    cpu0 = time.process_time()
    result = sweep.run_sweep(mission, levels, 10, 100, "I", progress=False, variant="safe")
    cpu = time.process_time() - cpu0
    return [(f"Fig 5 sweep, safe variant, batched ({levels.size * 1000} episodes)",
             result.wall_s, "s"),
            ("Fig 5 sweep, safe variant, batched, CPU time of this process", cpu, "s")]


def sweep_rows(mission: Mission, subset: int) -> list[Row]:
    """The full Fig 5 sweep batched, and a subset of it one episode at a time."""
    levels = sweep.parse_levels("0:100:2")
    reps, n_ep = 10, 100
    cpu0 = time.process_time()
    result = sweep.run_sweep(mission, levels, reps, n_ep, "I", progress=False)
    batched_cpu = time.process_time() - cpu0
    batched = result.wall_s
    total = levels.size * reps * n_ep

    ids = sweep.episode_ids(levels.size, reps, n_ep).reshape(-1)
    variance = np.repeat(levels, reps * n_ep)
    pick = np.linspace(0, total - 1, subset).round().astype(np.int64)
    same = True
    t0 = time.perf_counter()
    for k in pick:
        res = episodes.run(mission, ids[k:k + 1], variance_m2=variance[k:k + 1], case="I")
        lvl, rest = divmod(int(k), reps * n_ep)
        rep, ep = divmod(rest, n_ep)
        same &= bool(np.array_equal(res.collided[0], result.collided[lvl, rep, ep]))
    single = (time.perf_counter() - t0) * total / subset
    return [
        (f"Fig 5 sweep, batched ({total} episodes, {len(mission.drones)} drones)", batched, "s"),
        ("Fig 5 sweep, batched, CPU time of this process", batched_cpu, "s"),
        (f"Fig 5 sweep, batch 1 (extrapolated from {subset} episodes)", single, "s"),
        ("batch-1 / batched wall time", single / batched, "x"),
        (f"batch-1 subset equals the batched outcomes ({subset} episodes)",
         "yes" if same else "NO", ""),
    ]


def other_rows() -> list[Row]:
    rows: list[Row] = []
    for name in OTHER_BENCHES:
        try:
            module = importlib.import_module(name)
        except ImportError as exc:
            rows.append((f"{name}.run", "skipped", f"not importable: {exc}"))
            continue
        try:
            rows.extend((str(a), b, str(c)) for a, b, c in module.run())
        except Exception as exc:  # a colleague's bench failing must not hide ours
            rows.append((f"{name}.run", "failed", f"{type(exc).__name__}: {exc}"))
    return rows


def _fmt(value: float | str) -> str:
    if isinstance(value, str):
        return value
    if abs(value) >= 1000:
        return f"{value:,.0f}"
    return f"{value:.3g}" if abs(value) < 10 else f"{value:.1f}"


def print_table(rows: Sequence[Row]) -> None:
    width = max(len(r[0]) for r in rows)
    vwidth = max(len(_fmt(r[1])) for r in rows)
    print(f"{'name':<{width}}  {'value':>{vwidth}}  unit")
    for name, value, unit in rows:
        print(f"{name:<{width}}  {_fmt(value):>{vwidth}}  {unit}")


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.bench", description=__doc__.split("\n")[0])
    p.add_argument("--subset", type=int, default=200,
                   help="episodes run one at a time to extrapolate the batch-1 sweep")
    p.add_argument("--no-sweep", action="store_true", help="skip the sweep rows")
    args = p.parse_args(argv)
    tune_allocator()
    mission = load(MISSION)
    rows: list[Row] = [
        ("planner drone-decisions, batch 1", planner_rate(mission, 1), "decisions/s"),
        ("planner drone-decisions, batch 1000", planner_rate(mission, 1000), "decisions/s"),
        ("planner drone-decisions, batch 1, per CPU second",
         planner_rate(mission, 1, clock=time.process_time), "decisions/s"),
        ("planner drone-decisions, batch 1000, per CPU second",
         planner_rate(mission, 1000, clock=time.process_time), "decisions/s"),
        ("planner drone-decisions, batch 1000, drones fly their decisions",
         planner_rate(mission, 1000, follow=True), "decisions/s"),
        ("planner drone-decisions, batch 1000, drones fly their decisions, per CPU second",
         planner_rate(mission, 1000, clock=time.process_time, follow=True), "decisions/s"),
        ("safe variant drone-decisions, batch 1", safe_rate(mission, 1), "decisions/s"),
        ("safe variant drone-decisions, batch 1000", safe_rate(mission, 1000), "decisions/s"),
        ("safe variant drone-decisions, batch 1000, per CPU second",
         safe_rate(mission, 1000, clock=time.process_time), "decisions/s"),
    ]
    if not args.no_sweep:
        rows += sweep_rows(mission, args.subset)
        rows += safe_sweep_rows(mission)
    rows += other_rows()
    print_table(rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
