"""The pairs of a study as tasks of a Ray cluster: ``nnverify study MODELS... PROPS --out DIR --ray
[ADDRESS]``, ``nnverify.study.study(..., ray=ADDRESS)``.

The driver (this process) reads the models, the properties and the stored results as a study without
Ray does, and submits each pair still to compute as a Ray task that asks for ``jobs`` CPUs (1 by
default): the task verifies its pair with the fork pool of its node, over that many processes. Each
network goes into the object store once, whatever the number of its properties. The driver writes
each result as its task finishes (``ray.wait``), in the format, under the keys and by the resume rules
of :mod:`nnverify.study`, so a study run with Ray is resumed without it and the other way round. The
summary lists the pairs in the study's order.

Faults are normal. A pair whose verification raises is an error entry at once, as without Ray (it
would raise again). A task that Ray reports failed (its worker process or node died:
``WorkerCrashedError``, ``NodeDiedError`` ...; or ``RayTaskError``: a worker that cannot run it, one
without nnverify for instance) is submitted again, up to :data:`TASK_RETRIES` times, then recorded as
an error entry that names Ray's exception: never dropped, and computed again by the next run. Ctrl-C
or SIGTERM (the CLI turns it into Ctrl-C) on the driver writes the results that are finished, cancels
the other tasks and returns the study as interrupted.
"""

from __future__ import annotations

from dataclasses import replace

import ray
from ray.exceptions import RayError

from nnverify.search.ray_pool import connect
from nnverify.study import Entry, compute

TASK_RETRIES = 2  #: submissions of a failed task after the first, before it is an error entry
_POLL = 0.5  #: seconds ray.wait blocks before Python looks at its signals again


def verify_pair(net, prop, opts):
    """A task: :func:`nnverify.study.compute` on one pair."""
    return compute(net, prop, opts)


def run_pairs(address, plan, opts, finish, report):
    """Run the study ``plan`` (the Entries and Pairs of ``nnverify.study._plan``) on the Ray cluster at
    ``address`` (see :func:`~nnverify.search.ray_pool.connect`; a process already in a cluster uses that
    one): ``finish(pair, result, error)`` stores a pair computed and gives its Entry, ``report(entry)``
    is called for each Entry as it is known. ``(the entries in the study's order, interrupted)``."""
    joined = connect(address)
    try:
        return _Driver(opts, finish, report).run(plan)
    finally:
        if joined:
            ray.shutdown()


class _Driver:
    def __init__(self, opts, finish, report):
        self.finish, self.report = finish, report
        cpus = opts.jobs or 1
        self.task = ray.remote(verify_pair).options(num_cpus=cpus, max_retries=0)
        self.opts = replace(opts, jobs=cpus, executor="fork")
        self.slots, self.running, self.nets = [], {}, {}

    def submit(self, slot, pair, tries):
        if pair.sha not in self.nets:
            self.nets[pair.sha] = ray.put(pair.net)
        self.running[self.task.remote(self.nets[pair.sha], pair.prop, self.opts)] = (slot, pair, tries)

    def run(self, plan):
        interrupted = False
        try:
            for item in plan:
                self.slots.append(None)
                if isinstance(item, Entry):
                    self.slots[-1] = item
                    self.report(item)
                else:
                    self.submit(len(self.slots) - 1, item, 0)
            while self.running:
                done, _ = ray.wait(list(self.running), num_returns=1, timeout=_POLL)
                self.settle(done)
        except KeyboardInterrupt:
            interrupted = True
            try:  # what finished before the interrupt is kept
                if self.running:
                    done, _ = ray.wait(list(self.running), num_returns=len(self.running), timeout=0)
                    self.settle(done, stopping=True)
            except (KeyboardInterrupt, RayError):
                pass
            for ref in self.running:
                ray.cancel(ref, force=True)
            self.running.clear()
        return [e for e in self.slots if e is not None], interrupted

    def settle(self, done, stopping=False):
        """Store the finished tasks ``done``; submit a failed one again, or record it as an error (while
        the study stops: store what succeeded, without reporting it)."""
        for ref in done:  # a task leaves ``running`` once its result is stored: an interrupt before
            slot, pair, tries = self.running[ref]  # that stores it again (the same file), never loses it
            try:
                outcome = ray.get(ref)
                why = "it was interrupted in its worker"
            except RayError as e:
                outcome, why = None, f"{type(e).__name__}: {' '.join(str(e).split())[:300]}"
            if outcome is None:
                if stopping:
                    del self.running[ref]
                    continue
                if tries < TASK_RETRIES:
                    del self.running[ref]
                    self.submit(slot, pair, tries + 1)
                    continue
                outcome = (None, f"the Ray task failed {tries + 1} times; the last time {why}")
            self.slots[slot] = entry = self.finish(pair, *outcome)
            del self.running[ref]
            if not stopping:
                self.report(entry)
