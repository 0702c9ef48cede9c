"""Bring-up sequencing per autopilot, against the fake autopilot."""

from __future__ import annotations

import itertools
from typing import Any

import pytest

from companion.wire import link as L
from companion.wire.bringup import (
    Bringup,
    BringupComplete,
    BringupConfig,
    BringupFailed,
    BringupState,
)
from tests.wire.fake_autopilot import FakeAutopilot, Pair, Refusal


def attach(pair: Pair, config: BringupConfig) -> Bringup:
    """Drive a Bringup from the pair: forward events, stream its setpoint at 20 Hz."""
    bringup = Bringup(pair.link, config)

    def hook(p: Pair) -> None:
        bringup.poll(p.now_s)
        target = bringup.setpoint_target
        if target is not None:
            msg = p.link.setpoint(p.now_s, target.north_m, target.east_m, target.down_m)
            p.fake.receive_bytes(p.codec.encode(msg), p.now_s)
            bringup.setpoint_sent(p.now_s)

    pair.planner_ok = True
    pair.on_step.append(hook)
    pair.listeners.append(bringup.on_event)
    return bringup


def command_order(fake: FakeAutopilot) -> list[int]:
    order = [L.MAV_CMD_DO_SET_MODE, L.MAV_CMD_COMPONENT_ARM_DISARM, L.MAV_CMD_NAV_TAKEOFF]
    return [int(m.command) for m in fake.commands() if int(m.command) in order]


def first_index(fake: FakeAutopilot, mtype: str, command: int | None = None) -> int:
    for i, m in enumerate(fake.received):
        if m.get_type() == mtype and (command is None or m.command == command):
            return i
    raise AssertionError(f"no {mtype}")


def run_until_finished(pair: Pair, bringup: Bringup, limit_s: float = 60.0) -> None:
    while not bringup.finished and pair.now_s < limit_s:
        pair.step(0.05)


def test_px4_offboard_arm_then_climb_by_setpoint() -> None:
    fake = FakeAutopilot(L.Autopilot.PX4)
    pair = Pair(fake)
    bringup = attach(pair, BringupConfig(altitude_m=15.0))
    run_until_finished(pair, bringup)
    assert bringup.state is BringupState.DONE, bringup.failure_reason
    [done] = [e for e in bringup.events() if isinstance(e, BringupComplete)]
    assert done.autopilot is L.Autopilot.PX4
    assert done.hover.down_m == -15.0
    assert command_order(fake) == [L.MAV_CMD_DO_SET_MODE, L.MAV_CMD_COMPONENT_ARM_DISARM]
    [mode] = fake.commands(L.MAV_CMD_DO_SET_MODE)
    assert (mode.param1, mode.param2, mode.param3) == (1, L.PX4_MAIN_OFFBOARD, 0)
    # setpoints streamed for more than a second before OFFBOARD was requested
    setpoints = [
        m for m in fake.received[: first_index(fake, "COMMAND_LONG", L.MAV_CMD_DO_SET_MODE)]
        if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    ]
    assert len(setpoints) >= 20
    assert all(m.z == 0.0 for m in setpoints)
    assert setpoints[-1].time_boot_ms - setpoints[0].time_boot_ms > 1000
    assert -fake.down_m >= 14.5
    intervals = {int(m.param1) for m in fake.commands(L.MAV_CMD_SET_MESSAGE_INTERVAL)}
    assert {32, 245} <= intervals


def test_ardupilot_guided_arm_takeoff_and_wait_for_altitude() -> None:
    fake = FakeAutopilot(L.Autopilot.ARDUPILOT)
    pair = Pair(fake)
    bringup = attach(pair, BringupConfig(altitude_m=12.0))
    run_until_finished(pair, bringup)
    assert bringup.state is BringupState.DONE, bringup.failure_reason
    assert command_order(fake) == [
        L.MAV_CMD_DO_SET_MODE, L.MAV_CMD_COMPONENT_ARM_DISARM, L.MAV_CMD_NAV_TAKEOFF,
    ]
    [mode] = fake.commands(L.MAV_CMD_DO_SET_MODE)
    assert (mode.param1, mode.param2) == (1, L.COPTER_GUIDED)
    [takeoff] = fake.commands(L.MAV_CMD_NAV_TAKEOFF)
    assert takeoff.param7 == 12.0
    assert -fake.down_m >= 11.5


