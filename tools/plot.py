"""Draw a run like the paper's Figs 2-4, 7 and 8.

    python -m tools.plot MISSION --out DIR      # episode 0 of the mission, simulated
    python -m tools.plot LOGDIR --out DIR       # a fleet run (world.jsonl) or one drone's log

Writes ``DIR/<mission name>.png`` and prints its path. The picture: the fire front and the
safety zone (the band within R_s of the front: its outer and inner boundary), the true
obstacles (blue 'o'), the displaced obstacles each drone believed in (red 'x', one marker per
drone), each drone's path (UAV-1 red, UAV-2 yellow, then other colours); for mobile obstacles
their tracks (thin 'x'), initial (bold blue 'o') and final (bold green 'o') positions; for a
moving fire the initial front (thin) and the final one (bold).

The drawing is split from the data: ``draw_scene`` takes plain arrays, and each source of
data builds a ``Scene``: ``scene_from_mission`` simulates the mission's episode 0. A fleet
run's logs are another source (``scene_from_logdir``: the truth log of a fleet run, or one
drone's decisions and perception), drawn by the same
``draw_scene``. Plots are east (horizontal) against north (vertical), as on a map.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from numpy.typing import NDArray
from shapely.geometry import Polygon

from companion.log import read_jsonl
from sim_vehicle.metrics import airborne

FloatArray = NDArray[np.float64]

# UAV-1 red and UAV-2 yellow as in the paper; further drones continue the cycle.
PATH_COLOURS = ("red", "gold", "tab:green", "tab:purple", "tab:cyan", "tab:brown", "tab:pink")
BELIEVED_MARKERS = ("x", "+", "1", "2", "3", "4")


@dataclass
class Scene:
    """Everything a run's picture shows, in the local frame (north_m, east_m).

    fronts: snapshots of the fire front in time order, each a list of rings (K, 2); one
        snapshot for a static fire, the first and last ones for a moving fire.
    obstacles_true: (M, 2) true obstacles at the start.
    obstacles_believed: per drone, (M, 2) the obstacles as that drone perceived them (its
        first view), or None when it saw them without error.
    paths: per drone, (T + 1, 2) positions.
    obstacle_tracks: (T + 1, M, 2) for mobile obstacles, else None.
    """

    fronts: list[list[FloatArray]]
    obstacles_true: FloatArray
    obstacles_believed: list[FloatArray | None]
    paths: list[FloatArray]
    safety_margin_m: float
    drone_labels: list[str] = field(default_factory=list)
    obstacle_tracks: FloatArray | None = None
    collision_radius_m: float | None = None
    title: str = ""


def _en(points: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(..., 2) north/east -> (east, north) for plotting."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return pts[:, 1], pts[:, 0]


def _draw_ring(ax: Axes, ring: Sequence[Sequence[float]] | FloatArray, **style: object) -> None:
    pts = np.asarray(ring, dtype=np.float64).reshape(-1, 2)
    closed = np.vstack([pts, pts[:1]])
    e, n = _en(closed)
    ax.plot(e, n, **style)


def _boundary_rings(geom: object) -> list[FloatArray]:
    """Exterior and interior rings of a (Multi)Polygon as (K, 2) north/east arrays."""
    polys = getattr(geom, "geoms", [geom])
    rings: list[FloatArray] = []
    for poly in polys:
        if poly.is_empty:
            continue
        rings.append(np.asarray(poly.exterior.coords)[:-1])
        rings.extend(np.asarray(hole.coords)[:-1] for hole in poly.interiors)
    return rings


def draw_front(ax: Axes, rings: Sequence[FloatArray], safety_margin_m: float, bold: bool,
               label: bool) -> None:
    """One fire front: the front line (orange) and its safety zone's boundaries (blue)."""
    lw = 2.0 if bold else 0.8
    zone_outer, zone_inner = [], []
    for k, ring in enumerate(rings):
        poly = Polygon(np.asarray(ring))
        _draw_ring(ax, ring, color="tab:orange", linewidth=lw,
                   label=("fire front" if bold else "initial fire front")
                   if label and k == 0 else None)
        zone_outer += _boundary_rings(poly.buffer(safety_margin_m))
        zone_inner += _boundary_rings(poly.buffer(-safety_margin_m))
    for k, ring in enumerate(zone_outer + zone_inner):
        _draw_ring(ax, ring, color="tab:blue", linewidth=lw * 0.75,
                   linestyle="-" if bold else ":",
                   label=(f"safety zone (within {safety_margin_m:g} m of the front)"
                          if bold else "initial safety zone") if label and k == 0 else None)


