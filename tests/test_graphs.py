"""Graph networks (issue 11): residual Add, Concat of heads, Slice/Split/Gather of a hidden layer,
Max/Min of two branches, Clip, Sub/Mul/Div by constants, Identity/Cast, Softmax and LogSoftmax heads,
lifted into the chain model by :mod:`nnverify.model.onnx_graph`.

Each graph is built here with ``onnx.helper`` (float64, so that onnxruntime computes what the weights
mean to about 1e-15), and checked the same way: the loaded network agrees with onnxruntime at sampled
points; the bounds of every method contain the outputs at points sampled in boxes (the exact rational
outputs where :mod:`nnverify.model.exact` applies); a planted property is found violated and a true one
verified.
"""

from fractions import Fraction

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from nnverify import compute_bounds, load_model, verify
from nnverify.bounds import METHODS
from nnverify.errors import ModelError
from nnverify.model import exact
from nnverify.model.layers import Dense, ReLU, Softmax, Tanh
from nnverify.model.network import Network
from nnverify.search.engine import VerifyOptions
from nnverify.search.fold import fold
from nnverify.spec import Box, Greater, Property
from nnverify.spec.property import InRange, NotArgmax

N = helper.make_node
D = 4  # inputs of every graph
FAST = VerifyOptions(timeout=20, jobs=1, samples=256, decide=True)


def save(path, nodes, inits, in_type=TensorProto.DOUBLE, opset=13, d=D):
    """A one-input, one-output model ``x`` (1, d) -> ``y``."""
    graph = helper.make_graph(
        nodes, "g", [helper.make_tensor_value_info("x", in_type, [1, d])],
        [helper.make_tensor_value_info("y", TensorProto.DOUBLE, None)],
        [numpy_helper.from_array(np.asarray(v), name=k) for k, v in inits.items()])
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)]), str(path))
    return path


def runtime(path, x, in_type=np.float64):
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.log_severity_level = 3  # no warnings about unused initializers
    sess = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    return np.asarray(sess.run(None, {"x": np.asarray(x, in_type).reshape(1, -1)})[0], np.float64).reshape(-1)


def gemm(name, x, out, w, b):
    """A Gemm node ``out = x w^T + b`` and its initializers."""
    return N("Gemm", [x, f"{name}_W", f"{name}_b"], [out], name=name, transB=1), {f"{name}_W": w, f"{name}_b": b}


def layers_of(rng, spec):
    """Nodes and initializers from ``spec``: (name, input, output, rows, cols) Gemms."""
    nodes, inits = [], {}
    for name, x, out, m, k in spec:
        node, init = gemm(name, x, out, rng.normal(size=(m, k)) / np.sqrt(k), rng.normal(size=m) * 0.3)
        nodes.append(node)
        inits.update(init)
    return nodes, inits


def _residual(rng):
    nodes, inits = layers_of(rng, [("l1", "x", "z1", 6, D), ("l2", "h1", "r", D, 6), ("l3", "h2", "y", 3, D)])
    nodes[1:1] = [N("Relu", ["z1"], ["h1"])]
    nodes[3:3] = [N("Add", ["x", "r"], ["s"], name="residual"), N("Relu", ["s"], ["h2"])]
    return nodes, inits


def _heads(rng):
    nodes, inits = layers_of(rng, [("l1", "x", "z1", 5, D), ("a", "h", "ya", 2, 5), ("b", "h", "zb", 3, 5)])
    nodes.insert(1, N("Relu", ["z1"], ["h"]))
    nodes += [N("Tanh", ["zb"], ["yb"]), N("Concat", ["ya", "yb"], ["y"], axis=1)]
    return nodes, inits


def _select(rng):
    nodes, inits = layers_of(rng, [("l1", "x", "z1", 6, D)])
    inits.update(starts=np.array([1], np.int64), ends=np.array([4], np.int64), axes=np.array([1], np.int64),
                 split=np.array([2, 4], np.int64), idx=np.array([5, 0, 5], np.int64))
    nodes += [N("Relu", ["z1"], ["h"]), N("Slice", ["h", "starts", "ends", "axes"], ["s"]),
              N("Split", ["h", "split"], ["p", "q"], axis=1), N("Gather", ["h", "idx"], ["g"], axis=1),
              N("Relu", ["q"], ["tq"]), N("Concat", ["g", "s", "tq", "p"], ["y"], axis=1)]
    return nodes, inits


