"""Failsafes in flight: stale and invalid perception, link loss, mode change, signing."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from companion.app import Companion
from companion.flight import EXIT_BRINGUP, EXIT_RELEASED, Phase
from companion.log import read_jsonl
from companion.perception import datagram
from companion.wire import link as L
from companion.wire.codec import Codec
from sim_vehicle.server import Faults, MockVehicleServer
from sim_vehicle.vehicle import Personality, Px4Mode, Vehicle
from tests.integration.companion_support import (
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


def _decisions(log_dir: Path) -> list[dict]:
    return [r for r in read_jsonl(log_dir / "decisions.jsonl") if r["record"] == "decision"]


@pytest.mark.asyncio
async def test_stale_perception_holds_position(tmp_path: Path) -> None:
    mission = flight_mission(tmp_path, seed=3)
    vehicle = Vehicle(Personality.PX4, system_id=1, params=PX4_TEST_PARAMS)
    window: dict[str, float] = {}

    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        companion = Companion(run_config(mission, server, tmp_path / "log"))

        async def silence(sender: PerceptionSender) -> None:
            await until_decisions(companion)
            sender.enabled = False
            window["off"] = companion.clock()
            await asyncio.sleep(0.5 + 0.4)  # stale after 0.5 s, then the vehicle settles
            here = server.true_position(0)
            assert companion.pilot is not None
            assert "stale" in companion.pilot.hold_reasons
            await asyncio.sleep(0.8)
            moved = max(abs(a - b) for a, b in zip(here, server.true_position(0), strict=True))
            window["moved_m"] = moved
            window["on"] = companion.clock()
            sender.enabled = True

        code = await run_companion_with_sender(companion, server, mission, 40.0, during=silence)
        assert code == 0
        assert companion.pilot is not None
        assert companion.pilot.counters.holds_stale >= 1
    assert window["moved_m"] < 0.3  # held position
    for d in _decisions(tmp_path / "log"):
        assert not window["off"] + 0.5 < d["time_s"] < window["on"], "decided while stale"
    events = read_jsonl(tmp_path / "log" / "decisions.jsonl")
    assert any(r.get("kind") == "hold" and r.get("detail") == "stale" for r in events)


@pytest.mark.asyncio
async def test_invalid_perception_holds_and_is_counted(tmp_path: Path) -> None:
    mission = flight_mission(tmp_path, seed=3)
    vehicle = Vehicle(Personality.PX4, system_id=1, params=PX4_TEST_PARAMS)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        companion = Companion(run_config(mission, server, tmp_path / "log"))

        async def corrupt(sender: PerceptionSender) -> None:
            await until_decisions(companion)
            for bad in (
                datagram("uav1", 10**6, 0.0, [], [], [[[1, 1], [2, 2], [1, 3]]], schema=2),
                datagram("uav2", 10**6 + 1, 0.0, [], [], [[[1, 1], [2, 2], [1, 3]]]),
                b'{"schema": 1, "drone_id": "uav1", "seq": 5, "stamp_s": NaN, "obstacles": [],'
                b' "drones": [], "front": [[[1, 1], [2, 2], [1, 3]]]}',
                datagram("uav1", 10**6 + 2, 0.0, [[1e7, 0.0]], [], [[[1, 1], [2, 2], [1, 3]]]),
            ):
                sender.bad = bad
                await asyncio.sleep(0.15)
                assert companion.pilot is not None
                assert "invalid" in companion.pilot.hold_reasons
            sender.bad = None
            sender.seq = 10**6 + 10  # above anything accepted so far

        code = await run_companion_with_sender(companion, server, mission, 40.0, during=corrupt)
        assert code == 0
        rejected = companion.feed.rejected
        for reason in ("schema", "drone_id", "non_finite", "area"):
            assert rejected[reason] >= 1, reason
        assert companion.pilot is not None
        assert companion.pilot.counters.holds_invalid >= 1
    perception = read_jsonl(tmp_path / "log" / "perception.jsonl")
    assert {r.get("reason") for r in perception if not r["accepted"]} >= {
        "schema", "drone_id", "non_finite", "area"}


@pytest.mark.asyncio
async def test_link_drop_of_3_s_then_resume(tmp_path: Path) -> None:
    mission = flight_mission(tmp_path, seed=3, fire_south_m=30.0)  # long enough to lose it
    # A long offboard-loss timeout: PX4 stays in OFFBOARD through the silence, so we resume.
    vehicle = Vehicle(Personality.PX4, system_id=1, params={"COM_OF_LOSS_T": 120.0})
    seen: dict[str, object] = {}
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        companion = Companion(run_config(mission, server, tmp_path / "log"))

        async def drop(sender: PerceptionSender) -> None:
            await until_decisions(companion)
            server.faults = Faults(silent_start_s=server.now_s(), silent_duration_s=3.6 * SPEED)
            await until(lambda: not companion.link.vehicle.link_up, 5.0, "link loss")
            await until(lambda: companion.pilot is not None
                        and "link" in companion.pilot.hold_reasons, 2.0, "the hold")
            seen["held"] = True
            await until(lambda: companion.link.vehicle.link_up, 5.0, "link back")

        code = await run_companion_with_sender(companion, server, mission, 40.0, during=drop)
        assert code == 0  # resumed and finished the mission
        assert companion.pilot is not None
        assert companion.pilot.counters.holds_link == 1
    assert seen["held"]
    records = read_jsonl(tmp_path / "log" / "decisions.jsonl")
    lost = next(r["time_s"] for r in records if r.get("kind") == "link_lost")
    back = next(r["time_s"] for r in records if r.get("kind") == "link_restored")
    assert back - lost > 0.5  # the silence was noticed and lasted
    decided = [r["time_s"] for r in records if r.get("record") == "decision"]
    assert not [t for t in decided if lost < t < back]  # no decision while the link was down
    assert [t for t in decided if t > back]  # and decisions again after it came back


@pytest.mark.asyncio
async def test_mode_change_by_a_second_client_lets_go(tmp_path: Path) -> None:
    mission = flight_mission(tmp_path, seed=3)
    vehicle = Vehicle(Personality.PX4, system_id=1, params=PX4_TEST_PARAMS)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        companion = Companion(run_config(mission, server, tmp_path / "log"))
        gcs = GroundStation(server)

        async def take_over(sender: PerceptionSender) -> None:
            await until_decisions(companion)
            gcs.loiter()
            await until(lambda: vehicle.mode == Px4Mode.AUTO_LOITER, 3.0, "the pilot's mode")
            await until(lambda: companion.flight.phase is Phase.RELEASED, 3.0, "the release")
            sends = len(companion.stats.sends)
            last = vehicle.setpoint.received_s if vehicle.setpoint else 0.0
            await asyncio.sleep(0.5)
            assert len(companion.stats.sends) == sends  # nothing streamed after the release
            assert vehicle.setpoint is None or vehicle.setpoint.received_s <= last + 1e-9
            assert vehicle.mode == Px4Mode.AUTO_LOITER  # not taken back
            gcs.command(L.land_command(L.Autopilot.PX4))

        try:
            code = await run_companion_with_sender(companion, server, mission, 40.0,
                                                   during=take_over)
        finally:
            gcs.close()
        assert code == EXIT_RELEASED
        assert not vehicle.armed
    kinds = [r.get("kind") for r in read_jsonl(tmp_path / "log" / "decisions.jsonl")]
    assert "released" in kinds


@pytest.mark.asyncio
async def test_signed_link_flies(tmp_path: Path) -> None:
    key = bytes(range(32))
    mission = flight_mission(tmp_path, seed=3)
    vehicle = Vehicle(Personality.PX4, system_id=1, params=PX4_TEST_PARAMS)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED, signing_key=key) as server:
        companion = Companion(run_config(mission, server, tmp_path / "log", signing_key=key))
        code = await run_companion_with_sender(companion, server, mission, 40.0)
        assert code == 0
        assert server.counters(0).unsigned_rejected == 0
        assert server.counters(0).bad_signature == 0
        assert companion.codec.stats.bad_signature == 0
    assert not vehicle.armed


@pytest.mark.asyncio
async def test_retake_control_takes_the_vehicle_back_and_finishes(tmp_path: Path) -> None:
    mission = flight_mission(tmp_path, seed=3, extra="retake_control = true")
    vehicle = Vehicle(Personality.PX4, system_id=1, params=PX4_TEST_PARAMS)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        companion = Companion(run_config(mission, server, tmp_path / "log"))
        gcs = GroundStation(server)
        seen_loiter = []

        async def take_over(_sender: PerceptionSender) -> None:
            await until_decisions(companion)
            gcs.loiter()
            await until(lambda: vehicle.mode == Px4Mode.AUTO_LOITER, 3.0, "the pilot's mode")
            seen_loiter.append(True)
            await until(lambda: vehicle.mode == Px4Mode.OFFBOARD, 5.0, "OFFBOARD again")

        try:
            code = await run_companion_with_sender(companion, server, mission, 40.0,
                                                   during=take_over)
        finally:
            gcs.close()
        assert seen_loiter
        assert code == 0
        assert not vehicle.armed
        assert server.true_position(0)[0] >= 7.0 - 0.5  # it still reached the zone
    records = read_jsonl(tmp_path / "log" / "decisions.jsonl")
    kinds = [r.get("kind") for r in records]
    assert "retake" in kinds
    assert "released" not in kinds


@pytest.mark.asyncio
@pytest.mark.parametrize("personality", [Personality.PX4, Personality.ARDUPILOT])
async def test_end_action_return_flies_home_and_disarms(tmp_path: Path,
                                                        personality: Personality) -> None:
    mission = flight_mission(tmp_path, seed=3, extra='end_action = "return"')
    vehicle = Vehicle(personality, system_id=1,
                      params=PX4_TEST_PARAMS if personality is Personality.PX4 else None)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        companion = Companion(run_config(mission, server, tmp_path / "log"))
        code = await run_companion_with_sender(companion, server, mission, 60.0)
        assert code == 0
        assert not vehicle.armed
        north_m, east_m, _ = server.true_position(0)
        assert abs(north_m) < 1.0  # back over the launch point, not in the zone
        assert abs(east_m) < 1.0
        assert vehicle.altitude_m < 0.1
    ends = [r for r in read_jsonl(tmp_path / "log" / "decisions.jsonl") if r["record"] == "end"]
    assert ends
    assert ends[-1]["action"] == "return"
    assert ends[-1]["disarmed"] is True


@pytest.mark.asyncio
async def test_a_wrong_signing_key_never_brings_the_vehicle_up(tmp_path: Path) -> None:
    """Vehicle and companion with different keys: each drops the other's frames, nothing arms."""
    mission = flight_mission(tmp_path, seed=3)
    vehicle = Vehicle(Personality.PX4, system_id=1, params=PX4_TEST_PARAMS)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED,
                                 signing_key=bytes(range(32))) as server:
        companion = Companion(run_config(mission, server, tmp_path / "log",
                                         signing_key=bytes(range(1, 33)), vehicle_wait_s=2.0))
        code = await run_companion_with_sender(companion, server, mission, 20.0)
        assert code == EXIT_BRINGUP
        assert companion.codec.stats.bad_signature > 0
        assert not vehicle.armed
        assert vehicle.setpoint is None


@pytest.mark.asyncio
async def test_heartbeat_stops_when_the_decision_loop_stops_reporting(tmp_path: Path) -> None:
    """The decision loop stuck (it no longer reports the planner alive): our HEARTBEAT, sent
    by its own task, stops within planner_timeout_s, as the vehicle's tlog shows."""
    import time

    mission = flight_mission(tmp_path, seed=3, fire_south_m=40.0)
    vehicle = Vehicle(Personality.PX4, system_id=1, params=PX4_TEST_PARAMS)
    stuck_at: list[float] = []
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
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
