"""MAVSDK-Python 4.x (its own native library, in-process) flies the PX4 personality."""

from __future__ import annotations

import asyncio
import json
import math

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from sim_vehicle.server import MockVehicleServer
from sim_vehicle.vehicle import Personality, Px4Mode, Vehicle
from tests import ROOT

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
            await offboard.start()  # armed in the air: one recent setpoint is enough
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


@pytest.mark.asyncio
async def test_mavsdk_offboard_example_flow_from_a_fresh_boot() -> None:
    """MAVSDK-Python's own offboard example (examples/offboard_position_ned.py): wait for the
    global position and home, arm, set ONE setpoint, start offboard at once, fly, stop, land.
    Real PX4 SITL flies it to the end (tests/conformance/real_px4.json, p16); the mock used to
    refuse the start (COMMAND_DENIED) for want of a second of setpoints. Here from a boot with
    a short start-up (3 s of sim), so health, arming and offboard meet a vehicle getting ready."""
    real = json.loads((ROOT / "tests" / "conformance" / "real_px4.json").read_text())[
        "p16_mavsdk_offboard_script"]
    assert real["ok"] is True
    vehicle = Vehicle(Personality.PX4, startup_s=3.0, system_id=1)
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

            await _until(telemetry.subscribe_health(),
                         lambda h: h.is_global_position_ok and h.is_home_position_ok, 10.0)
            await action.arm()
            await offboard.set_position_ned(PositionNedYaw(0.0, 0.0, 0.0, 0.0))
            await offboard.start()  # right after the one setpoint, as the example does
            assert vehicle.mode == Px4Mode.OFFBOARD
            await offboard.set_position_ned(PositionNedYaw(*TARGET, 90.0))

            def arrived(pv) -> bool:
                p = pv.position
                return math.dist((p.north_m, p.east_m, p.down_m), TARGET) < 0.5

            await _until(telemetry.subscribe_position_velocity_ned(), arrived, 20.0)
            assert await offboard.is_active()
            await offboard.stop()
            await action.land()
            await _until(telemetry.subscribe_armed(), lambda armed: not armed, 30.0)
            assert vehicle.altitude_m < 0.1
            assert not vehicle.drain_statustext()  # PX4 said nothing on the way
