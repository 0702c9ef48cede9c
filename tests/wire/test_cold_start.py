"""The companion started at the same moment as a freshly booted autopilot, in sim time: the
mock's real start-up (ArduPilot: no local position for 38 s, arming refused until 39 s; PX4:
11 s and 14 s), the companion's whole core (tests/wire/flight_sim.py), the mission to the end.
Before the issue #10 work the companion exited 3 against a cold ArduPilot ("no
LOCAL_POSITION_NED within 20 s (during wait_position)")."""

from __future__ import annotations

import logging

import pytest

from companion.flight import EXIT_BRINGUP, EXIT_OK
from companion.mission import Mission, loads
from companion.wire import link as L
from tests.scenes import flight_toml
from tests.wire.flight_sim import FlightSim

BOTH = [L.Autopilot.PX4, L.Autopilot.ARDUPILOT]


def mission() -> Mission:
    return loads(flight_toml(seed=3, south_m=10.0, altitude_m=4.0))


@pytest.mark.parametrize("autopilot", BOTH)
def test_a_companion_started_with_a_cold_autopilot_flies_the_mission(
        autopilot: L.Autopilot, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="companion")
    sim = FlightSim(mission(), autopilot, startup_s=None)
    ready_s = sim.ap.vehicle.startup.armable_s
    sim.run_until(lambda: sim.exit_code is not None, 240.0, "the end of the mission")
    assert sim.exit_code == EXIT_OK
    assert sim.ends()[-1] == {"reason": "mission done", "action": "land", "disarmed": True}
    [start] = [r for r in sim.records if r.kind == "start"]
    assert start.time_s > ready_s  # it waited for the vehicle, then flew
    assert not sim.ap.armed
    progress = [r.getMessage() for r in caplog.records if "waiting for" in r.getMessage()]
    assert progress, "no progress in the log while the vehicle started up"
    assert "LOCAL_POSITION_NED" in progress[0]
    if autopilot is L.Autopilot.ARDUPILOT:
        # It asked for its streams at once: Copter sends nothing but HEARTBEAT unasked.
        first = next(m for m in sim.ap.received if m.get_type() == "COMMAND_LONG")
        assert first.command == L.MAV_CMD_SET_MESSAGE_INTERVAL


def test_an_autopilot_that_never_gets_a_position_fails_at_the_limit() -> None:
    """The limit is generous, not infinite: a vehicle that never has a position (here an
    ArduPilot start-up stretched to 10 minutes) ends bring-up after `ready_wait_s`, 180 s."""
    sim = FlightSim(mission(), L.Autopilot.ARDUPILOT, startup_s=600.0)
    sim.run_until(lambda: sim.exit_code is not None, 200.0, "the give-up")
    assert sim.exit_code == EXIT_BRINGUP
    assert sim.ends()[-1]["reason"] == (
        "bring-up failed: no LOCAL_POSITION_NED within 180 s (during wait_position)")
