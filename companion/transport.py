"""Asyncio byte movers for mavutil-style connection strings. They only move bytes.

    udpin:HOST:PORT    bind; the peer is whoever sent the latest datagram (as mavutil)
    udpout:HOST:PORT   send to HOST:PORT from an ephemeral port; replies come back to it
    udp:HOST:PORT      as mavutil's default for `udp:`: the same as udpin
    tcp:HOST:PORT      client; reconnects with jittered exponential backoff
    tcpin:HOST:PORT    server; one client at a time (the latest connection wins)
    DEVICE[,BAUD]      serial, e.g. /dev/ttyAMA0,921600 (pyserial, in a reader thread)

`open_transport(url, on_data)` returns a `Transport`; run `await transport.run()` as a
task (it returns only when `close()` is called, or raises on a fatal error); call
`transport.write(frame)` from the event loop. `on_data(bytes)` is called for every chunk
received, in the event loop: hand it to `Codec.feed`.
"""

from __future__ import annotations

import asyncio
import contextlib
import random
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

DataCallback = Callable[[bytes], None]


@dataclass(frozen=True, slots=True)
class Endpoint:
    """A parsed connection string."""

    kind: str  # "udpin" | "udpout" | "tcp" | "tcpin" | "serial"
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 115200

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


class OpenError(OSError):
    """A link could not be opened (a port in use, no such device): the message names it."""

    @classmethod
    def of(cls, endpoint: Endpoint, exc: OSError) -> OpenError:
        return cls(exc.errno, f"cannot open {endpoint}: {exc.strerror or exc}")


def parse_url(url: str) -> Endpoint:
    """Parse a mavutil-style connection string; raise ValueError with the reason."""
    for prefix, kind in (("udpin:", "udpin"), ("udpout:", "udpout"), ("udp:", "udpin"),
                         ("tcpin:", "tcpin"), ("tcp:", "tcp")):
        if url.startswith(prefix):
            rest = url[len(prefix):]
            host, sep, port_text = rest.rpartition(":")
            if not sep or not port_text.isdigit():
                raise ValueError(f"{url!r}: expected {prefix}HOST:PORT")
            port = int(port_text)
            if not 0 <= port <= 65535:
                raise ValueError(f"{url!r}: port {port} out of range")
            host = host.strip("[]") or ("0.0.0.0" if kind in ("udpin", "tcpin") else "127.0.0.1")
            return Endpoint(kind, host=host, port=port)
    if url.startswith(("/", "COM")) or url.startswith("\\\\"):
        device, sep, baud_text = url.partition(",")
        baud = 115200
        if sep:
            if not baud_text.isdigit():
                raise ValueError(f"{url!r}: baud rate must be an integer")
            baud = int(baud_text)
        return Endpoint("serial", device=device, baud=baud)
    raise ValueError(
        f"{url!r}: not a connection string (udpin:, udpout:, udp:, tcp:, tcpin:, or a device)"
    )


class Transport:
    """Base of the byte movers. Subclasses implement `run` and `_send`."""

    def __init__(self, endpoint: Endpoint, on_data: DataCallback) -> None:
        self.endpoint = endpoint
        self.on_data = on_data
        self.bytes_in = 0
        self.bytes_out = 0
        self.writes_dropped = 0
        self._closed = asyncio.Event()

    @property
    def connected(self) -> bool:
        raise NotImplementedError

    def write(self, data: bytes) -> None:
        """Send bytes now if there is a peer; else drop them (counted)."""
        if self.connected:
            self._send(data)
            self.bytes_out += len(data)
        else:
            self.writes_dropped += 1

    def _send(self, data: bytes) -> None:
        raise NotImplementedError

    def _received(self, data: bytes) -> None:
        self.bytes_in += len(data)
        self.on_data(data)

    async def run(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        self._closed.set()


# ----------------------------------------------------------------------------- UDP
class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpTransport) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        if self.owner.endpoint.kind == "udpin" or addr == self.owner.peer:
            self.owner.peer = addr
            self.owner._received(data)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable and the like: the peer is not there yet; keep going.
        self.owner.errors += 1


class UdpTransport(Transport):
    def __init__(self, endpoint: Endpoint, on_data: DataCallback) -> None:
        super().__init__(endpoint, on_data)
        self.peer: tuple[str | Any, int] | None = None
        self.errors = 0
        self.local_address: tuple[str, int] | None = None
        self._udp: asyncio.DatagramTransport | None = None
        self._ready = asyncio.Event()

    @property
    def connected(self) -> bool:
        return self._udp is not None and self.peer is not None

    def _send(self, data: bytes) -> None:
        assert self._udp is not None
        self._udp.sendto(data, self.peer)

    async def wait_ready(self) -> None:
        await self._ready.wait()

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        ep = self.endpoint
        try:
            if ep.kind == "udpin":
                udp, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagrams(self), local_addr=(ep.host, ep.port))
            else:
                udp, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagrams(self), remote_addr=(ep.host, ep.port))
        except OSError as exc:
            raise OpenError.of(ep, exc) from exc
        if ep.kind != "udpin":
            self.peer = udp.get_extra_info("peername")
        self._udp = udp
        self.local_address = udp.get_extra_info("sockname")[:2]
        self._ready.set()
        try:
            await self._closed.wait()
        finally:
            udp.close()
            self._udp = None


