"""``check_file``: a model file and a property file in, a report out (the one call behind the CLI)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from nnverify.model.load import load_model
from nnverify.search.engine import VerifyOptions, verify
from nnverify.spec.yaml_file import load_properties


@dataclass(frozen=True, eq=False)
class Report:
    model: str
    properties_file: str
    options: VerifyOptions
    results: tuple
    interrupted: bool = False

    @property
    def exit_code(self) -> int:
        """0 all verified, 1 some property violated, 3 none violated but some unknown (or interrupted).
        The CLI adds 2 (bad input), 4 (internal error) and 130 (interrupted before any result)."""
        statuses = {r.status.value for r in self.results}
        if "violated" in statuses:
            return 1
        if "unknown" in statuses or self.interrupted:
            return 3
        return 0

    def to_json(self) -> dict:
        from dataclasses import asdict

        return {
            "model": self.model,
            "properties_file": self.properties_file,
            "method": self.options.method,
            "options": asdict(self.options),
            "interrupted": self.interrupted,
            "results": [r.to_json() for r in self.results],
        }


def check_file(model, properties, options: VerifyOptions | None = None, on_result=None, progress=None) -> Report:
    """Verify every property of a ``.yaml``/``.vnnlib`` file (or a sequence of :class:`Property`) on a
    model (a path, or anything :func:`nnverify.load_model` takes).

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
        for p in props:
            p.check_model(net)
    results = []
    interrupted = False
    try:
        for prop in props:
            result = verify(net, prop, opts, progress(prop.name) if progress else None)
            results.append(result)
            if on_result is not None:
                on_result(result)
            if result.stop_reason == "interrupted":
                interrupted = True
                break
    except KeyboardInterrupt:  # between two properties, outside the search (which stops by itself)
        if not results:
            raise
        interrupted = True
    return Report(_label(model), _label(properties), opts, tuple(results), interrupted)


def _label(source) -> str:
    """What a report calls its model or property file: the path, or the kind of object given."""
    return str(source) if isinstance(source, (str, Path)) else type(source).__name__
