"""Choosing the output to verify (load_model(..., output=NAME), --output): multi-output graphs such as an
exported policy's (actions, values, log-probabilities), dead branches, and the Cast of SB3's
preprocessing."""

import numpy as np
import onnx
import pytest
from click.testing import CliRunner
from helpers import onnx_model, reference_output
from onnx import TensorProto, helper

from nnverify import compute_bounds, load_model
from nnverify.cli.main import main
from nnverify.errors import ModelError

torch = pytest.importorskip("torch")


class _Policy(torch.nn.Module):
    """The shape of Stable-Baselines3's OnnxableSB3Policy for a discrete action space: a shared
    extractor, an action head (logits -> argmax, log-probabilities) and a value head."""

    def __init__(self):
        super().__init__()
        g = torch.Generator().manual_seed(0)
        self.pi = torch.nn.Sequential(torch.nn.Linear(4, 16), torch.nn.Tanh(), torch.nn.Linear(16, 3))
        self.vf = torch.nn.Sequential(torch.nn.Linear(4, 16), torch.nn.Tanh(), torch.nn.Linear(16, 1))
        for p in self.parameters():
            p.data = torch.randn(p.shape, generator=g)

    def forward(self, obs):
        obs = obs.float()
        logits = self.pi(obs)
        actions = torch.argmax(logits, dim=1)
        log_prob = torch.log_softmax(logits, dim=1).gather(1, actions[:, None])
        return actions, self.vf(obs), log_prob


@pytest.fixture(scope="module")
def policy_onnx(tmp_path_factory):
    path = tmp_path_factory.mktemp("policy") / "policy.onnx"
    torch.onnx.export(_Policy(), (torch.zeros(1, 4),), str(path), input_names=["obs"],
                      output_names=["actions", "values", "log_prob"], dynamo=False)
    return path


def _logits_name(path):
    graph = onnx.load(str(path)).graph
    argmax = next(n for n in graph.node if n.op_type == "ArgMax")
    return argmax.input[0]


def test_several_outputs_and_no_choice_name_them(policy_onnx):
    with pytest.raises(ModelError) as err:
        load_model(policy_onnx)
    msg = str(err.value)
    assert "3 outputs" in msg and "'actions', 'values', 'log_prob'" in msg and "--output" in msg


def test_the_value_head_loads_and_matches_onnxruntime(policy_onnx, rng):
    net = load_model(policy_onnx, output="values")
    assert net.n_outputs == 1 and net.output_name == "values"
    ref = _Policy()
    for _ in range(5):
        x = rng.normal(size=4)
        want = ref.vf(torch.tensor(x[None], dtype=torch.float32)).detach().numpy()[0]
        assert np.allclose(net(x), want, atol=1e-5)
        lo, hi = compute_bounds(net, x, x)
        assert np.all(lo <= net(x)) and np.all(net(x) <= hi)


def test_an_argmax_head_points_at_its_logits(policy_onnx, rng):
    with pytest.raises(ModelError) as err:
        load_model(policy_onnx, output="actions")
    logits = _logits_name(policy_onnx)
    assert f"--output {logits}" in str(err.value)
    net = load_model(policy_onnx, output=logits)  # the intermediate tensor: the action logits
    x = rng.normal(size=(6, 4))
    want = _Policy().pi(torch.tensor(x, dtype=torch.float32)).detach().numpy()
    assert net.n_outputs == 3 and np.allclose(net(x), want, atol=1e-5)


def test_an_unknown_output_lists_the_graph_outputs(policy_onnx):
    with pytest.raises(ModelError) as err:
        load_model(policy_onnx, output="logitz")
    assert "no output or tensor named 'logitz'" in str(err.value) and "'values'" in str(err.value)


