"""Whole flights of the companion's own core against the real mock vehicle, in sim time:
bring-up, decisions, holds, releases, signals and the end, on PX4 and ArduPilot."""

from __future__ import annotations

import pytest

from companion.flight import EXIT_OK, EXIT_RELEASED, EXIT_SIGNAL, Phase
from companion.mission import Mission, loads
from companion.wire import link as L
from tests.scenes import flight_toml
from tests.wire.flight_sim import FlightSim

BOTH = [L.Autopilot.PX4, L.Autopilot.ARDUPILOT]
PX4_POSCTL = L.px4_custom_mode(L.PX4_MAIN_POSCTL)
PX4_LOITER = L.px4_custom_mode(L.PX4_MAIN_AUTO, 3)
COPTER_LOITER = 5



def mission(*, south_m: float = 10.0, altitude_m: float = 4.0, extra: str = "") -> Mission:
    return loads(flight_toml(seed=3, south_m=south_m, altitude_m=altitude_m, extra=extra))


def pilot_mode(autopilot: L.Autopilot) -> int:
    return PX4_LOITER if autopilot is L.Autopilot.PX4 else COPTER_LOITER


@pytest.mark.parametrize("autopilot", BOTH)
def test_a_mission_from_the_ground_to_the_zone_and_back_down(autopilot: L.Autopilot) -> None:
    sim = FlightSim(mission(), autopilot)
    sim.run_until(lambda: sim.exit_code is not None, 180.0, "the end of the mission")
    assert sim.exit_code == EXIT_OK
    kinds = [r.kind for r in sim.records]
    assert kinds[0] == "start"
    assert "settled" in kinds
    assert sim.ends()[-1] == {"reason": "mission done", "action": "land", "disarmed": True}
    assert [d.index for d in sim.decisions] == list(range(len(sim.decisions)))
    assert sim.decisions[-1].target[0] >= 10.0 - 3.0  # in the zone (R_s = 3 m)
    assert not sim.ap.armed
    assert sim.ap.down_m > -0.1  # on the ground
    assert sim.top_altitude_m == pytest.approx(4.0, abs=0.6)


@pytest.mark.parametrize("autopilot", BOTH)
def test_a_signal_mid_climb_lands_from_the_climb(autopilot: L.Autopilot) -> None:
    sim = FlightSim(mission(altitude_m=40.0), autopilot)
    sim.run_until(lambda: -sim.ap.down_m > 3.0, 60.0, "the climb")
    assert sim.flight.phase is Phase.BRINGUP
    sim.signal()
    sim.run_until(lambda: sim.exit_code is not None, 120.0, "the landing")
    assert sim.exit_code == EXIT_SIGNAL
    assert not sim.ap.armed
    assert sim.top_altitude_m < 30.0  # never went on to 40 m
    assert sim.ends()[-1]["action"] == "land"
    assert sim.ends()[-1]["disarmed"] is True


@pytest.mark.parametrize("autopilot", BOTH)
def test_a_signal_in_flight_holds_then_lands(autopilot: L.Autopilot) -> None:
    sim = FlightSim(mission(south_m=40.0), autopilot)
    sim.run_until(lambda: len(sim.decisions) >= 3, 60.0, "three decisions")
    made = len(sim.decisions)
    sim.signal()
    sim.run_until(lambda: sim.exit_code is not None, 120.0, "the landing")
    assert len(sim.decisions) == made
    assert sim.exit_code == EXIT_SIGNAL
    assert sim.ends()[-1] == {"reason": "signal SIGTERM", "action": "land", "disarmed": True}


@pytest.mark.parametrize("autopilot", BOTH)
def test_a_pilots_mode_change_lets_go_at_once(autopilot: L.Autopilot) -> None:
    sim = FlightSim(mission(south_m=40.0), autopilot)
    sim.run_until(lambda: len(sim.decisions) >= 2, 60.0, "two decisions")
    sim.ap.set_mode(pilot_mode(autopilot))
    sim.run_until(lambda: sim.flight.phase is Phase.RELEASED, 3.0, "the release")
    sent = len(sim.setpoints)
    commands = len(sim.ap.commands())
    sim.run(3.0)
    assert len(sim.setpoints) == sent  # nothing streamed after the release
    assert len(sim.ap.commands()) == commands  # and no command
    assert sim.ap.armed  # left to the pilot
    assert sim.events("released")[0]["why"].startswith("mode changed to")
    sim.signal()
    assert sim.exit_code == EXIT_SIGNAL
    assert sim.ends()[-1]["action"] == "none (released)"


def test_released_then_landed_by_the_pilot_exits_4() -> None:
    sim = FlightSim(mission(south_m=40.0), L.Autopilot.PX4)
    sim.run_until(lambda: len(sim.decisions) >= 2, 60.0, "two decisions")
    sim.ap.set_mode(PX4_POSCTL)
    sim.run_until(lambda: sim.flight.phase is Phase.RELEASED, 3.0, "the release")
    sim.ap.vehicle.land(sim.now_s)  # the pilot lands it
    sim.run_until(lambda: sim.exit_code is not None, 120.0, "the disarm")
    assert sim.exit_code == EXIT_RELEASED


@pytest.mark.parametrize("autopilot", BOTH)
def test_retake_control_takes_the_vehicle_back_and_finishes(autopilot: L.Autopilot) -> None:
    sim = FlightSim(mission(extra="retake_control = true"), autopilot)
    sim.run_until(lambda: len(sim.decisions) >= 2, 60.0, "two decisions")
    sim.ap.set_mode(pilot_mode(autopilot))
    sim.run_until(lambda: sim.events("retake"), 3.0, "the retake")
    sim.run_until(lambda: sim.exit_code is not None, 180.0, "the end of the mission")
    assert sim.exit_code == EXIT_OK
    assert sim.ends()[-1]["disarmed"] is True


