"""The companion's MAVLink link state machine, sans-I/O.

Driven by two calls and read through a third, in the manner of h11 and aioquic:

* `Link.receive(msg, now_s)`: one decoded message from the vehicle side;
* `Link.poll(now_s) -> list[Message]`: what must be sent now (command (re)transmissions);
  `Link.next_deadline_s()` says when `poll` next has work;
* `Link.heartbeat(now_s) -> Message | None`: our HEARTBEAT when due, on its own clock
  (`Link.next_heartbeat_s()`), so that the owner can send it from a task of its own;
* `Link.events() -> list[Event]`: what happened since the last call.

It never reads a clock, opens a socket or imports asyncio. It tracks one vehicle (one
system id): personality (PX4 or ArduPilot, from its HEARTBEAT), mode, armed state, landed
state, local position, origin and STATUSTEXT; sends the companion's own HEARTBEAT only while
the owner reports the planner alive; runs COMMAND_LONG with retries and COMMAND_ACK; and
declares the link lost after `link_timeout_s` without a valid frame from the vehicle's
system (any message: at 1 Hz, heartbeats alone go missing three in a row every couple of
minutes on a 30 % lossy link while LOCAL_POSITION_NED arrives at tens of Hz); HEARTBEAT
alone still decides the mode and the armed state.

Stale frames. Real links deliver a frame twice or late (mavlink-router with two paths to one
vehicle, a radio that retransmits, a reordering network): an old HEARTBEAT that still says
STABILIZE or disarmed, an old COMMAND_ACK taken for the answer to a newer command of the same
id. MAVLink's header sequence number (one counter per sending system and component, mod 256)
tells them apart. pymavlink (`mavfile.post_message`) and PX4 (`MavlinkReceiver`) use it only
to count loss and act on every frame as it comes, which a ground station's display survives;
bring-up and the flight act on every mode change, so here a frame the link acts on (a type
in `HANDLED_MESSAGES`) that is a duplicate of, or 1-127 behind, the newest such frame from its
component is dropped: counted (`LinkStats.ignored_stale`), reported (`StaleFrame`, at most
every `STALE_REPORT_S`), and neither acted on nor passed on (`receive` returns False), nor
taken as liveness (a fresh frame from the same component came less than `seq_resync_s` ago,
which is shorter than `link_timeout_s`). Everything it carries is older than what the link
already has from that source. A count that restarts (a rebooted vehicle) or jumps by more
than 127 (that many frames lost in a row) is taken as it is once its component has sent no
fresh frame for `seq_resync_s` (an autopilot takes seconds to reboot); a frame wrongly judged
stale costs at most `seq_resync_s` of that component's frames. Frames of other types are never
dropped (they change nothing; most are not even decoded), but their sequence numbers count:
a component's counter runs over every frame it sends, so the newest is the newest frame of
any type. Judged on the handled frames alone, 129 or more frames of other types between two
handled ones (PX4's default streams are a few hundred a second) read as 1-127 behind.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from enum import Enum, IntEnum
from typing import Any

from companion.wire.codec import Message, dialect, message_ids

# ---------------------------------------------------------------- MAVLink constants
# pymavlink's values (the dialect the codec decodes with), never typed by hand here.
MAV_TYPE_GCS: int = dialect.MAV_TYPE_GCS
MAV_TYPE_ONBOARD_CONTROLLER: int = dialect.MAV_TYPE_ONBOARD_CONTROLLER
MAV_AUTOPILOT_ARDUPILOTMEGA: int = dialect.MAV_AUTOPILOT_ARDUPILOTMEGA
MAV_AUTOPILOT_INVALID: int = dialect.MAV_AUTOPILOT_INVALID
MAV_COMP_ID_AUTOPILOT1: int = dialect.MAV_COMP_ID_AUTOPILOT1
MAV_AUTOPILOT_PX4: int = dialect.MAV_AUTOPILOT_PX4
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: int = dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
MAV_MODE_FLAG_SAFETY_ARMED: int = dialect.MAV_MODE_FLAG_SAFETY_ARMED
MAV_STATE_ACTIVE: int = dialect.MAV_STATE_ACTIVE
MAV_STATE_CRITICAL: int = dialect.MAV_STATE_CRITICAL
MAV_COMP_ID_ONBOARD_COMPUTER: int = dialect.MAV_COMP_ID_ONBOARD_COMPUTER
MAV_FRAME_LOCAL_NED: int = dialect.MAV_FRAME_LOCAL_NED

MAV_CMD_NAV_RETURN_TO_LAUNCH: int = dialect.MAV_CMD_NAV_RETURN_TO_LAUNCH
MAV_CMD_NAV_LAND: int = dialect.MAV_CMD_NAV_LAND
MAV_CMD_NAV_TAKEOFF: int = dialect.MAV_CMD_NAV_TAKEOFF
MAV_CMD_DO_SET_MODE: int = dialect.MAV_CMD_DO_SET_MODE
MAV_CMD_COMPONENT_ARM_DISARM: int = dialect.MAV_CMD_COMPONENT_ARM_DISARM
MAV_CMD_SET_MESSAGE_INTERVAL: int = dialect.MAV_CMD_SET_MESSAGE_INTERVAL
MAV_CMD_REQUEST_MESSAGE: int = dialect.MAV_CMD_REQUEST_MESSAGE

MAV_SEVERITY_WARNING: int = dialect.MAV_SEVERITY_WARNING

#: Stale frames are reported (`StaleFrame`) at most this often: a link that delivers every
#: frame twice would otherwise fill the process log.
STALE_REPORT_S = 10.0

# SET_POSITION_TARGET_*: bits set = fields ignored. Position only: ignore velocity (3-5),
# acceleration (6-8), yaw (10) and yaw rate (11); bit 9 (force) stays clear.
TYPE_MASK_POSITION = 0b0000_1101_1111_1000  # 3576
TYPE_MASK_POSITION_YAW = 0b0000_1001_1111_1000  # 2552: position + yaw, yaw rate ignored

# PX4 custom_mode: main mode in bits 16-23, sub mode in bits 24-31.
PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_ACRO = 5
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_STABILIZED = 7
PX4_SUB_AUTO_READY = 1
PX4_SUB_AUTO_TAKEOFF = 2
PX4_SUB_AUTO_LOITER = 3
PX4_SUB_AUTO_MISSION = 4
PX4_SUB_AUTO_RTL = 5
PX4_SUB_AUTO_LAND = 6

_PX4_MAIN_NAMES = {
    PX4_MAIN_MANUAL: "MANUAL",
    PX4_MAIN_ALTCTL: "ALTCTL",
    PX4_MAIN_POSCTL: "POSCTL",
    PX4_MAIN_ACRO: "ACRO",
    PX4_MAIN_OFFBOARD: "OFFBOARD",
    PX4_MAIN_STABILIZED: "STABILIZED",
}
_PX4_AUTO_NAMES = {
    PX4_SUB_AUTO_READY: "AUTO.READY",
    PX4_SUB_AUTO_TAKEOFF: "AUTO.TAKEOFF",
    PX4_SUB_AUTO_LOITER: "AUTO.LOITER",
    PX4_SUB_AUTO_MISSION: "AUTO.MISSION",
    PX4_SUB_AUTO_RTL: "AUTO.RTL",
    PX4_SUB_AUTO_LAND: "AUTO.LAND",
}

# ArduPilot Copter custom modes (as in pymavlink's mavutil mapping).
COPTER_MODES = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    7: "CIRCLE",
    9: "LAND",
    11: "DRIFT",
    13: "SPORT",
    15: "AUTOTUNE",
    16: "POSHOLD",
    17: "BRAKE",
    18: "THROW",
    20: "GUIDED_NOGPS",
    21: "SMART_RTL",
}
COPTER_GUIDED: int = dialect.COPTER_MODE_GUIDED
COPTER_LOITER: int = dialect.COPTER_MODE_LOITER
COPTER_RTL: int = dialect.COPTER_MODE_RTL
COPTER_LAND: int = dialect.COPTER_MODE_LAND
COPTER_BRAKE: int = dialect.COPTER_MODE_BRAKE

MAV_RESULT_ACCEPTED: int = dialect.MAV_RESULT_ACCEPTED
MAV_RESULT_IN_PROGRESS: int = dialect.MAV_RESULT_IN_PROGRESS
MAV_RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4's 32-bit custom_mode for a main and sub mode."""
    return ((main_mode & 0xFF) << 16) | ((sub_mode & 0xFF) << 24)


