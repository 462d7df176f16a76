"""Working a batch of boxes on several cores.

What a round computes for a box (its bounds, verdict, cut and children: :mod:`nnverify.search.kernel`)
does not depend on the other boxes of its batch, so a batch is cut into ``jobs`` equal parts: one is
worked in this process while worker processes work the others, and the results are put back together
in order (each result type's ``concat``: a :class:`~nnverify.bounds.base.Bounds` for a bound method,
a :class:`~nnverify.search.kernel.Worked` for the kernel). The answer is the one a single process computes (up to the
summation order BLAS picks for a different number of rows, which the rounding terms cover either
way), so soundness does not depend on how many cores run.

Worker processes live in one pool per Python process, forked on first use and reused by every later
verification. Forking (Linux) is what makes this safe to switch on by default: the workers inherit
the loaded modules and never re-import the user's ``__main__``, which ``spawn`` and ``forkserver`` do
(a script that calls ``verify`` without an ``if __name__ == "__main__"`` guard would run again in
every worker). Elsewhere the default is one process; ``jobs=N`` asks for more anyway. Workers ignore
SIGINT, so Ctrl-C reaches the search alone, which stops with its sound partial result; SIGTERM ends a
worker, and on Linux a worker ends with the process that forked it, however that one ends. Each process,
this one included while a parallel search runs, is held to one BLAS thread (threadpoolctl): two
processes with a BLAS thread pool each on two cores are slower than one process.
"""

from __future__ import annotations

import atexit
import os
import signal
import sys
import threading
import time
import warnings
from contextlib import nullcontext

import numpy as np
from threadpoolctl import threadpool_limits

from nnverify.bounds.base import Bounds
from nnverify.heap import keep_freed_memory

_pool = None
_pool_workers = 0
# Python 3.12+ warns when a process with several threads forks. Here the other threads are BLAS's,
# which registers fork handlers, and the workers run nothing but numpy on the arrays they are sent.
_FORK_WARNING = r".*multi-threaded, use of fork\(\) may lead to deadlocks.*"


def default_jobs() -> int:
    """The cores this process may run on, on Linux; 1 elsewhere (see the module docstring), and in a
    daemonic process (a ``multiprocessing.Pool`` worker), which may not start processes of its own.
    (A process that has not imported multiprocessing is none of its workers: the check does not
    import it, which a one-process run never needs.)"""
    mp = sys.modules.get("multiprocessing")
    if not sys.platform.startswith("linux") or (mp is not None and mp.current_process().daemon):
        return 1
    return max(len(os.sched_getaffinity(0)), 1)