@pytest.mark.parametrize("autopilot", BOTH)
def test_end_action_return_flies_home_and_disarms(autopilot: L.Autopilot) -> None:
    sim = FlightSim(mission(extra='end_action = "return"'), autopilot)
    sim.run_until(lambda: sim.exit_code is not None, 240.0, "the return")
    assert sim.exit_code == EXIT_OK
    assert sim.ends()[-1]["action"] == "return"
    n, e = sim.ap.vehicle.state.north_m, sim.ap.vehicle.state.east_m
    assert abs(n) < 1.0
    assert abs(e) < 1.0  # back over home
    assert not sim.ap.armed


@pytest.mark.parametrize("autopilot", BOTH)
def test_stale_perception_holds_and_resumes(autopilot: L.Autopilot) -> None:
    sim = FlightSim(mission(south_m=40.0), autopilot)
    sim.run_until(lambda: len(sim.decisions) >= 2, 60.0, "two decisions")
    sim.perceive = False
    sim.run_until(lambda: sim.flight.phase is Phase.HOLDING, 1.0, "the hold")
    held = len(sim.decisions)
    sim.run(2.0)
    assert len(sim.decisions) == held
    sp = sim.setpoints[-1][1]
    assert abs(sp.north_m - sim.ap.vehicle.state.north_m) < 1.0  # holding where it is
    sim.perceive = True
    sim.run_until(lambda: len(sim.decisions) > held, 3.0, "the resume")
    assert [e["detail"] for e in sim.events("hold")] == ["stale"]


@pytest.mark.parametrize("autopilot", BOTH)
def test_a_three_second_link_drop_holds_then_resumes(autopilot: L.Autopilot) -> None:
    sim = FlightSim(mission(south_m=40.0), autopilot)
    sim.run_until(lambda: len(sim.decisions) >= 2, 60.0, "two decisions")
    sim.ap.lose_to_companion = lambda _msg: True
    sim.run_until(lambda: sim.events("link_lost"), 3.0, "the link loss")
    held = len(sim.decisions)
    sim.run(3.0)
    assert len(sim.decisions) == held  # no decision while the vehicle is silent
    assert "link" in sim.flight.pilot.hold_reasons  # type: ignore[union-attr]
    assert sim.flight.pilot.counters.holds_link == 1  # type: ignore[union-attr]
    sim.ap.lose_to_companion = None
    sim.run_until(lambda: len(sim.decisions) > held, 5.0, "the resume")
    assert sim.events("link_restored")
    assert sim.flight.phase is Phase.FLYING


def test_our_heartbeat_stops_when_the_flight_logic_stops_reporting() -> None:
    """The pump no longer reports the planner alive: within planner_timeout_s the vehicle
    hears no HEARTBEAT from the companion, whatever else still flows."""
    sim = FlightSim(mission(south_m=40.0), L.Autopilot.PX4)
    sim.run_until(lambda: len(sim.decisions) >= 2, 60.0, "two decisions")

    def ours() -> list[float]:
        return [sim.now_s for m in sim.ap.received[len_before:] if m.get_type() == "HEARTBEAT"]

    len_before = len(sim.ap.received)
    sim.run(2.5)
    assert len(ours()) >= 2  # about 1 Hz while healthy
    sim.link.planner_alive = lambda _now_s: None  # type: ignore[method-assign]
    len_before = len(sim.ap.received)
    sim.run(sim.link.config.planner_timeout_s)
    grace = len(ours())
    assert grace <= 2  # the last beats within planner_timeout_s
    len_before = len(sim.ap.received)
    sim.run(3.0)
    assert ours() == []


@pytest.mark.parametrize("autopilot", BOTH)
def test_an_invalid_datagram_holds_until_the_next_valid_one(autopilot: L.Autopilot) -> None:
    sim = FlightSim(mission(south_m=40.0), autopilot)
    sim.run_until(lambda: len(sim.decisions) >= 2, 60.0, "two decisions")
    sim.perceive = False
    sim.flight.on_datagram(b'{"schema": 1, "drone_id": "uav1", "seq": 99999}', sim.now_s)
    sim.step()
    assert "invalid" in sim.flight.pilot.hold_reasons  # type: ignore[union-attr]
    assert sim.flight.feed.rejected
    held = len(sim.decisions)
    sim.perceive = True
    sim.run_until(lambda: len(sim.decisions) > held, 3.0, "the resume")


def test_retake_after_the_link_comes_back_in_another_mode_flies_on() -> None:
    sim = FlightSim(mission(extra="retake_control = true"), L.Autopilot.PX4)
    sim.run_until(lambda: len(sim.decisions) >= 2, 60.0, "two decisions")
    sim.ap.lose_to_companion = lambda _msg: True
    sim.run_until(lambda: sim.events("link_lost"), 3.0, "the link loss")
    sim.ap.set_mode(PX4_LOITER)  # someone else's mode while we hear nothing
    sim.ap.lose_to_companion = None
    sim.run_until(lambda: sim.events("retake"), 3.0, "the retake")
    assert len(sim.events("retake")) == 1  # one request, though two signs of the departure
    sim.run_until(lambda: sim.exit_code is not None, 180.0, "the end of the mission")
    assert sim.exit_code == EXIT_OK