class Autopilot(Enum):
    UNKNOWN = "unknown"
    PX4 = "px4"
    ARDUPILOT = "ardupilot"

    @classmethod
    def from_heartbeat(cls, mav_autopilot: int) -> Autopilot:
        if mav_autopilot == MAV_AUTOPILOT_PX4:
            return cls.PX4
        if mav_autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
            return cls.ARDUPILOT
        return cls.UNKNOWN


class LandedState(IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = dialect.MAV_LANDED_STATE_UNDEFINED
    ON_GROUND = dialect.MAV_LANDED_STATE_ON_GROUND
    IN_AIR = dialect.MAV_LANDED_STATE_IN_AIR
    TAKEOFF = dialect.MAV_LANDED_STATE_TAKEOFF
    LANDING = dialect.MAV_LANDED_STATE_LANDING


@dataclass(frozen=True, slots=True)
class FlightMode:
    """A vehicle mode as its heartbeat reports it, with a readable name."""

    autopilot: Autopilot
    custom_mode: int
    name: str

    @property
    def is_external_control(self) -> bool:
        """True in the mode where the companion's setpoints are obeyed (OFFBOARD/GUIDED)."""
        if self.autopilot is Autopilot.PX4:
            return (self.custom_mode >> 16) & 0xFF == PX4_MAIN_OFFBOARD
        if self.autopilot is Autopilot.ARDUPILOT:
            return self.custom_mode == COPTER_GUIDED
        return False


def decode_mode(autopilot: Autopilot, base_mode: int, custom_mode: int) -> FlightMode:
    """Name the mode of a HEARTBEAT for a given personality."""
    if autopilot is Autopilot.PX4:
        cm = custom_mode & 0xFFFF_0000  # the low 16 bits are reserved
        main, sub = (cm >> 16) & 0xFF, (cm >> 24) & 0xFF
        if main == PX4_MAIN_AUTO:
            name = _PX4_AUTO_NAMES.get(sub, f"AUTO.{sub}")
        else:
            name = _PX4_MAIN_NAMES.get(main, f"PX4_{main}.{sub}")
        return FlightMode(autopilot, cm, name)
    if autopilot is Autopilot.ARDUPILOT:
        name = COPTER_MODES.get(custom_mode, f"MODE_{custom_mode}")
        return FlightMode(autopilot, custom_mode, name)
    return FlightMode(autopilot, custom_mode, f"base={base_mode} custom={custom_mode}")


@dataclass(frozen=True, slots=True)
class LocalPosition:
    """LOCAL_POSITION_NED: the autopilot's local frame, origin at its EKF origin."""

    time_boot_ms: int
    north_m: float
    east_m: float
    down_m: float
    north_m_s: float
    east_m_s: float
    down_m_s: float


@dataclass(frozen=True, slots=True)
class GlobalOrigin:
    """The geodetic point of the vehicle's local NED origin. `source` names the message."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    source: str


# --------------------------------------------------------------------------- events
@dataclass(frozen=True, slots=True)
class VehicleDetected:
    time_s: float
    system_id: int
    component_id: int
    autopilot: Autopilot
    mav_type: int


@dataclass(frozen=True, slots=True)
class Heartbeat:
    time_s: float
    system_id: int
    autopilot: Autopilot
    mode: FlightMode
    armed: bool
    system_status: int


@dataclass(frozen=True, slots=True)
class LinkLost:
    time_s: float
    silent_s: float


@dataclass(frozen=True, slots=True)
class LinkRestored:
    time_s: float
    down_s: float


@dataclass(frozen=True, slots=True)
class ModeChanged:
    time_s: float
    previous: FlightMode | None
    mode: FlightMode


@dataclass(frozen=True, slots=True)
class ArmedChanged:
    time_s: float
    armed: bool


@dataclass(frozen=True, slots=True)
class LandedStateChanged:
    time_s: float
    previous: LandedState
    landed_state: LandedState


@dataclass(frozen=True, slots=True)
class OriginReceived:
    time_s: float
    origin: GlobalOrigin


@dataclass(frozen=True, slots=True)
class StatusText:
    time_s: float
    severity: int
    text: str


@dataclass(frozen=True, slots=True)
class StaleFrame:
    """A frame dropped as stale (see the module docstring): the latest one, and how many so
    far (`LinkStats.ignored_stale`); raised at most every `STALE_REPORT_S`."""

    time_s: float
    component_id: int
    msg_type: str
    seq: int
    newest_seq: int
    total: int


@dataclass(frozen=True, slots=True)
class CommandAcked:
    time_s: float
    token: int
    command: int
    attempts: int


@dataclass(frozen=True, slots=True)
class CommandFailed:
    """A command refused (`result` set, `reason` the autopilot's STATUSTEXT when it sent one)
    or never acknowledged (`result` None)."""

    time_s: float
    token: int
    command: int
    result: int | None
    reason: str
    attempts: int


Event = (
    VehicleDetected
    | Heartbeat
    | LinkLost
    | LinkRestored
    | ModeChanged
    | ArmedChanged
    | LandedStateChanged
    | OriginReceived
    | StatusText
    | StaleFrame
    | CommandAcked
    | CommandFailed
)


# ------------------------------------------------------------------------- commands
@dataclass(frozen=True, slots=True)
class CommandSpec:
    """One COMMAND_LONG: its MAV_CMD, seven params, and a name for logs."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    name: str


def _spec(command: int, name: str, *params: float) -> CommandSpec:
    p = (*params, *([0.0] * (7 - len(params))))
    return CommandSpec(command, (p[0], p[1], p[2], p[3], p[4], p[5], p[6]), name)


def set_mode_command(autopilot: Autopilot, custom_mode: int, name: str) -> CommandSpec:
    """DO_SET_MODE with base_mode CUSTOM_MODE_ENABLED, split per personality."""
    if autopilot is Autopilot.PX4:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        return _spec(
            MAV_CMD_DO_SET_MODE, f"set mode {name}",
            MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub,
        )
    if autopilot is Autopilot.ARDUPILOT:
        return _spec(
            MAV_CMD_DO_SET_MODE, f"set mode {name}",
            MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode,
        )
    raise ValueError("set mode needs a known autopilot personality")


def external_control_mode_command(autopilot: Autopilot) -> CommandSpec:
    """PX4 OFFBOARD or ArduPilot GUIDED."""
    if autopilot is Autopilot.PX4:
        return set_mode_command(autopilot, px4_custom_mode(PX4_MAIN_OFFBOARD), "OFFBOARD")
    return set_mode_command(autopilot, COPTER_GUIDED, "GUIDED")


def hold_mode_command(autopilot: Autopilot) -> CommandSpec:
    """PX4 AUTO.LOITER (Hold) or ArduPilot LOITER."""
    if autopilot is Autopilot.PX4:
        cm = px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER)
        return set_mode_command(autopilot, cm, "AUTO.LOITER")
    return set_mode_command(autopilot, COPTER_LOITER, "LOITER")


def land_command(autopilot: Autopilot) -> CommandSpec:
    """PX4: DO_SET_MODE AUTO.LAND; ArduPilot: NAV_LAND (Copter switches to LAND)."""
    if autopilot is Autopilot.PX4:
        cm = px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND)
        return set_mode_command(autopilot, cm, "AUTO.LAND")
    return _spec(MAV_CMD_NAV_LAND, "land", 0, 0, 0, math.nan, 0, 0, 0)


