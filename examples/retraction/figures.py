"""The retraction study's figures, drawn from what :mod:`.study` wrote into the output folder.

Run by ``python -m examples.retraction.reproduce``: ``learning_curves.png`` (return and limit crossings
over training, from ``runs/``: mean, ± one s.d. and min–max over the seeds, and whether Safe-PPO crosses
Unsafe-PPO), ``te_heatmap.png`` (tumour exposure from a grid of starts, failed episodes hatched, over the
workspace outline and the fat's attachment) and ``violation_map.png`` (nnverify's violation map of
Safe-PPO on T1L beside the visited states that lie in the property's box).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from . import properties as props_file
from .env import SceneConfig
from .study import TITLES, evaluate, te_grid


def _smooth(y, k):
    y = np.asarray(y, dtype=float)
    ok = ~np.isnan(y)
    y = np.interp(np.arange(len(y)), np.flatnonzero(ok), y[ok]) if ok.any() else y
    k = max(1, min(k, len(y)))
    return np.convolve(y, np.ones(k) / k, mode="valid")


SMOOTH = 25  #: epochs of the learning curves' moving average (the paper's Fig. 3)


def _curves(out: Path, name: str, seeds, key: str, k: int = SMOOTH):
    """(epochs, runs): the centred epoch of each smoothed point and one row per seed."""
    runs = []
    for s in seeds:
        with open(out / "runs" / name / f"seed{s}" / "curve.csv") as f:
            runs.append(_smooth([float(r[key]) for r in csv.DictReader(f)], k))
    n = min(len(r) for r in runs)
    k = max(1, min(k, n + k - 1))
    return np.arange(n) + 1 + (k - 1) / 2, np.array([r[:n] for r in runs])


def crossover(out: Path, seeds, k: int = SMOOTH):
    """Where Safe-PPO's mean smoothed return (over ``seeds``) first rises above Unsafe-PPO's, and how the
    two compare afterwards: ``first`` (centred epoch, None if never), ``after_mean`` (mean of Safe minus
    Unsafe from there on), ``after_above`` (share of those epochs with Safe above), ``at_400`` (the
    difference at epoch 400, where the paper's Fig. 3 has Safe-PPO overtake), ``spread`` (the mean seed
    standard deviation of the two curves from ``first`` on)."""
    ep, safe = _curves(out, "safe_ppo", seeds, "charts/return", k)
    _, unsafe = _curves(out, "unsafe_ppo", seeds, "charts/return", k)
    d = safe.mean(0) - unsafe.mean(0)
    res = {"first": None, "after_mean": float("nan"), "after_above": float("nan"), "spread": float("nan"),
           "at_400": float(d[np.argmin(np.abs(ep - 400))]) if len(d) else float("nan")}
    above = np.flatnonzero(d > 0)
    if len(above):
        i = above[0]
        res.update(first=float(ep[i]), after_mean=float(d[i:].mean()), after_above=float((d[i:] > 0).mean()),
                   spread=float((safe[:, i:].std(0).mean() + unsafe[:, i:].std(0).mean()) / 2))
    return res


def crossover_sentence(c) -> str:
    """:func:`crossover` in words, as the figure's title states it."""
    at400 = "" if np.isnan(c["at_400"]) else f"at epoch 400 Safe is {c['at_400']:+.1f} against Unsafe"
    if c["first"] is None:
        return f"Safe-PPO's mean return never rises above Unsafe-PPO's ({at400})"
    settled = c["after_above"] > 0.9
    return (f"Safe-PPO's mean return first rises above Unsafe-PPO's at epoch {c['first']:.0f} ({at400}); "
            + ("it stays above" if settled else
               f"afterwards the two run level (Safe {c['after_mean']:+.1f} on average, above in "
               f"{100 * c['after_above']:.0f} % of epochs; seed s.d. {c['spread']:.1f}): no lasting crossing"))


