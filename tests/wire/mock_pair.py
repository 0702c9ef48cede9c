"""The companion's Link paired with the real mock endpoint through an in-memory byte pipe.

Companion side: ``companion.wire.codec.Codec`` and ``Link``. Vehicle side: the mock's own
``sim_vehicle.endpoint.Endpoint`` over a ``sim_vehicle.vehicle.Vehicle``, its frames packed
and parsed by ``sim_vehicle.codec`` (pymavlink's codec, as the server does). Both run on one
simulated clock advanced by ``Pair.step``; no sockets, no event loop.

The pipe is a link and may lose frames, by rule (``MockAutopilot.lose_to_vehicle`` and
``lose_to_companion``: a predicate on the decoded message): that is how a test drops
commands or STATUSTEXT. Anything else a test wants from the vehicle it configures on the real
one (parameters, limits, battery, GPS outages) or does as a second client would
(``MockAutopilot.set_mode``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.wire import link as L
from companion.wire.codec import Codec, SigningConfig
from sim_vehicle.codec import VehicleCodec
from sim_vehicle.endpoint import Endpoint, Outgoing
from sim_vehicle.faults import FaultModel
from sim_vehicle.vehicle import Personality, Vehicle

Loss = Callable[[Any], bool]

PERSONALITY = {L.Autopilot.PX4: Personality.PX4, L.Autopilot.ARDUPILOT: Personality.ARDUPILOT}


def lose_first(count: int, mtype: str) -> Loss:
    """A link that loses the first ``count`` messages of type ``mtype``."""
    left = [count]

    def lose(msg: Any) -> bool:
        if msg.get_type() == mtype and left[0] > 0:
            left[0] -= 1
            return True
        return False

    return lose


def lose_all(mtype: str) -> Loss:
    return lambda msg: msg.get_type() == mtype


class MockAutopilot:
    """The real mock vehicle at the far end of the pipe."""

    def __init__(self, vehicle: Vehicle, *, signing: SigningConfig | None = None) -> None:
        self.vehicle = vehicle
        self.endpoint = Endpoint(vehicle, faults=FaultModel())
        key = signing.secret_key if signing is not None else None
        self.codec = VehicleCodec(vehicle.system_id, self.endpoint.counters, signing_key=key,
                                  signing_timestamp_10us=1)
        self.parser = self.codec.parser()
        self.received: list[Any] = []  # everything the companion sent, as heard at this end
        self.sent: list[Any] = []  # everything this end sent, lost on the way or not
        self.lose_to_vehicle: Loss | None = None
        self.lose_to_companion: Loss | None = None
        self._replies: list[Outgoing] = []

    @classmethod
    def of(cls, autopilot: L.Autopilot, *, signing: SigningConfig | None = None,
           startup_s: float | None = 0.0, **vehicle_kw: Any) -> MockAutopilot:
        """A mock vehicle ready at boot (``startup_s=0``) unless a test asks for a start-up
        (None: the autopilot's real one; a number: that long until armable)."""
        return cls(Vehicle(PERSONALITY[autopilot], startup_s=startup_s, **vehicle_kw),
                   signing=signing)

    # --------------------------------------------------------------- from companion
    def receive_bytes(self, data: bytes, now_s: float) -> None:
        for msg in self.parser.feed(data):
            self.received.append(msg)
            if self.lose_to_vehicle is not None and self.lose_to_vehicle(msg):
                continue
            # The answers cross the pipe with the vehicle's next frames (one step later).
            self._replies += self.endpoint.receive(msg, now_s)

    def commands(self, command: int | None = None) -> list[Any]:
        return [
            m for m in self.received
            if m.get_type() == "COMMAND_LONG" and (command is None or m.command == command)
        ]

    # ----------------------------------------------------------------- to companion
    def step(self, now_s: float) -> bytes:
        out, self._replies = [*self._replies, *self.endpoint.poll(now_s)], []
        frames = []
        for item in out:
            self.sent.append(item.msg)
            if self.lose_to_companion is not None and self.lose_to_companion(item.msg):
                continue
            data = self.codec.pack(item.msg)
            if data is not None:
                frames.append(data)
        return b"".join(frames)

    # ----------------------------------------------------------------- the vehicle
    @property
    def armed(self) -> bool:
        return self.vehicle.armed

    @property
    def down_m(self) -> float:
        return self.vehicle.state.down_m

    @property
    def north_m(self) -> float:
        return self.vehicle.state.north_m

    @property
    def east_m(self) -> float:
        return self.vehicle.state.east_m

    def set_mode(self, custom_mode: int) -> None:
        """What a second client (a pilot, a ground station) would do."""
        self.vehicle.set_mode(custom_mode, self.vehicle.now_s)

    @property
    def heartbeats_on(self) -> bool:
        return self.endpoint.streams[mavlink.MAVLINK_MSG_ID_HEARTBEAT].interval_s > 0.0

    @heartbeats_on.setter
    def heartbeats_on(self, on: bool) -> None:
        self.endpoint.set_message_interval(
            mavlink.MAVLINK_MSG_ID_HEARTBEAT, 1.0 if on else 0.0, self.vehicle.now_s)


class Pair:
    """Companion (codec + Link) joined to a MockAutopilot through bytes, stepped in time."""

    def __init__(
        self,
        ap: MockAutopilot,
        config: L.LinkConfig | None = None,
        signing: SigningConfig | None = None,
    ) -> None:
        self.ap = ap
        self.config = config or L.LinkConfig(own_system_id=1, vehicle_system_id=1)
        self.codec = Codec(self.config.own_system_id, self.config.own_component_id,
                           signing=signing)
        self.link = L.Link(self.config)
        self.now_s = 0.0
        self.events: list[Any] = []
        self.sent: list[Any] = []
        self.planner_ok = False
        self.on_step: list[Any] = []
        self.listeners: list[Any] = []

    def send(self, msg: Any) -> None:
        """A companion message straight onto the pipe (a setpoint, say)."""
        self.sent.append(msg)
        self.ap.receive_bytes(self.codec.encode(msg), self.now_s)

    def step(self, dt_s: float = 0.05) -> None:
        self.now_s = round(self.now_s + dt_s, 9)
        now = self.now_s
        if self.planner_ok:
            self.link.planner_alive(now)
        for hook in self.on_step:
            hook(self)
        for msg in self.codec.feed(self.ap.step(now)):
            self.link.receive(msg, now)
        beat = self.link.heartbeat(now)
        for msg in [*self.link.poll(now), *([beat] if beat is not None else [])]:
            self.send(msg)
        for event in self.link.events():
            self.events.append(event)
            for listener in self.listeners:
                listener(event, now)

    def run(self, duration_s: float, dt_s: float = 0.05) -> None:
        end = self.now_s + duration_s
        while self.now_s < end - 1e-9:
            self.step(dt_s)

    def of_type(self, cls: type) -> list[Any]:
        return [e for e in self.events if isinstance(e, cls)]
