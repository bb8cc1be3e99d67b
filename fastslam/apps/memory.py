"""The C allocator's settings for a service process: keep freed memory for the next frame.

Left to itself, glibc hands a freed block of a few MB back to the kernel (`munmap`, or a trim
of the heap's top), and the next block of that size faults each of its pages in again. The
services allocate and free such blocks on every frame with observations: at P = 10,000 a
2.5 MB job, 1.8 MB of slices, the results, the records. The tracker took 15,000-30,000
minor page faults a second, and a fifth to a quarter of its CPU time was the kernel's
(docs/benchmarks.md, "Page faults"). Blocks below `MMAP_THRESHOLD_B` now come from glibc's
heaps, and up to `TRIM_THRESHOLD_B` free at a heap's top stays there: a process keeps its
high-water mark of such buffers (tens of MB at P = 10,000) instead of refaulting it.

`mallopt` is glibc's (and its `GLIBC_TUNABLES` `glibc.malloc.mmap_threshold` and
`trim_threshold` set the same at start-up); elsewhere nothing changes.
"""

from __future__ import annotations

import ctypes
import logging

log = logging.getLogger(__name__)

# mallopt's parameters (glibc's malloc.h).
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
# 32 MiB is glibc's own ceiling for the threshold it adjusts by itself; a block above it (a
# job at P = 100,000) is still mapped and unmapped on its own.
MMAP_THRESHOLD_B = 32 << 20
TRIM_THRESHOLD_B = 128 << 20


def keep_freed_memory() -> bool:
    """Have the C library keep freed blocks for reuse (above); False, with nothing changed,
    where it is not glibc."""
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        log.debug("no mallopt in this C library: its allocator's settings are left alone")
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    # mallopt returns 1 on success; the first call also ends glibc's own adjustment.
    return (
        mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_B) == 1
        and mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_B) == 1
    )
