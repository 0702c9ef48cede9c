"""Companion benchmarks: `run() -> [(name, value, unit)]`, aggregated by `tools/bench.py`.

One companion (pymavlink back end) flies a long approach against a mock PX4 that runs in a
child process (so the mock's work is neither in the measured CPU nor in the event loop whose
timing is measured). Perception datagrams (the mission's obstacles and fire front) are sent
from that child process too, so that the measured CPU is the companion's alone.

What issue 13's targets are about is a real drone: the main run is at real speed (1x: the
vehicle's streams at PX4's real rates, perception datagrams at the world's real
`perception_rate_hz`, 10 Hz), 20 Hz setpoints, CPU over `FLY_S` (60 s) of flying. The 3x run
(streams three times as fast, datagrams at 20 Hz: the figures this bench gave before) is a
second row. Beside each CPU figure, the I/O floor of exactly that run's traffic.

* latency: receipt of the perception datagram that a decision was taken on -> the first
  setpoint sent with that decision's target (sent from the pump that decided); beside it the
  process CPU time of that path, for the decisions taken on the datagram's own receipt (what
  the code costs, whatever the host's load: the wall-clock figure includes the time the host
  did not run the process), split into the planner's step (`companion.core.step` or
  `safe_step`, timed by a wrapper) and the rest (ours); for both variants;
* jitter: |interval - period| between consecutive periodic sends while flying (intervals that
  end in a send woken by a new decision are excluded: those are deliberately early);
* CPU: user + system time of this process (the companion alone) over the flying window, as
  a share of one core; beside it the vehicle frames it received per second and the mission
  log's flushes per second.

    python -m tools.bench_companion [--quick] [--profile FILE]

``--profile FILE``: cProfile (on process CPU time) over the 1x run's flying window, saved
to FILE (pstats) and its top functions printed. ``--quick``: short windows (a smoke run).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import multiprocessing as mp
import os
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


FLY_S = 60.0  # the 1x run's window: long enough for a stable CPU figure on a loaded host
JITTER_50_S = 30.0  # the 50 Hz run (1500 intervals)
SAFE_S = 30.0  # the safe variant's latency run
FAST_S = 20.0  # the 3x run
REAL_DATAGRAM_HZ = 10.0  # the world's perception_rate_hz (companion.mission's default)
FAST_SPEED, FAST_DATAGRAM_HZ = 3.0, 20.0  # what this bench measured before, for comparison

BENCH_TOML = """
[mission]
name = "bench"
seed = 3
decision_period_s = 0.3
altitude_m = 4.0
[grid]
step_m = 2.0
[planner]
variant = "{variant}"
[fire]
safety_margin_m = 3.0
polygon = [[1000.0, -10.0], [1000.0, 10.0], [1020.0, 10.0], [1020.0, -10.0]]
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


def _mock_process(conn: Any, speed: float, perception: bytes, datagram_hz: float) -> None:
    """The mock vehicle, and the perception sender (at `datagram_hz`, wall time) once the
    parent names the companion's perception address; until the parent says stop."""
    from sim_vehicle.server import MockVehicleServer
    from sim_vehicle.vehicle import Personality, Vehicle

    async def send(addr: tuple[str, int]) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        doc = json.loads(perception)
        period, next_t = 1.0 / datagram_hz, time.monotonic()
        try:
            while True:
                doc["seq"] += 1
                doc["stamp_s"] = time.monotonic()
                sock.sendto(json.dumps(doc, separators=(",", ":")).encode(), addr)
                next_t = max(next_t + period, time.monotonic())  # after a stall: no burst
                await asyncio.sleep(next_t - time.monotonic())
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


class _PlannerClock:
    """Times the planner's step (the paper's `step` or the safe `safe_step`, as
    `companion.pilot` calls it) in process CPU time, and pairs each on-datagram latency's
    CPU time with the step of that decision: the split between the planner and the rest."""

    def __init__(self) -> None:
        self.last_s = math.nan
        self.planner_s: list[float] = []
        import companion.pilot as pilot

        self._pilot = pilot
        self._saved = (pilot.step, pilot.safe_step)
        pilot.step = self._timed(pilot.step)
        pilot.safe_step = self._timed(pilot.safe_step)

    def _timed(self, fn: Any) -> Any:
        def timed(*args: Any) -> Any:
            t0 = time.process_time()
            try:
                return fn(*args)
            finally:
                self.last_s = time.process_time() - t0
        return timed

    def paired(self) -> list[float]:
        clock = self

        class Paired(list[float]):
            def append(self, x: float) -> None:
                super().append(x)
                clock.planner_s.append(clock.last_s)
        return Paired()

    def close(self) -> None:
        self._pilot.step, self._pilot.safe_step = self._saved


