"""The MAVSDK back end (`--backend mavsdk`, PX4): MAVSDK 4.x in process on a `raw://` link.

MAVSDK gets no socket of its own. The app's wire hands it every frame from our vehicle
(`pass_received_raw_bytes`) and sends what MAVSDK wants to send (`subscribe_raw_bytes_to_be_sent`,
called on MAVSDK's thread, moved to the event loop), so the tlog holds MAVSDK's traffic too,
the `Link` keeps watching the vehicle, and "stop commanding at once" is one gate here.
MAVSDK's own HEARTBEATs are dropped: the app's heartbeat (tied to the planner's health) is the
companion's only one.

Flight: Telemetry (rate, GPS origin), Offboard (initial setpoint, start: MAVSDK re-sends the
latest setpoint at 20 Hz itself, the app's stream sends at its rate too), Action (arm, land,
return). Never `arm_force()`. A cold PX4 is waited for as the pymavlink back end does
(companion/wire/bringup.py): up to `ready_wait_s` from the vehicle's discovery for a local
position and an accepted arming, a refused arming retried every `arm_retry_s`, the progress
in the process log.

Transients are ridden through as the pymavlink bring-up does, with its rules
(`companion.wire.bringup`: `resuming`, `Transient`, `[companion] abort_after_s`):

- a lost link pauses bring-up (the climb's limit stops counting) until any frame is back,
  for up to `abort_after_s` from the loss;
- an action whose answer got lost (MAVSDK: TIMEOUT, NO_SYSTEM, CONNECTION_ERROR, BUSY) is
  sent again after `resend_s`, unless the vehicle shows it took effect (armed, in OFFBOARD),
  for up to `abort_after_s` from the first such; a refused OFFBOARD is primed and asked again
  (`mode_attempts` times; while taking a flying vehicle back, for `abort_after_s`);
- a mode the autopilot's failsafe chose in the climb (HEARTBEAT CRITICAL) is asked back; a
  pilot's fails bring-up.

A resume: a vehicle found armed and flying (`resuming`: a restarted companion) is neither
armed nor taken off: the point where it is is streamed, OFFBOARD is asked for, and the climb
is to `altitude_m` over where it is. `resumed` says so.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable
from typing import Any

from companion.backends import Backend, BringupError, CommandError, Wire
from companion.frames import PositionNed
from companion.wire.bringup import (
    ABORT_AFTER_S,
    READY_WAIT_S,
    VEHICLE_WAIT_S,
    BringupConfig,
    Transient,
    link_lost_reason,
    resuming,
)
from companion.wire.codec import Codec, dialect
from companion.wire.link import Autopilot, Event, LinkLost, LinkRestored

VEHICLE_WAIT_MIN_S = 1.0
STEP_TIMEOUT_S = 10.0
# The same bring-up limits as the pymavlink back end's: prime 1.5 s (the stream runs before
# the mode is asked for), 3 OFFBOARD tries, arming retried every 3 s while refused, a progress
# line every 10 s, 0.5 m altitude tolerance, a lost command sent again after 1 s.
_LIMITS = BringupConfig(altitude_m=0.0)
#: MAVSDK's results for an answer that never came (the link, not the vehicle).
_LOST_RESULTS = frozenset({"TIMEOUT", "NO_SYSTEM", "CONNECTION_ERROR", "BUSY"})


def _lost(exc: Exception) -> bool:
    return getattr(getattr(exc, "result", None), "name", "") in _LOST_RESULTS


class MavsdkBackend(Backend):
    name = "mavsdk"

    def __init__(self, wire: Wire, altitude_m: float, origin_required: bool,
                 vehicle_wait_s: float = VEHICLE_WAIT_S,
                 ready_wait_s: float = READY_WAIT_S,
                 abort_after_s: float = ABORT_AFTER_S) -> None:
        super().__init__(wire, altitude_m, origin_required, vehicle_wait_s, ready_wait_s)
        self.abort_after_s = abort_after_s
        self._down = Transient(abort_after_s)  # the link lost (LinkLost) since
        self._silent_s = 0.0  # how long the vehicle had been silent when the loss was declared
        self._trouble = Transient(abort_after_s)  # the first of a row of lost/refused actions
        self._resumed = False
        self._retaking = False  # a failsafe's mode is being asked back in the climb
        self._bringing_up = False
        self.link_losses = 0
        self._mavsdk: Any = None
        self._system: Any = None
        self._offboard: Any = None
        self._action: Any = None
        self._telemetry: Any = None
        self._target: PositionNed | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._out_codec = Codec(0, 0)  # only to split MAVSDK's output into frames
        self.frames_to_mavsdk = 0
        self.frames_from_mavsdk = 0
        self.heartbeats_dropped = 0
        self.setpoints_refused = 0  # set_position_ned refused by MAVSDK (no system)
        self._heard = asyncio.Event()  # set on every frame from the vehicle, every link event
        self._closed = False

    @property
    def resumed(self) -> bool:
        return self._resumed

    def on_event(self, event: Event, now_s: float) -> None:
        if isinstance(event, LinkLost):
            self._down.since_s = now_s  # abort_after_s counts from the loss, as in flight
            self._silent_s = event.silent_s
            if self._bringing_up:
                self.link_losses += 1
                self.wire.log.warning("bring-up: vehicle link lost (silent %.1f s): waiting up "
                                      "to %g s", event.silent_s, self.abort_after_s)
        elif isinstance(event, LinkRestored) and self._down.since_s is not None:
            self._down.clear()
            if self._bringing_up:
                self.wire.log.warning("bring-up: vehicle link back after %.1f s", event.down_s)
        self._heard.set()

    async def _wait(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """`_until`, bounded: False when `timeout_s` passed first."""
        try:
            async with asyncio.timeout(max(0.0, timeout_s)):
                await self._until(predicate)
        except TimeoutError:
            return predicate()
        return True

    async def _link_back(self) -> float:
        """With the link lost: wait until it is back (BringupError once it was lost for
        `abort_after_s`); how long it waited."""
        deadline = self._down.deadline_s
        if deadline is None:
            return 0.0
        t0 = self.wire.now_s()
        if not await self._wait(lambda: self._down.since_s is None, deadline - t0):
            since = self._down.since_s or t0
            raise BringupError(link_lost_reason(self.wire.now_s() - since + self._silent_s,
                                                self.abort_after_s))
        return self.wire.now_s() - t0

    async def _act(self, what: str, call: Callable[[], Awaitable[Any]],
                   took_effect: Callable[[], bool],
                   refused: Callable[[Exception], float | None],
                   before: Callable[[], Awaitable[None]] | None = None) -> None:
        """Run the MAVSDK action `call` until it succeeds. A lost answer (or a lost link) is
        ridden through: sent again after `resend_s` unless `took_effect()` shows that only
        the answer was lost, for up to `abort_after_s` from the first; a refusal goes to
        `refused(exc)`: the pause before trying again, or None to fail. `before` is awaited
        ahead of every attempt (the take-off hold, for arming)."""
        while True:
            await self._link_back()
            if before is not None:
                await before()
            try:
                async with asyncio.timeout(STEP_TIMEOUT_S):
                    await call()
                self._trouble.clear()
                return
            except TimeoutError:
                exc: Exception = TimeoutError(f"{what} unanswered")
                lost = True
            except Exception as e:  # MAVSDK's ActionError / OffboardError
                if not hasattr(e, "result"):
                    raise
                exc, lost = e, _lost(e)
            if took_effect():
                self._trouble.clear()
                return
            now_s = self.wire.now_s()
            why = f"{what}: {exc}{self._statustext()}"
            if lost or self._down.since_s is not None:
                if self._trouble.ongoing(now_s):
                    self.wire.log.warning("bring-up: %s (sending again in %g s)", why,
                                          _LIMITS.resend_s)
                    await asyncio.sleep(_LIMITS.resend_s)
                    continue
                since = self._trouble.since_s or now_s
                raise BringupError(f"{why} (retried for {now_s - since:.1f} s)")
            pause_s = refused(exc)
            if pause_s is None:
                raise BringupError(why)
            await asyncio.sleep(pause_s)

    async def _until(self, predicate: Any) -> None:
        """Wait (unbounded: the caller bounds it) until predicate() holds after a frame."""
        while not predicate():
            self._heard.clear()
            await self._heard.wait()

    async def _until_reporting(self, predicate: Callable[[], bool], what: Callable[[], str],
                               since_s: float, budgeted: bool = True) -> None:
        """`_until`, with a progress line every `progress_s` (bounded by the caller; a wait
        not `budgeted` does not count against `ready_wait_s`, and its line says so)."""
        while True:
            try:
                async with asyncio.timeout(_LIMITS.progress_s):
                    await self._until(predicate)
                return
            except TimeoutError:
                self._progress(what(), since_s, budgeted)

    def _progress(self, detail: str, since_s: float, budgeted: bool = True) -> None:
        texts = self.wire.link.vehicle.statustexts
        said = f"; the vehicle last said: {texts[-1].text}" if texts else ""
        waited_s = time.monotonic() - since_s
        if budgeted:
            self.wire.log.info("bring-up: %s%s (%.0f s of %.0f s)", detail, said, waited_s,
                               self.ready_wait_s)
        else:
            self.wire.log.info("bring-up: %s%s (%.0f s, no limit)", detail, said, waited_s)

    # ---------------------------------------------------------------- byte paths
    def on_frame(self, msg: Any) -> None:
        if self._mavsdk is not None:
            self._mavsdk._mavsdk.pass_received_raw_bytes(bytes(msg.get_msgbuf()))
            self.frames_to_mavsdk += 1
        self._heard.set()

    def _from_mavsdk_thread(self, data: bytes) -> None:
        loop = self._loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(self._outgoing, data)

    def _outgoing(self, data: bytes) -> None:
        for msg in self._out_codec.feed(data):
            if msg.get_msgId() == dialect.MAVLINK_MSG_ID_HEARTBEAT:
                self.heartbeats_dropped += 1
                continue
            if not self.commanding or self._closed:
                continue
            self.frames_from_mavsdk += 1
            self.wire.send_frame(bytes(msg.get_msgbuf()))

    # ---------------------------------------------------------------- bring-up
    async def bring_up(self) -> PositionNed:
        self._bringing_up = True
        try:
            return await self._bring_up()
        finally:
            self._bringing_up = False

    async def _bring_up(self) -> PositionNed:
        from mavsdk.asyncio import Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        link = self.wire.link
        self._loop = asyncio.get_running_loop()
        cfg = link.config
        conf = Configuration.create_manual(cfg.own_system_id, cfg.own_component_id, False)
        self._mavsdk = Mavsdk(conf)
        await self._mavsdk.add_any_connection("raw://")
        self._mavsdk._mavsdk.subscribe_raw_bytes_to_be_sent(self._from_mavsdk_thread)
        system = await self._mavsdk.first_autopilot(
            timeout_s=max(VEHICLE_WAIT_MIN_S, self.vehicle_wait_s))
        if system is None:
            raise BringupError(f"no autopilot found by MAVSDK within {self.vehicle_wait_s:g} s")
        if link.vehicle.autopilot is not Autopilot.PX4:
            raise BringupError("the MAVSDK back end flies PX4 only "
                               f"(vehicle is {link.vehicle.autopilot.value})")
        self._system = system
        self._telemetry = TelemetryAsync(system)
        self._offboard = OffboardAsync(system)
        self._action = ActionAsync(system)
        # The vehicle's clock of readiness: a cold PX4 has no position and refuses to arm for
        # a while after its first HEARTBEAT (its estimator start-up).
        found_s = time.monotonic()
        log = self.wire.log

        def positioned() -> bool:
            v = link.vehicle
            return v.local_position is not None and (
                not self.origin_required or v.local_origin is not None)

        try:
            async with asyncio.timeout(STEP_TIMEOUT_S):
                await self._telemetry.set_rate_position_velocity_ned(10.0)
            async with asyncio.timeout(self.ready_wait_s):
                if self.origin_required:
                    await self._telemetry.get_gps_global_origin()
                await self._until_reporting(positioned, lambda: "waiting for a local position"
                                            + (" and the origin" if self.origin_required else ""),
                                            found_s)
        except TimeoutError:
            raise BringupError("no local position (or origin) within "
                               f"{self.ready_wait_s:g} s") from None
        lp = link.vehicle.local_position
        assert lp is not None
        self._resumed = resuming(link.vehicle)
        if self._resumed:
            log.info("bring-up: the vehicle is armed and flying: taking it over where it is")
        await self._set(PositionNed(lp.north_m, lp.east_m, lp.down_m))
        await asyncio.sleep(_LIMITS.prime_s)  # the stream (ours and MAVSDK's) primes OFFBOARD
        await self._start_offboard()
        if not self._resumed:
            await self._arm(found_s)
        # To altitude_m over where the vehicle is now (a resume: wherever it drifted).
        lp = link.vehicle.local_position or lp
        hover = PositionNed(lp.north_m, lp.east_m, -self.altitude_m)
        await self._set(hover)
        await self._climb()
        return hover

    async def _start_offboard(self) -> None:
        """OFFBOARD asked for, primed again after a refusal (`mode_attempts` times; taking a
        flying vehicle back, within `abort_after_s`), until the link sees it."""
        link = self.wire.link
        refusals = [0]

        def external() -> bool:
            mode = link.vehicle.mode
            return mode is not None and mode.is_external_control

        def refused(_exc: Exception) -> float | None:
            refusals[0] += 1
            if (self._resumed or self._retaking) and self._trouble.ongoing(self.wire.now_s()):
                return _LIMITS.prime_s  # PX4 refuses OFFBOARD until a setpoint is fresh
            return _LIMITS.prime_s if refusals[0] < _LIMITS.mode_attempts else None

        async def start() -> None:
            await self._offboard.start()

        while True:
            await self._act("offboard start", start, external, refused)
            # Our link learns it from the next HEARTBEAT; the climb watches it.
            if await self._wait(lambda: external() or self._down.since_s is not None,
                                _LIMITS.mode_confirm_s) and external():
                return
            if self._down.since_s is None:
                got = link.vehicle.mode.name if link.vehicle.mode else "unknown"
                raise BringupError(f"offboard started but the vehicle reports {got}")

    async def _launch_clear(self) -> float:
        """While the flight holds the take-off (`Wire.launch_hold`, the safe variant's rule),
        wait disarmed in OFFBOARD, the stream running, as the pymavlink bring-up does; how
        long it waited (the arming budget does not count it)."""
        hold = self.wire.launch_hold
        if hold() is None:
            return 0.0
        t0 = time.monotonic()
        self.wire.log.info("bring-up: take-off held: %s", hold())
        await self._until_reporting(lambda: hold() is None,
                                    lambda: f"take-off held: {hold()}", t0, budgeted=False)
        return time.monotonic() - t0

    async def _arm(self, found_s: float) -> None:
        link = self.wire.link
        refusals = [0]
        held_s = [0.0]  # the take-off hold's waits: not counted against the arming budget

        async def clear() -> None:
            # Before every attempt, not only the first: a cold PX4 refuses arming for tens
            # of seconds, and a walker can reach the launch point meanwhile.
            if not link.vehicle.armed:  # armed already (an answer lost): not stopped
                held_s[0] += await self._launch_clear()

        def refused(exc: Exception) -> float | None:
            # Refused: a cold PX4 refuses until its pre-flight checks pass. Retried within
            # the limit, as the pymavlink bring-up does.
            refusals[0] += 1
            waited_s = time.monotonic() - found_s - held_s[0]
            if waited_s + _LIMITS.arm_retry_s >= self.ready_wait_s:
                raise BringupError(f"{exc}{self._statustext()} (refused {refusals[0]} times in "
                                   f"{waited_s:.0f} s)")
            self.wire.log.warning("bring-up: arming refused (%s%s), attempt %d: arming again "
                                  "in %g s", exc, self._statustext(), refusals[0],
                                  _LIMITS.arm_retry_s)
            return _LIMITS.arm_retry_s

        async def arm() -> None:
            await self._action.arm()

        while True:
            await self._act("arm", arm, lambda: link.vehicle.armed, refused, before=clear)
            if await self._wait(lambda: link.vehicle.armed or self._down.since_s is not None,
                                _LIMITS.arm_confirm_s) and link.vehicle.armed:
                return
            if self._down.since_s is None:
                raise BringupError("arming acknowledged but the vehicle reports disarmed")

    async def _climb(self) -> None:
        """To altitude within `climb_timeout_s` (time with the link lost not counted); a mode
        the autopilot's failsafe took is asked back, anyone else's fails bring-up."""
        link = self.wire.link
        v = link.vehicle

        def climbed() -> bool:
            p = v.local_position
            return p is not None and -p.down_m >= self.altitude_m - _LIMITS.altitude_tolerance_m

        def news() -> bool:
            mode = v.mode
            return (climbed() or not v.armed or self._down.since_s is not None
                    or (mode is not None and not mode.is_external_control))

        deadline_s = self.wire.now_s() + _LIMITS.climb_timeout_s
        while not climbed():
            if not await self._wait(news, deadline_s - self.wire.now_s()):
                p = v.local_position
                at = "unknown" if p is None else f"{-p.down_m:.1f} m"
                raise BringupError(f"altitude {self.altitude_m:g} m not reached within "
                                   f"{_LIMITS.climb_timeout_s:g} s (at {at})")
            if self._down.since_s is not None:
                deadline_s += await self._link_back()
            elif not v.armed:
                raise BringupError(f"vehicle disarmed during the climb{self._statustext()}")
            elif v.mode is not None and not v.mode.is_external_control and not climbed():
                why = f"mode changed to {v.mode.name}"
                if not (v.in_failsafe and self._trouble.ongoing(self.wire.now_s())):
                    raise BringupError(f"{why} by someone else")
                # The autopilot's failsafe (our stream lapsed over a link drop), not a pilot.
                self.wire.log.warning("bring-up: %s by a failsafe: taking the vehicle back", why)
                self._retaking = True  # armed and flying: refusals ridden through
                try:
                    await self._start_offboard()
                finally:
                    self._retaking = False

    def _statustext(self) -> str:
        texts = self.wire.link.vehicle.statustexts
        return f" ({texts[-1].text})" if texts else ""

    async def _set(self, target: PositionNed) -> None:
        from mavsdk.asyncio.plugins.offboard import PositionNedYaw

        self._target = target
        if self._offboard is not None and self.commanding and not self._closed:
            try:
                await self._offboard.set_position_ned(
                    PositionNedYaw(target.north_m, target.east_m, target.down_m, 0.0))
            except Exception as exc:  # MAVSDK's OffboardError (NO_SYSTEM over a lost link)
                if not hasattr(exc, "result"):
                    raise
                self.setpoints_refused += 1  # as a frame lost: the next one goes out

    def bringup_target(self) -> PositionNed | None:
        return self._target

    async def send_setpoint(self, target: PositionNed, now_s: float) -> None:
        await self._set(target)

    async def end(self, action: str) -> None:
        from mavsdk.plugins.action import ActionError

        assert self._action is not None
        try:
            async with asyncio.timeout(STEP_TIMEOUT_S):
                if action == "return":
                    await self._action.return_to_launch()
                else:
                    await self._action.land()
        except ActionError as exc:
            raise CommandError(f"{action}: {exc}{self._statustext()}") from None
        except TimeoutError:
            raise CommandError(f"{action}: unanswered") from None

    async def close(self) -> None:
        self._closed = True
        m, self._mavsdk = self._mavsdk, None
        if m is not None:
            await asyncio.get_running_loop().run_in_executor(None, m.destroy)
