"""Figs 5 and 6 of the paper: collisions against the localisation-error variance.

    python -m tools.sweep --figure 5|6 --out DIR [--levels 0:100:2] [--reps 10]
        [--episodes 100] [--seed S] [--mission FILE] [--chunk 2000] [--variant paper|safe]

Figure 5 is case I (every obstacle and drone visible), figure 6 case II (only within the
sensing range). For each variance level, ``reps`` repetitions of ``episodes`` episodes; per
drone, the mean number of colliding episodes out of ``episodes`` and the success rate.
``--mission`` sweeps any mission file (default the fig2 scene); ``--figure`` then only picks
the case and the output names, so the README measures Figs 7 and 8 (case II) with
``--figure 6 --mission missions/fig7.toml --levels 0``. A mission that does not load is one
line on stderr and exit 2.

Episode ids: the episodes are numbered in (level index, repetition, episode) order, so the id
of episode e of repetition k at level index l is ``(l * reps + k) * episodes + e``. Every id
owns its random streams, so the result does not depend on ``--chunk`` (the engine gives the
same episode whatever batch it runs in) and the same seed gives the same CSV byte for byte.

Writes ``DIR/figN.csv`` (variance_m2, drone, mean_collisions, success_rate, then
std_collisions: the standard deviation over the repetitions, reach_rate, drone_collision_rate,
mean_steps) and ``DIR/figN.png``; prints a short summary and the wall time.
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
from numpy.typing import NDArray

from companion.mission import Mission, MissionError, load
from sim_vehicle import episodes
from tools._runtime import tune_allocator

FIGURE_CASE = {5: "I", 6: "II"}
DEFAULT_MISSION = "missions/fig2.toml"
COLUMNS = (
    "variance_m2", "drone", "mean_collisions", "success_rate",
    "std_collisions", "reach_rate", "drone_collision_rate", "mean_steps",
)
# Paper style: UAV-1 blue 'o', UAV-2 red 'x'; further drones get further styles.
STYLES = (("tab:blue", "o"), ("tab:red", "x"), ("tab:green", "s"), ("tab:purple", "^"),
          ("tab:orange", "v"), ("tab:brown", "D"))


def parse_levels(text: str) -> NDArray[np.float64]:
    """``start:stop:step`` (stop included) or a comma list, e.g. ``0:100:2`` or ``0,50,100``."""
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 3:
            raise ValueError(f"levels {text!r}: expected start:stop:step")
        start, stop, step = (float(p) for p in parts)
        if step <= 0 or stop < start:
            raise ValueError(f"levels {text!r}: need step > 0 and stop >= start")
        count = int(np.floor((stop - start) / step + 1e-9)) + 1
        levels = start + step * np.arange(count)
    else:
        levels = np.array([float(p) for p in text.split(",") if p.strip()])
    if levels.size == 0 or not np.all(np.isfinite(levels)) or np.any(levels < 0):
        raise ValueError(f"levels {text!r}: need at least one finite variance >= 0")
    return levels


def episode_ids(n_levels: int, reps: int, n_episodes: int) -> NDArray[np.int64]:
    """Ids of every episode, shape (levels, reps, episodes): unique, in that order."""
    return np.arange(n_levels * reps * n_episodes, dtype=np.int64).reshape(
        n_levels, reps, n_episodes
    )


@dataclass(frozen=True)
class SweepResult:
    """Per-episode outcomes, each (levels, reps, episodes, drones); steps (L, R, E)."""

    levels: NDArray[np.float64]
    drones: tuple[str, ...]
    collided: NDArray[np.bool_]
    drone_collided: NDArray[np.bool_]
    reached: NDArray[np.bool_]
    success: NDArray[np.bool_]
    steps: NDArray[np.int64]
    wall_s: float

    @property
    def n_episodes(self) -> int:
        return int(self.collided.shape[2])

    def collisions(self) -> NDArray[np.float64]:
        """Colliding episodes out of E per repetition, (levels, reps, drones)."""
        return self.collided.sum(axis=2).astype(np.float64)

    def mean_collisions(self) -> NDArray[np.float64]:
        """(levels, drones): mean over the repetitions of the colliding episodes out of E."""
        return self.collisions().mean(axis=1)

    def success_rate(self) -> NDArray[np.float64]:
        """(levels, drones): share of the level's episodes where the drone succeeded."""
        return self.success.mean(axis=(1, 2))


def run_sweep(
    mission: Mission,
    levels: NDArray[np.float64],
    reps: int,
    n_episodes: int,
    case: str,
    chunk: int = 2000,
    progress: bool = True,
    collision_check: str = "decision",
    variant: str | None = None,
) -> SweepResult:
    """All levels x reps x episodes of ``mission`` in batches of ``chunk`` episodes
    (``collision_check``, ``variant``: see ``sim_vehicle.episodes.run``)."""
    from tqdm import tqdm

    ids = episode_ids(levels.size, reps, n_episodes).reshape(-1)
    variance = np.repeat(levels, reps * n_episodes)
    total, n = ids.size, len(mission.drones)
    collided = np.empty((total, n), bool)
    drone_collided = np.empty((total, n), bool)
    reached = np.empty((total, n), bool)
    success = np.empty((total, n), bool)
    steps = np.empty(total, np.int64)
    t0 = time.perf_counter()
    with tqdm(total=total, unit="ep", file=sys.stderr, disable=not progress,
              desc=f"case {case}") as bar:
        for lo in range(0, total, chunk):
            hi = min(lo + chunk, total)
            res = episodes.run(mission, ids[lo:hi], variance_m2=variance[lo:hi], case=case,
                               collision_check=collision_check, variant=variant)
            collided[lo:hi] = res.collided
            drone_collided[lo:hi] = res.drone_collided
            reached[lo:hi] = res.reached
            success[lo:hi] = res.success
            steps[lo:hi] = res.steps
            bar.update(hi - lo)
    wall = time.perf_counter() - t0
    shape = (levels.size, reps, n_episodes)
    return SweepResult(
        levels=levels,
        drones=tuple(d.id for d in mission.drones),
        collided=collided.reshape(*shape, n),
        drone_collided=drone_collided.reshape(*shape, n),
        reached=reached.reshape(*shape, n),
        success=success.reshape(*shape, n),
        steps=steps.reshape(shape),
        wall_s=wall,
    )


