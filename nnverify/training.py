"""Verification inside a training loop: a policy's violation-rate brackets, logged as it learns.

:func:`verify_checkpoint` is the plain function for any loop: it verifies the current policy on a
property file and hands each property's bracket to ``record(key, value)`` (a TensorBoard
``SummaryWriter.add_scalar`` bound to a step, ``wandb.log``, a dict's ``__setitem__`` ...), then
returns the :class:`~nnverify.report.run.Report`. :class:`nnverify.sb3.VerifyCallback` does the same
every N steps inside Stable-Baselines3's ``learn``, through SB3's logger (TensorBoard, CSV, stdout).

Each property logs, under ``{prefix}/{name}/``: ``lower`` and ``upper`` (the sound bracket of its
violation rate), ``gap`` (their difference: what the budget left undecided) and ``violated`` (1.0 for
a confirmed counterexample, else 0.0). A budget that runs out widens the bracket; it never turns
unknown into safe.
"""

from __future__ import annotations

import json
from pathlib import Path

from nnverify.model.load import load_model
from nnverify.report.result import Status
from nnverify.report.run import Report, check_file
from nnverify.search.engine import VerifyOptions

DEFAULT_OPTIONS = VerifyOptions(timeout=10.0, jobs=1)  #: a training loop's budget: 10 s a property, one core


def verify_checkpoint(model, properties, options: VerifyOptions | None = None, record=None, prefix: str = "verify",
                      example_input=None, save_to=None, normalize=None) -> Report:
    """Verify ``model`` (a :class:`~nnverify.Network`, an ONNX path, a torch module with
    ``example_input``, an SB3 algorithm or policy; behind the observation normalisation
    ``normalize``, see :func:`~nnverify.load_model`) on ``properties`` (a property file's path, or
    :class:`~nnverify.Property` values); call ``record(key, value)`` for each logged number (see the
    module docstring); with ``save_to`` (a directory), write the JSON report there as
    ``report.json``. Returns the report."""
    net = load_model(model, example_input=example_input, normalize=normalize)
    report = check_file(net, properties, options or DEFAULT_OPTIONS, model_name=_label(model))
    if record is not None:
        for key, value in scalars(report, prefix).items():
            record(key, value)
    if save_to is not None:
        folder = Path(save_to)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "report.json").write_text(json.dumps(report.to_json(), indent=2))
    return report


def scalars(report: Report, prefix: str = "verify") -> dict:
    """The numbers :func:`verify_checkpoint` logs, by key."""
    out = {}
    for r in report.results:
        rate = r.violation_rate
        key = f"{prefix}/{r.name}"
        out[f"{key}/lower"] = rate.lower
        out[f"{key}/upper"] = rate.upper
        out[f"{key}/gap"] = rate.gap
        out[f"{key}/violated"] = 1.0 if r.status is Status.VIOLATED else 0.0
    return out


def _label(model) -> str:
    return str(model) if isinstance(model, (str, Path)) else type(getattr(model, "policy", model)).__name__
