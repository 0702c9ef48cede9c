"""The mock against the real autopilots, probe by probe (issue #10; tests/conformance/).

Each test is one row of tests/conformance/conformance.md: the probe run on the mock's sans-I/O
endpoint in sim time, as the real runner ran it on SITL (a pymavlink client, system 250,
component 191, one drone at the origin of missions/small.toml), checked against the real
outcome in real_px4.json / real_ardupilot.json. Times, distances and rates agree within the
measurement's tolerance (30 % or 0.3); where the table says "equivalent", the test checks what
a client can rely on and names what differs.

The flights are scenarios run once per module, in the real runner's order (PX4: an offboard
flight; ArduPilot: from a cold boot through takeoff, targets, another ground station, and
LAND); the tests read their logs. The MAVSDK script itself (P13) runs with the real MAVSDK in
tests/integration/test_server_mavsdk.py.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Callable, Hashable
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.mission import load
from sim_vehicle.cli import build_vehicles
from sim_vehicle.endpoint import Endpoint
from sim_vehicle.vehicle import CopterMode, Personality, Px4Mode, Vehicle
from tests import MISSIONS, ROOT

FACTS = ROOT / "tests" / "conformance"
PX4 = json.loads((FACTS / "real_px4.json").read_text())
AP = json.loads((FACTS / "real_ardupilot.json").read_text())

COMPANION, GCS2 = "companion", "gcs2"
POSITION_ONLY = 0b0000_1101_1111_1000  # 3576
VELOCITY_ONLY = 0b0000_1101_1100_0111
DT_S = 0.01
M = mavlink


def close(mock: float, real: float) -> bool:
    """The measurement's tolerance: within 30 % or 0.3 (seconds, metres, hertz)."""
    return abs(mock - real) <= max(0.3, 0.3 * abs(real))


def result_name(result: int) -> str:
    return {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED",
            4: "FAILED", 5: "IN_PROGRESS"}[result]


class Probe:
    """The real runner's client (and a second ground station) on the mock's endpoint."""

    def __init__(self, personality: Personality, *, startup_s: float | None = 0.0) -> None:
        mission = load(MISSIONS / "small.toml")
        self.vehicle: Vehicle = build_vehicles(mission, personality.value,
                                               startup_s=startup_s)[0]
        self.endpoint = Endpoint(self.vehicle)
        self.now_s = 0.0
        self.log: list[tuple[float, Hashable | None, Any]] = []
        self.marks: dict[str, Any] = {}
        self._mav = {COMPANION: M.MAVLink(None, srcSystem=250, srcComponent=191),
                     GCS2: M.MAVLink(None, srcSystem=255, srcComponent=190)}
        self.target: tuple[float, float, float] | None = None  # streamed at 20 Hz while set
        self._next_setpoint_s = 0.0
        self.last_setpoint_s: float | None = None

    # ------------------------------------------------------------------ to the vehicle
    def send(self, msg: Any, peer: str = COMPANION) -> None:
        msg.pack(self._mav[peer])
        for out in self.endpoint.receive(msg, self.now_s, peer):
            self.log.append((self.now_s, out.peer, out.msg))

    def setpoint(self, north_m: float, east_m: float, down_m: float, *,
                 mask: int = POSITION_ONLY, v: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 peer: str = COMPANION) -> None:
        self.send(M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, north_m, east_m, down_m, *v,
            0, 0, 0, 0, 0), peer)
        self.last_setpoint_s = self.now_s

    def command(self, cmd: int, *params: float, peer: str = COMPANION) -> Any:
        """COMMAND_LONG; the COMMAND_ACK this peer got for it."""
        since = len(self.log)
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *p), peer)
        acks = [m for _, to, m in self.log[since:]
                if m.get_type() == "COMMAND_ACK" and m.command == cmd and to in (None, peer)]
        assert len(acks) == 1, acks
        return acks[0]

    def set_mode(self, mode: int, peer: str = COMPANION) -> Any:
        if self.vehicle.personality is Personality.PX4:
            return self.command(M.MAV_CMD_DO_SET_MODE, 1, mode >> 16 & 0xFF, mode >> 24 & 0xFF,
                                peer=peer)
        return self.command(M.MAV_CMD_DO_SET_MODE, 1, mode, peer=peer)

    def interval(self, msg_id: int, rate_hz: float) -> Any:
        return self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id,
                            1e6 / rate_hz if rate_hz > 0 else 0.0)

    # ------------------------------------------------------------------ time
    def run(self, duration_s: float, until: Callable[[], bool] | None = None) -> float:
        """Step sim time; stop early when ``until()`` holds. Returns the time it held at."""
        end_s = self.now_s + duration_s
        while self.now_s < end_s - 1e-9:
            self.now_s = round(self.now_s + DT_S, 9)
            if self.target is not None and self.now_s >= self._next_setpoint_s - 1e-9:
                self._next_setpoint_s = self.now_s + 0.05
                self.setpoint(*self.target)
            for out in self.endpoint.poll(self.now_s):
                self.log.append((self.now_s, out.peer, out.msg))
            if until is not None and until():
                return self.now_s
        assert until is None, f"not within {duration_s:g} s"
        return self.now_s

    def mark(self, name: str) -> float:
        self.marks[name] = self.now_s
        return self.now_s

    # ------------------------------------------------------------------ what arrived
    def got(self, mtype: str | None = None, *, peer: str = COMPANION, since_s: float = -1.0,
            until_s: float = math.inf) -> list[tuple[float, Any]]:
        return [(t, m) for t, to, m in self.log
                if to in (None, peer) and since_s <= t < until_s
                and (mtype is None or m.get_type() == mtype)]

    def texts(self, **kw: Any) -> list[str]:
        return [m.text for _, m in self.got("STATUSTEXT", **kw)]

    def rate_hz(self, mtype: str, since_s: float, until_s: float) -> float:
        return len(self.got(mtype, since_s=since_s, until_s=until_s)) / (until_s - since_s)

    def heartbeats(self, since_s: float = -1.0) -> list[tuple[float, Any]]:
        return self.got("HEARTBEAT", since_s=since_s)

    def landed_states(self, since_s: float = -1.0) -> list[tuple[float, str]]:
        out: list[tuple[float, str]] = []
        for t, m in self.got("EXTENDED_SYS_STATE", since_s=since_s):
            name = {1: "ON_GROUND", 2: "IN_AIR", 3: "TAKEOFF", 4: "LANDING"}[m.landed_state]
            if not out or out[-1][1] != name:
                out.append((t, name))
        return out

    @property
    def altitude_m(self) -> float:
        return self.vehicle.altitude_m


