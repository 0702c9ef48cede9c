"""Bring-up sequencing per autopilot, against the real mock endpoint through bytes, in sim time."""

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
    BringupProgress,
    BringupState,
)
from sim_vehicle.vehicle import Px4Mode, VehicleLimits
from tests.wire.mock_pair import MockAutopilot, Pair


def attach(pair: Pair, config: BringupConfig) -> Bringup:
    """Drive a Bringup from the pair: forward events, stream its setpoint at 20 Hz."""
    bringup = Bringup(pair.link, config)

    def hook(p: Pair) -> None:
        bringup.poll(p.now_s)
        target = bringup.setpoint_target
        if target is not None:
            p.send(p.link.setpoint(p.now_s, target.north_m, target.east_m, target.down_m))
            bringup.setpoint_sent(p.now_s)

    pair.planner_ok = True
    pair.on_step.append(hook)
    pair.listeners.append(bringup.on_event)
    return bringup


def command_order(ap: MockAutopilot) -> list[int]:
    order = [L.MAV_CMD_DO_SET_MODE, L.MAV_CMD_COMPONENT_ARM_DISARM, L.MAV_CMD_NAV_TAKEOFF]
    return [int(m.command) for m in ap.commands() if int(m.command) in order]


def first_index(ap: MockAutopilot, mtype: str, command: int | None = None) -> int:
    for i, m in enumerate(ap.received):
        if m.get_type() == mtype and (command is None or m.command == command):
            return i
    raise AssertionError(f"no {mtype}")


def run_until_finished(pair: Pair, bringup: Bringup, limit_s: float = 60.0) -> None:
    while not bringup.finished and pair.now_s < limit_s:
        pair.step(0.05)


def test_px4_offboard_arm_then_climb_by_setpoint() -> None:
    ap = MockAutopilot.of(L.Autopilot.PX4)
    pair = Pair(ap)
    bringup = attach(pair, BringupConfig(altitude_m=15.0))
    run_until_finished(pair, bringup)
    assert bringup.state is BringupState.DONE, bringup.failure_reason
    [done] = [e for e in bringup.events() if isinstance(e, BringupComplete)]
    assert done.autopilot is L.Autopilot.PX4
    assert done.hover.down_m == -15.0
    assert command_order(ap) == [L.MAV_CMD_DO_SET_MODE, L.MAV_CMD_COMPONENT_ARM_DISARM]
    [mode] = ap.commands(L.MAV_CMD_DO_SET_MODE)
    assert (mode.param1, mode.param2, mode.param3) == (1, L.PX4_MAIN_OFFBOARD, 0)
    # setpoints streamed for more than a second before OFFBOARD was requested
    setpoints = [
        m for m in ap.received[: first_index(ap, "COMMAND_LONG", L.MAV_CMD_DO_SET_MODE)]
        if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    ]
    assert len(setpoints) >= 20
    assert all(m.z == 0.0 for m in setpoints)
    assert setpoints[-1].time_boot_ms - setpoints[0].time_boot_ms > 1000
    assert -ap.down_m >= 14.5
    intervals = {int(m.param1) for m in ap.commands(L.MAV_CMD_SET_MESSAGE_INTERVAL)}
    assert {32, 245} <= intervals


def test_ardupilot_guided_arm_takeoff_and_wait_for_altitude() -> None:
    ap = MockAutopilot.of(L.Autopilot.ARDUPILOT)
    pair = Pair(ap)
    bringup = attach(pair, BringupConfig(altitude_m=12.0))
    run_until_finished(pair, bringup)
    assert bringup.state is BringupState.DONE, bringup.failure_reason
    assert command_order(ap) == [
        L.MAV_CMD_DO_SET_MODE, L.MAV_CMD_COMPONENT_ARM_DISARM, L.MAV_CMD_NAV_TAKEOFF,
    ]
    [mode] = ap.commands(L.MAV_CMD_DO_SET_MODE)
    assert (mode.param1, mode.param2) == (1, L.COPTER_GUIDED)
    [takeoff] = ap.commands(L.MAV_CMD_NAV_TAKEOFF)
    assert takeoff.param7 == 12.0
    assert -ap.down_m >= 11.5


def test_no_vehicle_fails_with_clear_reason() -> None:
    ap = MockAutopilot.of(L.Autopilot.PX4)
    ap.heartbeats_on = False
    pair = Pair(ap)
    bringup = attach(pair, BringupConfig(altitude_m=10.0, vehicle_wait_s=5.0))
    run_until_finished(pair, bringup)
    assert bringup.state is BringupState.FAILED
    assert bringup.failure_reason == (
        "no autopilot HEARTBEAT from system 1 within 5 s (during wait_vehicle)"
    )
    assert pair.now_s == pytest.approx(5.05, abs=0.06)


