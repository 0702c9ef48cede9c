"""One mock vehicle's MAVLink endpoint, sans-I/O (in the style of h11 / aioquic).

The endpoint is driven by its caller and never reads a clock, touches a socket or asyncio::

    endpoint = Endpoint(vehicle, faults=FaultModel(Faults(), seed=0), step_s=0.02)
    out = endpoint.receive(msg, now_s)  # a decoded pymavlink message from a peer
    out += endpoint.poll(now_s)         # the vehicle advanced to now_s, texts, streams due
    endpoint.next_deadline_s()          # when poll() has something to do next (sim s)

Inputs: pymavlink messages (already decoded and signature-checked by ``codec``), the peer
each came from (any hashable key of the caller's; None when there is one) and sim time.
Outputs: ``Outgoing`` items, each a pymavlink message and the peer it goes to (None: every
peer). Telemetry, STATUSTEXT and HEARTBEAT go to every peer. Answers (COMMAND_ACK, a requested
message, parameter and mission replies) go where the personality sends them: PX4 serves every
client of a port from one mavlink instance, so they all see every answer; ArduPilot answers
on the link the request came on only, so a second ground station's ACKs never reach the
companion. The caller packs them
(``codec.VehicleCodec``: sequence numbers, signing), passes them through its fault model
(``faults.FaultModel``) and routes them. Counters the endpoint keeps (``not_for_us``,
``acks_withheld``, ``ftp_naks``) are in ``counters``; the codec and the transport count into
the same object.

Protocols:

Streams
    The personality's defaults (``rules.default_intervals_s``: PX4's onboard-link rates,
    ArduPilot's HEARTBEAT alone) until a client changes them (SET_MESSAGE_INTERVAL, the
    legacy REQUEST_DATA_STREAM groups that MAVProxy still uses, or ``set_message_interval``);
    the rates are the vehicle's, shared by every peer (ArduPilot keeps them per link: a
    client that asks for its streams sees no difference). Messages are built by
    ``messages.BUILDERS``; one not available yet (the start-up) is skipped. STATUSTEXT the
    vehicle has to say goes out at the next poll or after the message that caused it; a mode
    change goes out in a HEARTBEAT at once where the personality does that (ArduPilot), and
    ArduPilot announces HOME_POSITION and GPS_GLOBAL_ORIGIN when its EKF origin is set.
Commands
    COMMAND_INT is handled like COMMAND_LONG (x, y, z as params 5-7). A command the mock
    does not know gets COMMAND_ACK UNSUPPORTED and no STATUSTEXT (as the real autopilots
    answer commands they lack); other rejections come with the STATUSTEXTs the personality
    sends (ArduPilot's "Arm: ..." after the ACK; PX4 none: it reports through events).
    REQUEST_MESSAGE of a message that does not exist yet: DENIED (PX4) or ACCEPTED and no
    reply (ArduPilot, the origin and home before its EKF origin).
Parameters
    A read of an unknown name or index is not answered and a set of an unknown name changes
    nothing, as on the real autopilots; the personality's rules give the STATUSTEXT, if any,
    the wire encoding and the param_index of an answer by name (``rules`` docstring).
Missions, fences, rally points
    Enough to list, upload and clear; the vehicle does not fly them. ArduPilot keeps home
    as mission item 0.
FTP
    MAVLink FTP (FILE_TRANSFER_PROTOCOL) is not offered (AUTOPILOT_VERSION lacks the FTP
    capability), but every FTP request is answered at once with a NAK, so a ground station
    that tries FTP anyway (MAVProxy's parameter download, QGC, MAVSDK) falls back to the
    parameter protocol instead of waiting for its timeout: FileNotFound for an opcode that
    names a path, UnknownCommand for the rest. The reply echoes the session and the request
    opcode and carries the request's sequence number plus one, so a resent request gets the
    same reply.
"""

from __future__ import annotations

import collections
import math
import struct
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle import messages
from sim_vehicle.faults import FaultModel
from sim_vehicle.model import FORCE_ARM_MAGIC, Outcome, Result
from sim_vehicle.vehicle import Vehicle