def return_command() -> CommandSpec:
    return _spec(MAV_CMD_NAV_RETURN_TO_LAUNCH, "return to launch")


def arm_command(arm: bool = True) -> CommandSpec:
    return _spec(MAV_CMD_COMPONENT_ARM_DISARM, "arm" if arm else "disarm", 1.0 if arm else 0.0)


def takeoff_command(altitude_m: float) -> CommandSpec:
    """NAV_TAKEOFF; ArduPilot Copter reads param7 as altitude above home in metres."""
    return _spec(MAV_CMD_NAV_TAKEOFF, f"takeoff to {altitude_m:g} m", 0, 0, 0, math.nan, 0, 0,
                 altitude_m)


def message_interval_command(message_id: int, rate_hz: float) -> CommandSpec:
    """SET_MESSAGE_INTERVAL; rate 0 -> param2 = -1 (stop the stream)."""
    interval_us = -1.0 if rate_hz <= 0 else 1e6 / rate_hz
    return _spec(MAV_CMD_SET_MESSAGE_INTERVAL, f"interval of message {message_id}",
                 message_id, interval_us)


def request_message_command(message_id: int) -> CommandSpec:
    return _spec(MAV_CMD_REQUEST_MESSAGE, f"request message {message_id}", message_id)


def position_target_local_ned(
    time_boot_ms: int,
    target_system: int,
    target_component: int,
    north_m: float,
    east_m: float,
    down_m: float,
    yaw_rad: float | None = None,
) -> Message:
    """SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED, position (+ yaw) only.

    The same type_mask is understood by PX4 offboard and ArduPilot GUIDED.
    """
    mask = TYPE_MASK_POSITION if yaw_rad is None else TYPE_MASK_POSITION_YAW
    return dialect.MAVLink_set_position_target_local_ned_message(
        time_boot_ms & 0xFFFF_FFFF, target_system, target_component, MAV_FRAME_LOCAL_NED, mask,
        north_m, east_m, down_m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        0.0 if yaw_rad is None else yaw_rad, 0.0,
    )


