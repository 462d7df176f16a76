"""The retraction study's figures, drawn from what :mod:`.study` wrote into the output folder.

Run by ``python -m examples.retraction.reproduce``: ``learning_curves.png`` (return and limit crossings
over training, from ``runs/``), ``te_heatmap.png`` (tumour exposure from a grid of starts) and
``violation_map.png`` (nnverify's violation map of Safe-PPO on T1L beside the states it visits).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from . import properties as props_file
from .study import TITLES, evaluate, te_grid


def _smooth(y, k):
    y = np.asarray(y, dtype=float)
    ok = ~np.isnan(y)
    y = np.interp(np.arange(len(y)), np.flatnonzero(ok), y[ok]) if ok.any() else y
    k = max(1, min(k, len(y)))
    return np.convolve(y, np.ones(k) / k, mode="valid")


def figure_curves(out: Path, seeds, plt):
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for name, colour in (("safe_ppo", "tab:green"), ("unsafe_ppo", "tab:red")):
        for ax, key, label in ((axes[0], "charts/return", "episode return"),
                               (axes[1], "charts/crossings", "limit crossings per episode")):
            runs = []
            for s in seeds:
                with open(out / "runs" / name / f"seed{s}" / "curve.csv") as f:
                    runs.append(_smooth([float(r[key]) for r in csv.DictReader(f)], 25))
            n = min(len(r) for r in runs)
            y = np.array([r[:n] for r in runs])
            x = np.arange(n) + 1
            ax.plot(x, y.mean(0), color=colour, label=TITLES[name])
            ax.fill_between(x, y.min(0), y.max(0), color=colour, alpha=0.2)
            ax.set_xlabel("epoch (2000 steps), smoothed over 25")
            ax.set_ylabel(label)
    axes[0].legend()
    fig.suptitle(f"PPO on the retraction scene: mean and range over {len(seeds)} seeds")
    fig.tight_layout()
    fig.savefig(out / "learning_curves.png", dpi=120)
    plt.close(fig)


def figure_te(out: Path, plt, scene=None):
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    fig.subplots_adjust(wspace=0.35)
    for ax, name in zip(axes, ("safe_ppo", "unsafe_ppo")):
        xs, zs, te = te_grid(out / "policies" / f"{name}.onnx", scene=scene)
        hx, hz = (xs[1] - xs[0]) / 2, (zs[1] - zs[0]) / 2
        im = ax.imshow(te, origin="lower", vmin=0, vmax=1, cmap="viridis",
                       extent=(xs[0] - hx, xs[-1] + hx, zs[0] - hz, zs[-1] + hz), aspect="auto")
        for i, z in enumerate(zs):
            for j, x in enumerate(xs):
                ax.text(x, z, f"{te[i, j]:.2f}", ha="center", va="center", fontsize=7, color="w")
        ax.set_title(f"{TITLES[name]}: mean TE {np.nanmean(te):.2f}")
        ax.set_xlabel("start x (mm)")
        ax.set_ylabel("start z (mm)")
    fig.colorbar(im, ax=axes, label="tumour exposure at the end")
    fig.savefig(out / "te_heatmap.png", dpi=120, bbox_inches="tight")
    plt.close(fig)


def figure_map(out: Path, plt, episodes: int, timeout: float, prop_name: str = "T1L"):
    import nnverify
    from nnverify.report.maps import plot_map

    net = nnverify.load_model(out / "policies" / "safe_ppo.onnx")
    prop = next(p for p in nnverify.load_properties(out / "properties.yaml", net) if p.name == prop_name)
    dims = (props_file.INPUT_NAMES.index("y"), props_file.INPUT_NAMES.index("distance"))
    vmap = nnverify.violation_map(net, prop, dims, timeout=timeout)
    seen = []
    evaluate(out / "policies" / "safe_ppo.onnx", episodes, seed=1, record=seen)
    seen = np.concatenate(seen)
    seen = seen[seen[:, 0] < 0]  # the approach phase, where the property lives
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    plot_map(vmap, axes[0], names=props_file.INPUT_NAMES,
             title=f"Safe-PPO, {prop_name} (x at the limit band, others at the box centre)")
    axes[1].hist2d(seen[:, dims[0]], seen[:, dims[1]], bins=60, cmap="Greys", cmin=1)
    (x0, x1), (y0, y1) = vmap.extent
    axes[1].add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="tab:red", lw=1.5,
                                    label="the map's extent"))
    axes[1].set_xlabel("y (scaled)")
    axes[1].set_ylabel("distance (scaled)")
    axes[1].set_title(f"approach-phase states visited in {episodes} episodes")
    axes[1].legend(loc="upper right", fontsize="small")
    fig.tight_layout()
    fig.savefig(out / "violation_map.png", dpi=120)
    plt.close(fig)
    return vmap


def draw_all(out: Path, seeds, episodes: int, timeout: float):
    """The three figures (the learning curves only where ``out/runs`` exists); ``episodes`` greedy
    episodes give the visited states of the violation map, ``timeout`` bounds the map's search."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if (out / "runs").exists():
        figure_curves(out, seeds, plt)
    figure_te(out, plt)
    figure_map(out, plt, episodes, timeout)
