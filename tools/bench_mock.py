"""Benchmarks of the mock vehicle server: ``run() -> [(name, value, unit)]``.

- time from ``MockVehicleServer.start()`` to the first HEARTBEAT at a UDP client;
- how many PX4 vehicles one process holds in real time (speed 1) with LOCAL_POSITION_NED,
  GLOBAL_POSITION_INT and ATTITUDE each at 50 Hz: the largest fleet whose rate stays within
  5 % of the demanded one over a 1.5 s window, counted two ways:

  * *sent*: frames the server handed to its sockets (its own ``frames_out`` counter);
  * *decoded*: frames of those three streams that a real client decoded. The client is a
    separate process (``python -m tools.bench_mock decode``) with one UDP socket on a free
    port that every vehicle sends to, decoding each datagram with pymavlink's codec, so
    kernel drops, a slow reader and malformed frames all count against the fleet.

Every trial measures both over the same window (the decoder bins frames by the monotonic
time it read them, a clock both processes share). The fleet sizes are searched by doubling,
then bisection; the machine's load average is reported too, since other work on a small
machine makes trials fail. The decoder process is ended whatever happens.
Run: ``python -m tools.bench_mock``.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import itertools
import json
import os
import selectors
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle.server import MockVehicleServer
from sim_vehicle.vehicle import Personality, Vehicle

TELEMETRY_HZ = 50.0
STREAMS = (
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink.MAVLINK_MSG_ID_ATTITUDE,
)
REAL_TIME_FRACTION = 0.95
SETTLE_S = 0.3
WINDOW_S = 1.5
LADDER_START = 16  # trials at 1, then 16, 32, 64, ...
MAX_FLEET = 256  # the search stops there; a pass there reads "at least"
SEARCH_BUDGET_S = 30.0  # no new trial starts after this: the whole bench stays under ~40 s
RCVBUF_BYTES = 1 << 22
PROJECT_ROOT = Path(__file__).resolve().parents[1]  # where `-m tools.bench_mock` resolves


def _client_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    return sock


# ---------------------------------------------------------------------- decoder process
def decode_main() -> None:
    """The client process: print its port, then decode every datagram as it is read.

    Each decoded frame of ``STREAMS`` is counted in the 1 ms bin of the monotonic time at
    which this process read it (the clock is shared with the parent on one machine). Each
    stdin line ``T0 T1 ... Tn`` is answered by one JSON line: the frames read in each
    interval [Tk, Tk+1). A frame the kernel dropped, or one read late because this process
    lagged, does not count in its interval. The process ends when stdin closes.
    """
    sock = _client_socket()
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    wanted = frozenset(STREAMS)
    bins: collections.Counter[int] = collections.Counter()
    print(sock.getsockname()[1], flush=True)
    sel = selectors.DefaultSelector()
    sel.register(sock, selectors.EVENT_READ)
    sel.register(sys.stdin, selectors.EVENT_READ)
    while True:
        for key, _ in sel.select():
            if key.fileobj is sock:
                for _ in range(256):  # a batch, then look at stdin again
                    try:
                        data = sock.recv(65536)
                    except BlockingIOError:
                        break
                    ms = int(time.monotonic() * 1000.0)
                    for msg in parser.parse_buffer(data) or []:
                        if msg.get_msgId() in wanted:
                            bins[ms] += 1
            else:
                line = sys.stdin.readline()
                if not line:
                    return
                edges = [int(float(t) * 1000.0) for t in line.split()]
                counts = [sum(n for ms, n in bins.items() if lo <= ms < hi)
                          for lo, hi in itertools.pairwise(edges)]
                for ms in [ms for ms in bins if ms < edges[-1]]:
                    del bins[ms]
                print(json.dumps(counts), flush=True)


class _Decoder:
    """The parent's handle on the decoder process."""

    def __init__(self, proc: asyncio.subprocess.Process, port: int) -> None:
        self.proc = proc
        self.port = port

    @classmethod
    async def start(cls) -> _Decoder:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "tools.bench_mock", "decode",
            stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE,
            cwd=PROJECT_ROOT)
        try:
            assert proc.stdout is not None
            line = await asyncio.wait_for(proc.stdout.readline(), 10.0)
            return cls(proc, int(line))
        except BaseException:
            await cls(proc, 0).stop()
            raise

    async def decoded(self, edges: list[float]) -> list[int]:
        """Frames of STREAMS this client read in each interval between the monotonic edges."""
        assert self.proc.stdin is not None
        assert self.proc.stdout is not None
        self.proc.stdin.write((" ".join(f"{t:.6f}" for t in edges) + "\n").encode())
        await self.proc.stdin.drain()
        line = await asyncio.wait_for(self.proc.stdout.readline(), 10.0)
        return [int(n) for n in json.loads(line)]

    async def stop(self) -> None:
        if self.proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.kill()
        await self.proc.wait()


