"""The MAVLink 2 endpoint of one or more mock vehicles, with fault injection.

PX4 personality: UDP the way PX4 SITL does it. Vehicle i binds 14580+i and sends to
127.0.0.1:14540+i until it hears a client, so ``udpin:0.0.0.0:14540+i`` finds it; every
address that sends a valid frame becomes a peer and gets the telemetry too. ArduPilot
personality: TCP listening on 5760+10i (SITL ``-I i``); every connection is a peer.

Use from tests and from the world (one event loop, no threads)::

    vehicles = [Vehicle(Personality.PX4, system_id=1)]
    async with MockVehicleServer(vehicles, ports=0, speed=4.0) as server:
        host, port = server.address(0)        # where the vehicle listens
        url = server.client_url(0)            # what mavutil / MAVSDK should open
        server.add_step_hook(world.on_step)   # called as hook(now_s) after every physics step
        north_m, east_m, down_m = server.true_position(0)
        server.counters(0).bad_crc            # what the link has seen

``ports=0`` binds ephemeral ports; ``remote_ports=[p]`` makes PX4 vehicle 0 send to
127.0.0.1:p before it hears anyone (``None``: only learn). Time: one ``SimClock`` turns the
injected wall clock (``time.monotonic`` by default) into sim seconds at ``speed`` times wall
time; vehicles, streams, faults and step hooks all read it, so ``--speed K`` is consistent.
A host stall longer than 0.1 s pauses sim time instead of skipping it (see ``SimClock``).
Stream intervals, fault periods and delays are sim time.

Faults (``Faults``) apply per frame on the way out and per datagram on the way in (UDP),
with every random draw from one seeded ``numpy.random.Generator``. Signing: with a 32-byte
key, outgoing frames are signed and incoming commands, setpoints, mode, parameter and mission
writes that are unsigned or wrongly signed are rejected and counted; other messages (heartbeats,
requests) are accepted unsigned so a ground station can still watch.

MAVLink FTP (FILE_TRANSFER_PROTOCOL) is not offered (AUTOPILOT_VERSION lacks the FTP
capability), but every FTP request is answered at once with a NAK, so a ground station that
tries FTP anyway (MAVProxy's parameter download, QGC, MAVSDK) falls back to the parameter
protocol instead of waiting for its timeout: FileNotFound for an opcode that names a path,
UnknownCommand for the rest. The reply echoes the session and the request opcode and carries
the request's sequence number plus one, so a resent request gets the same reply.

Commands: COMMAND_INT is handled like COMMAND_LONG (x, y, z as params 5-7). A command the mock
does not know gets COMMAND_ACK UNSUPPORTED and no STATUSTEXT (as the real autopilots answer
commands they lack); every other rejection comes with a STATUSTEXT saying why. Parameters: a
read of an unknown name or index is not answered and a set of an unknown name changes nothing,
as on the real autopilots (PX4 adds a "[pm] unknown param" STATUSTEXT); ArduPilot's answers to
a read by name and to a set carry param_index -1, PX4's the parameter's index. Closing the
server ends every TCP connection with EOF after what was already sent, and waits for them.

Decoding uses pymavlink's generated codec directly (``parse_buffer``, ``pack``).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import functools
import math
import struct
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

# The key-file reader is shared with the companion so both ends read the same files alike.
from companion.wire.codec import load_signing_key as read_signing_key
from sim_vehicle.vehicle import (
    FORCE_ARM_MAGIC,
    LandedState,
    Outcome,
    ParamType,
    Px4Mode,
    Result,
    Vehicle,
    px4_mode,
)

PX4_REMOTE_PORT_BASE = 14540
PX4_LOCAL_PORT_BASE = 14580
ARDUPILOT_TCP_PORT_BASE = 5760
ARDUPILOT_TCP_PORT_STEP = 10
AUTOPILOT_COMPONENT = 1
PEER_TIMEOUT_WALL_S = 10.0
TCP_WRITE_BUFFER_LIMIT = 1 << 20
UNIX_2015_S = 1420070400  # MAVLink signing timestamps count 10 us units from 2015-01-01
PARAM_INDEX_NONE = 0xFFFF  # PARAM_VALUE.param_index -1 (the field is uint16)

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

# Default stream intervals in sim seconds (0: off until a client asks).
DEFAULT_INTERVALS_S: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.1,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 0.1,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 2.0,
    mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 10.0,
    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 0.1,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 0.25,
}

# ArduPilot's legacy REQUEST_DATA_STREAM groups (MAVProxy still uses them).
DATA_STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (
        mavlink.MAVLINK_MSG_ID_SYS_STATUS, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
        mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED),
    mavlink.MAV_DATA_STREAM_POSITION: (
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    mavlink.MAV_DATA_STREAM_EXTRA1: (mavlink.MAVLINK_MSG_ID_ATTITUDE,),
    mavlink.MAV_DATA_STREAM_EXTRA2: (mavlink.MAVLINK_MSG_ID_VFR_HUD,),
    mavlink.MAV_DATA_STREAM_EXTRA3: (
        mavlink.MAVLINK_MSG_ID_BATTERY_STATUS, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE),
}

SENSORS_PRESENT = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)

CAPABILITIES_COMMON = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)


class SimClock:
    """Sim seconds since start, ``speed`` times the injected wall clock, pausing over stalls.

    A gap longer than ``max_gap_wall_s`` between two readings advances sim time by only
    ``max_gap_wall_s``: like PX4 SITL in lockstep, a host that stalls (a loaded CI runner, a
    VM descheduled for half a second) slows the simulation down instead of jumping it ahead,
    so the vehicle never sees a setpoint gap its client did not make. The time given up is
    kept in ``paused_wall_s``. The server reads the clock every physics step, so in normal
    running no gap comes near the limit.
    """

    def __init__(self, speed: float = 1.0, wall: Callable[[], float] = time.monotonic,
                 max_gap_wall_s: float = 0.1) -> None:
        if speed <= 0.0:
            raise ValueError("speed must be positive")
        if max_gap_wall_s <= 0.0:
            raise ValueError("max_gap_wall_s must be positive")
        self.speed = speed
        self.max_gap_wall_s = max_gap_wall_s
        self.paused_wall_s = 0.0
        self._wall = wall
        self._last_wall_s = wall()
        self._sim_s = 0.0

    def now_s(self) -> float:
        wall_s = self._wall()
        gap_s = wall_s - self._last_wall_s
        if gap_s > self.max_gap_wall_s:
            self.paused_wall_s += gap_s - self.max_gap_wall_s
            gap_s = self.max_gap_wall_s
        if gap_s > 0.0:
            self._sim_s += gap_s * self.speed
            self._last_wall_s = wall_s
        return self._sim_s

    def wall_s(self, sim_s: float) -> float:
        return sim_s / self.speed


@dataclass(frozen=True, slots=True)
class Faults:
    """Link faults. Probabilities per frame (out) or datagram (in); times in sim seconds."""

    loss_p: float = 0.0
    delay_ms: float = 0.0
    reorder_p: float = 0.0  # a frame held back by 1-3 extra delays, so later ones overtake
    corrupt_p: float = 0.0  # one byte of the frame replaced by a random byte
    silent_start_s: float | None = None  # the link carries nothing in either direction
    silent_duration_s: float = 0.0
    unacked_commands: frozenset[int] = frozenset()  # executed, but the ACK is never sent
    gps_outages: tuple[tuple[float, float], ...] = ()  # (start_s, duration_s), per vehicle

    def silent(self, now_s: float) -> bool:
        start = self.silent_start_s
        return start is not None and start <= now_s < start + self.silent_duration_s


@dataclass(slots=True)
class Counters:
    """What one vehicle's link has seen. Mutable on purpose: the server counts into it."""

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


