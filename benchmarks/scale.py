"""Scale-out: the fork pool of this machine against Ray (nnverify.ray_study, nnverify.search.ray_pool)
on local clusters of 1 and 2 worker CPUs, in the same run.

    python benchmarks/scale.py                      # a few minutes on 2 cores
    python benchmarks/scale.py --timeout 60 --pairs 12 --skip search

Three measurements, each printed as a table:

* **study**: ``nnverify.study`` of the tiny example's 3 pairs and ``--pairs`` small ACAS Xu instances
  (models 1_2, 1_3 ... with properties 3 and 4, ``--decide``; left out when ../shared/benchmarks/acasxu
  is absent), run here one pair after another (``jobs`` 1, then 2: the fork pool inside each pair)
  and as Ray tasks of one CPU each on a local cluster of 1 and 2 CPUs. ``overhead/task`` is
  (the study's wall time on a 1-CPU cluster - the same study here with jobs 1) / the pairs: what a
  Ray task costs beyond its work. The answers must be the same everywhere.
* **batch**: one batch of ``--batch`` boxes of ACAS Xu 3_3 property 2, bounded with crown
  (``keep=True``, as the search asks) alone, by the fork pool over 2 processes and by RayBound with 1
  and 2 actors (plus the part bounded in this process); the best of ``--repeat``. ``sent``/``back`` are
  the pickled bytes of one part and of its bounds; ``echo`` is the round trip of an actor call that
  returns its argument, for a tiny argument and for one part: the fixed cost of a call and its
  transfer.
* **search**: ``verify`` of ACAS Xu 3_3 property 2 (``--decide``, at most ``--timeout`` seconds) with
  each pool: seconds, boxes, boxes per second and the ratio to the fork pool over 2 processes.
"""

from __future__ import annotations

import argparse
import os
import pickle
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import nnverify  # noqa: E402
from nnverify.bounds import get_method  # noqa: E402
from nnverify.search.compiled import CompiledProperty  # noqa: E402
from nnverify.search.parallel import ParallelBound  # noqa: E402
from nnverify.spec.vnnlib import read_vnnlib  # noqa: E402
from nnverify.study import study  # noqa: E402

ACAS = ROOT.parent / "shared" / "benchmarks" / "acasxu"
TINY = ROOT / "examples" / "tiny"


def acas(name):
    return ACAS / "onnx" / f"ACASXU_run2a_{name}_batch_2000.onnx"


def hard_instance():
    net = nnverify.load_model(acas("3_3"))
    return net, read_vnnlib(ACAS / "vnnlib" / "prop_2.vnnlib", net.n_inputs, net.n_outputs)[0]


def local_cluster(cpus):
    """A fresh local Ray cluster of ``cpus`` CPUs (after the previous one, and its actors, are gone)."""
    import ray

    from nnverify.search import ray_pool

    if ray.is_initialized():
        ray_pool.shutdown()
        ray.shutdown()
    t0 = time.perf_counter()
    ray.init(address="local", num_cpus=cpus, include_dashboard=False, logging_level="ERROR")
    return time.perf_counter() - t0


def answers(report):
    return [(e.model, e.property, e.status, e.result and e.result["violation_rate"]["lower"],
             e.result and e.result["violation_rate"]["upper"]) for e in report.entries]


# ---- study ----


