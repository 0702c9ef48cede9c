"""The whole system on one machine: `sim-vehicle` plus one `companion run` per drone.

    python -m tools.fleet MISSION --out DIR [--autopilot px4|ardupilot]
        [--backend pymavlink|mavsdk] [--speed K] [--startup-s S] [--loss P] [--delay-ms D]
        [--timeout S] [--perception datagram|sensors] [--processes K]

Real separate processes talking MAVLink 2 and perception datagrams over loopback, on ports
found free at run time. Waits until every companion has ended its mission (or the time
limit), stops everything (process groups, whatever happens), and writes DIR/summary.json,
DIR/paths.png and each drone's mission log in DIR/<drone id>/.

``--perception sensors`` flies without a perception datagram: the mock vehicles report
OBSTACLE_DISTANCE (and ADSB_VEHICLE with the mission's ``[world.adsb]``), the world relays every
vehicle's GLOBAL_POSITION_INT on a team link per companion and keeps DIR/fire.geojson, and
each companion runs ``--perception sensors --team URL --fire FILE`` (docs/sim-sensors.md).
The default, ``datagram``, is the world's perception datagram as before.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from companion.mission import MissionError, load
from sim_vehicle.summary import summarise
from tools._ports import free_block

BIN = Path(sys.executable).parent


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen[bytes]
    log_path: Path
    log_file: Any = field(repr=False, default=None)


_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent() -> None:
    """In the child before exec: SIGTERM it when the fleet process dies, even by SIGKILL,
    so that no sim-vehicle or companion is left flying with nobody to stop it (Linux only;
    elsewhere the fleet's own signal handling is all there is)."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)


def _spawn(name: str, argv: list[str], log_path: Path, append: bool = False) -> Proc:
    log_path.parent.mkdir(parents=True, exist_ok=True)
    f = log_path.open("ab" if append else "wb")
    # A new session per child: the whole group is signalled on the way out.
    p = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                         start_new_session=True, preexec_fn=die_with_parent)
    return Proc(name, p, log_path, f)


def _stop_all(procs: list[Proc], grace_s: float = 30.0) -> dict[str, int]:
    """SIGTERM every process group at once (companions then hold and land, in parallel),
    wait for all until one deadline, SIGKILL the groups still there. Returns exit codes."""
    for p in procs:
        if p.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.popen.pid, signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for p in procs:
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.popen.wait(max(0.0, deadline - time.monotonic()))
    for p in procs:
        # The group too: a child the process started must not outlive it.
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(p.popen.pid, signal.SIGKILL)
        if p.popen.poll() is None:
            p.popen.wait(5)
        if p.log_file is not None:
            p.log_file.close()
    return {p.name: p.popen.returncode for p in procs}


def _raise_interrupt(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def interrupt_on_termination() -> None:
    """SIGTERM and SIGHUP (a closed terminal) raise KeyboardInterrupt in the main thread, so
    that a tool ends its children on its way out as on Ctrl-C (tools.fleet, tools.soak,
    tools.faults); the default action would end the tool alone."""
    signal.signal(signal.SIGTERM, _raise_interrupt)
    signal.signal(signal.SIGHUP, _raise_interrupt)


def _count_lines(path: Path) -> int:
    try:
        with path.open("rb") as f:
            return sum(1 for _ in f)
    except OSError:
        return 0


def _table(summary: dict[str, Any]) -> str:
    cols = ["reached_zone", "time_to_zone_s", "collisions", "min_obstacle_distance_m",
            "min_drone_distance_m", "failsafes", "decisions", "exploration_share"]
    head = ["drone", "zone", "t_zone_s", "coll", "min_obs_m", "min_drone_m", "failsafes",
            "decisions", "explore"]
    rows = [[did] + [str(v[c]) for c in cols] for did, v in summary["drones"].items()]
    widths = [max(len(h), *(len(r[k]) for r in rows)) for k, h in enumerate(head)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True))]
    lines += ["  ".join(x.ljust(w) for x, w in zip(r, widths, strict=True)) for r in rows]
    # Say why a run is not a success: success needs every drone in the zone with no collision.
    why = [f"{did} {'collided' if v['collisions'] else 'never reached the zone'}"
           for did, v in summary["drones"].items() if v["collisions"] or not v["reached_zone"]]
    lines.append(f"success: {summary['success']}{' (' + ', '.join(why) + ')' if why else ''}"
                 f"   front coverage: {summary['front_coverage']:.0%}"
                 f" (sensor radius {summary['sensor_radius_m']:g} m)")
    return "\n".join(lines)


#: Called on every turn of the fleet's wait (tools.faults: a SIGKILL and restart mid-flight)
#: with the companions by drone id and ``respawn(drone_id)``, which starts that drone's
#: companion again with the same command line (its stdout appended) and returns it.
Hook = Callable[[dict[str, Proc], Callable[[str], Proc]], None]


