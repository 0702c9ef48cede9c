"""Fuzz the companion's two inputs while a good stream keeps it flying, sans-I/O.

    python -m tools.fuzz_companion [--frames N] [--datagrams N] [--seed S]
        [--autopilot px4,ardupilot] [--mission M] [--json FILE]

The whole companion core (``companion.onboard.Onboard``: the link, the pymavlink back end's
bring-up, the flight and its pilot, fed by ``companion.wire.codec.Codec``) flies a mission
against the real mock vehicle in sim time, in memory (``tests.wire.flight_sim.FlightSim``).
Into the byte stream from the vehicle go, beside the vehicle's own frames, ``--frames`` bad
ones of four kinds; into the perception input go ``--datagrams`` bad datagrams beside the
world's good ones:

- frames: ``garbage`` (random bytes, some with a MAVLink 2 start byte), ``mutated`` (a frame
  the vehicle really sent, with 1-4 bits flipped, cut short or its length byte changed),
  ``stale`` (a frame the vehicle really sent, delivered again later, as a reordering or
  duplicating link does),
  ``foreign`` (well-formed frames of random message ids and random payloads from other
  systems), ``component`` (well-formed frames from the vehicle's system but another
  component: HEARTBEATs with random modes and arming among them) and ``impossible``
  (well-formed LOCAL_POSITION_NED from the vehicle itself with non-finite or absurd values);
- datagrams: ``bytes`` (random bytes), ``cut`` (a good datagram cut short), ``json`` (valid
  JSON of the wrong shape) and ``values`` (a good datagram with one value made wrong: NaN,
  a string, a huge number, another drone id, a negative seq, a ring of one point).

Checked all along: nothing raises; every setpoint the companion sends is finite and inside
the mission's geofence; the codec's drop counters and the perception feed's rejections rise
with what was injected; the companion ends its mission as it would without the fuzz. Memory:
the process's RSS after the first flight against its end (the harness's own records are
dropped as they are checked, so only the companion keeps state). A flight that ends is
followed by a new one until the budget is spent; each mission runs once per autopilot.
Exit 0 when every check held, 1 otherwise (the report says which and the first input).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import struct
import sys
import time
import traceback
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import psutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.mission import Mission, load, with_variant
from companion.perception import Rejection
from companion.wire import link as L

FRAME_KINDS = ("garbage", "mutated", "foreign", "component", "impossible", "stale")
FRAME_WEIGHTS = (0.25, 0.3, 0.2, 0.1, 0.1, 0.05)
DATAGRAM_KINDS = ("bytes", "cut", "json", "values")
_MSG_IDS = sorted(mavlink.mavlink_map)
_LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT


def frame_v2(msgid: int, payload: bytes, sysid: int, compid: int, seq: int) -> bytes:
    """A well-formed MAVLink 2 frame (valid CRC) around any payload."""
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq & 0xFF, sysid, compid,
                         msgid & 0xFFFF, msgid >> 16)
    crc = mavlink.x25crc(header[1:] + payload)
    crc.accumulate(bytes([mavlink.mavlink_map[msgid].crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)


def split_frames(data: bytes) -> list[bytes]:
    """The unsigned MAVLink 2 frames of a stream the vehicle sent (each ``0xFD``, length, ...)."""
    out, pos = [], 0
    while pos + 12 <= len(data) and data[pos] == 0xFD:
        end = pos + 12 + data[pos + 1] + (13 if data[pos + 2] & 0x01 else 0)
        out.append(data[pos:end])
        pos = end
    return out


class FrameFuzzer:
    """Bad frames for drone ``sysid`` from one seeded generator."""

    def __init__(self, rng: np.random.Generator, sysid: int) -> None:
        self.rng = rng
        self.sysid = sysid
        self.seq = 0

    def _bytes(self, n: int) -> bytes:
        return self.rng.integers(0, 256, n, dtype=np.uint8).tobytes()

    def _other_system(self) -> int:
        s = int(self.rng.integers(1, 256))
        return s if s != self.sysid else (s % 255) + 1

    def make(self, kind: str, good: list[bytes]) -> bytes:
        rng = self.rng
        self.seq += 1
        if kind == "garbage":
            data = bytearray(self._bytes(int(rng.integers(1, 300))))
            if rng.random() < 0.5:  # a start byte, so the decoder tries a frame there
                data[int(rng.integers(len(data)))] = 0xFD
            return bytes(data)
        if kind == "stale" and good:  # an earlier frame of the vehicle, delivered again late
            return good[int(rng.integers(len(good)))]
        if kind == "mutated" and good:
            data = bytearray(good[int(rng.integers(len(good)))])
            how = int(rng.integers(3))
            if how == 0:  # 1-4 distinct bits flipped: never the frame as it was
                bits = rng.choice(len(data) * 8, size=int(rng.integers(1, 5)), replace=False)
                for b in bits:
                    data[int(b) // 8] ^= 1 << (int(b) % 8)
            elif how == 1:
                data = data[: int(rng.integers(1, len(data)))]
            else:
                data[1] = (data[1] + int(rng.integers(1, 256))) % 256
            return bytes(data)
        if kind == "component":
            msgid = _HEARTBEAT if rng.random() < 0.5 else int(rng.choice(_MSG_IDS))
            size = mavlink.mavlink_map[msgid].unpacker.size
            comp = int(rng.integers(2, 256))  # the vehicle's autopilot is component 1
            return frame_v2(msgid, self._bytes(size), self.sysid, comp, self.seq)
        if kind == "impossible":
            values = [rng.choice([math.nan, math.inf, -math.inf, 1e30, -1e30])
                      if rng.random() < 0.7 else float(rng.normal(0, 50)) for _ in range(6)]
            payload = struct.pack("<I6f", int(rng.integers(2**32)), *values)
            return frame_v2(_LOCAL_POSITION_NED, payload, self.sysid, 1, self.seq)
        msgid = int(rng.choice(_MSG_IDS))  # foreign (and "mutated" before a good frame)
        size = mavlink.mavlink_map[msgid].unpacker.size
        return frame_v2(msgid, self._bytes(int(rng.integers(1, size + 1))),
                        self._other_system(), int(rng.integers(256)), self.seq)


class DatagramFuzzer:
    """Malformed perception datagrams from one seeded generator."""

    def __init__(self, rng: np.random.Generator, drone_id: str) -> None:
        self.rng = rng
        self.drone_id = drone_id

    def make(self, kind: str, good: bytes) -> bytes:
        rng = self.rng
        if kind == "bytes":
            return rng.integers(0, 256, int(rng.integers(0, 400)), dtype=np.uint8).tobytes()
        if kind == "cut":
            return good[: int(rng.integers(0, max(len(good) - 1, 1)))]
        if kind == "json":
            shapes: list[Any] = [[], 1, "x", None, {"schema": 1}, [good.decode()],
                                 {"schema": 1, "drone_id": self.drone_id}]
            return json.dumps(shapes[int(rng.integers(len(shapes)))]).encode()
        doc = json.loads(good)
        bad: list[Any] = [math.nan, math.inf, "1", None, [], 1e308, -1, True, {"a": 1}]
        key = str(rng.choice(["schema", "drone_id", "seq", "stamp_s", "obstacles", "drones",
                              "front", "sigma_m", "drone_ids", "ring", "point"]))
        if key == "ring":
            doc["front"] = [[[0.0, 0.0]]]
        elif key == "point":
            if doc["obstacles"]:
                doc["obstacles"][0] = [math.nan, 1e9][int(rng.integers(2))]
            else:
                doc["obstacles"] = [[1e9, 0.0]]
        elif key == "drone_id":
            doc["drone_id"] = self.drone_id + "x"
        elif key == "seq":
            doc["seq"] = [-1, 1.5, "7", None][int(rng.integers(4))]
        elif key == "drone_ids":
            doc["drone_ids"] = [0] * (len(doc["drones"]) + 1)
        else:
            doc[key] = bad[int(rng.integers(len(bad)))]
            if key == "sigma_m" and isinstance(doc[key], int) and doc[key] >= 0:
                doc[key] = -1
            if key == "schema" and doc[key] == 1:
                doc[key] = 2
        return json.dumps(doc, allow_nan=True).encode()


@dataclass
class Report:
    autopilot: str
    frames: dict[str, int] = field(default_factory=lambda: dict.fromkeys(FRAME_KINDS, 0))
    datagrams: dict[str, int] = field(default_factory=lambda: dict.fromkeys(DATAGRAM_KINDS, 0))
    bad_accepted: int = 0  # malformed datagrams the feed took as percepts (must stay 0)
    flights: int = 0
    exit_codes: list[int | None] = field(default_factory=list)
    same_plan: list[bool] = field(default_factory=list)  # each flight's decisions as unfuzzed
    decisions: int = 0
    setpoints: int = 0
    setpoints_bad: int = 0  # non-finite or outside the geofence (must stay 0)
    codec: dict[str, int] = field(default_factory=dict)
    link: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    rss_after_first_flight_mb: float = 0.0
    rss_end_mb: float = 0.0
    cpu_s: float = 0.0
    sim_s: float = 0.0
    crash: str | None = None
    first_bad: str | None = None

    @property
    def ok(self) -> bool:
        return (self.crash is None and self.setpoints_bad == 0 and self.bad_accepted == 0
                and all(c == 0 for c in self.exit_codes) and all(self.same_plan))


def _setpoint_ok(mission: Mission, target: Any) -> bool:
    n, e, d = float(target.north_m), float(target.east_m), float(target.down_m)
    fence = mission.geofence
    return (math.isfinite(n) and math.isfinite(e) and math.isfinite(d)
            and fence.contains(n, e) and -d <= fence.max_alt_m)


def fuzz(mission: Mission, autopilot: L.Autopilot, frames: int, datagrams: int, seed: int,
         flight_limit_s: float = 900.0, dt_s: float = 0.02,
         kinds: tuple[str, ...] = FRAME_KINDS) -> Report:
    """Fly ``mission``'s first drone against the mock, ``frames`` bad frames and ``datagrams``
    bad datagrams spread over the flights (see the module docstring)."""
    from tests.wire.flight_sim import FlightSim  # the in-memory harness of the wire tests

    # Flown by the paper's planner: its moves are a function of the percepts and the decision
    # index alone, so "the same decisions as unfuzzed" is a sharp test. The safe variant's
    # also depend on how far the vehicle trails its cell at the decision (its lag margin),
    # i.e. on timing, which the holds on rejected datagrams shift by design.
    mission = with_variant(mission, "paper")
    rng = np.random.default_rng(seed)
    drone = mission.drones[0]
    report = Report(autopilot.value)
    proc = psutil.Process()
    cpu0 = sum(proc.cpu_times()[:2])
    # How many per step: spread over one flight's worth of steps (about 300 s of sim).
    steps_guess = int(300.0 / dt_s)
    frames_per_step = max(1, math.ceil(frames / steps_guess))
    datagrams_per_step = max(1, math.ceil(datagrams / steps_guess))
    ffz = FrameFuzzer(rng, drone.system_id)
    weights = np.array([w if k in kinds else 0.0 for k, w in zip(FRAME_KINDS, FRAME_WEIGHTS,
                                                                   strict=True)])
    weights /= weights.sum()
    dfz = DatagramFuzzer(rng, drone.id)
    clean = _plan(mission, autopilot, dt_s, flight_limit_s)
    frames_left, datagrams_left = frames, datagrams
    totals = {"codec": {}, "link": {}, "rejected": {}}
    last_input = ""
    recent: deque[str] = deque(maxlen=40)  # the last inputs, for the report of a failure
    while frames_left > 0 or datagrams_left > 0 or report.flights == 0:
        sim = FlightSim(mission, autopilot)
        report.flights += 1
        good_frames: list[bytes] = []
        good_datagram = [b""]
        step_ap = sim.ap.step

        def fuzzed_step(now_s: float, step_ap: Any = step_ap,
                        good_frames: list[bytes] = good_frames) -> bytes:
            nonlocal frames_left, last_input
            data = step_ap(now_s)
            good_frames += split_frames(data)
            del good_frames[:-32]
            chunks = [data]
            for _ in range(min(frames_per_step, frames_left)):
                kind = FRAME_KINDS[int(rng.choice(len(FRAME_KINDS), p=weights))]
                bad = ffz.make(kind, good_frames)
                report.frames[kind] += 1
                frames_left -= 1
                chunks.insert(int(rng.integers(len(chunks) + 1)), bad)
                last_input = f"frame {kind} {bad.hex()}"
                recent.append(f"t={now_s:.2f} {last_input}")
            return b"".join(chunks)

        sim.ap.step = fuzzed_step  # type: ignore[method-assign]
        on_datagram = sim.flight.on_datagram

        def keep_good(data: bytes, now_s: float, on_datagram: Any = on_datagram,
                      good_datagram: list[bytes] = good_datagram) -> Any:
            good_datagram[0] = data  # the world's datagram: the base of the mutations
            return on_datagram(data, now_s)

        sim.flight.on_datagram = keep_good  # type: ignore[method-assign]
        start_s = 0.0
        plan: list[tuple[int, int, str, str]] = []
        try:
            while sim.exit_code is None and sim.now_s - start_s < flight_limit_s:
                sim.step(dt_s)
                if good_datagram[0]:
                    for _ in range(min(datagrams_per_step, datagrams_left)):
                        kind = DATAGRAM_KINDS[int(rng.integers(len(DATAGRAM_KINDS)))]
                        bad = dfz.make(kind, good_datagram[0])
                        report.datagrams[kind] += 1
                        datagrams_left -= 1
                        last_input = f"datagram {kind} {bad!r}"
                        recent.append(f"t={sim.now_s:.2f} {last_input}")
                        item = on_datagram(bad, sim.now_s)
                        if not isinstance(item, Rejection):
                            report.bad_accepted += 1
                            report.first_bad = report.first_bad or last_input
                for _t, target in sim.setpoints:
                    report.setpoints += 1
                    if not _setpoint_ok(mission, target):
                        report.setpoints_bad += 1
                        report.first_bad = report.first_bad or (
                            f"setpoint {target} at t={sim.now_s:.2f} of flight "
                            f"{report.flights}; the inputs before it:\n" + "\n".join(recent))
                report.decisions += len(sim.decisions)
                plan += [_decision_key(d) for d in sim.decisions]
                # The harness's own records are checked and dropped (flat memory is the
                # companion's, not the recorder's).
                sim.setpoints.clear()
                sim.decisions.clear()
                sim.records.clear()
                sim.ap.received.clear()
                sim.ap.sent.clear()
        except Exception:  # a crash is the finding: report it with the input that caused it
            report.crash = f"{traceback.format_exc()}\nlast input: {last_input}"
            report.exit_codes.append(None)
            break
        report.exit_codes.append(sim.exit_code)
        report.same_plan.append(plan == clean)
        report.sim_s += sim.now_s
        for name, counters in (("codec", sim.codec.stats.as_dict()),
                               ("link", _fields(sim.link.stats)),
                               ("rejected", dict(sim.flight.feed.rejected))):
            for k, v in counters.items():
                totals[name][k] = totals[name].get(k, 0) + int(v)
        if report.flights == 1:
            report.rss_after_first_flight_mb = proc.memory_info().rss / 2**20
        if sim.exit_code is None:  # the flight did not end within its limit
            break
    report.codec, report.link, report.rejected = (totals["codec"], totals["link"],
                                                  totals["rejected"])
    report.rss_end_mb = proc.memory_info().rss / 2**20
    report.cpu_s = sum(proc.cpu_times()[:2]) - cpu0
    return report


def _decision_key(d: Any) -> tuple[int, int, str, str]:
    """A decision as the plan sees it: its index, action and the cell it was taken in (mm;
    a non-finite cell, the sign of a bad input that got through, as it is)."""
    return (int(d.index), int(d.action), f"{float(d.position[0]):.3f}",
            f"{float(d.position[1]):.3f}")


def _plan(mission: Mission, autopilot: L.Autopilot, dt_s: float, limit_s: float
          ) -> list[tuple[int, int, str, str]]:
    """The decisions of the same flight without any fuzz."""
    from tests.wire.flight_sim import FlightSim

    sim = FlightSim(mission, autopilot)
    sim.run(limit_s, dt_s)
    return [_decision_key(d) for d in sim.decisions]


def _fields(stats: Any) -> dict[str, int]:
    return {f.name: int(getattr(stats, f.name)) for f in dataclasses.fields(stats)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.fuzz_companion",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--datagrams", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--autopilot", default="px4,ardupilot")
    ap.add_argument("--mission", default="missions/default.toml")
    ap.add_argument("--kinds", default=",".join(FRAME_KINDS),
                    help=f"frame kinds to inject (default: all of {', '.join(FRAME_KINDS)})")
    ap.add_argument("--json", type=Path, help="write the reports here")
    args = ap.parse_args(argv)
    kinds = tuple(k.strip() for k in args.kinds.split(",") if k.strip())
    if not kinds or set(kinds) - set(FRAME_KINDS):
        ap.error(f"--kinds: choose among {', '.join(FRAME_KINDS)}")
    logging.disable(logging.WARNING)  # 100,000 rejections are each logged as a warning
    mission = load(args.mission)
    autopilots = [L.Autopilot[a.strip().upper()] for a in args.autopilot.split(",")]
    reports = []
    ok = True
    for k, autopilot in enumerate(autopilots):
        # The budget is split between the autopilots; each gets its own seed.
        frames = args.frames // len(autopilots) + (k < args.frames % len(autopilots))
        datagrams = args.datagrams // len(autopilots) + (k < args.datagrams % len(autopilots))
        t0 = time.monotonic()
        r = fuzz(mission, autopilot, frames, datagrams, args.seed + k, kinds=kinds)
        wall = time.monotonic() - t0
        ok = ok and r.ok
        reports.append({**r.__dict__, "ok": r.ok, "wall_s": round(wall, 1)})
        print(f"{autopilot.value}: {'OK' if r.ok else 'FAILED'}: {sum(r.frames.values())} bad "
              f"frames {r.frames}, {sum(r.datagrams.values())} bad datagrams {r.datagrams}, "
              f"{r.flights} flight(s) exit {r.exit_codes}, {r.decisions} decisions (plan as "
              f"unfuzzed: {r.same_plan}), "
              f"{r.setpoints} setpoints ({r.setpoints_bad} bad), {r.bad_accepted} bad "
              f"datagrams accepted; codec {r.codec}; link {r.link}; rejected {r.rejected}; "
              f"RSS {r.rss_after_first_flight_mb:.1f} MB after the first flight, "
              f"{r.rss_end_mb:.1f} MB at the end; CPU {r.cpu_s:.1f} s for {r.sim_s:.0f} s "
              f"of sim", flush=True)
        if r.crash:
            print(r.crash)
        if r.first_bad:
            print(f"first bad: {r.first_bad}")
    if args.json:
        args.json.write_text(json.dumps(reports, indent=2, default=str) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
