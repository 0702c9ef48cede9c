"""The safe variant's take-off rule (`companion.pilot.launch_blocker`, asked by bring-up
before arming): the autopilot's climb is straight up and the planner decides nothing until
it is over, so a drone does not take off beside what it perceives. Found by the fault matrix:
on ArduPilot (whose estimator takes about 40 s to a position) a walker of the default mission
had wandered to 0.9 m of uav1's launch point, and the climb flew into it."""

from __future__ import annotations

import numpy as np
import pytest

from companion.flight import EXIT_OK
from companion.mission import Mission, loads
from companion.onboard import StatusTexts
from companion.perception import Percept
from companion.pilot import launch_blocker
from companion.wire import link as L
from companion.wire.codec import Codec
from tests.scenes import flight_toml
from tests.wire.flight_sim import FlightSim
from tests.wire.test_onboard import BOTH

CLEAR_AT_S = 12.0  # the walker leaves the launch point then


def _mission(variant: str, extra: str = "") -> Mission:
    text = flight_toml(seed=3, south_m=10.0, altitude_m=4.0,
                       extra=f'\n[planner]\nvariant = "{variant}"\n{extra}')
    return loads(text.replace("[obstacles]\n", "[obstacles]\nmobile = true\nmax_speed_m_s = 1.0\n"))


def _percept(obstacles: list[list[float]], sigma_m: float | None = None) -> Percept:
    return Percept("uav1", 1, 0.0, 0.0, np.asarray(obstacles, dtype=np.float64).reshape(-1, 2),
                   np.zeros((0, 2)), (), np.zeros((0, 2, 2)), sigma_m=sigma_m)


def test_the_rule_keeps_the_safe_layers_clearance_plus_the_walkers_reach_over_the_climb() -> None:
    m = _mission("safe")
    # Collision radius 1 m, no noise, 1 m/s walkers over a 4 m climb at 2 m/s: 3 m clear.
    assert launch_blocker(m, _percept([[2.9, 0.0]]), 0.0, 0.0) is not None
    assert launch_blocker(m, _percept([[3.1, 0.0]]), 0.0, 0.0) is None
    # The datagram's sigma_m sizes the margin (k = 3): 0.5 m of sigma wants 1.5 m more.
    assert launch_blocker(m, _percept([[4.4, 0.0]], sigma_m=0.5), 0.0, 0.0) is not None
    assert launch_blocker(m, _percept([[4.6, 0.0]], sigma_m=0.5), 0.0, 0.0) is None
    assert launch_blocker(m, None, 0.0, 0.0) is None  # nothing perceived yet
    assert launch_blocker(m, _percept([]), 0.0, 0.0) is None
    assert launch_blocker(_mission("paper"), _percept([[0.5, 0.0]]), 0.0, 0.0) is None


def _walker_at_launch(now_s: float) -> np.ndarray:
    if now_s < CLEAR_AT_S:
        return np.array([[1.0, 0.5]])  # 1.1 m from the launch point
    return np.array([[4.3, 5.1]])  # the scene's obstacle, 6.7 m away


def _armed_at(sim: FlightSim, limit_s: float) -> float | None:
    while sim.now_s < limit_s and sim.exit_code is None:
        sim.step()
        if sim.ap.armed:
            return sim.now_s
    return None


@pytest.mark.parametrize("autopilot", BOTH)
def test_a_safe_drone_waits_disarmed_on_the_ground_until_its_launch_point_is_clear(
        autopilot: L.Autopilot) -> None:
    sim = FlightSim(_mission("safe"), autopilot, obstacles_at=_walker_at_launch)
    armed_s = _armed_at(sim, 60.0)
    assert armed_s is not None
    assert armed_s >= CLEAR_AT_S
    assert armed_s < CLEAR_AT_S + 2.0  # and goes at once when it is
    assert sim.backend.bringup.launch_holds == 1
    assert sim.flight.launch_hold is None
    sim.run_until(lambda: sim.exit_code is not None, 180.0, "the end of the mission")
    assert sim.exit_code == EXIT_OK


def test_the_paper_variant_takes_off_as_it_always_did() -> None:
    sim = FlightSim(_mission("paper"), L.Autopilot.PX4, obstacles_at=_walker_at_launch)
    armed_s = _armed_at(sim, 60.0)
    assert armed_s is not None
    assert armed_s < CLEAR_AT_S
    assert sim.backend.bringup.launch_holds == 0


def test_the_ground_station_is_told_why_the_drone_waits_and_when_it_goes() -> None:
    sim = FlightSim(_mission("safe"), L.Autopilot.ARDUPILOT, obstacles_at=_walker_at_launch)
    sim.core.status = StatusTexts("uav1: ")
    texts: list[str] = []
    decoder = Codec(250, 190)
    original = sim.send_frame

    def capture(frame: bytes) -> None:
        texts.extend(m.text for m in decoder.feed(frame) if m.get_type() == "STATUSTEXT")
        original(frame)

    sim.send_frame = capture  # type: ignore[method-assign]
    assert _armed_at(sim, 60.0) is not None
    sim.run(1.0)
    assert texts.index("uav1: take-off held: obstacle by the launch") < texts.index(
        "uav1: take-off clear")


@pytest.mark.parametrize("autopilot", BOTH)
def test_a_lost_arming_is_not_sent_again_while_the_take_off_is_held(
        autopilot: L.Autopilot) -> None:
    """The first ARM is lost on the way; a walker comes to the launch point just after. The
    lost command's resend waits for the hold's end as a refused one does (found by review:
    it was resent, and the vehicle armed beside the walker)."""
    lost: dict[str, float] = {}
    held_s = 20.0

    def walker(now_s: float) -> np.ndarray:
        if "arm_s" in lost and now_s < lost["arm_s"] + held_s:
            return np.array([[1.0, 0.5]])  # 1.1 m from the launch point
        return np.array([[4.3, 5.1]])

    sim = FlightSim(_mission("safe"), autopilot, obstacles_at=walker)

    def lose(msg: object) -> bool:
        if ("arm_s" not in lost and msg.get_type() == "COMMAND_LONG"  # type: ignore[attr-defined]
                and msg.command == L.MAV_CMD_COMPONENT_ARM_DISARM  # type: ignore[attr-defined]
                and msg.param1 == 1.0):  # type: ignore[attr-defined]
            lost["arm_s"] = sim.now_s
            return True
        return False

    sim.ap.lose_to_vehicle = lose
    armed_s = _armed_at(sim, 90.0)
    assert "arm_s" in lost  # the premise: the first ARM was sent, and lost
    assert armed_s is not None
    assert armed_s >= lost["arm_s"] + held_s
    assert sim.backend.bringup.launch_holds == 1
    sim.run_until(lambda: sim.exit_code is not None, 180.0, "the end of the mission")
    assert sim.exit_code == EXIT_OK
