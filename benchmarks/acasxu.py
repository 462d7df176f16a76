"""Run nnverify on the ACAS Xu benchmark of ../shared/benchmarks/acasxu (VNN-COMP 2021-2023).

    python benchmarks/acasxu.py                        # all 186 instances, 116 s each, --decide
    python benchmarks/acasxu.py --only prop_3 --timeout 10
    python benchmarks/acasxu.py --measure --timeout 60 --only prop_2   # violation rates vs Monte Carlo

Prints one line per instance and a summary: solved / correct / wrong / unknown and the total time. With
--measure it runs the violation-rate mode instead and says whether [lower, upper] brackets the Monte
Carlo fraction of mc_violation_fraction.csv (within its 95% half-width).
"""

from __future__ import annotations

import argparse
import csv
import re
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import nnverify  # noqa: E402
from nnverify.vnnlib import read_vnnlib  # noqa: E402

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


def run(args):
    folder = Path(args.dir)
    if not (folder / "ground_truth.csv").exists():
        sys.exit(f"no benchmark at {folder} (expected ground_truth.csv there)")
    rows = list(csv.DictReader((folder / "ground_truth.csv").open()))
    if args.only:
        rows = [r for r in rows if re.search(args.only, f"{r['network']} {r['property']}")]
    mc = mc_table(folder)
    opts = nnverify.VerifyOptions(method=args.method, split=args.split, timeout=args.timeout,
                                  decide=not args.measure, precision=args.precision)
    tally = {"correct": 0, "wrong": 0, "unknown": 0}
    brackets = {"yes": 0, "no": 0}
    total = 0.0
    for r in rows:
        t0 = time.perf_counter()
        net = nnverify.load_model(folder / r["onnx"])
        props = read_vnnlib(folder / r["vnnlib"], net.n_inputs, net.n_outputs)
        results = [nnverify.verify(net, p, opts) for p in props]
        seconds = time.perf_counter() - t0
        total += seconds
        if any(x.status.value == "violated" for x in results):
            answer = "sat"
        elif all(x.status.value == "verified" for x in results):
            answer = "unsat"
        else:
            answer = "unknown"
        verdict = "unknown" if answer == "unknown" else ("correct" if answer == r["expected"] else "wrong")
        tally[verdict] += 1
        rate = results[0].violation_rate
        line = (f"{r['network'].replace('ACASXU_run2a_', '').replace('_batch_2000', ''):>5} {r['property']:<8} "
                f"expected {r['expected']:<5} got {answer:<7} {verdict:<7} {seconds:8.2f}s "
                f"boxes {sum(x.boxes for x in results):>9}  rate [{rate.lower:.3g}, {rate.upper:.3g}]")
        key = (r["network"], r["property"])
        if args.measure and key in mc and len(results) == 1:
            frac, half = mc[key]
            ok = rate.lower <= frac + half and rate.upper >= frac - half
            brackets["yes" if ok else "no"] += 1
            line += f"  mc {frac:.3g}±{half:.2g} {'brackets' if ok else 'DOES NOT BRACKET'}"
        print(line, flush=True)
    solved = tally["correct"] + tally["wrong"]
    print(f"\n{len(rows)} instances: solved {solved}, correct {tally['correct']}, wrong {tally['wrong']}, "
          f"unknown {tally['unknown']}; total {total:.1f} s (method {args.method}, split {args.split}, "
          f"timeout {args.timeout} s)")
    if args.measure:
        print(f"Monte Carlo fraction bracketed by [lower, upper]: {brackets['yes']} yes, {brackets['no']} no")
    return 1 if tally["wrong"] else 0


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", default=str(DEFAULT_DIR), help="benchmark folder (with ground_truth.csv)")
    ap.add_argument("--only", default="", help="regular expression on 'network property'")
    ap.add_argument("--timeout", type=float, default=116.0, help="seconds per instance")
    ap.add_argument("--method", default="linear")
    ap.add_argument("--split", default="smear")
    ap.add_argument("--measure", action="store_true", help="violation-rate mode instead of --decide")
    ap.add_argument("--precision", type=float, default=1e-3)
    sys.exit(run(ap.parse_args()))


if __name__ == "__main__":
    main()
