"""Parameter studies: a grid over mission keys, run as Dask tasks of episode batches.

    python -m tools.study STUDY.toml --out DIR [--scheduler ADDRESS] [--workers N]
        [--chunk N] [--quiet]

A study file names a mission, the noise levels and the episodes per level, and the axes of a
grid over the mission's own keys (docs/studies.md):

    [study]
    mission = "../missions/fig2.toml"   # relative to the study file
    levels = "0:100:10"                 # noise variances (m^2), as tools.sweep's --levels
    reps = 10                           # repetitions per level
    episodes = 100                      # episodes per repetition

    [set]                               # mission keys for every cell
    planner.case = "II"

    [grid]                              # one axis per key: the values it takes
    obstacles.collision_radius_m = [0.5, 1.0]
    planner.variant = ["paper", "safe"]

    [[axis.layout]]                     # a named axis: a label and the keys it sets
    label = "random"
    set.obstacles.points = []
    set.obstacles.random = { count = 6, region = [[4.0, -7.0], [26.0, 7.0]] }

Every cell (one value of each axis) is its mission file with those keys set, loaded and
checked by ``companion.mission`` as if the file said so; its episodes run in batches of
``chunk`` as Dask tasks: on a local cluster (one worker process per core) by default, on
the scheduler at ``--scheduler`` when given, or in this process with ``--workers 0``.

Episode ids are numbered in (level, repetition, episode) order, so episode e of repetition
k at level l is ``(l * reps + k) * episodes + e`` (``episode_ids = "shared"``: the same ids
``k * episodes + e`` at every level). Every cell flies the same ids: cells differ only by
their keys (common random numbers). Each id owns its random streams
(``companion.core.streams``) and the engine gives an episode the same outcome whatever
batch it runs in, and outcomes are gathered per episode, never summed in task order: the
CSV is byte-identical whatever the chunk, the number of workers or the order they finish.

Writes ``DIR/study.csv`` (one row per cell, level and drone: the axes' values, then
variance_m2, drone, mean_collisions, success_rate, std_collisions, reach_rate,
drone_collision_rate, mean_steps, collision_rate) and ``DIR/study.png``. A study file that
is malformed, or a cell whose mission does not load, is one line on stderr naming the study
file's line and key, and exit 2 (nothing is run or written).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import itertools
import json
import logging
import math
import os
import sys
import time
import tomllib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from companion import mission as mission_file
from companion.mission import (
    Mission,
    MissionError,
    _choice,
    _Ctx,
    _locate,
    _posint,
    _Reader,
    _str,
)
from sim_vehicle import episodes
from tools._runtime import tune_allocator

if TYPE_CHECKING:
    from dask.delayed import Delayed
    from distributed import Client

DEFAULT_CHUNK = 2000
#: The per-level columns of every sweep and study CSV, after variance_m2 and drone.
METRICS = ("mean_collisions", "success_rate", "std_collisions", "reach_rate",
           "drone_collision_rate", "mean_steps")
STUDY_METRICS = (*METRICS, "collision_rate")
RESERVED = ("variance_m2", "drone", *STUDY_METRICS)


# --- levels and episode ids -------------------------------------------------------------------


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


def episode_ids(n_levels: int, reps: int, n_episodes: int,
                scheme: str = "per_level") -> NDArray[np.int64]:
    """Ids of every episode, shape (levels, reps, episodes). "per_level": unique, in that
    order; "shared": the same reps x episodes ids at every level."""
    if scheme == "shared":
        one = np.arange(reps * n_episodes, dtype=np.int64).reshape(1, reps, n_episodes)
        return np.repeat(one, n_levels, axis=0)
    return np.arange(n_levels * reps * n_episodes, dtype=np.int64).reshape(
        n_levels, reps, n_episodes
    )


# --- the study definition ---------------------------------------------------------------------


@dataclass(frozen=True)
class Override:
    """Mission key ``key`` (dotted, e.g. ``obstacles.collision_radius_m``) set to ``value``
    (as TOML gives it); ``origin``: the study's key that says so, for error messages."""

    key: str
    value: Any
    origin: str


