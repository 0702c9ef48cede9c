"""Codec fed whole, split anywhere, byte by byte, after garbage; counters; signing."""

from __future__ import annotations

import random
from typing import Any

import pytest

from companion.wire.codec import (
    Codec,
    SigningConfig,
    dialect,
    load_signing_key,
    signing_timestamp_10us,
)

KEY = bytes(range(32))


def sample_messages() -> list[Any]:
    return [
        dialect.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3),
        dialect.MAVLink_statustext_message(2, b"Arming denied: no GPS"),
        dialect.MAVLink_local_position_ned_message(1234, 1.5, -2.25, -10.0, 0.1, 0.2, -0.3),
        dialect.MAVLink_command_ack_message(176, 0, 0, 0, 1, 191),
        dialect.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
    ]


def stream(codec: Codec) -> bytes:
    return b"".join(codec.encode(m) for m in sample_messages())


def summary(msgs: list[Any]) -> list[tuple[str, bytes]]:
    return [(m.get_type(), bytes(m.get_payload())) for m in msgs]


EXPECTED = [m.get_type() for m in sample_messages()]


def test_whole_stream() -> None:
    data = stream(Codec(1, 1))
    rx = Codec(1, 191)
    msgs = rx.feed(data)
    assert [m.get_type() for m in msgs] == EXPECTED
    assert msgs[2].x == 1.5
    assert msgs[2].z == -10.0
    assert msgs[1].text == "Arming denied: no GPS"
    assert msgs[0].get_srcSystem() == 1
    assert msgs[0].get_srcComponent() == 1
    assert rx.stats.frames_ok == 5
    assert rx.stats.frames_dropped == 0
    assert rx.stats.garbage_bytes == 0
    assert rx.buffered_bytes == 0


def test_byte_by_byte() -> None:
    data = stream(Codec(1, 1))
    rx = Codec(1, 191)
    msgs: list[Any] = []
    for i in range(len(data)):
        msgs += rx.feed(data[i : i + 1])
    assert summary(msgs) == summary(Codec(1, 191).feed(data))


def test_split_at_every_offset() -> None:
    data = stream(Codec(1, 1))
    reference = summary(Codec(1, 191).feed(data))
    for cut in range(len(data) + 1):
        rx = Codec(1, 191)
        msgs = rx.feed(data[:cut]) + rx.feed(data[cut:])
        assert summary(msgs) == reference, cut


@pytest.mark.parametrize("seed", range(20))
def test_after_random_garbage_in_random_chunks(seed: int) -> None:
    rng = random.Random(seed)
    tx = Codec(1, 1)
    pieces: list[bytes] = []
    for _ in range(4):
        garbage = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 60)))
        garbage += bytes([0xFD, rng.randrange(256)])  # a false start of frame, on purpose
        pieces.append(garbage)
        pieces.append(stream(tx))
    data = b"".join(pieces)
    rx = Codec(1, 191)
    msgs: list[Any] = []
    pos = 0
    while pos < len(data):
        n = rng.randrange(1, 40)
        msgs += rx.feed(data[pos : pos + n])
        pos += n
    # Garbage can at most leave a false frame start pending at the very end; every
    # genuine frame comes out, in order.
    assert [m.get_type() for m in msgs] == EXPECTED * 4
    assert rx.stats.garbage_bytes > 0


def test_bad_crc_dropped_and_next_frame_recovered() -> None:
    tx = Codec(1, 1)
    good1, bad, good2 = (tx.encode(m) for m in sample_messages()[:3])
    corrupt = bytearray(bad)
    corrupt[12] ^= 0xFF  # a payload byte
    rx = Codec(1, 191)
    msgs = rx.feed(good1 + bytes(corrupt) + good2)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "LOCAL_POSITION_NED"]
    assert rx.stats.bad_crc >= 1


def test_truncated_frame_does_not_swallow_the_next() -> None:
    tx = Codec(1, 1)
    a, b = tx.encode(sample_messages()[1]), tx.encode(sample_messages()[0])
    rx = Codec(1, 191)
    msgs = rx.feed(a[:-5] + b + b)  # a frame cut short, then two good ones
    # the cut frame's claimed length covers the start of the next one; rescanning finds it
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "HEARTBEAT"]
    assert rx.stats.bad_crc >= 1


