"""Whole flights of the companion's own core against the real mock vehicle, in sim time:
bring-up, decisions, holds, releases, signals and the end, on PX4 and ArduPilot."""

from __future__ import annotations

from typing import Any

import numpy as np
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


def _walker_mission(variant: str, horizon_s: float | None = None) -> Mission:
    """The flight scene, flown by `variant`, watching for 30 s once settled, with obstacles
    that walk at up to 1 m/s (the bound the safe variant's tracks are grown by)."""
    safe = "" if horizon_s is None else f"\n[safe]\nhorizon_s = {horizon_s}\n"
    text = flight_toml(seed=3, south_m=10.0, altitude_m=4.0, monitor_s=30.0,
                       extra=f'\n[planner]\nvariant = "{variant}"\n{safe}')
    return loads(text.replace("[obstacles]\n", "[obstacles]\nmobile = true\nmax_speed_m_s = 1.0\n"))


def walk_onto_the_settled_drone(mission: Mission) -> tuple[FlightSim, float, int]:
    """Settle, then walk an obstacle at 1 m/s from 6 m east of where the drone watches
    straight across that spot. Returns the sim, the smallest horizontal distance of the
    vehicle to the walker while it walks, and the decisions made before it started."""
    box: dict[str, Any] = {}

    def obstacles_at(now_s: float) -> np.ndarray:
        start = box.get("start")
        if start is None:
            return np.array([[4.3, 5.1]])  # the scene's obstacle, out of the way
        t0, north_m, east_m = start
        return np.array([[north_m, east_m + 6.0 - 1.0 * (now_s - t0)]])

    sim = FlightSim(mission, L.Autopilot.PX4, obstacles_at=obstacles_at)
    sim.run_until(lambda: sim.flight.phase is Phase.MONITORING, 120.0, "settling")
    made = len(sim.decisions)
    cell = sim.flight.pilot.cell
    box["start"] = (sim.now_s, float(cell[0]), float(cell[1]))
    nearest = np.inf
    end = sim.now_s + 12.0  # 12 m of walk: from 6 m east to 6 m west of the spot
    while sim.now_s < end and sim.exit_code is None:
        sim.step()
        walker = obstacles_at(sim.now_s)[0]
        nearest = min(nearest, float(np.hypot(sim.ap.north_m - walker[0],
                                              sim.ap.east_m - walker[1])))
    assert sim.flight.phase is Phase.MONITORING  # still watching: 30 s not over
    return sim, nearest, made


def test_the_safe_variant_still_keeps_a_settled_drone_clear_of_what_walks_onto_it() -> None:
    # Horizon: a decision waits up to one perception interval (0.1 s) after its period
    # (0.4 s) for a datagram, and the vehicle takes time to turn: 0.6 s covers both here.
    sim, nearest, made = walk_onto_the_settled_drone(_walker_mission("safe", horizon_s=0.6))
    after = sim.decisions[made:]
    assert after, "no decision while monitoring"
    assert any(d.action != 0 for d in after)  # it moved out of the way
    assert all("lag_m" in d.safe for d in after if d.action != 0)  # it flew from its lag
    assert nearest >= 1.0  # the collision radius


def test_a_horizon_of_one_period_is_too_short_onboard() -> None:
    # The engine's ideal moves take one period; onboard the next decision comes later, and
    # the walker gets nearer than the collision radius before the drone turns away.
    _sim, nearest, _made = walk_onto_the_settled_drone(_walker_mission("safe"))
    assert nearest < 1.0


def test_the_papers_settled_drone_hovers_and_is_walked_into() -> None:
    # What the safe variant's guard is for: the paper's planner has stopped deciding.
    sim, nearest, made = walk_onto_the_settled_drone(_walker_mission("paper"))
    assert len(sim.decisions) == made
    assert nearest < 0.1


@pytest.mark.parametrize("autopilot", BOTH)
def test_a_vehicle_disarmed_by_its_autopilot_in_flight_ends_the_flight(
        autopilot: L.Autopilot) -> None:
    """Found by tools.faults (PX4, 10 s GPS outage): the autopilot's failsafe landed the
    vehicle and disarmed it, and the companion went on deciding beside it for 12 minutes. A
    disarmed vehicle is not ours to arm again: released, done, exit 4, nothing more sent."""
    sim = FlightSim(mission(south_m=40.0), autopilot)
    sim.run_until(lambda: len(sim.decisions) >= 2, 60.0, "two decisions")
    sim.ap.vehicle.disarm_now(sim.now_s, "by the failsafe")
    sim.run_until(lambda: sim.exit_code is not None, 5.0, "the end")
    assert sim.exit_code == EXIT_RELEASED
    assert sim.flight.phase is Phase.DONE
    sent = len(sim.setpoints)
    sim.run(2.0)
    assert len(sim.setpoints) == sent
