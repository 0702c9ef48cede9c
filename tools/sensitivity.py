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
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from companion.mission import Mission, RandomObstacles, load
from sim_vehicle import episodes
from tools._runtime import tune_allocator
from tools.sweep import parse_levels

MISSION = "missions/fig2.toml"
RADII = (0.5, 1.0)
OFF_LINES = ((8.5, -3.6), (12.5, 4.4), (16.5, -4.4), (20.5, 3.6), (24.5, -0.2), (5.5, 0.4))
RANDOM = RandomObstacles(count=6, region_min=(4.0, -7.0), region_max=(26.0, 7.0))


def layouts(base: Mission) -> dict[str, Mission]:
    ob = base.obstacles
    pts = np.asarray(ob.points)
    on_lattice = np.floor(pts / base.step_m + 0.5) * base.step_m
    as_points = lambda a: tuple((float(n), float(e)) for n, e in a)  # noqa: E731
    return {
        "fig2 (off lattice, 1.3-1.4 m beside the lines)": base,
        "fig2 rounded to lattice points": dataclasses.replace(
            base, obstacles=dataclasses.replace(ob, points=as_points(on_lattice))),
        "0.4 m off the direct lines": dataclasses.replace(
            base, obstacles=dataclasses.replace(ob, points=OFF_LINES)),
        "random per episode (6 in N 4..26, E -7..7)": dataclasses.replace(
            base, obstacles=dataclasses.replace(ob, points=(), random=RANDOM)),
    }


def run(mission_path: str, n_episodes: int, levels: Sequence[float]) -> list[dict[str, object]]:
    base = load(mission_path)
    ids = np.arange(n_episodes, dtype=np.int64)
    rows: list[dict[str, object]] = []
    for name, m in layouts(base).items():
        for radius in RADII:
            mm = dataclasses.replace(
                m, obstacles=dataclasses.replace(m.obstacles, collision_radius_m=radius))
            for level in levels:
                res = episodes.run(mm, ids, variance_m2=float(level), case="I")
                rows.append({
                    "layout": name, "collision_radius_m": radius, "variance_m2": float(level),
                    "success": res.success.mean(axis=0), "collided": res.collided.mean(axis=0),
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
    args = p.parse_args(argv)
    tune_allocator()
    levels = [float(v) for v in parse_levels(args.levels)]
    t0 = time.perf_counter()
    rows = run(args.mission, args.episodes, levels)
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


if __name__ == "__main__":
    raise SystemExit(main())
