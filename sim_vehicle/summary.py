"""A fleet run's summary (``summary.json``): from the world's truth log and each drone's log.

Per drone: ``reached_zone`` and ``time_to_zone_s`` (the first 2 Hz truth snapshot in the zone,
counted from the first one airborne), ``collisions`` (the world's collision events),
``min_obstacle_distance_m`` and ``min_drone_distance_m``, ``failsafes``, ``decisions``,
``exploration_share`` and the companion's ``exit_code``; overall ``success`` (every drone
reached the zone and none collided) and ``front_coverage`` (``metrics.front_coverage`` at the
last snapshot, within ``[world] sensor_radius_m``).

The minima are the world's own, taken from ``world.jsonl``'s ``end`` record: the live world
tracks them at every physics step, so the 2 Hz snapshots would miss the closest moments and
publish a larger number under the same name. A world that was killed before its ``end``
record leaves them None (unknown), never a snapshot estimate.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from companion.core import EXPLORE, ring_segments
from companion.log import DECISIONS_NAME, FAILSAFE_EVENT_KINDS, read_jsonl
from companion.mission import Mission
from sim_vehicle import metrics

WORLD_LOG_NAME = "world.jsonl"  # as sim-vehicle --log writes it


def _front(rec: dict[str, Any], header: dict[str, Any]) -> np.ndarray:
    """The front's segments at a snapshot: a static fire is only in the header."""
    rings = rec.get("front") or header["front_t0"]
    return ring_segments([np.asarray(r, dtype=np.float64) for r in rings])


def _zone_times(truths: list[dict[str, Any]], header: dict[str, Any], n: int,
                safety_margin_m: float) -> tuple[list[float | None], list[float | None]]:
    """Per drone: the sim time of its first snapshot in the zone while airborne, and of its
    first snapshot airborne (None where it never was)."""
    reached_s: list[float | None] = [None] * n
    airborne_from_s: list[float | None] = [None] * n
    for rec in truths:
        pos = np.asarray(rec["drones"], dtype=np.float64)
        flying = metrics.airborne(pos[:, 2])
        inside = metrics.drones_in_zone(pos[None, :, :2], _front(rec, header), safety_margin_m)[0]
        for i in np.flatnonzero(flying):
            if airborne_from_s[i] is None:
                airborne_from_s[i] = rec["t_s"]
            if reached_s[i] is None and inside[i]:
                reached_s[i] = rec["t_s"]
    return reached_s, airborne_from_s


def _drone(decisions: list[dict[str, Any]]) -> dict[str, Any]:
    """What one companion's decisions log says: decisions, exploration share, failsafes."""
    made = [d for d in decisions if d.get("record") == "decision"]
    explored = sum(1 for d in made if d.get("phase") == EXPLORE)
    failsafes = sum(1 for d in decisions if d.get("record") == "event"
                    and d.get("kind") in FAILSAFE_EVENT_KINDS)
    return {
        "failsafes": failsafes,
        "decisions": len(made),
        "exploration_share": round(explored / len(made), 3) if made else 0.0,
    }


def summarise(mission: Mission, out: Path, exit_codes: dict[str, int] | None = None
              ) -> dict[str, Any]:
    """summary.json of the fleet run in ``out``: ``out/world.jsonl`` and ``out/<id>/``.

    Logs cut by a kill are read as far as they go (a cut last line is skipped).
    """
    records = read_jsonl(out / WORLD_LOG_NAME, skip_bad=True, missing_ok=True)
    header = next((r for r in records if r.get("event") == "header"), {})
    truths = [r for r in records if r.get("event") == "truth"] if header else []
    collisions = [r for r in records if r.get("event") == "collision"]
    end: dict[str, Any] = next((r for r in reversed(records) if r.get("event") == "end"), {})
    ids = [d.id for d in mission.drones]
    n = len(ids)
    reached_s, airborne_from_s = _zone_times(truths, header, n, mission.fire.safety_margin_m)
    # The world's exact minima (its end record rounds them to mm; None: never came close).
    min_obstacle_m = end.get("min_obstacle_distance_m") or [None] * n
    min_drone_m = end.get("min_drone_distance_m") or [None] * n
    drones: dict[str, Any] = {}
    for i, did in enumerate(ids):
        t_zone, t_up = reached_s[i], airborne_from_s[i]
        log = _drone(read_jsonl(out / did / DECISIONS_NAME, skip_bad=True, missing_ok=True))
        drones[did] = {
            "reached_zone": t_zone is not None,
            "time_to_zone_s": None if t_zone is None or t_up is None
            else round(t_zone - t_up, 2),
            "collisions": sum(1 for c in collisions if c["drone"] == did),
            "min_obstacle_distance_m": min_obstacle_m[i],
            "min_drone_distance_m": min_drone_m[i],
            **log,
            "exit_code": (exit_codes or {}).get(did),
        }
    coverage = 0.0
    if truths:
        last = truths[-1]
        pos = np.asarray(last["drones"], dtype=np.float64)[:, :2]
        coverage = float(metrics.front_coverage(
            pos[None], _front(last, header), mission.world.sensor_radius_m)[0])
    return {
        "mission": mission.name,
        "drones": drones,
        "success": all(d["reached_zone"] and d["collisions"] == 0 for d in drones.values()),
        "front_coverage": round(coverage, 3),
        "sensor_radius_m": mission.world.sensor_radius_m,
        "sim_duration_s": truths[-1]["t_s"] if truths else 0.0,
    }
