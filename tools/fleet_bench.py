"""Scale benchmark: the largest fleet this machine flies in real time.

    python -m tools.fleet_bench [--sizes 5,10,20,30,40,50] [--seconds 25]

For each size N, a generated mission of N drones (line abreast, 6 m apart, the fire 60 m
north, vehicles limited to 1 m/s so that nobody finishes early) is flown by `tools.fleet` at
speed 1 (real time) on PX4 mock vehicles, the companions started 0.4 s apart, for a fixed
wall time after the last start. A size passes when every vehicle stayed in OFFBOARD
from its first OFFBOARD heartbeat to the end (no offboard-loss failsafe, no release) and
every companion's setpoint stream kept at least 90 % of its nominal rate, both read from the
companions' own tlogs (the frames they really sent and the heartbeats they really got).
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from companion.log import LogError, read_jsonl
from companion.replay import read_tlog
from companion.wire.codec import dialect
from companion.wire.link import PX4_MAIN_OFFBOARD, px4_custom_mode

PX4_OFFBOARD = px4_custom_mode(PX4_MAIN_OFFBOARD)
SETPOINT_HZ = 20.0
END_COMMANDS = frozenset({dialect.MAV_CMD_NAV_RETURN_TO_LAUNCH, dialect.MAV_CMD_NAV_LAND,
                          dialect.MAV_CMD_DO_SET_MODE})
STAGGER_S = 0.4  # between companion starts: 50 interpreters importing at once starve the mock


def mission_text(n: int) -> str:
    drones = "\n".join(
        f'[[drones]]\nid = "d{i:02d}"\nstart = [0.0, {6.0 * (i - (n - 1) / 2):.1f}]\n'
        f"system_id = {i + 1}\n"
        for i in range(n)
    )
    half = 3.0 * n + 20.0
    return f"""[mission]
name = "scale{n}"
seed = 1
max_steps = 1000
decision_period_s = 2.0
altitude_m = 10.0

[grid]
step_m = 2.0

[fire]
safety_margin_m = 3.0
polygon = [[60.0, {-half}], [60.0, {half}], [90.0, {half}], [90.0, {-half}]]

[obstacles]
clearance_m = 2.0

[companion]
setpoint_rate_hz = {SETPOINT_HZ}

[vehicle]
max_speed_m_s = 1.0

{drones}"""


def _signal_time_unix(records: list[dict[str, Any]]) -> float | None:
    """When the companion got the run's SIGTERM, on the tlog's UNIX clock (from its log)."""
    start = next((r for r in records if r.get("record") == "start"), None)
    end = next((r for r in records if r.get("kind") == "end"
                and "SIG" in str(r.get("detail", ""))), None)
    if start is None or end is None or "unix_time_s" not in start:
        return None
    return float(start["unix_time_s"]) + float(end["time_s"]) - float(start["time_s"])


def _end_reason(records: list[dict[str, Any]]) -> str:
    """Why a companion ended, from its decisions log: the bring-up failure's reason, say."""
    end = next((r for r in reversed(records) if r.get("record") == "end"), None)
    return str(end.get("reason", "?")) if end is not None else "no end record"


