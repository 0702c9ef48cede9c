"""The mission log: tlog framing readable by pymavlink's mavlogdump, JSON lines, exit paths."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from tests.unit.test_log import write_flight


def test_mavlogdump_reads_the_tlog(tmp_path: Path) -> None:
    write_flight(tmp_path)
    done = subprocess.run(
        [sys.executable, "-m", "pymavlink.tools.mavlogdump", str(tmp_path / "vehicle.tlog")],
        capture_output=True, text=True, timeout=60, check=False,
    )
    assert done.returncode == 0, done.stderr
    lines = [line for line in done.stdout.splitlines() if line.strip()]
    assert len(lines) == 4
    assert "HEARTBEAT" in lines[0]
    assert "LOCAL_POSITION_NED" in lines[2]
    assert "SET_POSITION_TARGET_LOCAL_NED" in lines[3]