def landed_s(p: Probe, since_s: float) -> float:
    """When the mock's land detector said landed: EXTENDED_SYS_STATE (2-5 Hz) cannot time the
    real runner's 0.27 s between landed and disarmed, so the vehicle's own event does."""
    return next(t for t, name in p.vehicle.events if t > since_s and name == "landed")


def hb_fields(msg: Any) -> dict[str, int]:
    return {"type": msg.type, "autopilot": msg.autopilot, "base_mode": msg.base_mode,
            "custom_mode": msg.custom_mode, "system_status": msg.system_status,
            "mavlink_version": msg.mavlink_version}


def real_hb(fact: dict[str, Any]) -> dict[str, int]:
    return {k: fact[k] for k in ("type", "autopilot", "base_mode", "custom_mode",
                                 "system_status", "mavlink_version")}


# =========================================================================== PX4
OFFBOARD = int(Px4Mode.OFFBOARD)


@functools.cache
def px4_flight() -> Probe:
    """The PX4 runner's offboard flight: stream, OFFBOARD, arm, climb to 5 m, the echo, a 6 m
    move, setpoints stop (the failsafe), OFFBOARD again from one setpoint, LAND, the disarm."""
    p = Probe(Personality.PX4)
    v = p.vehicle
    n0, e0 = v.state.north_m, v.state.east_m
    p.run(1.0)
    p.target = (n0, e0, -5.0)
    p.run(1.2)
    p.marks["p04_offboard"] = result_name(p.set_mode(OFFBOARD).result) == "ACCEPTED"
    p.mark("arm")
    p.marks["p04_arm"] = result_name(p.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result) == (
        "ACCEPTED")
    p.marks["climb_s"] = p.run(30.0, until=lambda: p.altitude_m >= 4.5) - p.marks["arm"]
    p.run(4.0)
    p.mark("hover")
    p.run(1.0)
    p.mark("move")
    p.target = (n0 + 6.0, e0, -5.0)
    p.marks["move_s"] = p.run(10.0, until=lambda: abs(v.state.north_m - (n0 + 6.0)) < 1.0) - (
        p.marks["move"])
    p.run(4.0)
    p.target = None  # the setpoints stop
    p.mark("stop")
    p.run(2.5, until=lambda: any(m.custom_mode != OFFBOARD
                                 for _, m in p.heartbeats(p.marks["stop"])))
    p.mark("failsafe_seen")
    p.marks["z_at_seen"] = p.altitude_m
    drops = []
    for _ in range(3):
        p.run(1.0)
        drops.append(p.marks["z_at_seen"] - p.altitude_m)
    p.marks["drops"] = drops
    p.marks["armed_3s_later"] = v.armed
    # Back to OFFBOARD from one setpoint, armed in the air, then the stream.
    p.setpoint(n0 + 6.0, e0, -5.0)
    p.marks["p12_ack"] = p.set_mode(OFFBOARD).result
    p.mark("p12")
    p.run(0.5)
    p.marks["p12_mode_0_5s"] = v.mode
    p.target = (n0 + 6.0, e0, -5.0)
    p.run(2.5)
    p.marks["p12_mode_3s"] = v.mode
    p.run(10.0, until=lambda: abs(p.altitude_m - 5.0) < 0.1)
    p.run(2.0)
    p.target = None  # as the runner: no setpoints in the landing
    p.mark("land")
    p.marks["land_ack"] = p.command(M.MAV_CMD_NAV_LAND).result
    p.run(1.2)
    p.marks["hb_land"] = p.heartbeats()[-1][1]
    p.run(60.0, until=lambda: not v.armed)
    p.mark("disarmed")
    p.run(2.5)
    return p


def test_p01_unrequested_streams_at_px4_rates() -> None:
    """Equivalent: every message the mock streams unasked PX4 streams too, at its rate; the
    mock lacks PX4's sensor, estimator, event and Remote ID messages (named here)."""
    real = PX4["p01_unrequested_streams_5s"]
    p = Probe(Personality.PX4)
    p.run(5.0)
    p.run(1.0)  # the window away from the first poll, where every stream is due at once
    rates = {t: p.rate_hz(t, 0.505, 5.505) for t in {m.get_type() for _, m in p.got()}}
    for mtype, hz in rates.items():
        assert mtype in real, mtype
        assert close(hz, real[mtype]), (mtype, hz, real[mtype])
    assert set(real) - set(rates) == {
        "ALTITUDE", "ATTITUDE_QUATERNION", "ATTITUDE_TARGET", "CURRENT_MODE", "DISTANCE_SENSOR",
        "ESTIMATOR_STATUS", "HIGHRES_IMU", "MISSION_CURRENT", "ODOMETRY",
        "OPEN_DRONE_ID_LOCATION", "OPEN_DRONE_ID_SYSTEM", "PING", "SCALED_PRESSURE",
        "SERVO_OUTPUT_RAW", "TIMESYNC", "UNKNOWN_380", "UNKNOWN_410", "UNKNOWN_411",
        "UNKNOWN_8", "VIBRATION"}