def _f(x: float) -> str:
    """Deterministic fixed-point text of a float (no '-0.0000')."""
    text = f"{x:.4f}"
    return "0.0000" if text == "-0.0000" else text


def write_csv(result: SweepResult, path: Path) -> None:
    mean_c = result.mean_collisions()
    std_c = result.collisions().std(axis=1, ddof=1) if result.collided.shape[1] > 1 else (
        np.zeros_like(mean_c))
    succ = result.success_rate()
    reach = result.reached.mean(axis=(1, 2))
    dr_col = result.drone_collided.mean(axis=(1, 2))
    mean_steps = result.steps.mean(axis=(1, 2))
    with path.open("w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(COLUMNS)
        for li, level in enumerate(result.levels):
            for di, drone in enumerate(result.drones):
                w.writerow([
                    f"{level:g}", drone, _f(mean_c[li, di]), _f(succ[li, di]),
                    _f(std_c[li, di]), _f(reach[li, di]), _f(dr_col[li, di]),
                    _f(mean_steps[li]),
                ])


def write_png(result: SweepResult, path: Path, figure: int, case: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mean_c = result.mean_collisions()
    fig, ax = plt.subplots(figsize=(6.4, 4.8), dpi=120)
    for di in range(len(result.drones)):
        colour, marker = STYLES[di % len(STYLES)]
        ax.plot(result.levels, mean_c[:, di], linestyle="none", marker=marker, color=colour,
                markerfacecolor="none" if marker == "o" else colour, label=f"UAV-{di + 1}")
    ax.set_xlabel(r"variance of the localisation error $\sigma^2$ (m$^2$)")
    ax.set_ylabel(f"avg. number of collisions (out of {result.n_episodes})")
    ax.set_title(f"Fig {figure}: case {case}, {result.collided.shape[1]} repetitions per level")
    ax.set_ylim(0, max(float(mean_c.max()) * 1.15, 1.0))
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def summary_lines(result: SweepResult) -> list[str]:
    mean_c = result.mean_collisions()
    succ = result.success_rate()
    lines = []
    for di, drone in enumerate(result.drones):
        worst = int(np.argmax(mean_c[:, di]))
        lines.append(
            f"UAV-{di + 1} ({drone}): mean success {100 * succ[:, di].mean():.1f} %, "
            f"worst mean collisions {mean_c[worst, di]:.1f}/{result.n_episodes} at sigma^2 = "
            f"{result.levels[worst]:g}, success {100 * succ[0, di]:.1f} % at sigma^2 = "
            f"{result.levels[0]:g} and {100 * succ[-1, di]:.1f} % at {result.levels[-1]:g}"
        )
    return lines


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m tools.sweep", description=__doc__.split("\n")[0])
    p.add_argument("--figure", type=int, choices=sorted(FIGURE_CASE), required=True,
                   help="5: case I, 6: case II")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--levels", default="0:100:2", help="variances: start:stop:step or a,b,c")
    p.add_argument("--reps", type=int, default=10, help="repetitions per level")
    p.add_argument("--episodes", type=int, default=100, help="episodes per repetition")
    p.add_argument("--seed", type=int, default=None, help="override the mission's seed")
    p.add_argument("--mission", default=DEFAULT_MISSION, help="mission file")
    p.add_argument("--chunk", type=int, default=2000, help="episodes per engine batch")
    p.add_argument("--collision-check", choices=["decision", "path"], default="decision",
                   help="collisions at each decision's positions (the paper's grid, default) or "
                        "anywhere on the straight moves between them")
    p.add_argument("--variant", choices=["paper", "safe"], default=None,
                   help="planner variant (default: the mission's [planner] variant)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    tune_allocator()
    try:
        levels = parse_levels(args.levels)
    except ValueError as exc:
        print(f"sweep: {exc}", file=sys.stderr)
        return 2
    if args.reps < 1 or args.episodes < 1 or args.chunk < 1:
        print("sweep: --reps, --episodes and --chunk must be >= 1", file=sys.stderr)
        return 2
    try:
        mission = load(args.mission)
    except MissionError as exc:
        print(f"sweep: {exc}", file=sys.stderr)
        return 2
    if args.seed is not None:
        mission = dataclasses.replace(mission, seed=args.seed)
    case = FIGURE_CASE[args.figure]
    result = run_sweep(mission, levels, args.reps, args.episodes, case, args.chunk,
                       progress=not args.quiet, collision_check=args.collision_check,
                       variant=args.variant)
    args.out.mkdir(parents=True, exist_ok=True)
    csv_path = args.out / f"fig{args.figure}.csv"
    png_path = args.out / f"fig{args.figure}.png"
    write_csv(result, csv_path)
    write_png(result, png_path, args.figure, case)
    for line in summary_lines(result):
        print(line)
    print(f"{levels.size} levels x {args.reps} reps x {args.episodes} episodes, "
          f"{len(mission.drones)} drones, seed {mission.seed}, variant "
          f"{args.variant or mission.variant}: {result.wall_s:.1f} s")
    print(csv_path)
    print(png_path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
