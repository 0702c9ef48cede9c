"""The fault matrix: whole missions (tools.fleet) flown under link and system faults.

    python -m tools.faults MISSION --out DIR [--autopilot px4,ardupilot] [--cells PATTERN,...]
        [--speed K] [--jobs N] [--startup-s S] [--keep] [--list]

Every cell is one whole fleet run (``sim-vehicle`` plus one ``companion run`` per drone, real
processes over loopback, as ``tools.fleet``), on each autopilot personality:

- the link matrix: loss 0 / 10 / 30 % of the frames, one-way delay 0 / 100 / 300 ms
  (``sim-vehicle --loss --delay-ms``), all through the run;
- each on its own, mid-flight (``--mid-s`` sim seconds after the vehicles become armable):
  ``drop3s`` the link carries nothing for 3 s (``--silent``); ``restart`` one companion
  (``--kill-drone``, default the mission's second drone) SIGKILLed once it has made
  ``--kill-after-decisions`` decisions and started again ``--restart-after-s`` wall seconds
  later with the same command line, as a supervisor would; ``stall5s`` no perception
  datagram for 5 s (``--perception-stall``); ``gps10s`` a 10 s GPS outage on every vehicle
  (``--gps-loss``: the autopilot loses its position and lands, as PX4 and ArduPilot do when
  the estimate goes invalid); ``corrupt1`` 1 % of the frames to the companion with one
  byte corrupted (``--corrupt``), all through the run.

A cell's figures come from what the run left, never from what the companion says of itself:
``reached`` (drones whose true position entered the zone, world.jsonl), ``collisions`` (the
world's), ``fs_companion`` (the companions' failsafe events, every run folder of a drone),
``fs_autopilot`` (the mock autopilots' own failsafes, world.jsonl), ``aborts`` (companions
that ended with a non-zero exit code or were still running at the limit; the SIGKILL of
``restart`` is ours and not counted), ``t_zone_max_s``, ``setpoints`` and ``outside_fence``
(SET_POSITION_TARGET_LOCAL_NED frames in the companions' tlogs whose position lies outside
the mission's geofence). DIR/<autopilot>/<cell>/ holds each run as tools.fleet leaves it;
DIR/faults.csv, DIR/faults.md and DIR/faults.png (a heat map) cover every cell found in DIR,
so a matrix may be run in parts (``--cells``) and ``--keep`` skips cells already there.

Time: the fault windows and the delay are sim seconds (the autopilot's clock) while the
companions' timers run on wall time, so at ``--speed K`` > 1 a fault lasts K times less for
the companion: measure at ``--speed 1`` (the default) for figures that mean what they say.
Cells run ``--jobs`` at a time (2 on a 2-core machine: each cell is 4 processes).
"""

from __future__ import annotations

import argparse
import csv
import fnmatch
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.log import DECISIONS_NAME, FAILSAFE_EVENT_KINDS, TLOG_NAME, read_jsonl
from companion.mission import Geofence, Mission, MissionError, load
from companion.wire.codec import Codec
from sim_vehicle.startup import ARDUPILOT_STARTUP, PX4_STARTUP
from sim_vehicle.summary import WORLD_LOG_NAME
from tools import fleet

AUTOPILOTS = ("px4", "ardupilot")
LOSSES_PCT = (0, 10, 30)
DELAYS_MS = (0, 100, 300)
RESULT_NAME = "result.json"
# position bits of SET_POSITION_TARGET_LOCAL_NED.type_mask (POSITION_TARGET_TYPEMASK_X/Y/Z_IGNORE)
_POSITION_IGNORED = 0x7
_MAV_FRAME_LOCAL_NED = 1


@dataclass(frozen=True)
class Cell:
    name: str
    fault: str  # what is done, for the table
    loss: float = 0.0
    delay_ms: float = 0.0
    corrupt: float = 0.0
    silent_s: float | None = None  # a total link drop this long, mid-flight
    stall_s: float | None = None  # no perception this long, mid-flight
    gps_s: float | None = None  # a GPS outage this long, mid-flight
    restart: bool = False  # SIGKILL and restart uav2's companion mid-flight


