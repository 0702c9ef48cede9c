"""Autopilot personalities as rule objects over the shared kinematics of ``vehicle.Vehicle``.

A ``Vehicle`` holds one ``rules`` object (``Px4Rules`` or ``ArduPilotRules``, both
``AutopilotRules``) and asks it every question whose answer depends on the firmware: mode
numbers and names, the guidance a mode implies, what arming requires, OFFBOARD / GUIDED
acceptance and the setpoint-loss failsafe, takeoff, land and return, how a position target
is read, the fence and auto-disarm parameters, parameter names, defaults and wire encoding,
the answers to unknown parameters, HEARTBEAT and AUTOPILOT_VERSION fields, mission item 0,
the transport, and the STATUSTEXT texts. The vehicle itself never branches on personality.

Rules are stateless: every method that changes the vehicle is handed it and uses its public
helpers (``say``, ``reject``, ``enter``, ``hold_here`` ...). pymavlink is used for its enum
constants only.

What each personality does, as the real autopilots do it where a client can tell:

PX4
    custom_mode = main_mode << 16 | sub_mode << 24 (OFFBOARD = 6 << 16, Hold = AUTO/LOITER).
    OFFBOARD is accepted (and arming in it) only after more than ``OFFBOARD_STREAM_MIN_S`` of
    setpoints with no gap over COM_OF_LOSS_T, as PX4's offboard check counts a signal recent
    while its last setpoint is younger than COM_OF_LOSS_T (1 s by default, so "> 1 Hz";
    the docs ask for 2 Hz); when setpoints then stop for COM_OF_LOSS_T the vehicle runs
    COM_OBL_RC_ACT (3 Return, 4 Land, 7 Disarm: at once and forced, in the air too, as PX4's
    Commander does, so the vehicle falls; anything else Hold: there is no RC, so
    Position/Altitude/Manual fall back to Hold as PX4 does without sticks).
    NAV_TAKEOFF param7 is AMSL (NaN: MIS_TAKEOFF_ALT above home). Each ignore bit of
    type_mask is honoured per axis (PX4 fills NaN per axis), except in BODY_NED, where PX4
    ignores the position and takes the velocity as one group (any ignore bit drops it all),
    rotated by yaw. A target with nothing left to fly is refused, and is no offboard signal.
ArduPilot Copter
    custom_mode is the Copter mode number (GUIDED = 4). NAV_TAKEOFF (param7 metres above home)
    only in GUIDED, armed, landed; the copter stays landed (ON_GROUND) for
    ``ARDUPILOT_SPOOL_UP_S`` while its motors spool up, then climbs. Guided control never lifts
    a landed copter: a position or velocity target in GUIDED takes over from a takeoff still
    under way (ArduCopter's ``ModeGuided::set_destination`` leaves the TakeOff sub-mode), so
    an airborne copter goes on to the target and a landed one stays on the ground (its
    position controller only does ground handling while landed) and auto-disarms after
    DISARM_DELAY; only NAV_TAKEOFF takes off. Position targets persist; velocity targets stop
    after GUID_TIMEOUT (a combined position + velocity target keeps its position: only the
    velocity is dropped, as in ArduCopter's PosVelAccel sub-mode). Position, velocity and
    acceleration groups are each ignored as a whole when any of their bits is set (ArduPilot's
    rule). BODY_NED / BODY_OFFSET_NED / LOCAL_OFFSET_NED positions are offsets from the current
    position, BODY frames rotated by yaw.
"""

from __future__ import annotations

import math
import struct
from dataclasses import replace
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
    ResolvedTarget,
    Result,
    Severity,
)

if TYPE_CHECKING:
    from sim_vehicle.vehicle import Vehicle

# ArduCopter's MOT_SPOOL_TIME default: after NAV_TAKEOFF the copter counts as landed until
# the motors have spooled up (its takeoff code keeps land_complete until then, and longer).
ARDUPILOT_SPOOL_UP_S = 0.5
PARAM_INDEX_NONE = 0xFFFF  # PARAM_VALUE.param_index -1 (the field is uint16)

