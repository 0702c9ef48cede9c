"""Delay, reordering and corruption over real loopback UDP, seen by a pymavlink-codec client.

The client timestamps every datagram as it arrives (an event-loop reader, not polling) and
decodes it with pymavlink's generated codec, so these tests measure what a ground station
would receive, not what the server believes it sent.
"""

from __future__ import annotations

import asyncio
import itertools
import socket
import statistics
from dataclasses import dataclass
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle.server import Faults, MockVehicleServer
from sim_vehicle.vehicle import Personality, Vehicle

pytestmark = pytest.mark.integration

SPEED = 4.0
STREAM_HZ = 50.0  # sim
TIMED_STREAMS = (  # messages that carry time_boot_ms
    mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
)


@dataclass(slots=True)
class Arrival:
    sim_s: float  # the server's sim clock when the datagram reached the client
    msg: Any


class TimestampingClient:
    """A UDP ground station on port 0 that records each decoded message with its arrival time."""

    def __init__(self, server: MockVehicleServer) -> None:
        self.server = server
        self.address = server.address(0)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self.arrivals: list[Arrival] = []
        self.bad_crc = 0
        self.datagrams = 0
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(self.sock.fileno(), self._readable)

    def _readable(self) -> None:
        while True:
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                return
            now_s = self.server.now_s()
            self.datagrams += 1
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_type() == "BAD_DATA":
                    if "CRC" in msg.reason:
                        self.bad_crc += 1
                    continue
                self.arrivals.append(Arrival(now_s, msg))

    def send(self, msg: Any) -> None:
        self.sock.sendto(msg.pack(self.mav), self.address)

    def fast_streams(self) -> None:
        """Be heard (so the server learns this peer) and ask for 50 Hz on the timed streams."""
        for msg_id in TIMED_STREAMS:
            self.send(mavlink.MAVLink_command_long_message(
                1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / STREAM_HZ,
                0, 0, 0, 0, 0))

    def close(self) -> None:
        self._loop.remove_reader(self.sock.fileno())
        self.sock.close()


async def _record(faults: Faults, wall_s: float, seed: int = 3) -> tuple[
        TimestampingClient, MockVehicleServer]:
    vehicle = Vehicle(Personality.PX4, startup_s=0.0)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED, faults=faults,
                                 seed=seed) as server:
        client = TimestampingClient(server)
        try:
            client.fast_streams()
            await asyncio.sleep(wall_s)
        finally:
            client.close()
    return client, server


def _latencies_s(client: TimestampingClient) -> list[float]:
    """Sim seconds from packing (time_boot_ms) to arrival, for the timed streams."""
    return [a.sim_s - a.msg.time_boot_ms / 1000.0 for a in client.arrivals
            if a.msg.get_msgId() in TIMED_STREAMS]


@pytest.mark.asyncio
async def test_delay_makes_frames_arrive_later_by_the_set_delay() -> None:
    baseline, _ = await _record(Faults(), 0.4)
    delayed, server = await _record(Faults(delay_ms=200.0), 0.6)
    base = _latencies_s(baseline)
    late = _latencies_s(delayed)
    assert len(base) > 50
    assert len(late) > 50
    # 200 ms of sim delay is 50 ms of wall time at speed 4; allow a few ms of loop jitter.
    assert statistics.median(base) < 0.02
    assert min(late) >= 0.2 - 0.002
    assert abs(statistics.median(late) - 0.2) < 0.03
    assert statistics.median(late) - statistics.median(base) == pytest.approx(0.2, abs=0.03)
    assert server.counters(0).frames_out >= len(late)


def _backward_steps(client: TimestampingClient) -> int:
    """How often a frame's MAVLink sequence number is behind the one before it (mod 256)."""
    seqs = [a.msg.get_seq() for a in client.arrivals]
    return sum(1 for prev, cur in itertools.pairwise(seqs)
               if 0 < (prev - cur) % 256 < 128)


@pytest.mark.asyncio
async def test_reordering_delivers_sequence_numbers_out_of_order() -> None:
    in_order, _ = await _record(Faults(), 0.4)
    shuffled, server = await _record(Faults(reorder_p=0.2), 0.6)
    assert len(in_order.arrivals) > 100
    assert len(shuffled.arrivals) > 100
    assert _backward_steps(in_order) == 0
    backward = _backward_steps(shuffled)
    # Each held-back frame arrives behind a later one; bursts of frames due in the same
    # step make overtaking near certain, so about reorder_p of the frames step backwards.
    assert 0.05 * len(shuffled.arrivals) < backward < 0.35 * len(shuffled.arrivals)
    # Reordering alone loses nothing: all but the few still in flight at close arrived.
    assert len(shuffled.arrivals) >= server.counters(0).frames_out - 10


@pytest.mark.asyncio
async def test_corruption_shows_as_bad_crc_at_the_set_rate() -> None:
    p = 0.2
    clean, _ = await _record(Faults(), 0.3)
    assert clean.bad_crc == 0
    assert clean.mav.total_receive_errors == 0
    noisy, server = await _record(Faults(corrupt_p=p), 1.0)
    counters = server.counters(0)
    n = noisy.datagrams  # one frame per datagram
    assert n > 400
    assert counters.corrupted_out / counters.frames_out == pytest.approx(p, abs=0.05)
    # Every corrupted frame is one error event in the client's codec...
    assert noisy.mav.total_receive_errors / n == pytest.approx(p, abs=0.06)
    # ...and most are bad CRCs; the rest hit the start marker, the length or the incompat
    # flags, which the codec reports as a bad prefix or bad flags instead.
    assert 0.5 * p < noisy.bad_crc / n <= p + 0.05
    assert noisy.bad_crc <= counters.corrupted_out


@pytest.mark.asyncio
async def test_close_cancels_frames_still_held_back_by_delay() -> None:
    loop = asyncio.get_running_loop()
    errors: list[dict[str, Any]] = []
    previous = loop.get_exception_handler()
    loop.set_exception_handler(lambda _loop, context: errors.append(context))
    try:
        client, _ = await _record(Faults(delay_ms=400.0, reorder_p=0.5), 0.2)
        await asyncio.sleep(0.3)  # past every held-back frame's due time (0.1-0.4 s wall)
    finally:
        loop.set_exception_handler(previous)
    assert errors == []  # no send on a closed transport
    assert client.arrivals  # frames did flow while the server was open
