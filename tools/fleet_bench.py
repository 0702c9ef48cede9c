"""Scale benchmark: the largest fleet this machine flies in real time.

    python -m tools.fleet_bench [--sizes 5,10,20,30,40,50] [--seconds 25]
        [--clients both|companions|light] [--light-sizes 50,100] [--processes K]

For each size N, a generated mission of N drones (line abreast, 6 m apart, the fire 60 m
north, vehicles limited to 1 m/s so that nobody finishes early) is flown by `tools.fleet` at
speed 1 (real time) on PX4 mock vehicles, the companions started 0.4 s apart, for a fixed
wall time after the last start. A size passes when every vehicle stayed in OFFBOARD
from its first OFFBOARD heartbeat to the end (no offboard-loss failsafe, no release) and
every companion's setpoint stream kept at least 90 % of its nominal rate, both read from the
companions' own tlogs (the frames they really sent and the heartbeats they really got).

``--clients light`` (and the second half of the default, ``both``: ``make bench``, over
``--light-sizes``) measures the mock vehicles and the world alone: instead of one companion
process per drone, this process flies every vehicle with a minimal offboard client per drone
(one socket, a 1 Hz HEARTBEAT, the 20 Hz position setpoint, DO_SET_MODE OFFBOARD and ARM
until the vehicle says both; the vehicle's frames are only counted and their HEARTBEATs read,
not decoded in full; the perception datagrams are received and dropped), with the same pass
rule read from what the client really sent and got. The vehicles send PX4's full default
streams to it, and a size passes only if every client also got at least 90 % of the
telemetry those rates send (else the mock fell behind real time). Each row also gives the
CPU the mock (every sim-vehicle process) and the clients took over the judged window, as a
share of one core, and the telemetry received as a share of PX4's rates.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import resource
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import psutil

from companion.log import LogError, read_jsonl
from companion.replay import read_tlog
from companion.wire.codec import dialect
from companion.wire.link import MAV_COMP_ID_ONBOARD_COMPUTER, PX4_MAIN_OFFBOARD, px4_custom_mode
from sim_vehicle.rules import PX4_DEFAULT_INTERVALS_S
from tools._ports import free_block

PX4_OFFBOARD = px4_custom_mode(PX4_MAIN_OFFBOARD)
SETPOINT_HZ = 20.0
END_COMMANDS = frozenset({dialect.MAV_CMD_NAV_RETURN_TO_LAUNCH, dialect.MAV_CMD_NAV_LAND,
                          dialect.MAV_CMD_DO_SET_MODE})
STAGGER_S = 0.4  # between companion starts: 50 interpreters importing at once starve the mock


def mission_text(n: int) -> str:
    drones = "\n".join(
        f'[[drones]]\nid = "d{i:02d}"\nstart = [0.0, {6.0 * (i - (n - 1) / 2):.1f}]\n'
        f"system_id = {i + 1}\n"
        for i in range(n)
    )
    half = 3.0 * n + 20.0
    return f"""[mission]
name = "scale{n}"
seed = 1
max_steps = 1000
decision_period_s = 2.0
altitude_m = 10.0

[grid]
step_m = 2.0

[fire]
safety_margin_m = 3.0
polygon = [[60.0, {-half}], [60.0, {half}], [90.0, {half}], [90.0, {-half}]]

[obstacles]
clearance_m = 2.0

[companion]
setpoint_rate_hz = {SETPOINT_HZ}

[vehicle]
max_speed_m_s = 1.0

{drones}"""


def _signal_time_unix(records: list[dict[str, Any]]) -> float | None:
    """When the companion got the run's SIGTERM, on the tlog's UNIX clock (from its log)."""
    start = next((r for r in records if r.get("record") == "start"), None)
    end = next((r for r in records if r.get("kind") == "end"
                and "SIG" in str(r.get("detail", ""))), None)
    if start is None or end is None or "unix_time_s" not in start:
        return None
    return float(start["unix_time_s"]) + float(end["time_s"]) - float(start["time_s"])


def _end_reason(records: list[dict[str, Any]]) -> str:
    """Why a companion ended, from its decisions log: the bring-up failure's reason, say."""
    end = next((r for r in reversed(records) if r.get("record") == "end"), None)
    return str(end.get("reason", "?")) if end is not None else "no end record"


