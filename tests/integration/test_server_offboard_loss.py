"""PX4 offboard loss over real UDP: setpoints stop, COM_OBL_RC_ACT runs after COM_OF_LOSS_T.
(The default, 0 Position, with no RC to fly it: tests/wire/test_conformance.py, P20.)"""

from __future__ import annotations

import asyncio
import socket
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle.server import MockVehicleServer
from sim_vehicle.vehicle import Personality, Px4Mode, Vehicle

pytestmark = pytest.mark.integration

SPEED = 4.0
POSITION_ONLY = 0b0000_1101_1111_1000


class RawClient:
    """A bare MAVLink 2 ground station on a UDP socket bound to port 0."""

    def __init__(self, address: tuple[str, int]) -> None:
        self.address = address
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.address)

    def command(self, command: int, *params: float) -> None:
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self.send(mavlink.MAVLink_command_long_message(1, 1, command, 0, *p))

    def setpoint(self, north_m: float, east_m: float, down_m: float) -> None:
        self.send(mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY, north_m, east_m, down_m,
            0, 0, 0, 0, 0, 0, 0, 0))

    def drain(self) -> list:
        msgs = []
        while True:
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                return msgs
            msgs += self.mav.parse_buffer(data) or []

    def close(self) -> None:
        self.sock.close()


async def _wait(server: MockVehicleServer, predicate, timeout_s: float) -> None:
    """Wait for predicate, checked after every physics step through the server's step hook."""
    done = asyncio.Event()
    server.add_step_hook(lambda _now_s: done.set() if predicate() else None)
    async with asyncio.timeout(timeout_s):
        await done.wait()


@pytest.mark.asyncio
@pytest.mark.parametrize(("action", "expected"), [(4, Px4Mode.AUTO_LAND), (5, Px4Mode.AUTO_LOITER),
                                                  (3, Px4Mode.AUTO_RTL)])
async def test_offboard_loss_triggers_configured_action(action: int, expected: Px4Mode) -> None:
    vehicle = Vehicle(Personality.PX4, startup_s=0.0,
                      params={"COM_OBL_RC_ACT": action, "COM_OF_LOSS_T": 1.0})
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        client = RawClient(server.address(0))
        try:
            client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 1e6)  # be heard first
            client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            client.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, float("nan"))
            await _wait(server, lambda: vehicle.altitude_m > 2.0, 10.0)

            # Armed, OFFBOARD is taken only when it can run: no setpoint yet, refused (and,
            # PX4 reporting through events, without a STATUSTEXT).
            client.drain()  # the telemetry so far (PX4's rates fill a socket in seconds)
            client.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)
            await asyncio.sleep(0.1)
            got = client.drain()
            [ack] = [m for m in got if m.get_type() == "COMMAND_ACK"
                     and m.command == mavlink.MAV_CMD_DO_SET_MODE]
            assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            assert not [m for m in got if m.get_type() == "STATUSTEXT"]
            assert vehicle.mode != Px4Mode.OFFBOARD

            start_s = server.now_s()
            while server.now_s() - start_s < 1.5:
                client.setpoint(3.0, 0.0, -3.0)
                await asyncio.sleep(0.1 / SPEED)  # 10 Hz sim
            client.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)
            await _wait(server, lambda: vehicle.mode == Px4Mode.OFFBOARD, 2.0)
            while server.now_s() - start_s < 3.0:
                client.setpoint(3.0, 0.0, -3.0)
                await asyncio.sleep(0.1 / SPEED)
            last_setpoint_s = vehicle.setpoint.received_s
            await _wait(server, lambda: vehicle.mode != Px4Mode.OFFBOARD, 3.0)
            switched_s = next(t for t, e in reversed(vehicle.events) if e.startswith("failsafe"))
            assert vehicle.mode == expected
            assert abs((switched_s - last_setpoint_s) - 1.0) <= 0.2
        finally:
            client.close()


@pytest.mark.asyncio
async def test_a_host_stall_pauses_sim_time_instead_of_failing_offboard() -> None:
    """The event loop blocked for 0.6 s wall (2.4 s of sim at speed 4, past COM_OF_LOSS_T)
    while the client streams from the same loop: the vehicle stays in OFFBOARD."""
    vehicle = Vehicle(Personality.PX4, startup_s=0.0, params={"COM_OF_LOSS_T": 1.0})
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        client = RawClient(server.address(0))
        try:
            client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            start_s = server.now_s()
            while server.now_s() - start_s < 1.5:
                client.setpoint(3.0, 0.0, -3.0)
                await asyncio.sleep(0.1 / SPEED)
            client.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)
            await _wait(server, lambda: vehicle.mode == Px4Mode.OFFBOARD, 2.0)

            time.sleep(0.6)  # noqa: ASYNC251 -- the stall under test: the whole loop descheduled
            stalled_s = server.now_s()
            for _ in range(10):
                client.setpoint(3.0, 0.0, -3.0)
                await asyncio.sleep(0.1 / SPEED)
            assert vehicle.mode == Px4Mode.OFFBOARD, vehicle.events
            assert server.clock.paused_wall_s >= 0.45
            assert stalled_s - start_s < 1.5 + 1.0  # sim did not jump the 2.4 s of the stall
        finally:
            client.close()
