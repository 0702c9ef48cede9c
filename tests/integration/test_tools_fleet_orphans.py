"""tools.fleet killed by SIGKILL (no handler can run) still leaves no process behind."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from tests import MISSIONS

pytestmark = pytest.mark.integration


def _children_of_the_run(out: Path) -> list[psutil.Process]:
    found = []
    for p in psutil.process_iter(["cmdline"]):
        try:
            if any(str(out) in part for part in (p.info["cmdline"] or [])):
                found.append(p)
        except psutil.Error:
            continue
    return found


def _wait_until_flying(out: Path, tool: subprocess.Popen[bytes], timeout_s: float) -> None:
    """Until the run's world and both companions are up (the tool itself aside)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        names = [" ".join(p.info["cmdline"] or []) for p in _children_of_the_run(out)
                 if p.pid != tool.pid]
        if sum("companion" in n for n in names) == 2 and any("sim-vehicle" in n
                                                             for n in names):
            return
        time.sleep(0.2)
    pytest.fail("the fleet's processes did not all start")


def _gone_within(out: Path, timeout_s: float) -> list[str]:
    """The run's processes still there after waiting up to ``timeout_s`` for them to end."""
    deadline = time.monotonic() + timeout_s
    while _children_of_the_run(out) and time.monotonic() < deadline:
        time.sleep(0.2)
    return [" ".join(p.info["cmdline"] or []) for p in _children_of_the_run(out)]


def test_sigkill_of_the_fleet_takes_its_children_down(tmp_path: Path) -> None:
    out = tmp_path / "run"
    fleet = subprocess.Popen(
        [sys.executable, "-m", "tools.fleet", str(MISSIONS / "small.toml"), "--out", str(out),
         "--speed", "4", "--param", "COM_OF_LOSS_T=3", "--timeout", "120", "--quiet"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_until_flying(out, fleet, 60.0)
        os.kill(fleet.pid, signal.SIGKILL)
        fleet.wait(10)
        assert _gone_within(out, 45.0) == []
    finally:
        if fleet.poll() is None:
            fleet.kill()
            fleet.wait(10)
        for p in _children_of_the_run(out):  # whatever happened above, end what we started
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(p.pid, signal.SIGKILL)


@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGKILL])
def test_the_fault_matrix_ended_ends_its_cells_and_their_fleets(tmp_path: Path, how: int) -> None:
    """tools.faults runs each cell in a process of its own, which runs a fleet: SIGTERM of the
    matrix stops the cells (each stopping its fleet), and SIGKILL, where no handler runs,
    takes them down as well (each cell is SIGTERMed when the matrix dies). At real speed the
    cell's flight lasts over 30 s more (measured: 38 s, then a normal end, before the fix): a
    cell left to fly on fails the test; one stopped says so (its fleet's exit 130)."""
    out = tmp_path / "faults"
    matrix = subprocess.Popen(
        [sys.executable, "-m", "tools.faults", str(MISSIONS / "small.toml"), "--out", str(out),
         "--cells", "px4/stall5s", "--speed", "1", "--startup-s", "1", "--jobs", "1",
         "--param", "COM_OF_LOSS_T=5", "--timeout", "400"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_until_flying(out, matrix, 90.0)
        os.kill(matrix.pid, how)
        matrix.wait(60)
        assert _gone_within(out, 20.0) == []
        result = out / "px4" / "stall5s" / "result.json"
        if result.exists():  # the cell wrote what it had: an interrupted fleet
            assert json.loads(result.read_text())["fleet_exit"] == 130
    finally:
        if matrix.poll() is None:
            matrix.kill()
            matrix.wait(10)
        for p in _children_of_the_run(out):  # whatever happened above, end what we started
            with contextlib.suppress(ProcessLookupError, PermissionError, psutil.Error):
                p.kill()
