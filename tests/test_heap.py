"""nnverify.heap: once freed memory is kept, a search-sized temporary used over and over stops
faulting fresh pages in (the mmap threshold alone or the trim threshold alone does not do that);
verify() and the fork pool's workers keep it; the environment variable turns it off."""

import os
import subprocess
import sys

import pytest

from nnverify.search import engine

CHILD = """
import ctypes, resource, sys
import numpy as np
from nnverify import heap

mode = sys.argv[1]
try:
    ctypes.CDLL(None).gnu_get_libc_version
except AttributeError:
    print("skip not glibc"); sys.exit()
if mode == "keep":
    kept = heap.keep_freed_memory()
else:
    kept = None
    if mode != "none":  # one threshold alone, as a half-done keep_freed_memory would set it
        ctypes.CDLL(None).mallopt(-3 if mode == "mmap" else -1, (64 if mode == "mmap" else 256) << 20)
rng = np.random.default_rng(0)
lam, us = rng.normal(size=(1024, 2, 50)), rng.random((1024, 50))  # one of crown's backward steps
step = lambda: np.minimum(lam, 0.0) * us[:, None, :]  # two temporaries of 800 KB, freed together
for _ in range(20):
    step()
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(100):
    step()
faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0) / 100
print(kept, faults > 50)  # glibc's defaults here: ~385 (the 1.6 MB at the heap's top trimmed each time)
"""


def _child(mode, **env):
    out = subprocess.run([sys.executable, "-c", CHILD, mode], env=dict(os.environ, **env), capture_output=True,
                         text=True, check=True).stdout.split()
    if out[0] == "skip":
        pytest.skip(" ".join(out[1:]))
    return out


def test_kept_memory_stops_the_faults_that_either_threshold_alone_leaves():
    if _child("none") != ["None", "True"]:
        pytest.skip("this glibc's defaults do not fault on this pattern: nothing to stop")
    assert _child("keep") == ["True", "False"]
    assert _child("mmap") == ["None", "True"]
    assert _child("trim") == ["None", "True"]


def test_the_environment_turns_it_off():
    assert _child("keep", NNVERIFY_KEEP_FREED_MEMORY="0")[0] == "False"


def test_verify_keeps_freed_memory(monkeypatch):
    import numpy as np

    from nnverify.model.network import Dense, Network, ReLU
    from nnverify.spec import Box, InRange, Property

    calls = []
    monkeypatch.setattr(engine, "keep_freed_memory", lambda: calls.append(1))
    net = Network((Dense(np.eye(2), np.zeros(2)), ReLU()))
    engine.verify(net, Property.of("p", Box([0, 0], [1, 1]), InRange(0, lo=-1.0, hi=2.0), 2), jobs=1, timeout=5)
    assert calls == [1]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the fork pool is Linux's")
def test_the_fork_pools_workers_keep_freed_memory():
    code = ("import nnverify.heap as h\n"
            "from nnverify.search.parallel import _get_pool\n"
            "def probe():\n"
            "    return h.thresholds\n"
            "print(h.thresholds, _get_pool(1).submit(probe).result() is not None)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    if not out[-1] == "True":  # where mallopt does nothing (musl), nor can the workers
        assert subprocess.run([sys.executable, "-c", "import nnverify.heap as h; print(h.keep_freed_memory())"],
                              capture_output=True, text=True, check=True).stdout.strip() == "False"
    assert out[0] == "None"  # this process never asked
