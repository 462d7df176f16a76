"""The ``nnverify`` command line (``python -m nnverify`` is the same), three commands:

* ``nnverify check MODEL PROPS``: verify every property of a ``.yaml``/``.yml``/``.vnnlib`` file on an
  ONNX model (:func:`nnverify.check_file`) and print a table of statuses and violation rates, with
  ``--json`` a report and with ``--vnncomp-result`` the VNN-COMP answer;
* ``nnverify map MODEL PROPS --x I --y J -o IMAGE``: draw where one property is proved safe, proved
  violated or unknown over two inputs, the others fixed (:func:`nnverify.violation_map`);
* ``nnverify info MODEL``: print a model's layers, shapes and parameter count.

Each command parses its arguments, calls one library function and formats what it returns. Whatever
goes wrong ends in one line on stderr and an exit code, the same for every command:

* ``0`` done: every property verified (``check``), the map drawn (``map``), the model described (``info``);
* ``1`` (``check``) some property violated: a confirmed counterexample, and nothing else;
* ``3`` (``check``) none violated but some unknown (a budget ran out, or the run was interrupted after
  results);
* ``2`` bad input or usage: ``error: ...`` (an ``NNVerifyError`` the library raised, or a click usage
  error);
* ``4`` an internal error, a bug: ``internal error: <type>: <message> (please report; --debug shows the
  traceback)``; ``nnverify --debug COMMAND ...`` prints the traceback;
* ``130`` interrupted (Ctrl-C or SIGTERM) before any result: ``interrupted``. Once ``check`` has results,
  an interrupt stops the property in hand, its sound partial result is printed, and the code is 1 or 3;
* ``141`` stdout was closed early (a broken pipe, as in ``nnverify check ... | head -1``).
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import traceback
import warnings
from pathlib import Path

import click

import nnverify
from nnverify.bounds import METHODS
from nnverify.errors import NNVerifyError, OptionsError, PropertyError
from nnverify.model.network import describe
from nnverify.report.progress import ProgressBar
from nnverify.report.result import Status, StopReason
from nnverify.report.run import check_file
from nnverify.report.vnncomp import result_text
from nnverify.search.engine import VerifyOptions
from nnverify.search.pools import check_ray_address, ray_cluster
from nnverify.search.split import SPLITS
from nnverify.spec.indices import check_index
from nnverify.spec.yaml_file import load_property_file

COLUMNS = ("property", "status", "violation rate [lower, upper]", "estimate", "boxes", "seconds")
BAD_INPUT, INTERNAL, INTERRUPTED, BROKEN_PIPE = 2, 4, 130, 141
IMAGE_SUFFIXES = (".png", ".pdf", ".svg")
_SECONDS = click.FloatRange(min=0, min_open=True)
_SHARE = click.FloatRange(0, 1)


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


def _Progress(enabled: bool) -> ProgressBar:
    """The CLI's bar: on stderr, only on a terminal."""
    return ProgressBar(enabled and sys.stderr.isatty())


# ---- the entry point: every outcome is an exit code and at most one line on stderr ----


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


