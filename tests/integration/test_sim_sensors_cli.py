"""The simulated sensors as real processes: `sim-vehicle` started with the very arguments
`tools.fleet --perception sensors` gives it, heard with pymavlink alone (vehicle links and
team links), its perimeter file read with shapely; and, once the companion understands
`--perception sensors`, the whole fleet flown without a datagram."""

from __future__ import annotations

import asyncio
import json
import math
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from shapely.geometry import shape

from companion.frames import LocalFrame
from companion.mission import load
from sim_vehicle import messages
from sim_vehicle.server import Faults, MockVehicleServer
from sim_vehicle.vehicle import DEFAULT_ORIGIN, Personality, Vehicle
from tests import MISSIONS
from tests.integration.test_server_offboard_loss import RawClient
from tests.integration.test_sim_vehicle_cli import _stop
from tools._ports import free_block
from tools.fleet import perception_wiring

pytestmark = pytest.mark.integration
BIN = Path(sys.executable).parent

MISSION_TEXT = (MISSIONS / "small.toml").read_text() + """
[world.obstacle_sensor]
max_distance_m = 10.0
noise_sigma_m = 0.0

[world.adsb]
start = [-3000.0, 50.0]
heading_deg = 0.0
speed_m_s = 60.0
callsign = "TANKER9"
"""


def _collect(conns: dict[str, mavutil.mavfile], wall_s: float,
             enough: set[tuple[str, str, int]]) -> dict[tuple[str, str, int], object]:
    """The first message of each (link, type, source system) heard, until ``enough``
    have been heard or ``wall_s`` has passed (generous: a loaded machine is slow)."""
    seen: dict[tuple[str, str, int], object] = {}
    deadline = time.monotonic() + wall_s
    while time.monotonic() < deadline and not enough <= seen.keys():
        idle = True
        for name, conn in conns.items():
            msg = conn.recv_match(blocking=False)
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            idle = False
            seen.setdefault((name, msg.get_type(), msg.get_srcSystem()), msg)
        if idle:
            time.sleep(0.005)
    return seen


