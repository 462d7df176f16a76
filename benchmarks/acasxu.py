"""Run nnverify on the ACAS Xu benchmark of ../shared/benchmarks/acasxu (VNN-COMP 2021-2023).

    python benchmarks/acasxu.py                        # all 186 instances, 116 s each, --decide
    python benchmarks/acasxu.py --only prop_3 --timeout 10
    python benchmarks/acasxu.py --jobs 1               # on one core
    python benchmarks/acasxu.py --processes            # one `nnverify check --decide` process per instance,
                                                       # as VNN-COMP runs it (start-up included)
    python benchmarks/acasxu.py --measure --timeout 60 --only prop_2 --method interval,linear,crown
                                                       # violation-rate gaps vs Monte Carlo, per method
    python benchmarks/acasxu.py --processes --method alpha --nnenum ~/nnenum --nnenum-python ~/nne/bin/python
                                                       # and nnenum's own process on each instance right
                                                       # after ours, side by side (its time, answer, ratio)

Prints one line per instance, with its VNN-COMP answer (sat, unsat, timeout or unknown, as
nnverify.report.vnncomp.answer gives it), and a summary: solved / correct / wrong / unknown (a timeout
counts as unknown) and the total time. With --measure it runs the violation-rate mode instead and says
whether [lower, upper] brackets the Monte Carlo fraction of mc_violation_fraction.csv (within its 95%
half-width). With --nnenum (a checkout of https://github.com/stanleybak/nnenum, run as its
vnncomp_scripts/run_instance.sh runs it: `python -m nnenum.nnenum onnx vnnlib timeout result`, BLAS on one
thread; its dependencies in the interpreter --nnenum-python names) each instance is run by nnenum
right after nnverify, so both meet the same machine, and the summary counts where each is faster.
"""

from __future__ import annotations

import argparse
import csv
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import nnverify  # noqa: E402
from nnverify.report import vnncomp  # noqa: E402
from nnverify.search.parallel import default_jobs  # noqa: E402
from nnverify.spec.vnnlib import read_vnnlib  # noqa: E402

DEFAULT_DIR = ROOT.parent / "shared" / "benchmarks" / "acasxu"


def mc_table(folder):
    path = folder / "mc_violation_fraction.csv"
    if not path.exists():
        return {}
    out = {}
    for row in csv.DictReader(path.open()):
        m = re.match(r"[0-9.eE+-]+", row["ci95_halfwidth"])
        half = float(m.group(0)) if m else 0.0
        if row["n_violating"] == "0":
            half = 3.0 / float(row["n_samples"])
        out[(row["network"], row["property"])] = (float(row["frac_est"]), half)
    return out


def run_method(args, rows, folder, mc, method):
    opts = nnverify.VerifyOptions(method=method, split=args.split, timeout=args.timeout,
                                  decide=not args.measure, precision=args.precision, complete=args.complete,
                                  jobs=args.jobs)
    tally = {"correct": 0, "wrong": 0, "unknown": 0}
    brackets = {"yes": 0, "no": 0}
    total, gaps, slowest, against = 0.0, [], [], []
    for r in rows:
        t0 = time.perf_counter()
        if args.processes:
            answer, results = one_process(args, folder, r), []
        else:
            net = nnverify.load_model(folder / r["onnx"])
            props = read_vnnlib(folder / r["vnnlib"], net.n_inputs, net.n_outputs)
            results = [nnverify.verify(net, p, opts) for p in props]
            answer = vnncomp.answer(results)
        seconds = time.perf_counter() - t0
        total += seconds
        verdict = "unknown" if answer not in ("sat", "unsat") else ("correct" if answer == r["expected"] else "wrong")
        tally[verdict] += 1
        name = f"{r['network'].replace('ACASXU_run2a_', '').replace('_batch_2000', '')} {r['property']}"
        slowest.append((seconds, name))
        line = f"{name:<14} expected {r['expected']:<5} got {answer:<7} {verdict:<7} {seconds:8.2f}s"
        if args.nnenum:
            theirs, their_s = nnenum_process(args, folder, r)
            against.append((name, seconds, their_s, theirs == r["expected"], verdict == "correct"))
            line += f"  nnenum {theirs:<7} {their_s:8.2f}s  ratio {their_s / seconds:6.2f}"
        if not results:
            print(line, flush=True)
            continue
        rate = results[0].violation_rate
        line += f" boxes {sum(x.boxes for x in results):>9}  rate [{rate.lower:.3g}, {rate.upper:.3g}]"
        key = (r["network"], r["property"])
        if args.measure:
            gaps.append(rate.gap)
            line += f" gap {rate.gap:.3g}"
            if key in mc and len(results) == 1:
                frac, half = mc[key]
                ok = rate.lower <= frac + half and rate.upper >= frac - half
                brackets["yes" if ok else "no"] += 1
                line += f"  mc {frac:.3g}±{half:.2g} {'brackets' if ok else 'DOES NOT BRACKET'}"
        print(line, flush=True)
    solved = tally["correct"] + tally["wrong"]
    print(f"\n{len(rows)} instances: solved {solved}, correct {tally['correct']}, wrong {tally['wrong']}, "
          f"unknown {tally['unknown']}; total {total:.1f} s (method {method}, split {args.split}, "
          f"timeout {args.timeout} s, jobs {opts.jobs or default_jobs()}{', complete' if args.complete else ''})")
    slowest.sort(reverse=True)
    if args.processes:
        t = np.array([x for x, _ in slowest])
        print(f"per process: fastest {t.min():.2f} s, median {np.median(t):.2f} s")
    print("slowest: " + ", ".join(f"{n} {t:.1f} s" for t, n in slowest[:5]))
    if against:
        print(nnenum_summary(against))
    if args.measure:
        g = np.array(gaps)
        print(f"violation-rate gap upper - lower after at most {args.timeout} s: median {np.median(g):.3g}, "
              f"max {g.max():.3g}, mean {g.mean():.3g}")
        print(f"Monte Carlo fraction bracketed by [lower, upper]: {brackets['yes']} yes, {brackets['no']} no")
    print(flush=True)
    return tally["wrong"]


