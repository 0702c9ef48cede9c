"""The sans-I/O Pilot: decision timing, holds, clamp, settle/monitor/end, and determinism."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companion.core import Action
from companion.mission import Mission, load, loads
from companion.perception import Percept, PerceptionFeed, Rejection, datagram
from companion.pilot import FrameMap, Pilot, PilotDecision
from sim_vehicle import episodes
from tests import MISSIONS

FIG2 = str(MISSIONS / "fig2.toml")


def _percept(feed: PerceptionFeed, mission: Mission, now_s: float, seq: int,
             drones: object = ()) -> Percept | Rejection:
    obstacles = np.asarray(mission.obstacles.points)
    rings = [np.asarray(r) for r in mission.fire.rings]
    return feed.receive(datagram(feed.drone_id, seq, now_s, obstacles, drones, rings), now_s)


def _started_fig2() -> tuple[Mission, Pilot, PerceptionFeed]:
    """fig2's uav1, started at its cell (0, -4) at t = 0, with its perception feed."""
    mission = load(FIG2)
    pilot = Pilot(mission, "uav1")
    pilot.start(0.0, 0.0, -4.0)
    return mission, pilot, PerceptionFeed("uav1")


def _fly(mission: Mission, pilot: Pilot, steps: int, others: list[np.ndarray] | None = None,
         dt_s: float | None = None) -> list[PilotDecision]:
    """Ideal moves: the vehicle is at every target at once; one observation per period."""
    feed = PerceptionFeed(pilot.drone_id, mission.companion.stale_after_s)
    dt = mission.decision_period_s if dt_s is None else dt_s
    now = 0.0
    pilot.start(now, *mission.drone(pilot.drone_id).start)
    out: list[PilotDecision] = []
    for k in range(steps):
        drones = [] if others is None else others[len(out)]
        pilot.on_perception(_percept(feed, mission, now, k, drones), now)
        dec = pilot.poll(now)
        if dec is not None:
            out.append(dec)
            pilot.on_position(float(dec.target[0]), float(dec.target[1]), dec.down_m, now)
        if pilot.settled:
            break
        now += dt
    return out


def test_same_decisions_as_episode_zero_of_the_sweep_engine() -> None:
    mission = load(FIG2)
    mission = dataclasses.replace(
        mission, companion=dataclasses.replace(mission.companion, settle_decisions=10_000))
    run = episodes.run(mission, [0], record=True)
    assert run.paths is not None
    assert run.actions is not None
    n = int(run.steps[0])
    others = [run.paths[t, 0, 1][None, :] for t in range(n)]  # uav2's position at step t
    decisions = _fly(mission, Pilot(mission, "uav1"), n, others)
    assert len(decisions) == n
    assert [d.action for d in decisions] == run.actions[:n, 0, 0].tolist()
    np.testing.assert_allclose(decisions[-1].target, run.paths[n, 0, 0])
    assert [d.index for d in decisions] == list(range(n))


def test_two_runs_are_identical() -> None:
    mission = load(FIG2)
    a = _fly(mission, Pilot(mission, "uav2"), 40)
    b = _fly(mission, Pilot(mission, "uav2"), 40)
    assert [d.record()["action"] for d in a] == [d.record()["action"] for d in b]
    assert all(np.array_equal(x.q, y.q) for x, y in zip(a, b, strict=True))


def test_decision_waits_for_an_observation_received_after_arrival() -> None:
    mission = load(FIG2)
    pilot = Pilot(mission, "uav1")
    feed = PerceptionFeed("uav1")
    pilot.on_perception(_percept(feed, mission, 0.0, 0), 0.0)
    pilot.start(0.1, 0.0, -4.0)
    assert pilot.poll(0.1) is None  # the observation predates the start
    pilot.on_perception(_percept(feed, mission, 0.2, 1), 0.2)
    first = pilot.poll(0.2)
    assert first is not None
    assert first.trigger == "start"
    assert pilot.poll(0.25) is None  # at most one decision per due moment


