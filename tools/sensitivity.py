"""How much the Fig 5 numbers depend on what the paper leaves open (docs/paper.md).

    python -m tools.sensitivity [--episodes 1000] [--levels 0,100] [--out DIR]

The fig2 scene in case I, with the collision radius 0.5 m or 1.0 m, and four obstacle layouts:
- ``fig2``: the file's six obstacles, off the lattice, 1.3-1.4 m beside the direct lines;
- ``fig2 on lattice``: the same six rounded to the nearest lattice point (r = 1 m grid);
- ``0.4 m off lines``: the four beside-the-line obstacles moved to 0.4 m off the drones'
  direct lines north (east = -4 and +4), the two between the drones unchanged;
- ``random``: six obstacles drawn per episode, uniformly in north 4..26 m, east -7..7 m
  (``[obstacles] random = { count = 6, region = [[4, -7], [26, 7]] }``).
Each cell is ``episodes`` episodes (ids 0..episodes-1, the mission's seed). Prints a Markdown
table of per-drone success and collision rates; ``--out`` also writes ``sensitivity.csv``.
The table is a study (``tools.study``, docs/studies.md; ``studies/sensitivity.toml`` is the
same as a file): ``--workers N`` runs it on a local cluster of N processes,
``--scheduler ADDRESS`` on a dask.distributed scheduler, the default in this process.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from companion.mission import Mission, MissionError, RandomObstacles, load
from tools import study
from tools._runtime import tune_allocator
from tools.study import parse_levels

MISSION = "missions/fig2.toml"
RADII = (0.5, 1.0)
OFF_LINES = ((8.5, -3.6), (12.5, 4.4), (16.5, -4.4), (20.5, 3.6), (24.5, -0.2), (5.5, 0.4))
RANDOM = RandomObstacles(count=6, region_min=(4.0, -7.0), region_max=(26.0, 7.0))


def layouts(base: Mission) -> dict[str, dict[str, Any]]:
    """Each layout's name and the mission keys that make it (none: the file's own)."""
    pts = np.asarray(base.obstacles.points)
    on_lattice = np.floor(pts / base.step_m + 0.5) * base.step_m
    as_lists = lambda a: [[float(n), float(e)] for n, e in a]  # noqa: E731
    return {
        "fig2 (off lattice, 1.3-1.4 m beside the lines)": {},
        "fig2 rounded to lattice points": {"obstacles.points": as_lists(on_lattice)},
        "0.4 m off the direct lines": {"obstacles.points": as_lists(OFF_LINES)},
        "random per episode (6 in N 4..26, E -7..7)": {
            "obstacles.points": [],
            "obstacles.random": {"count": RANDOM.count,
                                 "region": [list(RANDOM.region_min), list(RANDOM.region_max)]},
        },
    }


def sensitivity_study(mission_path: str, n_episodes: int, levels: Sequence[float]
                      ) -> study.Study:
    """The table as a study: layouts x collision radii x levels, case I, the same episode
    ids 0..episodes-1 in every cell and at every level."""
    text = Path(mission_path).read_text(encoding="utf-8")
    base = load(mission_path)
    named = layouts(base)
    layout = study.Axis(
        "layout", tuple(named), tuple(
            tuple(study.Override(k, v, f"layout {name!r}: {k}") for k, v in keys.items())
            for name, keys in named.items()))
    radius = study.Axis(
        "obstacles.collision_radius_m", tuple(study.label(r) for r in RADII),
        tuple((study.Override("obstacles.collision_radius_m", r, "collision radius"),)
              for r in RADII))
    return study.Study(
        name="sensitivity", mission=base, mission_text=text,
        levels=np.asarray(levels, dtype=np.float64), reps=1, episodes=n_episodes,
        axes=(layout, radius), case="I", episode_ids="shared")


def run(mission_path: str, n_episodes: int, levels: Sequence[float],
        client: Any = None, progress: bool = False) -> list[dict[str, object]]:
    definition = sensitivity_study(mission_path, n_episodes, levels)
    result = study.run_study(definition, client, progress=progress)
    rows: list[dict[str, object]] = []
    for cell, outcome in zip(result.cells, result.outcomes, strict=True):
        for li, level in enumerate(outcome.levels):
            rows.append({
                "layout": cell.labels[0], "collision_radius_m": cell.mission.obstacles.
                collision_radius_m, "variance_m2": float(level),
                "success": outcome.success[li, 0].mean(axis=0),
                "collided": outcome.collided[li, 0].mean(axis=0),
            })
    return rows


def pct(x: np.ndarray) -> str:
    return " / ".join(f"{100 * v:.1f}" for v in x)


def markdown(rows: Sequence[dict[str, object]], levels: Sequence[float]) -> str:
    head = ["layout", "R_coll (m)"]
    for lv in levels:
        head += [f"success % σ²={lv:g} (UAV-1 / UAV-2)", f"collided % σ²={lv:g}"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    by_key = {(r["layout"], r["collision_radius_m"], r["variance_m2"]): r for r in rows}
    seen: list[tuple[object, object]] = []
    for r in rows:
        key = (r["layout"], r["collision_radius_m"])
        if key in seen:
            continue
        seen.append(key)
        cells = [str(key[0]), f"{key[1]:g}"]
        for lv in levels:
            c = by_key[(*key, float(lv))]
            cells += [pct(c["success"]), pct(c["collided"])]  # type: ignore[arg-type]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.sensitivity",
                                description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--levels", default="0,100", help="variances, as for tools.sweep")
    p.add_argument("--mission", default=MISSION)
    p.add_argument("--out", type=Path, default=None, help="also write DIR/sensitivity.csv")
    study.add_cluster_arguments(p, "default none: in this process")
    p.add_argument("--progress", action="store_true", help="a progress bar on stderr")
    args = p.parse_args(argv)
    tune_allocator()
    problem = study.cluster_problem(args) or (
        "--episodes must be >= 1" if args.episodes < 1 else None)
    if problem:
        print(f"sensitivity: {problem}", file=sys.stderr)
        return 2
    try:
        levels = [float(v) for v in parse_levels(args.levels)]
    except ValueError as exc:
        print(f"sensitivity: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    workers = 0 if args.workers is None and args.scheduler is None else args.workers
    try:
        with study.dask_client(args.scheduler, workers) as client:
            rows = run(args.mission, args.episodes, levels, client, progress=args.progress)
    except MissionError as exc:
        print(f"sensitivity: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the mission cannot be read, or the scheduler reached
        print(f"sensitivity: {exc}", file=sys.stderr)
        return 2
    print(markdown(rows, levels))
    print(f"\n{args.episodes} episodes per cell, case I, seed of {args.mission}: "
          f"{time.perf_counter() - t0:.1f} s", file=sys.stderr)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        path = args.out / "sensitivity.csv"
        with path.open("w", newline="") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(["layout", "collision_radius_m", "variance_m2", "drone",
                        "success_rate", "collision_rate"])
            for r in rows:
                for di, (s, c) in enumerate(zip(r["success"], r["collided"], strict=True)):  # type: ignore[call-overload]
                    w.writerow([r["layout"], f"{r['collision_radius_m']:g}",
                                f"{r['variance_m2']:g}", di + 1, f"{s:.4f}", f"{c:.4f}"])
        print(path, file=sys.stderr)
    return 0


# Run as ``tools.sensitivity`` (not ``__main__``): tasks pickle by reference to its modules.
if __name__ == "__main__":
    from tools.sensitivity import main as _main

    raise SystemExit(_main())
