"""A large fleet's mock vehicles split over several processes, one per core (``sim-vehicle``).

One Python process serves about 40 PX4 vehicles at their real stream rates on one core of
the development machine; a larger fleet is split into shards of consecutive vehicles, each
served by its own process and ``MockVehicleServer``. The first shard runs in the parent
process together with the world (``live_world.LiveWorld``, ``cli.WorldRunner``), which still
sees every vehicle: every shard writes its vehicles' true positions into one shared array
after each of its physics steps, and the world reads the whole array at each of its own. So
the collision checks, the closest approaches and each drone's perception of the others are
judged exactly as in one process, from positions at most one physics step (``step_s``, 20 ms
of sim time) old for the vehicles of the other shards; the world's own draws (obstacles,
noise) are seeded by the mission as before. A row may be read while its shard writes it:
its three numbers then come from two consecutive steps, a few centimetres apart at most.

Time: every shard's ``SimClock`` counts sim time from one wall instant taken before the
shards start (``start_wall_s``, on the system-wide monotonic clock), so the shards agree on
sim time; a host stall pauses each shard's clock by itself (``SimClock``). Link faults: shard
k draws from the generator seeded ``(seed, k)`` (shard 0: ``seed``, as in one process), so a
seeded run with the same number of processes draws the same faults for the same frames.

The plumbing is here (the plan, the shared array, the worker processes, forked before any
event loop starts); what a shard serves is ``cli``'s.
"""

from __future__ import annotations

import contextlib
import mmap
import multiprocessing
import multiprocessing.connection
import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: Vehicles one process serves before a second one is worth its start-up (PX4 streams at
#: their real rates, on the development machine: about 1.5 % of a core per vehicle).
VEHICLES_PER_PROCESS = 40


def default_processes(n_vehicles: int, cpus: int | None = None) -> int:
    """One process up to ``VEHICLES_PER_PROCESS`` vehicles, then one per that many, at most
    one per core."""
    cores = cpus if cpus is not None else (os.cpu_count() or 1)
    wanted = -(-n_vehicles // VEHICLES_PER_PROCESS)
    return max(1, min(cores, wanted, n_vehicles))


def shard_plan(n_vehicles: int, processes: int) -> list[list[int]]:
    """Vehicle indices per shard: consecutive, sizes differing by one at most."""
    if processes < 1:
        raise ValueError("processes must be at least 1")
    k = min(processes, max(n_vehicles, 1))
    base, extra = divmod(n_vehicles, k)
    plan: list[list[int]] = []
    start = 0
    for s in range(k):
        size = base + (1 if s < extra else 0)
        plan.append(list(range(start, start + size)))
        start += size
    return plan


def shard_seed(seed: int, shard: int) -> int | list[int]:
    """The fault generator's seed of shard ``shard`` (numpy takes a list as entropy)."""
    return seed if shard == 0 else [seed, shard]


class SharedPositions:
    """(N, 3) true positions (north_m, east_m, down_m) in anonymous shared memory.

    Made before the shards fork, so every process maps the same pages; no name to clean up.
    """

    def __init__(self, n_vehicles: int) -> None:
        self.n = n_vehicles
        self._map = mmap.mmap(-1, max(1, n_vehicles) * 3 * 8)
        self._array: NDArray[np.float64] = np.frombuffer(
            self._map, dtype=np.float64, count=n_vehicles * 3).reshape(n_vehicles, 3)
        self._array[:] = 0.0

    def write(self, indices: Sequence[int], positions: Sequence[tuple[float, float, float]]
              ) -> None:
        self._array[list(indices)] = positions

    def read(self) -> NDArray[np.float64]:
        return self._array.copy()


class Worker:
    """One forked shard process and the pipe it reports on."""

    def __init__(self, shard: int, target: Callable[..., None], args: tuple[Any, ...]) -> None:
        ctx = multiprocessing.get_context("fork")
        self.shard = shard
        self.conn, child = ctx.Pipe(duplex=False)
        self.process = ctx.Process(target=_worker_main, args=(target, child, os.getpid(), args),
                                   name=f"sim-vehicle-shard-{shard}", daemon=False)
        self.process.start()
        child.close()

    def stop(self, grace_s: float = 10.0) -> None:
        """SIGTERM, wait, then SIGKILL: the shard closes its links first."""
        if self.process.is_alive():
            self.process.terminate()
        self.process.join(grace_s)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(5.0)
        self.conn.close()


def _worker_main(target: Callable[..., None], conn: multiprocessing.connection.Connection,
                 parent_pid: int, args: tuple[Any, ...]) -> None:
    try:
        target(conn, parent_pid, *args)
    finally:
        with contextlib.suppress(OSError):
            conn.close()


__all__ = ["VEHICLES_PER_PROCESS", "SharedPositions", "Worker", "default_processes",
           "shard_plan", "shard_seed"]
