"""Bring-up of one vehicle, as a sans-I/O state machine. Every transition is in this file.

    WAIT_VEHICLE -> CONFIGURE -> WAIT_POSITION -> PRIME_SETPOINTS -> SET_MODE -> ARM
                 -> TAKEOFF (ArduPilot only) -> CLIMB -> DONE
    SET_MODE -> CLIMB when the vehicle was found armed and flying (a resume)
    SET_MODE waits (disarmed, streaming) while the owner holds the take-off (`hold_launch`)
    ARM / TAKEOFF / CLIMB -> PRIME_SETPOINTS when the autopilot's failsafe took the mode
    any state -> FAILED (with `failure_reason`)

Transients are ridden through, for up to `abort_after_s` each (the mission's
`[companion] abort_after_s`): a lost link pauses bring-up where it is (its state's limits
stop counting, the owner's stream goes on) until any frame from the vehicle brings the link
back; a mode, arming or takeoff command that got no COMMAND_ACK is sent again (a takeoff
only if the vehicle is not already climbing: its ACK may be what was lost), a refused
mode request is primed and sent again, and a mode the autopilot's failsafe chose (HEARTBEAT
system_status CRITICAL; a pilot's mode change still fails bring-up) is asked back after a
fresh priming. Only a transient that lasts longer fails bring-up.

A resume: a companion restarted in flight (a supervisor restarting a crashed process) finds
its vehicle armed and airborne, in OFFBOARD/GUIDED still or in the mode the autopilot's
setpoint-loss failsafe chose (PX4: COM_OBL_RC_ACT, Position by default, so the vehicle
sinks without RC; Hold, Return or Land). It then streams the point where the vehicle is,
asks for OFFBOARD/GUIDED again, and neither arms nor takes off (ArduCopter refuses
NAV_TAKEOFF in the air: "already flying"): the climb is to `altitude_m` over where the
vehicle is (a vehicle that sank in a pilot mode climbs back), from the current position.
`resumed` says so. A vehicle that is armed but on the ground is brought up as usual.

The rules both back ends share live here: `resuming` (resume or cold start), `Transient`
(the `abort_after_s` limit of a transient) and `link_lost_reason`; the MAVSDK back end
(companion/backends/mavsdk_backend.py) rides through with them.

Per personality: PX4 is sent setpoints, put in OFFBOARD, armed and climbs by setpoint;
ArduPilot is put in GUIDED, armed, sent NAV_TAKEOFF with the altitude in param7, and the climb
is watched until the altitude is reached.

A cold autopilot (just booted) is waited for, not failed: its estimator takes a while to have
a position (ArduCopter sends LOCAL_POSITION_NED only once EKF3 fuses GPS, about 38 s after a
SITL boot; PX4 once EKF2 has passed its GPS checks), and it refuses to arm until its pre-arm
checks pass (ArduPilot: FAILED with "Arm: ..." / "PreArm: ..." texts; PX4: TEMPORARILY_REJECTED
and no text). Streams are asked for at once (SET_MESSAGE_INTERVAL: ArduPilot streams nothing
unasked; PX4's unused default streams are turned off, `stream_requests`), the origin is
asked for every `origin_request_period_s` until it comes, and from the vehicle's first
HEARTBEAT bring-up waits up to `ready_wait_s` for a local position (and origin) and for an
accepted arming, retrying a refused arming every `arm_retry_s`; meanwhile it says how it is
doing every `progress_s` (`BringupProgress`: what it waits for, and the vehicle's latest
text).

What `setpoint_target` is, per personality (None: stream nothing):

PX4
    the hold point (where the vehicle stands) from PRIME_SETPOINTS to ARM, then the hover
    point (hold point at `altitude_m`) from the arming on: PX4 climbs by setpoint.
ArduPilot
    the same hold point from PRIME_SETPOINTS to ARM, None from the moment NAV_TAKEOFF is
    sent until the altitude is reached (within `altitude_tolerance_m`), then the hover point.
    In ArduCopter (mode_guided.cpp) a position target in GUIDED ends the takeoff:
    `set_destination` switches the sub-mode from TakeOff to Pos (or WP), whose run function
    only does ground handling while the copter counts as landed, so a target sent during the
    takeoff keeps the copter on the ground, or cuts the climb short. GUIDED itself needs no
    stream before the mode request (`ModeGuided::init` asks for none); priming is kept all
    the same because it is harmless there (targets are ignored outside GUIDED, and on the
    ground in GUIDED they only do ground handling) and it keeps one path for both
    autopilots: the check that the owner's stream runs, and the retry after a refused mode.

Priming on PX4: OFFBOARD can run as soon as one setpoint is younger than COM_OF_LOSS_T
(Commander's offboardCheck.cpp; while disarmed any mode is accepted), so a priming is not a
PX4 requirement; it makes sure the owner's stream runs before the mode and the arming are
asked for, so the offboard signal never lapses between them.

The owner drives it with `on_event(event, now_s)` (every event of the `Link`), `poll(now_s)`
and `setpoint_sent(now_s)` (each time its stream sent `setpoint_target`), and streams
`setpoint_target` whenever it is not None. Commands go through the `Link` given at
construction. Altitudes are above the local NED origin (down = -altitude).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from companion.wire.codec import dialect
from companion.wire.link import (
    Autopilot,
    CommandAcked,
    CommandFailed,
    Event,
    LandedState,
    Link,
    LinkLost,
    LinkRestored,
    ModeChanged,
    VehicleDetected,
    VehicleState,
    arm_command,
    external_control_mode_command,
    message_interval_command,
    request_message_command,
    takeoff_command,
)

MSG_SYS_STATUS = dialect.MAVLINK_MSG_ID_SYS_STATUS
MSG_GPS_GLOBAL_ORIGIN = dialect.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
MSG_LOCAL_POSITION_NED = dialect.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_GLOBAL_POSITION_INT = dialect.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
MSG_HOME_POSITION = dialect.MAVLINK_MSG_ID_HOME_POSITION
MSG_EXTENDED_SYS_STATE = dialect.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
MSG_ATTITUDE = dialect.MAVLINK_MSG_ID_ATTITUDE

#: The streams the companion reads, at the rates it needs them (Hz). LOCAL_POSITION_NED
#: drives arrival and the hold point; EXTENDED_SYS_STATE the landed state. HEARTBEAT is 1 Hz on
#: every stack (and PX4 refuses an interval for it); HOME_POSITION, GPS_GLOBAL_ORIGIN and
#: STATUSTEXT come as they are (requested once, or sent on change).
STREAM_RATES_HZ: dict[int, float] = {
    MSG_LOCAL_POSITION_NED: 10.0,
    MSG_EXTENDED_SYS_STATE: 2.0,
}

#: What PX4's onboard-mode link (MAV_MODE_ONBOARD: the offboard port) streams unasked and the
#: companion never reads, turned off (interval -1): its mavlink module accepts that for any
#: message it has a stream for (MavlinkReceiver::set_message_interval), and every frame not
#: received is CPU the companion computer keeps. ArduPilot streams nothing unasked (its SRx_
#: rates start at 0 on a companion link), so nothing is turned off there.
PX4_STREAMS_OFF: tuple[int, ...] = tuple(getattr(dialect, f"MAVLINK_MSG_ID_{name}") for name in (
    "ATTITUDE", "ATTITUDE_QUATERNION", "ATTITUDE_TARGET", "HIGHRES_IMU", "ALTITUDE", "ODOMETRY",
    "GLOBAL_POSITION_INT", "GPS_RAW_INT", "SYS_STATUS", "VFR_HUD", "SYSTEM_TIME",
    "BATTERY_STATUS", "POSITION_TARGET_LOCAL_NED", "POSITION_TARGET_GLOBAL_INT",
    "ESTIMATOR_STATUS", "TIMESYNC",
))


def stream_requests(config: BringupConfig, autopilot: Autopilot) -> dict[int, float]:
    """Message id -> rate (Hz, 0: off) to ask of `autopilot` with SET_MESSAGE_INTERVAL: the
    streams used at their rates first, then, on PX4, its unused default streams off."""
    off = config.px4_streams_off if autopilot is Autopilot.PX4 else ()
    return {**config.stream_rates_hz,
            **{i: 0.0 for i in off if i not in config.stream_rates_hz}}


#: A stream turned off is only CPU saved: its request is sent once, and the next command may
#: follow after this long (the link sends commands one at a time: 16 of them, each waiting for
#: its COMMAND_ACK over a delayed, lossy link and retried, held the mode command up by many
#: seconds). A late ACK is simply ignored.
STREAM_OFF_TIMEOUT_S = 0.1


#: How long bring-up waits for the autopilot's first HEARTBEAT unless told otherwise.
VEHICLE_WAIT_S = 30.0


class BringupState(Enum):
    WAIT_VEHICLE = "wait_vehicle"
    CONFIGURE = "configure"
    WAIT_POSITION = "wait_position"
    PRIME_SETPOINTS = "prime_setpoints"
    SET_MODE = "set_mode"
    ARM = "arm"
    TAKEOFF = "takeoff"
    CLIMB = "climb"
    DONE = "done"
    FAILED = "failed"


@dataclass(frozen=True, slots=True)
class SetpointTarget:
    """A position in the vehicle's local NED frame."""

    north_m: float
    east_m: float
    down_m: float


