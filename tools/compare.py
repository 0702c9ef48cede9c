"""The paper's planner and the safe variant side by side, on the same scenes and seeds.

    python -m tools.compare --scene fig5|fig6|fig7|fig8|random|default|goodson
        [--episodes 1000] [--levels 0,2,10,50,100] [--models static,per_step] [--out DIR]

Each scene is run by both variants over the same episode ids (so the same obstacle layouts,
noise draws and walks): at each noise level and model, ids ``level_index * episodes`` onward.
One Markdown table per scene; a row per (noise model, sigma^2, variant):

- success: share of the drones (over all episodes) that reached the zone without colliding;
- episodes with a collision: share of the episodes in which any drone collided;
- decisions to the zone: mean over the drones that succeeded in both variants' runs of the
  same episode (the only fair comparison: where one variant fails, there is no time);
- front coverage at the end: mean over the episodes (``metrics.front_coverage``, within
  ``[world] sensor_radius_m``), and its best possible, min(1, n * 2 * sensor radius / front
  length);
- decisions per second: drone-decisions of the engine over its wall time (one core).

Scenes: ``fig5``/``fig6`` the fig2 scene in case I/II (levels and models as given; default
static and per_step); ``fig7``, ``fig8`` their files at the file's noise; ``random`` the
sensitivity table's random layout (six obstacles per episode in N 4..26, E -7..7, case I) at
collision radius 0.5 m and 1 m; ``default`` and ``goodson`` the missions. ``--out`` also
writes ``DIR/compare_<scene>.csv``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.mission import Mission, Noise, load
from sim_vehicle import episodes, world
from tools._runtime import tune_allocator
from tools.sensitivity import RANDOM
from tools.sweep import parse_levels

VARIANTS = ("paper", "safe")
SCENES = ("fig5", "fig6", "fig7", "fig8", "random", "default", "goodson")


@dataclass(frozen=True)
class Setting:
    """One row group: a mission, a case and a noise level and model."""

    label: str
    mission: Mission
    case: str | None
    variance_m2: float


@dataclass(frozen=True)
class Row:
    setting: str
    variant: str
    episodes: int
    success: float
    collided_episodes: float
    decisions_to_zone: float
    both_succeeded: int
    coverage: float
    best_coverage: float
    decisions_per_s: float
    replaced: float
    fallbacks: float


def best_coverage(mission: Mission) -> float:
    """min(1, n * 2 * sensor radius / front length) at t = 0."""
    seg = world.fire_segments(mission, 0.0)
    length = float(np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1).sum())
    n = len(mission.drones)
    return min(1.0, n * 2.0 * mission.world.sensor_radius_m / length)


def settings(scene: str, levels: Sequence[float], models: Sequence[str]) -> list[Setting]:
    if scene in ("fig5", "fig6"):
        base = load("missions/fig2.toml")
        case = "I" if scene == "fig5" else "II"
        return [Setting(f"{model}, σ² = {lv:g}",
                        dataclasses.replace(base, noise=Noise(lv, model)), case, lv)
                for model in models for lv in levels]
    if scene == "random":
        base = load("missions/fig2.toml")
        out = []
        for radius in (0.5, 1.0):
            ob = dataclasses.replace(base.obstacles, points=(), random=RANDOM,
                                     collision_radius_m=radius)
            m = dataclasses.replace(base, obstacles=ob)
            out += [Setting(f"R = {radius:g} m, σ² = {lv:g}", m, "I", lv) for lv in levels]
        return out
    path = {"fig7": "missions/fig7.toml", "fig8": "missions/fig8.toml",
            "default": "missions/default.toml", "goodson": "missions/goodson.toml"}[scene]
    m = load(path)
    return [Setting(f"{m.noise.model}, σ² = {m.noise.variance_m2:g}", m, None,
                    m.noise.variance_m2)]


def run_setting(s: Setting, ids: np.ndarray, chunk: int) -> list[Row]:
    results = {}
    walls = {}
    for variant in VARIANTS:
        parts = []
        t0 = time.perf_counter()
        for lo in range(0, ids.size, chunk):
            parts.append(episodes.run(s.mission, ids[lo:lo + chunk], variance_m2=s.variance_m2,
                                      case=s.case, variant=variant))
        walls[variant] = time.perf_counter() - t0
        results[variant] = parts
    def cat(variant: str, name: str) -> np.ndarray:
        return np.concatenate([getattr(p, name) for p in results[variant]])
    both = cat("paper", "success") & cat("safe", "success")  # (E, N)
    n = len(s.mission.drones)
    best = best_coverage(s.mission)
    rows = []
    for variant in VARIANTS:
        t_zone = cat(variant, "time_to_zone_steps")
        rows.append(Row(
            setting=s.label, variant=variant, episodes=int(ids.size),
            success=float(cat(variant, "success").mean()),
            collided_episodes=float(cat(variant, "collided").any(axis=1).mean()),
            decisions_to_zone=float(t_zone[both].mean()) if both.any() else float("nan"),
            both_succeeded=int(both.sum()),
            coverage=float(cat(variant, "front_coverage").mean()),
            best_coverage=best,
            decisions_per_s=float(cat(variant, "steps").sum() * n / walls[variant]),
            replaced=float(cat(variant, "replaced").mean()),
            fallbacks=float(cat(variant, "fallbacks").mean()),
        ))
    return rows


def markdown(scene: str, rows: Sequence[Row]) -> str:
    head = ["setting", "variant", "success", "episodes with a collision",
            "decisions to the zone (both succeed)", "front coverage at the end (best)",
            "decisions/s"]
    lines = [f"**{scene}** ({rows[0].episodes} episodes per row)", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        dz = "-" if np.isnan(r.decisions_to_zone) else (
            f"{r.decisions_to_zone:.1f} (n = {r.both_succeeded})")
        lines.append(
            f"| {r.setting} | {r.variant} | {100 * r.success:.1f} % | "
            f"{100 * r.collided_episodes:.2f} % | {dz} | "
            f"{100 * r.coverage:.1f} % ({100 * r.best_coverage:.1f} %) | "
            f"{r.decisions_per_s:,.0f} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.compare", description=__doc__.split("\n")[0])
    p.add_argument("--scene", choices=SCENES, required=True)
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--levels", default="0,2,10,50,100",
                   help="variances for fig5, fig6 and random, as for tools.sweep")
    p.add_argument("--models", default="static,per_step", help="noise models for fig5, fig6")
    p.add_argument("--chunk", type=int, default=2000, help="episodes per engine batch")
    p.add_argument("--out", type=Path, default=None, help="also write DIR/compare_<scene>.csv")
    p.add_argument("--complete-view", action="store_true",
                   help="the safe variant takes where nothing was in view as clear ground "
                        "([safe] complete_view: the engine's perception is complete)")
    args = p.parse_args(argv)
    tune_allocator()
    try:
        levels = [float(v) for v in parse_levels(args.levels)]
    except ValueError as exc:
        print(f"compare: {exc}", file=sys.stderr)
        return 2
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    if any(m not in ("static", "per_step") for m in models) or args.episodes < 1:
        print("compare: --models takes static and/or per_step; --episodes >= 1", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    rows: list[Row] = []
    for i, s in enumerate(settings(args.scene, levels, models)):
        if args.complete_view:
            s = dataclasses.replace(s, mission=dataclasses.replace(
                s.mission, safe=dataclasses.replace(s.mission.safe, complete_view=True)))
        ids = np.arange(args.episodes, dtype=np.int64) + i * args.episodes
        rows += run_setting(s, ids, args.chunk)
    print(markdown(args.scene, rows))
    print(f"\n{time.perf_counter() - t0:.1f} s", file=sys.stderr)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        path = args.out / f"compare_{args.scene}.csv"
        with path.open("w", newline="") as fh:
            w = csv.writer(fh, lineterminator="\n")
            fields = [f.name for f in dataclasses.fields(Row)]
            w.writerow(fields)
            for r in rows:
                w.writerow([getattr(r, f) for f in fields])
        print(path, file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