def test_the_cli_takes_output(policy_onnx, tmp_path):
    props = tmp_path / "p.yaml"
    props.write_text("properties:\n  - name: v\n    inputs: [[-1, 1], [-1, 1], [-1, 1], [-1, 1]]\n"
                     "    output: {range: {output: 0, min: -1000, max: 1000}}\n")
    r = CliRunner().invoke(main, ["check", str(policy_onnx), str(props), "--output", "values", "-q", "--jobs", "1"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(main, ["info", str(policy_onnx), "--output", "values"])
    assert r.exit_code == 0 and "Tanh" in r.output
    r = CliRunner().invoke(main, ["check", str(policy_onnx), str(props), "-q"])
    assert r.exit_code == 2 and "--output" in r.output


def test_dead_branches_are_not_read(tmp_path, rng):
    # y = W x, and a branch that no output uses, of an operator nnverify cannot read (Exp)
    W = rng.normal(size=(2, 3)).astype(np.float32)
    nodes = [helper.make_node("MatMul", ["x", "W"], ["y"]), helper.make_node("Exp", ["x"], ["dead"])]
    path = onnx_model(tmp_path / "m.onnx", nodes, {"W": W.T.copy()}, [1, 3], out_shape=[1, 2])
    net = load_model(path)
    x = rng.normal(size=3)
    assert np.allclose(net(x), reference_output(path, x, [1, 3]), atol=1e-5)


@pytest.mark.parametrize("to, ok", [(TensorProto.FLOAT, True), (TensorProto.DOUBLE, True),
                                    (TensorProto.INT64, False), (TensorProto.BOOL, False)])
def test_cast_to_a_float_type_is_the_identity(tmp_path, rng, to, ok):
    W = rng.normal(size=(3, 2)).astype(np.float32)
    nodes = [helper.make_node("Cast", ["x"], ["c"], to=to), helper.make_node("MatMul", ["c", "W"], ["y"])]
    if to == TensorProto.DOUBLE:  # MatMul needs one type: cast back
        nodes = [helper.make_node("Cast", ["x"], ["d"], to=to), helper.make_node("Cast", ["d"], ["c"], to=1),
                 nodes[1]]
    path = onnx_model(tmp_path / "c.onnx", nodes, {"W": W}, [1, 3], out_shape=[1, 2])
    if not ok:
        with pytest.raises(ModelError, match="casts to element type"):
            load_model(path)
        return
    net = load_model(path)
    x = rng.normal(size=3)
    assert np.allclose(net(x), reference_output(path, x, [1, 3]), atol=1e-5)


def test_the_json_report_identifies_what_it_checked(policy_onnx, tmp_path):
    import hashlib
    import json

    from nnverify import __version__

    props = tmp_path / "p.yaml"
    props.write_text("properties:\n  - name: v\n    inputs: [[-1, 1], [-1, 1], [-1, 1], [-1, 1]]\n"
                     "    output: {range: {output: 0, min: -1000, max: 1000}}\n")
    out = tmp_path / "r.json"
    r = CliRunner().invoke(main, ["check", str(policy_onnx), str(props), "--output", "values", "-q", "--jobs", "1",
                                  "--json", str(out)])
    assert r.exit_code == 0, r.output
    report = json.loads(out.read_text())
    assert report["schema_version"] == 2 and report["nnverify_version"] == __version__
    assert report["model_sha256"] == hashlib.sha256(policy_onnx.read_bytes()).hexdigest()
    assert report["model_output"] == "values"


def test_gzipped_vnnlib_files_are_read(tmp_path):
    import gzip

    from helpers import DATA

    from nnverify.spec.yaml_file import load_property_file

    net = load_model(DATA / "test_tiny.onnx")
    plain = DATA / "test_tiny.vnnlib"
    packed = tmp_path / "test_tiny.vnnlib.gz"
    packed.write_bytes(gzip.compress(plain.read_bytes()))
    a, _ = load_property_file(plain, net)
    b, _ = load_property_file(packed, net)
    assert len(a) == len(b) and all(np.array_equal(p.domain[0].lower, q.domain[0].lower) for p, q in zip(a, b))
    broken = tmp_path / "broken.vnnlib.gz"
    broken.write_bytes(b"not gzip")
    with pytest.raises(Exception, match="cannot read the file"):
        load_property_file(broken, net)


def test_verify_checkpoint_records_each_bracket(tmp_path):
    from helpers import DATA

    from nnverify import VerifyOptions
    from nnverify.training import verify_checkpoint

    logged = {}
    report = verify_checkpoint(DATA.parent.parent / "examples" / "tiny" / "policy.onnx",
                               DATA.parent.parent / "examples" / "tiny" / "props.yaml",
                               VerifyOptions(timeout=5, jobs=1), record=logged.__setitem__, save_to=tmp_path / "r")
    names = [r.name for r in report.results]
    assert set(logged) == {f"verify/{n}/{k}" for n in names for k in ("lower", "upper", "gap", "violated")}
    for r in report.results:
        assert logged[f"verify/{r.name}/lower"] == r.violation_rate.lower
        assert logged[f"verify/{r.name}/violated"] == (1.0 if r.status.value == "violated" else 0.0)
    assert (tmp_path / "r" / "report.json").exists()


def test_the_progress_bar_draws_on_any_stream_and_clears():
    import io

    from nnverify import ProgressBar

    out = io.StringIO()
    bar = ProgressBar(stream=out)
    update = bar.for_property("p")
    update(0.1, 10, 0.5)  # within the first second: nothing
    assert out.getvalue() == ""
    update(0.5, 100, 1.5)
    assert out.getvalue().startswith("\rp") and "50.00% resolved" in out.getvalue()
    bar.clear()
    assert out.getvalue().endswith("\r") and not bar.drawn
    assert ProgressBar(enabled=False).for_property("p") is None


@pytest.mark.parametrize("case", ["clip_both", "clip_lo", "clip_hi", "max_const", "min_const_first", "clip_attr"])
def test_clip_max_min_with_constants_are_exact(tmp_path, rng, case):
    from nnverify import compute_bounds

    W = rng.normal(size=(3, 4)).astype(np.float32)
    c = rng.normal(size=4).astype(np.float32)
    lo, hi = np.array(-0.3, np.float32), np.array(0.45, np.float32)
    N = helper.make_node
    opset = 13
    inits = {"W": W}
    if case == "clip_both":
        tail, inits = [N("Clip", ["h", "lo", "hi"], ["y"])], {**inits, "lo": lo, "hi": hi}
    elif case == "clip_lo":
        tail, inits = [N("Clip", ["h", "lo"], ["y"])], {**inits, "lo": lo}
    elif case == "clip_hi":
        tail, inits = [N("Clip", ["h", "", "hi"], ["y"])], {**inits, "hi": hi}
    elif case == "max_const":
        tail, inits = [N("Max", ["h", "c"], ["y"])], {**inits, "c": c}
    elif case == "min_const_first":
        tail, inits = [N("Min", ["c", "h"], ["y"])], {**inits, "c": c}
    else:
        tail, opset = [N("Clip", ["h"], ["y"], min=-0.3, max=0.45)], 6
    nodes = [N("MatMul", ["x", "W"], ["h"]), *tail]
    graph = helper.make_graph(nodes, "g", [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 4])],
                              [onnx.numpy_helper.from_array(np.asarray(v), name=k) for k, v in inits.items()])
    path = tmp_path / f"{case}.onnx"
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)]), str(path))
    net = load_model(path)
    for _ in range(20):
        x = rng.normal(size=3).astype(np.float32).astype(np.float64)
        assert np.allclose(net(x), reference_output(path, x, [1, 3]), atol=1e-5)
    box_lo, box_hi = -np.ones(3), np.ones(3)
    b_lo, b_hi = compute_bounds(net, box_lo, box_hi, method="crown")
    y = net(box_lo + 2 * rng.random((2000, 3)))
    assert np.all(b_lo <= y.min(axis=0)) and np.all(y.max(axis=0) <= b_hi)