def draw_scene(
    ax: Axes,
    fronts: Sequence[Sequence[FloatArray]],
    obstacles_true: FloatArray,
    obstacles_believed: Sequence[FloatArray | None],
    paths: Sequence[FloatArray],
    *,
    safety_margin_m: float,
    drone_labels: Sequence[str] = (),
    obstacle_tracks: FloatArray | None = None,
    collision_radius_m: float | None = None,
    title: str = "",
) -> None:
    """Draw one run on ``ax``. Arguments as the fields of ``Scene``."""
    n_snap = len(fronts)
    for k, rings in enumerate(fronts):
        if n_snap > 1 and 0 < k < n_snap - 1:
            continue  # only the initial and the final fire
        draw_front(ax, rings, safety_margin_m, bold=(k == n_snap - 1), label=True)

    if obstacle_tracks is not None and obstacle_tracks.shape[1]:
        for j in range(obstacle_tracks.shape[1]):
            e, n = _en(obstacle_tracks[:, j])
            ax.plot(e, n, color="tab:blue", linewidth=0.5, marker="x", markersize=3,
                    alpha=0.6, label="obstacle tracks" if j == 0 else None)
        e0, n0 = _en(obstacle_tracks[0])
        e1, n1 = _en(obstacle_tracks[-1])
        ax.plot(e0, n0, "o", color="tab:blue", markersize=8, markeredgewidth=2.5,
                markerfacecolor="none", label="obstacles, initial")
        ax.plot(e1, n1, "o", color="tab:green", markersize=8, markeredgewidth=2.5,
                markerfacecolor="none", label="obstacles, final")
    elif len(obstacles_true):
        e, n = _en(obstacles_true)
        ax.plot(e, n, "o", color="tab:blue", markersize=7, markerfacecolor="none",
                markeredgewidth=1.5, label="obstacles (true)")
        if collision_radius_m:
            for ee, nn in zip(e, n, strict=True):
                ax.add_patch(plt.Circle((ee, nn), collision_radius_m, color="tab:blue",
                                        fill=False, linewidth=0.5, linestyle="--"))

    labels = list(drone_labels) or [f"UAV-{i + 1}" for i in range(len(paths))]
    for i, believed in enumerate(obstacles_believed):
        if believed is None or not len(believed):
            continue
        e, n = _en(believed)
        ax.plot(e, n, BELIEVED_MARKERS[i % len(BELIEVED_MARKERS)], color="red", markersize=8,
                markeredgewidth=2, label=f"obstacles as {labels[i]} believed")

    for i, path in enumerate(paths):
        e, n = _en(path)
        colour = PATH_COLOURS[i % len(PATH_COLOURS)]
        ax.plot(e, n, "-", color=colour, linewidth=1.8, label=labels[i])
        ax.plot(e[:1], n[:1], "s", color=colour, markersize=6)
        ax.plot(e[-1:], n[-1:], "*", color=colour, markersize=11, markeredgecolor="black",
                markeredgewidth=0.5)

    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(title)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)


