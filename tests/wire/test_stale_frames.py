"""Frames of the vehicle delivered again or late (a duplicating or reordering link): judged by
their MAVLink sequence number, dropped and counted, never a change of mode, arming or command
state (companion/wire/link.py, "Stale frames"); a count that restarts is taken after a
silence. The first test is the fuzz finding of tools.fuzz_companion's `stale` kind."""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.wire import link as L
from companion.wire.bringup import BringupState
from companion.wire.codec import Codec
from tests.wire.flight_sim import FlightSim
from tests.wire.test_onboard import mission
from tools.fuzz_companion import split_frames

STABILIZE, GUIDED = 0, L.COPTER_GUIDED
ARMED = L.MAV_MODE_FLAG_SAFETY_ARMED | L.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
DISARMED = L.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def test_a_stale_heartbeat_redelivered_in_the_climb_does_not_end_bringup() -> None:
    """ArduCopter climbing in GUIDED; a HEARTBEAT it sent a few seconds before, still in
    STABILIZE and disarmed, arrives again: it ended bring-up ("mode changed to STABILIZE by
    someone else", exit 3)."""
    sim = FlightSim(mission(south_m=40.0), L.Autopilot.ARDUPILOT)
    sent: list[bytes] = []
    step = sim.ap.step

    def recording(now_s: float) -> bytes:
        data = step(now_s)
        sent.extend(split_frames(data))
        return data

    sim.ap.step = recording  # type: ignore[method-assign]
    sim.run_until(lambda: sim.backend.bringup.state is BringupState.CLIMB, 60.0, "the climb")
    reader = Codec(255, 190)
    old = [f for f in sent[-120:] for m in reader.feed(f)
           if m.get_type() == "HEARTBEAT" and m.custom_mode == STABILIZE]
    assert old, "no STABILIZE heartbeat among the last frames"
    behind = (sent[-1][4] - old[-1][4]) % 256
    assert 0 < behind < 128  # the premise: a few frames behind the newest, not wrapped

    def with_the_old_heartbeat(now_s: float) -> bytes:
        sim.ap.step = recording  # type: ignore[method-assign]
        return recording(now_s) + old[-1]

    sim.ap.step = with_the_old_heartbeat  # type: ignore[method-assign]
    sim.run(0.1)
    assert sim.link.stats.ignored_stale == 1
    assert sim.link.vehicle.mode is not None
    assert sim.link.vehicle.mode.name == "GUIDED"
    assert sim.link.vehicle.armed
    b = sim.backend.bringup
    sim.run_until(lambda: b.finished, 60.0, "the end of bring-up")
    assert b.state is BringupState.DONE, b.failure_reason


class Vehicle:
    """The autopilot's side of a wire with sequence numbers set by hand."""

    def __init__(self, component: int = 1) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=component)
        self.rx = Codec(255, 190)

    def frame(self, msg: Any, seq: int) -> Any:
        self.mav.seq = seq % 256
        [decoded] = self.rx.feed(msg.pack(self.mav))
        return decoded

    def heartbeat(self, seq: int, custom_mode: int = GUIDED, base_mode: int = ARMED) -> Any:
        return self.frame(mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base_mode,
            custom_mode, mavlink.MAV_STATE_ACTIVE, 3), seq)


def _link() -> L.Link:
    return L.Link(L.LinkConfig(own_system_id=255, own_component_id=190, vehicle_system_id=1))


def _mode(link: L.Link) -> tuple[str, bool]:
    assert link.vehicle.mode is not None
    return link.vehicle.mode.name, link.vehicle.armed


def test_a_duplicate_or_a_late_heartbeat_changes_nothing_and_is_counted() -> None:
    link, v = _link(), Vehicle()
    early = v.heartbeat(9, STABILIZE, DISARMED)
    assert link.receive(early, 0.0)
    now = v.heartbeat(10)
    assert link.receive(now, 0.1)
    assert _mode(link) == ("GUIDED", True)
    link.events()
    assert not link.receive(early, 0.2)  # one behind
    assert not link.receive(v.heartbeat(10, STABILIZE, DISARMED), 0.3)  # a duplicate seq
    assert _mode(link) == ("GUIDED", True)
    assert link.stats.ignored_stale == 2
    assert link.stats.messages_accepted == 2
    # Reported once (then at most every STALE_REPORT_S), with the running total.
    [said] = [e for e in link.events() if isinstance(e, L.StaleFrame)]
    assert (said.msg_type, said.seq, said.newest_seq, said.total) == ("HEARTBEAT", 9, 10, 1)
    assert link.receive(v.heartbeat(11, STABILIZE), 0.4)  # the next one is news
    assert _mode(link) == ("STABILIZE", True)