def test_arrival_triggers_a_decision_before_the_period() -> None:
    mission, pilot, feed = _started_fig2()
    now, dec = 0.0, None
    # Walk until a move action is decided.
    for k in range(50):
        pilot.on_perception(_percept(feed, mission, now, k), now)
        dec = pilot.poll(now)
        if dec is not None and dec.action != Action.HOLD:
            break
        now += mission.decision_period_s
    assert dec is not None
    assert dec.action != Action.HOLD
    t0 = now
    pilot.on_position(0.0, -4.0, -10.0, t0 + 0.1)  # not there yet
    pilot.on_perception(_percept(feed, mission, t0 + 0.1, 100), t0 + 0.1)
    assert pilot.poll(t0 + 0.1) is None
    tx, ty = dec.target
    pilot.on_position(float(tx) + 0.1, float(ty), -10.0, t0 + 0.2)
    assert pilot.poll(t0 + 0.2) is None  # arrived: due, waits for a newer observation
    pilot.on_perception(_percept(feed, mission, t0 + 0.25, 101), t0 + 0.25)
    nxt = pilot.poll(t0 + 0.25)
    assert nxt is not None
    assert nxt.trigger == "arrived"
    np.testing.assert_array_equal(nxt.position, dec.target)


def test_stale_perception_holds_position_and_resumes() -> None:
    mission, pilot, feed = _started_fig2()
    pilot.on_perception(_percept(feed, mission, 0.0, 0), 0.0)
    assert pilot.poll(0.0) is not None
    pilot.on_position(0.4, -4.0, -10.0, 0.5)
    assert pilot.poll(1.5) is None  # 1.5 s after the last observation: stale
    assert pilot.hold_reasons == {"stale"}
    sp = pilot.setpoint(1.5)
    assert sp is not None
    assert (sp.north_m, sp.east_m) == (0.4, -4.0)
    assert pilot.counters.holds_stale == 1
    for t in (2.0, 5.0):  # periods pass, but no decision while stale
        assert pilot.poll(t) is None
    pilot.on_perception(_percept(feed, mission, 5.1, 1), 5.1)
    dec = pilot.poll(5.1)
    assert not pilot.holding
    assert dec is not None
    assert dec.trigger == "resume"
    kinds = [e.kind for e in pilot.events()]
    assert kinds.count("hold") == 1
    assert kinds.count("resume") == 1


def test_invalid_perception_holds_until_the_next_valid_one() -> None:
    mission, pilot, feed = _started_fig2()
    pilot.on_perception(_percept(feed, mission, 0.0, 0), 0.0)
    assert pilot.poll(0.0) is not None
    bad = feed.receive(datagram("uav1", 1, 0.5, [[float("nan"), 0.0]], [], [[[30, 0], [30, 1],
                                                                             [31, 1]]]), 0.5)
    assert isinstance(bad, Rejection)
    pilot.on_perception(bad, 0.5)
    assert pilot.poll(0.8) is None
    assert pilot.hold_reasons == {"invalid"}
    assert pilot.counters.holds_invalid == 1
    assert pilot.counters.rejections == 1
    pilot.on_perception(_percept(feed, mission, 0.9, 2), 0.9)
    assert pilot.poll(0.9) is not None
    assert not pilot.holding


def test_replayed_seq_is_dropped_without_holding() -> None:
    mission, pilot, feed = _started_fig2()
    pilot.on_perception(_percept(feed, mission, 0.0, 3), 0.0)
    pilot.on_perception(_percept(feed, mission, 0.1, 3), 0.1)
    assert pilot.poll(0.1) is not None
    assert not pilot.holding


def test_link_loss_stops_decisions() -> None:
    mission, pilot, feed = _started_fig2()
    pilot.set_link_up(False, 0.0)
    pilot.on_perception(_percept(feed, mission, 0.0, 0), 0.0)
    assert pilot.poll(0.0) is None
    assert pilot.hold_reasons == {"link"}
    pilot.set_link_up(True, 0.5)
    pilot.on_perception(_percept(feed, mission, 0.6, 1), 0.6)
    assert pilot.poll(0.6) is not None


FENCED = """
[mission]
name = "fenced"
seed = 1
decision_period_s = 1.0
altitude_m = 5.0
[grid]
step_m = 2.0
[fire]
safety_margin_m = 2.0
polygon = [[0.0, 20.0], [0.0, 30.0], [10.0, 30.0], [10.0, 20.0]]
[geofence]
min = [-1.0, -1.0]
max = [1.0, 1.0]
[companion]
settle_decisions = 2
monitor_s = 3.0
end_action = "return"
[[drones]]
id = "a"
start = [0.0, 0.0]
"""


