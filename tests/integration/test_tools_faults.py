"""tools.faults and tools.soak as real processes, briefly: two cells of the fault matrix (a
perception stall, a companion SIGKILLed and started again) and a soak of one repetition.

Only what the tools must do is asserted (the fault injected, the figures read back, the
files written); how the companion fares under the fault is what the tools measure, not
what this test checks."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import pytest

from companion.log import read_jsonl
from tests import MISSIONS

pytestmark = pytest.mark.integration
MISSION = str(MISSIONS / "small.toml")


def test_two_cells_of_the_matrix(tmp_path):
    out = tmp_path / "faults"
    proc = subprocess.run(
        [sys.executable, "-m", "tools.faults", MISSION, "--out", str(out),
         "--cells", "px4/stall5s,px4/restart", "--speed", "4", "--startup-s", "1",
         "--mid-s", "12", "--kill-after-decisions", "3", "--restart-after-s", "1",
         "--param", "COM_OF_LOSS_T=5", "--jobs", "2", "--timeout", "240"],
        capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr + proc.stdout
    with (out / "faults.csv").open() as f:
        rows = {r["cell"]: r for r in csv.DictReader(f)}
    assert set(rows) == {"stall5s", "restart"}
    for r in rows.values():
        assert int(r["drones"]) == 2
        assert int(r["setpoints"]) > 0
        assert r["outside_fence"] == "0"
    assert (out / "faults.md").exists()
    assert (out / "faults.png").stat().st_size > 10_000

    stall = out / "px4" / "stall5s"
    end = next(r for r in read_jsonl(stall / "world.jsonl") if r.get("event") == "end")
    assert end["perception_stalled"] > 0  # the world held its datagrams for the window
    assert json.loads((stall / "result.json").read_text())["sim_options"] == (
        "--perception-stall 13:5")

    restart = json.loads((out / "px4" / "restart" / "result.json").read_text())
    assert restart["killed_code"] == -9
    assert "restarted b" in restart["restart"]
    # The restarted companion set the killed run's files aside and logged a run of its own.
    assert (out / "px4" / "restart" / "b" / "earlier-1" / "decisions.jsonl").exists()
    assert (out / "px4" / "restart" / "b" / "decisions.jsonl").exists()


def test_a_soak_of_one_repetition(tmp_path):
    out = tmp_path / "soak"
    proc = subprocess.run(
        [sys.executable, "-m", "tools.soak", MISSION, "--out", str(out), "--duration-s", "1",
         "--speed", "4", "--sample-s", "1", "--param", "COM_OF_LOSS_T=5"],
        capture_output=True, text=True, timeout=400, check=False)
    result = json.loads((out / "soak.json").read_text())
    assert result["repetitions"] == 1, proc.stderr
    assert len(result["runs"]) == 2
    assert result["replays"]
    assert all(r["folder"] in ("a", "b") for r in result["replays"])
    with (out / "samples.csv").open() as f:
        procs = {r["process"] for r in csv.DictReader(f)}
    assert "sim-vehicle" in procs
    assert procs & {"a", "b"}
    assert result["mock_rss_mb"]["end"] > 0
    assert result["log_mb_per_sim_hour"] > 0
