"""Shared pieces of the companion's integration tests: a quick mission, a perception sender."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import socket
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from companion.app import Companion, RunConfig
from companion.mission import Mission, load
from companion.perception import datagram
from sim_vehicle.server import MockVehicleServer
from tests.scenes import flight_toml

#: What the `mock_server` fixture gives: `async with mock_server(personality) as (server, v)`.
MockServer = Callable[..., contextlib.AbstractAsyncContextManager[tuple[MockVehicleServer, Any]]]

SPEED = 5.0  # sim seconds per wall second; 20 Hz setpoints are then 0.25 s of sim apart
# PX4's offboard-loss timeout in sim seconds. Our timers are wall-clock: a 100 ms stall of a
# loaded test machine is 0.5 s of sim at SPEED, so the 1 s default would flake under load.
PX4_TEST_PARAMS = {"COM_OF_LOSS_T": 3.0}



def flight_mission(tmp_path: Path, seed: int = 1, rate: float = 20.0, extra: str = "",
                   fire_south_m: float = 10.0) -> Mission:
    """One drone at (0, 0); the fire's southern edge fire_south_m north of it, R_s = 3 m."""
    path = tmp_path / "flight.toml"
    text = flight_toml(seed=seed, rate=rate, extra=extra, south_m=fire_south_m)
    path.write_text(text, encoding="utf-8")
    return load(path)


def run_config(mission: Mission, server: MockVehicleServer, log_dir: Path | None,
               **over: object) -> RunConfig:
    cfg = RunConfig(mission=mission, drone_id=mission.drones[0].id, connect=server.client_url(0),
                    perception_url="udpin:127.0.0.1:0", log_dir=log_dir,
                    install_signal_handlers=False, vehicle_wait_s=10.0)
    return dataclasses.replace(cfg, **over)  # type: ignore[arg-type]


class PerceptionSender:
    """Sends each drone's schema-1 datagram at rate_hz (wall), from the mock's true positions.

    `to_vehicle(i, ne)` maps mission-frame points into vehicle i's frame (identity default).
    `enabled` off = silence (stale perception); `mutate` rewrites a datagram's dict.
    """

    def __init__(self, server: MockVehicleServer, mission: Mission,
                 addresses: Callable[[int], tuple[str, int] | None], rate_hz: float = 20.0,
                 to_vehicle: Callable[[int, np.ndarray], np.ndarray] | None = None,
                 to_mission: Callable[[int, np.ndarray], np.ndarray] | None = None) -> None:
        self.server, self.mission, self.addresses = server, mission, addresses
        self.rate_hz = rate_hz
        self.to_vehicle = to_vehicle or (lambda _i, ne: ne)
        self.to_mission = to_mission or (lambda _i, ne: ne)
        self.enabled = True
        self.bad: bytes | None = None  # when set, sent instead of the good datagram
        self.seq = 0
        self.sent = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def positions_mission_frame(self) -> np.ndarray:
        out = []
        for i in range(len(self.mission.drones)):
            n, e, _ = self.server.true_position(i)
            out.append(self.to_mission(i, np.array([n, e])))
        return np.array(out).reshape(-1, 2)

    def send_once(self) -> None:
        m = self.mission
        pos = self.positions_mission_frame()
        obstacles = np.asarray(m.obstacles.points, dtype=np.float64).reshape(-1, 2)
        rings = [np.asarray(r) for r in m.fire.rings]
        self.seq += 1
        for i, d in enumerate(m.drones):
            addr = self.addresses(i)
            if addr is None:
                continue
            others = np.delete(pos, i, axis=0)
            data = self.bad if self.bad is not None else datagram(
                d.id, self.seq, self.server.now_s(), self.to_vehicle(i, obstacles),
                self.to_vehicle(i, others), [self.to_vehicle(i, r) for r in rings])
            self._sock.sendto(data, addr)
            self.sent += 1

    async def run(self) -> None:
        try:
            while True:
                if self.enabled:
                    self.send_once()
                await asyncio.sleep(1.0 / self.rate_hz)
        finally:
            self._sock.close()


async def run_companion_with_sender(
    companion: Companion, server: MockVehicleServer, mission: Mission, timeout_s: float,
    rate_hz: float = 20.0, during: Callable[[PerceptionSender], object] | None = None,
) -> int:
    """Run the companion to its end with a perception sender; everything cancelled after."""
    sender = PerceptionSender(server, mission, lambda _i: companion.perception_address,
                              rate_hz=rate_hz)
    async with asyncio.TaskGroup() as tg:
        send_task = tg.create_task(sender.run(), name="test-perception")
        extra = None
        if during is not None:
            extra = tg.create_task(during(sender), name="test-during")  # type: ignore[arg-type]
        try:
            async with asyncio.timeout(timeout_s):
                code = await companion.run()
        finally:
            send_task.cancel()
            if extra is not None:
                extra.cancel()
    return code


async def until(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll the mock's and the app's state until predicate holds; a clear failure if not."""
    try:
        async with asyncio.timeout(timeout_s):
            while not predicate():  # noqa: ASYNC110 - polls in-process state, no event to wait on
                await asyncio.sleep(0.02)
    except TimeoutError:
        raise AssertionError(f"timed out waiting for {what}") from None


async def until_decisions(companion: Companion, n: int = 1, timeout_s: float = 20.0) -> None:
    """Until the companion has taken n decisions (bring-up done and flying)."""
    await until(lambda: companion.pilot is not None and companion.pilot.k >= n, timeout_s,
                f"{n} decision(s)")
