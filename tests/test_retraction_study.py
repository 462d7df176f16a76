"""The retraction study end to end (``reproduce --quick``), its property file, and the committed results."""

import csv
from pathlib import Path

import numpy as np
import pytest

import nnverify
from examples.retraction import properties as props_file
from examples.retraction.env import LIMITS, RetractionEnv, SceneConfig, observe

ROOT = Path(__file__).resolve().parents[1]


def test_properties_are_written_from_the_workspace(tmp_path):
    path = props_file.write(tmp_path / "p.yaml")
    net = nnverify.Network((nnverify.model.network.Dense(np.zeros((9, 8)), np.arange(9.0)),))
    props = nnverify.load_properties(path, net)
    assert [p.name for p in props] == list(LIMITS)
    cfg = SceneConfig()
    # T1L: approach phase, x in the band of one step inside the lower x limit, outward move excluded
    t1l = props[0].domain[0]
    assert t1l.lower[0] == t1l.upper[0] == -1
    x_lo, x_hi = (t1l.lower[1], t1l.upper[1])
    band = observe(cfg, np.zeros(2), np.array([[cfg.approach["T1L"], 0, 0], [cfg.approach["T1L"] + cfg.step, 0, 0]]),
                   np.zeros((2, 3)))[:, 1]
    assert np.allclose([x_lo, x_hi], band, atol=1e-6)
    # T5R: retract phase, y at the upper band
    t5r = props[LIMITS.index("T5R")].domain[0]
    assert t5r.lower[0] == 1 and t5r.upper[2] == pytest.approx(
        observe(cfg, np.ones(1), np.array([[0, cfg.retract["T5R"], 0]]), np.zeros((1, 3)))[0, 2], abs=1e-6)
    # every state the scene produces in the band near a limit lies in that limit's box, exactly: the
    # observation as the policy reads it (float32), with no tolerance
    env = RetractionEnv(256, seed=0)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    inside = 0
    for _ in range(300):
        obs, *_ = env.step(rng.integers(0, 3, size=(256, 3)))
        for p in props:
            phase, _, _, (p_lo, p_hi), _, _ = props_file.limit_box(cfg, p.name, cfg.step)
            sel = (env.g == phase) & np.all(env.p >= p_lo, axis=1) & np.all(env.p <= p_hi, axis=1)
            if sel.any():
                inside += int(sel.sum())
                b = p.domain[0]
                assert np.all(obs[sel] >= b.lower) and np.all(obs[sel] <= b.upper), p.name
    assert inside > 0


def test_a_state_against_the_ribs_is_inside_the_approach_boxes(tmp_path):
    # the box bounds are written with 6 decimals, rounded outwards: y = 22 mm (the ribs) scales to
    # 0.6444444..., which a bound rounded to the nearest decimal (0.644444) would cut off
    path = props_file.write(tmp_path / "p.yaml")
    net = nnverify.Network((nnverify.model.network.Dense(np.zeros((9, 8)), np.arange(9.0)),))
    props = {p.name: p for p in nnverify.load_properties(path, net)}
    cfg = SceneConfig()
    x = cfg.approach["T1L"] + cfg.step / 2
    obs = observe(cfg, np.zeros(1), np.array([[x, cfg.ribs_y, 0.0]]), np.array([cfg.p_tumour]))[0]
    b = props["T1L"].domain[0]
    assert np.all(obs >= b.lower) and np.all(obs <= b.upper)
    assert 0 < b.upper[2] - float(obs[2]) < 2e-6  # outwards by no more than two units of the 6th decimal


