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
alive, so our HEARTBEAT flows (if the pump stops being called, it stops); last, the
ground station's STATUSTEXT (`StatusTexts`: phase changes, holds and their reasons, geofence
clamps, and what the perception sources report), rate limited.
"""

from __future__ import annotations

from collections import deque
from typing import Any, Protocol

from companion.flight import Flight, Phase, Record
from companion.wire.codec import Message, dialect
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


MAV_SEVERITY_WARNING: int = dialect.MAV_SEVERITY_WARNING
MAV_SEVERITY_NOTICE: int = dialect.MAV_SEVERITY_NOTICE
MAV_SEVERITY_INFO: int = dialect.MAV_SEVERITY_INFO
STATUSTEXT_LEN = 50  # STATUSTEXT.text: 50 chars, not NUL-terminated when full
#: The ground station's rate limit: a burst of this many, then one per interval. A flapping
#: hold must not flood a telemetry radio (QGroundControl and MAVProxy show every one).
STATUS_BURST = 4
STATUS_INTERVAL_S = 1.0
STATUS_QUEUE = 16  # texts waiting beyond this: the oldest go (counted)


class StatusTexts:
    """What the ground station sees of the companion: STATUSTEXT from its own component,
    rate limited (a token bucket). Built from the flight's state (phase changes, hold
    reasons) and its records (geofence clamps), and from what the owner adds with `note`
    (perception sources: a peer lost, ADS-B traffic, a bad fire perimeter)."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.sent = 0
        self.dropped = 0
        self._queue: deque[tuple[int, str]] = deque()
        self._tokens = float(STATUS_BURST)
        self._tokens_at_s: float | None = None
        self._phase: Phase | None = None
        self._holds: frozenset[str] = frozenset()
        self._launch_hold: str | None = None

    def note(self, text: str, severity: int = MAV_SEVERITY_INFO) -> None:
        if len(self._queue) >= STATUS_QUEUE:
            self._queue.popleft()
            self.dropped += 1
        self._queue.append((severity, f"{self.prefix}{text}"[:STATUSTEXT_LEN]))

    def observe(self, flight: Flight) -> None:
        """Phase changes and the pilot's hold reasons, since the last call."""
        if flight.phase is not self._phase:
            if self._phase is not None:
                self.note(f"phase {flight.phase.value}", MAV_SEVERITY_INFO)
            self._phase = flight.phase
        if flight.launch_hold != self._launch_hold:
            if flight.launch_hold is not None and self._launch_hold is None:
                self.note("take-off held: obstacle by the launch", MAV_SEVERITY_WARNING)
            elif flight.launch_hold is None:
                self.note("take-off clear", MAV_SEVERITY_NOTICE)
            self._launch_hold = flight.launch_hold
        holds = flight.pilot.hold_reasons if flight.pilot is not None else frozenset()
        if holds != self._holds:
            for reason in sorted(holds - self._holds):
                self.note(f"hold: {_HOLD_TEXT.get(reason, reason)}", MAV_SEVERITY_WARNING)
            if self._holds and not holds:
                self.note("resumed", MAV_SEVERITY_NOTICE)
            self._holds = holds

    def on_record(self, record: Record) -> None:
        """A flight record: a geofence clamp is worth telling."""
        if record.kind == "event" and record.fields.get("kind") == "clamp":
            self.note("geofence clamp", MAV_SEVERITY_WARNING)

    def poll(self, now_s: float) -> list[Message]:
        if self._tokens_at_s is not None:
            self._tokens = min(float(STATUS_BURST), self._tokens
                               + (now_s - self._tokens_at_s) / STATUS_INTERVAL_S)
        self._tokens_at_s = now_s
        out: list[Message] = []
        while self._queue and self._tokens >= 1.0:
            severity, text = self._queue.popleft()
            self._tokens -= 1.0
            out.append(dialect.MAVLink_statustext_message(severity, text.encode("ascii",
                                                                                "replace")))
        self.sent += len(out)
        return out

    def next_deadline_s(self) -> float | None:
        if not self._queue or self._tokens_at_s is None:
            return None
        return self._tokens_at_s + max(0.0, 1.0 - self._tokens) * STATUS_INTERVAL_S


_HOLD_TEXT = {"stale": "perception stale", "invalid": "perception invalid",
              "link": "vehicle link down"}


class Onboard:
    def __init__(self, link: Link, flight: Flight, backend: BackendHooks,
                 status: StatusTexts | None = None) -> None:
        self.link = link
        self.flight = flight
        self.backend = backend
        self.status = status

    def receive(self, msg: Message, now_s: float) -> bool:
        if not self.link.receive(msg, now_s):
            return False  # another system, or before our vehicle was found
        self.backend.on_frame(msg)
        kind = msg.get_type()
        # Only a message the link acts on can move the link, bring-up or the flight on; the
        # rest (ATTITUDE, SYS_STATUS, ...) wait for the next deadline, unless the frame
        # brought the link back (liveness counts every frame of the vehicle's). A position,
        # the most frequent, only when the flight has work on it (bring-up, an arrival).
        if kind == "LOCAL_POSITION_NED":
            return (self.flight.on_position(float(msg.x), float(msg.y), float(msg.z), now_s)
                    or self.link.has_events)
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
        if self.status is not None:
            self.status.observe(flight)
            sent += self.status.poll(now_s)
        return sent

    def next_deadline_s(self) -> float | None:
        times = [t for t in (self.link.next_deadline_s(), self.link.next_heartbeat_s(),
                             self.backend.next_deadline_s(), self.flight.next_deadline_s(),
                             self.status.next_deadline_s() if self.status else None)
                 if t is not None]
        return min(times) if times else None


__all__ = ["BackendHooks", "Onboard", "StatusTexts"]
