"""`companion doctor` against both mock personalities over loopback: the table's verdicts,
a wrong parameter, a missing stream, a fence tighter than the mission, the perception
sources."""

from __future__ import annotations

import io
import json
import re
from pathlib import Path
from typing import Any

import pytest

from companion.doctor import DoctorConfig, run_doctor
from companion.mission import Mission, load
from companion.sources.compose import SensorsConfig
from sim_vehicle.server import MockVehicleServer
from sim_vehicle.vehicle import Personality, Vehicle
from tests.integration.companion_support import PX4_TEST_PARAMS, SPEED

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
# PX4's offboard-loss action as a team without a pilot needs it (Hold): the default (0,
# Position) sinks with nobody on the sticks, and the doctor says so.
GOOD_PX4 = {**PX4_TEST_PARAMS, "COM_OBL_RC_ACT": 5}


async def _doctor(personality: Personality, params: dict[str, float] | None = None,
                  mission: Mission | None = None, hook: Any = None,
                  **cfg: Any) -> tuple[int, dict[str, tuple[str, str]], str]:
    vehicle = Vehicle(personality, startup_s=0.0, system_id=1, params=params)
    m = mission or load(MISSIONS / "default.toml")
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        if hook is not None:
            hook(server)
        out = io.StringIO()
        code = await run_doctor(server.client_url(0), DoctorConfig(
            mission=m, drone_id=m.drones[0].id, window_s=2.0, vehicle_wait_s=20.0, **cfg),
            out=out)
    text = out.getvalue()
    rows = {}
    for line in text.splitlines()[:-1]:
        row = re.match(r"^(.*?)\s{2,}(PASS|WARN|FAIL)\s{2}(.*)$", line)
        assert row is not None, line
        rows[row[1]] = (row[2], row[3])
    return code, rows, text


@pytest.mark.asyncio
async def test_px4_well_configured_passes() -> None:
    code, rows, text = await _doctor(Personality.PX4, GOOD_PX4)
    assert code == 0, text
    assert rows["autopilot"] == ("PASS", "px4 1.16.0 (dev)")
    assert rows["offboard COM_OF_LOSS_T"][0] == "PASS"
    assert rows["offboard COM_OBL_RC_ACT"] == ("PASS", "5 Hold")
    assert rows["origin"][0] == "PASS"
    assert rows["stream LOCAL_POSITION_NED"][0] == "PASS"
    assert rows["signing"][0] == "WARN"


@pytest.mark.asyncio
async def test_px4_wrong_parameters_fail_with_the_reason() -> None:
    code, rows, text = await _doctor(Personality.PX4, {"COM_OF_LOSS_T": 30.0,
                                                       "COM_OBL_RC_ACT": 0})
    assert code == 1, text
    assert rows["offboard COM_OF_LOSS_T"][0] == "FAIL"
    assert "link_timeout_s" in rows["offboard COM_OF_LOSS_T"][1]
    assert rows["offboard COM_OBL_RC_ACT"][0] == "FAIL"
    assert "sinks" in rows["offboard COM_OBL_RC_ACT"][1]
    assert text.rstrip().endswith("offboard COM_OF_LOSS_T, offboard COM_OBL_RC_ACT")


@pytest.mark.asyncio
async def test_ardupilot_passes_and_its_streams_are_asked_for() -> None:
    # ArduPilot streams nothing but HEARTBEAT until asked: the rates pass only because the
    # doctor asks for them as bring-up does.
    code, rows, text = await _doctor(Personality.ARDUPILOT)
    assert code == 0, text
    assert rows["autopilot"] == ("PASS", "ardupilot 4.7.0 (dev)")
    assert rows["guided GUID_TIMEOUT"] == ("PASS", "3 s")
    assert rows["stream GLOBAL_POSITION_INT"][0] == "PASS"
    assert rows["fence"][0] == "WARN"