def _rate_share(sent_s: list[float], t_on: float, t_off: float) -> float:
    """The setpoint rate between t_on and t_off as a share of the nominal rate."""
    window = [t for t in sent_s if t_on <= t <= t_off]
    span = window[-1] - window[0] if len(window) > 1 else 0.0
    return (len(window) - 1) / span / SETPOINT_HZ if span > 0 else 0.0


def check_drone(logdir: Path) -> tuple[bool, float, str, float]:
    """(kept OFFBOARD, setpoint rate while in OFFBOARD as a share of nominal, why not,
    seconds in OFFBOARD before the run's end)."""
    try:
        frames = read_tlog(logdir / "vehicle.tlog")
    except LogError as exc:
        return False, 0.0, str(exc), 0.0
    try:
        records = read_jsonl(logdir / "decisions.jsonl")  # read once, for all below
    except LogError as exc:
        records, log_error = [], str(exc)
    else:
        log_error = None
    sp_times = [t for t, m in frames if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    modes = [(t, m.custom_mode) for t, m in frames
             if m.get_type() == "HEARTBEAT" and m.autopilot == dialect.MAV_AUTOPILOT_PX4]
    offboard = [t for t, mode in modes if mode & 0xFF0000 == PX4_OFFBOARD]
    if not offboard or not sp_times:
        return False, 0.0, f"never in OFFBOARD ({log_error or _end_reason(records)})", 0.0
    if log_error is None and not any(r.get("record") == "decision" for r in records):
        end = next((r for r in records if r.get("record") == "end"), {})
        return False, 0.0, str(end.get("reason", "no decision taken")), 0.0
    t_on = offboard[0]
    # The run ends with SIGTERM: the companion then holds and lands. The window closes when
    # it got the signal (or at its first end command), so only losses before that count.
    ends = [t for t, m in frames if t > t_on and m.get_type() == "COMMAND_LONG"
            and m.command in END_COMMANDS
            and not (m.command == dialect.MAV_CMD_DO_SET_MODE
                     and int(m.param2) == PX4_MAIN_OFFBOARD)]  # a retry
    signalled = _signal_time_unix(records)
    if signalled is not None:
        ends.append(signalled)
    t_off = min(ends) if ends else frames[-1][0]
    lost = [t for t, mode in modes if t_on < t < t_off and mode & 0xFF0000 != PX4_OFFBOARD]
    rate = _rate_share(sp_times, t_on, t_off)
    if lost:
        return False, rate, f"left OFFBOARD at {lost[0] - t_on:.1f} s", lost[0] - t_on
    return True, rate, "", t_off - t_on


def _verdict(n: int, results: list[tuple[bool, float, str, float]]) -> dict[str, object]:
    kept = sum(1 for ok, _, _, _ in results if ok)
    rates = np.array([r for _, r, _, _ in results])
    windows = np.array([w for _, _, _, w in results])
    passed = kept == n and bool((rates >= 0.9).all())
    why = next((w for ok, _, w, _ in results if not ok), "")
    return {"drones": n, "kept_offboard": kept, "min_rate_share": float(rates.min()),
            "median_rate_share": float(np.median(rates)), "passed": passed, "why": why,
            "min_offboard_s": float(windows.min()), "median_offboard_s": float(np.median(windows))}


def _fleet_cpu(fleet_pid: int) -> tuple[dict[int, float], dict[int, float]]:
    """CPU seconds so far of each sim-vehicle process and of each companion under the fleet."""
    sims: dict[int, float] = {}
    companions: dict[int, float] = {}
    try:
        children = psutil.Process(fleet_pid).children(recursive=True)
    except psutil.Error:
        return sims, companions
    for p in children:
        try:
            cmd = " ".join(p.cmdline())
            t = p.cpu_times()
        except psutil.Error:
            continue
        if "sim-vehicle" in cmd:
            sims[p.pid] = t.user + t.system
        elif "companion" in cmd:
            companions[p.pid] = t.user + t.system
    return sims, companions


def fly(n: int, seconds: float, root: Path, processes: int | None = None) -> dict[str, object]:
    mission = root / f"scale{n}.toml"
    mission.write_text(mission_text(n))
    out = root / f"scale{n}"
    t0 = time.monotonic()
    argv = [sys.executable, "-m", "tools.fleet", str(mission), "--out",
            str(out), "--speed", "1", "--timeout", str(seconds + STAGGER_S * n),
            "--stagger-s", str(STAGGER_S), "--quiet"]
    if processes is not None:
        argv += ["--processes", str(processes)]
    fleet = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    # CPU over a window while all fly: from a few seconds after the last companion started
    # (their imports and bring-up left out) for most of the remaining time.
    cpu: dict[str, object] = {}
    give_up = t0 + seconds + STAGGER_S * n + 240
    first: tuple[float, dict[int, float], dict[int, float]] | None = None
    all_started: float | None = None
    while fleet.poll() is None and time.monotonic() < give_up:
        time.sleep(0.5)
        now = time.monotonic()
        sims, comps = _fleet_cpu(fleet.pid)
        if all_started is None and len(comps) >= n:
            all_started = now
        elif all_started is not None and first is None and now >= all_started + 5.0:
            first = (now, sims, comps)
        elif first is not None and not cpu and now >= first[0] + max(seconds - 8.0, 5.0):
            span = now - first[0]
            c = [(comps[k] - first[2][k]) / span for k in comps if k in first[2]]
            cpu = {"mock_cpu_share": sum(sims.values()) / span - sum(first[1].values()) / span,
                   "companion_cpu_share": float(np.median(c)) if c else 0.0,
                   "companions_cpu_share": float(sum(c))}
    if fleet.poll() is None:
        fleet.send_signal(signal.SIGTERM)  # the fleet ends its own children on SIGTERM
        try:
            fleet.wait(60)
        except subprocess.TimeoutExpired:
            fleet.kill()
            fleet.wait()
    results = [check_drone(out / f"d{i:02d}") for i in range(n)]
    return {**_verdict(n, results), **cpu, "wall_s": round(time.monotonic() - t0, 1)}


# ---------------------------------------------------------------- light clients
MAV2_STX = 0xFD
HEARTBEAT_ID = dialect.MAVLINK_MSG_ID_HEARTBEAT
PX4_MAIN_MASK = 0xFF0000
ARMED_FLAG = dialect.MAV_MODE_FLAG_SAFETY_ARMED
BRINGUP_RETRY_S = 1.0
TELEMETRY_HZ = sum(1.0 / s for s in PX4_DEFAULT_INTERVALS_S.values() if s > 0.0)


class LightClient(asyncio.DatagramProtocol):
    """One drone's minimal offboard client (see the module docstring), timed by the loop.

    Frames from the vehicle are counted and only HEARTBEAT's mode and armed flag are read
    from the raw bytes (a MAVLink 2 frame per datagram, as the mock sends them; its payload
    may be truncated of trailing zeros, so it is padded back).
    """

    def __init__(self, system_id: int, hold_ned: tuple[float, float, float]) -> None:
        self.system_id = system_id
        self.hold_ned = hold_ned
        self.mav = dialect.MAVLink(None, srcSystem=system_id,
                                   srcComponent=MAV_COMP_ID_ONBOARD_COMPUTER)
        self.transport: asyncio.DatagramTransport | None = None
        self.vehicle: tuple[str, int] | None = None
        self.frames = 0
        self.offboard = False
        self.armed = False
        self.heartbeats: list[tuple[float, bool]] = []  # (wall s, in OFFBOARD)
        self.setpoints: list[float] = []  # wall s of each sent
        self.running = True

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]  # a datagram endpoint's

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.vehicle = addr
        self.frames += 1
        if len(data) < 10 or data[0] != MAV2_STX or data[7] or data[8] or data[9] != HEARTBEAT_ID:
            return
        payload = data[10:10 + data[1]].ljust(9, b"\x00")
        custom_mode = int.from_bytes(payload[0:4], "little")
        self.offboard = custom_mode & PX4_MAIN_MASK == PX4_OFFBOARD
        self.armed = bool(payload[6] & ARMED_FLAG)
        self.heartbeats.append((time.monotonic(), self.offboard))

    def error_received(self, exc: Exception) -> None:
        pass

    def _send(self, msg: Any) -> None:
        if self.transport is not None and self.vehicle is not None:
            self.transport.sendto(msg.pack(self.mav), self.vehicle)
            self.mav.seq = (self.mav.seq + 1) % 256

    def setpoint(self) -> None:
        if self.vehicle is None:
            return
        n, e, d = self.hold_ned
        self._send(dialect.MAVLink_set_position_target_local_ned_message(
            0, self.system_id, 1, dialect.MAV_FRAME_LOCAL_NED, 0b110111111000,
            n, e, d, 0, 0, 0, 0, 0, 0, 0, 0))
        self.setpoints.append(time.monotonic())

    def heartbeat_and_bring_up(self) -> None:
        self._send(dialect.MAVLink_heartbeat_message(
            dialect.MAV_TYPE_ONBOARD_CONTROLLER, dialect.MAV_AUTOPILOT_INVALID, 0, 0,
            dialect.MAV_STATE_ACTIVE, 3))
        if not self.offboard:
            self._send(dialect.MAVLink_command_long_message(
                self.system_id, 1, dialect.MAV_CMD_DO_SET_MODE, 0,
                dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_OFFBOARD, 0, 0, 0, 0, 0))
        elif not self.armed:
            self._send(dialect.MAVLink_command_long_message(
                self.system_id, 1, dialect.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))

    def judge(self, t_end: float) -> tuple[bool, float, str, float]:
        """As ``check_drone``: (kept OFFBOARD, setpoint rate share, why not, seconds judged)."""
        on = [t for t, off in self.heartbeats if off]
        if not on:
            return False, 0.0, "never in OFFBOARD", 0.0
        t_on = on[0]
        lost = [t for t, off in self.heartbeats if t > t_on and not off]
        rate = _rate_share(self.setpoints, t_on, t_end)
        if lost:
            return False, rate, f"left OFFBOARD at {lost[0] - t_on:.1f} s", lost[0] - t_on
        return True, rate, "", t_end - t_on


