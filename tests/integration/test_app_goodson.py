"""Four companions fly the real GOODSON perimeter (geodetic mission) against four mock PX4s.

Each mock vehicle's local origin is its own launch point (as PX4 sets it at boot), so every
companion must place the geodetic mission in its vehicle's frame (FrameMap) and the perception
arrives in that vehicle frame. Wall-clock timers are shortened for the speed-up; the geometry
(step, margins, obstacles, fire) is the mission file's.
"""

from __future__ import annotations

import asyncio
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from companion.app import Companion, RunConfig
from companion.core import distance_to_segments
from companion.frames import PositionNed
from companion.mission import load
from sim_vehicle.server import MockVehicleServer
from sim_vehicle.vehicle import Personality, Vehicle
from tests.integration.companion_support import PerceptionSender

pytestmark = pytest.mark.integration

MISSION = Path(__file__).resolve().parents[2] / "missions" / "goodson.toml"
SPEED = 8.0  # with 50 Hz setpoints: 0.16 s of sim between them (PX4 wants > 2 Hz)


@pytest.mark.asyncio
async def test_goodson_four_drones_reach_the_front(tmp_path: Path) -> None:
    base = load(MISSION)
    assert base.frame is not None
    mission = dataclasses.replace(
        base, decision_period_s=0.3, altitude_m=10.0,
        companion=dataclasses.replace(base.companion, setpoint_rate_hz=50.0, monitor_s=0.3,
                                      settle_decisions=2, stale_after_s=0.5))
    vehicles = []
    for d in mission.drones:
        home = base.frame.to_geo(PositionNed(d.start[0], d.start[1], 0.0))
        vehicles.append(Vehicle(Personality.PX4, startup_s=0.0, system_id=d.system_id, origin=home,
                                params={"COM_OF_LOSS_T": 5.0}))  # see PX4_TEST_PARAMS
    mframe = base.frame
    async with MockVehicleServer(vehicles, ports=0, speed=SPEED) as server:
        companions = [
            Companion(RunConfig(mission=mission, drone_id=d.id, connect=server.client_url(i),
                                perception_url="udpin:127.0.0.1:0",
                                log_dir=tmp_path / d.id, install_signal_handlers=False,
                                vehicle_wait_s=10.0))
            for i, d in enumerate(mission.drones)
        ]

        def to_vehicle(i: int, ne: np.ndarray) -> np.ndarray:
            ll = mframe.ne_to_latlon(ne)
            return vehicles[i].frame.latlon_to_ne(ll[..., 0], ll[..., 1])

        def to_mission(i: int, ne: np.ndarray) -> np.ndarray:
            ll = vehicles[i].frame.ne_to_latlon(ne)
            return mframe.latlon_to_ne(ll[..., 0], ll[..., 1])

        sender = PerceptionSender(server, mission, lambda i: companions[i].perception_address,
                                  rate_hz=40.0, to_vehicle=to_vehicle, to_mission=to_mission)
        async with asyncio.TaskGroup() as tg:
            send = tg.create_task(sender.run())
            try:
                async with asyncio.timeout(60.0):
                    codes = await asyncio.gather(*(c.run() for c in companions))
            finally:
                send.cancel()
        final = sender.positions_mission_frame()
    assert codes == [0, 0, 0, 0]
    assert all(not v.armed for v in vehicles)
    d = distance_to_segments(final[None], mission.fire_segments())[0]
    # Landed within the safety zone (R_s = 30 m), a cell of arrival slack aside.
    assert np.all(d <= mission.fire.safety_margin_m + 2.0), d
    for c in companions:
        assert c.pilot is not None
        assert not c.pilot.frame_map.identity  # the mission was placed in the vehicle's frame
        assert c.pilot.k >= 10