# ----------------------------------------------------------------------------- TCP
class TcpTransport(Transport):
    """TCP client (`tcp:`) with reconnection, or server (`tcpin:`) for one peer."""

    def __init__(
        self,
        endpoint: Endpoint,
        on_data: DataCallback,
        *,
        backoff_initial_s: float = 0.2,
        backoff_max_s: float = 5.0,
        rng: random.Random | None = None,
    ) -> None:
        super().__init__(endpoint, on_data)
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self.connects = 0
        self.local_address: tuple[str, int] | None = None
        self._rng = rng or random.Random()
        self._writer: asyncio.StreamWriter | None = None
        self._ready = asyncio.Event()

    @property
    def connected(self) -> bool:
        return self._writer is not None and not self._writer.is_closing()

    def _send(self, data: bytes) -> None:
        assert self._writer is not None
        self._writer.write(data)

    async def wait_ready(self) -> None:
        await self._ready.wait()

    async def _pump(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._writer = writer
        self.connects += 1
        try:
            while True:
                data = await reader.read(65536)
                if not data:
                    return
                self._received(data)
        finally:
            if self._writer is writer:
                self._writer = None
            writer.close()
            with contextlib.suppress(OSError, ConnectionError):
                await writer.wait_closed()

    async def _client_loop(self) -> None:
        ep = self.endpoint
        delay = self.backoff_initial_s
        while True:
            try:
                reader, writer = await asyncio.open_connection(ep.host, ep.port)
            except OSError:
                # full jitter: a fleet of companions does not reconnect in lockstep
                await asyncio.sleep(self._rng.uniform(0.0, delay))
                delay = min(self.backoff_max_s, delay * 2.0)
                continue
            delay = self.backoff_initial_s
            self._ready.set()
            with contextlib.suppress(OSError, ConnectionError):
                await self._pump(reader, writer)

    async def _server(self) -> None:
        ep = self.endpoint

        async def accept(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            old = self._writer
            if old is not None:
                old.close()  # the latest client wins
            with contextlib.suppress(OSError, ConnectionError):
                await self._pump(reader, writer)

        try:
            server = await asyncio.start_server(accept, ep.host, ep.port)
        except OSError as exc:
            raise OpenError.of(ep, exc) from exc
        self.local_address = server.sockets[0].getsockname()[:2]
        self._ready.set()
        async with server:
            await asyncio.Event().wait()  # until cancelled by run()

    async def run(self) -> None:
        body = self._server() if self.endpoint.kind == "tcpin" else self._client_loop()
        task = asyncio.ensure_future(body)
        closer = asyncio.ensure_future(self._closed.wait())
        try:
            await asyncio.wait({task, closer}, return_when=asyncio.FIRST_COMPLETED)
            if task.done():
                task.result()  # raise a fatal error (e.g. the port is taken)
        finally:
            for t in (task, closer):
                t.cancel()
            for t in (task, closer):
                with contextlib.suppress(asyncio.CancelledError):
                    await t
            writer = self._writer
            if writer is not None:
                writer.close()


# -------------------------------------------------------------------------- serial
class SerialTransport(Transport):
    """A serial port read by a thread (pyserial); writes go straight to the port."""

    def __init__(self, endpoint: Endpoint, on_data: DataCallback) -> None:
        super().__init__(endpoint, on_data)
        self._port: Any = None
        self._stop = threading.Event()

    @property
    def connected(self) -> bool:
        return self._port is not None

    def _send(self, data: bytes) -> None:
        try:
            self._port.write(data)
        except Exception:  # a serial error must not kill the event loop
            self.writes_dropped += 1

    def _read_loop(self, loop: asyncio.AbstractEventLoop) -> None:
        port = self._port
        while not self._stop.is_set():
            data = port.read(max(1, port.in_waiting))
            if data:
                loop.call_soon_threadsafe(self._received, bytes(data))

    async def run(self) -> None:
        import serial  # pyserial, a dependency of ours (imported here: only serial links need it)

        ep = self.endpoint
        try:
            self._port = serial.Serial(ep.device, ep.baud, timeout=0.05, write_timeout=0.05)
        except OSError as exc:  # serial.SerialException is one
            raise OpenError.of(ep, exc) from exc
        loop = asyncio.get_running_loop()
        reader = asyncio.ensure_future(asyncio.to_thread(self._read_loop, loop))
        try:
            await self._closed.wait()
        finally:
            self._stop.set()
            with contextlib.suppress(Exception):
                await reader
            self._port.close()
            self._port = None


def open_transport(url: str, on_data: DataCallback, **options: Any) -> Transport:
    """Make the transport for a connection string (not started: run `transport.run()`)."""
    ep = parse_url(url)
    if ep.kind in ("udpin", "udpout"):
        return UdpTransport(ep, on_data)
    if ep.kind in ("tcp", "tcpin"):
        return TcpTransport(ep, on_data, **options)
    return SerialTransport(ep, on_data)
