"""How bring-up, setpoints and end actions reach the autopilot.

Both back ends share the app's wire (transport -> codec -> `Link`, every frame in the tlog):
the `Link` watches the vehicle (heartbeat loss, mode, position) whichever back end commands it.

* `mavlink_direct` (`--backend pymavlink`, the default): our own codec and the sans-I/O
  `Bringup` sequencer; PX4 and ArduPilot.
* `mavsdk_backend` (`--backend mavsdk`, PX4 only): MAVSDK's in-process library on a
  `raw://` connection fed from the app's wire, so its frames are logged and filtered too.
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from companion.frames import PositionNed
from companion.wire.bringup import ABORT_AFTER_S, READY_WAIT_S, VEHICLE_WAIT_S
from companion.wire.link import Event, Link

if TYPE_CHECKING:
    from companion.wire.codec import Message


class BringupError(RuntimeError):
    """Bring-up stopped; the message carries the reason (the autopilot's STATUSTEXT if any)."""


class CommandError(RuntimeError):
    """An end action (land, return) was refused or never acknowledged."""


@dataclass(frozen=True, slots=True)
class Wire:
    """What a back end may use of the app: the link, the clock and the two ways out."""

    link: Link
    now_s: Callable[[], float]
    send: Callable[[Message], None]  # encode, log, write
    send_frame: Callable[[bytes], None]  # log, write an already encoded frame
    wake: Callable[[], None]  # poll the link now (a command was queued)
    #: False once the flight is released or done: nothing more may go out from us. The
    #: flight (`companion.flight.Flight.commanding`) is its one home.
    commanding: Callable[[], bool] = lambda: True
    #: Why the vehicle must not take off yet, or None: asked before arming. The flight
    #: (`companion.flight.Flight.launch_blocker`) is its one home.
    launch_hold: Callable[[], str | None] = lambda: None
    #: Where the back end says how bring-up goes (the process log, companion.log).
    log: logging.Logger = field(default_factory=lambda: logging.getLogger("companion"))


class Backend(ABC):
    name: str = "?"
    #: ``send_setpoint_now`` always sends (True): the setpoint stream is then a timer
    #: callback that sends in the loop iteration it wakes, rather than a task that needs a
    #: second iteration to resume (companion.app).
    sends_now: bool = False

    def __init__(
        self, wire: Wire, altitude_m: float, origin_required: bool,
        vehicle_wait_s: float = VEHICLE_WAIT_S,
        ready_wait_s: float = READY_WAIT_S,
    ) -> None:
        self.wire = wire
        self.vehicle_wait_s = vehicle_wait_s
        #: From the vehicle's first HEARTBEAT until it has a position and accepts arming.
        self.ready_wait_s = ready_wait_s
        self.altitude_m = altitude_m
        self.origin_required = origin_required

    @property
    def commanding(self) -> bool:
        return self.wire.commanding()

    @property
    def resumed(self) -> bool:
        """Bring-up found the vehicle armed and flying and took it over (no arming, no
        takeoff); False where a back end does not resume."""
        return False

    def on_frame(self, msg: Any) -> None:  # noqa: B027 - optional hook
        """Every decoded frame from the vehicle's system (after the link accepted it)."""

    def on_event(self, event: Event, now_s: float) -> None:  # noqa: B027 - optional hook
        """Every `Link` event."""

    def tick(self, now_s: float) -> None:  # noqa: B027 - optional hook
        """Called on every pump of the app (each input, each deadline)."""

    def next_deadline_s(self) -> float | None:
        """When `tick` next has work without new input (None: only on input)."""
        return None

    @abstractmethod
    async def bring_up(self) -> PositionNed:
        """Vehicle found, streams set, origin known, mode, armed, at altitude: the hover point.

        Raises BringupError with the reason."""

    @abstractmethod
    def bringup_target(self) -> PositionNed | None:
        """The setpoint to stream during bring-up (None: nothing yet)."""

    @abstractmethod
    async def send_setpoint(self, target: PositionNed, now_s: float) -> None: ...

    def send_setpoint_now(self, target: PositionNed, now_s: float) -> bool:
        """Send `target` at once, without awaiting, when this back end can (True): a new
        decision's target then leaves in the very callback that decided it. False: it cannot,
        and the setpoint task sends it (`send_setpoint`)."""
        return False

    @abstractmethod
    async def end(self, action: str) -> None:
        """Command "land" or "return"; return once accepted. Raises CommandError."""

    async def close(self) -> None:  # noqa: B027 - optional hook
        """Free what `bring_up` opened."""


def make_backend(
    name: str, wire: Wire, altitude_m: float, origin_required: bool,
    vehicle_wait_s: float = VEHICLE_WAIT_S,
    ready_wait_s: float = READY_WAIT_S,
    abort_after_s: float = ABORT_AFTER_S,
    extra_streams_hz: dict[int, float] | None = None,
) -> Backend:
    """``extra_streams_hz``: message id -> rate of streams asked for besides bring-up's own
    (the sensor sources' yaw); the MAVSDK back end asks for its own streams."""
    if name == "pymavlink":
        from companion.backends.mavlink_direct import MavlinkDirect

        return MavlinkDirect(wire, altitude_m, origin_required, vehicle_wait_s, ready_wait_s,
                             abort_after_s=abort_after_s, extra_streams_hz=extra_streams_hz)
    if name == "mavsdk":
        from companion.backends.mavsdk_backend import MavsdkBackend

        return MavsdkBackend(wire, altitude_m, origin_required, vehicle_wait_s, ready_wait_s,
                             abort_after_s=abort_after_s)
    raise ValueError(f"unknown back end {name!r} (pymavlink or mavsdk)")
