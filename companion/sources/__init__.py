"""Perception from the drone's own MAVLink sensors, the team's network and a fire perimeter
file (``companion run ... --perception sensors``, docs/perception.md "Sensor sources").

One module per source, each a sans-I/O object driven with the companion's clock:

    source.receive(msg, now_s)     one decoded MAVLink message (the source picks its own)
    source.poll(now_s)             fade, expire, check; returns nothing
    source.next_deadline_s()       when `poll` next has work without new input
    source.fresh(now_s)            whether the observation may be composed now
    source.events()                what happened since the last call (log records)

`companion.sources.compose.SensorPerception` composes them into the schema-1 datagram the
planner gets from the datagram feed, so that everything after it (validation, staleness,
holds, the mission log, replay) is the same path.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True, slots=True)
class SourceEvent:
    """One thing a source reports to the log (and, when ``notify``, to the ground station)."""

    time_s: float
    source: str  # peers | obstacles | adsb | fire
    kind: str  # e.g. rejected, lost, found, traffic, clear, updated, stale
    detail: str
    notify: bool = False  # worth a STATUSTEXT

    def record(self) -> dict[str, Any]:
        return {"record": "event", "kind": "source", "time_s": self.time_s,
                "source": self.source, "what": self.kind, "detail": self.detail}


@dataclass
class SourceBase:
    """Counters and the event queue every source has."""

    name: str = ""
    accepted: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    _events: list[SourceEvent] = field(default_factory=list)

    def _emit(self, now_s: float, kind: str, detail: str, notify: bool = False) -> None:
        self._events.append(SourceEvent(now_s, self.name, kind, detail, notify))

    def _reject(self, now_s: float, reason: str, detail: str) -> None:
        self.rejected[reason] += 1
        self._emit(now_s, "rejected", f"{reason}: {detail}")

    def events(self) -> list[SourceEvent]:
        out, self._events = self._events, []
        return out

    def counters(self) -> dict[str, Any]:
        return {"accepted": self.accepted, "rejected": dict(self.rejected)}


__all__ = ["SourceBase", "SourceEvent"]