def test_arming_refused_to_the_limit_fails_with_the_autopilot_reason() -> None:
    """Copter takes GUIDED but refuses to arm on a battery at 10 %: refused arming is retried
    (a cold vehicle is not ready yet) until the limit, then bring-up fails with its text."""
    ap = MockAutopilot.of(L.Autopilot.ARDUPILOT, battery_pct=10.0)
    pair = Pair(ap)
    bringup = attach(pair, BringupConfig(altitude_m=10.0, ready_wait_s=20.0, arm_retry_s=3.0))
    run_until_finished(pair, bringup)
    assert bringup.state is BringupState.FAILED
    assert bringup.failure_reason is not None
    assert bringup.failure_reason.startswith(
        "arm: FAILED: Arm: Battery 1 below minimum (refused ")
    assert bringup.failure_reason.endswith(" (during arm)")
    failed: list[Any] = [e for e in bringup.events() if isinstance(e, BringupFailed)]
    assert failed[0].state is BringupState.ARM
    assert not ap.armed
    assert len(ap.commands(L.MAV_CMD_COMPONENT_ARM_DISARM)) >= 5  # every 3 s, up to 20 s
    assert pair.now_s < 21.0


def test_px4_arming_refused_silently_is_retried_until_accepted() -> None:
    """PX4 refuses arming while its checks fail, with TEMPORARILY_REJECTED and no text: here
    without GPS for the first 5 s (OFFBOARD is taken all the same: disarmed, any mode is);
    the retry after `arm_retry_s` arms."""
    ap = MockAutopilot.of(L.Autopilot.PX4, gps_outages=[(0.0, 5.0)])
    pair = Pair(ap)
    bringup = attach(pair, BringupConfig(altitude_m=5.0, arm_retry_s=2.0))
    run_until_finished(pair, bringup)
    assert bringup.state is BringupState.DONE, bringup.failure_reason
    arms = ap.commands(L.MAV_CMD_COMPONENT_ARM_DISARM)
    assert [m.confirmation for m in arms] == [0, 0]  # two commands, not a retransmission
    assert any("arm: TEMPORARILY_REJECTED" in w for w in bringup.warnings)
    progress = [e for e in bringup.events() if isinstance(e, BringupProgress)]
    assert any("arming refused" in e.detail for e in progress)


@pytest.mark.parametrize("autopilot", [L.Autopilot.PX4, L.Autopilot.ARDUPILOT])
def test_a_cold_vehicle_is_waited_for_with_progress(autopilot: L.Autopilot) -> None:
    """The real start-up (ArduPilot: no LOCAL_POSITION_NED for about 38 s, arming refused
    until about 39 s; PX4: 11 s and 14 s): bring-up waits, says so, and flies."""
    ap = MockAutopilot.of(autopilot, startup_s=None)
    pair = Pair(ap)
    bringup = attach(pair, BringupConfig(altitude_m=5.0, origin_required=True))
    run_until_finished(pair, bringup, limit_s=90.0)
    assert bringup.state is BringupState.DONE, bringup.failure_reason
    events = bringup.events()
    progress = [e for e in events if isinstance(e, BringupProgress)]
    ready_s = ap.vehicle.startup.armable_s
    assert progress, "no progress reported"
    assert progress[0].state is BringupState.WAIT_POSITION
    assert "waiting for LOCAL_POSITION_NED" in progress[0].detail
    assert progress[0].limit_s == 180.0
    if autopilot is L.Autopilot.ARDUPILOT:
        assert len(progress) >= 3  # every 10 s of the 38 s
        assert any("the vehicle last said: " in e.detail for e in progress)
        streams = {int(m.param1) for m in ap.commands(L.MAV_CMD_SET_MESSAGE_INTERVAL)}
        assert L.dialect.MAVLINK_MSG_ID_LOCAL_POSITION_NED in streams  # asked for at once
        assert ap.commands(L.MAV_CMD_SET_MESSAGE_INTERVAL)[0].param1 in streams
    [done] = [e for e in events if isinstance(e, BringupComplete)]
    assert done.time_s > ready_s
    assert -ap.down_m >= 4.5


def test_mode_taken_away_during_climb_fails() -> None:
    ap = MockAutopilot.of(L.Autopilot.PX4, limits=VehicleLimits(max_climb_m_s=0.5))
    pair = Pair(ap)
    bringup = attach(pair, BringupConfig(altitude_m=30.0))
    while bringup.state is not BringupState.CLIMB and pair.now_s < 30.0:
        pair.step(0.05)
    assert bringup.state is BringupState.CLIMB
    ap.set_mode(Px4Mode.AUTO_LOITER)  # a ground station takes over (Hold)
    run_until_finished(pair, bringup)
    assert bringup.failure_reason == "mode changed to AUTO.LOITER by someone else (during climb)"


