"""A mock multicopter: point-mass kinematics and the autopilot state machine, per personality.

Pure: no sockets, no clock, no pymavlink. Every method that changes state takes ``now_s``
(sim time, seconds since the vehicle booted) and the server turns MAVLink into these calls
and these states back into MAVLink.

Frames: position and velocity in local NED metres about ``origin`` (home, at boot); geodetic
conversion goes through ``companion.frames.LocalFrame`` (one pyproj Transformer per origin).

Personalities follow the real autopilots where a client can tell the difference:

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

Both: battery drain while armed, land at 0 %; a cylinder fence (PX4 GF_*, ArduPilot FENCE_*)
whose breach triggers the configured action; GPS outages (no global position: arming denied,
position targets rejected, the airborne vehicle lands).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from enum import IntEnum, StrEnum

from companion.frames import GeoPoint, LocalFrame, PositionNed

GRAVITY_M_S2 = 9.80665
FORCE_ARM_MAGIC = 21196.0  # param2 of COMPONENT_ARM_DISARM that skips checks

OFFBOARD_STREAM_MIN_S = 1.0
# ArduCopter's MOT_SPOOL_TIME default: after NAV_TAKEOFF the copter counts as landed until
# the motors have spooled up (its takeoff code keeps land_complete until then, and longer).
ARDUPILOT_SPOOL_UP_S = 0.5
LANDED_ALT_M = 0.05
INTEGRATION_STEP_S = 0.01


class Personality(StrEnum):
    PX4 = "px4"
    ARDUPILOT = "ardupilot"


class Result(IntEnum):
    """MAV_RESULT values."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class LandedState(IntEnum):
    """MAV_LANDED_STATE values."""

    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class Severity(IntEnum):
    """MAV_SEVERITY values used here."""

    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6


class Guidance(StrEnum):
    """What the position controller is doing, independent of personality."""

    IDLE = "idle"  # on the ground
    HOLD = "hold"
    TAKEOFF = "takeoff"
    LAND = "land"
    RTL = "rtl"
    TRACK = "track"  # following external setpoints (OFFBOARD / GUIDED)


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


class ParamType(IntEnum):
    """MAV_PARAM_TYPE values used here."""

    INT8 = 2
    INT16 = 4
    INT32 = 6
    REAL32 = 9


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


# PX4 SITL's default home (Zurich), so logs look familiar.
DEFAULT_ORIGIN = GeoPoint(47.397742, 8.545594, 488.0)


@dataclass(frozen=True, slots=True)
class VehicleLimits:
    """Point-mass limits; per mission."""

    max_speed_h_m_s: float = 8.0
    max_accel_h_m_s2: float = 4.0
    max_climb_m_s: float = 3.0
    max_descent_m_s: float = 2.0
    max_accel_v_m_s2: float = 4.0
    max_yaw_rate_rad_s: float = math.radians(90.0)
    position_gain_1_s: float = 1.5  # P gain of position -> velocity
    battery_drain_pct_s: float = 0.05  # while armed (about 33 min from full)


@dataclass(frozen=True, slots=True)
class StatusText:
    severity: Severity
    text: str


@dataclass(frozen=True, slots=True)
class Outcome:
    """The answer to a command: MAV_RESULT and, for rejections, the STATUSTEXT sent with it."""

    result: Result
    text: str | None = None


@dataclass(frozen=True, slots=True)
class Setpoint:
    """A position target resolved to LOCAL_NED. NaN fields are not controlled.

    ``type_mask`` and ``frame`` are kept as received, for the POSITION_TARGET_LOCAL_NED echo.
    """

    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float
    yaw_rad: float
    yaw_rate_rad_s: float
    type_mask: int
    frame: int
    received_s: float

    @property
    def has_velocity(self) -> bool:
        return not (math.isnan(self.vn_m_s) and math.isnan(self.ve_m_s) and math.isnan(self.vd_m_s))

    @property
    def has_position(self) -> bool:
        return not (
            math.isnan(self.north_m) and math.isnan(self.east_m) and math.isnan(self.down_m)
        )


@dataclass(frozen=True, slots=True)
class Kinematics:
    """True state; shape-free scalars in local NED."""

    north_m: float = 0.0
    east_m: float = 0.0
    down_m: float = 0.0
    vn_m_s: float = 0.0
    ve_m_s: float = 0.0
    vd_m_s: float = 0.0
    an_m_s2: float = 0.0
    ae_m_s2: float = 0.0
    yaw_rad: float = 0.0


MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_LOCAL_OFFSET_NED = 7
MAV_FRAME_BODY_NED = 8
MAV_FRAME_BODY_OFFSET_NED = 9
SETPOINT_FRAMES = (
    MAV_FRAME_LOCAL_NED,
    MAV_FRAME_LOCAL_OFFSET_NED,
    MAV_FRAME_BODY_NED,
    MAV_FRAME_BODY_OFFSET_NED,
)
# POSITION_TARGET_TYPEMASK bits ("ignore").
MASK_X, MASK_Y, MASK_Z = 1, 2, 4
MASK_VX, MASK_VY, MASK_VZ = 8, 16, 32
MASK_AX, MASK_AY, MASK_AZ = 64, 128, 256
MASK_FORCE = 512
MASK_YAW, MASK_YAW_RATE = 1024, 2048
MASK_POS = MASK_X | MASK_Y | MASK_Z
MASK_VEL = MASK_VX | MASK_VY | MASK_VZ
MASK_ACC = MASK_AX | MASK_AY | MASK_AZ


def _limit_norm(x: float, y: float, limit: float) -> tuple[float, float]:
    norm = math.hypot(x, y)
    if norm > limit > 0.0:
        return x * limit / norm, y * limit / norm
    return x, y


def _approach_speed(distance_m: float, gain: float, accel: float) -> float:
    """Speed towards a target that can still stop in time (sqrt controller near far)."""
    return min(gain * distance_m, math.sqrt(2.0 * 0.5 * accel * distance_m))