def test_targets_outside_the_geofence_are_clamped_and_logged() -> None:
    mission = loads(FENCED)
    decisions = _fly(mission, Pilot(mission, "a"), 30)
    moved = [d for d in decisions if d.action != Action.HOLD]
    assert moved, "the planner never moved"
    assert all(d.clamped for d in moved)
    for d in decisions:
        assert -1.0 <= d.target[0] <= 1.0
        assert -1.0 <= d.target[1] <= 1.0
        assert d.record()["clamped"] is d.clamped


def test_settling_stops_decisions_and_holds_over_the_cell() -> None:
    far = "polygon = [[0.0, 20.0], [0.0, 30.0], [10.0, 30.0], [10.0, 20.0]]"
    near = "polygon = [[1.0, -5.0], [1.0, 5.0], [10.0, 5.0], [10.0, -5.0]]"
    mission = loads(FENCED.replace(far, near))
    pilot = Pilot(mission, "a")
    decisions = _fly(mission, pilot, 10)
    assert pilot.settled
    assert len(decisions) == 1  # in the zone at once: one decision, then the second check settles
    assert pilot.settled_count == 2
    assert pilot.settled_at_s == mission.decision_period_s
    assert any(e.kind == "settled" for e in pilot.events())
    sp = pilot.setpoint(0.0)
    assert sp is not None
    assert (sp.north_m, sp.east_m, sp.down_m) == (*decisions[0].target.tolist(), -5.0)
    assert pilot.poll(100.0) is None  # no decision once settled


def test_freeze_holds_where_the_vehicle_is() -> None:
    mission = load(FIG2)
    pilot = Pilot(mission, "uav1")
    pilot.start(0.0, 0.0, -4.0)
    pilot.on_position(0.3, -4.2, -9.0, 0.1)
    pilot.freeze(0.2)
    sp = pilot.setpoint(0.2)
    assert sp is not None
    assert (sp.north_m, sp.east_m) == (0.3, -4.2)
    assert pilot.poll(0.3) is None


def test_frame_map_round_trip_between_two_origins() -> None:
    from companion.frames import GeoPoint, LocalFrame

    fm = FrameMap(LocalFrame(GeoPoint(43.5, -116.7)), LocalFrame(GeoPoint(43.501, -116.699)))
    assert not fm.identity
    ne = np.array([[100.0, -50.0], [3000.0, 1200.0]])
    back = fm.to_mission(fm.to_vehicle(ne))
    np.testing.assert_allclose(back, ne, atol=1e-6)
    # The mission origin is ~111 m south and ~81 m west of the vehicle origin.
    v0 = fm.to_vehicle(np.zeros(2))
    assert v0[0] == pytest.approx(-111.1, abs=0.5)
    assert v0[1] == pytest.approx(-80.7, abs=0.5)


def test_a_hold_outside_the_geofence_holds_inside_it() -> None:
    """A vehicle measured outside the fence when perception goes stale: the hold setpoint is
    the nearest point inside the fence, never where the vehicle drifted to."""
    mission = loads(FENCED)
    pilot = Pilot(mission, "a")
    feed = PerceptionFeed("a", mission.companion.stale_after_s)
    pilot.start(0.0, 0.0, 0.0)
    pilot.on_perception(_percept(feed, mission, 0.0, 1), 0.0)
    pilot.on_position(25.0, -30.0, -5.0, 0.1)  # blown far outside the +-1 m fence
    pilot.poll(0.1)
    late = 0.1 + mission.companion.stale_after_s + 0.5
    pilot.poll(late)
    assert pilot.holding
    sp = pilot.setpoint(late)
    assert sp is not None
    assert (sp.north_m, sp.east_m) == (1.0, -1.0)
    assert pilot.counters.clamps >= 1
    assert any(e.kind == "clamp" and "hold" in e.detail for e in pilot.events())
    pilot.freeze(late + 0.1)  # the end's hold is clamped too
    sp = pilot.setpoint(late + 0.1)
    assert sp is not None
    assert (sp.north_m, sp.east_m) == (1.0, -1.0)