def test_unknown_message_id_counted_and_skipped() -> None:
    tx = Codec(1, 1)
    hb = tx.encode(sample_messages()[0])
    unknown = bytearray(hb)
    unknown[7:10] = (0xABCDEF).to_bytes(3, "little")  # a message id nobody defines
    rx = Codec(1, 191)
    msgs = rx.feed(bytes(unknown) + hb)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
    assert rx.stats.unknown_msgid == 1


def test_mavlink1_frames_are_dropped_and_counted() -> None:
    mav1 = dialect.MAVLink(None, srcSystem=1, srcComponent=1)
    v1 = sample_messages()[0].pack(mav1, force_mavlink1=True)
    assert v1[0] == 0xFE
    rx = Codec(1, 191)
    msgs = rx.feed(v1 + Codec(1, 1).encode(sample_messages()[0]))
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
    assert rx.stats.mavlink1_frames == 1


def test_fuzz_never_raises() -> None:
    rng = random.Random(7)
    rx = Codec(1, 191)
    for _ in range(300):
        rx.feed(bytes(rng.choice((0xFD, 0x00, 0x01, rng.randrange(256))) for _ in range(64)))
    assert rx.stats.garbage_bytes > 0
    # still decodes afterwards (once any pending false frame is flushed by real data)
    msgs: list[Any] = []
    for _ in range(20):
        msgs += rx.feed(Codec(1, 1).encode(sample_messages()[0]))
    assert msgs
    assert msgs[-1].get_type() == "HEARTBEAT"


def test_sequence_numbers_increment() -> None:
    tx = Codec(1, 1)
    frames = [tx.encode(sample_messages()[0]) for _ in range(300)]
    assert [f[4] for f in frames[:3]] == [0, 1, 2]
    assert frames[256][4] == 0
    assert tx.stats.frames_sent == 300


def signed(key: bytes = KEY, *, accept_unsigned: bool = False) -> SigningConfig:
    return SigningConfig(key, link_id=1, accept_unsigned=accept_unsigned,
                         initial_timestamp_10us=signing_timestamp_10us(1.8e9))


def test_signed_round_trip() -> None:
    tx, rx = Codec(1, 1, signing=signed()), Codec(1, 191, signing=signed())
    data = stream(tx)
    assert all(b & 0x01 for b in (data[2],))  # incompat flag: signed
    msgs = rx.feed(data)
    assert [m.get_type() for m in msgs] == EXPECTED
    assert rx.stats.bad_signature == 0


def test_signing_rejects_unsigned() -> None:
    rx = Codec(1, 191, signing=signed())
    assert rx.feed(stream(Codec(1, 1))) == []
    assert rx.stats.unsigned_rejected == 5
    assert rx.stats.bad_signature == 0
    assert rx.stats.frames_dropped == 5


def test_signing_rejects_wrong_key() -> None:
    rx = Codec(1, 191, signing=signed())
    other = Codec(1, 1, signing=signed(bytes(32)))
    assert rx.feed(stream(other)) == []
    assert rx.stats.bad_signature == 5


def test_signing_can_accept_unsigned_when_asked() -> None:
    rx = Codec(1, 191, signing=signed(accept_unsigned=True))
    assert [m.get_type() for m in rx.feed(stream(Codec(1, 1)))] == EXPECTED


def test_signing_rejects_replayed_frame() -> None:
    tx, rx = Codec(1, 1, signing=signed()), Codec(1, 191, signing=signed())
    frame = tx.encode(sample_messages()[0])
    assert len(rx.feed(frame)) == 1
    assert rx.feed(frame) == []
    assert rx.stats.bad_signature == 1


