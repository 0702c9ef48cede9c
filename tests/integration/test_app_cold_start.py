"""The companion process started together with a cold mock autopilot, over loopback.

The mock boots with a shortened start-up (real timing only in sim-time tests:
tests/wire/test_cold_start.py): the companion waits for the position, retries what the
vehicle refuses while not ready, says so in companion.log, and flies the mission to the end.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.app import Companion
from sim_vehicle.server import MockVehicleServer
from sim_vehicle.vehicle import Personality, Vehicle
from tests.integration.companion_support import (
    PX4_TEST_PARAMS,
    SPEED,
    flight_mission,
    run_companion_with_sender,
    run_config,
)

pytestmark = pytest.mark.integration

STARTUP_S = 8.0  # sim seconds from boot to armable: 1.6 s of wall at SPEED


@pytest.mark.asyncio
@pytest.mark.parametrize(("personality", "backend"), [
    (Personality.ARDUPILOT, "pymavlink"),
    (Personality.PX4, "pymavlink"),
    (Personality.PX4, "mavsdk"),
])
async def test_companion_with_a_cold_autopilot_flies_the_mission(
        tmp_path: Path, personality: Personality, backend: str) -> None:
    mission = flight_mission(tmp_path)
    # MAVSDK's bring-up sleeps its priming in wall time, past the short start-up: a GPS
    # found late (20 s of sim) makes the vehicle refuse the first arming all the same.
    outages = [(0.0, 20.0)] if backend == "mavsdk" else []
    vehicle = Vehicle(personality, startup_s=STARTUP_S, system_id=1, gps_outages=outages,
                      params=PX4_TEST_PARAMS if personality is Personality.PX4 else None)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        companion = Companion(run_config(mission, server, tmp_path / "log", backend=backend))
        code = await run_companion_with_sender(companion, server, mission, timeout_s=45.0)
        assert code == 0
        assert not vehicle.armed
        assert vehicle.altitude_m < 0.1
    armed_s = next(t for t, name in vehicle.events if name == "armed")
    assert armed_s >= vehicle.startup.armable_s  # not before the vehicle was ready
    log = (tmp_path / "log" / "companion.log").read_text(encoding="utf-8")
    assert "bring-up done at" in log
    if backend == "pymavlink":
        assert "bring-up: wait_position" in log
    else:
        assert "bring-up: arming refused" in log  # and tried again
    if personality is Personality.ARDUPILOT:
        # What Copter says on its way (its LOCAL_POSITION_NED comes once EKF3 uses GPS).
        assert "vehicle says: EKF3 IMU0 origin set" in log
        assert "vehicle says: EKF3 IMU0 is using GPS" in log
