"""Re-run the planner over one drone's mission log and confirm every decision.

    python -m tools.replay LOGDIR [--mission FILE]

LOGDIR is one drone's mission log (``companion run --log``): ``decisions.jsonl``,
``perception.jsonl``, ``vehicle.tlog``. The replay itself is ``companion.replay``: each
decision re-run from the observation the drone received, its cell and its stream's draws, and
compared (phase, action, Q, p0, target). This is its command line.

Exit 0: every decision reproduced exactly. Exit 1: the first divergence (decision number,
time, expected, got). Exit 2: a missing, truncated or corrupt log, said in one line, including
a log cut cleanly between records (no ``end`` record, or a tlog that stops before it). The tlog
also gives a flight summary: duration, distance flown, decisions by phase, mode changes and
failsafes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from companion.log import LogError
from companion.mission import MissionError
from companion.replay import completeness, flight_summary, open_log, replay


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.replay", description=__doc__.split("\n")[0])
    ap.add_argument("logdir", type=Path)
    ap.add_argument("--mission", type=Path, help="default: the mission named in the log")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    try:
        log = open_log(args.logdir, args.mission)
    except (LogError, MissionError, KeyError, ValueError, OSError) as exc:
        print(f"replay: {exc}", file=sys.stderr)
        return 2
    if not log.mission_as_flown:
        print(f"replay: warning: {log.mission_path} is not the file the drone flew (its "
              "SHA-256 differs); decisions may diverge", file=sys.stderr)
    try:
        checked, div = replay(log.mission, log.drone_id, log.decisions, log.perception)
    except (LookupError, TypeError, ValueError, AttributeError) as exc:
        print(f"replay: {log.logdir}/decisions.jsonl: a decision record is malformed ({exc!r})",
              file=sys.stderr)
        return 2
    cut = completeness(log.decisions, log.frames, log.logdir)
    summary = flight_summary(log.frames, log.decisions, log.mission.drone(log.drone_id).system_id)
    replay_s = time.perf_counter() - t_start
    summary["replay_s"] = round(replay_s, 3)
    summary["speed_vs_real_time"] = round(summary["duration_s"] / replay_s, 1) if replay_s else 0
    print(json.dumps({"drone": log.drone_id, **summary}, indent=2))
    if div is not None:
        print(f"replay: decision {div.k} at t={div.time_s:.3f} s diverges in {div.field}: "
              f"expected {div.expected}, got {div.got}", file=sys.stderr)
        return 1
    if cut is not None:
        print(f"replay: the {checked} logged decisions reproduced exactly, but {cut}",
              file=sys.stderr)
        return 2
    print(f"replay: all {checked} decisions reproduced exactly")
    return 0


if __name__ == "__main__":
    sys.exit(main())