async def _fly(mission: Mission, url: str, conn: Any, fly_s: float,
               profile: str | None) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        cfg = RunConfig(mission=mission, drone_id="uav1", connect=url,
                        perception_url="udpin:127.0.0.1:0", log_dir=Path(tmp),
                        install_signal_handlers=False, vehicle_wait_s=10.0)
        comp = Companion(cfg)
        clock = _PlannerClock()
        comp.stats.latencies_cpu_s = clock.paired()
        out: dict[str, float] = {}

        async def sender() -> None:
            while comp.perception_address is None:  # noqa: ASYNC110 - no event to offer
                await asyncio.sleep(0.05)
            conn.send(comp.perception_address)  # the child sends from now on

        async def measure() -> None:
            while comp.pilot is None:  # noqa: ASYNC110 - bring-up has no event to offer
                await asyncio.sleep(0.05)
            await asyncio.sleep(1.0)  # the first decisions and the datagrams settle in
            n0, lat0 = len(comp.stats.sends), len(comp.stats.latencies_s)
            cpu_lat0 = len(comp.stats.latencies_cpu_s)
            f0 = _frames_received(comp)
            d0 = comp.feed.accepted + sum(comp.feed.rejected.values())
            l0 = getattr(comp.mlog, "flushes", 0)
            prof = None
            if profile is not None:
                import cProfile

                prof = cProfile.Profile(time.process_time)
                prof.enable()
            r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
            await asyncio.sleep(fly_s)
            r1, t1 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
            if prof is not None:
                prof.disable()
                prof.dump_stats(profile)
            out["cpu_share"] = _cpu_share(r0, t0, r1, t1)
            out["frames_per_s"] = (_frames_received(comp) - f0) / (t1 - t0)
            out["datagrams_per_s"] = (comp.feed.accepted + sum(comp.feed.rejected.values())
                                      - d0) / (t1 - t0)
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
            planner = clock.planner_s[cpu_lat0:]
            ours = [c - p for c, p in zip(cpu_lat, planner, strict=True)]
            out["latency_cpu_p50_s"] = percentile(cpu_lat, 0.50)
            out["latency_cpu_p99_s"] = percentile(cpu_lat, 0.99)
            out["latency_planner_p50_s"] = percentile(planner, 0.50)
            out["latency_ours_p50_s"] = percentile(ours, 0.50)
            out["latency_ours_p99_s"] = percentile(ours, 0.99)
            comp.on_signal("SIGTERM")  # benchmark over: hold, then land

        try:
            async with asyncio.TaskGroup() as tg:
                s = tg.create_task(sender())
                m = tg.create_task(measure())
                async with asyncio.timeout(fly_s + 60.0):
                    await comp.run()
                s.cancel()
                m.cancel()
        finally:
            clock.close()
        if "cpu_share" not in out:  # the flight ended before the measurement did: say why
            ends = [r for r in read_jsonl(Path(tmp) / DECISIONS_NAME, skip_bad=True,
                                          missing_ok=True) if r.get("record") == "end"]
            reason = ends[-1].get("reason") if ends else "no end record"
            raise RuntimeError(f"the flight ended before {fly_s:g} s of flying were measured "
                               f"(exit code {comp.exit_code}): {reason}")
        return out


def _one(rate_hz: float, speed: float = 1.0, datagram_hz: float = REAL_DATAGRAM_HZ,
         fly_s: float = FLY_S, variant: str = "paper",
         profile: str | None = None) -> dict[str, float]:
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    mission = loads(BENCH_TOML.format(rate=rate_hz, variant=variant), "bench.toml")
    perception = datagram("uav1", 0, 0.0, np.asarray(mission.obstacles.points), [],
                          [np.asarray(r) for r in mission.fire.rings])
    proc = ctx.Process(target=_mock_process, args=(child, speed, perception, datagram_hz),
                       daemon=True)
    proc.start()
    try:
        if not parent.poll(90.0):  # a loaded host imports slowly
            raise RuntimeError("the mock vehicle did not start")
        url = parent.recv()
        return asyncio.run(_fly(mission, url, parent, fly_s, profile))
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


