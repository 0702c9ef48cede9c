"""Benchmarks of the mock vehicle server: ``run() -> [(name, value, unit)]``.

- time from ``MockVehicleServer.start()`` to the first HEARTBEAT at a UDP client;
- how many PX4 vehicles one process holds in real time (speed 1) with LOCAL_POSITION_NED,
  GLOBAL_POSITION_INT and ATTITUDE each at 50 Hz: the largest fleet whose delivered rate
  stays within 5 % of the demanded one over a 2 s window.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle.server import MockVehicleServer
from sim_vehicle.vehicle import Personality, Vehicle

TELEMETRY_HZ = 50.0
STREAMS = (
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink.MAVLINK_MSG_ID_ATTITUDE,
)


def _client_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    return sock


async def _first_heartbeat_s() -> float:
    sock = _client_socket()
    loop = asyncio.get_running_loop()
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    try:
        t0 = time.perf_counter()
        server = MockVehicleServer([Vehicle(Personality.PX4)], ports=0,
                                   remote_ports=[sock.getsockname()[1]])
        await server.start()
        try:
            while True:
                data = await loop.sock_recv(sock, 65536)
                if any(m.get_type() == "HEARTBEAT" for m in parser.parse_buffer(data) or []):
                    return time.perf_counter() - t0
        finally:
            await server.close()
    finally:
        sock.close()


async def _holds_real_time(count: int, window_s: float = 2.0) -> bool:
    sock = _client_socket()
    loop = asyncio.get_running_loop()
    port = sock.getsockname()[1]
    vehicles = [Vehicle(Personality.PX4, system_id=i + 1) for i in range(count)]
    server = MockVehicleServer(vehicles, ports=0, remote_ports=[port] * count)
    await server.start()
    try:
        for i in range(count):
            for msg_id in STREAMS:
                server.set_message_interval(i, msg_id, 1.0 / TELEMETRY_HZ)
        await asyncio.sleep(0.3)  # settle
        start = sum(server.counters(i).frames_out for i in range(count))
        t0 = loop.time()
        end = t0 + window_s
        while loop.time() < end:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(loop.sock_recv(sock, 65536), 0.05)
        sent = sum(server.counters(i).frames_out for i in range(count)) - start
        elapsed = loop.time() - t0
        demanded = count * TELEMETRY_HZ * len(STREAMS) * elapsed
        return sent >= 0.95 * demanded
    finally:
        await server.close()
        sock.close()


async def _run() -> list[tuple[str, str, str]]:
    first_hb_s = min([await _first_heartbeat_s() for _ in range(3)])
    best = 0
    count = 1
    while count <= 512 and await _holds_real_time(count):
        best = count
        count *= 2
    # Refine between best and 2 * best.
    lo, hi = best, count
    while hi - lo > max(1, lo // 8):
        mid = (lo + hi) // 2
        if await _holds_real_time(mid):
            lo = mid
        else:
            hi = mid
    return [
        ("sim_vehicle start to first heartbeat", f"{first_hb_s * 1000:.1f}", "ms"),
        ("sim_vehicle vehicles in real time, 3 streams at 50 Hz each", str(lo), "vehicles"),
    ]


def run() -> list[tuple[str, str, str]]:
    return asyncio.run(_run())


if __name__ == "__main__":
    for name, value, unit in run():
        print(f"{name}: {value} {unit}")
