"""pymavlink's mavutil (blocking, in a worker thread) flies the ArduPilot personality over TCP."""

from __future__ import annotations

import asyncio
import time

import pytest
from pymavlink import mavutil

from sim_vehicle.server import MockVehicleServer
from sim_vehicle.vehicle import CopterMode, Personality, Vehicle

pytestmark = [pytest.mark.integration, pytest.mark.client]

SPEED = 5.0
POSITION_ONLY = 0b0000_1101_1111_1000  # ignore velocity, acceleration, yaw rate


def _wait_local(master, predicate, timeout_s: float):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = master.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1.0)
        if msg is not None and predicate(msg):
            return msg
    raise AssertionError("LOCAL_POSITION_NED condition not met in time")


def _ack(master, command: int) -> int:
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        msg = master.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0)
        if msg is not None and msg.command == command:
            return msg.result
    raise AssertionError(f"no COMMAND_ACK for {command}")


def _fly(url: str) -> dict[str, object]:
    master = mavutil.mavlink_connection(url, source_system=255, source_component=190)
    try:
        heartbeat = master.wait_heartbeat(timeout=5)
        assert heartbeat is not None
        assert heartbeat.autopilot == mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        # ArduPilot streams nothing but HEARTBEAT until asked (as MAVProxy asks).
        master.mav.request_data_stream_send(master.target_system, master.target_component,
                                            mavutil.mavlink.MAV_DATA_STREAM_ALL, 10, 1)

        master.mav.command_long_send(master.target_system, master.target_component,
                                     mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 8)
        refused_before_guided = _ack(master, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF)

        master.set_mode("GUIDED")
        master.arducopter_arm()
        master.motors_armed_wait()
        master.mav.command_long_send(master.target_system, master.target_component,
                                     mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 8)
        takeoff = _ack(master, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF)
        _wait_local(master, lambda m: m.z < -7.6, 15.0)

        master.mav.set_position_target_local_ned_send(
            0, master.target_system, master.target_component, mavutil.mavlink.MAV_FRAME_LOCAL_NED,
            POSITION_ONLY, 15.0, 10.0, -8.0, 0, 0, 0, 0, 0, 0, 0, 0)
        # Position targets persist: one message is enough.
        arrived = _wait_local(
            master, lambda m: abs(m.x - 15.0) < 0.5 and abs(m.y - 10.0) < 0.5, 20.0)
        target = master.recv_match(type="POSITION_TARGET_LOCAL_NED", blocking=True, timeout=3)
        return {"refused": refused_before_guided, "takeoff": takeoff, "arrived": arrived,
                "mode": master.flightmode, "target": target}
    finally:
        master.close()


@pytest.mark.asyncio
async def test_mavutil_guided_takeoff_and_position_target() -> None:
    vehicle = Vehicle(Personality.ARDUPILOT, startup_s=0.0, system_id=1)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        result = await asyncio.wait_for(asyncio.to_thread(_fly, server.client_url(0)), 60)
    assert result["refused"] == mavutil.mavlink.MAV_RESULT_FAILED
    assert result["takeoff"] == mavutil.mavlink.MAV_RESULT_ACCEPTED
    assert result["mode"] == "GUIDED"
    assert vehicle.mode == CopterMode.GUIDED
    target = result["target"]
    assert target is not None
    assert (target.x, target.y, target.z) == (15.0, 10.0, -8.0)
