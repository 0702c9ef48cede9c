"""The live world's batched perception tick makes the very datagrams its drone-by-drone
reference (``LiveWorld.datagram``) makes: same bytes, every drone, every tick."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from companion.mission import load
from sim_vehicle import world
from sim_vehicle.live_world import LiveWorld
from tests import MISSIONS


@pytest.mark.parametrize("name", ["default.toml", "fig7.toml", "fig8.toml", "fig4.toml"])
@pytest.mark.parametrize("per_step", [False, True])
def test_batched_datagrams_are_the_reference_bytes(name: str, per_step: bool) -> None:
    m = load(str(MISSIONS / name))
    if per_step:
        m = replace(m, noise=replace(m.noise, model="per_step"))
    batched, reference = LiveWorld(m), LiveWorld(m)
    rng = np.random.default_rng(5)
    start = np.array([[d.start[0], d.start[1], -10.0] for d in m.drones])
    for k in range(12):  # 1.2 s at 10 Hz, drones wandering, some grounded
        now_s = 0.1 * k + 0.5 * (k > 6) * 40.0  # a jump into the fire's motion window
        pos = start + rng.normal(0.0, 3.0, start.shape)
        pos[0, 2] = 0.0 if k % 3 == 0 else pos[0, 2]
        got = batched.step(now_s, pos)
        # The reference: the same world state, each drone's datagram on its own.
        reference._advance_obstacles(now_s)
        reference.next_perception_s = max(reference.next_perception_s + reference.period_s, now_s)
        reference.tick += 1
        if m.noise.model == "per_step":
            reference.noise = world.noise_draws(m, reference.ids, reference.m, reference.sigma,
                                                reference.tick)
        rings = reference.fire_rings(now_s)
        want = [(i, reference.datagram(i, d.id, now_s, pos[:, :2], rings))
                for i, d in enumerate(m.drones)]
        assert got == want, (name, k)
