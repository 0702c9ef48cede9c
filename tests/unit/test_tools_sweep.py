"""tools.sweep: a tiny sweep writes the CSV and PNG, byte-identical on a rerun."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from companion.mission import load
from sim_vehicle import episodes
from tools import sweep

ROOT = Path(__file__).resolve().parents[2]
MISSION = str(ROOT / "missions" / "fig2.toml")
TINY = ["--levels", "0:50:50", "--reps", "2", "--episodes", "5", "--mission", MISSION,
        "--quiet"]


def test_parse_levels() -> None:
    assert np.array_equal(sweep.parse_levels("0:100:2"), np.arange(0, 101, 2))
    assert sweep.parse_levels("0:100:2").size == 51
    assert np.array_equal(sweep.parse_levels("0,5,7.5"), [0.0, 5.0, 7.5])
    assert np.array_equal(sweep.parse_levels("3:3:1"), [3.0])
    for bad in ("0:10", "5:0:1", "0:10:0", "-1,2", ""):
        with pytest.raises(ValueError, match="levels"):
            sweep.parse_levels(bad)


def test_episode_ids_unique_per_level_rep_episode() -> None:
    ids = sweep.episode_ids(51, 10, 100)
    assert ids.shape == (51, 10, 100)
    assert np.unique(ids).size == ids.size


def test_tiny_sweep_writes_csv_and_png_and_is_byte_identical(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    assert sweep.main(["--figure", "5", "--out", str(a), *TINY]) == 0
    assert sweep.main(["--figure", "5", "--out", str(b), "--chunk", "3", *TINY]) == 0
    text = (a / "fig5.csv").read_bytes()
    assert text == (b / "fig5.csv").read_bytes()  # also: chunking changes nothing

    rows = list(csv.reader(text.decode().splitlines()))
    assert rows[0][:4] == ["variance_m2", "drone", "mean_collisions", "success_rate"]
    body = rows[1:]
    assert len(body) == 2 * 2  # levels x drones
    assert [r[0] for r in body] == ["0", "0", "50", "50"]
    assert [r[1] for r in body] == ["uav1", "uav2", "uav1", "uav2"]

    # The numbers, recomputed from the engine with the documented id layout.
    m = load(MISSION)
    ids = sweep.episode_ids(2, 2, 5)
    for li, level in enumerate([0.0, 50.0]):
        res = episodes.run(m, ids[li].reshape(-1), variance_m2=level, case="I")
        per_rep = res.collided.reshape(2, 5, 2).sum(axis=1)  # (reps, drones)
        for di in range(2):
            r = body[2 * li + di]
            assert math.isclose(float(r[2]), per_rep[:, di].mean(), abs_tol=5e-5)
            assert math.isclose(float(r[3]), res.success[:, di].mean(), abs_tol=5e-5)

    img = mpimg.imread(a / "fig5.png")
    assert img.shape[0] > 200
    assert img.shape[1] > 200
    assert img.std() > 0.01  # not a blank canvas


def test_figure_6_is_case_ii(tmp_path: Path) -> None:
    assert sweep.main(["--figure", "6", "--out", str(tmp_path), *TINY]) == 0
    assert (tmp_path / "fig6.csv").exists()
    assert (tmp_path / "fig6.png").stat().st_size > 0
    m = load(MISSION)
    ids = sweep.episode_ids(2, 2, 5)[1].reshape(-1)
    res = episodes.run(m, ids, variance_m2=50.0, case="II")
    rows = list(csv.reader((tmp_path / "fig6.csv").read_text().splitlines()))[1:]
    assert math.isclose(float(rows[2][3]), res.success[:, 0].mean(), abs_tol=5e-5)


def test_seed_override_changes_the_result(tmp_path: Path) -> None:
    args = ["--figure", "5", "--levels", "60", "--reps", "2", "--episodes", "20",
            "--mission", MISSION, "--quiet"]
    assert sweep.main([*args, "--out", str(tmp_path / "a"), "--seed", "1"]) == 0
    assert sweep.main([*args, "--out", str(tmp_path / "b"), "--seed", "2"]) == 0
    assert (tmp_path / "a" / "fig5.csv").read_bytes() != (tmp_path / "b" / "fig5.csv").read_bytes()


def test_path_collision_check_reaches_the_engine(tmp_path: Path) -> None:
    args = ["--figure", "5", "--levels", "60", "--reps", "2", "--episodes", "100",
            "--mission", MISSION, "--quiet"]
    assert sweep.main([*args, "--out", str(tmp_path / "d")]) == 0
    assert sweep.main([*args, "--out", str(tmp_path / "p"), "--collision-check", "path"]) == 0

    def collisions(folder: str) -> float:
        rows = list(csv.reader((tmp_path / folder / "fig5.csv").read_text().splitlines()))[1:]
        return sum(float(r[2]) for r in rows)

    m = load(MISSION)
    ids = sweep.episode_ids(1, 2, 100).reshape(-1)
    res = episodes.run(m, ids, variance_m2=60.0, case="I", collision_check="path")
    assert collisions("p") == pytest.approx(res.collided.sum() / 2, abs=1e-3)  # mean of 2 reps
    assert collisions("p") > collisions("d")  # 79 against 75 colliding drone-episodes here


def test_bad_levels_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert sweep.main(["--figure", "5", "--out", str(tmp_path), "--levels", "9:1:1"]) == 2
    assert "levels" in capsys.readouterr().err


@pytest.mark.parametrize("content", [None, "[mission]\nname = 3\n"], ids=["missing", "bad"])
def test_a_mission_that_does_not_load_exits_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str | None
) -> None:
    path = tmp_path / "missing.toml"
    if content is not None:
        path.write_text(content, encoding="utf-8")
    out = tmp_path / "out"
    assert sweep.main(["--figure", "5", "--out", str(out), "--mission", str(path), "--quiet"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"sweep: {path}")
    assert not out.exists()  # nothing written