def _init_worker(parent: int, watch_parent: bool):
    """Set up a worker: Ctrl-C is the parent's business, SIGTERM ends the worker at once (not the
    handler a CLI may have installed in the parent), and on Linux the worker dies with the process
    that forked it (``PR_SET_PDEATHSIG``: no orphan even when the parent is killed outright). That
    signal follows the forking *thread*, so it is asked for only when the main thread forked."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if watch_parent and sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):  # pragma: no cover - no prctl
            pass
        if os.getppid() != parent:  # the parent died before the line above
            os._exit(0)
    threadpool_limits(1, user_api="blas")
    keep_freed_memory()


def _get_pool(workers: int):
    global _pool, _pool_workers
    if _pool is None or _pool_workers < workers:
        import multiprocessing  # here: a search that one process finishes never imports them
        from concurrent.futures import ProcessPoolExecutor

        shutdown()
        ctx = multiprocessing.get_context("fork")
        # the workers are forked by this thread, at the first submit, which follows at once
        watch = threading.current_thread() is threading.main_thread()
        _pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker,
                                    initargs=(os.getpid(), watch))
        _pool_workers = workers
    return _pool


def shutdown():
    """Stop the worker processes (they are started again when needed)."""
    global _pool, _pool_workers
    if _pool is not None:
        _pool.shutdown(wait=False, cancel_futures=True)
    _pool, _pool_workers = None, 0


atexit.register(shutdown)


def depth_keyword(depth) -> dict:
    """The keyword argument ``depth``, where there is one (for a :class:`~nnverify.search.kernel.Kernel`;
    a bound method takes none)."""
    return {} if depth is None else {"depth": depth}


class PartedBound:
    """What every pool that cuts a batch into parts (and runs ``fn``, a bound method or a
    :class:`~nnverify.search.kernel.Kernel`, on each) shares (:class:`ParallelBound` here,
    :class:`~nnverify.search.ray_pool.RayBound` on a cluster): the BLAS limit, the cuts, each part's
    arguments, and the rule that stops sharing when it does not pay. Subclasses set ``fn``, ``jobs``,
    ``min_part`` and ``losses``."""

    def limits(self):
        """A context holding this process to one BLAS thread while the search runs in parallel."""
        return threadpool_limits(1, user_api="blas") if self.jobs > 1 else nullcontext()

    def spans(self, n):
        """The ``(start, end)`` rows of each part of a batch of ``n`` boxes, or None to bound it here."""
        parts = min(self.jobs, n // self.min_part)
        if parts <= 1 or self.losses >= 3:
            return None
        cuts = np.linspace(0, n, parts + 1).astype(int)
        return list(zip(cuts[:-1], cuts[1:]))

    def __call__(self, layers, lower, upper, keep: bool = False, upper_needed: bool = True, prior=None, depth=None):
        spans = self.spans(lower.shape[0])
        if spans is None:
            return self.fn(layers, lower, upper, keep=keep, upper_needed=upper_needed, prior=prior,
                           **self.depth_part(depth, 0, lower.shape[0]))
        return self.shared(layers, lower, upper, keep, upper_needed, prior, spans, depth)

    def shared(self, layers, lower, upper, keep, upper_needed, prior, spans, depth=None):
        """The batch worked in the parts ``spans``, the first here (each pool's own)."""
        raise NotImplementedError

    @staticmethod
    def first(bound, spans, n):
        """``bound()`` (the first part, bounded here) and what one process would take for all ``n`` boxes."""
        t = time.perf_counter()
        out = bound()
        return out, (time.perf_counter() - t) * n / max(spans[0][1] - spans[0][0], 1)

    @staticmethod
    def depth_part(depth, a, b) -> dict:
        """:func:`depth_keyword` for rows ``a:b``."""
        return depth_keyword(None if depth is None else depth[a:b])

    @staticmethod
    def prior_part(prior, a, b):
        """Rows ``a:b`` of the bounds known entering the layers (see :mod:`nnverify.bounds.prior`)."""
        return None if prior is None else [None if q is None else (q[0][a:b], q[1][a:b]) for q in prior]

    def joined(self, results, started, alone, keep):
        """The parts' results in order (bounds, or a kernel's :class:`~nnverify.search.kernel.Worked`); a
        batch that took longer than 0.9 of ``alone`` (one process, as estimated) counts as a loss, three
        in a row keep the rest of the search here."""
        out = type(results[0]).concat(results)
        self.losses = self.losses + 1 if time.perf_counter() - started > 0.9 * alone else 0
        return out if keep or not isinstance(out, Bounds) else Bounds(out.lower, out.upper)


class ParallelBound(PartedBound):
    """``fn`` (a bound method of :mod:`nnverify.bounds`, or the search's
    :class:`~nnverify.search.kernel.Kernel`) run over ``jobs`` processes per batch; batches of fewer
    than ``2 * min_part`` boxes stay in this process.

    It checks that this pays: the part worked here, times the number of parts, is what one process
    would have taken. After three batches in a row that took longer than 0.9 of that (what is sent
    between processes costs more than the work they share: cheap methods such as ``interval``), the
    rest of the search stays in this process."""

    def __init__(self, fn, jobs: int, min_part: int = 64):
        self.fn, self.jobs, self.min_part = fn, jobs, min_part
        self.losses = 0

    def shared(self, layers, lower, upper, keep, upper_needed, prior, spans, depth=None):
        def part(a, b):
            kw = {"keep": keep, "upper_needed": upper_needed, "prior": self.prior_part(prior, a, b),
                  **self.depth_part(depth, a, b)}
            return (layers, lower[a:b], upper[a:b]), kw

        from concurrent.futures.process import BrokenProcessPool

        t0 = time.perf_counter()
        try:
            pool = _get_pool(len(spans) - 1)
            with warnings.catch_warnings():  # workers are forked here, on first use; see _FORK_WARNING
                warnings.filterwarnings("ignore", message=_FORK_WARNING, category=DeprecationWarning)
                futures = [pool.submit(self.fn, *args, **kw) for args, kw in (part(a, b) for a, b in spans[1:])]
        except Exception:
            shutdown()
            self.losses = 3  # and do not try again in this search
            return self.fn(layers, lower, upper, keep=keep, upper_needed=upper_needed, prior=prior,
                           **self.depth_part(depth, 0, lower.shape[0]))
        args, kw = part(*spans[0])
        here, alone = self.first(lambda: self.fn(*args, **kw), spans, lower.shape[0])
        results = [here]
        for span, future in zip(spans[1:], futures):
            try:
                results.append(future.result())
            except BrokenProcessPool:  # a worker died (out of memory, killed): redo its part here
                shutdown()
                args, kw = part(*span)
                results.append(self.fn(*args, **kw))
        return self.joined(results, t0, alone, keep)