#: The longest transient ridden through by default: the mission's `[companion]
#: abort_after_s` default (companion.mission), bring-up's and the back ends'.
ABORT_AFTER_S = 30.0
#: A vehicle armed at least this high above its local origin, or that says it is in the air
#: (EXTENDED_SYS_STATE), is flying: bring-up resumes it instead of arming and taking off.
AIRBORNE_MIN_M = 1.0

def airborne(vehicle: VehicleState) -> bool:
    """In the air: EXTENDED_SYS_STATE says so, or at least `AIRBORNE_MIN_M` above the local
    origin."""
    if vehicle.landed_state in (LandedState.TAKEOFF, LandedState.IN_AIR, LandedState.LANDING):
        return True
    lp = vehicle.local_position
    return lp is not None and -lp.down_m >= AIRBORNE_MIN_M


def resuming(vehicle: VehicleState) -> bool:
    """Found armed and flying: bring-up takes the vehicle over where it is (a resume), without
    arming or taking off; the rule of both back ends."""
    return vehicle.armed and airborne(vehicle)


@dataclass(slots=True)
class Transient:
    """One transient being ridden through (a lost link; commands lost or refused): since when,
    and whether it is still younger than `abort_after_s` (the mission's `[companion]
    abort_after_s`). Both back ends' bring-ups keep their limits with it."""

    abort_after_s: float = ABORT_AFTER_S
    since_s: float | None = None

    def ongoing(self, now_s: float) -> bool:
        """Under way from now if it was not; True while younger than `abort_after_s`."""
        if self.since_s is None:
            self.since_s = now_s
        return now_s < self.since_s + self.abort_after_s

    @property
    def deadline_s(self) -> float | None:
        return None if self.since_s is None else self.since_s + self.abort_after_s

    def expired(self, now_s: float) -> bool:
        deadline = self.deadline_s
        return deadline is not None and now_s >= deadline

    def shift(self, by_s: float) -> None:
        if self.since_s is not None:
            self.since_s += by_s

    def clear(self) -> None:
        self.since_s = None