async def _tick(period_s: float, phase_s: float, action: Any, clients: list[LightClient]) -> None:
    """Call ``action(client)`` every ``period_s`` on a wall deadline (no drift), each client
    offset by ``phase_s * index`` as independent companions would be."""
    loop = asyncio.get_running_loop()
    n = len(clients)
    start = loop.time()
    k = 0
    while True:
        for i, c in enumerate(clients):
            due = start + k * period_s + phase_s * i / n
            delay = due - loop.time()
            if delay > 0.0:
                await asyncio.sleep(delay)
            if c.running:
                action(c)
        k += 1


def _cpu_s(procs: list[psutil.Process]) -> float:
    total = 0.0
    for p in procs:
        try:
            t = p.cpu_times()
            total += t.user + t.system
        except psutil.Error:
            pass
    return total


def _sim_processes(pid: int) -> list[psutil.Process]:
    root = psutil.Process(pid)
    return [root, *root.children(recursive=True)]


async def _fly_light(n: int, seconds: float, sim: subprocess.Popen[bytes], px4_base: int,
                     perception_base: int, starts: list[tuple[float, float]],
                     ) -> dict[str, object]:
    loop = asyncio.get_running_loop()
    clients = [LightClient(i + 1, (north, east, -10.0)) for i, (north, east) in enumerate(starts)]
    transports: list[asyncio.BaseTransport] = []
    for i, c in enumerate(clients):
        t, _ = await loop.create_datagram_endpoint(lambda c=c: c,
                                                   local_addr=("0.0.0.0", px4_base + i))
        transports.append(t)
        t, _ = await loop.create_datagram_endpoint(asyncio.DatagramProtocol,
                                                   local_addr=("127.0.0.1", perception_base + i))
        transports.append(t)
    tasks: list[asyncio.Task[None]] = []
    try:
        tasks = [asyncio.create_task(_tick(1.0 / SETPOINT_HZ, 1.0 / SETPOINT_HZ,
                                           LightClient.setpoint, clients)),
                 asyncio.create_task(_tick(BRINGUP_RETRY_S, BRINGUP_RETRY_S,
                                           LightClient.heartbeat_and_bring_up, clients))]
        # Bring-up: until every vehicle is armed in OFFBOARD (PX4's start-up takes a while).
        bring_up_end = time.monotonic() + 90.0
        while not all(c.armed and c.offboard for c in clients):
            if time.monotonic() > bring_up_end or sim.poll() is not None:
                break
            await asyncio.sleep(0.1)
        procs = _sim_processes(sim.pid)
        by_process0 = [_cpu_s([p]) for p in procs]
        own0 = resource.getrusage(resource.RUSAGE_SELF)
        frames0 = [c.frames for c in clients]
        t0 = time.monotonic()
        await asyncio.sleep(seconds)
        t_end = time.monotonic()
        wall_s = t_end - t0
        by_process = [_cpu_s([p]) - c0 for p, c0 in zip(procs, by_process0, strict=True)]
        sim_cpu = sum(by_process)
        own1 = resource.getrusage(resource.RUSAGE_SELF)
        own_cpu = own1.ru_utime + own1.ru_stime - own0.ru_utime - own0.ru_stime
        frames = [c.frames - f0 for c, f0 in zip(clients, frames0, strict=True)]
    finally:
        for c in clients:
            c.running = False
        for task in tasks:
            task.cancel()
        for t in transports:
            t.close()
    results = [c.judge(t_end) for c in clients]
    telemetry = np.array(frames) / wall_s / TELEMETRY_HZ
    verdict = _verdict(n, results)
    if verdict["passed"] and telemetry.min() < 0.9:
        # The vehicles kept OFFBOARD, but the mock fell behind PX4's rates: not real time.
        verdict["passed"] = False
        verdict["why"] = f"telemetry at {telemetry.min():.0%} of PX4's rates (mock behind)"
    return {**verdict, "mock_cpu_share": sim_cpu / wall_s,
            "mock_cpu_share_by_process": [round(c / wall_s, 3) for c in by_process],
            # Per telemetry frame the clients received: every cost of the mock included
            # (the physics, the world, the setpoints read), so it rises when frames are lost.
            "mock_us_per_frame": 1e6 * sim_cpu / max(1, sum(frames)),
            "mock_cpu_share_per_vehicle": sim_cpu / wall_s / n,
            "load_average_1min": os.getloadavg()[0],
            "client_cpu_share": own_cpu / wall_s,
            "min_telemetry_share": float(telemetry.min()),
            "median_telemetry_share": float(np.median(telemetry))}


