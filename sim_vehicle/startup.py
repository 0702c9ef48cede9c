"""A freshly booted autopilot's start-up: when its estimator has what, and what it says meanwhile.

A real autopilot's first HEARTBEAT goes out long before it can fly: the estimator aligns, the
GPS is found and must be healthy for a while, the EKF sets its origin (home), then fuses GPS,
and only then do the pre-arm checks pass. Until each milestone the vehicle lacks what depends
on it, as the real one does:

``gps_s``       a GPS fix (GPS_RAW_INT fix type 3 from here on; no fix before)
``origin_s``    the EKF origin is set: GPS_GLOBAL_ORIGIN exists, GLOBAL_POSITION_INT has a
                position (ArduPilot sets home with it and announces both on every link at
                this moment, as ``AP_AHRS``/``GCS::send_home_all`` do)
``home_s``      home is set: HOME_POSITION exists (PX4's Commander sets it once the global
                position is good enough for the pre-flight checks)
``position_s``  the estimator has a position: LOCAL_POSITION_NED is sent (ArduPilot's
                ``send_local_position`` needs ``get_relative_position_NED_origin``, which EKF3
                answers only once it fuses GPS; PX4's stream needs ``xy_valid``), and OFFBOARD
                / GUIDED targets can be flown
``armable_s``   the pre-arm checks pass; before, arming is refused with the texts of
                ``arming_texts`` (ArduPilot) or silently (PX4: events protocol, no STATUSTEXT)

Each timeline is in seconds since boot; ``scaled(startup_s)`` stretches or squeezes one so that
``armable_s == startup_s`` (the real timing by default, a short one for quick tests), and
``READY`` (``startup_s = 0``) is a vehicle booted long ago: everything at once, nothing said.

ArduPilot: ArduCopter SITL 4.7.0-dev from a fresh boot, measured for issue #10
(tests/conformance/real_ardupilot.json, ``all_statustext``): the texts and their times are the
real ones, "Field Elevation Set" carries the vehicle's own home altitude; the periodic
"PreArm:" report (AP_Arming's PREARM_DISPLAY_PERIOD, 30 s) came first at 27.2 s.

PX4: the real SITL runner only saw a PX4 already past its estimator start (LOCAL_POSITION_NED
at full rate from the first second, the pre-flight checks passing 2.8 s later: HEARTBEAT
system_status UNINIT -> STANDBY). The position milestone here is EKF2's GPS hold-off
(``_min_gps_health_time_us``, 10 s of healthy GPS before it is fused) after a 1 s GPS start;
the checks pass, and home is set, 3 s after, as measured. PX4 says nothing on the way
(events protocol).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from sim_vehicle.model import Severity

# AP_Arming: while disarmed and failing, the pre-arm failures are reported every 30 s.
PREARM_REPORT_PERIOD_S = 30.0


@dataclass(frozen=True, slots=True)
class StartupText:
    at_s: float
    severity: Severity
    text: str  # "{field_elevation_m}" is replaced by the vehicle's home altitude


@dataclass(frozen=True, slots=True)
class StartupTimeline:
    gps_s: float
    origin_s: float
    home_s: float
    position_s: float
    armable_s: float
    texts: tuple[StartupText, ...] = ()
    #: The first periodic pre-arm report (None: the autopilot sends none).
    prearm_report_s: float | None = None

    def scaled(self, startup_s: float) -> StartupTimeline:
        """The same start-up, every milestone scaled so that ``armable_s`` is ``startup_s``;
        0: ready at boot, and silent (a vehicle booted long ago says nothing now)."""
        if startup_s < 0.0:
            raise ValueError("startup_s must be >= 0")
        if startup_s == 0.0:
            return READY
        k = startup_s / self.armable_s
        return replace(
            self, gps_s=self.gps_s * k, origin_s=self.origin_s * k, home_s=self.home_s * k,
            position_s=self.position_s * k, armable_s=startup_s,
            texts=tuple(replace(t, at_s=t.at_s * k) for t in self.texts),
            prearm_report_s=None if self.prearm_report_s is None else self.prearm_report_s * k)


READY = StartupTimeline(gps_s=0.0, origin_s=0.0, home_s=0.0, position_s=0.0, armable_s=0.0)

_INFO = Severity.INFO

ARDUPILOT_STARTUP = StartupTimeline(
    gps_s=6.5,
    origin_s=16.7,
    home_s=16.7,
    position_s=38.3,
    armable_s=38.8,
    texts=(
        StartupText(1.15, _INFO, "EKF3 IMU0 initialised"),
        StartupText(1.15, _INFO, "EKF3 IMU1 initialised"),
        StartupText(1.15, _INFO, "AHRS: EKF3 active"),
        StartupText(2.5, _INFO, "EKF3 IMU0 tilt alignment complete"),
        StartupText(2.5, _INFO, "EKF3 IMU1 tilt alignment complete"),
        StartupText(2.6, _INFO, "EKF3 IMU0 MAG0 initial yaw alignment complete"),
        StartupText(2.6, _INFO, "EKF3 IMU1 MAG0 initial yaw alignment complete"),
        StartupText(6.5, _INFO, "GPS 1: probing for u-blox at 230400 baud"),
        StartupText(6.5, _INFO, "GPS 1: detected u-blox"),
        StartupText(16.7, _INFO, "EKF3 IMU0 origin set"),
        StartupText(16.75, _INFO, "Field Elevation Set: {field_elevation_m}m"),
        StartupText(16.9, _INFO, "EKF3 IMU1 origin set"),
        StartupText(38.3, _INFO, "EKF3 IMU0 is using GPS"),
        StartupText(38.3, _INFO, "EKF3 IMU1 is using GPS"),
    ),
    prearm_report_s=27.2,
)

PX4_STARTUP = StartupTimeline(gps_s=1.0, origin_s=11.0, home_s=14.0, position_s=11.0,
                              armable_s=14.0)


__all__ = [
    "ARDUPILOT_STARTUP",
    "PREARM_REPORT_PERIOD_S",
    "PX4_STARTUP",
    "READY",
    "StartupText",
    "StartupTimeline",
]
