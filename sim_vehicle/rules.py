"""Autopilot personalities as rule objects over the shared kinematics of ``vehicle.Vehicle``.

A ``Vehicle`` holds one ``rules`` object (``Px4Rules`` or ``ArduPilotRules``, both
``AutopilotRules``) and asks it every question whose answer depends on the firmware: mode
numbers and names, the guidance a mode implies, what arming requires and how a refusal is
said, mode and takeoff acceptance, the setpoint-loss failsafe, how a position target is read,
the controller's speeds and accelerations, landing and land detection, the fence and
auto-disarm parameters, parameter names, defaults and wire encoding, HEARTBEAT and
AUTOPILOT_VERSION fields, the default streams, who gets an answer, the start-up
(``sim_vehicle.startup``), and the STATUSTEXT texts. The vehicle never branches on
personality.

Rules are stateless: every method that changes the vehicle is handed it and uses its public
helpers (``say``, ``refuse``, ``enter``, ``hold_here`` ...). pymavlink is used for its enum
constants only. Every rule below is what the real autopilot does where a client can tell,
from its source and from the probes of issue #10 (tests/conformance/); RC is not modelled, so
where the real answer depends on it the mock is a vehicle without RC.

PX4 (Commander, HealthAndArmingChecks, the failsafe framework, mc_pos_control, Navigator)
    custom_mode = main_mode << 16 | sub_mode << 24 (OFFBOARD = 6 << 16, Hold = AUTO/LOITER).
    Mode requests, DO_SET_MODE and NAV_TAKEOFF alike, go through the user intention
    (``UserModeIntention::change``): always accepted while disarmed ("Always allow mode
    change while disarmed"), so OFFBOARD is accepted with no setpoint at all and NAV_TAKEOFF
    disarmed just selects AUTO.TAKEOFF; armed, only a mode that can run now is accepted
    (TEMPORARILY_REJECTED otherwise). OFFBOARD can run while one setpoint is younger than
    COM_OF_LOSS_T and the local position is valid (checks/offboardCheck.cpp: there is no
    minimum stream duration). Arming checks the current mode's requirements
    (``canArm(nav_state)``): in OFFBOARD without a fresh setpoint, in Land or Return (modes
    that prevent arming), before the estimator is ready: TEMPORARILY_REJECTED. Arming in
    AUTO.TAKEOFF takes off. The last user mode that does not prevent arming is restored
    after a disarm (``UserModeIntention::onDisarm``), so a vehicle landed from OFFBOARD is in
    OFFBOARD again. PX4 sends no STATUSTEXT for any of this (it reports through the events
    protocol): every refusal, failsafe and arming here is silent. Setpoint loss for
    COM_OF_LOSS_T runs COM_OBL_RC_ACT (``Failsafe::fromOffboardLossActParam``), which also
    becomes the user intention: 0 Position and 1 Altitude (and 2 Manual) are pilot modes with
    no pilot, so the vehicle sinks (measured on SITL without RC: POSCTL, about 1.1 / 1.9 /
    2.4 m at 1 / 2 / 3 s from 5 m); 3 Return, 4 Land, 5 Hold; 6 Terminate and 7 Disarm at
    once and forced, in the air too, so the vehicle falls. HEARTBEAT base_mode follows the
    control mode (MANUAL_INPUT in pilot modes, GUIDED and AUTO in auto modes, STABILIZE once
    attitude is controlled), system_status is UNINIT while the pre-flight checks fail,
    STANDBY when they pass, ACTIVE armed, CRITICAL in a failsafe. NAV_TAKEOFF param7 is AMSL
    (NaN: MIS_TAKEOFF_ALT above home). Each ignore bit of type_mask is honoured per axis
    (PX4 fills NaN per axis), except in BODY_NED, where PX4 ignores the position and takes
    the velocity as one group (any ignore bit drops it all), rotated by yaw. A target with
    nothing left to fly is no offboard signal. Climb: after arming the motors spool up for
    COM_SPOOLUP_TIME, then the takeoff ramp (TakeoffHandling) raises the climb limit from 0
    to MPC_Z_VEL_MAX_UP over MPC_TKO_RAMP_T; position gain MPC_Z_P. Land: MPC_LAND_SPEED,
    faster above MPC_LAND_ALT2, MPC_LAND_CRWL below MPC_LAND_ALT3 (SIH has a range sensor),
    and the land detector takes ``PX4_LAND_DETECT_S`` after touchdown; landed_state is
    LANDING while the Land mode descends.
ArduPilot Copter (Copter::set_mode, AP_Arming, mode_guided.cpp, mode_land.cpp)
    custom_mode is the Copter mode number (GUIDED = 4). Any mode is accepted while disarmed
    (``ignore_checks = !motors->armed()``); armed, modes that need a position are refused
    without one (FAILED). Arming is refused with MAV_RESULT_FAILED and a STATUSTEXT per
    failing check ("Arm: ..."); while disarmed and failing, the failures are repeated as
    "PreArm: ..." every 30 s. NAV_TAKEOFF (param7 metres above home) only in GUIDED, armed,
    landed, refused FAILED without a text otherwise; the copter stays landed (ON_GROUND) for
    ``ARDUPILOT_SPOOL_UP_S`` before it lifts, then climbs at WPNAV_SPEED_UP with
    WPNAV_ACCEL_Z. Guided control never lifts a landed copter: a position or velocity target
    in GUIDED takes over from a takeoff still under way (``ModeGuided::set_destination``
    leaves the TakeOff sub-mode), so an airborne copter goes on to the target and a landed
    one stays on the ground and auto-disarms after DISARM_DELAY. Position targets persist;
    velocity targets stop after GUID_TIMEOUT (a combined position + velocity target keeps
    its position, as the PosVelAccel sub-mode). Position, velocity and acceleration groups
    are each ignored as a whole when any of their bits is set. BODY_NED / BODY_OFFSET_NED /
    LOCAL_OFFSET_NED positions are offsets from the current position, BODY frames rotated by
    yaw. A mode change sends a HEARTBEAT at once; a COMMAND_ACK and every other answer go to
    the link the request came on only. LOITER, ALT_HOLD and POSHOLD (and STABILIZE, ACRO)
    with no RC throttle sink at PILOT_SPEED_DN (0: PILOT_SPEED_UP; measured in LOITER only).
    LAND descends at LAND_SPEED below LAND_ALT_LOW, landed_state LANDING, and disarms at once
    when the land detector says landed. HEARTBEAT:
    MANUAL_INPUT always, GUIDED while the position controller runs, system_status STANDBY
    while landed, ACTIVE in the air, CRITICAL in a failsafe. Streams: none but HEARTBEAT
    until a client asks (the SITL link's SRn_ rates are 0).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, replace
from enum import IntEnum, StrEnum
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle.model import (
    MASK_ACC,
    MASK_POS,
    MASK_VEL,
    MASK_VX,
    MASK_VY,
    MASK_VZ,
    MASK_X,
    MASK_Y,
    MASK_Z,
    MAV_FRAME_BODY_NED,
    MAV_FRAME_BODY_OFFSET_NED,
    MAV_FRAME_LOCAL_NED,
    MAV_FRAME_LOCAL_OFFSET_NED,
    TARGET_STOPPED,
    Guidance,
    LandedState,
    Outcome,
    ParamType,
    Personality,
    Refusal,
    ResolvedTarget,
    Result,
)
from sim_vehicle.startup import ARDUPILOT_STARTUP, PX4_STARTUP, StartupTimeline

if TYPE_CHECKING:
    from sim_vehicle.vehicle import Vehicle

# ArduCopter SITL after NAV_TAKEOFF: land_complete held for 2.0-3.0 s (HEARTBEAT system_status
# STANDBY -> ACTIVE, EXTENDED_SYS_STATE ON_GROUND -> TAKEOFF) while the motors spool up and
# the throttle rises to lift-off (tests/conformance/real_ardupilot.json, a15, heartbeat_log).
ARDUPILOT_SPOOL_UP_S = 2.4
# ArduCopter SITL LAND: "SIM Hit ground" to landed_state ON_GROUND took 1.86 s (the land
# detector's LAND_DETECTOR_TRIGGER_SEC and its maybe-landed stage), then the disarm 0.27 s.
ARDUPILOT_LAND_DETECT_S = 1.9
ARDUPILOT_LAND_DISARM_S = 0.25
# PX4 SITL LAND from 5 m took 14.3 s to landed_state ON_GROUND, where MPC_LAND_SPEED and
# MPC_LAND_CRWL account for about 9.2 s: after touchdown the thrust has to ramp down before
# the MC land detector passes ground contact, maybe landed and landed (fitted to the probe).
PX4_LAND_DETECT_S = 5.0
# PX4 SITL without RC after an offboard loss (POSCTL, no stick input): the altitude dropped
# 1.12 / 1.86 / 2.43 m at 1 / 2 / 3 s after the mode change from 5 m, a sink that slows with
# height: fitted as a descent speed proportional to the height above home.
PX4_NO_RC_SINK_1_S = 0.3
PARAM_INDEX_NONE = 0xFFFF  # PARAM_VALUE.param_index -1 (the field is uint16)

# What a personality answers a failsafe action with: "land", "return", "hold", or for PX4's
# offboard loss "position", "altitude", "manual" (its pilot modes).
FailsafeAction = str


class Transport(StrEnum):
    UDP = "udp"  # PX4 SITL: the vehicle binds a port and sends to the client's
    TCP = "tcp"  # ArduPilot SITL: the vehicle listens; every connection is a peer


def px4_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


class Px4Mode(IntEnum):
    MANUAL = px4_mode(1)
    ALTCTL = px4_mode(2)
    POSCTL = px4_mode(3)
    AUTO_TAKEOFF = px4_mode(4, 2)
    AUTO_LOITER = px4_mode(4, 3)
    AUTO_MISSION = px4_mode(4, 4)
    AUTO_RTL = px4_mode(4, 5)
    AUTO_LAND = px4_mode(4, 6)
    ACRO = px4_mode(5)
    OFFBOARD = px4_mode(6)
    STABILIZED = px4_mode(7)


PX4_PILOT_MODES = frozenset({Px4Mode.MANUAL, Px4Mode.ALTCTL, Px4Mode.POSCTL, Px4Mode.ACRO,
                             Px4Mode.STABILIZED})
# Modes whose requirements include preventing arming (ModeUtil: mode_req_prevent_arming):
# arming is refused in them and they are never restored after a disarm.
PX4_PREVENT_ARMING = frozenset({Px4Mode.AUTO_LAND, Px4Mode.AUTO_RTL})
PX4_NEED_POSITION = frozenset({Px4Mode.AUTO_TAKEOFF, Px4Mode.AUTO_LOITER, Px4Mode.AUTO_MISSION,
                               Px4Mode.AUTO_RTL})


class CopterMode(IntEnum):
    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    POSHOLD = 16
    BRAKE = 17
    SMART_RTL = 21


# Modes whose position controller runs (HEARTBEAT's GUIDED flag, GCS_MAVLINK_Copter::base_mode)
# and that need a position estimate to be entered armed (Mode::requires_GPS).
COPTER_POSITION_MODES = frozenset({CopterMode.GUIDED, CopterMode.LOITER, CopterMode.RTL,
                                   CopterMode.AUTO, CopterMode.POSHOLD, CopterMode.BRAKE,
                                   CopterMode.SMART_RTL, CopterMode.CIRCLE, CopterMode.LAND})
# Pilot-throttle modes: with no RC the throttle input is at its minimum, so they sink.
COPTER_PILOT_THROTTLE_MODES = frozenset({CopterMode.LOITER, CopterMode.ALT_HOLD,
                                      CopterMode.POSHOLD, CopterMode.STABILIZE,
                                      CopterMode.ACRO})

# Names and defaults as the real firmware has them (a subset).
PX4_PARAMS: dict[str, tuple[float, ParamType]] = {
    "COM_OF_LOSS_T": (1.0, ParamType.REAL32),
    "COM_OBL_RC_ACT": (0, ParamType.INT32),
    "COM_DISARM_LAND": (2.0, ParamType.REAL32),
    "COM_DISARM_PRFLT": (10.0, ParamType.REAL32),
    "COM_ARM_WO_GPS": (0, ParamType.INT32),
    "COM_SPOOLUP_TIME": (1.0, ParamType.REAL32),
    "MIS_TAKEOFF_ALT": (2.5, ParamType.REAL32),
    "MPC_XY_VEL_MAX": (12.0, ParamType.REAL32),
    "MPC_ACC_HOR": (3.0, ParamType.REAL32),
    "MPC_Z_VEL_MAX_UP": (3.0, ParamType.REAL32),
    "MPC_Z_VEL_MAX_DN": (1.5, ParamType.REAL32),
    "MPC_ACC_UP_MAX": (4.0, ParamType.REAL32),
    "MPC_ACC_DOWN_MAX": (3.0, ParamType.REAL32),
    "MPC_Z_P": (1.0, ParamType.REAL32),
    "MPC_TKO_SPEED": (1.5, ParamType.REAL32),
    "MPC_TKO_RAMP_T": (3.0, ParamType.REAL32),
    "MPC_LAND_SPEED": (0.7, ParamType.REAL32),
    "MPC_LAND_CRWL": (0.3, ParamType.REAL32),
    "MPC_LAND_ALT1": (10.0, ParamType.REAL32),
    "MPC_LAND_ALT2": (5.0, ParamType.REAL32),
    "MPC_LAND_ALT3": (1.0, ParamType.REAL32),
    "RTL_RETURN_ALT": (30.0, ParamType.REAL32),
    "GF_ACTION": (2, ParamType.INT32),
    "GF_MAX_HOR_DIST": (0.0, ParamType.REAL32),
    "GF_MAX_VER_DIST": (0.0, ParamType.REAL32),
    "BAT_CRIT_THR": (0.07, ParamType.REAL32),
    "BAT_LOW_THR": (0.15, ParamType.REAL32),
    "SYS_HITL": (0, ParamType.INT32),
    "MAV_SYS_ID": (1, ParamType.INT32),
    "NAV_DLL_ACT": (0, ParamType.INT32),
}

ARDUPILOT_PARAMS: dict[str, tuple[float, ParamType]] = {
    "GUID_TIMEOUT": (3.0, ParamType.REAL32),
    "GUID_OPTIONS": (0, ParamType.INT32),
    "FENCE_ENABLE": (0, ParamType.INT8),
    "FENCE_TYPE": (7, ParamType.INT8),
    "FENCE_ACTION": (1, ParamType.INT8),
    "FENCE_ALT_MAX": (100.0, ParamType.REAL32),
    "FENCE_RADIUS": (300.0, ParamType.REAL32),
    "FENCE_MARGIN": (2.0, ParamType.REAL32),
    "DISARM_DELAY": (10, ParamType.INT8),
    "RTL_ALT": (1500, ParamType.INT32),
    "LAND_SPEED": (50, ParamType.INT16),
    "LAND_ALT_LOW": (1000, ParamType.INT16),
    "WPNAV_SPEED": (1000.0, ParamType.REAL32),
    "WPNAV_ACCEL": (250.0, ParamType.REAL32),
    "WPNAV_SPEED_UP": (250.0, ParamType.REAL32),
    "WPNAV_SPEED_DN": (150.0, ParamType.REAL32),
    "WPNAV_ACCEL_Z": (100.0, ParamType.REAL32),
    "PSC_POSZ_P": (1.0, ParamType.REAL32),
    "PILOT_SPEED_UP": (250, ParamType.INT16),
    "PILOT_SPEED_DN": (0, ParamType.INT16),
    "PILOT_ACCEL_Z": (250, ParamType.INT16),
    "ARMING_CHECK": (1, ParamType.INT32),
    "BATT_LOW_VOLT": (10.5, ParamType.REAL32),
    "BATT_FS_LOW_ACT": (0, ParamType.INT8),
    "SYSID_THISMAV": (1, ParamType.INT16),
    "FS_GCS_ENABLE": (0, ParamType.INT8),
    "FRAME_CLASS": (1, ParamType.INT8),
}

CAPABILITIES_COMMON = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)

_M = mavlink
# PX4's onboard-mode link (the 14540 offboard port), the rates measured on SITL: what a client
# gets before it asks for anything (GPS_GLOBAL_ORIGIN only on request). Seconds; 0: off.
PX4_DEFAULT_INTERVALS_S: dict[int, float] = {
    _M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    _M.MAVLINK_MSG_ID_SYS_STATUS: 0.2,
    _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.2,
    _M.MAVLINK_MSG_ID_GPS_RAW_INT: 0.125,
    _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.02,
    _M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0 / 30.0,
    _M.MAVLINK_MSG_ID_ATTITUDE: 0.01,
    _M.MAVLINK_MSG_ID_BATTERY_STATUS: 2.0,
    _M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    _M.MAVLINK_MSG_ID_HOME_POSITION: 2.0,
    _M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 0.1,
    _M.MAVLINK_MSG_ID_VFR_HUD: 0.1,
}
# Messages PX4's mavlink module has a stream for beyond those the mock builds: an interval
# request for one is accepted (MavlinkReceiver::set_message_interval finds its stream), and
# nothing flows (the mock publishes no such topic), as on a PX4 whose topic is silent.
PX4_OTHER_STREAMS: frozenset[int] = frozenset(getattr(_M, f"MAVLINK_MSG_ID_{name}") for name in (
    "ATTITUDE_QUATERNION", "ATTITUDE_TARGET", "HIGHRES_IMU", "ALTITUDE", "ODOMETRY",
    "ESTIMATOR_STATUS", "TIMESYNC",
))
# ArduPilot SITL's link: HEARTBEAT only until a client sets intervals or data streams.
ARDUPILOT_DEFAULT_INTERVALS_S: dict[int, float] = {_M.MAVLINK_MSG_ID_HEARTBEAT: 1.0}

_FLAG_ARMED: int = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
_FLAG_MANUAL: int = mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
_FLAG_STABILIZE: int = mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
_FLAG_GUIDED: int = mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
_FLAG_AUTO: int = mavlink.MAV_MODE_FLAG_AUTO_ENABLED
_FLAG_CUSTOM: int = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
_STATE_UNINIT: int = mavlink.MAV_STATE_UNINIT
_STATE_STANDBY: int = mavlink.MAV_STATE_STANDBY
_STATE_ACTIVE: int = mavlink.MAV_STATE_ACTIVE
_STATE_CRITICAL: int = mavlink.MAV_STATE_CRITICAL


@dataclass(frozen=True, slots=True)
class VerticalControl:
    """The vertical controller a personality runs now: limits and gain, m/s, m/s², 1/s."""

    up_m_s: float
    down_m_s: float
    accel_up_m_s2: float
    accel_down_m_s2: float
    gain_1_s: float


def _nan_unless(ignored: int, value: float) -> float:
    return math.nan if ignored else value


def _arm_failed(*why: str) -> Refusal:
    """ArduPilot's refused arming: FAILED, one "Arm: ..." STATUSTEXT per failing check."""
    return Refusal(Result.FAILED, "Arm: " + why[0], tuple(f"Arm: {w}" for w in why))


