"""Figs 5 and 6 of the paper: collisions against the localisation-error variance.

    python -m tools.sweep --figure 5|6 --out DIR [--levels 0:100:2] [--reps 10]
        [--episodes 100] [--seed S] [--mission FILE] [--chunk 2000] [--variant paper|safe]
        [--workers N | --scheduler ADDRESS]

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

The sweep is a study of one cell (``tools.study``, docs/studies.md; ``studies/fig5.toml`` ..
``fig8.toml`` are the paper's): its batches are Dask tasks, run in this process by default,
on a local cluster of N worker processes with ``--workers N``, or on a dask.distributed
scheduler with ``--scheduler tcp://HOST:8786``; the CSV is the same byte for byte.

Writes ``DIR/figN.csv`` (variance_m2, drone, mean_collisions, success_rate, then
std_collisions: the standard deviation over the repetitions, reach_rate, drone_collision_rate,
mean_steps) and ``DIR/figN.png``; prints a short summary and the wall time.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from companion.mission import Mission, MissionError, load
from tools import study
from tools._runtime import tune_allocator
from tools.study import episode_ids, parse_levels

__all__ = ["COLUMNS", "SweepResult", "episode_ids", "parse_levels", "run_sweep", "sweep_study"]

FIGURE_CASE = {5: "I", 6: "II"}
DEFAULT_MISSION = "missions/fig2.toml"
COLUMNS = ("variance_m2", "drone", *study.METRICS)
# Paper style: UAV-1 blue 'o', UAV-2 red 'x'; further drones get further styles.
STYLES = (("tab:blue", "o"), ("tab:red", "x"), ("tab:green", "s"), ("tab:purple", "^"),
          ("tab:orange", "v"), ("tab:brown", "D"))


@dataclass(frozen=True)
class SweepResult(study.Outcome):
    """A study of one cell: per-episode outcomes, each (levels, reps, episodes, drones);
    steps (L, R, E); and the wall time of the run."""

    wall_s: float


def sweep_study(
    mission: Mission,
    levels: NDArray[np.float64],
    reps: int,
    n_episodes: int,
    case: str,
    chunk: int = study.DEFAULT_CHUNK,
    collision_check: str = "decision",
    variant: str | None = None,
) -> study.Study:
    """The sweep as a study: one cell (the mission as given), the engine's case and variant
    overridden as the command line says."""
    return study.Study(
        name=f"case {case}", mission=mission, mission_text=None, levels=levels, reps=reps,
        episodes=n_episodes, case=case, variant=variant, collision_check=collision_check,
        chunk=chunk)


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
    client: object | None = None,
) -> SweepResult:
    """All levels x reps x episodes of ``mission`` in tasks of ``chunk`` episodes
    (``collision_check``, ``variant``: see ``sim_vehicle.episodes.run``), run by
    ``tools.study`` on ``client`` (a dask.distributed client; None: in this process)."""
    definition = sweep_study(mission, levels, reps, n_episodes, case, chunk, collision_check,
                             variant)
    result = study.run_study(definition, client, progress=progress)  # type: ignore[arg-type]
    outcome = result.outcomes[0]
    return SweepResult(**{f.name: getattr(outcome, f.name)
                          for f in dataclasses.fields(study.Outcome)}, wall_s=result.wall_s)


def write_csv(result: SweepResult, path: Path) -> None:
    metrics = result.metrics()
    with path.open("w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(COLUMNS)
        for li, level in enumerate(result.levels):
            for di, drone in enumerate(result.drones):
                w.writerow([f"{level:g}", drone, *study.metric_texts(metrics, li, di)])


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
    study.add_cluster_arguments(p, "default none: in this process")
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
    problem = study.cluster_problem(args)
    if problem:
        print(f"sweep: {problem}", file=sys.stderr)
        return 2
    try:
        mission = load(args.mission)
    except MissionError as exc:
        print(f"sweep: {exc}", file=sys.stderr)
        return 2
    if args.seed is not None:
        mission = dataclasses.replace(mission, seed=args.seed)
    case = FIGURE_CASE[args.figure]
    workers = 0 if args.workers is None and args.scheduler is None else args.workers
    try:
        with study.dask_client(args.scheduler, workers) as client:
            result = run_sweep(mission, levels, args.reps, args.episodes, case, args.chunk,
                               progress=not args.quiet, collision_check=args.collision_check,
                               variant=args.variant, client=client)
    except OSError as exc:  # the scheduler cannot be reached
        print(f"sweep: {args.scheduler}: {exc}", file=sys.stderr)
        return 2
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


# Run as ``tools.sweep`` (not ``__main__``): the tasks pickle by reference to importable modules.
if __name__ == "__main__":
    from tools.sweep import main as _main

    raise SystemExit(_main())