class _Group(click.Group):
    """A click group whose ``main`` maps every outcome to the exit codes of the module docstring.

    ``nnverify.cli.main:main`` (the console script) and click's ``CliRunner`` both call ``main``."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        code = self.run(sys.argv[1:] if args is None else list(args), prog_name or "nnverify", complete_var,
                        extra)
        if standalone_mode:
            sys.exit(code)
        return code

    def run(self, args, prog_name, complete_var, extra) -> int:
        shell_completion = getattr(self, "_main_shell_completion", None)
        if shell_completion is not None:
            shell_completion(extra, prog_name, complete_var)
        handles = threading.current_thread() is threading.main_thread()  # only there can a handler be set
        previous = signal.signal(signal.SIGTERM, _raise_interrupt) if handles else None  # SIGTERM as Ctrl-C
        ctx = None
        try:
            ctx = self.make_context(prog_name, args, **extra)
            with ctx, warnings.catch_warnings():
                # numpy's overflow warnings are expected at the edges (and handled: they prove nothing)
                warnings.simplefilter("ignore", RuntimeWarning)
                self.invoke(ctx)
            return 0
        except click.exceptions.Exit as e:
            return e.exit_code
        except SystemExit as e:
            return e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        except getattr(click.exceptions, "NoArgsIsHelpError", ()) as e:  # click >= 8.2: bare ``nnverify``
            e.show()
            return BAD_INPUT
        except click.ClickException as e:
            hint = f" (try '{e.ctx.command_path} --help')" if getattr(e, "ctx", None) is not None else ""
            click.echo(f"error: {_one_line(e.format_message()).rstrip('.')}{hint}", err=True)
            return BAD_INPUT
        except (KeyboardInterrupt, click.Abort):
            click.echo("interrupted", err=True)
            return INTERRUPTED
        except NNVerifyError as e:
            click.echo(f"error: {_one_line(e)}", err=True)
            return BAD_INPUT
        except BrokenPipeError:
            try:  # no more output, and none when Python flushes stdout at exit
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            except (OSError, ValueError, AttributeError):  # pragma: no cover - stdout without a descriptor
                pass
            return BROKEN_PIPE
        except Exception as e:
            debug = bool(ctx.params.get("debug")) if ctx is not None else "--debug" in args
            if debug:
                traceback.print_exc()
            what = ": ".join([type(e).__name__] + [_one_line(e)[:500]] * bool(str(e)))
            click.echo(f"internal error: {what} (please report; --debug shows the traceback)", err=True)
            return INTERNAL
        finally:
            if handles:
                signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(nnverify.__version__, prog_name="nnverify")
@click.option("--debug", is_flag=True, help="on an internal error, print its traceback")
def main(debug):
    """Sound verification of neural-network policies, with violation rates.

    Exit codes: 0 all verified, 1 some property violated, 3 none violated but some unknown, 2 bad
    input, 4 internal error (a bug: please report it), 130 interrupted before any result.
    """


def _distinct_outputs(outputs, inputs) -> None:
    """Refuse an output path that is one of the run's inputs, or the path of another output."""
    seen = {}
    for path in inputs:
        seen[os.path.realpath(path)] = None
    for path, flag in outputs:
        if path is None:
            continue
        key = os.path.realpath(path)
        if key in seen:
            other = seen[key]
            raise OptionsError(f"{flag} {path}: " + ("it is an input of this run" if other is None else
                                                    f"it is also the path of {other}"))
        seen[key] = flag


def _writable(path, flag: str) -> None:
    """Refuse an output path that cannot be written, before a run that would end by writing it. An
    existing file is opened for appending (so left as it is); a new one is created and removed."""
    if path is None:
        return
    p = Path(path)
    try:
        if p.is_dir():
            raise IsADirectoryError(21, "Is a directory")
        if p.exists():
            if p.is_file():
                open(p, "a").close()
            elif not os.access(p, os.W_OK):
                raise PermissionError(13, "Permission denied")
        else:
            open(p, "x").close()
            p.unlink()
    except OSError as e:
        raise OptionsError(f"{flag} {path}: cannot write here ({e.strerror or e})") from None


def _jobs(jobs, quiet):
    """``--jobs`` capped at the cores this process may run on, with a warning."""
    if jobs is None:
        return None
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    if jobs > cores:
        if not quiet:
            click.echo(f"warning: --jobs {jobs} is more than the {cores} cores this process may run on; "
                       f"using {cores}", err=True)
        return cores
    return jobs


def _ray_option(help_text: str):
    """``--ray [ADDRESS]``: a Ray cluster's address (see nnverify.search.pools.RAY_ADDRESS); bare, ``local``."""
    return click.option("--ray", "ray", is_flag=False, flag_value="local", default=None, metavar="[ADDRESS]",
                        help=help_text)


_OUTPUT_HELP = ("the model output (or any tensor) to verify, for a graph with several outputs (an exported "
                "policy's actions, values, log-probabilities); nodes that do not feed it are not read")


@main.command()
@click.argument("model", type=click.Path(dir_okay=False))
@click.argument("props", type=click.Path(dir_okay=False))
@click.option("--method", default=VerifyOptions.method, show_default=True,
              type=click.Choice(sorted(METHODS)), help="bound method")
@click.option("--split", default=VerifyOptions.split, show_default=True,
              type=click.Choice(sorted(SPLITS)), help="split heuristic")
@click.option("--timeout", type=_SECONDS, default=VerifyOptions.timeout, show_default=True,
              help="seconds per property")
@click.option("--max-depth", type=click.IntRange(min=0), default=VerifyOptions.max_depth, show_default=True,
              help="bisections of one box before it is left unknown")
@click.option("--max-boxes", type=click.IntRange(min=1), default=None,
              help="stop a property after bounding this many boxes")
@click.option("--precision", type=_SHARE, default=VerifyOptions.precision, show_default=True,
              help="stop once upper - lower violation rate <= this")
