"""Reproduce the retraction study: train the six policies of the paper and a seventh, Verified Safe-PPO
(verification-guided training, beyond the paper), verify them, draw the figures.

    python -m examples.retraction.reproduce            # everything, into examples/retraction/results/
    python -m examples.retraction.reproduce --quick --out /tmp/study   # a seconds-long smoke run
    python -m examples.retraction.reproduce --skip-training            # re-verify the committed policies

Run it from the repository root. Writes into the output folder: ``policies/<name>.onnx`` (the seven
policies), ``runs/<name>/seed<k>/`` (each training run: ONNX, checkpoint, curve), ``properties.yaml``,
``verification/`` (each (policy, property) result as it is known, and its summary: a rerun verifies only
what is missing), ``violation_table.md`` and ``.csv``, ``evaluation.csv`` (success, limit crossings and
tumour exposure over rollouts), ``seeds.csv`` (each seed of the policies trained on four: rates and
success), ``learning_curves.png``, ``te_heatmap.png`` and ``violation_map.png``; and ``tanh/``, the same for
Safe-PPO and Unsafe-PPO of the authors' released actor shape (8 -> 128 -> 128 -> 3, tanh outputs; its
``policies/``, ``runs/``, ``properties.yaml``, ``verification/`` and ``evaluation.csv``). The study is in
:mod:`.study`, the figures in :mod:`.figures`. Every run is seeded, so the artifacts are reproducible.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from . import figures, study
from . import properties as props_file
from .ppo import Args

HERE = Path(__file__).resolve().parent


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m examples.retraction.reproduce", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=HERE / "results")
    p.add_argument("--quick", action="store_true", help="a seconds-long smoke run of the whole pipeline")
    p.add_argument("--skip-training", action="store_true", help="use the policies already in OUT/policies")
    p.add_argument("--epochs", type=int, default=None, help="epochs per policy (default 800; --quick 3)")
    p.add_argument("--timeout", type=float, default=None, help="seconds per property (default 20; --quick 0.2)")
    p.add_argument("--jobs", type=int, default=None, help="training processes (default: the CPU count)")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="verify the pairs on a Ray cluster: auto, ray://HOST:PORT or local (docs/scale-out.md)")
    a = p.parse_args(argv)

    quick = a.quick
    epochs = a.epochs or (3 if quick else Args.epochs)
    timeout = a.timeout or (0.2 if quick else 20.0)
    seeds = study.CURVE_SEEDS[:2] if quick else study.CURVE_SEEDS
    episodes = 20 if quick else 1000  # visited states for the violation map
    eval_episodes = 20 if quick else 500
    out = a.out
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    if not a.skip_training:
        study.train_all(out, epochs, seeds, a.jobs or os.cpu_count() or 1, quick)
    props_file.write(out / "properties.yaml")
    print("verifying", flush=True)
    study.verify_all(out, timeout, a.ray)
    print("evaluating and drawing", flush=True)
    study.evaluate_all(out, eval_episodes)
    print("every seed of Safe-PPO, Unsafe-PPO and Verified Safe-PPO", flush=True)
    study.seeds_table(out, timeout, eval_episodes, seeds, ray=a.ray)
    figures.draw_all(out, seeds, episodes, timeout)
    print("the authors' released actor shape (tanh outputs)", flush=True)
    study.released_all(out, epochs, a.jobs or os.cpu_count() or 1, quick, timeout, eval_episodes,
                       train=not a.skip_training, ray=a.ray)
    print(f"done in {time.time() - t0:.0f} s: {out}")


if __name__ == "__main__":
    main()
