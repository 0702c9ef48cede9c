"""The `sim-vehicle` console script as a real process: vehicles, world feed, world-only mode."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from companion.log import read_jsonl
from companion.mission import load
from sim_vehicle.cli import build_vehicles
from sim_vehicle.server import MockVehicleServer
from tests import MISSIONS
from tools._ports import free_block

pytestmark = pytest.mark.integration
BIN = Path(sys.executable).parent


def _udp_block(n: int) -> list[socket.socket]:
    """n UDP sockets on consecutive free loopback ports (the world sends to base + i)."""
    for _ in range(50):
        first = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        first.bind(("127.0.0.1", 0))
        socks = [first]
        try:
            for i in range(1, n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", first.getsockname()[1] + i))
            return socks
        except OSError:
            for s in socks:
                s.close()
    raise RuntimeError("no block of free UDP ports")


def _stop(proc: subprocess.Popen) -> int:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            return proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            return proc.wait(5)
    return proc.returncode


async def _stop_async(proc: asyncio.subprocess.Process) -> None:
    """SIGTERM the process group, SIGKILL it after 10 s; whatever the test did before."""
    if proc.returncode is not None:
        return
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        async with asyncio.timeout(10):
            await proc.wait()
    except TimeoutError:
        os.killpg(proc.pid, signal.SIGKILL)
        await proc.wait()


def test_cli_serves_px4_vehicles_and_perception(tmp_path):
    socks = _udp_block(2)
    for s in socks:
        s.settimeout(5.0)
    mav_port = free_block(1)
    ready = tmp_path / "ready.json"
    proc = subprocess.Popen(
        [str(BIN / "sim-vehicle"), str(MISSIONS / "fig2.toml"), "--speed", "2",
         "--px4-port-base", str(mav_port), "--perception-port-base",
         str(socks[0].getsockname()[1]), "--ready-file", str(ready), "--log", str(tmp_path)],
        start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    conn = None
    try:
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{mav_port}", source_system=255)
        hb = conn.wait_heartbeat(timeout=10)
        assert hb is not None
        assert hb.get_srcSystem() == 1
        assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
        for i, s in enumerate(socks):
            rec = json.loads(s.recvfrom(65536)[0])
            assert rec["schema"] == 1
            assert rec["drone_id"] == f"uav{i + 1}"
        deadline = time.monotonic() + 5
        while not ready.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        info = json.loads(ready.read_text())
        assert [v["system_id"] for v in info["vehicles"]] == [1, 2]
        assert info["vehicles"][0]["url"] == f"udpin:0.0.0.0:{mav_port}"
    finally:
        if conn is not None:
            conn.close()
        rc = _stop(proc)
        for s in socks:
            s.close()
    assert rc == 0
    lines = read_jsonl(tmp_path / "world.jsonl")
    assert lines[0]["event"] == "header"
    assert lines[-1]["event"] == "end"
    assert any(x["event"] == "truth" for x in lines)


def test_cli_rejects_a_bad_mission_with_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[mission]\nname = "x"\nbogus = 1\n')
    proc = subprocess.run([str(BIN / "sim-vehicle"), str(bad)], capture_output=True, text=True,
                          timeout=30, check=False)
    assert proc.returncode == 2
    assert "mission.bogus" in proc.stderr
    assert ":3:" in proc.stderr


@pytest.mark.asyncio
async def test_world_only_takes_positions_from_vehicle_telemetry(tmp_path):
    mission = load(str(MISSIONS / "fig2.toml"))
    # Vehicles just booted (a short start-up): the world asks for streams until they flow.
    vehicles = build_vehicles(mission, "ardupilot", startup_s=2.0)
    socks = _udp_block(2)
    for s in socks:
        s.setblocking(False)
    async with MockVehicleServer(vehicles, ports=0) as server:
        urls = [f"--vehicle={d.id}={server.client_url(i)}" for i, d in enumerate(mission.drones)]
        proc = await asyncio.create_subprocess_exec(
            str(BIN / "sim-vehicle"), str(MISSIONS / "fig2.toml"), "--world-only", *urls,
            "--perception-port-base", str(socks[0].getsockname()[1]), "--log", str(tmp_path),
            start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        try:
            # Move vehicle 0 in the mock (as if it flew): the world must see it there.
            vehicles[0].state = replace(vehicles[0].state, north_m=11.0, east_m=-1.0)
            loop = asyncio.get_running_loop()
            seen = None
            async with asyncio.timeout(15):
                while seen is None:
                    data = await loop.sock_recv(socks[1], 65536)
                    rec = json.loads(data)
                    if rec["drones"] and abs(rec["drones"][0][0] - 11.0) < 0.5:
                        seen = rec
            assert seen["drone_id"] == "uav2"
            assert abs(seen["drones"][0][1] - (-1.0)) < 0.5
            assert vehicles[0].armed is False  # the world never commands
        finally:
            await _stop_async(proc)
            for s in socks:
                s.close()
    assert proc.returncode == 0
    assert (tmp_path / "world.jsonl").read_text().splitlines()[-1].startswith('{"event":"end"')


GEO_MISSION = """
[mission]
name = "geo-frames"
seed = 1
decision_period_s = 1.0
altitude_m = 10.0

