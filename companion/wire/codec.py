"""MAVLink 2 framing and decoding on top of pymavlink's generated codec, with no I/O.

`Codec.feed(data)` takes any slice of a byte stream and returns the complete, valid
messages found so far; `Codec.encode(msg)` packs one message (signed when a key is set).

pymavlink's own `parse_buffer` drops a whole claimed frame when its CRC fails, so one
stray 0xFD in garbage can swallow the genuine frame that follows. Here the framing is
ours: a candidate frame that fails is skipped by one byte and the scan resumes, so a
valid frame is always found again. pymavlink's `MAVLink.decode` still does the CRC,
payload unpacking and signature check. Every rejected frame or garbage byte is counted
in `CodecStats` and dropped; nothing raises to the caller.

MAVLink 1 frames (0xFE) are recognised (so they are skipped whole, not rescanned) and
counted in `mavlink1_frames`, but never returned: this codec speaks MAVLink 2 only.

`Codec(..., decode_ids=IDS)` decodes only the messages it is told its owner reads. A frame of
any other message is still framed and CRC-checked (so a corrupt one is counted and rescanned,
and the mission log holds only valid frames), but its payload is never unpacked: it comes out
as a `RawFrame`, its header and bytes only, counted in `frames_skipped`. Decoding a message
costs several times its CRC (fastcrc's, in C). With signing on, every frame is decoded, as
only pymavlink's decoding checks a signature.
"""

from __future__ import annotations

import struct
from collections.abc import Collection
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

#: A decoded pymavlink message. pymavlink is untyped; this alias marks the boundary.
Message = Any

MAGIC_V2 = 0xFD
MAGIC_V1 = 0xFE
_HEADER_LEN_V2 = 10
_HEADER_LEN_V1 = 6
_CRC_LEN = 2
_SIGNATURE_LEN = 13
_IFLAG_SIGNED = 0x01
_MAX_PAYLOAD_LEN = 255
_SIGNING_EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01T00:00:00Z, the MAVLink signing epoch

#: A pymavlink module usable by anyone who builds messages (the mock vehicle, tests).
dialect: Any = mavlink


@dataclass(slots=True)
class CodecStats:
    """Counters of what the decoder saw. Mutable: the codec increments them in place."""

    frames_ok: int = 0  # valid frames, decoded or skipped
    frames_skipped: int = 0  # valid frames of messages not decoded (RawFrame)
    frames_sent: int = 0
    bad_crc: int = 0
    unknown_msgid: int = 0
    #: Signed with another key, or replayed (a timestamp not newer than its stream's last).
    bad_signature: int = 0
    #: Not signed at all, with signing on.
    unsigned_rejected: int = 0
    mavlink1_frames: int = 0
    bad_payload: int = 0
    garbage_bytes: int = 0

    def as_dict(self) -> dict[str, int]:
        return {f.name: int(getattr(self, f.name)) for f in fields(self)}

    @property
    def frames_dropped(self) -> int:
        return (
            self.bad_crc
            + self.unknown_msgid
            + self.bad_signature
            + self.unsigned_rejected
            + self.mavlink1_frames
            + self.bad_payload
        )


class RawFrame:
    """A valid frame of a message the codec was told not to decode: what its header says,
    and its bytes (for the mission log and for a back end that forwards frames), in the
    accessors of pymavlink's messages, so that it travels where a message does."""

    __slots__ = ("_msgbuf", "_msgid", "_name", "_src_component", "_src_system")

    def __init__(self, msgbuf: bytearray, msgid: int, name: str) -> None:
        self._msgbuf = msgbuf
        self._msgid = msgid
        self._name = name
        self._src_system = msgbuf[5]
        self._src_component = msgbuf[6]

    def get_type(self) -> str:
        return self._name

    def get_msgId(self) -> int:
        return self._msgid

    def get_srcSystem(self) -> int:
        return self._src_system

    def get_srcComponent(self) -> int:
        return self._src_component

    def get_seq(self) -> int:
        return self._msgbuf[4]  # MAVLink 2: magic, len, incompat, compat, seq, sysid, compid

    def get_msgbuf(self) -> bytearray:
        return self._msgbuf

    def __repr__(self) -> str:
        return f"RawFrame({self._name}, from {self._src_system}/{self._src_component})"


