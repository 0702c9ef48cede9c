"""The default back end: our codec and `companion.wire.bringup.Bringup`, PX4 and ArduPilot.

Bring-up's state changes, its waiting for a cold vehicle (`BringupProgress`) and its warnings
(a refused stream rate, a refused arming retried) go to the process log as they happen."""

from __future__ import annotations

import asyncio
from typing import TYPE_CHECKING

from companion.backends import Backend, BringupError, CommandError, Wire
from companion.frames import PositionNed
from companion.wire.bringup import (
    ABORT_AFTER_S,
    READY_WAIT_S,
    STREAM_RATES_HZ,
    VEHICLE_WAIT_S,
    Bringup,
    BringupConfig,
    BringupProgress,
    BringupState,
    BringupStateChanged,
)
from companion.wire.link import (
    Autopilot,
    CommandAcked,
    CommandFailed,
    Event,
    land_command,
    return_command,
)

if TYPE_CHECKING:
    from companion.wire.codec import Message

COMMAND_WAIT_S = 5.0


class MavlinkDirect(Backend):
    name = "pymavlink"
    sends_now = True

    def __init__(
        self, wire: Wire, altitude_m: float, origin_required: bool,
        vehicle_wait_s: float = VEHICLE_WAIT_S,
        ready_wait_s: float = READY_WAIT_S, config: BringupConfig | None = None,
        abort_after_s: float = ABORT_AFTER_S, extra_streams_hz: dict[int, float] | None = None,
    ) -> None:
        super().__init__(wire, altitude_m, origin_required, vehicle_wait_s, ready_wait_s)
        self.config = config or BringupConfig(
            altitude_m=altitude_m, origin_required=origin_required, vehicle_wait_s=vehicle_wait_s,
            ready_wait_s=ready_wait_s, abort_after_s=abort_after_s,
            stream_rates_hz={**STREAM_RATES_HZ, **(extra_streams_hz or {})})
        self.bringup = Bringup(wire.link, self.config)
        self._done = asyncio.Event()
        self._waiting: dict[int, asyncio.Future[None]] = {}
        self._warned = 0

    @property
    def _budget_s(self) -> float:
        c = self.config
        # Each transient ridden through may add up to abort_after_s (a few in a row).
        return (c.vehicle_wait_s + c.ready_wait_s + c.prime_s + 5.0 + c.mode_confirm_s
                + c.arm_confirm_s + c.climb_timeout_s + 30.0 + 4 * c.abort_after_s)

    @property
    def resumed(self) -> bool:
        return self.bringup.resumed

    def on_event(self, event: Event, now_s: float) -> None:
        self.bringup.hold_launch(self.wire.launch_hold(), now_s)
        self.bringup.on_event(event, now_s)
        if isinstance(event, CommandAcked | CommandFailed):
            fut = self._waiting.pop(event.token, None)
            if fut is not None and not fut.done():
                if isinstance(event, CommandAcked):
                    fut.set_result(None)
                else:
                    fut.set_exception(CommandError(event.reason))
        self._check()

    def tick(self, now_s: float) -> None:
        self.bringup.hold_launch(self.wire.launch_hold(), now_s)
        self.bringup.poll(now_s)
        self._check()

    def next_deadline_s(self) -> float | None:
        return self.bringup.next_deadline_s()

    def _check(self) -> None:
        self._report()
        if self.bringup.finished:
            self._done.set()

    def _report(self) -> None:
        """Bring-up's news into the process log (the failure itself is the flight's to log)."""
        b, log = self.bringup, self.wire.log
        for event in b.events():
            if isinstance(event, BringupStateChanged):
                log.info("bring-up: %s", event.state.value)
            elif isinstance(event, BringupProgress):
                log.info("bring-up: %s (%.0f s of %.0f s)", event.detail, event.waited_s,
                         event.limit_s)
        for warning in b.warnings[self._warned:]:
            log.warning("bring-up: %s", warning)
        self._warned = len(b.warnings)

    def bringup_result(self) -> PositionNed | str | None:
        """The hover point once bring-up is done, its failure reason once it failed, else
        None: the one rule for `bring_up` and for owners that drive this back end without
        awaiting (the in-memory tests)."""
        b = self.bringup
        if b.state is BringupState.FAILED:
            return b.failure_reason or "bring-up failed"
        if b.state is not BringupState.DONE:
            return None
        target = b.setpoint_target
        assert target is not None
        return PositionNed(target.north_m, target.east_m, target.down_m)

    async def bring_up(self) -> PositionNed:
        async with asyncio.timeout(self._budget_s):  # each state has its own, shorter limit
            await self._done.wait()
        result = self.bringup_result()
        if not isinstance(result, PositionNed):
            raise BringupError(str(result))
        return result

    def bringup_target(self) -> PositionNed | None:
        t = self.bringup.setpoint_target
        if t is None or self.bringup.state is BringupState.FAILED:
            return None
        return PositionNed(t.north_m, t.east_m, t.down_m)

    def setpoint_message(self, target: PositionNed, now_s: float) -> Message | None:
        """The SET_POSITION_TARGET_LOCAL_NED to send now for `target`, or None when nothing
        may go out (released; ArduPilot's NAV_TAKEOFF climb wants no target)."""
        if not self.commanding:
            return None
        b = self.bringup
        if not b.finished and b.setpoint_target is None:
            return None
        msg = self.wire.link.setpoint(now_s, target.north_m, target.east_m, target.down_m)
        if not b.finished:
            b.setpoint_sent(now_s)
        return msg

    def send_setpoint_now(self, target: PositionNed, now_s: float) -> bool:
        msg = self.setpoint_message(target, now_s)
        if msg is not None:
            self.wire.send(msg)
        return True

    async def send_setpoint(self, target: PositionNed, now_s: float) -> None:
        self.send_setpoint_now(target, now_s)

    def end_command(self, action: str, now_s: float) -> tuple[int, str]:
        """Queue "land" or "return" on the link: the token its CommandAcked/Failed carries,
        and the command's name."""
        link = self.wire.link
        if action == "return":
            spec = return_command()
        else:
            autopilot = link.vehicle.autopilot
            spec = land_command(autopilot if autopilot is not Autopilot.UNKNOWN else Autopilot.PX4)
        return link.send_command(spec, now_s), spec.name

    async def end(self, action: str) -> None:
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        token, name = self.end_command(action, self.wire.now_s())
        self._waiting[token] = fut
        self.wire.wake()
        try:
            async with asyncio.timeout(COMMAND_WAIT_S):
                await fut
        except TimeoutError:
            raise CommandError(f"{name}: no answer within {COMMAND_WAIT_S:g} s") from None
        finally:
            self._waiting.pop(token, None)
