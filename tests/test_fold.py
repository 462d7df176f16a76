"""Folding a trailing tanh/sigmoid out of a property (nnverify.search.fold): certified brackets of the
inverse (checked in 60-digit arithmetic), which rows fold, verdicts that sampled points and the relaxed
search agree with, and counterexamples confirmed on the whole network."""

import numpy as np
import pytest
from helpers import random_net, uniform

from nnverify import verify
from nnverify.bounds import get_method
from nnverify.model.network import Dense, Network, ReLU, Sigmoid, Tanh
from nnverify.search.compiled import CompiledProperty
from nnverify.search.fold import _above, _below, fold
from nnverify.spec import Argmax, Box, Greater, InRange, Linear, Property


def _exact(layer, theta, mp):
    x = mp.mpf(float(theta))
    return mp.tanh(x) if isinstance(layer, Tanh) else 1 / (1 + mp.exp(-x))


@pytest.mark.parametrize("layer", [Tanh(), Sigmoid()], ids=["tanh", "sigmoid"])
def test_bracket_ends_are_certified_in_high_precision(layer, rng):
    mp = pytest.importorskip("mpmath")
    mp.mp.dps = 60
    low, high = layer.image
    ts = list(low + (high - low) * rng.random(300))
    ts += [low + 1e-12, high - 1e-12, high - 2.0**-40, low + 2.0**-40, 1e-300, -1e-300, 0.5, 0.0]
    for t in ts:
        if not low < t < high:
            continue
        lo, hi = _below(layer, t), _above(layer, t)
        assert lo is not None and hi is not None
        assert lo <= hi
        assert _exact(layer, lo, mp) <= mp.mpf(float(t)) <= _exact(layer, hi, mp)
        # a bracket, not a guess: within some times the sound rule's own widening (16 ulps relative, steps of 8x)
        assert _exact(layer, hi, mp) - _exact(layer, lo, mp) <= 2000 * 2.0**-53 * max(abs(t), 1e-300) + 2.0**-1000


def _prop(cond, d=3, m=3, box=None):
    return Property.of("p", box or Box(-np.ones(d), np.ones(d)), cond, m)


def test_which_rows_fold(rng):
    net = random_net(rng, [3, 8, 3], "relu")
    tanh_net = Network(net.layers + (Tanh(),))
    assert fold(net, _prop(Greater(1, 0))) is None  # no trailing tanh
    assert fold(tanh_net, _prop(Greater(1, 0))).slack.tolist() == [0.0]  # a comparison: exact
    assert fold(tanh_net, _prop(Argmax(2))) is not None
    assert fold(tanh_net, _prop(InRange(0, -0.5, 0.5))).slack.min() > 0  # thresholds: bracketed
    assert fold(tanh_net, _prop(Linear([1.0, 1.0, 0.0], 0.1))) is None  # two outputs, other weights
    assert fold(tanh_net, _prop(InRange(0, hi=1.0))) is None  # at the image's end: relaxed
    assert fold(tanh_net, _prop(InRange(0, lo=-2.0))) is None
    folded = fold(tanh_net, _prop(InRange(0, lo=-0.5)))
    assert folded.activation == "Tanh" and folded.net.layers == net.layers


def test_complete_mode_keeps_only_exact_folds(rng):
    net = Network(random_net(rng, [3, 8, 3], "relu").layers + (Sigmoid(),))
    assert CompiledProperty.of(net, _prop(Greater(1, 0)), exact_safety=True).folded == "Sigmoid"
    assert CompiledProperty.of(net, _prop(InRange(0, hi=0.5)), exact_safety=True).folded == ""
    assert CompiledProperty.of(net, _prop(InRange(0, hi=0.5))).folded == "Sigmoid"


@pytest.mark.parametrize("act", [Tanh, Sigmoid], ids=["tanh", "sigmoid"])
@pytest.mark.parametrize("seed", range(4))
def test_folded_verdicts_agree_with_sampled_points(act, seed):
    rng = np.random.default_rng(seed)
    net = Network(random_net(rng, [3, 16, 16, 3], "relu").layers + (act(),))
    x = uniform(rng, -np.ones(3), np.ones(3), 4000)
    y = net(x)
    conds = [InRange(0, hi=float(np.quantile(y[:, 0], 0.5))), InRange(1, lo=float(np.quantile(y[:, 1], 0.3))),
             InRange(2, float(np.quantile(y[:, 2], 0.2)), float(np.quantile(y[:, 2], 0.8))), Greater(1, 0), Argmax(2)]
    crown = get_method("crown")
    for cond in conds:
        prop = _prop(cond)
        c = CompiledProperty.of(net, prop)
        assert c.folded == act.__name__
        for _ in range(30):
            centre, r = rng.uniform(-1, 1, 3), rng.random() * 0.3
            lo, hi = np.clip(centre - r, -1, 1), np.clip(centre + r, -1, 1)
            b = crown(c.layers, lo[None], hi[None])
            safe, violated = c.classify(b.lower, b.upper)
            pts = uniform(rng, lo, hi, 200)
            bad = prop.violates(net(pts))
            if safe[0]:
                assert not bad.any()
            if violated[0]:
                assert bad.all()