def render(scene: Scene, path: Path) -> Path:
    """Draw ``scene`` into a PNG at ``path``."""
    fig, ax = plt.subplots(figsize=(9.0, 7.0), dpi=110)
    draw_scene(
        ax, scene.fronts, scene.obstacles_true, scene.obstacles_believed, scene.paths,
        safety_margin_m=scene.safety_margin_m, drone_labels=scene.drone_labels,
        obstacle_tracks=scene.obstacle_tracks, collision_radius_m=scene.collision_radius_m,
        title=scene.title,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def scene_from_mission(mission_path: str | Path, episode: int = 0) -> tuple[str, Scene]:
    """Simulate one episode of a mission (ideal moves) and return (mission name, Scene)."""
    from companion.mission import load
    from sim_vehicle import episodes, world

    mission = load(mission_path)
    res = episodes.run(mission, [episode], record=True)
    assert res.paths is not None
    assert res.obstacle_paths is not None
    steps = int(res.steps[0])
    paths = [res.paths[: steps + 1, 0, i] for i in range(len(mission.drones))]
    true0 = res.obstacle_paths[0, 0]
    believed: list[FloatArray | None] = []
    for i in range(len(mission.drones)):
        b = res.believed_obstacles[0, i]
        believed.append(None if np.array_equal(b, true0) else b)
    period = mission.decision_period_s
    if mission.fire.motion.kind == "static":
        fronts = [world.fire_rings(mission, 0.0)]
    else:
        fronts = [world.fire_rings(mission, 0.0), world.fire_rings(mission, steps * period)]
    collided = ", ".join(
        f"UAV-{i + 1} {'collided' if res.collided[0, i] else 'no collision'}"
        for i in range(len(mission.drones))
    )
    title = (f"{mission.name}: case {mission.planner.reward.case}, "
             f"$\\sigma^2$ = {mission.noise.variance_m2:g} m$^2$, seed {mission.seed}, "
             f"episode {episode}, {steps} steps\n{collided}")
    scene = Scene(
        fronts=fronts,
        obstacles_true=true0,
        obstacles_believed=believed,
        paths=paths,
        safety_margin_m=mission.fire.safety_margin_m,
        drone_labels=[f"UAV-{i + 1} ({d.id})" for i, d in enumerate(mission.drones)],
        obstacle_tracks=res.obstacle_paths[: steps + 1, 0] if mission.obstacles.mobile else None,
        collision_radius_m=mission.obstacles.collision_radius_m,
        title=title,
    )
    return mission.name, scene


def scene_from_fleet(out_dir: Path) -> tuple[str, Scene]:
    """A fleet run's folder (its ``world.jsonl``: the truth) -> Scene of the flown paths."""
    records = read_jsonl(out_dir / "world.jsonl", skip_bad=True)
    header = next((r for r in records if r.get("event") == "header"), None)
    if header is None:
        raise ValueError(f"{out_dir}/world.jsonl: no header record")
    truths = [r for r in records if r.get("event") == "truth"]
    ids = [str(x) for x in header["drones"]]
    n = len(ids)
    paths: list[list[list[float]]] = [[] for _ in range(n)]
    tracks = []
    for rec in truths:
        pos = np.asarray(rec["drones"], dtype=np.float64)
        flying = airborne(pos[:, 2])
        for i in range(n):
            if flying[i]:  # the flown path, not the pad
                paths[i].append(pos[i, :2].tolist())
        tracks.append(np.asarray(rec["obstacles"], dtype=np.float64).reshape(-1, 2))
    front0 = [np.asarray(r, dtype=np.float64) for r in header["front_t0"]]
    fronts = [front0]
    if truths and "front" in truths[-1]:
        fronts.append([np.asarray(r, dtype=np.float64) for r in truths[-1]["front"]])
    true0 = np.asarray(header["obstacles_t0"], dtype=np.float64).reshape(-1, 2)
    believed_all = np.asarray(header["believed_obstacles_t0"], dtype=np.float64)
    believed: list[FloatArray | None] = [
        None if np.array_equal(believed_all[i], true0) else believed_all[i] for i in range(n)
    ]
    mobile = len(tracks) > 1 and any(not np.array_equal(t, tracks[0]) for t in tracks)
    collisions = [r for r in records if r.get("event") == "collision"]
    hit = {str(c["drone"]) for c in collisions}
    status = ", ".join(f"{d} {'collided' if d in hit else 'no collision'}" for d in ids)
    t_end = truths[-1]["t_s"] if truths else 0.0
    scene = Scene(
        fronts=fronts,
        obstacles_true=true0,
        obstacles_believed=believed,
        paths=[np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in paths],
        safety_margin_m=float(header["safety_margin_m"]),
        drone_labels=ids,
        obstacle_tracks=np.stack(tracks) if mobile else None,
        collision_radius_m=float(header["collision_radius_m"]),
        title=f"{header['mission']}: fleet flight, {t_end:.0f} s sim\n{status}",
    )
    return str(header["mission"]), scene


def rings_from_segments(segments: object) -> list[FloatArray]:
    """The companion logs the front as segments (S, 2, 2), ring after ring, each ring's
    segments head to tail; chain them back into rings of points."""
    segs = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 2)
    rings: list[FloatArray] = []
    current: list[FloatArray] = []
    for a, b in segs:
        if current and not np.array_equal(current[-1], a):
            rings.append(np.asarray(current))  # a new ring starts where the last one did not end
            current = []
        if not current:
            current.append(a)
        current.append(b)
        if np.array_equal(b, current[0]):
            rings.append(np.asarray(current[:-1]))
            current = []
    if current:
        rings.append(np.asarray(current))
    bad = [len(r) for r in rings if len(r) < 3]
    if bad:
        raise ValueError(f"front segments do not form rings (a ring of {bad[0]} points)")
    return rings