def link_lost_reason(silent_s: float, abort_after_s: float) -> str:
    return f"vehicle link lost for {silent_s:.1f} s (abort_after_s {abort_after_s:g} s)"


#: How long a cold autopilot may take to be ready (a local position, the origin if needed, and
#: an accepted arming) from its first HEARTBEAT: ArduCopter SITL takes about 39 s, a real GPS
#: cold start can take minutes.
READY_WAIT_S = 180.0


@dataclass(frozen=True, slots=True)
class BringupConfig:
    altitude_m: float
    vehicle_wait_s: float = VEHICLE_WAIT_S
    configure_wait_s: float = 10.0
    #: From the vehicle's first HEARTBEAT: a local position (and origin) and an accepted arming.
    ready_wait_s: float = READY_WAIT_S
    origin_required: bool = False
    origin_request_period_s: float = 3.0
    #: Setpoints streamed before the mode is asked for (see "Priming on PX4").
    prime_s: float = 1.5
    #: A gap longer than this between setpoints restarts priming.
    prime_max_gap_s: float = 0.5
    mode_confirm_s: float = 5.0
    #: Refusals of the mode request tolerated (each followed by a fresh priming) before
    #: bring-up fails: armed, PX4 refuses OFFBOARD once the last setpoint is older than
    #: COM_OF_LOSS_T, and a loaded companion computer (or a sped-up simulation) can stall that
    #: long once.
    mode_attempts: int = 3
    #: The pause before arming again after the autopilot refused it (not ready yet).
    arm_retry_s: float = 3.0
    #: How often bring-up reports its progress while it waits for the vehicle.
    progress_s: float = 10.0
    arm_confirm_s: float = 5.0
    climb_timeout_s: float = 60.0
    altitude_tolerance_m: float = 0.5
    #: The longest transient ridden through (see the module docstring).
    abort_after_s: float = ABORT_AFTER_S
    #: The pause before a command that got no COMMAND_ACK is sent again.
    resend_s: float = 1.0
    #: message id -> rate in Hz, set with SET_MESSAGE_INTERVAL (refusals are warnings; 0:
    #: off). See STREAM_RATES_HZ.
    stream_rates_hz: dict[int, float] = field(default_factory=lambda: dict(STREAM_RATES_HZ))
    #: PX4 only: its default streams turned off (see PX4_STREAMS_OFF).
    px4_streams_off: tuple[int, ...] = PX4_STREAMS_OFF


@dataclass(frozen=True, slots=True)
class BringupStateChanged:
    time_s: float
    previous: BringupState
    state: BringupState


@dataclass(frozen=True, slots=True)
class BringupFailed:
    time_s: float
    state: BringupState
    reason: str


