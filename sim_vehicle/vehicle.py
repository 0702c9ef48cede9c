"""A mock multicopter: point-mass kinematics and the autopilot state machine over one personality.

Pure: no sockets, no clock, no MAVLink codec. Every method that changes state takes ``now_s``
(sim time, seconds since the vehicle booted); the endpoint (``sim_vehicle.endpoint``) turns
MAVLink into these calls and these states back into MAVLink.

Frames: position and velocity in local NED metres about ``origin`` (home, at boot); geodetic
conversion goes through ``companion.frames.LocalFrame`` (one pyproj Transformer per origin).

Shape: ``Vehicle`` holds the shared state (kinematics, arming, mode number, guidance, the
setpoint stream, battery, fence, GPS outages) and one ``rules`` object
(``sim_vehicle.rules.Px4Rules`` or ``ArduPilotRules``) that answers every question whose
answer depends on the firmware; the rules' module docstring says what each personality does.

Start-up: a vehicle boots cold (``sim_vehicle.startup``): no GPS, no origin, no position
and no arming until its personality's milestones, with the real timing by default;
``startup_s`` squeezes or stretches the whole start-up (0: ready at boot, for tests that are
not about it).

Both: battery drain while armed, land at 0 %; a cylinder fence (PX4 GF_*, ArduPilot FENCE_*)
whose breach triggers the configured action; GPS outages (``gps_outages``: (start_s,
duration_s) windows with no global position: arming denied, position targets rejected, the
airborne vehicle lands).

Dynamics: the horizontal approach is a sqrt controller (``position_gain_1_s``, the
personality's horizontal acceleration); vertically each personality gives its controller's
speeds, accelerations and gain for what the vehicle does (``rules.vertical_control``), and
``VehicleLimits`` (the mission's airframe) caps them all.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

from companion.frames import GeoPoint, LocalFrame, PositionNed
from sim_vehicle.model import (
    FORCE_ARM_MAGIC,
    MASK_YAW,
    MASK_YAW_RATE,
    SETPOINT_FRAMES,
    TARGET_STOPPED,
    Guidance,
    Kinematics,
    LandedState,
    Outcome,
    ParamType,
    Personality,
    Refusal,
    Result,
    Setpoint,
    Severity,
    StatusText,
    VehicleLimits,
)
from sim_vehicle.rules import (
    ARDUPILOT_PARAMS,
    ARDUPILOT_SPOOL_UP_S,
    PX4_PARAMS,
    AutopilotRules,
    CopterMode,
    Px4Mode,
    px4_mode,
    rules_for,
)
from sim_vehicle.startup import PREARM_REPORT_PERIOD_S, StartupTimeline

GRAVITY_M_S2 = 9.80665

LANDED_ALT_M = 0.05
INTEGRATION_STEP_S = 0.01

# PX4 SITL's default home (Zurich), so logs look familiar.
DEFAULT_ORIGIN = GeoPoint(47.397742, 8.545594, 488.0)
DEFAULT_LIMITS = VehicleLimits()


def _limit_norm(x: float, y: float, limit: float) -> tuple[float, float]:
    norm = math.hypot(x, y)
    if norm > limit > 0.0:
        return x * limit / norm, y * limit / norm
    return x, y


def _approach_speed(distance_m: float, gain: float, accel: float) -> float:
    """Speed towards a target that can still stop in time (sqrt controller near far)."""
    return min(gain * distance_m, math.sqrt(2.0 * 0.5 * accel * distance_m))


def _vertical_approach_speed(distance_m: float, gain: float, accel: float) -> float:
    """The vertical sqrt controller (PX4's and ArduPilot's position controllers alike):
    proportional near the target, braking at ``accel`` further out."""
    return min(gain * distance_m, math.sqrt(2.0 * accel * distance_m))


def _wrap_pi(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def _or_zero(x: float) -> float:
    """NaN (a setpoint field to ignore) as 0.0."""
    return 0.0 if math.isnan(x) else x


class Vehicle:
    """One mock vehicle. Not thread-safe; drive it from one event loop.

    The public helpers under "for the rules" (``say``, ``reject``, ``event``, ``enter``,
    ``failsafe``, ``hold_here``, ``disarm_now``, ``in_air``) are how a personality's rules
    change the vehicle.
    """

    def __init__(
        self,
        personality: Personality,
        *,
        system_id: int = 1,
        origin: GeoPoint = DEFAULT_ORIGIN,
        start_north_m: float = 0.0,
        start_east_m: float = 0.0,
        limits: VehicleLimits = DEFAULT_LIMITS,
        params: dict[str, float] | None = None,
        gps_outages: Sequence[tuple[float, float]] = (),
        battery_pct: float = 100.0,
        startup_s: float | None = None,
    ) -> None:
        """``startup_s``: seconds from boot until armable (None: the personality's real
        start-up; 0: ready at boot and silent about it)."""
        self.personality = personality
        self.rules: AutopilotRules = rules_for(personality)
        real = self.rules.startup
        self.startup: StartupTimeline = real if startup_s is None else real.scaled(startup_s)
        self.system_id = system_id
        self.limits = limits
        self.origin = origin
        self.frame = LocalFrame(origin)
        self.state = Kinematics(north_m=start_north_m, east_m=start_east_m)
        # geodetic() of the state object it was computed for (a pyproj call per message
        # otherwise; the state object is replaced whenever it changes).
        self._geodetic: tuple[Kinematics, GeoPoint] | None = None
        self.home_ned = (start_north_m, start_east_m, 0.0)
        base = self.rules.params
        self._param_types: dict[str, ParamType] = {k: t for k, (_, t) in base.items()}
        self.params: dict[str, float] = {k: float(v) for k, (v, _) in base.items()}
        self.params[self.rules.system_id_param] = float(system_id)
        for name, value in (params or {}).items():
            self.set_param(name, value)
        self.gps_outages = tuple(gps_outages)
        self.battery_pct = battery_pct
        self.armed = False
        self.mode = self.rules.boot_mode
        self.guidance = Guidance.IDLE
        self.landed_state = LandedState.ON_GROUND
        self.setpoint: Setpoint | None = None
        self.hold_ned: tuple[float, float, float] = self.home_ned
        self.takeoff_alt_m = 0.0
        self.spool_until_s = 0.0  # ArduPilot: the motors spool up until then
        self.armed_s: float | None = None  # when it was last armed
        self.took_off = False  # airborne since it was last armed
        self.takeoff_ramp_s: float | None = None  # PX4: the climb-limit ramp began
        self.climb_wanted = False  # the controller asked to go up at the last step
        self.failsafe_active = False  # until a commanded mode change or the disarm
        self.mode_after_disarm = self.mode  # PX4: the user intention restored after a disarm
        self._rtl_phase = "climb"
        self._now_s = 0.0
        self._step = 0  # physics steps run: the vehicle is as of _step * INTEGRATION_STEP_S
        self.landed_since_s: float | None = 0.0
        self._touchdown_s: float | None = None  # on the ground, the land detector not done
        self.setpoint_last_s: float | None = None
        self._fence_breached = False
        self._battery_warned = False
        self._in_outage = self.in_gps_outage(0.0)
        self._texts: list[StatusText] = []
        self._next_startup_text = 0
        self._origin_was_set = self.origin_ok(0.0)
        self._next_prearm_report_s = self.startup.prearm_report_s
        # News for the MAVLink side: a mode change, the origin just set (see take_news).
        self._mode_news = False
        self._origin_news = False
        self.mission_counts: dict[int, int] = {0: 0, 1: 0, 2: 0}
        # Events the world or tests may want to see, with their sim time.
        self.events: list[tuple[float, str]] = []

    # ----------------------------------------------------------------- queries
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

    def in_gps_outage(self, now_s: float | None = None) -> bool:
        if not self.gps_outages:
            return False  # the common case, asked every physics step and by most messages
        t = self._now_s if now_s is None else now_s
        return any(start <= t < start + dur for start, dur in self.gps_outages)

    def gps_ok(self, now_s: float | None = None) -> bool:
        """A GPS fix: found at start-up and not in an outage."""
        t = self._now_s if now_s is None else now_s
        return t >= self.startup.gps_s and not self.in_gps_outage(t)

    def origin_ok(self, now_s: float | None = None) -> bool:
        """The EKF origin is set (GPS_GLOBAL_ORIGIN exists)."""
        return (self._now_s if now_s is None else now_s) >= self.startup.origin_s

    def home_ok(self, now_s: float | None = None) -> bool:
        """Home is set (HOME_POSITION exists)."""
        return (self._now_s if now_s is None else now_s) >= self.startup.home_s

    def local_position_ok(self, now_s: float | None = None) -> bool:
        """The estimator has a position (LOCAL_POSITION_NED is sent)."""
        return (self._now_s if now_s is None else now_s) >= self.startup.position_s

    def position_ok(self, now_s: float | None = None) -> bool:
        """A global position estimate: the estimator's position and a GPS fix."""
        t = self._now_s if now_s is None else now_s
        return self.local_position_ok(t) and self.gps_ok(t)

    def started(self, now_s: float | None = None) -> bool:
        """The start-up is over: the pre-arm checks of the start-up pass."""
        return (self._now_s if now_s is None else now_s) >= self.startup.armable_s

    def geodetic(self) -> GeoPoint:
        s = self.state
        cached = self._geodetic
        if cached is not None and cached[0] is s:
            return cached[1]  # the same state (one physics step): GPI, GPS_RAW and VFR_HUD
        geo = self.frame.to_geo(PositionNed(s.north_m, s.east_m, s.down_m))
        self._geodetic = (s, geo)
        return geo

    def home_geodetic(self) -> GeoPoint:
        n, e, d = self.home_ned
        return self.frame.to_geo(PositionNed(n, e, d))

    def mode_name(self) -> str:
        return self.rules.mode_name(self.mode)

    def param_type(self, name: str) -> ParamType:
        return self._param_types[name]

    def drain_statustext(self) -> list[StatusText]:
        texts, self._texts = self._texts, []
        return texts

    @property
    def has_statustext(self) -> bool:
        return bool(self._texts)

    def offboard_stream_ok(self, now_s: float) -> bool:
        """True while the last setpoint is no older than COM_OF_LOSS_T and the estimator has
        a position (PX4's offboardCheck.cpp: one recent setpoint is a signal)."""
        if self.setpoint_last_s is None or not self.local_position_ok(now_s):
            return False
        return now_s - self.setpoint_last_s <= self.rules.setpoint_gap_s(self.params)

    def controller_target(self) -> tuple[float, float, float]:
        """The position the controller flies to now (NaN axes of a target: where it is)."""
        s = self.state
        sp = self.setpoint
        if self.guidance is Guidance.TRACK and sp is not None:
            return (s.north_m if math.isnan(sp.north_m) else sp.north_m,
                    s.east_m if math.isnan(sp.east_m) else sp.east_m,
                    s.down_m if math.isnan(sp.down_m) else sp.down_m)
        if self.guidance is Guidance.TAKEOFF:
            return (self.hold_ned[0], self.hold_ned[1], -self.takeoff_alt_m)
        return self.hold_ned

    @property
    def has_news(self) -> bool:
        """Something to tell the MAVLink side: a STATUSTEXT, a mode change, the origin set."""
        return bool(self._texts) or self._mode_news or self._origin_news

    def take_news(self) -> tuple[bool, bool]:
        """(the mode changed, the origin was just set) since the last call."""
        news = (self._mode_news, self._origin_news)
        self._mode_news = self._origin_news = False
        return news

    # ----------------------------------------------------------------- for the rules
    def say(self, severity: Severity, text: str) -> None:
        """A STATUSTEXT, if the personality sends any (PX4 reports through events)."""
        if self.rules.sends_statustext:
            self._texts.append(StatusText(severity, text[:50]))

    def reject(self, text: str, result: Result = Result.DENIED) -> Outcome:
        self.say(Severity.CRITICAL, text)
        return Outcome(result, text)

    def refuse(self, refusal: Refusal) -> Outcome:
        """Answer with a personality's refusal: its result, its texts (maybe none)."""
        for text in refusal.texts:
            self.say(Severity.CRITICAL, text)
        return Outcome(refusal.result, refusal.reason)

    def mode_changed(self) -> None:
        """For the rules: the mode changed outside ``enter`` (PX4's restore after a disarm)."""
        self._mode_news = True

    def event(self, now_s: float, name: str) -> None:
        self.events.append((now_s, name))

    def in_air(self) -> bool:
        return self.landed_state in (LandedState.IN_AIR, LandedState.LANDING, LandedState.TAKEOFF)

    def hold_here(self) -> None:
        s = self.state
        self.hold_ned = (s.north_m, s.east_m, s.down_m)

    def hold_at_stopping_point(self) -> None:
        """Hold where the vehicle comes to rest braking at its horizontal acceleration
        (ArduPilot's position controller zeroes the velocity target, it does not fly back)."""
        s = self.state
        accel = min(self.limits.max_accel_h_m_s2, self.rules.horizontal_accel_m_s2(self.params))
        speed = math.hypot(s.vn_m_s, s.ve_m_s)
        brake_m = speed * speed / (2.0 * accel) if accel > 0.0 else 0.0
        k = brake_m / speed if speed > 1e-9 else 0.0
        self.hold_ned = (s.north_m + s.vn_m_s * k, s.east_m + s.ve_m_s * k, s.down_m)

    def enter(self, mode: int, now_s: float) -> None:
        """Switch mode and the guidance it implies."""
        if int(mode) != self.mode:
            self._mode_news = True
        self.mode = int(mode)
        guidance = self.rules.guidance_for(mode, has_setpoint=self.setpoint is not None)
        # On the ground only a takeoff or external setpoints move it.
        grounded = not self.armed or not self.in_air()
        if grounded and guidance not in (Guidance.TAKEOFF, Guidance.TRACK):
            guidance = Guidance.IDLE
        if guidance in (Guidance.HOLD, Guidance.LAND, Guidance.RTL):
            self.hold_here()
        if self.landed_state is LandedState.TAKEOFF and guidance is not Guidance.TAKEOFF:
            # A mode change cuts a takeoff short (a land or return mid-climb): from here the
            # vehicle is simply in the air, so that it can touch down and disarm again.
            self.landed_state = LandedState.IN_AIR
        self._rtl_phase = "climb"
        self.guidance = guidance
        self.rules.on_enter(self, self.mode)
        self.event(now_s, f"mode {self.mode_name()}")

    def failsafe(self, now_s: float, action: str, why: str) -> None:
        self.say(Severity.CRITICAL, f"Failsafe: {why}, {action}")
        self.event(now_s, f"failsafe {why} {action}")
        self.failsafe_active = True
        self.enter(self.rules.failsafe_mode(action), now_s)

    def start_takeoff(self, now_s: float) -> None:
        """A takeoff from where it stands, to ``takeoff_alt_m`` (PX4's AUTO.TAKEOFF)."""
        self.guidance = Guidance.TAKEOFF
        self.landed_state = LandedState.TAKEOFF
        self.landed_since_s = None
        self.hold_here()
        self.event(now_s, "takeoff")

    def disarm_now(self, now_s: float, why: str) -> None:
        self.armed = False
        self.guidance = Guidance.IDLE
        self.failsafe_active = False
        if not self.rules.disarm_keeps_setpoint:
            self.setpoint = None
        s = self.state
        self.state = replace(s, vn_m_s=0.0, ve_m_s=0.0, vd_m_s=0.0, an_m_s2=0.0, ae_m_s2=0.0)
        self.landed_state = LandedState.ON_GROUND
        self._touchdown_s = None
        self.say(Severity.INFO, self.rules.disarmed_text(why))
        self.event(now_s, f"disarmed {why}")
        self.rules.on_disarmed(self, now_s)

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
            refusal = self.rules.arming_refusal(self, now_s)
            if refusal is not None:
                return self.refuse(refusal)
        self.armed = True
        self.armed_s = now_s
        self.took_off = False
        self.takeoff_ramp_s = None
        self.landed_since_s = now_s
        self.home_ned = (self.state.north_m, self.state.east_m, 0.0)
        self.hold_here()
        self.say(Severity.INFO, self.rules.armed_text)
        self.event(now_s, "armed")
        self.enter(self.mode, now_s)
        self.rules.on_armed(self, now_s)
        return Outcome(Result.ACCEPTED)

    def disarm(
        self, now_s: float, *, force: bool = False, why: str = "external command"
    ) -> Outcome:
        self.advance(now_s)
        if not self.armed:
            return Outcome(Result.ACCEPTED)
        if self.in_air() and not force:
            return self.reject(self.rules.disarm_in_air_text)
        self.disarm_now(now_s, why)
        return Outcome(Result.ACCEPTED)

    def set_mode(self, mode: int, now_s: float) -> Outcome:
        self.advance(now_s)
        answer = self.rules.screen_mode(self, mode, now_s)
        if answer is not None:
            return answer
        self.failsafe_active = False  # a commanded mode ends the failsafe's
        if mode != self.mode or self.guidance is Guidance.IDLE:
            if self.rules.clears_setpoint_on_entry(mode, self.mode):
                self.setpoint = None
            self.enter(mode, now_s)
        return Outcome(Result.ACCEPTED)

    def takeoff(self, altitude_param: float, now_s: float) -> Outcome:
        """NAV_TAKEOFF. PX4: param7 AMSL (NaN: MIS_TAKEOFF_ALT); ArduPilot: param7 above home."""
        self.advance(now_s)
        return self.rules.takeoff(self, altitude_param, now_s)

    def land(self, now_s: float) -> Outcome:
        self.advance(now_s)
        if not self.armed:
            return self.reject(self.rules.land_disarmed_text)
        self.failsafe_active = False
        self.enter(self.rules.land_mode, now_s)
        return Outcome(Result.ACCEPTED)

    def return_to_launch(self, now_s: float) -> Outcome:
        self.advance(now_s)
        if not self.position_ok(now_s):
            return self.reject("Return denied: no global position")
        if not self.armed:
            return self.reject("Return denied: disarmed")
        self.failsafe_active = False
        self.enter(self.rules.rtl_mode, now_s)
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
        if self.in_gps_outage(now_s):
            return False
        resolved = self.rules.resolve_target(self, frame, type_mask, xyz, vxyz)
        if resolved is None:
            return False
        if resolved is TARGET_STOPPED:
            return True  # the rules took it as a stop: nothing to store
        px, py, pz, vx, vy, vz = resolved
        yaw = math.nan if type_mask & MASK_YAW else yaw_rad
        yaw_rate = math.nan if type_mask & MASK_YAW_RATE else yaw_rate_rad_s
        self.setpoint = Setpoint(px, py, pz, vx, vy, vz, yaw, yaw_rate, type_mask, frame, now_s)
        self.setpoint_last_s = now_s
        self.rules.on_new_target(self, now_s)
        return True

    # ----------------------------------------------------------------- time
    def advance(self, now_s: float) -> None:
        """Run the physics and the state machine on their fixed grid up to ``now_s``.

        The grid is every ``INTEGRATION_STEP_S`` of sim time from boot (step k at exactly
        k * step, no drift), as an autopilot's controllers run at a fixed rate: whoever reads
        the vehicle, and however often, the same steps run, so the flight does not depend on
        when its telemetry, setpoints or the world happened to look (before, every distinct
        read time cut a fractional step: about 190 steps a second per vehicle at PX4's
        stream rates instead of 100). Between grid points the vehicle is as of the last one,
        at most one step old; ``now_s`` stays that grid time. Never backwards.
        """
        last = int(now_s / INTEGRATION_STEP_S)
        # The last grid time not after now_s, as the steps compute it (k * step in floats:
        # the division alone can land one step off either way).
        if (last + 1) * INTEGRATION_STEP_S <= now_s:
            last += 1
        elif last * INTEGRATION_STEP_S > now_s:
            last -= 1
        while self._step < last:
            self._step += 1
            self._now_s = self._step * INTEGRATION_STEP_S
            self._supervise(self._now_s)
            self._integrate(INTEGRATION_STEP_S)

    def _supervise(self, now_s: float) -> None:
        self._startup_step(now_s)
        outage = self.in_gps_outage(now_s)
        if outage != self._in_outage:
            self._in_outage = outage
            self.say(Severity.CRITICAL if outage else Severity.INFO,
                     "GPS lost" if outage else "GPS regained")
            self.event(now_s, "gps lost" if outage else "gps regained")
            if outage and self.armed and self.in_air() and self.guidance is not Guidance.LAND:
                self.failsafe(now_s, "land", "no global position")
        if not self.armed:
            self._prearm_report(now_s)
            return
        if self.rules.supervise(self, now_s):
            return
        self._check_fence(now_s)
        self._check_battery(now_s)
        self._check_landed(now_s)

    def _startup_step(self, now_s: float) -> None:
        """What the start-up says at ``now_s``, and the origin's news once it is set."""
        texts = self.startup.texts
        while self._next_startup_text < len(texts) and texts[self._next_startup_text].at_s <= now_s:
            t = texts[self._next_startup_text]
            self._next_startup_text += 1
            elevation = f"{self.home_geodetic().alt_amsl_m:.0f}"
            self.say(t.severity, t.text.replace("{field_elevation_m}", elevation))
        if not self._origin_was_set and self.origin_ok(now_s):
            self._origin_was_set = True
            self._origin_news = True
            self.event(now_s, "origin set")

    def _prearm_report(self, now_s: float) -> None:
        """ArduPilot: the failing pre-arm checks again, every PREARM_REPORT_PERIOD_S."""
        due = self._next_prearm_report_s
        if due is None or now_s < due:
            return
        self._next_prearm_report_s = due + PREARM_REPORT_PERIOD_S
        refusal = self.rules.prearm_refusal(self, now_s)
        if refusal is not None:
            for text in self.rules.prearm_report(refusal):
                self.say(Severity.CRITICAL, text)

    def _check_fence(self, now_s: float) -> None:
        enabled, radius, height, action = self.rules.fence(self.params)
        if not enabled or not self.in_air():
            self._fence_breached = False
            return
        s = self.state
        dist_m = math.hypot(s.north_m - self.home_ned[0], s.east_m - self.home_ned[1])
        breached = (radius > 0.0 and dist_m > radius) or (height > 0.0 and -s.down_m > height)
        if breached and not self._fence_breached:
            self._fence_breached = True
            if action and self.guidance not in (Guidance.RTL, Guidance.LAND):
                self.failsafe(now_s, action, "geofence breached")
            else:
                self.say(Severity.CRITICAL, "Geofence breached")
        elif not breached:
            self._fence_breached = False

    def _check_battery(self, now_s: float) -> None:
        if self.battery_pct <= 15.0 and not self._battery_warned:
            self._battery_warned = True
            self.say(Severity.WARNING, "Low battery level")
        if self.battery_pct <= 0.0 and self.in_air() and self.guidance is not Guidance.LAND:
            self.failsafe(now_s, "land", "battery empty")

    def _check_landed(self, now_s: float) -> None:
        on_ground = -self.state.down_m <= LANDED_ALT_M and self.state.vd_m_s >= -0.05
        if self.landed_state is LandedState.TAKEOFF:
            self.took_off = True
            return
        touched_down = self.in_air() and on_ground and (
            self.guidance in (Guidance.LAND, Guidance.RTL, Guidance.SINK)
            or (self.state.vd_m_s >= 0.0 and self._descending_cmd())
        )
        if not touched_down:
            self._touchdown_s = None
        elif self._touchdown_s is None:
            self._touchdown_s = now_s
            self.event(now_s, "touchdown")
        if self._touchdown_s is not None and now_s - self._touchdown_s >= self.rules.land_detect_s:
            # The land detector has seen it long enough.
            self.landed_state = LandedState.ON_GROUND
            self.landed_since_s = now_s
            self._touchdown_s = None
            self.event(now_s, "landed")
        elif not self.in_air() and not on_ground:
            self.landed_state = LandedState.IN_AIR
            self.landed_since_s = None
            self.took_off = True
        if self.in_air():
            landing = self.guidance is Guidance.LAND or (
                self.guidance is Guidance.RTL and self._rtl_phase == "land")
            self.landed_state = LandedState.LANDING if landing else LandedState.IN_AIR
        if self.landed_state is LandedState.ON_GROUND and self.landed_since_s is not None:
            after_landing, delay = self.rules.landed_disarm(self)
            # The rules say whether a climb setpoint keeps a landed vehicle armed.
            if delay > 0.0 and now_s - self.landed_since_s >= delay and self.guidance not in (
                Guidance.TAKEOFF,
            ) and not (self.rules.climb_setpoint_keeps_armed and self._climb_commanded()):
                self.disarm_now(now_s, "auto disarm" if not after_landing else "landing")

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
        if (self.rules.grounded_while_landed and self.landed_state is LandedState.ON_GROUND
                and g in (Guidance.TAKEOFF, Guidance.TRACK)):
            return 0.0, 0.0, 0.0, 0.0
        if g is Guidance.HOLD:
            target = self.hold_ned
        elif g is Guidance.TAKEOFF:
            target = (self.hold_ned[0], self.hold_ned[1], -self.takeoff_alt_m)
        elif g is Guidance.LAND:
            target = (self.hold_ned[0], self.hold_ned[1], s.down_m)
            vd_override = self.rules.land_speed_m_s(self.params, -s.down_m)
        elif g is Guidance.SINK:
            target = (self.hold_ned[0], self.hold_ned[1], s.down_m)
            vd_override = self.rules.sink_speed_m_s(self)
        elif g is Guidance.RTL:
            rtl_alt = self.rules.rtl_altitude_m(self.params)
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
        accel_h = min(lim.max_accel_h_m_s2, self.rules.horizontal_accel_m_s2(self.params))
        speed_h = _approach_speed(dist_h, lim.position_gain_1_s, accel_h)
        vn = en / dist_h * speed_h if dist_h > 1e-9 else 0.0
        ve = ee / dist_h * speed_h if dist_h > 1e-9 else 0.0
        vn, ve = _limit_norm(vn + ff[0], ve + ff[1], lim.max_speed_h_m_s)
        vc = self.rules.vertical_control(self, self._now_s)
        if vd_override is not None:
            vd = vd_override
        else:
            brake = vc.accel_down_m_s2 if ed < 0.0 else vc.accel_up_m_s2
            vd = math.copysign(
                _vertical_approach_speed(abs(ed), vc.gain_1_s, min(brake, lim.max_accel_v_m_s2)),
                ed) + ff[2]
        self.climb_wanted = vd < -0.1
        vd = min(max(vd, -min(lim.max_climb_m_s, vc.up_m_s)),
                 min(lim.max_descent_m_s, vc.down_m_s))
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
        vc = self.rules.vertical_control(self, self._now_s)
        # Accelerating upwards (vd falling) is limited by the up acceleration, downwards by
        # the down one.
        up_m_s2 = min(lim.max_accel_v_m_s2, vc.accel_up_m_s2)
        down_m_s2 = min(lim.max_accel_v_m_s2, vc.accel_down_m_s2)
        ad = max(-up_m_s2, min(down_m_s2, (vd_cmd - s.vd_m_s) / dt))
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
            self.event(self._now_s, "takeoff complete")
            self.hold_ned = (north, east, -self.takeoff_alt_m)
            if self.rules.mode_after_takeoff is not None:
                self.mode = self.rules.mode_after_takeoff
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
    "ARDUPILOT_SPOOL_UP_S",
    "DEFAULT_ORIGIN",
    "FORCE_ARM_MAGIC",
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
    "px4_mode",
]
