"""nnverify: sound verification of neural-network policies, with violation rates.

    import nnverify
    net = nnverify.load_model("policy.onnx")
    for prop in nnverify.load_properties("props.yaml", net):
        print(nnverify.verify(net, prop))

* models: :func:`load_model` (ONNX files, torch ``nn.Sequential``) builds a :class:`Network`
  (:mod:`nnverify.model`);
* bounds: :func:`compute_bounds` (``method="interval"``, ``"linear"``, ``"crown"``, ``"alpha"``; :mod:`nnverify.bounds`);
* properties: :class:`Property` over :class:`Box` es, from :func:`load_properties` (YAML, VNN-LIB;
  :mod:`nnverify.spec`);
* verification: :func:`verify` with :class:`VerifyOptions` gives a :class:`Result` with a
  :class:`Status` and the violation rate (:mod:`nnverify.search`); :func:`check_file` runs a whole
  property file and gives a :class:`Report` (:mod:`nnverify.report`);
* maps: :func:`violation_map` shows where over two inputs a property is safe, violated or unknown.

See docs/architecture.md for the layers and what each package owns.
"""

from nnverify.bounds import compute_bounds
from nnverify.errors import NNVerifyError
from nnverify.model import Network, load_model
from nnverify.report.maps import ViolationMap, violation_map
from nnverify.report.progress import ProgressBar
from nnverify.report.result import Result, Status, StopReason
from nnverify.report.run import Report, check_file
from nnverify.search.engine import VerifyOptions, verify
from nnverify.spec import Box, Property
from nnverify.spec.yaml_file import load_properties

__all__ = [
    "Box", "NNVerifyError", "Network", "ProgressBar", "Property", "Report", "Result", "Status", "StopReason", "VerifyOptions",
    "ViolationMap", "check_file", "compute_bounds", "load_model", "load_properties", "verify", "violation_map",
]
__version__ = "0.1.0"
