"""An ADS-B aircraft crossing the mission area: the track and its ADSB_VEHICLE messages.

Sans-I/O. ``AdsbTrack(spec, frame)`` flies ``[world.adsb]`` (``companion.mission.Adsb``) in a
straight line at constant speed and climb from ``start`` at ``start_s``; ``poll(now_s)``
returns the ADSB_VEHICLE due (``RATE_HZ``, about what a receiver hears of an aircraft's
position squitters), None before ``start_s`` or once the aircraft is beyond
``RECEPTION_RANGE_M`` of the mission origin. The world sends it on every vehicle link, as a
real autopilot forwards what its ADS-B receiver hears (PX4 and ArduPilot both stream
ADSB_VEHICLE to their MAVLink peers).
"""

from __future__ import annotations

import math
from typing import Any

from companion.frames import LocalFrame, PositionNed
from companion.mission import Adsb
from sim_vehicle import messages
from sim_vehicle.sensors import next_due_s

RATE_HZ = 2.0
RECEPTION_RANGE_M = 20_000.0  # a receiver at low altitude hears aircraft tens of km away


class AdsbTrack:
    def __init__(self, spec: Adsb, frame: LocalFrame) -> None:
        self.spec = spec
        self.frame = frame
        self.period_s = 1.0 / RATE_HZ
        self.next_s = spec.start_s
        self.sent = 0

    def position_ned(self, now_s: float) -> PositionNed:
        """Where the aircraft is at ``now_s`` (it flies the same line before ``start_s``)."""
        s = self.spec
        t = now_s - s.start_s
        h = math.radians(s.heading_deg)
        return PositionNed(s.start[0] + s.speed_m_s * t * math.cos(h),
                           s.start[1] + s.speed_m_s * t * math.sin(h),
                           -(s.altitude_m + s.climb_m_s * t))

    def heard(self, now_s: float) -> bool:
        p = self.position_ned(now_s)
        return now_s >= self.spec.start_s and math.hypot(p.north_m, p.east_m) <= RECEPTION_RANGE_M

    def next_deadline_s(self) -> float:
        return self.next_s

    def poll(self, now_s: float) -> Any:
        if now_s < self.next_s:
            return None
        self.next_s = next_due_s(self.next_s, self.period_s, now_s)
        if not self.heard(now_s):
            return None
        s = self.spec
        geo = self.frame.to_geo(self.position_ned(now_s))
        self.sent += 1
        return messages.adsb_vehicle(s.icao_address, geo.lat_deg, geo.lon_deg, geo.alt_amsl_m,
                                     s.heading_deg, s.speed_m_s, s.climb_m_s, s.callsign,
                                     s.squawk)