@pytest.mark.asyncio
async def test_ardupilot_wrong_timeout_and_a_fence_tighter_than_the_mission() -> None:
    code, rows, text = await _doctor(Personality.ARDUPILOT, {
        "GUID_TIMEOUT": 0.05, "FENCE_ENABLE": 1, "FENCE_TYPE": 3, "FENCE_RADIUS": 20.0})
    assert code == 1, text
    assert rows["guided GUID_TIMEOUT"][0] == "FAIL"
    assert rows["fence"][0] == "FAIL"
    assert "tighter than the mission" in rows["fence"][1]


@pytest.mark.parametrize("personality", [Personality.PX4, Personality.ARDUPILOT])
@pytest.mark.asyncio
async def test_a_missing_position_stream_fails(personality: Personality) -> None:
    def no_local_position(server: MockVehicleServer) -> None:
        # A firmware that never sends LOCAL_POSITION_NED (no local position estimate).
        endpoint = server.endpoint(0)
        send = endpoint._send_stream

        def send_but_local(msg_id: int, now_s: float) -> None:
            if msg_id != 32:  # LOCAL_POSITION_NED
                send(msg_id, now_s)

        endpoint._send_stream = send_but_local  # type: ignore[method-assign]

    params = GOOD_PX4 if personality is Personality.PX4 else None
    code, rows, text = await _doctor(personality, params, hook=no_local_position)
    assert code == 1, text
    assert rows["stream LOCAL_POSITION_NED"][0] == "FAIL"
    assert rows["stream LOCAL_POSITION_NED"][1].startswith("0.0 Hz measured")
    assert rows["stream GLOBAL_POSITION_INT"][0] == "PASS"


@pytest.mark.asyncio
async def test_perception_sources_are_checked(tmp_path: Path) -> None:
    good = tmp_path / "perimeter.geojson"
    good.write_text(json.dumps({"type": "Polygon", "coordinates": [[
        [8.5455, 47.3980], [8.5460, 47.3980], [8.5460, 47.3984], [8.5455, 47.3980]]]}))
    bad = tmp_path / "bowtie.geojson"
    bad.write_text(json.dumps({"type": "Polygon", "coordinates": [[
        [8.5455, 47.3980], [8.5460, 47.3984], [8.5460, 47.3980], [8.5455, 47.3984],
        [8.5455, 47.3980]]]}))
    code, rows, text = await _doctor(Personality.PX4, GOOD_PX4,
                                     sensors=SensorsConfig(fire_path=good))
    # The mock vehicle alone (no world) has no range sensor: the obstacle source fails, the
    # perimeter passes, the team (uav2, uav3) is not on this link.
    assert code == 1, text
    assert rows["perception obstacles"][0] == "FAIL"
    assert rows["perception fire"][0] == "PASS"
    assert rows["perception team"][0] == "WARN"
    code, rows, text = await _doctor(Personality.PX4, GOOD_PX4,
                                     sensors=SensorsConfig(fire_path=bad))
    assert rows["perception fire"][0] == "FAIL"
    assert "invalid" in rows["perception fire"][1]


@pytest.mark.asyncio
async def test_signing_a_signing_vehicle_needs_the_key() -> None:
    key = bytes(range(32))
    vehicle = Vehicle(Personality.PX4, startup_s=0.0, system_id=1, params=GOOD_PX4)
    m = load(MISSIONS / "default.toml")
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED, signing_key=key) as server:
        for given, want in ((None, "FAIL"), (key, "PASS")):
            out = io.StringIO()
            await run_doctor(server.client_url(0), DoctorConfig(
                mission=m, drone_id="uav1", window_s=1.5, vehicle_wait_s=20.0,
                signing=given is not None), signing_key=given, out=out)
            row = next(line for line in out.getvalue().splitlines()
                       if line.startswith("signing"))
            assert want in row, out.getvalue()


@pytest.mark.asyncio
async def test_a_vehicle_far_from_a_geodetic_missions_origin_is_a_warning() -> None:
    # goodson is in Idaho; the mock vehicle boots in Zurich.
    _code, rows, text = await _doctor(Personality.PX4, GOOD_PX4,
                                     mission=load(MISSIONS / "goodson.toml"))
    assert rows["origin"][0] == "WARN", text
    assert "km from the mission's [frame] origin" in rows["origin"][1]