def one_process(args, folder, r) -> str:
    """The VNN-COMP answer of one `nnverify check --decide` process for the instance ``r``."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "result.txt"
        cmd = [sys.executable, "-m", "nnverify", "check", str(folder / r["onnx"]), str(folder / r["vnnlib"]),
               "--decide", "--quiet", "--timeout", str(args.timeout), "--method", args.method, "--split", args.split,
               "--vnncomp-result", str(out)]
        if args.jobs:
            cmd += ["--jobs", str(args.jobs)]
        subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
        text = out.read_text().split() if out.exists() else ["error"]
        return text[0] if text else "error"


def nnenum_process(args, folder, r):
    """nnenum's VNN-COMP answer and wall time on the instance ``r``, one process as its
    run_instance.sh starts it (the same timeout as ours)."""
    import os

    env = dict(os.environ, PYTHONPATH=str(Path(args.nnenum).expanduser() / "src"), OPENBLAS_NUM_THREADS="1",
               OMP_NUM_THREADS="1")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "result.txt"
        cmd = [str(Path(args.nnenum_python).expanduser()), "-m", "nnenum.nnenum", str(folder / r["onnx"]),
               str(folder / r["vnnlib"]), str(args.timeout), str(out)]
        t0 = time.perf_counter()
        subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=tmp)
        seconds = time.perf_counter() - t0
        text = out.read_text().split() if out.exists() else ["error"]
    word = text[0] if text else "error"
    return {"holds": "unsat", "violated": "sat"}.get(word, word), seconds


def nnenum_summary(against) -> str:
    """Totals of both tools over the instances, and where nnenum was faster (by how much)."""
    ours = sum(a[1] for a in against)
    theirs = sum(a[2] for a in against)
    faster = sorted((a for a in against if a[2] < a[1]), key=lambda a: a[2] / a[1])
    lines = [f"nnenum: {sum(a[3] for a in against)} of {len(against)} correct in {theirs:.1f} s; nnverify "
             f"{sum(a[4] for a in against)} correct in {ours:.1f} s (nnenum / nnverify {theirs / ours:.2f}x)",
             f"nnenum faster on {len(faster)} of {len(against)}"
             + (": " + ", ".join(f"{n} {t:.2f} s against {o:.2f} s" for n, o, t, *_ in faster[:12]) if faster else "")]
    return "\n".join(lines)


def run(args):
    folder = Path(args.dir)
    if not (folder / "ground_truth.csv").exists():
        sys.exit(f"no benchmark at {folder} (expected ground_truth.csv there)")
    rows = list(csv.DictReader((folder / "ground_truth.csv").open()))
    if args.only:
        rows = [r for r in rows if re.search(args.only, f"{r['network']} {r['property']}")]
    mc = mc_table(folder)
    wrong = sum(run_method(args, rows, folder, mc, m) for m in args.method.split(","))
    return 1 if wrong else 0


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", default=str(DEFAULT_DIR), help="benchmark folder (with ground_truth.csv)")
    ap.add_argument("--only", default="", help="regular expression on 'network property'")
    ap.add_argument("--timeout", type=float, default=116.0, help="seconds per instance")
    ap.add_argument("--method", default="crown", help="bound method, or several separated by commas")
    ap.add_argument("--complete", action="store_true", help="decide boxes left at max depth with the MILP")
    ap.add_argument("--split", default="relax")
    ap.add_argument("--jobs", type=int, default=None, help="processes per batch (default: every core)")
    ap.add_argument("--measure", action="store_true", help="violation-rate mode instead of --decide")
    ap.add_argument("--processes", action="store_true", help="one nnverify process per instance (start-up included)")
    ap.add_argument("--precision", type=float, default=1e-3)
    ap.add_argument("--nnenum", default="", help="with --processes: an nnenum checkout to run on each instance too")
    ap.add_argument("--nnenum-python", default=sys.executable, help="the interpreter with nnenum's dependencies")
    sys.exit(run(ap.parse_args()))


if __name__ == "__main__":
    main()