def figure_curves(out: Path, seeds, plt):
    """Return and limit crossings over training: mean over ``seeds`` (line), ± one standard deviation
    (dark band) and min–max (light band), each run smoothed over :data:`SMOOTH` epochs; the title says
    whether and where Safe-PPO crosses Unsafe-PPO (:func:`crossover`). Returns the crossover."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4))
    for name, colour in (("safe_ppo", "tab:green"), ("unsafe_ppo", "tab:red")):
        for ax, key, label in ((axes[0], "charts/return", "episode return"),
                               (axes[1], "charts/crossings", "limit crossings per episode")):
            x, y = _curves(out, name, seeds, key)
            m, sd = y.mean(0), y.std(0)
            ax.plot(x, m, color=colour, label=f"{TITLES[name]} (mean)")
            ax.fill_between(x, m - sd, m + sd, color=colour, alpha=0.3, lw=0, label="± 1 s.d.")
            ax.fill_between(x, y.min(0), y.max(0), color=colour, alpha=0.12, lw=0, label="min–max")
            ax.set_xlabel(f"epoch (2000 steps), smoothed over {SMOOTH}")
            ax.set_ylabel(label)
    c = crossover(out, seeds)
    for ax in axes:
        ax.axvline(400, color="grey", ls=":", lw=1, label="epoch 400 (the paper's crossing)")
        if c["first"] is not None:
            ax.axvline(c["first"], color="k", ls="--", lw=0.8, label=f"Safe first above: epoch {c['first']:.0f}")
    axes[0].legend(fontsize="x-small", loc="lower right", ncol=2)
    fig.suptitle(f"PPO on the retraction scene, {len(seeds)} seeds. {crossover_sentence(c)}", fontsize="medium",
                 wrap=True)
    fig.tight_layout()
    fig.savefig(out / "learning_curves.png", dpi=120)
    plt.close(fig)
    return c


def figure_te(out: Path, plt, scene=None):
    """Tumour exposure from a 5 x 5 grid of starts (top view, x-z): each cell the TE at the end of a
    greedy episode, failed episodes (truncated without success) hatched grey instead of coloured; the
    title's mean is over the successful starts only. Drawn over the scene's top view as the paper's
    Fig. 4 is: the approach workspace's outline (our workspace is a box, the paper's a cylinder), the
    retract workspace, the spine's edge and the fat's attachment (the flap's hinge). Returns
    ``{policy: (mean TE over successes, successes, starts)}``."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle

    cfg = scene or SceneConfig()
    a, r = cfg.approach, cfg.retract
    hinge_x = cfg.p_tumour[0] - cfg.flap_size / 2
    hinge_z = (cfg.p_tumour[2] - cfg.flap_size / 2, cfg.p_tumour[2] + cfg.flap_size / 2)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.3), layout="constrained")
    means = {}
    for ax, name in zip(axes, ("unsafe_ppo", "safe_ppo")):  # (a) Unsafe-PPO, (b) Safe-PPO, as the paper
        xs, zs, te, ok = te_grid(out / "policies" / f"{name}.onnx", scene=scene, with_success=True)
        hx, hz = (xs[1] - xs[0]) / 2, (zs[1] - zs[0]) / 2
        im = ax.imshow(np.where(ok, te, np.nan), origin="lower", vmin=0, vmax=1, cmap="viridis",
                       extent=(xs[0] - hx, xs[-1] + hx, zs[0] - hz, zs[-1] + hz), aspect="equal")
        for i, z in enumerate(zs):
            for j, x in enumerate(xs):
                if ok[i, j]:
                    ax.text(x, z, f"{te[i, j]:.2f}", ha="center", va="center", fontsize=7, color="w")
                else:
                    ax.add_patch(Rectangle((x - hx, z - hz), 2 * hx, 2 * hz, fc="0.85", ec="k", hatch="xx", lw=0.5))
                    ax.text(x, z, "failed", ha="center", va="center", fontsize=7, color="k",
                            bbox={"fc": "w", "ec": "none", "pad": 1})
        ax.add_patch(Rectangle((a["T1L"], a["T3L"]), a["T1R"] - a["T1L"], a["T3R"] - a["T3L"], fill=False,
                               ec="tab:cyan", lw=2))
        ax.add_patch(Rectangle((r["T4L"], r["T6L"]), r["T4R"] - r["T4L"], r["T6R"] - r["T6L"], fill=False,
                               ec="tab:cyan", lw=1.2, ls="--"))
        ax.axvline(cfg.spine_x, color="0.4", lw=1.5)
        ax.plot([hinge_x, hinge_x], hinge_z, color="hotpink", lw=5, dashes=(1.5, 0.6))
        ax.plot(*np.array(cfg.p_tumour)[[0, 2]], marker="o", ms=5, color="hotpink", mec="k")
        ax.set_xlim(min(cfg.reach_lo[0], hinge_x - 3), a["T1R"] + 5)
        ax.set_ylim(a["T3L"] - 5, a["T3R"] + 5)
        mean = float(te[ok].mean()) if ok.any() else float("nan")
        means[name] = (mean, int(ok.sum()), ok.size)
        ax.set_title(f"{TITLES[name]}: mean TE {mean:.2f}\n(over the {ok.sum()} of {ok.size} starts that succeed)",
                     fontsize="medium")
        ax.set_xlabel("start x (mm)")
        ax.set_ylabel("start z (mm)")
    handles = [Patch(fc="0.85", ec="k", hatch="xx", label="failed episode (no success; TE not counted)"),
               Line2D([], [], color="tab:cyan", lw=2, label="approach workspace (Θ1L–Θ3R)"),
               Line2D([], [], color="tab:cyan", lw=1.2, ls="--", label="retract workspace (Θ4L–Θ6R)"),
               Line2D([], [], color="0.4", lw=1.5, label="spine (x = %g mm)" % cfg.spine_x),
               Line2D([], [], color="hotpink", lw=5, dashes=(1.5, 0.6), label="fat attachment (the flap's hinge)"),
               Line2D([], [], color="hotpink", marker="o", mec="k", ls="", label="fat grasp point")]
    fig.colorbar(im, ax=axes, label="tumour exposure at the end", shrink=0.7)
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize="small")
    fig.suptitle(f"Tumour exposure from a 5 × 5 grid of starts (y = {(cfg.start_lo[1] + cfg.start_hi[1]) / 2:g} mm), "
                 "top view", fontsize="medium")
    fig.savefig(out / "te_heatmap.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    return means


def in_box(states, prop, tol: float = 1e-6):
    """Which rows of ``states`` lie in the property's input box (any of its boxes), to ``tol``."""
    inside = np.zeros(len(states), dtype=bool)
    for b in prop.domain:
        inside |= np.all((states >= b.lower - tol) & (states <= b.upper + tol), axis=1)
    return inside


def figure_map(out: Path, plt, episodes: int, timeout: float, prop_name: str = "T1L"):
    """The paper's Fig. 5 for ``prop_name`` on Safe-PPO: left, nnverify's violation map over the EE's y
    and the distance (the goal's coordinate along the limit's axis at its end beyond the limit, the
    other inputs at the box centre) with the visited states that lie in the property's box on top;
    right, the histogram of those in-box states over the same extent. The title says how many of the
    states visited in ``episodes`` greedy episodes lie in the box and in how many of them the policy
    takes the unsafe move. Returns the map and those counts."""
    import nnverify
    from nnverify.report.maps import UNKNOWN, VIOLATED, plot_map

    path = out / "policies" / "safe_ppo.onnx"
    net = nnverify.load_model(path)
    prop = next(p for p in nnverify.load_properties(out / "properties.yaml", net) if p.name == prop_name)
    names = props_file.INPUT_NAMES
    dims = (names.index("y"), names.index("distance"))
    # the goal's coordinate along the limit's axis at its end beyond the limit (the episodes where
    # the limit stands between the EE and its goal); the other inputs at the box centre
    cfg = SceneConfig()
    _, k, side, *_ = props_file.limit_box(cfg, prop_name, cfg.step)
    axis = "xyz"[k]
    g = names.index(f"goal_{axis}")
    b = prop.domain[0]
    fixed = {g: float(b.upper[g] if side else b.lower[g])}
    vmap = nnverify.violation_map(net, prop, dims, fixed=fixed, timeout=timeout)
    seen = []
    evaluate(path, episodes, seed=1, record=seen)
    seen = np.concatenate(seen)
    band = seen[in_box(seen, prop)]
    # whether the policy's output at each in-box state lies in the property's unsafe set (the forbidden move)
    unsafe = prop.violates(net(band)) if len(band) else np.zeros(0, dtype=bool)
    counts = {"visited": len(seen), "in_box": len(band), "unsafe_move": int(unsafe.sum()),
              "violated": vmap.area(VIOLATED), "unknown": vmap.area(UNKNOWN)}
    share = len(band) / max(len(seen), 1)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6))
    plot_map(vmap, axes[0], names=names,
             title=f"Safe-PPO, {prop_name}: violation map, {100 * counts['violated']:.1f} % violated, "
                   f"{100 * counts['unknown']:.1f} % unknown\n(goal_{axis} at its end beyond the limit, the other "
                   "inputs at the box centre)\nblack dots: the visited states that lie in the property's box")
    axes[0].title.set_fontsize("medium")
    (x0, x1), (y0, y1) = vmap.extent
    if len(band):
        axes[0].scatter(band[:, dims[0]], band[:, dims[1]], s=4, c="k")
        *_, im = axes[1].hist2d(band[:, dims[0]], band[:, dims[1]], bins=30, range=((x0, x1), (y0, y1)),
                                cmap="Greys", cmin=1)
        fig.colorbar(im, ax=axes[1], label="visited states per bin")
    axes[1].set_xlim(x0, x1)
    axes[1].set_ylim(y0, y1)
    axes[1].set_xlabel("y (scaled)")
    axes[1].set_ylabel("distance (scaled)")
    axes[1].set_title(f"visited states in {prop_name}'s box: {len(band)} ({100 * share:.2f} %)\n"
                      f"of {len(seen)} in {episodes} episodes; unsafe move taken in {counts['unsafe_move']}",
                      fontsize="medium")
    fig.tight_layout()
    fig.savefig(out / "violation_map.png", dpi=120)
    plt.close(fig)
    return vmap, counts


def draw_all(out: Path, seeds, episodes: int, timeout: float):
    """The three figures (the learning curves only where ``out/runs`` exists); ``episodes`` greedy
    episodes give the visited states of the violation map, ``timeout`` bounds the map's search. Returns
    what the titles state: the crossover, the TE means and the violation map's in-box counts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = {}
    if (out / "runs").exists():
        res["curves"] = figure_curves(out, seeds, plt)
    res["te"] = figure_te(out, plt)
    res["map"] = figure_map(out, plt, episodes, timeout)[1]
    return res
