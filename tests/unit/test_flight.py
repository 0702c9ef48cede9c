"""The flight state machine, in sim time and in memory: every phase, every exit path.

A `Rig` pairs the real `Flight` with the real `Link`; the vehicle's side is HEARTBEATs and
LOCAL_POSITION_NEDs encoded as MAVLink 2 and decoded by the companion's codec, so the link's
own events (mode changes, arming, loss) drive the flight as they do onboard.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import pytest

from companion.flight import (
    EXIT_ABORTED,
    EXIT_BRINGUP,
    EXIT_ERROR,
    EXIT_OK,
    EXIT_RELEASED,
    EXIT_SIGNAL,
    TRANSITIONS,
    CancelBringup,
    CommandEnd,
    Decided,
    Exit,
    Flight,
    FlightConfig,
    Phase,
    Record,
    TransitionError,
    Trigger,
)
from companion.frames import PositionNed
from companion.mission import Mission, loads
from companion.perception import datagram
from companion.wire.codec import Codec, dialect
from companion.wire.link import (
    MAV_AUTOPILOT_PX4,
    MAV_MODE_FLAG_SAFETY_ARMED,
    PX4_MAIN_AUTO,
    PX4_MAIN_OFFBOARD,
    PX4_MAIN_POSCTL,
    Link,
    LinkConfig,
    px4_custom_mode,
)

OFFBOARD = px4_custom_mode(PX4_MAIN_OFFBOARD)
POSCTL = px4_custom_mode(PX4_MAIN_POSCTL)
LOITER = px4_custom_mode(PX4_MAIN_AUTO, 3)
MAV_CMD_DO_SET_MODE = 176

MISSION = """
[mission]
name = "flight-unit"
seed = 4
decision_period_s = 1.0
altitude_m = 5.0
[grid]
step_m = 2.0
[fire]
safety_margin_m = 3.0
polygon = [[{south}, -10.0], [{south}, 10.0], [{north}, 10.0], [{north}, -10.0]]
[companion]
stale_after_s = 0.5
link_timeout_s = 1.5
settle_decisions = 2
monitor_s = 2.0
{extra}
[[drones]]
id = "uav1"
start = [0.0, 0.0]
system_id = 1
"""


def mission(*, near: bool = False, extra: str = "") -> Mission:
    """The fire 1 m north of the drone (in the zone at once) or 30 m north (never settles)."""
    south, north = (1.0, 10.0) if near else (30.0, 40.0)
    return loads(MISSION.format(south=south, north=north, extra=extra))


class Rig:
    """Flight + Link at sim time `now`; effects collected in order."""

    def __init__(self, m: Mission, config: FlightConfig | None = None) -> None:
        self.mission = m
        self.link = Link(LinkConfig(own_system_id=1, own_component_id=191, vehicle_system_id=1,
                                    link_timeout_s=m.companion.link_timeout_s))
        self.flight = Flight(m, "uav1", self.link, config)
        self.vehicle = Codec(1, 1)  # the autopilot's side of the wire
        self.rx = Codec(1, 191)
        self.now = 0.0
        self.effects: list[Any] = []
        self.sent: list[Any] = []  # what the link put on the wire (commands)
        self.seq = itertools.count()
        self.armed = False
        self.mode = OFFBOARD
        self.position = (0.0, 0.0, 0.0)

    # ---------------------------------------------------------------- the vehicle's side
    def deliver(self, msg: Any) -> None:
        for m in self.rx.feed(self.vehicle.encode(msg)):
            self.link.receive(m, self.now)
            if m.get_type() == "LOCAL_POSITION_NED":
                self.flight.on_position(m.x, m.y, m.z, self.now)
        self.pump()

    def heartbeat(self) -> None:
        base = 1 | (MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.deliver(dialect.MAVLink_heartbeat_message(2, MAV_AUTOPILOT_PX4, base, self.mode,
                                                       4, 3))

    def local_position(self) -> None:
        n, e, d = self.position
        self.deliver(dialect.MAVLink_local_position_ned_message(
            int(self.now * 1000), n, e, d, 0.0, 0.0, 0.0))

    def perceive(self) -> None:
        m = self.mission
        rings = [np.asarray(r) for r in m.fire.rings]
        data = datagram("uav1", next(self.seq), self.now, np.zeros((0, 2)), [], rings)
        self.flight.on_datagram(data, self.now)
        self.pump()

    # ---------------------------------------------------------------- the owner's side
    def pump(self) -> None:
        self.sent.extend(self.link.poll(self.now))
        for event in self.link.events():
            self.flight.on_link_event(event, self.now)
        self.flight.poll(self.now)
        self.effects.extend(self.flight.effects())
        self.sent.extend(self.link.poll(self.now))  # what the flight queued goes out now

    def run(self, seconds: float, *, perceive_hz: float | None = 10.0, beat: bool = True) -> None:
        """Advance sim time; the vehicle beats at 1 Hz, perception comes at `perceive_hz`."""
        end = self.now + seconds
        dt = 0.05
        while self.now < end - 1e-9:
            self.now = round(self.now + dt, 6)
            k = round(self.now / dt)
            if beat and k % 20 == 0:
                self.heartbeat()
                self.local_position()
            if perceive_hz and k % max(1, round(1 / (perceive_hz * dt))) == 0:
                self.perceive()
            self.pump()

    def fly(self) -> None:
        """Detected, armed in OFFBOARD at 5 m: bring-up done (the back end's report)."""
        self.armed, self.position = True, (0.0, 0.0, -5.0)
        self.heartbeat()
        self.local_position()
        self.perceive()
        self.flight.bringup_done(PositionNed(0.0, 0.0, -5.0), self.now)
        self.pump()

    # ---------------------------------------------------------------- what came out
    def of(self, kind: type) -> list[Any]:
        return [e for e in self.effects if isinstance(e, kind)]

    def records(self, kind: str) -> list[Record]:
        return [r for r in self.of(Record) if r.kind == kind]

    def exit_code(self) -> int | None:
        exits = self.of(Exit)
        assert len(exits) <= 1
        return exits[0].code if exits else None

    def answer_end(self, accepted: bool = True) -> None:
        if accepted:
            self.flight.end_accepted(self.now)
        else:
            self.flight.end_refused("DENIED", self.now)
        self.pump()


# ------------------------------------------------------------------------- the table
def test_every_transition_not_in_the_table_raises() -> None:
    flight = Flight(mission(), "uav1", Link(LinkConfig(1, 191)))
    for phase, trigger in itertools.product(Phase, Trigger):
        flight.phase = phase
        if (phase, trigger) in TRANSITIONS:
            flight._to(trigger, 0.0)
            assert flight.phase is TRANSITIONS[(phase, trigger)]
        else:
            with pytest.raises(TransitionError):
                flight._to(trigger, 0.0)


def test_done_is_terminal_and_every_phase_is_reachable() -> None:
    assert not [key for key in TRANSITIONS if key[0] is Phase.DONE]
    reached = {Phase.BRINGUP} | set(TRANSITIONS.values())
    assert reached == set(Phase)


# ------------------------------------------------------------------------- whole flights
def test_a_mission_flies_settles_monitors_lands_and_exits_0() -> None:
    rig = Rig(mission(near=True))
    rig.fly()
    assert rig.flight.phase in (Phase.FLYING, Phase.MONITORING)
    assert rig.records("start")[0].fields["drone_id"] == "uav1"
    rig.run(1.5)
    assert rig.flight.phase is Phase.MONITORING
    assert rig.of(Decided)
    assert rig.records("settled")
    assert not rig.of(CommandEnd)
    rig.run(2.6)  # monitor_s = 2 s, then the 0.5 s end hold
    assert rig.of(CommandEnd) == [CommandEnd("land")]
    assert rig.flight.phase is Phase.ENDING
    assert rig.flight.setpoint(rig.now, None) is not None  # streaming until accepted
    rig.answer_end()
    assert rig.flight.phase is Phase.AWAITING_DISARM
    assert rig.flight.setpoint(rig.now, None) is None  # the autopilot lands by itself
    rig.armed = False
    rig.heartbeat()
    assert rig.exit_code() == EXIT_OK
    end = rig.records("end")[-1].fields
    assert end == {"reason": "mission done", "action": "land", "disarmed": True}


def test_monitoring_does_not_end_while_the_link_is_down() -> None:
    rig = Rig(mission(near=True))
    rig.fly()
    rig.run(1.5)
    assert rig.flight.phase is Phase.MONITORING
    rig.run(4.0, beat=False)  # silent past link_timeout_s and past monitor_s
    assert rig.records("event")[-1].fields["kind"] == "link_lost"
    assert not rig.of(CommandEnd)
    rig.run(1.0)  # heartbeats again, in OFFBOARD: the end goes on
    assert rig.flight.phase in (Phase.END_HOLD, Phase.ENDING)


def test_a_decision_is_a_target_the_stream_sends() -> None:
    rig = Rig(mission())
    rig.fly()
    rig.run(3.0)
    decided = rig.of(Decided)
    assert len(decided) >= 2
    last = decided[-1].decision
    sp = rig.flight.setpoint(rig.now, None)
    assert sp is not None
    assert (sp.north_m, sp.east_m, sp.down_m) == (last.target[0], last.target[1], -5.0)


# ------------------------------------------------------------------------- bring-up
def test_bringup_failure_exits_3_with_its_reason() -> None:
    rig = Rig(mission())
    rig.flight.bringup_failed("no LOCAL_POSITION_NED within 20 s", 1.0)
    rig.pump()
    assert rig.exit_code() == EXIT_BRINGUP
    assert rig.records("end")[0].fields["reason"].startswith("bring-up failed: no LOCAL")


def test_bringup_failing_with_the_vehicle_armed_lands_it_and_exits_3() -> None:
    """Not left to the autopilot's failsafe: hold where it is, the end action, exit 3."""
    rig = Rig(mission())
    rig.armed, rig.position = True, (1.0, 2.0, -3.0)
    rig.heartbeat()
    rig.local_position()
    rig.flight.bringup_failed("vehicle link lost for 33.0 s (abort_after_s 30 s)", rig.now)
    rig.pump()
    assert rig.flight.phase is Phase.END_HOLD
    assert rig.flight.setpoint(rig.now, None) == PositionNed(1.0, 2.0, -3.0)
    rig.run(0.6)
    assert [c.action for c in rig.of(CommandEnd)] == ["land"]
    rig.answer_end()
    rig.armed = False
    rig.heartbeat()
    assert rig.exit_code() == EXIT_BRINGUP
    [end] = rig.records("end")
    assert end.fields["reason"].startswith("bring-up failed: vehicle link lost")
    assert end.fields["disarmed"] is True


def test_a_signal_in_bringup_unarmed_exits_at_once() -> None:
    rig = Rig(mission())
    rig.heartbeat()
    rig.flight.on_signal("SIGTERM", rig.now)
    rig.pump()
    assert rig.of(CancelBringup)
    assert rig.exit_code() == EXIT_SIGNAL
    assert not rig.of(CommandEnd)


def test_a_signal_mid_climb_streams_the_bringup_target_then_lands() -> None:
    rig = Rig(mission())
    rig.armed = True
    rig.heartbeat()
    climb = PositionNed(0.0, 0.0, -5.0)
    rig.flight.on_signal("SIGINT", rig.now)
    rig.pump()
    assert rig.of(CancelBringup)
    assert rig.flight.phase is Phase.END_HOLD
    assert rig.flight.setpoint(rig.now, climb) == climb
    rig.flight.bringup_done(climb, rig.now)  # too late: ignored
    assert rig.flight.pilot is None
    rig.run(0.6, perceive_hz=None)
    assert rig.of(CommandEnd) == [CommandEnd("land")]
    rig.answer_end()
    rig.armed = False
    rig.heartbeat()
    assert rig.exit_code() == EXIT_SIGNAL


# ------------------------------------------------------------------------- signals
def test_a_signal_in_flight_holds_where_the_vehicle_is_then_lands() -> None:
    rig = Rig(mission(extra='on_signal = "return"'))
    rig.fly()
    rig.run(2.0)
    rig.position = (0.7, -0.3, -5.0)
    rig.local_position()
    rig.flight.on_signal("SIGTERM", rig.now)
    rig.pump()
    assert rig.flight.phase is Phase.END_HOLD
    sp = rig.flight.setpoint(rig.now, None)
    assert sp is not None
    assert (sp.north_m, sp.east_m) == pytest.approx((0.7, -0.3), abs=1e-6)  # float32 wire
    decisions = len(rig.of(Decided))
    deadline = rig.flight.next_deadline_s()
    assert deadline == pytest.approx(rig.now + 0.5)
    rig.run(0.6)
    assert len(rig.of(Decided)) == decisions  # no decision after the signal
    assert rig.of(CommandEnd) == [CommandEnd("return")]
    rig.answer_end()
    rig.armed = False
    rig.heartbeat()
    assert rig.exit_code() == EXIT_SIGNAL
    assert rig.records("end")[-1].fields["reason"] == "signal SIGTERM"


def test_a_second_signal_exits_at_once() -> None:
    rig = Rig(mission())
    rig.fly()
    rig.flight.on_signal("SIGTERM", rig.now)
    rig.flight.on_signal("SIGTERM", rig.now)
    rig.pump()
    assert rig.exit_code() == EXIT_SIGNAL
    assert not rig.of(CommandEnd)
    assert rig.records("end")[-1].fields["reason"] == "second signal SIGTERM"


# ------------------------------------------------------------------------- releases
def test_a_pilots_mode_change_releases_and_a_disarm_then_exits_4() -> None:
    rig = Rig(mission())
    rig.fly()
    rig.run(1.0)
    rig.mode = POSCTL
    rig.heartbeat()
    assert rig.flight.phase is Phase.RELEASED
    assert not rig.flight.commanding
    assert rig.flight.setpoint(rig.now, PositionNed(0, 0, -5)) is None
    assert rig.records("event")[-1].fields == {"kind": "released",
                                               "why": "mode changed to POSCTL"}
    decisions = len(rig.of(Decided))
    rig.run(2.0)
    assert len(rig.of(Decided)) == decisions
    rig.armed = False
    rig.heartbeat()
    assert rig.exit_code() == EXIT_RELEASED


def test_a_signal_after_a_release_exits_without_a_command() -> None:
    rig = Rig(mission())
    rig.fly()
    rig.mode = LOITER
    rig.heartbeat()
    rig.flight.on_signal("SIGTERM", rig.now)
    rig.pump()
    assert rig.exit_code() == EXIT_SIGNAL
    assert not rig.of(CommandEnd)
    assert rig.records("end")[-1].fields["action"] == "none (released)"


def test_retake_control_asks_for_offboard_and_keeps_flying() -> None:
    rig = Rig(mission(extra="retake_control = true"))
    rig.fly()
    rig.sent.clear()
    rig.mode = POSCTL
    rig.heartbeat()
    assert rig.flight.phase is Phase.FLYING
    [cmd] = [m for m in rig.sent if m.get_type() == "COMMAND_LONG"]
    assert cmd.command == MAV_CMD_DO_SET_MODE
    assert int(cmd.param2) == PX4_MAIN_OFFBOARD
    assert rig.records("event")[-1].fields["kind"] == "retake"


def test_a_retake_left_unanswered_is_asked_again_then_given_up_after_abort_after_s() -> None:
    rig = Rig(mission(extra="retake_control = true\nabort_after_s = 8.0"))
    rig.fly()
    rig.sent.clear()
    rig.mode = POSCTL
    rig.heartbeat()
    rig.run(7.5)  # no COMMAND_ACK ever: 3 attempts (3 s), 1 s pause, again
    retakes = [r for r in rig.records("event") if r.fields["kind"] == "retake"]
    assert len(retakes) == 2
    assert retakes[1].fields["why"] == "mode still POSCTL"
    assert rig.flight.phase is not Phase.RELEASED
    rig.run(2.0)
    assert rig.flight.phase is Phase.RELEASED
    [released] = [r for r in rig.records("event") if r.fields["kind"] == "released"]
    assert "not taken back within abort_after_s" in released.fields["why"]


def test_a_mode_change_in_the_end_hold_leaves_the_vehicle_to_the_pilot() -> None:
    rig = Rig(mission())
    rig.fly()
    rig.flight.on_signal("SIGTERM", rig.now)
    rig.pump()
    rig.mode = POSCTL
    rig.heartbeat()
    rig.run(1.0)
    assert rig.exit_code() == EXIT_SIGNAL
    assert not rig.of(CommandEnd)
    assert rig.records("end")[-1].fields["action"] == "none (released)"


def test_our_own_land_is_not_a_release() -> None:
    rig = Rig(mission())
    rig.fly()
    rig.flight.on_signal("SIGTERM", rig.now)
    rig.run(0.6)
    assert rig.flight.phase is Phase.ENDING
    rig.mode = px4_custom_mode(PX4_MAIN_AUTO, 6)  # AUTO.LAND, from our command
    rig.heartbeat()
    assert rig.flight.phase is Phase.ENDING
    rig.answer_end()
    assert rig.flight.phase is Phase.AWAITING_DISARM


# ------------------------------------------------------------------------- holds, the link
def test_stale_perception_holds_and_fresh_perception_resumes() -> None:
    rig = Rig(mission())
    rig.fly()
    rig.run(1.0)
    rig.run(1.0, perceive_hz=None)
    assert rig.flight.phase is Phase.HOLDING
    assert "stale" in rig.flight.pilot.hold_reasons  # type: ignore[union-attr]
    held = len(rig.of(Decided))
    rig.run(0.05, perceive_hz=None)
    assert len(rig.of(Decided)) == held
    rig.run(1.5)
    assert rig.flight.phase is Phase.FLYING
    assert len(rig.of(Decided)) > held


def test_a_lost_link_holds_and_its_return_in_offboard_resumes() -> None:
    rig = Rig(mission())
    rig.fly()
    rig.run(3.0, beat=False)
    assert rig.flight.phase is Phase.HOLDING
    kinds = [r.fields["kind"] for r in rig.records("event")]
    assert "link_lost" in kinds
    rig.run(1.5)
    assert rig.flight.phase is Phase.FLYING
    assert rig.records("event")[-1].fields["kind"] in ("link_restored", "resume")


def test_the_link_back_in_another_mode_is_a_release() -> None:
    rig = Rig(mission())
    rig.fly()
    rig.run(3.0, beat=False)
    rig.mode = LOITER
    rig.heartbeat()
    assert rig.flight.phase is Phase.RELEASED


# ------------------------------------------------------------------------- the end's failures
def test_a_refused_end_is_asked_again_and_exits_1_after_abort_after_s() -> None:
    rig = Rig(mission(extra="abort_after_s = 5.0"))
    rig.fly()
    rig.flight.on_signal("SIGTERM", rig.now)
    rig.run(0.6)
    assert len(rig.of(CommandEnd)) == 1
    rig.answer_end(accepted=False)
    assert rig.exit_code() is None
    assert rig.flight.phase is Phase.ENDING
    assert rig.flight.setpoint(rig.now, None) is not None  # still holding
    rig.run(1.05)
    assert len(rig.of(CommandEnd)) == 2  # asked again
    for _ in range(10):
        if rig.exit_code() is not None:
            break
        rig.answer_end(accepted=False)
        rig.run(1.05)
    assert rig.exit_code() == EXIT_ERROR
    assert rig.records("end")[-1].fields["error"] == "DENIED"
    assert 4 <= len(rig.of(CommandEnd)) <= 6
    assert [r.fields["kind"] for r in rig.records("event")].count("end_retry") >= 3


def test_an_end_whose_ack_was_lost_but_took_effect_is_accepted() -> None:
    rig = Rig(mission())
    rig.fly()
    rig.flight.on_signal("SIGTERM", rig.now)
    rig.run(0.6)
    rig.flight.end_refused("land: no COMMAND_ACK after 3 attempts", rig.now)
    rig.mode = LOITER  # the vehicle did switch: only the answer was lost
    rig.heartbeat()
    rig.run(1.1)
    assert rig.flight.phase is Phase.AWAITING_DISARM
    assert len(rig.of(CommandEnd)) == 1
    rig.armed = False
    rig.heartbeat()
    assert rig.exit_code() == EXIT_SIGNAL


def test_a_perception_stall_shorter_than_abort_after_s_is_held_through() -> None:
    rig = Rig(mission(extra="abort_after_s = 4.0"))
    rig.fly()
    rig.run(1.0)
    rig.run(3.0, perceive_hz=None)  # stale from 0.5 s: held 2.5 s
    assert rig.flight.phase is Phase.HOLDING
    rig.run(1.0)
    assert rig.flight.phase is Phase.FLYING
    assert rig.exit_code() is None
    assert not rig.of(CommandEnd)


def test_a_perception_stall_longer_than_abort_after_s_aborts_with_the_end_action() -> None:
    rig = Rig(mission(extra="abort_after_s = 4.0"))
    rig.fly()
    rig.run(1.0)
    rig.run(4.4, perceive_hz=None)
    assert rig.flight.phase is Phase.HOLDING
    rig.run(0.3, perceive_hz=None)  # 4 s after the hold began (0.5 s after the last datagram)
    assert rig.flight.phase in (Phase.END_HOLD, Phase.ENDING)
    [abort] = [r for r in rig.records("event") if r.fields["kind"] == "abort"]
    assert "abort_after_s" in abort.fields["detail"]
    assert "stale" in abort.fields["detail"]
    rig.run(0.6, perceive_hz=None)
    assert [c.action for c in rig.of(CommandEnd)] == ["land"]
    rig.answer_end()
    rig.armed = False
    rig.heartbeat()
    assert rig.exit_code() == EXIT_ABORTED
    assert rig.records("end")[-1].fields["disarmed"] is True


def test_a_link_loss_while_monitoring_aborts_after_abort_after_s() -> None:
    text = MISSION.format(south=1.0, north=10.0, extra="abort_after_s = 3.0")
    rig = Rig(loads(text.replace("monitor_s = 2.0", "monitor_s = 60.0")))
    rig.fly()
    while rig.flight.phase is not Phase.MONITORING:
        assert rig.now < 5.0
        rig.run(0.05)
    rig.run(1.0 - rig.now % 1.0)  # just after a heartbeat and position: 1.5 s to the loss
    rig.run(4.4, beat=False)  # lost 1.5 s after the last frame, then 3 s more
    assert rig.flight.phase is Phase.MONITORING
    rig.run(0.3, beat=False)
    assert rig.flight.phase in (Phase.END_HOLD, Phase.ENDING)
    assert rig.flight.exit_code == EXIT_ABORTED


def test_no_disarm_within_the_limit_exits_1() -> None:
    rig = Rig(mission(), FlightConfig(end_timeout_s=3.0))
    rig.fly()
    rig.flight.on_signal("SIGTERM", rig.now)
    rig.run(0.6)
    rig.answer_end()
    rig.run(2.5)
    assert rig.exit_code() is None
    rig.run(1.0)
    assert rig.exit_code() == EXIT_ERROR
    assert rig.records("end")[-1].fields["disarmed"] is False


def test_a_vehicle_disarmed_by_someone_while_monitoring_is_released_with_no_command() -> None:
    """Landed by someone (a pilot, the autopilot's failsafe), still in OFFBOARD: not ours to
    land or arm again; the flight ends at once, exit 4 (before: it watched on until
    monitor_s and exited 0, as if the mission had been flown)."""
    rig = Rig(mission(near=True))
    rig.fly()
    rig.run(1.5)
    rig.armed = False
    rig.heartbeat()
    rig.run(3.0)
    assert rig.exit_code() == EXIT_RELEASED
    assert not rig.of(CommandEnd)
    assert rig.records("end")[-1].fields["reason"] == "released, vehicle disarmed"


def test_the_datagram_that_ends_a_stale_hold_can_also_settle() -> None:
    """Resume and settle in one poll: the flight passes through FLYING to MONITORING."""
    rig = Rig(mission(near=True))
    rig.fly()
    rig.run(0.05)  # the first decision, in the zone: one more in-zone check settles
    assert len(rig.of(Decided)) == 1
    rig.run(1.5, perceive_hz=None)  # stale: hold, and the period passes
    assert rig.flight.phase is Phase.HOLDING
    rig.perceive()
    assert rig.flight.phase is Phase.MONITORING
    kinds = [r.fields.get("kind") for r in rig.of(Record) if r.kind in ("event", "settled")]
    assert kinds[-2:] == ["resume", "settled"]


def test_a_signal_that_holds_outside_the_geofence_records_the_clamp() -> None:
    rig = Rig(mission(extra="[geofence]\nmin = [-1.0, -1.0]\nmax = [1.0, 1.0]"))
    rig.fly()
    rig.position = (25.0, -30.0, -5.0)  # blown outside the fence
    rig.local_position()
    rig.flight.on_signal("SIGTERM", rig.now)
    rig.pump()
    kinds = [r.fields.get("kind") for r in rig.records("event")]
    assert kinds[-2:] == ["clamp", "end"]
    sp = rig.flight.setpoint(rig.now, None)
    assert sp is not None
    assert (sp.north_m, sp.east_m) == (1.0, -1.0)
