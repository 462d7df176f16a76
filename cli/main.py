"""``nnverify check MODEL PROPS`` and ``nnverify info MODEL``.

Each command parses its arguments, calls one library function and formats what it returns. Errors
the library raises on purpose (``NNVerifyError``) become one line on stderr and exit code 2.
Exit codes of ``check``: 0 all verified, 1 some property violated, 3 none violated but some unknown.
"""

from __future__ import annotations

import json
import sys
import time

import click

import nnverify
from nnverify.bounds import METHODS
from nnverify.check import check as run_check
from nnverify.engine import VerifyOptions
from nnverify.errors import NNVerifyError
from nnverify.network import describe
from nnverify.split import SPLITS
from nnverify.vnncomp import result_text

COLUMNS = ("property", "status", "violation rate [lower, upper]", "estimate", "boxes", "seconds")


def _fail(message: str):
    click.echo(f"error: {message}", err=True)
    sys.exit(2)


def _rate(r) -> str:
    return f"[{r.lower:.4g}, {r.upper:.4g}]"


def _row(result) -> tuple:
    r = result.violation_rate
    est = f"{r.estimate:.4g}" if r.gap > 0 else "-"
    return (result.name, result.status.value, _rate(r), est, str(result.boxes), f"{result.seconds:.2f}")


class _Table:
    """Rows printed as they come, in columns sized from the property names."""

    def __init__(self, names):
        self.widths = [max([len(COLUMNS[0])] + [len(n) for n in names]), 8, 30, 8, 9, 7]

    def line(self, cells):
        return "  ".join(str(c).ljust(w) if i < 3 else str(c).rjust(w) for i, (c, w) in enumerate(zip(cells, self.widths)))


class _Progress:
    """A one-line progress bar on stderr, drawn only on a terminal and only once a run is long."""

    def __init__(self, enabled: bool):
        self.enabled = enabled and sys.stderr.isatty()
        self.drawn = False
        self.last = 0.0

    def for_property(self, name):
        if not self.enabled:
            return None

        def update(done, boxes, seconds):
            now = time.monotonic()
            if seconds < 1.0 or now - self.last < 0.2:
                return
            self.last = now
            filled = int(30 * min(max(done, 0.0), 1.0))
            bar = "#" * filled + "-" * (30 - filled)
            click.echo(f"\r{name[:30]:<30} [{bar}] {100 * done:6.2f}% resolved  {boxes:>10} boxes  {seconds:6.1f}s",
                       nl=False, err=True)
            self.drawn = True

        return update

    def clear(self):
        if self.drawn:
            click.echo("\r" + " " * 100 + "\r", nl=False, err=True)
            self.drawn = False


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(nnverify.__version__, prog_name="nnverify")
def main():
    """Sound verification of neural-network policies, with violation rates."""


@main.command()
@click.argument("model", type=click.Path(dir_okay=False))
@click.argument("props", type=click.Path(dir_okay=False))
@click.option("--method", default=VerifyOptions.method, show_default=True,
              type=click.Choice(sorted(METHODS)), help="bound method")
@click.option("--split", default=VerifyOptions.split, show_default=True,
              type=click.Choice(sorted(SPLITS)), help="split heuristic")
@click.option("--timeout", type=float, default=VerifyOptions.timeout, show_default=True,
              help="seconds per property")
@click.option("--max-depth", type=int, default=VerifyOptions.max_depth, show_default=True,
              help="bisections of one box before it is left unknown")
@click.option("--max-boxes", type=int, default=None, help="stop a property after bounding this many boxes")
@click.option("--precision", type=float, default=VerifyOptions.precision, show_default=True,
              help="stop once upper - lower violation rate <= this")
@click.option("--decide", is_flag=True, help="stop at the first counterexample or the proof")
@click.option("--complete", is_flag=True,
              help="decide boxes left at --max-depth exactly with a MILP (ReLU networks; HiGHS via cvxpy)")