def message_ids(names: Collection[str]) -> frozenset[int]:
    """The dialect's message ids of message names (HEARTBEAT -> 0); ValueError on a name the
    dialect does not have."""
    by_name = {cls.msgname: msgid for msgid, cls in mavlink.mavlink_map.items()}
    unknown = sorted(set(names) - by_name.keys())
    if unknown:
        raise ValueError(f"not MAVLink messages of the dialect: {', '.join(unknown)}")
    return frozenset(by_name[n] for n in names)


@dataclass(frozen=True, slots=True)
class SigningConfig:
    """MAVLink 2 signing: a 32-byte secret, a link id, and whether unsigned frames pass."""

    secret_key: bytes
    link_id: int = 0
    accept_unsigned: bool = False
    #: Initial outgoing timestamp in the MAVLink signing unit (10 us since 2015-01-01).
    initial_timestamp_10us: int = 0

    def __post_init__(self) -> None:
        if len(self.secret_key) != 32:
            raise ValueError(f"a MAVLink signing key is 32 bytes, got {len(self.secret_key)}")
        if not 0 <= self.link_id <= 255:
            raise ValueError(f"link_id must be 0..255, got {self.link_id}")


def signing_timestamp_10us(unix_time_s: float) -> int:
    """The MAVLink signing timestamp (10 us units since 2015-01-01) for a UNIX time."""
    return max(0, int((unix_time_s - _SIGNING_EPOCH_UNIX_S) * 100_000))


def load_signing_key(path: str | Path) -> bytes:
    """Read a signing key file: 32 raw bytes, or 64 hexadecimal characters (whitespace ok).

    A MAVProxy passphrase (``signing setup PASS``) is the SHA-256 of PASS: write its 64 hex
    digits to the file. Anything else is refused (ValueError naming the file) rather than
    guessed at, so a mistyped key cannot become a different key."""
    raw = Path(path).read_bytes()
    if len(raw) == 32:
        return raw
    try:
        key = bytes.fromhex(raw.decode("ascii", errors="strict").strip())
    except (UnicodeDecodeError, ValueError):
        raise ValueError(f"{path}: a signing key file holds 32 raw bytes or 64 hex digits"
                         ) from None
    if len(key) != 32:
        raise ValueError(f"{path}: a signing key is 32 bytes (or 64 hex digits), got {len(key)}")
    return key


