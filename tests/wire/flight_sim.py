"""A whole companion flown against the real mock vehicle, in sim time, in memory.

Companion side: the very core the onboard process pumps (`companion.onboard.Onboard`: the
`Link`, the pymavlink back end's `Bringup`, the `Flight` and its `Pilot`), its codec, its
setpoint stream at `setpoint_rate_hz` and noise-free perception at `perceive_hz`. Vehicle
side: `tests.wire.mock_pair.MockAutopilot` (the mock's sans-I/O endpoint over a PX4 or
ArduPilot `Vehicle`). One simulated clock; no sockets, no event loop, no wall time: a stall of
the test machine cannot look like a protocol failure, and a minute of flight takes well under
a second.

The pipe between them can be a bad radio link, as tools.fleet's ``--loss`` and
``--delay-ms``: ``loss`` drops each frame, either way, with that probability (seeded: a run
is repeatable), and ``delay_s`` delivers each one that much later. ``restart()`` is a
companion SIGKILLed and started again: a new core (link, bring-up, flight) on the same
vehicle, which flew on meanwhile.
"""

from __future__ import annotations

import random
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from companion.backends import Wire
from companion.backends.mavlink_direct import MavlinkDirect
from companion.core.geometry import FloatArray
from companion.flight import CancelBringup, CommandEnd, Decided, Exit, Flight, Phase, Record
from companion.frames import PositionNed
from companion.mission import Mission
from companion.onboard import Onboard
from companion.perception import datagram
from companion.wire import link as L
from companion.wire.codec import Codec
from tests.wire.mock_pair import MockAutopilot


class _Hooks:
    """The back end's hooks, with the end command's answer seen on the way (the async app
    awaits it; here the sim reports it to the flight)."""

    def __init__(self, sim: FlightSim) -> None:
        self.sim = sim

    def on_frame(self, msg: Any) -> None:
        self.sim.backend.on_frame(msg)

    def on_event(self, event: L.Event, now_s: float) -> None:
        self.sim.backend.on_event(event, now_s)
        if isinstance(event, L.CommandAcked | L.CommandFailed):
            self.sim.answered(event, now_s)

    def tick(self, now_s: float) -> None:
        self.sim.backend.tick(now_s)

    def next_deadline_s(self) -> float | None:
        return self.sim.backend.next_deadline_s()


