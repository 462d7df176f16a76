"""Write policy.onnx: a tiny hand-made ReLU policy for the README's first run.

Inputs: x (position), target, gripper flag; outputs: logits of left, stay, right. It moves towards
the target, but a planted bug (``relu(x - 0.8)`` feeding the right logit) makes it push right at the
right wall when the target is close: a property that fails on part of its domain.

    python examples/tiny/make_policy.py      # rewrites examples/tiny/policy.onnx
"""

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

W1 = np.array([[1, -1, 0], [-1, 1, 0], [1, 0, 0], [0, 0, 1]], dtype=np.float32)  # x-t, t-x, x, g
B1 = np.array([0, 0, -0.8, 0], dtype=np.float32)
W2 = np.eye(4, dtype=np.float32)
B2 = np.zeros(4, dtype=np.float32)
W3 = np.array([[4, 0, 0, 0], [-3, -3, 0, 0.2], [0, 4, 5, 0]], dtype=np.float32)  # left, stay, right
B3 = np.array([-0.2, 0.3, 0.0], dtype=np.float32)


def build() -> onnx.ModelProto:
    inits = {"W1": W1, "B1": B1, "W2": W2, "B2": B2, "W3": W3, "B3": B3}
    nodes = [
        helper.make_node("Gemm", ["obs", "W1", "B1"], ["h1"], transB=1, name="fc1"),
        helper.make_node("Relu", ["h1"], ["r1"], name="relu1"),
        helper.make_node("Gemm", ["r1", "W2", "B2"], ["h2"], transB=1, name="fc2"),
        helper.make_node("Relu", ["h2"], ["r2"], name="relu2"),
        helper.make_node("Gemm", ["r2", "W3", "B3"], ["logits"], transB=1, name="fc3"),
    ]
    graph = helper.make_graph(
        nodes, "tiny_policy",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, [1, 3])],
        [helper.make_tensor_value_info("logits", TensorProto.FLOAT, [1, 3])],
        [numpy_helper.from_array(v, name=k) for k, v in inits.items()],
    )
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)], producer_name="nnverify-example")


if __name__ == "__main__":
    out = Path(__file__).with_name("policy.onnx")
    onnx.save(build(), str(out))
    print(f"wrote {out}")
