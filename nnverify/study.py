"""Studies: every (model, property) pair of many models and a property file, resumable.

    nnverify study checkpoints/*.onnx props.yaml --out study/
    nnverify.study(["a.onnx", "b.onnx"], "props.yaml", "study/")

Each pair's result is written to ``OUT/results/<model>-<property>.json`` as soon as it is known
(written to a temporary file and renamed: a crash leaves no half-written result), keyed by the model
file's SHA-256 and the SHA-256 of the property's content (its name, domain and unsafe set, as the
report prints it). A rerun loads what is there and computes only what is missing: a pair whose
stored result was made with other options (method, budget ...), one that failed and one that was
interrupted are computed again; nothing else is. Two paths with the same bytes are one model.

A pair that fails (a model that does not load, an error in the search) is recorded with its error and
reported in the summary, never dropped. Ctrl-C or SIGTERM stops the property in hand (its partial
result is not stored, since it is not what the options ask for) and the study after it; what was
finished stays on disk.

The summary (``summary.md``, ``summary.csv``, ``summary.json`` in ``OUT``) has one row per pair:
model, property, status (or ``error``), the violation-rate bracket, boxes and seconds.

With ``ray=ADDRESS`` (``nnverify study ... --ray [ADDRESS]``) the pairs run as tasks of a Ray
cluster, with the same files, keys and resume rules (:mod:`nnverify.ray_study`); without it nothing
imports Ray.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

from nnverify.errors import NNVerifyError
from nnverify.model.load import file_sha256, load_model
from nnverify.report.result import StopReason
from nnverify.search.engine import VerifyOptions, verify
from nnverify.search.pools import check_ray_address
from nnverify.spec.yaml_file import load_properties

FORMAT = 1  #: of the stored result files
# options that do not change a result's meaning (how it is computed, not what)
_NOT_IN_KEY = ("jobs", "batch_size", "executor")


@dataclass(frozen=True)
class Entry:
    """One pair's outcome: ``result`` is the stored result JSON (or None), ``error`` a message (or "")."""

    model: str
    model_sha256: str
    property: str
    property_key: str
    result: dict | None
    error: str = ""
    reused: bool = False  #: read from an earlier run, not computed now

    @property
    def status(self) -> str:
        return "error" if self.error else self.result["status"]


@dataclass(frozen=True)
class StudyReport:
    out: Path
    entries: tuple
    interrupted: bool = False

    @property
    def computed(self) -> int:
        return sum(1 for e in self.entries if not e.reused)

    @property
    def exit_code(self) -> int:
        """As ``nnverify check``'s: 1 some pair violated, 0 all verified, 3 otherwise (unknown, error
        or interrupted)."""
        statuses = {e.status for e in self.entries}
        if "violated" in statuses:
            return 1
        if statuses <= {"verified"} and not self.interrupted:
            return 0
        return 3


