"""tools._ports: free blocks below the ephemeral range, really free, different per call."""

from __future__ import annotations

import socket

from tools import _ports


def test_a_block_lies_below_the_ephemeral_range_and_is_free() -> None:
    lo, _ = _ports.ephemeral_range()
    for kind, step in ((socket.SOCK_DGRAM, 1), (socket.SOCK_STREAM, 10)):
        base = _ports.free_block(8, kind, step=step)
        assert base >= _ports.LOWEST_PORT
        assert base + 7 * step < lo
        held = []
        try:
            for k in range(8):  # every port of the block binds now
                s = socket.socket(socket.AF_INET, kind)
                held.append(s)
                s.bind(("127.0.0.1", base + k * step))
        finally:
            for s in held:
                s.close()


def test_a_taken_block_is_skipped(monkeypatch) -> None:
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    port = taken.getsockname()[1]
    try:
        draws = iter([port, port + 100])  # the first draw would cover the taken port
        monkeypatch.setattr(_ports.random.Random, "randrange", lambda _self, _a, _b: next(draws))
        monkeypatch.setattr(_ports, "ephemeral_range", lambda: (65000, 65535))
        monkeypatch.setattr(_ports, "LOWEST_PORT", 1024)
        assert _ports.free_block(1) == port + 100
    finally:
        taken.close()


def test_bases_differ_between_calls() -> None:
    assert len({_ports.free_block(4) for _ in range(5)}) > 1