@click.option("--decide", is_flag=True, help="stop at the first counterexample or the proof")
@click.option("--complete", is_flag=True,
              help="decide boxes left at --max-depth exactly with a MILP (ReLU networks; HiGHS via cvxpy)")
@click.option("--partial/--no-partial", default=True, show_default=True,
              help="count the proved parts of undecided boxes (crown bounds; the bracket closes faster)")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="seed of the sampling")
@click.option("--jobs", "-j", type=click.IntRange(min=1), default=None,
              help="processes that bound each batch, at most the cores  [default: every core on Linux, else 1]")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), help="write a JSON report here")
@click.option("--vnncomp-result", "vnncomp_path", type=click.Path(dir_okay=False),
              help="write a VNN-COMP result file (unsat, sat with the counterexample, unknown, timeout); "
                   "implies --decide")
@click.option("--quiet", "-q", is_flag=True, help="print nothing but errors (use the exit code or --json)")
@click.option("--output", "output", metavar="NAME", default=None, help=_OUTPUT_HELP)
@_ray_option("bound each batch on actors of a Ray cluster, cut into --jobs parts (default: its CPUs): auto (the "
             "one started here with `ray start --head`), ray://HOST:PORT (Ray Client), HOST:PORT, or no value: a "
             "cluster of this machine (put a bare --ray after the paths; see docs/scale-out.md)")
def check(model, props, method, split, timeout, max_depth, max_boxes, precision, decide, complete, partial, seed,
          jobs, json_path, vnncomp_path, quiet, output, ray):
    """Check every property of PROPS (.yaml, .yml or .vnnlib) on MODEL (.onnx).

    Exit code: 0 all verified, 1 some property violated, 3 none violated but some unknown,
    2 bad input, 4 internal error, 130 interrupted before any result.
    """
    _distinct_outputs(((json_path, "--json"), (vnncomp_path, "--vnncomp-result")), (model, props))
    _writable(json_path, "--json")
    _writable(vnncomp_path, "--vnncomp-result")
    if ray is not None:
        check_ray_address(ray)
    opts = VerifyOptions(method=method, split=split, timeout=timeout, max_depth=max_depth,
                         max_boxes=max_boxes, precision=precision, decide=decide or bool(vnncomp_path),
                         complete=complete, partial=partial, seed=seed,
                         jobs=_jobs(jobs, quiet) if ray is None else jobs,  # parts of a batch, on Ray
                         executor=VerifyOptions.executor if ray is None else "ray").validated()
    net = nnverify.load_model(model, output=output)
    properties = nnverify.load_properties(props, net)  # loaded once: check_file takes them as they are
    if ray is not None:  # in the cluster until the command ends
        click.get_current_context().with_resource(ray_cluster(ray))
    progress = _Progress(not quiet)
    table = _Table([p.name for p in properties])
    if not quiet:
        click.echo(table.line(COLUMNS))

    def on_result(result):
        progress.clear()
        if not quiet:
            click.echo(table.line(_row(result)))

    try:
        report = check_file(net, properties, opts, on_result=on_result, progress=progress.for_property,
                            model_name=str(model), properties_name=str(props))
    except PropertyError as e:  # found by the search (boxes that fix different inputs ...): name the file
        raise PropertyError(f"{props}: {e}") from None
    finally:
        progress.clear()
    if not quiet:
        _summary(report)
    outputs = []
    if json_path:
        outputs.append((json_path, "--json", lambda f: json.dump(report.to_json(), f, indent=2)))
    if vnncomp_path:
        outputs.append((vnncomp_path, "--vnncomp-result", lambda f: f.write(result_text(report))))
    for path, flag, write in outputs:
        try:
            with open(path, "w") as f:
                write(f)
        except OSError as e:
            raise OptionsError(f"{flag} {path}: cannot write here ({e.strerror or e})") from None
    sys.exit(report.exit_code)


_WHY = {StopReason.PRECISION: "--precision reached", StopReason.TIMEOUT: "--timeout reached",
        StopReason.MAX_BOXES: "--max-boxes reached", StopReason.MAX_DEPTH: "--max-depth reached",
        StopReason.MEMORY: "boxes set aside to bound memory",
        StopReason.INTERRUPTED: "interrupted", StopReason.DECIDED: "--decide: status known"}


_BUDGETS = (StopReason.TIMEOUT, StopReason.MAX_BOXES, StopReason.INTERRUPTED)