def _mission_margin(start: dict[str, object], logdir: Path) -> float | None:
    """The safety margin of the mission file the log names (relative paths: to the working
    directory, as the companion was run, then to the log's own folder); None if unreadable."""
    from companion.mission import MissionError, load

    raw = start.get("mission_path")
    if not isinstance(raw, str):
        return None
    for path in (Path(raw), logdir / raw):
        try:
            return load(path).fire.safety_margin_m
        except (OSError, MissionError, ValueError):
            continue
    return None


def scene_from_drone_log(logdir: Path) -> tuple[str, Scene]:
    """One drone's mission log -> Scene: its cells as decided, what it perceived."""
    records = read_jsonl(logdir / "decisions.jsonl", skip_bad=True)
    decisions = [d for d in records if d.get("record") == "decision" and "k" in d]
    if not decisions:
        raise ValueError(f"{logdir}/decisions.jsonl: no decision records")
    start = next((r for r in records if r.get("record") == "start"), {})
    try:
        cells = [decisions[0]["observation"]["position"]] + [d["target"] for d in decisions]
        first, last = decisions[0]["observation"], decisions[-1]["observation"]
        rings0 = rings_from_segments(first["front"])
        rings1 = rings_from_segments(last["front"])
        seen = np.asarray(first["obstacles"], dtype=np.float64).reshape(-1, 2)
        path = np.asarray(cells, dtype=np.float64).reshape(-1, 2)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise ValueError(f"{logdir}/decisions.jsonl: a malformed decision record ({exc})") \
            from None
    moved = len(rings0) != len(rings1) or any(
        not np.array_equal(a, b) for a, b in zip(rings0, rings1, strict=False))
    label = str(start.get("drone_id", logdir.name))
    margin = _mission_margin(start, logdir)
    zone_note = "" if margin is not None else "; mission file not found: no safety zone drawn"
    scene = Scene(
        fronts=[rings0, rings1] if moved else [rings1],
        obstacles_true=np.zeros((0, 2)),
        obstacles_believed=[seen],
        paths=[path],
        safety_margin_m=margin or 0.0,
        drone_labels=[label],
        title=f"{label}: {len(decisions)} decisions\n(cells as decided; obstacles as first "
              f"perceived{zone_note})",
    )
    return label, scene


def scene_from_logdir(logdir: Path) -> tuple[str, Scene]:
    """A fleet run's folder (with world.jsonl) or one drone's mission log -> Scene."""
    if (logdir / "world.jsonl").exists():
        return scene_from_fleet(logdir)
    if (logdir / "decisions.jsonl").exists():
        return scene_from_drone_log(logdir)
    raise ValueError(f"{logdir}: neither a fleet run (world.jsonl) nor a drone log "
                     "(decisions.jsonl)")


def draw_fleet(out_dir: Path, png: Path) -> Path:
    """The fleet tool's paths.png."""
    _, scene = scene_from_fleet(out_dir)
    return render(scene, png)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.plot", description=__doc__.split("\n")[0])
    p.add_argument("source", type=Path,
                   help="a mission file (TOML), a fleet run's folder, or one drone's log folder")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--episode", type=int, default=0, help="episode id to simulate")
    args = p.parse_args(argv)
    try:
        if args.source.is_dir():
            name, scene = scene_from_logdir(args.source)
        else:
            name, scene = scene_from_mission(args.source, args.episode)
    except (ValueError, KeyError, OSError) as exc:
        print(f"plot: {exc}", file=sys.stderr)
        return 2
    print(render(scene, args.out / f"{name}.png"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
