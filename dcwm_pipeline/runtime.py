"""Process-wide settings for the CPU hot loops, applied once by the programs (the `dcwm` CLI, sweep jobs, benchmarks).

torch has no caching allocator on the CPU: every tensor is a malloc, and glibc serves each large one (a `paper` plan's
logits are 16 MB, an update's 79 MB) as a fresh mmap whose pages fault in, zeroed, on first touch and go back to the
OS at free. In a loop that repeats the same shapes thousands of times that page traffic costs as much as arithmetic:
a `paper` plan took 790 ms in fp32 and 475 ms in bf16 without this, 620 and 290 ms with it (an exp into a fresh
[536, 512, 15] tensor 2.4 ms, into a reused one 0.7 ms). Keeping freed blocks in the heap makes the loop reuse them,
as a caching allocator would; the process keeps its peak heap until it exits (peak RSS unchanged:
`benchmarks/planning_speed.py` reports it).
"""

from __future__ import annotations

import ctypes
import ctypes.util

# mallopt parameters (glibc's malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4
# the trim threshold: free memory at the heap's top is never handed back (an int: at most 2 GiB − 1)
_KEEP_BYTES = 2**31 - 1


def keep_freed_memory() -> bool:
    """Make glibc's malloc take every block from the heap and keep freed ones for reuse (no mmap, no trimming).

    True when applied; False where the C library is not glibc (musl, macOS), which keeps its own behaviour. Safe to call
    more than once; it changes only where later allocations come from.
    """
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
    except OSError:
        return False
    if libc is None or not hasattr(libc, "gnu_get_libc_version") or not hasattr(libc, "mallopt"):
        return False
    return bool(libc.mallopt(_M_MMAP_MAX, 0)) and bool(libc.mallopt(_M_TRIM_THRESHOLD, _KEEP_BYTES))