def _summary(report):
    for r in report.results:
        cex = r.counterexample
        if cex is not None:
            x = ", ".join(f"{v:.6g}" for v in cex.input)
            y = ", ".join(f"{v:.6g}" for v in cex.output)
            click.echo(f"counterexample for {r.name}: input [{x}] -> output [{y}]")
    counts = {s: sum(r.status == s for r in report.results) for s in Status}
    gaps = [r for r in report.results if r.status != Status.VERIFIED and r.violation_rate.gap > 0]
    line = (f"{len(report.results)} properties: {counts[Status.VERIFIED]} verified, "
            f"{counts[Status.VIOLATED]} violated, {counts[Status.UNKNOWN]} unknown")
    if report.interrupted:
        line += " (interrupted: the last result is partial, later properties were not checked)"
    click.echo(line)
    for r in gaps:
        why = _WHY.get(r.stop_reason, r.stop_reason.value)
        if r.gap_order is not None and r.stop_reason in _BUDGETS:  # how much more a bigger budget buys
            why += (f"; the gap fell like boxes^-{r.gap_order:.2f}: halving it would take about "
                    f"{2.0 ** (1.0 / r.gap_order):.2g}x the boxes")
        click.echo(f"note: {r.name}: the rate is bounded in [{r.violation_rate.lower:.4g}, "
                   f"{r.violation_rate.upper:.4g}] ({why}); "
                   "its 'estimate' is statistical, from uniform samples of the undecided part")


def _input_index(value: str, names: list, n: int, flag: str) -> int:
    """The input ``value`` names (a name of the property file's ``input_names``, or an index)."""
    if value in names:
        return names.index(value)
    try:
        i = int(value)
    except ValueError:
        known = f"; the property file names {', '.join(names)}" if names else ""
        raise OptionsError(f"{flag} {value!r} is neither an input index nor an input name{known}") from None
    try:
        return check_index(i, n, "input", label=flag)
    except PropertyError as e:
        raise OptionsError(str(e)) from None


def _image_output(image) -> None:
    """Refuse ``--image`` before the map is computed: an unknown image suffix, no matplotlib, or a path
    that cannot be written."""
    suffix = Path(image).suffix.lower()
    if suffix not in IMAGE_SUFFIXES:
        raise OptionsError(f"--image {image}: expected a {', '.join(IMAGE_SUFFIXES)} file, got "
                           f"{repr(suffix) if suffix else 'no suffix'}")
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise OptionsError("drawing a map needs matplotlib: pip install matplotlib") from None
    _writable(image, "--image")


@main.command("study")
@click.argument("paths", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--out", "out", type=click.Path(file_okay=False), required=True,
              help="folder of the results (one file per pair) and the summary")
@click.option("--resume/--no-resume", default=True, show_default=True,
              help="keep the results already in --out that were made with the same options")
@click.option("--method", default=VerifyOptions.method, show_default=True, type=click.Choice(sorted(METHODS)))
@click.option("--timeout", type=_SECONDS, default=VerifyOptions.timeout, show_default=True,
              help="seconds per property and model")
@click.option("--precision", type=_SHARE, default=VerifyOptions.precision, show_default=True,
              help="stop once upper - lower violation rate <= this")
@click.option("--max-boxes", type=click.IntRange(min=1), default=None, help="boxes per pair")
@click.option("--decide", is_flag=True, help="stop each pair at the first counterexample or the proof")
@click.option("--jobs", "-j", type=click.IntRange(min=1), default=None, help="processes per pair")
@click.option("--output", "output", metavar="NAME", default=None, help=_OUTPUT_HELP)
@_ray_option("run the pairs as tasks of a Ray cluster, each with --jobs CPUs: auto (the one started here with "
             "`ray start --head`), ray://HOST:PORT (Ray Client), or no value: a cluster of this machine (put a "
             "bare --ray after the paths; see docs/scale-out.md)")
