"""``companion doctor``: a preflight check of one vehicle link, before a crew trusts it with a
mission. It connects, listens for ``window_s`` and prints a pass/fail table; exit 0 when
nothing failed, 1 otherwise (2: a bad argument or mission).

    companion doctor --connect URL [--mission FILE --drone ID] [--perception sensors|URL]
                     [--team URL] [--fire FILE] [--signing-key FILE] [--window-s S]

Checks (each row: pass, warn or fail, and why):

* ``heartbeat``: an autopilot HEARTBEAT, at 1 Hz or so: no gap of half the companion's
  ``link_timeout_s`` or more during the window (the companion would call such a link lost).
* ``autopilot``: AUTOPILOT_VERSION (MAV_CMD_REQUEST_MESSAGE): the firmware and its version
  (``flight_sw_version``: major, minor, patch, release type, as PX4 and ArduPilot encode it).
* ``offboard`` / ``guided``: the autopilot's own rule for a companion that goes quiet. PX4:
  COM_OF_LOSS_T between three setpoint periods (stream jitter must not trip it) and
  ``link_timeout_s`` (a dead companion must not leave the vehicle waiting longer than the
  companion itself would); COM_OBL_RC_ACT 3 Return, 4 Land or 5 Hold (0..2 are pilot modes:
  with nobody on the sticks the vehicle sinks; 6 Terminate and 7 Disarm drop it).
  ArduPilot: GUID_TIMEOUT at least three setpoint periods and at most ``link_timeout_s``.
* ``fence``: the autopilot's geofence (PX4 GF_ACTION, GF_MAX_HOR_DIST, GF_MAX_VER_DIST;
  ArduPilot FENCE_ENABLE, FENCE_TYPE, FENCE_ALT_MAX, FENCE_RADIUS), read with
  PARAM_REQUEST_READ: no fence is a warning (the companion's own geofence is then the only
  one); a fence tighter than the mission's (with ``--mission``) fails: the vehicle would
  breach it on the mission's legs.
* ``origin``: the local origin (GPS_GLOBAL_ORIGIN, else HOME_POSITION), which every setpoint
  and every perception point is relative to; with a geodetic mission, more than 5 km from
  its ``[frame] origin`` is a warning (the wrong mission file, or the wrong place).
* ``stream LOCAL_POSITION_NED`` / ``stream GLOBAL_POSITION_INT``: asked for at the rates
  bring-up asks for (SET_MESSAGE_INTERVAL: ArduPilot streams nothing unasked) and measured:
  at least half the rate.
* ``signing``: with ``--signing-key``, the vehicle's frames are signed and verify; without,
  a vehicle that signs fails (the companion would drop its frames), an unsigned link warns.
* ``perception ...``: each source given: the obstacle sensor's OBSTACLE_DISTANCE /
  DISTANCE_SENSOR (valid readings, by `companion.sources.obstacles`), the fire perimeter file
  (parsed as the source parses it), the team (every other drone of the mission heard), ADS-B
  (aircraft heard), the datagram feed (a valid datagram within the window).

The core (`Doctor`) is sans-I/O, as the companion's: ``receive(msg, now_s)``,
``poll(now_s) -> messages``, ``next_deadline_s()``, ``done``, ``checks()``; it drives a
`companion.wire.link.Link` for the heartbeat, the commands and the vehicle's state.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
import struct
import sys
import time
from dataclasses import dataclass, field
from typing import Any

from pyproj import Geod

from companion.mission import Mission
from companion.perception import PerceptionFeed
from companion.sources.compose import SENSOR_STREAMS_HZ, SensorsConfig
from companion.sources.fire import FireSource
from companion.sources.obstacles import ObstacleSource
from companion.sources.peers import PeerSource
from companion.sources.pose import PoseHistory
from companion.wire.bringup import BringupConfig
from companion.wire.codec import Codec, Message, SigningConfig, dialect
from companion.wire.link import (
    MAV_COMP_ID_ONBOARD_COMPUTER,
    Autopilot,
    CommandFailed,
    Link,
    LinkConfig,
    VehicleDetected,
    message_interval_command,
    request_message_command,
)

PASS, WARN, FAIL = "pass", "warn", "fail"
WINDOW_S = 5.0
SETTLE_S = 1.0  # after the requests, before the rates are measured
PARAM_RETRY_S = 1.0
PARAM_ATTEMPTS = 3
VEHICLE_WAIT_S = 15.0
MIN_RATE_FRACTION = 0.5
ORIGIN_FAR_M = 5000.0  # a vehicle origin farther from a geodetic mission's origin: a warning
_GEOD = Geod(ellps="WGS84")
MSG_LOCAL = dialect.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_GLOBAL = dialect.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
STREAMS = {MSG_LOCAL: "LOCAL_POSITION_NED", MSG_GLOBAL: "GLOBAL_POSITION_INT"}
PX4_PARAMS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "GF_ACTION", "GF_MAX_HOR_DIST",
              "GF_MAX_VER_DIST")
ARDUPILOT_PARAMS = ("GUID_TIMEOUT", "FENCE_ENABLE", "FENCE_TYPE", "FENCE_ALT_MAX",
                    "FENCE_RADIUS")
PX4_OBL_ACTIONS = {0: "Position", 1: "Altitude", 2: "Manual", 3: "Return", 4: "Land",
                   5: "Hold", 6: "Terminate", 7: "Disarm"}
PX4_OBL_GOOD = frozenset({3, 4, 5})
FENCE_TYPE_ALT_MAX = 1  # ArduPilot FENCE_TYPE bits: 1 max altitude, 2 circle, 4 polygon
FENCE_TYPE_CIRCLE = 2
FIRMWARE_TYPES = {0: "dev", 64: "alpha", 128: "beta", 192: "rc", 255: "official"}


@dataclass(frozen=True, slots=True)
class Check:
    name: str
    status: str  # pass | warn | fail
    detail: str


@dataclass(frozen=True, slots=True)
class DoctorConfig:
    mission: Mission | None = None
    drone_id: str | None = None
    sensors: SensorsConfig | None = None
    datagram_url: str | None = None
    signing: bool = False  # a key was given (the codec verifies)
    window_s: float = WINDOW_S
    vehicle_wait_s: float = VEHICLE_WAIT_S


@dataclass
class _Param:
    name: str
    value: float | None = None
    attempts: int = 0
    next_s: float = 0.0


@dataclass
class _Rate:
    times: list[float] = field(default_factory=list)

    def hz(self, span_s: float) -> float:
        return len(self.times) / span_s if span_s > 0 else 0.0


class Doctor:
    def __init__(self, cfg: DoctorConfig) -> None:
        self.cfg = cfg
        m = cfg.mission
        drone = m.drone(cfg.drone_id) if m is not None and cfg.drone_id else None
        self.system_id = drone.system_id if drone else 1
        self.component_id = m.companion.component_id if m else MAV_COMP_ID_ONBOARD_COMPUTER
        self.link_timeout_s = m.companion.link_timeout_s if m else 3.0
        self.setpoint_rate_hz = m.companion.setpoint_rate_hz if m else 20.0
        self.link = Link(LinkConfig(own_system_id=self.system_id,
                                    own_component_id=self.component_id,
                                    vehicle_system_id=drone.system_id if drone else None,
                                    link_timeout_s=self.link_timeout_s))
        # The rates bring-up asks for: what the companion flies on (GLOBAL_POSITION_INT: what
        # the sensor sources add, for the yaw).
        asked = {**BringupConfig(altitude_m=m.altitude_m if m else 10.0).stream_rates_hz,
                 **SENSOR_STREAMS_HZ}
        self.rates_hz = {k: v for k, v in asked.items() if k in STREAMS}
        self.started_s: float | None = None
        self.detected_s: float | None = None
        self.window_start_s: float | None = None
        self.done = False
        self.version: Any = None
        self.heartbeats: list[float] = []
        self.streams = {k: _Rate() for k in STREAMS}
        self.refused: dict[int, str] = {}
        self.params: dict[str, _Param] = {}
        self.signed = 0
        self.unsigned = 0
        self._tokens: dict[int, int] = {}  # command token -> message id of its stream
        self.pose = PoseHistory()
        self.obstacles = ObstacleSource(own_system_id=self.system_id, pose=self.pose,
                                        required=False)
        self.obstacle_msgs = 0
        self.peers = (PeerSource.for_team([(d.id, d.system_id) for d in m.drones],
                                          self.system_id, math.inf, math.inf)
                      if m is not None else None)
        self.adsb: set[int] = set()
        self.feed = (PerceptionFeed(cfg.drone_id or "", math.inf)
                     if cfg.datagram_url and cfg.drone_id else None)
        self.datagrams = 0

    # ------------------------------------------------------------------ inputs
    def receive(self, msg: Message, now_s: float, team: bool = False) -> None:
        kind = msg.get_type()
        if self.peers is not None:
            self.peers.receive(msg, now_s)
        if kind == "ADSB_VEHICLE":
            self.adsb.add(int(msg.ICAO_address))
        if team:
            return
        ours = self.link.receive(msg, now_s)
        if not ours:
            return
        v = self.link.vehicle
        buf = msg.get_msgbuf()
        if buf and buf[0] == 0xFD:  # MAVLink 2: incompat flag 1 is "signed"
            if buf[2] & 0x01:
                self.signed += 1
            else:
                self.unsigned += 1
        in_window = self.window_start_s is not None and now_s >= self.window_start_s
        if kind == "HEARTBEAT" and msg.get_srcComponent() == v.component_id:
            self.heartbeats.append(now_s)
        elif kind == "AUTOPILOT_VERSION":
            self.version = msg
        elif kind == "PARAM_VALUE":
            self._on_param(msg)
        elif kind in ("OBSTACLE_DISTANCE", "DISTANCE_SENSOR"):
            self.obstacle_msgs += 1
        self.pose.receive(msg, now_s)
        self.obstacles.receive(msg, now_s)
        mid = msg.get_msgId()
        if in_window and mid in self.streams:
            self.streams[mid].times.append(now_s)

    def on_datagram(self, data: bytes, now_s: float) -> None:
        self.datagrams += 1
        if self.feed is not None:
            self.feed.receive(data, now_s)

    def _on_param(self, msg: Message) -> None:
        name = msg.param_id
        if isinstance(name, bytes):
            name = name.decode("ascii", "replace")
        name = name.split("\x00", 1)[0]
        p = self.params.get(name)
        if p is None:
            return
        value = float(msg.param_value)
        if (self.link.vehicle.autopilot is Autopilot.PX4
                and int(msg.param_type) != dialect.MAV_PARAM_TYPE_REAL32):
            # PX4 sends integer parameters bytewise in the float field.
            value = float(struct.unpack("<i", struct.pack("<f", value))[0])
        p.value = value

    # ------------------------------------------------------------------ time
    def poll(self, now_s: float) -> list[Message]:
        if self.started_s is None:
            self.started_s = now_s
        link = self.link
        link.planner_alive(now_s)
        out = list(link.poll(now_s))
        for ev in link.events():
            if isinstance(ev, VehicleDetected):
                self._detected(now_s)
            elif isinstance(ev, CommandFailed) and ev.token in self._tokens:
                self.refused[self._tokens[ev.token]] = ev.reason
        out += link.poll(now_s)
        v = link.vehicle
        for p in self.params.values():
            if p.value is None and p.attempts < PARAM_ATTEMPTS and now_s >= p.next_s:
                p.attempts += 1
                p.next_s = now_s + PARAM_RETRY_S
                out.append(dialect.MAVLink_param_request_read_message(
                    v.system_id or 0, v.component_id or 0, p.name.encode("ascii"), -1))
        beat = link.heartbeat(now_s)
        if beat is not None:
            out.append(beat)
        if self.detected_s is None:
            if now_s >= self.started_s + self.cfg.vehicle_wait_s:
                self.done = True
        elif self.window_start_s is not None and now_s >= self.window_start_s + self.cfg.window_s:
            self.done = True
        return out

    def _detected(self, now_s: float) -> None:
        self.detected_s = now_s
        self.window_start_s = now_s + SETTLE_S
        link = self.link
        link.send_command(request_message_command(dialect.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
                          now_s)
        for mid, rate in self.rates_hz.items():
            self._tokens[link.send_command(message_interval_command(mid, rate), now_s)] = mid
        link.send_command(request_message_command(dialect.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN),
                          now_s)
        link.send_command(request_message_command(dialect.MAVLINK_MSG_ID_HOME_POSITION),
                          now_s)
        names = (PX4_PARAMS if link.vehicle.autopilot is Autopilot.PX4 else
                 ARDUPILOT_PARAMS if link.vehicle.autopilot is Autopilot.ARDUPILOT else ())
        self.params = {n: _Param(n, next_s=now_s) for n in names}

    def next_deadline_s(self) -> float | None:
        if self.done or self.started_s is None:
            return None
        times = [t for t in (self.link.next_deadline_s(), self.link.next_heartbeat_s())
                 if t is not None]
        times += [p.next_s for p in self.params.values()
                  if p.value is None and p.attempts < PARAM_ATTEMPTS]
        if self.detected_s is None:
            times.append(self.started_s + self.cfg.vehicle_wait_s)
        elif self.window_start_s is not None:
            times.append(self.window_start_s + self.cfg.window_s)
        return min(times) if times else None

    # ------------------------------------------------------------------ verdicts
    def checks(self, now_s: float) -> list[Check]:
        v = self.link.vehicle
        if self.detected_s is None:
            return [Check("heartbeat", FAIL,
                          f"no autopilot HEARTBEAT within {self.cfg.vehicle_wait_s:g} s")]
        out = [self._heartbeat(now_s), self._autopilot()]
        if v.autopilot is Autopilot.PX4:
            out += self._px4_params()
        elif v.autopilot is Autopilot.ARDUPILOT:
            out += self._ardupilot_params()
        out.append(self._origin())
        span = now_s - (self.window_start_s or now_s)
        for mid, name in STREAMS.items():
            want = self.rates_hz[mid]
            got = self.streams[mid].hz(span)
            detail = f"{got:.1f} Hz measured, {want:g} Hz asked for"
            if mid in self.refused:
                detail += f" ({self.refused[mid]})"
            out.append(Check(f"stream {name}", PASS if got >= MIN_RATE_FRACTION * want
                             else FAIL, detail))
        out.append(self._signing())
        out += self._perception(now_s)
        return out

    def _heartbeat(self, now_s: float) -> Check:
        hb = [t for t in self.heartbeats if t >= (self.window_start_s or 0.0)]
        span = now_s - (self.window_start_s or now_s)
        gaps = [b - a for a, b in itertools.pairwise(hb)]
        if hb:
            gaps.append(now_s - hb[-1])
        worst = max(gaps, default=math.inf)
        hz = len(hb) / span if span > 0 else 0.0
        detail = f"{hz:.1f} Hz, longest gap {worst:.1f} s"
        ok = len(hb) >= 2 and worst < self.link_timeout_s / 2
        return Check("heartbeat", PASS if ok else FAIL,
                     detail if ok else f"{detail} (the companion calls the link lost after "
                     f"{self.link_timeout_s:g} s)")

    def _autopilot(self) -> Check:
        name = self.link.vehicle.autopilot.value
        m = self.version
        if m is None:
            return Check("autopilot", FAIL, f"{name}: no AUTOPILOT_VERSION answer")
        sw = int(m.flight_sw_version)
        kind = FIRMWARE_TYPES.get(sw & 0xFF, f"type {sw & 0xFF}")
        return Check("autopilot", PASS,
                     f"{name} {sw >> 24 & 0xFF}.{sw >> 16 & 0xFF}.{sw >> 8 & 0xFF} ({kind})")

    def _param(self, name: str) -> float | None:
        p = self.params.get(name)
        return None if p is None else p.value

    def _missing(self, name: str) -> Check:
        return Check(name, FAIL, f"no PARAM_VALUE after {PARAM_ATTEMPTS} PARAM_REQUEST_READ")

    def _timeout_check(self, label: str, name: str) -> Check:
        value = self._param(name)
        if value is None:
            return self._missing(f"{label} {name}")
        lo = 3.0 / self.setpoint_rate_hz
        ok = lo <= value <= self.link_timeout_s
        why = "" if ok else (f": outside {lo:g}..{self.link_timeout_s:g} s (three setpoint "
                             "periods .. the companion's link_timeout_s)")
        return Check(f"{label} {name}", PASS if ok else FAIL, f"{value:g} s{why}")

    def _px4_params(self) -> list[Check]:
        out = [self._timeout_check("offboard", "COM_OF_LOSS_T")]
        act = self._param("COM_OBL_RC_ACT")
        if act is None:
            out.append(self._missing("offboard COM_OBL_RC_ACT"))
        else:
            a = int(act)
            label = PX4_OBL_ACTIONS.get(a, str(a))
            why = "" if a in PX4_OBL_GOOD else (
                ": a pilot mode with nobody on the sticks sinks" if a in (0, 1, 2)
                else ": the vehicle falls")
            out.append(Check("offboard COM_OBL_RC_ACT", PASS if a in PX4_OBL_GOOD else FAIL,
                             f"{a} {label}{why}" + ("" if a in PX4_OBL_GOOD else
                                                    "; set 3 Return, 4 Land or 5 Hold")))
        action, hor, ver = (self._param(n) for n in PX4_PARAMS[2:])
        if action is None or hor is None or ver is None:
            out.append(Check("fence", FAIL, "GF_ACTION, GF_MAX_HOR_DIST or GF_MAX_VER_DIST "
                                            "not answered"))
        elif int(action) == 0 or (hor <= 0 and ver <= 0):
            out.append(Check("fence", WARN, "no autopilot geofence (GF_ACTION 0 or no limit): "
                                            "the companion's fence is the only one"))
        else:
            out.append(self._fence_against_mission(hor if hor > 0 else None,
                                                   ver if ver > 0 else None,
                                                   f"GF_ACTION {int(action)}, horizontal "
                                                   f"{hor:g} m, vertical {ver:g} m"))
        return out

    def _ardupilot_params(self) -> list[Check]:
        out = [self._timeout_check("guided", "GUID_TIMEOUT")]
        enable, ftype, alt, radius = (self._param(n) for n in ARDUPILOT_PARAMS[1:])
        if enable is None or ftype is None or alt is None or radius is None:
            out.append(Check("fence", FAIL, "FENCE_ENABLE, FENCE_TYPE, FENCE_ALT_MAX or "
                                            "FENCE_RADIUS not answered"))
        elif int(enable) == 0:
            out.append(Check("fence", WARN, "FENCE_ENABLE 0: the companion's fence is the "
                                            "only one"))
        else:
            t = int(ftype)
            out.append(self._fence_against_mission(
                radius if t & FENCE_TYPE_CIRCLE else None,
                alt if t & FENCE_TYPE_ALT_MAX else None,
                f"FENCE_TYPE {t}, radius {radius:g} m, altitude {alt:g} m"))
        return out

    def _fence_against_mission(self, radius_m: float | None, alt_m: float | None,
                               detail: str) -> Check:
        m = self.cfg.mission
        if m is None or self.cfg.drone_id is None:
            return Check("fence", PASS, f"{detail} (no mission to compare with)")
        start = m.drone(self.cfg.drone_id).start
        g = m.geofence
        corners = [(g.min_ne[0], g.min_ne[1]), (g.min_ne[0], g.max_ne[1]),
                   (g.max_ne[0], g.min_ne[1]), (g.max_ne[0], g.max_ne[1])]
        reach = max(math.dist(start, c) for c in corners)
        problems = []
        if radius_m is not None and radius_m < reach:
            problems.append(f"horizontal {radius_m:g} m < the mission fence's {reach:.0f} m "
                            "from home")
        if alt_m is not None and alt_m < m.altitude_m:
            problems.append(f"altitude {alt_m:g} m < the mission's {m.altitude_m:g} m")
        if problems:
            return Check("fence", FAIL, f"{detail}: tighter than the mission: "
                                        + "; ".join(problems))
        return Check("fence", PASS, f"{detail}, not tighter than the mission")

    def _origin(self) -> Check:
        v = self.link.vehicle
        o = v.origin or v.home
        if o is None:
            return Check("origin", FAIL, "no GPS_GLOBAL_ORIGIN or HOME_POSITION")
        what = "GPS_GLOBAL_ORIGIN" if v.origin is not None else "HOME_POSITION"
        detail = f"{what} {o.lat_deg:.7f}, {o.lon_deg:.7f}, {o.alt_amsl_m:.1f} m AMSL"
        m = self.cfg.mission
        if m is not None and m.origin is not None:
            # A geodetic mission flown from a vehicle booted far away: the wrong mission file,
            # or a GPS that is not where the crew is.
            far_m = float(_GEOD.inv(m.origin.lon_deg, m.origin.lat_deg, o.lon_deg,
                                    o.lat_deg)[2])
            if far_m > ORIGIN_FAR_M:
                return Check("origin", WARN, f"{detail}: {far_m / 1000:.1f} km from the "
                                             "mission's [frame] origin")
            detail += f", {far_m:.0f} m from the mission's origin"
        return Check("origin", PASS, detail)

    def _signing(self) -> Check:
        if self.cfg.signing:
            if self.unsigned and not self.signed:
                return Check("signing", FAIL, "key given, but the vehicle's frames are "
                                              "unsigned (signing not set up on the autopilot)")
            return Check("signing", PASS, f"{self.signed} signed frames verified")
        if self.signed:
            return Check("signing", FAIL, "the vehicle signs its frames: give --signing-key")
        return Check("signing", WARN, "unsigned link (no key given)")

    def _perception(self, now_s: float) -> list[Check]:
        cfg, out = self.cfg, []
        se = cfg.sensors
        if se is not None:
            required = cfg.mission is None or cfg.mission.sensors.obstacle_sensor
            o = self.obstacles
            bad = dict(o.rejected)
            if o.accepted:
                out.append(Check("perception obstacles", PASS,
                                 f"{o.accepted} valid readings" + (f", rejected {bad}"
                                                                   if bad else "")))
            else:
                why = (f"{self.obstacle_msgs} OBSTACLE_DISTANCE/DISTANCE_SENSOR, none valid "
                       f"{bad}" if self.obstacle_msgs else
                       "no OBSTACLE_DISTANCE or DISTANCE_SENSOR from the vehicle")
                out.append(Check("perception obstacles", FAIL if required else WARN, why))
            if se.fire_path is not None:
                fire = FireSource(path=se.fire_path)
                try:
                    fire.receive_file(se.fire_path.read_bytes(), now_s)
                except OSError as exc:
                    out.append(Check("perception fire", FAIL, f"{se.fire_path.name}: "
                                                              f"{exc.strerror or exc}"))
                else:
                    ev = fire.events()
                    ok = fire.rings_geo is not None
                    out.append(Check("perception fire", PASS if ok else FAIL,
                                     f"{se.fire_path.name}: {ev[-1].detail}" if ev else ""))
            if self.peers is not None:
                heard = [p.drone_id for p in self.peers.peers.values() if p.present]
                silent = [p.drone_id for p in self.peers.peers.values() if not p.present]
                where = se.team_url or "the vehicle link"
                if silent:
                    out.append(Check("perception team", WARN,
                                     f"on {where}: heard {heard or 'none'}, not {silent}"))
                else:
                    out.append(Check("perception team", PASS, f"on {where}: heard {heard}"))
            out.append(Check("perception adsb", PASS,
                             f"{len(self.adsb)} aircraft heard" if self.adsb else
                             "no traffic heard (a receiver reports traffic only)"))
        if cfg.datagram_url is not None:
            f = self.feed
            if f is not None and f.accepted:
                out.append(Check("perception datagram", PASS, f"{f.accepted} valid datagrams"))
            elif self.datagrams:
                rej = dict(f.rejected) if f is not None else {}
                out.append(Check("perception datagram", FAIL,
                                 f"{self.datagrams} datagrams, none valid {rej}"))
            else:
                out.append(Check("perception datagram", WARN,
                                 f"no datagram on {cfg.datagram_url} within the window"))
        return out


def table(checks: list[Check]) -> str:
    width = max(len(c.name) for c in checks)
    return "\n".join(f"{c.name:<{width}}  {c.status.upper():<4}  {c.detail}" for c in checks)


async def run_doctor(connect: str, cfg: DoctorConfig, signing_key: bytes | None = None,
                     out: Any = None) -> int:
    """Connect, run the checks, print the table; 0 when none failed, 1 otherwise."""
    from companion.sources.team import TeamLink
    from companion.transport import open_transport
    from companion.wire.codec import signing_timestamp_10us

    out = out or sys.stdout
    doc = Doctor(cfg)
    signing = (None if signing_key is None else
               SigningConfig(signing_key, initial_timestamp_10us=signing_timestamp_10us(
                   time.time())))
    codec = Codec(doc.system_id, doc.component_id, signing=signing)
    wake = asyncio.Event()
    clock = time.monotonic

    def on_data(data: bytes) -> None:
        now = clock()
        for msg in codec.feed(data):
            doc.receive(msg, now)
        wake.set()

    transport = open_transport(connect, on_data)
    extra: list[Any] = []
    se = cfg.sensors
    if se is not None and se.team_url is not None and se.team_url != connect:
        extra.append(TeamLink(se.team_url, doc.system_id, doc.component_id,
                              lambda msg: doc.receive(msg, clock(), team=True)))
    if cfg.datagram_url is not None:
        extra.append(open_transport(cfg.datagram_url, lambda d: doc.on_datagram(d, clock())))
    tasks = [asyncio.create_task(t.run()) for t in (transport, *extra)]
    try:
        while not doc.done:
            now = clock()
            for msg in doc.poll(now):
                transport.write(codec.encode(msg))
            if doc.done:
                break
            d = doc.next_deadline_s()
            wake.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(None if d is None else max(0.001, d - clock())):
                    await wake.wait()
            for t in tasks:
                if t.done() and t.exception() is not None:
                    raise t.exception()  # type: ignore[misc]
    finally:
        for closing in (transport, *extra):
            closing.close()
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
    checks = doc.checks(clock())
    print(table(checks), file=out)
    failed = [c.name for c in checks if c.status == FAIL]
    warned = sum(1 for c in checks if c.status == WARN)
    print(f"{len(checks) - len(failed) - warned} passed, {warned} warnings, {len(failed)} "
          "failed" + (f": {', '.join(failed)}" if failed else ""), file=out)
    return 1 if failed else 0


__all__ = ["Check", "Doctor", "DoctorConfig", "run_doctor", "table"]

