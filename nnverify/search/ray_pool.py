"""Working a batch of boxes on the actors of a Ray cluster: the fork pool of
:mod:`nnverify.search.parallel` across machines (``VerifyOptions(executor="ray")``).

:class:`RayBound` has the call interface of :class:`~nnverify.search.parallel.ParallelBound`
(``bound(layers, lower, upper, keep=..., upper_needed=..., prior=..., depth=...)`` and ``limits()``),
so the search loop does not know which it has, and it cuts a batch into the same parts: ``jobs`` equal
parts (``jobs=None``: the CPUs of the cluster), the first worked in this process while actors work the
others. With the same ``jobs`` the results are the fork pool's: the same function on the same parts.
It keeps the fork pool's rule too: after three batches in a row that took longer than 0.9 of what one
process would have taken, the rest of the search stays in this process.

The actors, one CPU each and spread over the nodes, live in one pool per driver process and Ray
session, started on first use and reused by every later search (:func:`shutdown` stops them and
frees their CPUs). A search's function (its kernel) and layers are put in the object store once; each actor
is handed them before its first part, and keeps them (:data:`HELD` searches' worth), so a batch sends
boxes, their depths and the bounds their parents proved, and receives what the search's kernel made of
them (:mod:`nnverify.search.kernel`: bounds, verdicts and children), nothing else.

Faults are normal: a part whose actor died (its process or its node: ``RayActorError``) or that failed
in any other way is redone on an actor that answered in this batch, or in this process when none did
(a bug in the bound function then raises here, as it does without Ray). A dead actor leaves the pool
and is replaced at the next batch. Ctrl-C reaches the search, which stops as it does with the fork
pool; the parts in flight are cancelled.
"""

from __future__ import annotations

import signal
import threading
import time
import uuid

import ray
from ray.exceptions import RayError, RayTaskError
from threadpoolctl import threadpool_limits

from nnverify.errors import OptionsError
from nnverify.heap import keep_freed_memory
from nnverify.search.parallel import PartedBound, depth_keyword
from nnverify.search.pools import check_ray_address

HELD = 4  #: bound functions and layers an actor keeps, the most recent searches'


def _gist(message: str, most: int = 300) -> str:
    """``message`` on one line, at most about ``most`` characters: its start and its end, where a Ray
    error that quotes a traceback names the cause."""
    text = " ".join(message.split())
    if len(text) <= most:
        return text
    return f"{text[:most // 2]} ... {text[-(most // 2):]}"


def connect(address: str) -> bool:
    """Join this process to a Ray cluster, unless it is in one already: ``"local"`` starts a cluster on
    this machine (without the dashboard), ``"auto"`` joins the one running here (``ray start --head``),
    ``"ray://HOST:PORT"`` reaches one through Ray Client, ``"HOST:PORT"`` joins one by its GCS address.
    True when this call joined, so the caller leaves (``ray.shutdown()``) when it is done."""
    check_ray_address(address)
    if ray.is_initialized():
        return False
    kwargs = {"include_dashboard": False} if address == "local" else {}
    try:
        _init(address=address, **kwargs)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise OptionsError(f"--ray {address}: cannot reach a Ray cluster ({_gist(str(e))})") from None
    return True


def _init(**kwargs):
    """``ray.init``, keeping this process's SIGTERM handler: Ray's would end the process with
    ``sys.exit``, past the CLI's handler, which turns SIGTERM into Ctrl-C (a clean stop)."""
    main = threading.current_thread() is threading.main_thread()
    previous = signal.getsignal(signal.SIGTERM) if main else None
    try:
        ray.init(logging_level="WARNING", **kwargs)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def cluster_cpus() -> int:
    """The CPUs of the cluster this process is in (joining one as ``ray.init()`` does if it is not)."""
    if not ray.is_initialized():
        _init()
    return max(int(ray.cluster_resources().get("CPU", 1)), 1)


class _Worker:
    """What an actor holds: bound functions and layers, by the token of the search they belong to."""

    def __init__(self):
        threadpool_limits(1, user_api="blas")  # one process per CPU, as the fork pool's workers
        keep_freed_memory()  # as theirs (nnverify.heap)
        self.held = {}

    def hold(self, token, fn_layers):
        self.held[token] = fn_layers
        while len(self.held) > HELD:
            self.held.pop(next(iter(self.held)))

    def bound(self, token, lower, upper, keep, upper_needed, prior, depth=None):
        fn, layers = self.held[token]
        return fn(layers, lower, upper, keep=keep, upper_needed=upper_needed, prior=prior, **depth_keyword(depth))


