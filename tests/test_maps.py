"""Violation maps: the 2-D slice's statuses against the known boundary, sampled points, and the CLI."""

import numpy as np
import pytest
from click.testing import CliRunner
from helpers import DATA, onnx_model, random_net
from onnx import helper

from nnverify import Box, Property, violation_map
from nnverify.cli.main import main
from nnverify.errors import PropertyError
from nnverify.model.network import Dense, Network
from nnverify.report.maps import SAFE, UNKNOWN, VIOLATED
from nnverify.spec import Greater, NotArgmax


def _diagonal_net():
    # y0 = x0 + x2, y1 = x1: "y0 > y1" fails where x0 + x2 <= x1
    return Network((Dense(np.array([[1.0, 0, 1], [0, 1, 0]]), np.zeros(2)),))


def test_map_of_a_known_boundary():
    net = _diagonal_net()
    prop = Property.of("p", Box([0, 0, -1], [1, 1, 1]), Greater(0, 1), 2)
    vmap = violation_map(net, prop, dims=(0, 1), fixed={2: 0.25}, precision=1e-3, timeout=20)
    assert vmap.point[2] == 0.25 and vmap.extent == ((0.0, 1.0), (0.0, 1.0))
    # violated where x1 >= x0 + 0.25: a triangle of area 0.75^2 / 2
    assert vmap.area(VIOLATED) <= 0.28125 <= vmap.area(VIOLATED) + vmap.area(UNKNOWN)
    assert vmap.area(UNKNOWN) <= 1e-3
    for lo, hi, s in zip(vmap.lower, vmap.upper, vmap.status):
        corners = np.array([[lo[0], lo[1]], [lo[0], hi[1]], [hi[0], lo[1]], [hi[0], hi[1]]])
        bad = corners[:, 0] + 0.25 <= corners[:, 1]
        if s == SAFE:
            assert not bad.any()
        elif s == VIOLATED:
            assert bad.all()


def test_map_statuses_agree_with_samples_on_a_random_relu_net():
    rng = np.random.default_rng(17)  # a net whose slice is about half violated
    net = random_net(rng, [3, 12, 12, 3])
    prop = Property.of("q", Box([-1, -1, -1], [1, 1, 1]), NotArgmax(0), 3)
    vmap = violation_map(net, prop, dims=(2, 0), timeout=10)
    grid = vmap.grid(64)
    (x0, x1), (y0, y1) = vmap.extent
    xs = x0 + (np.arange(64) + 0.5) * (x1 - x0) / 64
    ys = y0 + (np.arange(64) + 0.5) * (y1 - y0) / 64
    X, Y = np.meshgrid(xs, ys)
    pts = np.tile(vmap.point, (X.size, 1))
    pts[:, 2], pts[:, 0] = X.ravel(), Y.ravel()
    bad = prop.violates(net(pts)).reshape(64, 64)
    assert not np.any(bad & (grid == SAFE))
    assert not np.any(~bad & (grid == VIOLATED))
    assert (grid == VIOLATED).any() and (grid == SAFE).any()


def test_map_rejects_bad_slices():
    net = _diagonal_net()
    prop = Property.of("p", Box([0, 0, -1], [1, 1, 1]), Greater(0, 1), 2)
    with pytest.raises(PropertyError, match="outside the property's box"):
        violation_map(net, prop, fixed={2: 3.0})
    with pytest.raises(PropertyError, match="two different inputs"):
        violation_map(net, prop, dims=(1, 1))
    with pytest.raises(PropertyError, match=r"input index 5 is out of range: the model has 3 inputs \(0\.\.2\)"):
        violation_map(net, prop, dims=(0, 5))
    with pytest.raises(PropertyError, match=r"fixed input 3 is out of range: the model has 3 inputs \(0\.\.2\)"):
        violation_map(net, prop, fixed={3: 0.0})
    with pytest.raises(PropertyError, match="input index 'x' must be a whole number"):
        violation_map(net, prop, dims=("x", 1))
    with pytest.raises(PropertyError, match="a map needs two inputs, got 3"):
        violation_map(net, prop, dims=(0, 1, 2))


def _identity_files(tmp_path):
    """An ONNX identity on two inputs and a property file with one property, ``half``: y0 > y1."""
    W = np.eye(2, dtype=np.float32)
    model = onnx_model(tmp_path / "id.onnx", [helper.make_node("MatMul", ["x", "W"], ["y"])], {"W": W}, [1, 2])
    props = tmp_path / "p.yaml"
    props.write_text("input_names: [a, b]\nproperties:\n  - name: half\n    inputs: [[0, 1], [0, 1]]\n"
                     "    output: {greater: {output: 0, than: 1}}\n")
    return model, props


def test_map_command_writes_an_image(tmp_path):
    pytest.importorskip("matplotlib")
    model, props = _identity_files(tmp_path)
    out = tmp_path / "map.png"
    r = CliRunner().invoke(main, ["map", str(model), str(props), "--x", "a", "--y", "1", "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert out.stat().st_size > 1000 and "half over a x b: violated" in r.output
    r = CliRunner().invoke(main, ["map", str(model), str(props), "--x", "c", "--y", "1", "-o", str(out)])
    assert r.exit_code == 2 and "neither an input index nor an input name" in r.output
    r = CliRunner().invoke(main, ["map", str(model), str(props), "--x", "0", "--y", "2", "-o", str(out)])
    assert r.exit_code == 2 and "error: --y 2 is out of range: the model has 2 inputs (0..1)" in r.output
    r = CliRunner().invoke(main, ["map", str(model), str(props), "--x", "0", "--y", "1", "--fix", "5=0",
                                  "-o", str(out)])
    assert r.exit_code == 2 and "error: --fix 5 is out of range: the model has 2 inputs (0..1)" in r.output
    r = CliRunner().invoke(main, ["map", str(model), str(props), "--property", "nope", "--x", "0", "--y", "1",
                                  "-o", str(out)])
    assert r.exit_code == 2 and "no property named 'nope'" in r.output


def test_map_command_reads_the_property_file_once(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    import nnverify.spec.yaml_file as yaml_file

    model, props = _identity_files(tmp_path)
    reads, real = [], yaml_file.load_yaml
    monkeypatch.setattr(yaml_file, "load_yaml", lambda path: reads.append(path) or real(path))
    out = tmp_path / "map.svg"
    r = CliRunner().invoke(main, ["map", str(model), str(props), "--x", "b", "--y", "a", "-o", str(out),
                                  "--timeout", "5"])
    assert r.exit_code == 0, r.output
    assert "half over b x a" in r.output and len(reads) == 1


def test_map_on_the_bundled_tiny_policy():
    import nnverify

    root = DATA.parents[1] / "examples" / "tiny"
    net = nnverify.load_model(root / "policy.onnx")
    prop = nnverify.load_properties(root / "props.yaml", net)[0]
    # the property fixes the gripper input, so the map over the two others is the whole property: its
    # areas must agree with the violation rate the README shows, [0.1464, 0.1473]
    vmap = violation_map(net, prop, dims=(0, 1), timeout=10, precision=1e-3)
    assert 0 < vmap.area(VIOLATED) <= 0.1474
    assert vmap.area(VIOLATED) + vmap.area(UNKNOWN) >= 0.1463
