"""The onboard companion process: one asyncio TaskGroup around the sans-I/O pieces.

    companion run MISSION --drone ID --connect URL [--backend pymavlink|mavsdk]
                  [--perception URL] [--log DIR] [--signing-key FILE]

Named tasks (one TaskGroup; every wait bounded by ``asyncio.timeout``; clean-up in
``finally``; cancellation propagates):

* ``receive``     the vehicle transport; each chunk -> Codec.feed -> tlog + Link.receive
* ``link``        Link.poll (command retries, link-loss detection), Link events ->
                  bring-up, failsafes; sleeps until Link.next_deadline_s
* ``heartbeat``   our 1 Hz HEARTBEAT (Link.heartbeat), sent only while the planner is alive
* ``perception``  the perception UDP socket -> PerceptionFeed -> perception.jsonl -> Pilot
* ``decision``    the mission flow: bring-up, then Pilot.poll on every input, decisions to
                  decisions.jsonl, the end action; it alone calls Link.planner_alive, so
                  when it dies our HEARTBEAT stops within LinkConfig.planner_timeout_s
* ``setpoint``    re-sends the current target at ``setpoint_rate_hz`` whatever the planner
                  does; it starts with bring-up, before the mode request
* ``log``         once a second, counters to companion.log; flushes the mission log

Safety: stale or invalid perception -> the Pilot holds (no decision); the vehicle silent for
``link_timeout_s`` -> hold, no decisions, resume only when it is back and still in
OFFBOARD/GUIDED; a mode change away from OFFBOARD/GUIDED by anyone else -> stop sending
setpoints and commands at once (taken back only with ``retake_control``); SIGINT/SIGTERM ->
hold, then ``on_signal`` (land or return), logs closed (a second signal exits at once).

Mission log (``--log DIR``): ``vehicle.tlog``, ``perception.jsonl``, ``decisions.jsonl``,
``companion.log``. Replaying a decision (``tools/replay.py``) needs only decisions.jsonl and
the mission file:

* the ``{"record": "start"}`` line: ``seed``, ``drone_index``, ``n_drones`` (the planner key is
  ``companion.core.streams.planner_keys(seed, [0], n_drones)[0, drone_index]``, also logged as
  ``key``), ``initial_position`` (the first cell, vehicle frame) and ``initial_u``
  (``uniform(key, 0)``): ``initial_state(mission.planner, [initial_position], [initial_u])``;
* each ``{"record": "decision"}`` line, in order of ``k``: ``observation.position`` (1, 2),
  ``observation.obstacles`` (M, 2), ``observation.drones`` (K, 2), ``observation.front``
  (S, 2, 2) (masks all true, no front offset) and ``u`` = ``[uniform(key, k+1, 0),
  uniform(key, k+1, 1)]``. ``step(mission.planner, state, obs, u)`` must give ``phase``,
  ``action_index``, ``q``, ``p0`` and ``target_raw``; ``target`` is ``target_raw`` after the
  geofence clamp (``clamped``) and is the next decision's ``observation.position``.
  ``perception`` (seq, stamp_s, receive_time_s) names the datagram in perception.jsonl that
  gave the observation; ``time_s``, ``due_s`` and ``trigger`` say when and why it was taken;
  ``measured_ned`` is LOCAL_POSITION_NED at that time (informative, not a planner input).
* ``{"record": "settled" | "event" | "end"}`` lines are the flow (not planner inputs).

Times in the JSON logs are seconds of the process's monotonic clock; ``unix_time_s`` on the
start record anchors them to the tlog's UNIX timestamps.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import hashlib
import itertools
import logging
import math
import signal
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.backends import Backend, BringupError, CommandError, Wire, make_backend
from companion.core import Action
from companion.frames import GeoPoint, LocalFrame, PositionNed, origin_from_home
from companion.log import PROCESS_LOG_NAME, MissionLog
from companion.mission import Mission, MissionError, load
from companion.perception import Area, PerceptionFeed, Rejection
from companion.pilot import FrameMap, Pilot, PilotPhase
from companion.transport import OpenError, UdpTransport, open_transport, parse_url
from companion.wire.codec import Codec, Message, SigningConfig, load_signing_key
from companion.wire.codec import signing_timestamp_10us as _signing_ts
from companion.wire.link import (
    ArmedChanged,
    CommandFailed,
    Event,
    Heartbeat,
    LandedStateChanged,
    Link,
    LinkConfig,
    LinkLost,
    LinkRestored,
    ModeChanged,
    StatusText,
    external_control_mode_command,
)

log = logging.getLogger("companion")

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_BRINGUP = 3
EXIT_RELEASED = 4
EXIT_SIGNAL = 5

HOLD_BEFORE_END_S = 0.5  # "hold, then land": let the vehicle stop before the end command
LINK_TICK_S = 0.05  # the link task wakes at least this often (bring-up polling)


@dataclass(frozen=True, slots=True)
class RunConfig:
    mission: Mission
    drone_id: str
    connect: str
    backend: str = "pymavlink"
    perception_url: str | None = None
    log_dir: Path | None = None
    signing_key: bytes | None = None
    vehicle_wait_s: float = 30.0
    end_timeout_s: float = 180.0  # after the end command, wait this long for the disarm
    install_signal_handlers: bool = True


@dataclass(slots=True)
class StreamStats:
    """Setpoint stream timing, for the benchmarks: send times (monotonic s), why sent."""

    sends: deque[tuple[float, bool]] = field(default_factory=lambda: deque(maxlen=100_000))
    # (decision receive time of its percept, first send time of its target)
    latencies_s: list[float] = field(default_factory=list)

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
        # The companion is a component of its vehicle's system (the MAVLink convention).
        self.codec = Codec(drone.system_id, co.component_id, signing=signing)
        self.link = Link(LinkConfig(
            own_system_id=drone.system_id, own_component_id=co.component_id,
            vehicle_system_id=drone.system_id, link_timeout_s=co.link_timeout_s,
        ))
        self.feed = PerceptionFeed(cfg.drone_id, co.stale_after_s,
                                   area=self._area(FrameMap(None, None)))
        self.pilot: Pilot | None = None
        self.mlog: MissionLog | None = None
        self.stats = StreamStats()
        self.exit_code = EXIT_OK
        self._transport: Any = None
        self._perception_transport: Any = None
        self._stop = asyncio.Event()
        self._link_wake = asyncio.Event()
        self._decision_wake = asyncio.Event()
        self._setpoint_wake = asyncio.Event()
        self._signal: str | None = None
        self._signal_seen = asyncio.Event()
        self._signals_seen = 0
        self._flow: asyncio.Task[None] | None = None
        self._released = False
        self._pending_latency: float | None = None
        wire = Wire(link=self.link, now_s=self.clock, send=self._send, send_frame=self._send_frame,
                    wake=self._link_wake.set)
        if cfg.backend == "mavsdk" and signing is not None:
            raise ValueError("MAVLink signing is supported with the pymavlink back end only")
        self.backend: Backend = make_backend(cfg.backend, wire, m.altitude_m,
                                             m.origin is not None, cfg.vehicle_wait_s)
        self._end_sent = False
        self._end_commanding = False  # from the moment the end command goes out
        self._disarmed = asyncio.Event()

    # ------------------------------------------------------------------ helpers
    def _area(self, fm: FrameMap) -> Area:
        """The mission area in the vehicle frame: the geofence grown by its own size."""
        g = self.mission.geofence
        pad = max(g.max_ne[0] - g.min_ne[0], g.max_ne[1] - g.min_ne[1])
        lo = (g.min_ne[0] - pad, g.min_ne[1] - pad)
        hi = (g.max_ne[0] + pad, g.max_ne[1] + pad)
        corners = np.array([[lo[0], lo[1]], [lo[0], hi[1]], [hi[0], lo[1]], [hi[0], hi[1]]])
        v = fm.to_vehicle(corners)
        return Area((float(v[:, 0].min()), float(v[:, 1].min())),
                    (float(v[:, 0].max()), float(v[:, 1].max())))

    def _send(self, msg: Message) -> None:
        frame = self.codec.encode(msg)
        self._send_frame(frame)

    def _send_frame(self, frame: bytes) -> None:
        if self.mlog is not None:
            self.mlog.frame(frame)
        if self._transport is not None:
            self._transport.write(frame)

    def _record(self, record_kind: str, **fields: Any) -> None:
        if self.mlog is not None:
            self.mlog.decision({"record": record_kind, "time_s": self.clock(), **fields})

    # ------------------------------------------------------------------ receive path
    def _on_data(self, data: bytes) -> None:
        now = self.clock()
        for msg in self.codec.feed(data):
            if self.mlog is not None:
                self.mlog.frame(msg.get_msgbuf())
            before = self.link.stats.messages_accepted
            self.link.receive(msg, now)
            if self.link.stats.messages_accepted == before:
                continue  # another system, or before our vehicle was found
            self.backend.on_frame(msg)
            if msg.get_type() == "LOCAL_POSITION_NED" and self.pilot is not None:
                self.pilot.on_position(float(msg.x), float(msg.y), float(msg.z), now)
                self._decision_wake.set()
        self._drain_events(now)

    def _drain_events(self, now: float) -> None:
        for event in self.link.events():
            self.backend.on_event(event, now)
            self._on_event(event, now)

    def _on_event(self, event: Event, now: float) -> None:
        pilot = self.pilot
        if isinstance(event, Heartbeat):
            return
        if isinstance(event, ArmedChanged) and not event.armed:
            self._disarmed.set()
        if isinstance(event, StatusText):
            self.log.info("vehicle says: %s", event.text)
            return
        self.log.info("link: %s", _describe(event))
        if isinstance(event, CommandFailed):
            self.log.warning("command failed: %s", event.reason)
        if pilot is None or self._released:
            return
        # A pilot's mode change counts until our own end command goes out (its mode change
        # is ours); the hold before it is still our commanding.
        flying = pilot.phase in (PilotPhase.FLYING, PilotPhase.MONITORING) or (
            pilot.phase is PilotPhase.ENDING and not self._end_commanding)
        if isinstance(event, LinkLost):
            pilot.set_link_up(False, now)
            self._record("event", kind="link_lost", silent_s=event.silent_s)
        elif isinstance(event, LinkRestored):
            mode = self.link.vehicle.mode
            if mode is not None and mode.is_external_control:
                pilot.set_link_up(True, now)
                self._record("event", kind="link_restored", down_s=event.down_s)
            elif flying:
                self._release(now, f"link back in mode {mode.name if mode else '?'}")
        elif isinstance(event, ModeChanged) and flying and not event.mode.is_external_control:
            self._release(now, f"mode changed to {event.mode.name}")
        self._decision_wake.set()

    def _release(self, now: float, why: str) -> None:
        assert self.pilot is not None
        if self.mission.companion.retake_control:
            self.log.warning("%s: taking control back (retake_control)", why)
            self._record("event", kind="retake", why=why)
            self.link.send_command(external_control_mode_command(self.link.vehicle.autopilot),
                                   now)
            self._link_wake.set()
            return
        self._released = True
        self.backend.release()
        self.pilot.release(now, why)
        self.log.warning("released control: %s; no more setpoints or commands", why)
        self._record("event", kind="released", why=why)

    # ------------------------------------------------------------------ tasks
    async def _receive_task(self) -> None:
        await self._transport.run()

    async def _link_task(self) -> None:
        while not self._stop.is_set():
            now = self.clock()
            for msg in self.link.poll(now):
                self._send(msg)
            self._drain_events(now)
            self.backend.tick(now)
            deadline = self.link.next_deadline_s()
            wait = LINK_TICK_S if deadline is None else min(LINK_TICK_S,
                                                           max(0.0, deadline - self.clock()))
            self._link_wake.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(wait):
                    await self._link_wake.wait()

    async def _heartbeat_task(self) -> None:
        """Our HEARTBEAT, as the link decides (1 Hz, only while the planner reports alive)."""
        while not self._stop.is_set():
            beat = self.link.heartbeat(self.clock())
            if beat is not None:
                self._send(beat)
            due = self.link.next_heartbeat_s()
            wait = LINK_TICK_S if due is None else max(0.0, due - self.clock())
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(min(wait, 1.0)):
                    await self._stop.wait()

    async def _perception_task(self) -> None:
        url = self.cfg.perception_url or (
            f"udpin:127.0.0.1:{self.mission.companion.perception_port_base + self.drone_index}")
        t = open_transport(url, self._on_perception)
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

    def _on_perception(self, data: bytes) -> None:
        now = self.clock()
        item = self.feed.receive(data, now)
        if self.mlog is not None:
            doc = self.feed.last_document
            rec: dict[str, Any] = ({"datagram": doc} if doc is not None
                                   else {"raw": data.decode("utf-8", "replace")})
            if isinstance(item, Rejection):
                rec.update(accepted=False, reason=item.reason, detail=item.detail)
            else:
                rec.update(accepted=True)
            self.mlog.perception(rec, now)
        if isinstance(item, Rejection) and item.reason != "seq":
            self.log.warning("perception rejected (%s): %s", item.reason, item.detail)
        if self.pilot is not None:
            self.pilot.on_perception(item, now)
            self._decision_wake.set()

    async def _setpoint_task(self) -> None:
        period = 1.0 / self.mission.companion.setpoint_rate_hz
        next_t = self.clock()
        while not self._stop.is_set():
            woken = self._setpoint_wake.is_set()
            self._setpoint_wake.clear()
            now = self.clock()
            target = self._stream_target(now)
            if target is not None and self.backend.commanding:
                await self.backend.send_setpoint(target, now)
                self.stats.sends.append((now, woken))
                if self._pending_latency is not None:
                    self.stats.latencies_s.append(self.clock() - self._pending_latency)
                    self._pending_latency = None
            next_t = now + period if woken else next_t + period
            if next_t < now:  # fell behind (a stall): restart the schedule, no burst
                next_t = now + period
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(max(0.0, next_t - self.clock())):
                    await self._setpoint_wake.wait()

    def _stream_target(self, now: float) -> PositionNed | None:
        if self._end_sent:
            return None  # the autopilot flies the end action itself
        pilot = self.pilot
        if pilot is None:
            return self.backend.bringup_target()
        return pilot.setpoint(now)

    async def _log_task(self) -> None:
        while not self._stop.is_set():
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(1.0):
                    await self._stop.wait()
            p = self.pilot
            v = self.link.vehicle
            self.log.debug(
                "status: mode=%s armed=%s link=%s perception ok=%d rejected=%s pilot=%s%s",
                v.mode.name if v.mode else "?", v.armed, v.link_up, self.feed.accepted,
                dict(self.feed.rejected), p.phase.value if p else "bring-up",
                f" hold={sorted(p.hold_reasons)}" if p and p.holding else "",
            )
            if self.mlog is not None:
                self.mlog.flush()

    # ------------------------------------------------------------------ the flow
    async def _decision_task(self) -> None:
        try:
            await self._fly()
        finally:
            self._stop.set()
            for t in (self._transport, self._perception_transport):
                if t is not None:
                    t.close()

    async def _alive_while(self, aw: Any) -> Any:
        """Await `aw` while reporting the planner alive (the heartbeat's condition)."""
        task = asyncio.ensure_future(aw)
        try:
            while True:
                self.link.planner_alive(self.clock())
                done, _ = await asyncio.wait({task}, timeout=0.25)
                if done:
                    return task.result()
        finally:
            if not task.done():
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task

    async def _fly(self) -> None:
        m = self.mission
        self.log.info("drone %s (system %d), back end %s, connecting %s", self.cfg.drone_id,
                 m.drone(self.cfg.drone_id).system_id, self.backend.name, self.cfg.connect)
        try:
            hover = await self._alive_while(self._bring_up_unless_signalled())
        except BringupError as exc:
            self.log.error("bring-up failed: %s", exc)
            self._record("end", reason=f"bring-up failed: {exc}")
            self.exit_code = EXIT_BRINGUP
            return
        if hover is None or self._signal is not None:
            # A signal while armed in bring-up (climbing, say): no waiting for the climb.
            await self._end(self.mission.companion.on_signal, f"signal {self._signal}")
            return
        now = self.clock()
        fm = self._frame_map()
        self.feed.area = self._area(fm)
        pilot = Pilot(m, self.cfg.drone_id, fm)
        pilot.on_position(hover.north_m, hover.east_m, hover.down_m, now)
        lp = self.link.vehicle.local_position
        if lp is not None:
            pilot.on_position(lp.north_m, lp.east_m, lp.down_m, now)
        pilot.start(now, hover.north_m, hover.east_m)
        if self.feed.latest is not None:
            pilot.on_perception(self.feed.latest, self.feed.latest.receive_time_s)
        assert pilot.start_record is not None
        self._record("start", **{k: v for k, v in pilot.start_record.items()
                                 if k not in ("record", "time_s")},
                     unix_time_s=time.time(), backend=self.backend.name,
                     autopilot=self.link.vehicle.autopilot.value, **_mission_identity(m))
        self.pilot = pilot
        self.log.info("bring-up done at (%.1f, %.1f, %.1f); deciding", hover.north_m, hover.east_m,
                 hover.down_m)
        while True:
            now = self.clock()
            self.link.planner_alive(now)
            decision = pilot.poll(now)
            for ev in pilot.events():
                self.log.info("pilot: %s %s", ev.kind, ev.detail)
                self._record("settled" if ev.kind == "settled" else "event", kind=ev.kind,
                             detail=ev.detail, at_s=ev.time_s)
            if decision is not None:
                self._pending_latency = decision.percept.receive_time_s
                self._setpoint_wake.set()
                await asyncio.sleep(0)  # the setpoint task sends the new target first, then we log
                if self.mlog is not None:
                    self.mlog.decision(decision.record())
                self.log.debug("decision %d: %s -> %s", decision.index,
                          Action(decision.action).name, decision.target.tolist())
                continue
            if pilot.phase is PilotPhase.ENDING:
                await self._end(pilot.end_action or m.companion.end_action,
                                f"signal {self._signal}" if self._signal else "mission done")
                return
            if pilot.phase is PilotPhase.RELEASED and not self.link.vehicle.armed:
                self.log.info("vehicle disarmed after release: done")
                self.exit_code = EXIT_RELEASED
                self._record("end", reason="released, vehicle disarmed")
                return
            if pilot.phase is PilotPhase.RELEASED and self._signal is not None:
                # Someone else flies the vehicle: a signal ends us without a command.
                self.log.info("%s after release: exiting, the vehicle is left as it is",
                              self._signal)
                self._record("end", reason=f"signal {self._signal} after release",
                             action="none (released)")
                return
            deadline = pilot.next_deadline_s()
            wait = 0.25 if deadline is None else min(0.25, max(0.0, deadline - self.clock()))
            self._decision_wake.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(wait + 1e-4):
                    await self._decision_wake.wait()

    async def _bring_up_unless_signalled(self) -> PositionNed | None:
        """The back end's bring-up, cut short by SIGINT/SIGTERM (None then)."""
        bring = asyncio.ensure_future(self.backend.bring_up())
        signalled = asyncio.ensure_future(self._signal_seen.wait())
        try:
            await asyncio.wait({bring, signalled}, return_when=asyncio.FIRST_COMPLETED)
        except BaseException:
            bring.cancel()
            signalled.cancel()
            raise
        signalled.cancel()
        if bring.done():
            return bring.result()
        bring.cancel()
        with contextlib.suppress(asyncio.CancelledError, BringupError):
            await bring
        return None

    def _frame_map(self) -> FrameMap:
        mf = self.mission.frame
        v = self.link.vehicle
        vf = None
        if v.origin is not None:
            vf = LocalFrame(GeoPoint(v.origin.lat_deg, v.origin.lon_deg, v.origin.alt_amsl_m))
        elif v.home is not None:  # no GPS_GLOBAL_ORIGIN: the origin is where home lies at x/y/z
            home = GeoPoint(v.home.lat_deg, v.home.lon_deg, v.home.alt_amsl_m)
            vf = LocalFrame(origin_from_home(home, *v.home_ned))
            self.log.info("origin from HOME_POSITION at %s m in the local frame", v.home_ned)
        if mf is not None and vf is None:
            self.log.warning("no vehicle origin: mission frame taken as the vehicle's")
        return FrameMap(mf, vf)

    async def _end(self, action: str, why: str) -> None:
        """Hold, then land or return, then wait for the disarm (bounded)."""
        v = self.link.vehicle
        if not v.armed:
            self.log.info("%s: vehicle not armed, nothing to end", why)
            self._record("end", reason=why, action="none")
            return
        self.log.info("%s: holding, then %s", why, action)
        await self._alive_while(asyncio.sleep(HOLD_BEFORE_END_S))
        if self._released:
            self._record("end", reason=why, action="none (released)")
            return
        self._end_commanding = True
        try:
            await self._alive_while(self.backend.end(action))
        except CommandError as exc:
            self.log.error("%s refused: %s; holding", action, exc)
            self._record("end", reason=why, action=action, error=str(exc))
            self.exit_code = EXIT_ERROR
            return
        self._end_sent = True
        self.log.info("%s accepted; waiting for the disarm", action)

        try:
            async with asyncio.timeout(self.cfg.end_timeout_s):
                if v.armed:
                    await self._alive_while(self._disarmed.wait())
        except TimeoutError:
            self.log.error("no disarm within %g s of %s", self.cfg.end_timeout_s, action)
            self.exit_code = EXIT_ERROR
        self._record("end", reason=why, action=action, disarmed=not v.armed)
        self.log.info("landed and disarmed" if not v.armed else "ended armed")

    # ------------------------------------------------------------------ signals
    def _on_signal(self, name: str) -> None:
        self._signals_seen += 1
        if self._signals_seen > 1:
            self.log.error("second %s: exiting now", name)
            if self._flow is not None:
                self._flow.cancel()
            return
        self._signal = name
        self._signal_seen.set()
        self.exit_code = EXIT_SIGNAL
        self.log.warning("%s: hold, then %s", name, self.mission.companion.on_signal)
        if self.pilot is not None:
            self.pilot.request_end(self.clock(), self.mission.companion.on_signal, name)
            self._decision_wake.set()
        elif not self.link.vehicle.armed and self._flow is not None:
            self._record("end", reason=f"signal {name} in bring-up, vehicle not armed",
                         action="none")
            self._flow.cancel()  # nothing flying yet: stop bring-up

    # ------------------------------------------------------------------ run
    async def run(self) -> int:
        cfg = self.cfg
        loop = asyncio.get_running_loop()
        self._transport = open_transport(cfg.connect, self._on_data)
        parse_url(cfg.perception_url or "udpin:127.0.0.1:0")  # fail early on a bad URL
        handlers = []
        with contextlib.ExitStack() as stack:
            if cfg.log_dir is not None:
                self.mlog = stack.enter_context(MissionLog(cfg.log_dir))
                stack.enter_context(_process_log(self.log, cfg.log_dir / PROCESS_LOG_NAME))
                if self.mlog.earlier_run is not None:
                    self.log.info("an earlier run's log was moved to %s", self.mlog.earlier_run)
            if cfg.install_signal_handlers:
                for sig in (signal.SIGINT, signal.SIGTERM):
                    loop.add_signal_handler(sig, self._on_signal, sig.name)
                    handlers.append(sig)
            try:
                async with asyncio.TaskGroup() as tg:
                    tg.create_task(self._receive_task(), name="receive")
                    tg.create_task(self._link_task(), name="link")
                    tg.create_task(self._heartbeat_task(), name="heartbeat")
                    tg.create_task(self._perception_task(), name="perception")
                    tg.create_task(self._setpoint_task(), name="setpoint")
                    tg.create_task(self._log_task(), name="log")
                    self._flow = tg.create_task(self._decision_task(), name="decision")
            except* asyncio.CancelledError:
                if self._signals_seen > 1:
                    self.exit_code = EXIT_SIGNAL
                else:
                    raise
            except* OpenError as group:
                # A link that cannot be opened (a port taken, no serial device): say which.
                first = _leaves(group)[0]
                self.log.error("%s", first)
                self._record("end", reason=str(first))
                self.exit_code = EXIT_ERROR
            finally:
                for sig in handlers:
                    loop.remove_signal_handler(sig)
                await self.backend.close()
                if self.mlog is not None:
                    self.mlog.flush()
        return self.exit_code

    @property
    def perception_address(self) -> tuple[str, int] | None:
        t = self._perception_transport
        return None if t is None else t.local_address


def _describe(event: Event) -> str:
    name = type(event).__name__
    if isinstance(event, ModeChanged):
        return f"{name} {event.previous.name if event.previous else '-'} -> {event.mode.name}"
    if isinstance(event, LandedStateChanged):
        return f"{name} {event.landed_state.name}"
    fields_ = {k: getattr(event, k) for k in getattr(event, "__slots__", ()) if k != "time_s"}
    return f"{name} {fields_}"


_FORMAT = logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s")


@contextlib.contextmanager
def _process_log(logger: logging.Logger, path: Path) -> Iterator[None]:
    """companion.log: this drone's process log, every level, closed on every exit path."""
    logger.setLevel(logging.DEBUG)
    fh = logging.FileHandler(path, encoding="utf-8")
    fh.setLevel(logging.DEBUG)
    fh.setFormatter(_FORMAT)
    logger.addHandler(fh)
    try:
        yield
    finally:
        logger.removeHandler(fh)
        fh.close()


def _setup_logging() -> None:
    root = logging.getLogger("companion")
    root.setLevel(logging.DEBUG)
    err = logging.StreamHandler()
    err.setLevel(logging.INFO)
    err.setFormatter(_FORMAT)
    root.addHandler(err)


def run_from_args(args: argparse.Namespace) -> int:
    """`companion run`: load the mission, fly, return the exit code."""
    log_dir = Path(args.log) if args.log else None
    _setup_logging()
    try:
        mission = load(args.mission)
        mission.drone(args.drone)
    except (MissionError, KeyError) as exc:
        log.error("%s", exc)
        return 2
    key = None
    if getattr(args, "signing_key", None):
        try:
            key = load_signing_key(args.signing_key)
        except (OSError, ValueError) as exc:
            log.error("--signing-key: %s", exc)
            return 2
    cfg = RunConfig(
        mission=mission, drone_id=args.drone, connect=args.connect, backend=args.backend,
        perception_url=args.perception, log_dir=log_dir, signing_key=key,
        vehicle_wait_s=float(getattr(args, "vehicle_wait_s", None) or 30.0),
    )
    try:
        return asyncio.run(Companion(cfg).run())
    except KeyboardInterrupt:
        return EXIT_SIGNAL
    finally:
        logging.shutdown()


def _leaves(group: BaseExceptionGroup[Any]) -> list[BaseException]:
    """The exceptions inside a (possibly nested) exception group, in order."""
    out: list[BaseException] = []
    for exc in group.exceptions:
        out.extend(_leaves(exc) if isinstance(exc, BaseExceptionGroup) else [exc])
    return out


def _mission_identity(m: Mission) -> dict[str, str]:
    """Where the mission file is (absolute: replay may run from elsewhere) and its SHA-256,
    so that a replay knows when the file has changed since the flight."""
    path = Path(m.path)
    if not path.is_file():
        return {"mission_path": str(m.path)}
    return {"mission_path": str(path.resolve()),
            "mission_sha256": hashlib.sha256(path.read_bytes()).hexdigest()}


def percentile(values: list[float], q: float) -> float:
    """The q-quantile (0..1) by linear interpolation; NaN when empty."""
    return float(np.quantile(values, q)) if values else math.nan


__all__ = ["Companion", "RunConfig", "percentile", "run_from_args"]