def _gradual(x: float, x_low: float, x_high: float, y_low: float, y_high: float) -> float:
    """PX4's math::gradual: y_low below x_low, y_high above x_high, linear between."""
    if x <= x_low:
        return y_low
    if x >= x_high:
        return y_high
    return y_low + (x - x_low) / (x_high - x_low) * (y_high - y_low)


class AutopilotRules:
    """The interface both personalities implement; see the module docstring."""

    personality: Personality
    params: dict[str, tuple[float, ParamType]]
    system_id_param: str
    boot_mode: int
    land_mode: int
    rtl_mode: int
    mode_after_takeoff: int | None  # the mode a finished takeoff leaves the vehicle in
    mav_autopilot: int  # HEARTBEAT.autopilot
    capabilities: int  # AUTOPILOT_VERSION.capabilities
    flight_sw_version: int
    transport: Transport
    startup: StartupTimeline
    default_intervals_s: dict[int, float]
    #: Accepted by SET_MESSAGE_INTERVAL though the mock never builds them (nothing flows).
    other_streams: frozenset[int]
    home_is_mission_item_0: bool
    disarm_keeps_setpoint: bool
    climb_setpoint_keeps_armed: bool  # landed, a climb target holds off the auto-disarm
    grounded_while_landed: bool  # landed, TAKEOFF / TRACK guidance does not move it
    sends_statustext: bool  # False: the vehicle says nothing (PX4's events protocol)
    replies_to_sender: bool  # answers go to the requesting link only (else every link)
    heartbeat_on_mode_change: bool  # a HEARTBEAT goes out at once after a mode change
    announces_origin: bool  # HOME_POSITION and GPS_GLOBAL_ORIGIN sent when the origin is set
    echoes_global_target: bool  # POSITION_TARGET_GLOBAL_INT after a local target
    echoes_trajectory: bool  # POSITION_TARGET_LOCAL_NED: the full setpoint flown, always
    position_before_origin: bool  # GLOBAL_POSITION_INT (zeros) before there is a position
    param_set_echoes: int  # PARAM_VALUEs answering one PARAM_SET
    request_unavailable: Result  # REQUEST_MESSAGE of what does not exist yet (no reply)
    land_detect_s: float  # touchdown to landed (the land detector)
    armed_text: str
    disarm_in_air_text: str
    land_disarmed_text: str

    # ------------------------------------------------------------------ modes
    def mode_name(self, mode: int) -> str:
        raise NotImplementedError

    def guidance_for(self, mode: int, *, has_setpoint: bool) -> Guidance:
        """The guidance a mode implies, before the grounded rule of ``Vehicle.enter``."""
        raise NotImplementedError

    def failsafe_mode(self, action: FailsafeAction) -> int:
        raise NotImplementedError

    def screen_mode(self, v: Vehicle, mode: int, now_s: float) -> Outcome | None:
        """The answer that stands instead of switching to ``mode`` (a refusal, or PX4's
        takeoff), or None to switch."""
        raise NotImplementedError

    def clears_setpoint_on_entry(self, mode: int, previous: int) -> bool:
        return False

    def on_enter(self, v: Vehicle, mode: int) -> None:
        """After the vehicle entered ``mode`` (commanded, by a failsafe or by a takeoff's
        end)."""

    def custom_mode_from_command(self, param2: float, param3: float) -> int:
        """custom_mode from MAV_CMD_DO_SET_MODE's params 2 and 3."""
        raise NotImplementedError

    def base_mode(self, v: Vehicle) -> int:
        """HEARTBEAT.base_mode."""
        raise NotImplementedError

    def system_status(self, v: Vehicle, now_s: float) -> int:
        """HEARTBEAT.system_status."""
        raise NotImplementedError

    # ------------------------------------------------------------------ arming, flight
    def arming_refusal(self, v: Vehicle, now_s: float) -> Refusal | None:
        """Why arming would be refused now, or None. Pure: also asked for HEARTBEAT and
        SYS_STATUS, and by the periodic pre-arm report."""
        raise NotImplementedError

    def prearm_refusal(self, v: Vehicle, now_s: float) -> Refusal | None:
        """The pre-arm checks alone (SYS_STATUS's PREARM_CHECK bit, the periodic report):
        by default the same as arming."""
        return self.arming_refusal(v, now_s)

    def prearm_report(self, refusal: Refusal) -> tuple[str, ...]:
        """The periodic texts of a failing pre-arm check (none: the autopilot sends none)."""
        return ()

    def on_armed(self, v: Vehicle, now_s: float) -> None:
        """After arming."""

    def on_disarmed(self, v: Vehicle, now_s: float) -> None:
        """After a disarm."""

    def disarmed_text(self, why: str) -> str:
        raise NotImplementedError

    def takeoff(self, v: Vehicle, altitude_param: float, now_s: float) -> Outcome:
        """NAV_TAKEOFF."""
        raise NotImplementedError

    def resolve_target(self, v: Vehicle, frame: int, type_mask: int,
                       xyz: tuple[float, float, float],
                       vxyz: tuple[float, float, float]) -> ResolvedTarget | None:
        """A SET_POSITION_TARGET_LOCAL_NED in LOCAL_NED terms; None: ignored;
        ``TARGET_STOPPED``: taken, and handled here (the vehicle stopped, nothing to store)."""
        raise NotImplementedError

    def on_new_target(self, v: Vehicle, now_s: float) -> None:
        """After a target is stored."""

    def setpoint_gap_s(self, params: dict[str, float]) -> float:
        """The longest gap between setpoints that still counts as one stream."""
        return 1.0

    def supervise(self, v: Vehicle, now_s: float) -> bool:
        """The personality's checks each integration step while armed; True: it disarmed the
        vehicle, so the shared checks (fence, battery, landing) are skipped this step."""
        return False

    def fence(self, params: dict[str, float]) -> tuple[bool, float, float, FailsafeAction]:
        """(enabled, radius_m, height_m, action); a radius or height of 0 is no limit, an
        action of "" only warns."""
        raise NotImplementedError

    def landed_disarm(self, v: Vehicle) -> tuple[bool, float]:
        """(after_landing, delay_s) of the auto-disarm of a landed vehicle."""
        raise NotImplementedError

    def vertical_control(self, v: Vehicle, now_s: float) -> VerticalControl:
        """The vertical limits and gain for the vehicle's guidance now."""
        raise NotImplementedError

    def horizontal_accel_m_s2(self, params: dict[str, float]) -> float:
        raise NotImplementedError

    def land_speed_m_s(self, params: dict[str, float], height_m: float) -> float:
        """The descent speed of a landing at ``height_m`` above home."""
        raise NotImplementedError

    def sink_speed_m_s(self, v: Vehicle) -> float:
        """The descent speed of a pilot mode with no pilot (``Guidance.SINK``)."""
        raise NotImplementedError

    def rtl_altitude_m(self, params: dict[str, float]) -> float:
        raise NotImplementedError

    def echoed_type_mask(self, type_mask: int) -> int:
        """POSITION_TARGET_LOCAL_NED.type_mask of the echo of a target sent with ``type_mask``."""
        return type_mask

    def in_guided(self, v: Vehicle) -> bool:
        """In the mode that flies external targets (ArduPilot's echo is sent only there)."""
        return False

    # ------------------------------------------------------------------ parameters on the wire
    def param_to_wire(self, value: float, kind: ParamType) -> float:
        """PARAM_VALUE.param_value for a parameter of type ``kind``."""
        return float(value)

    def param_from_wire(self, wire: float, kind: ParamType) -> float:
        """The value a PARAM_SET's param_value carries."""
        return wire

    def by_name_index(self, index: int) -> int:
        """param_index of the answer to a read by name or to a set."""
        return index

    def unknown_param_text(self, name: str) -> str | None:
        """The STATUSTEXT after a set of an unknown name (None: silence)."""
        return None

    def unknown_param_index_text(self, index: int) -> str | None:
        """The STATUSTEXT after a read of an index out of range (None: silence)."""
        return None


