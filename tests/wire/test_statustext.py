"""The ground station sees the companion: STATUSTEXT of phase changes and holds, from the
companion's component, rate limited (companion.onboard.StatusTexts)."""

from __future__ import annotations

from typing import Any

from companion.flight import Phase, Record
from companion.mission import loads
from companion.onboard import STATUS_BURST, STATUS_INTERVAL_S, StatusTexts
from companion.wire import link as L
from companion.wire.codec import Codec, dialect
from tests.scenes import flight_toml
from tests.wire.flight_sim import FlightSim


def _texts(sent: list[Any]) -> list[tuple[int, int, str]]:
    return [(m.get_srcComponent(), m.severity, m.text) for m in sent
            if m.get_type() == "STATUSTEXT"]


def test_phase_changes_and_a_stale_hold_reach_the_ground_station() -> None:
    sim = FlightSim(loads(flight_toml(seed=3, south_m=10.0, altitude_m=4.0)), L.Autopilot.PX4)
    sim.core.status = StatusTexts("uav1: ")
    sent: list[Any] = []
    decoder = Codec(250, 190)
    original = sim.send_frame

    def capture(frame: bytes) -> None:
        sent.extend(decoder.feed(frame))
        original(frame)

    sim.send_frame = capture  # type: ignore[method-assign]
    sim.run_until(lambda: sim.flight.phase is Phase.FLYING, 120.0, "flying")
    sim.run(2.0)
    sim.perceive = False
    sim.run_until(lambda: sim.flight.phase is Phase.HOLDING, 10.0, "the stale hold")
    sim.run(2.0)
    texts = _texts(sent)
    assert all(c == dialect.MAV_COMP_ID_ONBOARD_COMPUTER for c, _, _ in texts)
    assert (dialect.MAV_SEVERITY_INFO, "uav1: phase flying") in [(s, t) for _, s, t in texts]
    assert (dialect.MAV_SEVERITY_WARNING, "uav1: hold: perception stale") in [
        (s, t) for _, s, t in texts]
    sim.perceive = True
    sim.run(2.0)
    assert "uav1: resumed" in [t for _, _, t in _texts(sent)]


def test_rate_limited_a_burst_then_one_per_interval_and_a_bounded_queue() -> None:
    st = StatusTexts("x: ")
    for i in range(30):
        st.note(f"n{i}")
    assert st.dropped == 30 - 16
    first = st.poll(0.0)
    assert len(first) == STATUS_BURST
    assert st.poll(0.5) == []
    assert st.next_deadline_s() == STATUS_INTERVAL_S
    assert [m.text for m in st.poll(1.0)] == ["x: n18"]
    st.on_record(Record("event", 1.0, {"kind": "clamp"}))
    st.on_record(Record("event", 1.0, {"kind": "hold"}))
    assert len(st.poll(100.0)) == STATUS_BURST  # a long quiet refills the burst, no more
    assert st.sent == 2 * STATUS_BURST + 1
    rest = [m.text for t in range(101, 120) for m in st.poll(float(t))]
    assert rest[-1] == "x: geofence clamp"
    assert "x: n29" in rest
    long = StatusTexts("uav1: ")
    long.note("x" * 80)
    (msg,) = long.poll(0.0)
    assert len(msg.text) == 50