def _wait(companions: dict[str, Proc], sim: Proc, out: Path, t_end: float, name: str,
          quiet: bool, hook: Hook | None = None,
          respawn: Callable[[str], Proc] | None = None) -> bool:
    """Until every companion has exited (True) or the time is up (False); progress on stderr.

    A terminal gets a live bar; a log (CI, a pipe) gets one plain line every 5 s.
    """
    tty = sys.stderr.isatty()
    n = len(companions)
    bar = tqdm(total=n, desc=f"fleet {name}", unit="drone", file=sys.stderr,
               disable=quiet or not tty, mininterval=0.5)
    next_line = 0.0
    t0 = time.monotonic()
    try:
        while time.monotonic() < t_end:
            if hook is not None and respawn is not None:
                hook(companions, respawn)
            done = [k for k, p in companions.items() if p.popen.poll() is not None]
            decided = sum(_count_lines(out / k / "decisions.jsonl") for k in companions)
            bar.n = len(done)
            bar.set_postfix_str(f"{decided} log lines", refresh=True)
            if not tty and not quiet and time.monotonic() >= next_line:
                print(f"fleet {name}: {time.monotonic() - t0:5.1f} s, {len(done)}/{n} drones "
                      f"done, {decided} decision-log lines", file=sys.stderr, flush=True)
                next_line = time.monotonic() + 5.0
            if len(done) == n:
                return True
            if sim.popen.poll() is not None:
                raise RuntimeError(f"sim-vehicle exited early; see {sim.log_path}")
            time.sleep(0.25)
        return False
    finally:
        bar.close()


@dataclass(frozen=True)
class PerceptionWiring:
    """How the world feeds the companions: sim-vehicle's extra arguments and each drone's
    companion arguments (``companion(i)``)."""

    mode: str
    sim_argv: list[str]
    datagram_base: int
    team_base: int | None = None
    fire_file: Path | None = None

    def companion(self, i: int) -> list[str]:
        if self.mode == "datagram":
            return ["--perception", f"udpin:127.0.0.1:{self.datagram_base + i}"]
        assert self.team_base is not None
        assert self.fire_file is not None
        return ["--perception", "sensors", "--team", f"udpin:127.0.0.1:{self.team_base + i}",
                "--fire", str(self.fire_file)]


def perception_wiring(mode: str, n: int, out: Path) -> PerceptionWiring:
    """Free ports for ``n`` drones and the arguments of perception ``mode`` ("datagram":
    the world's datagram on its port per drone; "sensors": no datagram, the simulated
    sensors, a team port per drone and the perimeter file OUT/fire.geojson)."""
    if mode not in ("datagram", "sensors"):
        raise ValueError(f"perception must be 'datagram' or 'sensors', got {mode!r}")
    datagram_base = free_block(n)
    if mode == "datagram":
        return PerceptionWiring(mode, ["--perception-port-base", str(datagram_base)],
                                datagram_base)
    team_base = free_block(n)
    fire = out / "fire.geojson"
    # The datagram port is still given (sim-vehicle's default would be the mission's fixed
    # one), but nothing is sent to it.
    return PerceptionWiring(
        mode, ["--perception-port-base", str(datagram_base), "--no-datagrams", "--sensors",
               "--team-port-base", str(team_base), "--fire-file", str(fire)],
        datagram_base, team_base, fire)


def companion_argv(mission: str, vehicle: dict[str, Any], backend: str, perception: list[str],
                   out: Path) -> list[str]:
    """``companion run`` for one vehicle of sim-vehicle's ready file with its perception
    arguments (``PerceptionWiring.companion``), logging in out/<id>."""
    return [str(BIN / "companion"), "run", mission, "--drone", vehicle["id"],
            "--connect", vehicle["url"], "--backend", backend, *perception,
            "--log", str(out / vehicle["id"])]


def start_sim(sim_argv: list[str], out: Path, ready: Path, procs: list[Proc]
              ) -> tuple[Proc, dict[str, Any]]:
    """Start sim-vehicle (added to ``procs`` at once, so that it is stopped whatever happens)
    and wait for its ready file; returns it and the file's contents."""
    sim = _spawn("sim-vehicle", sim_argv, out / "sim-vehicle.log")
    procs.append(sim)
    deadline = time.monotonic() + 30.0
    while not ready.exists():
        if sim.popen.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"sim-vehicle did not start; see {sim.log_path}")
        time.sleep(0.05)
    return sim, json.loads(ready.read_text())