# What a personality answers a failsafe action with: "land", "return" or "hold".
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


# Names and defaults as the real firmware has them (a subset).
PX4_PARAMS: dict[str, tuple[float, ParamType]] = {
    "COM_OF_LOSS_T": (1.0, ParamType.REAL32),
    "COM_OBL_RC_ACT": (0, ParamType.INT32),
    "COM_DISARM_LAND": (2.0, ParamType.REAL32),
    "COM_DISARM_PRFLT": (10.0, ParamType.REAL32),
    "COM_ARM_WO_GPS": (0, ParamType.INT32),
    "MIS_TAKEOFF_ALT": (2.5, ParamType.REAL32),
    "MPC_XY_VEL_MAX": (12.0, ParamType.REAL32),
    "MPC_Z_VEL_MAX_UP": (3.0, ParamType.REAL32),
    "MPC_LAND_SPEED": (0.7, ParamType.REAL32),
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
    "WPNAV_SPEED": (1000.0, ParamType.REAL32),
    "PILOT_SPEED_UP": (250, ParamType.INT16),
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


def _nan_unless(ignored: int, value: float) -> float:
    return math.nan if ignored else value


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
    home_is_mission_item_0: bool
    disarm_keeps_setpoint: bool
    climb_setpoint_keeps_armed: bool  # landed, a climb target holds off the auto-disarm
    grounded_while_landed: bool  # landed, TAKEOFF / TRACK guidance does not move it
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

    def custom_mode_from_command(self, param2: float, param3: float) -> int:
        """custom_mode from MAV_CMD_DO_SET_MODE's params 2 and 3."""
        raise NotImplementedError

    def auto_mode(self, mode: int) -> bool:
        """Whether HEARTBEAT.base_mode carries MAV_MODE_FLAG_AUTO_ENABLED in ``mode``."""
        return False

    # ------------------------------------------------------------------ arming, flight
    def arming_refusal(self, v: Vehicle, now_s: float) -> str | None:
        """The pre-arm check that fails, as the STATUSTEXT says it, or None."""
        raise NotImplementedError

    def disarmed_text(self, why: str) -> str:
        raise NotImplementedError

    def takeoff(self, v: Vehicle, altitude_param: float, now_s: float) -> Outcome:
        """NAV_TAKEOFF once the shared GPS check passed."""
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

    def land_speed_m_s(self, params: dict[str, float]) -> float:
        raise NotImplementedError

    def rtl_altitude_m(self, params: dict[str, float]) -> float:
        raise NotImplementedError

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
    flight_sw_version = (1 << 24) | (15 << 16) | (0 << 8) | 255  # 1.15.0 release
    transport = Transport.UDP
    home_is_mission_item_0 = False
    disarm_keeps_setpoint = True
    # A climb setpoint keeps PX4 armed (it takes off by setpoint).
    climb_setpoint_keeps_armed = True
    grounded_while_landed = False
    armed_text = "Armed by external command"
    disarm_in_air_text = "Disarming denied: not landed"
    land_disarmed_text = "Land denied: disarmed"

    def mode_name(self, mode: int) -> str:
        return Px4Mode(mode).name if mode in Px4Mode._value2member_map_ else "?"

    def guidance_for(self, mode: int, *, has_setpoint: bool) -> Guidance:
        return {
            Px4Mode.AUTO_TAKEOFF: Guidance.TAKEOFF,
            Px4Mode.AUTO_LAND: Guidance.LAND,
            Px4Mode.AUTO_RTL: Guidance.RTL,
            Px4Mode.OFFBOARD: Guidance.TRACK,
        }.get(Px4Mode(mode), Guidance.HOLD)

    def failsafe_mode(self, action: FailsafeAction) -> int:
        return int({"land": Px4Mode.AUTO_LAND, "return": Px4Mode.AUTO_RTL}.get(
            action, Px4Mode.AUTO_LOITER))

    def screen_mode(self, v: Vehicle, mode: int, now_s: float) -> Outcome | None:
        if mode not in Px4Mode._value2member_map_:
            return v.reject("Mode change rejected: unknown mode", Result.UNSUPPORTED)
        if mode == Px4Mode.OFFBOARD and not v.offboard_stream_ok(now_s):
            return v.reject("Offboard rejected: no setpoints")
        if mode == Px4Mode.AUTO_MISSION and v.mission_counts[0] == 0:
            return v.reject("Mode change rejected: no valid mission")
        if mode == Px4Mode.AUTO_TAKEOFF:
            return v.takeoff(math.nan, now_s)
        if mode in (Px4Mode.POSCTL, Px4Mode.AUTO_LOITER, Px4Mode.OFFBOARD, Px4Mode.AUTO_RTL,
                    Px4Mode.AUTO_LAND) and not v.gps_ok(now_s):
            return v.reject("Mode change rejected: no global position")
        return None

    def custom_mode_from_command(self, param2: float, param3: float) -> int:
        return px4_mode(int(param2), int(param3))

    def auto_mode(self, mode: int) -> bool:
        return mode >> 16 & 0xFF == 4

    def arming_refusal(self, v: Vehicle, now_s: float) -> str | None:
        prefix = "Arming denied: "
        if not v.gps_ok(now_s):
            return prefix + "no global position"
        if v.battery_pct <= 10.0:
            return prefix + "battery low"
        if v.mode == Px4Mode.AUTO_MISSION and v.mission_counts[0] == 0:
            return prefix + "no valid mission"
        if v.mode == Px4Mode.OFFBOARD and not v.offboard_stream_ok(now_s):
            return prefix + "offboard setpoints missing"
        return None

    def disarmed_text(self, why: str) -> str:
        return f"Disarmed by {why}"

    def takeoff(self, v: Vehicle, altitude_param: float, now_s: float) -> Outcome:
        if math.isfinite(altitude_param):
            rel = altitude_param - v.home_geodetic().alt_amsl_m
        else:
            rel = v.params["MIS_TAKEOFF_ALT"]
        if not v.armed:
            return v.reject("Takeoff denied: disarmed")
        v.takeoff_alt_m = max(rel, 1.0)
        if v.in_air():
            return Outcome(Result.ACCEPTED)
        v.enter(Px4Mode.AUTO_TAKEOFF, now_s)
        v.guidance = Guidance.TAKEOFF
        v.landed_state = LandedState.TAKEOFF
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
            v.say(Severity.CRITICAL, "SET_POSITION_TARGET_LOCAL_NED invalid")
            return None
        return (px, py, pz, vx, vy, vz)

    def setpoint_gap_s(self, params: dict[str, float]) -> float:
        return params.get("COM_OF_LOSS_T", 1.0)

    def supervise(self, v: Vehicle, now_s: float) -> bool:
        last_s = v.setpoint_last_s
        if (v.mode == Px4Mode.OFFBOARD and last_s is not None
                and now_s - last_s > v.params["COM_OF_LOSS_T"]):
            act = int(v.params["COM_OBL_RC_ACT"])
            if act == 7:
                # PX4's Disarm action is immediate and forced, in the air too: no fallback
                # mode, no COM_FAIL_ACT_T hold first (Commander: disarm(failsafe, forced)).
                v.say(Severity.CRITICAL, "Failsafe: offboard lost, disarm")
                v.event(now_s, "failsafe offboard lost disarm")
                v.disarm_now(now_s, "failsafe")
                return True
            v.failsafe(now_s, {3: "return", 4: "land"}.get(act, "hold"), "offboard lost")
        return False

    def fence(self, params: dict[str, float]) -> tuple[bool, float, float, FailsafeAction]:
        radius = params["GF_MAX_HOR_DIST"]
        height = params["GF_MAX_VER_DIST"]
        action = {3: "return", 5: "land", 2: "hold"}.get(int(params["GF_ACTION"]), "")
        return radius > 0.0 or height > 0.0, radius, height, action

    def landed_disarm(self, v: Vehicle) -> tuple[bool, float]:
        after_landing = v.guidance in (Guidance.LAND, Guidance.RTL)
        return after_landing, v.params["COM_DISARM_LAND" if after_landing else "COM_DISARM_PRFLT"]

    def land_speed_m_s(self, params: dict[str, float]) -> float:
        return params["MPC_LAND_SPEED"]

    def rtl_altitude_m(self, params: dict[str, float]) -> float:
        return params["RTL_RETURN_ALT"]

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
    flight_sw_version = (4 << 24) | (5 << 16) | (7 << 8) | 255  # 4.5.7 official
    transport = Transport.TCP
    home_is_mission_item_0 = True  # ArduPilot keeps home as item 0 of the mission
    disarm_keeps_setpoint = False
    # ArduPilot disarms a landed copter whatever its guided target, which cannot lift it.
    climb_setpoint_keeps_armed = False
    # Motors spooling up for the takeoff, or guided control of a landed copter (ground
    # handling only): it does not move.
    grounded_while_landed = True
    armed_text = "Arming motors"
    disarm_in_air_text = "Disarm: in air"
    land_disarmed_text = "Land: disarmed"

    def mode_name(self, mode: int) -> str:
        return CopterMode(mode).name if mode in CopterMode._value2member_map_ else "?"

    def guidance_for(self, mode: int, *, has_setpoint: bool) -> Guidance:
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
            return v.reject("Flight mode change failed", Result.UNSUPPORTED)
        if mode == CopterMode.AUTO and v.mission_counts[0] == 0:
            return v.reject("Flight mode change failed: no mission")
        needs_gps = (CopterMode.GUIDED, CopterMode.LOITER, CopterMode.RTL, CopterMode.AUTO,
                     CopterMode.POSHOLD, CopterMode.BRAKE, CopterMode.SMART_RTL)
        if mode in needs_gps and not v.gps_ok(now_s):
            return v.reject("Flight mode change failed: need position estimate")
        return None

    def clears_setpoint_on_entry(self, mode: int, previous: int) -> bool:
        return mode == CopterMode.GUIDED and mode != previous

    def custom_mode_from_command(self, param2: float, param3: float) -> int:
        return int(param2)

    def arming_refusal(self, v: Vehicle, now_s: float) -> str | None:
        prefix = "PreArm: "
        if not v.gps_ok(now_s):
            return prefix + "Need 3D Fix"
        if v.battery_pct <= 10.0:
            return prefix + "battery low"
        if v.mode in (CopterMode.AUTO, CopterMode.RTL, CopterMode.LAND):
            return "Arm: Mode not armable"
        return None

    def disarmed_text(self, why: str) -> str:
        return "Disarming motors"

    def takeoff(self, v: Vehicle, altitude_param: float, now_s: float) -> Outcome:
        if v.mode != CopterMode.GUIDED:
            return v.reject("Takeoff: not in GUIDED", Result.FAILED)
        if not v.armed:
            return v.reject("Takeoff: motors not armed", Result.FAILED)
        if v.in_air():
            return v.reject("Takeoff: already flying", Result.FAILED)
        alt = altitude_param if math.isfinite(altitude_param) else 0.0
        if alt <= 0.0:
            return v.reject("Takeoff: altitude must be positive", Result.FAILED)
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
                v.hold_here()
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
        after_landing = v.mode == CopterMode.LAND or v.guidance is Guidance.RTL
        return after_landing, 0.5 if after_landing else v.params["DISARM_DELAY"]

    def land_speed_m_s(self, params: dict[str, float]) -> float:
        return params["LAND_SPEED"] / 100.0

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
    "px4_mode",
    "rules_for",
]