def test_p02_heartbeat_disarmed() -> None:
    p = Probe(Personality.PX4)
    p.run(1.5)
    assert hb_fields(p.heartbeats()[-1][1]) == real_hb(PX4["p12a_heartbeat_disarmed"])


def test_p03_unknown_parameter_read_is_silence() -> None:
    assert PX4["p06_param_read_unknown"]["replies"] == []
    p = Probe(Personality.PX4)
    since = p.run(0.1)
    p.send(M.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PRM", -1))
    p.run(3.0)
    assert p.got("PARAM_VALUE", since_s=since) == []
    assert p.texts(since_s=since) == []


def test_p04_parameter_read_and_set_echoed_twice() -> None:
    """Equivalent: the count is the mock's few parameters, not PX4's 902."""
    real_read = PX4["p06b_param_read_known"]["replies"]
    real_set = PX4["p07_param_set"]["set_2"]
    p = Probe(Personality.PX4)
    since = p.run(0.1)
    p.send(M.MAVLink_param_request_read_message(1, 1, b"COM_OF_LOSS_T", -1))
    p.run(0.2)
    read = [m for _, m in p.got("PARAM_VALUE", since_s=since)]
    assert [(m.param_id, m.param_value, m.param_type) for m in read] == [
        (r["param_id"], r["value"], r["type"]) for r in real_read]
    since = p.now_s
    p.send(M.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 2.0, 9))
    p.run(0.2)
    echoes = [m for _, m in p.got("PARAM_VALUE", since_s=since)]
    assert [(m.param_id, m.param_value, m.param_type) for m in echoes] == [
        (e["param_id"], e["value"], e["type"]) for e in real_set["echoes"]]
    assert echoes[0].param_count == len(p.vehicle.params)  # 902 on PX4


def test_p05_unsupported_command_ack_fields() -> None:
    real = PX4["p08_unsupported_command_31000"]
    ack = Probe(Personality.PX4).command(31000)
    assert result_name(ack.result) == real["ack"]
    assert [ack.target_system, ack.target_component] == real["ack_target"]
    assert (ack.progress, ack.result_param2) == (real["progress"], real["result_param2"])


@pytest.mark.parametrize(("key", "msg_id", "mtype"), [
    ("p09a_request_GPS_GLOBAL_ORIGIN", 49, "GPS_GLOBAL_ORIGIN"),
    ("p09b_request_HOME_POSITION", 242, "HOME_POSITION"),
    ("p09c_request_AUTOPILOT_VERSION", 148, "AUTOPILOT_VERSION"),
])
def test_p06_request_message_is_answered(key: str, msg_id: int, mtype: str) -> None:
    """Equivalent: AUTOPILOT_VERSION's capabilities lack FTP, SET_ATTITUDE_TARGET and
    FLIGHT_TERMINATION (the mock has none of them); the version is PX4's (1.16.0 dev)."""
    real = PX4[key]
    p = Probe(Personality.PX4)
    since = p.run(0.1)
    assert result_name(p.command(M.MAV_CMD_REQUEST_MESSAGE, msg_id).result) == real["ack"]
    replies = p.got(mtype, since_s=since, until_s=since + 0.3)
    assert replies, "no reply at once"
    if mtype == "AUTOPILOT_VERSION":
        assert replies[0][1].flight_sw_version == real["fields"]["flight_sw_version"]
    if mtype == "GPS_GLOBAL_ORIGIN":  # not streamed: one reply in 3 s
        p.run(3.0)
        assert len(p.got(mtype, since_s=since)) == real["replies_within_3s"]


def test_p07_message_interval_50_hz_then_the_default() -> None:
    real = PX4["p10_set_message_interval_lpn_50hz"]
    p = Probe(Personality.PX4)
    p.run(2.0)
    assert close(p.rate_hz("LOCAL_POSITION_NED", 0.005, 2.005), real["rate_before_hz"])
    assert result_name(p.interval(32, 50.0).result) == real["ack_50hz"]
    t = p.now_s
    p.run(2.0)
    assert close(p.rate_hz("LOCAL_POSITION_NED", t + 0.005, t + 2.005), real["achieved_hz"])
    assert result_name(p.interval(32, 0.0).result) == real["ack_default"]
    t = p.now_s
    p.run(2.0)
    assert close(p.rate_hz("LOCAL_POSITION_NED", t + 0.005, t + 2.005),
                 real["rate_after_default_hz"])


def test_p08_takeoff_while_disarmed_selects_takeoff_mode() -> None:
    real = PX4["p11_takeoff_disarmed"]
    p = Probe(Personality.PX4)
    since = p.run(1.0)
    ack = p.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, math.nan)
    assert result_name(ack.result) == real["ack"]
    p.run(1.1)
    assert p.heartbeats()[-1][1].custom_mode == Px4Mode.AUTO_TAKEOFF  # "AUTO.TAKEOFF"
    assert p.vehicle.armed is real["armed_after"]
    assert p.texts(since_s=since) == real["statustext"]


