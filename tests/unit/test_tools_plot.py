"""tools.plot: a mission's episode 0 becomes a real picture; draw_scene takes plain arrays."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image as mpimg
import matplotlib.pyplot as plt
import numpy as np
import pytest

from tests import MISSIONS
from tools import plot

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", ["fig3", "fig8"])
def test_plot_writes_a_non_empty_png(
    name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert plot.main([str(ROOT / "missions" / f"{name}.toml"), "--out", str(tmp_path)]) == 0
    out = tmp_path / f"{name}.png"
    assert capsys.readouterr().out.strip() == str(out)
    img = mpimg.imread(out)
    assert img.ndim == 3
    assert img.shape[0] >= 400
    assert img.shape[1] >= 400
    assert img[..., :3].std() > 0.05  # lines drawn, not a blank canvas
    # Red (paths and believed obstacles) is present: some pixels are strongly red.
    rgb = img[..., :3]
    assert np.count_nonzero((rgb[..., 0] > 0.8) & (rgb[..., 1] < 0.3) & (rgb[..., 2] < 0.3)) > 50


def test_scene_from_mission_contents() -> None:
    name, scene = plot.scene_from_mission(ROOT / "missions" / "fig8.toml")
    assert name == "fig8"
    assert len(scene.fronts) == 2  # a moving fire: initial and final
    assert not np.array_equal(scene.fronts[0][0], scene.fronts[1][0])
    assert scene.obstacle_tracks is not None  # mobile obstacles
    assert all(b is None for b in scene.obstacles_believed)  # no noise in fig8


def test_scene_believed_obstacles_only_with_noise() -> None:
    _, quiet = plot.scene_from_mission(ROOT / "missions" / "fig2.toml")
    _, noisy = plot.scene_from_mission(ROOT / "missions" / "fig4.toml")
    assert all(b is None for b in quiet.obstacles_believed)
    assert all(b is not None and b.shape == (6, 2) for b in noisy.obstacles_believed)
    assert len(quiet.fronts) == 1
    assert quiet.obstacle_tracks is None


def test_draw_scene_from_plain_arrays() -> None:
    fig, ax = plt.subplots()
    square = np.array([[10.0, -5.0], [10.0, 5.0], [20.0, 5.0], [20.0, -5.0]])
    paths = [np.array([[0.0, -3.0], [5.0, -3.0], [9.0, -3.0]]),
             np.array([[0.0, 3.0], [9.0, 3.0]]), np.array([[0.0, 0.0], [8.0, 0.0]])]
    plot.draw_scene(ax, [[square]], np.array([[5.0, 0.5]]), [None, np.array([[5.5, 1.0]]), None],
                    paths, safety_margin_m=2.0)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "UAV-3" in labels
    assert "obstacles as UAV-2 believed" in labels
    plt.close(fig)


def test_a_folder_without_logs_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert plot.main([str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "neither a fleet run" in capsys.readouterr().err


def test_fleet_logdir_draws_the_flown_paths(tmp_path: Path) -> None:
    import json

    from companion.mission import load
    from sim_vehicle.live_world import LiveWorld

    mission = load(str(MISSIONS / "fig8.toml"))  # mobile obstacles and a moving fire
    world = LiveWorld(mission)
    lines = [{"event": "header", **world.header()}]
    for k in range(60):
        t = k * 1.5
        pos = np.array([[min(t, 28.0), -4.0, -10.0], [min(t, 28.0), 4.0, -10.0]])
        world.step(t, pos)
        lines.append({"event": "truth", **world.truth(t, pos)})
    (tmp_path / "world.jsonl").write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    name, scene = plot.scene_from_logdir(tmp_path)
    assert name == "fig8"
    assert len(scene.paths) == 2
    assert scene.paths[0].shape == (60, 2)
    assert scene.paths[0][-1, 0] == pytest.approx(28.0)
    assert scene.obstacle_tracks is not None  # they walked
    assert len(scene.fronts) == 2  # the fire drifted: initial and final fronts
    png = plot.draw_fleet(tmp_path, tmp_path / "paths.png")
    img = mpimg.imread(png)
    assert img.shape[0] > 300
    assert img.shape[1] > 300


def _segments(ring: list[list[float]]) -> list[list[list[float]]]:
    return [[ring[i], ring[(i + 1) % len(ring)]] for i in range(len(ring))]


SQUARE = [[30.0, -5.0], [30.0, 5.0], [40.0, 5.0], [40.0, -5.0]]
TRIANGLE = [[60.0, 0.0], [70.0, 5.0], [70.0, -5.0]]


def test_rings_come_back_from_the_logged_segments() -> None:
    rings = plot.rings_from_segments(_segments(SQUARE) + _segments(TRIANGLE))
    assert [r.tolist() for r in rings] == [SQUARE, TRIANGLE]
    with pytest.raises(ValueError, match="rings"):
        plot.rings_from_segments([[[0.0, 0.0], [1.0, 1.0]], [[5.0, 5.0], [6.0, 6.0]]])


def _write_drone_log(logdir: Path, mission_path: str) -> None:
    import json

    logdir.mkdir()
    moved = [[n + 2.0, e] for n, e in SQUARE]
    lines = [{"record": "start", "drone_id": "uav7", "mission_path": mission_path}]
    for k, (cell, target, front) in enumerate([([0.0, 0.0], [2.0, 0.0], SQUARE),
                                               ([2.0, 0.0], [4.0, 0.0], moved)]):
        lines.append({"record": "decision", "k": k, "target": target,
                      "observation": {"position": cell, "obstacles": [[3.0, 1.0]],
                                      "drones": [], "front": _segments(front)}})
    lines.append({"record": "end", "action": "land"})
    (logdir / "decisions.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))


def test_one_drones_log_draws_its_cells_and_the_zone_of_its_mission(tmp_path: Path) -> None:
    _write_drone_log(tmp_path / "uav7", str(ROOT / "missions" / "small.toml"))
    label, scene = plot.scene_from_logdir(tmp_path / "uav7")
    assert label == "uav7"
    np.testing.assert_array_equal(scene.paths[0], [[0.0, 0.0], [2.0, 0.0], [4.0, 0.0]])
    assert len(scene.fronts) == 2  # the front moved between the first and last decision
    assert scene.fronts[0][0].tolist() == SQUARE
    from companion.mission import load

    assert scene.safety_margin_m == load(ROOT / "missions" / "small.toml").fire.safety_margin_m
    assert plot.main([str(tmp_path / "uav7"), "--out", str(tmp_path / "png")]) == 0
    assert (tmp_path / "png" / "uav7.png").stat().st_size > 10_000


def test_a_drone_log_whose_mission_is_gone_still_draws_and_says_so(tmp_path: Path) -> None:
    _write_drone_log(tmp_path / "uav7", "no/such/mission.toml")
    _, scene = plot.scene_from_logdir(tmp_path / "uav7")
    assert scene.safety_margin_m == 0.0
    assert "mission file not found" in scene.title