def run(quick: bool = False, profile: str | None = None) -> list[tuple[str, float, str]]:
    scale = 0.1 if quick else 1.0
    results: list[tuple[str, float, str]] = []
    floor = idle_loop_lateness()
    results.append(("idle asyncio loop: timer lateness p99 (machine floor)",
                    floor["p99_s"] * 1e3, "ms"))
    results.append(("idle asyncio loop: timer lateness max (machine floor)",
                    floor["max_s"] * 1e3, "ms"))
    r20 = _one(20.0, fly_s=FLY_S * scale, profile=profile)
    floor20 = io_floor(r20["frames_per_s"], r20["datagrams_per_s"], 20.0, FLY_S * scale)
    r50 = _one(50.0, fly_s=JITTER_50_S * scale)
    safe = _one(20.0, fly_s=SAFE_S * scale, variant="safe")
    fast = _one(20.0, FAST_SPEED, FAST_DATAGRAM_HZ, FAST_S * scale)
    floor_fast = io_floor(fast["frames_per_s"], fast["datagrams_per_s"], 20.0, FAST_S * scale)
    ms, pct = 1e3, 100.0
    for name, r in (("paper", r20), ("safe", safe)):
        results += [
            (f"companion perception->setpoint latency p50 ({name}, 1x)",
             r["latency_p50_s"] * ms, "ms"),
            (f"companion perception->setpoint latency p99 ({name}, 1x; target <= 1)",
             r["latency_p99_s"] * ms, "ms"),
            (f"companion decisions measured ({name}, 1x)", r["decisions"], "count"),
            (f"companion perception->setpoint CPU time p50 ({name}, decided on the datagram)",
             r["latency_cpu_p50_s"] * ms, "ms"),
            (f"companion perception->setpoint CPU time p99 ({name}, decided on the datagram)",
             r["latency_cpu_p99_s"] * ms, "ms"),
            (f"  of it the planner's step p50 ({name})", r["latency_planner_p50_s"] * ms, "ms"),
            (f"  of it the rest (ours) p50 ({name})", r["latency_ours_p50_s"] * ms, "ms"),
            (f"  of it the rest (ours) p99 ({name})", r["latency_ours_p99_s"] * ms, "ms"),
        ]
    results += [
        ("companion setpoint jitter p50 at 20 Hz (1x)", r20["jitter_p50_s"] * ms, "ms"),
        ("companion setpoint jitter p99 at 20 Hz (1x)", r20["jitter_p99_s"] * ms, "ms"),
        ("companion setpoint jitter max at 20 Hz (1x)", r20["jitter_max_s"] * ms, "ms"),
        ("companion setpoint jitter p99 at 50 Hz (1x; target <= 2)", r50["jitter_p99_s"] * ms,
         "ms"),
        ("companion CPU while flying at 20 Hz, real speed (1x; target <= 1)",
         r20["cpu_share"] * pct, "% of a core"),
        ("I/O floor: an asyncio process that only receives and sends the 1x run's datagrams",
         floor20 * pct, "% of a core"),
        ("companion vehicle frames received (1x)", r20["frames_per_s"], "per s"),
        ("companion perception datagrams received (1x)", r20["datagrams_per_s"], "per s"),
        ("companion mission-log flushes (1x)", r20["log_flushes_per_s"], "per s"),
        ("companion CPU while flying at 50 Hz (1x)", r50["cpu_share"] * pct, "% of a core"),
        ("companion CPU while flying at 20 Hz, 3x sim speed", fast["cpu_share"] * pct,
         "% of a core"),
        ("I/O floor: an asyncio process that only receives and sends the 3x run's datagrams",
         floor_fast * pct, "% of a core"),
        ("companion vehicle frames received (3x)", fast["frames_per_s"], "per s"),
        ("companion perception datagrams received (3x)", fast["datagrams_per_s"], "per s"),
    ]
    return results


def _print_profile(path: str, top: int = 30) -> None:
    import pstats

    st = pstats.Stats(path)
    total = st.total_tt  # type: ignore[attr-defined]
    print(f"profile: {total:.3f} s of CPU in the window; top by own time, then cumulative")
    st.sort_stats("tottime").print_stats(top)
    st.sort_stats("cumulative").print_stats(top)


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m tools.bench_companion")
    ap.add_argument("--quick", action="store_true", help="short windows (a smoke run)")
    ap.add_argument("--profile", metavar="FILE", help="cProfile the 1x run's flying window")
    args = ap.parse_args(argv)
    print("load average at start: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    for name, value, unit in run(args.quick, args.profile):
        print(f"{name}: {value:.3f} {unit}")
    print("load average at end: {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    if args.profile:
        _print_profile(args.profile)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