def test_no_vehicle_fails_with_clear_reason() -> None:
    fake = FakeAutopilot(L.Autopilot.PX4, heartbeats_on=False)
    pair = Pair(fake)
    bringup = attach(pair, BringupConfig(altitude_m=10.0, vehicle_wait_s=5.0))
    run_until_finished(pair, bringup)
    assert bringup.state is BringupState.FAILED
    assert bringup.failure_reason == (
        "no autopilot HEARTBEAT from system 1 within 5 s (during wait_vehicle)"
    )
    assert pair.now_s == pytest.approx(5.05, abs=0.06)


def test_arming_refusal_stops_bringup_with_autopilot_reason() -> None:
    fake = FakeAutopilot(L.Autopilot.PX4, refuse={
        L.MAV_CMD_COMPONENT_ARM_DISARM: Refusal(2, "Arming denied: no global position"),
    })
    pair = Pair(fake)
    bringup = attach(pair, BringupConfig(altitude_m=10.0))
    run_until_finished(pair, bringup)
    assert bringup.state is BringupState.FAILED
    assert bringup.failure_reason is not None
    assert bringup.failure_reason == "arm: DENIED: Arming denied: no global position (during arm)"
    failed: list[Any] = [e for e in bringup.events() if isinstance(e, BringupFailed)]
    assert failed[0].state is BringupState.ARM
    assert not fake.armed


def test_mode_taken_away_during_climb_fails() -> None:
    fake = FakeAutopilot(L.Autopilot.PX4, climb_rate_m_s=0.5)
    pair = Pair(fake)
    bringup = attach(pair, BringupConfig(altitude_m=30.0))
    while bringup.state is not BringupState.CLIMB and pair.now_s < 30.0:
        pair.step(0.05)
    assert bringup.state is BringupState.CLIMB
    fake.set_mode(L.px4_custom_mode(L.PX4_MAIN_POSCTL))
    run_until_finished(pair, bringup)
    assert bringup.failure_reason == "mode changed to POSCTL by someone else (during climb)"


def test_origin_required_waits_for_it() -> None:
    fake = FakeAutopilot(L.Autopilot.PX4)
    pair = Pair(fake)
    bringup = attach(pair, BringupConfig(altitude_m=5.0, origin_required=True))
    run_until_finished(pair, bringup)
    assert bringup.state is BringupState.DONE, bringup.failure_reason
    assert pair.link.vehicle.local_origin is not None


def _mode_requests(fake: FakeAutopilot) -> int:
    return sum(1 for m in fake.commands() if int(m.command) == L.MAV_CMD_DO_SET_MODE)


def test_offboard_refused_once_is_primed_again_and_retried() -> None:
    fake = FakeAutopilot(L.Autopilot.PX4, refuse={
        L.MAV_CMD_DO_SET_MODE: Refusal(2, "Offboard rejected: no setpoints"),
    })
    pair = Pair(fake)
    bringup = attach(pair, BringupConfig(altitude_m=10.0, prime_s=1.5))
    times: list[float] = []

    def lift_refusal(p: Pair) -> None:
        n = _mode_requests(p.fake)
        if n > len(times):
            times.append(p.now_s)
        if n >= 1:
            p.fake.refuse.pop(L.MAV_CMD_DO_SET_MODE, None)  # a transient refusal

    pair.on_step.append(lift_refusal)
    run_until_finished(pair, bringup)
    assert bringup.state is BringupState.DONE
    assert _mode_requests(fake) == 2
    assert times[1] - times[0] >= 1.5  # a whole new priming between the two requests
    assert any("Offboard rejected: no setpoints" in w for w in bringup.warnings)


