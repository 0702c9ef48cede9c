"""A signal at the awkward moments: mid-climb in bring-up, and after a pilot took over.

The handler the process installs for SIGINT/SIGTERM is called directly (in-process), so
the test knows exactly where in the flight the signal lands.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from companion.app import Companion
from companion.flight import EXIT_SIGNAL, Phase
from companion.log import read_jsonl
from companion.mission import load
from sim_vehicle.server import MockVehicleServer
from sim_vehicle.vehicle import Personality, Px4Mode, Vehicle
from tests.integration.companion_support import (
    FLIGHT_TOML,
    PX4_TEST_PARAMS,
    SPEED,
    GroundStation,
    PerceptionSender,
    flight_mission,
    run_companion_with_sender,
    run_config,
    until,
    until_decisions,
)

pytestmark = pytest.mark.integration


def _ends(log_dir: Path) -> list[dict]:
    return [r for r in read_jsonl(log_dir / "decisions.jsonl") if r["record"] == "end"]


@pytest.mark.asyncio
@pytest.mark.parametrize("personality", [Personality.PX4, Personality.ARDUPILOT])
async def test_a_signal_mid_climb_lands_without_finishing_the_climb(
        tmp_path: Path, personality: Personality) -> None:
    path = tmp_path / "high.toml"
    path.write_text(FLIGHT_TOML.format(seed=3, rate=20.0, extra="", south=10.0, north=30.0)
                    .replace("altitude_m = 4.0", "altitude_m = 40.0"), encoding="utf-8")
    mission = load(path)
    vehicle = Vehicle(personality, system_id=1,
                      params=PX4_TEST_PARAMS if personality is Personality.PX4 else None)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        top = [0.0]
        server.add_step_hook(lambda _now_s: top.__setitem__(0, max(top[0], vehicle.altitude_m)))
        companion = Companion(run_config(mission, server, tmp_path / "log"))

        async def signal_mid_climb(_sender: PerceptionSender) -> None:
            await until(lambda: vehicle.altitude_m > 3.0, 20.0, "the climb")
            assert companion.pilot is None  # still in bring-up
            companion.on_signal("SIGTERM")

        code = await run_companion_with_sender(companion, server, mission, 40.0,
                                               during=signal_mid_climb)
        assert code == EXIT_SIGNAL
        assert not vehicle.armed
        assert vehicle.altitude_m < 0.1
        assert top[0] < 30.0  # landed from the climb, never went on to 40 m
    ends = _ends(tmp_path / "log")
    assert ends
    assert ends[-1]["action"] == "land"
    assert ends[-1]["disarmed"] is True


@pytest.mark.asyncio
async def test_a_signal_after_a_pilot_took_over_exits_without_commanding(
        tmp_path: Path) -> None:
    mission = flight_mission(tmp_path, seed=3, fire_south_m=40.0)
    vehicle = Vehicle(Personality.PX4, system_id=1, params=PX4_TEST_PARAMS)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        companion = Companion(run_config(mission, server, tmp_path / "log"))
        gcs = GroundStation(server)

        async def take_over_then_signal(_sender: PerceptionSender) -> None:
            await until_decisions(companion)
            gcs.loiter()
            await until(lambda: companion.flight.phase is Phase.RELEASED, 5.0, "the release")
            companion.on_signal("SIGTERM")

        try:
            async with asyncio.timeout(15.0):  # the exit must not wait for a disarm
                code = await run_companion_with_sender(companion, server, mission, 40.0,
                                                       during=take_over_then_signal)
        finally:
            gcs.close()
        assert code == EXIT_SIGNAL
        assert vehicle.armed  # left to the pilot: no land, no disarm from us
        assert vehicle.mode == Px4Mode.AUTO_LOITER
    ends = _ends(tmp_path / "log")
    assert ends
    assert ends[-1]["action"] == "none (released)"
