"""The ``companion`` console script: ``check`` a mission file, ``run`` one drone of it,
``doctor`` a vehicle link before a flight."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def _check(args: argparse.Namespace) -> int:
    from companion.mission import MissionError, load

    try:
        mission = load(args.mission)
    except MissionError as exc:
        print(exc, file=sys.stderr)
        return 2
    print(mission.summary())
    return 0


def _setup_logging() -> None:
    root = logging.getLogger("companion")
    root.setLevel(logging.DEBUG)
    err = logging.StreamHandler()
    err.setLevel(logging.INFO)
    err.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root.addHandler(err)


def _run(args: argparse.Namespace) -> int:
    """`companion run`: load the mission, fly, return the exit code (2: bad input)."""
    # Imported here so that `companion check` needs none of the onboard stack.
    import asyncio

    from companion.app import Companion, RunConfig
    from companion.flight import EXIT_SIGNAL
    from companion.mission import MissionError, load
    from companion.wire.codec import load_signing_key

    log = logging.getLogger("companion")
    _setup_logging()
    try:
        mission = load(args.mission)
        mission.drone(args.drone)
    except (MissionError, KeyError) as exc:
        log.error("%s", exc)
        return 2
    try:
        perception_url, sensors = perception_args(args.perception, args.team, args.fire)
    except ValueError as exc:
        log.error("%s", exc)
        return 2
    key = None
    if args.signing_key:
        try:
            key = load_signing_key(args.signing_key)
        except (OSError, ValueError) as exc:
            log.error("--signing-key: %s", exc)
            return 2
    cfg = RunConfig(
        mission=mission, drone_id=args.drone, connect=args.connect, backend=args.backend,
        perception_url=perception_url, sensors=sensors,
        log_dir=Path(args.log) if args.log else None,
        signing_key=key, ready_wait_s=float(args.ready_wait_s),
        **({} if args.vehicle_wait_s is None else {"vehicle_wait_s": args.vehicle_wait_s}),
    )
    try:
        return asyncio.run(Companion(cfg).run())
    except KeyboardInterrupt:
        return EXIT_SIGNAL
    finally:
        logging.shutdown()


def _doctor(args: argparse.Namespace) -> int:
    """`companion doctor`: the preflight table; 0 all passed, 1 a check failed, 2 bad input."""
    import asyncio

    from companion.doctor import DoctorConfig, run_doctor
    from companion.mission import MissionError, load
    from companion.wire.codec import load_signing_key

    mission = None
    try:
        if args.mission is not None:
            mission = load(args.mission)
            if args.drone is None:
                args.drone = mission.drones[0].id
            mission.drone(args.drone)
        elif args.drone is not None:
            raise ValueError("--drone needs --mission")
        url, sensors = perception_args(args.perception, args.team, args.fire)
        key = load_signing_key(args.signing_key) if args.signing_key else None
    except (MissionError, KeyError, ValueError, OSError) as exc:
        print(f"companion doctor: {exc}", file=sys.stderr)
        return 2
    if url is not None and args.drone is None:
        print("companion doctor: checking a datagram feed needs --mission", file=sys.stderr)
        return 2
    cfg = DoctorConfig(mission=mission, drone_id=args.drone, sensors=sensors,
                       datagram_url=url, signing=key is not None, window_s=args.window_s,
                       vehicle_wait_s=args.vehicle_wait_s)
    try:
        return asyncio.run(run_doctor(args.connect, cfg, key))
    except OSError as exc:
        print(f"companion doctor: {exc}", file=sys.stderr)
        return 1


def perception_args(values: list[str] | None, team: str | None, fire: str | None
                    ) -> tuple[str | None, Any]:
    """``--perception`` (repeatable: ``sensors`` and/or one UDP URL), ``--team``, ``--fire``
    -> (the datagram URL or None, the SensorsConfig or None); ValueError names the problem."""
    from companion.sources.compose import SensorsConfig

    values = values or []
    urls = [v for v in values if v != "sensors"]
    if len(urls) > 1:
        raise ValueError(f"--perception: one datagram URL at most, got {urls}")
    if "sensors" not in values:
        if team is not None or fire is not None:
            raise ValueError("--team and --fire need --perception sensors")
        return (urls[0] if urls else None), None
    if fire is None and not urls:
        raise ValueError("--perception sensors needs a fire front: --fire FILE (GeoJSON), "
                         "or a datagram feed as well (--perception udpin:...)")
    if fire is not None and not Path(fire).is_file():
        raise ValueError(f"--fire: no such file {fire!r}")
    return (urls[0] if urls else None), SensorsConfig(
        team_url=team, fire_path=None if fire is None else Path(fire), datagram=bool(urls))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="companion",
        description="Onboard planner for a drone team monitoring a fire front.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    check = sub.add_parser(
        "check",
        help="validate a mission file",
        description="Validate a mission file: exit 0 with a one-line summary, 2 on an error.",
    )
    check.add_argument("mission", metavar="MISSION", help="mission file (TOML)")
    check.set_defaults(handler=_check)

    run = sub.add_parser(
        "run",
        help="fly one drone of a mission",
        description="Fly one drone of a mission through its autopilot.",
    )
    run.add_argument("mission", metavar="MISSION", help="mission file (TOML)")
    run.add_argument("--drone", required=True, metavar="ID", help="drone id in the mission")
    run.add_argument(
        "--connect",
        required=True,
        metavar="URL",
        help="autopilot connection (mavutil URL: udpin:0.0.0.0:14540, tcp:127.0.0.1:5760, "
        "/dev/ttyAMA0,921600)",
    )
    run.add_argument(
        "--backend",
        choices=("pymavlink", "mavsdk"),
        default="pymavlink",
        help="how setpoints reach the autopilot (default: pymavlink)",
    )
    run.add_argument(
        "--perception", metavar="URL", action="append", default=None,
        help="perception: a datagram feed to listen on (udpin:HOST:PORT), and/or 'sensors' "
        "(the vehicle's own sensors, the team link, the fire file); repeat to combine",
    )
    run.add_argument(
        "--team", metavar="URL", default=None,
        help="with --perception sensors: the team link carrying the other drones' "
        "GLOBAL_POSITION_INT (mavutil URL; may be the --connect URL itself)",
    )
    run.add_argument(
        "--fire", metavar="FILE", default=None,
        help="with --perception sensors: the fire perimeter (GeoJSON, WGS84), re-read "
        "when it changes",
    )
    run.add_argument("--log", metavar="DIR", default=None, help="mission log folder")
    run.add_argument(
        "--signing-key", metavar="FILE", default=None,
        help="MAVLink 2 signing key file (32 raw bytes or 64 hex digits); pymavlink back end",
    )
    run.add_argument(
        "--vehicle-wait-s", metavar="S", type=float, default=None,
        help="how long to wait for the autopilot's first HEARTBEAT (default: bring-up's, 30 s)",
    )
    run.add_argument(
        "--ready-wait-s", metavar="S", type=float, default=180.0,
        help="from its first HEARTBEAT, how long a cold autopilot may take to have a position "
        "and accept arming (default 180; ArduPilot SITL takes about 40)",
    )
    run.set_defaults(handler=_run)

    doctor = sub.add_parser(
        "doctor",
        help="preflight check of a vehicle link",
        description="Connect to the autopilot, check what the companion needs (heartbeat, "
        "firmware, offboard/guided and fence parameters, origin, position streams, signing, "
        "perception sources) and print a pass/fail table: exit 0 all passed, 1 a check "
        "failed, 2 bad input.",
    )
    doctor.add_argument("--connect", required=True, metavar="URL", help="autopilot connection")
    doctor.add_argument("--mission", metavar="FILE", default=None,
                        help="mission file: its fence, rates and drones are checked against")
    doctor.add_argument("--drone", metavar="ID", default=None,
                        help="drone id in the mission (default: the first)")
    doctor.add_argument("--perception", metavar="URL", action="append", default=None,
                        help="perception sources to check, as for run")
    doctor.add_argument("--team", metavar="URL", default=None, help="team link, as for run")
    doctor.add_argument("--fire", metavar="FILE", default=None, help="fire perimeter, as for run")
    doctor.add_argument("--signing-key", metavar="FILE", default=None,
                        help="MAVLink 2 signing key file")
    doctor.add_argument("--window-s", metavar="S", type=float, default=5.0,
                        help="how long rates are measured (default 5)")
    doctor.add_argument("--vehicle-wait-s", metavar="S", type=float, default=15.0,
                        help="how long to wait for the autopilot's first HEARTBEAT")
    doctor.set_defaults(handler=_doctor)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    handler = args.handler
    code: int = handler(args)
    return code


if __name__ == "__main__":
    sys.exit(main())