@click.option("--seed", type=int, default=0, show_default=True, help="seed of the sampling")
@click.option("--jobs", "-j", type=click.IntRange(min=1), default=None,
              help="processes that bound each batch  [default: every core on Linux, else 1]")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="write a JSON report here")
@click.option("--vnncomp-result", "vnncomp_path", type=click.Path(dir_okay=False),
              help="write a VNN-COMP result file (unsat, sat with the counterexample, unknown, timeout); "
                   "implies --decide")
@click.option("--quiet", "-q", is_flag=True, help="print nothing but errors (use the exit code or --json)")
def check(model, props, method, split, timeout, max_depth, max_boxes, precision, decide, complete, seed, jobs,
          json_path, vnncomp_path, quiet):
    """Check every property of PROPS (.yaml, .yml or .vnnlib) on MODEL (.onnx).

    Exit code: 0 all verified, 1 some property violated, 3 none violated but some unknown,
    2 bad input.
    """
    try:
        opts = VerifyOptions(method=method, split=split, timeout=timeout, max_depth=max_depth,
                             max_boxes=max_boxes, precision=precision, decide=decide or bool(vnncomp_path),
                             complete=complete, seed=seed, jobs=jobs).check()
        net = nnverify.load_model(model)
        properties = nnverify.load_properties(props, net)
    except NNVerifyError as e:
        _fail(str(e))
    progress = _Progress(not quiet)
    table = _Table([p.name for p in properties])
    if not quiet:
        click.echo(table.line(COLUMNS))

    def on_result(result):
        progress.clear()
        if not quiet:
            click.echo(table.line(_row(result)))

    try:
        report = run_check(net, props, opts, on_result=on_result, progress=progress.for_property)
    except NNVerifyError as e:
        progress.clear()
        _fail(str(e))
    except KeyboardInterrupt:  # outside the search itself (which stops cleanly): nothing sound to show
        progress.clear()
        click.echo("interrupted", err=True)
        sys.exit(130)
    progress.clear()
    report = type(report)(str(model), str(props), report.options, report.results, report.interrupted)
    if not quiet:
        _summary(report)
    outputs = []
    if json_path:
        outputs.append((json_path, "the JSON report", lambda f: json.dump(report.to_json(), f, indent=2)))
    if vnncomp_path:
        outputs.append((vnncomp_path, "the VNN-COMP result", lambda f: f.write(result_text(report))))
    for path, what, write in outputs:
        try:
            with open(path, "w") as f:
                write(f)
        except OSError as e:
            _fail(f"{path}: cannot write {what} ({e.strerror})")
    sys.exit(report.exit_code)


def _summary(report):
    for r in report.results:
        cex = r.counterexample
        if cex is not None:
            x = ", ".join(f"{v:.6g}" for v in cex.input)
            y = ", ".join(f"{v:.6g}" for v in cex.output)
            click.echo(f"counterexample for {r.name}: input [{x}] -> output [{y}]")
    counts = {s: sum(r.status.value == s for r in report.results) for s in ("verified", "violated", "unknown")}
    gaps = [r for r in report.results if r.status.value != "verified" and r.violation_rate.gap > 0]
    line = (f"{len(report.results)} properties: {counts['verified']} verified, {counts['violated']} violated, "
            f"{counts['unknown']} unknown")
    if report.interrupted:
        line += " (interrupted: the last result is partial, later properties were not checked)"
    click.echo(line)
    why = {"precision": "--precision reached", "timeout": "--timeout reached", "max_boxes": "--max-boxes reached",
           "max_depth": "--max-depth reached", "interrupted": "interrupted", "decided": "--decide: status known"}
    for r in gaps:
        click.echo(f"note: {r.name}: the rate is bounded in [{r.violation_rate.lower:.4g}, "
                   f"{r.violation_rate.upper:.4g}] ({why.get(r.stop_reason, r.stop_reason)}); "
                   "its 'estimate' is statistical, from uniform samples of the undecided part")


