"""VNN-COMP result files: ``unsat``, ``sat`` with the counterexample, ``unknown`` or ``timeout``.

The competition's scripts read the first line; after ``sat`` they read the counterexample as
``((X_0 v) (X_1 v) ... (Y_0 v) ...)``, one assignment a line, and check it themselves by running the
network on the inputs. Values are written with ``repr`` so that they read back exactly.
"""

from __future__ import annotations

from nnverify.report.run import Report


def result_text(report: Report) -> str:
    """The answer for the whole property file: ``sat`` if any of its properties is violated (the
    VNN-LIB formula describes the unsafe set), ``unsat`` if all are verified, else ``timeout`` when a
    time budget ran out, or ``unknown``."""
    results = report.results
    violated = next((r for r in results if r.status.value == "violated"), None)
    if violated is not None:
        cex = violated.counterexample
        pairs = [f"X_{i} {float(v)!r}" for i, v in enumerate(cex.input)]
        pairs += [f"Y_{j} {float(v)!r}" for j, v in enumerate(cex.output)]
        return "sat\n(" + "\n ".join(f"({p})" for p in pairs) + ")\n"
    if results and not report.interrupted and all(r.status.value == "verified" for r in results):
        return "unsat\n"
    if any(r.stop_reason == "timeout" for r in results):
        return "timeout\n"
    return "unknown\n"
