"""MAVLink messages built from a mock vehicle's state: pure functions, no I/O, no clock.

Every telemetry builder is ``build(vehicle, now_s, epoch_unix_s) -> message | None``: the
vehicle as it is (already advanced to ``now_s`` by the caller), the sim time to stamp (boot
time = sim time 0), and the Unix time at which sim time 0 fell (for SYSTEM_TIME only). None
means "not available now" (no global position without GPS, nothing the start-up has not
reached yet, no target before the first).
``BUILDERS`` maps message ids to them: what can be streamed and what REQUEST_MESSAGE offers.
The messages are pymavlink's generated classes, to be packed by the caller's codec.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.frames import PositionNed
from sim_vehicle.model import Personality, Severity
from sim_vehicle.vehicle import Vehicle

Builder = Callable[[Vehicle, float, float], Any]

SENSORS_PRESENT = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)
STATUSTEXT_MAX_BYTES = 50


def time_boot_ms(now_s: float) -> int:
    return int(now_s * 1000.0) & 0xFFFFFFFF


def statustext(severity: int, text: str) -> Any:
    return mavlink.MAVLink_statustext_message(
        int(severity), text.encode("utf-8")[:STATUSTEXT_MAX_BYTES])


def warning(text: str) -> Any:
    return statustext(Severity.WARNING, text)


def heartbeat(v: Vehicle, now_s: float, epoch_unix_s: float) -> Any:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, v.rules.mav_autopilot, v.rules.base_mode(v), v.mode,
        v.rules.system_status(v, now_s), 3)


def battery_electrics(v: Vehicle) -> tuple[int, int]:
    """(voltage_mv, current_ca): a 4S LiPo from 16.8 V full to 13.2 V empty; hover 15 A."""
    voltage_mv = int(13200 + 3600 * v.battery_pct / 100.0)
    current_ca = 1500 if v.armed else 50
    return voltage_mv, current_ca


def sys_status(v: Vehicle, now_s: float, epoch_unix_s: float) -> Any:
    present = SENSORS_PRESENT
    if v.rules.personality is Personality.PX4:
        # Measured: PX4 sets the pre-arm bit in health only, ArduPilot in all three.
        present &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
    health = SENSORS_PRESENT
    if not v.gps_ok(now_s):
        health &= ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
    if v.rules.prearm_refusal(v, now_s) is not None:
        health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
    voltage_mv, current_ca = battery_electrics(v)
    return mavlink.MAVLink_sys_status_message(
        present, SENSORS_PRESENT, health, 200, voltage_mv, current_ca,
        round(v.battery_pct), 0, 0, 0, 0, 0, 0)


def global_position_int(v: Vehicle, now_s: float, epoch_unix_s: float) -> Any:
    if not v.origin_ok(now_s) and v.rules.position_before_origin:
        # ArduPilot sends it whatever get_location answered: zeros before the EKF origin.
        return mavlink.MAVLink_global_position_int_message(
            time_boot_ms(now_s), 0, 0, 0, 0, 0, 0, 0, 0)
    if not v.gps_ok(now_s) or not v.origin_ok(now_s):
        return None  # no global estimate without GPS
    geo = v.geodetic()
    s = v.state
    hdg = round(math.degrees(s.yaw_rad) % 360.0 * 100) % 36000
    return mavlink.MAVLink_global_position_int_message(
        time_boot_ms(now_s), round(geo.lat_deg * 1e7), round(geo.lon_deg * 1e7),
        round(geo.alt_amsl_m * 1000), round(v.altitude_m * 1000),
        round(s.vn_m_s * 100), round(s.ve_m_s * 100), round(s.vd_m_s * 100),
        hdg)


def local_position_ned(v: Vehicle, now_s: float, epoch_unix_s: float) -> Any:
    if not v.local_position_ok(now_s):
        return None  # the estimator has no position yet (start-up)
    s = v.state
    return mavlink.MAVLink_local_position_ned_message(
        time_boot_ms(now_s), s.north_m, s.east_m, s.down_m, s.vn_m_s, s.ve_m_s, s.vd_m_s)


def attitude(v: Vehicle, now_s: float, epoch_unix_s: float) -> Any:
    roll, pitch, yaw = v.attitude()
    return mavlink.MAVLink_attitude_message(time_boot_ms(now_s), roll, pitch, yaw, 0.0, 0.0, 0.0)


def extended_sys_state(v: Vehicle, now_s: float, epoch_unix_s: float) -> Any:
    return mavlink.MAVLink_extended_sys_state_message(
        mavlink.MAV_VTOL_STATE_UNDEFINED, int(v.landed_state))


def home_position(v: Vehicle, now_s: float, epoch_unix_s: float) -> Any:
    if not v.home_ok(now_s):
        return None
    home = v.home_geodetic()
    n, e, d = v.home_ned
    return mavlink.MAVLink_home_position_message(
        round(home.lat_deg * 1e7), round(home.lon_deg * 1e7),
        round(home.alt_amsl_m * 1000), n, e, d, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
        int(now_s * 1e6))


def gps_global_origin(v: Vehicle, now_s: float, epoch_unix_s: float) -> Any:
    if not v.origin_ok(now_s):
        return None
    o = v.origin
    return mavlink.MAVLink_gps_global_origin_message(
        round(o.lat_deg * 1e7), round(o.lon_deg * 1e7),
        round(o.alt_amsl_m * 1000), int(now_s * 1e6))


def gps_raw_int(v: Vehicle, now_s: float, epoch_unix_s: float) -> Any:
    now_us = int(now_s * 1e6)
    if not v.gps_ok(now_s):
        return mavlink.MAVLink_gps_raw_int_message(
            now_us, mavlink.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 65535, 65535, 65535, 65535, 0)
    geo = v.geodetic()
    s = v.state
    speed_cm_s = round(math.hypot(s.vn_m_s, s.ve_m_s) * 100)
    cog = round(math.degrees(math.atan2(s.ve_m_s, s.vn_m_s)) % 360.0 * 100) % 36000
    return mavlink.MAVLink_gps_raw_int_message(
        now_us, mavlink.GPS_FIX_TYPE_3D_FIX, round(geo.lat_deg * 1e7),
        round(geo.lon_deg * 1e7), round(geo.alt_amsl_m * 1000), 80, 120,
        speed_cm_s, cog, 12)


def battery_status(v: Vehicle, now_s: float, epoch_unix_s: float) -> Any:
    voltage_mv, current_ca = battery_electrics(v)
    cells = [voltage_mv] + [65535] * 9
    consumed_mah = int((100.0 - v.battery_pct) / 100.0 * 5000)
    return mavlink.MAVLink_battery_status_message(
        0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, cells,
        current_ca, consumed_mah, -1, round(v.battery_pct))


def system_time(v: Vehicle, now_s: float, epoch_unix_s: float) -> Any:
    unix_us = int((epoch_unix_s + now_s) * 1e6)
    return mavlink.MAVLink_system_time_message(unix_us, time_boot_ms(now_s))


def _z(x: float) -> float:
    return 0.0 if math.isnan(x) else x


# Velocity, acceleration, yaw and yaw rate ignored: a position target.
POSITION_ONLY_TYPE_MASK = 3576


def position_target_local_ned(v: Vehicle, now_s: float, epoch_unix_s: float) -> Any:
    """The position target being flown. PX4: its trajectory setpoint, always (a hold point
    too), every field filled (type_mask 0); ArduPilot: in GUIDED only, the target as sent, or
    before one the stopping point its Pos sub-mode holds (position only)."""
    sp = v.setpoint
    s = v.state
    if v.rules.echoes_trajectory:
        if not v.local_position_ok(now_s):
            return None
        n, e, d = v.controller_target()
        yaw = sp.yaw_rad if sp is not None and not math.isnan(sp.yaw_rad) else s.yaw_rad
        return mavlink.MAVLink_position_target_local_ned_message(
            time_boot_ms(now_s), mavlink.MAV_FRAME_LOCAL_NED, 0, n, e, d, s.vn_m_s, s.ve_m_s,
            s.vd_m_s, 0.0, 0.0, 0.0, yaw, 0.0)
    if not v.rules.in_guided(v):
        return None
    if sp is None:
        n, e, d = v.controller_target()
        return mavlink.MAVLink_position_target_local_ned_message(
            time_boot_ms(now_s), mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY_TYPE_MASK, n, e, d,
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    mask = v.rules.echoed_type_mask(sp.type_mask)
    return mavlink.MAVLink_position_target_local_ned_message(
        time_boot_ms(now_s), mavlink.MAV_FRAME_LOCAL_NED, mask, _z(sp.north_m),
        _z(sp.east_m), _z(sp.down_m), _z(sp.vn_m_s), _z(sp.ve_m_s), _z(sp.vd_m_s), 0.0, 0.0,
        0.0, _z(sp.yaw_rad), _z(sp.yaw_rate_rad_s))


# ArduPilot's POSITION_TARGET_GLOBAL_INT of a position target: position only (as measured:
# 65016, the velocity, acceleration and yaw bits and the upper reserved ones set).
GLOBAL_TARGET_TYPE_MASK = 65016


def position_target_global_int(v: Vehicle, now_s: float, epoch_unix_s: float) -> Any:
    sp = v.setpoint
    if not v.rules.echoes_global_target or not v.rules.in_guided(v) or not v.origin_ok(now_s):
        return None
    if sp is not None and not sp.has_position:
        return None  # a velocity target has no point to show
    n, e, d = v.controller_target()
    geo = v.frame.to_geo(PositionNed(n, e, d))
    return mavlink.MAVLink_position_target_global_int_message(
        time_boot_ms(now_s), mavlink.MAV_FRAME_GLOBAL, GLOBAL_TARGET_TYPE_MASK,
        round(geo.lat_deg * 1e7), round(geo.lon_deg * 1e7), geo.alt_amsl_m, 0.0, 0.0, 0.0,
        0.0, 0.0, 0.0, 0.0, 0.0)


def vfr_hud(v: Vehicle, now_s: float, epoch_unix_s: float) -> Any:
    s = v.state
    speed = math.hypot(s.vn_m_s, s.ve_m_s)
    hdg = round(math.degrees(s.yaw_rad) % 360.0) % 360
    return mavlink.MAVLink_vfr_hud_message(
        speed, speed, hdg, 50 if v.armed else 0, v.geodetic().alt_amsl_m, -s.vd_m_s)


def autopilot_version(v: Vehicle, now_s: float, epoch_unix_s: float) -> Any:
    uid = 0x5349_4D00_0000_0000 | v.system_id  # "SIM" + system id: unique per vehicle
    return mavlink.MAVLink_autopilot_version_message(
        v.rules.capabilities, v.rules.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
        0x26AC, 0x11, uid)


# --- what the vehicle forwards from elsewhere: a sensor on its bus, its ADS-B receiver -------
# Not streams of the vehicle's own state: the world builds them (``sim_vehicle.sensor_feed``).

UINT16_MAX = 0xFFFF


def obstacle_distance(time_usec: int, distances_cm: list[int], increment_deg: float,
                      min_distance_cm: int, max_distance_cm: int, angle_offset_deg: float,
                      frame: int) -> Any:
    """OBSTACLE_DISTANCE (common.xml), a laser scanner's. Always 72 distances (the unused
    ones UINT16_MAX); the width both as ``increment`` (whole degrees, at least 1, for readers
    of the older field) and ``increment_f`` (which wins when non-zero)."""
    if len(distances_cm) != 72:
        raise ValueError(f"OBSTACLE_DISTANCE has 72 distances, got {len(distances_cm)}")
    return mavlink.MAVLink_obstacle_distance_message(
        time_usec, mavlink.MAV_DISTANCE_SENSOR_LASER, distances_cm,
        max(1, min(255, round(increment_deg))), min_distance_cm, max_distance_cm,
        float(increment_deg), float(angle_offset_deg), frame)


ADSB_FLAGS = (
    mavlink.ADSB_FLAGS_VALID_COORDS | mavlink.ADSB_FLAGS_VALID_ALTITUDE
    | mavlink.ADSB_FLAGS_VALID_HEADING | mavlink.ADSB_FLAGS_VALID_VELOCITY
    | mavlink.ADSB_FLAGS_VALID_CALLSIGN | mavlink.ADSB_FLAGS_VALID_SQUAWK
    | mavlink.ADSB_FLAGS_VERTICAL_VELOCITY_VALID
)


def adsb_vehicle(icao_address: int, lat_deg: float, lon_deg: float, alt_amsl_m: float,
                 heading_deg: float, speed_m_s: float, climb_m_s: float, callsign: str,
                 squawk: int, tslc_s: int = 0) -> Any:
    """ADSB_VEHICLE (common.xml) of one aircraft: geometric (GNSS) altitude AMSL, every
    field it fills flagged valid, emitter a large aircraft (an air tanker)."""
    return mavlink.MAVLink_adsb_vehicle_message(
        icao_address, round(lat_deg * 1e7), round(lon_deg * 1e7),
        mavlink.ADSB_ALTITUDE_TYPE_GEOMETRIC, round(alt_amsl_m * 1000),
        round((heading_deg % 360.0) * 100) % 36000, min(UINT16_MAX, round(speed_m_s * 100)),
        max(-32768, min(32767, round(climb_m_s * 100))), callsign.encode("ascii"),
        mavlink.ADSB_EMITTER_TYPE_LARGE, min(255, tslc_s), ADSB_FLAGS, squawk)


BUILDERS: dict[int, Builder] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: attitude,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: gps_global_origin,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: system_time,
    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: position_target_local_ned,
    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT: position_target_global_int,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: autopilot_version,
}
