"""The live world: perception datagrams, collision events, and agreement with episodes."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from companion.mission import load
from sim_vehicle import episodes
from sim_vehicle.live_world import LiveWorld
from tests import MISSIONS


def _positions(mission, down_m=-10.0):
    return np.array([[d.start[0], d.start[1], down_m] for d in mission.drones])


def test_datagram_follows_schema_1():
    m = load(str(MISSIONS / "fig2.toml"))
    w = LiveWorld(m)
    out = w.step(0.0, _positions(m))
    assert [i for i, _ in out] == [0, 1]
    rec = json.loads(out[0][1])
    assert rec["schema"] == 1
    assert rec["drone_id"] == "uav1"
    assert rec["seq"] == 1
    assert len(rec["obstacles"]) == len(m.obstacles.points)
    assert rec["drones"] == [[0.0, 4.0]]  # the other drone only, no noise in fig2
    assert len(rec["front"]) == 1
    assert len(rec["front"][0]) == 4


def test_perception_rate_follows_sim_time():
    m = load(str(MISSIONS / "fig2.toml"))  # 10 Hz perception
    w = LiveWorld(m)
    sent = sum(len(w.step(t * 0.01, _positions(m))) for t in range(100))  # 1 s in 10 ms steps
    assert sent == 2 * 10


def test_static_noise_matches_the_episode_engine():
    m = replace(load(str(MISSIONS / "fig4.toml")))
    w = LiveWorld(m, episode_id=0)
    r = episodes.run(m, [0], max_steps=1)
    np.testing.assert_array_equal(w.believed_t0, r.believed_obstacles[0])
    rec = json.loads(w.step(0.0, _positions(m))[1][1])
    np.testing.assert_allclose(rec["obstacles"], r.believed_obstacles[0, 1], atol=1e-4)


def test_case_ii_sends_only_what_is_near():
    m = load(str(MISSIONS / "fig7.toml"))  # case II, sensing 2 m, step 1 m: send range 4 m
    w = LiveWorld(m)
    pos = _positions(m)
    pos[0, :2] = [8.5, -5.0]  # 2.3 m from the obstacle at (8.5, -2.7)
    rec = json.loads(w.step(0.0, pos)[0][1])
    truth = np.asarray(m.obstacles.points)
    near = np.linalg.norm(truth - pos[0, :2], axis=1) <= 4.0
    assert len(rec["obstacles"]) == int(near.sum()) >= 1
    assert rec["drones"] == []  # the other drone is 9 m away


def test_collision_counted_once_per_contact_and_only_airborne():
    m = load(str(MISSIONS / "fig2.toml"))
    w = LiveWorld(m)
    pos = _positions(m)
    ob = m.obstacles.points[0]
    pos[0, :2] = [ob[0] + 0.5, ob[1]]  # inside the 1 m collision radius
    pos[0, 2] = 0.0  # on the ground: not counted
    w.step(0.0, pos)
    assert w.collisions == []
    pos[0, 2] = -10.0
    for t in (0.1, 0.2, 0.3):
        w.step(t, pos)
    assert len(w.collisions) == 1
    c = w.collisions[0]
    assert (c.drone, c.kind, c.other) == ("uav1", "obstacle", 0)
    assert math.isclose(c.distance_m, 0.5, abs_tol=1e-9)
    pos[0, :2] = [ob[0] + 3.0, ob[1]]  # leave, then touch again: a second event
    w.step(0.4, pos)
    pos[0, :2] = [ob[0] - 0.2, ob[1]]
    w.step(0.5, pos)
    assert len(w.collisions) == 2
    assert math.isclose(w.min_obstacle_m[0], 0.2, abs_tol=1e-9)


def test_mobile_obstacles_walk_once_per_decision_period():
    m = load(str(MISSIONS / "fig7.toml"))  # decision period 1 s
    w = LiveWorld(m)
    start = w.obstacles.copy()
    w.step(0.5, _positions(m))
    np.testing.assert_array_equal(w.obstacles, start)
    w.step(3.2, _positions(m))
    assert w.walk_steps == 3
    moved = np.abs(w.obstacles - start).sum(axis=-1)
    # Each step moves 0 or 1 m along one axis: after 3 steps, at most 3 m (L1), on the grid.
    assert np.all(moved <= 3.0 + 1e-9)
    np.testing.assert_allclose(moved, np.round(moved))


# --- frames: each drone's perception in its vehicle's local frame (docs/perception.md) -----

def _vehicle_frame_of(origin):
    from companion.frames import LocalFrame
    return LocalFrame(origin)


def _to_vehicle(mframe, vframe, ne):
    ll = mframe.ne_to_latlon(np.asarray(ne, dtype=np.float64))
    return vframe.latlon_to_ne(ll[..., 0], ll[..., 1])


def test_mock_vehicles_at_the_mission_origin_get_the_mission_frame_bit_for_bit():
    from sim_vehicle.live_world import origin_as_sent

    m = load(str(MISSIONS / "goodson.toml"))
    assert m.origin is not None
    plain = LiveWorld(m)
    sent = LiveWorld(m, vehicle_origins=[origin_as_sent(m.origin)] * len(m.drones))
    assert all(f is not None and f.identity for f in sent.frames)
    for t in (0.0, 0.5, 1.0):
        assert plain.step(t, _positions(m)) == sent.step(t, _positions(m))


def test_a_vehicle_with_its_own_origin_gets_the_mission_converted_into_its_frame():
    from companion.frames import PositionNed

    m = load(str(MISSIONS / "goodson.toml"))
    mframe = m.frame
    # Vehicle 0's origin is its launch point (as PX4 at boot), 150 m west of the mission's.
    o0 = mframe.to_geo(PositionNed(m.drones[0].start[0], m.drones[0].start[1], 0.0))
    origins = [o0] + [m.origin] * (len(m.drones) - 1)
    w = LiveWorld(m, vehicle_origins=origins)
    ref = LiveWorld(m)
    pos = _positions(m)
    got = dict(w.step(0.0, pos))
    base = dict(ref.step(0.0, pos))
    assert got[1] == base[1]  # at the mission origin: as it was
    rec, mis = json.loads(got[0]), json.loads(base[0])
    v0 = _vehicle_frame_of(o0)
    np.testing.assert_allclose(rec["obstacles"], _to_vehicle(mframe, v0, mis["obstacles"]),
                               atol=2e-4)
    np.testing.assert_allclose(rec["drones"], _to_vehicle(mframe, v0, mis["drones"]), atol=2e-4)
    for ring, mring in zip(rec["front"], mis["front"], strict=True):
        np.testing.assert_allclose(ring, _to_vehicle(mframe, v0, mring), atol=2e-4)
    # The offset is the origin difference: about 150 m east.
    np.testing.assert_allclose(np.asarray(mis["obstacles"]) - rec["obstacles"],
                               [[0.0, -150.0]] * len(rec["obstacles"]), atol=0.05)


def test_no_perception_for_a_vehicle_whose_origin_is_unknown():
    m = load(str(MISSIONS / "goodson.toml"))
    n = len(m.drones)
    w = LiveWorld(m, vehicle_origins=[None] + [m.origin] * (n - 1))
    assert not w.perceiving(0)
    assert [i for i, _ in w.step(0.0, _positions(m))] == list(range(1, n))
    assert w.held == [1] + [0] * (n - 1)
    w.set_vehicle_origin(0, m.origin)
    out = dict(w.step(1.0, _positions(m)))
    assert sorted(out) == list(range(n))
    assert json.loads(out[0])["seq"] == 1  # the first datagram it gets


def test_a_local_mission_needs_no_vehicle_origin():
    m = load(str(MISSIONS / "fig2.toml"))
    w = LiveWorld(m, vehicle_origins=[None, None])
    assert w.perceiving(0)
    assert w.perceiving(1)
    assert dict(w.step(0.0, _positions(m))) == dict(LiveWorld(m).step(0.0, _positions(m)))


def test_home_position_gives_the_origin_it_is_measured_from():
    from companion.frames import GeoPoint, LocalFrame, PositionNed, origin_from_home

    origin = GeoPoint(43.7641234, -116.6254321, 752.0)
    for x, y, z in ((0.0, 0.0, 0.0), (120.0, -340.0, -3.5), (-2500.0, 1800.0, 12.0)):
        home = LocalFrame(origin).to_geo(PositionNed(x, y, z))
        got = origin_from_home(home, x, y, z)
        p = LocalFrame(got).to_ned(home)
        assert math.hypot(p.north_m - x, p.east_m - y) < 1e-5
        assert math.isclose(got.alt_amsl_m, origin.alt_amsl_m, abs_tol=1e-9)
        assert abs(got.lat_deg - origin.lat_deg) < 1e-9
        assert abs(got.lon_deg - origin.lon_deg) < 1e-9


def test_telemetry_prefers_gps_global_origin_and_places_positions_in_the_mission_frame():
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    from companion.frames import GeoPoint, LocalFrame, PositionNed
    from sim_vehicle.telemetry import VehicleTrack

    m = load(str(MISSIONS / "goodson.toml"))
    track = VehicleTrack(m, 0)
    assert track.origin is None
    mav = mavlink.MAVLink(None, srcSystem=m.drones[0].system_id, srcComponent=1)

    def msg(built):
        return mav.parse_char(built.pack(mav))

    vo = GeoPoint(43.7700000, -116.6125000, 760.0)
    home = LocalFrame(vo).to_geo(PositionNed(10.0, -20.0, 0.0))
    track.on_message(msg(mavlink.MAVLink_home_position_message(
        round(home.lat_deg * 1e7), round(home.lon_deg * 1e7), round(home.alt_amsl_m * 1000),
        10.0, -20.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)), 0.0)
    got, source = track.origin
    assert source == "HOME_POSITION"
    assert LocalFrame(got).to_ned(vo).north_m == pytest.approx(0.0, abs=0.02)  # degE7 rounding
    track.on_message(msg(mavlink.MAVLink_gps_global_origin_message(
        437700000, -1166125000, 760000)), 0.0)
    assert track.origin == (GeoPoint(43.77, -116.6125, 760.0), "GPS_GLOBAL_ORIGIN")
    here = m.frame.to_geo(PositionNed(50.0, -30.0, 0.0))
    track.on_message(msg(mavlink.MAVLink_global_position_int_message(
        0, round(here.lat_deg * 1e7), round(here.lon_deg * 1e7), 790000, 30000, 0, 0, 0, 0)),
        1.0)
    np.testing.assert_allclose(track.position, [50.0, -30.0, -30.0], atol=0.02)
    other = mavlink.MAVLink(None, srcSystem=99, srcComponent=1)
    track.on_message(other.parse_char(
        mavlink.MAVLink_gps_global_origin_message(0, 0, 0).pack(other)), 2.0)
    assert track.origin[0] == GeoPoint(43.77, -116.6125, 760.0)  # another system: ignored
