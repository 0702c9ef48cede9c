"""The MAVSDK back end's ride-through rules without MAVSDK: an action's lost answer is sent
again within `abort_after_s` (or taken as done when the vehicle shows it), a refusal is the
caller's to judge, and a lost link pauses until it is back or `abort_after_s` has passed.
(Against the real MAVSDK and the mock: tests/integration/test_app_mavsdk_ridethrough.py.)"""

from __future__ import annotations

import asyncio
import dataclasses
import time
from types import SimpleNamespace

import pytest

from companion.backends import BringupError, Wire
from companion.backends import mavsdk_backend as M
from companion.wire.link import Link, LinkConfig, LinkLost, LinkRestored


class FakeMavsdkError(Exception):
    """As MAVSDK's ActionError / OffboardError: a `result` with a name."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.result = SimpleNamespace(name=name)


@pytest.fixture(autouse=True)
def _quick(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(M, "_LIMITS", dataclasses.replace(M._LIMITS, resend_s=0.01))


def _backend(abort_after_s: float) -> M.MavsdkBackend:
    link = Link(LinkConfig(own_system_id=1, vehicle_system_id=1))
    wire = Wire(link=link, now_s=time.monotonic, send=lambda _m: None,
                send_frame=lambda _b: None, wake=lambda: None)
    return M.MavsdkBackend(wire, 4.0, False, abort_after_s=abort_after_s)


def _failing(name: str, times: int) -> tuple[list[int], object]:
    calls: list[int] = []

    async def call() -> None:
        calls.append(1)
        if len(calls) <= times:
            raise FakeMavsdkError(name)

    return calls, call


@pytest.mark.asyncio
@pytest.mark.parametrize(("took_effect", "calls_made"), [(False, 3), (True, 1)],
                         ids=["sent-again-until-answered", "took-effect-answer-lost"])
async def test_a_lost_answer_is_sent_again_unless_the_action_took_effect(
        took_effect: bool, calls_made: int) -> None:
    b = _backend(5.0)
    calls, call = _failing("TIMEOUT", 2)
    await b._act("arm", call, lambda: took_effect, lambda _e: None)
    assert len(calls) == calls_made


@pytest.mark.asyncio
async def test_lost_answers_for_longer_than_abort_after_s_fail_bringup() -> None:
    b = _backend(0.1)
    calls, call = _failing("NO_SYSTEM", 10**6)
    with pytest.raises(BringupError, match=r"arm: NO_SYSTEM \(retried for 0\.\d s\)"):
        await b._act("arm", call, lambda: False, lambda _e: None)
    assert len(calls) > 2


@pytest.mark.asyncio
async def test_a_refusal_is_judged_by_the_caller() -> None:
    b = _backend(5.0)
    calls, call = _failing("COMMAND_DENIED", 1)
    await b._act("offboard start", call, lambda: False, lambda _e: 0.01)  # try again
    assert len(calls) == 2
    calls, call = _failing("COMMAND_DENIED", 1)
    with pytest.raises(BringupError, match="offboard start: COMMAND_DENIED"):
        await b._act("offboard start", call, lambda: False, lambda _e: None)
    assert len(calls) == 1


@pytest.mark.asyncio
async def test_a_lost_link_pauses_until_it_is_back_or_abort_after_s_passed() -> None:
    b = _backend(0.3)
    now = time.monotonic()
    b.on_event(LinkLost(now, 3.0), now)
    loop = asyncio.get_running_loop()
    loop.call_later(0.05, lambda: b.on_event(LinkRestored(now + 0.05, 3.05), now + 0.05))
    calls, call = _failing("TIMEOUT", 0)
    await b._act("arm", call, lambda: False, lambda _e: None)
    assert len(calls) == 1  # only once the link was back
    now = time.monotonic()
    b.on_event(LinkLost(now, 3.0), now)
    with pytest.raises(BringupError, match=r"vehicle link lost for 3\.\d s \(abort_after_s"):
        await b._act("arm", call, lambda: False, lambda _e: None)
    assert len(calls) == 1


@pytest.mark.asyncio
async def test_a_held_take_off_waits_until_the_flight_says_clear() -> None:
    """As the pymavlink bring-up (`Bringup.hold_launch`): no arming while `Wire.launch_hold`
    names a reason; re-asked on every frame from the vehicle."""
    hold: list[str | None] = ["an obstacle 1.1 m from the launch point"]
    link = Link(LinkConfig(own_system_id=1, vehicle_system_id=1))
    wire = Wire(link=link, now_s=time.monotonic, send=lambda _m: None,
                send_frame=lambda _b: None, wake=lambda: None, launch_hold=lambda: hold[0])
    b = M.MavsdkBackend(wire, 4.0, False, abort_after_s=5.0)
    waiting = asyncio.ensure_future(b._launch_clear())
    for _ in range(3):
        b._heard.set()  # a frame came, still held
        await asyncio.sleep(0.01)
    assert not waiting.done()
    hold[0] = None
    b._heard.set()
    waited_s = await asyncio.wait_for(waiting, 1.0)
    assert waited_s >= 0.03
    assert await b._launch_clear() == 0.0  # clear: no wait at all


@pytest.mark.asyncio
async def test_every_arming_attempt_asks_the_take_off_hold_first(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A cold PX4 refuses arming for a while; a walker comes to the launch point after the
    first refusal: the next attempt waits for the hold's end (found by review: the hold was
    asked only before the first attempt), and the wait does not count against the budget."""
    monkeypatch.setattr(M, "_LIMITS", dataclasses.replace(M._LIMITS, arm_retry_s=0.01))
    hold: list[str | None] = [None]
    link = Link(LinkConfig(own_system_id=1, vehicle_system_id=1))
    wire = Wire(link=link, now_s=time.monotonic, send=lambda _m: None,
                send_frame=lambda _b: None, wake=lambda: None, launch_hold=lambda: hold[0])
    b = M.MavsdkBackend(wire, 4.0, False, abort_after_s=5.0)
    attempts: list[str | None] = []

    async def arm() -> None:
        attempts.append(hold[0])
        if len(attempts) == 1:
            hold[0] = "an obstacle 1.1 m from the launch point"  # it walks in meanwhile
            raise FakeMavsdkError("COMMAND_DENIED")
        link.vehicle.armed = True

    b._action = SimpleNamespace(arm=arm)  # type: ignore[assignment]
    loop = asyncio.get_running_loop()

    def walks_off() -> None:
        hold[0] = None
        b._heard.set()

    loop.call_later(0.2, walks_off)
    arming = asyncio.ensure_future(b._arm(time.monotonic()))
    for _ in range(10):
        b._heard.set()
        await asyncio.sleep(0.01)
    assert len(attempts) == 1  # held: not tried again beside the walker
    await asyncio.wait_for(arming, 2.0)
    assert attempts == [None, None]