def test_reproduce_quick_produces_every_file(tmp_path, capsys):
    pytest.importorskip("torch")
    pytest.importorskip("matplotlib")
    from examples.retraction import reproduce, study

    out = tmp_path / "study"
    reproduce.main(["--quick", "--out", str(out), "--jobs", "2"])
    for name in ("properties.yaml", "violation_table.md", "violation_table.csv", "paper_comparison.csv", "evaluation.csv",
                 "learning_curves.png", "te_heatmap.png", "violation_map.png", "seeds.csv"):
        assert (out / name).stat().st_size > 0, name
    for name in study.ORDER:
        assert (out / "policies" / f"{name}.onnx").exists()
    with open(out / "violation_table.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(study.ORDER) * 11
    assert all(0 <= float(r["lower"]) <= float(r["upper"]) <= 1 for r in rows)
    table = (out / "violation_table.md").read_text()
    assert "Safe-PPO" in table and "Primitive Safe-PPO" in table and "overall" in table
    assert "(24.4; " in table  # the paper's Safe-PPO T1L beside ours
    assert "| Verified Safe-PPO |" in table.splitlines()[2]  # the seventh column, which has no paper value
    with open(out / "paper_comparison.csv") as f:
        cmp = list(csv.DictReader(f))
    assert len(cmp) == len(study.ORDER) * (11 + 4)  # every entry of Table II, its group averages and the overall
    assert all(r["paper"] == "" for r in cmp if r["policy"] == "verified_ppo")
    with open(out / "seeds.csv") as f:
        seeds = list(csv.DictReader(f))
    # every seed of the policies trained on several, and each Safe-PPO seed's half-way checkpoint
    assert {(r["policy"], int(r["seed"])) for r in seeds} == {(n, k) for n in (*study.SEEDED, "primitive_safe_ppo")
                                                               for k in (0, 1)}
    # the verification is an nnverify study: its results are kept, and a rerun computes nothing again
    assert (out / "verification" / "summary.csv").stat().st_size > 0
    # the authors' released shape: its two policies, threshold properties, verification and rollouts
    tanh = out / "tanh"
    assert (tanh / "properties.yaml").read_text() == props_file.write(tmp_path / "t.yaml", head="tanh").read_text()
    with open(tanh / "verification" / "summary.csv") as f:
        assert len(list(csv.DictReader(f))) == len(study.RELEASED) * 11
    with open(tanh / "evaluation.csv") as f:
        assert [r["policy"] for r in csv.DictReader(f)] == list(study.RELEASED)
    capsys.readouterr()
    again = study.verify_all(out, 0.2)
    assert "  0 pairs computed now," in capsys.readouterr().out  # (quick runs share files: fewer than 66)
    assert [(r["policy"], r["property"], r["lower"], r["upper"]) for r in again] == \
        [(r["policy"], r["property"], float(r["lower"]), float(r["upper"])) for r in rows]


def test_the_table_rounds_each_bracket_once_from_the_unrounded_bounds():
    # 1.2502 % rounded to 3 decimals is 1.25, which .1f then rounds to 1.2: the table must show 1.3
    from examples.retraction import study

    rows = [{"policy": "safe_ppo", "property": p, "lower": 0.00725, "upper": 0.012502} for p in study.LIMITS]
    table = study.table_markdown(rows, 20)
    overall = next(line for line in table.splitlines() if line.startswith("| overall"))
    assert overall.split(" | ")[1].startswith("0.7–1.3 (3.07; ")
    cmp = {c["row"]: c for c in study.comparison(rows)}
    assert cmp["overall"]["upper"] == 1.25 and cmp["overall"]["difference"] == -1.82  # the CSV's roundings
    assert study.comparison(rows, digits=None)[0]["upper"] == 100 * 0.012502


def test_the_paper_table_is_transcribed_consistently():
    # the paper's printed averages are the means of its rows over PAPER_GROUPS (to its rounding)
    import numpy as np

    from examples.retraction import study

    for k in range(6):
        for label, group in zip(("group 1", "group 2", "group 3"), study.PAPER_GROUPS):
            mean = np.mean([study.PAPER_RATES[p][k] for p in group])
            assert abs(mean - study.PAPER_AVERAGES[label][k]) < 0.06, (label, k)
        overall = np.mean([study.PAPER_RATES[p][k] for p in study.PAPER_RATES])
        assert abs(overall - study.PAPER_AVERAGES["overall"][k]) < 0.06, k


COMMITTED = ROOT / "examples" / "retraction" / "results"


@pytest.mark.skipif(not (COMMITTED / "violation_table.csv").exists(), reason="no committed study results")
def test_committed_table_matches_a_fresh_check_of_one_policy():
    # the committed numbers are sound bounds: a fresh, short check must overlap them
    with open(COMMITTED / "violation_table.csv") as f:
        rows = {(r["policy"], r["property"]): r for r in csv.DictReader(f)}
    net = nnverify.load_model(COMMITTED / "policies" / "unsafe_ppo.onnx")
    report = nnverify.check_file(net, COMMITTED / "properties.yaml", nnverify.VerifyOptions(timeout=1))
    for r in report.results:
        row = rows[("unsafe_ppo", r.name)]
        assert r.violation_rate.lower <= float(row["upper"]) + 1e-12
        assert float(row["lower"]) <= r.violation_rate.upper + 1e-12


@pytest.mark.skipif(not (COMMITTED / "tanh" / "verification" / "summary.csv").exists(), reason="no committed tanh-head results")
def test_committed_tanh_head_results_are_the_written_file_and_fold_the_tanh(tmp_path):
    # the released-shape actor's property file is what properties.py writes, and its policies are
    # verified on the tanh's inputs (the fold), their committed brackets matching a fresh short check
    written = props_file.write(tmp_path / "p.yaml", head="tanh").read_text()
    assert written == (COMMITTED / "tanh" / "properties.yaml").read_text()
    net = nnverify.load_model(COMMITTED / "tanh" / "policies" / "safe_ppo.onnx")
    assert [layer.out_size for layer in net.layers if hasattr(layer, "out_size")][-1] == 3
    props = {p.name: p for p in nnverify.load_properties(COMMITTED / "tanh" / "properties.yaml", net)}
    r = nnverify.verify(net, props["T1L"], nnverify.VerifyOptions(timeout=2, jobs=1))
    assert r.folded == "Tanh"
    with open(COMMITTED / "tanh" / "verification" / "summary.csv") as f:
        row = next(r for r in csv.DictReader(f) if r["model"].endswith("safe_ppo.onnx") and r["property"] == "T1L")
    lo, hi = float(row["lower"]), float(row["upper"])  # docs/retraction.md: 0.2-0.4 %
    assert 0 < lo <= hi < 0.01
    assert r.violation_rate.lower <= hi + 1e-12 and lo <= r.violation_rate.upper + 1e-12


def test_the_longer_comparison_gives_the_widest_brackets_the_most_time():
    from examples.retraction.longer import GAPS_60S, budgets

    for name, gaps in GAPS_60S.items():
        assert set(gaps) == set(LIMITS)
        seconds = budgets(name, 3000)
        assert min(seconds.values()) >= 60 and sum(seconds.values()) >= 3000
        order = sorted(gaps, key=gaps.get)
        assert all(seconds[a] <= seconds[b] for a, b in zip(order, order[1:]))
