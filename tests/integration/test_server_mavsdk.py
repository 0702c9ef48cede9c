"""MAVSDK-Python 4.x (its own native library, in-process) flies the PX4 personality."""

from __future__ import annotations

import asyncio
import math

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from sim_vehicle.server import MockVehicleServer
from sim_vehicle.vehicle import Personality, Px4Mode, Vehicle

pytestmark = [pytest.mark.integration, pytest.mark.client]

SPEED = 4.0
TARGET = (6.0, -4.0, -5.0)


async def _until(agen, predicate, timeout_s: float):
    """First item of an async generator that satisfies predicate, within timeout_s (wall)."""
    async with asyncio.timeout(timeout_s):
        async for item in agen:
            if predicate(item):
                return item
    raise AssertionError("unreachable")


@pytest.mark.asyncio
async def test_mavsdk_arm_takeoff_offboard_land_disarm() -> None:
    vehicle = Vehicle(Personality.PX4, startup_s=0.0, system_id=1)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        host, port = server.address(0)
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpout://{host}:{port}")
            system = await mavsdk.first_autopilot(timeout_s=10.0)
            assert system is not None
            telemetry = TelemetryAsync(system)
            action = ActionAsync(system)
            offboard = OffboardAsync(system)

            health = await _until(
                telemetry.subscribe_health(),
                lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable,
                10.0,
            )
            assert health.is_local_position_ok

            await action.arm()
            await _until(telemetry.subscribe_armed(), bool, 5.0)
            await action.takeoff()
            await _until(telemetry.subscribe_position(),
                         lambda p: p.relative_altitude_m > 2.0, 10.0)

            await offboard.set_position_ned(PositionNedYaw(*TARGET, 0.0))
            # PX4 wants more than 1 s of setpoints before it accepts OFFBOARD.
            await asyncio.sleep(1.5 / SPEED + 0.3)
            await offboard.start()
            assert vehicle.mode == Px4Mode.OFFBOARD

            def arrived(pv) -> bool:
                p = pv.position
                return math.dist((p.north_m, p.east_m, p.down_m), TARGET) < 0.5

            await _until(telemetry.subscribe_position_velocity_ned(), arrived, 15.0)
            assert math.dist(server.true_position(0), TARGET) < 0.5

            await offboard.stop()
            assert vehicle.mode != Px4Mode.OFFBOARD
            await action.land()
            await _until(telemetry.subscribe_armed(), lambda armed: not armed, 20.0)
            assert vehicle.altitude_m < 0.1