# ---------------------------------------------------------------------------- state
@dataclass(frozen=True, slots=True)
class LinkConfig:
    own_system_id: int
    own_component_id: int = MAV_COMP_ID_ONBOARD_COMPUTER
    #: The vehicle's system id; None -> lock onto the first autopilot heartbeat seen.
    vehicle_system_id: int | None = None
    heartbeat_period_s: float = 1.0
    link_timeout_s: float = 3.0
    #: The companion heartbeat stops when `planner_alive` was last called longer ago.
    planner_timeout_s: float = 2.0
    command_timeout_s: float = 1.0
    command_attempts: int = 3
    #: After IN_PROGRESS, how long to wait for the final ACK before failing.
    command_in_progress_timeout_s: float = 10.0
    #: After a refusal with no STATUSTEXT yet, how long to wait for one.
    statustext_grace_s: float = 0.3
    #: A component silent this long has its sequence count taken afresh (see "Stale frames");
    #: at most half of `link_timeout_s` is used.
    seq_resync_s: float = 1.0


@dataclass(slots=True)
class LinkStats:
    messages_accepted: int = 0
    ignored_other_system: int = 0
    ignored_before_vehicle: int = 0
    ignored_own_echo: int = 0
    ignored_other_acks: int = 0
    heartbeats_sent: int = 0
    commands_sent: int = 0
    command_retries: int = 0
    impossible_positions: int = 0  # LOCAL_POSITION_NED with a non-finite x, y or z: dropped
    ignored_stale: int = 0  # duplicated or late frames (MAVLink seq), dropped


