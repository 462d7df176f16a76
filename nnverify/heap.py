"""Keeping freed memory for reuse (glibc's allocator), which a search's batches are faster with.

A search allocates and frees the same large temporaries (arrays of a batch's bounds, up to tens of
megabytes) thousands of times a second. glibc serves an allocation above its mmap threshold (128 KiB
at first, raised dynamically to the largest such block freed, at most 32 MiB) with fresh pages from
the kernel, and hands back to the kernel the free memory at the top of its heap past the trim
threshold (twice the mmap threshold): so temporaries above 32 MiB, and others where the heap's top
is trimmed between batches, fault their pages in again on every use, which on a virtual machine costs
more than the arithmetic on them. :func:`keep_freed_memory` raises both thresholds: allocations up to
64 MiB come from the heap (32 MiB on glibc before 2.35, which refuses more), and up to 256 MiB of
freed memory stays in the process for the next batch instead of going back to the kernel.

It changes the whole process. nnverify calls it where searches run: :func:`nnverify.verify` (the
calling process works a share of every batch), the fork pool's workers
(:mod:`nnverify.search.parallel`) and the Ray actors (:mod:`nnverify.search.ray_pool`). The price in a
long-lived program (a training loop that verifies checkpoints) is that up to the trim threshold of
freed memory stays reserved to it between searches. Measured on this project's 2-core machine
(``benchmarks/heap.py``): see docs/benchmarks.md. The environment variable
``NNVERIFY_KEEP_FREED_MEMORY=0``, read at the first call, turns it off (on a Ray cluster started
beforehand, it must be in the environment of ``ray start``: Ray's workers do not inherit the
driver's). Elsewhere than glibc (musl's mallopt does nothing, other systems have none) it does
nothing.
"""

from __future__ import annotations

import os
import sys

M_TRIM_THRESHOLD = -1  # glibc's mallopt parameter numbers (malloc.h)
M_MMAP_THRESHOLD = -3
#: the (mmap, trim) thresholds set in this process, or None
thresholds: tuple[int, int] | None = None


def keep_freed_memory(mmap_threshold: int = 64 << 20, trim_threshold: int = 256 << 20) -> bool:
    """Raise glibc's mmap and trim thresholds (bytes) in this process; True where both took effect
    (:data:`thresholds` says which mmap threshold did). Calling it again does nothing; with
    ``NNVERIFY_KEEP_FREED_MEMORY=0`` in the environment, neither does the first call."""
    global thresholds
    if thresholds is not None:
        return True
    if not sys.platform.startswith("linux") or os.environ.get("NNVERIFY_KEEP_FREED_MEMORY", "1") == "0":
        return False
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # no mallopt
        return False
    # glibc before 2.35 refuses an mmap threshold above HEAP_MAX_SIZE / 2 = 32 MiB (mallopt returns 0)
    for size in (mmap_threshold,) if mmap_threshold <= 32 << 20 else (mmap_threshold, 32 << 20):
        if mallopt(M_MMAP_THRESHOLD, size) == 1:
            break
    else:
        return False
    if mallopt(M_TRIM_THRESHOLD, trim_threshold) != 1:  # pragma: no cover - glibc takes any trim threshold
        return False
    thresholds = (size, trim_threshold)
    return True
