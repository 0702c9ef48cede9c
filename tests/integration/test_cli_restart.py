"""A real `companion run` process SIGKILLed mid-flight and started again, as a supervisor
would, before and after the autopilot's setpoint-loss failsafe fired: the new process takes
the flying vehicle back (no arming, no takeoff), flies the mission to its end, and its log
names the earlier run's. Every process is ended whatever happens."""

from __future__ import annotations

import asyncio
import contextlib
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from companion.flight import EXIT_OK
from companion.log import read_jsonl, run_chain
from companion.mission import Mission
from sim_vehicle.server import MockVehicleServer
from sim_vehicle.vehicle import Personality, Vehicle
from tests.integration.companion_support import SPEED, PerceptionSender, flight_mission, until

pytestmark = pytest.mark.integration

COMPANION = Path(sys.executable).parent / "companion"


class CompanionProcess:
    """One `companion run` process, its stderr drained, its perception port read from it."""

    def __init__(self, mission: Mission, server: MockVehicleServer, log_dir: Path) -> None:
        self.args = [str(COMPANION), "run", mission.path, "--drone", "uav1",
                     "--connect", server.client_url(0), "--perception", "udpin:127.0.0.1:0",
                     "--log", str(log_dir), "--vehicle-wait-s", "20"]
        self.proc: asyncio.subprocess.Process | None = None
        self.lines: list[str] = []
        self.port: asyncio.Future[int] | None = None
        self._drainer: asyncio.Task[None] | None = None

    async def start(self) -> int:
        self.port = asyncio.get_running_loop().create_future()
        self.proc = await asyncio.create_subprocess_exec(
            *self.args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        self._drainer = asyncio.create_task(self._drain(self.proc, self.port))
        async with asyncio.timeout(30.0):  # generous: a loaded machine starts Python slowly
            return await self.port

    async def _drain(self, proc: asyncio.subprocess.Process, port: asyncio.Future[int]) -> None:
        assert proc.stderr is not None
        async for raw in proc.stderr:
            line = raw.decode("utf-8", "replace")
            self.lines.append(line)
            m = re.search(r"perception on udp 127\.0\.0\.1:(\d+)", line)
            if m and not port.done():
                port.set_result(int(m.group(1)))

    async def kill(self) -> None:
        """SIGKILL, and reap it."""
        if self.proc is not None and self.proc.returncode is None:
            self.proc.send_signal(signal.SIGKILL)
            await self.proc.wait()
        await self._stop_drain()

    async def wait(self, timeout_s: float) -> int:
        assert self.proc is not None
        async with asyncio.timeout(timeout_s):
            code = await self.proc.wait()
        await self._stop_drain()
        return code

    async def _stop_drain(self) -> None:
        if self._drainer is not None:
            self._drainer.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._drainer
            self._drainer = None


def decisions(log_dir: Path) -> int:
    path = log_dir / "decisions.jsonl"
    if not path.exists():
        return 0
    return path.read_text(encoding="utf-8").count('"record": "decision"')


@pytest.mark.asyncio
@pytest.mark.parametrize(("personality", "params", "failsafe_first"), [
    # COM_OF_LOSS_T of 60 s of sim: the restart comes before the offboard-loss failsafe.
    (Personality.PX4, {"COM_OF_LOSS_T": 60.0}, False),
    # 3 s and Hold (COM_OBL_RC_ACT 5): the failsafe fires first; the restart takes it back.
    (Personality.PX4, {"COM_OF_LOSS_T": 3.0, "COM_OBL_RC_ACT": 5.0}, True),
    # ArduCopter keeps its last GUIDED position target: hovering, in GUIDED, until taken back.
    (Personality.ARDUPILOT, None, False),
], ids=["px4-before-failsafe", "px4-after-failsafe", "ardupilot"])
async def test_sigkill_mid_flight_and_restart_flies_the_mission_to_its_end(
        tmp_path: Path, personality: Personality, params: dict[str, float] | None,
        failsafe_first: bool) -> None:
    mission = flight_mission(tmp_path, seed=3, fire_south_m=25.0)
    log_dir = tmp_path / "log"
    vehicle = Vehicle(personality, startup_s=0.0, system_id=1, params=params)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        first = CompanionProcess(mission, server, log_dir)
        second = CompanionProcess(mission, server, log_dir)
        address: list[tuple[str, int] | None] = [None]
        sender = PerceptionSender(server, mission, lambda _i: address[0])
        sender_task = asyncio.create_task(sender.run())
        try:
            address[0] = ("127.0.0.1", await first.start())
            await until(lambda: decisions(log_dir) >= 2, 60.0, "two decisions")
            assert vehicle.armed
            await first.kill()
            address[0] = None
            if failsafe_first:
                await until(lambda: vehicle.failsafe_active, 30.0, "the offboard-loss failsafe")
                assert vehicle.rules.mode_name(vehicle.mode) == "AUTO_LOITER"
            assert vehicle.armed
            takeoffs = [name for _, name in vehicle.events].count("takeoff")
            arms = [name for _, name in vehicle.events].count("armed")
            address[0] = ("127.0.0.1", await second.start())
            code = await second.wait(120.0)
        finally:
            sender_task.cancel()
            await first.kill()
            await second.kill()
        assert code == EXIT_OK, "".join(second.lines[-30:])
        assert not vehicle.armed
        assert vehicle.altitude_m < 0.1
        events = [name for _, name in vehicle.events]
        assert events.count("takeoff") == takeoffs  # no second takeoff
        assert events.count("armed") == arms  # nor a second arming
    chain = run_chain(log_dir)
    assert chain == [log_dir / "earlier-1", log_dir]
    first_log, second_log = (read_jsonl(p / "decisions.jsonl") for p in chain)
    assert first_log[0]["record"] == "start"
    assert "resumed" not in first_log[0]
    assert first_log[-1]["record"] != "end"  # killed: no end record
    start = second_log[0]
    assert start["record"] == "start"
    assert (start["resumed"], start["earlier_run"]) == (True, "earlier-1")
    assert second_log[-1]["record"] == "end"
    assert second_log[-1]["disarmed"] is True
    assert any(r["record"] == "settled" for r in second_log)
    # The restarted run's log replays on its own: its planner started afresh.
    replayed = await asyncio.to_thread(
        subprocess.run, [sys.executable, "-m", "tools.replay", str(log_dir)],
        capture_output=True, text=True, timeout=120)
    assert replayed.returncode == 0, replayed.stdout + replayed.stderr
