"""CPU cost of the world's simulated sensors per sim step: ``run() -> [(name, value, unit)]``.

On missions/default.toml (3 drones, 5 walking obstacles) with the default scanner (72
sectors): one scan of every drone (``SensorModel.poll``, OBSTACLE_DISTANCE built), one relay
round (``TeamRelay.poll``: GLOBAL_POSITION_INT and HEARTBEAT of every vehicle packed and
fanned out to the others), one ADS-B message and one perimeter write (GeoJSON, fsync,
rename). Process CPU time (``time.process_time``), so other work on the machine matters
less than for wall time; the median of repeated batches. Run: ``python -m tools.bench_sim_sensors``.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from companion.frames import LocalFrame
from companion.mission import Adsb, load
from sim_vehicle.adsb import AdsbTrack
from sim_vehicle.cli import build_vehicles
from sim_vehicle.live_world import LiveWorld
from sim_vehicle.perimeter import PerimeterWriter
from sim_vehicle.sensors import SensorModel
from sim_vehicle.team import TeamRelay

Row = tuple[str, float | str, str]
MISSION = "missions/default.toml"


def _cpu_us(fn: Callable[[int], object], n: int, batches: int = 7) -> float:
    """Median CPU microseconds per call of ``fn(k)`` over ``batches`` batches of ``n``."""
    per = []
    k = 0
    for _ in range(batches):
        t0 = time.process_time()
        for _ in range(n):
            fn(k)
            k += 1
        per.append((time.process_time() - t0) / n * 1e6)
    return statistics.median(per)


def run() -> list[Row]:
    mission = load(MISSION)
    world = LiveWorld(mission)
    vehicles = build_vehicles(mission, "px4", startup_s=0.0)
    for v in vehicles:
        v.advance(0.0)
    pos = np.array([v.position_ned for v in vehicles])
    yaws = np.zeros(len(vehicles))
    model = SensorModel(mission)
    period = model.period_s
    scan_us = _cpu_us(lambda k: model.poll(k * period, pos, yaws, world.obstacles[0]), 200)
    sensor = mission.world.obstacle_sensor
    build_us = _cpu_us(lambda k: [s.message(sensor) for s in
                                  model.poll((k + 10_000) * period, pos, yaws,
                                             world.obstacles[0])], 200)
    relay = TeamRelay(vehicles)
    relay_us = _cpu_us(lambda k: relay.poll(k * 1.0), 200)
    frame = LocalFrame(vehicles[0].origin)
    # Slow enough to stay within reception range for every call: each one builds a message.
    track = AdsbTrack(Adsb(start=(-1000.0, 0.0), heading_deg=0.0, speed_m_s=1.0), frame)
    adsb_us = _cpu_us(lambda k: track.poll(k * track.period_s), 200)
    with tempfile.TemporaryDirectory() as tmp:
        writer = PerimeterWriter(Path(tmp) / "fire.geojson", frame, mission.name)
        rings = [world.fire_rings(t) for t in np.arange(0.0, 60.0, 1.0)]
        write_us = _cpu_us(lambda k: writer.poll(float(k), rings[k % len(rings)] if k % 2
                                                 else [r + 0.01 * k for r in rings[0]]), 20)
    n = len(vehicles)
    return [
        (f"sim sensors: scan of {n} drones, {sensor.sectors} sectors (CPU)", round(scan_us, 1),
         "us"),
        (f"sim sensors: scan + OBSTACLE_DISTANCE build, {n} drones (CPU)", round(build_us, 1),
         "us"),
        (f"sim sensors: team relay round, {n} vehicles (CPU)", round(relay_us, 1), "us"),
        ("sim sensors: one ADSB_VEHICLE (CPU)", round(adsb_us, 1), "us"),
        ("sim sensors: one perimeter write, atomic with fsync (CPU)", round(write_us, 1), "us"),
    ]


def main() -> None:
    for name, value, unit in run():
        print(f"{name:64s} {value:>10} {unit}")


if __name__ == "__main__":
    main()
