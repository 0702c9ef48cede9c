"""The mock vehicle's shared vocabulary: MAVLink enum values, answers, setpoints, state, limits.

Used by the kinematics (``vehicle``), the personalities (``rules``) and the MAVLink side
(``messages``, ``endpoint``); none of it depends on a personality. Pure data: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum, StrEnum

FORCE_ARM_MAGIC = 21196.0  # param2 of COMPONENT_ARM_DISARM that skips checks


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
    # A pilot mode with no pilot: no RC, so no stick input, and the vehicle sinks to the
    # ground holding its horizontal position (each personality says how fast).
    SINK = "sink"


class ParamType(IntEnum):
    """MAV_PARAM_TYPE values used here."""

    INT8 = 2
    INT16 = 4
    INT32 = 6
    REAL32 = 9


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
class Refusal:
    """Why a personality refuses a command: the MAV_RESULT and the STATUSTEXTs it sends
    (none: a silent refusal; ``reason`` still says why, for logs and tests)."""

    result: Result
    reason: str
    texts: tuple[str, ...] = ()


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


# A position target resolved by a personality to LOCAL_NED: (north_m, east_m, down_m,
# vn_m_s, ve_m_s, vd_m_s), NaN where not controlled.
ResolvedTarget = tuple[float, float, float, float, float, float]
# A personality's answer for a target it took as "stop here": nothing to store (compared by
# identity).
TARGET_STOPPED: ResolvedTarget = (math.nan,) * 6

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
