"""MAVLink 2 signing in both directions (issue 12, part 6): with signing on, forged
(another key), unsigned and replayed frames are refused and counted, by the mock vehicle
(commands that would change it) and by the companion (anything claiming to be the
vehicle); nothing refused changes either side. In memory, on the real codecs."""

from __future__ import annotations

from typing import Any

import pytest

from companion.wire import link as L
from companion.wire.codec import Codec, SigningConfig, dialect
from tests.wire.mock_pair import MockAutopilot, Pair

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
PX4_POSCTL = L.px4_custom_mode(L.PX4_MAIN_POSCTL)
PX4_LOITER = L.px4_custom_mode(L.PX4_MAIN_AUTO, L.PX4_SUB_AUTO_LOITER)


def signing(key: bytes = KEY) -> SigningConfig:
    # pymavlink stamps each signed frame with the later of this and the wall clock; a
    # receiver refuses a new stream more than a minute behind its own timestamp, so both
    # ends start from the epoch here (as tests/wire/mock_pair.py's vehicle does).
    return SigningConfig(key, initial_timestamp_10us=1)


def set_mode(main: int, sub: int = 0) -> Any:
    """DO_SET_MODE to vehicle 1, as a ground station or a companion would send it."""
    return dialect.MAVLink_command_long_message(
        1, 1, L.MAV_CMD_DO_SET_MODE, 0, L.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub,
        0, 0, 0, 0)


def heartbeat(custom_mode: int) -> Any:
    return dialect.MAVLink_heartbeat_message(2, L.MAV_AUTOPILOT_PX4, 1, custom_mode, 3, 3)


@pytest.fixture
def vehicle() -> MockAutopilot:
    ap = MockAutopilot.of(L.Autopilot.PX4, signing=signing())
    ap.step(0.1)
    return ap


def test_the_mock_obeys_a_correctly_signed_command(vehicle: MockAutopilot) -> None:
    gcs = Codec(255, 190, signing=signing())
    vehicle.receive_bytes(gcs.encode(set_mode(L.PX4_MAIN_POSCTL)), 0.2)
    assert vehicle.vehicle.mode == PX4_POSCTL
    assert vehicle.endpoint.counters.bad_signature == 0
    assert vehicle.endpoint.counters.unsigned_rejected == 0


@pytest.mark.parametrize("who", ["unsigned", "forged"])
def test_the_mock_refuses_and_counts_unsigned_and_forged_commands(
        vehicle: MockAutopilot, who: str) -> None:
    before = vehicle.vehicle.mode
    attacker = Codec(255, 190, signing=None if who == "unsigned" else signing(OTHER_KEY))
    for _ in range(3):
        vehicle.receive_bytes(attacker.encode(set_mode(L.PX4_MAIN_POSCTL)), 0.2)
    c = vehicle.endpoint.counters
    assert vehicle.vehicle.mode == before
    assert (c.unsigned_rejected, c.bad_signature) == ((3, 0) if who == "unsigned" else (0, 3))
    assert not [m for m in vehicle.sent if m.get_type() == "COMMAND_ACK"]  # not even refused


def test_the_mock_refuses_and_counts_a_replayed_command(vehicle: MockAutopilot) -> None:
    gcs = Codec(255, 190, signing=signing())
    recorded = gcs.encode(set_mode(L.PX4_MAIN_POSCTL))  # heard on the air by an attacker
    vehicle.receive_bytes(recorded, 0.2)
    assert vehicle.vehicle.mode == PX4_POSCTL
    vehicle.receive_bytes(gcs.encode(set_mode(L.PX4_MAIN_AUTO, L.PX4_SUB_AUTO_LOITER)), 0.3)
    assert vehicle.vehicle.mode == PX4_LOITER
    vehicle.receive_bytes(recorded, 0.4)  # the same bytes again
    assert vehicle.vehicle.mode == PX4_LOITER
    assert vehicle.endpoint.counters.bad_signature == 1


def signed_pair() -> Pair:
    pair = Pair(MockAutopilot.of(L.Autopilot.PX4, signing=signing()), signing=signing())
    pair.run(1.0)
    assert pair.link.vehicle.detected
    return pair


def inject(pair: Pair, frame: bytes) -> None:
    for msg in pair.codec.feed(frame):
        pair.link.receive(msg, pair.now_s)


@pytest.mark.parametrize("who", ["unsigned", "forged"])
def test_the_companion_refuses_and_counts_unsigned_and_forged_vehicle_frames(who: str) -> None:
    pair = signed_pair()
    mode = pair.link.vehicle.mode
    accepted = pair.link.stats.messages_accepted
    fake = Codec(1, 1, signing=None if who == "unsigned" else signing(OTHER_KEY))
    for _ in range(4):
        inject(pair, fake.encode(heartbeat(PX4_POSCTL)))
    s = pair.codec.stats
    assert (s.unsigned_rejected, s.bad_signature) == ((4, 0) if who == "unsigned" else (0, 4))
    assert pair.link.vehicle.mode == mode  # no forged mode change reached the link
    assert pair.link.stats.messages_accepted == accepted


def test_the_companion_refuses_and_counts_a_replayed_vehicle_frame() -> None:
    pair = signed_pair()
    recorded = pair.ap.codec.pack(heartbeat(PX4_POSCTL))
    assert recorded is not None
    inject(pair, recorded)
    assert pair.link.vehicle.mode is not None
    assert pair.link.vehicle.mode.name == "POSCTL"  # genuine: accepted
    pair.run(1.5)  # the vehicle's own heartbeats say its real mode again
    real = pair.link.vehicle.mode
    assert real is not None
    assert real.name != "POSCTL"
    inject(pair, recorded)
    assert pair.link.vehicle.mode == real
    assert pair.codec.stats.bad_signature == 1


def test_a_signed_link_flies_commands_end_to_end_with_nothing_refused() -> None:
    pair = signed_pair()
    token = pair.link.send_command(L.external_control_mode_command(L.Autopilot.PX4), pair.now_s)
    pair.run(1.0)
    assert [e.token for e in pair.of_type(L.CommandAcked)][-1] == token
    assert pair.ap.endpoint.counters.bad_signature == 0
    assert pair.ap.endpoint.counters.unsigned_rejected == 0
    assert pair.codec.stats.frames_dropped == 0
