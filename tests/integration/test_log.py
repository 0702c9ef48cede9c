"""The mission log: tlog framing readable by pymavlink's mavlogdump, JSON lines, exit paths."""

from __future__ import annotations

import math
import subprocess
import sys
from enum import IntEnum
from pathlib import Path

from companion.log import MissionLog
from companion.wire.codec import Codec, dialect


class Action(IntEnum):
    NORTH = 1


def write_flight(directory: Path) -> list[bytes]:
    vehicle, companion = Codec(1, 1), Codec(1, 191)
    frames = [
        vehicle.encode(dialect.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3)),
        companion.encode(dialect.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)),
        vehicle.encode(dialect.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -10.0,
                                                                  0, 0, 0)),
        companion.encode(dialect.MAVLink_set_position_target_local_ned_message(
            5, 1, 1, 1, 3576, 3.0, 4.0, -10.0, 0, 0, 0, 0, 0, 0, 0, 0)),
    ]
    with MissionLog(directory) as log:
        for i, frame in enumerate(frames):
            log.frame(frame, unix_time_s=1_800_000_000.0 + i * 0.25)
        log.perception({"drone_id": 1, "front": [[0.0, 1.0]], "bad": math.nan}, 1.8e9)
        log.decision({"step": 0, "action": Action.NORTH, "q": (0.1, 0.2), "target": [3.0, 4.0]})
    return frames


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
