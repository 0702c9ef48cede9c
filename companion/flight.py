"""One drone's flight, as a sans-I/O state machine: every phase and transition in one table.

`Flight` holds the policy of a companion process: when bring-up counts as done or failed,
when the planner (`Pilot`) decides, what a signal, a pilot's mode change or a lost link does,
how the flight ends, and the exit code. It reads no clock and does no I/O. Its owner (the
asyncio app, a test, a simulation) drives it with the companion's clock:

    flight.on_link_event(event, now_s)        every `Link` event (after the back end saw it)
    flight.on_position(north_m, east_m, down_m, now_s) -> bool   LOCAL_POSITION_NED (True:
                                              poll has work on it)
    flight.on_datagram(data, now_s) -> Percept | Rejection   one perception datagram
    flight.bringup_done(hover, now_s); flight.bringup_failed(reason, now_s)
    flight.end_accepted(now_s); flight.end_refused(reason, now_s)
    flight.on_signal(name, now_s)             SIGINT / SIGTERM
    flight.poll(now_s)                        timers: decisions, monitoring, the end hold
    flight.effects() -> list[Effect]          what the owner must now do, in order
    flight.setpoint(now_s, bringup_target) -> PositionNed | None   what the stream sends now
    flight.next_deadline_s() -> float | None  when `poll` next has work without new input

Effects: `Record` (a decisions.jsonl line), `Decided` (a new target: stream it, then log the
decision), `CommandEnd` (send "land" or "return" and report back), `CancelBringup`, and
`Exit` (stop, with the exit code). Commands that need no answer (retaking control) are
queued on the `Link` directly; the owner polls the link after every input anyway.

Phases (`Phase`), and `TRANSITIONS`, the only way between them:

    BRINGUP -> FLYING <-> HOLDING -> MONITORING -> END_HOLD -> ENDING -> AWAITING_DISARM
            -> DONE;  FLYING/HOLDING/MONITORING/END_HOLD -> RELEASED -> DONE
    FLYING/HOLDING/MONITORING -> END_HOLD on `abort_after_s`

* BRINGUP: the back end brings the vehicle up; its own target is streamed. A signal with the
  vehicle armed (climbing) cuts it short and ends at once; unarmed, the process just exits.
  A failure with the vehicle armed (a transient outlasted `abort_after_s` in the climb) is
  not left to the autopilot's failsafe: the end action is commanded (exit 3 all the same).
* FLYING / HOLDING: the pilot decides; HOLDING while it holds (stale or invalid perception,
  vehicle link down), streaming the point where the hold began, and FLYING again when the
  cause clears. A hold longer than `[companion] abort_after_s` aborts: hold, then the end
  action (exit 6).
* MONITORING: settled over the zone; after `monitor_s` (and only with the link up) the end;
  the link down for longer than `abort_after_s` aborts as above. The safe variant's pilot
  goes on deciding meanwhile (`Pilot.guarding`): its safety layer keeps the hovering drone
  clear of what closes in, and its holds are its own.
* END_HOLD: hold `HOLD_BEFORE_END_S` so the vehicle stops, then the end command.
* ENDING: the end command is out, not yet accepted (from here a mode change is ours). A
  refused or unanswered end command is asked again every `END_RETRY_S` (still holding) for
  up to `abort_after_s`, counted from the link loss when the vehicle is silent (the loss that
  already lasted `abort_after_s` is not granted it again); when the vehicle is meanwhile out
  of OFFBOARD/GUIDED, the command took effect and only its answer was lost.
* AWAITING_DISARM: accepted; no more setpoints; wait (bounded) for the disarm.
* RELEASED: somebody else flies the vehicle (a mode change away from OFFBOARD/GUIDED, or
  the link back in another mode): no setpoint, no command from us, ever again; with
  `retake_control` the mode is asked back instead and the phase does not change. A mode the
  autopilot's own failsafe chose (HEARTBEAT system_status CRITICAL: PX4's offboard-loss
  action after our stream lapsed over a link drop) is no pilot's: it is always asked back.
  A disarm that is not ours (the failsafe landed the vehicle, or somebody disarmed it)
  releases too, and ends the flight at once (exit 4): a disarmed vehicle is never re-armed.
* DONE: the exit code is decided.

Exit codes: 0 done, 1 an end command refused (for `abort_after_s`) or no disarm, 3 bring-up
failed (a transient there lasting longer than `abort_after_s` included), 4 released and then
disarmed by the pilot, 5 a signal, 6 aborted: a hold or a link loss in flight lasted longer
than `abort_after_s` (the end action was commanded).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np

from companion.frames import LocalFrame, PositionNed, vehicle_origin
from companion.mission import Mission
from companion.perception import Area, Percept, PerceptionFeed, Rejection
from companion.pilot import FrameMap, Pilot, PilotDecision, launch_blocker
from companion.wire.link import (
    ArmedChanged,
    CommandFailed,
    Event,
    Heartbeat,
    LandedStateChanged,
    Link,
    LinkLost,
    LinkRestored,
    ModeChanged,
    StatusText,
    external_control_mode_command,
)

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_BRINGUP = 3
EXIT_RELEASED = 4
EXIT_SIGNAL = 5
EXIT_ABORTED = 6

END_RETRY_S = 1.0  # a refused or unanswered end command is asked again after this pause

HOLD_BEFORE_END_S = 0.5  # "hold, then land": let the vehicle stop before the end command
END_TIMEOUT_S = 180.0  # after the end command is accepted, wait this long for the disarm


class Phase(Enum):
    BRINGUP = "bring-up"
    FLYING = "flying"
    HOLDING = "holding"
    MONITORING = "monitoring"
    END_HOLD = "end hold"
    ENDING = "ending"
    AWAITING_DISARM = "awaiting disarm"
    RELEASED = "released"
    DONE = "done"


class Trigger(Enum):
    BRINGUP_DONE = "bring-up done"
    BRINGUP_FAILED = "bring-up failed"
    BRINGUP_FAILED_ARMED = "bring-up failed, vehicle armed"
    HOLD = "hold"
    RESUME = "resume"
    SETTLED = "settled"
    MONITOR_DONE = "monitor done"
    SIGNAL = "signal"
    SIGNAL_UNARMED = "signal, vehicle not armed"
    HOLD_OVER = "end hold over"
    NOT_ARMED = "vehicle not armed"
    END_ACCEPTED = "end accepted"
    END_REFUSED = "end refused"
    DISARMED = "disarmed"
    END_TIMEOUT = "no disarm"
    RELEASE = "release"
    SECOND_SIGNAL = "second signal"
    ABORT = "abort_after_s"


P, T = Phase, Trigger
_ANY_LIVE = (P.BRINGUP, P.FLYING, P.HOLDING, P.MONITORING, P.END_HOLD, P.ENDING,
             P.AWAITING_DISARM, P.RELEASED)

#: (phase, trigger) -> next phase. Anything not here is a bug and raises.
TRANSITIONS: dict[tuple[Phase, Trigger], Phase] = {
    (P.BRINGUP, T.BRINGUP_DONE): P.FLYING,
    (P.BRINGUP, T.BRINGUP_FAILED): P.DONE,
    (P.BRINGUP, T.BRINGUP_FAILED_ARMED): P.END_HOLD,  # not left armed to the failsafe
    (P.BRINGUP, T.SIGNAL): P.END_HOLD,  # armed, climbing: no waiting for the climb
    (P.BRINGUP, T.SIGNAL_UNARMED): P.DONE,
    (P.FLYING, T.HOLD): P.HOLDING,
    (P.HOLDING, T.RESUME): P.FLYING,
    (P.FLYING, T.SETTLED): P.MONITORING,
    (P.MONITORING, T.MONITOR_DONE): P.END_HOLD,
    (P.FLYING, T.SIGNAL): P.END_HOLD,
    (P.HOLDING, T.SIGNAL): P.END_HOLD,
    (P.MONITORING, T.SIGNAL): P.END_HOLD,
    (P.FLYING, T.ABORT): P.END_HOLD,  # a transient outlasted abort_after_s
    (P.HOLDING, T.ABORT): P.END_HOLD,
    (P.MONITORING, T.ABORT): P.END_HOLD,
    (P.FLYING, T.RELEASE): P.RELEASED,
    (P.HOLDING, T.RELEASE): P.RELEASED,
    (P.MONITORING, T.RELEASE): P.RELEASED,
    (P.END_HOLD, T.RELEASE): P.DONE,  # the pilot's mode change wins: nothing more from us
    (P.END_HOLD, T.NOT_ARMED): P.DONE,
    (P.END_HOLD, T.HOLD_OVER): P.ENDING,
    (P.ENDING, T.END_ACCEPTED): P.AWAITING_DISARM,
    (P.ENDING, T.END_REFUSED): P.DONE,
    (P.AWAITING_DISARM, T.DISARMED): P.DONE,
    (P.AWAITING_DISARM, T.END_TIMEOUT): P.DONE,
    (P.RELEASED, T.DISARMED): P.DONE,
    (P.RELEASED, T.SIGNAL): P.DONE,  # someone else flies it: a signal ends us, no command
    **{(phase, T.SECOND_SIGNAL): P.DONE for phase in _ANY_LIVE},
}
del P, T

#: Phases in which a mode change away from external control by anyone else releases us.
#: (From ENDING on the mode change is our own end command's.)
_RELEASABLE = frozenset({Phase.FLYING, Phase.HOLDING, Phase.MONITORING, Phase.END_HOLD})
#: Phases in which the pilot exists and the stream sends its target.
_PILOT_STREAMS = frozenset({Phase.FLYING, Phase.HOLDING, Phase.MONITORING, Phase.END_HOLD,
                            Phase.ENDING})


class TransitionError(RuntimeError):
    """A trigger that the table does not allow in the current phase (a bug)."""


# ---------------------------------------------------------------------------- effects
@dataclass(frozen=True, slots=True)
class Record:
    """One line of decisions.jsonl: {"record": kind, "time_s": time_s, **fields}."""

    kind: str  # start | event | settled | end
    time_s: float
    fields: dict[str, Any]


@dataclass(frozen=True, slots=True)
class Decided:
    """A new target: stream it at once, then log `decision.record()`."""

    decision: PilotDecision


@dataclass(frozen=True, slots=True)
class CommandEnd:
    """Send the end action ("land" or "return"); answer with end_accepted / end_refused."""

    action: str


@dataclass(frozen=True, slots=True)
class CancelBringup:
    """Stop the back end's bring-up (a signal cut it short)."""