def _input_index(value: str, names: list, n: int, flag: str) -> int:
    if value in names:
        return names.index(value)
    try:
        i = int(value)
    except ValueError:
        known = f"; the property file names {', '.join(names)}" if names else ""
        raise NNVerifyError(f"{flag} {value!r} is neither an input index nor an input name{known}") from None
    if not 0 <= i < n:
        raise NNVerifyError(f"{flag} {i} is out of range: the model has {n} inputs (0..{n - 1})")
    return i


@main.command("map")
@click.argument("model", type=click.Path(dir_okay=False))
@click.argument("props", type=click.Path(dir_okay=False))
@click.option("--property", "name", help="the property to map (default: the file's only/first one)")
@click.option("--x", "x", required=True, help="input on the horizontal axis (index or name)")
@click.option("--y", "y", required=True, help="input on the vertical axis (index or name)")
@click.option("--fix", multiple=True, metavar="INPUT=VALUE",
              help="fix another input (default: the centre of the property's box); repeatable")
@click.option("--method", default=VerifyOptions.method, show_default=True, type=click.Choice(sorted(METHODS)))
@click.option("--timeout", type=float, default=VerifyOptions.timeout, show_default=True, help="seconds")
@click.option("--precision", type=float, default=1e-3, show_default=True,
              help="stop once the undecided share of the map is below this")
@click.option("--output", "-o", type=click.Path(dir_okay=False), required=True,
              help="image to write (.png, .pdf, .svg)")
def map_command(model, props, name, x, y, fix, method, timeout, precision, output):
    """Draw where PROPS' property is proved safe, proved violated or unknown over two inputs of MODEL,
    the other inputs fixed."""
    from nnverify.maps import UNKNOWN, VIOLATED, plot_map, violation_map
    from nnverify.yaml_spec import input_names

    try:
        net = nnverify.load_model(model)
        properties = nnverify.load_properties(props, net)
        names = input_names(props)
        if name is None:
            prop = properties[0]
        else:
            prop = next((p for p in properties if p.name == name), None)
            if prop is None:
                raise NNVerifyError(f"no property named {name!r} in {props}; it has "
                                    f"{', '.join(p.name for p in properties)}")
        dims = (_input_index(x, names, net.n_inputs, "--x"), _input_index(y, names, net.n_inputs, "--y"))
        fixed = {}
        for item in fix:
            key, sep, value = item.partition("=")
            if not sep:
                raise NNVerifyError(f"--fix {item!r}: expected INPUT=VALUE")
            try:
                fixed[_input_index(key.strip(), names, net.n_inputs, "--fix")] = float(value)
            except ValueError:
                raise NNVerifyError(f"--fix {item!r}: {value!r} is not a number") from None
        vmap = violation_map(net, prop, dims, fixed, method=method, timeout=timeout, precision=precision)
        import matplotlib

        matplotlib.use("Agg")
        ax = plot_map(vmap, names=names or None)
        ax.figure.savefig(output, dpi=150, bbox_inches="tight")
    except NNVerifyError as e:
        _fail(str(e))
    except ImportError:
        _fail("drawing a map needs matplotlib: pip install matplotlib")
    label = [names[d] if names else f"input {d}" for d in dims]
    click.echo(f"{prop.name} over {label[0]} x {label[1]}: violated {vmap.area(VIOLATED):.2%}, "
               f"unknown {vmap.area(UNKNOWN):.2%}, safe {1 - vmap.area(VIOLATED) - vmap.area(UNKNOWN):.2%} "
               f"({vmap.result.boxes} boxes, {vmap.result.seconds:.1f} s); wrote {output}")


@main.command()
@click.argument("model", type=click.Path(dir_okay=False))
def info(model):
    """Print the layers, shapes and parameter count of MODEL."""
    try:
        click.echo(describe(nnverify.load_model(model)))
    except NNVerifyError as e:
        _fail(str(e))


if __name__ == "__main__":
    main()
