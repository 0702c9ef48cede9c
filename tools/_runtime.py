"""Process-wide tuning for the batch tools (sweeps, benchmarks), never for the companion.

numpy allocates a fresh temporary for every array operation. Above glibc's mmap threshold
(128 KiB at start) each one is a new mapping whose pages fault in on first touch, and freed
heap tops are trimmed back to the kernel: a planner step at batch 1000 then spends most of its
time in page faults (measured: 1.0 ms instead of 0.5 ms per step of 1000 agents). Raising the
thresholds keeps the memory in the process.
"""

from __future__ import annotations

import ctypes
import sys

_M_TRIM_THRESHOLD = -1
_M_TOP_PAD = -2
_M_MMAP_THRESHOLD = -3


def tune_allocator() -> bool:
    """Keep numpy's temporaries in the heap (glibc only). Returns whether it applied."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        # The running process's own symbols: glibc's mallopt when libc is glibc. (Not
        # ctypes.util.find_library, which runs ldconfig in a subprocess at every start.)
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    ok = mallopt(_M_MMAP_THRESHOLD, 512 * 1024 * 1024)
    ok &= mallopt(_M_TRIM_THRESHOLD, 1024 * 1024 * 1024)
    ok &= mallopt(_M_TOP_PAD, 64 * 1024 * 1024)
    return bool(ok)