def _max_min(rng):
    nodes, inits = layers_of(rng, [("a", "x", "za", 3, D), ("b", "x", "zb", 3, D)])
    nodes += [N("Relu", ["za"], ["ha"]), N("Max", ["ha", "zb"], ["m"], name="max"),
              N("Min", ["za", "zb", "ha"], ["n"], name="min"), N("Concat", ["m", "n"], ["y"], axis=1)]
    return nodes, inits


def _clip(rng):
    nodes, inits = layers_of(rng, [("a", "x", "za", 3, D)])
    inits.update(lo=np.array(-0.25), hi=np.array(0.5))
    nodes += [N("Clip", ["za", "lo", "hi"], ["c"]), N("Clip", ["za", "", "hi"], ["c2"]),
              N("Concat", ["c", "za", "c2"], ["y"], axis=1)]
    return nodes, inits


def _arith(rng):
    nodes, inits = layers_of(rng, [("a", "x", "za", 3, D)])
    inits.update(c1=np.array([3.0, -0.1, 7.0]), c2=np.array([0.3]), c3=np.array([0.1, 3.0, -7.0]))
    nodes += [N("Mul", ["za", "c1"], ["m"]), N("Sub", ["c2", "m"], ["s"]), N("Div", ["s", "c3"], ["q"]),
              N("Sub", ["q", "za"], ["y"])]
    return nodes, inits


def _softmax(rng, op="Softmax"):
    nodes, inits = layers_of(rng, [("l1", "x", "z1", 6, D), ("l2", "h", "logits", 3, 6)])
    nodes.insert(1, N("Relu", ["z1"], ["h"]))
    nodes.append(N(op, ["logits"], ["y"], name="probs"))
    return nodes, inits


GRAPHS = {"residual": _residual, "heads": _heads, "select": _select, "max_min": _max_min, "clip": _clip,
          "arith": _arith, "softmax": _softmax, "log_softmax": lambda rng: _softmax(rng, "LogSoftmax")}


@pytest.fixture(params=sorted(GRAPHS))
def graph(request, tmp_path):
    rng = np.random.default_rng(sorted(GRAPHS).index(request.param))
    path = save(tmp_path / f"{request.param}.onnx", *GRAPHS[request.param](rng))
    return request.param, path, load_model(path)


def _boxes(rng, n, width):
    c = rng.normal(size=(n, D))
    r = rng.random((n, D)) * width
    return c - r, c + r


def test_graphs_agree_with_onnxruntime(graph, rng):
    name, path, net = graph
    for x in rng.normal(size=(20, D)) * 2:
        want = runtime(path, x)
        assert np.allclose(net(x), want, rtol=1e-12, atol=1e-12), name
        lo, hi = compute_bounds(net, x, x, method="interval")
        assert np.all(lo <= want + 1e-12) and np.all(want - 1e-12 <= hi), name


def test_bounds_of_every_method_contain_sampled_outputs(graph, rng):
    name, path, net = graph
    lower, upper = _boxes(rng, 6, 0.6)
    pts = lower[:, None, :] + rng.random((6, 200, D)) * (upper - lower)[:, None, :]
    y = net(pts.reshape(-1, D)).reshape(6, 200, -1)
    slack = 1e-12 * (1 + np.abs(y))  # the float forward pass's own rounding
    for method in METHODS:
        lo, hi = compute_bounds(net, lower, upper, method=method)
        assert np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)), (name, method)
        assert np.all(lo[:, None, :] <= y + slack), (name, method)
        assert np.all(y - slack <= hi[:, None, :]), (name, method)
        if method != "interval":  # not all infinitely wide: each method proves something
            width = hi - lo
            assert np.all(width < 1e3), (name, method)


