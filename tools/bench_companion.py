"""Companion benchmarks: `run() -> [(name, value, unit)]`, aggregated by `tools/bench.py`.

One companion (pymavlink back end) flies a long approach against a mock PX4 that runs in a
child process (so the mock's work is neither in the measured CPU nor in the event loop whose
timing is measured). Perception datagrams (the mission's obstacles and fire front) are sent at
20 Hz from that child process too, so that the measured CPU is the companion's alone.

* latency: receipt of the perception datagram that a decision was taken on -> the first
  setpoint sent with that decision's target (sent from the pump that decided); beside it the
  process CPU time of that path, for the decisions taken on the datagram's own receipt (what
  the code costs, whatever the host's load: the wall-clock figure includes the time the host
  did not run the process);
* jitter: |interval - period| between consecutive periodic sends while flying (intervals that
  end in a send woken by a new decision are excluded: those are deliberately early);
* CPU: user + system time of this process (the companion alone) over the flying window, as
  a share of one core; beside it the vehicle frames it received per second and the mission
  log's flushes per second.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import multiprocessing as mp
import resource
import socket
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from companion.app import Companion, RunConfig
from companion.log import DECISIONS_NAME, read_jsonl
from companion.mission import Mission, loads
from companion.perception import datagram


def percentile(values: list[float], q: float) -> float:
    """The q-quantile (0..1) by linear interpolation; NaN when empty."""
    return float(np.quantile(values, q)) if values else math.nan


SPEED = 3.0
FLY_S = 8.0

BENCH_TOML = """
[mission]
name = "bench"
seed = 3
decision_period_s = 0.3
altitude_m = 4.0
[grid]
step_m = 2.0
[fire]
safety_margin_m = 3.0
polygon = [[400.0, -10.0], [400.0, 10.0], [420.0, 10.0], [420.0, -10.0]]
[obstacles]
clearance_m = 2.0
points = [[4.3, 5.1], [9.7, -3.2]]
[companion]
setpoint_rate_hz = {rate}
stale_after_s = 0.5
arrival_tolerance_m = 0.4
[[drones]]
id = "uav1"
start = [0.0, 0.0]
system_id = 1
"""


def _mock_process(conn: Any, speed: float, perception: bytes) -> None:
    """The mock vehicle, and the perception sender once the parent names the companion's
    perception address; until the parent says stop."""
    from sim_vehicle.server import MockVehicleServer
    from sim_vehicle.vehicle import Personality, Vehicle

    async def send(addr: tuple[str, int]) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        doc = json.loads(perception)
        try:
            while True:
                doc["seq"] += 1
                doc["stamp_s"] = time.monotonic()
                sock.sendto(json.dumps(doc, separators=(",", ":")).encode(), addr)
                await asyncio.sleep(0.05)
        finally:
            sock.close()

    async def main() -> None:
        vehicle = Vehicle(Personality.PX4, startup_s=0.0, system_id=1)
        async with MockVehicleServer([vehicle], ports=0, speed=speed) as server:
            conn.send(server.client_url(0))
            loop = asyncio.get_running_loop()
            sender = None
            while (order := await loop.run_in_executor(None, conn.recv)) != "stop":
                sender = asyncio.ensure_future(send(tuple(order)))
            if sender is not None:
                sender.cancel()

    asyncio.run(main())


def _frames_received(comp: Companion) -> int:
    return int(comp.codec.stats.frames_ok)


async def _fly(mission: Mission, url: str, conn: Any) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        cfg = RunConfig(mission=mission, drone_id="uav1", connect=url,
                        perception_url="udpin:127.0.0.1:0", log_dir=Path(tmp),
                        install_signal_handlers=False, vehicle_wait_s=10.0)
        comp = Companion(cfg)
        out: dict[str, float] = {}

        async def sender() -> None:
            while comp.perception_address is None:  # noqa: ASYNC110 - no event to offer
                await asyncio.sleep(0.05)
            conn.send(comp.perception_address)  # the child sends from now on

        async def measure() -> None:
            while comp.pilot is None:  # noqa: ASYNC110 - bring-up has no event to offer
                await asyncio.sleep(0.05)
            n0, lat0 = len(comp.stats.sends), len(comp.stats.latencies_s)
            cpu_lat0 = len(comp.stats.latencies_cpu_s)
            f0 = _frames_received(comp)
            l0 = getattr(comp.mlog, "flushes", 0)
            r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
            await asyncio.sleep(FLY_S)
            r1, t1 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
            out["cpu_share"] = _cpu_share(r0, t0, r1, t1)
            out["frames_per_s"] = (_frames_received(comp) - f0) / (t1 - t0)
            out["log_flushes_per_s"] = (getattr(comp.mlog, "flushes", 0) - l0) / (t1 - t0)
            jit = comp.stats.jitter_s(1.0 / mission.companion.setpoint_rate_hz, n0)
            out["jitter_p99_s"] = percentile(jit, 0.99)
            out["jitter_max_s"] = max(jit, default=math.nan)
            out["jitter_p50_s"] = percentile(jit, 0.50)
            lat = comp.stats.latencies_s[lat0:]
            out["latency_p50_s"] = percentile(lat, 0.50)
            out["latency_p99_s"] = percentile(lat, 0.99)
            out["decisions"] = float(len(lat))
            cpu_lat = comp.stats.latencies_cpu_s[cpu_lat0:]
            out["latency_cpu_p50_s"] = percentile(cpu_lat, 0.50)
            out["latency_cpu_p99_s"] = percentile(cpu_lat, 0.99)
            comp.on_signal("SIGTERM")  # benchmark over: hold, then land

        async with asyncio.TaskGroup() as tg:
            s = tg.create_task(sender())
            m = tg.create_task(measure())
            async with asyncio.timeout(FLY_S + 60.0):
                await comp.run()
            s.cancel()
            m.cancel()
        if "cpu_share" not in out:  # the flight ended before the measurement did: say why
            ends = [r for r in read_jsonl(Path(tmp) / DECISIONS_NAME, skip_bad=True,
                                          missing_ok=True) if r.get("record") == "end"]
            reason = ends[-1].get("reason") if ends else "no end record"
            raise RuntimeError(f"the flight ended before {FLY_S:g} s of flying were measured "
                               f"(exit code {comp.exit_code}): {reason}")
        return out


def _one(rate_hz: float) -> dict[str, float]:
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    mission = loads(BENCH_TOML.format(rate=rate_hz), "bench.toml")
    perception = datagram("uav1", 0, 0.0, np.asarray(mission.obstacles.points), [],
                          [np.asarray(r) for r in mission.fire.rings])
    proc = ctx.Process(target=_mock_process, args=(child, SPEED, perception), daemon=True)
    proc.start()
    try:
        if not parent.poll(20.0):
            raise RuntimeError("the mock vehicle did not start")
        url = parent.recv()
        return asyncio.run(_fly(mission, url, parent))
    finally:
        _stop(parent, proc)


def _stop(conn: Any, proc: Any) -> None:
    """Tell a child process to stop, and make sure it has."""
    conn.send("stop")
    proc.join(5.0)
    if proc.is_alive():
        proc.kill()
        proc.join()


def _cpu_share(r0: Any, t0: float, r1: Any, t1: float) -> float:
    """User + system time between two getrusage readings, as a share of one core."""
    return ((r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)) / (t1 - t0)


def idle_loop_lateness(rate_hz: float = 20.0, seconds: float = 5.0) -> dict[str, float]:
    """How late an otherwise idle asyncio loop wakes for a periodic timer: the floor the
    setpoint jitter cannot go below on this machine (a VM's scheduling shows up here)."""

    async def measure() -> list[float]:
        late: list[float] = []
        period = 1.0 / rate_hz
        next_t = time.monotonic() + period
        end = time.monotonic() + seconds
        while next_t < end:
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
            late.append(time.monotonic() - next_t)
            next_t += period
        return late

    late = np.array(asyncio.run(measure()))
    return {"p99_s": float(np.percentile(late, 99)), "max_s": float(late.max())}


def _traffic_process(conn: Any, frames_per_s: float, datagrams_per_s: float) -> None:
    """Send frame-sized datagrams at `frames_per_s` and perception-sized ones at
    `datagrams_per_s` to the two addresses the parent names, and read what it sends back,
    until the parent says stop."""
    import threading

    frames_to, perception_to = conn.recv()
    back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    back.bind(("127.0.0.1", 0))
    back.settimeout(0.1)
    conn.send(back.getsockname())
    stop = threading.Event()

    def send(addr: tuple[str, int], rate: float, size: int) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        period, next_t = 1.0 / rate, time.monotonic()
        while not stop.is_set():
            sock.sendto(b"\xfd" * size, addr)
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))

    for args in ((frames_to, frames_per_s, 40), (perception_to, datagrams_per_s, 300)):
        threading.Thread(target=send, args=args, daemon=True).start()
    threading.Thread(target=lambda: (conn.recv(), stop.set()), daemon=True).start()
    while not stop.is_set():
        with contextlib.suppress(TimeoutError):
            back.recv(2048)


