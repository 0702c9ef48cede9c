"""Connection strings, and the byte movers over loopback (port 0) carrying codec frames."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Callable

import pytest

from companion.transport import (
    Endpoint,
    TcpTransport,
    UdpTransport,
    open_transport,
    parse_url,
)
from companion.wire.codec import Codec, dialect


@pytest.mark.parametrize(
    ("url", "endpoint"),
    [
        ("udpin:0.0.0.0:14540", Endpoint("udpin", "0.0.0.0", 14540)),
        ("udpout:127.0.0.1:14550", Endpoint("udpout", "127.0.0.1", 14550)),
        ("udp:0.0.0.0:14550", Endpoint("udpin", "0.0.0.0", 14550)),
        ("udpin::14540", Endpoint("udpin", "0.0.0.0", 14540)),
        ("tcp:127.0.0.1:5760", Endpoint("tcp", "127.0.0.1", 5760)),
        ("tcpin:0.0.0.0:5760", Endpoint("tcpin", "0.0.0.0", 5760)),
        ("tcp:[::1]:5760", Endpoint("tcp", "::1", 5760)),
        ("/dev/ttyAMA0,921600", Endpoint("serial", device="/dev/ttyAMA0", baud=921600)),
        ("/dev/ttyUSB0", Endpoint("serial", device="/dev/ttyUSB0", baud=115200)),
    ],
)
def test_parse_url(url: str, endpoint: Endpoint) -> None:
    assert parse_url(url) == endpoint


@pytest.mark.parametrize(
    "url", ["udpin:14540", "tcp:host:port", "tcp:127.0.0.1:70000", "/dev/ttyS0,fast", "http://x"]
)
def test_parse_url_rejects(url: str) -> None:
    with pytest.raises(ValueError, match=r"\S"):
        parse_url(url)


def heartbeat_frame(codec: Codec) -> bytes:
    return codec.encode(dialect.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3))


async def wait_for(predicate: Callable[[], bool], timeout_s: float = 5.0) -> None:
    async with asyncio.timeout(timeout_s):
        # the movers expose no arrival event (they hand bytes to a callback): poll in tests
        while not predicate():  # noqa: ASYNC110
            await asyncio.sleep(0.01)


@pytest.mark.integration
@pytest.mark.asyncio
async def test_udpin_learns_peer_and_replies() -> None:
    got: list[bytes] = []
    server = open_transport("udpin:127.0.0.1:0", got.append)
    assert isinstance(server, UdpTransport)
    replies: list[bytes] = []
    async with asyncio.TaskGroup() as tg:
        tg.create_task(server.run(), name="udpin")
        await server.wait_ready()
        assert server.local_address is not None
        host, port = server.local_address
        assert not server.connected
        server.write(b"nobody to send to")
        assert server.writes_dropped == 1
        client = open_transport(f"udpout:{host}:{port}", replies.append)
        assert isinstance(client, UdpTransport)
        tg.create_task(client.run(), name="udpout")
        await client.wait_ready()
        vehicle, companion = Codec(1, 1), Codec(1, 191)
        client.write(heartbeat_frame(vehicle))
        await wait_for(lambda: bool(got))
        assert [m.get_type() for m in companion.feed(got[0])] == ["HEARTBEAT"]
        assert server.connected
        server.write(heartbeat_frame(companion))
        await wait_for(lambda: bool(replies))
        assert [m.get_srcComponent() for m in Codec(1, 1).feed(replies[0])] == [191]
        client.close()
        server.close()


@pytest.mark.integration
@pytest.mark.asyncio
async def test_tcp_client_reconnects_to_tcpin_server() -> None:
    with socket.socket() as probe:  # find a free port, then let the server take it
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    received: list[bytes] = []
    client = open_transport(f"tcp:127.0.0.1:{port}", received.append,
                            backoff_initial_s=0.05, backoff_max_s=0.2)
    assert isinstance(client, TcpTransport)
    server_rx: list[bytes] = []
    async with asyncio.TaskGroup() as tg:
        tg.create_task(client.run(), name="tcp-client")
        await asyncio.sleep(0.3)  # nothing listening yet: the client backs off and retries
        assert not client.connected
        server = open_transport(f"tcpin:127.0.0.1:{port}", server_rx.append)
        assert isinstance(server, TcpTransport)
        server_task = tg.create_task(server.run(), name="tcp-server")
        await wait_for(lambda: client.connected and server.connected)
        frame = heartbeat_frame(Codec(1, 1))
        server.write(frame)
        await wait_for(lambda: bool(received))
        assert b"".join(received) == frame
        # the server goes away and comes back: the client reconnects by itself
        server.close()
        await server_task
        await wait_for(lambda: not client.connected)
        server2 = open_transport(f"tcpin:127.0.0.1:{port}", server_rx.append)
        tg.create_task(server2.run(), name="tcp-server-2")
        await wait_for(lambda: client.connected and server2.connected)
        client.write(frame)
        await wait_for(lambda: bool(server_rx))
        assert b"".join(server_rx) == frame
        assert client.connects == 2
        client.close()
        server2.close()


@pytest.mark.asyncio
async def test_serial_link_over_a_pseudo_terminal() -> None:
    """A pty pair stands in for /dev/ttyAMA0: frames cross both ways through pyserial."""
    import os
    import tty

    master, slave = os.openpty()
    tty.setraw(master)
    got: list[bytes] = []
    link = open_transport(f"{os.ttyname(slave)},921600", got.append)
    assert type(link).__name__ == "SerialTransport"
    try:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(link.run(), name="serial")
            await wait_for(lambda: link.connected)
            vehicle, companion = Codec(1, 1), Codec(1, 191)
            os.write(master, heartbeat_frame(vehicle))
            await wait_for(lambda: bool(got))
            assert [m.get_type() for m in companion.feed(b"".join(got))] == ["HEARTBEAT"]
            link.write(heartbeat_frame(companion))
            await asyncio.sleep(0.1)
            echoed = os.read(master, 4096)
            assert [m.get_srcComponent() for m in Codec(1, 1).feed(echoed)] == [191]
            link.close()
    finally:
        os.close(master)
        os.close(slave)