@click.option("--quiet", "-q", is_flag=True, help="print nothing but errors")
def study_command(paths, out, resume, method, timeout, precision, max_boxes, decide, jobs, output, ray, quiet):
    """Verify every property of PROPS (the last path) on every MODEL (the others), resumably: each
    pair's result is stored in --out as it is known, and a rerun computes only what is missing.

    Exit code: 0 all verified, 1 some pair violated, 3 otherwise (unknown, an error, interrupted),
    2 bad input."""
    from nnverify.study import study

    if len(paths) < 2:
        raise OptionsError("study needs at least one model and a property file: nnverify study MODEL... PROPS --out DIR")
    *models, props = paths
    opts = VerifyOptions(method=method, timeout=timeout, precision=precision, max_boxes=max_boxes, decide=decide,
                         jobs=_jobs(jobs, quiet)).validated()

    def on_entry(e):
        if quiet:
            return
        if e.error:
            click.echo(f"{e.model}  {e.property}  error: {_one_line(e.error)}")
            return
        rate = e.result["violation_rate"]
        note = "  (stored)" if e.reused else ""
        click.echo(f"{e.model}  {e.property}  {e.status}  [{rate['lower']:.4g}, {rate['upper']:.4g}]{note}")

    report = study(models, props, out, opts, resume=resume, on_entry=on_entry, output=output, ray=ray)
    if not quiet:
        click.echo(f"{len(report.entries)} pairs, {report.computed} computed now; summary: {Path(out) / 'summary.md'}"
                   + ("  (interrupted)" if report.interrupted else ""))
    sys.exit(report.exit_code)


@main.command("map")
@click.argument("model", type=click.Path(dir_okay=False))
@click.argument("props", type=click.Path(dir_okay=False))
@click.option("--property", "name", help="the property to map (default: the file's only/first one)")
@click.option("--x", "x", required=True, help="input on the horizontal axis (index or name)")
@click.option("--y", "y", required=True, help="input on the vertical axis (index or name)")
@click.option("--fix", multiple=True, metavar="INPUT=VALUE",
              help="fix another input (default: the centre of the property's box); repeatable")
@click.option("--method", default=VerifyOptions.method, show_default=True, type=click.Choice(sorted(METHODS)))
@click.option("--timeout", type=_SECONDS, default=VerifyOptions.timeout, show_default=True, help="seconds")
@click.option("--precision", type=_SHARE, default=1e-3, show_default=True,
              help="stop once the undecided share of the map is below this")
@click.option("--image", "-o", "image", type=click.Path(dir_okay=False), required=True,
              help="image to write (.png, .pdf, .svg)")
@click.option("--output", "output", metavar="NAME", default=None, help=_OUTPUT_HELP)
def map_command(model, props, name, x, y, fix, method, timeout, precision, image, output):
    """Draw where PROPS' property is proved safe, proved violated or unknown over two inputs of MODEL,
    the other inputs fixed."""
    from nnverify.report.maps import UNKNOWN, VIOLATED, plot_map, violation_map

    _image_output(image)
    net = nnverify.load_model(model, output=output)
    properties, names = load_property_file(props, net)
    if name is None:
        prop = properties[0]
    else:
        prop = next((p for p in properties if p.name == name), None)
        if prop is None:
            raise OptionsError(f"--property: no property named {name!r} in {props}; it has "
                               f"{', '.join(p.name for p in properties)}")
    dims = (_input_index(x, names, net.n_inputs, "--x"), _input_index(y, names, net.n_inputs, "--y"))
    fixed = {}
    for item in fix:
        key, sep, value = item.partition("=")
        if not sep:
            raise OptionsError(f"--fix {item!r}: expected INPUT=VALUE")
        try:
            fixed[_input_index(key.strip(), names, net.n_inputs, "--fix")] = float(value)
        except ValueError:
            raise OptionsError(f"--fix {item!r}: {value!r} is not a number") from None
    vmap = violation_map(net, prop, dims, fixed, method=method, timeout=timeout, precision=precision)
    import matplotlib

    matplotlib.use("Agg")
    ax = plot_map(vmap, names=names or None)
    try:
        ax.figure.savefig(image, dpi=150, bbox_inches="tight")
    except OSError as e:
        raise OptionsError(f"--image {image}: cannot write here ({e.strerror or e})") from None
    label = [names[d] if names else f"input {d}" for d in dims]
    click.echo(f"{prop.name} over {label[0]} x {label[1]}: violated {vmap.area(VIOLATED):.2%}, "
               f"unknown {vmap.area(UNKNOWN):.2%}, safe {1 - vmap.area(VIOLATED) - vmap.area(UNKNOWN):.2%} "
               f"({vmap.result.boxes} boxes, {vmap.result.seconds:.1f} s); wrote {image}")


@main.command()
@click.argument("model", type=click.Path(dir_okay=False))
@click.option("--output", "output", metavar="NAME", default=None, help=_OUTPUT_HELP)
def info(model, output):
    """Print the layers, shapes and parameter count of MODEL."""
    click.echo(describe(nnverify.load_model(model, output=output)))


if __name__ == "__main__":
    main()
