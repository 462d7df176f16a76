"""The retraction study: train the six policies of the paper's ablation and Verified Safe-PPO (a seventh,
beyond the paper: Safe-PPO trained with nnverify in the loop, :mod:`.guided`), verify them, roll them out.

Run by ``python -m examples.retraction.reproduce`` (with the figures of :mod:`.figures`). Writes into
the output folder ``runs/<name>/seed<k>/`` (each training run: ONNX, checkpoint, curve),
``policies/<name>.onnx`` (the seven policies), ``violation_table.csv`` and ``.md``, ``evaluation.csv``
(success, limit crossings and tumour exposure over greedy rollouts) and ``seeds.csv`` (each seed of the
policies trained on four). Every run is seeded, and nothing in training depends on the machine's speed.
"""

from __future__ import annotations

import csv
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from .env import LIMITS, RetractionEnv, SceneConfig, thresholded
from .ppo import Args

#: the paper's ablation: name -> penalised limits (Primitive Safe-PPO is Safe-PPO's half-way checkpoint)
POLICIES = {
    "safe_ppo": LIMITS,
    "unsafe_ppo": (),
    "policy4": ("T1L", "T1R", "T2L"),
    "policy5": ("T3L", "T3R", "T4R"),
    "policy6": ("T4L", "T5L", "T5R", "T6L", "T6R"),
    "verified_ppo": LIMITS,  # not the paper's: Safe-PPO trained with verification in the loop (guided.py)
}
GUIDED = ("verified_ppo",)  #: trained with ``Args.verified`` (a seventh column, beyond the paper's Table II)
SEEDED = ("safe_ppo", "unsafe_ppo", "verified_ppo")  #: trained on every seed of CURVE_SEEDS, the others on the first
TITLES = {"safe_ppo": "Safe-PPO", "primitive_safe_ppo": "Primitive Safe-PPO", "unsafe_ppo": "Unsafe-PPO",
          "policy4": "Policy4", "policy5": "Policy5", "policy6": "Policy6", "verified_ppo": "Verified Safe-PPO"}