def io_floor(frames_per_s: float, datagrams_per_s: float = 20.0, setpoint_hz: float = 20.0,
             seconds: float = 6.0) -> float:
    """The CPU share (of one core) of an asyncio process that only receives the companion's
    traffic (`frames_per_s` vehicle frames, `datagrams_per_s` perception datagrams, one UDP
    datagram each) and sends `setpoint_hz` datagrams on a timer, and does nothing with them:
    what that traffic costs on this host before any work, measured as the companion is."""
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_traffic_process, args=(child, frames_per_s, datagrams_per_s),
                       daemon=True)
    proc.start()

    class Count(asyncio.DatagramProtocol):
        received = 0

        def datagram_received(self, data: bytes, addr: Any) -> None:
            Count.received += 1

    async def measure() -> float:
        loop = asyncio.get_running_loop()
        ends = [await loop.create_datagram_endpoint(Count, local_addr=("127.0.0.1", 0))
                for _ in range(2)]
        parent.send(tuple(t.get_extra_info("sockname")[:2] for t, _ in ends))
        back = await loop.run_in_executor(None, parent.recv)
        out, _ = await loop.create_datagram_endpoint(asyncio.DatagramProtocol,
                                                     remote_addr=tuple(back))
        period = 1.0 / setpoint_hz
        try:
            await asyncio.sleep(1.0)  # the senders settle
            r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
            next_t = t0
            while next_t < t0 + seconds:
                out.sendto(b"\xfd" * 60)
                next_t += period
                await asyncio.sleep(max(0.0, next_t - time.monotonic()))
            r1, t1 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
        finally:
            out.close()
            for t, _ in ends:
                t.close()
        return _cpu_share(r0, t0, r1, t1)

    try:
        return asyncio.run(measure())
    finally:
        _stop(parent, proc)