def property_key(prop) -> str:
    """The SHA-256 of a property's content (name, description, domain, unsafe set)."""
    text = json.dumps(prop.to_json(), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _options_key(options: VerifyOptions) -> dict:
    return {k: v for k, v in asdict(options).items() if k not in _NOT_IN_KEY}


def _write(path: Path, data: dict):
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def study(models, properties, out, options: VerifyOptions | None = None, resume: bool = True,
          on_entry=None, output=None, ray: str | None = None) -> StudyReport:
    """Verify every property of the file ``properties`` on every model of ``models`` (ONNX paths),
    storing each pair's result under ``out`` (see the module docstring); ``resume=False`` computes
    everything again. ``on_entry(entry)`` is called as each pair is known. ``output`` picks the model
    output (as :func:`~nnverify.load_model`). ``ray`` runs the pairs as tasks of a Ray cluster
    (:mod:`nnverify.ray_study`): ``"local"`` starts one on this machine, ``"auto"`` joins the one
    running here, ``"ray://HOST:PORT"`` reaches one through Ray Client."""
    opts = (options or VerifyOptions()).validated()
    if ray is not None:
        check_ray_address(ray)
    out = Path(out)
    (out / "results").mkdir(parents=True, exist_ok=True)
    want = _options_key(opts)
    plan = _plan(models, properties, out, want, resume, output)

    def finish(pair, result, error) -> Entry:  # a pair computed: its file, then its entry
        _write(pair.path, {"format": FORMAT, "model": pair.model, "model_sha256": pair.sha, "property": pair.prop.name,
                           "property_key": pair.key, "options": want, "result": result, "error": error})
        return Entry(pair.model, pair.sha, pair.prop.name, pair.key, result, error)

    def tell(entry):
        if on_entry is not None:
            on_entry(entry)

    if ray is None:
        entries, interrupted = [], False
        try:
            interrupted = _run(plan, opts, finish, tell, entries)
        except KeyboardInterrupt:  # outside a search (loading a model): what is finished is on disk
            interrupted = True
    else:
        from nnverify.ray_study import run_pairs

        entries, interrupted = run_pairs(ray, plan, opts, finish, tell)
    report = StudyReport(out, tuple(entries), interrupted)
    write_summary(report)
    return report


@dataclass(frozen=True)
class Pair:
    """A pair to compute: its model (path, SHA-256, network), property and key, and its result file."""

    model: str
    sha: str
    net: object
    prop: object
    key: str
    path: Path


def _plan(models, properties, out, want, resume, output):
    """The study, in order: an :class:`Entry` for each pair already known (a model that cannot be read
    or loaded, a stored result), a :class:`Pair` for each one to compute. Each model is loaded when
    its pairs come."""
    seen = set()
    for model in models:
        model = Path(model)
        try:
            sha = file_sha256(model)
        except OSError as e:
            yield Entry(str(model), "", "*", "", None, f"cannot read the model ({e})")
            continue
        if sha in seen:
            continue
        seen.add(sha)
        try:
            net = load_model(model, output=output)
            props = load_properties(properties, net)
        except NNVerifyError as e:
            yield Entry(str(model), sha, "*", "", None, str(e))
            continue
        for prop in props:
            key = property_key(prop)
            path = out / "results" / f"{sha[:16]}-{key[:16]}.json"
            old = _load(path) if resume else None
            if old is not None and old.get("options") == want and not old.get("error"):
                yield Entry(str(model), sha, prop.name, key, old["result"], reused=True)
            else:
                yield Pair(str(model), sha, net, prop, key, path)


def compute(net, prop, opts):
    """One pair's verification as a study stores it: ``(result JSON, "")``, ``(None, error)``, or None
    when it was interrupted (its partial result is not what the options ask for)."""
    try:
        result = verify(net, prop, opts)
    except NNVerifyError as e:
        return None, str(e)
    except Exception as e:  # a bug in one pair must not lose the others: it is reported
        return None, f"internal error: {type(e).__name__}: {e}"
    if result.stop_reason == StopReason.INTERRUPTED:
        return None
    return result.to_json(), ""


def _run(plan, opts, finish, tell, entries) -> bool:
    """The study in this process, pair after pair, appended to ``entries``; True when interrupted."""
    for item in plan:
        if not isinstance(item, Entry):
            outcome = compute(item.net, item.prop, opts)
            if outcome is None:
                return True
            item = finish(item, *outcome)
        entries.append(item)
        tell(item)
    return False


def _load(path: Path):
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("format") == FORMAT else None


def _row(e: Entry) -> dict:
    r = e.result or {}
    rate = r.get("violation_rate", {})
    return {"model": e.model, "model_sha256": e.model_sha256, "property": e.property, "status": e.status,
            "lower": rate.get("lower"), "upper": rate.get("upper"), "boxes": r.get("boxes"),
            "seconds": r.get("seconds"), "error": e.error}


def write_summary(report: StudyReport):
    """``summary.md``, ``summary.csv`` and ``summary.json`` in the study's folder."""
    rows = [_row(e) for e in report.entries]
    out = report.out
    _write(out / "summary.json", {"interrupted": report.interrupted, "pairs": rows})
    with open(out / "summary.csv.tmp", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["model"])
        w.writeheader()
        w.writerows(rows)
    os.replace(out / "summary.csv.tmp", out / "summary.csv")
    lines = ["| model | property | status | violation rate [lower, upper] | boxes | seconds |", "|---|---|---|---|---|---|"]
    for row in rows:
        if row["error"]:
            bracket = "error: " + row["error"].replace("|", "/")[:160]
        else:
            bracket = f"[{row['lower']:.4g}, {row['upper']:.4g}]"
        lines.append(f"| {row['model']} | {row['property']} | {row['status']} | {bracket} | "
                     f"{row['boxes'] if row['boxes'] is not None else ''} | "
                     f"{row['seconds'] if row['seconds'] is not None else ''} |")
    if report.interrupted:
        lines.append("\n(interrupted: the pairs not listed were not computed)")
    (out / "summary.md.tmp").write_text("\n".join(lines) + "\n")
    os.replace(out / "summary.md.tmp", out / "summary.md")
    return out / "summary.md"


__all__ = ["Entry", "StudyReport", "property_key", "study", "write_summary"]
