"""What works a search's batches (its :class:`~nnverify.search.kernel.Kernel`: the bounds and the rest of
each box's work), chosen by name (``VerifyOptions.executor``):

* ``fork``, the default: processes of this machine (:class:`~nnverify.search.parallel.ParallelBound`);
* ``ray``: actors of a Ray cluster (:class:`~nnverify.search.ray_pool.RayBound`; Ray is an optional
  extra, ``pip install 'nnverify[ray]'``, imported only here and only when asked for).

Both take the same calls and cut a batch into the same parts, so they give the same results.
"""

from __future__ import annotations

import re
from contextlib import contextmanager
from importlib.util import find_spec

from nnverify.errors import OptionsError
from nnverify.search.parallel import ParallelBound, default_jobs

EXECUTORS = ("fork", "ray")
RAY_ADDRESS = re.compile(r"(local|auto|ray://\S+|[\w.-]+:\d+)\Z")  #: the cluster addresses ray_pool.connect takes


def require_ray(what: str = "executor 'ray'"):
    """An OptionsError unless Ray is installed (found without importing it)."""
    if find_spec("ray") is None:
        raise OptionsError(f"{what} needs Ray, which is not installed: pip install 'nnverify[ray]'")


def check_ray_address(address):
    """An OptionsError unless ``address`` names a Ray cluster (see :func:`~nnverify.search.ray_pool.connect`)
    and Ray is installed."""
    if not RAY_ADDRESS.match(str(address)):
        raise OptionsError(f"--ray {address}: expected auto, local, ray://HOST:PORT or HOST:PORT")
    require_ray("--ray")


@contextmanager
def ray_cluster(address):
    """This process in the Ray cluster at ``address`` for the block (joined as
    :func:`~nnverify.search.ray_pool.connect` does; a process already in one stays there); a cluster
    joined here is left at the end, with the actors this process started in it."""
    from nnverify.search import ray_pool

    joined = ray_pool.connect(address)
    try:
        yield
    finally:
        if joined:
            ray_pool.shutdown()
            ray_pool.ray.shutdown()


def check_executor(name):
    """An OptionsError unless ``name`` is an executor that can run here."""
    if name not in EXECUTORS:
        raise OptionsError(f"unknown executor {name!r}; choose one of {', '.join(EXECUTORS)}")
    if name == "ray":
        require_ray()


def bound_pool(executor: str, fn, jobs: int | None):
    """``fn`` (a bound method, or the search's :class:`~nnverify.search.kernel.Kernel`) run over ``jobs``
    processes per batch (None: every core of this machine, or every CPU of the Ray cluster)."""
    if executor == "ray":
        from nnverify.search.ray_pool import RayBound

        return RayBound(fn, jobs)
    return ParallelBound(fn, default_jobs() if jobs is None else jobs)
