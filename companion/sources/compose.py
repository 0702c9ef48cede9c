"""The sensor sources composed into one observation: the schema-1 datagram the datagram feed
carries (docs/perception.md), so that the planner, the staleness rule, the holds, the mission
log and the replay see exactly what they see in datagram mode.

    sp = SensorPerception(mission, drone_id, fire_path=..., datagram=False)
    sp.receive(msg, now_s, team=False)   every decoded MAVLink message of the vehicle link,
                                         and of the team link (team=True)
    sp.on_datagram(data, now_s)          --perception udpin:... as well: one input datagram
    sp.poll(now_s) -> bytes | None       at its deadline, the composed datagram, or None
    sp.next_deadline_s(); sp.events()

Every ``1 / observation_rate_hz`` the sources are composed, if every source that can be
stale is fresh: the obstacle sensor (``obstacle_sensor``), the fire perimeter (with
``--fire``), the input datagram (with ``--perception udpin:...``), the vehicle's frame. If
one is not, nothing is sent: the observation grows stale on the flight's own rule
(``stale_after_s`` since the last one) and the drone holds, exactly as when datagrams stop.

What goes in: ``obstacles``: the range sensors' points, the ADS-B aircraft (with their ring)
and the input datagram's obstacles, those within the mission's perception range of the
vehicle (everything in case I) and inside the mission area (an aircraft 2 km away is real,
but not an obstacle of this mission's planner); ``drones``: the peers in view with their
``drone_ids`` (the input datagram's drones when no peer source was given); ``front``: the
perimeter file's rings while it has a good one, else the input datagram's; ``sigma_m``: the
largest of the range sensors' known sigmas and the input datagram's, when any is known.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.frames import GeoPoint, LocalFrame
from companion.mission import Mission
from companion.perception import (
    Area,
    Percept,
    PerceptionFeed,
    Rejection,
    datagram,
    front_json,
)
from companion.sources import SourceEvent
from companion.sources.adsb import AdsbSource
from companion.sources.fire import FireSource
from companion.sources.obstacles import ObstacleSource, fit_discs
from companion.sources.peers import PeerSource
from companion.sources.pose import PoseHistory
from companion.wire.codec import dialect

#: What the sources read of the vehicle link (and of the team link, when it is the same):
#: decoded besides what the link itself reads (``companion.wire.link.HANDLED_MESSAGE_IDS``).
SENSOR_MESSAGES = frozenset({
    "LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT", "OBSTACLE_DISTANCE",
    "DISTANCE_SENSOR", "ADSB_VEHICLE", "HEARTBEAT",
})
#: The streams the sources need besides bring-up's (message id -> Hz): GLOBAL_POSITION_INT
#: for the yaw (``hdg``; ATTITUDE is off after bring-up) at the rate ``pose.PoseHistory``
#: interpolates it over.
SENSOR_STREAMS_HZ = {dialect.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0}


#: How the planner tracks what the sensors report: each scan's errors (range noise, the fit
#: of a disc to its returns, the viewpoint) are drawn anew, so ``per_step`` (an estimate that
#: averages them out, a gate of the fit's sigma), whatever the mission's ``[noise] model``
#: says the simulated world draws. The decisions log's start record names the model flown
#: (``noise_model``), which ``tools.replay`` honours (``with_noise_model``).
SENSOR_NOISE_MODEL = "per_step"


def with_noise_model(mission: Mission, model: str) -> Mission:
    """The mission as flown with the planner's noise model ``model``."""
    if model == mission.noise.model:
        return mission
    return dataclasses.replace(mission, noise=dataclasses.replace(mission.noise, model=model))


def as_flown_on_sensors(mission: Mission) -> Mission:
    """The mission the planner flies with ``--perception sensors`` (``SENSOR_NOISE_MODEL``)."""
    return with_noise_model(mission, SENSOR_NOISE_MODEL)


@dataclass(frozen=True, slots=True)
class SensorsConfig:
    """What `companion run` was given: the team link (None: the vehicle link only), the
    perimeter file, and whether datagrams come too."""

    team_url: str | None = None
    fire_path: Path | None = None
    datagram: bool = False


