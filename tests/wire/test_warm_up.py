"""`kernels.warm_up` (run by `make venv` and by `companion run` before bring-up) covers every
signature a flight uses: a loop first met with another argument type (a read-only array is
another type to numba) is compiled inside a decision. Found by the fault matrix: an 11 s
stall of a loaded companion right after bring-up, past PX4's offboard-loss timeout."""

from __future__ import annotations

from pathlib import Path

import numba

from companion.core import kernels
from companion.mission import load
from companion.wire import link as L
from tests.wire.flight_sim import FlightSim


def _signatures() -> dict[str, int]:
    return {name: len(f.signatures) for name in dir(kernels)
            if isinstance(f := getattr(kernels, name), numba.core.registry.CPUDispatcher)}


def test_a_safe_flight_compiles_nothing_after_warm_up() -> None:
    kernels.warm_up()
    before = _signatures()
    sim = FlightSim(load(Path(__file__).parents[2] / "missions" / "default.toml"), L.Autopilot.PX4)
    sim.run(40.0)
    assert len(sim.decisions) >= 10  # the safe planner decided (and guarded)
    assert _signatures() == before
