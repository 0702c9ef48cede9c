"""One episode of the world in sim time, around flying vehicles: truth and perception feed.

``LiveWorld`` is sans-I/O: ``step(now_s, positions_ned)`` advances obstacles and fire to sim
time ``now_s``, records collisions from the drones' true positions, and returns the perception
datagrams that are due (docs/perception.md, schema 1), one per drone, each with that drone's
own noise. The same draws as episode ``episode_id`` of ``sim_vehicle.episodes`` (the streams
of ``world.py``): obstacle layout, noise and random walk. The I/O around it (UDP sockets, the
truth log) lives in ``sim_vehicle.cli``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.mission import Mission
from sim_vehicle import world

FloatArray = NDArray[np.float64]
SCHEMA_VERSION = 1
AIRBORNE_DOWN_M = -0.5  # collisions count only once a drone is off the ground


@dataclass(frozen=True, slots=True)
class Collision:
    time_s: float
    drone: str
    kind: str  # "obstacle" | "drone"
    other: int  # obstacle index, or the other drone's index
    distance_m: float


class LiveWorld:
    """The world of one episode, advanced by sim time. See the module docstring."""

    def __init__(self, mission: Mission, episode_id: int = 0) -> None:
        self.mission = mission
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
        p = mission.planner
        # Case II: send what lies within sensing range of any cell the planner evaluates.
        self.send_range_m = (
            math.inf if p.reward.case == "I" else p.reward.sensing_range_m + 2.0 * p.step_m
        )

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
        """Truth, every physics step: one vectorised pass, Python only for the contacts."""
        radius = self.mission.obstacles.collision_radius_m
        airborne = pos[:, 2] < AIRBORNE_DOWN_M
        ne = pos[:, :2]
        if self.m:
            d_obs = np.linalg.norm(ne[:, None, :] - self.obstacles[0][None, :, :], axis=-1)
            d_obs[~airborne] = np.inf
            self.min_obstacle_m = np.minimum(self.min_obstacle_m, d_obs.min(axis=1))
        else:
            d_obs = np.full((self.n, 0), np.inf)
        d_dr = np.linalg.norm(ne[:, None, :] - ne[None, :, :], axis=-1)
        d_dr[~airborne, :] = np.inf
        d_dr[:, ~airborne] = np.inf
        np.fill_diagonal(d_dr, np.inf)
        if self.n > 1:
            self.min_drone_m = np.minimum(self.min_drone_m, d_dr.min(axis=1))
        touching: set[tuple[int, str, int]] = set()
        for kind, d in (("obstacle", d_obs), ("drone", d_dr)):
            for i, j in zip(*np.nonzero(d < radius), strict=True):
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
        out = []
        for i, drone in enumerate(self.mission.drones):
            out.append((i, self.datagram(i, drone.id, now_s, pos[:, :2], rings)))
        return out

    def datagram(
        self, i: int, drone_id: str, now_s: float, ne: FloatArray, rings: list[FloatArray]
    ) -> bytes:
        seen_obs = self.obstacles[0] + self.noise.obstacles[0, i]
        near = np.linalg.norm(self.obstacles[0] - ne[i], axis=1) <= self.send_range_m
        others = [j for j in range(self.n) if j != i]
        seen_drones = ne[others] + self.noise.drones[0, i, others]
        near_d = np.linalg.norm(ne[others] - ne[i], axis=1) <= self.send_range_m
        shift = self.noise.front[0, i]
        self.seq[i] += 1
        record = {
            "schema": SCHEMA_VERSION,
            "drone_id": drone_id,
            "seq": self.seq[i],
            "stamp_s": round(now_s, 6),
            "obstacles": np.round(seen_obs[near], 4).tolist(),
            "drones": np.round(seen_drones[near_d], 4).tolist(),
            "front": [np.round(r + shift, 4).tolist() for r in rings],
        }
        return json.dumps(record, separators=(",", ":")).encode()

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
