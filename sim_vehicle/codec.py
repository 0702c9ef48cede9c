"""The mock vehicle's MAVLink 2 codec, on pymavlink's generated one (``pack``, ``parse_buffer``).

Sans-I/O, between the endpoint's messages and a transport's bytes:

- ``VehicleCodec.pack(msg) -> bytes | None``: one frame from the vehicle's system id and the
  autopilot component, with the vehicle's next sequence number, signed when a key is set;
  None (counted ``malformed``) when pymavlink cannot pack it.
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

from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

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
        try:
            data: bytes = msg.pack(self._packer)
        except Exception:
            self.counters.malformed += 1
            return None
        # pack() stamps the codec's sequence number but only MAVLink.send() advances it;
        # clients use it to count loss, so every frame of this vehicle takes the next one.
        self._packer.seq = (self._packer.seq + 1) % 256
        return data

    def parser(self) -> FrameParser:
        return FrameParser(self.system_id, self.counters, self.signing_key)


__all__ = ["PROTECTED_MSG_IDS", "FrameParser", "VehicleCodec"]