def all_cells() -> list[Cell]:
    cells = [Cell(f"loss{lp}-delay{d}", f"loss {lp} %, delay {d} ms", loss=lp / 100.0,
                  delay_ms=float(d))
             for lp in LOSSES_PCT for d in DELAYS_MS]
    cells += [
        Cell("drop3s", "3 s total link drop", silent_s=3.0),
        Cell("restart", "companion SIGKILL + restart", restart=True),
        Cell("stall5s", "5 s perception stall", stall_s=5.0),
        Cell("gps10s", "10 s GPS outage", gps_s=10.0),
        Cell("corrupt1", "1 % corrupted frames", corrupt=0.01),
    ]
    return cells


#: The order cells are flown in (the table keeps the matrix order): both autopilots side by
#: side, the extremes and the single faults first, so a run cut short has the telling cells.
RUN_FIRST = ("loss0-delay0", "loss30-delay300", "restart", "drop3s", "stall5s", "gps10s",
             "corrupt1", "loss30-delay0", "loss0-delay300")


def select(autopilots: list[str], patterns: list[str] | None) -> list[tuple[str, Cell]]:
    """(autopilot, cell) pairs in run order (``RUN_FIRST``, then the matrix order) whose
    ``autopilot/cell`` (or cell name) matches one of ``patterns`` (fnmatch; None: all).
    A pattern matching nothing is an error."""
    cells = all_cells()
    rank = {name: k for k, name in enumerate(RUN_FIRST)}
    cells.sort(key=lambda c: rank.get(c.name, len(rank)))  # stable: the rest in matrix order
    pairs = [(ap, c) for c in cells for ap in autopilots]
    if not patterns:
        return pairs
    chosen = []
    for ap, c in pairs:
        if any(fnmatch.fnmatchcase(f"{ap}/{c.name}", p) or fnmatch.fnmatchcase(c.name, p)
               for p in patterns):
            chosen.append((ap, c))
    unused = [p for p in patterns if not any(
        fnmatch.fnmatchcase(f"{ap}/{c.name}", p) or fnmatch.fnmatchcase(c.name, p)
        for ap, c in pairs)]
    if unused:
        raise ValueError(f"no cell matches {', '.join(unused)} (see --list)")
    return chosen


def armable_s(autopilot: str, startup_s: float | None) -> float:
    """Sim seconds from boot until the mock vehicles can arm."""
    if startup_s is not None:
        return startup_s
    return (PX4_STARTUP if autopilot == "px4" else ARDUPILOT_STARTUP).armable_s


def sim_options(cell: Cell, mid_s: float) -> list[str]:
    """The sim-vehicle options that inject ``cell``'s fault (``mid_s``: its sim start)."""
    extra: list[str] = []
    if cell.corrupt:
        extra += ["--corrupt", str(cell.corrupt)]
    if cell.silent_s is not None:
        extra += ["--silent", f"{mid_s:g}:{cell.silent_s:g}"]
    if cell.stall_s is not None:
        extra += ["--perception-stall", f"{mid_s:g}:{cell.stall_s:g}"]
    if cell.gps_s is not None:
        extra += ["--gps-loss", f"{mid_s:g}:{cell.gps_s:g}"]
    return extra


# ------------------------------------------------------------------ measuring one run
def run_folders(drone_dir: Path) -> list[Path]:
    """A drone's run folders: earlier runs (``earlier-N/``, set aside by a restart) first."""
    earlier = sorted((p for p in drone_dir.glob("earlier-*") if p.is_dir()),
                     key=lambda p: int(p.name.partition("-")[2] or 0))
    return [*earlier, drone_dir]


