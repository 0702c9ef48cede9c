"""``sim-vehicle``: one mock vehicle per drone of a mission, and the world around them.

    sim-vehicle MISSION [--autopilot px4|ardupilot] [--speed K] [--startup-s S] [--loss P]
                [--delay-ms D] [--corrupt P] [--silent S:D] [--gps-loss S:D]
                [--perception-stall S:D] [--seed S] [--log DIR] [--ready-file F]
                [--processes K]
    sim-vehicle MISSION --world-only --vehicle ID=URL [--vehicle ID=URL ...]
    sim-vehicle MISSION --sensors [--team-port-base B] [--fire-file F] [--no-datagrams]

PX4 vehicles send to 127.0.0.1:14540+i as PX4 SITL does (``udpin:0.0.0.0:14540+i`` finds
them); ArduPilot vehicles listen on TCP 5760+10i as SITL ``-I i``. Each vehicle boots cold,
with its autopilot's real start-up (ArduPilot armable after about 39 s, PX4 after 14 s; see
``sim_vehicle.startup``); ``--startup-s S`` makes it S seconds of sim time (0: ready at once).
The world sends drone i's perception datagrams (docs/perception.md) to 127.0.0.1:<perception
port base + i>. With ``--world-only`` no mock vehicle runs: each drone's true position comes
from its vehicle's own telemetry (SITL or a real drone against a virtual fire), and the
vehicle is never commanded: the world only asks for position streams and the vehicle's local
origin.

Frames: the world runs in the mission frame; drone i's perception is sent in its vehicle's
local NED frame (docs/perception.md). The mock vehicles' local origin is the mission's origin,
so there that is the mission frame as is; with ``--world-only`` each vehicle's origin is
learnt from its GPS_GLOBAL_ORIGIN (HOME_POSITION as a fallback), and for a geodetic mission a
drone gets no perception until its vehicle's origin is known.

Simulated sensors (docs/sim-sensors.md; mock vehicles only): ``--sensors`` puts each
vehicle's OBSTACLE_DISTANCE (the mission's ``[world.obstacle_sensor]``) and, with
``[world.adsb]``, an aircraft's ADSB_VEHICLE on its link; ``--team-port-base B`` relays
every vehicle's GLOBAL_POSITION_INT and HEARTBEAT to drone i's team link at
127.0.0.1:B+i (``udpin:127.0.0.1:B+i`` hears it), with the link faults; ``--fire-file F``
keeps F a GeoJSON perimeter of the fire as it moves; ``--no-datagrams`` sends no perception
datagram (the sensors are all there is).

A large fleet is split over ``--processes K`` processes (default: one per 40 vehicles, at most
one per core), the world in the first one seeing every vehicle (``sim_vehicle.shards``). The
simulated sensors need every vehicle in one server: with them the fleet stays in one process.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import signal
import socket
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO, Any

import numpy as np

from companion.frames import GeoPoint
from companion.mission import Mission, MissionError, load
from sim_vehicle.faults import Window, stalled
from sim_vehicle.live_world import LiveWorld, origin_as_sent
from sim_vehicle.server import Faults, MockVehicleServer, read_signing_key
from sim_vehicle.shards import (
    VEHICLES_PER_PROCESS,
    SharedPositions,
    Worker,
    default_processes,
    shard_plan,
    shard_seed,
)
from sim_vehicle.vehicle import DEFAULT_ORIGIN, Personality, Vehicle, VehicleLimits

TRUTH_PERIOD_S = 0.5  # sim seconds between truth snapshots in world.jsonl


def build_vehicles(mission: Mission, autopilot: str,
                   params: dict[str, float] | None = None,
                   gps_outages: Sequence[tuple[float, float]] = (),
                   startup_s: float | None = None,
                   battery_drain_pct_s: float | None = None) -> list[Vehicle]:
    """One mock vehicle per drone, at its start, sharing the mission's local frame.

    ``params`` overrides autopilot parameters by name; an unknown name is an error.
    ``gps_outages``: (start_s, duration_s) windows without GPS, the same for every vehicle.
    ``startup_s``: boot to armable (None: the autopilot's real start-up).
    ``battery_drain_pct_s``: while armed (None: the mock's default; 0: never drains).
    """
    limits = VehicleLimits(
        max_speed_h_m_s=mission.vehicle.max_speed_m_s,
        max_accel_h_m_s2=mission.vehicle.max_accel_m_s2,
        max_climb_m_s=mission.vehicle.max_climb_m_s,
    )
    if battery_drain_pct_s is not None:
        limits = replace(limits, battery_drain_pct_s=battery_drain_pct_s)
    origin = mission.origin or DEFAULT_ORIGIN
    vehicles = [
        Vehicle(Personality(autopilot), system_id=d.system_id, origin=origin,
                start_north_m=d.start[0], start_east_m=d.start[1], limits=limits,
                gps_outages=gps_outages, startup_s=startup_s)
        for d in mission.drones
    ]
    for name, value in (params or {}).items():
        for v in vehicles:
            if not v.set_param(name, value):
                raise ValueError(f"{autopilot} has no parameter {name!r}")
    return vehicles


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        if not sep or not name:
            raise ValueError
        return name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}") from None


class WorldLog:
    """world.jsonl: a header, truth snapshots and collision events; flushed per line."""

    def __init__(self, path: Path | None) -> None:
        self._file: IO[str] | None = None
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._file = path.open("w", encoding="utf-8")

    def write(self, record: dict[str, Any]) -> None:
        if self._file is not None:
            self._file.write(json.dumps(record, separators=(",", ":")) + "\n")
            self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


OriginSource = Callable[[], list[tuple[GeoPoint, str] | None]]


class WorldRunner:
    """Feeds a LiveWorld with true positions and sends its datagrams over UDP.

    ``origins`` (world-only): each vehicle's local origin and its source, or None while not
    known; a change is handed to the world (perception frames), printed and logged.
    """

    def __init__(self, world: LiveWorld, ports: list[int], log: WorldLog,
                 positions: Callable[[], np.ndarray], origins: OriginSource | None = None,
                 stalls: tuple[Window, ...] = ()) -> None:
        self.world, self.ports, self.log, self.positions = world, ports, log, positions
        self.origins = origins
        self.stalls = stalls  # perception stalls: the datagrams due then are never sent
        self.stalled = 0
        self._origins: list[GeoPoint | None] = [None] * world.n
        self._told_held = [False] * world.n
        self._told_local = False
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.next_truth_s = 0.0
        self.sent = 0
        self.send_errors = 0
        self.send_datagrams = True  # False: the world computes, but sends no datagram
        self._logged_collisions = 0
        log.write({"event": "header", **world.header()})

    def _update_origins(self, now_s: float) -> None:
        assert self.origins is not None
        ids = [d.id for d in self.world.mission.drones]
        for i, known in enumerate(self.origins()):
            point = None if known is None else known[0]
            if point == self._origins[i]:
                continue
            self._origins[i] = point
            self.world.set_vehicle_origin(i, point)
            if known is None:
                continue
            o, source = known
            print(f"world: {ids[i]}: vehicle origin {o.lat_deg:.7f}, {o.lon_deg:.7f}, "
                  f"{o.alt_amsl_m:.2f} m ({source}); perception in its frame"
                  + (f" ({self.world.held[i]} datagram(s) held before)"
                     if self.world.held[i] else ""), flush=True)
            self.log.write({"event": "origin", "t_s": round(now_s, 3), "drone": ids[i],
                            "lat_deg": o.lat_deg, "lon_deg": o.lon_deg,
                            "alt_amsl_m": o.alt_amsl_m, "source": source,
                            "held": self.world.held[i]})
        if self.world.mission.frame is None:
            seen = {(o.lat_deg, o.lon_deg) for o in self._origins if o is not None}
            if len(seen) > 1 and not self._told_local:
                self._told_local = True
                print("world: warning: a local mission, but the vehicles' local origins "
                      "differ: each drone's frame is taken as the mission's", flush=True)

    def on_step(self, now_s: float) -> None:
        if self.origins is not None:
            self._update_origins(now_s)
        pos = self.positions()
        out = self.world.step(now_s, pos)
        for i, n in enumerate(self.world.held):
            if n and not self._told_held[i] and not self.world.perceiving(i):
                self._told_held[i] = True
                print(f"world: {self.world.mission.drones[i].id}: vehicle origin not known yet "
                      "(GPS_GLOBAL_ORIGIN or HOME_POSITION): its perception is held",
                      flush=True)
        if out and stalled(self.stalls, now_s):
            self.stalled += len(out)
            out = []
        for i, data in out if self.send_datagrams else ():
            try:
                self.sock.sendto(data, ("127.0.0.1", self.ports[i]))
                self.sent += 1
            except OSError:  # nobody listening yet, or a full buffer: the feed goes on
                self.send_errors += 1
        for c in self.world.collisions[self._logged_collisions:]:
            self.log.write({"event": "collision", "t_s": round(c.time_s, 3), "drone": c.drone,
                            "kind": c.kind, "other": c.other,
                            "distance_m": round(c.distance_m, 3)})
        self._logged_collisions = len(self.world.collisions)
        if now_s >= self.next_truth_s:
            self.next_truth_s = now_s + TRUTH_PERIOD_S
            self.log.write({"event": "truth", **self.world.truth(now_s, pos)})

    def close(self) -> None:
        end: dict[str, Any] = {"event": "end", "collisions": len(self.world.collisions),
                               "min_obstacle_distance_m": _finite(self.world.min_obstacle_m),
                               "min_drone_distance_m": _finite(self.world.min_drone_m)}
        if any(self.world.held):
            end["perception_held"] = list(self.world.held)
        if self.stalled:
            end["perception_stalled"] = self.stalled
        self.log.write(end)
        self.sock.close()


def _finite(a: np.ndarray) -> list[float | None]:
    return [round(float(x), 3) if np.isfinite(x) else None for x in a]


def _window(text: str) -> tuple[float, float]:
    start, sep, duration = text.partition(":")
    try:
        if not sep:
            raise ValueError
        window = (float(start), float(duration))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START_S:DURATION_S, got {text!r}") from None
    if window[0] < 0 or window[1] <= 0:
        raise argparse.ArgumentTypeError(f"start must be >= 0 and duration > 0, got {text!r}")
    return window


def _non_negative(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not value >= 0.0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="sim-vehicle", description=__doc__.split("\n\n")[0])
    ap.add_argument("mission")
    ap.add_argument("--autopilot", choices=["px4", "ardupilot"], default="px4")
    ap.add_argument("--speed", type=float, default=1.0, help="sim time / wall time")
    ap.add_argument("--startup-s", type=_non_negative, default=None, metavar="S",
                    help="sim seconds from boot until the vehicles are armable (default: the "
                         "autopilot's real start-up; 0: ready at once)")
    ap.add_argument("--loss", type=float, default=0.0, help="packet loss probability")
    ap.add_argument("--delay-ms", type=float, default=0.0)
    ap.add_argument("--corrupt", type=float, default=0.0, help="byte corruption probability")
    ap.add_argument("--reorder", type=float, default=0.0)
    ap.add_argument("--silent", type=_window, default=None, metavar="START_S:DURATION_S",
                    help="the link carries nothing in either direction for this sim window")
    ap.add_argument("--unacked-command", type=int, action="append", default=[], metavar="CMD",
                    help="execute MAV_CMD CMD but never send its COMMAND_ACK (repeatable)")
    ap.add_argument("--gps-loss", type=_window, action="append", default=[],
                    metavar="START_S:DURATION_S", help="GPS outage on every vehicle")
    ap.add_argument("--perception-stall", type=_window, action="append", default=[],
                    metavar="START_S:DURATION_S",
                    help="no perception datagram to any drone in this sim window (repeatable)")
    ap.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                    help="set an autopilot parameter on every vehicle (e.g. COM_OF_LOSS_T=2)")
    ap.add_argument("--battery-drain-pct-s", type=_non_negative, default=None, metavar="PCT",
                    help="battery drain while armed, %% per sim second (0: never empties, as "
                         "battery swaps between repeated missions; tools.soak)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the link faults")
    ap.add_argument("--episode", type=int, default=0, help="which episode's world to run")
    ap.add_argument("--signing-key", help="MAVLink 2 signing key file")
    ap.add_argument("--px4-port-base", type=int, default=14540,
                    help="PX4 vehicle i sends to 127.0.0.1:BASE+i")
    ap.add_argument("--tcp-port-base", type=int, default=5760,
                    help="ArduPilot vehicle i listens on BASE+10*i")
    ap.add_argument("--perception-port-base", type=int, default=None,
                    help="drone i's perception goes to 127.0.0.1:BASE+i (default: mission's)")
    ap.add_argument("--log", type=Path, help="write DIR/world.jsonl (truth and collisions)")
    ap.add_argument("--ready-file", type=Path, help="write the vehicles' URLs here as JSON")
    ap.add_argument("--duration", type=float, default=None, help="stop after this sim time")
    ap.add_argument("--world-only", action="store_true")
    _sensor_options(ap)
    ap.add_argument("--vehicle", action="append", default=[], metavar="ID=URL")
    ap.add_argument("--processes", type=int, default=None, metavar="K",
                    help="split the vehicles over K processes, the world in the first "
                         f"(default: one per {VEHICLES_PER_PROCESS} vehicles, at most one "
                         "per core)")
    return ap.parse_args(argv)


def _sensor_options(ap: argparse.ArgumentParser) -> None:
    g = ap.add_argument_group("simulated sensors (docs/sim-sensors.md)")
    g.add_argument("--sensors", action="store_true",
                   help="OBSTACLE_DISTANCE (and ADSB_VEHICLE with [world.adsb]) on the "
                        "vehicle links")
    g.add_argument("--team-port-base", type=int, default=None, metavar="B",
                   help="relay every vehicle's GLOBAL_POSITION_INT to drone i at 127.0.0.1:B+i")
    g.add_argument("--fire-file", type=Path, default=None, metavar="F",
                   help="keep F a GeoJSON fire perimeter, rewritten as the fire moves")
    g.add_argument("--no-datagrams", action="store_true",
                   help="send no perception datagram")


def _sensor_feed(args: argparse.Namespace, world: LiveWorld, server: MockVehicleServer,
                 vehicles: list[Vehicle], faults: Faults, key: bytes | None) -> Any:
    """The simulated sensors' step hook, or None when none is asked for."""
    if not (args.sensors or args.team_port_base is not None or args.fire_file is not None):
        return None
    from sim_vehicle.sensor_feed import SensorFeed

    n = len(vehicles)
    team = None if args.team_port_base is None else [args.team_port_base + i for i in range(n)]
    feed = SensorFeed(world, server, vehicles, obstacle_sensor=args.sensors, team_ports=team,
                      fire_file=args.fire_file, faults=faults, seed=args.seed,
                      signing_key=key)
    server.add_step_hook(feed.on_step)
    return feed


@dataclass
class _Shards:
    """A fleet split over processes (``sim_vehicle.shards``): this process serves ``plan[0]``."""

    plan: list[list[int]]
    shared: SharedPositions
    start_wall_s: float
    workers: list[Worker] = field(default_factory=list)


def _shard_server(args: argparse.Namespace, vehicles: list[Vehicle], indices: list[int],
                  shard: int, start_wall_s: float | None) -> MockVehicleServer:
    """The server of the vehicles ``indices`` of the fleet (all of them in one process)."""
    if args.autopilot == "px4":
        ports: list[int] = [0] * len(indices)
        remote: list[int | None] | None = [args.px4_port_base + i for i in indices]
    else:
        ports = [args.tcp_port_base + 10 * i for i in indices]
        remote = None
    faults = Faults(
        loss_p=args.loss, delay_ms=args.delay_ms, corrupt_p=args.corrupt, reorder_p=args.reorder,
        silent_start_s=args.silent[0] if args.silent else None,
        silent_duration_s=args.silent[1] if args.silent else 0.0,
        unacked_commands=frozenset(args.unacked_command),
    )
    key = read_signing_key(args.signing_key) if args.signing_key else None
    return MockVehicleServer([vehicles[i] for i in indices], ports=ports, remote_ports=remote,
                             speed=args.speed, faults=faults,
                             seed=shard_seed(args.seed, shard),  # type: ignore[arg-type]
                             signing_key=key, start_wall_s=start_wall_s, link_ids=indices)


def _addresses(server: MockVehicleServer, indices: list[int]) -> dict[int, dict[str, Any]]:
    return {i: {"url": server.client_url(k), "address": list(server.address(k))}
            for k, i in enumerate(indices)}


def _shard_process(conn: Any, parent_pid: int, args: argparse.Namespace, mission: Mission,
                   shard: int, indices: list[int], shared: SharedPositions,
                   start_wall_s: float) -> None:
    """A forked shard: serve ``indices``, publish their positions every physics step, report
    the addresses on ``conn``; until SIGTERM/SIGINT, the end of ``--duration`` or the parent's
    death."""

    async def serve() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        vehicles = build_vehicles(mission, args.autopilot, dict(args.param),
                                  tuple(args.gps_loss), args.startup_s,
                                  args.battery_drain_pct_s)
        try:
            server = _shard_server(args, vehicles, indices, shard, start_wall_s)
            await server.start()
        except (OSError, ValueError) as exc:
            conn.send({"error": f"shard {shard}: {exc}"})
            return
        try:
            server.add_step_hook(lambda _now_s: shared.write(indices, server.step_positions_ned()))
            conn.send({"vehicles": _addresses(server, indices)})
            while not stop.is_set() and os.getppid() == parent_pid:
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(0.2):
                        await stop.wait()
                if args.duration is not None and server.now_s() >= args.duration:
                    break
        finally:
            await server.close()

    asyncio.run(serve())


async def _shard_addresses(shards: _Shards) -> dict[int, dict[str, Any]]:
    """What every worker reported once its server started (an error: OSError)."""
    found: dict[int, dict[str, Any]] = {}
    deadline = time.monotonic() + 120.0  # a loaded host: each worker builds its vehicles
    for w in shards.workers:
        while not w.conn.poll():
            if not w.process.is_alive():
                raise OSError(f"shard {w.shard} exited (code {w.process.exitcode})")
            if time.monotonic() > deadline:
                raise OSError(f"shard {w.shard} did not start")
            await asyncio.sleep(0.05)
        report = w.conn.recv()
        if "error" in report:
            raise OSError(report["error"])
        found.update(report["vehicles"])
    return found


async def _serve(args: argparse.Namespace, mission: Mission, stop: asyncio.Event,
                 shards: _Shards | None = None) -> int:
    vehicles = build_vehicles(mission, args.autopilot, dict(args.param), tuple(args.gps_loss),
                              args.startup_s, args.battery_drain_pct_s)
    n = len(vehicles)
    local = shards.plan[0] if shards is not None else list(range(n))
    pbase = args.perception_port_base or mission.companion.perception_port_base
    log = WorldLog(args.log / "world.jsonl" if args.log else None)
    server = _shard_server(args, vehicles, local, 0,
                           shards.start_wall_s if shards is not None else None)
    async with server:
        addresses = _addresses(server, local)
        if shards is not None:
            addresses.update(await _shard_addresses(shards))
            shared = shards.shared

            def positions() -> np.ndarray:
                # This shard's rows as of this very step, the others' as of their last one.
                shared.write(local, server.step_positions_ned())
                return shared.read()
        else:
            def positions() -> np.ndarray:
                return np.array(server.step_positions_ned())
        # Each drone's frame: its mock vehicle's origin as GPS_GLOBAL_ORIGIN carries it (the
        # mission's origin: an exact identity, the perception in the mission frame as is).
        world = LiveWorld(mission, args.episode,
                          vehicle_origins=[origin_as_sent(v.origin) for v in vehicles])
        runner = WorldRunner(world, [pbase + i for i in range(n)], log, positions,
                             stalls=tuple(Window(*w) for w in args.perception_stall))
        server.add_step_hook(runner.on_step)
        runner.send_datagrams = not args.no_datagrams
        # The key the server already read: the file is read once, so both sign alike.
        feed = _sensor_feed(args, world, server, vehicles, server.faults, server.signing_key)
        ready = {
            "vehicles": [{"id": d.id, "system_id": d.system_id, **addresses[i]}
                         for i, d in enumerate(mission.drones)],
            "perception_ports": [pbase + i for i in range(n)],
            "autopilot": args.autopilot,
            "speed": args.speed,
            "processes": len(shards.plan) if shards is not None else 1,
        }
        if args.ready_file:
            tmp = args.ready_file.with_suffix(".tmp")
            tmp.write_text(json.dumps(ready))
            tmp.replace(args.ready_file)  # atomic: a reader never sees half a file
        for v in ready["vehicles"]:
            print(f"{v['id']}: system {v['system_id']} at {v['url']}", flush=True)
        if shards is not None:
            print(f"sim-vehicle: {n} vehicles in {len(shards.plan)} processes "
                  f"({', '.join(str(len(p)) for p in shards.plan)})", flush=True)
        try:
            while not stop.is_set():
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(0.2):
                        await stop.wait()
                if args.duration is not None and server.now_s() >= args.duration:
                    break
                if shards is not None and not all(w.process.is_alive()
                                                  for w in shards.workers):
                    print("sim-vehicle: a shard process ended; stopping", flush=True)
                    break
        finally:
            if feed is not None:
                feed.close()
                log.write({"event": "sensors", **feed.summary()})
            # What each autopilot did (failsafes, GPS lost, disarms), for tools.faults (this
            # process's vehicles: a split fleet's others are in their own processes).
            for i in local:
                log.write({"event": "vehicle_events", "drone": mission.drones[i].id,
                           "events": [[round(t, 3), name] for t, name in vehicles[i].events]})
            runner.close()
            log.close()
            print(f"world: {len(world.collisions)} collision(s), {runner.sent} datagrams sent"
                  + (f", {runner.stalled} stalled" if runner.stalled else ""), flush=True)
    return 0


async def _world_only(args: argparse.Namespace, mission: Mission, stop: asyncio.Event) -> int:
    from sim_vehicle.telemetry import TelemetryPositions

    urls: dict[str, str] = {}
    for spec in args.vehicle:
        vid, sep, url = spec.partition("=")
        if not sep:
            raise SystemExit(f"sim-vehicle: --vehicle wants ID=URL, got {spec!r}")
        mission.drone(vid)
        urls[vid] = url
    missing = [d.id for d in mission.drones if d.id not in urls]
    if missing:
        raise SystemExit(f"sim-vehicle: --world-only needs --vehicle for {', '.join(missing)}")
    pbase = args.perception_port_base or mission.companion.perception_port_base
    log = WorldLog(args.log / "world.jsonl" if args.log else None)
    n = len(mission.drones)
    world = LiveWorld(mission, args.episode, vehicle_origins=[None] * n)  # learnt from telemetry
    async with TelemetryPositions(mission, urls) as source:
        runner = WorldRunner(world, [pbase + i for i in range(n)], log,
                             source.positions, source.origins)
        t0 = time.monotonic()
        try:
            while not stop.is_set():
                now_s = time.monotonic() - t0
                if args.duration is not None and now_s >= args.duration:
                    break
                runner.on_step(now_s)
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(0.02):
                        await stop.wait()
        finally:
            runner.close()
            log.close()
            held = f", held {sum(world.held)} (vehicle origin unknown)" if any(world.held) else ""
            print(f"world: {len(world.collisions)} collision(s), {runner.sent} datagrams sent"
                  f"{held}", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.world_only and (args.sensors or args.team_port_base is not None
                            or args.fire_file is not None or args.no_datagrams):
        print("sim-vehicle: --sensors, --team-port-base, --fire-file and --no-datagrams need "
              "the mock vehicles (not --world-only)", file=sys.stderr)
        return 2
    try:
        mission = load(args.mission)
    except MissionError as exc:
        print(f"sim-vehicle: {exc}", file=sys.stderr)
        return 2

    if args.processes is not None and args.processes < 1:
        print("sim-vehicle: --processes must be at least 1", file=sys.stderr)
        return 2
    n = len(mission.drones)
    sensors = args.sensors or args.team_port_base is not None or args.fire_file is not None
    if sensors and args.processes is not None and args.processes > 1:
        print("sim-vehicle: the simulated sensors need every vehicle in one process "
              "(--processes 1)", file=sys.stderr)
        return 2
    processes = 1 if sensors else (args.processes or default_processes(n))
    shards: _Shards | None = None
    if not args.world_only and processes > 1 and n > 1:
        # Forked before any event loop runs; each worker starts its own.
        plan = shard_plan(n, processes)
        shards = _Shards(plan, SharedPositions(n), time.monotonic())
        shards.workers = [Worker(k, _shard_process, (args, mission, k, plan[k], shards.shared,
                                                     shards.start_wall_s))
                          for k in range(1, len(plan))]

    async def run() -> int:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        if args.world_only:
            return await _world_only(args, mission, stop)
        return await _serve(args, mission, stop, shards)

    try:
        return asyncio.run(run())
    except (OSError, ValueError) as exc:
        print(f"sim-vehicle: {exc}", file=sys.stderr)
        return 1
    finally:
        for w in shards.workers if shards is not None else []:
            w.stop()


if __name__ == "__main__":
    sys.exit(main())
