"""A seeded fuzz of the companion's two inputs (tools.fuzz_companion, small): bad frames and
malformed datagrams beside a good stream; the whole core flies the mission as unfuzzed."""

from __future__ import annotations

import logging
import struct

import pytest

from companion.mission import load
from companion.wire import link as L
from tests import MISSIONS
from tests.wire.flight_sim import FlightSim
from tools.fuzz_companion import (
    _LOCAL_POSITION_NED,
    DatagramFuzzer,
    FrameFuzzer,
    frame_v2,
    fuzz,
    split_frames,
)

MISSION = load(MISSIONS / "default.toml")
WIRE_KINDS = ("garbage", "mutated", "foreign")


@pytest.fixture(autouse=True)
def _quiet() -> None:
    logging.disable(logging.WARNING)  # every rejected datagram is a warning
    yield
    logging.disable(logging.NOTSET)


@pytest.mark.parametrize("autopilot", [
    L.Autopilot.PX4, pytest.param(L.Autopilot.ARDUPILOT, marks=pytest.mark.slow)])
def test_bad_frames_and_datagrams_change_nothing_the_companion_does(autopilot):
    r = fuzz(MISSION, autopilot, frames=6000, datagrams=1500, seed=7, kinds=WIRE_KINDS)
    assert r.crash is None, r.crash
    assert sum(r.frames.values()) == 6000
    assert sum(r.datagrams.values()) == 1500
    assert r.exit_codes
    assert all(c == 0 for c in r.exit_codes)
    assert all(r.same_plan), "a decision differed from the unfuzzed flight"
    assert r.setpoints > 0
    assert r.setpoints_bad == 0, r.first_bad
    assert r.bad_accepted == 0, r.first_bad
    # The counters rise with what was injected: every datagram was rejected and counted ...
    assert sum(r.rejected.values()) == 1500
    # ... and the codec dropped and counted the broken frames, the link the foreign ones.
    assert r.codec["bad_crc"] > 0
    assert r.codec["garbage_bytes"] > 0
    assert r.link["ignored_other_system"] >= r.frames["foreign"] * 0.9


def test_the_fuzz_is_the_same_for_the_same_seed():
    # Flights cut at 15 s of sim: the inputs, not the whole mission, are compared.
    a = fuzz(MISSION, L.Autopilot.PX4, frames=800, datagrams=100, seed=3, flight_limit_s=15.0)
    b = fuzz(MISSION, L.Autopilot.PX4, frames=800, datagrams=100, seed=3, flight_limit_s=15.0)
    assert (a.frames, a.datagrams, a.codec, a.rejected, a.setpoints) == (
        b.frames, b.datagrams, b.codec, b.rejected, b.setpoints)


def test_the_frame_makers_make_what_they_say():
    import numpy as np

    from companion.wire.codec import Codec

    rng = np.random.default_rng(0)
    f = FrameFuzzer(rng, sysid=1)
    codec = Codec(1, 191)
    good = [codec.encode(codec.mav.heartbeat_encode(2, 12, 0, 0, 4)) for _ in range(3)]
    assert split_frames(b"".join(good)) == good
    reader = Codec(9, 9)
    for _ in range(200):
        mutated = f.make("mutated", good)
        assert mutated not in good
        assert f.make("stale", good) in good
    foreign = reader.feed(b"".join(f.make("foreign", good) for _ in range(50)))
    assert foreign
    assert all(m.get_srcSystem() != 1 for m in foreign)
    component = reader.feed(b"".join(f.make("component", good) for _ in range(50)))
    assert component
    assert all(m.get_srcComponent() != 1 for m in component)
    impossible = reader.feed(f.make("impossible", good))
    assert [m.get_type() for m in impossible] == ["LOCAL_POSITION_NED"]
    d = DatagramFuzzer(rng, "uav1")
    assert all(isinstance(d.make(k, b'{"a": 1}' if k != "values" else _good()), bytes)
               for k in ("bytes", "cut", "json", "values"))


def _good() -> bytes:
    from companion.perception import datagram

    return datagram("uav1", 1, 0.0, [[1.0, 2.0]], [], [[[30, -20], [30, 20], [55, 0]]])


def test_an_impossible_position_from_the_vehicle_never_becomes_a_setpoint():
    sim = FlightSim(MISSION, L.Autopilot.ARDUPILOT)
    step = sim.ap.step
    sent = [False]
    last_seq = [-1]

    def with_one_bad_position(now_s: float) -> bytes:
        data = step(now_s)
        frames = split_frames(data)
        if frames:
            last_seq[0] = frames[-1][4]
        if not sent[0] and now_s >= 0.14 and last_seq[0] >= 0:
            sent[0] = True
            payload = struct.pack("<I6f", 2_752_137_130, float("-inf"), float("inf"),
                                  float("-inf"), 0.0, 0.0, 0.0)
            # The vehicle's next sequence number: a fresh frame, not a stale one.
            data += frame_v2(_LOCAL_POSITION_NED, payload, MISSION.drones[0].system_id, 1,
                             last_seq[0] + 1)
        return data

    sim.ap.step = with_one_bad_position
    fence = MISSION.geofence
    bad = []
    while sim.exit_code is None and sim.now_s < 30.0:
        sim.step(0.02)
        bad += [t for _, t in sim.setpoints if not fence.contains(t.north_m, t.east_m)]
        sim.setpoints.clear()
    assert bad == []
    assert sim.link.stats.impossible_positions == 1  # seen, counted and dropped
