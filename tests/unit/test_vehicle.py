"""Pure tests of the mock vehicle: no sockets, no clock."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from sim_vehicle.vehicle import (
    ARDUPILOT_SPOOL_UP_S,
    CopterMode,
    LandedState,
    Personality,
    Px4Mode,
    Result,
    Vehicle,
    VehicleLimits,
)

POS_ONLY = 0b0000_1101_1111_1000
VEL_ONLY = 0b0000_1101_1100_0111
MASK_ACCEL = 0b0000_0001_1100_0000
MASK_YAW = 0b0000_0100_0000_0000


def _all_nan(*xs: float) -> bool:
    return all(math.isnan(x) for x in xs)


def _stream(v: Vehicle, t0: float, t1: float, xyz=(0.0, 0.0, -3.0), hz: float = 10.0) -> float:
    t = t0
    while t < t1:
        v.position_target(t, frame=1, type_mask=POS_ONLY, xyz=xyz, vxyz=(0, 0, 0))
        t += 1.0 / hz
    return t


def test_px4_takes_offboard_disarmed_without_setpoints_and_refuses_the_arming() -> None:
    """UserModeIntention::change: always allowed while disarmed; canArm(OFFBOARD) then needs
    a recent setpoint (offboardCheck.cpp), and says nothing (events, not STATUSTEXT)."""
    v = Vehicle(Personality.PX4, startup_s=0.0)
    assert v.set_mode(Px4Mode.OFFBOARD, 0.0).result is Result.ACCEPTED
    assert v.mode == Px4Mode.OFFBOARD
    refused = v.arm(0.1)
    assert refused.result is Result.TEMPORARILY_REJECTED
    assert refused.text == "Arming denied: offboard signal lost"
    assert not v.armed
    assert not v.drain_statustext()
    v.position_target(0.2, frame=1, type_mask=POS_ONLY, xyz=(0, 0, -3), vxyz=(0, 0, 0))
    assert v.arm(0.3).result is Result.ACCEPTED


def test_px4_armed_takes_offboard_with_one_recent_setpoint() -> None:
    """No minimum stream: one setpoint younger than COM_OF_LOSS_T makes OFFBOARD available."""
    v = Vehicle(Personality.PX4, startup_s=0.0)
    assert v.arm(0.0).result is Result.ACCEPTED  # in Hold
    refused = v.set_mode(Px4Mode.OFFBOARD, 0.1)
    assert refused.result is Result.TEMPORARILY_REJECTED  # armed: the mode must be able to run
    assert v.mode == Px4Mode.AUTO_LOITER
    v.position_target(0.2, frame=1, type_mask=POS_ONLY, xyz=(0, 0, -3), vxyz=(0, 0, 0))
    assert v.set_mode(Px4Mode.OFFBOARD, 0.25).result is Result.ACCEPTED


def test_px4_stream_freshness_follows_com_of_loss_t() -> None:
    strict = Vehicle(Personality.PX4, startup_s=0.0, params={"COM_OF_LOSS_T": 0.3})
    strict.arm(0.0)
    strict.position_target(0.0, frame=1, type_mask=POS_ONLY, xyz=(0, 0, -3), vxyz=(0, 0, 0))
    assert strict.set_mode(Px4Mode.OFFBOARD, 0.4).result is Result.TEMPORARILY_REJECTED
    lax = Vehicle(Personality.PX4, startup_s=0.0, params={"COM_OF_LOSS_T": 3.0})
    lax.arm(0.0)
    lax.position_target(0.0, frame=1, type_mask=POS_ONLY, xyz=(0, 0, -3), vxyz=(0, 0, 0))
    assert lax.set_mode(Px4Mode.OFFBOARD, 2.9).result is Result.ACCEPTED


def test_px4_takeoff_disarmed_selects_the_mode_and_the_arming_takes_off() -> None:
    v = Vehicle(Personality.PX4, startup_s=0.0)
    assert v.takeoff(math.nan, 0.0).result is Result.ACCEPTED
    assert v.mode == Px4Mode.AUTO_TAKEOFF
    assert not v.armed
    v.advance(2.0)
    assert v.altitude_m == 0.0
    assert v.arm(2.0).result is Result.ACCEPTED
    assert v.landed_state is LandedState.TAKEOFF
    v.advance(20.0)
    assert v.altitude_m == pytest.approx(2.5, abs=0.15)  # MIS_TAKEOFF_ALT
    assert v.mode == Px4Mode.AUTO_LOITER


def test_px4_restores_the_last_armable_mode_after_a_disarm() -> None:
    """UserModeIntention::onDisarm: landed from OFFBOARD by AUTO.LAND, it is in OFFBOARD."""
    v = Vehicle(Personality.PX4, startup_s=0.0)
    t = _stream(v, 0.0, 0.3, xyz=(0.0, 0.0, -4.0))
    assert v.set_mode(Px4Mode.OFFBOARD, t).result is Result.ACCEPTED
    assert v.arm(t).result is Result.ACCEPTED
    t = _stream(v, t, 10.0, xyz=(0.0, 0.0, -4.0))
    assert v.land(t).result is Result.ACCEPTED
    assert v.mode == Px4Mode.AUTO_LAND
    v.advance(t + 40.0)
    assert not v.armed
    assert v.mode == Px4Mode.OFFBOARD


@pytest.mark.parametrize(("personality", "refused"), [
    (Personality.PX4, Result.TEMPORARILY_REJECTED), (Personality.ARDUPILOT, Result.FAILED)])
def test_a_cold_vehicle_refuses_to_arm_until_its_start_up_is_over(
        personality: Personality, refused: Result) -> None:
    v = Vehicle(personality)  # the real start-up
    ready_s = v.startup.armable_s
    assert ready_s > 10.0
    assert v.arm(ready_s - 0.1).result is refused
    assert not v.local_position_ok(v.startup.position_s - 0.1)
    assert v.arm(ready_s + 0.1).result is Result.ACCEPTED


def test_the_start_up_scales_to_startup_s() -> None:
    v = Vehicle(Personality.ARDUPILOT, startup_s=3.0)
    assert v.startup.armable_s == 3.0
    assert 0.0 < v.startup.origin_s < v.startup.position_s < 3.0
    assert Vehicle(Personality.ARDUPILOT, startup_s=0.0).started(0.0)


def test_limits_bound_speed_and_climb() -> None:
    limits = VehicleLimits(max_speed_h_m_s=3.0, max_climb_m_s=1.0)
    v = Vehicle(Personality.PX4, startup_s=0.0, limits=limits)
    v.arm(0.0)
    t = _stream(v, 0.0, 1.2, xyz=(100.0, 0.0, -20.0))
    v.set_mode(Px4Mode.OFFBOARD, t)
    peak_h = peak_climb = 0.0
    while t < 20.0:
        t = _stream(v, t, t + 0.5, xyz=(100.0, 0.0, -20.0))
        peak_h = max(peak_h, math.hypot(v.state.vn_m_s, v.state.ve_m_s))
        peak_climb = max(peak_climb, -v.state.vd_m_s)
    assert peak_h <= 3.0 + 1e-9
    assert peak_climb <= 1.0 + 1e-9


def test_ardupilot_takeoff_only_in_guided_and_velocity_times_out() -> None:
    v = Vehicle(Personality.ARDUPILOT, startup_s=0.0)
    v.arm(0.0)
    assert v.takeoff(5.0, 0.1).result is Result.FAILED  # STABILIZE
    v.set_mode(CopterMode.GUIDED, 0.2)
    assert v.takeoff(5.0, 0.3).result is Result.ACCEPTED
    v.advance(10.0)
    assert v.altitude_m == pytest.approx(5.0, abs=0.15)
    assert v.landed_state is LandedState.IN_AIR
    v.position_target(10.0, frame=1, type_mask=VEL_ONLY, xyz=(0, 0, 0), vxyz=(2.0, 0, 0))
    v.advance(12.0)
    assert v.state.vn_m_s == pytest.approx(2.0, abs=0.05)
    v.advance(16.0)  # GUID_TIMEOUT 3 s after the last target
    assert abs(v.state.vn_m_s) < 0.05


def test_ardupilot_ignores_a_position_group_with_any_bit_set() -> None:
    v = Vehicle(Personality.ARDUPILOT, startup_s=0.0)
    v.set_mode(CopterMode.GUIDED, 0.0)
    v.arm(0.0)
    v.takeoff(3.0, 0.0)
    v.advance(5.0)
    mask = POS_ONLY | 0b100  # z ignored: ArduPilot drops the whole position
    v.position_target(5.0, frame=1, type_mask=mask, xyz=(10, 0, -3), vxyz=(0, 0, 0))
    v.advance(10.0)
    assert abs(v.state.north_m) < 0.1


def test_fence_breach_returns_home_and_lands() -> None:
    v = Vehicle(Personality.PX4, startup_s=0.0, params={"GF_MAX_HOR_DIST": 10.0, "GF_ACTION": 3})
    v.arm(0.0)
    t = _stream(v, 0.0, 1.2, xyz=(30.0, 0.0, -5.0))
    v.set_mode(Px4Mode.OFFBOARD, t)
    t = _stream(v, t, 12.0, xyz=(30.0, 0.0, -5.0))
    assert v.mode == Px4Mode.AUTO_RTL
    v.advance(120.0)
    assert not v.armed
    assert math.hypot(v.state.north_m, v.state.east_m) < 0.6


def test_gps_loss_denies_arming_and_lands_a_flying_vehicle() -> None:
    v = Vehicle(Personality.ARDUPILOT, startup_s=0.0, gps_outages=[(0.0, 1.0), (10.0, 100.0)])
    assert v.arm(0.5).result is Result.FAILED
    v.advance(1.5)
    v.set_mode(CopterMode.GUIDED, 1.5)
    v.arm(1.5)
    v.takeoff(5.0, 1.5)
    v.advance(10.5)
    assert v.mode == CopterMode.LAND
    assert any("GPS lost" in s.text for s in v.drain_statustext())


def test_battery_drains_while_armed() -> None:
    v = Vehicle(Personality.PX4, startup_s=0.0, limits=VehicleLimits(battery_drain_pct_s=1.0))
    v.advance(5.0)
    assert v.battery_pct == 100.0
    v.arm(5.0)
    v.takeoff(math.nan, 5.0)
    v.advance(15.0)
    assert v.battery_pct == pytest.approx(90.0, abs=0.05)


def test_two_runs_are_identical() -> None:
    def run() -> tuple[float, float, float]:
        v = Vehicle(Personality.PX4, startup_s=0.0)
        v.arm(0.0)
        t = _stream(v, 0.0, 1.2, xyz=(7.0, -3.0, -4.0))
        v.set_mode(Px4Mode.OFFBOARD, t)
        _stream(v, t, 8.0, xyz=(7.0, -3.0, -4.0))
        return v.position_ned

    assert run() == run()


def _guided_takeoff(v: Vehicle, altitude_m: float, t: float = 0.0) -> float:
    assert v.set_mode(CopterMode.GUIDED, t).result is Result.ACCEPTED
    assert v.arm(t).result is Result.ACCEPTED
    assert v.takeoff(altitude_m, t).result is Result.ACCEPTED
    return t


def test_ardupilot_takeoff_stays_landed_while_the_motors_spool_up() -> None:
    v = Vehicle(Personality.ARDUPILOT, startup_s=0.0)
    _guided_takeoff(v, 10.0)
    v.advance(ARDUPILOT_SPOOL_UP_S - 0.1)
    assert v.landed_state is LandedState.ON_GROUND  # as ArduCopter reports land_complete
    assert v.altitude_m == 0.0
    v.advance(ARDUPILOT_SPOOL_UP_S + 0.5)
    assert v.landed_state is LandedState.TAKEOFF
    assert v.altitude_m > 0.1


def test_ardupilot_position_target_on_the_ground_ends_the_takeoff_and_it_stays_down() -> None:
    """ArduCopter: set_destination leaves the TakeOff sub-mode; landed, Pos only ground-handles."""
    v = Vehicle(Personality.ARDUPILOT, startup_s=0.0)  # DISARM_DELAY 10 s
    _guided_takeoff(v, 10.0)
    # The bug this guards against: a companion streaming its hover target through the takeoff.
    t = _stream(v, 0.05, 8.0, xyz=(0.0, 0.0, -10.0), hz=20.0)
    assert v.altitude_m == 0.0
    assert v.landed_state is LandedState.ON_GROUND
    assert v.armed
    assert any(name == "takeoff ended by a guided target" for _, name in v.events)
    # Targets never lift a landed copter: it auto-disarms after DISARM_DELAY on the ground.
    _stream(v, t, 12.0, xyz=(0.0, 0.0, -10.0), hz=20.0)
    assert not v.armed
    assert v.altitude_m == 0.0


def test_ardupilot_takeoff_then_position_target_flies_to_it() -> None:
    v = Vehicle(Personality.ARDUPILOT, startup_s=0.0)
    _guided_takeoff(v, 10.0)
    v.advance(12.0)
    assert v.altitude_m == pytest.approx(10.0, abs=0.15)
    assert v.landed_state is LandedState.IN_AIR
    _stream(v, 12.0, 30.0, xyz=(20.0, -5.0, -12.0), hz=10.0)
    n, e, d = v.position_ned
    assert (n, e, d) == (pytest.approx(20.0, abs=0.3), pytest.approx(-5.0, abs=0.3),
                         pytest.approx(-12.0, abs=0.3))


def test_ardupilot_position_target_airborne_in_the_takeoff_takes_over() -> None:
    v = Vehicle(Personality.ARDUPILOT, startup_s=0.0)
    _guided_takeoff(v, 20.0)
    v.advance(ARDUPILOT_SPOOL_UP_S + 1.5)
    assert v.landed_state is LandedState.TAKEOFF
    assert 1.0 < v.altitude_m < 19.0
    _stream(v, v.now_s, 20.0, xyz=(0.0, 8.0, -6.0), hz=10.0)  # below the takeoff altitude
    assert v.landed_state is LandedState.IN_AIR
    assert v.position_ned[1:] == (pytest.approx(8.0, abs=0.3), pytest.approx(-6.0, abs=0.3))


def test_px4_offboard_still_climbs_from_the_ground_by_setpoint() -> None:
    v = Vehicle(Personality.PX4, startup_s=0.0)
    t = _stream(v, 0.0, 1.2, xyz=(0.0, 0.0, -6.0))
    assert v.set_mode(Px4Mode.OFFBOARD, t).result is Result.ACCEPTED
    assert v.arm(t).result is Result.ACCEPTED
    _stream(v, t, 10.0, xyz=(0.0, 0.0, -6.0))
    assert v.altitude_m == pytest.approx(6.0, abs=0.2)


@pytest.mark.parametrize("personality", [Personality.PX4, Personality.ARDUPILOT])
def test_a_land_mid_takeoff_touches_down_and_disarms(personality: Personality) -> None:
    v = Vehicle(personality, startup_s=0.0)
    t = 0.0
    if personality is Personality.ARDUPILOT:
        v.set_mode(int(CopterMode.GUIDED), t)
    assert v.arm(t, force=False).result is Result.ACCEPTED
    # NAV_TAKEOFF's param7: AMSL on PX4, above home on ArduPilot; 40 m up either way.
    up_m = 40.0 + (v.home_geodetic().alt_amsl_m if personality is Personality.PX4 else 0.0)
    assert v.takeoff(up_m, t).result is Result.ACCEPTED
    while v.altitude_m < 3.0:
        t += 0.02
        v.advance(t)
        assert t < 30.0, "never climbed"
    assert v.land(t).result is Result.ACCEPTED
    for _ in range(3000):
        t += 0.02
        v.advance(t)
        if not v.armed:
            break
    assert not v.armed
    assert v.altitude_m < 0.05
    assert any(name == "landed" for _, name in v.events)


def test_px4_offboard_loss_disarm_action_disarms_in_the_air() -> None:
    """COM_OBL_RC_ACT 7: PX4's failsafe Disarm is forced, airborne too (Commander disarms with
    forced=true; the framework gives Disarm no fallback mode and no COM_FAIL_ACT_T hold)."""
    v = Vehicle(Personality.PX4, startup_s=0.0, params={"COM_OBL_RC_ACT": 7, "COM_OF_LOSS_T": 1.0})
    v.arm(0.0)
    t = _stream(v, 0.0, 1.2, xyz=(0.0, 0.0, -8.0))
    assert v.set_mode(Px4Mode.OFFBOARD, t).result is Result.ACCEPTED
    t = _stream(v, t, 8.0, xyz=(0.0, 0.0, -8.0))
    last_s = v.setpoint.received_s
    assert v.altitude_m > 7.0
    v.drain_statustext()
    v.advance(last_s + 1.0)
    assert v.armed  # not before COM_OF_LOSS_T
    v.advance(last_s + 1.1)
    assert not v.armed
    failsafe_s = next(s for s, name in v.events if name == "failsafe offboard lost disarm")
    assert failsafe_s - last_s == pytest.approx(1.0, abs=0.02)
    assert v.mode == Px4Mode.OFFBOARD  # no fallback mode; the intention stays
    assert not v.drain_statustext()  # PX4 says it through events
    falling_from = v.altitude_m
    v.advance(last_s + 2.0)
    assert v.altitude_m < falling_from - 1.0  # motors off: it drops
    v.advance(last_s + 20.0)
    assert v.altitude_m == 0.0
    assert not v.armed


def test_ardupilot_guid_timeout_keeps_the_position_of_a_position_velocity_target() -> None:
    """ArduCopter's PosVelAccel sub-mode: after GUID_TIMEOUT velocity and acceleration go to
    zero and a yaw rate stops, but the position target stays and is flown to and held."""
    v = Vehicle(Personality.ARDUPILOT, startup_s=0.0)  # GUID_TIMEOUT 3 s
    _guided_takeoff(v, 5.0)
    v.advance(10.0)
    mask = MASK_ACCEL | MASK_YAW  # position, velocity and yaw rate used
    v.position_target(10.0, frame=1, type_mask=mask, xyz=(40.0, 0.0, -5.0), vxyz=(1.0, 0.0, 0.0),
                      yaw_rad=0.0, yaw_rate_rad_s=0.3)
    v.advance(12.9)
    assert v.state.yaw_rad > 0.5  # the yaw rate is followed until the timeout
    v.advance(13.2)
    assert any(name == "guided velocity timeout" for _, name in v.events)
    north_at_timeout = v.state.north_m
    assert north_at_timeout < 35.0  # still on the way when the velocity goes stale
    sp = v.setpoint
    assert sp is not None
    assert not sp.has_velocity
    assert math.isnan(sp.yaw_rate_rad_s)
    assert (sp.north_m, sp.east_m, sp.down_m) == (40.0, 0.0, -5.0)
    yaw_after = v.state.yaw_rad
    v.advance(40.0)
    assert v.position_ned == (pytest.approx(40.0, abs=0.3), pytest.approx(0.0, abs=0.3),
                              pytest.approx(-5.0, abs=0.3))
    assert math.hypot(v.state.vn_m_s, v.state.ve_m_s) < 0.05
    assert v.state.yaw_rad == pytest.approx(yaw_after, abs=0.05)  # the rotation stopped


def test_ardupilot_guid_timeout_stops_a_velocity_only_target_where_it_is() -> None:
    v = Vehicle(Personality.ARDUPILOT, startup_s=0.0)
    _guided_takeoff(v, 5.0)
    v.advance(10.0)
    v.position_target(10.0, frame=1, type_mask=VEL_ONLY, xyz=(0, 0, 0), vxyz=(0.0, 2.0, 0.0))
    v.advance(13.5)
    assert v.setpoint is None
    east = v.state.east_m
    v.advance(25.0)
    assert v.state.east_m == pytest.approx(east, abs=1.5)
    assert math.hypot(v.state.vn_m_s, v.state.ve_m_s) < 0.05


def test_px4_body_ned_has_no_position_and_one_velocity_group() -> None:
    """PX4's mavlink_receiver: BODY_NED positions are dropped; the velocity is used whole,
    rotated by yaw, or (any of its ignore bits set) not at all."""
    v = Vehicle(Personality.PX4, startup_s=0.0)
    v.state = replace(v.state, yaw_rad=math.pi / 2)  # facing east
    vel_and_pos = MASK_ACCEL | MASK_YAW | 0b1000_0000_0000  # yaw rate ignored too
    assert v.position_target(0.0, frame=8, type_mask=vel_and_pos, xyz=(5.0, 6.0, -7.0),
                             vxyz=(2.0, 1.0, 0.5))
    sp = v.setpoint
    assert _all_nan(sp.north_m, sp.east_m, sp.down_m)
    assert (sp.vn_m_s, sp.ve_m_s, sp.vd_m_s) == (pytest.approx(-1.0), pytest.approx(2.0), 0.5)
    v.drain_statustext()
    # vz ignored: the whole body velocity goes, and with no position nothing is left to fly.
    assert not v.position_target(0.1, frame=8, type_mask=vel_and_pos | 0b10_0000,
                                 xyz=(5.0, 6.0, -7.0), vxyz=(2.0, 1.0, 0.5))
    assert v.setpoint is sp
    assert v.events[-1][1] == "invalid position target"
    # In LOCAL_NED each axis stands alone.
    assert v.position_target(0.2, frame=1, type_mask=vel_and_pos | 0b10_0000 | 0b011,
                             xyz=(5.0, 6.0, -7.0), vxyz=(2.0, 1.0, 0.5))
    sp = v.setpoint
    assert _all_nan(sp.north_m, sp.east_m, sp.vd_m_s)
    assert (sp.down_m, sp.vn_m_s, sp.ve_m_s) == (-7.0, 2.0, 1.0)