def test_p09_p10_offboard_without_setpoints_then_arming_refused() -> None:
    offboard, arm = PX4["p02_offboard_without_setpoints"], PX4[
        "p02b_arm_after_offboard_request_no_setpoints"]
    p = Probe(Personality.PX4)
    since = p.run(1.0)
    assert result_name(p.set_mode(OFFBOARD).result) == offboard["ack"]
    p.run(1.1)
    hb = p.heartbeats()[-1][1]
    assert hb.custom_mode == OFFBOARD
    # As PX4's heartbeat_log: OFFBOARD with nothing controlled (base 1), checks failing (0).
    assert (hb.base_mode, hb.system_status) == (1, 0)
    ack = p.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert result_name(ack.result) == arm["ack"]
    assert p.vehicle.armed is arm["armed"]
    p.run(0.5)
    assert p.texts(since_s=since) == [] == offboard["statustext"] == arm["statustext"]


def test_p11_one_setpoint_then_offboard_disarmed() -> None:
    real = PX4["p03_single_setpoint_then_offboard"]
    p = Probe(Personality.PX4)
    since = p.run(1.0)
    p.setpoint(0.0, -4.0, 0.0)
    assert result_name(p.set_mode(OFFBOARD).result) == real["ack"]
    p.run(0.5)
    assert p.vehicle.mode_name() == real["mode_0.5s"]
    p.run(2.5)
    assert p.vehicle.mode_name() == real["mode_3s"]
    assert p.texts(since_s=since) == real["statustext"]


def test_p12_one_setpoint_then_offboard_armed_in_the_air() -> None:
    real = PX4["p03c_single_setpoint_then_offboard_armed_in_air"]
    p = px4_flight()
    assert result_name(p.marks["p12_ack"]) == real["ack"]
    assert p.marks["p12_mode_0_5s"] == OFFBOARD
    assert p.marks["p12_mode_3s"] == OFFBOARD


def test_p14_stream_then_offboard_then_arm() -> None:
    real = PX4["p04_offboard_then_arm_with_stream"]
    assert real["offboard_ack"] == "ACCEPTED"
    assert real["arm_acks"] == ["ACCEPTED"]
    p = px4_flight()
    assert p.marks["p04_offboard"]
    assert p.marks["p04_arm"]


def test_p15_heartbeat_offboard_armed() -> None:
    p = px4_flight()
    [hb] = [m for t, m in p.heartbeats(p.marks["hover"])][:1]
    assert hb_fields(hb) == real_hb(PX4["p12b_heartbeat_offboard_armed"])


def test_p16_climb_to_4_5_m() -> None:
    """The takeoff ramp: COM_SPOOLUP_TIME, then MPC_TKO_RAMP_T of a rising climb limit."""
    assert close(px4_flight().marks["climb_s"], PX4["p17_climb_time_5m"]["climb_0_to_4.5m_s"])


def test_p17_position_target_echo() -> None:
    real = PX4["p18_setpoint_echo"]
    p = px4_flight()
    t = p.marks["hover"]
    assert close(p.rate_hz("POSITION_TARGET_LOCAL_NED", t, t + 1.0),
                 real["streams_in_flight_hz"]["POSITION_TARGET_LOCAL_NED"])
    assert p.got("POSITION_TARGET_GLOBAL_INT", since_s=t, until_s=t + 1.0) == []
    _, echo = p.got("POSITION_TARGET_LOCAL_NED", since_s=t)[0]
    assert echo.coordinate_frame == real["pt_local"]["frame"]
    assert echo.type_mask == real["pt_local"]["type_mask"]
    n, e, _ = p.vehicle.home_ned
    assert (echo.x, echo.y, echo.z) == (pytest.approx(n), pytest.approx(e), -5.0)


def test_p18_move_6_m() -> None:
    """The runner's arrival criterion is not recorded; within 1 m gives the previous mock's
    2.4 s, the table's figure, so that is the one used."""
    assert close(px4_flight().marks["move_s"], PX4["p19_move_6m"]["move_6m_north_s"])


def test_p19_p20_setpoints_stop_position_mode_without_rc_sinks() -> None:
    """The offboard-loss failsafe (COM_OBL_RC_ACT 0) to POSCTL, flown with no RC: it sinks."""
    real = PX4["p05_offboard_loss"]
    p = px4_flight()
    v = p.vehicle
    stop = p.marks["stop"]
    [switched] = [t for t, name in v.events if t > stop and name.startswith("failsafe")]
    # The real switch lies between the last OFFBOARD heartbeat and the first one after.
    assert real["last_offboard_hb_after_last_sp_s"] <= switched - stop <= (
        real["first_non_offboard_hb_after_last_sp_s"])
    seen = next((t, m) for t, m in p.heartbeats(stop) if m.custom_mode != OFFBOARD)
    assert seen[0] - switched <= 1.0
    assert hb_fields(seen[1]) == real_hb(real["hb_in_failsafe"])
    drops = p.marks["drops"]
    assert all(close(d, r) for d, r in zip(drops, real["z_drift_m_at_1_2_3s_after_mode_change"],
                                           strict=True)), drops
    assert p.marks["armed_3s_later"] is real["armed_3s_later"]
    assert p.texts(since_s=stop, until_s=p.marks["p12"]) == real["statustext"]


def test_p21_land_and_the_auto_disarm() -> None:
    real = PX4["p14_after_landing"]
    p = px4_flight()
    assert result_name(p.marks["land_ack"]) == PX4["p14a_land_ack"]["ack"]
    assert hb_fields(p.marks["hb_land"]) == real_hb(PX4["p12c_heartbeat_land"])
    assert close(p.marks["disarmed"] - landed_s(p, p.marks["land"]), real["on_ground_to_disarm_s"])


