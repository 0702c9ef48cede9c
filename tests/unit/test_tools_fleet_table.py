"""The fleet's end-of-run table says which drones kept the run from being a success."""

from __future__ import annotations

from tools.fleet import _table


def _drone(reached: bool, collisions: int) -> dict[str, object]:
    return {"reached_zone": reached, "time_to_zone_s": 10.0 if reached else None,
            "collisions": collisions, "min_obstacle_distance_m": 2.0,
            "min_drone_distance_m": 5.0, "failsafes": 0, "decisions": 9,
            "exploration_share": 0.1}


def _summary(drones: dict[str, dict[str, object]]) -> dict[str, object]:
    success = all(d["reached_zone"] and not d["collisions"] for d in drones.values())
    return {"drones": drones, "success": success, "front_coverage": 0.5,
            "sensor_radius_m": 10.0}


def test_a_failed_run_names_each_drone_and_why() -> None:
    text = _table(_summary({"uav1": _drone(True, 2), "uav2": _drone(True, 0),
                            "uav3": _drone(False, 0)}))
    last = text.splitlines()[-1]
    assert last.startswith("success: False (uav1 collided, uav3 never reached the zone)")
    assert "front coverage: 50%" in last
    assert len(text.splitlines()) == 1 + 3 + 1  # header, a row per drone, the verdict


def test_a_successful_run_gives_no_reason() -> None:
    last = _table(_summary({"uav1": _drone(True, 0)})).splitlines()[-1]
    assert last.startswith("success: True   front coverage")
