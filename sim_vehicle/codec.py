"""The mock vehicle's MAVLink 2 codec, on pymavlink's generated one (its classes, ``parse_buffer``).

Sans-I/O, between the endpoint's messages and a transport's bytes:

- ``VehicleCodec.pack(msg) -> bytes | None``: one frame from the vehicle's system id and the
  autopilot component, with the vehicle's next sequence number, signed when a key is set;
  None (counted ``malformed``) when it cannot be packed. The frame is built from each
  message class's own description (pymavlink's wire-order fields, ``struct`` format, CRC
  extra) through one prebuilt ``FrameLayout`` per class: the same bytes as pymavlink's
  ``msg.pack`` (a test compares them for every message the mock sends), in a third of its
  time, which matters at a fleet's 221 frames per vehicle per second. The framing itself
  (header, payload cut, CRC) is the companion's (`companion.wire.codec.frame_v2`).
- ``VehicleCodec.parser()`` -> a ``FrameParser`` per byte stream (one per TCP connection, one
  for all of a vehicle's UDP datagrams): ``feed(data) -> [msg]``, the good messages, with
  every kind of bad input counted in the endpoint's ``Counters``.

Signing lives here, at the codec: with a 32-byte key, outgoing frames are signed, and
incoming commands, setpoints, mode, parameter and mission writes that are unsigned or
wrongly signed are dropped and counted (``unsigned_rejected``, ``bad_signature``); other
messages (heartbeats, requests) are accepted unsigned so a ground station can still watch.
The signing timestamp to start from is the caller's (the codec reads no clock); the rule
that turns a UNIX time into one is the companion's codec's
(`companion.wire.codec.signing_timestamp_10us`, which the server imports). A replayed frame
(a timestamp not newer than its stream's last) fails pymavlink's signature check and is
counted as ``bad_signature``.
"""

from __future__ import annotations

import hashlib
import operator
import struct
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.wire.codec import frame_v2
from sim_vehicle.endpoint import AUTOPILOT_COMPONENT, Counters

# Messages that change the vehicle: with signing on, these must be signed with our key.
PROTECTED_MSG_IDS = frozenset({
    mavlink.MAVLINK_MSG_ID_COMMAND_LONG,
    mavlink.MAVLINK_MSG_ID_COMMAND_INT,
    mavlink.MAVLINK_MSG_ID_SET_MODE,
    mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
    mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
    mavlink.MAVLINK_MSG_ID_PARAM_SET,
    mavlink.MAVLINK_MSG_ID_MISSION_COUNT,
    mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT,
    mavlink.MAVLINK_MSG_ID_MISSION_ITEM,
    mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL,
})


class FrameParser:
    """Decodes one byte stream; see the module docstring."""

    def __init__(self, system_id: int, counters: Counters, signing_key: bytes | None) -> None:
        self._counters = counters
        parser = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=AUTOPILOT_COMPONENT)
        parser.robust_parsing = True
        if signing_key is not None:
            parser.signing.secret_key = signing_key
            parser.signing.allow_unsigned_callback = self._allow_unsigned
        self._parser = parser
        self._badsig_seen = 0

    def _allow_unsigned(self, mav: Any, msg_id: int) -> bool:
        # Called for unsigned and for wrongly signed frames; tell them apart by badsig.
        if msg_id not in PROTECTED_MSG_IDS:
            return True
        if mav.signing.badsig_count != self._badsig_seen:
            self._badsig_seen = mav.signing.badsig_count
            self._counters.bad_signature += 1
        else:
            self._counters.unsigned_rejected += 1
        return False

    def feed(self, data: bytes) -> list[Any]:
        """Decode, count every kind of bad input, and return the good messages."""
        c = self._counters
        good: list[Any] = []
        try:
            msgs = self._parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises a variety on hostile input; never let it out
            c.malformed += 1
            return good
        for msg in msgs:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                reason = getattr(msg, "reason", "")
                if "CRC" in reason:
                    c.bad_crc += 1
                elif "signature" in reason:
                    pass  # counted by the signing callback
                elif "prefix" in reason:
                    c.garbage_bytes_events += 1
                else:
                    c.malformed += 1
                continue
            if kind == "UNKNOWN" or kind.startswith("UNKNOWN_"):
                c.unknown_msg += 1
                continue
            c.frames_in += 1
            good.append(msg)
        return good