def test_p22_landing_from_5_m_through_landing() -> None:
    real = PX4["p14_after_landing"]
    p = px4_flight()
    before = p.landed_states(p.marks["land"] - 1.0)[0][1]
    states = p.landed_states(p.marks["land"])
    real_log = [s for _, s in PX4["p13_landed_state_log"]]
    assert [before, *(s for _, s in states)] == real_log[-3:] == ["IN_AIR", "LANDING",
                                                                  "ON_GROUND"]
    assert close(states[-1][0] - p.marks["land"], real["land_cmd_to_on_ground_s"])


def test_p23_mode_after_the_disarm_is_offboard_again() -> None:
    real = PX4["p14_after_landing"]
    p = px4_flight()
    assert p.vehicle.mode_name() == real["mode_after_disarm"]
    hb = p.heartbeats(p.marks["disarmed"] + 1.1)[0][1]
    assert hb_fields(hb) == real_hb(real["hb_after_disarm"])


def test_p24_no_statustext_at_all() -> None:
    """Refusals, failsafe, arming, landing: PX4 reports through events, never STATUSTEXT."""
    assert PX4["all_statustext"] == []
    assert px4_flight().texts() == []
    refused = Probe(Personality.PX4)
    refused.set_mode(OFFBOARD)
    refused.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    refused.run(1.0)
    assert refused.texts() == []


def test_p13_mavsdk_offboard_pattern_on_the_wire() -> None:
    """MAVSDK-Python's offboard example, as messages (the real MAVSDK flies it in
    tests/integration/test_server_mavsdk.py): armed in Hold, one setpoint, start, fly, stop
    (Hold), land."""
    assert PX4["p16_mavsdk_offboard_script"]["ok"] is True
    p = Probe(Personality.PX4, startup_s=None)  # a fresh boot, as the real script's
    p.run(30.0, until=lambda: p.vehicle.started())
    assert p.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
    p.setpoint(*p.vehicle.home_ned)
    assert p.set_mode(OFFBOARD).result == 0  # offboard.start() right after one setpoint
    n, e, _ = p.vehicle.home_ned
    p.target = (n, e, -5.0)
    p.run(15.0)
    assert p.vehicle.mode == OFFBOARD
    assert p.altitude_m == pytest.approx(5.0, abs=0.3)
    p.target = None
    assert p.set_mode(int(Px4Mode.AUTO_LOITER)).result == 0  # offboard.stop()
    assert p.command(M.MAV_CMD_NAV_LAND).result == 0
    p.run(40.0, until=lambda: not p.vehicle.armed)
    assert p.altitude_m < 0.05


# =========================================================================== ArduPilot
GUIDED, LOITER, BRAKE, LAND = (int(CopterMode.GUIDED), int(CopterMode.LOITER),
                               int(CopterMode.BRAKE), int(CopterMode.LAND))


def _prearm_ok(p: Probe) -> bool:
    status = p.got("SYS_STATUS", since_s=p.now_s - DT_S)
    return bool(status) and bool(status[-1][1].onboard_control_sensors_health
                                 & M.MAV_SYS_STATUS_PREARM_CHECK)


@functools.cache
def ardupilot_flight() -> Probe:
    """The ArduPilot runner's session, in its order, from a cold boot (the real start-up)."""
    p = Probe(Personality.ARDUPILOT, startup_s=None)
    v = p.vehicle
    p.run(5.0)
    p.mark("boot_5s")
    p.run(0.7)
    p.marks["a05_ack"] = p.set_mode(GUIDED).result
    p.mark("a05")
    p.run(1.0)
    p.mark("a06")
    p.marks["a06_ack"] = p.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result
    p.run(1.0)
    p.mark("a07")
    p.marks["a07_ack"] = p.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0).result
    p.run(4.0)
    p.mark("a16")  # the origin and home asked for before the EKF has its origin
    p.marks["a16_acks"] = [p.command(M.MAV_CMD_REQUEST_MESSAGE, i).result for i in (49, 242)]
    p.run(3.0)
    p.mark("a02")  # the streams the runner asked for, at the rates it saw
    p.marks["a02_acks"] = [p.interval(i, hz).result for i, hz in (
        (32, 10.0), (33, 10.0), (1, 2.0), (245, 2.0), (85, 4.0), (87, 4.0), (24, 2.0))]
    p.run(3.0)
    p.mark("a02_end")
    p.marks["ready_s"] = p.run(60.0, until=lambda: _prearm_ok(p))
    p.run(1.0)
    p.mark("a03")
    p.marks["a03_ack"] = p.interval(32, 50.0).result
    p.run(2.0)
    p.interval(32, 10.0)
    p.mark("a17")
    p.marks["a17_acks"] = [p.command(M.MAV_CMD_REQUEST_MESSAGE, i).result for i in (49, 242, 148)]
    p.run(1.0)
    # A10: armed in GUIDED, a position target on the ground: it stays there and disarms.
    p.set_mode(GUIDED)
    p.mark("a10")
    p.marks["a10_arm"] = p.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result
    n0, e0 = v.state.north_m, v.state.east_m
    p.setpoint(n0, e0, -6.0)
    p.run(6.0)
    p.marks["a10_climbed_m"] = p.altitude_m
    p.marks["a10_armed_6s"] = v.armed
    p.run(8.0, until=lambda: not v.armed)
    p.mark("a10_disarmed")
    p.run(0.2)
    # A8: arm, NAV_TAKEOFF to 6 m.
    p.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    p.mark("a08")
    p.marks["a08_ack"] = p.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 6.0).result
    p.marks["a08_climb_s"] = p.run(20.0, until=lambda: p.altitude_m >= 5.5) - p.marks["a08"]
    p.run(2.0)
    p.marks["a09_ack"] = p.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 6.0).result
    p.mark("a09")
    p.run(1.0)
    p.marks["a09_z"] = -p.altitude_m
    p.marks["hb_guided_flying"] = p.heartbeats()[-1][1]
    # A11: a 10 m target, once (targets persist).
    p.mark("a11")
    p.setpoint(n0 + 10.0, e0, -6.0)
    p.marks["a11_s"] = p.run(20.0, until=lambda: abs(v.state.north_m - n0 - 10.0) < 1.0) - (
        p.marks["a11"])
    p.run(3.0)
    p.mark("a11_echo")
    p.run(1.0)
    p.mark("a11_echo_end")
    # A12: 1.5 m/s north for 3 s, then silence.
    p.target = None
    for _ in range(30):
        p.setpoint(0, 0, 0, mask=VELOCITY_ONLY, v=(1.5, 0.0, 0.0))
        p.run(0.1)
    p.mark("a12")
    north_at_last = v.state.north_m
    p.marks["a12_stop_s"] = p.run(10.0, until=lambda: math.hypot(
        v.state.vn_m_s, v.state.ve_m_s) < 0.3) - p.marks["a12"]
    p.run(3.0)
    p.marks["a12_drift_m"] = v.state.north_m - north_at_last
    p.marks["a12_mode"] = v.mode
    # A18: the other ground station takes over: BRAKE for 3 s, LOITER for 1 s.
    for mode, hold_s in ((BRAKE, 3.0), (LOITER, 1.0)):
        name = CopterMode(mode).name
        n_before, alt_before = v.state.north_m, p.altitude_m
        p.mark(f"a18_{name}")
        p.marks[f"a18_{name}_gcs2_ack"] = p.set_mode(mode, peer=GCS2).result
        p.setpoint(n_before + 20.0, e0, -6.0)  # the companion's target: ignored
        p.run(hold_s)
        p.marks[f"a18_{name}_moved_m"] = v.state.north_m - n_before
        p.marks[f"a18_{name}_dz_m"] = alt_before - p.altitude_m
    p.mark("a19")
    p.marks["a19_ack"] = p.set_mode(GUIDED).result
    p.setpoint(v.state.north_m, v.state.east_m, -6.0)
    p.run(15.0, until=lambda: abs(p.altitude_m - 6.0) < 0.1)
    p.run(2.0)
    # A20: LAND from 6 m.
    p.mark("a20")
    p.marks["a20_ack"] = p.command(M.MAV_CMD_NAV_LAND).result
    p.run(1.0)
    p.marks["hb_land"] = p.heartbeats()[-1][1]
    p.run(40.0, until=lambda: not v.armed)
    p.mark("a20_disarmed")
    p.run(1.5)
    return p


