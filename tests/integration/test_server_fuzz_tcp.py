"""Random and mutated bytes on ArduPilot's TCP port never crash the mock; a good client is served.

Several hostile connections at once (none of them reads what the server sends) write noise,
mutated frames, unknown message ids, truncated frames and bare start markers, and some hang
up mid-frame; meanwhile a well-behaved TCP client with pymavlink's codec keeps receiving
heartbeats on time and its command is still acknowledged.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle.server import MockVehicleServer
from sim_vehicle.vehicle import Personality, Vehicle
from tests.integration.test_server_fuzz import _fuzz_frames

pytestmark = pytest.mark.integration

SPEED = 4.0
FRAMES = 100_000
FUZZERS = 4
CHUNK = 64  # frames per write
PACE_WALL_S = 0.002  # between writes of one fuzzer: the fuzz lasts several sim seconds
OTHER_SYSTEM = 9  # intact frames addressed to a vehicle that is not this one


class GoodTcpClient:
    """A ground station on one TCP connection, decoding every byte with pymavlink's codec."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                 server: MockVehicleServer) -> None:
        self.reader = reader
        self.writer = writer
        self.server = server
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self.heartbeats_sim_s: list[float] = []
        self.acks: list[Any] = []
        self.acked = asyncio.Event()
        self.bad = 0
        self.task = asyncio.create_task(self._read(), name="good-tcp-client")

    async def _read(self) -> None:
        while data := await self.reader.read(65536):
            for msg in self.mav.parse_buffer(data) or []:
                kind = msg.get_type()
                if kind == "BAD_DATA":
                    self.bad += 1
                elif kind == "HEARTBEAT":
                    self.heartbeats_sim_s.append(self.server.now_s())
                elif kind == "COMMAND_ACK":
                    self.acks.append(msg)
                    self.acked.set()

    def send(self, msg: Any) -> None:
        self.writer.write(msg.pack(self.mav))

    async def close(self) -> None:
        self.task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await self.task
        self.writer.close()
        with contextlib.suppress(ConnectionError):
            await self.writer.wait_closed()


def _foreign_frames() -> bytes:
    """Valid commands and writes from another ground station, all for another vehicle."""
    mav = mavlink.MAVLink(None, srcSystem=42, srcComponent=190)
    msgs = [
        mavlink.MAVLink_command_long_message(
            OTHER_SYSTEM, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196, 0, 0, 0, 0, 0),
        mavlink.MAVLink_param_set_message(OTHER_SYSTEM, 1, b"GUID_TIMEOUT", 99.0, 9),
        mavlink.MAVLink_set_mode_message(OTHER_SYSTEM, 1, 4),
    ]
    return b"".join(bytes(m.pack(mav)) for m in msgs)


def _hostile_chunks(rng: np.random.Generator) -> list[bytes]:
    frames = _fuzz_frames(rng, FRAMES)
    chunks = [b"".join(frames[i : i + CHUNK]) for i in range(0, FRAMES, CHUNK)]
    chunks += [_foreign_frames()] * 50
    # Plain noise, runs of start markers (each promises a frame), and v1 frames' marker.
    chunks += [rng.integers(0, 256, 4096, dtype=np.uint8).tobytes() for _ in range(50)]
    chunks += [b"\xfd" * 2048, b"\xfe" * 2048, b"\xfd\xff" * 1024]
    order = rng.permutation(len(chunks))
    return [chunks[int(i)] for i in order]


async def _fuzz(address: tuple[str, int], chunks: list[bytes], rng: np.random.Generator) -> int:
    """Write chunks over connections that sometimes hang up mid-frame; return bytes written."""
    written = 0
    writer: asyncio.StreamWriter | None = None
    try:
        for chunk in chunks:
            if writer is None:
                _reader, writer = await asyncio.open_connection(*address)
            if float(rng.random()) < 0.02:  # half a chunk, then hang up abruptly
                writer.write(chunk[: len(chunk) // 2])
                writer.transport.abort()
                writer = None
                continue
            writer.write(chunk)
            written += len(chunk)
            await writer.drain()
            await asyncio.sleep(PACE_WALL_S)
    finally:
        if writer is not None:
            writer.close()
            with contextlib.suppress(ConnectionError):
                await writer.wait_closed()
    return written


@pytest.mark.asyncio
async def test_tcp_fuzz_never_crashes_and_good_client_keeps_heartbeats() -> None:
    rng = np.random.default_rng(11)
    chunks = _hostile_chunks(rng)
    vehicle = Vehicle(Personality.ARDUPILOT, startup_s=0.0, params={"DISARM_DELAY": 0})
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        address = server.address(0)
        good = GoodTcpClient(*await asyncio.open_connection(*address), server)
        try:
            await asyncio.sleep(0.3)
            assert good.heartbeats_sim_s, "no heartbeat before the fuzz"
            start_s = server.now_s()
            parts = [chunks[i::FUZZERS] for i in range(FUZZERS)]
            written = await asyncio.wait_for(asyncio.gather(*(
                _fuzz(address, part, np.random.default_rng(100 + i))
                for i, part in enumerate(parts))), 3.5)
            await asyncio.sleep(0.3)  # let the server finish reading
            end_s = server.now_s()
            assert sum(written) > 1_000_000

            # The server loop is alive and its counters rose.
            assert server._task is not None
            assert not server._task.done()
            counters = server.counters(0)
            assert counters.bad_crc > 1000
            assert counters.unknown_msg > 1000
            assert counters.garbage_bytes_events > 100
            # Intact commands for another vehicle inside the noise were seen and not obeyed.
            assert counters.not_for_us >= 50
            assert vehicle.params["GUID_TIMEOUT"] == 3.0
            assert not vehicle.armed

            # The good client got every 1 Hz heartbeat during the fuzz, with no gap.
            during = [t for t in good.heartbeats_sim_s if start_s <= t <= end_s]
            assert end_s - start_s > 4.0
            assert len(during) >= int(end_s - start_s) - 1
            stamps = [start_s, *during, end_s]
            assert max(b - a for a, b in itertools.pairwise(stamps)) < 1.6
            assert good.bad == 0

            # And it can still command the vehicle.
            good.send(mavlink.MAVLink_command_long_message(
                1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
            await asyncio.wait_for(good.acked.wait(), 2.0)
            assert good.acks[0].result == mavlink.MAV_RESULT_ACCEPTED
        finally:
            await good.close()
