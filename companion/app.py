"""The onboard companion process: a thin asyncio adapter around the sans-I/O pieces.

    companion run MISSION --drone ID --connect URL [--backend pymavlink|mavsdk]
                  [--perception URL] [--perception sensors [--team URL] [--fire FILE]]
                  [--log DIR] [--signing-key FILE]

The policy (bring-up done or failed, decisions, holds, releases, signals, the end, the exit
code) is `companion.flight.Flight`'s; the link's is `companion.wire.link.Link`'s; bring-up's
is the back end's. This module only moves bytes, runs the tasks and writes the log. Every
input (vehicle bytes, a perception datagram, a signal, a back-end result) and the one timer
end in `_pump`, which pumps the sans-I/O core (`companion.onboard.Onboard`: Link, bring-up,
Flight) and carries out what it asks. Named tasks,
one TaskGroup:

* ``receive``     the vehicle transport; each chunk -> Codec -> tlog -> Link -> pump
* ``perception``  the perception UDP socket -> Flight -> perception.jsonl -> pump (with
                  ``--perception sensors`` as well: -> the sensor sources instead)
* ``team``        with ``--team URL`` (another link than ``--connect``): its messages -> the
                  sensor sources (`companion.sources.team`)
* ``timer``       pumps first, then waits for a fault or the end; the pump at the earliest
                  deadline of Link, heartbeat, bring-up and Flight is a one-shot loop timer
                  (``call_later``), re-armed after every pump and moved earlier when an input
                  moves the deadline; never on a fixed period
* setpoint        re-sends the current target at ``setpoint_rate_hz`` whatever the planner
                  does (the autopilot's offboard/guided rule), from bring-up on; a new
                  decision's target leaves at once, from the pump that made it, and the period
                  restarts from it. With a back end that sends without awaiting (pymavlink)
                  it is a loop timer whose callback sends; with MAVSDK the ``setpoint`` task
* ``bring-up``, ``end``  the back end's bring-up and end command, reported back to Flight

Timer callbacks rather than tasks for what wakes periodically: a task sleeping in
``asyncio.timeout`` takes two loop iterations per wake (the timeout's callback, then the task's
step), and a loop iteration costs the companion computer more than the work in it (measured
with tools.bench_companion; the README's "The companion's idle cost").

Our HEARTBEAT goes out only while the pump reports the planner alive
(`Link.planner_alive`): when the flight logic stops, the autopilot sees the companion go.
An exception in any input path ends the process (logged, logs closed) instead of being lost
in an event-loop callback. The mission log's records are described in docs/mission-log.md.

With ``--perception sensors``, every vehicle message also goes to the sensor sources
(`companion.sources.compose.SensorPerception`); each pump first polls them, and the
observation they compose goes the datagram's way (Flight, perception.jsonl); their
deadlines join the timer's.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import signal
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.backends import Backend, BringupError, CommandError, Wire, make_backend
from companion.core import Action, kernels
from companion.flight import (
    END_TIMEOUT_S,
    EXIT_ERROR,
    CancelBringup,
    CommandEnd,
    Decided,
    Effect,
    Exit,
    Flight,
    FlightConfig,
    Phase,
    Record,
)
from companion.frames import vehicle_origin
from companion.log import PROCESS_LOG_NAME, MissionLog, mission_identity, process_log
from companion.mission import Mission
from companion.onboard import MAV_SEVERITY_NOTICE, MAV_SEVERITY_WARNING, Onboard, StatusTexts
from companion.perception import PerceptionFeed, Rejection
from companion.pilot import Pilot
from companion.sources import obstacles
from companion.sources.compose import (
    SENSOR_MESSAGES,
    SENSOR_STREAMS_HZ,
    SensorPerception,
    SensorsConfig,
    as_flown_on_sensors,
)
from companion.sources.team import TeamLink
from companion.transport import OpenError, UdpTransport, open_transport, parse_url
from companion.wire.bringup import READY_WAIT_S, VEHICLE_WAIT_S
from companion.wire.codec import Codec, Message, SigningConfig, message_ids
from companion.wire.codec import signing_timestamp_10us as _signing_ts
from companion.wire.link import HANDLED_MESSAGE_IDS, Link, LinkConfig

STATUS_PERIOD_S = 1.0  # the status line in companion.log (written when the pump runs)
STALL_FLOOR_S = 0.001  # a deadline that is already past after a pump: never spin on it
#: The mission log is written in batches (companion.log): a write per frame was a system call
#: per frame. While the setpoint stream runs, a batch is flushed within this and one setpoint
#: period of its first record; with nothing written, within twice this (`_log_pending`). A
#: SIGKILL loses at most that much of the log.
LOG_FLUSH_S = 0.2


@dataclass(frozen=True, slots=True)
class RunConfig:
    mission: Mission
    drone_id: str
    connect: str
    backend: str = "pymavlink"
    perception_url: str | None = None
    log_dir: Path | None = None
    signing_key: bytes | None = None
    vehicle_wait_s: float = VEHICLE_WAIT_S
    #: A cold autopilot: from its first HEARTBEAT until it has a position and accepts arming.
    ready_wait_s: float = READY_WAIT_S
    end_timeout_s: float = END_TIMEOUT_S  # after the end command, wait for the disarm
    install_signal_handlers: bool = True
    #: --perception sensors (docs/perception.md "Sensor sources"); None: datagrams only.
    sensors: SensorsConfig | None = None
    log_flush_s: float = LOG_FLUSH_S  # 0: flush every record as it is written


@dataclass(slots=True)
class StreamStats:
    """Setpoint stream timing, for the benchmarks: send times (monotonic s), why sent."""

    sends: deque[tuple[float, bool]] = field(default_factory=lambda: deque(maxlen=100_000))
    # (decision receive time of its percept, first send time of its target)
    latencies_s: list[float] = field(default_factory=list)
    #: The process CPU time from a datagram's receipt to its decision's setpoint, for the
    #: decisions sent from the very callback that received their datagram: what the code
    #: costs on the way, without the time the host did not run the process.
    latencies_cpu_s: list[float] = field(default_factory=list)

    def jitter_s(self, period_s: float, since: int = 0) -> list[float]:
        """|interval - period| over intervals between two periodic (not woken) sends, from
        send number ``since`` on."""
        out = []
        prev: float | None = None
        for t, woken in itertools.islice(self.sends, since, None):
            if prev is not None and not woken:
                out.append(abs((t - prev) - period_s))
            prev = t
        return out


class Companion:
    """One drone's companion process. `run()` flies the mission and returns an exit code."""

    def __init__(self, cfg: RunConfig, clock: Callable[[], float] = time.monotonic) -> None:
        self.cfg = cfg
        self.log = logging.getLogger(f"companion.{cfg.drone_id}")
        self.mission = m = cfg.mission
        self.clock = clock
        drone = m.drone(cfg.drone_id)
        self.drone_index = m.drone_index(cfg.drone_id)
        co = m.companion
        signing = None
        if cfg.signing_key is not None:
            signing = SigningConfig(cfg.signing_key,
                                    initial_timestamp_10us=_signing_ts(time.time()))
        if cfg.backend == "mavsdk" and signing is not None:
            raise ValueError("MAVLink signing is supported with the pymavlink back end only")
        # The companion is a component of its vehicle's system (the MAVLink convention).
        # Only what the link reads is decoded; every other frame is checked and logged only.
        decode = HANDLED_MESSAGE_IDS
        if cfg.sensors is not None:  # and what the sensor sources read
            decode = decode | message_ids(SENSOR_MESSAGES)
        self.codec = Codec(drone.system_id, co.component_id, signing=signing,
                           decode_ids=decode)
        self.link = Link(LinkConfig(
            own_system_id=drone.system_id, own_component_id=co.component_id,
            vehicle_system_id=drone.system_id, link_timeout_s=co.link_timeout_s,
        ))
        if cfg.sensors is not None:  # the planner's noise model on sensors (one home there)
            m = as_flown_on_sensors(m)
        self.flight = Flight(m, cfg.drone_id, self.link,
                             FlightConfig(end_timeout_s=cfg.end_timeout_s), self.log)
        wire = Wire(link=self.link, now_s=self.clock, send=self._send, send_frame=self._send_frame,
                    wake=self._arm_timer, commanding=lambda: self.flight.commanding,
                    launch_hold=self.flight.launch_blocker, log=self.log)
        self.backend: Backend = make_backend(cfg.backend, wire, m.altitude_m,
                                             m.origin is not None, cfg.vehicle_wait_s,
                                             cfg.ready_wait_s, m.companion.abort_after_s,
                                             SENSOR_STREAMS_HZ if cfg.sensors else None)
        self.status_texts = StatusTexts(f"{cfg.drone_id}: ")
        self.core = Onboard(self.link, self.flight, self.backend, self.status_texts)
        self.sensors: SensorPerception | None = None
        self._team: TeamLink | None = None
        if cfg.sensors is not None:
            v = self.link.vehicle
            self.sensors = SensorPerception(
                m, cfg.drone_id, cfg.sensors,
                origin=lambda: vehicle_origin(v.origin, v.home, v.home_ned),
                area=lambda: self.flight.feed.area)
        self.mlog: MissionLog | None = None
        self.stats = StreamStats()
        self.exit_code: int | None = None
        self._transport: Any = None
        self._perception_transport: Any = None
        self._stop = asyncio.Event()
        self._timer_wake = asyncio.Event()  # a fault, or the end: the timer task's business
        self._setpoint_wake = asyncio.Event()  # the setpoint task's (MAVSDK)
        self._loop: asyncio.AbstractEventLoop | None = None
        # The one-shot pump at the earliest deadline, and when it is due.
        self._timer: asyncio.TimerHandle | None = None
        self._timer_at_s: float | None = None
        # The setpoint stream's next send (a back end that sends now), and when it is due.
        self._setpoint_timer: asyncio.TimerHandle | None = None
        self._next_setpoint_s = 0.0
        self._log_timer: asyncio.TimerHandle | None = None  # the log batch's backstop
        self._decided: list[Decided] = []  # logged at the end of the pump that decided them
        self._on_timer = self._guarded(self._timer_fired)
        self._on_setpoint_timer = self._guarded(self._setpoint_fired)
        self._fault: BaseException | None = None
        self._tg: asyncio.TaskGroup | None = None
        self._bringup: asyncio.Task[None] | None = None
        self._actions: set[asyncio.Task[None]] = set()  # bring-up, end: cancelled at exit
        self._pending_latency: float | None = None
        self._datagram_cpu_s: float | None = None  # process time at the datagram's receipt
        self._next_status_s = 0.0
        self._identity = mission_identity(m.path)

    # ------------------------------------------------------------------ views for tests
    @property
    def pilot(self) -> Pilot | None:
        return self.flight.pilot

    @property
    def feed(self) -> PerceptionFeed:
        return self.flight.feed

    @property
    def perception_address(self) -> tuple[str, int] | None:
        t = self._perception_transport
        return None if t is None else t.local_address

    # ------------------------------------------------------------------ output
    def _send(self, msg: Message) -> None:
        self._send_frame(self.codec.encode(msg))

    def _send_frame(self, frame: bytes) -> None:
        if self.mlog is not None:
            self.mlog.frame(frame)
        if self._transport is not None:
            self._transport.write(frame)

    # ------------------------------------------------------------------ inputs
    def _guarded(self, fn: Callable[..., None]) -> Callable[..., None]:
        """An input callback whose exception ends the process rather than the event loop's
        log (a datagram callback's exception would otherwise be swallowed)."""
        def run(*args: Any) -> None:
            try:
                fn(*args)
            except Exception as exc:
                if self._fault is None:
                    self._fault = exc
                self._timer_wake.set()
        return run

    def _on_data(self, data: bytes) -> None:
        now = self.clock()
        due = False
        for msg in self.codec.feed(data):
            if self.mlog is not None:
                self.mlog.frame(msg.get_msgbuf())
            due = self.core.receive(msg, now) or due
            if self.sensors is not None:
                self.sensors.receive(msg, now)
        if due:
            self._pump(now)
            self._arm_timer(STALL_FLOOR_S)

    def _on_perception(self, data: bytes) -> None:
        now = self.clock()
        if self.sensors is not None:  # sensors and datagrams: the datagram is one source
            got = self.sensors.on_datagram(data, now)
            if isinstance(got, Rejection) and self.mlog is not None:
                self.mlog.decision({"record": "event", "kind": "source", "time_s": now,
                                    "source": "datagram", "what": "rejected",
                                    "detail": f"{got.reason}: {got.detail}"})
            self._pump(now)
            self._arm_timer(STALL_FLOOR_S)
            return
        self._datagram_cpu_s = time.process_time()
        item = self.flight.on_datagram(data, now)
        try:
            self._pump(now)  # a decision on it sends its setpoint first: then the log
        finally:
            self._datagram_cpu_s = None
            if self.mlog is not None:
                self.mlog.datagram(data, self.feed.last_document, now, (item.reason, item.detail)
                                   if isinstance(item, Rejection) else None)
        self._arm_timer(STALL_FLOOR_S)

    def on_signal(self, name: str) -> None:
        """SIGINT/SIGTERM (or a bench or test ending the flight): hold, then on_signal."""
        now = self.clock()
        self.flight.on_signal(name, now)
        self._pump(now)
        self._arm_timer(STALL_FLOOR_S)

    # ------------------------------------------------------------------ the pump
    def _on_team(self, msg: Any) -> None:
        if self.sensors is not None:
            self.sensors.receive(msg, self.clock(), team=True)

    def _pump_sensors(self, now: float) -> None:
        """The sensor sources' observation, when due, goes the datagram's way: the flight's
        feed (validation, staleness, holds) and perception.jsonl (replay)."""
        assert self.sensors is not None
        data = self.sensors.poll(now)
        if data is not None:
            item = self.flight.on_datagram(data, now)
            if self.mlog is not None:
                self.mlog.datagram(data, self.feed.last_document, now,
                                   (item.reason, item.detail)
                                   if isinstance(item, Rejection) else None)
        for ev in self.sensors.events():
            self.log.info("%s: %s %s", ev.source, ev.kind, ev.detail)
            if self.mlog is not None:
                self.mlog.decision(ev.record())
            if ev.notify:
                self.status_texts.note(ev.detail, MAV_SEVERITY_NOTICE if ev.kind in
                                       ("fresh", "clear") else MAV_SEVERITY_WARNING)

    def _next_deadline_s(self) -> float | None:
        d = self.core.next_deadline_s()
        s = None if self.sensors is None else self.sensors.next_deadline_s()
        return d if s is None else s if d is None else min(d, s)

    def _pump(self, now: float) -> None:
        """Pump the sans-I/O core at `now`; send what it sends; carry out the flight's effects."""
        if self.sensors is not None:
            self._pump_sensors(now)
        for msg in self.core.pump(now):
            self._send(msg)
        for effect in self.flight.effects():
            self._apply(effect)
        decided, self._decided = self._decided, []
        for effect in decided:  # after the setpoints and every effect's record, as before
            self._log_decision(effect)
        if now >= self._next_status_s:
            self._next_status_s = now + STATUS_PERIOD_S
            self._status()

    def _arm_timer(self, floor_s: float = 0.0) -> None:
        """Pump at the earliest deadline: arm the one-shot timer, or move it earlier when an
        input moved the deadline before it. ``floor_s``: the least wait for a deadline already
        past, after a pump (one that a pump did not clear must not spin the loop); 0 from the
        back end's wake, which queued something for the next pump."""
        loop = self._loop
        d = self._next_deadline_s()
        if loop is None or d is None or self._stop.is_set():
            return
        now = self.clock()
        wait = max(floor_s if d <= now else 0.0, d - now)
        at = now + wait
        if self._timer is not None:
            if self._timer_at_s is not None and self._timer_at_s <= at:
                return
            self._timer.cancel()
        self._timer_at_s = at
        self._timer = loop.call_later(wait, self._on_timer)

    def _timer_fired(self) -> None:
        self._timer = self._timer_at_s = None
        self._pump(self.clock())
        self._arm_timer(STALL_FLOOR_S)

    def _apply(self, effect: Effect) -> None:
        if isinstance(effect, Record):
            self.status_texts.on_record(effect)
            extra: dict[str, Any] = {}
            if effect.kind == "start":
                extra = {"unix_time_s": time.time(), "backend": self.backend.name,
                         **self._identity}
            if self.mlog is not None:
                self.mlog.decision({"record": effect.kind, "time_s": effect.time_s,
                                    **effect.fields, **extra})
        elif isinstance(effect, Decided):
            self._pending_latency = effect.decision.percept.receive_time_s
            # The new target goes out now if the back end can send without awaiting, and the
            # stream's period restarts from it (else the setpoint task, woken first, sends
            # it); then, at the end of this pump, the log is written (after the task's send).
            now = self.clock()
            if self.backend.sends_now:
                target = self.flight.setpoint(now, self.backend.bringup_target())
                if target is not None and self.backend.send_setpoint_now(target, now):
                    if self._datagram_cpu_s is not None:
                        self.stats.latencies_cpu_s.append(
                            time.process_time() - self._datagram_cpu_s)
                    self._sent(now, woken=True)
                    self._schedule_setpoint(now + self._setpoint_period_s)
                self._decided.append(effect)
            else:
                self._setpoint_wake.set()
                asyncio.get_running_loop().call_soon(self._guarded(self._log_decision), effect)
        elif isinstance(effect, CommandEnd):
            self._spawn(self._end_task(effect.action), "end")
        elif isinstance(effect, CancelBringup):
            if self._bringup is not None:
                self._bringup.cancel()
        elif isinstance(effect, Exit):
            self.exit_code = effect.code
            self._stop.set()
            self._timer_wake.set()

    def _log_pending(self, due_s: float) -> None:
        """A batch of log records began: flush it even if no record follows (a one-shot
        timer per batch, never a periodic one). While flying, a record follows within a
        setpoint period and flushes the batch when due (companion.log), and the next batch
        cancels this backstop: so it is set one flush interval past the due time, where it
        fires only when nothing is written (before bring-up, after the end)."""
        mlog = self.mlog
        if mlog is None:
            return
        if self._log_timer is not None:
            self._log_timer.cancel()  # the batch it was for has been flushed
        self._log_timer = asyncio.get_running_loop().call_later(
            max(0.0, due_s - self.clock()) + mlog.flush_interval_s, self._guarded(mlog.flush_due))

    def _log_decision(self, effect: Decided) -> None:
        d = effect.decision
        if self.mlog is not None:
            self.mlog.decision(d.record())
        self.log.debug("decision %d: %s -> %s", d.index, Action(d.action).name,
                       d.target.tolist())

    def _status(self) -> None:
        v = self.link.vehicle
        self.log.debug("status: mode=%s armed=%s link=%s %s", v.mode.name if v.mode else "?",
                       v.armed, v.link_up, self.flight.status())

    def _spawn(self, coro: Any, name: str) -> asyncio.Task[None]:
        assert self._tg is not None
        task = self._tg.create_task(coro, name=name)
        self._actions.add(task)
        task.add_done_callback(self._actions.discard)
        return task

    # ------------------------------------------------------------------ tasks
    async def _timer_task(self) -> None:
        try:
            while True:
                if self._fault is not None:
                    self.log.error("internal error: %r", self._fault, exc_info=self._fault)
                    if self.mlog is not None:
                        self.mlog.decision({"record": "end", "time_s": self.clock(),
                                            "reason": f"internal error: {self._fault!r}"})
                    raise self._fault
                self._timer_wake.clear()
                self._pump(self.clock())
                if self._stop.is_set():
                    return
                self._arm_timer(STALL_FLOOR_S)
                await self._timer_wake.wait()
        finally:
            self._stop.set()
            self._setpoint_wake.set()
            for handle in (self._timer, self._setpoint_timer, self._log_timer):
                if handle is not None:
                    handle.cancel()
            for task in list(self._actions):
                task.cancel()
            for t in (self._transport, self._perception_transport, self._team):
                if t is not None:
                    t.close()

    async def _bringup_task(self) -> None:
        m = self.mission
        self.log.info("drone %s (system %d), back end %s, connecting %s", self.cfg.drone_id,
                      m.drone(self.cfg.drone_id).system_id, self.backend.name, self.cfg.connect)
        try:
            hover = await self.backend.bring_up()
        except BringupError as exc:
            reason, s = str(exc), self.codec.stats
            if s.bad_signature or s.unsigned_rejected:
                # The usual cause of a vehicle never heard: the two ends' keys differ.
                reason += (f"; {s.bad_signature} frames signed with another key (or replayed)"
                           f" and {s.unsigned_rejected} unsigned were dropped: check the"
                           " signing key on both ends")
            self.flight.bringup_failed(reason, self.clock())
        else:
            self.flight.bringup_done(hover, self.clock(), self.backend.resumed)
        self._pump(self.clock())
        self._arm_timer(STALL_FLOOR_S)

    async def _end_task(self, action: str) -> None:
        try:
            await self.backend.end(action)
        except CommandError as exc:
            self.flight.end_refused(str(exc), self.clock())
        else:
            self.flight.end_accepted(self.clock())
        self._pump(self.clock())
        self._arm_timer(STALL_FLOOR_S)

    async def _perception_task(self) -> None:
        url = self.cfg.perception_url or (
            f"udpin:127.0.0.1:{self.mission.companion.perception_port_base + self.drone_index}")
        t = open_transport(url, self._guarded(self._on_perception))
        if not isinstance(t, UdpTransport):
            raise ValueError(f"perception URL must be UDP, got {url!r}")
        self._perception_transport = t
        async with asyncio.TaskGroup() as tg:
            tg.create_task(t.run(), name="perception-socket")
            async with asyncio.timeout(5.0):
                await t.wait_ready()
            assert t.local_address is not None
            # Tools (and tests) read the bound port from this line when the URL says port 0.
            self.log.info("perception on udp %s:%d", *t.local_address)

    def _sent(self, now: float, woken: bool) -> None:
        """A setpoint went out at `now` (`woken`: a new decision's, not the period's)."""
        self.stats.sends.append((now, woken))
        if self._pending_latency is not None:
            self.stats.latencies_s.append(self.clock() - self._pending_latency)
            self._pending_latency = None

    @property
    def _setpoint_period_s(self) -> float:
        return 1.0 / self.mission.companion.setpoint_rate_hz

    def _schedule_setpoint(self, at_s: float) -> None:
        """The stream's next send at ``at_s`` (a back end that sends now)."""
        if self._setpoint_timer is not None:
            self._setpoint_timer.cancel()
        self._setpoint_timer = None
        if self._loop is None or self._stop.is_set():
            return
        self._next_setpoint_s = at_s
        self._setpoint_timer = self._loop.call_later(max(0.0, at_s - self.clock()),
                                                     self._on_setpoint_timer)

    def _setpoint_fired(self) -> None:
        """The period's send, as the setpoint task's below but in the timer's callback."""
        self._setpoint_timer = None
        if self._stop.is_set():
            return
        now = self.clock()
        target = self.flight.setpoint(now, self.backend.bringup_target())
        if target is not None:
            self.backend.send_setpoint_now(target, now)
            self._sent(now, woken=False)
            if self.flight.phase is Phase.BRINGUP:
                self._pump(self.clock())  # bring-up counts its stream (PX4's priming)
                self._arm_timer(STALL_FLOOR_S)
        if self._setpoint_timer is not None:  # that pump decided: its send restarted the period
            return
        next_t = self._next_setpoint_s + self._setpoint_period_s
        if next_t < now:  # fell behind (a stall): restart the schedule, no burst
            next_t = now + self._setpoint_period_s
        self._schedule_setpoint(next_t)

    async def _setpoint_task(self) -> None:
        """The setpoint stream of a back end that awaits its sends (MAVSDK)."""
        period = self._setpoint_period_s
        next_t = self.clock()
        while not self._stop.is_set():
            woken = self._setpoint_wake.is_set()
            self._setpoint_wake.clear()
            now = self.clock()
            target = self.flight.setpoint(now, self.backend.bringup_target())
            if target is not None:
                await self.backend.send_setpoint(target, now)
                self._sent(now, woken)
                if self.flight.phase is Phase.BRINGUP:
                    self._pump(self.clock())  # bring-up counts its stream (PX4's priming)
                    self._arm_timer(STALL_FLOOR_S)
            next_t = now + period if woken else next_t + period
            if next_t < now:  # fell behind (a stall): restart the schedule, no burst
                next_t = now + period
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(max(0.0, next_t - self.clock())):
                    await self._setpoint_wake.wait()

    # ------------------------------------------------------------------ run
    async def run(self) -> int:
        cfg = self.cfg
        self._loop = loop = asyncio.get_running_loop()
        self._transport = open_transport(cfg.connect, self._guarded(self._on_data))
        parse_url(cfg.perception_url or "udpin:127.0.0.1:0")  # fail early on a bad URL
        handlers = []
        with contextlib.ExitStack() as stack:
            if cfg.log_dir is not None:
                self.mlog = stack.enter_context(MissionLog(
                    cfg.log_dir, flush_interval_s=cfg.log_flush_s, clock=self.clock,
                    on_pending=self._log_pending))
                stack.enter_context(process_log(self.log, cfg.log_dir / PROCESS_LOG_NAME))
                if self.mlog.earlier_run is not None:
                    self.log.info("an earlier run's log was moved to %s", self.mlog.earlier_run)
                    # The start record names it: a restarted companion continues its log.
                    self.flight.earlier_run = self.mlog.earlier_run.name
            if cfg.install_signal_handlers:
                for sig in (signal.SIGINT, signal.SIGTERM):
                    loop.add_signal_handler(sig, self._guarded(self.on_signal), sig.name)
                    handlers.append(sig)
            # The planner's compiled loops load from numba's cache at their first call: 1.3 s on
            # a quiet host and about 5 s on a loaded one, which was the first decision's, while
            # the setpoint stream must not lapse (PX4's COM_OF_LOSS_T is 1 s): every PX4 vehicle
            # of the fault matrix fell into its offboard-loss failsafe there. Loaded now, before
            # the vehicle is touched (compiled, where no cache exists).
            started_s = time.perf_counter()
            kernels.warm_up()
            if self.sensors is not None:
                obstacles.warm_up()  # the disc fit's, for the same reason (sensors mode)
            self.log.info("planner loops loaded in %.1f s", time.perf_counter() - started_s)
            try:
                async with asyncio.TaskGroup() as tg:
                    self._tg = tg
                    tg.create_task(self._transport.run(), name="receive")
                    if self.sensors is None or self.cfg.sensors.datagram:  # type: ignore[union-attr]
                        tg.create_task(self._perception_task(), name="perception")
                    team = None if cfg.sensors is None else cfg.sensors.team_url
                    if team is not None and team != cfg.connect:
                        drone = self.mission.drone(cfg.drone_id)
                        self._team = TeamLink(team, drone.system_id,
                                              self.mission.companion.component_id,
                                              self._guarded(self._on_team))
                        tg.create_task(self._team.run(), name="team")
                    if self.backend.sends_now:
                        self._schedule_setpoint(self.clock())
                    else:
                        tg.create_task(self._setpoint_task(), name="setpoint")
                    self._bringup = self._spawn(self._bringup_task(), "bring-up")
                    tg.create_task(self._timer_task(), name="timer")
            except* OpenError as group:
                # A link that cannot be opened (a port taken, no serial device): say which.
                first = _leaves(group)[0]
                self.log.error("%s", first)
                if self.mlog is not None:
                    self.mlog.decision({"record": "end", "time_s": self.clock(),
                                        "reason": str(first)})
                self.exit_code = EXIT_ERROR
            finally:
                for sig in handlers:
                    loop.remove_signal_handler(sig)
                await self.backend.close()
                # What the wire refused (bad CRC, unsigned, wrongly signed or replayed ...).
                self.log.info("wire counters: %s", self.codec.stats.as_dict())
                if self.mlog is not None:
                    self.mlog.flush()
        return self.flight.exit_code if self.exit_code is None else self.exit_code


def _leaves(group: BaseExceptionGroup[Any]) -> list[BaseException]:
    """The exceptions inside a (possibly nested) exception group, in order."""
    out: list[BaseException] = []
    for exc in group.exceptions:
        out.extend(_leaves(exc) if isinstance(exc, BaseExceptionGroup) else [exc])
    return out


__all__ = ["Companion", "RunConfig", "StreamStats"]
