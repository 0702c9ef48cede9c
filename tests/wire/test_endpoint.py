"""The mock's sans-I/O endpoint driven directly in sim time: no sockets, no clock, no codec."""

from __future__ import annotations

from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle.endpoint import Endpoint, Outgoing
from sim_vehicle.faults import FaultModel, Faults
from sim_vehicle.vehicle import Personality, Px4Mode, Vehicle

GCS_SYSTEM, GCS_COMPONENT = 255, 190
POSITION_ONLY = 0b0000_1101_1111_1000
_gcs = mavlink.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)


def from_gcs(msg: Any) -> Any:
    """``msg`` as the endpoint gets it: packed by a ground station, so it has a source."""
    msg.pack(_gcs)
    return msg


def command(cmd: int, *params: float) -> Any:
    p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
    return from_gcs(mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *p))


def setpoint(north_m: float = 0.0, east_m: float = 0.0, down_m: float = 0.0) -> Any:
    return from_gcs(mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY, north_m, east_m, down_m,
        0, 0, 0, 0, 0, 0, 0, 0))


def types(out: list[Outgoing]) -> list[str]:
    return [o.msg.get_type() for o in out]


def of_type(out: list[Outgoing], mtype: str) -> list[Any]:
    return [o.msg for o in out if o.msg.get_type() == mtype]


class Driver:
    """Polls an endpoint every ``dt_s`` of sim time and keeps what came out, with its time."""

    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint
        self.now_s = 0.0
        self.out: list[tuple[float, Any]] = []

    def send(self, msg: Any) -> list[Outgoing]:
        answers = self.endpoint.receive(msg, self.now_s)
        self.out += [(self.now_s, o.msg) for o in answers]
        return answers

    def run(self, duration_s: float, dt_s: float = 0.05, each: Any = None) -> None:
        end_s = self.now_s + duration_s
        while self.now_s < end_s - 1e-9:
            self.now_s = round(self.now_s + dt_s, 9)
            if each is not None:
                each()
            self.out += [(self.now_s, o.msg) for o in self.endpoint.poll(self.now_s)]

    def texts(self) -> list[str]:
        return [m.text for _, m in self.out if m.get_type() == "STATUSTEXT"]


def test_poll_streams_heartbeat_and_telemetry_at_their_rates() -> None:
    """PX4's onboard link streams at its real rates before anyone asks."""
    endpoint = Endpoint(Vehicle(Personality.PX4, startup_s=0.0))
    first = endpoint.poll(0.0)
    assert {"HEARTBEAT", "SYS_STATUS", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED",
            "ATTITUDE", "HOME_POSITION", "POSITION_TARGET_LOCAL_NED"} <= set(types(first))
    assert "GPS_GLOBAL_ORIGIN" not in types(first)  # on request only
    assert all(o.peer is None for o in first)  # for every peer
    assert endpoint.next_deadline_s() == pytest.approx(0.01)  # ATTITUDE at 100 Hz
    assert endpoint.poll(0.005) == []  # nothing due between deadlines
    driver = Driver(endpoint)
    driver.run(10.0, dt_s=0.01)
    counts = {t: sum(1 for _, m in driver.out if m.get_type() == t)
              for t in ("HEARTBEAT", "LOCAL_POSITION_NED", "HOME_POSITION")}
    assert counts == {"HEARTBEAT": 10, "LOCAL_POSITION_NED": pytest.approx(300, abs=2),
                      "HOME_POSITION": 5}
    [hb] = of_type(endpoint.poll(11.0), "HEARTBEAT")
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.custom_mode == Px4Mode.AUTO_LOITER
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    assert hb.system_status == mavlink.MAV_STATE_STANDBY


def test_ardupilot_streams_nothing_but_heartbeat_until_asked() -> None:
    endpoint = Endpoint(Vehicle(Personality.ARDUPILOT, startup_s=0.0))
    driver = Driver(endpoint)
    driver.run(5.0)
    assert {m.get_type() for _, m in driver.out} == {"HEARTBEAT"}