def test_sim_vehicle_feeds_the_sensors_path(tmp_path: Path) -> None:
    mission_path = tmp_path / "m.toml"
    mission_path.write_text(MISSION_TEXT)
    mission = load(mission_path)
    wiring = perception_wiring("sensors", 2, tmp_path)
    datagram = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    datagram.bind(("127.0.0.1", wiring.datagram_base))
    datagram.setblocking(False)
    mav_base = free_block(2)
    proc = subprocess.Popen(
        [str(BIN / "sim-vehicle"), str(mission_path), "--startup-s", "0",
         "--px4-port-base", str(mav_base), *wiring.sim_argv, "--log", str(tmp_path)],
        start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    conns: dict[str, mavutil.mavfile] = {}
    try:
        conns["uav1"] = mavutil.mavlink_connection(f"udpin:127.0.0.1:{mav_base}",
                                                   source_system=250)
        for i in range(2):
            # The companion's own --team URL, as the fleet gives it.
            url = wiring.companion(i)[wiring.companion(i).index("--team") + 1]
            conns[f"team{i}"] = mavutil.mavlink_connection(url, source_system=240 + i)
        want = {("uav1", "OBSTACLE_DISTANCE", 1), ("uav1", "ADSB_VEHICLE", 1),
                ("team0", "GLOBAL_POSITION_INT", 2), ("team0", "HEARTBEAT", 2),
                ("team1", "GLOBAL_POSITION_INT", 1)}
        seen = _collect(conns, 30.0, want)
        assert want <= seen.keys()
        time.sleep(1.0)  # a little more, to see what never comes
        seen.update({k: v for k, v in _collect(conns, 1.0, set()).items() if k not in seen})
    finally:
        for c in conns.values():
            c.close()
        rc = _stop(proc)
    assert rc == 0
    # A radio does not echo a vehicle's own telemetry back to it.
    assert ("team0", "GLOBAL_POSITION_INT", 1) not in seen
    assert ("team1", "GLOBAL_POSITION_INT", 2) not in seen
    # No datagram at all: the sensors are all there is.
    with pytest.raises(BlockingIOError):
        datagram.recv(65536)
    datagram.close()

    # Drone a at (0, -4), yaw 0 (north): the obstacle at (6.3, 0.7), radius 0.8, lies at a
    # body bearing of atan2(4.7, 6.3) = 36.7 degrees, its near surface 7.06 m away.
    od = seen[("uav1", "OBSTACLE_DISTANCE", 1)]
    assert od.frame == mavutil.mavlink.MAV_FRAME_BODY_FRD
    assert (od.min_distance, od.max_distance) == (20, 1000)
    assert od.increment_f == pytest.approx(5.0)
    j_min = min(range(72), key=lambda j: od.distances[j])
    bearing = od.angle_offset + j_min * od.increment_f
    assert abs(bearing - math.degrees(math.atan2(4.7, 6.3))) <= 5.0
    assert od.distances[j_min] == pytest.approx((math.hypot(6.3, 4.7) - 0.8) * 100, abs=6)
    assert sum(d == 1001 for d in od.distances) > 60  # elsewhere: nothing within 10 m

    adsb = seen[("uav1", "ADSB_VEHICLE", 1)]
    assert adsb.callsign == "TANKER9"
    frame = LocalFrame(DEFAULT_ORIGIN)
    north, east = frame.latlon_to_ne(adsb.lat / 1e7, adsb.lon / 1e7)
    assert east == pytest.approx(50.0, abs=0.5)
    assert -3000.0 <= north < -3000.0 + 60.0 * 120  # on its line, flying north

    gpi = seen[("team0", "GLOBAL_POSITION_INT", 2)]
    n2, e2 = frame.latlon_to_ne(gpi.lat / 1e7, gpi.lon / 1e7)
    assert (n2, e2) == pytest.approx(mission.drone("b").start, abs=0.05)

    assert wiring.fire_file is not None
    doc = json.loads(wiring.fire_file.read_text())
    fire = shape(doc["features"][0]["geometry"])
    assert fire.is_valid
    assert fire.geom_type == "Polygon"
    world = [json.loads(line) for line in (tmp_path / "world.jsonl").read_text().splitlines()]
    sensors = next(r for r in world if r.get("event") == "sensors")
    assert sensors["obstacle_distance_sent"] > 0
    assert sensors["team"]["sent"] > 0
    assert world[-1]["event"] == "end"


def _companion_has_sensors() -> bool:
    try:
        out = subprocess.run([str(BIN / "companion"), "run", "--help"], capture_output=True,
                             text=True, timeout=60, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return "--team" in out.stdout and "sensors" in out.stdout


@pytest.mark.skipif(not _companion_has_sensors(),
                    reason="the companion has no --perception sensors yet (branch sensors)")
def test_fleet_flies_on_sensors_alone(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "tools.fleet", str(MISSIONS / "small.toml"), "--out", str(out),
         "--speed", "4", "--param", "COM_OF_LOSS_T=3", "--timeout", "120", "--quiet",
         "--perception", "sensors"],
        capture_output=True, text=True, timeout=200, check=False)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"], summary  # every drone in the zone, no collision
    assert (out / "fire.geojson").exists()


@pytest.mark.asyncio
async def test_send_from_vehicle_reaches_every_peer_through_the_link_faults() -> None:
    def scan() -> object:
        return messages.obstacle_distance(1, [1001] * 72, 5.0, 20, 1000, -177.5,
                                          mavlink.MAV_FRAME_BODY_FRD)

    vehicle = Vehicle(Personality.PX4, startup_s=0.0, system_id=7)
    async with MockVehicleServer([vehicle], ports=0, speed=2.0) as server:
        clients = [RawClient(server.address(0)) for _ in range(2)]
        try:
            for c in clients:  # each becomes a peer by sending a frame
                c.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
            await asyncio.sleep(0.3)
            for c in clients:
                c.drain()
            server.send_from_vehicle(0, scan())
            await asyncio.sleep(0.3)
            for c in clients:
                got = [m for m in c.drain() if m.get_type() == "OBSTACLE_DISTANCE"]
                assert len(got) == 1
                assert (got[0].get_srcSystem(), got[0].get_srcComponent()) == (7, 1)
            before = server.counters(0).dropped_out
            server.faults = Faults(loss_p=1.0)
            server.send_from_vehicle(0, scan())
            assert server.counters(0).dropped_out >= before + 2  # lost to both peers
        finally:
            for c in clients:
                c.close()