def test_without_gps_global_origin_the_frame_comes_from_home_and_its_local_offset() -> None:
    """HOME_POSITION says home is at (x, y, z) in the vehicle frame: the mission is placed
    about the point from which home lies there, not about home itself."""
    from companion.flight import Flight
    from companion.frames import GeoPoint, LocalFrame, PositionNed
    from companion.wire.link import GlobalOrigin, Link, LinkConfig

    mission = load(str(MISSIONS / "goodson.toml"))
    drone = mission.drones[0]
    link = Link(LinkConfig(drone.system_id, 191))
    flight = Flight(mission, drone.id, link)
    assert mission.frame is not None
    home = mission.frame.to_geo(PositionNed(300.0, -120.0, 0.0))
    link.vehicle.home = GlobalOrigin(home.lat_deg, home.lon_deg, home.alt_amsl_m,
                                     "HOME_POSITION")
    link.vehicle.home_ned = (40.0, 25.0, 0.0)
    fm = flight._frame_map()
    assert fm.vehicle_frame is not None
    at = LocalFrame(fm.vehicle_frame.origin).to_ned(GeoPoint(home.lat_deg, home.lon_deg,
                                                             home.alt_amsl_m))
    assert (at.north_m, at.east_m) == pytest.approx((40.0, 25.0), abs=1e-3)
    # The mission point under home comes out at home's local place, not at (0, 0).
    np.testing.assert_allclose(fm.to_vehicle(np.array([300.0, -120.0])), [40.0, 25.0],
                               atol=1e-3)


# --- the safe variant at batch 1 ------------------------------------------------------------


def _fly_safe(mission: Mission, drone: str, steps: int, others: list[np.ndarray],
              ids: list[int]) -> tuple[Pilot, list[PilotDecision]]:
    """As _fly, with datagrams that name the other drones (drone_ids) and carry sigma_m."""
    pilot = Pilot(mission, drone)
    feed = PerceptionFeed(drone, mission.companion.stale_after_s)
    now = 0.0
    pilot.start(now, *mission.drone(drone).start)
    out: list[PilotDecision] = []
    sigma = float(np.sqrt(mission.noise.variance_m2))
    for k in range(steps):
        obstacles = np.asarray(mission.obstacles.points)
        rings = [np.asarray(r) for r in mission.fire.rings]
        item = feed.receive(datagram(drone, k, now, obstacles, others[len(out)], rings,
                                     sigma_m=sigma, drone_ids=ids), now)
        pilot.on_perception(item, now)
        dec = pilot.poll(now)
        if dec is not None:
            out.append(dec)
            pilot.on_position(float(dec.target[0]), float(dec.target[1]), dec.down_m, now)
        if pilot.settled:
            break
        now += mission.decision_period_s
    return pilot, out


def test_safe_pilot_takes_the_decisions_of_episode_zero_of_the_engine() -> None:
    mission = dataclasses.replace(load(FIG2), noise=dataclasses.replace(load(FIG2).noise))
    from companion.mission import with_variant

    mission = with_variant(mission, "safe")
    run = episodes.run(mission, [0], record=True)
    assert run.paths is not None
    assert run.actions is not None
    n = int(run.steps[0])
    others = [run.paths[t, 0, 1][None, :] for t in range(n)]
    pilot, decisions = _fly_safe(mission, "uav1", n, others, [2])
    assert len(decisions) == n
    assert [d.action for d in decisions] == run.actions[:n, 0, 0].tolist()
    assert [d.phase for d in decisions][-1] == 3  # it spread along the front at the end
    np.testing.assert_array_equal(decisions[-1].target, run.paths[n, 0, 0])
    rec = decisions[-1].record()
    assert rec["safe"]["spreading"] is True
    assert len(rec["safe"]["tracks"]["north_m"]) == len(mission.obstacles.points)
    assert pilot.start_record is not None
    assert pilot.start_record["variant"] == "safe"


def test_a_paper_pilot_logs_no_safe_fields() -> None:
    mission = load(FIG2)
    decisions = _fly(mission, Pilot(mission, "uav1"), 3)
    assert "safe" not in decisions[0].record()


