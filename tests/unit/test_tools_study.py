"""tools.study: a study file loads or names its bad key and line; the CSV does not depend on
the chunking (dask's synchronous scheduler here; worker counts in tests/integration)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from companion.mission import MissionError, load
from sim_vehicle import episodes
from tests import MISSIONS, ROOT
from tools import sensitivity, study, sweep

STUDIES = ROOT / "studies"
FIG2 = MISSIONS / "fig2.toml"

SMALL = f"""\
[study]
name = "small"
mission = "{FIG2}"
levels = [0, 50]
reps = 2
episodes = 4

[set]
planner.case = "II"

[[axis.layout]]
label = "fig2"

[[axis.layout]]
label = "random"
set.obstacles.points = []
set.obstacles.random = {{ count = 4, region = [[6.0, -6.0], [24.0, 6.0]] }}

[grid]
obstacles.collision_radius_m = [0.5, 1.0]
"""


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def csv_bytes(result: study.StudyResult, path: Path) -> bytes:
    study.write_csv(result, path)
    return path.read_bytes()


def test_a_cell_is_its_mission_with_the_keys_set(tmp_path: Path) -> None:
    s = study.load(write(tmp_path, SMALL))
    grid = study.cells(s)
    assert [c.labels for c in grid] == [("fig2", "0.5"), ("fig2", "1"), ("random", "0.5"),
                                        ("random", "1")]
    random_1 = grid[3].mission
    assert random_1.obstacles.points == ()
    assert random_1.obstacles.random is not None
    assert random_1.obstacles.random.count == 4
    assert random_1.obstacles.collision_radius_m == 1.0
    assert random_1.planner.reward.case == "II"
    assert grid[0].mission.obstacles.points == load(FIG2).obstacles.points


def test_the_csv_does_not_depend_on_the_chunking_and_holds_the_engines_numbers(
        tmp_path: Path) -> None:
    s = study.load(write(tmp_path, SMALL))
    texts = {chunk: csv_bytes(study.run_study(s, None, progress=False, chunk=chunk),
                              tmp_path / f"c{chunk}.csv") for chunk in (3, 1000)}
    assert texts[3] == texts[1000]  # 6 tasks of 3, 2 and 3 episodes a cell, against 1
    rows = list(csv.DictReader(texts[3].decode().splitlines()))
    assert list(rows[0]) == ["layout", "obstacles.collision_radius_m", "variance_m2", "drone",
                             *study.STUDY_METRICS]
    assert len(rows) == 2 * 2 * 2 * 2  # layouts x radii x levels x drones
    assert [(r["layout"], r["obstacles.collision_radius_m"], r["variance_m2"], r["drone"])
            for r in rows[:5]] == [("fig2", "0.5", "0", "uav1"), ("fig2", "0.5", "0", "uav2"),
                                   ("fig2", "0.5", "50", "uav1"), ("fig2", "0.5", "50", "uav2"),
                                   ("fig2", "1", "0", "uav1")]

    random_1 = study.cells(s)[3].mission
    ids = study.episode_ids(2, 2, 4)  # per level: unique ids in (level, rep, episode) order
    for li, level in enumerate((0.0, 50.0)):
        res = episodes.run(random_1, ids[li].reshape(-1), variance_m2=level)
        per_rep = res.collided.reshape(2, 4, 2).sum(axis=1)
        for di, drone in enumerate(("uav1", "uav2")):
            row = next(r for r in rows if r["layout"] == "random" and r["variance_m2"] ==
                       f"{level:g}" and r["drone"] == drone and
                       r["obstacles.collision_radius_m"] == "1")
            assert math.isclose(float(row["mean_collisions"]), per_rep[:, di].mean(),
                                abs_tol=5e-5)
            assert math.isclose(float(row["success_rate"]), res.success[:, di].mean(),
                                abs_tol=5e-5)
            assert math.isclose(float(row["collision_rate"]), res.collided[:, di].mean(),
                                abs_tol=5e-5)


def test_shared_ids_repeat_at_every_level() -> None:
    ids = study.episode_ids(3, 2, 4, "shared")
    assert ids.shape == (3, 2, 4)
    assert np.array_equal(ids[0], ids[2])
    assert np.array_equal(ids[1].reshape(-1), np.arange(8))
    assert np.unique(study.episode_ids(3, 2, 4)).size == 24


@pytest.mark.parametrize(("figure", "mission", "levels"), [
    (5, "fig2", "0:100:2"), (6, "fig2", "0:100:2"), (7, "fig7", "0"), (8, "fig8", "0")])
def test_the_paper_studies_are_the_sweeps_defaults(figure: int, mission: str,
                                                   levels: str) -> None:
    from_file = study.load(STUDIES / f"fig{figure}.toml")
    m = load(MISSIONS / f"{mission}.toml")
    from_sweep = sweep.sweep_study(m, sweep.parse_levels(levels), 10, 100,
                                   sweep.FIGURE_CASE[min(figure, 6)])
    assert from_file.levels is not None
    assert from_sweep.levels is not None
    assert np.array_equal(from_file.levels, from_sweep.levels)
    for name in ("reps", "episodes", "case", "variant", "collision_check", "episode_ids",
                 "chunk", "fixed", "axes"):
        assert getattr(from_file, name) == getattr(from_sweep, name), name
    assert from_file.mission == m


def test_the_sensitivity_study_file_is_the_tools_default() -> None:
    from_file = study.load(STUDIES / "sensitivity.toml")
    built = sensitivity.sensitivity_study(str(FIG2), 1000, [0.0, 100.0])
    a, b = study.cells(from_file), study.cells(built)
    assert [c.labels for c in a] == [c.labels for c in b]
    assert all(x.mission == y.mission for x, y in zip(a, b, strict=True))
    for name in ("reps", "episodes", "case", "variant", "episode_ids"):
        assert getattr(from_file, name) == getattr(built, name), name
    assert [ax.name for ax in from_file.axes] == [ax.name for ax in built.axes]


def test_the_example_study_loads_every_cell() -> None:
    s = study.load(STUDIES / "example.toml")
    grid = study.cells(s)
    assert len(grid) == 16
    assert {c.mission.variant for c in grid} == {"paper", "safe"}
    assert {c.mission.noise.model for c in grid} == {"static", "per_step"}


def line_of(text: str, marker: str) -> int:
    return next(i for i, line in enumerate(text.splitlines(), 1) if marker in line)


HEAD = f'[study]\nmission = "{FIG2}"\nlevels = [0]\n'
BAD = [
    # (id, text after HEAD, key, marker on the offending line, words of the reason)
    ("unknown study key", "reps = 2\nepisodez = 3\n", "study.episodez", "episodez",
     "unknown key"),
    ("bad levels", "", "study.levels", "levels", "levels"),
    ("grid value not a list", "[grid]\nobstacles.collision_radius_m = 0.5\n",
     "grid.obstacles.collision_radius_m", "collision_radius_m", "non-empty list"),
    ("bad grid value", "[grid]\nplanner.alpha = [0.3]\nobstacles.collision_radius_m = [0.5, -1]\n",
     "grid.obstacles.collision_radius_m[1]", "collision_radius_m", "must be > 0"),
    ("unknown mission key", "[set]\nplanner.alpah = 0.5\n", "set.planner.alpah", "alpah",
     "unknown key"),
    ("bad key in an axis entry", '[[axis.layout]]\nlabel = "a"\n[[axis.layout]]\nlabel = "b"\n'
     'set.noise.model = "sometimes"\n', "axis.layout[1].set.noise.model", "sometimes",
     "must be one of"),
    ("missing label", '[[axis.layout]]\nlabel = "a"\n[[axis.layout]]\nset.noise.model = '
     '"static"\n', "axis.layout[1].label", None, "missing"),
    ("duplicate label", '[[axis.layout]]\nlabel = "a"\n[[axis.layout]]\nlabel = "a" # 2\n',
     "axis.layout[1].label", "# 2", "duplicate"),
    ("variance with levels", "[grid]\nnoise.variance_m2 = [1, 2]\n", "grid.noise.variance_m2[0]",
     "variance_m2", "study.levels"),
    ("a key set twice", '[set]\nobstacles.mobile = true\n[grid]\nobstacles.mobile = [true]\n',
     "grid.obstacles.mobile[0]", "[true]", "also set by set.obstacles.mobile"),
    ("a derived check", "[set]\nobstacles.points = [[0.0, -4.2]]\n", "set.obstacles.points",
     "points", "starts inside obstacle"),
    ("an axis named like a column", '[[axis.drone]]\nlabel = "a"\n', "axis.drone", "axis.drone",
     "column"),
]


@pytest.mark.parametrize(("tail", "key", "marker", "words"), [b[1:] for b in BAD],
                         ids=[b[0] for b in BAD])
def test_a_malformed_study_names_its_key_and_line(tmp_path: Path, tail: str, key: str,
                                                  marker: str | None, words: str) -> None:
    head = HEAD.replace("levels = [0]", 'levels = "9:1:1"') if key == "study.levels" else HEAD
    text = head + tail
    path = write(tmp_path, text)
    with pytest.raises(MissionError) as info:
        study.cells(study.load(path))
    err = info.value
    assert err.path == str(path)
    assert err.key == key
    expected = None if marker is None else line_of(text, marker)
    assert err.line == expected, str(err)
    assert words in err.reason
    assert str(err).startswith(f"{path}:{expected}: {key}: " if expected else f"{path}: {key}: ")


def test_syntax_and_file_errors(tmp_path: Path) -> None:
    path = write(tmp_path, HEAD + "reps = = 2\n")
    with pytest.raises(MissionError) as info:
        study.load(path)
    assert (info.value.key, info.value.line) == ("(syntax)", 4)
    with pytest.raises(MissionError, match="cannot read"):
        study.load(tmp_path / "none.toml")
    path = write(tmp_path, '[study]\nmission = "none.toml"\n')
    with pytest.raises(MissionError) as info:
        study.load(path)
    assert (info.value.key, info.value.line) == ("study.mission", 2)


def test_the_command_writes_csv_and_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                        ) -> None:
    path = write(tmp_path, SMALL.replace("reps = 2", "reps = 1").replace("episodes = 4",
                                                                          "episodes = 3"))
    out = tmp_path / "out"
    assert study.main([str(path), "--out", str(out), "--workers", "0", "--quiet"]) == 0
    assert (out / "study.csv").read_text().count("\n") == 1 + 16
    img = mpimg.imread(out / "study.png")
    assert img.shape[0] > 200
    assert img.std() > 0.01
    assert "4 cells, 24 episodes" in capsys.readouterr().out


def test_a_bad_study_is_one_line_and_writes_nothing(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    path = write(tmp_path, HEAD + "[grid]\nplanner.case = ['I', 'III']\n")
    out = tmp_path / "out"
    assert study.main([str(path), "--out", str(out), "--workers", "0"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1
    assert err[0].startswith(f"study: {path}:5: grid.planner.case[1]: must be one of")
    assert not out.exists()
    assert study.main([str(path), "--out", str(out), "--scheduler", "tcp://h:1",
                       "--workers", "2"]) == 2
    assert "--workers is for the local cluster" in capsys.readouterr().err


def test_labels() -> None:
    assert [study.label(v) for v in (True, 3, 0.5, 1.0, 0.1 + 0.2, "safe", [1, 2])] == [
        "true", "3", "0.5", "1", repr(0.1 + 0.2), "safe", "[1,2]"]