def run_fleet(args: argparse.Namespace, hook: Hook | None = None) -> int:
    mission = load(args.mission)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    n = len(mission.drones)
    wiring = perception_wiring(args.perception, n, out)
    px4_base = free_block(n)
    tcp_base = free_block(n, socket.SOCK_STREAM, step=10)
    ready = out / "ready.json"
    ready.unlink(missing_ok=True)
    sim_argv = [str(BIN / "sim-vehicle"), args.mission, "--autopilot", args.autopilot,
                "--speed", str(args.speed), "--loss", str(args.loss),
                "--delay-ms", str(args.delay_ms), "--px4-port-base", str(px4_base),
                "--tcp-port-base", str(tcp_base), *wiring.sim_argv,
                "--ready-file", str(ready), "--log", str(out)]
    sim_argv += getattr(args, "sim_extra", [])  # more sim-vehicle options (tools.faults)
    for param in args.param:
        sim_argv += ["--param", param]
    if args.startup_s is not None:
        sim_argv += ["--startup-s", str(args.startup_s)]
    if args.processes is not None:
        sim_argv += ["--processes", str(args.processes)]
    procs: list[Proc] = []
    exit_codes: dict[str, int] = {}
    interrupted = False
    finished = False
    try:
        sim, info = start_sim(sim_argv, out, ready, procs)
        companions: dict[str, Proc] = {}
        for i, v in enumerate(info["vehicles"]):
            argv = companion_argv(args.mission, v, args.backend, wiring.companion(i), out)
            companions[v["id"]] = _spawn(v["id"], argv, out / v["id"] / "stdout.log")
            procs.append(companions[v["id"]])
            if args.stagger_s > 0:
                # On one machine, N companions importing at once starve the mock vehicles:
                # a real fleet has a computer per drone, so start them one after another.
                time.sleep(args.stagger_s)
        def respawn(drone_id: str) -> Proc:
            old = companions[drone_id]
            new = _spawn(drone_id, [str(a) for a in old.popen.args], old.log_path, append=True)
            companions[drone_id] = new
            procs.append(new)
            return new

        t_end = time.monotonic() + args.timeout
        finished = _wait(companions, sim, out, t_end, mission.name, quiet=args.quiet,
                         hook=hook, respawn=respawn)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        # Companions first (they hold and land while the world still flies them), the world
        # last; a second signal meanwhile must not cut this short.
        with contextlib.suppress(ValueError):  # not the main thread: no handlers to change
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        companions_only = [p for p in procs if p.name != "sim-vehicle"]
        exit_codes.update(_stop_all(companions_only))
        _stop_all([p for p in procs if p.name == "sim-vehicle"])
    summary = summarise(mission, out, exit_codes)
    # The companions' own exit codes are per drone in the summary; this is the fleet's limit.
    summary["timed_out"] = not finished and not interrupted
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    try:
        from tools.plot import draw_fleet

        draw_fleet(out, out / "paths.png")
    except (ValueError, KeyError, OSError) as exc:  # no truth to draw: the summary still stands
        print(f"fleet: no paths.png ({exc})", file=sys.stderr)
    if not args.quiet:
        print(_table(summary))
        print(f"outputs: {out}/summary.json, {out}/paths.png, {out}/<drone>/")
    if interrupted:
        return 130
    if summary["timed_out"]:
        print(f"fleet: the mission did not end within --timeout {args.timeout:g} s",
              file=sys.stderr)
        return 1
    return 0


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m tools.fleet", description=__doc__.split("\n")[0])
    ap.add_argument("mission")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--autopilot", choices=["px4", "ardupilot"], default="px4")
    ap.add_argument("--backend", choices=["pymavlink", "mavsdk"], default="pymavlink")
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--loss", type=float, default=0.0)
    ap.add_argument("--delay-ms", type=float, default=0.0)
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="autopilot parameter for every mock vehicle (passed to sim-vehicle)")
    ap.add_argument("--startup-s", type=float, default=None, metavar="S",
                    help="the vehicles' start-up in sim seconds (passed to sim-vehicle; "
                         "default: the autopilot's real one)")
    ap.add_argument("--processes", type=int, default=None, metavar="K",
                    help="mock-vehicle processes (passed to sim-vehicle; default: its choice, "
                         "one per 40 vehicles up to one per core)")
    ap.add_argument("--timeout", type=float, default=300.0, help="wall seconds")
    ap.add_argument("--stagger-s", type=float, default=0.0,
                    help="wall seconds between companion starts (large fleets on one machine)")
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument("--perception", choices=["datagram", "sensors"], default="datagram",
                    help="the world's perception datagram (default), or the simulated "
                         "sensors: OBSTACLE_DISTANCE, a team link, a GeoJSON perimeter")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    interrupt_on_termination()
    try:
        return run_fleet(args)
    except MissionError as exc:
        print(f"fleet: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:
        print(f"fleet: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
