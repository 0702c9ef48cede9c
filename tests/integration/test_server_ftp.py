"""MAVLink FTP: every request is NAKed at once, so clients fall back instead of timing out."""

from __future__ import annotations

import asyncio
import struct

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.ftp import FtpAsync, FtpError, FtpResult
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle.server import MockVehicleServer
from sim_vehicle.vehicle import Personality, Vehicle
from tests.integration.test_server_offboard_loss import RawClient

pytestmark = pytest.mark.integration

# The FTP payload header as the MAVLink FTP service defines it (little-endian): seq_number,
# session, opcode, size, req_opcode, burst_complete, padding, offset; data from byte 12.
HEADER = struct.Struct("<HBBBBBBI")
OPEN_FILE_RO = 4
READ_FILE = 5
LIST_DIRECTORY = 3
RESET_SESSIONS = 2
NAK = 129
ERR_UNKNOWN_COMMAND = 7
ERR_FILE_NOT_FOUND = 10


def _request(client: RawClient, seq: int, opcode: int, data: bytes = b"", session: int = 0,
             target_system: int = 1) -> None:
    payload = HEADER.pack(seq, session, opcode, len(data), 0, 0, 0, 0) + data
    client.send(mavlink.MAVLink_file_transfer_protocol_message(
        0, target_system, 1, list(payload.ljust(251, b"\0"))))


async def _replies(client: RawClient, wall_s: float) -> list[tuple[int, ...]]:
    """(seq, session, opcode, size, req_opcode, data0) of every FTP frame seen in wall_s."""
    await asyncio.sleep(wall_s)
    out: list[tuple[int, ...]] = []
    for m in client.drain():
        if m.get_type() != "FILE_TRANSFER_PROTOCOL":
            continue
        assert (m.target_system, m.target_component) == (255, 190)  # back to the asker
        raw = bytes(m.payload)
        seq, session, opcode, size, req_opcode, _b, _p, _o = HEADER.unpack_from(raw)
        out.append((seq, session, opcode, size, req_opcode, raw[HEADER.size]))
    return out


@pytest.mark.asyncio
async def test_every_ftp_request_gets_a_nak_with_the_right_header() -> None:
    vehicles = [Vehicle(Personality.PX4, startup_s=0.0)]
    async with MockVehicleServer(vehicles, ports=0, speed=4.0) as server:
        client = RawClient(server.address(0))
        try:
            _request(client, 7, OPEN_FILE_RO, b"@PARAM/param.pck", session=3)
            assert await _replies(client, 0.15) == [(8, 3, NAK, 1, OPEN_FILE_RO,
                                                      ERR_FILE_NOT_FOUND)]
            # A resent request (same sequence number) gets the same answer again.
            _request(client, 7, OPEN_FILE_RO, b"@PARAM/param.pck", session=3)
            assert await _replies(client, 0.15) == [(8, 3, NAK, 1, OPEN_FILE_RO,
                                                      ERR_FILE_NOT_FOUND)]
            _request(client, 0xFFFF, LIST_DIRECTORY, b"/")  # the sequence number wraps
            _request(client, 9, READ_FILE, session=1)
            _request(client, 10, RESET_SESSIONS)
            _request(client, 11, 200)  # no such opcode
            assert await _replies(client, 0.15) == [
                (0, 0, NAK, 1, LIST_DIRECTORY, ERR_FILE_NOT_FOUND),
                (10, 1, NAK, 1, READ_FILE, ERR_UNKNOWN_COMMAND),
                (11, 0, NAK, 1, RESET_SESSIONS, ERR_UNKNOWN_COMMAND),
                (12, 0, NAK, 1, 200, ERR_UNKNOWN_COMMAND),
            ]
            # Answers are never answered, and requests for another system are not ours.
            _request(client, 20, NAK)
            _request(client, 21, OPEN_FILE_RO, b"/x", target_system=9)
            assert await _replies(client, 0.15) == []
            assert server.counters(0).ftp_naks == 6
            assert server.counters(0).not_for_us == 1
        finally:
            client.close()


@pytest.mark.asyncio
async def test_mavsdk_ftp_fails_fast_instead_of_timing_out() -> None:
    vehicles = [Vehicle(Personality.PX4, startup_s=0.0)]
    async with MockVehicleServer(vehicles, ports=0, speed=4.0) as server:
        host, port = server.address(0)
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpout://{host}:{port}")
            system = await mavsdk.first_autopilot(timeout_s=5.0)
            assert system is not None
            ftp = FtpAsync(system)
            loop = asyncio.get_running_loop()
            started = loop.time()
            with pytest.raises(FtpError) as err:
                await asyncio.wait_for(ftp.list_directory("/"), 3.0)
            assert err.value.result != FtpResult.TIMEOUT
            assert err.value.result == FtpResult.FILE_DOES_NOT_EXIST
            assert loop.time() - started < 1.0
            assert server.counters(0).ftp_naks >= 1