@dataclass(frozen=True)
class Axis:
    """One dimension of the grid: a CSV column ``name``, a label per entry, and the mission
    keys each entry sets."""

    name: str
    labels: tuple[str, ...]
    entries: tuple[tuple[Override, ...], ...]
    origin: str = ""  # the study's key of the axis (grid.KEY or axis.NAME)


@dataclass(frozen=True)
class Study:
    """Everything a run needs. ``levels`` None: each cell's own ``noise.variance_m2``.
    ``case`` and ``variant`` override the engine's (as tools.sweep's --figure and --variant);
    ``mission_text``: the mission file's text, needed when a cell sets keys."""

    name: str
    mission: Mission
    mission_text: str | None
    levels: NDArray[np.float64] | None
    reps: int = 1
    episodes: int = 100
    fixed: tuple[Override, ...] = ()
    axes: tuple[Axis, ...] = ()
    case: str | None = None
    variant: str | None = None
    collision_check: str = "decision"
    episode_ids: str = "per_level"
    chunk: int = DEFAULT_CHUNK
    path: str = "<study>"
    text: str = ""

    def error(self, key: str, reason: str) -> MissionError:
        return _Ctx(self.path, self.text).error(key, reason)


@dataclass(frozen=True)
class Cell:
    """One point of the grid: one label per axis, the mission those keys make, its levels."""

    labels: tuple[str, ...]
    mission: Mission
    levels: NDArray[np.float64]