@dataclass(frozen=True, slots=True)
class Exit:
    code: int


Effect = Record | Decided | CommandEnd | CancelBringup | Exit


@dataclass(frozen=True, slots=True)
class FlightConfig:
    end_timeout_s: float = END_TIMEOUT_S
    hold_before_end_s: float = HOLD_BEFORE_END_S


class Flight:
    """See the module docstring."""

    def __init__(self, mission: Mission, drone_id: str, link: Link,
                 config: FlightConfig | None = None,
                 logger: logging.Logger | None = None) -> None:
        self.mission = mission
        self.drone_id = drone_id
        self.link = link
        self.config = config or FlightConfig()
        self.log = logger or logging.getLogger(f"companion.{drone_id}")
        co = mission.companion
        self.feed = PerceptionFeed(drone_id, co.stale_after_s,
                                   area=mission_area(mission, FrameMap(None, None)))
        self.pilot: Pilot | None = None
        self.phase = Phase.BRINGUP
        self.exit_code = EXIT_OK
        self._signals_seen = 0
        self._effects: list[Effect] = []
        self._end_action: str | None = None
        self._end_why = ""
        self._phase_since_s = 0.0
        self._retaking = False  # a retake's mode request is out; the mode not yet back
        self._retake_token: int | None = None
        self._retake_since_s: float | None = None  # the first retake of this departure
        self._retake_retry_s: float | None = None  # a refused retake is asked again then
        self._link_down_since_s: float | None = None
        self._end_refused_since_s: float | None = None  # the first refusal of the end
        self._end_retry_s: float | None = None  # when the end command is asked again
        #: The earlier run's log folder when this run continues it (set by the owner).
        self.earlier_run: str | None = None
        self.resumed = False  # bring-up took over a vehicle already flying
        self._failed_hold: PositionNed | None = None  # bring-up failed armed: hold here
        #: Why take-off is held (`launch_blocker`), or None.
        self.launch_hold: str | None = None

    # ---------------------------------------------------------------- queries
    @property
    def done(self) -> bool:
        return self.phase is Phase.DONE

    @property
    def commanding(self) -> bool:
        """False once released or done: nothing more goes out from us."""
        return self.phase not in (Phase.RELEASED, Phase.DONE)

    def status(self) -> str:
        """One line for the process log: the phase, the holds, the pilot's and the
        perception's counters."""
        p = self.pilot
        holds = f" hold={sorted(p.hold_reasons)}" if p is not None and p.holding else ""
        counts = "" if p is None else f" {p.counters}"
        return (f"phase={self.phase.value}{holds}{counts} perception ok={self.feed.accepted} "
                f"rejected={dict(self.feed.rejected)}")

    def effects(self) -> list[Effect]:
        out, self._effects = self._effects, []
        return out

    def setpoint(self, now_s: float, bringup_target: PositionNed | None) -> PositionNed | None:
        """What the stream sends now (vehicle frame); None: nothing."""
        ph = self.phase
        if ph is Phase.BRINGUP or (self.pilot is None and ph in (Phase.END_HOLD, Phase.ENDING)):
            # A signal cut bring-up short: its target until the end; a failed one has none
            # left: hold where the vehicle was when it failed.
            return bringup_target if bringup_target is not None else self._failed_hold
        if ph in _PILOT_STREAMS and self.pilot is not None:
            return self.pilot.setpoint(now_s)
        return None  # released, done, or the autopilot flies the end action itself

    def next_deadline_s(self) -> float | None:
        times: list[float] = []
        ph = self.phase
        if ph in (Phase.FLYING, Phase.HOLDING) and self.pilot is not None:
            d = self.pilot.next_deadline_s()
            if d is not None:
                times.append(d)
        elif ph is Phase.MONITORING and self.pilot is not None:
            d = self.pilot.next_deadline_s()  # a guarding pilot's decisions (safe variant)
            if d is not None:
                times.append(d)
            if self.pilot.link_up:
                assert self.pilot.settled_at_s is not None
                times.append(self.pilot.settled_at_s + self.mission.companion.monitor_s)
        elif ph is Phase.END_HOLD:
            times.append(self._phase_since_s + self.config.hold_before_end_s)
        elif ph is Phase.ENDING and self._end_retry_s is not None:
            times.append(self._end_retry_s)
        elif ph is Phase.AWAITING_DISARM:
            times.append(self._phase_since_s + self.config.end_timeout_s)
        abort = self._abort_deadline_s()
        if abort is not None:
            times.append(abort)
        if self._retake_retry_s is not None:
            times.append(self._retake_retry_s)
        return min(times) if times else None

    def _abort_deadline_s(self) -> float | None:
        """When the current transient outlasts `abort_after_s` (None: none under way)."""
        p, ph = self.pilot, self.phase
        since = None
        if p is not None and ph in (Phase.FLYING, Phase.HOLDING):
            since = p.hold_since_s
        elif p is not None and ph is Phase.MONITORING and not p.link_up:
            since = self._link_down_since_s
        return None if since is None else since + self.mission.companion.abort_after_s

    def launch_blocker(self) -> str | None:
        """Why the vehicle must not take off now, from the newest percept and where the
        vehicle stands (`companion.pilot.launch_blocker`: the safe variant's rule; the
        paper's takes off as it always did), or None. Bring-up asks before arming."""
        lp = self.link.vehicle.local_position
        reason = None
        if self.phase is Phase.BRINGUP and lp is not None:
            reason = launch_blocker(self.mission, self.feed.latest, lp.north_m, lp.east_m)
        if reason != self.launch_hold:
            if reason is not None and self.launch_hold is None:
                self.log.warning("take-off held: %s", reason)
            elif reason is None:
                self.log.info("take-off clear")
            self.launch_hold = reason
        return reason

    # ---------------------------------------------------------------- inputs
    def on_datagram(self, data: bytes, now_s: float) -> Percept | Rejection:
        item = self.feed.receive(data, now_s)
        if isinstance(item, Rejection) and item.reason != "seq":
            self.log.warning("perception rejected (%s): %s", item.reason, item.detail)
        if self.pilot is not None:
            self.pilot.on_perception(item, now_s)
        return item

    def on_position(self, north_m: float, east_m: float, down_m: float, now_s: float) -> bool:
        """True when `poll` has work on this position: bring-up (its back end watches the
        climb), or an arrival the pilot watches for. Otherwise a position waits for the next
        input or deadline, as every message the link does not act on does."""
        pilot = self.pilot
        if pilot is None:
            return self.phase is Phase.BRINGUP
        pilot.on_position(north_m, east_m, down_m, now_s)
        return self.phase is Phase.BRINGUP or pilot.position_matters()

    def on_link_event(self, event: Event, now_s: float) -> None:
        if isinstance(event, Heartbeat):
            return
        if isinstance(event, StatusText):
            self.log.info("vehicle says: %s", event.text)
            return
        self.log.info("link: %s", describe(event))
        if isinstance(event, CommandFailed):
            self.log.warning("command failed: %s", event.reason)
        if isinstance(event, ArmedChanged) and not event.armed:
            if self.phase is Phase.AWAITING_DISARM:
                self._finish_end(now_s)
            elif self.phase is Phase.RELEASED:
                self._released_disarmed(now_s)
            elif self.phase in _RELEASABLE:
                # Not by us: the autopilot's failsafe landed it (PX4 after a GPS outage in
                # OFFBOARD), or a pilot or the ground station disarmed it. A vehicle on the
                # ground disarmed is not ours to arm and take off again: done (exit 4).
                self._let_go(now_s, "the vehicle disarmed")
            return
        if isinstance(event, LinkLost):
            self._link_down_since_s = now_s  # in every phase: an end command's limit too
        elif isinstance(event, LinkRestored):
            self._link_down_since_s = None
        if self.pilot is None or not self.commanding:
            return  # bring-up handles the link itself; released: not ours any more
        if isinstance(event, LinkLost):
            self.pilot.set_link_up(False, now_s)
            self._record(now_s, "event", kind="link_lost", silent_s=event.silent_s)
        elif isinstance(event, LinkRestored):
            mode = self.link.vehicle.mode
            if mode is not None and mode.is_external_control:
                self.pilot.set_link_up(True, now_s)
                self._record(now_s, "event", kind="link_restored", down_s=event.down_s)
            elif self.phase in _RELEASABLE:
                # Back, but in somebody else's mode: released, or (retake_control, or the
                # autopilot's own failsafe) the link counts as up again and the mode is
                # asked back.
                if self.mission.companion.retake_control or self.link.vehicle.in_failsafe:
                    self.pilot.set_link_up(True, now_s)
                self._release(now_s, f"link back in mode {mode.name if mode else '?'}")
        elif isinstance(event, ModeChanged) and event.mode.is_external_control:
            self._retaking = False
            self._retake_since_s = self._retake_retry_s = None
        elif isinstance(event, CommandFailed) and event.token == self._retake_token:
            # Refused or unanswered: ask again shortly (bounded by abort_after_s).
            self._retaking = False
            self._retake_retry_s = now_s + END_RETRY_S
        elif isinstance(event, ModeChanged) and self.phase in _RELEASABLE:
            self._release(now_s, f"mode changed to {event.mode.name}")

    def bringup_done(self, hover: PositionNed, now_s: float, resumed: bool = False) -> None:
        """Bring-up is done at `hover`; `resumed`: it took over a vehicle already flying
        (a restarted companion): the planner starts afresh from the cell under it."""
        if self.phase is not Phase.BRINGUP:
            return  # a signal already ended bring-up
        self.resumed = resumed
        fm = self._frame_map()
        self.feed.area = mission_area(self.mission, fm)
        pilot = Pilot(self.mission, self.drone_id, fm)
        pilot.on_position(hover.north_m, hover.east_m, hover.down_m, now_s)
        lp = self.link.vehicle.local_position
        if lp is not None:
            pilot.on_position(lp.north_m, lp.east_m, lp.down_m, now_s)
        pilot.start(now_s, hover.north_m, hover.east_m)
        if self.feed.latest is not None:
            pilot.on_perception(self.feed.latest, self.feed.latest.receive_time_s)
        assert pilot.start_record is not None
        self.pilot = pilot
        chain: dict[str, Any] = {}
        if resumed:
            chain["resumed"] = True
        if self.earlier_run is not None:
            chain["earlier_run"] = self.earlier_run
        self._record(now_s, "start", **{k: v for k, v in pilot.start_record.items()
                                         if k not in ("record", "time_s")},
                     autopilot=self.link.vehicle.autopilot.value, **chain)
        if resumed:
            self.log.info("took over a vehicle already flying: no arming, no takeoff")
        self.log.info("bring-up done at (%.1f, %.1f, %.1f); deciding", hover.north_m,
                      hover.east_m, hover.down_m)
        self._to(Trigger.BRINGUP_DONE, now_s)
        self.poll(now_s)

    def bringup_failed(self, reason: str, now_s: float) -> None:
        if self.phase is not Phase.BRINGUP:
            return
        self.log.error("bring-up failed: %s", reason)
        self.exit_code = EXIT_BRINGUP
        if self.link.vehicle.armed:
            # Armed (climbing, or taken over in the air): land or return rather than leave
            # it to the autopilot's failsafe; the end record follows the end command.
            lp = self.link.vehicle.local_position
            if lp is not None:
                self._failed_hold = PositionNed(lp.north_m, lp.east_m, lp.down_m)
            self._begin_end(Trigger.BRINGUP_FAILED_ARMED, self.mission.companion.end_action,
                            f"bring-up failed: {reason}", now_s)
            return
        self._record(now_s, "end", reason=f"bring-up failed: {reason}")
        self._to(Trigger.BRINGUP_FAILED, now_s)

    def end_accepted(self, now_s: float) -> None:
        if self.phase is not Phase.ENDING:
            return
        self.log.info("%s accepted; waiting for the disarm", self._end_action)
        self._to(Trigger.END_ACCEPTED, now_s)
        if not self.link.vehicle.armed:
            self._finish_end(now_s)

    def end_refused(self, reason: str, now_s: float) -> None:
        if self.phase is not Phase.ENDING:
            return
        if self._end_refused_since_s is None:
            self._end_refused_since_s = now_s
        limit_s = self.mission.companion.abort_after_s
        since_s = self._end_refused_since_s
        if self._link_down_since_s is not None:
            # Unanswered with the vehicle silent: the transient is the link loss, whose
            # abort_after_s (which began this end, in flight or in bring-up) is not granted
            # twice: one attempt, then give up (it took up to 2x abort_after_s).
            since_s = min(since_s, self._link_down_since_s)
        if now_s + END_RETRY_S < since_s + limit_s:
            # Lost on a bad link, or refused for now: hold (the stream goes on) and ask again.
            self.log.warning("%s refused: %s; holding, asking again in %g s", self._end_action,
                             reason, END_RETRY_S)
            self._record(now_s, "event", kind="end_retry", detail=reason)
            self._end_retry_s = now_s + END_RETRY_S
            return
        self.log.error("%s refused: %s; holding", self._end_action, reason)
        self._record(now_s, "end", reason=self._end_why, action=self._end_action, error=reason)
        if self.exit_code not in (EXIT_ABORTED, EXIT_BRINGUP):
            self.exit_code = EXIT_ERROR
        self._to(Trigger.END_REFUSED, now_s)

    def on_signal(self, name: str, now_s: float) -> None:
        if self.done:
            return
        self._signals_seen += 1
        if self._signals_seen > 1:
            self.log.error("second %s: exiting now", name)
            self._record(now_s, "end", reason=f"second signal {name}", action="none")
            self.exit_code = EXIT_SIGNAL
            self._to(Trigger.SECOND_SIGNAL, now_s)
            return
        self.exit_code = EXIT_SIGNAL
        on_signal = self.mission.companion.on_signal
        ph = self.phase
        if ph is Phase.RELEASED:
            self.log.info("%s after release: exiting, the vehicle is left as it is", name)
            self._record(now_s, "end", reason=f"signal {name} after release",
                         action="none (released)")
            self._to(Trigger.SIGNAL, now_s)
            return
        if ph not in (Phase.BRINGUP, Phase.FLYING, Phase.HOLDING, Phase.MONITORING):
            return  # already ending: the end goes on
        self.log.warning("%s: hold, then %s", name, on_signal)
        if ph is Phase.BRINGUP:
            self._effects.append(CancelBringup())
            if not self.link.vehicle.armed:
                self._record(now_s, "end", reason=f"signal {name} in bring-up, vehicle not armed",
                             action="none")
                self._to(Trigger.SIGNAL_UNARMED, now_s)
                return
        else:
            assert self.pilot is not None
            self.pilot.freeze(now_s)
            self._drain_pilot_events(now_s)  # a hold clamped into the geofence says so
            self._record(now_s, "event", kind="end", detail=f"{on_signal}: {name}", at_s=now_s)
        self._begin_end(Trigger.SIGNAL, on_signal, f"signal {name}", now_s)

    # ---------------------------------------------------------------- poll
    def poll(self, now_s: float) -> None:
        self._retake_due(now_s)
        ph = self.phase
        if ph in (Phase.FLYING, Phase.HOLDING):
            self._poll_pilot(now_s)
        elif ph is Phase.MONITORING:
            pilot = self.pilot
            assert pilot is not None
            assert pilot.settled_at_s is not None
            if pilot.guarding:
                self._poll_pilot(now_s)  # still guarded while it watches (safe variant)
            # The end command needs the link: with the vehicle silent, keep holding.
            if self._abort_due(now_s):
                return
            if pilot.link_up and now_s >= pilot.settled_at_s + self.mission.companion.monitor_s:
                action = self.mission.companion.end_action
                self._record(now_s, "event", kind="monitor_done", detail=action, at_s=now_s)
                self._begin_end(Trigger.MONITOR_DONE, action, "mission done", now_s)
        elif ph is Phase.END_HOLD:
            if now_s >= self._phase_since_s + self.config.hold_before_end_s:
                self._to(Trigger.HOLD_OVER, now_s)
                assert self._end_action is not None
                self._effects.append(CommandEnd(self._end_action))
        elif ph is Phase.ENDING and self._end_retry_s is not None and now_s >= self._end_retry_s:
            self._end_retry_s = None
            mode = self.link.vehicle.mode
            if mode is not None and not mode.is_external_control:
                # Out of OFFBOARD/GUIDED since: the command took effect, its ACK was lost.
                self.log.info("vehicle in %s: the %s took effect", mode.name, self._end_action)
                self.end_accepted(now_s)
            else:
                assert self._end_action is not None
                self._effects.append(CommandEnd(self._end_action))
        elif ph is Phase.AWAITING_DISARM:
            if now_s >= self._phase_since_s + self.config.end_timeout_s:
                self.log.error("no disarm within %g s of %s", self.config.end_timeout_s,
                               self._end_action)
                self.exit_code = EXIT_ERROR
                self._record(now_s, "end", reason=self._end_why, action=self._end_action,
                             disarmed=False)
                self.log.info("ended armed")
                self._to(Trigger.END_TIMEOUT, now_s)
        elif ph is Phase.RELEASED and not self.link.vehicle.armed:
            self._released_disarmed(now_s)

    def _retake_due(self, now_s: float) -> None:
        due = self._retake_retry_s
        if due is None or now_s < due:
            return
        self._retake_retry_s = None
        mode = self.link.vehicle.mode
        if self.phase in _RELEASABLE and mode is not None and not mode.is_external_control:
            self._release(now_s, f"mode still {mode.name}")

    def _poll_pilot(self, now_s: float) -> None:
        pilot = self.pilot
        assert pilot is not None
        decision = pilot.poll(now_s)
        self._drain_pilot_events(now_s)
        if decision is not None:
            self._effects.append(Decided(decision))
        # One poll can end a hold and settle (the datagram that ends a stale hold is also the
        # settling decision's): the resume comes first, as it happened first.
        if self.phase is Phase.MONITORING:
            return  # settled already: its holds and moves are the pilot's own
        if not pilot.holding and self.phase is Phase.HOLDING:
            self._to(Trigger.RESUME, now_s)
        if pilot.settled:
            self._to(Trigger.SETTLED, now_s)
        elif pilot.holding and self.phase is Phase.FLYING:
            self._to(Trigger.HOLD, now_s)
        self._abort_due(now_s)

    def _abort_due(self, now_s: float) -> bool:
        """A transient outlasted `abort_after_s`: hold, then the end action (exit 6)."""
        deadline = self._abort_deadline_s()
        if deadline is None or now_s < deadline:
            return False
        pilot = self.pilot
        assert pilot is not None
        limit_s = self.mission.companion.abort_after_s
        why = (f"abort_after_s: holding ({', '.join(sorted(pilot.hold_reasons)) or 'link'}) "
               f"for {limit_s:g} s")
        self.log.error("%s", why)
        self.exit_code = EXIT_ABORTED
        action = self.mission.companion.end_action
        pilot.freeze(now_s)
        self._drain_pilot_events(now_s)
        self._record(now_s, "event", kind="abort", detail=why, at_s=now_s)
        self._begin_end(Trigger.ABORT, action, why, now_s)
        return True

    def _drain_pilot_events(self, now_s: float) -> None:
        assert self.pilot is not None
        for ev in self.pilot.events():
            self.log.info("pilot: %s %s", ev.kind, ev.detail)
            self._record(now_s, "settled" if ev.kind == "settled" else "event", kind=ev.kind,
                         detail=ev.detail, at_s=ev.time_s)

    # ---------------------------------------------------------------- internals
    def _begin_end(self, trigger: Trigger, action: str, why: str, now_s: float) -> None:
        self._end_action, self._end_why = action, why
        self._to(trigger, now_s)
        if not self.link.vehicle.armed:
            self.log.info("%s: vehicle not armed, nothing to end", why)
            self._record(now_s, "end", reason=why, action="none")
            self._to(Trigger.NOT_ARMED, now_s)
            return
        self.log.info("%s: holding, then %s", why, action)

    def _finish_end(self, now_s: float) -> None:
        self._record(now_s, "end", reason=self._end_why, action=self._end_action, disarmed=True)
        self.log.info("landed and disarmed")
        self._to(Trigger.DISARMED, now_s)

    def _released_disarmed(self, now_s: float) -> None:
        self.log.info("vehicle disarmed after release: done")
        self.exit_code = EXIT_RELEASED
        self._record(now_s, "end", reason="released, vehicle disarmed")
        self._to(Trigger.DISARMED, now_s)

    def _release(self, now_s: float, why: str) -> None:
        # A mode the autopilot's failsafe chose (HEARTBEAT CRITICAL: our stream lapsed over
        # a link drop) is taken back as with retake_control; a pilot's mode is respected.
        failsafe = self.link.vehicle.in_failsafe
        if failsafe:
            why += " (the autopilot's failsafe)"
        if self.mission.companion.retake_control or failsafe:
            if self._retaking:
                return  # one request per departure (a heartbeat can say it twice)
            if self._retake_since_s is None:
                self._retake_since_s = now_s
            elif now_s >= self._retake_since_s + self.mission.companion.abort_after_s:
                self._let_go(now_s, f"{why}; not taken back within abort_after_s")
                return
            self._retaking = True
            self.log.warning("%s: taking control back (retake_control)", why)
            self._record(now_s, "event", kind="retake", why=why)
            self._retake_token = self.link.send_command(
                external_control_mode_command(self.link.vehicle.autopilot), now_s)
            return
        self._let_go(now_s, why)

    def _let_go(self, now_s: float, why: str) -> None:
        self._retake_retry_s = None
        self.log.warning("released control: %s; no more setpoints or commands", why)
        self._record(now_s, "event", kind="released", why=why)
        if self.phase is Phase.END_HOLD:
            self._record(now_s, "end", reason=self._end_why, action="none (released)")
        self._to(Trigger.RELEASE, now_s)
        if self.phase is Phase.RELEASED and not self.link.vehicle.armed:
            self._released_disarmed(now_s)

    def _to(self, trigger: Trigger, now_s: float) -> None:
        nxt = TRANSITIONS.get((self.phase, trigger))
        if nxt is None:
            raise TransitionError(f"{trigger.value!r} is not allowed in phase {self.phase.value!r}")
        self.phase = nxt
        self._phase_since_s = now_s
        if nxt is Phase.DONE:
            self._effects.append(Exit(self.exit_code))

    def _record(self, now_s: float, record_kind: str, /, **fields: Any) -> None:
        self._effects.append(Record(record_kind, now_s, fields))

    def _frame_map(self) -> FrameMap:
        v = self.link.vehicle
        origin = vehicle_origin(v.origin, v.home, v.home_ned)
        if v.origin is None and origin is not None:
            self.log.info("origin from HOME_POSITION at %s m in the local frame", v.home_ned)
        if self.mission.frame is not None and origin is None:
            self.log.warning("no vehicle origin: mission frame taken as the vehicle's")
        return FrameMap(self.mission.frame, None if origin is None else LocalFrame(origin))