def fly_light(n: int, seconds: float, root: Path, processes: int | None) -> dict[str, object]:
    mission = root / f"scale{n}.toml"
    mission.write_text(mission_text(n))
    out = root / f"scale{n}"
    out.mkdir(parents=True, exist_ok=True)
    px4_base, perception_base = free_block(n), free_block(n)
    ready = out / "ready.json"
    argv = [str(Path(sys.executable).parent / "sim-vehicle"), str(mission),
            "--px4-port-base", str(px4_base), "--perception-port-base", str(perception_base),
            "--ready-file", str(ready), "--log", str(out)]
    if processes is not None:
        argv += ["--processes", str(processes)]
    starts = [(0.0, 6.0 * (i - (n - 1) / 2)) for i in range(n)]
    t0 = time.monotonic()
    log = out / "sim-vehicle.log"
    with log.open("wb") as f:
        sim = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT,
                               stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 60.0
        while not ready.exists():
            if sim.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"sim-vehicle did not start; see {log}")
            time.sleep(0.05)
        r = asyncio.run(_fly_light(n, seconds, sim, px4_base, perception_base, starts))
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(sim.pid, signal.SIGTERM)  # the group: every sim-vehicle process
        try:
            sim.wait(30)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(sim.pid, signal.SIGKILL)
            sim.wait()
    r["sim_log_tail"] = log.read_text(errors="replace").splitlines()[-1:]
    r["wall_s"] = round(time.monotonic() - t0, 1)
    return r


