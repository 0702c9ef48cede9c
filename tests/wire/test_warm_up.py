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


def test_the_disc_fit_compiles_nothing_after_warm_up() -> None:
    """Sensors mode: the fit runs in every composed observation (one group of returns with
    two discs in it takes the gate loop too)."""
    from companion.sources import obstacles
    from tests.unit.test_sources import _scan_returns

    obstacles.warm_up()

    def signatures() -> dict[str, int]:
        return {name: len(f.signatures) for name in dir(obstacles)
                if isinstance(f := getattr(obstacles, name), numba.core.registry.CPUDispatcher)}

    before = signatures()
    assert before  # the fit's loops are compiled ones
    for centres, radius_m in (([(12.0, 3.0)], 10.0), ([(6.0, -1.3), (6.5, 1.6)], 1.0)):
        got, _ = obstacles.fit_discs(_scan_returns(centres, radius_m), radius_m)
        assert got.shape == (len(centres), 2)
    assert signatures() == before