def test_key_file_raw_and_hex(tmp_path: Any) -> None:
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    hexf = tmp_path / "hex.key"
    hexf.write_text(KEY.hex() + "\n")
    assert load_signing_key(raw) == KEY
    assert load_signing_key(hexf) == KEY
    bad = tmp_path / "bad.key"
    bad.write_text("abcd")
    with pytest.raises(ValueError, match="32 bytes"):
        load_signing_key(bad)
    with pytest.raises(ValueError, match="32 bytes"):
        SigningConfig(b"short")
    text = tmp_path / "passphrase.key"
    text.write_text("not a key, a passphrase\n")  # refused, not hashed into some other key
    with pytest.raises(ValueError, match="64 hex digits"):
        load_signing_key(text)


# ----------------------------------------------------------------- decoding a subset
def test_frames_of_other_messages_are_checked_but_not_decoded() -> None:
    """decode_ids: the rest come out as RawFrames (header and bytes), CRC-checked, counted."""
    from companion.wire.codec import RawFrame, message_ids

    sender = Codec(1, 1)
    data = stream(sender)
    wanted = message_ids({"HEARTBEAT", "LOCAL_POSITION_NED"})
    codec = Codec(255, 190, decode_ids=wanted)
    out = codec.feed(data)
    assert [m.get_type() for m in out] == EXPECTED  # every valid frame, in order
    raw = [m for m in out if isinstance(m, RawFrame)]
    assert [m.get_type() for m in raw] == ["STATUSTEXT", "COMMAND_ACK", "COMMAND_LONG"]
    assert all((m.get_srcSystem(), m.get_srcComponent()) == (1, 1) for m in raw)
    assert raw[0].get_msgId() == dialect.MAVLINK_MSG_ID_STATUSTEXT
    assert b"".join(bytes(m.get_msgbuf()) for m in out) == data  # the wire's bytes
    decoded = [m for m in out if not isinstance(m, RawFrame)]
    assert decoded[1].x == 1.5
    assert codec.stats.frames_ok == 5
    assert codec.stats.frames_skipped == 3
    # A corrupt frame of a skipped message is still caught by its CRC, not passed on.
    frame = bytearray(sender.encode(sample_messages()[1]))
    frame[12] ^= 0xFF
    assert codec.feed(bytes(frame)) == []
    assert codec.stats.bad_crc >= 1
    assert codec.stats.frames_skipped == 3


def test_signing_decodes_every_frame() -> None:
    """Only pymavlink's decoding checks a signature: with signing on, nothing is skipped."""
    from companion.wire.codec import message_ids

    cfg = SigningConfig(KEY)
    codec = Codec(255, 190, signing=cfg, decode_ids=message_ids({"HEARTBEAT"}))
    assert codec.decode_ids is None
    out = codec.feed(stream(Codec(1, 1, signing=cfg)))
    assert [m.get_type() for m in out] == EXPECTED
    assert codec.stats.frames_skipped == 0


def test_message_ids_refuses_unknown_names() -> None:
    from companion.wire.codec import message_ids

    assert message_ids({"HEARTBEAT"}) == {0}
    with pytest.raises(ValueError, match="NOT_A_MESSAGE"):
        message_ids({"HEARTBEAT", "NOT_A_MESSAGE"})


@pytest.mark.parametrize("seq", [0, 1, 255])
def test_the_streamed_messages_are_packed_as_pymavlink_packs_them(seq: int) -> None:
    from companion.wire import codec
    from companion.wire.link import position_target_local_ned

    assert codec._mcrf4xx is not None  # else pymavlink packs them all, and this tests nothing
    msgs = [
        position_target_local_ned(123456, 1, 1, 10.5, -2.25, -4.0),
        position_target_local_ned(0, 0, 0, 0.0, 0.0, 0.0),  # zeros cut from the payload
        position_target_local_ned(2**32 - 1, 255, 255, -1e30, 3.0e-7, 1.0, yaw_rad=1.5),
        dialect.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3),
        dialect.MAVLink_heartbeat_message(0, 0, 0, 0, 0, 0),
    ]
    for msg in msgs:
        ours = Codec(7, 191)
        ours.mav.seq = seq
        mav = dialect.MAVLink(None, srcSystem=7, srcComponent=191)
        mav.seq = seq
        assert ours.encode(msg) == msg.pack(mav)
        assert ours.mav.seq == (seq + 1) % 256