def test_a01_nothing_but_heartbeat_until_asked() -> None:
    assert set(AP["a01a_unrequested_streams_5s"]) == {"HEARTBEAT", "STATUSTEXT"}
    p = ardupilot_flight()
    assert {m.get_type() for _, m in p.got(until_s=p.marks["boot_5s"])} == {
        "HEARTBEAT", "STATUSTEXT"}


def test_a02_stream_requests_accepted_no_local_position_before_the_origin() -> None:
    """Equivalent: the mock sends LOCAL_POSITION_NED once EKF3 fuses GPS (its source), the
    real probe saw none before the origin, after its window; the mock's GPS_RAW_INT and
    SYS_STATUS come at the asked rates, HOME_POSITION and GPS_GLOBAL_ORIGIN once, when the
    origin is set (the real window caught them)."""
    real = AP["a01b_streams_after_set_interval"]
    p = ardupilot_flight()
    assert [result_name(r) for r in p.marks["a02_acks"]] == list(real["acks"].values())
    t0, t1 = p.marks["a02"], p.marks["a02_end"]
    assert p.got("LOCAL_POSITION_NED", until_s=p.vehicle.startup.origin_s) == []
    for mtype in ("GLOBAL_POSITION_INT", "EXTENDED_SYS_STATE", "SYS_STATUS", "GPS_RAW_INT",
                  "POSITION_TARGET_LOCAL_NED", "HEARTBEAT"):
        assert close(p.rate_hz(mtype, t0 + 0.005, t1 + 0.005), real["rates_3s"][mtype]), mtype
    announced = p.got(since_s=p.vehicle.startup.origin_s - DT_S, until_s=p.vehicle.startup.
                      origin_s + 0.05)
    assert {"HOME_POSITION", "GPS_GLOBAL_ORIGIN"} <= {m.get_type() for _, m in announced}


def test_a03_local_position_at_50_hz() -> None:
    real = AP["a16_set_message_interval_lpn_50hz"]
    p = ardupilot_flight()
    t = p.marks["a03"]
    assert result_name(p.marks["a03_ack"]) == real["ack_50hz"]
    assert close(p.rate_hz("LOCAL_POSITION_NED", t + 0.005, t + 1.005), real["achieved_hz"])


