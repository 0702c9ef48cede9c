"""The perception sources (companion/sources): real MAVLink 2 frames through a codec into
each source; every bad input counted and never a point."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.frames import GeoPoint, LocalFrame, PositionNed
from companion.mission import MissionError, load, loads
from companion.perception import Percept, PerceptionFeed
from companion.sources.adsb import AdsbSource, ring_points
from companion.sources.compose import SensorPerception, SensorsConfig
from companion.sources.fire import FireSource, parse_perimeter
from companion.sources.obstacles import UINT16_MAX, ObstacleSource
from companion.sources.peers import PeerSource
from companion.sources.pose import PoseHistory
from companion.wire.codec import Codec, dialect

ORIGIN = GeoPoint(47.397742, 8.545594, 488.0)
FRAME = LocalFrame(ORIGIN)
MISSIONS = Path(__file__).resolve().parents[2] / "missions"


def wire(msg: Any, system_id: int = 1, component_id: int = 1) -> Any:
    """The message as it arrives: encoded by its sender, decoded by ours."""
    out = Codec(255, 190).feed(Codec(system_id, component_id).encode(msg))
    assert len(out) == 1
    return out[0]


def lpn(t_ms: int, x: float, y: float, z: float = -10.0, sysid: int = 1) -> Any:
    return wire(dialect.MAVLink_local_position_ned_message(t_ms, x, y, z, 0, 0, 0), sysid)


def attitude(t_ms: int, yaw_rad: float) -> Any:
    return wire(dialect.MAVLink_attitude_message(t_ms, 0, 0, yaw_rad, 0, 0, 0))


def obstacle_distance(distances: list[int], t_us: int = 0, increment: int = 5,
                      increment_f: float = 0.0, angle_offset: float = 0.0,
                      frame: int = dialect.MAV_FRAME_BODY_FRD, lo: int = 20,
                      hi: int = 1000) -> Any:
    d = (distances + [UINT16_MAX] * 72)[:72]
    return wire(dialect.MAVLink_obstacle_distance_message(
        t_us, dialect.MAV_DISTANCE_SENSOR_LASER, d, increment, lo, hi, increment_f,
        angle_offset, frame), component_id=dialect.MAV_COMP_ID_OBSTACLE_AVOIDANCE)


def distance_sensor(cm: int, orientation: int, covariance: int = 255, t_ms: int = 1000) -> Any:
    return wire(dialect.MAVLink_distance_sensor_message(
        t_ms, 20, 1200, cm, dialect.MAV_DISTANCE_SENSOR_LASER, 0, orientation, covariance))


def gpi(sysid: int, t_ms: int, ne: tuple[float, float], alt_m: float = 498.0,
        hdg_cdeg: int = 0) -> Any:
    geo = FRAME.to_geo(PositionNed(ne[0], ne[1], 0.0))
    return wire(dialect.MAVLink_global_position_int_message(
        t_ms, round(geo.lat_deg * 1e7), round(geo.lon_deg * 1e7), round(alt_m * 1000),
        10000, 0, 0, 0, hdg_cdeg), sysid)


def hovering(yaw_rad: float = 0.0, at: tuple[float, float] = (0.0, 0.0)) -> PoseHistory:
    pose = PoseHistory(stale_s=1.0)
    pose.receive(lpn(1000, *at), 10.0)
    pose.receive(attitude(1000, yaw_rad), 10.0)
    return pose


def obstacles(pose: PoseHistory, **kw: Any) -> ObstacleSource:
    return ObstacleSource(own_system_id=1, pose=pose, **kw)


# ---------------------------------------------------------------------------- obstacles
def test_body_frame_sectors_turn_with_the_yaw() -> None:
    src = obstacles(hovering(math.pi / 2))  # facing east
    # Sector 0 straight ahead at 5 m, sector 18 (90 deg right, so south) at 2 m.
    dist = [UINT16_MAX] * 72
    dist[0], dist[18] = 500, 200
    src.receive(obstacle_distance(dist), 10.0)
    pts, sigma = src.current(10.0)
    assert sigma is None
    got = sorted(map(tuple, np.round(pts, 6)))
    assert got == sorted([(0.0, 5.0), (-2.0, 0.0)])


def test_north_aligned_frame_ignores_the_yaw_and_takes_the_offset() -> None:
    src = obstacles(hovering(math.pi / 2))
    src.receive(obstacle_distance([300], frame=dialect.MAV_FRAME_LOCAL_NED, angle_offset=90.0),
                10.0)
    pts, _ = src.current(10.0)
    np.testing.assert_allclose(pts, [[0.0, 3.0]], atol=1e-9)


def test_increment_f_wins_over_increment() -> None:
    src = obstacles(hovering())
    src.receive(obstacle_distance([UINT16_MAX, 400], increment=5, increment_f=45.0,
                                  frame=dialect.MAV_FRAME_GLOBAL), 10.0)
    pts, _ = src.current(10.0)
    np.testing.assert_allclose(pts, [[4 * math.cos(math.pi / 4), 4 * math.sin(math.pi / 4)]])


def test_no_obstacle_clears_the_sector_unknown_keeps_it_until_it_fades() -> None:
    src = obstacles(hovering(), memory_s=1.0)
    src.receive(obstacle_distance([500, 500]), 10.0)
    assert len(src.current(10.0)[0]) == 2
    # sector 0: max+1 (nothing in range), sector 1: UINT16_MAX (no reading)
    src.receive(obstacle_distance([1001, UINT16_MAX]), 10.5)
    pts, _ = src.current(10.5)
    np.testing.assert_allclose(pts, [[5 * math.cos(math.radians(5)),
                                      5 * math.sin(math.radians(5))]])
    src.poll(11.01)
    assert len(src.current(11.01)[0]) == 0  # not seen again: faded
    assert src.next_deadline_s() is not None


@pytest.mark.parametrize(("kw", "reason"), [
    ({"increment": 0}, "increment"),
    ({"increment": 0, "increment_f": math.nan}, "increment"),
    ({"increment": 10, "distances": [500] * 72}, "sectors"),
    ({"angle_offset": math.nan}, "non_finite"),
    ({"lo": 1000, "hi": 1000}, "range"),
    ({"frame": dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT}, "frame"),
])
def test_malformed_obstacle_distance_is_counted_and_never_a_point(kw: dict[str, Any],
                                                                   reason: str) -> None:
    src = obstacles(hovering())
    dist = kw.pop("distances", [500, 500])
    src.receive(obstacle_distance(dist, **kw), 10.0)
    assert src.rejected[reason] == 1
    assert len(src.current(10.0)[0]) == 0
    assert not src.fresh(10.0)  # a malformed message does not keep the sensor fresh
    ev = src.events()
    assert ev
    assert ev[0].kind == "rejected"
    assert reason in ev[0].detail


def test_a_reading_below_min_is_counted_the_rest_is_used() -> None:
    src = obstacles(hovering())
    src.receive(obstacle_distance([10, 500], lo=20), 10.0)
    assert src.rejected["below_min"] == 1
    assert len(src.current(10.0)[0]) == 1


def test_no_pose_no_point() -> None:
    src = obstacles(PoseHistory())
    src.receive(obstacle_distance([500]), 10.0)
    assert src.rejected["no_pose"] == 1
    assert len(src.current(10.0)[0]) == 0


def test_reading_is_placed_from_the_position_at_its_own_time() -> None:
    pose = PoseHistory(stale_s=1.0)
    pose.receive(attitude(1000, 0.0), 10.0)
    pose.receive(lpn(1000, 0.0, 0.0), 10.0)
    pose.receive(lpn(1200, 2.0, 0.0), 10.2)
    src = obstacles(pose)
    src.receive(obstacle_distance([500], t_us=1_100_000), 10.25)  # taken at 1.1 s: north 1 m
    np.testing.assert_allclose(src.current(10.25)[0], [[6.0, 0.0]], atol=1e-9)
    src.receive(obstacle_distance([500], t_us=1_700_000_000_000_000), 10.26)  # UNIX: newest
    np.testing.assert_allclose(src.current(10.26)[0], [[7.0, 0.0]], atol=1e-9)


def test_sensor_silence_makes_the_source_stale() -> None:
    src = obstacles(hovering(), stale_s=1.0)
    assert not src.fresh(10.0)
    src.receive(obstacle_distance([500]), 10.0)
    assert src.fresh(10.9)
    assert src.next_deadline_s() == pytest.approx(11.0)
    src.poll(11.5)
    assert not src.fresh(11.5)
    assert [e.kind for e in src.events()] == ["stale"]
    assert obstacles(hovering(), required=False).fresh(50.0)


def test_distance_sensor_orientation_and_covariance() -> None:
    src = obstacles(hovering(0.0))
    src.receive(distance_sensor(400, dialect.MAV_SENSOR_ROTATION_YAW_90, covariance=16), 10.0)
    pts, sigma = src.current(10.0)
    np.testing.assert_allclose(pts, [[0.0, 4.0]], atol=1e-9)
    assert sigma == pytest.approx(0.04)
    src.receive(distance_sensor(400, dialect.MAV_SENSOR_ROTATION_PITCH_270), 10.0)
    assert src.rejected["orientation"] == 1
    assert len(src.current(10.0)[0]) == 1
    src.receive(distance_sensor(1300, dialect.MAV_SENSOR_ROTATION_YAW_90), 10.1)  # > max
    assert len(src.current(10.1)[0]) == 0


def test_another_systems_sensor_is_not_ours() -> None:
    src = obstacles(hovering())
    msg = wire(dialect.MAVLink_distance_sensor_message(1000, 20, 1200, 400, 0, 0, 0, 255), 2)
    src.receive(msg, 10.0)
    assert src.accepted == 0


# ---------------------------------------------------------------------------- peers
def _peers() -> PeerSource:
    src = PeerSource.for_team([("uav1", 1), ("uav2", 2), ("uav3", 3)], 1, 2.0, 40.0)
    src.set_frame(FRAME)
    return src


def test_peer_positions_in_our_frame_and_never_ourselves() -> None:
    src = _peers()
    src.receive(gpi(2, 1000, (100.0, -50.0)), 1.0)
    src.receive(gpi(1, 1000, (7.0, 7.0)), 1.0)  # ourselves
    src.receive(gpi(9, 1000, (7.0, 7.0)), 1.0)  # not in the team
    pts, ids = src.current(1.0)
    assert ids == (2,)
    np.testing.assert_allclose(pts, [[100.0, -50.0]], atol=0.02)  # degE7: 1 cm
    assert [e.kind for e in src.events()] == ["found"]


def test_peer_jump_is_dropped_and_a_peer_silent_too_long_leaves() -> None:
    src = _peers()
    src.receive(gpi(2, 1000, (0.0, 0.0)), 1.0)
    src.receive(gpi(2, 1200, (100.0, 0.0)), 1.2)  # 500 m/s
    assert src.rejected["jump"] == 1
    np.testing.assert_allclose(src.current(1.2)[0], [[0.0, 0.0]], atol=0.02)
    src.receive(gpi(2, 900, (0.5, 0.0)), 1.3)  # older than the last accepted fix
    assert src.rejected["order"] == 1
    src.receive(gpi(2, 1400, (2.0, 0.0)), 1.4)
    assert src.accepted == 2
    deadline = src.next_deadline_s()
    assert deadline is not None
    assert deadline > 3.4
    src.poll(deadline)
    assert len(src.current(deadline)[0]) == 0
    assert [e.kind for e in src.events()][-1] == "lost"


def test_peer_heard_before_our_frame_is_placed_once_it_is_known() -> None:
    src = PeerSource.for_team([("uav1", 1), ("uav2", 2)], 1, 2.0, 40.0)
    src.receive(gpi(2, 1000, (10.0, 0.0)), 1.0)
    assert len(src.current(1.0)[0]) == 0
    src.set_frame(FRAME)
    np.testing.assert_allclose(src.current(1.0)[0], [[10.0, 0.0]], atol=0.02)


# ---------------------------------------------------------------------------- ADS-B
def adsb(ne: tuple[float, float], alt_m: float, icao: int = 0xABCDEF, flags: int = 3,
         tslc: int = 0) -> Any:
    geo = FRAME.to_geo(PositionNed(ne[0], ne[1], 0.0))
    return wire(dialect.MAVLink_adsb_vehicle_message(
        icao, round(geo.lat_deg * 1e7), round(geo.lon_deg * 1e7),
        dialect.ADSB_ALTITUDE_TYPE_GEOMETRIC, round(alt_m * 1000), 9000, 3000, 0, b"TANKER1",
        dialect.ADSB_EMITTER_TYPE_HEAVY, tslc, flags, 0))


def test_aircraft_in_the_window_is_a_ring_of_obstacles_and_the_gcs_is_told() -> None:
    src = AdsbSource(own_system_id=1, clearance_m=30.0, horizontal_m=2000.0, vertical_m=300.0,
                     obstacle_clearance_m=3.0)
    src.set_frame(FRAME)
    src.receive(gpi(1, 1000, (0.0, 0.0), alt_m=498.0), 1.0)
    src.receive(adsb((500.0, 0.0), 650.0), 1.0)
    pts = src.current(1.0)
    np.testing.assert_allclose(pts[0], [500.0, 0.0], atol=0.02)
    r = np.hypot(pts[1:, 0] - pts[0, 0], pts[1:, 1] - pts[0, 1])
    np.testing.assert_allclose(r, 27.0, atol=1e-6)
    gaps = np.hypot(*np.diff(pts[1:], axis=0).T)
    assert gaps.max() <= 3.0 + 1e-9
    ev = src.events()
    assert ev[0].kind == "traffic"
    assert ev[0].notify
    assert "TANKER1" in ev[0].detail
    # Out of the vertical window: no obstacle, and the GCS hears that it left.
    src.receive(adsb((500.0, 0.0), 1200.0), 2.0)
    assert len(src.current(2.0)) == 0
    assert src.events()[0].kind == "clear"


def test_aircraft_expires_and_invalid_coordinates_are_not_traffic() -> None:
    src = AdsbSource(own_system_id=1, stale_s=5.0)
    src.set_frame(FRAME)
    src.receive(adsb((100.0, 0.0), 500.0, flags=2), 1.0)
    assert src.rejected["no_coords"] == 1
    assert not src.aircraft
    src.receive(adsb((100.0, 0.0), 500.0, tslc=2), 1.0)
    assert src.next_deadline_s() == pytest.approx(4.0)
    src.poll(4.0)
    assert not src.aircraft


def test_ring_points_need_a_wider_clearance() -> None:
    assert len(ring_points(np.zeros(2), 3.0, 3.0)) == 0


# ---------------------------------------------------------------------------- fire
def _geojson(rings: list[list[list[float]]], kind: str = "Polygon", **extra: Any) -> bytes:
    coords: Any = [rings[0]] if kind == "Polygon" else [[r] for r in rings]
    return json.dumps({"type": "FeatureCollection", **extra, "features": [
        {"type": "Feature", "properties": {},
         "geometry": {"type": kind, "coordinates": coords}}]}).encode()


def _lonlat(ne: list[tuple[float, float]]) -> list[list[float]]:
    ll = FRAME.ne_to_latlon(np.asarray(ne))
    pts = [[float(lon), float(lat)] for lat, lon in ll]
    return [*pts, pts[0]]


SQUARE = _lonlat([(30.0, -20.0), (30.0, 20.0), (60.0, 20.0), (60.0, -20.0)])
BOWTIE = _lonlat([(30.0, -20.0), (60.0, 20.0), (30.0, 20.0), (60.0, -20.0)])


class FakeFile:
    def __init__(self, data: bytes | None) -> None:
        self.data, self.version = data, 1

    def write(self, data: bytes) -> None:
        self.data, self.version = data, self.version + 1

    def stat(self, _path: Path) -> tuple[int, int, int] | None:
        return None if self.data is None else (self.version, len(self.data), 1)

    def read(self, _path: Path) -> bytes:
        assert self.data is not None
        return self.data


def _fire(f: FakeFile) -> FireSource:
    src = FireSource(path=Path("perimeter.geojson"), check_s=1.0, stat=f.stat, read=f.read)
    src.set_frame(FRAME)
    return src


def test_perimeter_in_our_frame_reread_only_when_it_changes() -> None:
    f = FakeFile(_geojson([SQUARE]))
    src = _fire(f)
    assert not src.fresh(0.0)
    src.poll(0.0)
    assert src.fresh(0.0)
    (ring,) = src.current(0.0)
    np.testing.assert_allclose(ring, [(30.0, -20.0), (30.0, 20.0), (60.0, 20.0),
                                      (60.0, -20.0)], atol=1e-6)
    assert src.next_deadline_s() == 1.0
    src.poll(0.5)  # before its deadline: no stat
    f.write(_geojson([SQUARE, SQUARE], kind="MultiPolygon"))
    src.poll(0.9)
    assert len(src.current(0.9)) == 1
    src.poll(1.0)
    assert len(src.current(1.0)) == 2
    assert src.accepted == 2


@pytest.mark.parametrize(("data", "reason"), [
    (_geojson([BOWTIE]), "invalid"),
    (b'{"type": "Polygon", "coordinates": []}', "rings"),
    (_geojson([[[2600000.0, 1200000.0], [2600100.0, 1200000.0], [2600100.0, 1200100.0],
                [2600000.0, 1200000.0]]]), "crs"),
    (_geojson([SQUARE], crs={"type": "name", "properties": {"name": "EPSG:2056"}}), "crs"),
    (b'{"type": "Point", "coordinates": [8.5, 47.4]}', "none"),
    (b"{not json", "json"),
])
def test_bad_update_keeps_the_last_good_perimeter_and_says_so(data: bytes, reason: str) -> None:
    f = FakeFile(_geojson([SQUARE]))
    src = _fire(f)
    src.poll(0.0)
    src.events()
    f.write(data)
    src.poll(1.0)
    assert src.rejected[reason] == 1
    assert src.fresh(1.0)
    assert len(src.current(1.0)) == 1
    (ev,) = src.events()
    assert ev.notify
    assert "kept" in ev.detail
    assert ev.detail.startswith(reason)


def test_a_first_bad_perimeter_leaves_no_front() -> None:
    src = _fire(FakeFile(_geojson([BOWTIE])))
    src.poll(0.0)
    assert not src.fresh(0.0)
    assert src.current(0.0) == []
    assert "no perimeter yet" in src.events()[0].detail


def test_missing_file_is_said_once() -> None:
    f = FakeFile(None)
    src = _fire(f)
    src.poll(0.0)
    src.poll(1.0)
    assert src.rejected["read"] == 1


def test_the_real_goodson_perimeter_parses() -> None:
    rings = parse_perimeter((MISSIONS / "goodson_2026.geojson").read_bytes())
    assert rings
    assert all(r.shape[1] == 2 for r in rings)


# ---------------------------------------------------------------------------- compose
def _composer(tmp_path: Path, datagram: bool = False, fire: bool = True) -> tuple[
        SensorPerception, FakeFile]:
    mission = load(MISSIONS / "default.toml")
    f = FakeFile(_geojson([SQUARE]))
    cfg = SensorsConfig(team_url=None, fire_path=tmp_path / "p.geojson" if fire else None,
                        datagram=datagram)
    sp = SensorPerception(mission, "uav1", cfg, origin=lambda: ORIGIN)
    if sp.fire is not None:
        sp.fire.stat, sp.fire.read = f.stat, f.read
    return sp, f


def _feed_vehicle(sp: SensorPerception, now: float, t_ms: int) -> None:
    sp.receive(lpn(t_ms, 0.0, -10.0), now)
    sp.receive(attitude(t_ms, 0.0), now)
    sp.receive(obstacle_distance([400]), now)


def test_composed_observation_is_a_valid_datagram(tmp_path: Path) -> None:
    sp, _ = _composer(tmp_path)
    _feed_vehicle(sp, 1.0, 1000)
    sp.receive(gpi(2, 1000, (0.0, 0.0)), 1.0)
    data = sp.poll(1.0)
    assert data is not None
    feed = PerceptionFeed("uav1")
    got = feed.receive(data, 1.0)
    assert isinstance(got, Percept), got
    # 4 m ahead of the vehicle is the surface; the obstacle is the disc behind it
    radius_m = load(MISSIONS / "default.toml").obstacles.collision_radius_m
    np.testing.assert_allclose(got.obstacles, [[4.0 + radius_m, -10.0]], atol=1e-9)
    # one return: the fit's sigma is the wedge's width across it (5 deg, uniform)
    assert got.sigma_m == pytest.approx((4.0 + radius_m) * math.radians(5.0) / math.sqrt(12.0))
    np.testing.assert_allclose(got.drones, [[0.0, 0.0]], atol=0.02)
    assert got.drone_ids == (2,)
    assert len(got.rings) == 1
    assert sp.poll(1.05) is None  # the next one is a period later
    assert sp.next_deadline_s() == pytest.approx(1.1)


def test_a_silent_obstacle_sensor_withholds_the_observation(tmp_path: Path) -> None:
    sp, _ = _composer(tmp_path)
    _feed_vehicle(sp, 1.0, 1000)
    assert sp.poll(1.0) is not None
    sp.receive(lpn(2000, 0.0, -10.0), 2.0)
    sp.receive(lpn(2500, 0.0, -10.0), 2.5)
    assert sp.poll(2.5) is None  # the sensor said nothing since 1.0
    ev = [e for e in sp.events() if e.source == "sensors"]
    assert ev[-1].kind == "stale"
    assert "obstacle" in ev[-1].detail
    assert ev[-1].notify


def test_combined_with_datagrams_the_datagram_front_keeps_working(tmp_path: Path) -> None:
    from companion.perception import datagram as encode

    sp, _ = _composer(tmp_path, datagram=True, fire=False)
    _feed_vehicle(sp, 1.0, 1000)
    assert sp.poll(1.0) is None  # no datagram yet: stale
    sp.on_datagram(encode("uav1", 1, 0.9, [[2.0, -9.0]], [[1.0, 1.0]],
                          [[[30.0, -20.0], [30.0, 20.0], [60.0, 0.0]]]), 1.05)
    data = sp.poll(1.1)
    assert data is not None
    got = PerceptionFeed("uav1").receive(data, 1.1)
    assert isinstance(got, Percept)
    assert len(got.obstacles) == 2
    assert got.drones.tolist() == [[1.0, 1.0]]
    assert got.rings[0].tolist() == [[30.0, -20.0], [30.0, 20.0], [60.0, 0.0]]


# ---------------------------------------------------------------------------- mission keys
def test_sensors_keys_are_read_and_bad_ones_name_key_and_line() -> None:
    base = (MISSIONS / "default.toml").read_text()
    m = loads(base + "\n[sensors]\npeer_stale_s = 3.5\nobstacle_sensor = false\n")
    assert m.sensors.peer_stale_s == 3.5
    assert m.sensors.obstacle_sensor is False
    assert load(MISSIONS / "default.toml").sensors.obstacle_memory_s == 1.0
    lines = base.count("\n") + 3
    with pytest.raises(MissionError) as exc:
        loads(base + "\n[sensors]\nadsb_clearance_m = -1\n")
    assert exc.value.key == "sensors.adsb_clearance_m"
    assert exc.value.line == lines
    with pytest.raises(MissionError, match=r"sensors\.peer_stale: unknown key"):
        loads(base + "\n[sensors]\npeer_stale = 1\n")


def test_unknown_yaw_is_never_taken_as_north() -> None:
    pose = PoseHistory(stale_s=1.0)
    pose.receive(lpn(1000, 0.0, 0.0), 10.0)  # a position, no ATTITUDE, no hdg
    src = obstacles(pose)
    src.receive(obstacle_distance([500]), 10.0)  # body frame: needs the yaw
    assert src.rejected["no_pose"] == 1
    src.receive(obstacle_distance([500], frame=dialect.MAV_FRAME_LOCAL_NED), 10.0)
    np.testing.assert_allclose(src.current(10.0)[0], [[5.0, 0.0]])  # north-aligned: fine
    pose.receive(gpi(1, 1000, (0.0, 0.0), hdg_cdeg=9000), 10.0)  # yaw from hdg: east
    src.receive(obstacle_distance([UINT16_MAX, 300], increment=90), 10.0)
    pts = sorted(map(tuple, np.round(src.current(10.0)[0], 6)))
    assert (-3.0, 0.0) in pts  # 90 deg right of east: south


def test_every_deadline_is_after_the_poll_that_reaches_it(tmp_path: Path) -> None:
    """The app sleeps until the earliest deadline: one still due after its poll would spin."""
    sp, _ = _composer(tmp_path)
    sp.receive(gpi(2, 1000, (0.0, 0.0)), 1.0)
    _feed_vehicle(sp, 1.0, 1000)
    now = 1.0
    for _ in range(200):
        sp.poll(now)
        d = sp.next_deadline_s()
        assert d is not None
        assert d > now
        now = d
    assert now > 3.0  # the sensor's staleness, the points' fading and the peer's loss passed


def test_yaw_is_interpolated_along_the_shorter_arc() -> None:
    pose = PoseHistory(stale_s=1.0)
    pose.receive(lpn(1000, 0.0, 0.0), 10.0)
    pose.receive(lpn(1200, 0.0, 0.0), 10.2)
    pose.receive(attitude(1000, math.radians(350.0)), 10.0)
    pose.receive(attitude(1200, math.radians(10.0)), 10.2)  # through north, not round
    got = pose.at(1.1, 10.2)
    assert got is not None
    assert got.yaw_rad is not None
    # ATTITUDE.yaw is a float32: north to a few micro-degrees (180 deg if the long way)
    assert math.cos(got.yaw_rad) == pytest.approx(1.0, abs=1e-9)


def test_the_yaw_falls_back_to_hdg_once_attitude_stops() -> None:
    # Bring-up turns ATTITUDE off after the autopilot has sent a few: the yaw must then come
    # from GLOBAL_POSITION_INT's hdg, not go stale for good (found flying the simulated
    # sensors: every body-frame scan was refused for want of a yaw).
    pose = PoseHistory(stale_s=1.0)
    pose.receive(attitude(1000, math.radians(90.0)), 1.0)
    pose.receive(gpi(1, 1100, (0.0, 0.0), hdg_cdeg=0), 1.1)  # ATTITUDE fresh: it wins
    pose.receive(lpn(1100, 0.0, 0.0), 1.1)
    got = pose.at(1.1, 1.1)
    assert got is not None
    assert got.yaw_rad == pytest.approx(math.radians(90.0))
    for k in range(1, 20):  # no ATTITUDE any more; hdg says north
        t = 1.1 + 0.2 * k
        pose.receive(gpi(1, round(t * 1000), (0.0, 0.0), hdg_cdeg=0), t)
        pose.receive(lpn(round(t * 1000), 0.0, 0.0), t)
    got = pose.at(4.9, 4.9)
    assert got is not None
    assert got.yaw_rad is not None
    assert math.cos(got.yaw_rad) == pytest.approx(1.0)


def test_a_range_sensors_surface_points_become_one_point_per_obstacle() -> None:
    from companion.sources.obstacles import nearest_per_cluster

    # Two obstacles seen as arcs of surface points (0.9 m apart), 30 m apart from each other.
    arc_a = np.array([[10.0 + 0.2 * k * k, -2.0 + 0.9 * k] for k in range(5)])
    arc_b = arc_a + np.array([0.0, 30.0])
    pts = np.concatenate([arc_b, arc_a])
    out = nearest_per_cluster(pts, (0.0, 0.0), link_m=2.0)
    assert out.shape == (2, 2)
    # each group's point nearest the vehicle at the origin: the surface it meets first
    assert sorted(map(tuple, out)) == sorted(
        [tuple(min(arc, key=lambda p: float(np.hypot(*p)))) for arc in (arc_a, arc_b)])
    assert nearest_per_cluster(pts, (0.0, 0.0), link_m=0.5).shape == pts.shape  # none joined


def test_a_surface_point_stands_for_the_disc_behind_it() -> None:
    from companion.sources.obstacles import disc_centres

    pts = np.array([[10.0, 0.0], [0.0, -3.0]])
    out = disc_centres(pts, (1.0, 1.0), radius_m=2.0)
    for p, c in zip(pts, out, strict=True):
        ray = p - np.array([1.0, 1.0])
        assert np.hypot(*(c - p)) == pytest.approx(2.0)  # radius_m further ...
        d = c - p
        assert ray[0] * d[1] - ray[1] * d[0] == pytest.approx(0.0, abs=1e-12)  # along the ray
        assert np.dot(ray, c - p) > 0.0


def _scan_returns(centres: list[tuple[float, float]], radius_m: float,
                  at: tuple[float, float] = (0.0, 0.0), noise_seed: int | None = None) -> Any:
    """One scan of the world's scanner (sim_vehicle.sensors) through the obstacle source."""
    from companion.mission import ObstacleSensor
    from sim_vehicle import sensors

    spec = ObstacleSensor()
    pos = np.asarray(at)
    r = sensors.ranges_m(spec, pos, 0.0, np.asarray(centres), np.full(len(centres), radius_m))
    noise = None if noise_seed is None else sensors.range_noise_m(spec, noise_seed, 0, 0, 0)
    scan = sensors.Scan(0, 1.0, sensors.encode_cm(spec, r, noise),
                        sensors.body_angle_offset_deg(spec))
    src = obstacles(hovering(at=at))
    src.receive(wire(scan.message(spec)), 10.0)
    return src.returns(10.0)