def label(value: Any) -> str:
    """A value's text in the CSV: TOML's spelling of booleans, the shortest exact float,
    compact JSON for arrays and tables."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        short = f"{value:g}"
        return short if float(short) == value else repr(value)
    if isinstance(value, int | str):
        return str(value)
    return json.dumps(value, separators=(",", ":"))


def _flatten(table: Mapping[str, Any], prefix: str) -> Iterator[tuple[str, Any]]:
    """(dotted key, leaf) of a nested table, depth first in file order."""
    for key, value in table.items():
        dotted = f"{prefix}.{key}" if prefix else key
        if isinstance(value, dict):
            yield from _flatten(value, dotted)
        else:
            yield dotted, value


def _levels(r: _Reader, name: str, v: Any) -> NDArray[np.float64]:
    if isinstance(v, str):
        try:
            return parse_levels(v)
        except ValueError as exc:
            raise r.fail(name, str(exc)) from None
    if not isinstance(v, list) or not v or not all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in v):
        raise r.fail(name, f"expected \"start:stop:step\" or a list of numbers, got {v!r}")
    levels = np.asarray(v, dtype=np.float64)
    if not np.all(np.isfinite(levels)) or np.any(levels < 0):
        raise r.fail(name, f"need finite variances >= 0, got {v!r}")
    return levels


def _overrides(ctx: _Ctx, table: Any, mission_prefix: str, origin: str) -> tuple[Override, ...]:
    if not isinstance(table, dict):
        raise ctx.error(origin, f"expected a table of mission keys, got {table!r}")
    return tuple(Override(key, value, f"{origin}.{key}")
                 for key, value in _flatten(table, mission_prefix))


def loads(text: str, path: str = "<study>", base_dir: Path | None = None) -> Study:
    """A study file's text -> a checked ``Study`` (its mission loaded; cells not yet)."""
    data = mission_file.parse_toml(text, path)
    ctx = _Ctx(path, text)
    root = _Reader(ctx, data, "")
    st = root.sub("study")
    name = st.get("name", _str, Path(path).stem)
    mission_name = st.get("mission", _str)
    levels = st.opt("levels", _levels)
    reps = st.get("reps", _posint, 1)
    n_episodes = st.get("episodes", _posint, 100)
    chunk = st.get("chunk", _posint, DEFAULT_CHUNK)
    case = st.opt("case", _choice("I", "II"))
    variant = st.opt("variant", _choice("paper", "safe"))
    collision_check = st.get("collision_check", _choice("decision", "path"), "decision")
    id_scheme = st.get("episode_ids", _choice("per_level", "shared"), "per_level")
    st.get("comment", _str, "")
    st.done()

    mission_path = Path(os.path.normpath((base_dir or Path(".")) / mission_name))
    try:
        mission_text = mission_path.read_text(encoding="utf-8")
    except OSError as exc:
        raise st.fail("mission", f"cannot read {mission_path}: {exc.strerror}") from None
    base = mission_file.loads(mission_text, str(mission_path), base_dir=mission_path.parent)

    fixed = _overrides(ctx, root.raw("set"), "", "set") if root.has("set") else ()
    axes: list[tuple[int, Axis]] = []
    if root.has("grid"):
        grid = root.raw("grid")
        if not isinstance(grid, dict):
            raise root.fail("grid", "expected a table of mission keys, each a list of values")
        for key, values in _flatten(grid, ""):
            origin = f"grid.{key}"
            if not isinstance(values, list) or not values:
                raise ctx.error(origin, f"expected a non-empty list of values, got {values!r}")
            axes.append((_locate(text, origin) or 0, Axis(
                key, tuple(label(v) for v in values),
                tuple((Override(key, v, f"{origin}[{i}]"),) for i, v in enumerate(values)),
                origin)))
    if root.has("axis"):
        named = root.raw("axis")
        if not isinstance(named, dict):
            raise root.fail("axis", "expected [[axis.NAME]] tables")
        for axis_name, entries in named.items():
            origin = f"axis.{axis_name}"
            if not isinstance(entries, list) or not entries or not all(
                    isinstance(e, dict) for e in entries):
                raise ctx.error(origin, "expected [[axis.NAME]] tables, each a label and a set "
                                        "table")
            labels: list[str] = []
            sets: list[tuple[Override, ...]] = []
            for i, entry in enumerate(entries):
                er = _Reader(ctx, entry, f"{origin}[{i}]")
                lab = er.get("label", _str)
                if lab in labels:
                    raise er.fail("label", f"duplicate label {lab!r}")
                sets.append(_overrides(ctx, er.raw("set"), "", f"{origin}[{i}].set")
                            if er.has("set") else ())
                er.done()
                labels.append(lab)
            axes.append((_locate(text, origin) or 0,
                         Axis(axis_name, tuple(labels), tuple(sets), origin)))
    root.done()
    axes.sort(key=lambda a: a[0])  # the order the file lists them

    study = Study(
        name=name, mission=base, mission_text=mission_text, levels=levels, reps=reps,
        episodes=n_episodes, fixed=fixed, axes=tuple(a for _, a in axes), case=case,
        variant=variant, collision_check=collision_check, episode_ids=id_scheme, chunk=chunk,
        path=path, text=text)
    check(study)
    return study


def load(path: str | Path) -> Study:
    p = Path(path)
    return loads(mission_file.read_text(p), str(p), base_dir=p.parent)


def check(study: Study) -> None:
    """What no single key can say wrong: keys set twice, a column name taken."""
    owner: dict[str, str] = {}
    for o in study.fixed:
        owner[o.key] = o.origin
    for axis in study.axes:
        if axis.name in RESERVED:
            raise study.error(axis.origin or axis.name,
                              f"{axis.name!r} is a column of the CSV already; rename it")
        mine: dict[str, str] = {}
        for entry in axis.entries:
            for o in entry:
                for key, origin in owner.items():
                    if _overlaps(key, o.key):
                        raise study.error(o.origin, f"{o.key} is also set by {origin}")
                mine.setdefault(o.key, o.origin)
        owner.update(mine)
    if study.levels is not None and any(_overlaps(k, "noise.variance_m2") for k in owner):
        key = next(k for k in owner if _overlaps(k, "noise.variance_m2"))
        raise study.error(owner[key], "study.levels gives the noise variances: set "
                                      "noise.variance_m2 only in a study without levels")


def _overlaps(a: str, b: str) -> bool:
    """One dotted key is the other or holds it (``obstacles`` and ``obstacles.points``)."""
    return a == b or a.startswith(b + ".") or b.startswith(a + ".")


# --- cells ------------------------------------------------------------------------------------