def check_drone(logdir: Path) -> tuple[bool, float, str, float]:
    """(kept OFFBOARD, setpoint rate while in OFFBOARD as a share of nominal, why not,
    seconds in OFFBOARD before the run's end)."""
    try:
        frames = read_tlog(logdir / "vehicle.tlog")
    except LogError as exc:
        return False, 0.0, str(exc), 0.0
    try:
        records = read_jsonl(logdir / "decisions.jsonl")  # read once, for all below
    except LogError as exc:
        records, log_error = [], str(exc)
    else:
        log_error = None
    sp_times = [t for t, m in frames if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    modes = [(t, m.custom_mode) for t, m in frames
             if m.get_type() == "HEARTBEAT" and m.autopilot == dialect.MAV_AUTOPILOT_PX4]
    offboard = [t for t, mode in modes if mode & 0xFF0000 == PX4_OFFBOARD]
    if not offboard or not sp_times:
        return False, 0.0, f"never in OFFBOARD ({log_error or _end_reason(records)})", 0.0
    if log_error is None and not any(r.get("record") == "decision" for r in records):
        end = next((r for r in records if r.get("record") == "end"), {})
        return False, 0.0, str(end.get("reason", "no decision taken")), 0.0
    t_on = offboard[0]
    # The run ends with SIGTERM: the companion then holds and lands. The window closes when
    # it got the signal (or at its first end command), so only losses before that count.
    ends = [t for t, m in frames if t > t_on and m.get_type() == "COMMAND_LONG"
            and m.command in END_COMMANDS
            and not (m.command == dialect.MAV_CMD_DO_SET_MODE
                     and int(m.param2) == PX4_MAIN_OFFBOARD)]  # a retry
    signalled = _signal_time_unix(records)
    if signalled is not None:
        ends.append(signalled)
    t_off = min(ends) if ends else frames[-1][0]
    lost = [t for t, mode in modes if t_on < t < t_off and mode & 0xFF0000 != PX4_OFFBOARD]
    window = [t for t in sp_times if t_on <= t <= t_off]
    span = window[-1] - window[0] if len(window) > 1 else 0.0
    rate = (len(window) - 1) / span / SETPOINT_HZ if span > 0 else 0.0
    if lost:
        return False, rate, f"left OFFBOARD at {lost[0] - t_on:.1f} s", lost[0] - t_on
    return True, rate, "", t_off - t_on


def fly(n: int, seconds: float, root: Path) -> dict[str, object]:
    mission = root / f"scale{n}.toml"
    mission.write_text(mission_text(n))
    out = root / f"scale{n}"
    t0 = time.monotonic()
    fleet = subprocess.Popen([sys.executable, "-m", "tools.fleet", str(mission), "--out",
                              str(out), "--speed", "1", "--timeout", str(seconds + STAGGER_S * n),
                              "--stagger-s", str(STAGGER_S), "--quiet"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        fleet.wait(seconds + STAGGER_S * n + 240)
    except subprocess.TimeoutExpired:
        fleet.send_signal(signal.SIGTERM)  # the fleet ends its own children on SIGTERM
        try:
            fleet.wait(60)
        except subprocess.TimeoutExpired:
            fleet.kill()
            fleet.wait()
    results = [check_drone(out / f"d{i:02d}") for i in range(n)]
    kept = sum(1 for ok, _, _, _ in results if ok)
    rates = np.array([r for _, r, _, _ in results])
    windows = np.array([w for _, _, _, w in results])
    passed = kept == n and bool((rates >= 0.9).all())
    why = next((w for ok, _, w, _ in results if not ok), "")
    return {"drones": n, "kept_offboard": kept, "min_rate_share": float(rates.min()),
            "median_rate_share": float(np.median(rates)), "passed": passed, "why": why,
            "min_offboard_s": float(windows.min()), "median_offboard_s": float(np.median(windows)),
            "wall_s": round(time.monotonic() - t0, 1)}


def run(sizes: tuple[int, ...] = (5, 10, 20, 30, 40, 50), seconds: float = 25.0
        ) -> list[tuple[str, str, str]]:
    rows: list[tuple[str, str, str]] = []
    best = 0
    with tempfile.TemporaryDirectory(prefix="fleet-bench-") as tmp:
        for n in sizes:
            r = fly(n, seconds, Path(tmp))
            print(f"fleet_bench: {r}", file=sys.stderr, flush=True)
            rows.append((f"fleet of {n}: vehicles kept OFFBOARD", f"{r['kept_offboard']}/{n}",
                         "vehicles"))
            rows.append((f"fleet of {n}: setpoint rate, worst / median drone",
                         f"{r['min_rate_share']:.0%} / {r['median_rate_share']:.0%}",
                         f"of {SETPOINT_HZ:g} Hz"))
            rows.append((f"fleet of {n}: time in OFFBOARD judged, shortest / median drone",
                         f"{r['min_offboard_s']:.1f} / {r['median_offboard_s']:.1f}", "s"))
            if r["passed"]:
                best = n
            else:
                rows.append((f"fleet of {n}: first failure", str(r["why"]) or "rate < 90 %", ""))
                break
    rows.append(("largest fleet flown in real time (OFFBOARD kept, >= 90 % setpoint rate)",
                 str(best), "drones"))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.fleet_bench")
    ap.add_argument("--sizes", default="5,10,20,30,40,50")
    ap.add_argument("--seconds", type=float, default=25.0)
    args = ap.parse_args(argv)
    sizes = tuple(int(x) for x in args.sizes.split(","))
    rows = run(sizes, args.seconds)
    width = max(len(r[0]) for r in rows)
    for name, value, unit in rows:
        print(f"{name:<{width}}  {value:>10}  {unit}")
    print(json.dumps({"rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