class Px4Rules(AutopilotRules):
    personality = Personality.PX4
    params = PX4_PARAMS
    system_id_param = "MAV_SYS_ID"
    boot_mode = int(Px4Mode.AUTO_LOITER)
    land_mode = int(Px4Mode.AUTO_LAND)
    rtl_mode = int(Px4Mode.AUTO_RTL)
    mode_after_takeoff = int(Px4Mode.AUTO_LOITER)
    mav_autopilot = mavlink.MAV_AUTOPILOT_PX4
    capabilities = (CAPABILITIES_COMMON | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
    flight_sw_version = (1 << 24) | (16 << 16) | (0 << 8) | 0  # 1.16.0 dev, as measured
    transport = Transport.UDP
    startup = PX4_STARTUP
    default_intervals_s = PX4_DEFAULT_INTERVALS_S
    other_streams = PX4_OTHER_STREAMS
    home_is_mission_item_0 = False
    disarm_keeps_setpoint = True
    # A climb setpoint keeps PX4 armed (it takes off by setpoint).
    climb_setpoint_keeps_armed = True
    grounded_while_landed = False
    sends_statustext = False
    # One mavlink instance serves every client of the port: they all see every answer.
    replies_to_sender = False
    heartbeat_on_mode_change = False  # the HEARTBEAT stream shows it, at 1 Hz (measured)
    announces_origin = False
    echoes_global_target = False
    echoes_trajectory = True
    position_before_origin = False
    # The set handler's answer and the parameter-changed notification: two, as measured.
    param_set_echoes = 2
    # MavlinkReceiver::handle_request_message_command: DENIED when nothing could be sent.
    request_unavailable = Result.DENIED
    land_detect_s = PX4_LAND_DETECT_S
    # What PX4 would report (through events, never sent here as STATUSTEXT).
    armed_text = "Armed by external command"
    disarm_in_air_text = "Disarming denied: not landed"
    land_disarmed_text = "Land denied: disarmed"

    def mode_name(self, mode: int) -> str:
        return Px4Mode(mode).name if mode in Px4Mode._value2member_map_ else "?"

    def guidance_for(self, mode: int, *, has_setpoint: bool) -> Guidance:
        if mode in PX4_PILOT_MODES:
            return Guidance.SINK
        return {
            Px4Mode.AUTO_TAKEOFF: Guidance.TAKEOFF,
            Px4Mode.AUTO_LAND: Guidance.LAND,
            Px4Mode.AUTO_RTL: Guidance.RTL,
            Px4Mode.OFFBOARD: Guidance.TRACK,
        }.get(Px4Mode(mode), Guidance.HOLD)

    def failsafe_mode(self, action: FailsafeAction) -> int:
        return int({"land": Px4Mode.AUTO_LAND, "return": Px4Mode.AUTO_RTL,
                    "position": Px4Mode.POSCTL, "altitude": Px4Mode.ALTCTL,
                    "manual": Px4Mode.STABILIZED}.get(action, Px4Mode.AUTO_LOITER))

    def _cannot_run(self, v: Vehicle, mode: int, now_s: float) -> str | None:
        """Why ``mode``'s requirements fail now (HealthAndArmingChecks' mode requirements)."""
        if mode == Px4Mode.OFFBOARD and not v.offboard_stream_ok(now_s):
            return "offboard signal lost"
        if mode == Px4Mode.AUTO_MISSION and v.mission_counts[0] == 0:
            return "no valid mission"
        if mode in PX4_NEED_POSITION and not v.position_ok(now_s):
            return "no global position"
        return None

    def screen_mode(self, v: Vehicle, mode: int, now_s: float) -> Outcome | None:
        if mode not in Px4Mode._value2member_map_:
            return v.refuse(Refusal(Result.UNSUPPORTED, "Mode change rejected: unknown mode"))
        if mode == Px4Mode.AUTO_TAKEOFF:
            return v.takeoff(math.nan, now_s)
        if not v.armed:
            return None  # "Always allow mode change while disarmed": arming checks it
        why = self._cannot_run(v, mode, now_s)
        if why is not None:
            return v.refuse(Refusal(Result.TEMPORARILY_REJECTED, f"Mode change rejected: {why}"))
        return None

    def on_enter(self, v: Vehicle, mode: int) -> None:
        if mode not in PX4_PREVENT_ARMING:
            v.mode_after_disarm = mode

    def custom_mode_from_command(self, param2: float, param3: float) -> int:
        return px4_mode(int(param2), int(param3))

    def base_mode(self, v: Vehicle) -> int:
        base = _FLAG_CUSTOM | (_FLAG_ARMED if v.armed else 0)
        if v.mode >> 16 & 0xFF == 4:  # AUTO.*
            return base | _FLAG_STABILIZE | _FLAG_GUIDED | _FLAG_AUTO
        if v.mode == Px4Mode.OFFBOARD:
            # The control mode comes from the offboard setpoints: none yet, nothing controlled.
            return base | (_FLAG_STABILIZE if v.setpoint is not None else 0)
        if v.mode == Px4Mode.ACRO:
            return base | _FLAG_MANUAL
        return base | _FLAG_MANUAL | _FLAG_STABILIZE

    def system_status(self, v: Vehicle, now_s: float) -> int:
        if v.armed:
            return _STATE_CRITICAL if v.failsafe_active else _STATE_ACTIVE
        if self.arming_refusal(v, now_s) is not None:
            return _STATE_UNINIT  # pre-flight checks fail
        return _STATE_STANDBY

    def arming_refusal(self, v: Vehicle, now_s: float) -> Refusal | None:
        def denied(why: str) -> Refusal:
            return Refusal(Result.TEMPORARILY_REJECTED, f"Arming denied: {why}")

        if not v.started(now_s):
            return denied("estimator not ready")
        if not v.position_ok(now_s):
            return denied("no global position")
        if v.battery_pct <= 10.0:
            return denied("battery low")
        if v.mode in PX4_PREVENT_ARMING:
            return denied(f"not possible in {self.mode_name(v.mode)}")
        why = self._cannot_run(v, v.mode, now_s)
        return None if why is None else denied(why)

    def on_armed(self, v: Vehicle, now_s: float) -> None:
        if v.mode == Px4Mode.AUTO_TAKEOFF:
            v.start_takeoff(now_s)  # armed in Takeoff: it takes off

    def on_disarmed(self, v: Vehicle, now_s: float) -> None:
        if v.mode != v.mode_after_disarm:
            v.mode = v.mode_after_disarm  # UserModeIntention::onDisarm
            v.mode_changed()
            v.event(now_s, f"mode {v.mode_name()} (restored after the disarm)")

    def disarmed_text(self, why: str) -> str:
        return f"Disarmed by {why}"

    def takeoff(self, v: Vehicle, altitude_param: float, now_s: float) -> Outcome:
        if math.isfinite(altitude_param):
            rel = altitude_param - v.home_geodetic().alt_amsl_m
        else:
            rel = v.params["MIS_TAKEOFF_ALT"]
        if v.armed and not v.position_ok(now_s):
            return v.refuse(Refusal(Result.TEMPORARILY_REJECTED,
                                    "Takeoff rejected: no global position"))
        v.takeoff_alt_m = max(rel, 1.0)
        if v.in_air():
            return Outcome(Result.ACCEPTED)
        v.failsafe_active = False
        v.enter(Px4Mode.AUTO_TAKEOFF, now_s)
        if v.armed:
            v.start_takeoff(now_s)
        return Outcome(Result.ACCEPTED)

    def resolve_target(self, v: Vehicle, frame: int, type_mask: int,
                       xyz: tuple[float, float, float],
                       vxyz: tuple[float, float, float]) -> ResolvedTarget | None:
        s = v.state
        c, sn = math.cos(s.yaw_rad), math.sin(s.yaw_rad)
        body = frame in (MAV_FRAME_BODY_NED, MAV_FRAME_BODY_OFFSET_NED)
        # PX4: every axis on its own; NaN where ignored.
        px = _nan_unless(type_mask & MASK_X, xyz[0])
        py = _nan_unless(type_mask & MASK_Y, xyz[1])
        pz = _nan_unless(type_mask & MASK_Z, xyz[2])
        vx = _nan_unless(type_mask & MASK_VX, vxyz[0])
        vy = _nan_unless(type_mask & MASK_VY, vxyz[1])
        vz = _nan_unless(type_mask & MASK_VZ, vxyz[2])
        offset = frame in (MAV_FRAME_LOCAL_OFFSET_NED, MAV_FRAME_BODY_OFFSET_NED)
        if frame == MAV_FRAME_BODY_OFFSET_NED:
            px, py = c * px - sn * py, sn * px + c * py
        if offset:
            px, py, pz = px + s.north_m, py + s.east_m, pz + s.down_m
        if frame == MAV_FRAME_BODY_NED:
            # PX4's mavlink_receiver: a BODY_NED target has no position, and its velocity
            # is one group (any ignore bit drops all three) rotated by yaw.
            px = py = pz = math.nan
        if body:
            if type_mask & MASK_VEL:
                vx = vy = vz = math.nan
            else:
                vx, vy = c * vx - sn * vy, sn * vx + c * vy
        accel_ignored = (bool(type_mask & MASK_ACC) if frame == MAV_FRAME_BODY_NED
                         else type_mask & MASK_ACC == MASK_ACC)
        if accel_ignored and all(math.isnan(x) for x in (px, py, pz, vx, vy, vz)):
            # Nothing to fly: PX4 publishes no offboard signal for it.
            v.event(v.now_s, "invalid position target")
            return None
        return (px, py, pz, vx, vy, vz)

    def setpoint_gap_s(self, params: dict[str, float]) -> float:
        return params.get("COM_OF_LOSS_T", 1.0)

    def supervise(self, v: Vehicle, now_s: float) -> bool:
        last_s = v.setpoint_last_s
        if (v.mode == Px4Mode.OFFBOARD and last_s is not None
                and now_s - last_s > v.params["COM_OF_LOSS_T"]):
            act = int(v.params["COM_OBL_RC_ACT"])
            if act in (6, 7):
                # Terminate and Disarm are immediate and forced, in the air too: no fallback
                # mode, no COM_FAIL_ACT_T hold first (Commander: disarm(failsafe, forced)).
                v.event(now_s, "failsafe offboard lost disarm")
                v.disarm_now(now_s, "failsafe")
                return True
            action = {0: "position", 1: "altitude", 2: "manual", 3: "return", 4: "land"}.get(
                act, "hold")
            v.failsafe(now_s, action, "offboard lost")
        return False

    def fence(self, params: dict[str, float]) -> tuple[bool, float, float, FailsafeAction]:
        radius = params["GF_MAX_HOR_DIST"]
        height = params["GF_MAX_VER_DIST"]
        action = {3: "return", 5: "land", 2: "hold"}.get(int(params["GF_ACTION"]), "")
        return radius > 0.0 or height > 0.0, radius, height, action

    def landed_disarm(self, v: Vehicle) -> tuple[bool, float]:
        # The land detector's disarm (COM_DISARM_LAND) follows any landing that was flown;
        # COM_DISARM_PRFLT is for a vehicle armed that never took off.
        after_landing = v.took_off
        return after_landing, v.params["COM_DISARM_LAND" if after_landing else "COM_DISARM_PRFLT"]

    def vertical_control(self, v: Vehicle, now_s: float) -> VerticalControl:
        p = v.params
        up = p["MPC_TKO_SPEED"] if v.guidance is Guidance.TAKEOFF else p["MPC_Z_VEL_MAX_UP"]
        # TakeoffHandling: no climb while the motors spool up (COM_SPOOLUP_TIME from the
        # arming), then the climb limit ramps from 0 over MPC_TKO_RAMP_T from the moment a
        # climb is first asked for (want_takeoff), airborne or not, until the ramp is done.
        armed_s = v.armed_s if v.armed_s is not None else now_s
        if not v.took_off and now_s - armed_s < p["COM_SPOOLUP_TIME"]:
            up = 0.0
        elif v.takeoff_ramp_s is None:
            if not v.took_off:
                if v.climb_wanted:
                    v.takeoff_ramp_s = now_s
                up = 0.0
        elif p["MPC_TKO_RAMP_T"] > 0.0:
            up *= min(1.0, (now_s - v.takeoff_ramp_s) / p["MPC_TKO_RAMP_T"])
        return VerticalControl(up, p["MPC_Z_VEL_MAX_DN"], p["MPC_ACC_UP_MAX"],
                               p["MPC_ACC_DOWN_MAX"], p["MPC_Z_P"])

    def horizontal_accel_m_s2(self, params: dict[str, float]) -> float:
        return params["MPC_ACC_HOR"]

    def land_speed_m_s(self, params: dict[str, float], height_m: float) -> float:
        # FlightTaskAuto::_prepareLandSetpoints
        if height_m <= params["MPC_LAND_ALT3"]:
            return params["MPC_LAND_CRWL"]
        return _gradual(height_m, params["MPC_LAND_ALT2"], params["MPC_LAND_ALT1"],
                        params["MPC_LAND_SPEED"], params["MPC_Z_VEL_MAX_DN"])

    def sink_speed_m_s(self, v: Vehicle) -> float:
        return min(v.params["MPC_Z_VEL_MAX_DN"], PX4_NO_RC_SINK_1_S * max(0.0, v.altitude_m))

    def rtl_altitude_m(self, params: dict[str, float]) -> float:
        return params["RTL_RETURN_ALT"]

    def echoed_type_mask(self, type_mask: int) -> int:
        return 0  # PX4 echoes its trajectory setpoint, every field filled

    def param_to_wire(self, value: float, kind: ParamType) -> float:
        if kind is ParamType.REAL32:
            return float(value)
        # PX4 sends integers bytewise in the float field.
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])

    def param_from_wire(self, wire: float, kind: ParamType) -> float:
        if kind is ParamType.REAL32:
            return wire
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])

    def unknown_param_text(self, name: str) -> str | None:
        return f"[pm] unknown param: {name}"

    def unknown_param_index_text(self, index: int) -> str | None:
        return f"[pm] unknown param ID: {index}"