def _set_key(study: Study, data: dict[str, Any], o: Override) -> None:
    *tables, leaf = o.key.split(".")
    node = data
    for i, t in enumerate(tables):
        node = node.setdefault(t, {})
        if not isinstance(node, dict):
            raise study.error(o.origin, f"{'.'.join(tables[: i + 1])} is not a table in "
                                        f"{study.mission.path}")
    node[leaf] = o.value


def cell_mission(study: Study, overrides: Sequence[Override]) -> Mission:
    """The study's mission with ``overrides`` set, loaded and checked as a mission file.
    Its errors name the study's key (and line) that caused them."""
    if not overrides:
        return study.mission
    import tomli_w

    if study.mission_text is None:
        raise study.error(overrides[0].origin, "setting mission keys needs the mission's text")
    data = tomllib.loads(study.mission_text)
    for o in overrides:
        _set_key(study, data, o)
    path = Path(study.mission.path)
    try:
        return mission_file.loads(tomli_w.dumps(data), str(path), base_dir=path.parent)
    except MissionError as exc:
        for o in reversed(overrides):
            if _overlaps(exc.key, o.key) or exc.key.startswith(o.key + "["):
                raise study.error(o.origin, f"{exc.reason} (mission key {exc.key})") from None
        keys = ", ".join(f"{o.key} = {label(o.value)}" for o in overrides)
        raise study.error(overrides[-1].origin,
                          f"the cell {keys} makes an invalid mission: {exc.key}: {exc.reason}"
                          ) from None


def cells(study: Study) -> list[Cell]:
    """Every cell, the first axis slowest; each mission loaded now, so a bad cell fails
    before any task runs."""
    out: list[Cell] = []
    for combo in itertools.product(*(range(len(a.labels)) for a in study.axes)):
        overrides = list(study.fixed)
        for axis, k in zip(study.axes, combo, strict=True):
            overrides.extend(axis.entries[k])
        m = cell_mission(study, overrides)
        levels = study.levels if study.levels is not None else np.array([m.noise.variance_m2])
        out.append(Cell(tuple(a.labels[k] for a, k in zip(study.axes, combo, strict=True)),
                        m, levels))
    return out


# --- running ----------------------------------------------------------------------------------


class Batch(NamedTuple):
    """Outcomes of one task's episodes, per drone (E, N); steps (E,)."""

    collided: NDArray[np.bool_]
    drone_collided: NDArray[np.bool_]
    reached: NDArray[np.bool_]
    success: NDArray[np.bool_]
    steps: NDArray[np.int64]


_TUNED: list[bool] = []


def run_batch(mission: Mission, ids: NDArray[np.int64], variance_m2: NDArray[np.float64],
              case: str | None, variant: str | None, collision_check: str) -> Batch:
    """One Dask task: episodes ``ids`` of ``mission`` (runs in a worker process)."""
    if not _TUNED:
        _TUNED.append(tune_allocator())
    res = episodes.run(mission, ids, variance_m2=variance_m2, case=case,
                       collision_check=collision_check, variant=variant)
    return Batch(res.collided, res.drone_collided, res.reached, res.success, res.steps)


@dataclass(frozen=True)
class Outcome:
    """Per-episode outcomes of one cell, each (levels, reps, episodes, drones); steps
    (levels, reps, episodes)."""

    levels: NDArray[np.float64]
    drones: tuple[str, ...]
    collided: NDArray[np.bool_]
    drone_collided: NDArray[np.bool_]
    reached: NDArray[np.bool_]
    success: NDArray[np.bool_]
    steps: NDArray[np.int64]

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

    def metrics(self) -> dict[str, NDArray[np.float64]]:
        """Every column of ``STUDY_METRICS``, each (levels, drones)."""
        mean_c = self.mean_collisions()
        std_c = self.collisions().std(axis=1, ddof=1) if self.collided.shape[1] > 1 else (
            np.zeros_like(mean_c))
        return {
            "mean_collisions": mean_c,
            "success_rate": self.success_rate(),
            "std_collisions": std_c,
            "reach_rate": self.reached.mean(axis=(1, 2)),
            "drone_collision_rate": self.drone_collided.mean(axis=(1, 2)),
            "mean_steps": np.repeat(self.steps.mean(axis=(1, 2))[:, None], len(self.drones), 1),
            "collision_rate": self.collided.mean(axis=(1, 2)),
        }