def test_origin_required_waits_for_it() -> None:
    ap = MockAutopilot.of(L.Autopilot.PX4)
    pair = Pair(ap)
    bringup = attach(pair, BringupConfig(altitude_m=5.0, origin_required=True))
    run_until_finished(pair, bringup)
    assert bringup.state is BringupState.DONE, bringup.failure_reason
    assert pair.link.vehicle.local_origin is not None


def _mode_requests(ap: MockAutopilot) -> int:
    return sum(1 for m in ap.commands() if int(m.command) == L.MAV_CMD_DO_SET_MODE)


def _armed_without_signal(outage_s: float) -> MockAutopilot:
    """A PX4 someone armed on the ground (in Hold), without GPS for ``outage_s``: its
    setpoints are ignored meanwhile, and armed, PX4 takes OFFBOARD only when it can run."""
    ap = MockAutopilot.of(L.Autopilot.PX4, params={"COM_DISARM_PRFLT": 0.0},
                          gps_outages=[(0.0, outage_s)])
    assert ap.vehicle.arm(0.0, force=True).result == 0
    return ap


def test_offboard_refused_once_is_primed_again_and_retried() -> None:
    ap = _armed_without_signal(3.0)
    pair = Pair(ap)
    bringup = attach(pair, BringupConfig(altitude_m=10.0, prime_s=1.5))
    times: list[float] = []

    def record(p: Pair) -> None:
        if _mode_requests(p.ap) > len(times):
            times.append(p.now_s)

    pair.on_step.append(record)
    run_until_finished(pair, bringup)
    assert bringup.state is BringupState.DONE
    assert _mode_requests(ap) == 2
    assert times[1] - times[0] >= 1.5  # a whole new priming between the two requests
    assert any("set mode OFFBOARD: TEMPORARILY_REJECTED" in w for w in bringup.warnings)


def test_offboard_refused_every_time_fails_after_the_attempts() -> None:
    ap = _armed_without_signal(100.0)
    pair = Pair(ap)
    bringup = attach(pair, BringupConfig(altitude_m=10.0, mode_attempts=3))
    run_until_finished(pair, bringup)
    assert bringup.state is BringupState.FAILED
    assert _mode_requests(ap) == 3
    assert bringup.failure_reason == (
        "set mode OFFBOARD: TEMPORARILY_REJECTED (during set_mode)")


Sent = tuple[float, BringupState, float, float]


def record_setpoints(pair: Pair, bringup: Bringup) -> list[Sent]:
    """(time, bring-up state, altitude of the vehicle, z) for each setpoint as it goes out."""
    seen: list[Sent] = []

    def hook(p: Pair) -> None:  # runs after attach's hook in the same step
        got = [m for m in p.ap.received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
        seen.extend((p.now_s, bringup.state, -p.ap.down_m, float(m.z))
                    for m in got[len(seen):])

    pair.on_step.append(hook)
    return seen


def test_ardupilot_sends_no_position_target_from_takeoff_until_the_altitude() -> None:
    """A target in GUIDED ends ArduCopter's takeoff (set_destination: TakeOff -> Pos sub-mode),
    and a copter still landed then stays on the ground: none may go out during the climb."""
    ap = MockAutopilot.of(L.Autopilot.ARDUPILOT, limits=VehicleLimits(max_climb_m_s=2.0))
    pair = Pair(ap)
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
    takeoff_at = first_index(ap, "COMMAND_LONG", L.MAV_CMD_NAV_TAKEOFF)
    after = [m for m in ap.received[takeoff_at:]
             if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    resumed = seen[len(seen) - len(after):]
    assert resumed, "the stream did not resume at altitude"
    assert done.time_s > 6.0
    # ... then, from the altitude on (within the tolerance), the hover point at mission altitude.
    assert all(state is BringupState.DONE and alt >= 11.5 for _, state, alt, _ in resumed)
    assert all((m.x, m.y, m.z) == (0.0, 0.0, -12.0) for m in after)
    assert (done.hover.north_m, done.hover.east_m, done.hover.down_m) == (0.0, 0.0, -12.0)


def test_px4_streams_from_priming_through_the_climb_without_a_gap() -> None:
    ap = MockAutopilot.of(L.Autopilot.PX4, limits=VehicleLimits(max_climb_m_s=2.0))
    pair = Pair(ap)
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
