"""Fixtures of the integration tier (real loopback sockets, real processes)."""

from __future__ import annotations

import contextlib
from collections.abc import AsyncIterator
from typing import Any

import pytest

from sim_vehicle.server import MockVehicleServer
from sim_vehicle.vehicle import Personality, Vehicle
from tests.integration.companion_support import PX4_TEST_PARAMS, SPEED, MockServer


@pytest.fixture
def mock_server() -> MockServer:
    """`async with mock_server(Personality.PX4) as (server, vehicle):` one mock vehicle on
    ports found free at run time (port 0), at the tests' sim speed, closed on every exit
    path. PX4 gets the tests' offboard-loss timeout (a loaded machine must not trip it)."""

    @contextlib.asynccontextmanager
    async def serve(personality: Personality = Personality.PX4,
                    **server_kw: Any) -> AsyncIterator[tuple[MockVehicleServer, Vehicle]]:
        params = PX4_TEST_PARAMS if personality is Personality.PX4 else None
        vehicle = Vehicle(personality, startup_s=0.0, system_id=1, params=params)
        async with MockVehicleServer([vehicle], ports=0, speed=SPEED, **server_kw) as server:
            yield server, vehicle

    return serve
