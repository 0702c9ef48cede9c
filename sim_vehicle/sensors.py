"""The mock vehicles' obstacle sensor: a horizontal laser scanner, as OBSTACLE_DISTANCE.

Pure functions and one small sans-I/O scheduler; the world's I/O is ``sensor_feed``.

Geometry. The scanner sits at the vehicle's true position and looks horizontally. Its field
of view (``fov_deg``) is centred on the vehicle's front and cut into ``sectors`` wedges of
``increment_deg``; element ``j`` of the message is the wedge centred at ``angle_offset +
j * increment`` degrees, clockwise, from the front (MAV_FRAME_BODY_FRD) or from north
(MAV_FRAME_LOCAL_NED: the same wedges, the vehicle's yaw added to ``angle_offset``). That is
how both autopilots read the message: PX4's collision prevention maps element ``j`` to
``angle_offset + j * increment`` in either frame; ArduPilot's AP_Proximity_MAV takes the same
mid angles and always as body-relative, so ``body_frd`` (the default) reads alike in both.

What a wedge reports: the range to the nearest point of any obstacle inside it. Obstacles are
the world's (static and walking), each a disc of the mission's collision radius; a nearer disc
hides whatever is behind it in that wedge (the nearest return wins), so an obstacle in the
shadow of another is not reported. Other drones are discs of ``DRONE_RADIUS_M`` when
``[world.obstacle_sensor] sees_drones`` is on (off by default: the team link reports the
peers, and the datagram mode never listed a peer as an obstacle, so the two modes see the
same world).

Encoding (common.xml, OBSTACLE_DISTANCE.distances, cm): a hit within range is its range
plus Gaussian noise (``noise_sigma_m``; one draw per sector and scan from the counter-based
stream ``world.SENSOR_NOISE``, so a seeded run repeats exactly), clamped at ``min_distance``
(a scanner saturates; it never reports less than it can measure); a wedge with nothing within
``max_distance`` (or a noisy hit beyond it) is ``max_distance + 1``, "no obstacle"; elements
past the field of view are UINT16_MAX, "unknown / not used".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.core.streams import derive_keys, normal
from companion.mission import OBSTACLE_DISTANCE_SECTORS, Mission, ObstacleSensor
from sim_vehicle import messages, world

FloatArray = NDArray[np.float64]

#: The disc another drone presents to the scanner: a 0.8 m quadrotor.
DRONE_RADIUS_M = 0.4

FRAMES = {"body_frd": mavlink.MAV_FRAME_BODY_FRD, "local_ned": mavlink.MAV_FRAME_LOCAL_NED}


def next_due_s(due_s: float, period_s: float, now_s: float) -> float:
    """The next time of a periodic output just served at ``now_s`` (due at ``due_s``): one
    period on, or one period after ``now_s`` after a gap (no burst to catch up). Shared by
    the scanner, the ADS-B track, the relay and the perimeter writer."""
    nxt = due_s + period_s
    return nxt if nxt > now_s else now_s + period_s


def body_angle_offset_deg(spec: ObstacleSensor) -> float:
    """Element 0's centre, from the front: the field of view centred on it."""
    return -spec.fov_deg / 2.0 + spec.increment_deg / 2.0


def sector_bearings_rad(spec: ObstacleSensor, yaw_rad: float) -> FloatArray:
    """Each sector's centre bearing, clockwise from north, (sectors,)."""
    j = np.arange(spec.sectors)
    body = body_angle_offset_deg(spec) + j * spec.increment_deg
    out: FloatArray = yaw_rad + np.radians(body)
    return out


def ranges_m(spec: ObstacleSensor, position_ne: FloatArray, yaw_rad: float, centres_ne: FloatArray,
             radii_m: FloatArray) -> FloatArray:
    """True range to the nearest disc surface in each sector, (sectors,); inf: nothing.

    The nearest point of a disc inside a wedge lies on the ray nearest to the disc's centre
    bearing (the wedge's centre ray if that bearing is inside it, else an edge), because the
    range to a disc's near surface grows with the angle off its centre bearing.
    """
    bearings = sector_bearings_rad(spec, yaw_rad)
    out = np.full(bearings.shape, np.inf)
    if centres_ne.size == 0:
        return out
    v = np.asarray(centres_ne, dtype=np.float64).reshape(-1, 2) - np.asarray(position_ne)[:2]
    d = np.hypot(v[:, 0], v[:, 1])  # (K,)
    r = np.asarray(radii_m, dtype=np.float64).reshape(-1)
    phi = np.arctan2(v[:, 1], v[:, 0])
    half = math.radians(spec.increment_deg) / 2.0
    off = np.abs((phi[None, :] - bearings[:, None] + math.pi) % (2 * math.pi) - math.pi)
    delta = np.maximum(off - half, 0.0)  # (S, K): the wedge's ray nearest the centre bearing
    inside = d <= r
    with np.errstate(invalid="ignore", divide="ignore"):
        alpha = np.where(inside, math.pi, np.arcsin(np.minimum(r / d, 1.0)))
        chord = r[None, :] ** 2 - (d[None, :] * np.sin(delta)) ** 2
        hit = (delta < alpha[None, :]) & (chord >= 0.0)
        rng = d[None, :] * np.cos(delta) - np.sqrt(np.maximum(chord, 0.0))
    rng = np.where(inside[None, :], 0.0, rng)
    rng = np.where(hit | inside[None, :], np.maximum(rng, 0.0), np.inf)
    nearest: FloatArray = rng.min(axis=1)
    return nearest