# ---------------------------------------------------------------------- measurements
async def _first_heartbeat_s() -> float:
    sock = _client_socket()
    loop = asyncio.get_running_loop()
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    try:
        t0 = time.perf_counter()
        server = MockVehicleServer([Vehicle(Personality.PX4, startup_s=0.0)], ports=0,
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


@dataclass(frozen=True, slots=True)
class Trial:
    vehicles: int
    sent_fraction: float  # frames the server sent / frames demanded
    decoded_fraction: float  # frames of STREAMS the client decoded / frames demanded

    @property
    def sent_ok(self) -> bool:
        return self.sent_fraction >= REAL_TIME_FRACTION

    @property
    def decoded_ok(self) -> bool:
        return self.decoded_fraction >= REAL_TIME_FRACTION


def _sent(server: MockVehicleServer, count: int) -> int:
    """Frames of STREAMS the server has sent so far (the default 1-10 Hz streams stay on)."""
    return sum(server.counters(i).frames_out_by_msg[m] for i in range(count) for m in STREAMS)


async def _trial(decoder: _Decoder, count: int) -> Trial:
    vehicles = [Vehicle(Personality.PX4, startup_s=0.0, system_id=i % 255 + 1)
                for i in range(count)]
    server = MockVehicleServer(vehicles, ports=0, remote_ports=[decoder.port] * count)
    await server.start()
    loop = asyncio.get_running_loop()
    try:
        for i in range(count):
            for msg_id in STREAMS:
                server.set_message_interval(i, msg_id, 1.0 / TELEMETRY_HZ)
        await asyncio.sleep(SETTLE_S)
        sent0, t0 = _sent(server, count), loop.time()  # loop.time() is time.monotonic()
        await asyncio.sleep(WINDOW_S)
        sent1, t1 = _sent(server, count), loop.time()
        await asyncio.sleep(0.05)  # frames in flight at the window's end reach the decoder
        (decoded,) = await decoder.decoded([t0, t1])
    finally:
        await server.close()
    demand = count * TELEMETRY_HZ * len(STREAMS) * (t1 - t0)
    return Trial(count, (sent1 - sent0) / demand, decoded / demand)


async def _fleet(decoder: _Decoder) -> tuple[int, int, list[Trial]]:
    """Largest fleets held in real time, counted as sent and as decoded; every trial run.

    Other work on the machine can only make a trial fail, never pass, so a failed trial is
    run once more (best of two windows) and the answer is the largest fleet that passed: up
    the ladder until two rungs in a row fail, then bisect between the best pass and the
    failure above it.
    """
    trials: dict[int, Trial] = {}
    deadline = time.monotonic() + SEARCH_BUDGET_S

    def in_budget() -> bool:
        return time.monotonic() < deadline

    async def at(n: int) -> Trial:
        if n not in trials:
            t = await _trial(decoder, n)
            if not (t.sent_ok and t.decoded_ok) and in_budget():
                # A stall of the whole machine fails a window; the best of two decides.
                u = await _trial(decoder, n)
                t = Trial(n, max(t.sent_fraction, u.sent_fraction),
                          max(t.decoded_fraction, u.decoded_fraction))
            trials[n] = t
        return trials[n]

    def passes(t: Trial, how: str) -> bool:
        return t.sent_ok if how == "sent" else t.decoded_ok

    async def largest(how: str) -> int:
        best, failed_in_a_row, n = 0, 0, 1
        while n <= MAX_FLEET and failed_in_a_row < 2 and in_budget():
            if passes(await at(n), how):
                best, failed_in_a_row = n, 0
            else:
                failed_in_a_row += 1
            n = n * 2 if n >= LADDER_START else LADDER_START
        above = [m for m, t in trials.items() if m > best and not passes(t, how)]
        if not above:
            return best
        lo, hi = best, min(above)
        while hi - lo > max(1, lo // 8) and in_budget():
            mid = (lo + hi) // 2
            if passes(await at(mid), how):
                lo = mid
            else:
                hi = mid
        return max([lo, *(m for m, t in trials.items() if passes(t, how))])

    sent = await largest("sent")
    decoded = await largest("decoded")
    return sent, decoded, [trials[n] for n in sorted(trials)]


async def _run() -> list[tuple[str, str, str]]:
    first_hb_s = min([await _first_heartbeat_s() for _ in range(3)])
    decoder = await _Decoder.start()
    try:
        sent, decoded, trials = await _fleet(decoder)
    finally:
        await decoder.stop()
    at_sent = next((t for t in trials if t.vehicles == sent), None)
    telemetry = "3 streams at 50 Hz each"
    rows = [
        ("sim_vehicle start to first heartbeat", f"{first_hb_s * 1000:.1f}", "ms"),
        (f"sim_vehicle vehicles in real time, {telemetry}, frames sent by the server",
         str(sent), "vehicles"),
        (f"sim_vehicle vehicles in real time, {telemetry}, frames decoded by a client",
         str(decoded), "vehicles"),
    ]
    if at_sent is not None:
        rows.append((f"sim_vehicle share of demanded frames decoded at {sent} vehicles",
                     f"{at_sent.decoded_fraction * 100:.1f}", "%"))
    rows.append(("sim_vehicle bench machine load average (1 min, at the end)",
                 f"{os.getloadavg()[0]:.2f}", "tasks"))
    return rows


def run() -> list[tuple[str, str, str]]:
    return asyncio.run(_run())


if __name__ == "__main__":
    if sys.argv[1:] == ["decode"]:
        decode_main()
    else:
        t0 = time.perf_counter()
        for name, value, unit in run():
            print(f"{name}: {value} {unit}")
        print(f"(bench took {time.perf_counter() - t0:.1f} s)")
