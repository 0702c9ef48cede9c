"""SIGTERM to the real `companion run` process mid-flight: hold, land, logs intact."""

from __future__ import annotations

import asyncio
import contextlib
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from companion.flight import EXIT_SIGNAL
from companion.log import read_jsonl
from sim_vehicle.server import MockVehicleServer
from sim_vehicle.vehicle import Personality, Vehicle
from tests.integration.companion_support import (
    PX4_TEST_PARAMS,
    SPEED,
    PerceptionSender,
    flight_mission,
)

pytestmark = pytest.mark.integration

COMPANION = Path(sys.executable).parent / "companion"


def _mavlogdump(tlog: Path, types: str) -> str:
    out = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types", types,
                          str(tlog)], capture_output=True, text=True, timeout=60, check=True)
    return out.stdout


@pytest.mark.asyncio
async def test_sigterm_mid_flight_lands_with_an_intact_log(tmp_path: Path) -> None:
    mission = flight_mission(tmp_path, seed=3, fire_south_m=40.0)  # still flying at the signal
    log_dir = tmp_path / "log"
    vehicle = Vehicle(Personality.PX4, startup_s=0.0, system_id=1, params=PX4_TEST_PARAMS)
    async with MockVehicleServer([vehicle], ports=0, speed=SPEED) as server:
        proc = await asyncio.create_subprocess_exec(
            str(COMPANION), "run", mission.path, "--drone", "uav1",
            "--connect", server.client_url(0), "--perception", "udpin:127.0.0.1:0",
            "--log", str(log_dir), "--vehicle-wait-s", "10",
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        lines: list[str] = []
        port: asyncio.Future[int] = asyncio.get_running_loop().create_future()

        async def drain() -> None:
            assert proc.stderr is not None
            async for raw in proc.stderr:
                line = raw.decode("utf-8", "replace")
                lines.append(line)
                m = re.search(r"perception on udp 127\.0\.0\.1:(\d+)", line)
                if m and not port.done():
                    port.set_result(int(m.group(1)))

        drainer = asyncio.create_task(drain())
        sender_task = None
        try:
            async with asyncio.timeout(10.0):
                p = await port
            sender = PerceptionSender(server, mission, lambda _i: ("127.0.0.1", p))
            sender_task = asyncio.create_task(sender.run())

            def decisions() -> int:
                path = log_dir / "decisions.jsonl"
                if not path.exists():
                    return 0
                return path.read_text(encoding="utf-8").count('"record": "decision"')

            async with asyncio.timeout(20.0):
                while decisions() < 2:  # noqa: ASYNC110 - watching another process's file
                    await asyncio.sleep(0.05)
            assert vehicle.armed
            proc.send_signal(signal.SIGTERM)
            async with asyncio.timeout(30.0):
                code = await proc.wait()
        finally:
            if sender_task is not None:
                sender_task.cancel()
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
            drainer.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await drainer
        assert code == EXIT_SIGNAL, "".join(lines[-20:])
        assert not vehicle.armed
        assert vehicle.altitude_m < 0.1
        assert any("failsafe" not in name and name.startswith("mode AUTO_LAND")
                   for _, name in vehicle.events)

    records = read_jsonl(log_dir / "decisions.jsonl")
    assert records[0]["record"] == "start"
    assert records[-1]["record"] == "end"
    assert records[-1]["reason"] == "signal SIGTERM"
    assert records[-1]["disarmed"] is True
    for name in ("perception.jsonl", "decisions.jsonl"):  # every line whole: else LogError
        read_jsonl(log_dir / name)
    # DO_SET_MODE (AUTO.LAND) went out after the signal
    assert "command : 176" in _mavlogdump(log_dir / "vehicle.tlog", "COMMAND_LONG")
    assert "SIGTERM" in (log_dir / "companion.log").read_text(encoding="utf-8")
