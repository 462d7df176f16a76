"""VNN-COMP answers and result files: ``unsat``, ``sat`` with the counterexample, ``unknown`` or
``timeout``.

:func:`answer` decides the answer for a property file's results (the CLI's ``--vnncomp-result`` and
``benchmarks/acasxu.py`` both ask it); :func:`result_text` writes the file. The competition's scripts
read the first line; after ``sat`` they read the counterexample as ``((X_0 v) (X_1 v) ... (Y_0 v)
...)``, one assignment a line, and check it themselves by running the network on the inputs. Values
are written with ``repr`` so that they read back exactly.
"""

from __future__ import annotations

from nnverify.report.result import Status, StopReason
from nnverify.report.run import Report


def answer(results, interrupted: bool = False) -> str:
    """The answer for a whole property file from its properties' results: ``sat`` if any is violated
    (the VNN-LIB formula describes the unsafe set), ``unsat`` if all are verified (and the run was not
    ``interrupted`` before the last), else ``timeout`` when a time budget ran out, or ``unknown``."""
    results = tuple(results)
    if any(r.status == Status.VIOLATED for r in results):
        return "sat"
    if results and not interrupted and all(r.status == Status.VERIFIED for r in results):
        return "unsat"
    if any(r.stop_reason == StopReason.TIMEOUT for r in results):
        return "timeout"
    return "unknown"


def result_text(report: Report) -> str:
    """The result file for a report: its :func:`answer`, and after ``sat`` the counterexample of the
    first violated property."""
    verdict = answer(report.results, report.interrupted)
    if verdict != "sat":
        return verdict + "\n"
    cex = next(r for r in report.results if r.status == Status.VIOLATED).counterexample
    pairs = [f"X_{i} {float(v)!r}" for i, v in enumerate(cex.input)]
    pairs += [f"Y_{j} {float(v)!r}" for j, v in enumerate(cex.output)]
    return "sat\n(" + "\n ".join(f"({p})" for p in pairs) + ")\n"
