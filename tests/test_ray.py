"""Ray as the executor, on a local cluster of 2 CPUs started here: a study's pairs as Ray tasks
(nnverify.ray_study) give the local study's answers, in the same files; a task whose worker dies is
retried and then reported; an interrupted study recomputes nothing finished; the actor pool
(nnverify.search.ray_pool) gives the fork pool's bounds bit for bit, also when an actor dies."""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from click.testing import CliRunner  # noqa: E402
from helpers import ACASXU, DATA, random_net  # noqa: E402

import nnverify.ray_study as ray_study  # noqa: E402
import nnverify.search.engine as engine  # noqa: E402
from nnverify import Status, VerifyOptions, load_model, verify  # noqa: E402
from nnverify.bounds import get_method  # noqa: E402
from nnverify.bounds.prior import Prior  # noqa: E402
from nnverify.cli.main import main  # noqa: E402
from nnverify.errors import OptionsError  # noqa: E402
from nnverify.search import ray_pool  # noqa: E402
from nnverify.search.parallel import ParallelBound  # noqa: E402
from nnverify.search.ray_pool import RayBound  # noqa: E402
from nnverify.spec.vnnlib import read_vnnlib  # noqa: E402
from nnverify.study import study  # noqa: E402

TINY = DATA.parent.parent / "examples" / "tiny"
MODEL, PROPS = TINY / "policy.onnx", TINY / "props.yaml"
OPTS = VerifyOptions(timeout=10, jobs=1)
ACAS_MODELS = [ACASXU / "onnx" / f"ACASXU_run2a_{n}_batch_2000.onnx" for n in ("1_2", "1_3")]
ACAS_PROP = ACASXU / "vnnlib" / "prop_3.vnnlib"  # both verified, in about a second each
ACAS_OPTS = VerifyOptions(timeout=60, decide=True, jobs=1)
needs_acas = pytest.mark.skipif(not all(p.exists() for p in [*ACAS_MODELS, ACAS_PROP]),
                                reason="needs ../shared/benchmarks/acasxu")


@pytest.fixture(scope="module", autouse=True)
def cluster():
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="WARNING")  # not one of yours
    yield
    ray_pool.shutdown()
    ray.shutdown()


@pytest.fixture(autouse=True)
def free_cpus():
    yield
    ray_pool.shutdown()  # the actors' CPUs back to the cluster, for the next test's tasks


def answers(report):
    return [(e.property, e.status, e.result and e.result["violation_rate"]["lower"],
             e.result and e.result["violation_rate"]["upper"]) for e in report.entries]


def test_a_study_on_ray_is_the_local_study(tmp_path):
    local = study([MODEL], PROPS, tmp_path / "local", OPTS)
    remote = study([MODEL], PROPS, tmp_path / "ray", OPTS, ray="auto")
    assert answers(remote) == answers(local) and remote.computed == 3
    assert answers(remote)[0][1] == "violated" and answers(remote)[0][2] > 0.1
    names = {p.name for p in (tmp_path / "local" / "results").iterdir()}
    assert {p.name for p in (tmp_path / "ray" / "results").iterdir()} == names
    again = study([MODEL], PROPS, tmp_path / "ray", OPTS)  # what Ray stored, a local run reuses
    assert again.computed == 0 and answers(again) == answers(local)


@needs_acas
def test_acas_xu_on_ray_is_acas_xu_here(tmp_path):
    local = study(ACAS_MODELS, ACAS_PROP, tmp_path / "local", ACAS_OPTS)
    remote = study(ACAS_MODELS, ACAS_PROP, tmp_path / "ray", ACAS_OPTS, ray="auto")
    assert answers(remote) == answers(local)
    assert [e.status for e in remote.entries] == ["verified", "verified"]