def _wrap_pi(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def _or_zero(x: float) -> float:
    """NaN (a setpoint field to ignore) as 0.0."""
    return 0.0 if math.isnan(x) else x


class Vehicle:
    """One mock vehicle. Not thread-safe; drive it from one event loop."""

    def __init__(
        self,
        personality: Personality,
        *,
        system_id: int = 1,
        origin: GeoPoint = DEFAULT_ORIGIN,
        start_north_m: float = 0.0,
        start_east_m: float = 0.0,
        limits: VehicleLimits = VehicleLimits(),
        params: dict[str, float] | None = None,
        gps_outages: Sequence[tuple[float, float]] = (),
        battery_pct: float = 100.0,
    ) -> None:
        self.personality = personality
        self.system_id = system_id
        self.limits = limits
        self.origin = origin
        self.frame = LocalFrame(origin)
        self.state = Kinematics(north_m=start_north_m, east_m=start_east_m)
        self.home_ned = (start_north_m, start_east_m, 0.0)
        base = PX4_PARAMS if personality is Personality.PX4 else ARDUPILOT_PARAMS
        self._param_types: dict[str, ParamType] = {k: t for k, (_, t) in base.items()}
        self.params: dict[str, float] = {k: float(v) for k, (v, _) in base.items()}
        id_name = "MAV_SYS_ID" if personality is Personality.PX4 else "SYSID_THISMAV"
        self.params[id_name] = float(system_id)
        for name, value in (params or {}).items():
            self.set_param(name, value)
        self.gps_outages = tuple(gps_outages)
        self.battery_pct = battery_pct
        self.armed = False
        self.mode = int(Px4Mode.AUTO_LOITER if self.is_px4 else CopterMode.STABILIZE)
        self.guidance = Guidance.IDLE
        self.landed_state = LandedState.ON_GROUND
        self.setpoint: Setpoint | None = None
        self.hold_ned: tuple[float, float, float] = self.home_ned
        self.takeoff_alt_m = 0.0
        self._spool_until_s = 0.0
        self._rtl_phase = "climb"
        self._now_s = 0.0
        self._landed_since_s: float | None = 0.0
        self._sp_stream_start_s: float | None = None
        self._sp_last_s: float | None = None
        self._fence_breached = False
        self._battery_warned = False
        self._gps_was_ok = True
        self._texts: list[StatusText] = []
        self.mission_counts: dict[int, int] = {0: 0, 1: 0, 2: 0}
        # Events the world or tests may want to see, with their sim time.
        self.events: list[tuple[float, str]] = []

    # ----------------------------------------------------------------- queries
    @property
    def is_px4(self) -> bool:
        return self.personality is Personality.PX4

    @property
    def now_s(self) -> float:
        return self._now_s

    @property
    def position_ned(self) -> tuple[float, float, float]:
        """True position (north_m, east_m, down_m) in the local frame."""
        s = self.state
        return (s.north_m, s.east_m, s.down_m)

    @property
    def altitude_m(self) -> float:
        """Height above home."""
        return -self.state.down_m

    def gps_ok(self, now_s: float | None = None) -> bool:
        t = self._now_s if now_s is None else now_s
        return not any(start <= t < start + dur for start, dur in self.gps_outages)

    def geodetic(self) -> GeoPoint:
        s = self.state
        return self.frame.to_geo(PositionNed(s.north_m, s.east_m, s.down_m))

    def home_geodetic(self) -> GeoPoint:
        n, e, d = self.home_ned
        return self.frame.to_geo(PositionNed(n, e, d))

    def mode_name(self) -> str:
        if self.is_px4:
            return Px4Mode(self.mode).name if self.mode in Px4Mode._value2member_map_ else "?"
        return CopterMode(self.mode).name if self.mode in CopterMode._value2member_map_ else "?"

    def param_type(self, name: str) -> ParamType:
        return self._param_types[name]

    def drain_statustext(self) -> list[StatusText]:
        texts, self._texts = self._texts, []
        return texts

    def _offboard_gap_s(self) -> float:
        return self.params.get("COM_OF_LOSS_T", 1.0)

    def offboard_stream_ok(self, now_s: float) -> bool:
        """True while setpoints have streamed, none older than COM_OF_LOSS_T, for over 1 s."""
        if self._sp_last_s is None or self._sp_stream_start_s is None:
            return False
        fresh = now_s - self._sp_last_s <= self._offboard_gap_s()
        return fresh and (now_s - self._sp_stream_start_s) > OFFBOARD_STREAM_MIN_S

    # ----------------------------------------------------------------- helpers
    def _say(self, severity: Severity, text: str) -> None:
        self._texts.append(StatusText(severity, text[:50]))

    def _reject(self, text: str, result: Result = Result.DENIED) -> Outcome:
        self._say(Severity.CRITICAL, text)
        return Outcome(result, text)

    def _event(self, now_s: float, name: str) -> None:
        self.events.append((now_s, name))

    def _in_air(self) -> bool:
        return self.landed_state in (LandedState.IN_AIR, LandedState.LANDING, LandedState.TAKEOFF)

    def _hold_here(self) -> None:
        s = self.state
        self.hold_ned = (s.north_m, s.east_m, s.down_m)

    def _enter(self, mode: int, now_s: float) -> None:
        """Switch mode and the guidance it implies."""
        self.mode = int(mode)
        if self.is_px4:
            guidance = {
                Px4Mode.AUTO_TAKEOFF: Guidance.TAKEOFF,
                Px4Mode.AUTO_LAND: Guidance.LAND,
                Px4Mode.AUTO_RTL: Guidance.RTL,
                Px4Mode.OFFBOARD: Guidance.TRACK,
            }.get(Px4Mode(mode), Guidance.HOLD)
        else:
            guidance = {
                CopterMode.LAND: Guidance.LAND,
                CopterMode.RTL: Guidance.RTL,
                CopterMode.SMART_RTL: Guidance.RTL,
                CopterMode.GUIDED: Guidance.TRACK if self.setpoint else Guidance.HOLD,
            }.get(CopterMode(mode), Guidance.HOLD)
        # On the ground only a takeoff or external setpoints move it.
        grounded = not self.armed or not self._in_air()
        if grounded and guidance not in (Guidance.TAKEOFF, Guidance.TRACK):
            guidance = Guidance.IDLE
        if guidance in (Guidance.HOLD, Guidance.LAND, Guidance.RTL):
            self._hold_here()
        if self.landed_state is LandedState.TAKEOFF and guidance is not Guidance.TAKEOFF:
            # A mode change cuts a takeoff short (a land or return mid-climb): from here the
            # vehicle is simply in the air, so that it can touch down and disarm again.
            self.landed_state = LandedState.IN_AIR
        self._rtl_phase = "climb"
        self.guidance = guidance
        self._event(now_s, f"mode {self.mode_name()}")

    def _failsafe(self, now_s: float, action: str, why: str) -> None:
        self._say(Severity.CRITICAL, f"Failsafe: {why}, {action}")
        self._event(now_s, f"failsafe {why} {action}")
        if action == "land":
            self._enter(Px4Mode.AUTO_LAND if self.is_px4 else CopterMode.LAND, now_s)
        elif action == "return":
            self._enter(Px4Mode.AUTO_RTL if self.is_px4 else CopterMode.RTL, now_s)
        else:
            self._enter(Px4Mode.AUTO_LOITER if self.is_px4 else CopterMode.BRAKE, now_s)

    # ----------------------------------------------------------------- params
    def set_param(self, name: str, value: float) -> bool:
        if name not in self.params:
            return False
        kind = self._param_types[name]
        self.params[name] = float(value) if kind is ParamType.REAL32 else float(int(value))
        return True

    # ----------------------------------------------------------------- commands
    def arm(self, now_s: float, *, force: bool = False) -> Outcome:
        self.advance(now_s)
        if self.armed:
            return Outcome(Result.ACCEPTED)
        if not force:
            prefix = "Arming denied: " if self.is_px4 else "PreArm: "
            if not self.gps_ok(now_s):
                why = "no global position" if self.is_px4 else "Need 3D Fix"
                return self._reject(prefix + why)
            if self.battery_pct <= 10.0:
                return self._reject(prefix + "battery low")
            if self.is_px4 and self.mode == Px4Mode.AUTO_MISSION and self.mission_counts[0] == 0:
                return self._reject(prefix + "no valid mission")
            if self.is_px4 and self.mode == Px4Mode.OFFBOARD and not self.offboard_stream_ok(now_s):
                return self._reject(prefix + "offboard setpoints missing")
            if not self.is_px4 and self.mode in (CopterMode.AUTO, CopterMode.RTL, CopterMode.LAND):
                return self._reject("Arm: Mode not armable")
        self.armed = True
        self._landed_since_s = now_s
        self.home_ned = (self.state.north_m, self.state.east_m, 0.0)
        self._hold_here()
        self._say(Severity.INFO, "Armed by external command" if self.is_px4 else "Arming motors")
        self._event(now_s, "armed")
        self._enter(self.mode, now_s)
        return Outcome(Result.ACCEPTED)

    def disarm(
        self, now_s: float, *, force: bool = False, why: str = "external command"
    ) -> Outcome:
        self.advance(now_s)
        if not self.armed:
            return Outcome(Result.ACCEPTED)
        if self._in_air() and not force:
            return self._reject("Disarming denied: not landed" if self.is_px4 else "Disarm: in air")
        self._disarm(now_s, why)
        return Outcome(Result.ACCEPTED)

    def _disarm(self, now_s: float, why: str) -> None:
        self.armed = False
        self.guidance = Guidance.IDLE
        self.setpoint = None if not self.is_px4 else self.setpoint
        s = self.state
        self.state = replace(s, vn_m_s=0.0, ve_m_s=0.0, vd_m_s=0.0, an_m_s2=0.0, ae_m_s2=0.0)
        self.landed_state = LandedState.ON_GROUND
        self._say(Severity.INFO, f"Disarmed by {why}" if self.is_px4 else "Disarming motors")
        self._event(now_s, f"disarmed {why}")
        if not self.is_px4 and self.mode == CopterMode.LAND:
            self.mode = int(CopterMode.LAND)  # ArduPilot stays in LAND after landing

    def set_mode(self, mode: int, now_s: float) -> Outcome:
        self.advance(now_s)
        if self.is_px4:
            if mode not in Px4Mode._value2member_map_:
                return self._reject("Mode change rejected: unknown mode", Result.UNSUPPORTED)
            if mode == Px4Mode.OFFBOARD and not self.offboard_stream_ok(now_s):
                return self._reject("Offboard rejected: no setpoints")
            if mode == Px4Mode.AUTO_MISSION and self.mission_counts[0] == 0:
                return self._reject("Mode change rejected: no valid mission")
            if mode == Px4Mode.AUTO_TAKEOFF:
                return self.takeoff(math.nan, now_s)
            if mode in (Px4Mode.POSCTL, Px4Mode.AUTO_LOITER, Px4Mode.OFFBOARD, Px4Mode.AUTO_RTL,
                        Px4Mode.AUTO_LAND) and not self.gps_ok(now_s):
                return self._reject("Mode change rejected: no global position")
        else:
            if mode not in CopterMode._value2member_map_:
                return self._reject("Flight mode change failed", Result.UNSUPPORTED)
            if mode == CopterMode.AUTO and self.mission_counts[0] == 0:
                return self._reject("Flight mode change failed: no mission")
            needs_gps = (CopterMode.GUIDED, CopterMode.LOITER, CopterMode.RTL, CopterMode.AUTO,
                         CopterMode.POSHOLD, CopterMode.BRAKE, CopterMode.SMART_RTL)
            if mode in needs_gps and not self.gps_ok(now_s):
                return self._reject("Flight mode change failed: need position estimate")
        if mode != self.mode or self.guidance is Guidance.IDLE:
            if not self.is_px4 and mode == CopterMode.GUIDED and mode != self.mode:
                self.setpoint = None
            self._enter(mode, now_s)
        return Outcome(Result.ACCEPTED)

    def takeoff(self, altitude_param: float, now_s: float) -> Outcome:
        """NAV_TAKEOFF. PX4: param7 AMSL (NaN: MIS_TAKEOFF_ALT); ArduPilot: param7 above home."""
        self.advance(now_s)
        if not self.gps_ok(now_s):
            return self._reject("Takeoff denied: no global position")
        if self.is_px4:
            if math.isfinite(altitude_param):
                rel = altitude_param - self.home_geodetic().alt_amsl_m
            else:
                rel = self.params["MIS_TAKEOFF_ALT"]
            if not self.armed:
                return self._reject("Takeoff denied: disarmed")
            self.takeoff_alt_m = max(rel, 1.0)
            if self._in_air():
                return Outcome(Result.ACCEPTED)
            self._enter(Px4Mode.AUTO_TAKEOFF, now_s)
            self.guidance = Guidance.TAKEOFF
            self.landed_state = LandedState.TAKEOFF
            return Outcome(Result.ACCEPTED)
        if self.mode != CopterMode.GUIDED:
            return self._reject("Takeoff: not in GUIDED", Result.FAILED)
        if not self.armed:
            return self._reject("Takeoff: motors not armed", Result.FAILED)
        if self._in_air():
            return self._reject("Takeoff: already flying", Result.FAILED)
        alt = altitude_param if math.isfinite(altitude_param) else 0.0
        if alt <= 0.0:
            return self._reject("Takeoff: altitude must be positive", Result.FAILED)
        self.takeoff_alt_m = alt
        self.setpoint = None
        self.guidance = Guidance.TAKEOFF
        self._spool_until_s = now_s + ARDUPILOT_SPOOL_UP_S  # still ON_GROUND until then
        self._hold_here()
        self._event(now_s, "takeoff")
        return Outcome(Result.ACCEPTED)

    def land(self, now_s: float) -> Outcome:
        self.advance(now_s)
        if not self.armed:
            return self._reject("Land denied: disarmed" if self.is_px4 else "Land: disarmed")
        self._enter(Px4Mode.AUTO_LAND if self.is_px4 else CopterMode.LAND, now_s)
        return Outcome(Result.ACCEPTED)

    def return_to_launch(self, now_s: float) -> Outcome:
        self.advance(now_s)
        if not self.gps_ok(now_s):
            return self._reject("Return denied: no global position")
        if not self.armed:
            return self._reject("Return denied: disarmed")
        self._enter(Px4Mode.AUTO_RTL if self.is_px4 else CopterMode.RTL, now_s)
        return Outcome(Result.ACCEPTED)

    def position_target(
        self,
        now_s: float,
        *,
        frame: int,
        type_mask: int,
        xyz: tuple[float, float, float],
        vxyz: tuple[float, float, float],
        yaw_rad: float = math.nan,
        yaw_rate_rad_s: float = math.nan,
    ) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED. Returns False when the target is ignored."""
        self.advance(now_s)
        if frame not in SETPOINT_FRAMES:
            return False
        if not self.gps_ok(now_s):
            return False
        s = self.state
        c, sn = math.cos(s.yaw_rad), math.sin(s.yaw_rad)
        body = frame in (MAV_FRAME_BODY_NED, MAV_FRAME_BODY_OFFSET_NED)
        if self.is_px4:
            # PX4: every axis on its own; NaN where ignored.
            px = math.nan if type_mask & MASK_X else xyz[0]
            py = math.nan if type_mask & MASK_Y else xyz[1]
            pz = math.nan if type_mask & MASK_Z else xyz[2]
            vx = math.nan if type_mask & MASK_VX else vxyz[0]
            vy = math.nan if type_mask & MASK_VY else vxyz[1]
            vz = math.nan if type_mask & MASK_VZ else vxyz[2]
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
                self._say(Severity.CRITICAL, "SET_POSITION_TARGET_LOCAL_NED invalid")
                return False
        else:
            if not (self.mode == CopterMode.GUIDED and self.armed):
                return False  # ArduPilot ignores targets outside guided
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
                self.setpoint = None
                self.guidance = Guidance.HOLD
                self._hold_here()
                return True
        yaw = math.nan if type_mask & MASK_YAW else yaw_rad
        yaw_rate = math.nan if type_mask & MASK_YAW_RATE else yaw_rate_rad_s
        self.setpoint = Setpoint(px, py, pz, vx, vy, vz, yaw, yaw_rate, type_mask, frame, now_s)
        if self._sp_last_s is None or now_s - self._sp_last_s > self._offboard_gap_s():
            self._sp_stream_start_s = now_s
        self._sp_last_s = now_s
        if not self.is_px4 and self.guidance in (Guidance.HOLD, Guidance.TAKEOFF, Guidance.TRACK):
            # ArduPilot: a new target takes over guided control, a takeoff under way included
            # (set_destination: TakeOff -> Pos sub-mode). Airborne, the climb ends here and the
            # target is flown to; still landed, the copter stays on the ground (TRACK while
            # ON_GROUND does not move it, see _desired_velocity).
            if self.guidance is Guidance.TAKEOFF:
                if self.landed_state is LandedState.TAKEOFF:
                    self.landed_state = LandedState.IN_AIR
                self._event(now_s, "takeoff ended by a guided target")
            self.guidance = Guidance.TRACK
        return True

    # ----------------------------------------------------------------- time
    def advance(self, now_s: float) -> None:
        """Integrate up to ``now_s`` (never backwards) and run the state machine."""
        if now_s <= self._now_s:
            return
        while self._now_s < now_s:
            dt = min(INTEGRATION_STEP_S, now_s - self._now_s)
            self._now_s += dt
            self._supervise(self._now_s)
            self._integrate(dt)

    def _supervise(self, now_s: float) -> None:
        gps = self.gps_ok(now_s)
        if gps != self._gps_was_ok:
            self._gps_was_ok = gps
            self._say(Severity.CRITICAL if not gps else Severity.INFO,
                      "GPS lost" if not gps else "GPS regained")
            self._event(now_s, "gps lost" if not gps else "gps regained")
            if not gps and self.armed and self._in_air() and self.guidance is not Guidance.LAND:
                self._failsafe(now_s, "land", "no global position")
        if not self.armed:
            return
        if (not self.is_px4 and self.guidance is Guidance.TAKEOFF
                and self.landed_state is LandedState.ON_GROUND and now_s >= self._spool_until_s):
            self.landed_state = LandedState.TAKEOFF  # ArduPilot: spooled up, lifting off
            self._landed_since_s = None
        if (self.is_px4 and self.mode == Px4Mode.OFFBOARD and self._sp_last_s is not None
                and now_s - self._sp_last_s > self.params["COM_OF_LOSS_T"]):
            act = int(self.params["COM_OBL_RC_ACT"])
            if act == 7:
                # PX4's Disarm action is immediate and forced, in the air too: no fallback
                # mode, no COM_FAIL_ACT_T hold first (Commander: disarm(failsafe, forced)).
                self._say(Severity.CRITICAL, "Failsafe: offboard lost, disarm")
                self._event(now_s, "failsafe offboard lost disarm")
                self._disarm(now_s, "failsafe")
                return
            self._failsafe(now_s, {3: "return", 4: "land"}.get(act, "hold"), "offboard lost")
        if (not self.is_px4 and self.guidance is Guidance.TRACK and self.setpoint is not None
                and self.setpoint.has_velocity
                and now_s - self.setpoint.received_s > self.params["GUID_TIMEOUT"]):
            # ArduPilot: a stale velocity target stops the vehicle; position targets persist.
            # With a position too (the PosVelAccel sub-mode) only velocity and acceleration
            # are zeroed: the copter goes on to, and holds, the position target. A yaw rate
            # stops either way (auto yaw RATE / ANGLE_RATE -> HOLD: the current heading).
            sp = self.setpoint
            if sp.has_position:
                yaw = sp.yaw_rad if math.isnan(sp.yaw_rate_rad_s) else math.nan
                self.setpoint = replace(sp, vn_m_s=math.nan, ve_m_s=math.nan, vd_m_s=math.nan,
                                        yaw_rad=yaw, yaw_rate_rad_s=math.nan)
            else:
                self.setpoint = None
                self.guidance = Guidance.HOLD
                self._hold_here()
            self._event(now_s, "guided velocity timeout")
        self._check_fence(now_s)
        self._check_battery(now_s)
        self._check_landed(now_s)

    def _check_fence(self, now_s: float) -> None:
        if self.is_px4:
            radius = self.params["GF_MAX_HOR_DIST"]
            height = self.params["GF_MAX_VER_DIST"]
            enabled = radius > 0.0 or height > 0.0
            action = {3: "return", 5: "land", 2: "hold"}.get(int(self.params["GF_ACTION"]), "")
        else:
            enabled = self.params["FENCE_ENABLE"] > 0
            kind = int(self.params["FENCE_TYPE"])
            radius = self.params["FENCE_RADIUS"] if kind & 2 else 0.0
            height = self.params["FENCE_ALT_MAX"] if kind & 1 else 0.0
            action = {1: "return", 2: "land", 4: "hold", 3: "return"}.get(
                int(self.params["FENCE_ACTION"]), "")
        if not enabled or not self._in_air():
            self._fence_breached = False
            return
        s = self.state
        dist_m = math.hypot(s.north_m - self.home_ned[0], s.east_m - self.home_ned[1])
        breached = (radius > 0.0 and dist_m > radius) or (height > 0.0 and -s.down_m > height)
        if breached and not self._fence_breached:
            self._fence_breached = True
            if action and self.guidance not in (Guidance.RTL, Guidance.LAND):
                self._failsafe(now_s, action, "geofence breached")
            else:
                self._say(Severity.CRITICAL, "Geofence breached")
        elif not breached:
            self._fence_breached = False

    def _check_battery(self, now_s: float) -> None:
        if self.battery_pct <= 15.0 and not self._battery_warned:
            self._battery_warned = True
            self._say(Severity.WARNING, "Low battery level")
        if self.battery_pct <= 0.0 and self._in_air() and self.guidance is not Guidance.LAND:
            self._failsafe(now_s, "land", "battery empty")

    def _check_landed(self, now_s: float) -> None:
        on_ground = -self.state.down_m <= LANDED_ALT_M and self.state.vd_m_s >= -0.05
        if self.landed_state is LandedState.TAKEOFF:
            return
        touched_down = self._in_air() and on_ground and (
            self.guidance in (Guidance.LAND, Guidance.RTL)
            or (self.state.vd_m_s >= 0.0 and self._descending_cmd())
        )
        if touched_down:
            self.landed_state = LandedState.ON_GROUND
            self._landed_since_s = now_s
            self._event(now_s, "landed")
        elif not self._in_air() and not on_ground:
            self.landed_state = LandedState.IN_AIR
            self._landed_since_s = None
        if self.landed_state is LandedState.ON_GROUND and self._landed_since_s is not None:
            if self.is_px4:
                after_landing = self.guidance in (Guidance.LAND, Guidance.RTL)
                delay = self.params["COM_DISARM_LAND" if after_landing else "COM_DISARM_PRFLT"]
            else:
                after_landing = self.mode == CopterMode.LAND or self.guidance is Guidance.RTL
                delay = 0.5 if after_landing else self.params["DISARM_DELAY"]
            # A climb setpoint keeps PX4 armed (it takes off by setpoint); ArduPilot disarms a
            # landed copter whatever its guided target, which cannot lift it.
            if delay > 0.0 and now_s - self._landed_since_s >= delay and self.guidance not in (
                Guidance.TAKEOFF,
            ) and not (self.is_px4 and self._climb_commanded()):
                self._disarm(now_s, "auto disarm" if not after_landing else "landing")

    def _descending_cmd(self) -> bool:
        sp = self.setpoint
        if self.guidance is not Guidance.TRACK or sp is None:
            return self.guidance is Guidance.LAND
        return (not math.isnan(sp.down_m) and sp.down_m >= 0.0) or (
            not math.isnan(sp.vd_m_s) and sp.vd_m_s > 0.0)

    def _climb_commanded(self) -> bool:
        sp = self.setpoint
        if self.guidance is not Guidance.TRACK or sp is None:
            return False
        return (not math.isnan(sp.down_m) and sp.down_m < -LANDED_ALT_M) or (
            not math.isnan(sp.vd_m_s) and sp.vd_m_s < 0.0)

    # ----------------------------------------------------------------- kinematics
    def _desired_velocity(self) -> tuple[float, float, float, float]:
        """(vn, ve, vd, yaw_rate) the controller asks for."""
        s, lim = self.state, self.limits
        g = self.guidance
        target: tuple[float, float, float] | None = None
        ff = (0.0, 0.0, 0.0)
        vd_override: float | None = None
        yaw_target = math.nan
        if g is Guidance.IDLE:
            return 0.0, 0.0, 0.0, 0.0
        if (not self.is_px4 and self.landed_state is LandedState.ON_GROUND
                and g in (Guidance.TAKEOFF, Guidance.TRACK)):
            # ArduPilot: motors spooling up for the takeoff, or guided control of a landed
            # copter (ground handling only): it does not move.
            return 0.0, 0.0, 0.0, 0.0
        if g is Guidance.HOLD:
            target = self.hold_ned
        elif g is Guidance.TAKEOFF:
            target = (self.hold_ned[0], self.hold_ned[1], -self.takeoff_alt_m)
        elif g is Guidance.LAND:
            target = (self.hold_ned[0], self.hold_ned[1], s.down_m)
            speed = (self.params["MPC_LAND_SPEED"] if self.is_px4
                     else self.params["LAND_SPEED"] / 100.0)
            vd_override = min(speed, lim.max_descent_m_s)
        elif g is Guidance.RTL:
            rtl_alt = (self.params["RTL_RETURN_ALT"] if self.is_px4
                       else self.params["RTL_ALT"] / 100.0)
            hn, he, _ = self.home_ned
            if self._rtl_phase == "climb":
                target = (self.hold_ned[0], self.hold_ned[1], min(self.hold_ned[2], -rtl_alt))
                if abs(s.down_m - target[2]) < 0.3:
                    self._rtl_phase = "return"
            if self._rtl_phase == "return":
                target = (hn, he, s.down_m)
                if math.hypot(s.north_m - hn, s.east_m - he) < 0.5:
                    self._rtl_phase = "land"
            if self._rtl_phase == "land":
                target = (hn, he, s.down_m)
                vd_override = min(lim.max_descent_m_s, 1.0)
        elif g is Guidance.TRACK:
            sp = self.setpoint
            if sp is None:
                target = self.hold_ned
            else:
                tn = s.north_m if math.isnan(sp.north_m) else sp.north_m
                te = s.east_m if math.isnan(sp.east_m) else sp.east_m
                td = s.down_m if math.isnan(sp.down_m) else sp.down_m
                target = (tn, te, td)
                ff = (_or_zero(sp.vn_m_s), _or_zero(sp.ve_m_s), _or_zero(sp.vd_m_s))
                yaw_target = sp.yaw_rad
                # Velocity-only axes: follow the velocity, not the frozen position.
                if math.isnan(sp.north_m) and math.isnan(sp.east_m) and sp.has_velocity:
                    target = (s.north_m, s.east_m, td)
                if math.isnan(sp.down_m) and not math.isnan(sp.vd_m_s):
                    vd_override = sp.vd_m_s
        assert target is not None
        en, ee, ed = target[0] - s.north_m, target[1] - s.east_m, target[2] - s.down_m
        dist_h = math.hypot(en, ee)
        speed_h = _approach_speed(dist_h, lim.position_gain_1_s, lim.max_accel_h_m_s2)
        vn = en / dist_h * speed_h if dist_h > 1e-9 else 0.0
        ve = ee / dist_h * speed_h if dist_h > 1e-9 else 0.0
        vn, ve = _limit_norm(vn + ff[0], ve + ff[1], lim.max_speed_h_m_s)
        if vd_override is not None:
            vd = vd_override
        else:
            vd = math.copysign(
                _approach_speed(abs(ed), lim.position_gain_1_s, lim.max_accel_v_m_s2), ed
            ) + ff[2]
        vd = min(max(vd, -lim.max_climb_m_s), lim.max_descent_m_s)
        yaw_rate = 0.0
        if not math.isnan(yaw_target):
            yaw_rate = max(-lim.max_yaw_rate_rad_s,
                           min(lim.max_yaw_rate_rad_s, 2.0 * _wrap_pi(yaw_target - s.yaw_rad)))
        elif self.setpoint is not None and g is Guidance.TRACK and not math.isnan(
                self.setpoint.yaw_rate_rad_s):
            yaw_rate = max(-lim.max_yaw_rate_rad_s,
                           min(lim.max_yaw_rate_rad_s, self.setpoint.yaw_rate_rad_s))
        return vn, ve, vd, yaw_rate

    def _integrate(self, dt: float) -> None:
        s, lim = self.state, self.limits
        if not self.armed:
            if s.vn_m_s or s.ve_m_s or s.vd_m_s or s.down_m < 0.0:
                # Disarmed in the air (forced): it falls; on the ground it sits still.
                down = min(0.0, s.down_m + 2.0 * dt)
                self.state = replace(s, down_m=down, vn_m_s=0.0, ve_m_s=0.0,
                                     vd_m_s=0.0 if down >= 0.0 else 2.0, an_m_s2=0.0, ae_m_s2=0.0)
            return
        self.battery_pct = max(0.0, self.battery_pct - lim.battery_drain_pct_s * dt)
        vn_cmd, ve_cmd, vd_cmd, yaw_rate = self._desired_velocity()
        an, ae = _limit_norm((vn_cmd - s.vn_m_s) / dt, (ve_cmd - s.ve_m_s) / dt,
                             lim.max_accel_h_m_s2)
        ad = max(-lim.max_accel_v_m_s2, min(lim.max_accel_v_m_s2, (vd_cmd - s.vd_m_s) / dt))
        vn, ve, vd = s.vn_m_s + an * dt, s.ve_m_s + ae * dt, s.vd_m_s + ad * dt
        north = s.north_m + vn * dt
        east = s.east_m + ve * dt
        down = s.down_m + vd * dt
        if down >= 0.0:  # the ground
            down, vd = 0.0, min(vd, 0.0)
            if self.landed_state is LandedState.ON_GROUND:
                vn = ve = 0.0
                north, east = s.north_m, s.east_m
        climbing = self.landed_state is LandedState.TAKEOFF and self.guidance is Guidance.TAKEOFF
        if climbing and -down >= self.takeoff_alt_m - 0.1:
            self.landed_state = LandedState.IN_AIR
            self._event(self._now_s, "takeoff complete")
            self.hold_ned = (north, east, -self.takeoff_alt_m)
            if self.is_px4:
                self.mode = int(Px4Mode.AUTO_LOITER)
            self.guidance = Guidance.HOLD
        self.state = Kinematics(north, east, down, vn, ve, vd, an, ae,
                                _wrap_pi(s.yaw_rad + yaw_rate * dt))

    def attitude(self) -> tuple[float, float, float]:
        """(roll_rad, pitch_rad, yaw_rad) of a multicopter producing the current acceleration."""
        s = self.state
        c, sn = math.cos(s.yaw_rad), math.sin(s.yaw_rad)
        a_fwd = c * s.an_m_s2 + sn * s.ae_m_s2
        a_right = -sn * s.an_m_s2 + c * s.ae_m_s2
        return math.atan2(a_right, GRAVITY_M_S2), -math.atan2(a_fwd, GRAVITY_M_S2), s.yaw_rad


__all__ = [
    "ARDUPILOT_PARAMS",
    "PX4_PARAMS",
    "CopterMode",
    "Guidance",
    "Kinematics",
    "LandedState",
    "Outcome",
    "ParamType",
    "Personality",
    "Px4Mode",
    "Result",
    "Setpoint",
    "Severity",
    "StatusText",
    "Vehicle",
    "VehicleLimits",
]
