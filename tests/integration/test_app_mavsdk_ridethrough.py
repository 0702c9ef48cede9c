"""The MAVSDK back end (the real MAVSDK library, in process) rides through what the pymavlink
back end does, against the mock over loopback: a vehicle already flying is taken over (no
arming, no takeoff), and a total link drop in bring-up pauses it. Each flight is cut short by a
SIGTERM after its first decision (it lands): the rest of the mission is the pymavlink back
end's to show."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from companion.app import Companion
from companion.flight import EXIT_SIGNAL
from companion.log import read_jsonl
from sim_vehicle.faults import Faults
from sim_vehicle.server import MockVehicleServer
from sim_vehicle.vehicle import Personality, Vehicle
from tests.integration.companion_support import (
    PX4_TEST_PARAMS,
    SPEED,
    PerceptionSender,
    flight_mission,
    run_companion_with_sender,
    run_config,
    until,
    until_decisions,
)

pytestmark = pytest.mark.integration


def _count(vehicle: Vehicle, name: str) -> int:
    return [n for _, n in vehicle.events].count(name)


@pytest.mark.asyncio
async def test_mavsdk_takes_over_a_vehicle_already_flying(tmp_path: Path) -> None:
    mission = flight_mission(tmp_path, seed=3, fire_south_m=25.0)
    vehicle = Vehicle(Personality.PX4, startup_s=0.0, system_id=1, params=PX4_TEST_PARAMS)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        # Somebody else armed it and took off (PX4 then holds: AUTO.LOITER).
        assert vehicle.arm(server.now_s()).result == 0
        assert vehicle.takeoff(math.nan, server.now_s()).result == 0
        await until(lambda: vehicle.altitude_m > 2.0 and vehicle.mode_name() == "AUTO_LOITER",
                    20.0, "the takeoff and the hold")
        arms, takeoffs = _count(vehicle, "armed"), _count(vehicle, "takeoff")
        companion = Companion(run_config(mission, server, tmp_path / "log", backend="mavsdk"))

        async def stop(_sender: PerceptionSender) -> None:
            await until_decisions(companion, 1)
            companion.on_signal("SIGTERM")

        code = await run_companion_with_sender(companion, server, mission, 30.0, during=stop)
        assert code == EXIT_SIGNAL
        assert companion.backend.resumed
        assert (_count(vehicle, "armed"), _count(vehicle, "takeoff")) == (arms, takeoffs)
        assert not vehicle.armed  # landed by the signal's end action
    [start] = [r for r in read_jsonl(tmp_path / "log" / "decisions.jsonl")
               if r["record"] == "start"]
    assert start["resumed"] is True


@pytest.mark.asyncio
async def test_mavsdk_bringup_rides_through_a_total_link_drop(tmp_path: Path) -> None:
    """Both directions dead for 2.5 s of wall from the first setpoint (before OFFBOARD): the
    link is declared lost (after 1.5 s here), bring-up waits, then goes on when the vehicle is
    heard again."""
    mission = flight_mission(tmp_path, seed=3, fire_south_m=25.0, extra="link_timeout_s = 1.5")
    vehicle = Vehicle(Personality.PX4, startup_s=0.0, system_id=1, params=PX4_TEST_PARAMS)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        companion = Companion(run_config(mission, server, tmp_path / "log", backend="mavsdk"))

        async def drop_then_stop(_sender: PerceptionSender) -> None:
            await until(lambda: companion.backend.bringup_target() is not None, 20.0,
                        "the first setpoint")
            server.faults = Faults(silent_start_s=server.now_s(), silent_duration_s=2.5 * SPEED)
            await until_decisions(companion, 1, timeout_s=25.0)
            companion.on_signal("SIGTERM")

        code = await run_companion_with_sender(companion, server, mission, 40.0,
                                               during=drop_then_stop)
        assert code == EXIT_SIGNAL
        assert companion.backend.link_losses == 1
        assert not vehicle.armed
    log = (tmp_path / "log" / "companion.log").read_text(encoding="utf-8")
    assert "bring-up: vehicle link lost" in log
    assert "bring-up: vehicle link back" in log
    assert "bring-up done at" in log