def test_a04_heartbeat_per_phase() -> None:
    p = ardupilot_flight()
    boot = p.heartbeats()[0][1]
    assert hb_fields(boot) == real_hb(AP["a11a_heartbeat_disarmed"])
    assert hb_fields(p.marks["hb_guided_flying"]) == real_hb(AP["a11b_heartbeat_guided_flying"])
    assert hb_fields(p.marks["hb_land"]) == real_hb(AP["a11c_heartbeat_land"])
    # Armed on the ground: STANDBY (land_complete), as heartbeat_log's 217/3.
    armed_on_ground = next(m for _, m in p.heartbeats(p.marks["a10"])
                           if m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert (armed_on_ground.base_mode, armed_on_ground.system_status) == (217, 3)


def test_a05_guided_at_boot() -> None:
    real = AP["a02a_guided_at_boot"]
    p = ardupilot_flight()
    assert result_name(p.marks["a05_ack"]) == real["ack"]
    t = p.marks["a05"]
    [(seen, hb)] = p.heartbeats(t)[:1]
    assert seen - t <= 0.02  # at once
    assert (hb.custom_mode, hb.base_mode) == (GUIDED, 89)


def test_a06_arming_at_boot_refused_until_the_pre_arm_checks_pass() -> None:
    real = AP["a03_arm_at_boot"]
    p = ardupilot_flight()
    assert result_name(p.marks["a06_ack"]) == real["ack"]
    t = p.marks["a06"]
    said = [s.removeprefix("[2] ") for s in real["statustext"]]
    assert p.texts(since_s=t, until_s=t + 0.3) == said
    assert close(p.marks["ready_s"], AP["ready"]["since_connect_s"])
    # The real periodic report on the way ("PreArm: Need Position Estimate" at 27.2 s).
    assert "PreArm: Need Position Estimate" in p.texts(until_s=p.marks["ready_s"])


def test_a06_the_start_up_texts_at_their_real_times() -> None:
    """The cold boot's STATUSTEXTs (the arming refused at 6.7 s among them), in the real order
    and within the tolerance of their time."""
    real = [(t, text) for t, _severity, text in AP["all_statustext"] if t < 39.0]
    p = ardupilot_flight()
    mock = [(t, m.text) for t, m in p.got("STATUSTEXT", until_s=39.0)]
    elevation = f"{p.vehicle.home_geodetic().alt_amsl_m:.0f}"
    assert [text for _, text in mock] == [
        t.replace("500", elevation) if t.startswith("Field") else t for _, t in real]
    assert all(close(tm, tr) for (tm, _), (tr, _) in zip(mock, real, strict=True))


def test_a07_takeoff_disarmed_fails_silently() -> None:
    real = AP["a04a_takeoff_disarmed"]
    p = ardupilot_flight()
    assert result_name(p.marks["a07_ack"]) == real["ack"]
    t = p.marks["a07"]
    assert p.texts(since_s=t, until_s=t + 0.5) == real["statustext"]


def test_a08_takeoff_armed_and_landed() -> None:
    real = AP["a04b_takeoff_armed_landed"]
    p = ardupilot_flight()
    assert result_name(p.marks["a08_ack"]) == real["ack"]
    assert close(p.marks["a08_climb_s"], real["climb_s"])
    states = p.landed_states(p.marks["a08"])
    takeoff = next(t for t, s in states if s == "TAKEOFF")
    in_air = next(t for t, s in states if s == "IN_AIR")
    assert close(in_air - takeoff, 5.0)  # the real TAKEOFF state (a15): 5 s


def test_a09_takeoff_while_flying_fails_silently() -> None:
    real = AP["a04c_takeoff_while_flying"]
    p = ardupilot_flight()
    assert result_name(p.marks["a09_ack"]) == real["ack"]
    t = p.marks["a09"]
    assert p.texts(since_s=t, until_s=t + 0.5) == real["statustext"]
    assert p.marks["a09_z"] == pytest.approx(real["z_after_1s"], abs=0.1)


def test_a10_position_target_while_landed_in_guided() -> None:
    real = AP["a05_position_target_while_landed"]
    p = ardupilot_flight()
    assert [result_name(p.marks["a10_arm"])] == real["arm_acks"]
    assert p.marks["a10_climbed_m"] == real["climbed_m"]
    assert p.marks["a10_armed_6s"] is real["armed_after_6s"]
    assert close(p.marks["a10_disarmed"] - p.marks["a10"], real["auto_disarm_after_arm_s"])
    t = p.marks["a10"]
    assert p.texts(since_s=t, until_s=p.marks["a10_disarmed"] + 0.1) == [
        s.removeprefix("[6] ") for s in real["statustext"]]


def test_a11_position_target_and_its_echo() -> None:
    real = AP["a06_position_target_and_echo"]
    p = ardupilot_flight()
    assert close(p.marks["a11_s"], real["move_10m_s"])
    t0, t1 = p.marks["a11_echo"], p.marks["a11_echo_end"]
    for mtype, hz in real["echo_rates_hz"].items():
        assert close(p.rate_hz(mtype, t0 + 0.005, t1 + 0.005), hz), mtype
    _, local = p.got("POSITION_TARGET_LOCAL_NED", since_s=t0)[0]
    assert (local.coordinate_frame, local.type_mask) == (real["pt_local"]["frame"],
                                                         real["pt_local"]["type_mask"])
    _, glob = p.got("POSITION_TARGET_GLOBAL_INT", since_s=t0)[0]
    assert (glob.coordinate_frame, glob.type_mask) == (real["pt_global"]["frame"],
                                                       real["pt_global"]["type_mask"])
    home_alt_m = p.vehicle.home_geodetic().alt_amsl_m
    assert glob.alt == pytest.approx(home_alt_m + 6.0, abs=0.05)  # AMSL, as 500.1 + 6


def test_a12_velocity_target_then_silence() -> None:
    real = AP["a07_velocity_then_silence"]
    p = ardupilot_flight()
    assert close(p.marks["a12_stop_s"], real["stopped_below_0.3_after_s"])
    assert close(p.marks["a12_drift_m"], real["drift_after_last_sp_m"])
    assert CopterMode(p.marks["a12_mode"]).name == real["mode"]


def test_a13_unknown_parameter_read_is_silence() -> None:
    p = Probe(Personality.ARDUPILOT)
    since = p.run(0.1)
    p.send(M.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PRM", -1))
    p.run(3.0)
    assert p.got("PARAM_VALUE", since_s=since) == [] == AP["a08_param_read_unknown"]["replies"]


def test_a14_parameter_read_and_set_of_the_same_value() -> None:
    """Equivalent: the count is the mock's few parameters, not ArduPilot's 1354."""
    real = AP["a13_param_set_same_value"]["echoes"]
    p = Probe(Personality.ARDUPILOT)
    since = p.run(0.1)
    p.send(M.MAVLink_param_set_message(1, 1, b"GUID_TIMEOUT", 3.0, 9))
    p.run(0.2)
    echoes = [m for _, m in p.got("PARAM_VALUE", since_s=since)]
    assert [(m.param_id, m.param_value, m.param_type, m.param_index) for m in echoes] == [
        (e["param_id"], e["value"], e["type"], e["index"]) for e in real]


def test_a15_unsupported_command_ack_fields() -> None:
    real = AP["a09_unsupported_command_31000"]
    ack = Probe(Personality.ARDUPILOT).command(31000)
    assert result_name(ack.result) == real["ack"]
    assert [ack.target_system, ack.target_component] == real["ack_target"]


def test_a16_origin_and_home_asked_before_the_ekf_origin() -> None:
    p = ardupilot_flight()
    assert [result_name(r) for r in p.marks["a16_acks"]] == [
        AP["a14a_request_GPS_GLOBAL_ORIGIN_boot"]["ack"],
        AP["a14b_request_HOME_POSITION_boot"]["ack"]]
    t = p.marks["a16"]
    assert p.got("GPS_GLOBAL_ORIGIN", since_s=t, until_s=t + 3.0) == []
    assert p.got("HOME_POSITION", since_s=t, until_s=t + 3.0) == []


def test_a17_requests_after_the_ekf_origin() -> None:
    """Equivalent: the capabilities lack FTP and the like, as on PX4; the version is 4.7.0."""
    p = ardupilot_flight()
    assert [result_name(r) for r in p.marks["a17_acks"]] == ["ACCEPTED"] * 3
    t = p.marks["a17"]
    got = {m.get_type(): m for _, m in p.got(since_s=t, until_s=t + 0.1)}
    origin = got["GPS_GLOBAL_ORIGIN"]
    assert (origin.latitude, origin.longitude) == (round(p.vehicle.origin.lat_deg * 1e7),
                                                   round(p.vehicle.origin.lon_deg * 1e7))
    assert got["HOME_POSITION"].x == 0.0
    assert got["AUTOPILOT_VERSION"].flight_sw_version == AP["a14c_request_AUTOPILOT_VERSION"][
        "fields"]["flight_sw_version"]


@pytest.mark.parametrize("mode", ["BRAKE", "LOITER"])
def test_a18_another_ground_station_changes_the_mode(mode: str) -> None:
    """Exact but for LOITER's sink in its first second: 1.2 m on the mock (PILOT_SPEED_DN at
    PILOT_ACCEL_Z from the start) where the real copter, lagging its target, sank 0.6 m."""
    real = AP["a12_mode_change_by_other_gcs"][mode]
    p = ardupilot_flight()
    t = p.marks[f"a18_{mode}"]
    assert [result_name(p.marks[f"a18_{mode}_gcs2_ack"])] == real["gcs2_ack"]
    seen = next(s for s, m in p.heartbeats(t) if CopterMode(m.custom_mode).name == mode)
    assert seen - t <= real["seen_after_s"] + DT_S
    acks = [m for _, m in p.got("COMMAND_ACK", since_s=t, until_s=t + real["observed_s"])]
    assert acks == real["acks_on_companion_link"]
    assert p.texts(since_s=t, until_s=t + real["observed_s"]) == real["statustext_companion"]
    assert p.marks[f"a18_{mode}_moved_m"] == pytest.approx(real["moved_north_m"], abs=0.1)
    dz = p.marks[f"a18_{mode}_dz_m"]
    if mode == "BRAKE":
        assert dz == pytest.approx(real["z_change_m"], abs=0.05)
    else:
        assert real["z_change_m"] > 0.3
        assert dz > 0.3  # it sinks (no RC throttle)


def test_a19_companion_takes_guided_back() -> None:
    real = AP["a12_mode_change_by_other_gcs"]
    p = ardupilot_flight()
    assert result_name(p.marks["a19_ack"]) == real["companion_regains_guided_ack"]
    t = p.marks["a19"]
    seen, hb = p.heartbeats(t)[0]
    assert seen - t <= DT_S
    assert CopterMode(hb.custom_mode).name == real["mode_after_regain"]


def test_a20_land_from_6_m() -> None:
    real = AP["a10_after_landing"]
    p = ardupilot_flight()
    t = p.marks["a20"]
    assert result_name(p.marks["a20_ack"]) == AP["a10a_land_ack"]["ack"]
    [(ground_s, _)] = [s for s in p.landed_states(t) if s[1] == "ON_GROUND"]
    assert close(ground_s - t, real["land_cmd_to_on_ground_s"])
    assert close(p.marks["a20_disarmed"] - landed_s(p, t), real["on_ground_to_disarm_s"])
    assert p.vehicle.mode_name() == real["mode_after_disarm"]
    assert hb_fields(p.heartbeats(p.marks["a20_disarmed"])[-1][1]) == real_hb(
        real["hb_after_disarm"])
    assert "Disarming motors" in p.texts(since_s=t)


def test_a21_landed_state_sequence() -> None:
    real = [s for _, s in AP["a15_landed_state_log"]]
    p = ardupilot_flight()
    states = [s for _, s in p.landed_states(p.marks["a08"] - 0.5)]
    assert states == real