@pytest.mark.parametrize(("centre", "radius_m"), [((3.3, 20.7), 10.0), ((-5.1, 4.4), 1.0),
                                                  ((0.4, -2.2), 1.0)])
def test_a_scanned_disc_is_fitted_at_its_centre(centre: tuple[float, float],
                                                radius_m: float) -> None:
    from companion.sources.obstacles import disc_centres, fit_discs, nearest_per_cluster

    ret = _scan_returns([centre], radius_m)
    got, sigma = fit_discs(ret, radius_m)
    assert got.shape == (1, 2)
    assert np.hypot(*(got[0] - centre)) < 0.02  # only the cm rounding left
    assert 0.0 < sigma[0] < 0.1
    # The nearest return pushed along its sector's centre ray is off by a sector's width.
    old = disc_centres(nearest_per_cluster(ret.hit_ne, (0.0, 0.0), radius_m), (0.0, 0.0),
                       radius_m)
    assert np.hypot(*(old[0] - centre)) > 5 * np.hypot(*(got[0] - centre))


def test_a_noisy_scans_fit_is_within_its_sigma() -> None:
    from companion.sources.obstacles import fit_discs

    centre = np.array([2.0, 17.0])
    z = []
    for seed in range(20):
        got, sigma = fit_discs(_scan_returns([tuple(centre)], 10.0, noise_seed=seed), 10.0)
        assert got.shape == (1, 2)
        z.append(np.hypot(*(got[0] - centre)) / sigma[0])
    assert max(z) < 4.0  # a 2-D error within its per-axis sigma: p95 2.45, p99.9 3.7