@dataclass(slots=True)
class _Stream:
    interval_s: float
    next_due_s: float = 0.0


@dataclass(slots=True)
class _Peer:
    """One client: a UDP address or a TCP connection, with its own parser for TCP."""

    send: Callable[[bytes], None]
    parser: Any = None
    last_heard_wall_s: float = 0.0
    permanent: bool = False
    writer: asyncio.StreamWriter | None = None


@dataclass(slots=True)
class _MissionUpload:
    mission_type: int
    count: int
    items: list[Any] = field(default_factory=list)


class _Slot:
    """One vehicle and its link state."""

    def __init__(self, index: int, vehicle: Vehicle, server: MockVehicleServer) -> None:
        self.server = server
        self.index = index
        self.vehicle = vehicle
        self.counters = Counters()
        self.packer = mavlink.MAVLink(None, srcSystem=vehicle.system_id,
                                      srcComponent=AUTOPILOT_COMPONENT)
        if server.signing_key is not None:
            signing = self.packer.signing
            signing.secret_key = server.signing_key
            signing.sign_outgoing = True
            signing.link_id = index & 0xFF
            # Receivers reject a new stream more than a minute behind their own clock.
            signing.timestamp = int((time.time() - UNIX_2015_S) * 1e5)
        self.streams = {mid: _Stream(iv) for mid, iv in DEFAULT_INTERVALS_S.items()}
        self.peers: dict[Any, _Peer] = {}
        self.udp_transport: asyncio.DatagramTransport | None = None
        self.tcp_server: asyncio.Server | None = None
        # Every accepted TCP connection: its writer and the task serving it, until it ends.
        self.tcp_clients: dict[asyncio.Task[None], asyncio.StreamWriter] = {}
        self.udp_parser: Any = None
        self.bound: tuple[str, int] | None = None
        self.remote: tuple[str, int] | None = None
        self.missions: dict[int, list[Any]] = {0: [], 1: [], 2: []}
        self.upload: _MissionUpload | None = None

    def new_parser(self) -> Any:
        parser = mavlink.MAVLink(None, srcSystem=self.vehicle.system_id,
                                 srcComponent=AUTOPILOT_COMPONENT)
        parser.robust_parsing = True
        key = self.server.signing_key
        if key is not None:
            parser.signing.secret_key = key
            seen = {"badsig": 0}

            def allow_unsigned(mav: Any, msg_id: int) -> bool:
                # Called for unsigned and for wrongly signed frames; tell them apart by badsig.
                if msg_id not in PROTECTED_MSG_IDS:
                    return True
                if mav.signing.badsig_count != seen["badsig"]:
                    seen["badsig"] = mav.signing.badsig_count
                    self.counters.bad_signature += 1
                else:
                    self.counters.unsigned_rejected += 1
                return False

            parser.signing.allow_unsigned_callback = allow_unsigned
        return parser


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, server: MockVehicleServer, slot: _Slot) -> None:
        self._server = server
        self._slot = slot

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self._server._on_udp(self._slot, data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while no client listens: normal for PX4-style UDP.
        pass


StepHook = Callable[[float], None]


class MockVehicleServer:
    """Async context manager serving ``vehicles`` over MAVLink 2; see the module docstring."""

    def __init__(
        self,
        vehicles: Sequence[Vehicle],
        *,
        host: str = "127.0.0.1",
        ports: Sequence[int] | int | None = None,
        remote_ports: Sequence[int | None] | None = None,
        speed: float = 1.0,
        faults: Faults = Faults(),
        seed: int = 0,
        signing_key: bytes | None = None,
        clock: Callable[[], float] = time.monotonic,
        step_s: float = 0.02,
    ) -> None:
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError("a MAVLink 2 signing key is 32 bytes")
        self.vehicles = list(vehicles)
        self.host = host
        self.faults = faults
        self.signing_key = signing_key
        self.clock = SimClock(speed, clock)
        self.step_s = step_s
        self._rng = np.random.default_rng(seed)
        self._slots = [_Slot(i, v, self) for i, v in enumerate(self.vehicles)]
        self._hooks: list[StepHook] = []
        self._task: asyncio.Task[None] | None = None
        self._delayed: set[asyncio.TimerHandle] = set()  # frames held back by delay/reorder
        self._wake = asyncio.Event()
        self._epoch_unix_s = time.time()
        n = len(self.vehicles)
        if ports is None:
            self._ports = [
                PX4_LOCAL_PORT_BASE + i if v.is_px4
                else ARDUPILOT_TCP_PORT_BASE + ARDUPILOT_TCP_PORT_STEP * i
                for i, v in enumerate(self.vehicles)
            ]
            default_remote: list[int | None] = [PX4_REMOTE_PORT_BASE + i for i in range(n)]
        else:
            self._ports = [ports] * n if isinstance(ports, int) else list(ports)
            default_remote = [None] * n
        self._remote_ports = list(remote_ports) if remote_ports is not None else default_remote
        for slot in self._slots:
            for start, duration in faults.gps_outages:
                slot.vehicle.gps_outages = (*slot.vehicle.gps_outages, (start, duration))

    # ------------------------------------------------------------------ public API
    async def __aenter__(self) -> MockVehicleServer:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        for slot, port, remote in zip(self._slots, self._ports, self._remote_ports, strict=True):
            slot.udp_parser = slot.new_parser()
            if slot.vehicle.is_px4:
                transport, _ = await loop.create_datagram_endpoint(
                    functools.partial(_UdpProtocol, self, slot), local_addr=(self.host, port))
                slot.udp_transport = transport
                slot.bound = transport.get_extra_info("sockname")[:2]
                if remote is not None:
                    slot.remote = ("127.0.0.1", remote)
                    slot.peers[slot.remote] = self._udp_peer(slot, slot.remote, permanent=True)
            else:
                srv = await asyncio.start_server(
                    functools.partial(self._tcp_accept, slot), host=self.host, port=port)
                slot.tcp_server = srv
                slot.bound = srv.sockets[0].getsockname()[:2]
        self._task = asyncio.create_task(self._run(), name="sim-vehicle-server")

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        for handle in self._delayed:
            handle.cancel()
        self._delayed.clear()
        for slot in self._slots:
            if slot.udp_transport is not None:
                slot.udp_transport.close()
            if slot.tcp_server is not None:
                slot.tcp_server.close()  # no new connections
                await self._close_tcp_clients(slot)
                await slot.tcp_server.wait_closed()

    async def _close_tcp_clients(self, slot: _Slot) -> None:
        """End every TCP connection: the client reads what was already sent, then EOF.

        Closing a writer flushes it and ends its reader with EOF, so each connection's task
        leaves its loop and finishes by itself; close() waits for that (Python 3.11's
        ``Server.wait_closed`` does not), so no task is left for the event loop to cancel at
        shutdown, which would log a CancelledError traceback from asyncio's stream callback.
        A peer that reads nothing cannot take the rest of its buffer: it is aborted.
        """
        clients = dict(slot.tcp_clients)
        if not clients:
            return
        for writer in clients.values():
            writer.close()
        _done, pending = await asyncio.wait(clients, timeout=1.0)
        for task in pending:
            clients[task].transport.abort()
        if pending:
            _done, pending = await asyncio.wait(pending, timeout=1.0)
        for task in pending:  # still running after its connection is gone: cancel, collect
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    def address(self, index: int) -> tuple[str, int]:
        """The local (host, port) vehicle ``index`` is bound to (UDP for PX4, TCP for ArduPilot)."""
        bound = self._slots[index].bound
        if bound is None:
            raise RuntimeError("server not started")
        return bound

    def client_url(self, index: int) -> str:
        """A mavutil connection string that reaches vehicle ``index``."""
        host, port = self.address(index)
        slot = self._slots[index]
        if not slot.vehicle.is_px4:
            return f"tcp:{host}:{port}"
        if slot.remote is not None:
            return f"udpin:0.0.0.0:{slot.remote[1]}"
        return f"udpout:{host}:{port}"

    def counters(self, index: int) -> Counters:
        return self._slots[index].counters

    def true_position(self, index: int) -> tuple[float, float, float]:
        """True (north_m, east_m, down_m) of vehicle ``index`` in its local frame, now."""
        vehicle = self._slots[index].vehicle
        vehicle.advance(self.clock.now_s())
        return vehicle.position_ned

    def now_s(self) -> float:
        return self.clock.now_s()

    def add_step_hook(self, hook: StepHook) -> None:
        """Call ``hook(now_s)`` after every physics step (the world runs in this loop)."""
        self._hooks.append(hook)

    def remove_step_hook(self, hook: StepHook) -> None:
        self._hooks.remove(hook)

    def set_message_interval(self, index: int, msg_id: int, interval_s: float) -> None:
        stream = self._slots[index].streams.setdefault(msg_id, _Stream(0.0))
        stream.interval_s = interval_s
        stream.next_due_s = self.clock.now_s()
        self._wake.set()

    # ------------------------------------------------------------------ main loop
    async def _run(self) -> None:
        while True:
            now_s = self.clock.now_s()
            next_s = now_s + self.step_s
            for slot in self._slots:
                slot.vehicle.advance(now_s)
            for hook in list(self._hooks):
                hook(now_s)
            for slot in self._slots:
                self._flush_statustext(slot)
                for msg_id, stream in slot.streams.items():
                    if stream.interval_s <= 0.0:
                        continue
                    if now_s >= stream.next_due_s:
                        self._send_stream(slot, msg_id)
                        stream.next_due_s += stream.interval_s
                        if stream.next_due_s <= now_s:
                            stream.next_due_s = now_s + stream.interval_s
                    next_s = min(next_s, stream.next_due_s)
            delay = self.clock.wall_s(next_s - self.clock.now_s())
            self._wake.clear()
            if delay > 0.0:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._wake.wait(), delay)
            else:
                await asyncio.sleep(0)

    # ------------------------------------------------------------------ I/O
    def _udp_peer(self, slot: _Slot, addr: tuple[str, int], permanent: bool = False) -> _Peer:
        transport = slot.udp_transport
        assert transport is not None
        return _Peer(send=lambda data: transport.sendto(data, addr),
                     last_heard_wall_s=time.monotonic(), permanent=permanent)

    def _on_udp(self, slot: _Slot, data: bytes, addr: tuple[str, int]) -> None:
        now_s = self.clock.now_s()
        if self.faults.silent(now_s) or self._chance(self.faults.loss_p):
            slot.counters.dropped_in += 1
            return
        msgs = self._parse(slot, slot.udp_parser, data)
        if not msgs:
            return
        peer = slot.peers.get(addr)
        if peer is None:
            peer = self._udp_peer(slot, addr)
            slot.peers[addr] = peer
        peer.last_heard_wall_s = time.monotonic()
        for msg in msgs:
            self._handle(slot, msg)

    def _tcp_accept(self, slot: _Slot, reader: asyncio.StreamReader,
                    writer: asyncio.StreamWriter) -> None:
        """A plain (not async) accept callback: the server owns the connection's task.

        Given a coroutine, asyncio's start_server makes the task itself, and close() could not
        wait for one that had not started yet; this way every connection is known at once.
        """
        task = asyncio.get_running_loop().create_task(
            self._tcp_client(slot, reader, writer), name="sim-vehicle-tcp-client")
        slot.tcp_clients[task] = writer
        task.add_done_callback(lambda t: slot.tcp_clients.pop(t, None))

    async def _tcp_client(self, slot: _Slot, reader: asyncio.StreamReader,
                          writer: asyncio.StreamWriter) -> None:
        parser = slot.new_parser()

        def send(data: bytes) -> None:
            if writer.is_closing():
                return
            if writer.transport.get_write_buffer_size() > TCP_WRITE_BUFFER_LIMIT:
                slot.counters.dropped_out += 1
                return
            writer.write(data)

        key = id(writer)
        slot.peers[key] = _Peer(send=send, parser=parser, permanent=True, writer=writer)
        try:
            while True:
                data = await reader.read(65536)
                if not data:
                    break
                if self.faults.silent(self.clock.now_s()):
                    slot.counters.dropped_in += 1
                    continue
                for msg in self._parse(slot, parser, data):
                    self._handle(slot, msg)
        except (ConnectionError, OSError):
            pass
        finally:
            slot.peers.pop(key, None)
            writer.close()

    def _parse(self, slot: _Slot, parser: Any, data: bytes) -> list[Any]:
        """Decode, count every kind of bad input, and return the good messages."""
        good: list[Any] = []
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises a variety on hostile input; never let it out
            slot.counters.malformed += 1
            return good
        for msg in msgs:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                reason = getattr(msg, "reason", "")
                if "CRC" in reason:
                    slot.counters.bad_crc += 1
                elif "signature" in reason:
                    pass  # counted by the signing callback
                elif "prefix" in reason:
                    slot.counters.garbage_bytes_events += 1
                else:
                    slot.counters.malformed += 1
                continue
            if kind == "UNKNOWN" or kind.startswith("UNKNOWN_"):
                slot.counters.unknown_msg += 1
                continue
            slot.counters.frames_in += 1
            good.append(msg)
        return good

    def _chance(self, p: float) -> bool:
        return p > 0.0 and float(self._rng.random()) < p

    def _emit(self, slot: _Slot, msg: Any) -> None:
        """Pack once, then deliver to every peer through the fault model."""
        try:
            data = msg.pack(slot.packer)
        except Exception:
            slot.counters.malformed += 1
            return
        # pack() stamps the codec's sequence number but only MAVLink.send() advances it;
        # clients use it to count loss, so every frame of this vehicle takes the next one.
        slot.packer.seq = (slot.packer.seq + 1) % 256
        msg_id = msg.get_msgId()
        now_s = self.clock.now_s()
        wall = time.monotonic()
        for key, peer in list(slot.peers.items()):
            if not peer.permanent and wall - peer.last_heard_wall_s > PEER_TIMEOUT_WALL_S:
                del slot.peers[key]
                continue
            self._deliver(slot, peer, data, now_s, msg_id)

    def _deliver(self, slot: _Slot, peer: _Peer, data: bytes, now_s: float,
                 msg_id: int) -> None:
        f = self.faults
        if f.silent(now_s) or self._chance(f.loss_p):
            slot.counters.dropped_out += 1
            return
        if self._chance(f.corrupt_p):
            buf = bytearray(data)
            buf[int(self._rng.integers(len(buf)))] = int(self._rng.integers(256))
            data = bytes(buf)
            slot.counters.corrupted_out += 1
        delay_s = f.delay_ms / 1000.0
        if self._chance(f.reorder_p):
            delay_s += max(delay_s, 0.01) * float(self._rng.integers(1, 4))
        slot.counters.frames_out += 1
        slot.counters.frames_out_by_msg[msg_id] += 1
        if delay_s > 0.0:
            self._send_later(self.clock.wall_s(delay_s), peer, data)
        else:
            peer.send(data)

    def _send_later(self, wall_s: float, peer: _Peer, data: bytes) -> None:
        """Send after wall_s, unless the server closes first (close() cancels the timer)."""
        handle: asyncio.TimerHandle

        def fire() -> None:
            self._delayed.discard(handle)
            peer.send(data)

        handle = asyncio.get_running_loop().call_later(wall_s, fire)
        self._delayed.add(handle)

    # ------------------------------------------------------------------ protocol
    def _for_us(self, slot: _Slot, msg: Any, broadcast_ok: bool = True) -> bool:
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0)
        ok_sys = target_system == slot.vehicle.system_id or (broadcast_ok and target_system == 0)
        ok_comp = target_component in (0, AUTOPILOT_COMPONENT)
        if not (ok_sys and ok_comp):
            slot.counters.not_for_us += 1
            return False
        return True

    def _handle(self, slot: _Slot, msg: Any) -> None:
        kind = msg.get_type()
        handler = _HANDLERS.get(kind)
        if handler is None:
            return
        if msg.get_srcSystem() == slot.vehicle.system_id and msg.get_srcComponent() == 1:
            return  # our own frames echoed back
        handler(self, slot, msg)
        self._flush_statustext(slot)

    def _flush_statustext(self, slot: _Slot) -> None:
        for text in slot.vehicle.drain_statustext():
            self._emit(slot, mavlink.MAVLink_statustext_message(
                int(text.severity), text.text.encode("utf-8")[:50]))

    def _refuse(self, slot: _Slot, result: Result, text: str) -> Outcome:
        """A rejection by the link layer (not the vehicle), explained in a STATUSTEXT."""
        self._emit(slot, mavlink.MAVLink_statustext_message(
            mavlink.MAV_SEVERITY_WARNING, text.encode("utf-8")[:50]))
        return Outcome(result, text)

    def _ack(self, slot: _Slot, msg: Any, command: int, outcome: Outcome) -> None:
        if command in self.faults.unacked_commands:
            slot.counters.acks_withheld += 1
            return
        self._emit(slot, mavlink.MAVLink_command_ack_message(
            command, int(outcome.result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _on_command(self, slot: _Slot, msg: Any) -> None:
        if not self._for_us(slot, msg):
            return
        params = [msg.param1, msg.param2, msg.param3, msg.param4]
        if msg.get_type() == "COMMAND_INT":
            params += [float(msg.x), float(msg.y), float(msg.z)]
        else:
            params += [msg.param5, msg.param6, msg.param7]
        outcome = self._command(slot, msg.command, params)
        self._ack(slot, msg, msg.command, outcome)

    def _command(self, slot: _Slot, command: int, p: list[float]) -> Outcome:
        v = slot.vehicle
        now_s = self.clock.now_s()
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = abs(p[1] - FORCE_ARM_MAGIC) < 0.5
            if p[0] >= 0.5:
                return v.arm(now_s, force=force)
            return v.disarm(now_s, force=force)
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return self._refuse(slot, Result.UNSUPPORTED, "Set mode: only custom modes")
            mode = px4_mode(int(p[1]), int(p[2])) if v.is_px4 else int(p[1])
            return v.set_mode(mode, now_s)
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            return v.takeoff(p[6], now_s)
        if command == mavlink.MAV_CMD_NAV_LAND:
            return v.land(now_s)
        if command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return v.return_to_launch(now_s)
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(slot, int(p[0]))
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = int(p[0]), p[1]
            if msg_id not in _BUILDERS:
                return self._refuse(slot, Result.DENIED, f"Message interval: {msg_id} not streamed")
            if interval_us < 0:
                interval_s = 0.0  # -1: off
            elif interval_us == 0:
                interval_s = DEFAULT_INTERVALS_S.get(msg_id, 0.0)  # 0: the default rate
            else:
                interval_s = interval_us / 1e6
            self.set_message_interval(slot.index, msg_id, interval_s)
            return Outcome(Result.ACCEPTED)
        if command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = int(p[0])
            current = slot.streams.get(msg_id)
            interval_us = (int(current.interval_s * 1e6)
                           if current is not None and current.interval_s > 0 else -1)
            self._emit(slot, mavlink.MAVLink_message_interval_message(msg_id, interval_us))
            return Outcome(Result.ACCEPTED)
        if command == mavlink.MAV_CMD_GET_HOME_POSITION:
            return self._request_message(slot, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        if command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._request_message(slot, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        # An unknown command is answered UNSUPPORTED without a STATUSTEXT, as PX4 and ArduPilot
        # do: ground stations probe commands a vehicle may lack, and each would be a popup.
        return Outcome(Result.UNSUPPORTED)

    def _request_message(self, slot: _Slot, msg_id: int) -> Outcome:
        builder = _BUILDERS.get(msg_id)
        if builder is None:
            return self._refuse(slot, Result.UNSUPPORTED, f"Request message: {msg_id} unsupported")
        msg = builder(self, slot)
        if msg is None:
            return self._refuse(slot, Result.TEMPORARILY_REJECTED,
                                f"Request message: {msg_id} not available now")
        # The ACK goes first in real autopilots only sometimes; clients accept either order.
        self._emit(slot, msg)
        return Outcome(Result.ACCEPTED)

    def _on_set_mode(self, slot: _Slot, msg: Any) -> None:
        if not self._for_us(slot, msg, broadcast_ok=False):
            return
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            outcome = self._refuse(slot, Result.UNSUPPORTED, "Set mode: only custom modes")
        else:
            outcome = slot.vehicle.set_mode(msg.custom_mode, self.clock.now_s())
        # ArduPilot answers SET_MODE with a COMMAND_ACK whose command is the message id.
        self._ack(slot, msg, mavlink.MAVLINK_MSG_ID_SET_MODE, outcome)

    def _on_position_target(self, slot: _Slot, msg: Any) -> None:
        if not self._for_us(slot, msg, broadcast_ok=False):
            return
        slot.vehicle.position_target(
            self.clock.now_s(), frame=msg.coordinate_frame, type_mask=msg.type_mask,
            xyz=(msg.x, msg.y, msg.z), vxyz=(msg.vx, msg.vy, msg.vz),
            yaw_rad=msg.yaw, yaw_rate_rad_s=msg.yaw_rate)

    def _on_timesync(self, slot: _Slot, msg: Any) -> None:
        if msg.tc1 != 0:
            return
        # tc1 = 0 marks a request, so the answer never carries 0 (sim time 0 is boot).
        now_ns = max(1, int(self.clock.now_s() * 1e9))
        self._emit(slot, mavlink.MAVLink_timesync_message(now_ns, msg.ts1))

    def _on_data_stream(self, slot: _Slot, msg: Any) -> None:
        if not self._for_us(slot, msg):
            return
        groups = (DATA_STREAM_GROUPS.keys() if msg.req_stream_id == mavlink.MAV_DATA_STREAM_ALL
                  else [msg.req_stream_id])
        rate_hz = msg.req_message_rate
        for group in groups:
            for msg_id in DATA_STREAM_GROUPS.get(group, ()):
                interval = 1.0 / rate_hz if msg.start_stop and rate_hz > 0 else 0.0
                self.set_message_interval(slot.index, msg_id, interval)

    def _on_ftp(self, slot: _Slot, msg: Any) -> None:
        if msg.target_network != 0 or not self._for_us(slot, msg):
            return
        payload = bytes(msg.payload)
        if len(payload) < FTP_HEADER.size:
            payload = payload.ljust(FTP_HEADER.size, b"\0")
        seq, session, opcode, _size, _req, _burst, _pad, _offset = FTP_HEADER.unpack_from(payload)
        if opcode in FTP_OP_RESPONSES:
            return
        error = FTP_ERR_FILE_NOT_FOUND if opcode in FTP_PATH_OPCODES else FTP_ERR_UNKNOWN_COMMAND
        slot.counters.ftp_naks += 1
        reply = FTP_HEADER.pack((seq + 1) & 0xFFFF, session, FTP_OP_NAK, 1, opcode, 0, 0, 0)
        reply += bytes([error])
        self._emit(slot, mavlink.MAVLink_file_transfer_protocol_message(
            0, msg.get_srcSystem(), msg.get_srcComponent(),
            list(reply.ljust(FTP_PAYLOAD_LEN, b"\0"))))

    # --- parameters
    def _param_names(self, slot: _Slot) -> list[str]:
        return sorted(slot.vehicle.params)

    def _param_value(self, slot: _Slot, name: str, *, by_name: bool = False) -> Any:
        """PARAM_VALUE for ``name``; ``by_name``: the answer to a read by name or to a set.

        PX4 always reports the parameter's index. ArduPilot echoes the index of the request,
        so a read by name (index -1) and the PARAM_VALUE after a PARAM_SET carry -1 (65535 on
        the wire: the field is uint16).
        """
        v = slot.vehicle
        names = self._param_names(slot)
        kind = v.param_type(name)
        value = v.params[name]
        if v.is_px4 and kind is not ParamType.REAL32:
            # PX4 sends integers bytewise in the float field.
            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        else:
            wire = float(value)
        index = PARAM_INDEX_NONE if by_name and not v.is_px4 else names.index(name)
        return mavlink.MAVLink_param_value_message(
            name.encode("ascii"), wire, int(kind), len(names), index)

    def _param_info(self, slot: _Slot, text: str) -> None:
        self._emit(slot, mavlink.MAVLink_statustext_message(
            mavlink.MAV_SEVERITY_INFO, text.encode("utf-8")[:50]))

    def _on_param_request_list(self, slot: _Slot, msg: Any) -> None:
        if not self._for_us(slot, msg):
            return
        for name in self._param_names(slot):
            self._emit(slot, self._param_value(slot, name))

    def _on_param_request_read(self, slot: _Slot, msg: Any) -> None:
        """A read of an unknown name gets no answer (PX4 and ArduPilot alike); an index out
        of range gets none either, but PX4 says so in a STATUSTEXT."""
        if not self._for_us(slot, msg):
            return
        names = self._param_names(slot)
        if msg.param_index >= 0:
            if msg.param_index >= len(names):
                if slot.vehicle.is_px4:
                    self._param_info(slot, f"[pm] unknown param ID: {msg.param_index}")
                return
            self._emit(slot, self._param_value(slot, names[msg.param_index]))
            return
        name = _param_id(msg.param_id)
        if name in slot.vehicle.params:
            self._emit(slot, self._param_value(slot, name, by_name=True))

    def _on_param_set(self, slot: _Slot, msg: Any) -> None:
        """Set and answer with PARAM_VALUE. An unknown name changes nothing and gets no
        PARAM_VALUE: ArduPilot ignores it silently, PX4 sends "[pm] unknown param: NAME"."""
        if not self._for_us(slot, msg, broadcast_ok=False):
            return
        v = slot.vehicle
        name = _param_id(msg.param_id)
        if name not in v.params:
            if v.is_px4:
                self._param_info(slot, f"[pm] unknown param: {name}")
            return
        value = msg.param_value
        if v.is_px4 and v.param_type(name) is not ParamType.REAL32:
            value = struct.unpack("<i", struct.pack("<f", value))[0]
        if not math.isfinite(value):
            return
        v.set_param(name, value)
        self._emit(slot, self._param_value(slot, name, by_name=True))

    # --- missions (enough to list, upload and clear; the vehicle does not fly them)
    def _mission_items(self, slot: _Slot, mission_type: int) -> list[Any]:
        items = list(slot.missions.get(mission_type, []))
        if not slot.vehicle.is_px4 and mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            home = slot.vehicle.home_geodetic()
            # ArduPilot keeps home as item 0 of the mission.
            items.insert(0, mavlink.MAVLink_mission_item_int_message(
                0, 0, 0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1,
                0, 0, 0, 0, int(home.lat_deg * 1e7), int(home.lon_deg * 1e7),
                home.alt_amsl_m, 0))
        return items

    def _on_mission_request_list(self, slot: _Slot, msg: Any) -> None:
        if not self._for_us(slot, msg):
            return
        count = len(self._mission_items(slot, msg.mission_type))
        self._emit(slot, mavlink.MAVLink_mission_count_message(
            msg.get_srcSystem(), msg.get_srcComponent(), count, msg.mission_type))

    def _on_mission_request(self, slot: _Slot, msg: Any) -> None:
        if not self._for_us(slot, msg):
            return
        items = self._mission_items(slot, msg.mission_type)
        if not 0 <= msg.seq < len(items):
            self._mission_ack(slot, msg, mavlink.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type)
            return
        it = items[msg.seq]
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if msg.get_type() == "MISSION_REQUEST":
            self._emit(slot, mavlink.MAVLink_mission_item_message(
                src_sys, src_comp, msg.seq, it.frame, it.command, int(msg.seq == 0), 1,
                it.param1, it.param2, it.param3, it.param4, it.x / 1e7, it.y / 1e7, it.z,
                msg.mission_type))
        else:
            self._emit(slot, mavlink.MAVLink_mission_item_int_message(
                src_sys, src_comp, msg.seq, it.frame, it.command, int(msg.seq == 0), 1,
                it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, msg.mission_type))

    def _mission_ack(self, slot: _Slot, msg: Any, result: int, mission_type: int) -> None:
        self._emit(slot, mavlink.MAVLink_mission_ack_message(
            msg.get_srcSystem(), msg.get_srcComponent(), result, mission_type))

    def _on_mission_count(self, slot: _Slot, msg: Any) -> None:
        if not self._for_us(slot, msg, broadcast_ok=False):
            return
        slot.upload = _MissionUpload(msg.mission_type, msg.count)
        self._mission_next(slot, msg)

    def _mission_next(self, slot: _Slot, msg: Any) -> None:
        up = slot.upload
        assert up is not None
        if len(up.items) >= up.count:
            items = up.items
            if not slot.vehicle.is_px4 and up.mission_type == 0 and items:
                items = items[1:]  # item 0 is home on ArduPilot
            slot.missions[up.mission_type] = items
            slot.vehicle.mission_counts[up.mission_type] = len(items)
            slot.upload = None
            self._mission_ack(slot, msg, mavlink.MAV_MISSION_ACCEPTED, up.mission_type)
            return
        self._emit(slot, mavlink.MAVLink_mission_request_int_message(
            msg.get_srcSystem(), msg.get_srcComponent(), len(up.items), up.mission_type))

    def _on_mission_item(self, slot: _Slot, msg: Any) -> None:
        if not self._for_us(slot, msg, broadcast_ok=False):
            return
        up = slot.upload
        if up is None or msg.seq != len(up.items) or msg.mission_type != up.mission_type:
            return
        if msg.get_type() == "MISSION_ITEM":
            msg = mavlink.MAVLink_mission_item_int_message(
                msg.target_system, msg.target_component, msg.seq, msg.frame, msg.command,
                msg.current, msg.autocontinue, msg.param1, msg.param2, msg.param3, msg.param4,
                int(msg.x * 1e7), int(msg.y * 1e7), msg.z, msg.mission_type)
        up.items.append(msg)
        self._mission_next(slot, msg)

    def _on_mission_clear(self, slot: _Slot, msg: Any) -> None:
        if not self._for_us(slot, msg, broadcast_ok=False):
            return
        kinds = [0, 1, 2] if msg.mission_type == mavlink.MAV_MISSION_TYPE_ALL else [
            msg.mission_type]
        for k in kinds:
            slot.missions[k] = []
            slot.vehicle.mission_counts[k] = 0
        self._mission_ack(slot, msg, mavlink.MAV_MISSION_ACCEPTED, msg.mission_type)

    def _on_mission_ack(self, slot: _Slot, msg: Any) -> None:
        return  # the end of a download: nothing to do

    # ------------------------------------------------------------------ telemetry
    def _send_stream(self, slot: _Slot, msg_id: int) -> None:
        builder = _BUILDERS.get(msg_id)
        if builder is None:
            return
        msg = builder(self, slot)
        if msg is not None:
            self._emit(slot, msg)

    def _boot_ms(self) -> int:
        return int(self.clock.now_s() * 1000.0) & 0xFFFFFFFF

    def _heartbeat(self, slot: _Slot) -> Any:
        v = slot.vehicle
        base = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED)
        if v.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if v.is_px4 and v.mode >> 16 & 0xFF == 4:
            base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        autopilot = (mavlink.MAV_AUTOPILOT_PX4 if v.is_px4
                     else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
        status = mavlink.MAV_STATE_ACTIVE if v.armed else mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, autopilot, base, v.mode, status, 3)

    def _sys_status(self, slot: _Slot) -> Any:
        v = slot.vehicle
        health = SENSORS_PRESENT
        if not v.gps_ok():
            health &= ~(mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_PREARM_CHECK)
        if v.battery_pct <= 10.0:
            health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        voltage_mv, current_ca = self._battery_electrics(v)
        return mavlink.MAVLink_sys_status_message(
            SENSORS_PRESENT, SENSORS_PRESENT, health, 200, voltage_mv, current_ca,
            round(v.battery_pct), 0, 0, 0, 0, 0, 0)

    @staticmethod
    def _battery_electrics(v: Vehicle) -> tuple[int, int]:
        # 4S LiPo from 16.8 V full to 13.2 V empty; hover current 15 A.
        voltage_mv = int(13200 + 3600 * v.battery_pct / 100.0)
        current_ca = 1500 if v.armed else 50
        return voltage_mv, current_ca

    def _global_position(self, slot: _Slot) -> Any:
        v = slot.vehicle
        if not v.gps_ok():
            return None  # no global estimate without GPS
        geo = v.geodetic()
        s = v.state
        hdg = round(math.degrees(s.yaw_rad) % 360.0 * 100) % 36000
        return mavlink.MAVLink_global_position_int_message(
            self._boot_ms(), round(geo.lat_deg * 1e7), round(geo.lon_deg * 1e7),
            round(geo.alt_amsl_m * 1000), round(v.altitude_m * 1000),
            round(s.vn_m_s * 100), round(s.ve_m_s * 100), round(s.vd_m_s * 100),
            hdg)

    def _local_position(self, slot: _Slot) -> Any:
        s = slot.vehicle.state
        return mavlink.MAVLink_local_position_ned_message(
            self._boot_ms(), s.north_m, s.east_m, s.down_m, s.vn_m_s, s.ve_m_s, s.vd_m_s)

    def _attitude(self, slot: _Slot) -> Any:
        roll, pitch, yaw = slot.vehicle.attitude()
        return mavlink.MAVLink_attitude_message(self._boot_ms(), roll, pitch, yaw, 0.0, 0.0, 0.0)

    def _extended_sys_state(self, slot: _Slot) -> Any:
        return mavlink.MAVLink_extended_sys_state_message(
            mavlink.MAV_VTOL_STATE_UNDEFINED, int(slot.vehicle.landed_state))

    def _home_position(self, slot: _Slot) -> Any:
        v = slot.vehicle
        home = v.home_geodetic()
        n, e, d = v.home_ned
        return mavlink.MAVLink_home_position_message(
            round(home.lat_deg * 1e7), round(home.lon_deg * 1e7),
            round(home.alt_amsl_m * 1000), n, e, d, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
            int(self.clock.now_s() * 1e6))

    def _gps_origin(self, slot: _Slot) -> Any:
        o = slot.vehicle.origin
        return mavlink.MAVLink_gps_global_origin_message(
            round(o.lat_deg * 1e7), round(o.lon_deg * 1e7),
            round(o.alt_amsl_m * 1000), int(self.clock.now_s() * 1e6))

    def _gps_raw(self, slot: _Slot) -> Any:
        v = slot.vehicle
        now_us = int(self.clock.now_s() * 1e6)
        if not v.gps_ok():
            return mavlink.MAVLink_gps_raw_int_message(
                now_us, mavlink.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 65535, 65535, 65535, 65535, 0)
        geo = v.geodetic()
        s = v.state
        speed_cm_s = round(math.hypot(s.vn_m_s, s.ve_m_s) * 100)
        cog = round(math.degrees(math.atan2(s.ve_m_s, s.vn_m_s)) % 360.0 * 100) % 36000
        return mavlink.MAVLink_gps_raw_int_message(
            now_us, mavlink.GPS_FIX_TYPE_3D_FIX, round(geo.lat_deg * 1e7),
            round(geo.lon_deg * 1e7), round(geo.alt_amsl_m * 1000), 80, 120,
            speed_cm_s, cog, 12)

    def _battery_status(self, slot: _Slot) -> Any:
        v = slot.vehicle
        voltage_mv, current_ca = self._battery_electrics(v)
        cells = [voltage_mv] + [65535] * 9
        consumed_mah = int((100.0 - v.battery_pct) / 100.0 * 5000)
        return mavlink.MAVLink_battery_status_message(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, cells,
            current_ca, consumed_mah, -1, round(v.battery_pct))

    def _system_time(self, slot: _Slot) -> Any:
        unix_us = int((self._epoch_unix_s + self.clock.now_s()) * 1e6)
        return mavlink.MAVLink_system_time_message(unix_us, self._boot_ms())

    def _position_target(self, slot: _Slot) -> Any:
        sp = slot.vehicle.setpoint
        if sp is None:
            return None

        def z(x: float) -> float:
            return 0.0 if math.isnan(x) else x

        return mavlink.MAVLink_position_target_local_ned_message(
            self._boot_ms(), mavlink.MAV_FRAME_LOCAL_NED, sp.type_mask, z(sp.north_m),
            z(sp.east_m), z(sp.down_m), z(sp.vn_m_s), z(sp.ve_m_s), z(sp.vd_m_s), 0.0, 0.0, 0.0,
            z(sp.yaw_rad), z(sp.yaw_rate_rad_s))

    def _vfr_hud(self, slot: _Slot) -> Any:
        v = slot.vehicle
        s = v.state
        speed = math.hypot(s.vn_m_s, s.ve_m_s)
        hdg = round(math.degrees(s.yaw_rad) % 360.0) % 360
        return mavlink.MAVLink_vfr_hud_message(
            speed, speed, hdg, 50 if v.armed else 0, v.geodetic().alt_amsl_m, -s.vd_m_s)

    def _autopilot_version(self, slot: _Slot) -> Any:
        v = slot.vehicle
        if v.is_px4:
            caps = (CAPABILITIES_COMMON | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
            version = (1 << 24) | (15 << 16) | (0 << 8) | 255  # 1.15.0 release
        else:
            caps = CAPABILITIES_COMMON | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            version = (4 << 24) | (5 << 16) | (7 << 8) | 255  # 4.5.7 official
        uid = 0x5349_4D00_0000_0000 | v.system_id  # "SIM" + system id: unique per vehicle
        return mavlink.MAVLink_autopilot_version_message(
            caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x26AC, 0x11, uid)


def _param_id(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


_HANDLERS: dict[str, Callable[[MockVehicleServer, _Slot, Any], None]] = {
    "COMMAND_LONG": MockVehicleServer._on_command,
    "COMMAND_INT": MockVehicleServer._on_command,
    "SET_MODE": MockVehicleServer._on_set_mode,
    "SET_POSITION_TARGET_LOCAL_NED": MockVehicleServer._on_position_target,
    "TIMESYNC": MockVehicleServer._on_timesync,
    "REQUEST_DATA_STREAM": MockVehicleServer._on_data_stream,
    "PARAM_REQUEST_LIST": MockVehicleServer._on_param_request_list,
    "PARAM_REQUEST_READ": MockVehicleServer._on_param_request_read,
    "PARAM_SET": MockVehicleServer._on_param_set,
    "MISSION_REQUEST_LIST": MockVehicleServer._on_mission_request_list,
    "MISSION_REQUEST_INT": MockVehicleServer._on_mission_request,
    "MISSION_REQUEST": MockVehicleServer._on_mission_request,
    "MISSION_COUNT": MockVehicleServer._on_mission_count,
    "MISSION_ITEM_INT": MockVehicleServer._on_mission_item,
    "MISSION_ITEM": MockVehicleServer._on_mission_item,
    "MISSION_CLEAR_ALL": MockVehicleServer._on_mission_clear,
    "MISSION_ACK": MockVehicleServer._on_mission_ack,
    "FILE_TRANSFER_PROTOCOL": MockVehicleServer._on_ftp,
}

_BUILDERS: dict[int, Callable[[MockVehicleServer, _Slot], Any]] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: MockVehicleServer._heartbeat,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: MockVehicleServer._sys_status,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: MockVehicleServer._global_position,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: MockVehicleServer._local_position,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: MockVehicleServer._attitude,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: MockVehicleServer._extended_sys_state,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: MockVehicleServer._home_position,
    mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: MockVehicleServer._gps_origin,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: MockVehicleServer._gps_raw,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: MockVehicleServer._battery_status,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: MockVehicleServer._system_time,
    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: MockVehicleServer._position_target,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: MockVehicleServer._vfr_hud,
    mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: MockVehicleServer._autopilot_version,
}

__all__ = [
    "Counters",
    "Faults",
    "LandedState",
    "MockVehicleServer",
    "Px4Mode",
    "SimClock",
    "read_signing_key",
]
