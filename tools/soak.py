"""A soak: the fleet flying its mission again and again against one long-lived sim-vehicle.

    python -m tools.soak MISSION --out DIR [--duration-s 3600] [--speed 4]
        [--autopilot px4|ardupilot] [--sample-s 5] [--replay-sample 3]

One ``sim-vehicle`` runs for the whole soak (its battery drain off, as battery swaps between
missions would: ``--battery-drain-pct-s 0``); against it the fleet's companions fly the
mission (a copy in DIR that ends with ``end_action = "return"``, so every drone is home for
the next one), and when all have landed, a new companion per drone flies it again, until
``--duration-s`` of wall time have passed (a mission under way then is let finish). Every
``--sample-s`` the RSS and the open files (descriptors: files and sockets) of the mock and of
each companion are sampled (psutil) into DIR/samples.csv.

Report (DIR/soak.json, and printed): the mock's RSS and open files at ten minutes (or at a
third of a shorter soak) and at the end, and the growth between; each companion run's peak
RSS and open files, the runs after that mark against the runs before; the logs' bytes per sim
hour (the companions' mission logs, all runs, and the world's log); every companion's exit
code; and ``tools.replay`` over a sample of the runs (the first, the middle and the last of
each drone by default): exact, or what diverged.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import psutil

from companion.mission import MissionError, load
from tools import fleet
from tools._ports import free_block
from tools.faults import run_folders

WARMUP_S = 600.0  # growth is judged after the first ten minutes


def soak_mission(mission: Path, out: Path) -> Path:
    """A copy of ``mission`` in ``out`` whose drones return home at the end."""
    text = mission.read_text()
    line = 'end_action = "return"  # tools.soak: every repetition starts from home'
    if re.search(r"^\s*end_action\s*=", text, flags=re.M):
        text = re.sub(r"^\s*end_action\s*=.*$", line, text, flags=re.M)
    elif re.search(r"^\[companion\]\s*$", text, flags=re.M):
        text = re.sub(r"^\[companion\]\s*$", "[companion]\n" + line, text, count=1, flags=re.M)
    else:
        text += "\n[companion]\n" + line + "\n"
    path = out / f"soak-{mission.name}"
    path.write_text(text)
    load(path)  # still a valid mission
    return path


def _sample(p: psutil.Process) -> tuple[float, int] | None:
    try:
        with p.oneshot():
            return p.memory_info().rss / 2**20, p.num_fds()
    except (psutil.NoSuchProcess, psutil.AccessDenied):
        return None


def _growth_pct(before: float, after: float) -> float | None:
    """None when there is nothing to compare (no sample on one side)."""
    return None if before <= 0 or after <= 0 else round(100.0 * (after - before) / before, 1)


def _log_bytes(out: Path) -> int:
    return sum(f.stat().st_size for f in out.rglob("*")
               if f.is_file() and f.suffix in (".jsonl", ".tlog", ".log"))


def _replay(folder: Path) -> tuple[int, str]:
    r = subprocess.run([sys.executable, "-m", "tools.replay", str(folder)], capture_output=True,
                       text=True, timeout=600)
    last = (r.stdout.strip().splitlines() or r.stderr.strip().splitlines() or [""])[-1]
    return r.returncode, last


def soak(args: argparse.Namespace) -> dict[str, Any]:
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    mission_path = soak_mission(Path(args.mission), out)
    mission = load(mission_path)
    n = len(mission.drones)
    wiring = fleet.perception_wiring("datagram", n, out)
    px4_base = free_block(n)
    tcp_base = free_block(n, socket.SOCK_STREAM, step=10)
    ready = out / "ready.json"
    ready.unlink(missing_ok=True)
    sim_argv = [str(fleet.BIN / "sim-vehicle"), str(mission_path), "--autopilot", args.autopilot,
                "--speed", str(args.speed), "--px4-port-base", str(px4_base),
                "--tcp-port-base", str(tcp_base), *wiring.sim_argv,
                "--ready-file", str(ready), "--log", str(out), "--battery-drain-pct-s", "0"]
    for param in args.param:
        sim_argv += ["--param", param]
    samples = (out / "samples.csv").open("w", newline="")
    writer = csv.writer(samples)
    writer.writerow(["t_s", "repetition", "process", "pid", "rss_mb", "open_files"])
    runs: list[dict[str, Any]] = []
    mock_series: list[tuple[float, float, int]] = []
    procs: list[fleet.Proc] = []
    t0 = time.monotonic()
    repetition = 0
    try:
        sim, info = fleet.start_sim(sim_argv, out, ready, procs)
        sim_ps = psutil.Process(sim.popen.pid)
        next_sample = 0.0
        while repetition == 0 or time.monotonic() - t0 < args.duration_s:  # at least one
            repetition += 1
            started = time.monotonic() - t0
            companions: dict[str, fleet.Proc] = {}
            for i, v in enumerate(info["vehicles"]):
                argv = fleet.companion_argv(str(mission_path), v, "pymavlink",
                                            wiring.companion(i), out)
                companions[v["id"]] = fleet._spawn(v["id"], argv, out / v["id"] / "stdout.log",
                                                   append=True)
            procs += companions.values()
            peak = {k: (0.0, 0) for k in companions}
            limit = time.monotonic() + args.mission_timeout_s
            while any(p.popen.poll() is None for p in companions.values()):
                if sim.popen.poll() is not None:
                    raise RuntimeError(f"sim-vehicle exited early; see {sim.log_path}")
                if time.monotonic() > limit:
                    print(f"soak: repetition {repetition} not over within "
                          f"{args.mission_timeout_s:g} s; stopping it", file=sys.stderr)
                    fleet._stop_all(list(companions.values()))
                    break
                now = time.monotonic() - t0
                if now >= next_sample:
                    next_sample = now + args.sample_s
                    s = _sample(sim_ps)
                    if s is not None:
                        mock_series.append((now, *s))
                        writer.writerow([f"{now:.1f}", repetition, "sim-vehicle", sim_ps.pid,
                                         f"{s[0]:.2f}", s[1]])
                    for did, p in companions.items():
                        if p.popen.poll() is not None:
                            continue
                        c = _sample(psutil.Process(p.popen.pid))
                        if c is None:
                            continue
                        peak[did] = (max(peak[did][0], c[0]), max(peak[did][1], c[1]))
                        writer.writerow([f"{now:.1f}", repetition, did, p.popen.pid,
                                         f"{c[0]:.2f}", c[1]])
                    samples.flush()
                time.sleep(0.25)
            for did, p in companions.items():
                if p.log_file is not None:
                    p.log_file.close()
                runs.append({"repetition": repetition, "drone": did, "start_s": round(started, 1),
                             "exit_code": p.popen.returncode, "peak_rss_mb": round(peak[did][0], 2),
                             "peak_open_files": peak[did][1]})
            print(f"soak: repetition {repetition} done at {time.monotonic() - t0:.0f} s, exit "
                  f"codes {[p.popen.returncode for p in companions.values()]}; mock RSS "
                  f"{mock_series[-1][1] if mock_series else 0:.1f} MB", file=sys.stderr,
                  flush=True)
    except KeyboardInterrupt:
        print("soak: interrupted; reporting what was measured", file=sys.stderr)
    finally:
        with contextlib.suppress(ValueError):
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        fleet._stop_all([p for p in procs if p.name != "sim-vehicle"])
        fleet._stop_all([p for p in procs if p.name == "sim-vehicle"])
        samples.close()
    wall_s = time.monotonic() - t0
    return report(args, out, mission, wall_s, mock_series, runs)


def report(args: argparse.Namespace, out: Path, mission: Any, wall_s: float,
           mock_series: list[tuple[float, float, int]], runs: list[dict[str, Any]]
           ) -> dict[str, Any]:
    mark_s = min(WARMUP_S, wall_s / 3.0)
    at_mark = next((s for s in mock_series if s[0] >= mark_s), mock_series[-1] if mock_series
                   else (0.0, 0.0, 0))
    end = mock_series[-1] if mock_series else (0.0, 0.0, 0)
    before = [r for r in runs if r["start_s"] < mark_s]
    after = [r for r in runs if r["start_s"] >= mark_s]

    def peak(rs: list[dict[str, Any]], key: str) -> float:
        return max((r[key] for r in rs), default=0.0)

    sim_h = wall_s * args.speed / 3600.0
    replays = []
    for d in mission.drones:
        folders = run_folders(out / d.id)
        if not folders:
            continue
        picks = sorted({0, len(folders) // 2, len(folders) - 1})[: args.replay_sample]
        for k in picks:
            code, last = _replay(folders[k])
            replays.append({"folder": str(folders[k].relative_to(out)), "exit": code,
                            "last_line": last})
    result = {
        "duration_s": round(wall_s, 1), "speed": args.speed, "sim_hours": round(sim_h, 3),
        "autopilot": args.autopilot, "repetitions": max((r["repetition"] for r in runs),
                                                        default=0),
        "mark_s": round(mark_s, 1),
        "mock_rss_mb": {"at_mark": round(at_mark[1], 2), "end": round(end[1], 2),
                        "growth_pct": _growth_pct(at_mark[1], end[1])},
        "mock_open_files": {"at_mark": at_mark[2], "end": end[2]},
        "companion_peak_rss_mb": {"before_mark": round(peak(before, "peak_rss_mb"), 2),
                                  "after_mark": round(peak(after, "peak_rss_mb"), 2),
                                  "growth_pct": _growth_pct(peak(before, "peak_rss_mb"),
                                                            peak(after, "peak_rss_mb"))},
        "companion_peak_open_files": {"before_mark": peak(before, "peak_open_files"),
                                      "after_mark": peak(after, "peak_open_files")},
        "log_mb_per_sim_hour": round(_log_bytes(out) / 2**20 / sim_h, 2) if sim_h else None,
        "exit_codes": [r["exit_code"] for r in runs],
        "replays": replays,
        "replays_exact": all(r["exit"] == 0 for r in replays) and bool(replays),
        "runs": runs,
    }
    (out / "soak.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.soak", description=__doc__.split("\n")[0])
    ap.add_argument("mission")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--duration-s", type=float, default=3600.0, help="wall seconds")
    ap.add_argument("--speed", type=float, default=4.0)
    ap.add_argument("--autopilot", choices=["px4", "ardupilot"], default="px4")
    ap.add_argument("--sample-s", type=float, default=5.0, help="wall seconds between samples")
    ap.add_argument("--mission-timeout-s", type=float, default=600.0,
                    help="wall seconds one repetition may take before it is stopped")
    ap.add_argument("--replay-sample", type=int, default=3,
                    help="runs of each drone replayed (first, middle, last)")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="autopilot parameter for every mock vehicle (e.g. COM_OF_LOSS_T=2)")
    args = ap.parse_args(argv)
    fleet.interrupt_on_termination()
    try:
        result = soak(args)
    except (MissionError, RuntimeError) as exc:
        print(f"soak: {exc}", file=sys.stderr)
        return 1
    short = {k: v for k, v in result.items() if k != "runs"}
    print(json.dumps(short, indent=2))
    ok = (result["replays_exact"] and all(c == 0 for c in result["exit_codes"])
          and (result["mock_rss_mb"]["growth_pct"] or 0.0) < 10.0
          and (result["companion_peak_rss_mb"]["growth_pct"] or 0.0) < 10.0)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