SIGNING_LINK_TIMESTAMP = struct.Struct("<BQ")  # link id and the 48-bit timestamp (7 bytes)


class FrameLayout:
    """How one pymavlink message class goes on the wire: its fields in wire order, read as
    the generated ``pack`` reads them (a char field from its raw bytes ``_NAME_raw``, other
    arrays flattened), its payload ``struct``, message id and CRC extra. Built once per class.
    """

    def __init__(self, cls: Any) -> None:
        self.msg_id: int = cls.id
        self.crc_extra: int = cls.crc_extra
        self.payload = cls.unpacker
        by_name = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
        ordered: list[str] = list(cls.ordered_fieldnames)
        # array_lengths follow ordered_fieldnames; a char array is one bytes value ("50s").
        arrays = [(n, k) for n, k in zip(ordered, cls.array_lengths, strict=True)
                  if k and by_name[n] != "char"]
        names = [f"_{n}_raw" if by_name[n] == "char" else n for n in ordered]
        if not arrays:
            getter = operator.attrgetter(*names)
            self.values: Callable[[Any], tuple[Any, ...]] = (
                (lambda m: (getter(m),)) if len(names) == 1 else getter)
        else:
            lengths = dict(arrays)

            def values(m: Any) -> tuple[Any, ...]:
                out: list[Any] = []
                for n in names:
                    v = getattr(m, n)
                    if n in lengths:
                        out.extend(v[:lengths[n]])
                    else:
                        out.append(v)
                return tuple(out)

            self.values = values


_LAYOUTS: dict[type, FrameLayout] = {}


def layout(cls: type) -> FrameLayout:
    """The class's ``FrameLayout``, built on first use."""
    found = _LAYOUTS.get(cls)
    if found is None:
        found = _LAYOUTS[cls] = FrameLayout(cls)
    return found


class VehicleCodec:
    """Packs one vehicle's frames and makes its parsers; see the module docstring."""

    def __init__(self, system_id: int, counters: Counters, *, signing_key: bytes | None = None,
                 link_id: int = 0, signing_timestamp_10us: int = 0) -> None:
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError("a MAVLink 2 signing key is 32 bytes")
        self.system_id = system_id
        self.counters = counters
        self.signing_key = signing_key
        self._packer = mavlink.MAVLink(None, srcSystem=system_id,
                                       srcComponent=AUTOPILOT_COMPONENT)
        if signing_key is not None:
            signing = self._packer.signing
            signing.secret_key = signing_key
            signing.sign_outgoing = True
            signing.link_id = link_id & 0xFF
            # Receivers reject a new stream more than a minute behind their own clock.
            signing.timestamp = signing_timestamp_10us

    def pack(self, msg: Any) -> bytes | None:
        """One MAVLink 2 frame, byte for byte as pymavlink's ``msg.pack`` makes it."""
        try:
            lay = layout(type(msg))
            payload: bytes = lay.payload.pack(*lay.values(msg))
        except Exception:
            self.counters.malformed += 1
            return None
        packer = self._packer
        signing = packer.signing
        signed = signing.sign_outgoing
        frame = frame_v2(lay.msg_id, lay.crc_extra, payload, packer.seq, self.system_id,
                         AUTOPILOT_COMPONENT, mavlink.MAVLINK_IFLAG_SIGNED if signed else 0)
        if signed:
            frame += SIGNING_LINK_TIMESTAMP.pack(signing.link_id, signing.timestamp)[:7]
            frame += hashlib.sha256(signing.secret_key + frame).digest()[:6]
            signing.timestamp += 1
        # Clients use the sequence number to count loss: every frame takes the next one.
        packer.seq = (packer.seq + 1) % 256
        return frame

    def parser(self) -> FrameParser:
        return FrameParser(self.system_id, self.counters, self.signing_key)


__all__ = ["PROTECTED_MSG_IDS", "FrameLayout", "FrameParser", "VehicleCodec", "layout"]
