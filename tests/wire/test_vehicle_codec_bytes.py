"""The mock's own frame packer (``sim_vehicle.codec.VehicleCodec.pack``) makes the very bytes
pymavlink's ``msg.pack`` makes: every message the mock sends, unsigned and signed, with the
sequence number and the signing timestamp running on."""

from __future__ import annotations

from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle import messages
from sim_vehicle.codec import VehicleCodec
from sim_vehicle.endpoint import AUTOPILOT_COMPONENT, Counters
from sim_vehicle.vehicle import Personality, Vehicle

KEY = bytes(range(32))


def sent_messages() -> list[Any]:
    """What the mock sends: every builder on both personalities, flying and on the ground,
    and the other kinds (answers, texts, forwarded sensors, all-zero payloads)."""
    out: list[Any] = []
    for personality in (Personality.PX4, Personality.ARDUPILOT):
        v = Vehicle(personality, system_id=7, startup_s=0.0)
        v.advance(1.0)
        for builder in messages.BUILDERS.values():
            out.append(builder(v, 1.0, 1.7e9))
        v.arm(1.0, force=True)
        v.state = v.state.__class__(3.0, -4.0, -10.0, 1.0, -0.5, 0.2, 0.3, -0.1, 2.5)
        v.battery_pct = 37.5
        for builder in messages.BUILDERS.values():
            out.append(builder(v, 12.345, 1.7e9))
    out += [
        messages.statustext(2, "Arming denied: no GPS"),
        messages.warning(""),
        mavlink.MAVLink_command_ack_message(176, 0, 0, 0, 250, 191),
        mavlink.MAVLink_param_value_message(b"COM_OF_LOSS_T", 1.0, 9, 900, 12),
        mavlink.MAVLink_mission_count_message(250, 191, 0, 0),
        mavlink.MAVLink_extended_sys_state_message(0, 0),  # an all-zero payload
        messages.obstacle_distance(5, [100] * 36 + [65535] * 36, 5.0, 20, 4000, -90.0, 12),
        messages.adsb_vehicle(0xABCDEF, 47.4, 8.5, 900.0, 270.0, 60.0, -2.0, "TANKER1", 1200),
    ]
    return [m for m in out if m is not None]


@pytest.mark.parametrize("key", [None, KEY])
def test_frames_are_pymavlink_bytes(key: bytes | None) -> None:
    codec = VehicleCodec(7, Counters(), signing_key=key, link_id=3,
                         signing_timestamp_10us=123_456_789)
    ref = mavlink.MAVLink(None, srcSystem=7, srcComponent=AUTOPILOT_COMPONENT)
    if key is not None:
        ref.signing.secret_key = key
        ref.signing.sign_outgoing = True
        ref.signing.link_id = 3
        ref.signing.timestamp = 123_456_789
    msgs = sent_messages() * 30  # the sequence number wraps
    assert len(msgs) > 256
    for msg in msgs:
        ours = codec.pack(msg)
        theirs = bytes(msg.pack(ref))
        ref.seq = (ref.seq + 1) % 256
        assert ours == theirs, msg.get_type()
    decoded = mavlink.MAVLink(None)
    if key is not None:
        decoded.signing.secret_key = key
    parsed = decoded.parse_buffer(b"".join(codec.pack(m) or b"" for m in sent_messages()))
    assert parsed is not None
    assert [m.get_type() for m in parsed] == [m.get_type() for m in sent_messages()]


def test_unpackable_message_is_counted_not_raised() -> None:
    counters = Counters()
    codec = VehicleCodec(7, counters)
    bad = mavlink.MAVLink_attitude_message("not a number", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert codec.pack(bad) is None
    assert counters.malformed == 1
    assert codec.pack(messages.statustext(6, "ok")) is not None
