"""Free loopback ports found at run time, so runs never collide with each other or a SITL."""

from __future__ import annotations

import contextlib
import socket


def free_block(n: int, kind: int = socket.SOCK_DGRAM, step: int = 1, tries: int = 200) -> int:
    """A base port such that base + k * step is free for k < n (checked, then released).

    There is a window between the check and the real bind; callers retry on a bind error.
    """
    for _ in range(tries):
        with socket.socket(socket.AF_INET, kind) as first:
            first.bind(("127.0.0.1", 0))
            base = first.getsockname()[1]
        if base + (n - 1) * step > 65535:
            continue
        held: list[socket.socket] = []
        try:
            for k in range(n):
                s = socket.socket(socket.AF_INET, kind)
                held.append(s)
                s.bind(("127.0.0.1", base + k * step))
        except OSError:
            continue
        finally:
            for s in held:
                with contextlib.suppress(OSError):
                    s.close()
        return base
    raise RuntimeError(f"no block of {n} free ports")
