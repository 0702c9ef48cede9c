"""Benchmark: the cost of assembling an observation from the sensor sources inside the
companion's 20 Hz loop (``companion.sources.compose.SensorPerception``), target p99 < 1 ms.

    python -m tools.bench_sensors [--seconds S]

The goodson mission (a geodetic mission, its real 110-vertex NIFC perimeter as the fire
file), drone uav1 flying north at 3 m/s; inputs at a real drone's rates: LOCAL_POSITION_NED
30 Hz, ATTITUDE 10 Hz, GLOBAL_POSITION_INT 5 Hz, a 72-sector OBSTACLE_DISTANCE at 10 Hz
(a 60-degree field of view, 12 returns), every other drone's GLOBAL_POSITION_INT at 5 Hz on
the team link, one ADS-B aircraft at 1 Hz inside the window. The messages are real MAVLink 2
frames decoded by the companion's codec before the clock starts (decoding is the link's cost,
measured by tools.bench_companion).

Measured per 20 Hz tick, in CPU time of this thread (``time.thread_time_ns``: another
process's load on a shared machine does not count, a preemption does not either): ``poll``
(fade, expire, the perimeter's stat check, compose, encode) plus the flight's validation of
the composed datagram (``PerceptionFeed.receive``), the whole path a decision's observation
takes; and separately the sources' ``receive`` per message.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from companion.frames import LocalFrame, PositionNed
from companion.mission import load
from companion.perception import PerceptionFeed
from companion.sources import obstacles
from companion.sources.compose import SensorPerception, SensorsConfig
from companion.sources.obstacles import UINT16_MAX
from companion.wire.codec import Codec, dialect

MISSION = "missions/goodson.toml"
TICK_S = 0.05  # the 20 Hz loop


def _wire(msg: object, sysid: int, compid: int = 1) -> object:
    (out,) = Codec(255, 190).feed(Codec(sysid, compid).encode(msg))  # type: ignore[arg-type]
    return out


def _percentile_us(ns: list[int], q: float) -> float:
    return float(np.percentile(np.asarray(ns, dtype=np.float64), q)) / 1000.0


def measure(seconds: float = 30.0) -> dict[str, float]:
    obstacles.warm_up()  # as the companion does before it touches the vehicle
    mission = load(MISSION)
    assert mission.origin is not None
    frame = LocalFrame(mission.origin)
    me = mission.drones[0]
    with tempfile.TemporaryDirectory() as tmp:
        fire = Path(tmp) / "perimeter.geojson"
        fire.write_bytes((Path(MISSION).parent / "goodson_2026.geojson").read_bytes())
        sp = SensorPerception(mission, me.id, SensorsConfig(team_url="udpin:0.0.0.0:1",
                                                            fire_path=fire),
                              origin=lambda: mission.origin)
        feed = PerceptionFeed(me.id, mission.companion.stale_after_s)
        tick_ns: list[int] = []
        receive_ns: list[int] = []
        composed = 0
        ticks = int(seconds / TICK_S)
        next_in = {"lpn": 0.0, "att": 0.0, "gpi": 0.0, "od": 0.0, "team": 0.0, "adsb": 0.0}
        period = {"lpn": 1 / 30, "att": 0.1, "gpi": 0.2, "od": 0.1, "team": 0.2, "adsb": 1.0}
        dist = [UINT16_MAX] * 72
        for i in range(-6, 6):  # 60 degrees ahead, 12 returns, 8..20 m
            dist[i % 72] = 800 + 100 * abs(i)
        t = 0.0
        for _ in range(ticks):
            t += TICK_S
            north = me.start[0] + 3.0 * t
            geo = frame.to_geo(PositionNed(north, me.start[1], -mission.altitude_m))
            boot_ms = int(t * 1000)
            inputs = []
            for kind in next_in:
                while next_in[kind] <= t:
                    next_in[kind] += period[kind]
                    if kind == "lpn":
                        inputs.append((_wire(dialect.MAVLink_local_position_ned_message(
                            boot_ms, north, me.start[1], -mission.altitude_m, 3, 0, 0),
                            me.system_id), False))
                    elif kind == "att":
                        inputs.append((_wire(dialect.MAVLink_attitude_message(
                            boot_ms, 0, 0, 0.1, 0, 0, 0), me.system_id), False))
                    elif kind == "gpi":
                        inputs.append((_wire(dialect.MAVLink_global_position_int_message(
                            boot_ms, round(geo.lat_deg * 1e7), round(geo.lon_deg * 1e7),
                            round(geo.alt_amsl_m * 1000), 40000, 300, 0, 0, 573),
                            me.system_id), False))
                    elif kind == "od":
                        inputs.append((_wire(dialect.MAVLink_obstacle_distance_message(
                            boot_ms * 1000, 0, dist, 5, 20, 4000, 0.0, 0.0,
                            dialect.MAV_FRAME_BODY_FRD), me.system_id, 158), False))
                    elif kind == "team":
                        for d in mission.drones[1:]:
                            g = frame.to_geo(PositionNed(d.start[0] + 3.0 * t, d.start[1], 0))
                            inputs.append((_wire(dialect.MAVLink_global_position_int_message(
                                boot_ms, round(g.lat_deg * 1e7), round(g.lon_deg * 1e7),
                                round(geo.alt_amsl_m * 1000), 40000, 300, 0, 0, 0),
                                d.system_id), True))
                    else:
                        g = frame.to_geo(PositionNed(north + 400.0, 300.0, 0))
                        inputs.append((_wire(dialect.MAVLink_adsb_vehicle_message(
                            0xA1B2C3, round(g.lat_deg * 1e7), round(g.lon_deg * 1e7), 1,
                            round((geo.alt_amsl_m + 100) * 1000), 9000, 4000, 0, b"TANKER1",
                            14, 0, 3, 0), me.system_id), False))
            for msg, team in inputs:
                t0 = time.thread_time_ns()
                sp.receive(msg, t, team=team)
                receive_ns.append(time.thread_time_ns() - t0)
            t0 = time.thread_time_ns()
            data = sp.poll(t)
            if data is not None:
                feed.receive(data, t)
            tick_ns.append(time.thread_time_ns() - t0)
            composed += data is not None
    assert composed > 0.9 * ticks / 2, f"only {composed} observations composed"
    assert feed.latest is not None
    assert len(feed.latest.rings) == 1
    assert math.isfinite(feed.latest.obstacles.sum())
    return {
        "tick_p50_us": _percentile_us(tick_ns, 50), "tick_p99_us": _percentile_us(tick_ns, 99),
        "tick_max_us": max(tick_ns) / 1000.0,
        "receive_p50_us": _percentile_us(receive_ns, 50),
        "receive_p99_us": _percentile_us(receive_ns, 99),
        "ticks": float(ticks), "composed": float(composed),
        "obstacles": float(len(feed.latest.obstacles)),
    }


def run(seconds: float = 30.0) -> list[tuple[str, float | str, str]]:
    r = measure(seconds)
    return [
        ("sensors: observation assembly per 20 Hz tick, p99 (CPU)", round(r["tick_p99_us"], 1),
         "us (target < 1000)"),
        ("sensors: observation assembly per 20 Hz tick, p50 (CPU)", round(r["tick_p50_us"], 1),
         "us"),
        ("sensors: one message into the sources, p99 (CPU)", round(r["receive_p99_us"], 1),
         "us"),
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="simulated flight time")
    args = ap.parse_args()
    print(json.dumps(measure(args.seconds), indent=1))


if __name__ == "__main__":
    main()
