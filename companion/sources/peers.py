"""The other drones of the team, from their own telemetry on a team link: GLOBAL_POSITION_INT
(and HEARTBEAT) of every other system id in the mission's ``[[drones]]``, converted to this
vehicle's local NED frame with pyproj (`companion.frames.LocalFrame` about this vehicle's
origin, the one conversion the world and the frame map use).

A peer silent (no GLOBAL_POSITION_INT) for longer than ``peer_stale_s`` leaves the
observation, and the log says so; it comes back with its next fix. A fix implying a
horizontal speed above ``peer_max_speed_m_s`` since the peer's previous one (by the peer's
own ``time_boot_ms``, so that network delay does not look like speed) is a jump: counted,
logged, dropped; a peer that really is there keeps reporting it, and the growing time since
the last accepted fix lets it through. A fix older than the last (``time_boot_ms`` back by
less than a reboot's worth) is dropped as out of order. lat/lon 0/0 is "no fix".

Peers never make the observation stale: a lost peer is one drone fewer in view, as the
datagram feed treats a drone out of view.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pyproj import Geod

from companion.frames import LocalFrame
from companion.sources import SourceBase

FloatArray = NDArray[np.float64]
_GEOD = Geod(ellps="WGS84")
REBOOT_BACK_S = 10.0  # time_boot_ms going back this much: the peer's autopilot rebooted


@dataclass
class Peer:
    drone_id: str
    system_id: int
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    alt_amsl_m: float = math.nan
    boot_s: float = -math.inf  # its time_boot_ms of the accepted fix
    heard_s: float = -math.inf  # our clock at the accepted fix
    heartbeat_s: float = -math.inf
    ne: tuple[float, float] | None = None  # in our vehicle frame
    present: bool = False


@dataclass
class PeerSource(SourceBase):
    peers: dict[int, Peer] = field(default_factory=dict)  # system id -> peer
    stale_s: float = 2.0
    max_speed_m_s: float = 40.0
    frame: LocalFrame | None = None

    def __post_init__(self) -> None:
        self.name = "peers"

    @classmethod
    def for_team(cls, team: list[tuple[str, int]], own_system_id: int, stale_s: float,
                 max_speed_m_s: float) -> PeerSource:
        peers = {sid: Peer(did, sid) for did, sid in team if sid != own_system_id}
        return cls(peers=peers, stale_s=stale_s, max_speed_m_s=max_speed_m_s)

    def set_frame(self, frame: LocalFrame | None) -> None:
        """This vehicle's local frame (known once bring-up has its origin)."""
        self.frame = frame
        for p in self.peers.values():
            if math.isfinite(p.lat_deg):
                p.ne = self._to_ne(p.lat_deg, p.lon_deg)

    def _to_ne(self, lat: float, lon: float) -> tuple[float, float] | None:
        if self.frame is None:
            return None
        ne = self.frame.latlon_to_ne(lat, lon)
        return (float(ne[0]), float(ne[1]))

    def receive(self, msg: Any, now_s: float) -> None:
        kind = msg.get_type()
        if kind not in ("GLOBAL_POSITION_INT", "HEARTBEAT"):
            return
        peer = self.peers.get(msg.get_srcSystem())
        if peer is None:
            return  # ourselves, or a system not in the team
        if kind == "HEARTBEAT":
            peer.heartbeat_s = now_s
            return
        lat, lon = msg.lat / 1e7, msg.lon / 1e7
        boot_s = msg.time_boot_ms / 1000.0
        if msg.lat == 0 and msg.lon == 0:
            return self._reject(now_s, "no_fix", f"{peer.drone_id}: lat/lon 0")
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return self._reject(now_s, "range", f"{peer.drone_id}: lat {lat} lon {lon}")
        if math.isfinite(peer.boot_s):
            dt = boot_s - peer.boot_s
            if -REBOOT_BACK_S < dt <= 0.0:
                return self._reject(now_s, "order", f"{peer.drone_id}: fix not newer")
            if dt > 0.0:
                # On the ellipsoid, so that the check works before our own frame is known.
                dist_m = float(_GEOD.inv(peer.lon_deg, peer.lat_deg, lon, lat)[2])
                if dist_m / dt > self.max_speed_m_s:
                    return self._reject(
                        now_s, "jump", f"{peer.drone_id}: {dist_m:.1f} m in {dt:.2f} s "
                        f"({dist_m / dt:.0f} m/s > {self.max_speed_m_s:g})")
        peer.lat_deg, peer.lon_deg = lat, lon
        peer.alt_amsl_m = msg.alt / 1000.0
        peer.boot_s, peer.heard_s = boot_s, now_s
        peer.ne = self._to_ne(lat, lon)
        self.accepted += 1
        if not peer.present:
            peer.present = True
            self._emit(now_s, "found", f"peer {peer.drone_id} (system {peer.system_id})")

    def poll(self, now_s: float) -> None:
        for p in self.peers.values():
            if p.present and now_s - p.heard_s > self.stale_s:
                p.present = False
                hb = ("heartbeat still heard" if now_s - p.heartbeat_s <= self.stale_s
                      else "no heartbeat either")
                self._emit(now_s, "lost", f"peer {p.drone_id} silent > {self.stale_s:g} s "
                           f"({hb})", notify=True)

    def next_deadline_s(self) -> float | None:
        times = [p.heard_s + self.stale_s for p in self.peers.values() if p.present]
        # Strictly after the limit (silent *longer* than peer_stale_s): the next float up.
        return math.nextafter(min(times), math.inf) if times else None

    def fresh(self, now_s: float) -> bool:
        return True

    def current(self, now_s: float) -> tuple[FloatArray, tuple[int, ...]]:
        """The peers in view: (K, 2) in our frame, and their system ids."""
        pts, ids = [], []
        for p in self.peers.values():
            if p.ne is not None and now_s - p.heard_s <= self.stale_s:
                pts.append(p.ne)
                ids.append(p.system_id)
        return np.asarray(pts, dtype=np.float64).reshape(-1, 2), tuple(ids)


__all__ = ["Peer", "PeerSource"]