def setpoints_outside(tlog: Path, fence: Geofence) -> tuple[int, int]:
    """(setpoints sent, those outside ``fence``) among the SET_POSITION_TARGET_LOCAL_NED frames
    of a companion's tlog. The tlog is read as a byte stream (its 8-byte timestamps are
    skipped as garbage by the codec), so a file cut by a SIGKILL is read as far as it goes."""
    try:
        data = tlog.read_bytes()
    except OSError:
        return 0, 0
    sent = outside = 0
    for msg in Codec(255, 190).feed(data):
        if msg.get_type() != "SET_POSITION_TARGET_LOCAL_NED":
            continue
        sent += 1
        if msg.coordinate_frame != _MAV_FRAME_LOCAL_NED or msg.type_mask & _POSITION_IGNORED:
            continue
        if not fence.contains(msg.x, msg.y) or -msg.z > fence.max_alt_m:
            outside += 1
    return sent, outside


def measure(mission: Mission, run_dir: Path, exit_codes: dict[str, int | None],
            timed_out: bool) -> dict[str, Any]:
    """A cell's figures from the run left in ``run_dir`` (tools.fleet's layout)."""
    summary = json.loads((run_dir / "summary.json").read_text())
    world = read_jsonl(run_dir / WORLD_LOG_NAME, skip_bad=True, missing_ok=True)
    autopilot_failsafes = sum(
        1 for r in world if r.get("event") == "vehicle_events"
        for _, name in r["events"] if name.startswith("failsafe"))
    fs_companion = sent = outside = 0
    for d in mission.drones:
        for folder in run_folders(run_dir / d.id):
            fs_companion += sum(
                1 for r in read_jsonl(folder / DECISIONS_NAME, skip_bad=True, missing_ok=True)
                if r.get("record") == "event" and r.get("kind") in FAILSAFE_EVENT_KINDS)
            s, o = setpoints_outside(folder / TLOG_NAME, mission.geofence)
            sent += s
            outside += o
    drones = summary["drones"]
    t_zone = [v["time_to_zone_s"] for v in drones.values()]
    aborted = [did for did in drones if exit_codes.get(did) != 0]
    return {
        "drones": len(drones),
        "reached": sum(1 for v in drones.values() if v["reached_zone"]),
        "collisions": sum(v["collisions"] for v in drones.values()),
        "fs_companion": fs_companion,
        "fs_autopilot": autopilot_failsafes,
        "aborts": len(aborted),
        "exit_codes": " ".join(f"{did}:{exit_codes.get(did)}" for did in drones),
        "t_zone_max_s": None if None in t_zone else max(t_zone),
        "setpoints": sent,
        "outside_fence": outside,
        "timed_out": timed_out,
    }


# ------------------------------------------------------------------ one cell
@dataclass
class Restart:
    """The ``restart`` cell's hook: SIGKILL one companion mid-flight, start it again later."""

    drone_id: str
    run_dir: Path
    after_decisions: int
    restart_after_s: float
    killed_at: float | None = None
    killed_code: int | None = None
    restarted: bool = False
    log: list[str] = field(default_factory=list)

    def _decisions(self) -> int:
        try:
            with (self.run_dir / self.drone_id / DECISIONS_NAME).open("rb") as f:
                return sum(1 for line in f if b'"record": "decision"' in line
                           or b'"record":"decision"' in line)
        except OSError:
            return 0

    def __call__(self, companions: dict[str, Any], respawn: Callable[[str], Any]) -> None:
        p = companions[self.drone_id]
        if self.killed_at is None:
            if p.popen.poll() is None and self._decisions() >= self.after_decisions:
                os.killpg(p.popen.pid, signal.SIGKILL)
                self.killed_code = p.popen.wait(10)
                self.killed_at = time.monotonic()
                self.log.append(f"SIGKILLed {self.drone_id} after {self.after_decisions} "
                                "decisions")
        elif not self.restarted and time.monotonic() >= self.killed_at + self.restart_after_s:
            respawn(self.drone_id)
            self.restarted = True
            self.log.append(f"restarted {self.drone_id} {self.restart_after_s:g} s later")


