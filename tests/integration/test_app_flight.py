"""Full flights of the companion against the mock vehicle over loopback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from companion.app import Companion
from companion.log import read_jsonl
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


def _check_log(log_dir: Path, zone_north_m: float) -> list[dict]:
    decisions = read_jsonl(log_dir / "decisions.jsonl")
    kinds = [r["record"] for r in decisions]
    assert kinds[0] == "start"
    assert "settled" in kinds
    assert kinds[-1] == "end"
    assert decisions[-1]["disarmed"] is True
    made = [r for r in decisions if r["record"] == "decision"]
    assert [r["k"] for r in made] == list(range(len(made)))
    assert made[-1]["target"][0] >= zone_north_m
    perception = read_jsonl(log_dir / "perception.jsonl")
    assert perception
    assert all("receive_time_s" in r for r in perception)
    process_log = (log_dir / "companion.log").read_text(encoding="utf-8")
    assert "bring-up done at" in process_log  # the process log is written, and closed
    # The planner's compiled loops are loaded before the vehicle is touched, not inside the
    # first decision (which stalled the setpoint stream past PX4's offboard-loss timeout);
    # both back ends say "connecting" as they open the vehicle link.
    assert process_log.index("planner loops loaded") < process_log.index(", connecting ")
    # mavlogdump reads the tlog without error
    out = subprocess.run(
        [sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types",
         "HEARTBEAT,SET_POSITION_TARGET_LOCAL_NED,COMMAND_LONG",
         str(log_dir / "vehicle.tlog")],
        capture_output=True, text=True, timeout=60, check=True)
    assert "SET_POSITION_TARGET_LOCAL_NED" in out.stdout
    assert "COMMAND_LONG" in out.stdout
    return made


@pytest.mark.asyncio
@pytest.mark.parametrize(("personality", "backend"), [
    (Personality.PX4, "pymavlink"),
    (Personality.ARDUPILOT, "pymavlink"),
    (Personality.PX4, "mavsdk"),
])
async def test_full_flight(tmp_path: Path, personality: Personality, backend: str) -> None:
    mission = flight_mission(tmp_path)
    vehicle = Vehicle(personality, startup_s=0.0, system_id=1,
                      params=PX4_TEST_PARAMS if personality is Personality.PX4 else None)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        companion = Companion(run_config(mission, server, tmp_path / "log", backend=backend))
        code = await run_companion_with_sender(companion, server, mission, timeout_s=40.0)
        assert code == 0
        assert not vehicle.armed
        assert vehicle.altitude_m < 0.1
        north_m, _, _ = server.true_position(0)
        assert north_m >= 7.0 - 0.5  # landed in the safety zone (within R_s of the front)
    events = [name for _, name in vehicle.events]
    assert "armed" in events
    assert any(name.startswith("disarmed") for name in events)
    _check_log(tmp_path / "log", 7.0)