class Codec:
    """One MAVLink 2 endpoint's encoder and stream decoder.

    `system_id`/`component_id` are put on every frame this codec encodes. The same codec
    decodes frames from anyone; filtering by sender is the link state machine's job.
    """

    def __init__(
        self,
        system_id: int,
        component_id: int,
        *,
        signing: SigningConfig | None = None,
        decode_ids: Collection[int] | None = None,
    ) -> None:
        self._mav: Any = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._buf = bytearray()
        self.stats = CodecStats()
        self.signing = signing
        #: The message ids decoded; None: every one (signing on: every one, see the module).
        self.decode_ids: frozenset[int] | None = (
            None if decode_ids is None or signing is not None else frozenset(decode_ids))
        if signing is not None:
            sig = self._mav.signing
            sig.secret_key = signing.secret_key
            sig.link_id = signing.link_id
            sig.sign_outgoing = True
            sig.timestamp = signing.initial_timestamp_10us
            if signing.accept_unsigned:
                sig.allow_unsigned_callback = _accept_any_unsigned
            else:
                sig.allow_unsigned_callback = None

    @property
    def system_id(self) -> int:
        return int(self._mav.srcSystem)

    @property
    def component_id(self) -> int:
        return int(self._mav.srcComponent)

    @property
    def mav(self) -> Any:
        """The pymavlink `MAVLink` object, for its `*_encode` message builders only."""
        return self._mav

    @property
    def buffered_bytes(self) -> int:
        return len(self._buf)

    # ------------------------------------------------------------------ encode
    def encode(self, msg: Message) -> bytes:
        """Pack one message as a MAVLink 2 frame (signed when signing is on)."""
        mav = self._mav
        cls = type(msg)
        if cls.id in _PACKED_HERE and self.signing is None:
            frame = _pack_v2(cls, msg, mav.seq, mav.srcSystem, mav.srcComponent)
        else:
            frame = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        self.stats.frames_sent += 1
        return frame

    # ------------------------------------------------------------------ decode
    def feed(self, data: bytes | bytearray | memoryview) -> list[Message]:
        """Add received bytes; return every complete valid message now available."""
        self._buf += data
        out: list[Message] = []
        buf = self._buf
        pos = 0
        n = len(buf)
        while pos < n:
            magic = buf[pos]
            if magic != MAGIC_V2 and magic != MAGIC_V1:
                nxt = _next_magic(buf, pos + 1)
                self.stats.garbage_bytes += nxt - pos
                pos = nxt
                continue
            step = self._try_frame(buf, pos, n, out)
            if step == 0:  # incomplete frame: wait for more bytes
                break
            pos += step
        del buf[:pos]
        return out

    def _try_frame(self, buf: bytearray, pos: int, n: int, out: list[Message]) -> int:
        """Examine a candidate frame at `pos`; return bytes consumed, 0 if incomplete."""
        if buf[pos] == MAGIC_V1:
            return self._try_v1(buf, pos, n)
        if n - pos < 3:
            return 0
        payload_len = buf[pos + 1]
        incompat = buf[pos + 2]
        if incompat & ~_IFLAG_SIGNED:
            return self._garbage(1)
        frame_len = _HEADER_LEN_V2 + payload_len + _CRC_LEN
        if incompat & _IFLAG_SIGNED:
            frame_len += _SIGNATURE_LEN
        if n - pos < _HEADER_LEN_V2:
            return 0
        msgid = buf[pos + 7] | (buf[pos + 8] << 8) | (buf[pos + 9] << 16)
        msgtype = mavlink.mavlink_map.get(msgid)
        if msgtype is not None and payload_len > msgtype.unpacker.size:
            return self._garbage(1)  # longer than the message can be: not a frame
        if n - pos < frame_len:
            return 0
        if msgtype is None:
            # No CRC_EXTRA to check against: accept it as a frame of a message we do not
            # know only when a frame start follows it (wait for that byte: such frames
            # are dropped anyway, so waiting costs nothing and protects what follows).
            end = pos + frame_len
            if end == n:
                return 0
            if buf[end] == MAGIC_V2 or buf[end] == MAGIC_V1:
                self.stats.unknown_msgid += 1
                return frame_len
            return self._garbage(1)
        if not _crc_ok(buf, pos, frame_len, payload_len, msgtype.crc_extra):
            self.stats.bad_crc += 1
            return self._garbage_after_bad_frame()
        frame = bytearray(buf[pos : pos + frame_len])
        wanted = self.decode_ids
        if wanted is not None and msgid not in wanted:
            self.stats.frames_ok += 1
            self.stats.frames_skipped += 1
            out.append(RawFrame(frame, msgid, msgtype.msgname))
            return frame_len
        try:
            msg = self._mav.decode(frame)
        except mavlink.MAVError as exc:
            if "signature" in str(exc).lower():
                if incompat & _IFLAG_SIGNED:
                    self.stats.bad_signature += 1
                else:
                    self.stats.unsigned_rejected += 1
                return frame_len
            self.stats.bad_payload += 1
            return self._garbage_after_bad_frame()
        except (struct.error, ValueError, TypeError, IndexError):
            self.stats.bad_payload += 1
            return self._garbage_after_bad_frame()
        self.stats.frames_ok += 1
        out.append(msg)
        return frame_len

    def _try_v1(self, buf: bytearray, pos: int, n: int) -> int:
        if n - pos < 2:
            return 0
        frame_len = _HEADER_LEN_V1 + buf[pos + 1] + _CRC_LEN
        if n - pos < _HEADER_LEN_V1:
            return 0
        msgtype = mavlink.mavlink_map.get(buf[pos + 5])
        if msgtype is None:
            return self._garbage(1)
        if n - pos < frame_len:
            return 0
        if not _crc_ok(buf, pos, frame_len, buf[pos + 1], msgtype.crc_extra, v1=True):
            return self._garbage(1)
        self.stats.mavlink1_frames += 1
        return frame_len

    def _garbage(self, count: int) -> int:
        self.stats.garbage_bytes += count
        return count

    def _garbage_after_bad_frame(self) -> int:
        # The bad frame's bytes are rescanned, one byte on, so that a genuine frame that
        # began inside it is not lost. They are already counted as one bad frame.
        return 1