def test_two_discs_closer_than_their_diameter_are_two_obstacles() -> None:
    from companion.sources.obstacles import fit_discs

    centres = [(6.0, -1.3), (6.5, 1.6)]  # surfaces 0.9 m apart: one group of returns
    got, _ = fit_discs(_scan_returns(centres, 1.0), 1.0)
    assert got.shape == (2, 2)
    for c in centres:
        assert np.hypot(*(got - c).T).min() < 0.05


def test_a_single_return_is_a_disc_on_its_ray_as_wide_as_its_wedge() -> None:
    from companion.sources.obstacles import fit_discs

    src = obstacles(hovering())
    dist = [UINT16_MAX] * 72
    dist[0] = 800  # straight ahead (north), 8 m, 5 degree sector
    src.receive(obstacle_distance(dist), 10.0)
    got, sigma = fit_discs(src.returns(10.0), 2.0)
    np.testing.assert_allclose(got, [[10.0, 0.0]], atol=1e-9)
    # across the ray: uniform over the wedge at the centre's distance
    assert sigma[0] == pytest.approx(10.0 * math.radians(5.0) / math.sqrt(12.0), rel=1e-6)
    assert fit_discs(obstacles(hovering()).returns(10.0), 2.0)[0].shape == (0, 2)


def test_scan_to_scan_the_fitted_centre_holds_still() -> None:
    from companion.mission import ObstacleSensor
    from tools.scan_fit import CASES, ESTIMATORS, measure

    case = CASES[1]  # goodson's 10 m disc passed 15 m from its centre, 5 cm range noise
    fit = measure(case, ObstacleSensor(), ESTIMATORS["fit"], range(1))
    old = measure(case, ObstacleSensor(), ESTIMATORS["old"], range(1))
    assert fit["split"] == 0
    assert fit["shift_p95"] < 0.3 < 1.0 < old["shift_p95"]
    assert fit["z_p95"] < 3.0