@dataclass(frozen=True, slots=True)
class BringupComplete:
    time_s: float
    autopilot: Autopilot
    hover: SetpointTarget


@dataclass(frozen=True, slots=True)
class BringupProgress:
    """Still waiting for the vehicle: how long (since its first HEARTBEAT), out of how long,
    and what for."""

    time_s: float
    state: BringupState
    waited_s: float
    limit_s: float
    detail: str


BringupEvent = BringupStateChanged | BringupFailed | BringupComplete | BringupProgress


class Bringup:
    def __init__(self, link: Link, config: BringupConfig) -> None:
        self.link = link
        self.config = config
        self.state = BringupState.WAIT_VEHICLE
        self.failure_reason: str | None = None
        self.warnings: list[str] = []
        self.setpoint_target: SetpointTarget | None = None
        self._hover: SetpointTarget | None = None
        self._events: list[BringupEvent] = []
        self._entered_s: float | None = None
        self._pending: set[int] = set()
        self._best_effort: set[int] = set()  # streams turned off: no answer awaited
        self._mode_token: int | None = None
        self._mode_acked_s: float | None = None
        self._arm_token: int | None = None
        self._takeoff_token: int | None = None
        self._acked: set[int] = set()
        self._prime_start_s: float | None = None
        self._last_setpoint_s: float | None = None
        self._origin_requested_s: float | None = None
        self._mode_refusals = 0
        self._ready_since_s: float | None = None  # the vehicle's first HEARTBEAT
        self._next_progress_s: float | None = None
        self._arm_sent_s: float | None = None
        self._arm_retry_s: float | None = None  # when a refused arming is tried again
        self._arm_refusals = 0
        self._down = Transient(config.abort_after_s)  # the link lost: paused since
        self._silent_s = 0.0  # how long the vehicle had been silent when the loss was declared
        self._trouble = Transient(config.abort_after_s)  # the first lost/refused command
        self._resend_s: float | None = None  # when a lost command is sent again
        #: Why the vehicle must not take off yet (the owner's rule: `hold_launch`), or None.
        self.launch_hold: str | None = None
        self._launch_held_since_s: float | None = None
        self.launch_holds = 0  # how many times take-off was held
        #: The vehicle was found armed and flying: taken over, neither armed nor taken off.
        self.resumed = False
        self.link_losses = 0

    @property
    def finished(self) -> bool:
        return self.state in (BringupState.DONE, BringupState.FAILED)

    def events(self) -> list[BringupEvent]:
        out, self._events = self._events, []
        return out

    # ----------------------------------------------------------------- owner feeds
    def setpoint_sent(self, now_s: float) -> None:
        last = self._last_setpoint_s
        if (last is None or self._prime_start_s is None
                or now_s - last > self.config.prime_max_gap_s):
            self._prime_start_s = now_s
        self._last_setpoint_s = now_s

    def hold_launch(self, reason: str | None, now_s: float) -> None:
        """The owner's take-off rule (the flight's: `companion.flight.Flight.launch_blocker`),
        given before every poll. While ``reason`` is set a vehicle on the ground is not armed:
        it waits disarmed in OFFBOARD/GUIDED, the stream running, its arming budget
        (`ready_wait_s`) not counting; a refused or lost arming is not sent again until it
        clears.
        No time limit: a vehicle on the ground, disarmed, is safe, and the process log (and
        the ground station) say why it waits. A vehicle already armed is not stopped."""
        if reason is not None and self._launch_held_since_s is None:
            self._launch_held_since_s = now_s
            self.launch_holds += 1
            self._progress(now_s, f"take-off held: {reason}")
            if (self.state is BringupState.ARM and not self.link.vehicle.armed
                    and self._arm_token is not None and self._arm_token not in self._acked):
                # An arming on its way (unanswered: lost, or its answer is) is not
                # retransmitted into the hold; the hold's end sends it again.
                self.link.cancel_command(self._arm_token)
                self._arm_token = None
                self._resend_s = None
                self._arm_retry_s = None
        elif reason is None and self._launch_held_since_s is not None:
            held_s = now_s - self._launch_held_since_s
            self._launch_held_since_s = None
            if self._ready_since_s is not None:
                self._ready_since_s += held_s
            if self.state is BringupState.ARM and self._arm_token is None and (
                    self._arm_retry_s is None):
                self._arm_retry_s = now_s  # the retry the hold put off: at the next poll
        self.launch_hold = reason

    def on_event(self, event: Event, now_s: float) -> None:
        if self.finished:
            return
        st = self.state
        if isinstance(event, LinkLost) and st is not BringupState.WAIT_VEHICLE:
            # Paused, not failed: the vehicle flies on what it has (the owner's stream, its
            # takeoff) and bring-up picks up where it was when the link is back.
            self._down.since_s = now_s  # abort_after_s counts from the loss, as in flight
            self._silent_s = event.silent_s
            self.link_losses += 1
            self.warnings.append(f"vehicle link lost (silent {event.silent_s:.1f} s, during "
                                 f"{st.value}): waiting up to {self.config.abort_after_s:g} s")
        elif isinstance(event, LinkRestored) and self._down.since_s is not None:
            # Every limit of the current state resumes where it stood at the loss.
            self._shift(now_s - self._down.since_s)
            self._down.clear()
            self.warnings.append(f"vehicle link back after {event.down_s:.1f} s")
        elif isinstance(event, VehicleDetected) and st is BringupState.WAIT_VEHICLE:
            if event.autopilot is Autopilot.UNKNOWN:
                self._fail(now_s, f"system {event.system_id} is neither PX4 nor ArduPilot")
                return
            self._enter(BringupState.CONFIGURE, now_s)
            self._ready_since_s = now_s
            self._next_progress_s = now_s + self.config.progress_s
            for msg_id, rate_hz in stream_requests(self.config, event.autopilot).items():
                if msg_id in self.config.stream_rates_hz:  # needed: answered, or warned about
                    self._pending.add(self.link.send_command(
                        message_interval_command(msg_id, rate_hz), now_s))
                else:  # best effort (STREAM_OFF_TIMEOUT_S)
                    self._best_effort.add(self.link.send_command(
                        message_interval_command(msg_id, rate_hz), now_s,
                        timeout_s=STREAM_OFF_TIMEOUT_S, attempts=1))
            self._request_origin(now_s)
        elif isinstance(event, CommandAcked):
            self._pending.discard(event.token)
            self._best_effort.discard(event.token)
            self._acked.add(event.token)
            if event.token == self._mode_token:
                self._mode_acked_s = now_s
            if event.token in (self._mode_token, self._arm_token, self._takeoff_token):
                self._trouble.clear()
        elif isinstance(event, CommandFailed):
            self._on_command_failed(event, now_s)
        elif (
            isinstance(event, ModeChanged)
            and st in (BringupState.ARM, BringupState.TAKEOFF, BringupState.CLIMB)
            and not event.mode.is_external_control
        ):
            why = f"mode changed to {event.mode.name}"
            if self.link.vehicle.in_failsafe and self._transient(now_s):
                # The autopilot's failsafe (our stream lapsed over a link drop), not a
                # pilot: prime again and ask for the mode back; armed and flying, the climb
                # then goes on from where the vehicle is (as a resume).
                self.warnings.append(f"{why} by a failsafe: taking the vehicle back")
                if self.setpoint_target is None:
                    lp = self.link.vehicle.local_position
                    if lp is not None:
                        self.setpoint_target = SetpointTarget(lp.north_m, lp.east_m,
                                                              lp.down_m)
                self._mode_token = None
                self._prime_start_s = None
                self._enter(BringupState.PRIME_SETPOINTS, now_s)
            else:
                self._fail(now_s, f"{why} by someone else")

    def _on_command_failed(self, event: CommandFailed, now_s: float) -> None:
        lost = event.result is None  # no COMMAND_ACK at all: the link, not the vehicle
        if event.token in self._best_effort:
            self._best_effort.discard(event.token)  # a stream left on costs only CPU
        elif event.token in self._pending:
            self._pending.discard(event.token)
            self.warnings.append(event.reason)  # a stream rate or request: not fatal
        elif (event.token == self._mode_token and (lost or self.resumed)
              and self._transient(now_s)):
            # Lost, or refused while taking a flying vehicle back (PX4 refuses OFFBOARD
            # until a setpoint is fresh): prime again and ask again.
            self.warnings.append(f"{event.reason} (priming again)")
            self._mode_token = None
            self._prime_start_s = None
            self._enter(BringupState.PRIME_SETPOINTS, now_s)
        elif (event.token in (self._arm_token, self._takeoff_token) and lost
              and self._transient(now_s)):
            self._resend_s = now_s + self.config.resend_s
            self.warnings.append(f"{event.reason} (sending again in {self.config.resend_s:g} s)")
        elif event.token == self._takeoff_token and self._airborne():
            # ArduCopter refuses a second NAV_TAKEOFF once the first one lifted it ("already
            # flying"): the first one's ACK was lost, and the climb is under way.
            self.warnings.append(f"{event.reason} (the takeoff is under way)")
            self._enter(BringupState.CLIMB, now_s)
        elif (event.token == self._mode_token
              and self._mode_refusals + 1 < self.config.mode_attempts):
            self._mode_refusals += 1
            self.warnings.append(f"{event.reason} (attempt {self._mode_refusals}: priming again)")
            self._mode_token = None
            self._prime_start_s = None
            self._enter(BringupState.PRIME_SETPOINTS, now_s)
        elif event.token == self._arm_token and event.result is not None and (
                now_s + self.config.arm_retry_s < self._ready_deadline_s()):
            # Refused, not lost: a cold autopilot refuses until its pre-arm checks pass.
            self._arm_refusals += 1
            self._arm_token = None
            self._arm_retry_s = now_s + self.config.arm_retry_s
            self.warnings.append(f"{event.reason} (attempt {self._arm_refusals}: "
                                 f"arming again in {self.config.arm_retry_s:g} s)")
            self._progress(now_s, f"arming refused ({event.reason}); the vehicle is not "
                                  f"ready yet, arming again in {self.config.arm_retry_s:g} s")
        elif event.token in (self._mode_token, self._arm_token, self._takeoff_token):
            why = event.reason
            if self._trouble.since_s is not None:
                why += f" (retried for {now_s - self._trouble.since_s:.1f} s)"
            if event.token == self._arm_token and self._arm_refusals:
                why += f" (refused {self._arm_refusals + 1} times in "
                why += f"{now_s - (self._ready_since_s or now_s):.0f} s)"
            self._fail(now_s, why)

    def next_deadline_s(self) -> float | None:
        """When `poll` next has work without new input: a state's time limit, or the next
        origin request. Every other transition follows an input (a message from the vehicle
        or `setpoint_sent`), after which the owner polls anyway. None: only on input."""
        if self.finished:
            return None
        if self._entered_s is None:
            return -math.inf  # never polled: at once
        cfg = self.config
        if self._down.deadline_s is not None:
            return self._down.deadline_s  # paused: only the limit
        limit_s = {
            BringupState.WAIT_VEHICLE: cfg.vehicle_wait_s,
            BringupState.CONFIGURE: cfg.configure_wait_s,
            BringupState.PRIME_SETPOINTS: cfg.prime_s + 5.0,
            # The confirm limit counts only once the command is acknowledged (as in `poll`):
            # until then the link's retries and CommandFailed decide. (ARM: below.)
            BringupState.CLIMB: cfg.climb_timeout_s,
        }.get(self.state)
        times = [] if limit_s is None else [self._entered_s + limit_s]
        mode = self.link.vehicle.mode
        if self.state is BringupState.SET_MODE and self._mode_acked_s is not None and (
                self._mode_token in self._acked) and not (
                    mode is not None and mode.is_external_control):  # held at the launch
            times.append(self._mode_acked_s + cfg.mode_confirm_s)
        st = self.state
        if st is BringupState.WAIT_POSITION:
            times.append(self._ready_deadline_s())
            if self._origin_requested_s is not None and self.link.vehicle.local_origin is None:
                times.append(self._origin_requested_s + cfg.origin_request_period_s)
        elif st is BringupState.ARM:
            if self._arm_retry_s is not None:
                times.append(self._arm_retry_s)
            elif self._arm_sent_s is not None and self._arm_token in self._acked:
                times.append(self._arm_sent_s + cfg.arm_confirm_s)
        if self._resend_s is not None and st in (BringupState.ARM, BringupState.TAKEOFF):
            times.append(self._resend_s)
        # Progress is reported while waiting for a position, in ARM only once an arming was
        # refused, and while the take-off is held (as `poll` does: a deadline it would not act
        # on would be one to spin on).
        if self._next_progress_s is not None and (st is BringupState.WAIT_POSITION or (
                st is BringupState.ARM and self._arm_refusals) or (
                st is BringupState.SET_MODE and self.launch_hold is not None)):
            times.append(self._next_progress_s)
        return min(times) if times else None

    def _ready_deadline_s(self) -> float:
        since = self._ready_since_s if self._ready_since_s is not None else self._entered_s
        assert since is not None
        return since + self.config.ready_wait_s

    # ------------------------------------------------------------------------ poll
    def poll(self, now_s: float) -> None:
        # A state entered on a time limit can be done at once (CONFIGURE times out into
        # WAIT_POSITION with the position already there): poll on until the state holds, so
        # that no deadline is left in the past for the owner to spin on.
        for _ in range(len(BringupState)):
            state = self.state
            self._poll_state(now_s)
            if self.state is state or self.finished:
                return

    def _poll_state(self, now_s: float) -> None:
        if self.finished:
            return
        if self._entered_s is None:
            self._entered_s = now_s
        if self._down.since_s is not None:
            if self._down.expired(now_s):
                silent_s = now_s - self._down.since_s + self._silent_s
                self._fail(now_s, link_lost_reason(silent_s, self.config.abort_after_s))
            return  # paused until the link is back
        # Limits are compared as `now >= since + limit`, the very sum next_deadline_s
        # names: `now - since >= limit` can differ by one rounding and leave it in the past.
        entered_s = self._entered_s
        cfg = self.config
        v = self.link.vehicle
        st = self.state
        if st is BringupState.WAIT_VEHICLE:
            if now_s >= entered_s + cfg.vehicle_wait_s:
                want = self.link.config.vehicle_system_id
                who = "any system" if want is None else f"system {want}"
                self._fail(now_s, f"no autopilot HEARTBEAT from {who} "
                                  f"within {cfg.vehicle_wait_s:g} s")
        elif st is BringupState.CONFIGURE:
            if not self._pending:
                self._enter(BringupState.WAIT_POSITION, now_s)
            elif now_s >= entered_s + cfg.configure_wait_s:
                self.warnings.append(f"{len(self._pending)} stream requests unanswered")
                self._pending.clear()
                self._enter(BringupState.WAIT_POSITION, now_s)
        elif st is BringupState.WAIT_POSITION:
            have_origin = v.local_origin is not None
            if v.local_position is not None and (have_origin or not cfg.origin_required):
                lp = v.local_position
                self.resumed = resuming(v)
                self.setpoint_target = SetpointTarget(lp.north_m, lp.east_m, lp.down_m)
                self._prime_start_s = None
                self._last_setpoint_s = None
                self._enter(BringupState.PRIME_SETPOINTS, now_s)
            elif now_s >= self._ready_deadline_s():
                self._fail(now_s, f"no {self._missing()} within {cfg.ready_wait_s:g} s")
            else:
                if not have_origin and self._origin_requested_s is not None and (
                    now_s >= self._origin_requested_s + cfg.origin_request_period_s
                ):
                    self._request_origin(now_s)
                self._progress_due(now_s, f"waiting for {self._missing()}")
        elif st is BringupState.PRIME_SETPOINTS:
            start, last = self._prime_start_s, self._last_setpoint_s
            if start is not None and last is not None and now_s - last <= cfg.prime_max_gap_s and (
                last - start >= cfg.prime_s
            ):
                self._enter(BringupState.SET_MODE, now_s)
                self._mode_token = self.link.send_command(
                    external_control_mode_command(v.autopilot), now_s)
                self._mode_acked_s = None
            elif now_s >= entered_s + cfg.prime_s + 5.0:
                self._fail(now_s, "the setpoint stream did not start")
        elif st is BringupState.SET_MODE:
            if self._mode_token in self._acked and v.mode is not None and (
                v.mode.is_external_control
            ):
                if self.resumed or resuming(v):
                    self._resume_climb(now_s)
                elif self.launch_hold is not None and not v.armed:
                    self._progress_due(now_s, f"take-off held: {self.launch_hold}")
                else:
                    self._enter(BringupState.ARM, now_s)
                    self._send_arm(now_s)
            elif (self._mode_token in self._acked and self._mode_acked_s is not None
                  and now_s >= self._mode_acked_s + cfg.mode_confirm_s):
                got = v.mode.name if v.mode else "unknown"
                self._fail(now_s, f"mode change acknowledged but the vehicle reports {got}")
        elif st is BringupState.ARM:
            if self._arm_token in self._acked and v.armed:
                self._start_climb(now_s)
            elif self._arm_token in self._acked and self._arm_sent_s is not None and (
                    now_s >= self._arm_sent_s + cfg.arm_confirm_s):
                self._fail(now_s, "arming acknowledged but the vehicle reports disarmed")
            elif (self.launch_hold is not None and not v.armed and any(
                    t is not None and now_s >= t for t in (self._arm_retry_s, self._resend_s))):
                # Neither a refused arming nor a lost one is sent while the take-off is held:
                # the hold's end asks for it again (`hold_launch`).
                self._arm_retry_s = None
                self._resend_s = None
                self._arm_token = None
                self._progress(now_s, f"take-off held: {self.launch_hold}")
            elif any(t is not None and now_s >= t for t in (self._arm_retry_s, self._resend_s)):
                # Refused by a vehicle not ready yet, or lost: arm again.
                self._send_arm(now_s)
            elif self._arm_refusals:
                self._progress_due(now_s, "waiting for the vehicle to accept arming")
        elif st is BringupState.TAKEOFF:
            if self._takeoff_token in self._acked:
                self._enter(BringupState.CLIMB, now_s)
            elif self._resend_s is not None and now_s >= self._resend_s:
                self._resend_s = None
                if self._airborne():
                    self._enter(BringupState.CLIMB, now_s)  # the lost ACK's takeoff runs
                else:
                    self._takeoff_token = self.link.send_command(
                        takeoff_command(self.config.altitude_m), now_s)
        elif st is BringupState.CLIMB:
            p = v.local_position
            if p is not None and -p.down_m >= cfg.altitude_m - cfg.altitude_tolerance_m:
                hover = self._hover
                assert hover is not None
                self.setpoint_target = hover  # ArduPilot: the stream resumes here
                self._enter(BringupState.DONE, now_s)
                self._emit(BringupComplete(now_s, v.autopilot, hover))
            elif not v.armed:
                self._fail(now_s, "vehicle disarmed during the climb")
            elif now_s >= entered_s + cfg.climb_timeout_s:
                alt = "unknown" if p is None else f"{-p.down_m:.1f} m"
                self._fail(now_s, f"altitude {cfg.altitude_m:g} m not reached within "
                                  f"{cfg.climb_timeout_s:g} s (at {alt})")

    # ------------------------------------------------------------------- internals
    def _start_climb(self, now_s: float) -> None:
        hold = self.setpoint_target
        assert hold is not None
        self._hover = SetpointTarget(hold.north_m, hold.east_m, -self.config.altitude_m)
        if self.link.vehicle.autopilot is Autopilot.ARDUPILOT:
            # No position target until the altitude is reached: one would end the takeoff
            # (see the module docstring). Cleared before NAV_TAKEOFF is queued.
            self.setpoint_target = None
            self._enter(BringupState.TAKEOFF, now_s)
            self._takeoff_token = self.link.send_command(
                takeoff_command(self.config.altitude_m), now_s)
        else:
            self.setpoint_target = self._hover  # PX4 climbs by setpoint
            self._enter(BringupState.CLIMB, now_s)

    def _resume_climb(self, now_s: float) -> None:
        """Taken back in flight: no arming, no takeoff; to `altitude_m` over where the
        vehicle is now (the planner starts from here)."""
        lp = self.link.vehicle.local_position
        here = self.setpoint_target
        assert here is not None
        n, e = (lp.north_m, lp.east_m) if lp is not None else (here.north_m, here.east_m)
        self._hover = SetpointTarget(n, e, -self.config.altitude_m)
        self.setpoint_target = self._hover
        self._enter(BringupState.CLIMB, now_s)

    def _airborne(self) -> bool:
        return airborne(self.link.vehicle)

    def _transient(self, now_s: float) -> bool:
        """A command lost or refused: True while the trouble (since the first such) is
        younger than `abort_after_s` (then the caller tries again), else False."""
        return self._trouble.ongoing(now_s)

    def _shift(self, down_s: float) -> None:
        """The link was down for `down_s`: every running limit moves on by as much."""
        for name in ("_entered_s", "_ready_since_s", "_arm_sent_s", "_arm_retry_s",
                     "_origin_requested_s", "_next_progress_s", "_resend_s"):
            t = getattr(self, name)
            if t is not None:
                setattr(self, name, t + down_s)
        self._trouble.shift(down_s)

    def _send_arm(self, now_s: float) -> None:
        self._resend_s = None
        self._arm_retry_s = None
        self._arm_sent_s = now_s
        self._arm_token = self.link.send_command(arm_command(True), now_s)

    def _missing(self) -> str:
        v = self.link.vehicle
        if v.local_position is None:
            return "LOCAL_POSITION_NED"
        return "GPS_GLOBAL_ORIGIN or HOME_POSITION"

    def _progress_due(self, now_s: float, detail: str) -> None:
        if self._next_progress_s is not None and now_s >= self._next_progress_s:
            self._progress(now_s, detail)

    def _progress(self, now_s: float, detail: str) -> None:
        self._next_progress_s = now_s + self.config.progress_s
        texts = self.link.vehicle.statustexts
        if texts:
            detail += f"; the vehicle last said: {texts[-1].text}"
        since = self._ready_since_s if self._ready_since_s is not None else now_s
        self._emit(BringupProgress(now_s, self.state, now_s - since, self.config.ready_wait_s,
                                   detail))

    def _request_origin(self, now_s: float) -> None:
        self._origin_requested_s = now_s
        for msg_id in (MSG_GPS_GLOBAL_ORIGIN, MSG_HOME_POSITION):
            token = self.link.send_command(request_message_command(msg_id), now_s)
            if self.state is BringupState.CONFIGURE:
                self._pending.add(token)

    def _enter(self, state: BringupState, now_s: float) -> None:
        previous, self.state = self.state, state
        self._entered_s = now_s
        self._emit(BringupStateChanged(now_s, previous, state))

    def _fail(self, now_s: float, reason: str) -> None:
        failed_in = self.state
        self.failure_reason = f"{reason} (during {failed_in.value})"
        self._enter(BringupState.FAILED, now_s)
        self._emit(BringupFailed(now_s, failed_in, reason))

    def _emit(self, event: BringupEvent) -> None:
        self._events.append(event)