AUTOPILOT_COMPONENT = 1
# A deadline rounded up to the tick grid may fall this fraction of a tick short of what is
# due (floats); a poll at it still counts that as due.
TICK_SLACK = 1e-6


# ArduPilot's legacy REQUEST_DATA_STREAM groups (MAVProxy still uses them).
DATA_STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (
        mavlink.MAVLINK_MSG_ID_SYS_STATUS, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
        mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
        mavlink.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT),
    mavlink.MAV_DATA_STREAM_POSITION: (
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    mavlink.MAV_DATA_STREAM_EXTRA1: (mavlink.MAVLINK_MSG_ID_ATTITUDE,),
    mavlink.MAV_DATA_STREAM_EXTRA2: (mavlink.MAVLINK_MSG_ID_VFR_HUD,),
    mavlink.MAV_DATA_STREAM_EXTRA3: (
        mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE),
}

# MAVLink FTP payload: a 12-byte little-endian header (seq_number u16, session, opcode, size,
# req_opcode, burst_complete, padding, offset u32), then up to 239 bytes of data.
FTP_HEADER = struct.Struct("<HBBBBBBI")
FTP_PAYLOAD_LEN = 251
FTP_OP_NAK = 129
FTP_OP_RESPONSES = frozenset({128, FTP_OP_NAK})  # ACK and NAK: answers, never answered
FTP_ERR_UNKNOWN_COMMAND = 7
FTP_ERR_FILE_NOT_FOUND = 10
# Opcodes whose data is a path: ListDirectory, OpenFileRO, CreateFile, RemoveFile,
# CreateDirectory, RemoveDirectory, OpenFileWO, TruncateFile, Rename, CalcFileCRC32.
FTP_PATH_OPCODES = frozenset({3, 4, 6, 8, 9, 10, 11, 12, 13, 14})

MISSION_TYPES = (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE,
                 mavlink.MAV_MISSION_TYPE_RALLY)


@dataclass(slots=True)
class Counters:
    """What one vehicle's link has seen. Mutable on purpose: endpoint, codec and transport
    count into it."""

    frames_in: int = 0
    frames_out: int = 0
    bad_crc: int = 0
    unknown_msg: int = 0
    malformed: int = 0
    garbage_bytes_events: int = 0
    bad_signature: int = 0
    unsigned_rejected: int = 0
    not_for_us: int = 0
    dropped_in: int = 0
    dropped_out: int = 0
    corrupted_out: int = 0
    acks_withheld: int = 0
    ftp_naks: int = 0
    frames_out_by_msg: collections.Counter[int] = field(default_factory=collections.Counter)


@dataclass(frozen=True, slots=True)
class Outgoing:
    """A message for the caller to pack and send: to ``peer``, or to every peer (None)."""

    msg: Any
    peer: Hashable | None = None


@dataclass(slots=True)
class Stream:
    interval_s: float
    next_due_s: float = 0.0


@dataclass(slots=True)
class _MissionUpload:
    mission_type: int
    count: int
    items: list[Any] = field(default_factory=list)


