"""nnverify: sound verification of neural-network policies, with violation rates.

    import nnverify
    net = nnverify.load_model("policy.onnx")
    for prop in nnverify.load_properties("props.yaml", net):
        print(nnverify.verify(net, prop))

* models: :func:`load_model` (ONNX files, torch ``nn.Sequential``) builds a :class:`Network`;
* bounds: :func:`bounds` (``method="interval"``);
* properties: :class:`Property` over :class:`Box` es, from :func:`load_properties` (YAML, VNN-LIB);
* verification: :func:`verify` with :class:`VerifyOptions` gives a :class:`Result` with a
  :class:`Status` and the violation rate; :func:`check` runs a whole property file;
* maps: :func:`violation_map` shows where over two inputs a property is safe, violated or unknown.
"""

from nnverify.bounds import bounds
from nnverify.check import check
from nnverify.engine import VerifyOptions, verify
from nnverify.errors import NNVerifyError
from nnverify.load import load_model
from nnverify.maps import ViolationMap, violation_map
from nnverify.network import Network
from nnverify.result import Result, Status
from nnverify.spec import Box, Property
from nnverify.yaml_spec import load_properties

__all__ = [
    "Box", "NNVerifyError", "Network", "Property", "Result", "Status", "VerifyOptions",
    "ViolationMap", "bounds", "check", "load_model", "load_properties", "verify", "violation_map",
]
__version__ = "0.1.0"
