"""True positions and local origins from real vehicles' telemetry, for ``sim-vehicle --world-only``.

Each vehicle (SITL or a real drone) is reached by its mavutil URL. We send a heartbeat as an
onboard component, ask for LOCAL_POSITION_NED and GLOBAL_POSITION_INT streams (by
SET_MESSAGE_INTERVAL, repeated until they flow) and for GPS_GLOBAL_ORIGIN and HOME_POSITION
(by REQUEST_MESSAGE, repeated until GPS_GLOBAL_ORIGIN came); we never send a mode, arming or
setpoint.

Positions, in the mission's frame (the world's). A geodetic mission places each vehicle by
GLOBAL_POSITION_INT: latitude and longitude into the mission frame with ``companion.frames``
(pyproj), down = minus ``relative_alt`` (height above home, as the mock's down: the world only
asks it whether a drone is off the ground), so vehicles with different local origins share one
world. A local mission uses LOCAL_POSITION_NED as is: its frame is every vehicle's.

Local origins, for the perception each vehicle's companion gets in its vehicle's own frame
(docs/perception.md): GPS_GLOBAL_ORIGIN (the EKF origin, what LOCAL_POSITION_NED is about) when
it came; else HOME_POSITION, whose point lies at its local x/y/z in the vehicle's frame, so the
origin is the point from which home is at (x, y, z).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.frames import GeoPoint, origin_from_home
from companion.mission import Mission
from companion.transport import Transport, open_transport
from companion.wire.codec import Codec

WORLD_SYSTEM_ID = 250
WORLD_COMPONENT_ID = 196
MSG_LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_GLOBAL_POSITION_INT = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
MSG_GPS_GLOBAL_ORIGIN = mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
MSG_HOME_POSITION = mavlink.MAVLINK_MSG_ID_HOME_POSITION
MAV_CMD_SET_MESSAGE_INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
MAV_CMD_REQUEST_MESSAGE = mavlink.MAV_CMD_REQUEST_MESSAGE
STREAM_INTERVAL_US = 50_000.0  # 20 Hz
REQUEST_EVERY_S = 2.0


class VehicleTrack:
    """What the world knows of one vehicle from its messages (sans-I/O): position, origin."""

    def __init__(self, mission: Mission, index: int) -> None:
        drone = mission.drones[index]
        self.system_id = drone.system_id
        self.frame = mission.frame  # None: a local mission
        self.position = np.array([drone.start[0], drone.start[1], 0.0])
        self.gps_origin: GeoPoint | None = None
        self.home_origin: GeoPoint | None = None
        self.last_rx_s = -math.inf
        self.streaming = False

    @property
    def origin(self) -> tuple[GeoPoint, str] | None:
        """The vehicle's local origin and where it came from, None while unknown."""
        if self.gps_origin is not None:
            return self.gps_origin, "GPS_GLOBAL_ORIGIN"
        if self.home_origin is not None:
            return self.home_origin, "HOME_POSITION"
        return None

    def on_message(self, msg: Any, now_s: float) -> None:
        if msg.get_srcSystem() != self.system_id:
            return
        kind = msg.get_type()
        if kind == "GPS_GLOBAL_ORIGIN":
            self.gps_origin = GeoPoint(int(msg.latitude) / 1e7, int(msg.longitude) / 1e7,
                                       int(msg.altitude) / 1000.0)
        elif kind == "HOME_POSITION":
            home = GeoPoint(int(msg.latitude) / 1e7, int(msg.longitude) / 1e7,
                            int(msg.altitude) / 1000.0)
            self.home_origin = origin_from_home(home, float(msg.x), float(msg.y), float(msg.z))
        elif kind == "GLOBAL_POSITION_INT" and self.frame is not None:
            if msg.lat == 0 and msg.lon == 0:
                return  # no global estimate yet
            ne = self.frame.latlon_to_ne(int(msg.lat) / 1e7, int(msg.lon) / 1e7)
            self.position = np.array([ne[0], ne[1], -int(msg.relative_alt) / 1000.0])
            self.streaming = True
            self.last_rx_s = now_s
        elif kind == "LOCAL_POSITION_NED" and self.frame is None:
            self.position = np.array([float(msg.x), float(msg.y), float(msg.z)])
            self.streaming = True
            self.last_rx_s = now_s


class _Feed:
    def __init__(self, mission: Mission, index: int, url: str) -> None:
        self.track = VehicleTrack(mission, index)
        self.system_id = self.track.system_id
        self.codec = Codec(WORLD_SYSTEM_ID, WORLD_COMPONENT_ID)
        self.transport: Transport = open_transport(url, self._on_data)

    def _on_data(self, data: bytes) -> None:
        now_s = time.monotonic()
        for msg in self.codec.feed(data):
            self.track.on_message(msg, now_s)

    def send(self, msg: Any) -> None:
        self.transport.write(self.codec.encode(msg))

    def heartbeat_and_requests(self) -> None:
        mav = self.codec.mav
        self.send(mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                       mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                       mavlink.MAV_STATE_ACTIVE))
        t = self.track
        stale = time.monotonic() - t.last_rx_s > REQUEST_EVERY_S
        if not t.streaming or stale:
            for msg_id in (MSG_LOCAL_POSITION_NED, MSG_GLOBAL_POSITION_INT):
                self.send(mav.command_long_encode(
                    self.system_id, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                    msg_id, STREAM_INTERVAL_US, 0, 0, 0, 0, 0))
        if t.gps_origin is None:  # ArduPilot sends it only when asked (or when it is set)
            for msg_id in (MSG_GPS_GLOBAL_ORIGIN, MSG_HOME_POSITION):
                self.send(mav.command_long_encode(
                    self.system_id, 1, MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0))


class TelemetryPositions:
    """Async context manager: ``positions()`` -> (N, 3) latest true NED of every drone in the
    mission frame; ``origins()`` -> each vehicle's local origin and its source, or None."""

    def __init__(self, mission: Mission, urls: dict[str, str]) -> None:
        self.feeds = [_Feed(mission, i, urls[d.id]) for i, d in enumerate(mission.drones)]
        self._tasks: list[asyncio.Task[None]] = []

    async def __aenter__(self) -> TelemetryPositions:
        for f in self.feeds:
            self._tasks.append(asyncio.create_task(f.transport.run(), name="telemetry-io"))
        self._tasks.append(asyncio.create_task(self._keepalive(), name="telemetry-requests"))
        return self

    async def __aexit__(self, *exc: object) -> None:
        for f in self.feeds:
            f.transport.close()
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, OSError):
                await t

    async def _keepalive(self) -> None:
        while True:
            for f in self.feeds:
                f.heartbeat_and_requests()
            await asyncio.sleep(1.0)

    def positions(self) -> np.ndarray:
        return np.array([f.track.position for f in self.feeds])

    def origins(self) -> list[tuple[GeoPoint, str] | None]:
        return [f.track.origin for f in self.feeds]
