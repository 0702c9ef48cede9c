"""The companion process on a real loopback link: signing (right and wrong key), and the
HEARTBEAT that stops with the flight logic. Holds, releases, signals and the end are flown in
sim time against the same mock in tests/wire/test_onboard.py."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from companion.app import Companion
from companion.flight import EXIT_BRINGUP
from companion.log import read_jsonl
from companion.wire.codec import Codec
from sim_vehicle.server import MockVehicleServer
from sim_vehicle.vehicle import Personality, Vehicle
from tests.integration.companion_support import (
    PX4_TEST_PARAMS,
    SPEED,
    MockServer,
    PerceptionSender,
    flight_mission,
    run_companion_with_sender,
    run_config,
    until_decisions,
)

pytestmark = pytest.mark.integration


def _decisions(log_dir: Path) -> list[dict]:
    return [r for r in read_jsonl(log_dir / "decisions.jsonl") if r["record"] == "decision"]


@pytest.mark.asyncio
async def test_signed_link_flies(tmp_path: Path) -> None:
    key = bytes(range(32))
    mission = flight_mission(tmp_path, seed=3)
    vehicle = Vehicle(Personality.PX4, startup_s=0.0, system_id=1, params=PX4_TEST_PARAMS)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED, signing_key=key) as server:
        companion = Companion(run_config(mission, server, tmp_path / "log", signing_key=key))
        code = await run_companion_with_sender(companion, server, mission, 40.0)
        assert code == 0
        assert server.counters(0).unsigned_rejected == 0
        assert server.counters(0).bad_signature == 0
        assert companion.codec.stats.bad_signature == 0
    assert not vehicle.armed


@pytest.mark.asyncio
async def test_a_wrong_signing_key_never_brings_the_vehicle_up(tmp_path: Path) -> None:
    """Vehicle and companion with different keys: each drops the other's frames, nothing arms."""
    mission = flight_mission(tmp_path, seed=3)
    vehicle = Vehicle(Personality.PX4, startup_s=0.0, system_id=1, params=PX4_TEST_PARAMS)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED,
                                 signing_key=bytes(range(32))) as server:
        companion = Companion(run_config(mission, server, tmp_path / "log",
                                         signing_key=bytes(range(1, 33)), vehicle_wait_s=2.0))
        code = await run_companion_with_sender(companion, server, mission, 20.0)
        assert code == EXIT_BRINGUP
        assert companion.codec.stats.bad_signature > 0
        reason = read_jsonl(tmp_path / "log" / "decisions.jsonl")[-1]["reason"]
        assert "no autopilot HEARTBEAT" in reason
        assert "signed with another key" in reason
        assert "check the signing key on both ends" in reason
        assert not vehicle.armed
        assert vehicle.setpoint is None


@pytest.mark.asyncio
async def test_heartbeat_stops_when_the_decision_loop_stops_reporting(
        tmp_path: Path, mock_server: MockServer) -> None:
    """The flight logic stuck (the pump no longer reports the planner alive): our HEARTBEAT
    stops within planner_timeout_s, as the vehicle's tlog shows."""
    import time

    mission = flight_mission(tmp_path, seed=3, fire_south_m=40.0)
    stuck_at: list[float] = []
    async with mock_server() as (server, _vehicle):
        companion = Companion(run_config(mission, server, tmp_path / "log"))

        async def get_stuck(_sender: PerceptionSender) -> None:
            await until_decisions(companion, 2)
            companion.link.planner_alive = lambda _now_s: None  # type: ignore[method-assign]
            stuck_at.append(time.time())
            await asyncio.sleep(companion.link.config.planner_timeout_s + 2.5)
            companion.on_signal("SIGTERM")

        await run_companion_with_sender(companion, server, mission, 40.0, during=get_stuck)
    ours = []
    data = (tmp_path / "log" / "vehicle.tlog").read_bytes()
    codec, pos = Codec(255, 190), 0
    while pos < len(data):
        stamp_s = int.from_bytes(data[pos:pos + 8], "big") / 1e6
        start = pos + 8
        end = start + 12 + data[start + 1] + (13 if data[start + 2] & 1 else 0)
        for msg in codec.feed(data[start:end]):
            if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 191:
                ours.append(stamp_s)
        pos = end
    before = [t for t in ours if t < stuck_at[0]]
    after = [t for t in ours if t >= stuck_at[0]]
    assert len(before) >= 3  # about 1 Hz while healthy
    assert len(after) <= 2
    assert not after or max(after) <= stuck_at[0] + companion.link.config.planner_timeout_s + 0.3