def test_safe_pilot_never_steps_into_an_obstacle_that_jumped() -> None:
    # A mobile obstacle 2.5 m north of the drone jumps to 1.5 m north-east in one period (far
    # faster than its 1 m/s): counted, logged, and the move taken keeps clear of both places.
    from companion.mission import with_variant

    mission = with_variant(load(str(MISSIONS / "fig7.toml")), "safe")
    mission = dataclasses.replace(mission, obstacles=dataclasses.replace(
        mission.obstacles, points=((2.5, -4.0),)))
    pilot = Pilot(mission, "uav1")
    feed = PerceptionFeed("uav1")
    pilot.start(0.0, 0.0, -4.0)
    rings = [np.asarray(r) for r in mission.fire.rings]
    decisions = []
    for k, (t, obst) in enumerate([(0.0, [[2.5, -4.0]]), (1.0, [[1.3, -3.2]])]):
        item = feed.receive(datagram("uav1", k, t, obst, [[0.0, 4.0]], rings, sigma_m=0.0,
                                     drone_ids=[2]), t)
        pilot.on_perception(item, t)
        dec = pilot.poll(t)
        assert dec is not None
        decisions.append(dec)
        pilot.on_position(float(dec.target[0]), float(dec.target[1]), dec.down_m, t)
    assert pilot.counters.track_jumps == 1
    assert any(e.kind == "track_jump" for e in pilot.events())
    last = decisions[-1]
    assert last.record()["safe"]["how"] != 0  # the planner's proposal was not what flew
    for place in ([2.5, -4.0], [1.3, -3.2]):  # the old place is still avoided, as the new
        # (each may be reached by 1 m during the move: 2 m of clearance at its end)
        assert np.linalg.norm(last.target - np.asarray(place)) >= 2.0
    assert last.record()["safe"]["jumps"] == 1


def test_a_malformed_sigma_m_holds_the_safe_pilot() -> None:
    from companion.mission import with_variant

    mission = with_variant(load(FIG2), "safe")
    pilot = Pilot(mission, "uav1")
    feed = PerceptionFeed("uav1")
    pilot.start(0.0, 0.0, -4.0)
    rings = [np.asarray(r) for r in mission.fire.rings]
    good = feed.receive(datagram("uav1", 0, 0.0, [], [], rings, sigma_m=0.5), 0.0)
    pilot.on_perception(good, 0.0)
    assert pilot.poll(0.0) is not None
    bad = feed.receive(datagram("uav1", 1, 0.5, [], [], rings, sigma_m=float("nan")), 0.5)
    assert isinstance(bad, Rejection)
    assert bad.reason == "sigma"
    pilot.on_perception(bad, 0.5)
    assert pilot.poll(0.8) is None
    assert pilot.hold_reasons == {"invalid"}
    assert pilot.counters.rejections == 1


def _logged(pilot: Pilot, decisions: list[PilotDecision], feed_docs: list[dict[str, object]]
            ) -> tuple[list[dict[str, object]], list[dict[str, object]]]:
    """decisions.jsonl and perception.jsonl as the app writes them (through JSON)."""
    import json

    assert pilot.start_record is not None
    recs = [pilot.start_record, *(d.record() for d in decisions)]
    dec = [json.loads(json.dumps(r, default=lambda x: x.tolist(), allow_nan=True)) for r in recs]
    per = [{"receive_time_s": 0.0, "datagram": d, "accepted": True} for d in feed_docs]
    return dec, per