def run_cell(args: argparse.Namespace, autopilot: str, cell: Cell) -> dict[str, Any]:
    """Fly one cell (in this process) and write its result.json."""

    mission = load(args.mission)
    run_dir: Path = args.out / autopilot / cell.name
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / RESULT_NAME).unlink(missing_ok=True)
    mid_s = armable_s(autopilot, args.startup_s) + args.mid_s
    fargv = [args.mission, "--out", str(run_dir), "--autopilot", autopilot,
             "--speed", str(args.speed), "--loss", str(cell.loss),
             "--delay-ms", str(cell.delay_ms), "--timeout", str(args.timeout), "--quiet"]
    if args.startup_s is not None:
        fargv += ["--startup-s", str(args.startup_s)]
    for param in args.param:
        fargv += ["--param", param]
    fleet_args = fleet.parser().parse_args(fargv)
    fleet_args.sim_extra = sim_options(cell, mid_s)
    victim = args.kill_drone or mission.drones[min(1, len(mission.drones) - 1)].id
    mission.drone(victim)  # an unknown id is a MissionError
    hook = (Restart(victim, run_dir, args.kill_after_decisions, args.restart_after_s)
            if cell.restart else None)
    t0 = time.monotonic()
    code = fleet.run_fleet(fleet_args, hook=hook)
    wall_s = time.monotonic() - t0
    summary = json.loads((run_dir / "summary.json").read_text())
    exit_codes = {did: v["exit_code"] for did, v in summary["drones"].items()}
    result = {"autopilot": autopilot, "cell": cell.name, "fault": cell.fault,
              **measure(mission, run_dir, exit_codes, bool(summary.get("timed_out"))),
              "speed": args.speed, "wall_s": round(wall_s, 1), "fleet_exit": code,
              "fault_start_sim_s": mid_s, "sim_options": " ".join(fleet_args.sim_extra)}
    if hook is not None:
        result["restart"] = "; ".join(hook.log) or "never killed (too few decisions)"
        result["killed_code"] = hook.killed_code
    (run_dir / RESULT_NAME).write_text(json.dumps(result, indent=2) + "\n")
    return result


# ------------------------------------------------------------------ the table
COLUMNS = ["autopilot", "cell", "fault", "reached", "drones", "collisions", "fs_companion",
           "fs_autopilot", "aborts", "exit_codes", "t_zone_max_s", "setpoints", "outside_fence",
           "timed_out", "wall_s"]


def collect(out: Path) -> list[dict[str, Any]]:
    """Every cell's result found in ``out``, in matrix order."""
    rows = []
    for ap in AUTOPILOTS:
        for c in all_cells():
            path = out / ap / c.name / RESULT_NAME
            if path.exists():
                rows.append(json.loads(path.read_text()))
    return rows


