"""``check_file``: a model and a property file in, a :class:`Report` out (the one call behind ``nnverify
check``)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from nnverify.model.load import load_model
from nnverify.report.result import Status, StopReason
from nnverify.search.engine import VerifyOptions, verify
from nnverify.spec.yaml_file import load_properties

SCHEMA_VERSION = 2  #: of the JSON report (2: schema, nnverify and model identification, folded outputs)


@dataclass(frozen=True, eq=False)
class Report:
    """The results of a property file's properties, in the file's order, and what they were run on.
    ``model`` and ``properties_file`` are labels (the paths, as the CLI gives them)."""

    model: str
    properties_file: str
    options: VerifyOptions
    results: tuple
    interrupted: bool = False
    model_sha256: str = ""  #: the SHA-256 of the model file, when it was read from one
    model_output: str = ""  #: the name of the model output verified

    @property
    def exit_code(self) -> int:
        """0 all verified, 1 some property violated, 3 none violated but some unknown (or interrupted).
        The CLI adds 2 (bad input), 4 (internal error) and 130 (interrupted before any result)."""
        statuses = {r.status for r in self.results}
        if Status.VIOLATED in statuses:
            return 1
        if Status.UNKNOWN in statuses or self.interrupted:
            return 3
        return 0

    def to_json(self) -> dict:
        from nnverify import __version__

        return {
            "schema_version": SCHEMA_VERSION,
            "nnverify_version": __version__,
            "model": self.model,
            "model_sha256": self.model_sha256 or None,
            "model_output": self.model_output or None,
            "properties_file": self.properties_file,
            "method": self.options.method,
            "options": asdict(self.options),
            "interrupted": self.interrupted,
            "results": [r.to_json() for r in self.results],
        }


def check_file(model, properties, options: VerifyOptions | None = None, on_result=None, progress=None, *,
               model_name: str | None = None, properties_name: str | None = None) -> Report:
    """Verify every property of a property file on a model.

    ``model`` is a :class:`~nnverify.Network` or anything :func:`nnverify.load_model` takes (an ONNX
    path, a torch module); ``properties`` a sequence of :class:`~nnverify.Property` (as
    :func:`nnverify.load_properties` gives them) or the path of a ``.yaml``/``.yml``/``.vnnlib`` file.
    What is given loaded is used as it is. ``model_name`` and ``properties_name`` label the report
    (default: the path given, or the kind of object).

    ``on_result(result)`` is called after each property; ``progress(name)`` returns a progress callback
    for that property (or None). A Ctrl-C stops the run after the property in hand, whose sound partial
    result is kept; one that comes before the first result is raised (KeyboardInterrupt).
    """
    opts = (options or VerifyOptions()).validated()
    net = load_model(model)
    if isinstance(properties, (str, Path)):
        props = load_properties(properties, net)
    else:
        props = tuple(properties)
        for p in props:  # every misfit before the first search (verify checks each again, cheaply)
            p.check_model(net)
    results = []
    interrupted = False
    try:
        for prop in props:
            result = verify(net, prop, opts, progress(prop.name) if progress else None)
            results.append(result)
            if on_result is not None:
                on_result(result)
            if result.stop_reason == StopReason.INTERRUPTED:
                interrupted = True
                break
    except KeyboardInterrupt:  # between two properties, outside the search (which stops by itself)
        if not results:
            raise
        interrupted = True
    return Report(_label(model) if model_name is None else model_name,
                  _label(properties) if properties_name is None else properties_name,
                  opts, tuple(results), interrupted, net.sha256, net.output_name)


def _label(source) -> str:
    """What a report calls its model or property file by default: the path, or the kind of object given."""
    return str(source) if isinstance(source, (str, Path)) else type(source).__name__
