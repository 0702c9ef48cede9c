"""The team link: every vehicle's GLOBAL_POSITION_INT and HEARTBEAT, relayed to every other.

What a mesh radio or mavlink-router gives a real team: each companion hears the other
vehicles' own telemetry, with their system ids, on one more MAVLink link (``--team URL``).
``TeamRelay`` is sans-I/O: ``poll(now_s)`` builds, for every vehicle, its GLOBAL_POSITION_INT
(``GPI_RATE_HZ``) and HEARTBEAT (1 Hz) exactly as its own link carries them
(``messages.global_position_int``, ``messages.heartbeat``: nothing before its GPS and origin),
packs each once with the vehicle's own team-link codec (its own sequence numbers, signed when
the fleet signs), and returns the (destination drone index, frame bytes) due: every other
drone (a radio does not echo a vehicle's frames back to it). Each delivery goes through a
``faults.FaultModel`` of the fleet's faults (loss, corruption, delay, reorder, silent
windows) with its own seed, so the vehicle links' draws stay as they were; a delayed frame
is held and comes out of a later ``poll``. ``next_deadline_s()`` says when.
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Sequence
from dataclasses import dataclass

from sim_vehicle import messages
from sim_vehicle.codec import VehicleCodec
from sim_vehicle.endpoint import Counters
from sim_vehicle.faults import NO_FAULTS, FaultModel, Faults
from sim_vehicle.sensors import next_due_s
from sim_vehicle.vehicle import Vehicle

GPI_RATE_HZ = 5.0  # a telemetry radio's position rate (ArduPilot's SR_POSITION default is 2-5)
HEARTBEAT_RATE_HZ = 1.0


@dataclass(slots=True)
class TeamCounters:
    sent: int = 0  # frames handed out for sending
    dropped: int = 0  # lost on the link (loss or a silent window)
    corrupted: int = 0
    delayed: int = 0


class TeamRelay:
    def __init__(self, vehicles: Sequence[Vehicle], faults: Faults = NO_FAULTS, seed: int = 0,
                 signing_key: bytes | None = None, signing_timestamp_10us: int = 0) -> None:
        self.vehicles = list(vehicles)
        self.faults = FaultModel(faults, seed)
        self.codecs = [VehicleCodec(v.system_id, Counters(), signing_key=signing_key,
                                    link_id=200 + i,
                                    signing_timestamp_10us=signing_timestamp_10us)
                       for i, v in enumerate(self.vehicles)]
        self.streams = [(messages.global_position_int, 1.0 / GPI_RATE_HZ),
                        (messages.heartbeat, 1.0 / HEARTBEAT_RATE_HZ)]
        self.next_s = [0.0] * len(self.streams)
        self.counters = TeamCounters()
        self._held: list[tuple[float, int, int, bytes]] = []  # (due_s, seq, dest, data)
        self._seq = itertools.count()

    def next_deadline_s(self) -> float:
        due = min(self.next_s)
        return min(due, self._held[0][0]) if self._held else due

    def poll(self, now_s: float) -> list[tuple[int, bytes]]:
        out: list[tuple[int, bytes]] = []
        while self._held and self._held[0][0] <= now_s:
            _, _, dest, data = heapq.heappop(self._held)
            out.append((dest, data))
        n = len(self.vehicles)
        for k, (build, period_s) in enumerate(self.streams):
            if now_s < self.next_s[k]:
                continue
            self.next_s[k] = next_due_s(self.next_s[k], period_s, now_s)
            for j, v in enumerate(self.vehicles):
                msg = build(v, now_s, 0.0)
                if msg is None:
                    continue
                frame = self.codecs[j].pack(msg)
                if frame is None:
                    continue
                for i in range(n):
                    if i != j:
                        self._deliver(i, frame, now_s, out)
        return out

    def _deliver(self, dest: int, data: bytes, now_s: float,
                 out: list[tuple[int, bytes]]) -> None:
        c = self.counters
        if self.faults.clean:
            c.sent += 1
            out.append((dest, data))
            return
        d = self.faults.deliver(data, now_s)
        if d is None:
            c.dropped += 1
            return
        c.sent += 1
        c.corrupted += d.corrupted
        if d.delay_s > 0.0:
            c.delayed += 1
            heapq.heappush(self._held, (now_s + d.delay_s, next(self._seq), dest, d.data))
        else:
            out.append((dest, d.data))