def _concat_relu(rng):
    nodes, inits = layers_of(rng, [("l1", "x", "z1", 5, D), ("a", "h", "za", 2, 5), ("b", "h", "zb", 3, 5)])
    nodes.insert(1, N("Relu", ["z1"], ["h"]))
    inits.update(starts=np.array([1], np.int64), ends=np.array([3], np.int64), axes=np.array([1], np.int64))
    nodes += [N("Relu", ["zb"], ["hb"]), N("Slice", ["h", "starts", "ends", "axes"], ["s"]),
              N("Concat", ["za", "hb", "s"], ["y"], axis=1)]
    return nodes, inits


@pytest.mark.parametrize("make", [_select, _concat_relu])
def test_exact_evaluation_agrees_where_the_lifting_moves_values_only(tmp_path, rng, make):
    """Selections and concatenations move weights without arithmetic: the lifted layers are the real
    ones (no error term), so exact rational evaluation applies, and every method's bounds contain it."""
    path = save(tmp_path / "m.onnx", *make(np.random.default_rng(5)))
    net = load_model(path)
    assert exact.supported(net.layers)
    lower, upper = _boxes(rng, 3, 0.5)
    for method in METHODS:
        lo, hi = compute_bounds(net, lower, upper, method=method)
        for k in range(3):
            for x in lower[k] + rng.random((5, D)) * (upper[k] - lower[k]):
                want = exact.forward(net.layers, x)
                assert np.allclose([float(v) for v in want], runtime(path, x), rtol=1e-13, atol=1e-13)
                assert all(Fraction(float(a)) <= v <= Fraction(float(b)) for a, b, v in zip(lo[k], hi[k], want))


def _net(tmp_path, name, seed=None):
    rng = np.random.default_rng(sorted(GRAPHS).index(name) if seed is None else seed)
    path = save(tmp_path / f"{name}.onnx", *GRAPHS[name](rng))
    return path, load_model(path)


def _range(net, box, rng, n=20000):
    """The sampled range of each output over ``box`` and crown's bounds of it."""
    corners = np.array(np.meshgrid(*[[0.0, 1.0]] * D)).reshape(D, -1).T  # an affine piece's extremes
    y = net(box.lower + np.vstack([rng.random((n, D)), corners]) * (box.upper - box.lower))
    lo, hi = compute_bounds(net, box.lower, box.upper, method="crown")
    return y.min(axis=0), y.max(axis=0), lo, hi


BOX = Box(np.full(D, -0.5), np.full(D, 0.5))


@pytest.mark.parametrize("name", ["residual", "heads", "select", "max_min", "clip", "arith"])
def test_planted_property_is_violated_and_a_true_one_verified(tmp_path, rng, name):
    path, net = _net(tmp_path, name)
    m = net.n_outputs
    y_lo, y_hi, lo, hi = _range(net, BOX, rng)
    k = int(np.argmax(y_hi - y_lo))  # the output that varies most: a threshold inside its range is violated
    t = float(y_lo[k] + 0.75 * (y_hi[k] - y_lo[k]))
    r = verify(net, Property.of("planted", BOX, InRange(k, hi=t), m), FAST)
    assert r.status.value == "violated", (name, r)
    x = np.asarray(r.counterexample.input)
    assert np.all((BOX.lower <= x) & (x <= BOX.upper))
    assert runtime(path, x)[k] > t  # the runtime agrees: a real counterexample
    # above the sampled maximum by a share of the gap to the bound: true, and decided by bisection
    t = float(y_hi[k] + 0.2 * (hi[k] - y_hi[k])) + 1e-9
    r = verify(net, Property.of("true", BOX, InRange(k, hi=t), m), FAST)
    assert r.status.value == "verified" and r.violation_rate.upper == 0, (name, r)


def test_complete_check_decides_a_residual_network_with_its_milp(tmp_path, rng):
    """Interval bounds at depth 1 decide nothing here: the verdicts are the MILP's (the pass-through units
    of the lifted ReLU layer are linear equalities in it)."""
    path, net = _net(tmp_path, "residual")
    y_lo, y_hi, lo, hi = _range(net, BOX, rng)
    exact_only = VerifyOptions(timeout=30, jobs=1, samples=256, decide=True, method="interval", max_depth=1,
                               complete=True, partial=False)
    t = float(y_hi[0] + 0.05 * (hi[0] - y_hi[0]))
    assert verify(net, Property.of("t", BOX, InRange(0, hi=t), 3), exact_only, complete=False).status.value == "unknown"
    r = verify(net, Property.of("t", BOX, InRange(0, hi=t), 3), exact_only)
    assert r.status.value == "verified", r
    t = float(y_hi[0] - 0.05 * (y_hi[0] - y_lo[0]))
    r = verify(net, Property.of("f", BOX, InRange(0, hi=t), 3), exact_only)
    assert r.status.value == "violated" and runtime(path, r.counterexample.input)[0] > t, r