def test_a_stream_interval_set_by_command_takes_effect_at_once() -> None:
    endpoint = Endpoint(Vehicle(Personality.ARDUPILOT, startup_s=0.0))
    endpoint.poll(0.0)
    endpoint.poll(0.3)
    assert endpoint.next_deadline_s() == pytest.approx(1.0)  # the HEARTBEAT alone
    answers = endpoint.receive(command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                       mavlink.MAVLINK_MSG_ID_VFR_HUD, 20_000), 0.3)
    [ack] = of_type(answers, "COMMAND_ACK")
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert endpoint.next_deadline_s() == pytest.approx(0.3)
    assert types(endpoint.poll(0.3)).count("VFR_HUD") == 1
    assert endpoint.next_deadline_s() == pytest.approx(0.32)


def test_command_gets_its_ack_addressed_to_the_sender() -> None:
    vehicle = Vehicle(Personality.PX4, startup_s=0.0)
    endpoint = Endpoint(vehicle)
    endpoint.poll(0.0)
    answers = endpoint.receive(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), 0.5)
    [ack] = of_type(answers, "COMMAND_ACK")
    assert ack.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert (ack.target_system, ack.target_component) == (GCS_SYSTEM, GCS_COMPONENT)
    assert of_type(answers, "STATUSTEXT") == []  # PX4 says it through events
    assert vehicle.armed
    [hb] = of_type(endpoint.poll(1.0), "HEARTBEAT")
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    # A command the mock does not know: UNSUPPORTED, and no STATUSTEXT (a probe, not a popup).
    answers = endpoint.receive(command(4242), 1.0)
    assert types(answers) == ["COMMAND_ACK"]
    assert answers[0].msg.result == mavlink.MAV_RESULT_UNSUPPORTED


@pytest.mark.parametrize(("personality", "to_sender"), [
    (Personality.ARDUPILOT, True), (Personality.PX4, False)])
def test_answers_go_to_the_requesting_link_on_ardupilot(personality: Personality,
                                                        to_sender: bool) -> None:
    """ArduPilot answers on the link the request came on (a second ground station's ACKs
    never reach the companion); PX4's one mavlink instance serves every client of its port."""
    endpoint = Endpoint(Vehicle(personality, startup_s=0.0))
    answers = endpoint.receive(command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                                       mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION), 0.1, "gcs2")
    assert set(types(answers)) == {"COMMAND_ACK", "AUTOPILOT_VERSION"}
    assert {o.peer for o in answers} == {"gcs2" if to_sender else None}


def test_ardupilot_mode_change_sends_a_heartbeat_at_once() -> None:
    vehicle = Vehicle(Personality.ARDUPILOT, startup_s=0.0)
    endpoint = Endpoint(vehicle)
    endpoint.poll(0.0)
    endpoint.poll(0.3)
    answers = endpoint.receive(command(mavlink.MAV_CMD_DO_SET_MODE,
                                       mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4), 0.3)
    [hb] = [o for o in answers if o.msg.get_type() == "HEARTBEAT"]
    assert hb.peer is None  # every link sees it
    assert hb.msg.custom_mode == 4
    assert hb.msg.base_mode & mavlink.MAV_MODE_FLAG_GUIDED_ENABLED


def test_a_vehicle_refusal_says_why_after_its_ack() -> None:
    endpoint = Endpoint(Vehicle(Personality.ARDUPILOT, startup_s=0.0, battery_pct=5.0))
    answers = endpoint.receive(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), 0.2)
    assert types(answers) == ["COMMAND_ACK", "STATUSTEXT"]
    assert answers[0].msg.result == mavlink.MAV_RESULT_FAILED
    assert answers[1].msg.text == "Arm: Battery 1 below minimum"


def test_withheld_ack_is_a_fault_the_command_still_runs() -> None:
    faults = FaultModel(Faults(unacked_commands=frozenset({mavlink.MAV_CMD_COMPONENT_ARM_DISARM})))
    vehicle = Vehicle(Personality.PX4, startup_s=0.0)
    endpoint = Endpoint(vehicle, faults=faults)
    answers = endpoint.receive(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), 0.2)
    assert "COMMAND_ACK" not in types(answers)
    assert vehicle.armed
    assert endpoint.counters.acks_withheld == 1


def _offboard_request() -> Any:
    return command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)