def test_sequence_numbers_wrap_and_each_component_counts_its_own() -> None:
    link, v = _link(), Vehicle()
    assert link.receive(v.heartbeat(250), 0.0)
    assert link.receive(v.heartbeat(3, STABILIZE), 0.1)  # 9 ahead, across the wrap
    assert not link.receive(v.heartbeat(252), 0.2)  # 7 behind, across the wrap
    assert link.receive(v.heartbeat(3 + 128), 0.3)  # 128 ahead: a burst of loss, news
    camera = Vehicle(component=100)
    text = mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, b"camera up")
    assert link.receive(camera.frame(text, 5), 0.4)  # its own count, far behind ours
    assert link.stats.ignored_stale == 1


def test_a_restarted_count_is_taken_once_the_component_was_silent_for_seq_resync_s() -> None:
    """A vehicle that reboots starts again at seq 0: after a silence as long as a reboot
    takes, at once; sooner, within `seq_resync_s` of its last frame all the same."""
    link, v = _link(), Vehicle()
    assert link.receive(v.heartbeat(100), 0.0)
    assert link.receive(v.heartbeat(0, STABILIZE, DISARMED), 2.0)  # rebooted
    assert _mode(link) == ("STABILIZE", False)
    assert link.receive(v.heartbeat(100), 2.1)
    assert not link.receive(v.heartbeat(0, STABILIZE, DISARMED), 2.2)  # 100 behind: stale
    assert not link.receive(v.heartbeat(1, STABILIZE, DISARMED), 3.0)
    assert link.receive(v.heartbeat(2, STABILIZE, DISARMED), 3.1)  # 1 s after seq 100
    assert _mode(link) == ("STABILIZE", False)
    assert link.receive(v.heartbeat(3, STABILIZE, DISARMED), 3.2)


def test_a_redelivered_command_ack_does_not_answer_a_newer_command() -> None:
    """An old COMMAND_ACK of DO_SET_MODE, delivered again while the next DO_SET_MODE (on PX4
    the land command is one) waits for its answer, is not taken for that answer."""
    link, v = _link(), Vehicle()
    assert link.receive(v.heartbeat(0), 0.0)
    first = link.send_command(L.set_mode_command(L.Autopilot.ARDUPILOT, GUIDED, "GUIDED"), 0.0)
    link.poll(0.0)
    ack = v.frame(mavlink.MAVLink_command_ack_message(
        L.MAV_CMD_DO_SET_MODE, L.MAV_RESULT_ACCEPTED, 0, 0, 255, 190), 1)
    assert link.receive(ack, 0.1)
    assert [e.token for e in link.events() if isinstance(e, L.CommandAcked)] == [first]
    link.send_command(L.land_command(L.Autopilot.PX4), 0.2)
    link.poll(0.2)
    assert link.receive(v.heartbeat(2), 0.3)
    assert not link.receive(ack, 0.4)
    assert not [e for e in link.events() if isinstance(e, L.CommandAcked)]


def test_frames_the_link_does_not_act_on_count_towards_the_newest() -> None:
    """A component's sequence number runs over every frame it sends: 200 frames of types the
    link does not act on between two heartbeats put the second 200 ahead, which judged on the
    heartbeats alone reads as 56 behind (PX4's default streams before they are turned off)."""
    link, v = _link(), Vehicle()
    assert link.receive(v.heartbeat(10, STABILIZE, DISARMED), 0.0)
    text = mavlink.MAVLink_vfr_hud_message(3.0, 3.0, 90, 50, 30.0, 0.0)  # not acted on
    for k in range(1, 201):
        assert link.receive(v.frame(text, 10 + k), k * 0.002)
    assert link.receive(v.heartbeat(211), 0.5)  # 10 + 201 ahead of the first
    assert _mode(link) == ("GUIDED", True)
    assert link.stats.ignored_stale == 0
    # an unhandled frame that is behind is not dropped, nor taken for the newest
    assert link.receive(v.frame(text, 150), 0.6)
    assert not link.receive(v.heartbeat(200, STABILIZE, DISARMED), 0.7)  # 11 behind 211
    assert link.stats.ignored_stale == 1
