"""The asyncio server around mock vehicles' sans-I/O MAVLink 2 endpoints, with fault injection.

Transports follow each personality's SITL (``rules.Transport``). UDP, the way PX4 SITL does
it: vehicle i binds 14580+i and sends to 127.0.0.1:14540+i until it hears a client, so
``udpin:0.0.0.0:14540+i`` finds it; every address that sends a valid frame becomes a peer
and gets the telemetry too (until it is silent for 10 s of wall time). TCP, as ArduPilot SITL
(``-I i``): listening on 5760+10i; every connection is a peer.

Use from tests and from the world (one event loop, no threads)::

    vehicles = [Vehicle(Personality.PX4, system_id=1)]
    async with MockVehicleServer(vehicles, ports=0, speed=4.0) as server:
        host, port = server.address(0)        # where the vehicle listens
        url = server.client_url(0)            # what mavutil / MAVSDK should open
        server.add_step_hook(world.on_step)   # called as hook(now_s) after every physics step
        north_m, east_m, down_m = server.true_position(0)
        server.counters(0).bad_crc            # what the link has seen

``ports=0`` binds ephemeral ports; ``remote_ports=[p]`` makes UDP vehicle 0 send to
127.0.0.1:p before it hears anyone (``None``: only learn). Time: one ``SimClock`` turns the
injected wall clock (``time.monotonic`` by default) into sim seconds at ``speed`` times wall
time; endpoints, faults and step hooks all read it, so ``--speed K`` is consistent.
A host stall longer than 0.1 s pauses sim time instead of skipping it (see ``SimClock``).
Stream intervals, fault periods and delays are sim time.

Shape: per vehicle, one ``endpoint.Endpoint`` (the protocols), one ``codec.VehicleCodec``
(framing, sequence numbers and signing: signing lives at the codec), its peers, and one timer
re-armed from ``Endpoint.next_deadline_s()`` (the next stream due, or the next physics step
``step_s``); decoded input goes to ``Endpoint.receive`` with its peer, and what comes out is
packed, passed through the shared ``faults.FaultModel`` (per frame out, per datagram in; one
seeded generator) and routed. The timers are one heap served by one task (``_run``), which
also calls the step hooks every ``step_s`` after polling every endpoint.
Closing the server ends every TCP connection with EOF after what was already sent, and
waits for them.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import heapq
import itertools
import math
import time
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from typing import Any

# The key-file reader is shared with the companion so both ends read the same files alike.
from companion.wire.codec import load_signing_key as read_signing_key
from companion.wire.codec import signing_timestamp_10us
from sim_vehicle.codec import FrameParser, VehicleCodec
from sim_vehicle.endpoint import Counters, Endpoint, Outgoing
from sim_vehicle.faults import NO_FAULTS, FaultModel, Faults
from sim_vehicle.rules import Px4Mode, Transport
from sim_vehicle.vehicle import INTEGRATION_STEP_S, LandedState, Vehicle

PX4_REMOTE_PORT_BASE = 14540
PX4_LOCAL_PORT_BASE = 14580
ARDUPILOT_TCP_PORT_BASE = 5760
ARDUPILOT_TCP_PORT_STEP = 10
PEER_TIMEOUT_WALL_S = 10.0
MAX_WAIT_WALL_S = 1.0  # the loop looks at least this often, whatever the deadlines
TCP_WRITE_BUFFER_LIMIT = 1 << 20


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
                 max_gap_wall_s: float = 0.1, start_wall_s: float | None = None) -> None:
        if speed <= 0.0:
            raise ValueError("speed must be positive")
        if max_gap_wall_s <= 0.0:
            raise ValueError("max_gap_wall_s must be positive")
        self.speed = speed
        self.max_gap_wall_s = max_gap_wall_s
        self.paused_wall_s = 0.0
        self._wall = wall
        self._last_wall_s = wall()
        # start_wall_s: sim time 0 was then (on the same wall clock), so that several clocks
        # made at different moments (the processes of one sharded fleet) agree on sim time.
        self._sim_s = (0.0 if start_wall_s is None
                       else max(0.0, (self._last_wall_s - start_wall_s) * speed))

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


@dataclass(slots=True)
class _Peer:
    """One client: a UDP address or a TCP connection."""

    send: Callable[[bytes], None]
    last_heard_wall_s: float = 0.0
    permanent: bool = False


class _Slot:
    """One vehicle: its endpoint, codec, transport and peers, and the endpoint's timer."""

    def __init__(self, index: int, endpoint: Endpoint, codec: VehicleCodec) -> None:
        self.index = index
        self.endpoint = endpoint
        self.vehicle = endpoint.vehicle
        self.codec = codec
        self.peers: dict[Hashable, _Peer] = {}
        self.udp_transport: asyncio.DatagramTransport | None = None
        self.udp_parser: FrameParser | None = None
        self.tcp_server: asyncio.Server | None = None
        # Every accepted TCP connection: its writer and the task serving it, until it ends.
        self.tcp_clients: dict[asyncio.Task[None], asyncio.StreamWriter] = {}
        self.bound: tuple[str, int] | None = None
        self.remote: tuple[str, int] | None = None
        self.due_s: float | None = None  # the endpoint's timer: its armed deadline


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


