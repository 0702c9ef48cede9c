"""MAVProxy (a subprocess in its own process group, always killed) against ArduPilot."""

from __future__ import annotations

import asyncio
import os
import re
import signal
import sys
from pathlib import Path

import pytest

from sim_vehicle.server import MockVehicleServer
from sim_vehicle.vehicle import CopterMode, Personality, Vehicle

pytestmark = [pytest.mark.integration, pytest.mark.client]

MAVPROXY = Path(sys.executable).parent / "mavproxy.py"


async def _read_until(stream: asyncio.StreamReader, pattern: str, log: list[str],
                      timeout_s: float) -> re.Match[str]:
    regex = re.compile(pattern)
    async with asyncio.timeout(timeout_s):
        while True:
            raw = await stream.readline()
            if not raw:
                raise AssertionError(f"MAVProxy exited before {pattern!r}:\n" + "".join(log))
            line = raw.decode("utf-8", "replace")
            log.append(line)
            found = regex.search(line)
            if found:
                return found


@pytest.mark.skipif(not MAVPROXY.exists(), reason="MAVProxy is not installed in this venv")
@pytest.mark.asyncio
async def test_mavproxy_connects_lists_params_arms_and_reports_mode(tmp_path: Path) -> None:
    # DISARM_DELAY 0: no auto-disarm on the ground while the test looks.
    vehicle = Vehicle(Personality.ARDUPILOT, startup_s=0.0, system_id=1, params={"DISARM_DELAY": 0})
    async with MockVehicleServer([vehicle], ports=0, speed=4.0) as server:
        proc = await asyncio.create_subprocess_exec(
            # MAVProxy tries MAVLink FTP for parameters first (param_ftp on by default); the
            # mock NAKs every FTP request, so MAVProxy falls back to PARAM_REQUEST_LIST.
            str(MAVPROXY), f"--master={server.client_url(0)}", f"--state-basedir={tmp_path}",
            f"--logfile={tmp_path / 'mav.tlog'}",
            stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.STDOUT, cwd=tmp_path, start_new_session=True,
            env={**os.environ, "TERM": "dumb"},
        )
        log: list[str] = []
        loop = asyncio.get_running_loop()
        started = loop.time()
        try:
            assert proc.stdin is not None
            assert proc.stdout is not None
            count = await _read_until(proc.stdout, r"Received (\d+) parameters", log, 30.0)
            listed_s = loop.time() - started
            assert int(count.group(1)) == len(vehicle.params)
            # The FTP attempt was answered (NAKed), not timed out, and cost no time.
            assert server.counters(0).ftp_naks >= 1
            assert listed_s < 4.0, f"parameters took {listed_s:.1f} s:\n" + "".join(log)

            proc.stdin.write(b"param show GUID_TIMEOUT\n")
            await _read_until(proc.stdout, r"GUID_TIMEOUT\s+3", log, 10.0)
            proc.stdin.write(b"mode GUIDED\n")
            await _read_until(proc.stdout, r"GUIDED>|Mode GUIDED", log, 10.0)
            proc.stdin.write(b"arm throttle\n")
            await _read_until(proc.stdout, r"\bARMED\b", log, 10.0)
            assert vehicle.armed
            assert vehicle.mode == CopterMode.GUIDED
        finally:
            os.killpg(proc.pid, signal.SIGKILL)
            await proc.wait()
