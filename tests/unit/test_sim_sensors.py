"""The world's simulated sensors: the scanner model (OBSTACLE_DISTANCE), the team relay, the
ADS-B track, the GeoJSON perimeter writer, and their mission keys."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import shapely
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from shapely.geometry import Point, shape

from companion.frames import GeoPoint, LocalFrame
from companion.mission import Adsb, MissionError, ObstacleSensor, load, loads
from sim_vehicle import messages, perimeter, sensors
from sim_vehicle.adsb import RATE_HZ, AdsbTrack
from sim_vehicle.faults import Faults
from sim_vehicle.live_world import LiveWorld
from sim_vehicle.team import GPI_RATE_HZ, TeamRelay
from sim_vehicle.vehicle import DEFAULT_ORIGIN, Personality, Vehicle
from tests import MISSIONS

U16 = messages.UINT16_MAX
QUIET = ObstacleSensor(noise_sigma_m=0.0)  # 360 degrees in 72 sectors of 5, 0.2..12 m


def _sector_of(spec: ObstacleSensor, body_deg: float) -> int:
    """The sector whose wedge holds the body bearing ``body_deg``."""
    rel = (body_deg - sensors.body_angle_offset_deg(spec) + spec.increment_deg / 2) % 360.0
    return int(rel // spec.increment_deg)


def _with(mission, sensor=None, adsb=None):
    """``mission`` with another simulated sensor (and an ADS-B aircraft)."""
    world = replace(mission.world, obstacle_sensor=sensor or mission.world.obstacle_sensor,
                    adsb=adsb)
    return replace(mission, world=world)


def _scan(spec, pos, yaw, centres, radii):
    return sensors.encode_cm(spec, sensors.ranges_m(spec, np.asarray(pos, float), yaw,
                                                    np.asarray(centres, float),
                                                    np.asarray(radii, float)))


# --- the scanner ----------------------------------------------------------------------------

def test_a_disc_ahead_reads_its_near_surface_in_the_front_sectors():
    d = _scan(QUIET, [0, 0], 0.0, [[5.0, 0.0]], [1.0])
    assert len(d) == 72
    # The front is the edge between sectors 35 and 36 (centres -2.5 and +2.5 degrees).
    assert d[_sector_of(QUIET, -1.0)] == d[_sector_of(QUIET, 1.0)]
    assert 400 <= d[_sector_of(QUIET, 1.0)] <= 401  # 5 cos(2.5 deg) - ...: 4.0 m at the edge
    # Its angular half-width is asin(1/5) = 11.5 degrees: sectors up to 15 degrees see it.
    assert d[_sector_of(QUIET, 12.0)] < 1201
    assert d[_sector_of(QUIET, 17.5)] == 1201
    assert d[_sector_of(QUIET, 180.0)] == 1201  # nothing behind: max_distance + 1


def test_ranges_agree_with_dense_rays_against_shapely_circles():
    """An independent check: many rays per wedge, intersected with buffered points."""
    rng = np.random.default_rng(4)
    centres = rng.uniform(-10, 10, size=(6, 2))
    radii = rng.uniform(0.3, 1.5, size=6)
    pos = np.array([0.3, -0.2])
    keep = np.linalg.norm(centres - pos, axis=1) > radii + 0.1
    centres, radii = centres[keep], radii[keep]
    yaw = 0.7
    got = sensors.ranges_m(QUIET, pos, yaw, centres, radii)
    discs = shapely.union_all([Point(c[1], c[0]).buffer(r, quad_segs=64)
                               for c, r in zip(centres, radii, strict=True)])
    bearings = sensors.sector_bearings_rad(QUIET, yaw)
    half = math.radians(QUIET.increment_deg) / 2
    rays_per_wedge = 101
    a = (bearings[:, None] + np.linspace(-half, half, rays_per_wedge)[None, :]).ravel()
    ends = np.stack([pos[1] + 50 * np.sin(a), pos[0] + 50 * np.cos(a)], axis=-1)
    rays = shapely.linestrings(np.stack([np.broadcast_to([pos[1], pos[0]], ends.shape), ends],
                                        axis=1))
    hits = shapely.intersection(rays, discs)
    dist = np.where(shapely.is_empty(hits), np.inf, shapely.distance(Point(pos[1], pos[0]), hits))
    best = dist.reshape(len(bearings), rays_per_wedge).min(axis=1)
    finite = np.isfinite(best)
    assert np.array_equal(np.isfinite(got), finite)
    assert finite.any()
    assert got[finite] == pytest.approx(best[finite], abs=0.02)


def test_a_nearer_obstacle_hides_the_one_behind_it():
    near_only = _scan(QUIET, [0, 0], 0.0, [[4.0, 0.0]], [1.0])
    both = _scan(QUIET, [0, 0], 0.0, [[4.0, 0.0], [9.0, 0.0]], [1.0, 1.0])
    assert both == near_only  # the far disc (half-width 6.4 deg) is inside the near's shadow
    far_only = _scan(QUIET, [0, 0], 0.0, [[9.0, 0.0]], [1.0])
    assert far_only != near_only
    # Beside the shadow, the far one is seen: a wide far disc sticks out of a narrow near one.
    wide_far = _scan(QUIET, [0, 0], 0.0, [[4.0, 0.0], [9.0, 0.0]], [0.3, 3.0])
    assert wide_far[_sector_of(QUIET, 1.0)] < 400  # the near one, in front
    assert 600 < wide_far[_sector_of(QUIET, 12.0)] < 1201  # the far one, at its side


def test_out_of_range_and_too_close_encodings():
    spec = replace(QUIET, max_distance_m=6.0, min_distance_m=0.5)
    far = _scan(spec, [0, 0], 0.0, [[8.0, 0.0]], [1.0])
    assert set(far) == {601}  # nothing within 6 m anywhere: max_distance + 1 (cm)
    close = _scan(spec, [0, 0], 0.0, [[1.2, 0.0]], [1.0])
    assert close[_sector_of(spec, 1.0)] == 50  # 0.2 m away: the scanner saturates at min
    assert min(close) == 50
    inside = _scan(spec, [0, 0], 0.0, [[0.3, 0.0]], [1.0])
    assert set(inside) == {50}  # inside an obstacle: every sector at min, never below


def test_a_narrow_field_of_view_leaves_the_other_elements_unknown():
    spec = replace(QUIET, fov_deg=90.0, increment_deg=2.0)  # 45 sectors
    assert spec.sectors == 45
    assert sensors.body_angle_offset_deg(spec) == -44.0
    d = _scan(spec, [0, 0], 0.0, [[-5.0, 0.0], [0.0, 5.0]], [1.0, 1.0])
    assert d[45:] == [U16] * 27  # past the field of view: UINT16_MAX, unknown / not used
    assert set(d[:45]) == {1201}  # behind and at 90 degrees right: outside the 90 degree view
    ahead = _scan(spec, [0, 0], 0.0, [[5.0, 0.0]], [1.0])
    assert min(ahead[:45]) == 400


def test_yaw_turns_the_body_frame_and_local_ned_adds_it_to_the_offset():
    # Facing east, an obstacle to the north is on the left: body bearing -90 degrees.
    d = _scan(QUIET, [0, 0], math.pi / 2, [[5.0, 0.0]], [1.0])
    assert d[_sector_of(QUIET, -89.0)] == 400
    assert d[_sector_of(QUIET, 89.0)] == 1201
    m = _with(load(str(MISSIONS / "fig2.toml")), replace(QUIET, frame="local_ned"))
    model = sensors.SensorModel(m)
    pos = np.array([[0.0, 0.0, -10.0], [0.0, 4.0, -10.0]])
    scans = model.poll(0.0, pos, np.array([math.pi / 2, 0.0]), np.zeros((0, 2)))
    assert scans[0].angle_offset_deg == pytest.approx(90.0 - 177.5)
    assert scans[1].angle_offset_deg == pytest.approx(-177.5)
    msg = scans[0].message(model.spec)
    assert msg.frame == mavlink.MAV_FRAME_LOCAL_NED


def test_noise_is_seeded_and_per_scan():
    spec = replace(QUIET, noise_sigma_m=0.1)
    a = sensors.range_noise_m(spec, 11, 0, 1, 5)
    assert np.array_equal(a, sensors.range_noise_m(spec, 11, 0, 1, 5))
    assert not np.array_equal(a, sensors.range_noise_m(spec, 11, 0, 1, 6))
    assert not np.array_equal(a, sensors.range_noise_m(spec, 11, 0, 2, 5))
    many = np.concatenate([sensors.range_noise_m(spec, 11, 0, 0, k) for k in range(200)])
    assert abs(many.mean()) < 0.01
    assert many.std() == pytest.approx(0.1, rel=0.05)
    assert not sensors.range_noise_m(QUIET, 11, 0, 0, 0).any()


def test_model_scans_at_its_rate_and_sees_drones_only_when_asked():
    m = _with(load(str(MISSIONS / "fig2.toml")), QUIET)
    pos = np.array([[0.0, 0.0, -10.0], [0.0, 3.0, -10.0]])  # uav2 3 m east of uav1
    yaws = np.zeros(2)
    model = sensors.SensorModel(m)
    n = sum(len(model.poll(k * 0.02, pos, yaws, np.zeros((0, 2)))) for k in range(50))
    assert n == 2 * 10  # 1 s at 10 Hz, two drones
    blind = sensors.SensorModel(m).poll(0.0, pos, yaws, np.zeros((0, 2)))
    assert set(blind[0].distances_cm) == {1201}
    m2 = _with(m, replace(QUIET, sees_drones=True))
    seen = sensors.SensorModel(m2).poll(0.0, pos, yaws, np.zeros((0, 2)))
    east = _sector_of(QUIET, 89.0)
    assert seen[0].distances_cm[east] == round((3.0 - sensors.DRONE_RADIUS_M) * 100)


def test_obstacle_distance_message_round_trips_through_pymavlink():
    m = _with(load(str(MISSIONS / "fig2.toml")), replace(QUIET, increment_deg=2.5, fov_deg=90.0))
    scan = sensors.SensorModel(m).poll(1.5, np.zeros((2, 3)), np.zeros(2), np.zeros((0, 2)))[0]
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = mavlink.MAVLink(None).parse_buffer(scan.message(m.world.obstacle_sensor).pack(mav))
    assert out is not None
    msg = out[0]
    assert msg.get_type() == "OBSTACLE_DISTANCE"
    assert msg.time_usec == 1_500_000
    assert msg.increment_f == pytest.approx(2.5)
    assert msg.increment == 2  # whole degrees, for readers of the old field
    assert msg.angle_offset == pytest.approx(-43.75)
    assert (msg.min_distance, msg.max_distance) == (20, 1200)
    assert msg.frame == mavlink.MAV_FRAME_BODY_FRD
    assert list(msg.distances) == scan.distances_cm
    assert list(msg.distances[36:]) == [U16] * 36


def test_live_world_obstacles_are_what_the_model_scans():
    m = _with(load(str(MISSIONS / "default.toml")), QUIET)
    w = LiveWorld(m)
    pos = np.array([[d.start[0], d.start[1], -10.0] for d in m.drones])
    for k in range(200):
        w.step(k * 0.1, pos)  # the obstacles walk (default.toml: mobile)
    scan = sensors.SensorModel(m).poll(20.0, pos, np.zeros(3), w.obstacles[0])
    r = m.obstacles.collision_radius_m
    for i in range(3):
        true = np.linalg.norm(w.obstacles[0] - pos[i, :2], axis=1) - r
        nearest = min(scan[i].distances_cm) / 100
        if true.min() <= m.world.obstacle_sensor.max_distance_m:
            assert nearest == pytest.approx(true.min(), abs=0.011)


# --- the team relay ---------------------------------------------------------------------------

def _vehicles(n=3):
    return [Vehicle(Personality.PX4, system_id=i + 1, startup_s=0.0, start_east_m=4.0 * i)
            for i in range(n)]


def _decode(data: bytes):
    out = mavlink.MAVLink(None).parse_buffer(data)
    assert out is not None
    return out[0]


def test_relay_sends_every_vehicle_to_every_other_at_its_rates():
    vs = _vehicles()
    relay = TeamRelay(vs)
    got: dict[tuple[int, str, int], int] = {}
    t = 0.0
    while t < 2.0 - 1e-9:
        for v in vs:
            v.advance(t)
        for dest, data in relay.poll(t):
            msg = _decode(data)
            key = (dest, msg.get_type(), msg.get_srcSystem())
            got[key] = got.get(key, 0) + 1
        t += 0.02
    assert {(d, s) for d, _, s in got} == {(d, s) for d in range(3) for s in (1, 2, 3)
                                           if s != d + 1}  # never a vehicle's own frames
    assert got[(0, "GLOBAL_POSITION_INT", 2)] == round(2.0 * GPI_RATE_HZ)
    assert got[(0, "HEARTBEAT", 3)] == 2
    assert relay.counters.sent == sum(got.values())


def test_relay_positions_are_the_vehicles_own():
    vs = _vehicles(2)
    for v in vs:
        v.advance(0.0)
    frames = [(d, _decode(b)) for d, b in TeamRelay(vs).poll(0.0)]
    gpi = next(m for d, m in frames if d == 0 and m.get_type() == "GLOBAL_POSITION_INT")
    own = messages.global_position_int(vs[1], 0.0, 0.0)
    assert (gpi.lat, gpi.lon, gpi.alt) == (own.lat, own.lon, own.alt)
    assert gpi.get_srcSystem() == 2


def test_relay_applies_loss_and_delay():
    vs = _vehicles(2)
    for v in vs:
        v.advance(0.0)
    lost = TeamRelay(vs, Faults(loss_p=1.0))
    assert lost.poll(0.0) == []
    assert lost.counters.dropped == 4  # 2 vehicles x (GPI + HEARTBEAT) x 1 other
    late = TeamRelay(vs, Faults(delay_ms=150.0))
    assert late.poll(0.0) == []
    assert late.next_deadline_s() == pytest.approx(0.15)
    assert late.poll(0.1) == []
    assert len(late.poll(0.15)) == 4
    a = TeamRelay(vs, Faults(loss_p=0.5), seed=3)
    b = TeamRelay(vs, Faults(loss_p=0.5), seed=3)
    seq_a = [len(a.poll(k * 0.2)) for k in range(20)]
    assert seq_a == [len(b.poll(k * 0.2)) for k in range(20)]  # seeded: the same losses
    assert 0 < sum(seq_a) < 20 * 2 + 10


def test_relay_frames_are_signed_and_accepted_by_a_keyed_receiver():
    import time as _time

    from companion.wire.codec import signing_timestamp_10us

    key = bytes(range(32))
    vs = _vehicles(2)
    for v in vs:
        v.advance(0.0)
    now_10us = signing_timestamp_10us(_time.time())
    frames = TeamRelay(vs, signing_key=key, signing_timestamp_10us=now_10us).poll(0.0)
    rx = mavlink.MAVLink(None)
    rx.signing.secret_key = key
    rx.signing.timestamp = now_10us
    rx.signing.allow_unsigned_callback = lambda *_: False
    got = [m for _, data in frames for m in (rx.parse_buffer(data) or [])]
    assert len(got) == len(frames) == 4
    assert rx.signing.badsig_count == 0
    assert all(m.get_signed() for m in got)


# --- the ADS-B track --------------------------------------------------------------------------

def test_adsb_track_flies_its_line_and_reports_it():
    frame = LocalFrame(GeoPoint(47.0, 8.0, 500.0))
    spec = Adsb(start=(-2000.0, 100.0), heading_deg=0.0, speed_m_s=40.0, altitude_m=120.0,
                climb_m_s=-1.0, start_s=10.0, callsign="HELO7")
    track = AdsbTrack(spec, frame)
    assert track.poll(5.0) is None  # not heard before start_s
    msg = track.poll(60.0)
    assert msg is not None
    ne = frame.latlon_to_ne(msg.lat / 1e7, msg.lon / 1e7)
    assert ne[0] == pytest.approx(-2000.0 + 40.0 * 50.0, abs=0.02)
    assert ne[1] == pytest.approx(100.0, abs=0.02)
    assert msg.altitude == round((500.0 + 120.0 - 50.0) * 1000)
    assert msg.altitude_type == mavlink.ADSB_ALTITUDE_TYPE_GEOMETRIC
    assert (msg.heading, msg.hor_velocity, msg.ver_velocity) == (0, 4000, -100)
    assert msg.callsign == "HELO7"
    assert msg.ICAO_address == spec.icao_address
    for flag in (mavlink.ADSB_FLAGS_VALID_COORDS, mavlink.ADSB_FLAGS_VALID_ALTITUDE,
                 mavlink.ADSB_FLAGS_VALID_HEADING, mavlink.ADSB_FLAGS_VALID_VELOCITY,
                 mavlink.ADSB_FLAGS_VALID_CALLSIGN):
        assert msg.flags & flag
    assert not msg.flags & mavlink.ADSB_FLAGS_SIMULATED
    sent = sum(track.poll(60.0 + k * 0.02) is not None for k in range(1, 51))
    assert sent == round(RATE_HZ)  # one second more
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    assert mavlink.MAVLink(None).parse_buffer(msg.pack(mav))[0].callsign == "HELO7"
    assert track.poll(10_000.0) is None  # long gone: out of reception range


# --- the perimeter file -----------------------------------------------------------------------

FRAME = LocalFrame(GeoPoint(DEFAULT_ORIGIN.lat_deg, DEFAULT_ORIGIN.lon_deg, 0.0))


def test_perimeter_is_valid_geojson_with_ccw_rings(tmp_path: Path):
    ring_cw = np.array([[0.0, 0.0], [0.0, 10.0], [-10.0, 10.0], [-10.0, 0.0]])  # n, e
    path = tmp_path / "fire.geojson"
    w = perimeter.PerimeterWriter(path, FRAME, "t")
    assert w.poll(0.0, [ring_cw])
    doc = json.loads(path.read_text())
    geom = shape(doc["features"][0]["geometry"])
    assert geom.geom_type == "Polygon"
    assert geom.is_valid
    assert geom.exterior.is_ccw
    assert doc["features"][0]["properties"]["t_s"] == 0.0
    lon, lat = geom.exterior.coords[0]
    back = FRAME.latlon_to_ne(lat, lon)
    assert min(np.linalg.norm(ring_cw - back, axis=1)) < 0.02
    area_m2 = shapely.Polygon(FRAME.latlon_to_ne(
        np.array(geom.exterior.coords)[:, 1], np.array(geom.exterior.coords)[:, 0])).area
    assert area_m2 == pytest.approx(100.0, rel=1e-3)
    two = [ring_cw, ring_cw + 50.0]
    assert w.poll(1.0, two)
    multi = shape(json.loads(path.read_text())["features"][0]["geometry"])
    assert multi.geom_type == "MultiPolygon"
    assert multi.is_valid
    assert len(multi.geoms) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fire.geojson"]  # no temp left


def test_perimeter_follows_the_world_fire(tmp_path: Path):
    m = load(str(MISSIONS / "default.toml"))  # drifts east at 0.1 m/s for 60 s
    w = LiveWorld(m)
    path = tmp_path / "fire.geojson"
    writer = perimeter.PerimeterWriter(path, FRAME, m.name)
    centroids = []
    for t in (0.0, 30.0, 60.0, 90.0):
        wrote = writer.poll(t, w.fire_rings(t))
        assert wrote == (t <= 60.0)  # stopped after 60 s: the file stands
        g = shape(json.loads(path.read_text())["features"][0]["geometry"])
        centroids.append(FRAME.latlon_to_ne(g.centroid.y, g.centroid.x))
    assert centroids[2][1] - centroids[0][1] == pytest.approx(6.0, abs=0.05)
    static = perimeter.PerimeterWriter(tmp_path / "s.geojson", FRAME, moving=False)
    assert static.poll(0.0, w.fire_rings(0.0))
    assert static.next_deadline_s() is None
    assert not static.poll(5.0, w.fire_rings(5.0))


def test_atomic_write_keeps_the_old_file_when_writing_fails(tmp_path: Path, monkeypatch):
    path = tmp_path / "fire.geojson"
    perimeter.write_atomic(path, "old\n")

    def broken(_fd: int) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(perimeter.os, "fsync", broken)
    with pytest.raises(OSError, match="disk full"):
        perimeter.write_atomic(path, "new\n")
    assert path.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["fire.geojson"]


def test_a_vanished_fire_leaves_the_file_as_it_was(tmp_path: Path):
    w = perimeter.PerimeterWriter(tmp_path / "f.geojson", FRAME)
    assert perimeter.perimeter_geojson([np.zeros((4, 2))], FRAME, 0.0) is None
    assert not w.poll(0.0, [np.zeros((4, 2))])
    assert w.skipped == 1


# --- mission keys -----------------------------------------------------------------------------

BASE = (MISSIONS / "fig2.toml").read_text()


@pytest.mark.parametrize(("extra", "key", "line"), [
    ("[world.obstacle_sensor]\nfov_deg = 87.0\n", "world.obstacle_sensor.increment_deg", None),
    ("[world.obstacle_sensor]\nincrement_deg = 2.0\n", "world.obstacle_sensor.increment_deg", 2),
    ("[world.obstacle_sensor]\nmax_distance_m = 700.0\n", "world.obstacle_sensor.max_distance_m",
     2),
    ("[world.obstacle_sensor]\nmin_distance_m = 20.0\n", "world.obstacle_sensor.min_distance_m", 2),
    ("[world.obstacle_sensor]\nframe = \"global\"\n", "world.obstacle_sensor.frame", 2),
    ("[world.obstacle_sensor]\nrange_m = 3\n", "world.obstacle_sensor.range_m", 2),
    ("[world.adsb]\nspeed_m_s = 3.0\n", "world.adsb.start", None),
    ("[world.adsb]\nstart = [0.0, 0.0]\ncallsign = \"TOOLONG123\"\n", "world.adsb.callsign", 3),
    ("[world.adsb]\nstart = [0.0, 0.0]\nicao_address = 16777216\n", "world.adsb.icao_address", 3),
    ("[world.adsb]\nstart = [0.0, 0.0]\nsquawk = 1289\n", "world.adsb.squawk", 3),
])
def test_sensor_and_adsb_keys_are_checked(extra, key, line):
    text = BASE + "\n" + extra
    first = len(BASE.splitlines()) + 1  # the blank line; the table header is next
    with pytest.raises(MissionError) as err:
        loads(text, "m.toml")
    assert err.value.key == key
    if line is not None:
        assert err.value.line == first + line


def test_sensor_and_adsb_keys_load():
    m = loads(BASE + "\n[world.obstacle_sensor]\nfov_deg = 90.0\nincrement_deg = 2.0\n"
              "sees_drones = true\n[world.adsb]\nstart = [-500.0, 0.0]\ncallsign = \"HELO7\"\n",
              "m.toml")
    sensor, adsb = m.world.obstacle_sensor, m.world.adsb
    assert (sensor.sectors, sensor.sees_drones) == (45, True)
    assert adsb is not None
    assert (adsb.start, adsb.callsign) == ((-500.0, 0.0), "HELO7")
    plain = load(str(MISSIONS / "fig2.toml"))
    assert plain.world.adsb is None
    assert plain.world.obstacle_sensor == ObstacleSensor()


# --- the fleet's wiring and the world's feed (no socket: the team link is left out here) ------

def test_fleet_wiring_of_each_perception_mode(tmp_path: Path, monkeypatch):
    from tools import fleet

    bases = iter([30000, 31000, 32000])
    monkeypatch.setattr(fleet, "free_block", lambda n: next(bases))
    dg = fleet.perception_wiring("datagram", 3, tmp_path)
    assert dg.sim_argv == ["--perception-port-base", "30000"]
    assert dg.companion(2) == ["--perception", "udpin:127.0.0.1:30002"]
    se = fleet.perception_wiring("sensors", 3, tmp_path)
    assert se.sim_argv == ["--perception-port-base", "31000", "--no-datagrams", "--sensors",
                           "--team-port-base", "32000", "--fire-file",
                           str(tmp_path / "fire.geojson")]
    assert se.companion(1) == ["--perception", "sensors", "--team", "udpin:127.0.0.1:32001",
                               "--fire", str(tmp_path / "fire.geojson")]
    with pytest.raises(ValueError, match="perception"):
        fleet.perception_wiring("lidar", 3, tmp_path)


def test_sim_vehicle_parses_the_sensor_options_and_refuses_them_world_only(capsys):
    from sim_vehicle.cli import main, parse_args

    a = parse_args(["m.toml", "--sensors", "--team-port-base", "4000", "--fire-file", "f.json",
                    "--no-datagrams"])
    assert (a.sensors, a.team_port_base, str(a.fire_file), a.no_datagrams) == (
        True, 4000, "f.json", True)
    b = parse_args(["m.toml"])
    assert (b.sensors, b.team_port_base, b.fire_file, b.no_datagrams) == (False, None, None,
                                                                          False)
    assert main([str(MISSIONS / "fig2.toml"), "--world-only", "--sensors"]) == 2
    assert "not --world-only" in capsys.readouterr().err


class _Links:
    """What the feed hands the server: per vehicle index, the messages in order."""

    def __init__(self) -> None:
        self.sent: list[tuple[int, object]] = []

    def send_from_vehicle(self, index: int, msg: object) -> None:
        self.sent.append((index, msg))


def test_feed_puts_scans_and_traffic_on_the_vehicle_links(tmp_path: Path):
    from sim_vehicle.cli import build_vehicles
    from sim_vehicle.sensor_feed import SensorFeed

    m = _with(load(str(MISSIONS / "small.toml")), QUIET, Adsb(start=(-100.0, 0.0), heading_deg=0.0))
    vehicles = build_vehicles(m, "px4", startup_s=0.0)
    world = LiveWorld(m)
    links = _Links()
    fire = tmp_path / "fire.geojson"
    feed = SensorFeed(world, links, vehicles, obstacle_sensor=True, fire_file=fire)
    assert fire.exists()  # before any companion starts
    t = 0.0
    while t < 1.0 - 1e-9:
        for v in vehicles:
            v.advance(t)
        world.step(t, np.array([v.position_ned for v in vehicles]))
        feed.on_step(t)
        t += 0.02
    kinds = [(i, msg.get_type()) for i, msg in links.sent]
    assert kinds.count((0, "OBSTACLE_DISTANCE")) == 10
    assert kinds.count((1, "OBSTACLE_DISTANCE")) == 10
    assert kinds.count((0, "ADSB_VEHICLE")) == kinds.count((1, "ADSB_VEHICLE")) == 2
    od = next(msg for i, msg in links.sent if i == 0 and msg.get_type() == "OBSTACLE_DISTANCE")
    # Drone a at (0, -4) facing north; the obstacle at (6.3, 0.7) r 0.8, 36.7 deg right.
    j = int(np.argmin(od.distances))
    assert abs(od.angle_offset + j * od.increment_f - 36.7) <= 5.0
    assert od.distances[j] == round((math.hypot(6.3, 4.7) - 0.8) * 100)  # no noise here
    assert feed.summary() == {"obstacle_distance_sent": 20, "adsb_sent": 2,
                              "perimeter_writes": 1}
    assert feed.next_deadline_s() == pytest.approx(1.0)
