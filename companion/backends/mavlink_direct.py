"""The default back end: our codec and `companion.wire.bringup.Bringup`, PX4 and ArduPilot."""

from __future__ import annotations

import asyncio

from companion.backends import Backend, BringupError, CommandError, Wire
from companion.frames import PositionNed
from companion.wire.bringup import Bringup, BringupConfig, BringupState
from companion.wire.link import (
    Autopilot,
    CommandAcked,
    CommandFailed,
    Event,
    land_command,
    return_command,
)

COMMAND_WAIT_S = 5.0


class MavlinkDirect(Backend):
    name = "pymavlink"

    def __init__(
        self, wire: Wire, altitude_m: float, origin_required: bool, vehicle_wait_s: float = 30.0,
        config: BringupConfig | None = None,
    ) -> None:
        super().__init__(wire, altitude_m, origin_required, vehicle_wait_s)
        self.config = config or BringupConfig(
            altitude_m=altitude_m, origin_required=origin_required, vehicle_wait_s=vehicle_wait_s)
        self.bringup = Bringup(wire.link, self.config)
        self._done = asyncio.Event()
        self._waiting: dict[int, asyncio.Future[None]] = {}

    @property
    def _budget_s(self) -> float:
        c = self.config
        return (c.vehicle_wait_s + c.configure_wait_s + c.position_wait_s + c.prime_s + 5.0
                + c.mode_confirm_s + c.arm_confirm_s + c.climb_timeout_s + 30.0)

    def on_event(self, event: Event, now_s: float) -> None:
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
        self.bringup.poll(now_s)
        self._check()

    def next_deadline_s(self) -> float | None:
        return self.bringup.next_deadline_s()

    def _check(self) -> None:
        if self.bringup.finished:
            self._done.set()

    async def bring_up(self) -> PositionNed:
        async with asyncio.timeout(self._budget_s):  # each state has its own, shorter limit
            await self._done.wait()
        b = self.bringup
        if b.state is BringupState.FAILED:
            raise BringupError(b.failure_reason or "bring-up failed")
        target = b.setpoint_target
        assert target is not None
        return PositionNed(target.north_m, target.east_m, target.down_m)

    def bringup_target(self) -> PositionNed | None:
        t = self.bringup.setpoint_target
        if t is None or self.bringup.state is BringupState.FAILED:
            return None
        return PositionNed(t.north_m, t.east_m, t.down_m)

    async def send_setpoint(self, target: PositionNed, now_s: float) -> None:
        if not self.commanding:
            return
        b = self.bringup
        if not b.finished and b.setpoint_target is None:
            return  # bring-up wants no targets now (ArduPilot: during NAV_TAKEOFF's climb)
        link = self.wire.link
        self.wire.send(link.setpoint(now_s, target.north_m, target.east_m, target.down_m))
        if not self.bringup.finished:
            self.bringup.setpoint_sent(now_s)

    async def end(self, action: str) -> None:
        link = self.wire.link
        if action == "return":
            spec = return_command()
        else:
            autopilot = link.vehicle.autopilot
            spec = land_command(autopilot if autopilot is not Autopilot.UNKNOWN else Autopilot.PX4)
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        token = link.send_command(spec, self.wire.now_s())
        self._waiting[token] = fut
        self.wire.wake()
        try:
            async with asyncio.timeout(COMMAND_WAIT_S):
                await fut
        except TimeoutError:
            raise CommandError(f"{spec.name}: no answer within {COMMAND_WAIT_S:g} s") from None
        finally:
            self._waiting.pop(token, None)
