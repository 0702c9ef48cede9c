"""Faults and signing over real loopback UDP."""

from __future__ import annotations

import asyncio
import os

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle.server import Faults, MockVehicleServer
from sim_vehicle.vehicle import Personality, Vehicle
from tests.integration.test_server_offboard_loss import RawClient

pytestmark = pytest.mark.integration

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


async def _collect(client: RawClient, wall_s: float) -> list:
    msgs: list = []
    loop = asyncio.get_running_loop()
    end = loop.time() + wall_s
    while loop.time() < end:
        await asyncio.sleep(0.02)
        msgs += client.drain()
    return msgs


@pytest.mark.asyncio
async def test_loss_silence_and_unacked_command() -> None:
    faults = Faults(loss_p=0.3, silent_start_s=2.0, silent_duration_s=2.0,
                    unacked_commands=frozenset({ARM}))
    vehicle = Vehicle(Personality.PX4, startup_s=0.0)
    async with MockVehicleServer([vehicle], ports=0, speed=4.0, faults=faults, seed=1) as server:
        client = RawClient(server.address(0))
        try:
            for _ in range(5):  # some are lost on the way in
                client.command(ARM, 1)
            msgs = await _collect(client, 0.4)  # until sim 1.6 s
            assert vehicle.armed
            assert not [m for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == ARM]
            await asyncio.sleep(max(0.0, 2.2 - server.now_s()) / 4.0)
            client.drain()  # what was sent before the silence began
            silent = await _collect(client, 0.35)  # sim ~2.2 .. 3.6 s
            assert silent == []
            counters = server.counters(0)
            assert counters.dropped_out > 0
            assert counters.acks_withheld >= 1
        finally:
            client.close()


@pytest.mark.asyncio
async def test_signing_rejects_unsigned_and_wrongly_signed_commands() -> None:
    key = os.urandom(32)
    vehicle = Vehicle(Personality.PX4, startup_s=0.0)
    async with MockVehicleServer([vehicle], ports=0, speed=4.0, signing_key=key) as server:
        client = RawClient(server.address(0))
        try:
            client.command(ARM, 1)  # unsigned
            client.mav.signing.secret_key = os.urandom(32)  # wrong key
            client.mav.signing.sign_outgoing = True
            client.mav.signing.timestamp = 1
            client.command(ARM, 1)
            await _collect(client, 0.2)
            assert not vehicle.armed
            assert server.counters(0).unsigned_rejected == 1
            assert server.counters(0).bad_signature == 1

            client.mav.signing.secret_key = key
            client.mav.signing.timestamp = 10**12
            client.command(ARM, 1)
            msgs = await _collect(client, 0.2)
            assert vehicle.armed
            acks = [m for m in msgs if m.get_type() == "COMMAND_ACK"]
            assert acks
            assert acks[0].result == mavlink.MAV_RESULT_ACCEPTED
        finally:
            client.close()


@pytest.mark.asyncio
async def test_commands_for_another_system_are_ignored() -> None:
    vehicle = Vehicle(Personality.PX4, startup_s=0.0, system_id=3)
    async with MockVehicleServer([vehicle], ports=0, speed=4.0) as server:
        client = RawClient(server.address(0))
        try:
            client.command(ARM, 1)  # RawClient targets system 1
            await _collect(client, 0.2)
            assert not vehicle.armed
            assert server.counters(0).not_for_us == 1
        finally:
            client.close()
