"""tools.fleet killed by SIGKILL (no handler can run) still leaves no process behind."""

from __future__ import annotations

import contextlib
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


def test_sigkill_of_the_fleet_takes_its_children_down(tmp_path: Path) -> None:
    out = tmp_path / "run"
    fleet = subprocess.Popen(
        [sys.executable, "-m", "tools.fleet", str(MISSIONS / "small.toml"), "--out", str(out),
         "--speed", "4", "--param", "COM_OF_LOSS_T=3", "--timeout", "120", "--quiet"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:  # the world and both companions are up
            names = [" ".join(p.info["cmdline"] or []) for p in _children_of_the_run(out)
                     if p.pid != fleet.pid]
            if sum("companion" in n for n in names) == 2 and any("sim-vehicle" in n
                                                                 for n in names):
                break
            time.sleep(0.2)
        else:
            pytest.fail("the fleet's processes did not all start")
        os.kill(fleet.pid, signal.SIGKILL)
        fleet.wait(10)
        deadline = time.monotonic() + 45.0
        while _children_of_the_run(out) and time.monotonic() < deadline:
            time.sleep(0.2)
        left = [" ".join(p.info["cmdline"] or []) for p in _children_of_the_run(out)]
        assert left == []
    finally:
        if fleet.poll() is None:
            fleet.kill()
            fleet.wait(10)
        for p in _children_of_the_run(out):  # whatever happened above, end what we started
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(p.pid, signal.SIGKILL)
