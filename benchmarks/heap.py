"""What keeping freed memory (nnverify.heap) is worth to a rate search: boxes and gap in a fixed time,
with and without it, in alternating fresh processes (the setting is per process).

    python benchmarks/heap.py                       # Unsafe-PPO T6L 10 s, ACAS Xu 4_5 p2 20 s, 3 rounds
    python benchmarks/heap.py --cases "unsafe_ppo T6L" --seconds 10 --rounds 5

First, one of crown's backward steps alone (``np.minimum(lam, 0) * us`` on (1024, 2, 50) arrays: two
temporaries of 800 KB freed together), 1,000 times, with and without: page faults and time per call.
Then each round runs every case once with ``NNVERIFY_KEEP_FREED_MEMORY=0`` and once without it (the
default), one after the other; it prints each run and, per case, the median ratio of boxes bounded
(kept / not kept) and of the gaps.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CASES = (("unsafe_ppo T6L", 10.0), ("acas 4_5 p2", 20.0))


def child(name, seconds, jobs):
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import violation_rate

    import nnverify

    [(_, net, prop)] = violation_rate.by_name(name)
    r = nnverify.verify(net, prop, nnverify.VerifyOptions(timeout=seconds, precision=0.0, jobs=jobs))
    print(r.boxes, r.violation_rate.gap)


MICRO = """
import resource, sys, time
import numpy as np
sys.path.insert(0, sys.argv[1])
from nnverify.heap import keep_freed_memory
keep_freed_memory()
rng = np.random.default_rng(0)
lam, us = rng.normal(size=(1024, 2, 50)), rng.random((1024, 50))
step = lambda: np.minimum(lam, 0.0) * us[:, None, :]
for _ in range(50):
    step()
f0, t0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt, time.perf_counter()
for _ in range(1000):
    step()
print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0) / 1000, (time.perf_counter() - t0) * 1e3)
"""


def micro():
    for keep in (False, True):
        env = dict(os.environ, NNVERIFY_KEEP_FREED_MEMORY="1" if keep else "0")
        out = subprocess.run([sys.executable, "-c", MICRO, str(ROOT)], env=env, capture_output=True, text=True,
                             check=True).stdout.split()
        print(f"one backward step, {'kept' if keep else 'not kept':<8}: {float(out[0]):6.1f} page faults, "
              f"{float(out[1]):6.0f} us a call", flush=True)


def run(name, seconds, jobs, keep):
    env = dict(os.environ, NNVERIFY_KEEP_FREED_MEMORY="1" if keep else "0")
    cmd = [sys.executable, __file__, "--child", name, "--seconds", str(seconds)] + (["--jobs", str(jobs)] if jobs else [])
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout.split()
    return int(out[-2]), float(out[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default="", help="comma-separated case names (benchmarks/violation_rate.py)")
    ap.add_argument("--seconds", type=float, default=None, help="budget of every case (default: 10 s T6L, 20 s ACAS Xu)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=None)
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        return child(a.child, a.seconds, a.jobs)
    cases = [(c, a.seconds or 10.0) for c in a.cases.split(",")] if a.cases else [
        (c, a.seconds or s) for c, s in CASES]
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import violation_rate

    known = {c for study in (False, True) for c, _, _ in violation_rate.cases(study)}
    for name, _ in cases:
        if name not in known:
            print(f"no case {name!r} here (ACAS Xu needs ../shared/benchmarks/acasxu): skipped")
    cases = [(c, t) for c, t in cases if c in known]
    micro()
    got = {c: {False: [], True: []} for c, _ in cases}
    for k in range(a.rounds):
        for name, seconds in cases:
            for keep in (False, True):
                boxes, gap = run(name, seconds, a.jobs, keep)
                got[name][keep].append((boxes, gap))
                print(f"round {k + 1} {name:<16} {seconds:>4.0f} s  {'kept' if keep else 'not kept':<8} "
                      f"{boxes:>9,d} boxes  gap {gap:.5f}", flush=True)
    for name, _ in cases:
        (b0, g0), (b1, g1) = (np.array(got[name][keep]).T for keep in (False, True))
        print(f"{name}: boxes kept / not kept {np.median(b1 / b0):.2f}x, gap {np.median(g1 / g0):.2f}x "
              f"(medians over {a.rounds} rounds)")


if __name__ == "__main__":
    main()