def mission_area(mission: Mission, fm: FrameMap) -> Area:
    """The mission area in the vehicle frame: the geofence grown by its own size (perception
    outside it is impossible, not merely far)."""
    g = mission.geofence
    pad = max(g.max_ne[0] - g.min_ne[0], g.max_ne[1] - g.min_ne[1])
    lo = (g.min_ne[0] - pad, g.min_ne[1] - pad)
    hi = (g.max_ne[0] + pad, g.max_ne[1] + pad)
    corners = np.array([[lo[0], lo[1]], [lo[0], hi[1]], [hi[0], lo[1]], [hi[0], hi[1]]])
    v = fm.to_vehicle(corners)
    return Area((float(v[:, 0].min()), float(v[:, 1].min())),
                (float(v[:, 0].max()), float(v[:, 1].max())))


def describe(event: Event) -> str:
    """A link event for the process log."""
    name = type(event).__name__
    if isinstance(event, ModeChanged):
        return f"{name} {event.previous.name if event.previous else '-'} -> {event.mode.name}"
    if isinstance(event, LandedStateChanged):
        return f"{name} {event.landed_state.name}"
    fields_ = {k: getattr(event, k) for k in getattr(event, "__slots__", ()) if k != "time_s"}
    return f"{name} {fields_}"


__all__ = [
    "EXIT_ABORTED", "EXIT_BRINGUP", "EXIT_ERROR", "EXIT_OK", "EXIT_RELEASED", "EXIT_SIGNAL",
    "TRANSITIONS",
    "CancelBringup", "CommandEnd", "Decided", "Effect", "Exit", "Flight", "FlightConfig",
    "Phase", "Record", "TransitionError", "Trigger", "mission_area",
]