def test_offboard_refused_every_time_fails_after_the_attempts() -> None:
    fake = FakeAutopilot(L.Autopilot.PX4, refuse={
        L.MAV_CMD_DO_SET_MODE: Refusal(2, "Offboard rejected: no setpoints"),
    })
    pair = Pair(fake)
    bringup = attach(pair, BringupConfig(altitude_m=10.0, mode_attempts=3))
    run_until_finished(pair, bringup)
    assert bringup.state is BringupState.FAILED
    assert _mode_requests(fake) == 3
    assert bringup.failure_reason is not None
    assert "Offboard rejected: no setpoints" in bringup.failure_reason
    assert not fake.armed



Sent = tuple[float, BringupState, float, float]


def record_setpoints(pair: Pair, bringup: Bringup) -> list[Sent]:
    """(time, bring-up state, altitude of the fake, z) for each setpoint as it goes out."""
    seen: list[Sent] = []

    def hook(p: Pair) -> None:  # runs after attach's hook in the same step
        got = [m for m in p.fake.received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
        seen.extend((p.now_s, bringup.state, -p.fake.down_m, float(m.z))
                    for m in got[len(seen):])

    pair.on_step.append(hook)
    return seen


def test_ardupilot_sends_no_position_target_from_takeoff_until_the_altitude() -> None:
    """A target in GUIDED ends ArduCopter's takeoff (set_destination: TakeOff -> Pos sub-mode),
    and a copter still landed then stays on the ground: none may go out during the climb."""
    fake = FakeAutopilot(L.Autopilot.ARDUPILOT, climb_rate_m_s=2.0)
    pair = Pair(fake)
    bringup = attach(pair, BringupConfig(altitude_m=12.0))
    seen = record_setpoints(pair, bringup)
    run_until_finished(pair, bringup)
    assert bringup.state is BringupState.DONE, bringup.failure_reason
    [done] = [e for e in bringup.events() if isinstance(e, BringupComplete)]
    pair.run(0.5)  # the stream goes on after bring-up
    states = [state for _, state, _, _ in seen]
    # Priming is kept (harmless on the ground, GUIDED needs none), at the hold point.
    primed = [z for _, state, _, z in seen if state is BringupState.PRIME_SETPOINTS]
    assert len(primed) >= 20
    assert set(primed) == {0.0}
    # Nothing while NAV_TAKEOFF's climb runs (about 6 s of it) ...
    assert BringupState.TAKEOFF not in states
    assert BringupState.CLIMB not in states
    takeoff_at = first_index(fake, "COMMAND_LONG", L.MAV_CMD_NAV_TAKEOFF)
    after = [m for m in fake.received[takeoff_at:]
             if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    resumed = seen[len(seen) - len(after):]
    assert resumed, "the stream did not resume at altitude"
    assert done.time_s > 6.0
    # ... then, from the altitude on (within the tolerance), the hover point at mission altitude.
    assert all(state is BringupState.DONE and alt >= 11.5 for _, state, alt, _ in resumed)
    assert all((m.x, m.y, m.z) == (0.0, 0.0, -12.0) for m in after)
    assert (done.hover.north_m, done.hover.east_m, done.hover.down_m) == (0.0, 0.0, -12.0)


def test_px4_streams_from_priming_through_the_climb_without_a_gap() -> None:
    fake = FakeAutopilot(L.Autopilot.PX4, climb_rate_m_s=2.0)
    pair = Pair(fake)
    bringup = attach(pair, BringupConfig(altitude_m=12.0))
    seen = record_setpoints(pair, bringup)
    run_until_finished(pair, bringup)
    assert bringup.state is BringupState.DONE, bringup.failure_reason
    # One setpoint each 50 ms step, from priming to the end of the climb.
    times = [t for t, _, _, _ in seen]
    assert max(b - a for a, b in itertools.pairwise(times)) == pytest.approx(0.05)
    assert times[-1] == pair.now_s
    assert all(state is not BringupState.TAKEOFF for _, state, _, _ in seen)
    primed = [z for _, state, _, z in seen if state is BringupState.PRIME_SETPOINTS]
    assert len(primed) >= 20
    assert set(primed) == {0.0}
    climb = [(alt, z) for _, state, alt, z in seen if state is BringupState.CLIMB]
    assert len(climb) >= 100  # the ~6 s climb is flown by setpoint
    assert {z for _, z in climb} == {-12.0}
    assert climb[0][0] < 0.5  # from the ground