@dataclass(frozen=True)
class StudyResult:
    study: Study
    cells: tuple[Cell, ...]
    outcomes: tuple[Outcome, ...]
    wall_s: float
    tasks: int


def _execute(tasks: list[Delayed], client: Client | None) -> Iterator[tuple[int, Batch]]:
    """(task index, result) as each task finishes: on the cluster behind ``client``, or one
    at a time on dask's synchronous scheduler in this process."""
    if client is None:
        for k, task in enumerate(tasks):
            yield k, task.compute(scheduler="synchronous")
        return
    from distributed import as_completed

    futures = client.compute(tasks)
    index = {id(f): k for k, f in enumerate(futures)}
    for future, batch in as_completed(futures, with_results=True):
        yield index[id(future)], batch
        future.release()


def run_study(study: Study, client: Client | None = None, progress: bool = True,
              chunk: int | None = None, grid: Sequence[Cell] | None = None) -> StudyResult:
    """Every cell's levels x reps x episodes, as tasks of ``chunk`` episodes (default the
    study's). ``client``: a dask.distributed client; None runs in this process."""
    import dask
    from tqdm import tqdm

    size = chunk or study.chunk
    grid = list(grid) if grid is not None else cells(study)
    run = dask.delayed(run_batch, pure=True)
    tasks: list[Delayed] = []
    plan: list[tuple[int, int, int]] = []  # (cell, first, end) episode index in the cell
    store: list[dict[str, NDArray[Any]]] = []
    for ci, cell in enumerate(grid):
        ids = episode_ids(cell.levels.size, study.reps, study.episodes,
                          study.episode_ids).reshape(-1)
        variance = np.repeat(cell.levels, study.reps * study.episodes)
        total, n = ids.size, len(cell.mission.drones)
        store.append({name: np.empty((total, n), bool)
                      for name in ("collided", "drone_collided", "reached", "success")})
        store[-1]["steps"] = np.empty(total, np.int64)
        for lo in range(0, total, size):
            hi = min(lo + size, total)
            tasks.append(run(cell.mission, ids[lo:hi], variance[lo:hi], study.case,
                             study.variant, study.collision_check))
            plan.append((ci, lo, hi))
    t0 = time.perf_counter()
    with tqdm(total=sum(hi - lo for _, lo, hi in plan), unit="ep", file=sys.stderr,
              disable=not progress, desc=study.name) as bar:
        for k, batch in _execute(tasks, client):
            ci, lo, hi = plan[k]
            for name, values in batch._asdict().items():
                store[ci][name][lo:hi] = values
            bar.update(hi - lo)
    wall = time.perf_counter() - t0
    outcomes = []
    for cell, arrays in zip(grid, store, strict=True):
        shape = (cell.levels.size, study.reps, study.episodes)
        n = len(cell.mission.drones)
        outcomes.append(Outcome(
            levels=cell.levels, drones=tuple(d.id for d in cell.mission.drones),
            collided=arrays["collided"].reshape(*shape, n),
            drone_collided=arrays["drone_collided"].reshape(*shape, n),
            reached=arrays["reached"].reshape(*shape, n),
            success=arrays["success"].reshape(*shape, n),
            steps=arrays["steps"].reshape(shape)))
    return StudyResult(study, tuple(grid), tuple(outcomes), wall, len(tasks))