#: The messages the companion sends on every period (its setpoint stream, its HEARTBEAT),
#: packed here rather than by pymavlink's `MAVLink_message._pack` (several header and CRC
#: objects a frame): the same bytes (tests/wire/test_codec.py holds them to it), in a third
#: of the time. Only messages of scalar fields, unsigned.
_PACKED_HERE = frozenset({mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
                          mavlink.MAVLINK_MSG_ID_HEARTBEAT})
_mcrf4xx: Any = getattr(mavlink, "mcrf4xx", None)  # fastcrc's CRC-16/MCRF4XX, when installed
_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


def crc16(data: bytes) -> int:
    """MAVLink's CRC-16/MCRF4XX (X.25) of ``data``: fastcrc's (a pymavlink dependency) when
    installed, else pymavlink's own."""
    if _mcrf4xx is not None:
        return int(_mcrf4xx(data, 0xFFFF))
    return int(mavlink.x25crc(data).crc)


def frame_v2(msg_id: int, crc_extra: int, payload: bytes, seq: int, system_id: int,
             component_id: int, incompat_flags: int = 0) -> bytes:
    """A MAVLink 2 frame of ``payload`` as pymavlink packs it, byte for byte: the payload's
    trailing zero bytes cut (one kept), the CRC over header, payload and CRC_EXTRA; a signed
    frame's signature (``incompat_flags`` with MAVLINK_IFLAG_SIGNED) is the caller's to
    append. The one statement of the framing: the companion's codec and the mock vehicle's
    (sim_vehicle.codec) both pack with it."""
    cut = payload.rstrip(b"\0") or payload[:1]
    body = _HEADER_V2.pack(MAGIC_V2, len(cut), incompat_flags, 0, seq, system_id, component_id,
                           msg_id & 0xFFFF, msg_id >> 16) + cut
    return body + _CRC.pack(crc16(body[1:] + bytes((crc_extra,))))


def _pack_v2(cls: Any, msg: Message, seq: int, system_id: int, component_id: int) -> bytes:
    """pymavlink's MAVLink 2 packing of an unsigned frame of scalar fields (``frame_v2``)."""
    payload: bytes = cls.unpacker.pack(*[getattr(msg, name) for name in cls.ordered_fieldnames])
    frame = frame_v2(cls.id, cls.crc_extra, payload, seq, system_id, component_id)
    msg._msgbuf = bytearray(frame)  # as pymavlink's pack leaves it (get_msgbuf)
    msg._crc = frame[-2] | (frame[-1] << 8)
    return frame


def _accept_any_unsigned(_mav: Any, _msgid: int) -> bool:
    return True


def _next_magic(buf: bytearray, start: int) -> int:
    n = len(buf)
    i2 = buf.find(MAGIC_V2, start)
    i1 = buf.find(MAGIC_V1, start)
    candidates = [i for i in (i1, i2) if i >= 0]
    return min(candidates) if candidates else n


def _crc_ok(
    buf: bytearray,
    pos: int,
    frame_len: int,
    payload_len: int,
    crc_extra: int,
    *,
    v1: bool = False,
) -> bool:
    header_len = _HEADER_LEN_V1 if v1 else _HEADER_LEN_V2
    body_end = pos + header_len + payload_len
    crc = mavlink.x25crc(bytes(buf[pos + 1 : body_end]))
    crc.accumulate(bytes((crc_extra,)))
    received = buf[body_end] | (buf[body_end + 1] << 8)
    return bool(int(crc.crc) == received)
