"""Free loopback ports found at run time, so runs never collide with each other or a SITL."""

from __future__ import annotations

import contextlib
import random
import socket
from pathlib import Path

#: Blocks are searched from here up to the kernel's ephemeral range (SITL's own ports,
#: 5760 and 14540-14560, stay below).
LOWEST_PORT = 20000
_LINUX_DEFAULT_EPHEMERAL = (32768, 60999)


def ephemeral_range() -> tuple[int, int]:
    """The ports the kernel hands out for a bind to port 0 (Linux: ip_local_port_range)."""
    try:
        lo, hi = (int(x) for x in
                  Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
    except (OSError, ValueError):
        return _LINUX_DEFAULT_EPHEMERAL
    return lo, hi


def _block_is_free(base: int, n: int, kind: int, step: int) -> bool:
    held: list[socket.socket] = []
    try:
        for k in range(n):
            s = socket.socket(socket.AF_INET, kind)
            held.append(s)
            s.bind(("127.0.0.1", base + k * step))
    except OSError:
        return False
    finally:
        for s in held:
            with contextlib.suppress(OSError):
                s.close()
    return True


def free_block(n: int, kind: int = socket.SOCK_DGRAM, step: int = 1, tries: int = 200) -> int:
    """A base port such that base + k * step is free for k < n (checked, then released).

    The block lies below the ephemeral range: every socket bound to port 0 (a client, a test,
    another run's mock vehicles) takes its port from that range, so such a bind cannot take a
    port of the block between this check and the real bind, which may come many seconds later
    (a fleet starts its companions one after another). A block in the ephemeral range was
    taken that way in a 50-drone run. The base is drawn at random so that runs in parallel
    pick different blocks; a taken block is skipped.
    """
    span = (n - 1) * step
    high = ephemeral_range()[0] - 1 - span
    rng = random.Random()  # seeded by the OS: parallel runs draw differently
    if high > LOWEST_PORT:
        for _ in range(tries):
            base = rng.randrange(LOWEST_PORT, high + 1)
            if _block_is_free(base, n, kind, step):
                return base
    for _ in range(tries):  # no room below the ephemeral range: any free block will do
        with socket.socket(socket.AF_INET, kind) as first:
            first.bind(("127.0.0.1", 0))
            base = first.getsockname()[1]
        if base + span <= 65535 and _block_is_free(base, n, kind, step):
            return base
    raise RuntimeError(f"no block of {n} free ports")
