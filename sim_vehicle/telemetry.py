"""True positions from real vehicles' telemetry, for ``sim-vehicle --world-only``.

Each vehicle (SITL or a real drone) is reached by its mavutil URL. We send a heartbeat as an
onboard component and ask for LOCAL_POSITION_NED and GLOBAL_POSITION_INT streams (by
SET_MESSAGE_INTERVAL, repeated until they flow); we never send a mode, arming or setpoint.
A geodetic mission places each vehicle by GLOBAL_POSITION_INT in the mission's frame, so
vehicles with different local origins share one world; a local mission uses
LOCAL_POSITION_NED as is.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from typing import Any

import numpy as np

from companion.frames import GeoPoint
from companion.mission import Mission
from companion.transport import Transport, open_transport
from companion.wire.codec import Codec

WORLD_SYSTEM_ID = 250
WORLD_COMPONENT_ID = 196
MSG_LOCAL_POSITION_NED = 32
MSG_GLOBAL_POSITION_INT = 33
MAV_CMD_SET_MESSAGE_INTERVAL = 511
STREAM_INTERVAL_US = 50_000.0  # 20 Hz
REQUEST_EVERY_S = 2.0


class _Feed:
    def __init__(self, mission: Mission, index: int, url: str) -> None:
        drone = mission.drones[index]
        self.system_id = drone.system_id
        self.mission = mission
        self.codec = Codec(WORLD_SYSTEM_ID, WORLD_COMPONENT_ID)
        self.transport: Transport = open_transport(url, self._on_data)
        self.position = np.array([drone.start[0], drone.start[1], 0.0])
        self.last_rx_s = -np.inf
        self.streaming = False

    def _on_data(self, data: bytes) -> None:
        for msg in self.codec.feed(data):
            if msg.get_srcSystem() != self.system_id:
                continue
            kind = msg.get_type()
            frame = self.mission.frame
            if kind == "GLOBAL_POSITION_INT" and frame is not None:
                p = frame.to_ned(GeoPoint(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3))
                self.position = np.array([p.north_m, p.east_m, p.down_m])
            elif kind == "LOCAL_POSITION_NED" and frame is None:
                self.position = np.array([msg.x, msg.y, msg.z])
            else:
                continue
            self.streaming = True
            self.last_rx_s = time.monotonic()

    def send(self, msg: Any) -> None:
        self.transport.write(self.codec.encode(msg))

    def heartbeat_and_requests(self) -> None:
        mav = self.codec.mav
        self.send(mav.heartbeat_encode(18, 8, 0, 0, 4))  # ONBOARD_CONTROLLER, INVALID, ACTIVE
        stale = time.monotonic() - self.last_rx_s > REQUEST_EVERY_S
        if not self.streaming or stale:
            for msg_id in (MSG_LOCAL_POSITION_NED, MSG_GLOBAL_POSITION_INT):
                self.send(mav.command_long_encode(
                    self.system_id, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                    msg_id, STREAM_INTERVAL_US, 0, 0, 0, 0, 0))


class TelemetryPositions:
    """Async context manager: ``positions()`` -> (N, 3) latest true NED of every drone."""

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
        return np.array([f.position for f in self.feeds])