def _param_id(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


class Endpoint:
    """One vehicle's MAVLink endpoint; see the module docstring.

    ``epoch_unix_s``: the Unix time at sim time 0 (SYSTEM_TIME). ``step_s``: the longest
    the vehicle goes without a physics step (``next_deadline_s`` asks for a poll by then);
    None: only streams set the deadline.
    """

    def __init__(self, vehicle: Vehicle, *, faults: FaultModel | None = None,
                 epoch_unix_s: float = 0.0, step_s: float | None = None,
                 tick_s: float | None = None) -> None:
        self.vehicle = vehicle
        # tick_s: deadlines rounded up to this grid (the vehicle's physics grid), so that
        # every stream due within one tick goes out in one poll and the endpoints of a
        # server come due together (one wake for them all, as PX4's mavlink module sends
        # what is due at each pass of its loop); each stream keeps its average rate.
        self.tick_s = tick_s
        self._due_slack_s = 0.0 if tick_s is None else tick_s * TICK_SLACK
        self.faults = faults if faults is not None else FaultModel()
        self.epoch_unix_s = epoch_unix_s
        self.step_s = step_s
        self.counters = Counters()
        self.defaults_s = vehicle.rules.default_intervals_s
        self.streams = {mid: Stream(iv) for mid, iv in self.defaults_s.items()}
        self.missions: dict[int, list[Any]] = {k: [] for k in MISSION_TYPES}
        self._upload: _MissionUpload | None = None
        self._out: list[Outgoing] = []
        self._reply_to: Hashable | None = None  # the peer of the message being handled
        self._polled_s = 0.0
        self._streams_due_s = 0.0  # the earliest stream due (every default is due at 0)

    # ------------------------------------------------------------------ driving
    def receive(self, msg: Any, now_s: float, peer: Hashable | None = None) -> list[Outgoing]:
        """Handle one decoded message from ``peer`` at sim time ``now_s``."""
        handler = _HANDLERS.get(msg.get_type())
        if handler is None:
            return []
        if (msg.get_srcSystem() == self.vehicle.system_id
                and msg.get_srcComponent() == AUTOPILOT_COMPONENT):
            return []  # our own frames echoed back
        self._reply_to = peer if self.vehicle.rules.replies_to_sender else None
        try:
            handler(self, msg, now_s)
        finally:
            self._reply_to = None
        self._flush_statustext()
        self._flush_news(now_s)
        return self._take()

    def poll(self, now_s: float) -> list[Outgoing]:
        """Advance the vehicle to ``now_s``; what it has to say, and every stream due."""
        self.vehicle.advance(now_s)
        self._polled_s = max(self._polled_s, now_s)
        self._flush_statustext()
        self._flush_news(now_s)
        next_due_s = math.inf
        horizon_s = now_s + self._due_slack_s
        tick = self.tick_s
        for msg_id, stream in self.streams.items():
            if stream.interval_s <= 0.0:
                continue
            if horizon_s >= stream.next_due_s:
                self._send_stream(msg_id, now_s)
                stream.next_due_s += stream.interval_s
                if stream.next_due_s <= now_s:
                    if tick is None:
                        stream.next_due_s = now_s + stream.interval_s
                    else:
                        # A late poll: skip the missed sends but keep the stream's phase, so
                        # that it is due at the next tick again (now + interval, rounded up
                        # to the tick, would lose up to a tick on every late poll).
                        missed = (now_s - stream.next_due_s) // stream.interval_s + 1
                        stream.next_due_s += missed * stream.interval_s
            if stream.next_due_s < next_due_s:
                next_due_s = stream.next_due_s
        self._streams_due_s = next_due_s
        return self._take()

    def next_deadline_s(self) -> float | None:
        """The sim time of the next poll with work to do (None: none scheduled)."""
        due_s = self._streams_due_s
        if self.step_s is not None:
            due_s = min(due_s, self._polled_s + self.step_s)
        if self.vehicle.has_statustext:
            due_s = min(due_s, self.vehicle.now_s)
        if due_s == math.inf:
            return None
        tick = self.tick_s
        if tick is not None:
            due_s = math.ceil(due_s / tick - TICK_SLACK) * tick
        return due_s

    def set_message_interval(self, msg_id: int, interval_s: float, now_s: float) -> None:
        """Stream ``msg_id`` every ``interval_s`` (0: off) from ``now_s`` on."""
        stream = self.streams.setdefault(msg_id, Stream(0.0))
        stream.interval_s = interval_s
        stream.next_due_s = now_s
        self._streams_due_s = min(
            (s.next_due_s for s in self.streams.values() if s.interval_s > 0.0),
            default=math.inf)

    # ------------------------------------------------------------------ output
    def _emit(self, msg: Any) -> None:
        """To every peer."""
        self._out.append(Outgoing(msg))

    def _answer(self, msg: Any) -> None:
        """An answer to the message being handled: to its peer where the personality answers
        the sender only, else to every peer."""
        self._out.append(Outgoing(msg, self._reply_to))

    def _flush_news(self, now_s: float) -> None:
        v = self.vehicle
        mode_changed, origin_set = v.take_news()
        if mode_changed and v.rules.heartbeat_on_mode_change:
            self._emit(messages.heartbeat(v, now_s, self.epoch_unix_s))
        if origin_set and v.rules.announces_origin:
            for builder in (messages.gps_global_origin, messages.home_position):
                msg = builder(v, now_s, self.epoch_unix_s)
                if msg is not None:
                    self._emit(msg)

    def _take(self) -> list[Outgoing]:
        out, self._out = self._out, []
        return out

    def _flush_statustext(self) -> None:
        if not self.vehicle.has_statustext:
            return
        for text in self.vehicle.drain_statustext():
            self._emit(messages.statustext(text.severity, text.text))

    def _send_stream(self, msg_id: int, now_s: float) -> None:
        builder = messages.BUILDERS.get(msg_id)
        if builder is None:
            return
        msg = builder(self.vehicle, now_s, self.epoch_unix_s)
        if msg is not None:
            self._emit(msg)

    def _for_us(self, msg: Any, broadcast_ok: bool = True) -> bool:
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0)
        ok_sys = target_system == self.vehicle.system_id or (broadcast_ok and target_system == 0)
        ok_comp = target_component in (0, AUTOPILOT_COMPONENT)
        if not (ok_sys and ok_comp):
            self.counters.not_for_us += 1
            return False
        return True

    # ------------------------------------------------------------------ commands
    def _refuse(self, result: Result, text: str) -> Outcome:
        """A rejection by the endpoint (not the vehicle), explained in a STATUSTEXT where the
        personality sends them."""
        if self.vehicle.rules.sends_statustext:
            self._emit(messages.warning(text))
        return Outcome(result, text)

    def _ack(self, msg: Any, command: int, outcome: Outcome) -> None:
        if self.faults.withholds_ack(command):
            self.counters.acks_withheld += 1
            return
        self._answer(mavlink.MAVLink_command_ack_message(
            command, int(outcome.result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _on_command(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg):
            return
        params = [msg.param1, msg.param2, msg.param3, msg.param4]
        if msg.get_type() == "COMMAND_INT":
            params += [float(msg.x), float(msg.y), float(msg.z)]
        else:
            params += [msg.param5, msg.param6, msg.param7]
        outcome = self._command(msg.command, params, now_s)
        self._ack(msg, msg.command, outcome)

    def _command(self, command: int, p: list[float], now_s: float) -> Outcome:
        v = self.vehicle
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = abs(p[1] - FORCE_ARM_MAGIC) < 0.5
            if p[0] >= 0.5:
                return v.arm(now_s, force=force)
            return v.disarm(now_s, force=force)
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return self._refuse(Result.UNSUPPORTED, "Set mode: only custom modes")
            return v.set_mode(v.rules.custom_mode_from_command(p[1], p[2]), now_s)
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            return v.takeoff(p[6], now_s)
        if command == mavlink.MAV_CMD_NAV_LAND:
            return v.land(now_s)
        if command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return v.return_to_launch(now_s)
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(int(p[0]), now_s)
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = int(p[0]), p[1]
            if msg_id in v.rules.other_streams:
                return Outcome(Result.ACCEPTED)  # a stream the mock has no data for
            if msg_id not in messages.BUILDERS:
                return self._refuse(Result.DENIED, f"Message interval: {msg_id} not streamed")
            if interval_us < 0:
                interval_s = 0.0  # -1: off
            elif interval_us == 0:
                interval_s = self.defaults_s.get(msg_id, 0.0)  # 0: the default rate
            else:
                interval_s = interval_us / 1e6
            self.set_message_interval(msg_id, interval_s, now_s)
            return Outcome(Result.ACCEPTED)
        if command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = int(p[0])
            current = self.streams.get(msg_id)
            interval_us = (int(current.interval_s * 1e6)
                           if current is not None and current.interval_s > 0 else -1)
            self._answer(mavlink.MAVLink_message_interval_message(msg_id, interval_us))
            return Outcome(Result.ACCEPTED)
        if command == mavlink.MAV_CMD_GET_HOME_POSITION:
            return self._request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION, now_s)
        if command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now_s)
        # An unknown command is answered UNSUPPORTED without a STATUSTEXT, as PX4 and ArduPilot
        # do: ground stations probe commands a vehicle may lack, and each would be a popup.
        return Outcome(Result.UNSUPPORTED)

    def _request_message(self, msg_id: int, now_s: float) -> Outcome:
        builder = messages.BUILDERS.get(msg_id)
        if builder is None:
            return self._refuse(Result.UNSUPPORTED, f"Request message: {msg_id} unsupported")
        msg = builder(self.vehicle, now_s, self.epoch_unix_s)
        if msg is None:
            result = self.vehicle.rules.request_unavailable
            if result is Result.ACCEPTED:
                return Outcome(result)  # queued, and nothing to send (ArduPilot)
            return self._refuse(result, f"Request message: {msg_id} not available now")
        # The ACK goes first in real autopilots only sometimes; clients accept either order.
        self._answer(msg)
        return Outcome(Result.ACCEPTED)

    def _on_set_mode(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg, broadcast_ok=False):
            return
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            outcome = self._refuse(Result.UNSUPPORTED, "Set mode: only custom modes")
        else:
            outcome = self.vehicle.set_mode(msg.custom_mode, now_s)
        # ArduPilot answers SET_MODE with a COMMAND_ACK whose command is the message id.
        self._ack(msg, mavlink.MAVLINK_MSG_ID_SET_MODE, outcome)

    def _on_position_target(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg, broadcast_ok=False):
            return
        self.vehicle.position_target(
            now_s, frame=msg.coordinate_frame, type_mask=msg.type_mask,
            xyz=(msg.x, msg.y, msg.z), vxyz=(msg.vx, msg.vy, msg.vz),
            yaw_rad=msg.yaw, yaw_rate_rad_s=msg.yaw_rate)

    def _on_timesync(self, msg: Any, now_s: float) -> None:
        if msg.tc1 != 0:
            return
        # tc1 = 0 marks a request, so the answer never carries 0 (sim time 0 is boot).
        now_ns = max(1, int(now_s * 1e9))
        self._answer(mavlink.MAVLink_timesync_message(now_ns, msg.ts1))

    def _on_data_stream(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg):
            return
        groups = (DATA_STREAM_GROUPS.keys() if msg.req_stream_id == mavlink.MAV_DATA_STREAM_ALL
                  else [msg.req_stream_id])
        rate_hz = msg.req_message_rate
        for group in groups:
            for msg_id in DATA_STREAM_GROUPS.get(group, ()):
                interval = 1.0 / rate_hz if msg.start_stop and rate_hz > 0 else 0.0
                self.set_message_interval(msg_id, interval, now_s)

    # ------------------------------------------------------------------ FTP
    def _on_ftp(self, msg: Any, now_s: float) -> None:
        if msg.target_network != 0 or not self._for_us(msg):
            return
        payload = bytes(msg.payload)
        if len(payload) < FTP_HEADER.size:
            payload = payload.ljust(FTP_HEADER.size, b"\0")
        seq, session, opcode, _size, _req, _burst, _pad, _offset = FTP_HEADER.unpack_from(payload)
        if opcode in FTP_OP_RESPONSES:
            return
        error = FTP_ERR_FILE_NOT_FOUND if opcode in FTP_PATH_OPCODES else FTP_ERR_UNKNOWN_COMMAND
        self.counters.ftp_naks += 1
        reply = FTP_HEADER.pack((seq + 1) & 0xFFFF, session, FTP_OP_NAK, 1, opcode, 0, 0, 0)
        reply += bytes([error])
        self._answer(mavlink.MAVLink_file_transfer_protocol_message(
            0, msg.get_srcSystem(), msg.get_srcComponent(),
            list(reply.ljust(FTP_PAYLOAD_LEN, b"\0"))))

    # ------------------------------------------------------------------ parameters
    def _param_names(self) -> list[str]:
        return sorted(self.vehicle.params)

    def _param_value(self, name: str, *, by_name: bool = False) -> Any:
        """PARAM_VALUE for ``name``; ``by_name``: the answer to a read by name or to a set."""
        v = self.vehicle
        names = self._param_names()
        kind = v.param_type(name)
        wire = v.rules.param_to_wire(v.params[name], kind)
        index = names.index(name)
        if by_name:
            index = v.rules.by_name_index(index)
        return mavlink.MAVLink_param_value_message(
            name.encode("ascii"), wire, int(kind), len(names), index)

    def _param_info(self, text: str | None) -> None:
        if text is not None:
            self._emit(messages.statustext(mavlink.MAV_SEVERITY_INFO, text))

    def _on_param_request_list(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg):
            return
        for name in self._param_names():
            self._answer(self._param_value(name))

    def _on_param_request_read(self, msg: Any, now_s: float) -> None:
        """A read of an unknown name gets no answer (PX4 and ArduPilot alike); an index out
        of range gets none either, but PX4 says so in a STATUSTEXT."""
        if not self._for_us(msg):
            return
        names = self._param_names()
        if msg.param_index >= 0:
            if msg.param_index >= len(names):
                self._param_info(self.vehicle.rules.unknown_param_index_text(msg.param_index))
                return
            self._answer(self._param_value(names[msg.param_index]))
            return
        name = _param_id(msg.param_id)
        if name in self.vehicle.params:
            self._answer(self._param_value(name, by_name=True))

    def _on_param_set(self, msg: Any, now_s: float) -> None:
        """Set and answer with PARAM_VALUE. An unknown name changes nothing and gets no
        PARAM_VALUE: ArduPilot ignores it silently, PX4 sends "[pm] unknown param: NAME"."""
        if not self._for_us(msg, broadcast_ok=False):
            return
        v = self.vehicle
        name = _param_id(msg.param_id)
        if name not in v.params:
            self._param_info(v.rules.unknown_param_text(name))
            return
        value = v.rules.param_from_wire(msg.param_value, v.param_type(name))
        if not math.isfinite(value):
            return
        v.set_param(name, value)
        # A changed parameter is announced on every link (PX4 twice: the set's answer and
        # the change notification, as measured).
        for _ in range(v.rules.param_set_echoes):
            self._emit(self._param_value(name, by_name=True))

    # ------------------------------------------------------------------ missions
    def _mission_items(self, mission_type: int) -> list[Any]:
        items = list(self.missions.get(mission_type, []))
        v = self.vehicle
        if v.rules.home_is_mission_item_0 and mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            home = v.home_geodetic()
            items.insert(0, mavlink.MAVLink_mission_item_int_message(
                0, 0, 0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1,
                0, 0, 0, 0, int(home.lat_deg * 1e7), int(home.lon_deg * 1e7),
                home.alt_amsl_m, 0))
        return items

    def _on_mission_request_list(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg):
            return
        count = len(self._mission_items(msg.mission_type))
        self._answer(mavlink.MAVLink_mission_count_message(
            msg.get_srcSystem(), msg.get_srcComponent(), count, msg.mission_type))

    def _on_mission_request(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg):
            return
        items = self._mission_items(msg.mission_type)
        if not 0 <= msg.seq < len(items):
            self._mission_ack(msg, mavlink.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type)
            return
        it = items[msg.seq]
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if msg.get_type() == "MISSION_REQUEST":
            self._answer(mavlink.MAVLink_mission_item_message(
                src_sys, src_comp, msg.seq, it.frame, it.command, int(msg.seq == 0), 1,
                it.param1, it.param2, it.param3, it.param4, it.x / 1e7, it.y / 1e7, it.z,
                msg.mission_type))
        else:
            self._answer(mavlink.MAVLink_mission_item_int_message(
                src_sys, src_comp, msg.seq, it.frame, it.command, int(msg.seq == 0), 1,
                it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, msg.mission_type))

    def _mission_ack(self, msg: Any, result: int, mission_type: int) -> None:
        self._answer(mavlink.MAVLink_mission_ack_message(
            msg.get_srcSystem(), msg.get_srcComponent(), result, mission_type))

    def _on_mission_count(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg, broadcast_ok=False):
            return
        self._upload = _MissionUpload(msg.mission_type, msg.count)
        self._mission_next(msg)

    def _mission_next(self, msg: Any) -> None:
        up = self._upload
        assert up is not None
        if len(up.items) >= up.count:
            items = up.items
            if (self.vehicle.rules.home_is_mission_item_0
                    and up.mission_type == mavlink.MAV_MISSION_TYPE_MISSION and items):
                items = items[1:]  # item 0 is home
            self.missions[up.mission_type] = items
            self.vehicle.mission_counts[up.mission_type] = len(items)
            self._upload = None
            self._mission_ack(msg, mavlink.MAV_MISSION_ACCEPTED, up.mission_type)
            return
        self._answer(mavlink.MAVLink_mission_request_int_message(
            msg.get_srcSystem(), msg.get_srcComponent(), len(up.items), up.mission_type))

    def _on_mission_item(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg, broadcast_ok=False):
            return
        up = self._upload
        if up is None or msg.seq != len(up.items) or msg.mission_type != up.mission_type:
            return
        if msg.get_type() == "MISSION_ITEM":
            msg = mavlink.MAVLink_mission_item_int_message(
                msg.target_system, msg.target_component, msg.seq, msg.frame, msg.command,
                msg.current, msg.autocontinue, msg.param1, msg.param2, msg.param3, msg.param4,
                int(msg.x * 1e7), int(msg.y * 1e7), msg.z, msg.mission_type)
        up.items.append(msg)
        self._mission_next(msg)

    def _on_mission_clear(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg, broadcast_ok=False):
            return
        kinds = (list(MISSION_TYPES) if msg.mission_type == mavlink.MAV_MISSION_TYPE_ALL
                 else [msg.mission_type])
        for k in kinds:
            self.missions[k] = []
            self.vehicle.mission_counts[k] = 0
        self._mission_ack(msg, mavlink.MAV_MISSION_ACCEPTED, msg.mission_type)

    def _on_mission_ack(self, msg: Any, now_s: float) -> None:
        return  # the end of a download: nothing to do


_HANDLERS: dict[str, Callable[[Endpoint, Any, float], None]] = {
    "COMMAND_LONG": Endpoint._on_command,
    "COMMAND_INT": Endpoint._on_command,
    "SET_MODE": Endpoint._on_set_mode,
    "SET_POSITION_TARGET_LOCAL_NED": Endpoint._on_position_target,
    "TIMESYNC": Endpoint._on_timesync,
    "REQUEST_DATA_STREAM": Endpoint._on_data_stream,
    "PARAM_REQUEST_LIST": Endpoint._on_param_request_list,
    "PARAM_REQUEST_READ": Endpoint._on_param_request_read,
    "PARAM_SET": Endpoint._on_param_set,
    "MISSION_REQUEST_LIST": Endpoint._on_mission_request_list,
    "MISSION_REQUEST_INT": Endpoint._on_mission_request,
    "MISSION_REQUEST": Endpoint._on_mission_request,
    "MISSION_COUNT": Endpoint._on_mission_count,
    "MISSION_ITEM_INT": Endpoint._on_mission_item,
    "MISSION_ITEM": Endpoint._on_mission_item,
    "MISSION_CLEAR_ALL": Endpoint._on_mission_clear,
    "MISSION_ACK": Endpoint._on_mission_ack,
    "FILE_TRANSFER_PROTOCOL": Endpoint._on_ftp,
}

__all__ = [
    "AUTOPILOT_COMPONENT",
    "DATA_STREAM_GROUPS",
    "Counters",
    "Endpoint",
    "Outgoing",
    "Stream",
]