@pytest.mark.parametrize("name", ["softmax", "log_softmax"])
def test_softmax_head_is_folded_for_comparisons_with_the_same_verdicts(tmp_path, rng, name):
    path, net = _net(tmp_path, name)
    assert isinstance(net.layers[-1], Softmax) and net.layers[-1].log == (name == "log_softmax")
    verdicts = []
    for seed in range(4):
        c = np.random.default_rng(seed).normal(size=D)
        box = Box(c - 0.15, c + 0.15)
        winner = int(np.argmax(net(c)))
        for cond in (Greater(winner, (winner + 1) % 3), NotArgmax(winner)):
            prop = Property.of("p", box, cond, 3)
            folded = verify(net, prop, FAST)
            unfolded = verify(net, prop, FAST, fold=False)
            assert folded.folded == net.layers[-1].name and unfolded.folded == ""
            assert folded.status == unfolded.status, (seed, cond)
            verdicts.append(folded.status.value)
    assert {"verified", "violated"} <= set(verdicts)  # both kinds of verdict were compared
    # a threshold on a probability is not restated: the softmax is bounded by its own interval rule
    assert fold(net, Property.of("p", BOX, InRange(0, hi=0.5), 3)) is None


def test_two_softmax_heads_fold_row_by_row(tmp_path):
    """Two heads (MultiDiscrete): a comparison inside one head folds; one across the heads does not."""
    rng = np.random.default_rng(3)
    nodes, inits = layers_of(rng, [("a", "x", "za", 3, D), ("b", "x", "zb", 2, D)])
    nodes += [N("Softmax", ["za"], ["pa"]), N("Softmax", ["zb"], ["pb"]), N("Concat", ["pa", "pb"], ["y"], axis=1)]
    net = load_model(save(tmp_path / "two.onnx", nodes, inits))
    assert [type(layer) for layer in net.layers] == [Dense, Softmax, Softmax]
    inner = fold(net, Property.of("p", BOX, Greater(0, 2), 5))
    assert inner is not None and [type(layer) for layer in inner.net.layers] == [Dense]
    assert fold(net, Property.of("p", BOX, Greater(4, 3), 5)) is not None
    assert fold(net, Property.of("p", BOX, Greater(0, 3), 5)) is None  # y_0 and y_3 are not of one softmax


def test_a_masked_tanh_folds_with_certified_thresholds():
    """Through a Tanh acting on some units only, a threshold is restated with the inverse of tanh itself
    (its sound interval rule applied to the function, not to a passed-through unit)."""
    from nnverify.search.fold import _above, _below

    masked = Tanh(units=np.array([False, True, True]))
    for t in (-0.5, 0.3, 0.9):
        lo, hi = _below(masked, t), _above(masked, t)
        assert (lo, hi) == (_below(Tanh(), t), _above(Tanh(), t))
        assert np.tanh(lo) <= t <= np.tanh(hi) and hi - lo < 1e-12
    net = Network((Dense(np.eye(3), np.zeros(3)), masked))
    restated = fold(net, Property.of("p", Box(np.zeros(3), np.ones(3) * 0.1), InRange(1, hi=0.5), 3))
    assert restated is not None and restated.slack[0] < 1e-12
    assert abs(-restated.unsafe[0].b[0] - np.arctanh(0.5)) < 1e-12


def test_the_milp_refuses_an_activation_that_follows_an_activation():
    from nnverify.errors import OptionsError
    from nnverify.search.milp import require_supported

    require_supported((Dense(np.eye(2), np.zeros(2)), ReLU(), Dense(np.eye(2), np.zeros(2))))
    with pytest.raises(OptionsError, match="follow a Dense"):
        require_supported((Dense(np.eye(2), np.zeros(2)), ReLU(units=np.array([True, False])),
                           ReLU(units=np.array([False, True])), Dense(np.eye(2), np.zeros(2))))