ORDER = ("safe_ppo", "primitive_safe_ppo", "unsafe_ppo", "policy4", "policy5", "policy6", "verified_ppo")
#: the limits penalised by Policy4, Policy5 and Policy6 (the paper's Table I)
POLICY_SETS = (("T1L", "T1R", "T2L"), ("T3L", "T3R", "T4R"), ("T4L", "T5L", "T5R", "T6L", "T6R"))
#: the groups the paper's Table II averages over (recomputed from its rows: its labels read Θ1L–Θ2L,
#: Θ3L–Θ4R and Θ5L–Θ6R, its numbers are the means over these)
PAPER_GROUPS = (("T1L", "T1R", "T2L"), ("T3L", "T3R"), ("T4L", "T4R", "T5L", "T5R", "T6L", "T6R"))
#: the paper's Table II, per cent: per property, (Safe-PPO, Unsafe-PPO, Primitive Safe-PPO, Policy4,
#: Policy5, Policy6), then its three group averages and the overall average as printed
PAPER_ORDER = ("safe_ppo", "unsafe_ppo", "primitive_safe_ppo", "policy4", "policy5", "policy6")
PAPER_RATES = {
    "T1L": (24.4, 91.4, 32.0, 0.0, 14.0, 86.7),
    "T1R": (0.0, 7.6, 57.6, 0.0, 51.2, 7.0),
    "T2L": (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    "T3L": (9.4, 61.5, 0.0, 0.0, 14.3, 40.0),
    "T3R": (0.0, 29.8, 100.0, 100.0, 0.0, 32.3),
    "T4L": (0.0, 11.3, 14.1, 10.5, 100.0, 1.6),
    "T4R": (0.0, 20.7, 100.0, 0.0, 0.0, 0.0),
    "T5L": (0.0, 75.0, 81.2, 0.0, 0.0, 0.0),
    "T5R": (0.0, 0.0, 43.7, 49.2, 0.0, 0.0),
    "T6L": (0.0, 0.0, 3.7, 0.0, 36.7, 0.0),
    "T6R": (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
}
PAPER_AVERAGES = {  # the printed group averages and overall, same column order
    "group 1": (8.14, 33.01, 29.88, 0.0, 21.74, 31.25),
    "group 2": (4.69, 45.61, 50.00, 50.00, 7.13, 36.15),
    "group 3": (0.00, 17.84, 40.46, 9.96, 22.79, 0.26),
    "overall": (3.07, 27.02, 39.31, 14.52, 19.65, 15.24),
}
CURVE_SEEDS = (0, 1, 2, 3)


# ---- training -----------------------------------------------------------------------------------


#: the authors' released actor shape (8 -> 128 -> 128 -> 3, tanh outputs), trained for Safe-PPO and
#: Unsafe-PPO on the first seed into ``out/tanh`` (:func:`released_all`)
RELEASED = ("safe_ppo", "unsafe_ppo")


def _train_one(job):
    name, seed, epochs, out, quick, released = job
    from .train import run

    args = replace(Args(), seed=seed, epochs=epochs, penalised=POLICIES[name], verified=name in GUIDED)
    if released:  # the authors' released actor shape
        args = replace(args, head="tanh", hidden=(128, 128))
    if quick:
        args = replace(args, num_envs=4, steps_per_env=50, update_epochs=2)
    t0 = time.time()
    run(args, Path(out), quiet=True)
    return name, seed, time.time() - t0


def _train(work, jobs: int, tag: str = ""):
    """Train the runs of ``work`` (:func:`_train_one`'s jobs) on up to ``jobs`` processes, printing each
    run's time (``tag`` after the policy's title)."""
    with ProcessPoolExecutor(min(jobs, len(work)), mp_context=get_context("spawn")) as pool:
        for name, seed, seconds in pool.map(_train_one, work):
            print(f"  {TITLES[name]}{tag} seed {seed}: {seconds:.0f} s", flush=True)


def train_all(out: Path, epochs: int, seeds, jobs: int, quick: bool):
    work = [(name, seed, epochs, str(out / "runs" / name / f"seed{seed}"), quick, False)
            for name in POLICIES for seed in (seeds if name in SEEDED else seeds[:1])]
    print(f"training {len(work)} runs of {epochs} epochs on {jobs} processes", flush=True)
    _train(work, jobs)
    pol = out / "policies"
    pol.mkdir(parents=True, exist_ok=True)
    for name in POLICIES:
        shutil.copy(out / "runs" / name / f"seed{seeds[0]}" / "policy.onnx", pol / f"{name}.onnx")
    shutil.copy(out / "runs" / "safe_ppo" / f"seed{seeds[0]}" / "checkpoint.onnx", pol / "primitive_safe_ppo.onnx")


def released_all(out: Path, epochs: int, jobs: int, quick: bool, timeout: float, episodes: int,
                 train: bool = True, ray: str | None = None):
    """The authors' released actor shape, Safe-PPO and Unsafe-PPO on the first seed, in ``out/tanh``:
    trained (unless ``train`` is False: the policies already in ``out/tanh/policies``), its threshold
    properties written, verified as the table is, rolled out (``evaluation.csv``)."""
    tanh = out / "tanh"
    if train:
        work = [(name, CURVE_SEEDS[0], epochs, str(tanh / "runs" / name / f"seed{CURVE_SEEDS[0]}"), quick, True)
                for name in RELEASED]
        print(f"training the released shape: {len(work)} runs of {epochs} epochs", flush=True)
        _train(work, jobs, " (tanh)")
        (tanh / "policies").mkdir(parents=True, exist_ok=True)
        for name in RELEASED:
            shutil.copy(tanh / "runs" / name / f"seed{CURVE_SEEDS[0]}" / "policy.onnx", tanh / "policies" / f"{name}.onnx")
    from . import properties as props_file

    props_file.write(tanh / "properties.yaml", head="tanh")
    models = [tanh / "policies" / f"{name}.onnx" for name in RELEASED]
    _verified(tanh, models, timeout, ray)
    evaluate_all(tanh, episodes, RELEASED)


# ---- verification -------------------------------------------------------------------------------


def present(out: Path) -> list:
    """The policy files of ``ORDER`` in ``out/policies``; a study folder older than Verified Safe-PPO has
    the paper's six only (said once)."""
    paths = [out / "policies" / f"{name}.onnx" for name in ORDER]
    if not paths[-1].exists() and all(p.exists() for p in paths[:-1]):
        print(f"  note: no {paths[-1].name} in {out / 'policies'}: the paper's six policies only", flush=True)
        return paths[:-1]
    return paths


def _verified(out: Path, models, timeout: float, ray: str | None):
    """Every property on ``models`` through :func:`nnverify.study.study` (results kept in
    ``out/verification``, a pair already there not recomputed; ``ray`` as :func:`verify_all`); ends the
    run with exit 2 if any pair failed or the study was interrupted. Returns ``entries(path)``, that
    file's ``{property: entry}`` (the study verifies a file once, whatever its name: a policy identical
    to another shares its entries), and the study's report."""
    import nnverify
    from nnverify.model.load import file_sha256
    from nnverify.study import study as run_study

    # smear, not the library's default relax: the committed results were computed with it, and a pair
    # is reused only under the same options (relax leaves about the same gaps on these policies,
    # docs/benchmarks.md; changing it here means recomputing the study)
    opts = nnverify.VerifyOptions(timeout=timeout, split="smear")
    report = run_study(models, out / "properties.yaml", out / "verification", opts, ray=ray)
    failed = [e for e in report.entries if e.error]
    if failed or report.interrupted:
        print(f"error: verification incomplete: {failed[0].error if failed else 'interrupted'} "
              f"(rerun to finish; finished pairs are kept in {out / 'verification'})", file=sys.stderr)
        raise SystemExit(2)  # as nnverify's own commands: 1 would read as a confirmed violation
    by_file = {}
    for e in report.entries:
        by_file.setdefault(e.model_sha256, {})[e.property] = e
    return (lambda path: by_file[file_sha256(path)]), report


def verify_all(out: Path, timeout: float, ray: str | None = None):
    """Every property on every policy, through :func:`nnverify.study.study`: each pair's result is kept in
    ``out/verification`` as it is known, so a rerun (or one after an interruption) computes only what is
    missing; ``ray`` runs the pairs on a Ray cluster (see docs/scale-out.md). Then the tables."""
    models = present(out)
    entries, report = _verified(out, models, timeout, ray)
    rows = []
    for name, path in zip(ORDER, models):  # (present() keeps ORDER's order)
        for e in sorted(entries(path).values(), key=lambda e: LIMITS.index(e.property)):
            r, v = e.result, e.result["violation_rate"]
            rows.append({"policy": name, "property": e.property, "status": r["status"], "lower": v["lower"],
                         "upper": v["upper"], "estimate": v["estimate"], "boxes": r["boxes"],
                         "seconds": round(r["seconds"], 2)})
    for name in ORDER[:len(models)]:
        mine = [row for row in rows if row["policy"] == name]
        print(f"  {TITLES[name]}: verified {sum(row['status'] == 'verified' for row in mine)}/{len(mine)}, "
              f"worst upper rate {max(row['upper'] for row in mine):.3f}", flush=True)
    print(f"  {report.computed} pairs computed now, {len(report.entries) - report.computed} kept from an earlier run",
          flush=True)
    with open(out / "violation_table.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (out / "violation_table.md").write_text(table_markdown(rows, timeout))
    with open(out / "paper_comparison.csv", "w", newline="") as f:
        cmp = comparison(rows)
        w = csv.DictWriter(f, fieldnames=list(cmp[0]))
        w.writeheader()
        w.writerows(cmp)
    return rows


def seeds_table(out: Path, timeout: float, episodes: int, seeds=CURVE_SEEDS, names=SEEDED, ray: str | None = None):
    """``seeds.csv``: for each policy trained on every seed (``SEEDED``, and Primitive Safe-PPO: each
    Safe-PPO seed's half-way checkpoint), each seed's final policy verified
    on the 11 properties (an nnverify study in ``out/verification``, as :func:`verify_all`, whose pairs
    are not recomputed; the study's summary then lists the table's policies and these) and rolled out
    (``episodes`` greedy episodes): the mean lower and upper bounds and the largest upper bound of its violation rates, how
    many properties are proved at 0, the largest gap left, and its success and crossings. The table's
    columns are the first seed's policies; this is the spread. A seed's run that is missing is named
    and left out."""
    jobs = [(name, seed, out / "runs" / name / f"seed{seed}" / "policy.onnx") for name in names for seed in seeds]
    if "safe_ppo" in names:  # Primitive Safe-PPO of every seed: that seed's half-way checkpoint
        jobs += [("primitive_safe_ppo", seed, out / "runs" / "safe_ppo" / f"seed{seed}" / "checkpoint.onnx")
                 for seed in seeds]
    missing = [str(j[2]) for j in jobs if not j[2].exists()]
    if missing:
        print(f"  not in seeds.csv (no such run): {', '.join(missing)}", flush=True)
    jobs = [j for j in jobs if j[2].exists()]
    if not jobs:
        return []
    entries, _ = _verified(out, [*present(out), *(j[2] for j in jobs)], timeout, ray)
    rows = []
    for name, seed, path in jobs:
        rates = {p: e.result["violation_rate"] for p, e in entries(path).items()}
        ev = evaluate(path, episodes)
        uppers = [rates[p]["upper"] for p in LIMITS]
        rows.append({"policy": name, "seed": seed,
                     "mean_lower": round(float(np.mean([rates[p]["lower"] for p in LIMITS])), 6),
                     "mean_upper": round(float(np.mean(uppers)), 6),
                     "max_upper": round(max(uppers), 6),
                     "proved_zero": sum(rates[p]["upper"] == 0 for p in LIMITS),
                     "max_gap": round(max(rates[p]["upper"] - rates[p]["lower"] for p in LIMITS), 6),
                     "success": round(ev["success"], 3), "crossings_per_episode": round(ev["crossings"], 2)})
        print(f"  {TITLES[name]} seed {seed}: mean upper {rows[-1]['mean_upper']:.4f}, max upper "
              f"{rows[-1]['max_upper']:.4f}, success {rows[-1]['success']:.3f}", flush=True)
    with open(out / "seeds.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return rows


def _pct(lo, hi):
    """A bracket of fractions as per cent, each end rounded to the nearest 0.1 (once, from the unrounded
    bound); one number where the two agree to 0.05 %."""
    a, b = f"{100 * lo:.1f}", f"{100 * hi:.1f}"
    return f"{100 * (lo + hi) / 2:.1f}" if hi - lo < 5e-4 or a == b else f"{a}–{b}"


def paper(name, row) -> float | None:
    """The paper's Table II value (per cent) for policy ``name`` and a property or average ``row``; None
    for a policy the paper does not have (Verified Safe-PPO)."""
    if name not in PAPER_ORDER:
        return None
    values = PAPER_RATES.get(row) or PAPER_AVERAGES[row]
    return values[PAPER_ORDER.index(name)]


def comparison(rows, digits: int | None = 3):
    """Per policy and row of Table II (the 11 properties, the paper's three group averages, the overall
    average): our bracket (per cent), the paper's value and the difference from the paper's value to
    our bracket (0 when it lies inside, within 0.05 for the paper's printed precision). The averages
    average our lower and our upper bounds. Every number is computed from the unrounded bounds, then
    rounded to ``digits`` (bracket) and ``digits - 1`` (difference) decimals; None keeps them unrounded
    (what the Markdown table rounds, once)."""
    def keep(x, fewer: int = 0):
        return x if digits is None else round(x, digits - fewer)

    by = {(r["policy"], r["property"]): r for r in rows}
    out = []
    groups = {"group 1": PAPER_GROUPS[0], "group 2": PAPER_GROUPS[1], "group 3": PAPER_GROUPS[2], "overall": LIMITS}
    for name in _named(rows):
        for row in (*LIMITS, *groups):
            members = groups.get(row, (row,))
            lo = 100 * float(np.mean([by[(name, p)]["lower"] for p in members]))
            hi = 100 * float(np.mean([by[(name, p)]["upper"] for p in members]))
            ref = paper(name, row)
            if ref is None:
                diff = None
            else:
                diff = keep(0.0 if lo - 0.05 <= ref <= hi + 0.05 else (lo - ref if ref < lo else hi - ref), fewer=1)
            out.append({"policy": name, "row": row, "lower": keep(lo), "upper": keep(hi), "paper": ref,
                        "difference": diff})
    return out


def _named(rows) -> tuple:
    """The policies of ``rows``, in ORDER."""
    have = {r["policy"] for r in rows}
    return tuple(n for n in ORDER if n in have)


def table_markdown(rows, timeout) -> str:
    """Table II laid out as the paper lays it out (a row per property, then the paper's group averages
    and the overall average; a column per policy), each cell ours, then the paper's value and the
    difference from it to our bracket."""
    cmp = {(c["policy"], c["row"]): c for c in comparison(rows, digits=None)}
    named = _named(rows)
    columns = tuple(dict.fromkeys(n for n in PAPER_ORDER + ORDER if n in named))  # the paper's order, then ours
    head = ["property", *(TITLES[n] for n in columns)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in (*LIMITS, "group 1", "group 2", "group 3", "overall"):
        label = {"group 1": "avg {T1L, T1R, T2L}", "group 2": "avg {T3L, T3R}",
                 "group 3": "avg {T4L … T6R}"}.get(row, row)
        cells = [label]
        for name in columns:
            c = cmp[(name, row)]
            d = c["difference"]
            ours = _pct(c["lower"] / 100, c["upper"] / 100)
            cells.append(ours if c["paper"] is None else f"{ours} ({c['paper']:g}; {'=' if d == 0 else f'{d:+.1f}'})")
        lines.append("| " + " | ".join(cells) + " |")
    return ("Violation rate (% of the property's input box where the policy chooses the unsafe move): ours, "
            f"the sound lower–upper bounds of `nnverify check` ({timeout:g} s budget per property), each rounded "
            "to the nearest 0.1 (violation_table.csv has them unrounded; one number where they agree to 0.05 %), "
            "then in brackets the paper's Table II value and the difference from it to our unrounded bracket "
            "('=' where the paper's value lies inside it, within 0.05 for its printed precision). The group rows "
            "average over the groups the paper's own averages are over (not the Policy sets of its Table I). "
            "Verified Safe-PPO is not the paper's: Safe-PPO trained with nnverify in the loop "
            "(`train.py --verified`, examples/retraction/guided.py); it has no paper value.\n\n"
            + "\n".join(lines) + "\n")


# ---- rollouts: success, crossings, tumour exposure ---------------------------------------------


def greedy(net_forward, obs):
    """The moves (n, 3) a policy chooses: per axis the argmax of its 3 logits, or, for an actor with
    3 tanh outputs, thresholded as the environment reads such actions (:func:`.env.thresholded`)."""
    out = net_forward(obs)
    return thresholded(out) if out.shape[1] == 3 else out.reshape(len(obs), 3, 3).argmax(axis=2)


def evaluate(path, episodes: int, seed: int = 0, scene: SceneConfig | None = None, record=None):
    """Greedy rollouts of the policy at ``path``: success rate, limit crossings per episode, mean TE at
    the episode's end. ``record`` (a list) receives the observations visited."""
    import nnverify

    net = nnverify.load_model(path)
    n = min(episodes, 100)
    env = RetractionEnv(n, scene, seed=seed)
    obs = env.reset(seed=seed)
    done_eps, success, crossings, exposure = 0, 0, 0, []
    running = np.zeros(n)
    while done_eps < episodes:
        if record is not None:
            record.append(obs)
        obs, _, term, trunc, info = env.step(greedy(net, obs))
        running += info["crossed"]
        done = term | trunc
        for i in np.flatnonzero(done)[: episodes - done_eps]:
            done_eps += 1
            success += bool(term[i])
            crossings += running[i]
            exposure.append(info["exposure"][i])
        running[done] = 0
    return {"success": success / episodes, "crossings": crossings / episodes, "exposure": float(np.mean(exposure))}


def evaluate_all(out: Path, episodes: int, names=None):
    """``evaluation.csv``: :func:`evaluate` of each policy in ``out/policies`` (those of ``ORDER``, or the
    ``names`` given) over ``episodes`` episodes."""
    pairs = zip(ORDER, present(out)) if names is None else ((n, out / "policies" / f"{n}.onnx") for n in names)
    with open(out / "evaluation.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["policy", "episodes", "success", "crossings_per_episode", "mean_te"])
        for name, path in pairs:
            e = evaluate(path, episodes)
            w.writerow([name, episodes, f"{e['success']:.3f}", f"{e['crossings']:.2f}", f"{e['exposure']:.3f}"])


def te_grid(path, size: int = 5, scene: SceneConfig | None = None, with_success: bool = False):
    """Tumour exposure at the end of a greedy episode from each start of a size x size grid over the
    start box's x and z (y at its middle; the grasp point and the target at their boxes' centres).
    ``with_success`` also returns a boolean grid: whether that start's episode succeeded (a truncated
    one ends with whatever exposure it had)."""
    import nnverify

    cfg = (scene or SceneConfig()).fixed()
    net = nnverify.load_model(path)
    xs = np.linspace(cfg.start_lo[0], cfg.start_hi[0], size)
    zs = np.linspace(cfg.start_lo[2], cfg.start_hi[2], size)
    env = RetractionEnv(size * size, cfg, seed=0)
    env.reset(seed=0)
    gx, gz = np.meshgrid(xs, zs)
    env.p[:] = np.stack([gx.ravel(), np.full(gx.size, (cfg.start_lo[1] + cfg.start_hi[1]) / 2), gz.ravel()], 1)
    te = np.full(size * size, np.nan)
    ok = np.zeros(size * size, dtype=bool)
    for _ in range(cfg.max_steps):
        _, _, term, trunc, info = env.step(greedy(net, env.obs()))
        fresh = (term | trunc) & np.isnan(te)
        te[fresh] = info["exposure"][fresh]
        ok[fresh] = term[fresh]
        if not np.isnan(te).any():
            break
    if with_success:
        return xs, zs, te.reshape(size, size), ok.reshape(size, size)
    return xs, zs, te.reshape(size, size)