def study_sets(n_pairs):
    sets = [([TINY / "policy.onnx"], TINY / "props.yaml")]
    if (ACAS / "vnnlib").exists():
        models = [acas(f"1_{k}") for k in range(2, 10)]
        for prop in ("prop_3", "prop_4"):
            sets.append((models[: (n_pairs + 1) // 2] if prop == "prop_3" else models[: n_pairs // 2],
                         ACAS / "vnnlib" / f"{prop}.vnnlib"))
    return [s for s in sets if s[0]]


def run_study(sets, opts, ray_address=None):
    """Every set's study in a fresh folder: (wall seconds, the tasks' own seconds, answers)."""
    with tempfile.TemporaryDirectory() as tmp:
        t0, work, got = time.perf_counter(), 0.0, []
        for i, (models, props) in enumerate(sets):
            r = study(models, props, Path(tmp) / str(i), opts, ray=ray_address)
            assert r.computed == len(r.entries) and not any(e.error for e in r.entries), [e.error for e in r.entries]
            work += sum(e.result["seconds"] for e in r.entries)
            got += answers(r)
        return time.perf_counter() - t0, work, got


def noop():
    return None


def task_round_trip(repeat=20):
    """Seconds of one Ray task of one CPU that does nothing, submitted and waited for in turn."""
    import ray

    task = ray.remote(noop).options(num_cpus=1)
    ray.get(task.remote())
    return best(lambda: ray.get(task.remote()), repeat)


def bench_study(args):
    sets = study_sets(args.pairs)
    n = sum(len(m) * len(nnverify.load_properties(p, nnverify.load_model(m[0]))) for m, p in sets)
    opts = nnverify.VerifyOptions(decide=True, timeout=60, jobs=1)
    run_study(sets, nnverify.VerifyOptions(decide=True, timeout=60, jobs=2))  # warm-up: imports, caches, fork pool
    with threadpool_limits(1, user_api="blas"):  # as a Ray task of one CPU (Ray sets OMP_NUM_THREADS=1)
        one = run_study(sets, opts)
    rows = {"here, jobs 1": one,
            "here, jobs 2 (fork pool)": run_study(sets, nnverify.VerifyOptions(decide=True, timeout=60, jobs=2))}
    start, trip = {}, 0.0
    for cpus in (1, 2):
        start[cpus] = local_cluster(cpus)
        name = f"ray, {cpus} CPU{'s' if cpus > 1 else ''}"
        rows[name + ", cold"] = run_study(sets, opts, ray_address="auto")  # its workers start and import nnverify
        rows[name] = run_study(sets, opts, ray_address="auto")
        if cpus == 1:
            trip = task_round_trip()
    base = rows["here, jobs 2 (fork pool)"][0]
    print(f"study: {n} pairs (tiny example{', ACAS Xu 1_k prop 3/4' if len(sets) > 1 else ''}), --decide; "
          f"cluster start {start[1]:.1f} s (1 CPU), {start[2]:.1f} s (2 CPUs), not counted")
    print(f"{'run':<26} {'wall s':>7} {'work s':>7} {'pairs/s':>8} {'vs fork':>8}")
    for name, (wall, work, _) in rows.items():
        print(f"{name:<26} {wall:7.2f} {work:7.2f} {n / wall:8.2f} {base / wall:8.2f}")
    overhead = (rows["ray, 1 CPU"][0] - rows["here, jobs 1"][0]) / n
    same = all(r[2] == rows["here, jobs 1"][2] for r in rows.values())
    print(f"overhead/task (ray 1 CPU - here jobs 1) / pairs: {overhead * 1000:.0f} ms; an empty 1-CPU task: "
          f"{trip * 1000:.1f} ms; 'work' = the pairs' own seconds; answers the same in every run: {same}\n", flush=True)
    return same


# ---- batch ----


def best(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def bench_batch(args):
    import ray

    from nnverify.search import ray_pool
    from nnverify.search.ray_pool import RayBound

    net, prop = hard_instance()
    layers = CompiledProperty.of(net, prop).layers
    box = prop.domain[0]
    rng = np.random.default_rng(0)
    lo = box.lower + rng.random((args.batch, net.n_inputs)) * (box.upper - box.lower) * 0.9
    hi = np.minimum(lo + (box.upper - box.lower) / 64, box.upper)
    fn = get_method("crown")

    def call(pool):
        pool.losses = 0  # the raw pool: not its rule of staying here after three slow batches
        with pool.limits():
            return pool(layers, lo, hi, keep=True, upper_needed=False)

    with threadpool_limits(1, user_api="blas"):  # one process of one thread, as each part runs
        alone = best(lambda: fn(layers, lo, hi, keep=True, upper_needed=False), args.repeat)
    part = args.batch // 2
    sent = len(pickle.dumps((lo[:part], hi[:part], True, False, None), protocol=5))
    part_bounds = fn(layers, lo[:part], hi[:part], keep=True, upper_needed=False)
    back = len(pickle.dumps(part_bounds, protocol=5))
    rows = [("alone (1 process)", alone, 1)]
    fork = ParallelBound(fn, 2)
    call(fork)  # the workers start
    rows.append(("fork pool, 2 processes", best(lambda: call(fork), args.repeat), 2))
    echo = {}
    for cpus in (1, 2):
        local_cluster(cpus)
        pool = RayBound(fn, cpus + 1)
        call(pool)  # the actors start and receive the layers
        rows.append((f"ray, here + {cpus} actor{'s' if cpus > 1 else ''}", best(lambda p=pool: call(p), args.repeat),
                     cpus + 1))
        if cpus == 1:
            actor = ray.remote(num_cpus=0)(Echo).remote()
            payloads = {"tiny": 1, "boxes": (lo[:part], hi[:part]), "bounds": part_bounds}
            ray.get(actor.echo.remote(1))
            for what, x in payloads.items():
                echo[what] = best(lambda a=actor, x=x: ray.get(a.echo.remote(x)), 10)
            ray.kill(actor)
    ray_pool.shutdown()
    print(f"batch: {args.batch} boxes of ACAS Xu 3_3 prop 2, crown, keep=True; one part of {part}: "
          f"sent {sent / 1e6:.2f} MB, back {back / 1e6:.2f} MB; best of {args.repeat}")
    print(f"{'pool':<26} {'ms':>8} {'boxes/s':>9} {'speed-up':>9} {'ideal':>6} {'cost ms':>8}")
    for name, t, parts in rows:
        print(f"{name:<26} {t * 1000:8.1f} {args.batch / t:9.0f} {alone / t:9.2f} {min(parts, 2):6d} "
              f"{(t - alone / min(parts, 2)) * 1000:8.1f}")
    print(f"actor call that returns its argument: {echo['tiny'] * 1000:.2f} ms with none, {echo['boxes'] * 1000:.2f} ms "
          f"with one part's boxes, {echo['bounds'] * 1000:.2f} ms with its bounds (there and back); "
          f"'cost' = time - alone / min(processes, 2 cores)\n", flush=True)


class Echo:
    def echo(self, x):
        return x


# ---- search ----


def bench_search(args):
    net, prop = hard_instance()
    runs = [("fork pool, jobs 1", None, {"jobs": 1}), ("fork pool, jobs 2", None, {"jobs": 2}),
            ("ray, here + 1 actor", 1, {"jobs": 2, "executor": "ray"}),
            ("ray, here + 2 actors", 2, {"jobs": 3, "executor": "ray"})]
    nnverify.verify(net, prop, nnverify.VerifyOptions(decide=True, timeout=3, jobs=2))  # warm-up
    rows = []
    for name, cpus, kw in runs:
        if cpus is not None:
            local_cluster(cpus)
        with threadpool_limits(1, user_api="blas"):  # jobs 1 too: one core, one thread
            r = nnverify.verify(net, prop, nnverify.VerifyOptions(decide=True, timeout=args.timeout, **kw))
        rows.append((name, r))
    base = next(r for n, r in rows if n == "fork pool, jobs 2")
    print(f"search: ACAS Xu 3_3 prop 2, crown, --decide, at most {args.timeout:g} s")
    print(f"{'pool':<26} {'status':<9} {'seconds':>8} {'boxes':>8} {'boxes/s':>8} {'vs fork 2':>10}")
    for name, r in rows:
        rate = r.boxes / r.seconds
        print(f"{name:<26} {r.status.value:<9} {r.seconds:8.2f} {r.boxes:8d} {rate:8.0f} "
              f"{rate / (base.boxes / base.seconds):10.2f}")
    print(flush=True)
    return len({r.status for _, r in rows if r.seconds < args.timeout * 0.99}) <= 1


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pairs", type=int, default=8, help="ACAS Xu pairs in the study (with the tiny example's 3)")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds for the hard property's search")
    ap.add_argument("--batch", type=int, default=2048, help="boxes in the batch measurement")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--skip", default="", help="parts to leave out: study, batch, search (comma-separated)")
    args = ap.parse_args()
    try:
        import ray  # noqa: F401
    except ImportError:
        sys.exit("needs Ray: pip install 'nnverify[ray]'")
    skip = set(filter(None, args.skip.split(",")))
    hard = acas("3_3").exists()
    if not hard:
        print(f"no ACAS Xu at {ACAS}: the study has the tiny example alone, and no batch or search part\n")
    ok = True
    t0 = time.perf_counter()
    print("load average at the start (1, 5, 15 min): " + ", ".join(f"{x:.2f}" for x in os.getloadavg()) + "\n")
    if "study" not in skip:
        ok &= bench_study(args)
    if "batch" not in skip and hard:
        bench_batch(args)
    if "search" not in skip and hard:
        ok &= bench_search(args)
    print(f"total {time.perf_counter() - t0:.0f} s; load average at the end: "
          + ", ".join(f"{x:.2f}" for x in os.getloadavg()))
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
