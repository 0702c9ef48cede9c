"""Transients ridden through and a restarted companion taking its flying vehicle back, in
sim time, on PX4 and ArduPilot (issue 12, parts 1 and 2): the companion's own core against
the real mock vehicle over an in-memory pipe that loses and delays frames."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest

from companion.flight import EXIT_ABORTED, EXIT_BRINGUP, EXIT_OK, Phase
from companion.wire import link as L
from companion.wire.bringup import BringupState
from tests.wire.flight_sim import FlightSim
from tests.wire.test_onboard import BOTH, mission

TAKEOFF = L.MAV_CMD_NAV_TAKEOFF


def lose_first_acks(count: int, command: int) -> Callable[[Any], bool]:
    left = [count]

    def lose(msg: Any) -> bool:
        if msg.get_type() == "COMMAND_ACK" and msg.command == command and left[0] > 0:
            left[0] -= 1
            return True
        return False

    return lose
ARM = L.MAV_CMD_COMPONENT_ARM_DISARM


@pytest.mark.parametrize("autopilot", BOTH)
@pytest.mark.parametrize("seed", [0, 6])
def test_30_percent_loss_and_300_ms_delay_fly_the_mission_to_the_end(
        autopilot: L.Autopilot, seed: int) -> None:
    """tools.fleet --loss 0.3 --delay-ms 300 ended a companion in the climb ("vehicle
    heartbeat lost for 3.0 s") and another's land command went unanswered (exit 1): both
    are ridden through now (seed 6 loses the land command's answers)."""
    sim = FlightSim(mission(south_m=40.0), autopilot, loss=0.3, delay_s=0.3, seed=seed)
    sim.run(300.0)
    assert sim.exit_code == EXIT_OK, sim.ends()
    assert sim.ends()[-1]["disarmed"] is True
    assert sim.flight.pilot is not None
    assert sim.flight.pilot.settled


@pytest.mark.parametrize("autopilot", BOTH)
def test_a_total_link_drop_in_the_climb_pauses_bringup_then_it_goes_on(
        autopilot: L.Autopilot) -> None:
    sim = FlightSim(mission(south_m=40.0), autopilot)
    sim.run_until(lambda: sim.backend.bringup.state is BringupState.CLIMB, 60.0, "the climb")
    sim.ap.lose_to_companion = sim.ap.lose_to_vehicle = lambda _msg: True
    sim.run(6.0)
    assert sim.exit_code is None
    assert sim.backend.bringup.link_losses == 1
    assert not sim.backend.bringup.finished
    sim.ap.lose_to_companion = sim.ap.lose_to_vehicle = None
    sim.run_until(lambda: sim.flight.phase is not Phase.BRINGUP, 60.0, "bring-up done")
    sim.run(200.0)
    assert sim.exit_code == EXIT_OK, sim.ends()


def test_a_link_drop_in_the_climb_longer_than_abort_after_s_fails_bringup() -> None:
    sim = FlightSim(mission(south_m=40.0, extra="abort_after_s = 8.0"), L.Autopilot.PX4)
    sim.run_until(lambda: sim.backend.bringup.state is BringupState.CLIMB, 60.0, "the climb")
    sim.ap.lose_to_companion = lambda _msg: True
    sim.run(10.0)
    assert sim.exit_code is None  # 3 s to the loss, then 8 s
    sim.run(2.0)
    assert sim.flight.phase in (Phase.END_HOLD, Phase.ENDING)  # failed: land, not left armed
    sim.run(60.0)
    assert sim.exit_code == EXIT_BRINGUP
    reason = sim.ends()[-1]["reason"]
    assert "vehicle link lost for 11" in reason
    assert "abort_after_s 8 s" in reason
    # Only the vehicle's side was silent: it heard the land command and is landing.
    v = sim.ap.vehicle
    assert v.rules.mode_name(v.mode) == "AUTO_LAND"


@pytest.mark.parametrize(("autopilot", "where"), [
    (L.Autopilot.PX4, "flight"), (L.Autopilot.ARDUPILOT, "climb")])
def test_an_abort_with_the_link_fully_down_ends_at_abort_after_s(
        autopilot: L.Autopilot, where: str) -> None:
    """Both directions dead for good: the abort comes `abort_after_s` after the loss (3 s of
    silence), then the end hold and one unanswered end command, and the companion exits. The
    end command was asked again for another `abort_after_s` (an exit at about 2x)."""
    abort_s = 8.0
    sim = FlightSim(mission(south_m=40.0, extra=f"abort_after_s = {abort_s}"), autopilot)
    if where == "flight":
        sim.run_until(lambda: len(sim.decisions) >= 2, 60.0, "two decisions")
    else:
        sim.run_until(lambda: sim.backend.bringup.state is BringupState.CLIMB, 60.0, "climb")
    sim.ap.lose_to_companion = sim.ap.lose_to_vehicle = lambda _msg: True
    lost_s = sim.now_s + sim.mission.companion.link_timeout_s
    sim.run(60.0)
    assert sim.exit_code == (EXIT_ABORTED if where == "flight" else EXIT_BRINGUP)
    end = sim.records[-1]
    assert end.kind == "end"
    assert "no COMMAND_ACK" in end.fields["error"]  # the end command went out, unanswered
    link = sim.link.config
    one_command_s = link.command_timeout_s * link.command_attempts
    assert end.time_s <= lost_s + abort_s + sim.flight.config.hold_before_end_s + (
        one_command_s) + 0.1


def test_lost_takeoff_acks_do_not_end_bringup() -> None:
    """Every answer to the first NAV_TAKEOFF lost (its three transmissions): bring-up sends
    it again, or, with the copter already lifting, just watches the climb."""
    sim = FlightSim(mission(south_m=40.0), L.Autopilot.ARDUPILOT)
    sim.ap.lose_to_companion = lose_first_acks(3, TAKEOFF)
    sim.run_until(lambda: sim.flight.phase is not Phase.BRINGUP, 60.0, "bring-up done")
    assert any("takeoff to 4 m: no COMMAND_ACK" in w for w in sim.backend.bringup.warnings)
    sim.run(200.0)
    assert sim.exit_code == EXIT_OK


@pytest.mark.parametrize("autopilot", BOTH)
def test_heartbeats_lost_mid_flight_with_positions_arriving_is_no_link_loss(
        autopilot: L.Autopilot) -> None:
    sim = FlightSim(mission(south_m=40.0), autopilot)
    sim.run_until(lambda: len(sim.decisions) >= 2, 60.0, "two decisions")
    sim.ap.lose_to_companion = lambda msg: msg.get_type() == "HEARTBEAT"
    sim.run(8.0)
    assert not sim.events("link_lost")
    assert sim.flight.phase in (Phase.FLYING, Phase.MONITORING)


# --------------------------------------------------------------------------- restarts
PX4_POSCTL = L.px4_custom_mode(L.PX4_MAIN_POSCTL)
PX4_RTL = L.px4_custom_mode(L.PX4_MAIN_AUTO, L.PX4_SUB_AUTO_RTL)
PX4_LOITER = L.px4_custom_mode(L.PX4_MAIN_AUTO, L.PX4_SUB_AUTO_LOITER)


@pytest.mark.parametrize(("autopilot", "gap_s", "params", "mode_at_restart"), [
    (L.Autopilot.PX4, 0.5, {}, "OFFBOARD"),  # before COM_OF_LOSS_T (1 s)
    (L.Autopilot.PX4, 6.0, {}, "POSCTL"),  # COM_OBL_RC_ACT 0: Position, sinking without RC
    (L.Autopilot.PX4, 6.0, {"COM_OBL_RC_ACT": 5.0}, "AUTO.LOITER"),  # Hold
    (L.Autopilot.PX4, 4.0, {"COM_OBL_RC_ACT": 3.0}, "AUTO.RTL"),  # Return
    (L.Autopilot.ARDUPILOT, 0.5, {}, "GUIDED"),
    (L.Autopilot.ARDUPILOT, 20.0, {}, "GUIDED"),  # position targets persist: no failsafe
], ids=["px4-before-failsafe", "px4-position", "px4-hold", "px4-return", "ardupilot-soon",
        "ardupilot-late"])
def test_a_companion_killed_mid_flight_and_restarted_takes_the_vehicle_back(
        autopilot: L.Autopilot, gap_s: float, params: dict[str, float],
        mode_at_restart: str) -> None:
    sim = FlightSim(mission(south_m=40.0), autopilot, params=params)
    sim.run_until(lambda: len(sim.decisions) >= 3, 60.0, "three decisions")
    sim.kill()
    sim.run(gap_s)
    v = sim.ap.vehicle
    assert v.armed
    assert v.rules.mode_name(v.mode).replace("_", ".") == mode_at_restart
    heard = len(sim.ap.received)
    sim.restart()
    sim.run_until(lambda: sim.flight.phase is not Phase.BRINGUP, 60.0, "the takeover")
    taken_at = (v.state.north_m, v.state.east_m)
    sim.run(300.0)
    assert sim.exit_code == EXIT_OK, sim.ends()
    first, second = sim.run_records()
    assert [r.fields.get("resumed") for r in first if r.kind == "start"] == [None]
    [start] = [r for r in second if r.kind == "start"]
    assert start.fields["resumed"] is True
    # A fresh planner at the cell under the vehicle when it was taken back.
    n, e = start.fields["initial_position"].tolist()
    assert abs(n - taken_at[0]) < 3.0
    assert abs(e - taken_at[1]) < 3.0
    again = [m for m in sim.ap.received[heard:] if m.get_type() == "COMMAND_LONG"
             and (m.command == TAKEOFF or (m.command == ARM and m.param1 == 1.0))]
    assert again == []  # neither armed nor taken off again
    assert [name for _, name in v.events].count("takeoff") <= 1
    assert sim.ends()[-1]["disarmed"] is True


def test_a_restarted_companion_with_the_vehicle_on_the_ground_brings_it_up_as_usual() -> None:
    sim = FlightSim(mission(south_m=40.0), L.Autopilot.ARDUPILOT)
    sim.run_until(lambda: sim.backend.bringup.state is BringupState.TAKEOFF, 60.0, "armed")
    sim.kill()
    sim.run(0.2)
    sim.restart()
    sim.run(300.0)
    assert sim.exit_code == EXIT_OK, sim.ends()
    assert sim.backend.bringup.resumed is False


@pytest.mark.parametrize("autopilot", BOTH)
def test_a_3_s_total_link_drop_mid_flight_is_ridden_through(autopilot: L.Autopilot) -> None:
    """Both directions dead for 3 s: on PX4 the offboard-loss failsafe fires (COM_OF_LOSS_T
    1 s; Position mode, CRITICAL): that mode is the autopilot's, not a pilot's, and is taken
    back when the link returns; ArduPilot holds its position target in GUIDED."""
    sim = FlightSim(mission(south_m=40.0), autopilot)
    sim.run_until(lambda: len(sim.decisions) >= 2, 60.0, "two decisions")
    sim.ap.lose_to_companion = sim.ap.lose_to_vehicle = lambda _msg: True
    sim.run(3.0)
    sim.ap.lose_to_companion = sim.ap.lose_to_vehicle = None
    sim.run(300.0)
    assert sim.exit_code == EXIT_OK, sim.ends()
    assert not sim.events("released")
    if autopilot is L.Autopilot.PX4:
        assert [e["why"] for e in sim.events("retake")] == [
            "mode changed to POSCTL (the autopilot's failsafe)"]


def test_a_pilots_mode_change_is_still_a_release() -> None:
    """No failsafe (HEARTBEAT ACTIVE): a pilot took over, and is left to fly."""
    sim = FlightSim(mission(south_m=40.0), L.Autopilot.PX4)
    sim.run_until(lambda: len(sim.decisions) >= 2, 60.0, "two decisions")
    sim.ap.set_mode(PX4_LOITER)
    sim.run(2.0)
    assert sim.flight.phase is Phase.RELEASED
    assert not sim.events("retake")