def write_tables(out: Path, rows: list[dict[str, Any]]) -> None:
    with (out / "faults.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    head = ["autopilot", "fault", "reached zone", "collisions", "failsafes (companion)",
            "failsafes (autopilot)", "aborts", "exit codes", "max time to zone (s)",
            "setpoints outside fence"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        t = "-" if r["t_zone_max_s"] is None else f"{r['t_zone_max_s']:.1f}"
        aborts = f"{r['aborts']}" + (" (time limit)" if r["timed_out"] else "")
        lines.append("| " + " | ".join([
            r["autopilot"], r["fault"], f"{r['reached']}/{r['drones']}", str(r["collisions"]),
            str(r["fs_companion"]), str(r["fs_autopilot"]), aborts, r["exit_codes"], t,
            f"{r['outside_fence']} of {r['setpoints']}"]) + " |")
    (out / "faults.md").write_text("\n".join(lines) + "\n")


def draw(out: Path, rows: list[dict[str, Any]]) -> None:
    """faults.png: per autopilot, the loss x delay grid and the single faults, coloured by
    the share of drones that reached the zone, each cell annotated with its aborts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    by = {(r["autopilot"], r["cell"]): r for r in rows}
    singles = [c for c in all_cells() if not c.name.startswith("loss")]
    fig, axes = plt.subplots(len(AUTOPILOTS), 2, figsize=(11, 6.5),
                             gridspec_kw={"width_ratios": [3, 5]}, squeeze=False)
    cmap = matplotlib.colormaps["RdYlGn"].with_extremes(bad="#dddddd")  # grey: not run

    def share(r: dict[str, Any] | None) -> float:
        return float("nan") if r is None else r["reached"] / max(r["drones"], 1)

    def note(r: dict[str, Any] | None) -> str:
        if r is None:
            return "not run"
        return (f"{r['reached']}/{r['drones']}\nabort {r['aborts']}\n"
                f"fs {r['fs_companion']}+{r['fs_autopilot']}")

    image = None
    for k, ap in enumerate(AUTOPILOTS):
        grid = [[by.get((ap, f"loss{lp}-delay{d}")) for d in DELAYS_MS] for lp in LOSSES_PCT]
        ax = axes[k][0]
        image = ax.imshow(np.array([[share(r) for r in row] for row in grid]), cmap=cmap,
                          vmin=0, vmax=1)
        for i, row in enumerate(grid):
            for j, r in enumerate(row):
                ax.text(j, i, note(r), ha="center", va="center", fontsize=7)
        ax.set_xticks(range(len(DELAYS_MS)), [f"{d} ms" for d in DELAYS_MS])
        ax.set_yticks(range(len(LOSSES_PCT)), [f"{lp} %" for lp in LOSSES_PCT])
        ax.set_xlabel("one-way delay")
        ax.set_ylabel(f"{ap}: loss")
        ax = axes[k][1]
        strip = [by.get((ap, c.name)) for c in singles]
        ax.imshow(np.array([[share(r) for r in strip]]), cmap=cmap, vmin=0, vmax=1)
        for j, r in enumerate(strip):
            ax.text(j, 0, note(r), ha="center", va="center", fontsize=7)
        ax.set_xticks(range(len(singles)), [c.name for c in singles])
        ax.set_yticks([])
        ax.set_title(f"{ap}: one fault each, mid-flight", fontsize=9)
    assert image is not None
    fig.colorbar(image, ax=axes, shrink=0.6, label="share of drones that reached the zone")
    fig.suptitle("tools.faults: reached/drones, aborts, failsafes (companion+autopilot)",
                 fontsize=10)
    fig.savefig(out / "faults.png", dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------ the matrix
def _cell_argv(args: argparse.Namespace, autopilot: str, cell: Cell) -> list[str]:
    argv = [sys.executable, "-m", "tools.faults", args.mission, "--out", str(args.out),
            "--one", f"{autopilot}/{cell.name}", "--speed", str(args.speed),
            "--mid-s", str(args.mid_s), "--timeout", str(args.timeout),
            "--kill-after-decisions", str(args.kill_after_decisions),
            "--restart-after-s", str(args.restart_after_s)]
    if args.kill_drone:
        argv += ["--kill-drone", args.kill_drone]
    if args.startup_s is not None:
        argv += ["--startup-s", str(args.startup_s)]
    for param in args.param:
        argv += ["--param", param]
    return argv


def run_matrix(args: argparse.Namespace, chosen: list[tuple[str, Cell]]) -> int:
    """Each cell in its own process (its own fleet), ``--jobs`` at a time."""
    todo = [(ap, c) for ap, c in chosen
            if not (args.keep and (args.out / ap / c.name / RESULT_NAME).exists())]
    if len(todo) < len(chosen):
        print(f"faults: {len(chosen) - len(todo)} cell(s) kept from an earlier run",
              file=sys.stderr)
    running: list[tuple[str, subprocess.Popen[bytes], float]] = []
    failed = 0
    t0 = time.monotonic()
    try:
        while todo or running:
            while todo and len(running) < args.jobs:
                ap, c = todo.pop(0)
                (args.out / ap / c.name).mkdir(parents=True, exist_ok=True)
                log = (args.out / ap / c.name / "cell.log").open("wb")
                # The cell ends with the matrix, even one SIGKILLed (then by SIGTERM, which
                # the cell turns into its fleet's clean-up: main below).
                p = subprocess.Popen(_cell_argv(args, ap, c), stdout=log,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     preexec_fn=fleet.die_with_parent)
                log.close()
                running.append((f"{ap}/{c.name}", p, time.monotonic()))
            time.sleep(0.5)
            for item in list(running):
                name, p, started = item
                if p.poll() is None:
                    continue
                running.remove(item)
                ok = p.returncode == 0
                failed += not ok
                print(f"faults: {name} {'done' if ok else f'FAILED (exit {p.returncode})'} "
                      f"in {time.monotonic() - started:.0f} s "
                      f"({time.monotonic() - t0:.0f} s so far, {len(todo)} to start)",
                      file=sys.stderr, flush=True)
                rows = collect(args.out)
                if rows:
                    write_tables(args.out, rows)
    finally:
        for _, p, _ in running:  # interrupted: each cell's fleet stops its own processes
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for _, p, _ in running:
            p.wait()
    rows = collect(args.out)
    if rows:
        write_tables(args.out, rows)
        draw(args.out, rows)
        print((args.out / "faults.md").read_text())
    print(f"outputs: {args.out}/faults.csv, faults.md, faults.png, <autopilot>/<cell>/")
    return 1 if failed else 0


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m tools.faults",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("mission")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--autopilot", default=",".join(AUTOPILOTS),
                    help="comma-separated personalities (default: px4,ardupilot)")
    ap.add_argument("--cells", default=None,
                    help="comma-separated patterns over AUTOPILOT/CELL or CELL "
                         "(e.g. 'loss30-*,px4/restart'; default: all; see --list)")
    ap.add_argument("--list", action="store_true", help="print the selected cells and exit")
    ap.add_argument("--speed", type=float, default=1.0,
                    help="sim speed (default 1: the companions' wall-clock timers and the "
                         "faults' sim windows then agree)")
    ap.add_argument("--jobs", type=int, default=2, help="cells flown at once")
    ap.add_argument("--startup-s", type=float, default=None,
                    help="the vehicles' start-up in sim seconds (default: the real one)")
    ap.add_argument("--mid-s", type=float, default=30.0,
                    help="sim seconds after the vehicles are armable when a mid-flight fault "
                         "starts")
    ap.add_argument("--kill-drone", default=None,
                    help="restart cell: whose companion is killed (default: the second drone)")
    ap.add_argument("--kill-after-decisions", type=int, default=10,
                    help="restart cell: SIGKILL the companion after this many decisions")
    ap.add_argument("--restart-after-s", type=float, default=2.0,
                    help="restart cell: wall seconds between the SIGKILL and the new start")
    ap.add_argument("--timeout", type=float, default=None,
                    help="wall seconds per cell (default: 700 / speed + 60)")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="autopilot parameter for every mock vehicle")
    ap.add_argument("--keep", action="store_true",
                    help="skip cells whose result is already in --out")
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)  # one cell, in-process
    return ap


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    # SIGTERM ends the matrix (or a cell) as Ctrl-C does: the running cells are stopped and
    # waited for, and a cell's fleet stops its vehicles and companions; by default the
    # signal ended this process alone and left its cells flying.
    fleet.interrupt_on_termination()
    if args.timeout is None:
        args.timeout = 700.0 / args.speed + 60.0
    autopilots = [a.strip() for a in args.autopilot.split(",") if a.strip()]
    bad = [a for a in autopilots if a not in AUTOPILOTS]
    if bad or not autopilots:
        print(f"faults: unknown autopilot {', '.join(bad) or '(none)'}", file=sys.stderr)
        return 2
    try:
        load(args.mission)
        if args.one is not None:
            ((ap, cell),) = select([args.one.partition("/")[0]], [args.one])
            result = run_cell(args, ap, cell)
            print(json.dumps(result, indent=2))
            return 0
        chosen = select(autopilots, args.cells.split(",") if args.cells else None)
    except (MissionError, ValueError) as exc:
        print(f"faults: {exc}", file=sys.stderr)
        return 2
    if args.list:
        for ap, c in chosen:
            print(f"{ap}/{c.name}: {c.fault}")
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    return run_matrix(args, chosen)


if __name__ == "__main__":
    sys.exit(main())
