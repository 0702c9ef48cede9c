"""The Link against the real mock endpoint, through bytes, both codecs and sim time."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.frames import GeoPoint
from companion.wire import link as L
from companion.wire.codec import Codec, SigningConfig, dialect
from sim_vehicle.vehicle import CopterMode, Px4Mode
from tests.wire.mock_pair import MockAutopilot, Pair, lose_all, lose_first

NOT_STREAMED = mavlink.MAVLINK_MSG_ID_SCALED_IMU  # a real message the mock never builds


@pytest.mark.parametrize(
    ("autopilot", "mode_name"),
    [(L.Autopilot.PX4, "AUTO.LOITER"), (L.Autopilot.ARDUPILOT, "STABILIZE")],
)
def test_detects_personality_and_mode(autopilot: L.Autopilot, mode_name: str) -> None:
    """The mock boots as its autopilot does: PX4 in Hold (AUTO.LOITER), Copter in STABILIZE.
    (Copter streams nothing but HEARTBEAT until asked: the position is asked for here.)"""
    pair = Pair(MockAutopilot.of(autopilot))
    pair.link.send_command(L.message_interval_command(dialect.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                                                      10.0), pair.now_s)
    pair.run(1.0)
    [found] = pair.of_type(L.VehicleDetected)
    assert found.autopilot is autopilot
    assert found.system_id == 1
    assert found.component_id == 1
    assert pair.link.vehicle.autopilot is autopilot
    assert pair.link.vehicle.mode is not None
    assert pair.link.vehicle.mode.name == mode_name
    assert pair.link.vehicle.link_up
    assert pair.link.vehicle.local_position is not None


def test_heartbeat_only_while_planner_healthy() -> None:
    pair = Pair(MockAutopilot.of(L.Autopilot.PX4))
    pair.run(3.0)
    assert pair.link.stats.heartbeats_sent == 0
    pair.planner_ok = True
    pair.run(5.0)
    heartbeats = [m for m in pair.ap.received if m.get_type() == "HEARTBEAT"]
    assert len(heartbeats) in (5, 6)  # 1 Hz
    hb = heartbeats[0]
    assert hb.type == L.MAV_TYPE_ONBOARD_CONTROLLER
    assert hb.autopilot == L.MAV_AUTOPILOT_INVALID
    assert hb.get_srcComponent() == 191
    pair.planner_ok = False  # the decision loop died
    before = pair.link.stats.heartbeats_sent
    pair.run(6.0)
    # at most the heartbeats within planner_timeout_s (2 s) after the last sign of life
    assert pair.link.stats.heartbeats_sent - before <= 2
    late = pair.link.stats.heartbeats_sent
    pair.run(3.0)
    assert pair.link.stats.heartbeats_sent == late


def test_command_retried_then_acked() -> None:
    ap = MockAutopilot.of(L.Autopilot.PX4)
    ap.lose_to_vehicle = lose_first(2, "COMMAND_LONG")  # the link loses two commands
    pair = Pair(ap)
    pair.run(1.0)
    token = pair.link.send_command(L.arm_command(True), pair.now_s)
    pair.run(4.0)
    [acked] = pair.of_type(L.CommandAcked)
    assert acked.token == token
    assert acked.attempts == 3
    confirmations = [m.confirmation for m in ap.commands(L.MAV_CMD_COMPONENT_ARM_DISARM)]
    assert confirmations == [0, 1, 2]
    assert ap.armed
    assert pair.of_type(L.ArmedChanged)[-1].armed


def _arming_that_never_arrives() -> tuple[MockAutopilot, Pair, int]:
    """A PX4 that loses every COMMAND_LONG, and an arming sent to it: its token."""
    ap = MockAutopilot.of(L.Autopilot.PX4)
    ap.lose_to_vehicle = lose_all("COMMAND_LONG")
    pair = Pair(ap)
    pair.run(1.0)
    return ap, pair, pair.link.send_command(L.arm_command(True), pair.now_s)


def test_command_never_acked_fails_after_attempts() -> None:
    _, pair, token = _arming_that_never_arrives()
    pair.run(2.9)
    assert not pair.of_type(L.CommandFailed)
    pair.run(0.2)
    [failed] = pair.of_type(L.CommandFailed)
    assert failed.token == token
    assert failed.result is None
    assert failed.attempts == 3
    assert "no COMMAND_ACK" in failed.reason


def test_a_cancelled_command_is_not_sent_again_and_does_not_fail() -> None:
    ap, pair, token = _arming_that_never_arrives()
    queued = pair.link.send_command(L.arm_command(False), pair.now_s)
    pair.run(0.5)  # the first is out, waiting for its ACK; the second is queued
    assert pair.link.cancel_command(queued)
    assert pair.link.cancel_command(token)
    assert not pair.link.cancel_command(token)
    pair.run(5.0)
    assert [m.confirmation for m in ap.commands(L.MAV_CMD_COMPONENT_ARM_DISARM)] == [0]
    assert not pair.of_type(L.CommandFailed)
    assert not ap.armed


@pytest.mark.parametrize("text_after_ack", [False, True])
def test_refusal_carries_statustext_reason(text_after_ack: bool) -> None:
    """A vehicle's refusal (Copter arming without GPS) says why after its ACK; the endpoint's
    own refusal (a stream it cannot send) says why before it. Either way the text is the
    reason. (PX4 sends no STATUSTEXT: see test_refusal_of_px4_is_silent.)"""
    if text_after_ack:
        ap = MockAutopilot.of(L.Autopilot.ARDUPILOT, gps_outages=[(0.0, 100.0)])
        spec, text, result = L.arm_command(True), "Arm: GPS 1: Bad fix", "FAILED"
    else:
        ap = MockAutopilot.of(L.Autopilot.ARDUPILOT)
        spec = L.message_interval_command(NOT_STREAMED, 1.0)
        text, result = f"Message interval: {NOT_STREAMED} not streamed", "DENIED"
    pair = Pair(ap)
    pair.run(1.0)
    before = len(ap.sent)
    pair.link.send_command(spec, pair.now_s)
    pair.run(1.0)
    [failed] = pair.of_type(L.CommandFailed)
    assert L.MAV_RESULT_NAMES[failed.result or 0] == result
    assert result in failed.reason
    assert text in failed.reason
    assert len(ap.commands(spec.command)) == 1  # refusals not retried
    assert not ap.armed
    answers = [m.get_type() for m in ap.sent[before:]
               if m.get_type() in ("COMMAND_ACK", "STATUSTEXT")]
    assert answers == (["COMMAND_ACK", "STATUSTEXT"] if text_after_ack
                       else ["STATUSTEXT", "COMMAND_ACK"])


def test_refusal_of_px4_is_silent() -> None:
    """PX4 reports refusals through its events protocol, not STATUSTEXT: the link waits its
    grace for a text, then fails with the result alone."""
    ap = MockAutopilot.of(L.Autopilot.PX4, gps_outages=[(0.0, 100.0)])
    pair = Pair(ap)
    pair.run(1.0)
    pair.link.send_command(L.arm_command(True), pair.now_s)
    pair.run(1.0)
    [failed] = pair.of_type(L.CommandFailed)
    assert failed.reason == "arm: TEMPORARILY_REJECTED"
    assert not pair.of_type(L.StatusText)


def test_refusal_without_statustext_reports_result() -> None:
    """Copter refuses NAV_TAKEOFF outside GUIDED (FAILED); the link loses its STATUSTEXT."""
    ap = MockAutopilot.of(L.Autopilot.ARDUPILOT)
    ap.lose_to_companion = lose_all("STATUSTEXT")
    pair = Pair(ap)
    pair.run(1.0)
    pair.link.send_command(L.takeoff_command(10.0), pair.now_s)
    pair.run(1.0)
    [failed] = pair.of_type(L.CommandFailed)
    assert failed.reason == "takeoff to 10 m: FAILED"


def test_commands_go_one_at_a_time_in_order() -> None:
    ap = MockAutopilot.of(L.Autopilot.PX4)
    pair = Pair(ap)
    pair.run(1.0)
    t1 = pair.link.send_command(L.message_interval_command(32, 10.0), pair.now_s)
    t2 = pair.link.send_command(L.message_interval_command(245, 2.0), pair.now_s)
    pair.run(1.0)
    assert [e.token for e in pair.of_type(L.CommandAcked)] == [t1, t2]
    p1, p2 = (m for m in ap.commands(L.MAV_CMD_SET_MESSAGE_INTERVAL))
    assert (p1.param1, p1.param2) == (32, 100_000)
    assert (p2.param1, p2.param2) == (245, 500_000)


def test_link_lost_after_3_s_without_any_frame_and_restored() -> None:
    ap = MockAutopilot.of(L.Autopilot.PX4)
    pair = Pair(ap)
    pair.run(2.0)
    last = pair.link.vehicle.last_frame_s
    assert last is not None
    ap.lose_to_companion = lambda _msg: True  # the vehicle falls silent
    pair.run(5.0)
    [lost] = pair.of_type(L.LinkLost)
    assert lost.time_s == pytest.approx(last + 3.0, abs=0.06)
    assert not pair.link.vehicle.link_up
    ap.lose_to_companion = None
    pair.run(1.5)
    [restored] = pair.of_type(L.LinkRestored)
    assert restored.down_s > 4.0
    assert pair.link.vehicle.link_up


def test_liveness_counts_every_frame_not_only_heartbeats() -> None:
    """Heartbeats lost (1 Hz: three in a row go missing on a lossy link) while the position
    stream arrives: the link stays up; a heartbeat alone still decides mode and arming."""
    ap = MockAutopilot.of(L.Autopilot.PX4)
    pair = Pair(ap)
    pair.run(2.0)
    mode = pair.link.vehicle.mode
    ap.lose_to_companion = lambda msg: msg.get_type() == "HEARTBEAT"
    ap.set_mode(L.px4_custom_mode(L.PX4_MAIN_POSCTL))
    pair.run(8.0)
    assert not pair.of_type(L.LinkLost)
    assert pair.link.vehicle.link_up
    assert pair.link.vehicle.mode == mode  # no heartbeat: the mode change is not seen yet
    ap.lose_to_companion = lambda msg: msg.get_type() != "HEARTBEAT"  # heartbeats alone
    pair.run(2.0)
    assert not pair.of_type(L.LinkLost)
    assert pair.link.vehicle.mode is not None
    assert pair.link.vehicle.mode.name == "POSCTL"


def test_frames_from_another_system_do_not_keep_the_link_up() -> None:
    ap = MockAutopilot.of(L.Autopilot.PX4)
    pair = Pair(ap)
    pair.run(2.0)
    ap.lose_to_companion = lambda _msg: True
    other = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    beat = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)

    def inject(p: Pair) -> None:
        for msg in p.codec.feed(beat.pack(other)):
            p.link.receive(msg, p.now_s)

    pair.on_step.append(inject)
    pair.run(4.0)
    assert pair.of_type(L.LinkLost)
    assert pair.link.stats.ignored_other_system > 0


def stream_setpoints(pair: Pair) -> None:
    """Setpoints at the start point each step, as the companion streams them."""
    pair.on_step.append(lambda p: p.send(p.link.setpoint(p.now_s, 0.0, 0.0, 0.0)))


def test_mode_change_away_from_offboard_detected() -> None:
    ap = MockAutopilot.of(L.Autopilot.PX4)
    pair = Pair(ap)
    stream_setpoints(pair)  # armed or not, OFFBOARD can run only with a recent setpoint
    pair.run(1.5)
    pair.link.send_command(L.external_control_mode_command(L.Autopilot.PX4), pair.now_s)
    pair.run(1.5)
    assert pair.link.vehicle.mode is not None
    assert pair.link.vehicle.mode.is_external_control
    assert ap.vehicle.mode == Px4Mode.OFFBOARD
    ap.set_mode(Px4Mode.POSCTL)  # a pilot takes over
    pair.run(1.2)
    change = pair.of_type(L.ModeChanged)[-1]
    assert change.previous is not None
    assert change.previous.name == "OFFBOARD"
    assert change.mode.name == "POSCTL"
    assert not change.mode.is_external_control


def test_mode_change_away_from_guided_detected() -> None:
    ap = MockAutopilot.of(L.Autopilot.ARDUPILOT)
    pair = Pair(ap)
    pair.run(1.0)
    pair.link.send_command(L.external_control_mode_command(L.Autopilot.ARDUPILOT), pair.now_s)
    pair.run(1.5)
    [cmd] = ap.commands(L.MAV_CMD_DO_SET_MODE)
    assert (cmd.param1, cmd.param2) == (1, L.COPTER_GUIDED)
    assert ap.vehicle.mode == CopterMode.GUIDED
    ap.set_mode(CopterMode.LOITER)
    pair.run(1.2)
    assert pair.of_type(L.ModeChanged)[-1].mode.name == "LOITER"


def test_other_system_ids_are_ignored() -> None:
    pair = Pair(MockAutopilot.of(L.Autopilot.PX4))
    pair.run(1.0)
    intruder = Codec(7, 1)
    frames = intruder.encode(dialect.MAVLink_heartbeat_message(2, 3, 1, 9, 4, 3))
    frames += intruder.encode(dialect.MAVLink_statustext_message(2, b"not yours"))
    frames += intruder.encode(dialect.MAVLink_command_ack_message(400, 0, 0, 0, 1, 191))
    for msg in pair.codec.feed(frames):
        pair.link.receive(msg, pair.now_s)
    assert pair.link.stats.ignored_other_system == 3
    assert not [e for e in pair.link.events() if not isinstance(e, L.Heartbeat)]
    assert pair.link.vehicle.autopilot is L.Autopilot.PX4
    assert pair.link.vehicle.mode is not None
    assert pair.link.vehicle.mode.name == "AUTO.LOITER"


def test_locks_onto_first_autopilot_when_system_id_not_given() -> None:
    config = L.LinkConfig(own_system_id=1, vehicle_system_id=None)
    pair = Pair(MockAutopilot.of(L.Autopilot.ARDUPILOT, system_id=4), config=config)
    gcs = Codec(255, 190)
    for msg in pair.codec.feed(gcs.encode(dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))):
        pair.link.receive(msg, 0.0)
    assert not pair.link.vehicle.detected  # a ground station is not a vehicle
    pair.run(1.0)
    assert pair.link.vehicle.system_id == 4
    assert pair.link.vehicle.autopilot is L.Autopilot.ARDUPILOT


def test_statustext_and_origin_and_landed_state() -> None:
    """A pilot arms and takes off (Copter, GUIDED, 3 m); the link reports the vehicle's
    STATUSTEXT, its landed states and its GPS_GLOBAL_ORIGIN."""
    ap = MockAutopilot.of(L.Autopilot.ARDUPILOT, origin=GeoPoint(38.5, -121.0, 150.0))
    pair = Pair(ap)
    pair.link.send_command(L.message_interval_command(245, 10.0), pair.now_s)
    pair.link.send_command(L.request_message_command(242), pair.now_s)
    pair.run(0.5)
    assert ap.vehicle.set_mode(CopterMode.GUIDED, pair.now_s).result == 0
    assert ap.vehicle.arm(pair.now_s).result == 0
    assert ap.vehicle.takeoff(3.0, pair.now_s).result == 0
    pair.link.send_command(L.request_message_command(49), pair.now_s)
    pair.run(8.0)
    assert [e.text for e in pair.of_type(L.StatusText)] == ["Arming motors"]
    states = [e.landed_state for e in pair.of_type(L.LandedStateChanged)]
    assert states == [L.LandedState.ON_GROUND, L.LandedState.TAKEOFF, L.LandedState.IN_AIR]
    # HOME_POSITION (asked for first) stands in until GPS_GLOBAL_ORIGIN comes, once.
    [origin] = [e for e in pair.of_type(L.OriginReceived)
                if e.origin.source == "GPS_GLOBAL_ORIGIN"]
    assert origin.origin == L.GlobalOrigin(38.5, -121.0, 150.0, "GPS_GLOBAL_ORIGIN")
    assert pair.link.vehicle.local_origin == origin.origin


def test_signed_pair_works_and_unsigned_vehicle_is_rejected() -> None:
    key = bytes(range(32))
    sig = SigningConfig(key, initial_timestamp_10us=1)
    good = Pair(MockAutopilot.of(L.Autopilot.PX4, signing=sig), signing=sig)
    good.run(1.0)
    assert good.link.vehicle.detected
    unsigned = Pair(MockAutopilot.of(L.Autopilot.PX4), signing=sig)
    unsigned.run(2.0)
    assert not unsigned.link.vehicle.detected
    assert unsigned.codec.stats.unsigned_rejected > 0
    assert unsigned.codec.stats.frames_ok == 0


@pytest.mark.parametrize(("yaw", "mask"), [(None, 3576), (0.5, 2552)])
def test_setpoint_message(yaw: float | None, mask: int) -> None:
    pair = Pair(MockAutopilot.of(L.Autopilot.PX4))
    pair.run(1.0)
    msg = pair.link.setpoint(pair.now_s, 10.0, -5.0, -20.0, yaw)
    [rx] = Codec(1, 1).feed(pair.codec.encode(msg))
    assert rx.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert rx.coordinate_frame == L.MAV_FRAME_LOCAL_NED
    assert rx.type_mask == mask
    assert (rx.x, rx.y, rx.z) == (10.0, -5.0, -20.0)
    assert (rx.target_system, rx.target_component) == (1, 1)
    assert rx.time_boot_ms == 950  # the companion's own clock from its first call
    assert rx.yaw == pytest.approx(0.0 if yaw is None else yaw)


def test_next_deadline_tracks_timers() -> None:
    pair = Pair(MockAutopilot.of(L.Autopilot.PX4))
    pair.run(1.0)
    deadline = pair.link.next_deadline_s()
    assert deadline is not None
    last = pair.link.vehicle.last_frame_s
    assert last is not None
    assert deadline == pytest.approx(last + 3.0)


def test_undecoded_frames_of_the_vehicle_reach_the_link() -> None:
    """With the companion's codec (only HANDLED_MESSAGE_IDS decoded), PX4's other default
    streams still arrive at Link.receive as valid frames of the vehicle (RawFrames), counted
    as accepted: the one place where "a valid frame of the vehicle arrived" is known."""
    from companion.wire.codec import RawFrame

    pair = Pair(MockAutopilot.of(L.Autopilot.PX4))
    pair.codec = Codec(1, L.MAV_COMP_ID_ONBOARD_COMPUTER, decode_ids=L.HANDLED_MESSAGE_IDS)
    seen: list[object] = []
    receive = pair.link.receive

    def spy(msg: object, now_s: float) -> bool:
        seen.append(msg)
        return receive(msg, now_s)

    pair.link.receive = spy  # type: ignore[method-assign]
    pair.run(1.0)
    raw = [m for m in seen if isinstance(m, RawFrame)]
    assert {m.get_type() for m in raw} >= {"ATTITUDE", "SYS_STATUS"}  # PX4's defaults
    assert pair.codec.stats.frames_skipped == len(raw)
    assert pair.link.stats.messages_accepted == len(seen)
    assert pair.link.vehicle.local_position is not None  # what it reads is still decoded


def test_another_components_heartbeat_is_not_taken_for_the_vehicle() -> None:
    """A HEARTBEAT from another component of the vehicle's system that claims some other
    autopilot, before the autopilot's own (found by the fuzz): not the vehicle; the PX4 that
    follows is."""
    pair = Pair(MockAutopilot.of(L.Autopilot.PX4))
    other = Codec(1, 100)
    camera = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, 0, 3)
    for msg in other.feed(other.encode(camera)):
        pair.link.receive(msg, 0.0)
    assert not pair.of_type(L.VehicleDetected)
    assert pair.link.vehicle.system_id is None
    pair.run(1.0)
    [found] = pair.of_type(L.VehicleDetected)
    assert found.component_id == 1
    assert found.autopilot is L.Autopilot.PX4
