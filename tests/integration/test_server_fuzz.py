"""Random and mutated frames at the PX4 port never crash the mock; a good client flies on."""

from __future__ import annotations

import asyncio
import math
import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle.server import MockVehicleServer
from sim_vehicle.vehicle import Personality, Px4Mode, Vehicle
from tests.integration.test_server_offboard_loss import RawClient

pytestmark = pytest.mark.integration

SPEED = 2.0
FRAMES = 100_000
FRAMES_PER_DATAGRAM = 50
TARGET = (4.0, 2.0, -3.0)


def _seed_frames(rng: np.random.Generator) -> list[bytes]:
    """Valid frames of many kinds, from a foreign system, to mutate."""
    mav = mavlink.MAVLink(None, srcSystem=42, srcComponent=1)
    msgs = [
        mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),
        mavlink.MAVLink_command_long_message(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0),
        mavlink.MAVLink_command_long_message(1, 1, 176, 0, 1, 4, 6, 0, 0, 0, 0),
        mavlink.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 5.0, 9),
        mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, 0, 100, 100, -50, 0, 0, 0, 0, 0, 0, 0, 0),
        mavlink.MAVLink_mission_request_list_message(1, 1, 0),
        mavlink.MAVLink_statustext_message(6, b"hello"),
        mavlink.MAVLink_timesync_message(0, 123),
    ]
    frames = []
    for _ in range(20):
        for msg in msgs:
            frames.append(bytes(msg.pack(mav)))
    return frames


def _fuzz_frames(rng: np.random.Generator, count: int) -> list[bytes]:
    seeds = _seed_frames(rng)
    out: list[bytes] = []
    kinds = rng.integers(0, 4, count)
    for kind in kinds:
        if kind == 0:  # pure noise after a v2 start byte
            n = int(rng.integers(1, 60))
            out.append(b"\xfd" + rng.integers(0, 256, n, dtype=np.uint8).tobytes())
        elif kind == 1:  # a valid frame with 1-3 bytes flipped (mostly bad CRC)
            buf = bytearray(seeds[int(rng.integers(len(seeds)))])
            for _ in range(int(rng.integers(1, 4))):
                i = int(rng.integers(10, len(buf)))
                buf[i] ^= int(rng.integers(1, 256))
            out.append(bytes(buf))
        elif kind == 2:  # a well-formed header with a message id no dialect has
            payload = rng.integers(0, 256, 8, dtype=np.uint8).tobytes()
            msgid = int(rng.integers(20000, 0xFFFFFF))
            header = bytes([0xFD, len(payload), 0, 0, 0, 42, 1,
                            msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16])
            out.append(header + payload + b"\x00\x00")
        else:  # truncated valid frame
            buf = seeds[int(rng.integers(len(seeds)))]
            out.append(buf[: int(rng.integers(1, len(buf)))])
    return out


@pytest.mark.asyncio
async def test_fuzz_does_not_crash_and_good_client_keeps_flying() -> None:
    rng = np.random.default_rng(5)
    vehicle = Vehicle(Personality.PX4, startup_s=0.0)
    frames = _fuzz_frames(rng, FRAMES)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        good = RawClient(server.address(0))
        stop = asyncio.Event()

        async def stream_setpoints() -> None:
            while not stop.is_set():
                good.setpoint(*TARGET)
                good.drain()
                await asyncio.sleep(0.05)

        streamer = asyncio.create_task(stream_setpoints(), name="good-client")
        fuzzer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        fuzzer.bind(("127.0.0.1", 0))
        try:
            good.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            await asyncio.sleep(1.5 / SPEED)
            good.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)
            await asyncio.sleep(0.1)
            assert vehicle.mode == Px4Mode.OFFBOARD
            assert vehicle.armed

            for i in range(0, FRAMES, FRAMES_PER_DATAGRAM):
                fuzzer.sendto(b"".join(frames[i : i + FRAMES_PER_DATAGRAM]), server.address(0))
                await asyncio.sleep(0)  # let the server read, as a paced attacker would

            # Wait for arrival, or for the vehicle leaving OFFBOARD, which fails at once below.
            settled = asyncio.Event()
            server.add_step_hook(
                lambda _now_s: settled.set()
                if math.dist(vehicle.position_ned, TARGET) < 0.3
                or vehicle.mode != Px4Mode.OFFBOARD else None)
            await asyncio.wait_for(settled.wait(), 20.0)
            assert vehicle.mode == Px4Mode.OFFBOARD, vehicle.events
            counters = server.counters(0)
            rejected = (counters.bad_crc + counters.unknown_msg + counters.malformed
                        + counters.garbage_bytes_events)
            # Truncated frames swallow their successors, so not every frame is its own event.
            assert rejected > FRAMES // 3
            assert counters.bad_crc > 1000
            assert counters.unknown_msg > 1000
            assert vehicle.mode == Px4Mode.OFFBOARD
            assert vehicle.armed
            # Foreign-system commands inside the noise were ignored, not obeyed.
            assert vehicle.params["COM_OF_LOSS_T"] == 1.0
        finally:
            stop.set()
            await streamer
            fuzzer.close()
            good.close()