class FlightSim:
    def __init__(self, mission: Mission, autopilot: L.Autopilot, *, drone: int = 0,
                 perceive_hz: float | None = 10.0, loss: float = 0.0, delay_s: float = 0.0,
                 seed: int = 0, obstacles_at: Callable[[float], FloatArray] | None = None,
                 **vehicle_kw: Any) -> None:
        self.mission = mission
        d = mission.drones[drone]
        self.drone = drone
        self.ap = MockAutopilot.of(autopilot, system_id=d.system_id, start_north_m=d.start[0],
                                   start_east_m=d.start[1], **vehicle_kw)
        self.delay_s = delay_s
        self._to_vehicle: deque[tuple[float, bytes]] = deque()
        self._to_companion: deque[tuple[float, bytes]] = deque()
        if loss > 0.0:
            up, down = random.Random(seed), random.Random(seed + 1_000_003)
            self.ap.lose_to_vehicle = lambda _msg: up.random() < loss
            self.ap.lose_to_companion = lambda _msg: down.random() < loss
        self.now_s = 0.0
        self.perceive_hz = perceive_hz
        #: Where the world's obstacles are at a time (default: the mission's, still).
        self.obstacles_at = obstacles_at or (lambda _now: np.asarray(
            mission.obstacles.points, dtype=np.float64).reshape(-1, 2))
        self.perceive = True  # False: perception stops (a stalled camera pipeline)
        self.alive = True  # False: the core is no longer pumped (a hung companion)
        self.dead = False  # True: the companion was killed (`kill`, `restart`)
        self.records: list[Record] = []
        self.decisions: list[Any] = []
        self.setpoints: list[tuple[float, PositionNed]] = []
        self.top_altitude_m = 0.0
        self._seq = 0
        self.runs = 0
        self._start_companion()

    def _start_companion(self) -> None:
        """A companion process's core, started afresh (its first run, or a restart)."""
        m = self.mission
        d = m.drones[self.drone]
        co = m.companion
        self.runs += 1
        # As the app's: only what the link reads is decoded (the rest are RawFrames).
        self.codec = Codec(d.system_id, co.component_id, decode_ids=L.HANDLED_MESSAGE_IDS)
        self.link = L.Link(L.LinkConfig(
            own_system_id=d.system_id, own_component_id=co.component_id,
            vehicle_system_id=d.system_id, link_timeout_s=co.link_timeout_s))
        self.flight = Flight(m, d.id, self.link)
        wire = Wire(link=self.link, now_s=lambda: self.now_s, send=self.send,
                    send_frame=self.send_frame, wake=lambda: None,
                    commanding=lambda: self.flight.commanding,
                    launch_hold=self.flight.launch_blocker)
        self.backend = MavlinkDirect(wire, m.altitude_m, m.origin is not None,
                                     abort_after_s=co.abort_after_s)
        self.core = Onboard(self.link, self.flight, _Hooks(self))
        self.exit_code: int | None = None
        self._next_setpoint_s = self.now_s
        self._next_percept_s = self.now_s
        self._bringup_reported = False
        self._end_token: int | None = None

    def kill(self) -> None:
        """SIGKILL: the companion stops at once; nothing more from it (frames already on
        the way still arrive)."""
        self.dead = True

    def restart(self) -> None:
        """The killed companion started again (a supervisor): a fresh core; in `records` a
        "restart" marker separates the runs (`run_records` splits them)."""
        self.records.append(Record("restart", self.now_s, {"run": self.runs + 1}))
        self._start_companion()
        self.dead = False

    # ---------------------------------------------------------------- the wire
    def send(self, msg: Any) -> None:
        self.send_frame(self.codec.encode(msg))

    def send_frame(self, frame: bytes) -> None:
        if self.delay_s > 0.0:
            self._to_vehicle.append((self.now_s + self.delay_s, frame))
        else:
            self.ap.receive_bytes(frame, self.now_s)

    def answered(self, event: L.CommandAcked | L.CommandFailed, now_s: float) -> None:
        if event.token != self._end_token:
            return
        self._end_token = None
        if isinstance(event, L.CommandAcked):
            self.flight.end_accepted(now_s)
        else:
            self.flight.end_refused(event.reason, now_s)

    # ---------------------------------------------------------------- time
    def step(self, dt_s: float = 0.02) -> None:
        self.now_s = now = round(self.now_s + dt_s, 9)
        while self._to_vehicle and self._to_vehicle[0][0] <= now + 1e-9:
            self.ap.receive_bytes(self._to_vehicle.popleft()[1], now)
        data = self.ap.step(now)
        if self.delay_s > 0.0:
            self._to_companion.append((now + self.delay_s, data))
            data = b""
            while self._to_companion and self._to_companion[0][0] <= now + 1e-9:
                data += self._to_companion.popleft()[1]
        if self.dead:
            self.top_altitude_m = max(self.top_altitude_m, -self.ap.down_m)
            return  # a killed companion reads nothing
        for msg in self.codec.feed(data):
            self.core.receive(msg, now)
        self.top_altitude_m = max(self.top_altitude_m, -self.ap.down_m)
        if not self.alive:
            return
        if self.perceive and self.perceive_hz and now >= self._next_percept_s - 1e-9:
            self._next_percept_s = now + 1.0 / self.perceive_hz
            self._perceive(now)
        self._pump(now)
        if now >= self._next_setpoint_s - 1e-9:
            self._next_setpoint_s = now + 1.0 / self.mission.companion.setpoint_rate_hz
            target = self.flight.setpoint(now, self.backend.bringup_target())
            if target is not None and self.flight.commanding:
                msg = self.backend.setpoint_message(target, now)
                if msg is not None:
                    self.send(msg)
                    self.setpoints.append((now, target))
                if self.flight.phase is Phase.BRINGUP:
                    self._pump(now)  # as the app: bring-up counts its stream

    def run(self, duration_s: float, dt_s: float = 0.02) -> None:
        end = self.now_s + duration_s
        while self.now_s < end - 1e-9 and self.exit_code is None:
            self.step(dt_s)

    def run_until(self, done: Any, limit_s: float, what: str, dt_s: float = 0.02) -> None:
        end = self.now_s + limit_s
        while not done():
            assert self.now_s < end, f"{what}: not within {limit_s:g} s of sim time"
            assert self.exit_code is None or done(), f"{what}: exited {self.exit_code} first"
            self.step(dt_s)

    def signal(self, name: str = "SIGTERM") -> None:
        self.flight.on_signal(name, self.now_s)
        self._pump(self.now_s)

    # ---------------------------------------------------------------- internals
    def _perceive(self, now: float) -> None:
        m = self.mission
        obstacles = self.obstacles_at(now)
        rings = [np.asarray(r) for r in m.fire.rings]
        self._seq += 1
        self.flight.on_datagram(datagram(self.flight.drone_id, self._seq, now, obstacles, [],
                                         rings), now)

    def _pump(self, now: float) -> None:
        for msg in self.core.pump(now):
            self.send(msg)
        if not self._bringup_reported:
            result = self.backend.bringup_result()
            if result is not None:
                self._bringup_reported = True
                if isinstance(result, PositionNed):
                    self.flight.bringup_done(result, now, self.backend.resumed)
                else:
                    self.flight.bringup_failed(result, now)
                for msg in self.core.pump(now):
                    self.send(msg)
        for effect in self.flight.effects():
            if isinstance(effect, Record):
                self.records.append(effect)
            elif isinstance(effect, Decided):
                self.decisions.append(effect.decision)
            elif isinstance(effect, CommandEnd):
                self._end_token, _ = self.backend.end_command(effect.action, now)
                for msg in self.link.poll(now):
                    self.send(msg)
            elif isinstance(effect, CancelBringup):
                self._bringup_reported = True  # the flight ignores a late result anyway
            elif isinstance(effect, Exit):
                self.exit_code = effect.code
        # The app sleeps until this deadline: one still in the past after a pump would make
        # it spin (a deadline must name work that the next pump does).
        deadline = self.core.next_deadline_s()
        assert deadline is None or deadline > now, (
            f"deadline {deadline} not after the pump at {now} ({self.flight.phase.value}, "
            f"bring-up {self.backend.bringup.state.value}; link {self.link.next_deadline_s()}, "
            f"heartbeat {self.link.next_heartbeat_s()}, bring-up "
            f"{self.backend.next_deadline_s()}, flight {self.flight.next_deadline_s()})")

    # ---------------------------------------------------------------- what happened
    def run_records(self) -> list[list[Record]]:
        """The records of each companion run, in order."""
        runs: list[list[Record]] = [[]]
        for r in self.records:
            if r.kind == "restart":
                runs.append([])
            else:
                runs[-1].append(r)
        return runs

    def ends(self) -> list[dict[str, Any]]:
        return [r.fields for r in self.records if r.kind == "end"]

    def events(self, kind: str | None = None) -> list[dict[str, Any]]:
        return [r.fields for r in self.records
                if r.kind == "event" and (kind is None or r.fields.get("kind") == kind)]