def test_sensors_mode_tracks_per_step_noise_whatever_the_world_draws() -> None:
    from companion.sources.compose import SENSOR_NOISE_MODEL, as_flown_on_sensors, with_noise_model

    mission = load(MISSIONS / "goodson.toml")
    assert mission.noise.model == "static"
    flown = as_flown_on_sensors(mission)
    assert flown.noise.model == SENSOR_NOISE_MODEL == "per_step"
    assert flown.noise.variance_m2 == mission.noise.variance_m2
    assert with_noise_model(flown, "static") == mission  # what tools.replay undoes and redoes
    assert as_flown_on_sensors(flown) is flown


@pytest.mark.parametrize(("yaw_rad", "at"), [(0.0733, (270.28, -213.50)),
                                            (-1.1666, (-46.00, 196.62)),
                                            (0.3075, (-283.46, 152.11)), (2.9, (0.0, 0.0))])
def test_a_single_ray_of_unknown_width_is_a_disc_anywhere_across_it(
        yaw_rad: float, at: tuple[float, float]) -> None:
    """DISTANCE_SENSOR without horizontal_fov (0, the field's default): the disc meets the
    ray anywhere across it, a finite sigma of 2R / sqrt(12). The centre's bearing off the ray
    by a rounding residue once took the ray for outside its wedge of width 0: sigma inf (the
    composed datagram rejected, the pilot holding) or about 1e6 m (every move inadmissible)."""
    from companion.sources.obstacles import fit_discs

    src = obstacles(hovering(yaw_rad, at))
    src.receive(distance_sensor(800, 0), 10.0)
    got, sigma = fit_discs(src.returns(10.0), 2.0)
    # (ATTITUDE and LOCAL_POSITION_NED carry float32s: micrometres here)
    np.testing.assert_allclose(got, [[at[0] + 10.0 * math.cos(yaw_rad),
                                      at[1] + 10.0 * math.sin(yaw_rad)]], atol=1e-4)
    assert sigma[0] == pytest.approx(4.0 / math.sqrt(12.0), rel=1e-6)