@pytest.mark.parametrize("what,nodes,inits,message", [
    ("product", [N("Relu", ["x"], ["a"]), N("Mul", ["a", "x"], ["y"], name="prod")], {}, "'prod' (Mul): multiplies two"),
    ("index", [N("Cast", ["x"], ["i"], to=TensorProto.INT64), N("Gather", ["x", "i"], ["y"], name="pick", axis=1)], {},
     "'i' (Cast): casts to element type INT64"),  # an index computed from the input is refused where it arises
    ("division", [N("Relu", ["x"], ["a"]), N("Div", ["c", "a"], ["y"], name="inv")], {"c": np.ones(D)},
     "'inv' (Div): division by the running tensor"),
])
def test_what_cannot_be_bounded_exactly_is_refused_with_the_node_named(tmp_path, what, nodes, inits, message):
    path = save(tmp_path / f"{what}.onnx", nodes, inits)
    with pytest.raises(ModelError) as err:
        load_model(path)
    assert message in str(err.value) and str(path) in str(err.value), str(err.value)


def test_identity_and_cast_from_float_to_double(tmp_path, rng):
    """An observation cast to double (SB3's preprocessing casts; here float -> double) feeds double
    weights; Identity nodes on the way are the identity."""
    nodes, inits = _residual(rng)
    nodes = [N("Cast", ["x"], ["xd"], to=TensorProto.DOUBLE), N("Identity", ["xd"], ["xi"])] + [
        helper.make_node(n.op_type, [("xi" if i == "x" else i) for i in n.input], list(n.output), name=n.name,
                         **{a.name: helper.get_attribute_value(a) for a in n.attribute}) for n in nodes]
    path = save(tmp_path / "cast.onnx", nodes, inits, in_type=TensorProto.FLOAT)
    net = load_model(path)
    for x in rng.normal(size=(10, D)).astype(np.float32).astype(np.float64):
        assert np.allclose(net(x), runtime(path, x, np.float32), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("dynamo", [False, True])
def test_a_torch_mlp_with_a_residual_block_exported_either_way_loads(tmp_path, dynamo):
    """An SB3-style actor (an MLP extractor with a residual block, then the action head), as
    torch.onnx.export writes it with either exporter, matches onnxruntime and its bounds contain it."""
    torch = pytest.importorskip("torch")

    class Actor(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.inp = torch.nn.Linear(D, 8)
            self.block = torch.nn.Sequential(torch.nn.Linear(8, 8), torch.nn.ReLU(), torch.nn.Linear(8, 8))
            self.head = torch.nn.Linear(8, 3)

        def forward(self, obs):
            h = torch.relu(self.inp(obs.float()))
            h = torch.relu(h + self.block(h))
            return self.head(h)

    torch.manual_seed(0)
    actor = Actor().eval()
    path = tmp_path / f"actor_{dynamo}.onnx"
    try:
        torch.onnx.export(actor, (torch.zeros(1, D),), str(path), input_names=["obs"], output_names=["action"],
                          dynamo=dynamo, **({} if dynamo else {"opset_version": 17}))
    except Exception as e:  # the dynamo exporter needs onnxscript, which an offline machine may lack
        if dynamo:
            pytest.skip(f"the dynamo exporter is not available here: {type(e).__name__}: {str(e)[:80]}")
        raise
    net = load_model(path)
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    xs = rng.normal(size=(20, D)).astype(np.float32)
    want = np.vstack([sess.run(None, {"obs": x[None]})[0] for x in xs]).astype(np.float64)
    got = net(xs.astype(np.float64))
    assert np.allclose(got, want, rtol=1e-5, atol=1e-5)  # float32 inference against the real weights
    with torch.no_grad():
        assert np.allclose(got, actor(torch.as_tensor(xs)).numpy(), rtol=1e-5, atol=1e-5)
    lo, hi = compute_bounds(net, xs.astype(np.float64) - 0.05, xs.astype(np.float64) + 0.05, method="crown")
    assert np.all(lo <= got) and np.all(got <= hi)
