"""Keeping freed memory for reuse (glibc's allocator), which a search's batches are much faster with.

A search allocates and frees the same large temporaries (arrays of a batch's bounds, up to tens of
megabytes) thousands of times a second. glibc serves an allocation above its mmap threshold (128 KiB
at first, raised dynamically to the largest such block freed, at most 32 MiB) with fresh pages from
the kernel, and hands back to the kernel the free memory at the top of its heap past the trim
threshold (twice the mmap threshold): so each batch faults its pages in again, which on a virtual
machine costs more than the arithmetic on them (an 800 KB elementwise product: 0.79 ms against 0.06 ms
for one of half the size; 0.15 ms with the thresholds below). :func:`keep_freed_memory` raises both
thresholds: allocations up to 64 MiB come from the heap, and up to 256 MiB of freed memory stays in
the process for the next batch instead of going back to the kernel.

It changes the whole process. nnverify calls it where searches run: :func:`nnverify.verify` (the
calling process works a share of every batch), the fork pool's workers
(:mod:`nnverify.search.parallel`) and the Ray actors (:mod:`nnverify.search.ray_pool`). The price in a
long-lived program (a training loop that verifies checkpoints) is that up to the trim threshold of
freed memory stays reserved to it between searches. Measured on this project's 2-core machine, 10 s
rate searches (``benchmarks/heap.py``): see docs/benchmarks.md. The environment variable
``NNVERIFY_KEEP_FREED_MEMORY=0`` turns it off. Elsewhere than glibc it does nothing.
"""

from __future__ import annotations

import os
import sys

M_TRIM_THRESHOLD = -1  # glibc's mallopt parameter numbers (malloc.h)
M_MMAP_THRESHOLD = -3
_done = False


def keep_freed_memory(mmap_threshold: int = 64 << 20, trim_threshold: int = 256 << 20) -> bool:
    """Raise glibc's mmap and trim thresholds (bytes) in this process; True where it took effect.
    Calling it again does nothing; with ``NNVERIFY_KEEP_FREED_MEMORY=0`` in the environment, neither
    does the first call."""
    global _done
    if _done:
        return True
    if not sys.platform.startswith("linux") or os.environ.get("NNVERIFY_KEEP_FREED_MEMORY", "1") == "0":
        return False
    import ctypes

    try:
        libc = ctypes.CDLL(None)
        ok = libc.mallopt(M_MMAP_THRESHOLD, mmap_threshold) == 1 and libc.mallopt(M_TRIM_THRESHOLD, trim_threshold) == 1
    except (OSError, AttributeError):  # not glibc
        return False
    _done = ok
    return ok