[frame]
origin = { lat_deg = 47.397742, lon_deg = 8.545594, alt_amsl_m = 488.0 }

[noise]
variance_m2 = 0.0
model = "static"

[fire]
safety_margin_m = 2.0
polygon = [[30.0, -5.0], [30.0, 5.0], [40.0, 5.0], [40.0, -5.0]]

[obstacles]
clearance_m = 2.0
collision_radius_m = 1.0
points = [[8.5, -2.7], [20.5, 2.6]]

[[drones]]
id = "uav1"
start = [0.0, -4.0]
system_id = 1

[[drones]]
id = "uav2"
start = [0.0, 4.0]
system_id = 2
"""


@pytest.mark.asyncio
async def test_world_only_sends_perception_in_each_vehicles_own_frame(tmp_path):
    """Geodetic mission, vehicles whose local origins are NOT the mission's (as a SITL or a
    real drone booted elsewhere): each drone's obstacles and front arrive in its own vehicle
    frame (docs/perception.md, frame rule), from the very first datagram."""
    from companion.frames import GeoPoint, LocalFrame
    from sim_vehicle.vehicle import Personality, Vehicle

    path = tmp_path / "geo.toml"
    path.write_text(GEO_MISSION)
    mission = load(path)
    mframe = mission.frame
    assert mframe is not None
    # Origins in whole degE7 (as GPS_GLOBAL_ORIGIN carries them), ~300 m and ~400 m away.
    origins = [GeoPoint(47.3950000, 8.5420000, 480.0), GeoPoint(47.4000000, 8.5500000, 495.0)]
    vframes = [LocalFrame(o) for o in origins]

    def to_vehicle(i, ne):
        ll = mframe.ne_to_latlon(np.asarray(ne, dtype=np.float64))
        return vframes[i].latlon_to_ne(ll[..., 0], ll[..., 1])

    vehicles = []
    for i, d in enumerate(mission.drones):
        start = to_vehicle(i, d.start)
        vehicles.append(Vehicle(Personality.ARDUPILOT, startup_s=0.0, system_id=d.system_id,
                                origin=origins[i],
                                start_north_m=float(start[0]), start_east_m=float(start[1])))
    socks = _udp_block(2)
    for s in socks:
        s.setblocking(False)
    async with MockVehicleServer(vehicles, ports=0) as server:
        urls = [f"--vehicle={d.id}={server.client_url(i)}" for i, d in enumerate(mission.drones)]
        proc = await asyncio.create_subprocess_exec(
            str(BIN / "sim-vehicle"), str(path), "--world-only", *urls,
            "--perception-port-base", str(socks[0].getsockname()[1]), "--log", str(tmp_path),
            start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        try:
            loop = asyncio.get_running_loop()
            first = []
            async with asyncio.timeout(15):
                for s in socks:
                    first.append(json.loads(await loop.sock_recv(s, 65536)))
        finally:
            await _stop_async(proc)
            for s in socks:
                s.close()
    assert proc.returncode == 0
    truth_obs = np.asarray(mission.obstacles.points)
    for i, rec in enumerate(first):
        assert rec["drone_id"] == mission.drones[i].id
        assert rec["seq"] == 1
        want = to_vehicle(i, truth_obs)
        assert np.abs(want - truth_obs).max() > 100.0  # the frames really differ
        np.testing.assert_allclose(rec["obstacles"], want, rtol=0, atol=0.01)
        np.testing.assert_allclose(rec["front"][0], to_vehicle(i, mission.fire.rings[0]),
                                   rtol=0, atol=0.01)
        # The other drone, placed from its GLOBAL_POSITION_INT (degE7: ~1 cm), then into this
        # drone's frame.
        other = mission.drones[1 - i]
        np.testing.assert_allclose(rec["drones"], [to_vehicle(i, other.start)], rtol=0, atol=0.05)
    log = read_jsonl(tmp_path / "world.jsonl")
    got = {r["drone"]: r for r in log if r["event"] == "origin"}
    assert set(got) == {"uav1", "uav2"}
    for i, d in enumerate(mission.drones):
        assert got[d.id]["source"] == "GPS_GLOBAL_ORIGIN"
        assert (got[d.id]["lat_deg"], got[d.id]["lon_deg"]) == (origins[i].lat_deg,
                                                                origins[i].lon_deg)


@pytest.mark.asyncio
async def test_a_fleet_split_over_processes_is_one_world(tmp_path):
    """--processes 2: each vehicle is served by its own process, and the world in the first
    still sees both: it logs both true positions and judges the collision of two drones
    flown into each other from different shards."""
    from tools.fleet_bench import LightClient, mission_text

    mission = tmp_path / "two.toml"
    mission.write_text(mission_text(2))  # d00 at east -3 m, d01 at east +3 m
    mav_base, perception_base = free_block(2), free_block(2)
    ready = tmp_path / "ready.json"
    proc = await asyncio.create_subprocess_exec(
        str(BIN / "sim-vehicle"), str(mission), "--speed", "4", "--startup-s", "0",
        "--processes", "2", "--px4-port-base", str(mav_base), "--perception-port-base",
        str(perception_base), "--ready-file", str(ready), "--log", str(tmp_path),
        start_new_session=True, stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.STDOUT)
    loop = asyncio.get_running_loop()
    clients = [LightClient(i + 1, (0.0, 0.0, -10.0)) for i in range(2)]  # the same point
    transports = []
    try:
        for i, c in enumerate(clients):
            t, _ = await loop.create_datagram_endpoint(lambda c=c: c,
                                                       local_addr=("127.0.0.1", mav_base + i))
            transports.append(t)
        async with asyncio.timeout(120):  # generous: a loaded host
            # Printed once every shard serves and the ready file is written.
            while b"2 vehicles in 2 processes" not in await proc.stdout.readline():
                assert proc.returncode is None
            info = json.loads(ready.read_text())
            assert info["processes"] == 2
            assert [v["url"] for v in info["vehicles"]] == [
                f"udpin:0.0.0.0:{mav_base + i}" for i in range(2)]
            while not any(x.get("event") == "collision"
                          for x in read_jsonl(tmp_path / "world.jsonl", skip_bad=True,
                                              missing_ok=True)):
                for c in clients:
                    c.setpoint()
                    c.heartbeat_and_bring_up()
                await asyncio.sleep(0.05)
        assert all(c.armed and c.offboard for c in clients)
    finally:
        for t in transports:
            t.close()
        await _stop_async(proc)
    await proc.stdout.read()
    assert proc.returncode == 0
    lines = read_jsonl(tmp_path / "world.jsonl")
    collision = next(x for x in lines if x["event"] == "collision")
    assert collision["kind"] == "drone"
    truths = [x for x in lines if x["event"] == "truth"]
    # Both drones left their starts 6 m apart (d01 is served by the second process).
    last = np.array(truths[-1]["drones"])
    assert abs(last[1, 1] - 3.0) > 1.0
    assert abs(last[0, 1] + 3.0) > 1.0
    assert lines[-1]["event"] == "end"
    assert lines[-1]["collisions"] >= 2
