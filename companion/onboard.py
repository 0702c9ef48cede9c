"""The companion's sans-I/O core: the link, the back end's bring-up and the flight, pumped
together. The asyncio app (`companion.app`) and the in-memory tests drive the same object:

    core.receive(msg, now_s) -> bool      one decoded message from the vehicle's wire; True
                                          when a pump is due (the link acts on its type)
    core.pump(now_s) -> list[Message]     advance everything to now_s; the messages to send
                                          (commands, our HEARTBEAT), in order
    core.flight.effects()                 what the flight asks of its owner (see flight.py)
    core.next_deadline_s()                when `pump` next has work without new input

One pump: the link's timers and queued commands; every link event to the back end (its
bring-up) and then to the flight; the back end's timers; the flight's; the planner reported
alive, so our HEARTBEAT flows (if the pump stops being called, it stops).
"""

from __future__ import annotations

from typing import Any, Protocol

from companion.flight import Flight
from companion.wire.codec import Message
from companion.wire.link import HANDLED_MESSAGES, Event, Link

#: A command queued by an event goes out in the same pump; its own events at most this
#: many rounds deep (a round without output and events ends the pump at once).
MAX_ROUNDS = 4


class BackendHooks(Protocol):
    """What the core needs of a back end (companion.backends.Backend has it)."""

    def on_frame(self, msg: Any) -> None: ...

    def on_event(self, event: Event, now_s: float) -> None: ...

    def tick(self, now_s: float) -> None: ...

    def next_deadline_s(self) -> float | None: ...


class Onboard:
    def __init__(self, link: Link, flight: Flight, backend: BackendHooks) -> None:
        self.link = link
        self.flight = flight
        self.backend = backend

    def receive(self, msg: Message, now_s: float) -> bool:
        if not self.link.receive(msg, now_s):
            return False  # another system, or before our vehicle was found
        self.backend.on_frame(msg)
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED":
            self.flight.on_position(float(msg.x), float(msg.y), float(msg.z), now_s)
        # Only a message the link acts on can move the link, bring-up or the flight on; the
        # rest (ATTITUDE, SYS_STATUS, ...) wait for the next deadline, unless the frame
        # brought the link back (liveness counts every frame of the vehicle's).
        return kind in HANDLED_MESSAGES or self.link.has_events

    def pump(self, now_s: float) -> list[Message]:
        link, backend, flight = self.link, self.backend, self.flight
        sent: list[Message] = []
        for _ in range(MAX_ROUNDS):
            out = link.poll(now_s)
            sent += out
            events = link.events()
            for event in events:
                backend.on_event(event, now_s)
                flight.on_link_event(event, now_s)
            backend.tick(now_s)
            if not out and not events:
                break
        flight.poll(now_s)
        sent += link.poll(now_s)  # what the flight queued (retaking control) goes out now
        link.planner_alive(now_s)
        beat = link.heartbeat(now_s)
        if beat is not None:
            sent.append(beat)
        return sent

    def next_deadline_s(self) -> float | None:
        times = [t for t in (self.link.next_deadline_s(), self.link.next_heartbeat_s(),
                             self.backend.next_deadline_s(), self.flight.next_deadline_s())
                 if t is not None]
        return min(times) if times else None


__all__ = ["BackendHooks", "Onboard"]
