"""The world's simulated sensors, around the mock vehicles (docs/sim-sensors.md).

The inputs a real drone has, so the companion's ``--perception sensors`` path runs without
hardware: ``SensorFeed`` is the step hook ``sim-vehicle --sensors / --team-port-base /
--fire-file`` adds after the world's own (so the obstacles have walked to now):

- each vehicle's link carries OBSTACLE_DISTANCE from its scanner (``sensors.SensorModel``,
  the mission's ``[world.obstacle_sensor]``) and, with a ``[world.adsb]`` table, the
  aircraft's ADSB_VEHICLE (``adsb.AdsbTrack``), both as the autopilot's own frames
  (``send_from_vehicle``);
- the team link: every vehicle's GLOBAL_POSITION_INT and HEARTBEAT to every other drone's
  UDP port ``127.0.0.1:team_port_base + i`` (``team.TeamRelay``, the fleet's faults);
- the perimeter file rewritten as the fire moves (``perimeter.PerimeterWriter``).

The sans-I/O parts do the work; this adapter owns one UDP socket and the server calls.
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from companion.frames import LocalFrame
from companion.wire.codec import signing_timestamp_10us
from sim_vehicle.adsb import AdsbTrack
from sim_vehicle.faults import NO_FAULTS, Faults
from sim_vehicle.live_world import LiveWorld
from sim_vehicle.perimeter import PerimeterWriter
from sim_vehicle.sensors import SensorModel
from sim_vehicle.team import TeamRelay
from sim_vehicle.vehicle import Vehicle

#: The team link's fault stream: its own seed, apart from the vehicle links' (server seed).
TEAM_SEED_OFFSET = 0x7EA0


class SensorFeed:
    """See the module docstring. ``server``: a started ``MockVehicleServer``."""

    def __init__(self, world: LiveWorld, server: Any, vehicles: Sequence[Vehicle], *,
                 obstacle_sensor: bool = False, team_ports: list[int] | None = None,
                 fire_file: Path | None = None, faults: Faults = NO_FAULTS, seed: int = 0,
                 signing_key: bytes | None = None) -> None:
        self.world, self.server, self.vehicles = world, server, list(vehicles)
        mission = world.mission
        self.frame = LocalFrame(self.vehicles[0].origin)  # the mock vehicles' shared origin
        self.sensors = SensorModel(mission, int(world.ids[0])) if obstacle_sensor else None
        self.adsb = (AdsbTrack(mission.world.adsb, self.frame)
                     if obstacle_sensor and mission.world.adsb is not None else None)
        self.team_ports = team_ports
        # Signed frames carry a timestamp from now, as the vehicle links' do: a receiver
        # rejects a new stream far behind its own clock.
        self.relay = (TeamRelay(self.vehicles, faults, seed + TEAM_SEED_OFFSET, signing_key,
                                signing_timestamp_10us(time.time()))
                      if team_ports is not None else None)
        self.perimeter = (PerimeterWriter(fire_file, self.frame, mission.name,
                                          moving=mission.fire.motion.kind != "static")
                          if fire_file is not None else None)
        self.sock: socket.socket | None = None
        if team_ports is not None:
            if len(team_ports) != len(self.vehicles):
                raise ValueError(f"{len(team_ports)} team ports for {len(self.vehicles)} drones")
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.setblocking(False)
        self.scans_sent = 0
        self.adsb_sent = 0
        self.team_sent = 0
        self.team_send_errors = 0
        if self.perimeter is not None:  # the file exists before any companion starts
            self.perimeter.poll(0.0, world.fire_rings(0.0))

    def on_step(self, now_s: float) -> None:
        if self.sensors is not None:
            pos = np.array([v.position_ned for v in self.vehicles])
            yaws = np.array([v.state.yaw_rad for v in self.vehicles])
            for scan in self.sensors.poll(now_s, pos, yaws, self.world.obstacles[0]):
                self.server.send_from_vehicle(scan.drone, scan.message(self.sensors.spec))
                self.scans_sent += 1
        if self.adsb is not None:
            msg = self.adsb.poll(now_s)
            if msg is not None:
                for i in range(len(self.vehicles)):
                    self.server.send_from_vehicle(i, msg)
                self.adsb_sent += 1
        if self.relay is not None and self.sock is not None and self.team_ports is not None:
            for dest, data in self.relay.poll(now_s):
                try:
                    self.sock.sendto(data, ("127.0.0.1", self.team_ports[dest]))
                    self.team_sent += 1
                except OSError:  # nobody listening yet, or a full buffer: the link goes on
                    self.team_send_errors += 1
        if self.perimeter is not None:
            self.perimeter.poll(now_s, self.world.fire_rings(now_s))

    def next_deadline_s(self) -> float:
        due = [math.inf]
        for part in (self.sensors, self.adsb, self.relay, self.perimeter):
            if part is not None:
                d = part.next_deadline_s()
                if d is not None:
                    due.append(d)
        return min(due)

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if self.sensors is not None:
            out["obstacle_distance_sent"] = self.scans_sent
        if self.adsb is not None:
            out["adsb_sent"] = self.adsb_sent
        if self.relay is not None:
            c = self.relay.counters
            out["team"] = {"sent": self.team_sent, "send_errors": self.team_send_errors,
                           "dropped": c.dropped, "corrupted": c.corrupted,
                           "delayed": c.delayed}
        if self.perimeter is not None:
            out["perimeter_writes"] = self.perimeter.written
        return out

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None
