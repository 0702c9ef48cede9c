"""`companion run --perception sensors` against the mock vehicle over loopback: no datagram
at all; the fire front from a GeoJSON perimeter, the other drone from its GLOBAL_POSITION_INT
on a team link (real MAVLink 2 over UDP), the ground station told by STATUSTEXT."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import socket
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from companion.app import Companion
from companion.frames import LocalFrame, PositionNed
from companion.log import read_jsonl
from companion.mission import load
from companion.sources.compose import SensorsConfig
from companion.wire.codec import Codec, dialect
from sim_vehicle.server import MockVehicleServer
from sim_vehicle.vehicle import DEFAULT_ORIGIN, Personality, Vehicle
from tests.integration.companion_support import PX4_TEST_PARAMS, SPEED, run_config
from tests.scenes import flight_toml

pytestmark = pytest.mark.integration
FRAME = LocalFrame(DEFAULT_ORIGIN)  # the mock vehicle's local origin
PEER_NE = (8.0, 6.0)  # in the safety zone: the drone settles only with its view there


def _perimeter(path: Path, south_m: float) -> None:
    ne = np.array([[south_m, -10.0], [south_m, 10.0], [south_m + 20.0, 10.0],
                   [south_m + 20.0, -10.0], [south_m, -10.0]])
    ll = FRAME.ne_to_latlon(ne)
    path.write_text(json.dumps({"type": "Feature", "properties": {}, "geometry": {
        "type": "Polygon", "coordinates": [[[float(lon), float(lat)] for lat, lon in ll]]}}))


def _companion_texts(tlog_path: Path, component_id: int) -> list[str]:
    """The STATUSTEXT the companion sent, as the tlog holds them (mavutil reads it)."""
    tlog = mavutil.mavlink_connection(str(tlog_path))
    texts = []
    try:
        while (m := tlog.recv_match(type="STATUSTEXT")) is not None:
            if m.get_srcComponent() == component_id:
                texts.append(m.text)
    finally:
        tlog.close()
    return texts


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _team_sender(port: int) -> None:
    """uav2 (system 2) hovering at PEER_NE, its autopilot's GLOBAL_POSITION_INT at 5 Hz."""
    codec = Codec(2, 1)
    geo = FRAME.to_geo(PositionNed(*PEER_NE, -4.0))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t0 = asyncio.get_running_loop().time()
    try:
        while True:
            t_ms = int((asyncio.get_running_loop().time() - t0) * 1000)
            for msg in (dialect.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3),
                        dialect.MAVLink_global_position_int_message(
                            t_ms, round(geo.lat_deg * 1e7), round(geo.lon_deg * 1e7),
                            round(geo.alt_amsl_m * 1000), 4000, 0, 0, 0, 0)):
                sock.sendto(codec.encode(msg), ("127.0.0.1", port))
            await asyncio.sleep(0.2)
    finally:
        sock.close()


@pytest.mark.asyncio
async def test_a_flight_on_sensor_sources_only(tmp_path: Path) -> None:
    text = flight_toml(seed=1, extra="\n[sensors]\nobstacle_sensor = false\n") + (
        '\n[[drones]]\nid = "uav2"\nstart = [0.0, 8.0]\nsystem_id = 2\n')
    (tmp_path / "m.toml").write_text(text)
    mission = load(tmp_path / "m.toml")
    fire = tmp_path / "perimeter.geojson"
    _perimeter(fire, 10.0)
    port = _free_udp_port()
    vehicle = Vehicle(Personality.PX4, startup_s=0.0, system_id=1, params=PX4_TEST_PARAMS)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        cfg = dataclasses.replace(
            run_config(mission, server, tmp_path / "log"), perception_url=None,
            sensors=SensorsConfig(team_url=f"udpin:127.0.0.1:{port}", fire_path=fire))
        companion = Companion(cfg)
        sender = asyncio.create_task(_team_sender(port))
        try:
            async with asyncio.timeout(60.0):
                code = await companion.run()
        finally:
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await sender
        assert code == 0
        north_m, _, _ = server.true_position(0)
        assert north_m >= 7.0 - 0.5  # in the safety zone of the file's front
    assert companion.perception_address is None  # no datagram socket at all
    log = tmp_path / "log"
    perception = read_jsonl(log / "perception.jsonl")
    accepted = [r for r in perception if r["accepted"]]
    assert accepted
    seen_peer = [r["datagram"]["drones"] for r in accepted if r["datagram"]["drones"]]
    assert seen_peer
    np.testing.assert_allclose(seen_peer[-1], [PEER_NE], atol=0.05)
    assert accepted[-1]["datagram"]["drone_ids"] == [2]
    decisions = read_jsonl(log / "decisions.jsonl")
    sources = [(r["source"], r["what"]) for r in decisions if r.get("kind") == "source"]
    assert ("fire", "updated") in sources
    assert ("peers", "found") in sources
    assert decisions[-1]["record"] == "end"
    # The ground station's view: our STATUSTEXT, from the companion's component, in the tlog.
    texts = _companion_texts(log / "vehicle.tlog", mission.companion.component_id)
    assert "uav1: phase flying" in texts
    assert any(t.startswith("uav1: phase") and "monitor" in t for t in texts)


@pytest.mark.asyncio
async def test_a_silent_obstacle_sensor_holds_the_drone(tmp_path: Path) -> None:
    """The mission says the vehicle has an obstacle sensor (the default); the mock has none:
    no observation is ever composed, the drone holds over its bring-up point, the log and the
    ground station say why, and a signal still lands it."""
    from tests.integration.companion_support import until

    (tmp_path / "m.toml").write_text(flight_toml(seed=1))
    mission = load(tmp_path / "m.toml")
    fire = tmp_path / "perimeter.geojson"
    _perimeter(fire, 10.0)
    vehicle = Vehicle(Personality.PX4, startup_s=0.0, system_id=1, params=PX4_TEST_PARAMS)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        cfg = dataclasses.replace(
            run_config(mission, server, tmp_path / "log"), perception_url=None,
            sensors=SensorsConfig(fire_path=fire))
        companion = Companion(cfg)
        run = asyncio.create_task(companion.run())
        try:
            await until(lambda: companion.pilot is not None and companion.pilot.holding,
                        40.0, "the stale hold after bring-up")
            await asyncio.sleep(1.0)
            assert companion.pilot is not None
            assert companion.pilot.k == 0  # no decision: no observation to take it on
            assert "stale" in companion.pilot.hold_reasons
            companion.on_signal("SIGTERM")
            async with asyncio.timeout(60.0):
                code = await run
        finally:
            run.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await run
        assert code == 5  # the signal's exit code, landed
        assert not vehicle.armed
    log = tmp_path / "log"
    assert not read_jsonl(log / "perception.jsonl")  # nothing was ever composed
    decisions = read_jsonl(log / "decisions.jsonl")
    stale = [r for r in decisions if r.get("kind") == "source" and r["what"] == "stale"]
    assert stale
    assert "no obstacle sensor reading yet" in stale[0]["detail"]
    texts = _companion_texts(log / "vehicle.tlog", mission.companion.component_id)
    assert "uav1: hold: perception stale" in texts
    assert any("no obstacle sensor reading yet" in t for t in texts)