class ArduPilotRules(AutopilotRules):
    personality = Personality.ARDUPILOT
    params = ARDUPILOT_PARAMS
    system_id_param = "SYSID_THISMAV"
    boot_mode = int(CopterMode.STABILIZE)
    # ArduPilot stays in LAND after landing: disarming leaves the mode as it is.
    land_mode = int(CopterMode.LAND)
    rtl_mode = int(CopterMode.RTL)
    mode_after_takeoff = None  # NAV_TAKEOFF runs inside GUIDED
    mav_autopilot = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    capabilities = CAPABILITIES_COMMON | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    flight_sw_version = (4 << 24) | (7 << 16) | (0 << 8) | 0  # 4.7.0 dev, as measured
    transport = Transport.TCP
    startup = ARDUPILOT_STARTUP
    default_intervals_s = ARDUPILOT_DEFAULT_INTERVALS_S
    other_streams = frozenset[int]()
    home_is_mission_item_0 = True  # ArduPilot keeps home as item 0 of the mission
    disarm_keeps_setpoint = False
    # ArduPilot disarms a landed copter whatever its guided target, which cannot lift it.
    climb_setpoint_keeps_armed = False
    # Motors spooling up for the takeoff, or guided control of a landed copter (ground
    # handling only): it does not move.
    grounded_while_landed = True
    sends_statustext = True
    replies_to_sender = True  # each GCS_MAVLINK channel answers its own requests
    heartbeat_on_mode_change = True  # seen by both links 0.01 s after the change
    announces_origin = True
    echoes_global_target = True
    echoes_trajectory = False
    position_before_origin = True  # send_global_position_int ignores get_location's result
    param_set_echoes = 1
    # GCS_MAVLINK::handle_command_request_message queues the message; none goes out while
    # the origin or home is unset, and the command is ACCEPTED all the same (measured).
    request_unavailable = Result.ACCEPTED
    land_detect_s = ARDUPILOT_LAND_DETECT_S
    armed_text = "Arming motors"
    disarm_in_air_text = "Disarm: in air"
    land_disarmed_text = "Land: disarmed"

    def mode_name(self, mode: int) -> str:
        return CopterMode(mode).name if mode in CopterMode._value2member_map_ else "?"

    def guidance_for(self, mode: int, *, has_setpoint: bool) -> Guidance:
        if mode in COPTER_PILOT_THROTTLE_MODES:
            return Guidance.SINK
        return {
            CopterMode.LAND: Guidance.LAND,
            CopterMode.RTL: Guidance.RTL,
            CopterMode.SMART_RTL: Guidance.RTL,
            CopterMode.GUIDED: Guidance.TRACK if has_setpoint else Guidance.HOLD,
        }.get(CopterMode(mode), Guidance.HOLD)

    def failsafe_mode(self, action: FailsafeAction) -> int:
        return int({"land": CopterMode.LAND, "return": CopterMode.RTL}.get(
            action, CopterMode.BRAKE))

    def screen_mode(self, v: Vehicle, mode: int, now_s: float) -> Outcome | None:
        if mode not in CopterMode._value2member_map_:
            return v.refuse(Refusal(Result.UNSUPPORTED, "Flight mode change failed",
                                    ("Flight mode change failed",)))
        if not v.armed:
            return None  # Copter::set_mode: ignore_checks while disarmed
        name = self.mode_name(mode)
        if mode == CopterMode.AUTO and v.mission_counts[0] == 0:
            text = f"Mode change to {name} failed: no mission"
            return v.refuse(Refusal(Result.FAILED, text, (text,)))
        if mode in COPTER_POSITION_MODES and mode != CopterMode.LAND and not v.position_ok(now_s):
            text = f"Mode change to {name} failed: requires position"
            return v.refuse(Refusal(Result.FAILED, text, (text,)))
        return None

    def clears_setpoint_on_entry(self, mode: int, previous: int) -> bool:
        return mode == CopterMode.GUIDED and mode != previous

    def in_guided(self, v: Vehicle) -> bool:
        return v.mode == CopterMode.GUIDED

    def custom_mode_from_command(self, param2: float, param3: float) -> int:
        return int(param2)

    def base_mode(self, v: Vehicle) -> int:
        base = _FLAG_CUSTOM | _FLAG_MANUAL | _FLAG_STABILIZE | (_FLAG_ARMED if v.armed else 0)
        return base | (_FLAG_GUIDED if v.mode in COPTER_POSITION_MODES else 0)

    def system_status(self, v: Vehicle, now_s: float) -> int:
        if v.failsafe_active:
            return _STATE_CRITICAL
        return _STATE_ACTIVE if v.armed and v.in_air() else _STATE_STANDBY

    def prearm_refusal(self, v: Vehicle, now_s: float) -> Refusal | None:
        if not v.origin_ok(now_s):
            return _arm_failed("Accels inconsistent", "AHRS: waiting for home")  # as measured
        if not v.started(now_s) or not v.local_position_ok(now_s):
            return _arm_failed("Need Position Estimate")
        if not v.gps_ok(now_s):
            return _arm_failed("GPS 1: Bad fix")
        if v.battery_pct <= 10.0:
            return _arm_failed("Battery 1 below minimum")
        return None

    def arming_refusal(self, v: Vehicle, now_s: float) -> Refusal | None:
        refusal = self.prearm_refusal(v, now_s)
        if refusal is None and v.mode in (CopterMode.AUTO, CopterMode.RTL, CopterMode.LAND):
            # AP_Arming_Copter::arm_checks: at arming only, not a pre-arm check.
            return _arm_failed("Mode not armable")
        return refusal

    def prearm_report(self, refusal: Refusal) -> tuple[str, ...]:
        return tuple("PreArm: " + t.removeprefix("Arm: ") for t in refusal.texts)

    def disarmed_text(self, why: str) -> str:
        return "Disarming motors"

    def takeoff(self, v: Vehicle, altitude_param: float, now_s: float) -> Outcome:
        # GCS_MAVLINK_Copter::handle_command_nav_takeoff: FAILED, no text.
        if v.mode != CopterMode.GUIDED:
            return v.refuse(Refusal(Result.FAILED, "Takeoff: not in GUIDED"))
        if not v.armed:
            return v.refuse(Refusal(Result.FAILED, "Takeoff: motors not armed"))
        if v.in_air():
            return v.refuse(Refusal(Result.FAILED, "Takeoff: already flying"))
        alt = altitude_param if math.isfinite(altitude_param) else 0.0
        if alt <= 0.0:
            return v.refuse(Refusal(Result.FAILED, "Takeoff: altitude must be positive"))
        v.takeoff_alt_m = alt
        v.setpoint = None
        v.guidance = Guidance.TAKEOFF
        v.spool_until_s = now_s + ARDUPILOT_SPOOL_UP_S  # still ON_GROUND until then
        v.hold_here()
        v.event(now_s, "takeoff")
        return Outcome(Result.ACCEPTED)

    def resolve_target(self, v: Vehicle, frame: int, type_mask: int,
                       xyz: tuple[float, float, float],
                       vxyz: tuple[float, float, float]) -> ResolvedTarget | None:
        if not (v.mode == CopterMode.GUIDED and v.armed):
            return None  # ArduPilot ignores targets outside guided
        s = v.state
        c, sn = math.cos(s.yaw_rad), math.sin(s.yaw_rad)
        body = frame in (MAV_FRAME_BODY_NED, MAV_FRAME_BODY_OFFSET_NED)
        pos_ignored = bool(type_mask & MASK_POS)
        vel_ignored = bool(type_mask & MASK_VEL)
        px, py, pz = (math.nan,) * 3 if pos_ignored else xyz
        vx, vy, vz = (math.nan,) * 3 if vel_ignored else vxyz
        if body:
            px, py = c * px - sn * py, sn * px + c * py
            vx, vy = c * vx - sn * vy, sn * vx + c * vy
        if frame != MAV_FRAME_LOCAL_NED:
            px, py, pz = px + s.north_m, py + s.east_m, pz + s.down_m
        if pos_ignored and vel_ignored:
            # Nothing usable (accel-only is not modelled): stop where we are.
            v.setpoint = None
            v.guidance = Guidance.HOLD
            v.hold_here()
            return TARGET_STOPPED
        return (px, py, pz, vx, vy, vz)

    def on_new_target(self, v: Vehicle, now_s: float) -> None:
        if v.guidance in (Guidance.HOLD, Guidance.TAKEOFF, Guidance.TRACK):
            # ArduPilot: a new target takes over guided control, a takeoff under way included
            # (set_destination: TakeOff -> Pos sub-mode). Airborne, the climb ends here and the
            # target is flown to; still landed, the copter stays on the ground (TRACK while
            # ON_GROUND does not move it, see Vehicle._desired_velocity).
            if v.guidance is Guidance.TAKEOFF:
                if v.landed_state is LandedState.TAKEOFF:
                    v.landed_state = LandedState.IN_AIR
                v.event(now_s, "takeoff ended by a guided target")
            v.guidance = Guidance.TRACK

    def supervise(self, v: Vehicle, now_s: float) -> bool:
        if (v.guidance is Guidance.TAKEOFF and v.landed_state is LandedState.ON_GROUND
                and now_s >= v.spool_until_s):
            v.landed_state = LandedState.TAKEOFF  # spooled up, lifting off
            v.landed_since_s = None
        sp = v.setpoint
        if (v.guidance is Guidance.TRACK and sp is not None and sp.has_velocity
                and now_s - sp.received_s > v.params["GUID_TIMEOUT"]):
            # A stale velocity target stops the vehicle; position targets persist. With a
            # position too (the PosVelAccel sub-mode) only velocity and acceleration are
            # zeroed: the copter goes on to, and holds, the position target. A yaw rate stops
            # either way (auto yaw RATE / ANGLE_RATE -> HOLD: the current heading).
            if sp.has_position:
                yaw = sp.yaw_rad if math.isnan(sp.yaw_rate_rad_s) else math.nan
                v.setpoint = replace(sp, vn_m_s=math.nan, ve_m_s=math.nan, vd_m_s=math.nan,
                                     yaw_rad=yaw, yaw_rate_rad_s=math.nan)
            else:
                v.setpoint = None
                v.guidance = Guidance.HOLD
                v.hold_at_stopping_point()
            v.event(now_s, "guided velocity timeout")
        return False

    def fence(self, params: dict[str, float]) -> tuple[bool, float, float, FailsafeAction]:
        kind = int(params["FENCE_TYPE"])
        radius = params["FENCE_RADIUS"] if kind & 2 else 0.0
        height = params["FENCE_ALT_MAX"] if kind & 1 else 0.0
        action = {1: "return", 2: "land", 4: "hold", 3: "return"}.get(
            int(params["FENCE_ACTION"]), "")
        return params["FENCE_ENABLE"] > 0, radius, height, action

    def landed_disarm(self, v: Vehicle) -> tuple[bool, float]:
        # mode_land.cpp disarms once landed (the motors' spool-down); elsewhere
        # auto_disarm_check waits DISARM_DELAY with the throttle low.
        after_landing = v.mode == CopterMode.LAND or v.guidance is Guidance.RTL
        return after_landing, ARDUPILOT_LAND_DISARM_S if after_landing else v.params[
            "DISARM_DELAY"]

    def vertical_control(self, v: Vehicle, now_s: float) -> VerticalControl:
        p = v.params
        if v.guidance is Guidance.SINK:  # the pilot's climb rate limits (no RC: stick down)
            accel = p["PILOT_ACCEL_Z"] / 100.0
            return VerticalControl(p["PILOT_SPEED_UP"] / 100.0, self._pilot_down_m_s(p),
                                   accel, accel, p["PSC_POSZ_P"])
        accel = p["WPNAV_ACCEL_Z"] / 100.0  # takeoff, guided and LAND: the WPNav limits
        return VerticalControl(p["WPNAV_SPEED_UP"] / 100.0, p["WPNAV_SPEED_DN"] / 100.0,
                               accel, accel, p["PSC_POSZ_P"])

    def horizontal_accel_m_s2(self, params: dict[str, float]) -> float:
        return params["WPNAV_ACCEL"] / 100.0

    @staticmethod
    def _pilot_down_m_s(params: dict[str, float]) -> float:
        down = params["PILOT_SPEED_DN"]  # 0: the same as PILOT_SPEED_UP
        return (down if down > 0 else params["PILOT_SPEED_UP"]) / 100.0

    def land_speed_m_s(self, params: dict[str, float], height_m: float) -> float:
        # mode_land.cpp / land_run_vertical_control: LAND_SPEED below LAND_ALT_LOW.
        if height_m <= params["LAND_ALT_LOW"] / 100.0:
            return params["LAND_SPEED"] / 100.0
        return params["WPNAV_SPEED_DN"] / 100.0

    def sink_speed_m_s(self, v: Vehicle) -> float:
        return self._pilot_down_m_s(v.params)

    def rtl_altitude_m(self, params: dict[str, float]) -> float:
        return params["RTL_ALT"] / 100.0

    def by_name_index(self, index: int) -> int:
        # ArduPilot echoes the index of the request: a read by name (index -1) and the answer
        # to a PARAM_SET carry -1, 65535 on the wire (the field is uint16).
        return PARAM_INDEX_NONE


RULES: dict[Personality, AutopilotRules] = {
    Personality.PX4: Px4Rules(),
    Personality.ARDUPILOT: ArduPilotRules(),
}


def rules_for(personality: Personality) -> AutopilotRules:
    return RULES[personality]


__all__ = [
    "ARDUPILOT_PARAMS",
    "ARDUPILOT_SPOOL_UP_S",
    "PX4_PARAMS",
    "ArduPilotRules",
    "AutopilotRules",
    "CopterMode",
    "Px4Mode",
    "Px4Rules",
    "Transport",
    "VerticalControl",
    "px4_mode",
    "rules_for",
]