def test_a_task_whose_worker_dies_is_retried_then_reported(tmp_path, monkeypatch):
    real, marker = ray_study.verify_pair, tmp_path / "crashed"

    def crashing(net, prop, opts):  # pickled by value to the workers
        if prop.name == "far_left_goes_right":
            os._exit(1)  # every time
        if prop.name == "right_wall_never_right":
            try:
                os.close(os.open(marker, os.O_CREAT | os.O_EXCL))
            except FileExistsError:
                pass
            else:
                os._exit(1)  # the first time only
        return real(net, prop, opts)

    monkeypatch.setattr(ray_study, "verify_pair", crashing)
    r = study([MODEL], PROPS, tmp_path / "s", OPTS, ray="auto")
    assert marker.exists()
    assert [e.status for e in r.entries] == ["violated", "verified", "error"]
    error = r.entries[2].error
    assert f"failed {ray_study.TASK_RETRIES + 1} times" in error and "WorkerCrashedError" in error
    assert "error: the Ray task failed" in (tmp_path / "s" / "summary.md").read_text()
    monkeypatch.setattr(ray_study, "verify_pair", real)
    rerun = study([MODEL], PROPS, tmp_path / "s", OPTS, ray="auto")  # the error is computed again, alone
    assert rerun.computed == 1 and [e.status for e in rerun.entries] == ["violated", "verified", "verified"]


def test_an_interrupted_study_recomputes_nothing_finished(tmp_path, monkeypatch):
    real = ray_study.verify_pair

    def slow_last(net, prop, opts):
        if prop.name == "far_left_goes_right":
            import time

            time.sleep(60)  # cancelled by the interrupt
        return real(net, prop, opts)

    def interrupt(entry):
        raise KeyboardInterrupt

    monkeypatch.setattr(ray_study, "verify_pair", slow_last)
    first = study([MODEL], PROPS, tmp_path, OPTS, ray="auto", on_entry=interrupt)
    stored = sorted(p.name for p in (tmp_path / "results").glob("*.json"))
    assert first.interrupted and first.exit_code in (1, 3)
    assert 1 <= len(first.entries) == len(stored) <= 2
    assert "far_left_goes_right" not in [e.property for e in first.entries]
    monkeypatch.setattr(ray_study, "verify_pair", real)
    rest = study([MODEL], PROPS, tmp_path, OPTS, ray="auto")
    assert rest.computed == 3 - len(stored) and not rest.interrupted
    reused = {e.property: e.result for e in rest.entries if e.reused}
    assert reused == {e.property: e.result for e in first.entries}
    assert [e.status for e in rest.entries] == ["violated", "verified", "verified"]


SIGTERM_STUDY = """
import os, signal, sys
from nnverify import VerifyOptions
from nnverify.study import study

def interrupt(signum, frame):  # as the CLI handles SIGTERM
    raise KeyboardInterrupt

signal.signal(signal.SIGTERM, interrupt)
r = study([sys.argv[1]], sys.argv[2], sys.argv[3], VerifyOptions(timeout=10, jobs=1), ray="local",
          on_entry=lambda e: os.kill(os.getpid(), signal.SIGTERM))
assert signal.getsignal(signal.SIGTERM) is interrupt  # not Ray's, which would sys.exit past it
print("interrupted" if r.interrupted else "finished", len(r.entries))
"""


def test_sigterm_on_the_driver_stops_the_study_cleanly(tmp_path):
    run = subprocess.run([sys.executable, "-c", SIGTERM_STUDY, str(MODEL), str(PROPS), str(tmp_path)],
                         capture_output=True, text=True, timeout=180)
    assert run.returncode == 0 and "interrupted" in run.stdout, run.stdout + run.stderr
    kept = int(run.stdout.split()[-1])
    assert 1 <= kept == len(list((tmp_path / "results").glob("*.json")))
    assert "(interrupted" in (tmp_path / "summary.md").read_text()


def test_the_cli_on_ray(tmp_path):
    out = str(tmp_path / "s")
    r = CliRunner().invoke(main, ["study", str(MODEL), str(PROPS), "--out", out, "--jobs", "1", "--ray"])
    assert r.exit_code == 1 and "3 pairs, 3 computed now" in r.output, r.output
    r = CliRunner().invoke(main, ["study", str(MODEL), str(PROPS), "--out", out, "--ray", "auto"])
    assert r.exit_code == 1 and "3 pairs, 0 computed now" in r.output