def run() -> list[tuple[str, float, str]]:
    results: list[tuple[str, float, str]] = []
    floor = idle_loop_lateness()
    results.append(("idle asyncio loop: timer lateness p99 (machine floor)",
                    floor["p99_s"] * 1e3, "ms"))
    results.append(("idle asyncio loop: timer lateness max (machine floor)",
                    floor["max_s"] * 1e3, "ms"))
    r20 = _one(20.0)
    r50 = _one(50.0)
    lat = r20
    results.append(("companion perception->setpoint latency p50", lat["latency_p50_s"] * 1e3, "ms"))
    results.append(("companion perception->setpoint latency p99 (target <= 1)",
                    lat["latency_p99_s"] * 1e3, "ms"))
    results.append(("companion decisions measured (20 Hz run)", lat["decisions"], "count"))
    results.append(("companion perception->setpoint CPU time p50 (decided on the datagram)",
                    lat["latency_cpu_p50_s"] * 1e3, "ms"))
    results.append(("companion perception->setpoint CPU time p99 (decided on the datagram)",
                    lat["latency_cpu_p99_s"] * 1e3, "ms"))
    results.append(("companion setpoint jitter p99 at 20 Hz", r20["jitter_p99_s"] * 1e3, "ms"))
    results.append(("companion setpoint jitter p50 at 20 Hz", r20["jitter_p50_s"] * 1e3, "ms"))
    results.append(("companion setpoint jitter p99 at 50 Hz (target <= 2)",
                    r50["jitter_p99_s"] * 1e3, "ms"))
    results.append(("companion setpoint jitter max at 20 Hz", r20["jitter_max_s"] * 1e3, "ms"))
    results.append(("companion CPU while flying at 20 Hz (target <= 1)", r20["cpu_share"] * 100.0,
                    "% of a core"))
    results.append(("companion CPU while flying at 50 Hz", r50["cpu_share"] * 100.0, "% of a core"))
    results.append(("I/O floor: an asyncio process that only receives and sends the 20 Hz run's "
                    "datagrams", io_floor(r20["frames_per_s"]) * 100.0, "% of a core"))
    results.append(("companion vehicle frames received (20 Hz run)", r20["frames_per_s"], "per s"))
    results.append(("companion mission-log flushes (20 Hz run)",
                    r20["log_flushes_per_s"], "per s"))
    return results


if __name__ == "__main__":
    for name, value, unit in run():
        print(f"{name}: {value:.3f} {unit}")