@dataclass(slots=True)
class VehicleState:
    """What the link knows of its vehicle. Read-only for the owner."""

    system_id: int | None = None
    component_id: int | None = None
    autopilot: Autopilot = Autopilot.UNKNOWN
    mav_type: int | None = None
    mode: FlightMode | None = None
    armed: bool = False
    system_status: int = 0
    landed_state: LandedState = LandedState.UNDEFINED
    local_position: LocalPosition | None = None
    local_position_time_s: float | None = None
    relative_alt_m: float | None = None
    origin: GlobalOrigin | None = None
    home: GlobalOrigin | None = None
    #: HOME_POSITION's own x, y, z in the local frame: home lies there, not at the origin.
    home_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    last_heartbeat_s: float | None = None
    #: The last valid frame of any type from the vehicle's system: liveness.
    last_frame_s: float | None = None
    link_up: bool = False
    statustexts: deque[StatusText] = field(default_factory=lambda: deque(maxlen=32))

    @property
    def detected(self) -> bool:
        return self.system_id is not None

    @property
    def in_failsafe(self) -> bool:
        """HEARTBEAT system_status CRITICAL: both autopilots report a failsafe so (ArduCopter
        GCS_Mavlink send_heartbeat; PX4 while a failsafe action runs), so a mode change that
        comes with it is the autopilot's own, not a pilot's."""
        return self.system_status == MAV_STATE_CRITICAL

    @property
    def local_origin(self) -> GlobalOrigin | None:
        """GPS_GLOBAL_ORIGIN when known, else HOME_POSITION as a fallback: with ``home_ned``
        the origin follows from it (``companion.frames.origin_from_home``)."""
        return self.origin if self.origin is not None else self.home


@dataclass(slots=True)
class _Command:
    token: int
    spec: CommandSpec
    timeout_s: float
    attempts_max: int
    attempts: int = 0
    first_sent_s: float = 0.0
    deadline_s: float = 0.0


@dataclass(slots=True)
class _Refusal:
    cmd: _Command
    result: int
    deadline_s: float