# ---- a cluster started with `ray start --head`, reached as auto and through Ray Client ----


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def head():
    """A head node of 2 CPUs (``ray start --head --block``), in a folder of its own (TMPDIR: "auto" finds
    it there and nowhere else) and on free ports; stopped by its own process, not ``ray stop``, which
    would stop every cluster of the machine. Yields the environment that reaches it and its client port."""
    ray_cli = Path(sys.executable).with_name("ray")
    if not ray_cli.exists():
        pytest.skip("no ray command next to this Python")
    tmp = tempfile.mkdtemp(prefix="nnvray", dir="/tmp")  # short: Ray's socket paths live under it
    env = {**os.environ, "TMPDIR": tmp, "RAY_USAGE_STATS_ENABLED": "0"}
    env.pop("RAY_ADDRESS", None)
    client = _free_port()
    proc = subprocess.Popen([str(ray_cli), "start", "--head", "--block", "--num-cpus", "2", f"--port={_free_port()}",
                             f"--ray-client-server-port={client}", "--include-dashboard=false", "--disable-usage-stats"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        for line in proc.stdout:  # ready once it says it blocks
            if "will now block" in line:
                break
        else:
            pytest.fail(f"ray start --head ended with {proc.wait()}")
        yield env, client
    finally:
        proc.send_signal(signal.SIGTERM)  # --block: it stops the processes it started
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:  # pragma: no cover
            proc.kill()
        proc.stdout.close()
        shutil.rmtree(tmp, ignore_errors=True)


# Ray Client's own start-up failures on a busy machine (its proxier, or the per-client server it
# spawns dying as it starts: "Initialization failure ... psutil.ZombieProcess"), not nnverify's
CLIENT_SERVER_FAILED = ("Starting Ray client server failed", "Initialization failure")


def test_a_study_on_a_head_node_started_with_ray_start(tmp_path, head):
    env, client = head
    local = study([MODEL], PROPS, tmp_path / "local", OPTS)
    for address in ("auto", f"ray://127.0.0.1:{client}"):
        out = tmp_path / address.replace(":", "_").replace("/", "_")
        for _ in range(3):  # Ray Client's proxy sometimes fails to start its per-client server on a busy machine
            run = subprocess.run([sys.executable, "-m", "nnverify", "study", str(MODEL), str(PROPS), "--out", str(out),
                                  "--timeout", "10", "--jobs", "1", "--ray", address], env=env, capture_output=True,
                                 text=True, timeout=180)
            if not any(m in run.stderr for m in CLIENT_SERVER_FAILED):
                break
        else:
            pytest.skip(f"Ray Client's server did not start three times (Ray's own start-up, not nnverify): "
                        f"{run.stderr.strip()[:200]}")
        assert run.returncode == 1 and "3 pairs, 3 computed now" in run.stdout, (address, run.stdout, run.stderr)
        assert answers(study([MODEL], PROPS, out, OPTS)) == answers(local)  # stored, and the local answers


def test_a_cluster_out_of_reach_is_a_clear_error(monkeypatch):
    class Unreachable:  # as ray.init answers "auto" where no cluster runs
        @staticmethod
        def is_initialized():
            return False

        @staticmethod
        def init(**kw):
            raise ConnectionError("Could not find any running Ray instance.")

    monkeypatch.setattr(ray_pool, "ray", Unreachable)
    with pytest.raises(OptionsError, match=r"--ray auto: cannot reach a Ray cluster \(Could not find any running"):
        ray_pool.connect("auto")


# ---- the actor pool: RayBound ----


def crash_once(fn, marker):
    """``fn``, except that the first call outside this process ends its process (an actor dying)."""
    driver = os.getpid()

    def bound(layers, lower, upper, keep=False, upper_needed=True, prior=None):
        if os.getpid() != driver:
            try:
                os.close(os.open(marker, os.O_CREAT | os.O_EXCL))
            except FileExistsError:
                pass
            else:
                os._exit(1)
        return fn(layers, lower, upper, keep=keep, upper_needed=upper_needed, prior=prior)

    return bound


def same(a, b):
    """Two Bounds are equal bit for bit, field by field."""
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if a is None or b is None:
        return a is b
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True)
    return all(same(getattr(a, f), getattr(b, f)) for f in ("lower", "upper", "pre", "coef", "affine_lower",
                                                            "affine_upper"))


def batch(rng, n=320):
    net = random_net(rng, [5, 40, 40, 6])
    lower = rng.normal(size=(n, 5))
    upper = lower + rng.random((n, 5)) * 0.2
    parents = get_method("crown")(net.layers, lower - 0.05, upper + 0.05, keep=True)
    packing = Prior(net.layers, 5)
    return net.layers, lower, upper, packing.unpack(packing.pack(parents.pre))


def test_ray_bound_is_the_fork_pool_bit_for_bit(rng):
    layers, lower, upper, prior = batch(rng)
    fn = get_method("crown")
    for keep in (True, False):
        want = ParallelBound(fn, 3)(layers, lower, upper, keep=keep, prior=prior)
        got = RayBound(fn, 3)(layers, lower, upper, keep=keep, prior=prior)
        assert same(got, want)
    assert RayBound(fn).jobs == 2  # the cluster's CPUs


def test_the_part_of_a_dead_actor_is_redone(rng, tmp_path):
    layers, lower, upper, prior = batch(rng)
    fn, marker = get_method("crown"), tmp_path / "died"
    want = ParallelBound(fn, 3)(layers, lower, upper, keep=True, prior=prior)
    pool = RayBound(crash_once(fn, marker), 3)
    assert same(pool(layers, lower, upper, keep=True, prior=prior), want)
    assert marker.exists() and len(ray_pool._pool) == 1  # the dead actor left the pool
    assert same(pool(layers, lower, upper, keep=True, prior=prior), want)  # and was replaced
    assert len(ray_pool._pool) == 2


@needs_acas
def test_a_search_whose_actor_dies_still_gives_the_right_answer(tmp_path, monkeypatch):
    net = load_model(ACAS_MODELS[1])
    prop = read_vnnlib(ACAS_PROP, net.n_inputs, net.n_outputs)[0]
    # smear splits: with relax's the search is over before it needs the actors
    here = verify(net, prop, VerifyOptions(decide=True, timeout=60, jobs=2, split="smear"))
    marker = tmp_path / "died"
    monkeypatch.setattr(engine, "get_method", lambda name, **kw: crash_once(get_method(name, **kw), marker))
    there = verify(net, prop, VerifyOptions(decide=True, timeout=60, jobs=2, executor="ray", split="smear"))
    assert marker.exists()  # an actor died mid-search
    assert there.status == here.status == Status.VERIFIED
    assert (there.violation_rate.lower, there.violation_rate.upper) == (0.0, 0.0)


def test_check_on_ray_is_check_here(tmp_path, monkeypatch):
    """``nnverify check --ray auto`` (the fixture's cluster): the statuses and brackets of a check without
    Ray, with batches (of up to about 800 boxes, at --max-depth 24) really cut into --jobs parts."""
    args = [str(MODEL), str(PROPS), "--timeout", "20", "--precision", "0", "--no-partial", "--max-depth", "24",
            "--jobs", "2", "-q"]
    cut = []
    spans = RayBound.spans
    monkeypatch.setattr(RayBound, "spans", lambda self, n: cut.append(spans(self, n)) or cut[-1])
    results = {}
    for name, extra in (("here", []), ("ray", ["--ray", "auto"])):
        path = tmp_path / f"{name}.json"
        r = CliRunner().invoke(main, ["check", *args, "--json", str(path), *extra])
        assert r.exit_code == 1, r.output  # right_wall_never_right is violated
        report = json.loads(path.read_text())
        results[name] = [(x["name"], x["status"], x["violation_rate"]["lower"], x["violation_rate"]["upper"],
                          x["stop_reason"]) for x in report["results"]]
        assert report["options"]["executor"] == ("ray" if extra else "fork")
    assert results["ray"] == results["here"]
    assert results["here"][0][4] == "max_depth"  # not the timeout: the same boxes in both runs
    assert any(s is not None and len(s) == 2 for s in cut)  # batches went to an actor
    assert ray.is_initialized()  # the command left the fixture's cluster as it found it


def test_a_long_ray_error_keeps_its_start_and_its_cause():
    from nnverify.search.ray_pool import _gist

    text = "Initialization failure\n  Traceback " + "frame " * 200 + "RuntimeError: Starting Ray client server failed."
    got = _gist(text)
    assert got.startswith("Initialization failure Traceback") and got.endswith("Starting Ray client server failed.")
    assert len(got) <= 305 and "\n" not in got
    assert _gist("short\nmessage") == "short message"