def test_a_safe_flight_replays_exactly_and_a_changed_track_is_caught() -> None:
    import json

    from companion.mission import with_variant
    from companion.replay import replay

    mission = with_variant(load(str(MISSIONS / "fig7.toml")), "safe")
    pilot = Pilot(mission, "uav2")
    feed = PerceptionFeed("uav2")
    pilot.start(0.0, 0.0, 4.0)
    rings = [np.asarray(r) for r in mission.fire.rings]
    docs, decisions = [], []
    obstacles = np.asarray(mission.obstacles.points)
    rng = np.random.default_rng(0)
    now = 0.0
    for k in range(25):
        obstacles = obstacles + rng.integers(-1, 2, obstacles.shape) * (rng.random(
            obstacles.shape) < 0.5)
        data = datagram("uav2", k, now, obstacles, [[0.0, -4.0]], rings, sigma_m=0.0,
                        drone_ids=[1])
        docs.append(json.loads(data))
        pilot.on_perception(feed.receive(data, now), now)
        dec = pilot.poll(now)
        if dec is not None:
            decisions.append(dec)
            pilot.on_position(float(dec.target[0]), float(dec.target[1]), dec.down_m, now)
        now += 0.7  # neither the period nor constant: dt comes from the receive times
    assert len(decisions) > 5
    logged, per = _logged(pilot, decisions, docs)
    checked, div = replay(mission, "uav2", logged, per)
    assert div is None
    assert checked == len(decisions)
    # The same log replayed against the mission file as a paper one still replays as safe.
    assert replay(with_variant(mission, "paper"), "uav2", logged, per)[1] is None
    bad = json.loads(json.dumps(logged))
    bad[3]["safe"]["tracks"]["north_m"][0] += 1e-9
    checked, div = replay(mission, "uav2", bad, per)
    assert div is not None
    assert div.field == "safe.tracks"
    assert div.k == 2


def test_a_log_without_a_variant_is_a_paper_log() -> None:
    import json

    from companion.mission import with_variant
    from companion.replay import replay

    mission = load(FIG2)
    pilot = Pilot(mission, "uav1")
    feed = PerceptionFeed("uav1")
    pilot.start(0.0, 0.0, -4.0)
    rings = [np.asarray(r) for r in mission.fire.rings]
    docs, decisions = [], []
    for k in range(20):
        data = datagram("uav1", k, float(k), np.asarray(mission.obstacles.points), [], rings)
        docs.append(json.loads(data))
        pilot.on_perception(feed.receive(data, float(k)), float(k))
        dec = pilot.poll(float(k))
        if dec is not None:
            decisions.append(dec)
    logged, per = _logged(pilot, decisions, docs)
    del logged[0]["variant"]  # as every log written before the safe variant
    # The mission file now says "safe": the log still replays, as the paper flight it was.
    checked, div = replay(with_variant(mission, "safe"), "uav1", logged, per)
    assert div is None
    assert checked == len(decisions)


def test_a_safe_flight_with_clear_views_replays_exactly_and_logs_them() -> None:
    import dataclasses
    import json

    from companion.mission import with_variant
    from companion.replay import replay

    # fig2 in case II (a 4 m view), its obstacles sent only when in view, as the world does.
    base = with_variant(load(FIG2), "safe")
    mission = dataclasses.replace(
        base, planner=dataclasses.replace(base.planner, reward=dataclasses.replace(
            base.planner.reward, case="II")),
        safe=dataclasses.replace(base.safe, complete_view=True))
    view_m = mission.perception_range_m()
    pilot = Pilot(mission, "uav1")
    feed = PerceptionFeed("uav1")
    pilot.start(0.0, 0.0, -4.0)
    rings = [np.asarray(r) for r in mission.fire.rings]
    everything = np.asarray(mission.obstacles.points)
    docs, decisions = [], []
    cell = np.array([0.0, -4.0])
    now = 0.0
    for k in range(30):
        near = everything[np.hypot(*(everything - cell).T) <= view_m]
        data = datagram("uav1", k, now, near, [], rings, sigma_m=2.0)
        docs.append(json.loads(data))
        pilot.on_perception(feed.receive(data, now), now)
        dec = pilot.poll(now)
        if dec is not None:
            decisions.append(dec)
            cell = dec.target
            pilot.on_position(float(cell[0]), float(cell[1]), dec.down_m, now)
        now += 1.0
    assert len(decisions) > 10
    assert "cleared" in decisions[-1].record()["safe"]
    assert len(decisions[-1].record()["safe"]["cleared"]["north_m"]) >= 2
    logged, per = _logged(pilot, decisions, docs)
    checked, div = replay(mission, "uav1", logged, per)
    assert div is None
    assert checked == len(decisions)
    bad = json.loads(json.dumps(logged))
    bad[5]["safe"]["cleared"]["north_m"][0] += 1e-9
    assert replay(mission, "uav1", bad, per)[1] is not None
