"""How sim-vehicle splits a large fleet over processes (the plan, seeds, shared positions)."""

from __future__ import annotations

import numpy as np
import pytest

from sim_vehicle.faults import FaultModel, Faults
from sim_vehicle.shards import (
    VEHICLES_PER_PROCESS,
    SharedPositions,
    default_processes,
    shard_plan,
    shard_seed,
)


def test_the_plan_covers_every_vehicle_once_in_order_with_balanced_shards():
    for n, k in [(1, 1), (7, 2), (100, 2), (101, 3), (3, 8)]:
        plan = shard_plan(n, k)
        assert [i for shard in plan for i in shard] == list(range(n))
        sizes = [len(s) for s in plan]
        assert max(sizes) - min(sizes) <= 1
        assert len(plan) == min(k, n)


def test_the_plan_refuses_no_process():
    with pytest.raises(ValueError, match="at least 1"):
        shard_plan(10, 0)


def test_one_process_for_a_small_fleet_then_one_per_core():
    assert default_processes(3, cpus=2) == 1
    assert default_processes(VEHICLES_PER_PROCESS, cpus=2) == 1
    assert default_processes(VEHICLES_PER_PROCESS + 1, cpus=2) == 2
    assert default_processes(1000, cpus=2) == 2
    assert default_processes(1000, cpus=1) == 1


def test_shard_zero_draws_the_faults_of_one_process_and_the_others_their_own():
    def draws(seed: object) -> list[bool]:
        model = FaultModel(Faults(loss_p=0.5), seed)  # type: ignore[arg-type]
        return [model.drops_datagram(0.0) for _ in range(64)]

    assert draws(shard_seed(7, 0)) == draws(7)
    assert draws(shard_seed(7, 1)) == draws(shard_seed(7, 1))  # deterministic
    assert draws(shard_seed(7, 1)) != draws(7)
    assert draws(shard_seed(7, 1)) != draws(shard_seed(7, 2))


def test_shared_positions_hold_what_each_shard_wrote():
    shared = SharedPositions(4)
    shared.write([2, 3], [(1.0, 2.0, -3.0), (4.0, 5.0, -6.0)])
    shared.write([0], [(7.0, 8.0, 0.0)])
    got = shared.read()
    np.testing.assert_array_equal(got, [[7, 8, 0], [0, 0, 0], [1, 2, -3], [4, 5, -6]])
    got[0, 0] = 99.0  # a copy: the world cannot scribble on the shards' rows
    assert shared.read()[0, 0] == 7.0