def test_offboard_accepted_while_disarmed_before_any_setpoint() -> None:
    """PX4 takes any mode while disarmed; with nothing controlled yet its HEARTBEAT has no
    STABILIZE flag and, the pre-flight checks failing in OFFBOARD, system_status UNINIT."""
    vehicle = Vehicle(Personality.PX4, startup_s=0.0)
    driver = Driver(Endpoint(vehicle))
    answers = driver.send(_offboard_request())
    assert types(answers) == ["COMMAND_ACK"]
    assert answers[0].msg.result == mavlink.MAV_RESULT_ACCEPTED
    assert vehicle.mode == Px4Mode.OFFBOARD
    driver.run(1.1)
    heartbeats = [m for _, m in driver.out if m.get_type() == "HEARTBEAT"]
    assert heartbeats[-1].custom_mode == Px4Mode.OFFBOARD
    assert heartbeats[-1].base_mode == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert heartbeats[-1].system_status == mavlink.MAV_STATE_UNINIT
    [ack] = of_type(driver.send(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)), "COMMAND_ACK")
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert not vehicle.armed


@pytest.mark.parametrize(("action", "mode", "status"), [
    (0, Px4Mode.POSCTL, mavlink.MAV_STATE_CRITICAL),
    (4, Px4Mode.AUTO_LAND, mavlink.MAV_STATE_CRITICAL),
])
def test_failsafe_when_the_offboard_stream_stops(action: int, mode: Px4Mode, status: int) -> None:
    vehicle = Vehicle(Personality.PX4, startup_s=0.0, params={"COM_OBL_RC_ACT": action})
    driver = Driver(Endpoint(vehicle))
    climb = lambda: driver.send(setpoint(down_m=-5.0))  # noqa: E731
    driver.run(0.2, each=climb)
    driver.send(_offboard_request())
    driver.send(command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    driver.run(8.0, each=climb)
    assert vehicle.armed
    assert vehicle.altitude_m > 3.0
    last_setpoint_s = driver.now_s
    driver.run(2.0)  # the companion stops
    assert driver.texts() == []  # PX4: events, not STATUSTEXT
    [failsafe_s] = [t for t, name in vehicle.events if name.startswith("failsafe")]
    # COM_OF_LOSS_T (1 s) after the last setpoint
    assert failsafe_s - last_setpoint_s == pytest.approx(1.0, abs=0.06)
    assert vehicle.mode == mode
    heartbeats = [m for _, m in driver.out if m.get_type() == "HEARTBEAT"]
    assert heartbeats[-1].custom_mode == mode
    assert heartbeats[-1].system_status == status


def test_next_deadline_covers_physics_steps_and_pending_statustext() -> None:
    vehicle = Vehicle(Personality.ARDUPILOT, startup_s=0.0, gps_outages=[(0.5, 10.0)])
    stepped = Endpoint(vehicle, step_s=0.02)
    stepped.poll(0.0)
    assert stepped.next_deadline_s() == pytest.approx(0.02)  # the physics step
    quiet = Endpoint(vehicle)
    for msg_id in list(quiet.streams):
        quiet.set_message_interval(msg_id, 0.0, 0.0)
    assert quiet.next_deadline_s() is None  # no stream, no step: nothing to do
    vehicle.advance(0.6)  # the caller advanced it: "GPS lost" is waiting to go out
    assert quiet.next_deadline_s() == pytest.approx(0.6)
    assert [m.text for m in of_type(quiet.poll(0.6), "STATUSTEXT")] == ["GPS lost"]
    assert quiet.next_deadline_s() is None


def test_same_seed_same_faults() -> None:
    faults = Faults(loss_p=0.3, corrupt_p=0.2, reorder_p=0.2, delay_ms=5.0)
    frame = bytes(range(40))

    def decisions(seed: int) -> list[Any]:
        model = FaultModel(faults, seed)
        return [model.deliver(frame, 0.1 * i) for i in range(200)]

    assert decisions(7) == decisions(7)
    assert decisions(7) != decisions(8)
    outcomes = decisions(7)
    assert 20 < sum(d is None for d in outcomes) < 100
    assert any(d is not None and d.corrupted for d in outcomes)
    assert any(d is not None and d.delay_s > 0.005 for d in outcomes)  # held back: reordered
    silent = FaultModel(Faults(silent_start_s=1.0, silent_duration_s=2.0))
    assert silent.deliver(frame, 0.5) is not None
    assert silent.deliver(frame, 1.5) is None
    assert silent.drops_datagram(2.9)
    assert not silent.drops_datagram(3.0)
