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
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import Any

from companion.backends import Backend, BringupError, CommandError, Wire
from companion.frames import PositionNed
from companion.wire.bringup import READY_WAIT_S, VEHICLE_WAIT_S, BringupConfig
from companion.wire.codec import Codec, dialect
from companion.wire.link import Autopilot

VEHICLE_WAIT_MIN_S = 1.0
STEP_TIMEOUT_S = 10.0
# The same bring-up limits as the pymavlink back end's: prime 1.5 s (the stream runs before
# the mode is asked for), 3 OFFBOARD tries, arming retried every 3 s while refused, a progress
# line every 10 s, 0.5 m altitude tolerance.
_LIMITS = BringupConfig(altitude_m=0.0)


class MavsdkBackend(Backend):
    name = "mavsdk"

    def __init__(self, wire: Wire, altitude_m: float, origin_required: bool,
                 vehicle_wait_s: float = VEHICLE_WAIT_S,
                 ready_wait_s: float = READY_WAIT_S) -> None:
        super().__init__(wire, altitude_m, origin_required, vehicle_wait_s, ready_wait_s)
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
        self._heard = asyncio.Event()  # set on every frame from the vehicle
        self._closed = False

    async def _until(self, predicate: Any) -> None:
        """Wait (unbounded: the caller bounds it) until predicate() holds after a frame."""
        while not predicate():
            self._heard.clear()
            await self._heard.wait()

    async def _until_reporting(self, predicate: Callable[[], bool], what: Callable[[], str],
                               since_s: float) -> None:
        """`_until`, with a progress line every `progress_s` (bounded by the caller)."""
        while True:
            try:
                async with asyncio.timeout(_LIMITS.progress_s):
                    await self._until(predicate)
                return
            except TimeoutError:
                self._progress(what(), since_s)

    def _progress(self, detail: str, since_s: float) -> None:
        texts = self.wire.link.vehicle.statustexts
        said = f"; the vehicle last said: {texts[-1].text}" if texts else ""
        self.wire.log.info("bring-up: %s%s (%.0f s of %.0f s)", detail, said,
                           time.monotonic() - since_s, self.ready_wait_s)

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
        from mavsdk.asyncio import Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync, OffboardError
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
        from mavsdk.plugins.action import ActionError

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
        await self._set(PositionNed(lp.north_m, lp.east_m, lp.down_m))
        await asyncio.sleep(_LIMITS.prime_s)  # the stream (ours and MAVSDK's) primes OFFBOARD
        # A refused start is primed again and retried, as the pymavlink bring-up does
        # (companion/wire/bringup.py, mode_attempts): one stall of the stream refuses it.
        for attempt in range(1, _LIMITS.mode_attempts + 1):
            try:
                async with asyncio.timeout(STEP_TIMEOUT_S):
                    await self._offboard.start()
                break
            except OffboardError as exc:
                if attempt == _LIMITS.mode_attempts:
                    raise BringupError(f"{exc}{self._statustext()}") from None
                await asyncio.sleep(_LIMITS.prime_s)
            except TimeoutError:
                raise BringupError("offboard start unanswered") from None
        refusals = 0
        while True:
            try:
                async with asyncio.timeout(STEP_TIMEOUT_S):
                    await self._action.arm()
                    # Our link learns it from the next HEARTBEAT; the climb check needs it.
                    await self._until(lambda: link.vehicle.armed)
                break
            except ActionError as exc:
                # Refused: a cold PX4 refuses until its pre-flight checks pass. Retried
                # within the limit, as the pymavlink bring-up does.
                refusals += 1
                waited_s = time.monotonic() - found_s
                if waited_s + _LIMITS.arm_retry_s >= self.ready_wait_s:
                    raise BringupError(f"{exc}{self._statustext()} (refused {refusals} times in "
                                       f"{waited_s:.0f} s)") from None
                log.warning("bring-up: arming refused (%s%s), attempt %d: arming again in %g s",
                            exc, self._statustext(), refusals, _LIMITS.arm_retry_s)
                await asyncio.sleep(_LIMITS.arm_retry_s)
            except OffboardError as exc:
                raise BringupError(f"{exc}{self._statustext()}") from None
            except TimeoutError:
                raise BringupError("arm unanswered") from None
        hover = PositionNed(lp.north_m, lp.east_m, -self.altitude_m)
        await self._set(hover)

        def climbed() -> bool:
            p = link.vehicle.local_position
            return not link.vehicle.armed or (
                p is not None and -p.down_m >= self.altitude_m - _LIMITS.altitude_tolerance_m)

        try:
            async with asyncio.timeout(_LIMITS.climb_timeout_s):
                await self._until(climbed)
            if not link.vehicle.armed:
                raise BringupError(f"vehicle disarmed during the climb{self._statustext()}")
        except TimeoutError:
            raise BringupError(f"altitude {self.altitude_m:g} m not reached") from None
        return hover

    def _statustext(self) -> str:
        texts = self.wire.link.vehicle.statustexts
        return f" ({texts[-1].text})" if texts else ""

    async def _set(self, target: PositionNed) -> None:
        from mavsdk.asyncio.plugins.offboard import PositionNedYaw

        self._target = target
        if self._offboard is not None and self.commanding and not self._closed:
            await self._offboard.set_position_ned(
                PositionNedYaw(target.north_m, target.east_m, target.down_m, 0.0))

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