def default_workers() -> int:
    """One worker per core this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None,
                processes: bool = True, connect_timeout_s: float = 30.0
                ) -> Iterator[Client | None]:
    """A client of the scheduler at ``scheduler``, else of a local cluster of ``workers``
    single-threaded workers (default one per core; processes unless ``processes`` is
    False), else (``workers`` 0) None: run in this process. Closed, and a local cluster
    ended, whatever happens inside."""
    if scheduler is None and workers == 0:
        yield None
        return
    from distributed import Client, LocalCluster

    if scheduler is not None:
        with Client(scheduler, timeout=f"{connect_timeout_s:g}s") as client:
            yield client
        return
    # Loopback only; no dashboard (the scheduler's HTTP routes on a free port, not 8787,
    # which another cluster may hold); workers slow to stop on a loaded machine are ended
    # by their nanny without a warning per worker.
    with LocalCluster(n_workers=workers or default_workers(), threads_per_worker=1,
                      processes=processes, protocol="tcp://", host="127.0.0.1",
                      dashboard_address=None,
                      scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        yield client


# --- output -----------------------------------------------------------------------------------


def fixed_point(x: float) -> str:
    """Deterministic fixed-point text of a float (no '-0.0000')."""
    text = f"{x:.4f}"
    return "0.0000" if text == "-0.0000" else text


def metric_texts(metrics: Mapping[str, NDArray[np.float64]], level: int, drone: int,
                 names: Sequence[str] = METRICS) -> list[str]:
    return [fixed_point(metrics[name][level, drone]) for name in names]


def columns(study: Study) -> list[str]:
    return [*(a.name for a in study.axes), "variance_m2", "drone", *STUDY_METRICS]


def write_csv(result: StudyResult, path: Path) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(columns(result.study))
        for cell, outcome in zip(result.cells, result.outcomes, strict=True):
            metrics = outcome.metrics()
            for li, level in enumerate(outcome.levels):
                for di, drone in enumerate(outcome.drones):
                    w.writerow([*cell.labels, f"{level:g}", drone,
                                *metric_texts(metrics, li, di, STUDY_METRICS)])


def cell_name(study: Study, cell: Cell, short: bool = False) -> str:
    """``layout = fig2, obstacles.collision_radius_m = 0.5``; ``short``: the keys' last parts
    (``layout=fig2, collision_radius_m=0.5``), for a legend."""
    if short:
        return ", ".join(f"{a.name.rsplit('.', 1)[-1]}={lab}"
                         for a, lab in zip(study.axes, cell.labels, strict=True)) or study.name
    return ", ".join(f"{a.name} = {lab}" for a, lab in zip(study.axes, cell.labels, strict=True)
                     ) or study.name


def write_png(result: StudyResult, path: Path) -> None:
    """Success and collision rates against the noise variance, one panel per drone and one
    line per cell (bars per cell when the study has a single level)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n_drones = max(len(o.drones) for o in result.outcomes)
    one_level = all(o.levels.size == 1 for o in result.outcomes) and len(
        {float(o.levels[0]) for o in result.outcomes}) == 1
    fig, axes = plt.subplots(2, n_drones, figsize=(5.2 * n_drones, 7.2), dpi=120,
                             squeeze=False, sharey="row")
    colours = plt.get_cmap("tab10" if len(result.cells) <= 10 else "tab20")
    names = [cell_name(result.study, c, short=True) for c in result.cells]
    for di in range(n_drones):
        for row, metric, title in ((0, "success_rate", "success rate"),
                                   (1, "collision_rate", "collision rate")):
            ax = axes[row, di]
            for ci, outcome in enumerate(result.outcomes):
                if di >= len(outcome.drones):
                    continue
                values = outcome.metrics()[metric][:, di]
                colour = colours(ci % colours.N)
                if one_level:
                    ax.bar(ci, values[0], color=colour, label=names[ci])
                else:
                    ax.plot(outcome.levels, values, marker="o", markersize=3, color=colour,
                            label=names[ci])
            ax.set_title(f"UAV-{di + 1}: {title}")
            ax.set_ylim(0, 1.02)
            ax.grid(True, alpha=0.3)
            if one_level:
                ax.set_xticks(range(len(names)), [str(i + 1) for i in range(len(names))])
                ax.set_xlabel(rf"cell ($\sigma^2$ = {result.outcomes[0].levels[0]:g} m$^2$)")
            else:
                ax.set_xlabel(r"variance of the localisation error $\sigma^2$ (m$^2$)")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    if one_level:
        labels = [f"{i + 1}: {lab}" for i, lab in enumerate(labels)]
    shown = 20  # a legend of hundreds of cells helps no one: the CSV has them all
    extra = f" (first {shown} of {len(labels)} cells)" if len(labels) > shown else ""
    # Two columns when there are many cells and their names fit side by side (about 14
    # characters of the small font to an inch, plus the marker).
    width_in = fig.get_figwidth()
    ncol = 2 if len(labels) > 4 and 2 * (max(map(len, labels)) + 6) <= 14 * width_in else 1
    fig.legend(handles[:shown], labels[:shown], loc="lower center", fontsize="small",
               ncol=ncol, title=f"{result.study.name}{extra}")
    rows = math.ceil(min(len(labels), shown) / ncol)
    fig.tight_layout(rect=(0, min(0.45, 0.04 + 0.035 * rows), 1, 1))
    fig.savefig(path)
    plt.close(fig)


