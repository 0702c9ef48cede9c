"""The fleet summary (sim_vehicle.summary) from hand-written logs: where each number comes from."""

from __future__ import annotations

import json
from pathlib import Path

from companion.mission import load
from sim_vehicle.summary import summarise

MISSION = load(Path(__file__).resolve().parents[2] / "missions" / "small.toml")
FRONT = [[[14.0, -10.0], [14.0, 10.0], [30.0, 10.0], [30.0, -10.0]]]


def _write(path: Path, records: list[dict[str, object]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(r) + "\n" for r in records))


def _world(tmp_path: Path, end: bool) -> None:
    header = {"event": "header", "drones": ["a", "b"], "front_t0": FRONT,
              "obstacles_t0": [[6.3, 0.7]]}
    truths = [
        {"event": "truth", "t_s": 0.0, "drones": [[0.0, -4.0, 0.0], [0.0, 4.0, 0.0]],
         "obstacles": [[6.3, 0.7]]},
        {"event": "truth", "t_s": 1.0, "drones": [[2.0, -4.0, -6.0], [0.0, 4.0, 0.0]],
         "obstacles": [[6.3, 0.7]]},
        {"event": "truth", "t_s": 5.0, "drones": [[12.0, -4.0, -6.0], [6.0, 2.0, -6.0]],
         "obstacles": [[6.3, 0.7]]},
    ]
    collision = {"event": "collision", "t_s": 4.0, "drone": "b", "kind": "obstacle",
                 "other": 0, "distance_m": 0.5}
    # The world's per-step minima: closer than any snapshot shows.
    tail = [{"event": "end", "collisions": 1, "min_obstacle_distance_m": [3.1, 0.5],
             "min_drone_distance_m": [7.25, None]}] if end else []
    _write(tmp_path / "world.jsonl", [header, *truths, collision, *tail])
    for did, phases in (("a", [1, 2, 2, 2]), ("b", [2])):
        _write(tmp_path / did / "decisions.jsonl", [
            {"record": "start"},
            *({"record": "decision", "k": k, "phase": ph} for k, ph in enumerate(phases)),
            {"record": "event", "kind": "hold"},
            {"record": "event", "kind": "clamp"},
            {"record": "end"},
        ])


def test_minima_are_the_worlds_own_from_its_end_record(tmp_path: Path) -> None:
    _world(tmp_path, end=True)
    s = summarise(MISSION, tmp_path, {"a": 0, "b": 3})
    a, b = s["drones"]["a"], s["drones"]["b"]
    assert (a["min_obstacle_distance_m"], a["min_drone_distance_m"]) == (3.1, 7.25)
    assert (b["min_obstacle_distance_m"], b["min_drone_distance_m"]) == (0.5, None)
    # Reached at t = 5 (2 m from the front), airborne from t = 1; b never in the zone.
    assert (a["reached_zone"], a["time_to_zone_s"]) == (True, 4.0)
    assert (b["reached_zone"], b["time_to_zone_s"]) == (False, None)
    assert (a["collisions"], b["collisions"]) == (0, 1)
    assert (a["decisions"], a["exploration_share"], a["failsafes"]) == (4, 0.25, 1)
    assert (a["exit_code"], b["exit_code"]) == (0, 3)
    assert s["success"] is False
    assert 0.0 < s["front_coverage"] < 1.0
    assert s["sim_duration_s"] == 5.0


def test_a_world_killed_before_its_end_record_leaves_the_minima_unknown(tmp_path: Path) -> None:
    _world(tmp_path, end=False)
    s = summarise(MISSION, tmp_path)
    assert all(d["min_obstacle_distance_m"] is None and d["min_drone_distance_m"] is None
               for d in s["drones"].values())
    assert s["drones"]["a"]["reached_zone"] is True
    assert s["drones"]["a"]["exit_code"] is None


def test_no_logs_at_all_is_an_empty_summary(tmp_path: Path) -> None:
    s = summarise(MISSION, tmp_path)
    assert s["success"] is False
    assert s["front_coverage"] == 0.0
    assert s["drones"]["a"]["decisions"] == 0
