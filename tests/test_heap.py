"""nnverify.heap: after keep_freed_memory, a search-sized array comes from the heap, not from fresh
kernel pages, which it does without (glibc's mallinfo2 counts the bytes in mmapped blocks)."""

import os
import subprocess
import sys

import pytest

CHILD = """
import ctypes, sys
import numpy as np
from nnverify.heap import keep_freed_memory

class Mallinfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                               "fsmblks", "uordblks", "fordblks", "keepcost")]
try:
    info = ctypes.CDLL(None).mallinfo2
except (OSError, AttributeError):
    print("skip"); sys.exit()
info.restype = Mallinfo2
kept = keep_freed_memory() if sys.argv[1] == "keep" else None
before = info().hblkhd
a = np.ones(16 << 17)  # 16 MiB: above glibc's first mmap threshold (128 KiB)
print(kept, info().hblkhd - before >= a.nbytes)
"""


def _child(arg, **env):
    out = subprocess.run([sys.executable, "-c", CHILD, arg], env=dict(os.environ, **env), capture_output=True,
                         text=True, check=True).stdout.split()
    if out == ["skip"]:
        pytest.skip("not glibc >= 2.33")
    return out


def test_a_large_array_is_mmapped_without_it_and_not_with_it():
    assert _child("none") == ["None", "True"]
    assert _child("keep") == ["True", "False"]


def test_the_environment_turns_it_off():
    assert _child("keep", NNVERIFY_KEEP_FREED_MEMORY="0") == ["False", "True"]


def test_verify_keeps_freed_memory():
    code = ("import numpy as np, nnverify, nnverify.heap as h\n"
            "from nnverify.model.network import Dense, Network, ReLU\n"
            "from nnverify.spec import Box, InRange, Property\n"
            "net = Network((Dense(np.eye(2), np.zeros(2)), ReLU()))\n"
            "prop = Property.of('p', Box([0, 0], [1, 1]), InRange(0, lo=-1.0, hi=2.0), 2)\n"
            "nnverify.verify(net, prop, jobs=1, timeout=5); print(h._done)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split()[-1] == ("True" if sys.platform.startswith("linux") else "False")
