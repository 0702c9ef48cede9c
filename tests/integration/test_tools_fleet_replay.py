"""The whole system as real processes (tools.fleet), its summary against its logs, and replay."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import psutil
import pytest

from companion.core import distance_to_segments, ring_segments
from companion.log import FAILSAFE_EVENT_KINDS, read_jsonl
from companion.mission import load
from tests import MISSIONS

pytestmark = pytest.mark.integration
MISSION = str(MISSIONS / "small.toml")


@pytest.fixture(scope="module")
def fleet_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("fleet")
    proc = subprocess.run(
        [sys.executable, "-m", "tools.fleet", MISSION, "--out", str(out), "--speed", "4",
         "--param", "COM_OF_LOSS_T=3", "--timeout", "90", "--quiet"],
        capture_output=True, text=True, timeout=150, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    return out


def _replay(logdir: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "tools.replay", str(logdir)],
                          capture_output=True, text=True, timeout=60, check=False)


def test_fleet_leaves_no_process_behind(fleet_run: Path) -> None:
    mine = [p for p in psutil.process_iter(["cmdline"])
            if any(str(fleet_run) in part for part in (p.info["cmdline"] or []))]
    assert mine == []


def test_summary_agrees_with_the_logs(fleet_run: Path) -> None:
    mission = load(MISSION)
    summary = json.loads((fleet_run / "summary.json").read_text())
    world = read_jsonl(fleet_run / "world.jsonl")
    truths = [r for r in world if r["event"] == "truth"]
    collisions = [r for r in world if r["event"] == "collision"]
    [end] = [r for r in world if r["event"] == "end"]
    seg = ring_segments([np.asarray(r) for r in mission.fire.rings])
    assert set(summary["drones"]) == {"a", "b"}
    for i, (did, d) in enumerate(summary["drones"].items()):
        records = read_jsonl(fleet_run / did / "decisions.jsonl")
        made = [r for r in records if r["record"] == "decision"]
        assert d["decisions"] == len(made) > 0
        explored = sum(1 for r in made if r["phase"] == 1)
        assert d["exploration_share"] == pytest.approx(explored / len(made), abs=1e-3)
        assert d["collisions"] == sum(1 for c in collisions if c["drone"] == did)
        airborne = np.array([r["drones"][i] for r in truths if r["drones"][i][2] < -0.5])
        d_front = distance_to_segments(airborne[:, None, :2], seg)[:, 0]
        assert d["reached_zone"] == bool((d_front <= mission.fire.safety_margin_m).any())
        assert d["exit_code"] == 0
        assert records[-1]["record"] == "end"  # the companion finished its mission
        assert d["failsafes"] == sum(1 for r in records if r["record"] == "event"
                                     and r["kind"] in FAILSAFE_EVENT_KINDS)
        # Minimum distances: the world's own per-step minima, as its end record has them.
        assert d["min_obstacle_distance_m"] == end["min_obstacle_distance_m"][i]
        assert d["min_drone_distance_m"] == end["min_drone_distance_m"][i]
        # The 2 Hz snapshots, recomputed independently, can only have missed closer moments.
        flying = [r for r in truths if r["drones"][i][2] < -0.5]
        obs_m = min(float(np.linalg.norm(np.asarray(r["obstacles"])[:, :2]
                                         - np.asarray(r["drones"][i][:2]), axis=1).min())
                    for r in flying)
        other = [j for j in range(len(summary["drones"])) if j != i]
        drone_m = min(float(np.linalg.norm(np.asarray(r["drones"])[other, :2]
                                           - np.asarray(r["drones"][i][:2]), axis=1).min())
                      for r in flying if all(r["drones"][j][2] < -0.5 for j in other))
        assert d["min_obstacle_distance_m"] <= obs_m + 1e-3
        assert d["min_drone_distance_m"] <= drone_m + 1e-3
        assert d["time_to_zone_s"] is not None
        assert 0.0 < d["time_to_zone_s"] < summary["sim_duration_s"]
    assert summary["success"] == all(
        d["reached_zone"] and d["collisions"] == 0 for d in summary["drones"].values())
    assert 0.0 <= summary["front_coverage"] <= 1.0
    img = mpimg.imread(fleet_run / "paths.png")
    assert img.shape[0] > 300


def test_every_recorded_decision_replays_exactly(fleet_run: Path) -> None:
    for did in ("a", "b"):
        proc = _replay(fleet_run / did)
        assert proc.returncode == 0, proc.stderr
        assert "reproduced exactly" in proc.stdout
        summary = json.loads(proc.stdout[: proc.stdout.rindex("}") + 1])
        assert summary["decisions"] == sum(summary["decisions_by_phase"].values()) > 0
        assert summary["distance_flown_m"] > 2 * load(MISSION).altitude_m  # up, across, down


@pytest.fixture
def log_copy(fleet_run: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "a"
    shutil.copytree(fleet_run / "a", dst)
    return dst


def test_truncated_tlog_is_reported_not_a_traceback(log_copy: Path) -> None:
    tlog = log_copy / "vehicle.tlog"
    data = tlog.read_bytes()
    tlog.write_bytes(data[:-7])
    proc = _replay(log_copy)
    assert proc.returncode == 2
    assert "truncated" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_corrupt_tlog_byte_is_reported(log_copy: Path) -> None:
    tlog = log_copy / "vehicle.tlog"
    data = bytearray(tlog.read_bytes())
    data[8 + 12] ^= 0xFF  # inside the first frame's payload: its CRC no longer matches
    tlog.write_bytes(bytes(data))
    proc = _replay(log_copy)
    assert proc.returncode == 2
    assert "corrupt" in proc.stderr


def test_an_edited_decision_is_the_first_divergence(log_copy: Path) -> None:
    path = log_copy / "decisions.jsonl"
    records = read_jsonl(path)
    made = [r for r in records if r["record"] == "decision"]
    victim = made[2]
    victim["q"][1] += 1e-9  # the smallest edit still changes the record
    path.write_text("".join(json.dumps(r) + "\n" for r in records))
    proc = _replay(log_copy)
    assert proc.returncode == 1
    assert f"decision {victim['k']} " in proc.stderr
    assert "diverges in q" in proc.stderr


def test_a_cut_decisions_log_is_a_clear_error(log_copy: Path) -> None:
    path = log_copy / "decisions.jsonl"
    text = path.read_text()
    path.write_text(text[: len(text) // 2])
    proc = _replay(log_copy)
    assert proc.returncode == 2
    assert "decisions.jsonl" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_mavlogdump_reads_the_tlog(fleet_run: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types", "HEARTBEAT",
         str(fleet_run / "b" / "vehicle.tlog")],
        capture_output=True, text=True, timeout=60, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("HEARTBEAT") > 5


def test_a_decisions_log_cut_between_records_is_not_passed(log_copy: Path) -> None:
    path = log_copy / "decisions.jsonl"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[: len(lines) // 2]))  # whole records: every line parses
    proc = _replay(log_copy)
    assert proc.returncode == 2
    assert "end record" in proc.stderr
    assert "Traceback" not in proc.stderr


def _frame_ends(data: bytes) -> list[int]:
    ends, pos = [], 0
    while pos < len(data):
        start = pos + 8
        pos = start + 12 + data[start + 1] + (13 if data[start + 2] & 0x01 else 0)
        ends.append(pos)
    return ends


def test_a_tlog_cut_at_a_frame_boundary_is_not_passed(log_copy: Path) -> None:
    tlog = log_copy / "vehicle.tlog"
    data = tlog.read_bytes()
    ends = _frame_ends(data)
    tlog.write_bytes(data[: ends[len(ends) // 3]])
    proc = _replay(log_copy)
    assert proc.returncode == 2
    assert "tlog is truncated" in proc.stderr


@pytest.mark.parametrize("bad", [5, [], "x", None])
def test_a_malformed_field_is_a_clear_error(log_copy: Path, bad: object) -> None:
    path = log_copy / "decisions.jsonl"
    records = read_jsonl(path)
    next(r for r in records if r["record"] == "decision")["perception"] = bad
    path.write_text("".join(json.dumps(r) + "\n" for r in records))
    proc = _replay(log_copy)
    assert proc.returncode == 2, proc.stderr
    assert "malformed" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_one_drones_log_is_drawn(fleet_run: Path, tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "tools.plot", str(fleet_run / "a"),
                           "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 0, proc.stderr
    img = mpimg.imread(tmp_path / "a.png")
    assert img.shape[0] > 300
    assert img[..., :3].std() > 0.05


def test_replay_runs_from_another_directory_and_warns_of_a_changed_mission(
        log_copy: Path, tmp_path: Path) -> None:
    start = next(r for r in read_jsonl(log_copy / "decisions.jsonl") if r["record"] == "start")
    assert Path(start["mission_path"]).is_absolute()
    assert len(start["mission_sha256"]) == 64
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    proc = subprocess.run([sys.executable, "-m", "tools.replay", str(log_copy)], cwd=elsewhere,
                          capture_output=True, text=True, timeout=60, check=False,
                          env={**os.environ, "PYTHONPATH": str(Path.cwd())})
    assert proc.returncode == 0, proc.stderr
    assert "warning" not in proc.stderr
    edited = tmp_path / "edited.toml"
    edited.write_text(Path(start["mission_path"]).read_text() + "\n# an edit\n")
    proc = subprocess.run([sys.executable, "-m", "tools.replay", str(log_copy), "--mission",
                           str(edited)], capture_output=True, text=True, timeout=60, check=False)
    assert "is not the file the drone flew" in proc.stderr
