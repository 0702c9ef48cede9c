"""One episode of the world in sim time, around flying vehicles: truth and perception feed.

``LiveWorld`` is sans-I/O: ``step(now_s, positions_ned)`` advances obstacles and fire to sim
time ``now_s``, records collisions from the drones' true positions, and returns the perception
datagrams that are due (docs/perception.md, encoded by ``companion.perception.datagram``), one
per drone, each with that drone's own noise. The same draws as episode ``episode_id`` of
``sim_vehicle.episodes`` (the streams of ``world.py``): obstacle layout, noise and random walk.
The I/O around it (UDP sockets, the truth log) lives in ``sim_vehicle.cli``.

Frames. The world (obstacles, fire, true positions, collisions, the truth log) lives in the
mission's local frame. Each drone's datagram is in ITS vehicle's local NED frame, the frame of
that vehicle's LOCAL_POSITION_NED (docs/perception.md), because that is how the companion reads
it (``companion.pilot.FrameMap``): for a geodetic mission, a point goes mission frame ->
lat/lon -> vehicle frame about the vehicle's local origin (``companion.frames``, pyproj). The
conversion is an exact identity (the same numbers, no round trip) when the mission is local (it
has no origin: its frame is every vehicle's) or the vehicle's origin is the mission's
(latitude and longitude equal). A drone whose vehicle origin is not known yet gets no
perception (``held`` counts what it missed) until ``set_vehicle_origin``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion import perception
from companion.frames import GeoPoint, LocalFrame
from companion.mission import Mission
from sim_vehicle import metrics, world
from sim_vehicle import world as world_index

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Collision:
    time_s: float
    drone: str
    kind: str  # "obstacle" | "drone"
    other: int  # obstacle index, or the other drone's index
    distance_m: float


def origin_as_sent(origin: GeoPoint) -> GeoPoint:
    """``origin`` as GPS_GLOBAL_ORIGIN carries it (degE7, mm), as a receiver decodes it."""
    return GeoPoint(round(origin.lat_deg * 1e7) / 1e7, round(origin.lon_deg * 1e7) / 1e7,
                    round(origin.alt_amsl_m * 1000) / 1000.0)


class VehicleFrame:
    """Mission local frame -> one vehicle's local NED frame, horizontal ``[north_m, east_m]``.

    Through geodetic coordinates (``companion.frames``, pyproj), as the companion's FrameMap
    does the other way. ``identity`` (no mission origin, or the vehicle's origin has the
    mission origin's latitude and longitude): points are returned as they are, bit for bit.
    """

    def __init__(self, mission_frame: LocalFrame | None, origin: GeoPoint | None) -> None:
        self.origin = origin
        self.identity = mission_frame is None or origin is None or (
            (origin.lat_deg, origin.lon_deg)
            == (mission_frame.origin.lat_deg, mission_frame.origin.lon_deg))
        self._mission = mission_frame
        self._vehicle = None if self.identity or origin is None else LocalFrame(origin)

    def to_vehicle(self, ne: FloatArray) -> FloatArray:
        """(..., 2) mission-frame points -> the same points in the vehicle's frame."""
        if self.identity or ne.size == 0:
            return ne
        assert self._mission is not None
        assert self._vehicle is not None
        ll = self._mission.ne_to_latlon(ne)
        return self._vehicle.latlon_to_ne(ll[..., 0], ll[..., 1])


class LiveWorld:
    """The world of one episode, advanced by sim time. See the module docstring.

    ``vehicle_origins``: each drone's vehicle local origin, None where not known yet. Left out,
    every vehicle's origin is the mission's (the mock vehicles of ``sim-vehicle``).
    """

    def __init__(self, mission: Mission, episode_id: int = 0,
                 vehicle_origins: list[GeoPoint | None] | None = None) -> None:
        self.mission = mission
        self.mission_frame = mission.frame
        self.ids = np.array([episode_id], dtype=np.int64)
        self.n = len(mission.drones)
        self.obstacles = world.obstacle_layout(mission, self.ids)  # (1, M, 2)
        self.m = self.obstacles.shape[1]
        self.sigma = np.array([math.sqrt(mission.noise.variance_m2)])
        self.noise = world.noise_draws(mission, self.ids, self.m, self.sigma, 0)
        self.believed_t0 = self.obstacles[0, None] + self.noise.obstacles[0]  # (N, M, 2)
        self.walk_steps = 0
        self.period_s = 1.0 / mission.world.perception_rate_hz
        self.next_perception_s = 0.0
        self.tick = 0
        self.seq = [0] * self.n
        self.collisions: list[Collision] = []
        self._in_contact: set[tuple[int, str, int]] = set()
        self.min_obstacle_m = np.full(self.n, np.inf)
        self.min_drone_m = np.full(self.n, np.inf)
        if vehicle_origins is None:
            vehicle_origins = [mission.origin] * self.n
        if len(vehicle_origins) != self.n:
            raise ValueError(f"{len(vehicle_origins)} vehicle origins for {self.n} drones")
        self.frames: list[VehicleFrame | None] = [None] * self.n
        for i, o in enumerate(vehicle_origins):
            self.set_vehicle_origin(i, o)
        self.held = [0] * self.n  # datagrams not sent: the vehicle's origin was not known
        # Case II: send what lies within sensing range of any cell the planner evaluates.
        self.send_range_m = mission.perception_range_m()
        self._front_cache: dict[int, tuple[tuple[bytes, ...], str]] = {}
        self._system_ids = np.array([d.system_id for d in mission.drones], dtype=np.int64)

    def set_vehicle_origin(self, i: int, origin: GeoPoint | None) -> None:
        """Drone i's vehicle local origin (None: unknown, so no perception for it)."""
        if self.mission_frame is not None and origin is None:
            self.frames[i] = None
        else:
            self.frames[i] = VehicleFrame(self.mission_frame, origin)

    def perceiving(self, i: int) -> bool:
        """Whether drone i's frame is known, so that its perception is sent."""
        return self.frames[i] is not None

    def fire_rings(self, now_s: float) -> list[FloatArray]:
        return world.fire_rings(self.mission, now_s)

    def _advance_obstacles(self, now_s: float) -> None:
        if not self.mission.obstacles.mobile:
            return
        target = int(now_s / self.mission.decision_period_s)
        while self.walk_steps < target:
            self.obstacles = world.walk_obstacles(
                self.obstacles, self.mission.seed, self.ids, self.walk_steps, self.mission.step_m
            )
            self.walk_steps += 1

    def _check_collisions(self, now_s: float, pos: FloatArray) -> None:
        """Truth, every physics step: one vectorised pass (``metrics``, a batch of one episode),
        Python only for the contacts. Only drones off the ground count."""
        radius = self.mission.obstacles.collision_radius_m
        flying = metrics.airborne(pos[None, :, 2])
        d_obs, d_dr = metrics.distances(pos[None, :, :2], self.obstacles, flying)
        self.min_obstacle_m = np.minimum(self.min_obstacle_m, metrics.nearest(d_obs)[0])
        self.min_drone_m = np.minimum(self.min_drone_m, metrics.nearest(d_dr)[0])
        touching: set[tuple[int, str, int]] = set()
        for kind, d in (("obstacle", d_obs[0]), ("drone", d_dr[0])):
            for i, j in zip(*np.nonzero(metrics.colliding(d, radius)), strict=True):
                key = (int(i), kind, int(j))
                touching.add(key)
                if key not in self._in_contact:  # one event per contact
                    self.collisions.append(Collision(
                        now_s, self.mission.drones[int(i)].id, kind, int(j), float(d[i, j])))
        self._in_contact = touching

    def step(self, now_s: float, positions_ned: FloatArray) -> list[tuple[int, bytes]]:
        """Advance to ``now_s``; positions_ned (N, 3) true. Returns due (drone index, datagram)."""
        self._advance_obstacles(now_s)
        pos = np.asarray(positions_ned, dtype=np.float64).reshape(self.n, 3)
        self._check_collisions(now_s, pos)
        if now_s < self.next_perception_s:
            return []
        self.next_perception_s = max(self.next_perception_s + self.period_s, now_s)
        self.tick += 1
        if self.mission.noise.model == "per_step":
            self.noise = world.noise_draws(self.mission, self.ids, self.m, self.sigma, self.tick)
        rings = self.fire_rings(now_s)
        ne = pos[:, :2]
        batch = _Perception(self, ne, rings)
        out = []
        for i, drone in enumerate(self.mission.drones):
            frame = self.frames[i]
            if frame is None:
                self.held[i] += 1
                continue
            if frame.identity:
                out.append((i, batch.datagram(self, i, drone.id, now_s)))
            else:
                out.append((i, self.datagram(i, drone.id, now_s, ne, rings)))
        return out

    def datagram(
        self, i: int, drone_id: str, now_s: float, ne: FloatArray, rings: list[FloatArray]
    ) -> bytes:
        """Drone i's datagram: computed in the mission frame, sent in its vehicle's frame."""
        frame = self.frames[i]
        if frame is None:
            raise ValueError(f"drone {drone_id}: vehicle origin not known")
        seen_obs = self.obstacles[0] + self.noise.obstacles[0, i]
        near = np.linalg.norm(self.obstacles[0] - ne[i], axis=1) <= self.send_range_m
        others = [j for j in range(self.n) if j != i]
        seen_drones = ne[others] + self.noise.drones[0, i, others]
        near_d = np.linalg.norm(ne[others] - ne[i], axis=1) <= self.send_range_m
        shift = self.noise.front[0, i]
        self.seq[i] += 1
        # A safe mission's datagrams also say how uncertain they are and which drone is which
        # (as Remote ID broadcasts it); a paper mission's stay what they always were.
        extra: dict[str, object] = {}
        if self.mission.variant == "safe":
            extra["sigma_m"] = float(self.sigma[0])
            extra["drone_ids"] = [self.mission.drones[j].system_id
                                  for j, ok in zip(others, near_d, strict=True) if ok]
        # Rounded here (the world's precision), encoded by the companion's own encoder.
        return perception.datagram(
            drone_id, self.seq[i], round(now_s, 6),
            obstacles=np.round(frame.to_vehicle(seen_obs[near]), 4),
            drones=np.round(frame.to_vehicle(seen_drones[near_d]), 4),
            front=[np.round(frame.to_vehicle(r + shift), 4) for r in rings],
            **extra,  # type: ignore[arg-type]
        )

    def _front_encoded(self, i: int, shifted: list[FloatArray]) -> str:
        """Drone i's encoded front, reused while its rings are the same numbers (a static
        front and static noise: every tick): the encoding is a large part of a datagram."""
        key = tuple(r.tobytes() for r in shifted)  # every ring is (K, 2): bytes say it all
        cached = self._front_cache.get(i)
        if cached is not None and cached[0] == key:
            return cached[1]
        text = perception.front_json(shifted)
        self._front_cache[i] = (key, text)
        return text

    def truth(self, now_s: float, positions_ned: FloatArray) -> dict[str, object]:
        """A truth snapshot for the world log."""
        rec: dict[str, object] = {
            "t_s": round(now_s, 4),
            "drones": np.round(np.asarray(positions_ned), 3).tolist(),
            "obstacles": np.round(self.obstacles[0], 3).tolist(),
        }
        if self.mission.fire.motion.kind != "static":
            rec["front"] = [np.round(r, 3).tolist() for r in self.fire_rings(now_s)]
        return rec

    def header(self) -> dict[str, object]:
        """What the world log starts with: ids, initial fire, believed obstacle positions."""
        return {
            "mission": self.mission.name,
            "episode_id": int(self.ids[0]),
            "drones": [d.id for d in self.mission.drones],
            "front_t0": [np.round(r, 3).tolist() for r in self.fire_rings(0.0)],
            "obstacles_t0": np.round(self.obstacles[0], 3).tolist(),
            "believed_obstacles_t0": np.round(self.believed_t0, 3).tolist(),
            "collision_radius_m": self.mission.obstacles.collision_radius_m,
            "safety_margin_m": self.mission.fire.safety_margin_m,
        }


class _Perception:
    """One perception tick's arrays for every drone at once, (N, ...): what
    ``LiveWorld.datagram`` computes drone by drone, with the same arithmetic element by
    element (so the same numbers), for the drones whose frame is the mission's (identity:
    no conversion, so rounding the whole array is rounding each drone's part)."""

    def __init__(self, world: LiveWorld, ne: FloatArray, rings: list[FloatArray]) -> None:
        n = world.n
        obstacles = world.obstacles[0]  # (M, 2)
        noise = world.noise
        reach = world.send_range_m
        self.obstacles = np.round(obstacles[None, :, :] + noise.obstacles[0], 4)  # (N, M, 2)
        self.near_obstacles = np.linalg.norm(
            obstacles[None, :, :] - ne[:, None, :], axis=-1) <= reach  # (N, M)
        others = world_index.others_index(n)  # (N, N-1)
        rows = np.arange(n)[:, None]
        self.others = others
        self.drones = np.round(ne[others] + noise.drones[0][rows, others], 4)  # (N, N-1, 2)
        self.near_drones = np.linalg.norm(ne[others] - ne[:, None, :], axis=-1) <= reach
        # Each ring shifted by each drone's front noise, rounded: (N, K, 2) per ring.
        self.fronts = [np.round(r[None, :, :] + noise.front[0][:, None, :], 4) for r in rings]

    def datagram(self, world: LiveWorld, i: int, drone_id: str, now_s: float) -> bytes:
        world.seq[i] += 1
        near_d = self.near_drones[i]
        extra: dict[str, object] = {}
        if world.mission.variant == "safe":
            extra["sigma_m"] = float(world.sigma[0])
            extra["drone_ids"] = world._system_ids[self.others[i][near_d]].tolist()
        front = [f[i] for f in self.fronts]
        return perception.datagram(
            drone_id, world.seq[i], round(now_s, 6),
            obstacles=self.obstacles[i][self.near_obstacles[i]],
            drones=self.drones[i][near_d],
            front=front, front_encoded=world._front_encoded(i, front),
            **extra,  # type: ignore[arg-type]
        )