class SensorPerception:
    def __init__(self, mission: Mission, drone_id: str, config: SensorsConfig,
                 origin: Callable[[], GeoPoint | None] = lambda: None,
                 area: Callable[[], Area | None] = lambda: None) -> None:
        se = mission.sensors
        self.mission = mission
        self.drone_id = drone_id
        self.config = config
        self.system_id = mission.drone(drone_id).system_id
        self.period_s = 1.0 / se.observation_rate_hz
        self.range_m = mission.perception_range_m()
        self._origin, self._area = origin, area
        self.frame: LocalFrame | None = None
        self.pose = PoseHistory(stale_s=se.pose_stale_s)
        self.obstacles = ObstacleSource(own_system_id=self.system_id, pose=self.pose,
                                        memory_s=se.obstacle_memory_s,
                                        stale_s=se.obstacle_stale_s,
                                        required=se.obstacle_sensor)
        self.peers = PeerSource.for_team([(d.id, d.system_id) for d in mission.drones],
                                         self.system_id, se.peer_stale_s,
                                         se.peer_max_speed_m_s)
        self.adsb = AdsbSource(own_system_id=self.system_id, clearance_m=se.adsb_clearance_m,
                               horizontal_m=se.adsb_horizontal_m,
                               vertical_m=se.adsb_vertical_m, stale_s=se.adsb_stale_s,
                               obstacle_clearance_m=mission.obstacles.clearance_m)
        self.fire = (None if config.fire_path is None else
                     FireSource(path=config.fire_path, check_s=se.fire_check_s,
                                stale_s=se.fire_stale_s))
        self.feed = (PerceptionFeed(drone_id, mission.companion.stale_after_s)
                     if config.datagram else None)
        self.seq = 0
        self.composed = 0
        self.withheld = 0
        self.stale_reasons: tuple[str, ...] = ()
        self._next_s: float | None = None
        self._events: list[SourceEvent] = []
        self._front_cache: tuple[Any, str] | None = None

    # ------------------------------------------------------------------ inputs
    def receive(self, msg: Any, now_s: float, team: bool = False) -> None:
        kind = msg.get_type()
        own = msg.get_srcSystem() == self.system_id
        if own and not team:
            self.pose.receive(msg, now_s)
            self.obstacles.receive(msg, now_s)
        if kind == "ADSB_VEHICLE" and not (own or team):
            return  # traffic from the vehicle link comes from our autopilot's receiver
        self.adsb.receive(msg, now_s)
        self.peers.receive(msg, now_s)

    def on_datagram(self, data: bytes, now_s: float) -> Percept | Rejection:
        assert self.feed is not None, "no datagram source configured"
        return self.feed.receive(data, now_s)

    # ------------------------------------------------------------------ time
    def _sources(self) -> list[Any]:
        return [s for s in (self.obstacles, self.peers, self.adsb, self.fire) if s is not None]

    def poll(self, now_s: float) -> bytes | None:
        if self.frame is None:
            origin = self._origin()
            if origin is not None:
                self.frame = LocalFrame(origin)
                for s in (self.peers, self.adsb, self.fire):
                    if s is not None:
                        s.set_frame(self.frame)
        for s in self._sources():
            s.poll(now_s)
            self._events += s.events()
        if self._next_s is None:
            self._next_s = now_s
        if now_s < self._next_s:
            return None
        # The next one a period after this one's deadline (no drift), or after now if late.
        self._next_s = max(self._next_s + self.period_s, now_s)
        if self._next_s == now_s:
            self._next_s = now_s + self.period_s
        reasons = self._stale(now_s)
        if reasons != self.stale_reasons:
            if reasons:
                self._events.append(SourceEvent(now_s, "sensors", "stale", "; ".join(reasons),
                                                notify=True))
            else:
                self._events.append(SourceEvent(now_s, "sensors", "fresh",
                                                "all sources fresh", notify=True))
            self.stale_reasons = reasons
        if reasons:
            self.withheld += 1
            return None
        return self.compose(now_s)

    def _stale(self, now_s: float) -> tuple[str, ...]:
        out = []
        if self.frame is None:
            out.append("no vehicle origin yet")
        if not self.obstacles.fresh(now_s):
            out.append(self.obstacles.why_stale())
        elif self.obstacles.required and self.pose.newest(now_s) is None:
            out.append("no fresh vehicle position")
        fire_ok = self.fire is not None and self.fire.fresh(now_s)
        if self.fire is not None and not fire_ok and self.feed is None:
            out.append(self.fire.why_stale())
        if self.feed is not None and not self.feed.fresh(now_s):
            out.append("input datagram stale")
        return tuple(out)

    def compose(self, now_s: float) -> bytes | None:
        """The observation now, encoded (None: no front from any source)."""
        # One point per obstacle, at its fitted centre, and the fits' sigma (fit_discs).
        _, sigma = self.obstacles.current(now_s)
        pts, fit_sigmas = fit_discs(self.obstacles.returns(now_s),
                                    self.mission.obstacles.collision_radius_m)
        if len(fit_sigmas):
            worst = float(fit_sigmas.max())
            sigma = worst if sigma is None else max(sigma, worst)
        parts = [pts, self.adsb.current(now_s)]
        drones, ids = self.peers.current(now_s)
        drone_ids: tuple[int, ...] | None = ids
        front: Any = [] if self.fire is None else self.fire.current(now_s)
        latest = self.feed.latest if self.feed is not None else None
        if latest is not None:
            parts.append(latest.obstacles)
            if self.config.team_url is None and not len(drones):
                drones, drone_ids = latest.drones, latest.drone_ids
            if not front:
                front = latest.rings
            if latest.sigma_m is not None:
                sigma = latest.sigma_m if sigma is None else max(sigma, latest.sigma_m)
        if not front:
            return None
        obstacles = np.concatenate(parts)
        obstacles = self._keep(obstacles, now_s)
        self.seq += 1
        self.composed += 1
        return datagram(self.drone_id, self.seq, now_s, obstacles, drones, front,
                        sigma_m=sigma, drone_ids=drone_ids if len(drones) else None,
                        front_encoded=self._front_json(front))

    def _front_json(self, front: Any) -> str:
        """The front's JSON, encoded again only when the front changed (a perimeter file
        changes every few minutes; the observation goes out at 10 Hz)."""
        if self._front_cache is None or self._front_cache[0] is not front:
            self._front_cache = (front, front_json(front))
        return self._front_cache[1]

    def _keep(self, pts: Any, now_s: float) -> Any:
        """The points within perception range of the vehicle and inside the mission area."""
        if not len(pts):
            return pts
        keep = np.ones(len(pts), dtype=bool)
        here = self.pose.newest(now_s)
        if here is not None and math.isfinite(self.range_m):
            keep &= np.hypot(pts[:, 0] - here.north_m, pts[:, 1] - here.east_m) <= self.range_m
        area = self._area()
        if area is not None:
            keep &= np.all((pts >= np.asarray(area.min_ne)) & (pts <= np.asarray(area.max_ne)),
                           axis=1)
        return pts[keep]

    def next_deadline_s(self) -> float | None:
        times = [t for t in (s.next_deadline_s() for s in self._sources()) if t is not None]
        if self._next_s is not None:
            times.append(self._next_s)
        return min(times) if times else None

    def events(self) -> list[SourceEvent]:
        out, self._events = self._events, []
        return out

    def counters(self) -> dict[str, Any]:
        out: dict[str, Any] = {s.name: s.counters() for s in self._sources()}
        out["composed"] = self.composed
        out["withheld"] = self.withheld
        if self.feed is not None:
            out["datagram"] = {"accepted": self.feed.accepted,
                               "rejected": dict(self.feed.rejected)}
        return out


__all__ = ["SENSOR_NOISE_MODEL", "SensorPerception", "SensorsConfig", "as_flown_on_sensors",
           "with_noise_model"]
