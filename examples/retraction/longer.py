"""Primitive Safe-PPO against Safe-PPO with longer budgets: does the sound bracket separate them?

    python -m examples.retraction.longer                    # 3000 s a policy, both at once (2 cores)
    python -m examples.retraction.longer --total 600 --out /tmp/longer

At the study's 20 s a property the two policies' overall brackets overlap (docs/retraction.md,
finding 4). Here each policy's 3000 s are shared among its 11 properties by how wide each bracket was
after 60 s (``GAPS_60S``, one core, the committed policies): ``t ~ gap^0.7`` (the gap falls about as
``t^-0.43``, docs/benchmarks.md), at least 60 s. The two policies run side by side, one core each.
Writes ``longer.csv`` into ``--out`` (default: the study's results folder): per policy and property
the budget (a search stops sooner once its bracket is within the default precision, 0.1 %), the boxes
bounded and the bracket, and per policy the overall (the mean of the 11).
"""

from __future__ import annotations

import argparse
import csv
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
POLICIES = ("primitive_safe_ppo", "safe_ppo")
#: per policy and property, upper - lower (%) after 60 s on one core (nnverify.check_file, 2026-12-23)
GAPS_60S = {
    "primitive_safe_ppo": dict(T1L=.187, T1R=.121, T2L=.019, T3L=.127, T3R=.100, T4L=.177, T4R=.610, T5L=.559,
                               T5R=2.077, T6L=.099, T6R=.004),
    "safe_ppo": dict(T1L=.119, T1R=.245, T2L=.005, T3L=.099, T3R=.118, T4L=.116, T4R=.834, T5L=.150, T5R=1.049,
                     T6L=.096, T6R=.047),
}


def budgets(name: str, total: float, least: float = 60.0) -> dict:
    """Seconds per property: ``total`` shared as ``gap^0.7``, at least ``least`` each."""
    weight = {p: g ** 0.7 for p, g in GAPS_60S[name].items()}
    scale = total / sum(weight.values())
    return {p: max(least, w * scale) for p, w in weight.items()}


def _one(job):
    name, total, results = job
    import nnverify

    net = nnverify.load_model(results / "policies" / f"{name}.onnx")
    seconds = budgets(name, total)
    rows = []
    for prop in nnverify.load_properties(results / "properties.yaml", net):
        opts = nnverify.VerifyOptions(timeout=seconds[prop.name], jobs=1, split="smear")  # as longer.csv was made
        r = nnverify.verify(net, prop, opts)
        v = r.violation_rate
        rows.append({"policy": name, "property": prop.name, "budget_s": round(seconds[prop.name]), "boxes": r.boxes,
                     "lower": v.lower, "upper": v.upper, "estimate": v.estimate})
        print(f"  {name} {prop.name}: {100 * v.lower:.3f}-{100 * v.upper:.3f} % ({r.boxes} boxes)", flush=True)
    n = len(rows)
    rows.append({"policy": name, "property": "overall", "budget_s": round(sum(seconds.values())),
                 "boxes": sum(r["boxes"] for r in rows), "lower": sum(r["lower"] for r in rows) / n,
                 "upper": sum(r["upper"] for r in rows) / n, "estimate": sum(r["estimate"] for r in rows) / n})
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m examples.retraction.longer", description=__doc__.split("\n\n")[0])
    p.add_argument("--total", type=float, default=3000.0, help="seconds per policy (default 3000)")
    p.add_argument("--results", type=Path, default=HERE / "results", help="the study's results folder")
    p.add_argument("--out", type=Path, default=None, help="where longer.csv goes (default: --results)")
    a = p.parse_args(argv)
    out = a.out or a.results
    out.mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(len(POLICIES)) as pool:
        rows = [r for part in pool.map(_one, [(name, a.total, a.results) for name in POLICIES]) for r in part]
    with open(out / "longer.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    for r in rows:
        if r["property"] == "overall":
            print(f"{r['policy']} overall {100 * r['lower']:.3f}-{100 * r['upper']:.3f} %")


if __name__ == "__main__":
    main()