@pytest.mark.parametrize("seed", range(3))
def test_folded_and_relaxed_brackets_agree(seed):
    rng = np.random.default_rng(seed)
    net = Network(random_net(rng, [2, 12, 12, 2], "relu").layers + (Tanh(),))
    x = uniform(rng, -np.ones(2), np.ones(2), 200_000)
    y0 = net(x)[:, 0]
    prop = _prop(InRange(0, hi=float(np.quantile(y0, 0.7))), d=2, m=2)
    share = prop.violates(net(x)).mean()
    rates = {}
    for f in (False, True):  # one split heuristic for both (relax falls back to smear on the relaxed tanh)
        r = verify(net, prop, timeout=None, max_boxes=3000, precision=0.0, jobs=1, fold=f, split="smear")
        rates[f] = r.violation_rate
        assert r.violation_rate.lower - 0.005 <= share <= r.violation_rate.upper + 0.005
        assert r.folded == ("Tanh" if f else "")
        if r.counterexample is not None:  # confirmed on the whole network, original property
            assert prop.violates(net(r.counterexample.input[None]))[0]
            assert prop.in_domain(r.counterexample.input[None])[0]
    assert rates[True].gap <= rates[False].gap  # the tanh is no longer relaxed


def test_a_fold_proves_what_the_relaxation_cannot(rng):
    # over boxes whose pre-activation crosses the tanh's curved part, the relaxation's lines lose what
    # the fold keeps: it proves every box the relaxation proves (on these), and more
    net = Network(random_net(rng, [2, 16, 16, 1], "relu", scale=2.0).layers + (Tanh(),))
    y = net(uniform(rng, -np.ones(2), np.ones(2), 20000))[:, 0]
    crown = get_method("crown")
    counts = {False: 0, True: 0}
    for q in (0.2, 0.5, 0.8):
        prop = _prop(InRange(0, lo=float(np.quantile(y, q))), d=2, m=1)
        c = {f: CompiledProperty.of(net, prop, folding=f) for f in (False, True)}
        for _ in range(200):
            centre, r = rng.uniform(-1, 1, 2), rng.random() * 0.5
            lo, hi = np.clip(centre - r, -1, 1)[None], np.clip(centre + r, -1, 1)[None]
            proved = {f: c[f].classify(*crown(c[f].layers, lo, hi)) for f in (False, True)}
            for f in (False, True):
                counts[f] += int(proved[f][0][0]) + int(proved[f][1][0])
            assert proved[True][0][0] or not proved[False][0][0]
            assert proved[True][1][0] or not proved[False][1][0]
    assert counts[True] > counts[False]


def test_threshold_exactly_at_a_tie_is_not_proved_safe():
    # y = tanh(x) on the single point x = 0.5; "y <= tanh(0.5)" (float) is a hair from the truth: the
    # fold must not claim either side of a point that sits inside its bracket
    net = Network((Dense(np.eye(1), np.zeros(1)), Tanh()))
    t = float(np.tanh(0.5))
    c = CompiledProperty.of(net, Property.of("p", Box([0.5], [0.5]), InRange(0, hi=t), 1))
    p = np.array([[0.5]])
    b = get_method("interval")(c.layers, p, p)
    safe, violated = c.classify(b.lower, b.upper)
    assert not (safe[0] and violated[0])
    mp = pytest.importorskip("mpmath")
    mp.mp.dps = 60
    exact_violates = mp.tanh(mp.mpf(0.5)) > mp.mpf(t)  # the unsafe set is y > t
    assert not (safe[0] and exact_violates) and not (violated[0] and not exact_violates)


def test_a_tie_on_the_folded_inputs_is_confirmed_exactly(rng):
    # two identical output rows: y_1 == y_0 everywhere, which violates y_1 > y_0; floating point
    # cannot confirm a tie, exact arithmetic on the network without its tanh can
    W1 = rng.normal(size=(4, 2))
    row = rng.normal(size=(1, 4))
    layers = (Dense(W1, np.zeros(4)), ReLU(), Dense(np.vstack([row, row]), np.zeros(2)))
    prop = _prop(Greater(1, 0), d=2, m=2)
    for net in (Network(layers), Network(layers + (Tanh(),))):
        r = verify(net, prop, timeout=5, jobs=1)
        assert r.status.value == "violated" and r.counterexample is not None