class Link:
    """The link to one vehicle. See the module docstring for how to drive it."""

    def __init__(self, config: LinkConfig) -> None:
        self.config = config
        self.vehicle = VehicleState()
        self.stats = LinkStats()
        self._events: list[Event] = []
        self._queue: deque[_Command] = deque()
        self._inflight: _Command | None = None
        self._refusals: list[_Refusal] = []
        self._next_token = 1
        self._planner_alive_s: float | None = None
        self._next_heartbeat_s: float | None = None
        self._boot_s: float | None = None
        self._lost_at_s: float | None = None
        #: component -> [seq, time] of its newest frame of a handled type ("Stale frames").
        self._newest: dict[int, list[Any]] = {}
        self._seq_resync_s = min(config.seq_resync_s, config.link_timeout_s / 2)
        self._stale_said_s = -math.inf

    # ------------------------------------------------------------------ owner feeds
    def planner_alive(self, now_s: float) -> None:
        """The owner reports the planner healthy at `now_s`; heartbeats flow while fresh."""
        self._planner_alive_s = now_s

    def planner_healthy(self, now_s: float) -> bool:
        t = self._planner_alive_s
        return t is not None and now_s - t <= self.config.planner_timeout_s

    def send_command(
        self,
        spec: CommandSpec,
        now_s: float,
        *,
        timeout_s: float | None = None,
        attempts: int | None = None,
    ) -> int:
        """Queue a COMMAND_LONG; returns the token its CommandAcked/CommandFailed carries.

        Commands go out one at a time, in order; each is retransmitted (confirmation
        incremented) after `timeout_s` until `attempts` are spent.
        """
        self._touch(now_s)
        cmd = _Command(
            token=self._next_token,
            spec=spec,
            timeout_s=self.config.command_timeout_s if timeout_s is None else timeout_s,
            attempts_max=self.config.command_attempts if attempts is None else attempts,
        )
        self._next_token += 1
        self._queue.append(cmd)
        return cmd.token

    def cancel_command(self, token: int) -> bool:
        """Stop sending the command ``token``, queued or waiting for its COMMAND_ACK: no
        retransmission and no CommandFailed; an ACK that still comes for it answers nothing.
        Whether it was pending."""
        if self._inflight is not None and self._inflight.token == token:
            self._inflight = None
            return True
        for cmd in self._queue:
            if cmd.token == token:
                self._queue.remove(cmd)
                return True
        return False

    def setpoint(
        self,
        now_s: float,
        north_m: float,
        east_m: float,
        down_m: float,
        yaw_rad: float | None = None,
    ) -> Message:
        """A position setpoint for the vehicle, stamped with the companion's boot time."""
        self._touch(now_s)
        assert self._boot_s is not None
        sysid = self.vehicle.system_id or 0
        compid = self.vehicle.component_id or 0
        boot_ms = int((now_s - self._boot_s) * 1000.0)
        return position_target_local_ned(boot_ms, sysid, compid, north_m, east_m, down_m, yaw_rad)

    def events(self) -> list[Event]:
        """Drain the events raised since the last call, oldest first."""
        out, self._events = self._events, []
        return out

    # --------------------------------------------------------------------- receive
    def receive(self, msg: Message, now_s: float) -> bool:
        """Take one decoded message; True when it is the vehicle's. Messages not from the
        vehicle are counted and dropped (False)."""
        self._touch(now_s)
        src_system = int(msg.get_srcSystem())
        src_component = int(msg.get_srcComponent())
        mtype = str(msg.get_type())
        cfg = self.config
        v = self.vehicle
        if src_system == cfg.own_system_id and src_component == cfg.own_component_id:
            self.stats.ignored_own_echo += 1
            return False
        if v.system_id is None:
            if mtype == "HEARTBEAT" and self._is_vehicle_heartbeat(msg, src_system):
                v.system_id = src_system
                v.component_id = src_component
                v.autopilot = Autopilot.from_heartbeat(int(msg.autopilot))
                v.mav_type = int(msg.type)
                self._emit(VehicleDetected(now_s, src_system, src_component, v.autopilot,
                                           v.mav_type))
            elif cfg.vehicle_system_id is not None and src_system != cfg.vehicle_system_id:
                self.stats.ignored_other_system += 1
                return False
            else:
                self.stats.ignored_before_vehicle += 1
                return False
        if src_system != v.system_id:
            self.stats.ignored_other_system += 1
            return False
        handler = _HANDLERS.get(mtype)
        if self._stale(int(msg.get_seq()), src_component, mtype, now_s, handler is not None):
            return False
        self.stats.messages_accepted += 1
        self._alive(now_s)
        if handler is not None:
            handler(self, msg, now_s, src_component)
        return True

    def _stale(self, seq: int, component: int, mtype: str, now_s: float, acted_on: bool
               ) -> bool:
        """A frame the link acts on (``acted_on``) that is a duplicate of, or 1-127 behind,
        the newest frame from `component` that came less than `seq_resync_s` ago; else the
        frame is the newest, whatever its type (see "Stale frames")."""
        newest = self._newest.get(component)
        if newest is None:
            self._newest[component] = [seq, now_s]
            return False
        if (newest[0] - seq) & 0xFF < 128 and now_s < newest[1] + self._seq_resync_s:
            if not acted_on:
                return False  # nothing to drop; and not the newest
            self.stats.ignored_stale += 1
            if now_s >= self._stale_said_s + STALE_REPORT_S:
                self._stale_said_s = now_s
                self._emit(StaleFrame(now_s, component, mtype, seq, newest[0],
                                      self.stats.ignored_stale))
            return True
        newest[0] = seq  # in place: no allocation per frame
        newest[1] = now_s
        return False

    def _is_vehicle_heartbeat(self, msg: Message, src_system: int) -> bool:
        want = self.config.vehicle_system_id
        if want is not None and src_system != want:
            return False
        if int(msg.autopilot) == MAV_AUTOPILOT_INVALID or int(msg.type) in (
            MAV_TYPE_GCS,
            MAV_TYPE_ONBOARD_CONTROLLER,
        ):
            return False
        # Another component of the system that claims some other autopilot (found by the
        # fuzz: adopted, it failed bring-up with "neither PX4 nor ArduPilot") is not taken for
        # the vehicle; the autopilot's own component (1) is, whatever it says, so that a
        # stack we do not fly is still named as such.
        return (Autopilot.from_heartbeat(int(msg.autopilot)) is not Autopilot.UNKNOWN
                or int(msg.get_srcComponent()) == MAV_COMP_ID_AUTOPILOT1)

    def _on_heartbeat(self, msg: Message, now_s: float, src_component: int) -> None:
        v = self.vehicle
        if src_component != v.component_id:
            return  # a camera, gimbal or another companion of the same system
        base_mode = int(msg.base_mode)
        mode = decode_mode(v.autopilot, base_mode, int(msg.custom_mode))
        armed = bool(base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        v.system_status = int(msg.system_status)
        v.last_heartbeat_s = now_s
        self._emit(Heartbeat(now_s, v.system_id or 0, v.autopilot, mode, armed, v.system_status))
        if v.mode != mode:
            previous, v.mode = v.mode, mode
            self._emit(ModeChanged(now_s, previous, mode))
        if v.armed != armed:
            v.armed = armed
            self._emit(ArmedChanged(now_s, armed))

    def _alive(self, now_s: float) -> None:
        """Any valid frame from the vehicle's system keeps the link up (or brings it back)."""
        v = self.vehicle
        v.last_frame_s = now_s
        if not v.link_up:
            v.link_up = True
            if self._lost_at_s is not None:
                self._emit(LinkRestored(now_s, now_s - self._lost_at_s))
                self._lost_at_s = None

    @property
    def has_events(self) -> bool:
        """Events wait to be drained (a frame of any type can restore the link)."""
        return bool(self._events)

    def _on_extended_sys_state(self, msg: Message, now_s: float, _c: int) -> None:
        try:
            state = LandedState(int(msg.landed_state))
        except ValueError:
            state = LandedState.UNDEFINED
        v = self.vehicle
        if state != v.landed_state:
            previous, v.landed_state = v.landed_state, state
            self._emit(LandedStateChanged(now_s, previous, state))

    def _on_local_position(self, msg: Message, now_s: float, _c: int) -> None:
        if not all(math.isfinite(float(x)) for x in (msg.x, msg.y, msg.z)):
            # Never a position to hold at or to decide from (a corrupt or buggy sender):
            # the last good one stays, and staleness takes over if no good one follows.
            self.stats.impossible_positions += 1
            return
        self.vehicle.local_position = LocalPosition(
            int(msg.time_boot_ms), float(msg.x), float(msg.y), float(msg.z),
            float(msg.vx), float(msg.vy), float(msg.vz),
        )
        self.vehicle.local_position_time_s = now_s

    def _on_global_position(self, msg: Message, _now_s: float, _c: int) -> None:
        self.vehicle.relative_alt_m = int(msg.relative_alt) / 1000.0

    def _on_gps_global_origin(self, msg: Message, now_s: float, _c: int) -> None:
        origin = GlobalOrigin(int(msg.latitude) / 1e7, int(msg.longitude) / 1e7,
                              int(msg.altitude) / 1000.0, "GPS_GLOBAL_ORIGIN")
        if origin != self.vehicle.origin:
            self.vehicle.origin = origin
            self._emit(OriginReceived(now_s, origin))

    def _on_home_position(self, msg: Message, now_s: float, _c: int) -> None:
        home = GlobalOrigin(int(msg.latitude) / 1e7, int(msg.longitude) / 1e7,
                            int(msg.altitude) / 1000.0, "HOME_POSITION")
        self.vehicle.home_ned = (float(msg.x), float(msg.y), float(msg.z))
        if home != self.vehicle.home:
            self.vehicle.home = home
            if self.vehicle.origin is None:
                self._emit(OriginReceived(now_s, home))

    def _on_statustext(self, msg: Message, now_s: float, _c: int) -> None:
        raw = msg.text
        text = raw.decode("utf-8", "replace") if isinstance(raw, bytes | bytearray) else str(raw)
        st = StatusText(now_s, int(msg.severity), text.rstrip("\x00"))
        self.vehicle.statustexts.append(st)
        self._emit(st)
        if st.severity <= MAV_SEVERITY_WARNING:
            for refusal in list(self._refusals):
                self._refusals.remove(refusal)
                self._fail_refused(refusal, now_s, st.text)

    def _on_command_ack(self, msg: Message, now_s: float, _c: int) -> None:
        cfg = self.config
        target_system = int(getattr(msg, "target_system", 0) or 0)
        target_component = int(getattr(msg, "target_component", 0) or 0)
        if (target_system and target_system != cfg.own_system_id) or (
            target_component and target_component != cfg.own_component_id
        ):
            self.stats.ignored_other_acks += 1
            return
        cmd = self._inflight
        if cmd is None or int(msg.command) != cmd.spec.command:
            self.stats.ignored_other_acks += 1
            return
        result = int(msg.result)
        if result == MAV_RESULT_ACCEPTED:
            self._inflight = None
            self._emit(CommandAcked(now_s, cmd.token, cmd.spec.command, cmd.attempts))
        elif result == MAV_RESULT_IN_PROGRESS:
            cmd.deadline_s = now_s + cfg.command_in_progress_timeout_s
            cmd.attempts = cmd.attempts_max  # never retransmit a command being executed
        else:
            self._inflight = None
            reason = self._statustext_since(cmd.first_sent_s)
            refusal = _Refusal(cmd, result, now_s + cfg.statustext_grace_s)
            if reason is not None:
                self._fail_refused(refusal, now_s, reason)
            else:
                self._refusals.append(refusal)

    def _statustext_since(self, t_s: float) -> str | None:
        for st in reversed(self.vehicle.statustexts):
            if st.time_s < t_s:
                return None
            if st.severity <= MAV_SEVERITY_WARNING:
                return st.text
        return None

    def _fail_refused(self, refusal: _Refusal, now_s: float, text: str | None) -> None:
        name = MAV_RESULT_NAMES.get(refusal.result, str(refusal.result))
        reason = f"{refusal.cmd.spec.name}: {name}" + (f": {text}" if text else "")
        self._emit(CommandFailed(now_s, refusal.cmd.token, refusal.cmd.spec.command,
                                 refusal.result, reason, refusal.cmd.attempts))

    # ------------------------------------------------------------------------ poll
    def poll(self, now_s: float) -> list[Message]:
        """Advance timers to `now_s`; return the messages to send now, in order."""
        self._touch(now_s)
        out: list[Message] = []
        cfg = self.config
        v = self.vehicle
        if v.link_up and v.last_frame_s is not None and (
            now_s >= v.last_frame_s + cfg.link_timeout_s
        ):
            v.link_up = False
            self._lost_at_s = v.last_frame_s
            self._emit(LinkLost(now_s, now_s - v.last_frame_s))
        for refusal in list(self._refusals):
            if now_s >= refusal.deadline_s:
                self._refusals.remove(refusal)
                self._fail_refused(refusal, now_s, None)
        cmd = self._inflight
        if cmd is not None and now_s >= cmd.deadline_s:
            if cmd.attempts < cmd.attempts_max:
                out.append(self._transmit(cmd, now_s))
                self.stats.command_retries += 1
            else:
                self._inflight = None
                self._emit(CommandFailed(
                    now_s, cmd.token, cmd.spec.command, None,
                    f"{cmd.spec.name}: no COMMAND_ACK after {cmd.attempts} attempts",
                    cmd.attempts,
                ))
        if self._inflight is None and self._queue and v.system_id is not None:
            cmd = self._queue.popleft()
            self._inflight = cmd
            cmd.first_sent_s = now_s
            out.append(self._transmit(cmd, now_s))
        return out

    def heartbeat(self, now_s: float) -> Message | None:
        """Our HEARTBEAT when one is due (1 Hz by default), only while the planner is healthy:
        a companion whose decision loop died falls silent, and the autopilot sees it go."""
        if not self.planner_healthy(now_s):
            self._next_heartbeat_s = None
            return None
        due = self._next_heartbeat_s
        if due is not None and now_s < due:
            return None
        period = self.config.heartbeat_period_s
        self._next_heartbeat_s = (
            due + period if due is not None and now_s - due < period else now_s + period
        )
        self.stats.heartbeats_sent += 1
        return dialect.MAVLink_heartbeat_message(
            MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE, 3,
        )

    def next_heartbeat_s(self) -> float | None:
        """When `heartbeat` next sends; None when it will not without new input (before the
        first beat, or when the planner will have stopped reporting by then)."""
        if self._planner_alive_s is None or self._next_heartbeat_s is None:
            return None
        due = self._next_heartbeat_s
        return due if due <= self._planner_alive_s + self.config.planner_timeout_s else None

    def next_deadline_s(self) -> float | None:
        """The earliest time at which `poll` has something to do (None: only on input)."""
        times: list[float] = []
        v = self.vehicle
        if v.link_up and v.last_frame_s is not None:
            times.append(v.last_frame_s + self.config.link_timeout_s)
        times.extend(r.deadline_s for r in self._refusals)
        if self._inflight is not None:
            times.append(self._inflight.deadline_s)
        elif self._queue and v.system_id is not None and self._boot_s is not None:
            times.append(self._boot_s)  # due at once
        return min(times) if times else None

    def _transmit(self, cmd: _Command, now_s: float) -> Message:
        v = self.vehicle
        p = cmd.spec.params
        msg = dialect.MAVLink_command_long_message(
            v.system_id or 0, v.component_id or 0, cmd.spec.command, min(cmd.attempts, 255),
            p[0], p[1], p[2], p[3], p[4], p[5], p[6],
        )
        cmd.attempts += 1
        cmd.deadline_s = now_s + cmd.timeout_s
        self.stats.commands_sent += 1
        return msg

    def _touch(self, now_s: float) -> None:
        if self._boot_s is None:
            self._boot_s = now_s

    def _emit(self, event: Event) -> None:
        self._events.append(event)


_HANDLERS: dict[str, Any] = {
    "HEARTBEAT": Link._on_heartbeat,
    "EXTENDED_SYS_STATE": Link._on_extended_sys_state,
    "LOCAL_POSITION_NED": Link._on_local_position,
    "GLOBAL_POSITION_INT": Link._on_global_position,
    "GPS_GLOBAL_ORIGIN": Link._on_gps_global_origin,
    "HOME_POSITION": Link._on_home_position,
    "STATUSTEXT": Link._on_statustext,
    "COMMAND_ACK": Link._on_command_ack,
}

#: The message types the link acts on: any other message cannot change its state.
HANDLED_MESSAGES = frozenset(_HANDLERS)
#: Their ids: the only messages the companion's codec decodes (`Codec(decode_ids=...)`); any
#: other valid frame still reaches `Link.receive`, undecoded (a `RawFrame`).
HANDLED_MESSAGE_IDS = message_ids(HANDLED_MESSAGES)