def _resolve(future: asyncio.Future[None]) -> None:
    if not future.done():
        future.set_result(None)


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
        faults: Faults = NO_FAULTS,
        seed: int = 0,
        signing_key: bytes | None = None,
        clock: Callable[[], float] = time.monotonic,
        step_s: float = 0.02,
        start_wall_s: float | None = None,
        link_ids: Sequence[int] | None = None,
    ) -> None:
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError("a MAVLink 2 signing key is 32 bytes")
        self.vehicles = list(vehicles)
        self.host = host
        self.signing_key = signing_key
        self.clock = SimClock(speed, clock, start_wall_s=start_wall_s)
        self.step_s = step_s
        self.step_now_s = self.clock.now_s()  # the last physics step's sim time
        self._fault_model = FaultModel(faults, seed)
        epoch_unix_s = time.time()
        self._slots: list[_Slot] = []
        # The signing link id: the vehicle's index in its fleet (given when a fleet is split
        # over several servers), else in this server.
        links = list(link_ids) if link_ids is not None else list(range(len(self.vehicles)))
        for i, v in enumerate(self.vehicles):
            # step_s: each endpoint asks to be polled at least every physics step, so its
            # vehicle advances and what it says (a failsafe) goes out within one step.
            endpoint = Endpoint(v, faults=self._fault_model, epoch_unix_s=epoch_unix_s,
                                step_s=step_s, tick_s=INTEGRATION_STEP_S)
            codec = VehicleCodec(v.system_id, endpoint.counters, signing_key=signing_key,
                                 link_id=links[i], signing_timestamp_10us=signing_timestamp_10us(
                                     epoch_unix_s))
            self._slots.append(_Slot(i, endpoint, codec))
        self._hooks: list[StepHook] = []
        self._task: asyncio.Task[None] | None = None
        self._timers: list[tuple[float, int, _Slot]] = []  # (due_s, seq, slot), a heap
        self._timer_seq = itertools.count()
        self._wake: asyncio.Future[None] | None = None  # what _run awaits while idle
        self._wake_at_s = -math.inf
        self._delayed: set[asyncio.TimerHandle] = set()  # frames held back by delay/reorder
        n = len(self.vehicles)
        if ports is None:
            self._ports = [
                PX4_LOCAL_PORT_BASE + i if v.rules.transport is Transport.UDP
                else ARDUPILOT_TCP_PORT_BASE + ARDUPILOT_TCP_PORT_STEP * i
                for i, v in enumerate(self.vehicles)
            ]
            default_remote: list[int | None] = [PX4_REMOTE_PORT_BASE + i for i in range(n)]
        else:
            self._ports = [ports] * n if isinstance(ports, int) else list(ports)
            default_remote = [None] * n
        self._remote_ports = list(remote_ports) if remote_ports is not None else default_remote

    # ------------------------------------------------------------------ public API
    @property
    def faults(self) -> Faults:
        return self._fault_model.faults

    @faults.setter
    def faults(self, faults: Faults) -> None:
        """Change the link's faults while running (the random stream goes on)."""
        self._fault_model.faults = faults

    async def __aenter__(self) -> MockVehicleServer:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        for slot, port, remote in zip(self._slots, self._ports, self._remote_ports, strict=True):
            if slot.vehicle.rules.transport is Transport.UDP:
                slot.udp_parser = slot.codec.parser()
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
        now_s = self.clock.now_s()
        for slot in self._slots:
            self._service(slot, now_s)  # the first heartbeat at once
        self._task = asyncio.create_task(self._run(), name="sim-vehicle-server")

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        self._timers.clear()
        for slot in self._slots:
            slot.due_s = None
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
        """The local (host, port) vehicle ``index`` is bound to (UDP or TCP, per transport)."""
        bound = self._slots[index].bound
        if bound is None:
            raise RuntimeError("server not started")
        return bound

    def client_url(self, index: int) -> str:
        """A mavutil connection string that reaches vehicle ``index``."""
        host, port = self.address(index)
        slot = self._slots[index]
        if slot.vehicle.rules.transport is Transport.TCP:
            return f"tcp:{host}:{port}"
        if slot.remote is not None:
            return f"udpin:0.0.0.0:{slot.remote[1]}"
        return f"udpout:{host}:{port}"

    def counters(self, index: int) -> Counters:
        return self._slots[index].endpoint.counters

    def endpoint(self, index: int) -> Endpoint:
        return self._slots[index].endpoint

    def true_position(self, index: int) -> tuple[float, float, float]:
        """True (north_m, east_m, down_m) of vehicle ``index`` in its local frame, now."""
        vehicle = self._slots[index].vehicle
        vehicle.advance(self.clock.now_s())
        return vehicle.position_ned

    def step_positions_ned(self) -> list[tuple[float, float, float]]:
        """Every vehicle's true (north_m, east_m, down_m) as of the last physics step.

        What a step hook should read: the vehicles were advanced to ``step_now_s`` just before
        the hooks run, so this integrates nothing more (``true_position`` would advance each
        vehicle to a fresh clock reading: an extra, fractional integration step per vehicle
        per physics step, the world's largest cost in a large fleet).
        """
        return [slot.vehicle.position_ned for slot in self._slots]

    def now_s(self) -> float:
        return self.clock.now_s()

    def add_step_hook(self, hook: StepHook) -> None:
        """Call ``hook(now_s)`` after every physics step (the world runs in this loop)."""
        self._hooks.append(hook)

    def remove_step_hook(self, hook: StepHook) -> None:
        self._hooks.remove(hook)

    def send_from_vehicle(self, index: int, msg: Any) -> None:
        """Send ``msg`` to every peer of vehicle ``index`` as the autopilot's own frame,
        through the link's faults: what a real autopilot forwards from elsewhere (a
        scanner's OBSTACLE_DISTANCE, its ADS-B receiver's ADSB_VEHICLE)."""
        self._send(self._slots[index], [Outgoing(msg)], self.clock.now_s())

    def set_message_interval(self, index: int, msg_id: int, interval_s: float) -> None:
        slot = self._slots[index]
        slot.endpoint.set_message_interval(msg_id, interval_s, self.clock.now_s())
        self._rearm(slot)

    # ------------------------------------------------------------------ time
    async def _run(self) -> None:
        """The server's timers: each endpoint's deadline, and the step hooks' physics step.

        Every endpoint's timer is an entry in one heap, re-armed from its
        ``next_deadline_s()`` after each poll and each message it handled; one wake serves
        every endpoint then due (endpoints with the same stream rates come due together, and
        one wake for them all keeps a fleet of hundreds in real time). While step hooks are
        registered, every ``step_s`` the endpoints are polled (the vehicles advance) and then
        the hooks run.
        """
        next_step_s = self.clock.now_s()
        while True:
            now_s = self.clock.now_s()
            heap = self._timers
            while heap and heap[0][0] <= now_s:
                due_s, _, slot = heapq.heappop(heap)
                if due_s == slot.due_s:  # else re-armed since: a stale entry
                    slot.due_s = None
                    self._service(slot, now_s)
            if self._hooks and now_s >= next_step_s:
                for slot in self._slots:
                    # Most were just polled in this wake (their deadlines share the tick
                    # grid); the rest advance, and are polled only if that gave them
                    # something to say (a failsafe's text, a mode change).
                    vehicle = slot.vehicle
                    vehicle.advance(now_s)
                    if vehicle.has_news:
                        self._service(slot, now_s)
                self.step_now_s = now_s
                for hook in list(self._hooks):
                    hook(now_s)
                # On the grid of step_s (a multiple of the endpoints' tick): the same wake
                # as the endpoints due then.
                next_step_s = (math.floor(now_s / self.step_s) + 1) * self.step_s
            while heap and heap[0][0] != heap[0][2].due_s:
                heapq.heappop(heap)
            wake_s = heap[0][0] if heap else math.inf
            if self._hooks:
                wake_s = min(wake_s, next_step_s)
            self._wake_at_s = wake_s
            delay = self.clock.wall_s(wake_s - self.clock.now_s())
            if delay > 0.0:
                # A bare future woken by a timer or by _rearm: no task per wake (wait_for
                # made one each time, a few per cent of a large fleet's mock).
                loop = asyncio.get_running_loop()
                wake = self._wake = loop.create_future()
                timer = loop.call_later(min(delay, MAX_WAIT_WALL_S), _resolve, wake)
                try:
                    await wake
                finally:
                    timer.cancel()
                    self._wake = None
            else:
                await asyncio.sleep(0)

    def _service(self, slot: _Slot, now_s: float) -> None:
        self._send(slot, slot.endpoint.poll(now_s), now_s)
        self._rearm(slot)

    def _rearm(self, slot: _Slot) -> None:
        """Re-arm the slot's timer from its endpoint's next deadline."""
        due_s = slot.endpoint.next_deadline_s()
        if due_s == slot.due_s:
            return
        slot.due_s = due_s
        if due_s is None:
            return
        heapq.heappush(self._timers, (due_s, next(self._timer_seq), slot))
        if due_s < self._wake_at_s and self._wake is not None:
            _resolve(self._wake)  # sooner than the loop planned to look

    # ------------------------------------------------------------------ input
    def _udp_peer(self, slot: _Slot, addr: tuple[str, int], permanent: bool = False) -> _Peer:
        transport = slot.udp_transport
        assert transport is not None
        return _Peer(send=lambda data: transport.sendto(data, addr),
                     last_heard_wall_s=time.monotonic(), permanent=permanent)

    def _on_udp(self, slot: _Slot, data: bytes, addr: tuple[str, int]) -> None:
        now_s = self.clock.now_s()
        if self._fault_model.drops_datagram(now_s):
            slot.endpoint.counters.dropped_in += 1
            return
        assert slot.udp_parser is not None
        msgs = slot.udp_parser.feed(data)
        if not msgs:
            return
        peer = slot.peers.get(addr)
        if peer is None:
            peer = self._udp_peer(slot, addr)
            slot.peers[addr] = peer
        peer.last_heard_wall_s = time.monotonic()
        self._receive(slot, msgs, addr)

    def _receive(self, slot: _Slot, msgs: list[Any], peer: Hashable) -> None:
        """Messages from one peer: the endpoint's answers go where it says (to that peer,
        or to every peer)."""
        for msg in msgs:
            now_s = self.clock.now_s()
            self._send(slot, slot.endpoint.receive(msg, now_s, peer), now_s)
        self._rearm(slot)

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
        parser = slot.codec.parser()
        counters = slot.endpoint.counters

        def send(data: bytes) -> None:
            if writer.is_closing():
                return
            if writer.transport.get_write_buffer_size() > TCP_WRITE_BUFFER_LIMIT:
                counters.dropped_out += 1
                return
            writer.write(data)

        key = id(writer)
        slot.peers[key] = _Peer(send=send, permanent=True)
        try:
            while True:
                data = await reader.read(65536)
                if not data:
                    break
                if self._fault_model.silent(self.clock.now_s()):
                    counters.dropped_in += 1
                    continue
                self._receive(slot, parser.feed(data), key)
        except (ConnectionError, OSError):
            pass
        finally:
            slot.peers.pop(key, None)
            writer.close()

    # ------------------------------------------------------------------ output
    def _send(self, slot: _Slot, items: list[Outgoing], now_s: float) -> None:
        """Pack each message once, then deliver it to its peers through the fault model."""
        if not items:
            return
        peers = slot.peers
        wall_s = time.monotonic()
        for key in [k for k, p in peers.items()
                    if not p.permanent and wall_s - p.last_heard_wall_s > PEER_TIMEOUT_WALL_S]:
            del peers[key]  # a UDP client silent too long
        everyone = list(peers.values())
        counters = slot.endpoint.counters
        faults = self._fault_model
        for item in items:
            data = slot.codec.pack(item.msg)
            if data is None:
                continue
            msg_id = item.msg.get_msgId()
            if item.peer is None:
                targets = everyone
            else:
                one = peers.get(item.peer)
                targets = [] if one is None else [one]
            for peer in targets:
                if faults.clean:  # the common case, without a draw or an allocation
                    counters.frames_out += 1
                    counters.frames_out_by_msg[msg_id] += 1
                    peer.send(data)
                else:
                    self._deliver(slot, peer, data, now_s, msg_id)

    def _deliver(self, slot: _Slot, peer: _Peer, data: bytes, now_s: float,
                 msg_id: int) -> None:
        counters = slot.endpoint.counters
        delivery = self._fault_model.deliver(data, now_s)
        if delivery is None:
            counters.dropped_out += 1
            return
        if delivery.corrupted:
            counters.corrupted_out += 1
        counters.frames_out += 1
        counters.frames_out_by_msg[msg_id] += 1
        if delivery.delay_s > 0.0:
            self._send_later(self.clock.wall_s(delivery.delay_s), peer, delivery.data)
        else:
            peer.send(delivery.data)

    def _send_later(self, wall_s: float, peer: _Peer, data: bytes) -> None:
        """Send after wall_s, unless the server closes first (close() cancels the timer)."""
        handle: asyncio.TimerHandle

        def fire() -> None:
            self._delayed.discard(handle)
            peer.send(data)

        handle = asyncio.get_running_loop().call_later(wall_s, fire)
        self._delayed.add(handle)


__all__ = [
    "Counters",
    "Faults",
    "LandedState",
    "MockVehicleServer",
    "Px4Mode",
    "SimClock",
    "read_signing_key",
]