def encode_cm(spec: ObstacleSensor, ranges: FloatArray,
              noise_m: FloatArray | None = None) -> list[int]:
    """The 72 OBSTACLE_DISTANCE distances of one scan (see the module docstring)."""
    min_cm = round(spec.min_distance_m * 100)
    max_cm = round(spec.max_distance_m * 100)
    r = np.asarray(ranges, dtype=np.float64)
    seen = np.isfinite(r)
    noisy = r + (0.0 if noise_m is None else np.asarray(noise_m))
    cm = np.rint(np.where(seen, noisy, 0.0) * 100.0)
    values = np.where(~seen | (cm > max_cm), max_cm + 1, np.maximum(cm, min_cm)).astype(int)
    out = [int(x) for x in values]
    return out + [messages.UINT16_MAX] * (OBSTACLE_DISTANCE_SECTORS - len(out))


def range_noise_m(spec: ObstacleSensor, seed: int, episode_id: int, drone: int,
                  scan: int) -> FloatArray:
    """Scan ``scan`` of drone ``drone``'s sensor: one N(0, sigma) per sector."""
    if spec.noise_sigma_m <= 0.0:
        return np.zeros(spec.sectors)
    keys = derive_keys(seed, episode_id, drone, np.arange(spec.sectors), world.SENSOR_NOISE)
    out: FloatArray = spec.noise_sigma_m * normal(keys, scan)
    return out


@dataclass(frozen=True, slots=True)
class Scan:
    drone: int
    time_s: float
    distances_cm: list[int]
    angle_offset_deg: float

    def message(self, spec: ObstacleSensor) -> object:
        return messages.obstacle_distance(
            int(self.time_s * 1e6), self.distances_cm, spec.increment_deg,
            round(spec.min_distance_m * 100), round(spec.max_distance_m * 100),
            self.angle_offset_deg, FRAMES[spec.frame])


class SensorModel:
    """Every drone's scanner, scanning at ``rate_hz`` of sim time. Sans-I/O: ``poll(now_s,
    positions_ne, yaws_rad, obstacles_ne)`` returns the scans due; ``next_deadline_s()``."""

    def __init__(self, mission: Mission, episode_id: int = 0) -> None:
        self.spec = mission.world.obstacle_sensor
        self.mission = mission
        self.episode_id = episode_id
        self.n = len(mission.drones)
        self.period_s = 1.0 / self.spec.rate_hz
        self.next_s = 0.0
        self.scans = 0

    def next_deadline_s(self) -> float:
        return self.next_s

    def poll(self, now_s: float, positions_ne: FloatArray, yaws_rad: FloatArray,
             obstacles_ne: FloatArray) -> list[Scan]:
        if now_s < self.next_s:
            return []
        self.next_s = next_due_s(self.next_s, self.period_s, now_s)
        spec = self.spec
        pos = np.asarray(positions_ne, dtype=np.float64).reshape(self.n, -1)[:, :2]
        obs = np.asarray(obstacles_ne, dtype=np.float64).reshape(-1, 2)
        obs_r = np.full(len(obs), self.mission.obstacles.collision_radius_m)
        out = []
        for i in range(self.n):
            centres, radii = obs, obs_r
            if spec.sees_drones and self.n > 1:
                others = np.delete(pos, i, axis=0)
                centres = np.concatenate([obs, others])
                radii = np.concatenate([obs_r, np.full(len(others), DRONE_RADIUS_M)])
            yaw = float(yaws_rad[i])
            r = ranges_m(spec, pos[i], yaw, centres, radii)
            noise = range_noise_m(spec, self.mission.seed, self.episode_id, i, self.scans)
            offset = body_angle_offset_deg(spec)
            if spec.frame == "local_ned":
                offset = (offset + math.degrees(yaw) + 180.0) % 360.0 - 180.0
            out.append(Scan(i, now_s, encode_cm(spec, r, noise), offset))
        self.scans += 1
        return out