def run(sizes: tuple[int, ...] = (5, 10, 20, 30, 40, 50), seconds: float = 25.0,
        clients: str = "both", processes: int | None = None,
        light_sizes: tuple[int, ...] = (50, 100)) -> list[tuple[str, str, str]]:
    """The rows of one sweep; ``clients="both"`` (``make bench``): the companions over
    ``sizes``, then the light clients over ``light_sizes``."""
    if clients == "both":
        return (_sweep(sizes, seconds, "companions", processes)
                + _sweep(light_sizes, seconds, "light", processes))
    return _sweep(sizes, seconds, clients, processes)


def _sweep(sizes: tuple[int, ...], seconds: float, clients: str, processes: int | None
           ) -> list[tuple[str, str, str]]:
    rows: list[tuple[str, str, str]] = []
    best = 0
    tag = "" if clients == "companions" else " (light clients)"
    with tempfile.TemporaryDirectory(prefix="fleet-bench-") as tmp:
        for n in sizes:
            if clients == "light":
                r = fly_light(n, seconds, Path(tmp), processes)
            else:
                r = fly(n, seconds, Path(tmp), processes)
            print(f"fleet_bench: {r}", file=sys.stderr, flush=True)
            name = f"fleet of {n}{tag}"
            rows.append((f"{name}: vehicles kept OFFBOARD", f"{r['kept_offboard']}/{n}",
                         "vehicles"))
            rows.append((f"{name}: setpoint rate, worst / median drone",
                         f"{r['min_rate_share']:.0%} / {r['median_rate_share']:.0%}",
                         f"of {SETPOINT_HZ:g} Hz"))
            rows.append((f"{name}: time in OFFBOARD judged, shortest / median drone",
                         f"{r['min_offboard_s']:.1f} / {r['median_offboard_s']:.1f}", "s"))
            if "mock_cpu_share" in r:
                rows.append((f"{name}: CPU of the mock vehicles and world (all processes)",
                             f"{r['mock_cpu_share']:.0%}", "of a core"))
            if "mock_us_per_frame" in r:
                rows.append((f"{name}: CPU of the mock per vehicle / per telemetry frame received",
                             f"{r['mock_cpu_share_per_vehicle']:.2%} / "
                             f"{r['mock_us_per_frame']:.0f} us",
                             "of a core / CPU"))
                rows.append((f"{name}: load average (1 min) at the end of the window",
                             f"{r['load_average_1min']:.1f}", "tasks"))
            if "companion_cpu_share" in r:
                rows.append((f"{name}: CPU per companion, median (all companions)",
                             f"{r['companion_cpu_share']:.1%} ({r['companions_cpu_share']:.0%})",
                             "of a core"))
            if "client_cpu_share" in r:
                rows.append((f"{name}: CPU of the light clients (one process)",
                             f"{r['client_cpu_share']:.0%}", "of a core"))
                rows.append((f"{name}: telemetry received, worst / median drone",
                             f"{r['min_telemetry_share']:.0%} / "
                             f"{r['median_telemetry_share']:.0%}",
                             f"of PX4's {TELEMETRY_HZ:.0f} frames/s"))
            if r["passed"]:
                best = n
            else:
                rows.append((f"{name}: first failure", str(r["why"]) or "rate < 90 %", ""))
                break
    rows.append((f"largest fleet flown in real time{tag} (OFFBOARD kept, >= 90 % setpoint rate)",
                 str(best), "drones"))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.fleet_bench")
    ap.add_argument("--sizes", default="5,10,20,30,40,50")
    ap.add_argument("--seconds", type=float, default=25.0)
    ap.add_argument("--clients", choices=["companions", "light", "both"], default="both",
                    help="one companion process per drone, or this process's minimal clients "
                         "(the mock's own capacity), or both one after the other")
    ap.add_argument("--light-sizes", default="50,100",
                    help="the light clients' sizes with --clients both")
    ap.add_argument("--processes", type=int, default=None, metavar="K",
                    help="sim-vehicle processes (default: sim-vehicle's own choice)")
    args = ap.parse_args(argv)
    sizes = tuple(int(x) for x in args.sizes.split(","))
    if args.clients == "light" and args.sizes == ap.get_default("sizes"):
        sizes = tuple(int(x) for x in args.light_sizes.split(","))
    rows = run(sizes, args.seconds, args.clients, args.processes,
               tuple(int(x) for x in args.light_sizes.split(",")))
    width = max(len(r[0]) for r in rows)
    for name, value, unit in rows:
        print(f"{name:<{width}}  {value:>10}  {unit}")
    print(json.dumps({"rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