def summary_lines(result: StudyResult) -> list[str]:
    lines = []
    for cell, outcome in zip(result.cells, result.outcomes, strict=True):
        succ = outcome.success_rate()
        per_drone = " / ".join(f"{100 * succ[:, di].mean():.1f}"
                               for di in range(len(outcome.drones)))
        lines.append(f"{cell_name(result.study, cell)}: mean success {per_drone} % "
                     f"({' / '.join(outcome.drones)})")
    return lines


# --- command line -----------------------------------------------------------------------------


def add_cluster_arguments(p: argparse.ArgumentParser, default_workers_text: str) -> None:
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="a dask.distributed scheduler to run on (e.g. tcp://HOST:8786)")
    p.add_argument("--connect-timeout-s", type=float, default=30.0, metavar="S",
                   help="how long to try reaching --scheduler (default 30 s)")
    p.add_argument("--workers", type=int, default=None,
                   help=f"worker processes of the local cluster ({default_workers_text}); "
                        "0: run in this process")


def cluster_problem(args: argparse.Namespace) -> str | None:
    if args.workers is not None and args.workers < 0:
        return "--workers must be >= 0"
    if args.scheduler is not None and args.workers is not None:
        return "--workers is for the local cluster: a scheduler has its own workers"
    return None


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.study", description=__doc__.split("\n")[0])
    p.add_argument("study", type=Path, help="study file (TOML)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    add_cluster_arguments(p, "default one per core")
    p.add_argument("--chunk", type=int, default=None,
                   help="episodes per task (default the study's chunk, else 2000)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    tune_allocator()
    problem = cluster_problem(args) or (
        "--chunk must be >= 1" if args.chunk is not None and args.chunk < 1 else None)
    if problem:
        print(f"study: {problem}", file=sys.stderr)
        return 2
    try:
        study = load(args.study)
        grid = cells(study)
    except MissionError as exc:
        print(f"study: {exc}", file=sys.stderr)
        return 2
    try:
        with dask_client(args.scheduler, args.workers,
                         connect_timeout_s=args.connect_timeout_s) as client:
            where = "this process" if client is None else (
                args.scheduler or f"a local cluster of {len(client.scheduler_info()['workers'])}"
                                  " workers")
            result = run_study(study, client, progress=not args.quiet, chunk=args.chunk,
                               grid=grid)
    except OSError as exc:  # the scheduler cannot be reached
        print(f"study: {args.scheduler}: {exc}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    csv_path, png_path = args.out / "study.csv", args.out / "study.png"
    write_csv(result, csv_path)
    write_png(result, png_path)
    for line in summary_lines(result):
        print(line)
    episodes_total = sum(o.collided.shape[0] * o.collided.shape[1] * o.collided.shape[2]
                         for o in result.outcomes)
    print(f"{len(result.cells)} cells, {episodes_total} episodes in {result.tasks} tasks on "
          f"{where}: {result.wall_s:.1f} s")
    print(csv_path)
    print(png_path)
    return 0


# Run as ``tools.study`` (not ``__main__``), so that the tasks pickle by reference to a
# module every worker can import.
if __name__ == "__main__":
    from tools.study import main as _main

    raise SystemExit(_main())