_Actor = ray.remote(num_cpus=1, max_restarts=0, scheduling_strategy="SPREAD")(_Worker)


class _Member:
    """An actor of the pool, with the tokens of the searches it holds, oldest first (as it drops them)."""

    def __init__(self):
        self.actor = _Actor.remote()
        self.tokens = []


_pool = []
_pool_session = None


def _session():
    context = ray.get_runtime_context()
    name = getattr(context, "get_session_name", None)
    return name() if name is not None else context.get_job_id()


def _members(n: int) -> list:
    """``n`` actors of the pool, started as needed (a new Ray session starts a new pool)."""
    global _pool, _pool_session
    session = _session()
    if session != _pool_session:
        _pool, _pool_session = [], session
    while len(_pool) < n:
        _pool.append(_Member())
    return _pool[:n]


def _drop(member):
    if member in _pool:
        _pool.remove(member)


def shutdown():
    """Stop the actors of this process's pool (they are started again when needed)."""
    global _pool, _pool_session
    for member in _pool:
        try:
            ray.kill(member.actor)
        except Exception:  # pragma: no cover - already gone, or the session is
            pass
    _pool, _pool_session = [], None


class RayBound(PartedBound):
    """``fn`` (a bound method of :mod:`nnverify.bounds`, or the search's
    :class:`~nnverify.search.kernel.Kernel`) run over ``jobs`` parts per batch, all but the first on Ray
    actors; batches of fewer than ``2 * min_part`` boxes stay in this process. See the
    module docstring."""

    def __init__(self, fn, jobs: int | None = None, min_part: int = 64):
        self.fn, self.min_part = fn, min_part
        cpus = cluster_cpus()  # and in a cluster from here on
        self.jobs = cpus if jobs is None else jobs
        self.losses = 0
        self.token = uuid.uuid4().hex
        self.layers, self.ref = None, None

    def shared(self, layers, lower, upper, keep, upper_needed, prior, spans, depth=None):
        def part(a, b):
            return (lower[a:b], upper[a:b], keep, upper_needed, self.prior_part(prior, a, b),
                    None if depth is None else depth[a:b])

        t0 = time.perf_counter()
        try:
            members = self._ready(layers, len(spans) - 1)
            refs = [m.actor.bound.remote(self.token, *part(a, b)) for m, (a, b) in zip(members, spans[1:])]
        except RayError:  # no cluster to send to: this search stays here
            self.losses = 3
            return self._here(layers, part(0, lower.shape[0]))
        try:
            here, alone = self.first(lambda: self._here(layers, part(*spans[0])), spans, lower.shape[0])
            results = [here, *self._collect(layers, refs, members, spans[1:], part)]
        except KeyboardInterrupt:
            for ref in refs:
                try:
                    ray.cancel(ref)
                except Exception:  # pragma: no cover - finished, or gone with its actor
                    pass
            raise
        return self.joined(results, t0, alone, keep)

    def _ready(self, layers, k: int) -> list:
        """``k`` actors holding this search's function and ``layers`` (put in the object store once)."""
        if layers is not self.layers:
            self.layers, self.ref = layers, ray.put((self.fn, layers))
            self.token = uuid.uuid4().hex
        members = _members(k)
        for m in members:
            if self.token not in m.tokens:
                m.actor.hold.remote(self.token, self.ref)  # an actor runs its caller's calls in order
                m.tokens = [*m.tokens, self.token][-HELD:]
        return members

    def _collect(self, layers, refs, members, spans, part) -> list:
        """The actors' bounds, in order; a part that failed is redone on an actor that answered, or here."""
        out, failed = [None] * len(refs), []
        for i, ref in enumerate(refs):
            try:
                out[i] = ray.get(ref)
            except RayError as e:
                failed.append(i)
                if not isinstance(e, RayTaskError):  # the actor is gone (RayTaskError: it raised)
                    _drop(members[i])
        answered = [m for i, m in enumerate(members) if i not in failed]
        for j, i in enumerate(failed):
            while answered and out[i] is None:
                m = answered[j % len(answered)]
                try:
                    out[i] = ray.get(m.actor.bound.remote(self.token, *part(*spans[i])))
                except RayError as e:
                    answered.remove(m)
                    if not isinstance(e, RayTaskError):
                        _drop(m)
            if out[i] is None:  # the last resort: this process
                out[i] = self._here(layers, part(*spans[i]))
        return out

    def _here(self, layers, args):
        lower, upper, keep, upper_needed, prior, depth = args
        return self.fn(layers, lower, upper, keep=keep, upper_needed=upper_needed, prior=prior, **depth_keyword(depth))
