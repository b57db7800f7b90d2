"""Running a generation's jobs on a Dask cluster (``cmu-occlu generate --dask local:N | tcp://host:8786 | FILE.json``).

The work units are :mod:`occlu.pipeline.generate`'s own: one :class:`~occlu.pipeline.plan.Job` per motion source,
its sequences seeded by their ids alone, so the cluster's file equals the one-process file. This module is the
client side only: :func:`parse_spec` / :func:`open_cluster` (a ``distributed.LocalCluster`` with N one-thread worker
processes, an existing scheduler by address, or a scheduler file as ``dask scheduler --scheduler-file`` writes it),
:func:`map_in_order` (frame counts while planning) and :func:`run_jobs`, which submits one task per job and yields
each job's result as it finishes. The task functions themselves live in :mod:`occlu.pipeline.generate`, beside the
worker-pool ones, and are passed in.

A worker that dies while running a task (killed, out of memory, its machine lost) is not an error here: the
scheduler gives the task to another worker, up to ``distributed.scheduler.allowed-failures`` deaths (default 3)
per task; past that :func:`run_jobs` raises :class:`ClusterError` (finished sequences are kept for ``--resume``).
A task that raises (an unreadable file: InputError) is not retried — it would fail the same way again.

Dask is an optional dependency (``pip install 'cmu-occlu[dask]'``); it is imported only when ``--dask`` is given.
"""
from __future__ import annotations

import re
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from occlu.core.errors import InputError

#: seconds to wait for an existing scheduler
CONNECT_TIMEOUT_S = 20
_LOCAL = re.compile(r"^local:(\d+)$")


class ClusterError(RuntimeError):
    """The cluster failed a task for reasons other than its input (workers kept dying, scheduler lost)."""


@dataclass(frozen=True)
class ClusterSpec:
    kind: str  # "local", "address" or "file"
    workers: int = 0  # local: worker processes
    address: str = ""  # address: the scheduler's; file: the scheduler file's path

    @property
    def is_local(self) -> bool:
        return self.kind == "local"


def parse_spec(spec: str) -> ClusterSpec:
    """``local:N`` (N >= 1), a scheduler address (``tcp://host:8786``, ``tls://...``, ``ucx://...``) or the path of
    a scheduler file (``*.json``). Anything else is an InputError."""
    s = str(spec).strip()
    m = _LOCAL.match(s)
    if m:
        n = int(m.group(1))
        if n < 1:
            raise InputError(None, "--dask", "local:N needs at least 1 worker")
        return ClusterSpec("local", workers=n)
    if re.match(r"^[a-z][a-z0-9+.-]*://\S+$", s):
        return ClusterSpec("address", address=s)
    if s.endswith(".json"):
        if not Path(s).is_file():
            raise InputError(s, "--dask", "scheduler file not found")
        return ClusterSpec("file", address=s)
    raise InputError(None, "--dask", f"expected local:N, a scheduler address like tcp://host:8786 or a scheduler "
                                     f"file (.json), got {spec!r}")


def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise InputError(None, "--dask", "needs Dask: pip install 'cmu-occlu[dask]'") from None
    return distributed


@contextmanager
def open_cluster(spec: ClusterSpec):
    """A connected ``distributed.Client`` for ``spec``; a local cluster is started here and shut down on exit.
    An unreachable scheduler is an InputError naming it."""
    distributed = _import_distributed()
    import logging

    cluster = None
    try:
        if spec.is_local:
            import dask

            # the workers' statistical profiler (a stack sample every 10 ms) costs several per cent of the CPU, and
            # the nanny's MALLOC_TRIM_THRESHOLD_ (which fixes glibc's thresholds: every large array is mmapped and
            # faulted in afresh) makes the numpy-heavy stages ~1.7x slower (None unsets it); BLAS limits stay
            with dask.config.set({"distributed.worker.profile.enabled": False,
                                  "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
                cluster = distributed.LocalCluster(n_workers=spec.workers, threads_per_worker=1, processes=True,
                                                   dashboard_address=None, silence_logs=logging.ERROR)
            client = distributed.Client(cluster)
        elif spec.kind == "file":
            client = distributed.Client(scheduler_file=spec.address, timeout=CONNECT_TIMEOUT_S)
        else:
            client = distributed.Client(spec.address, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError) as err:
        if cluster is not None:
            cluster.close()
        raise InputError(spec.address or None, "--dask", f"cannot reach the Dask scheduler ({err})") from None
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def worker_threads(client) -> dict[str, int]:
    """Threads of every worker now connected (address -> nthreads)."""
    return {addr: int(w.get("nthreads", 1)) for addr, w in client.scheduler_info()["workers"].items()}


def map_in_order(client, fn, items: list):
    """``fn(item)`` for every item on the cluster, yielded in the items' order (a lazy generator)."""
    futures = client.map(fn, items, pure=False)
    for f in futures:
        yield f.result()
        f.release()


def run_jobs(client, fn, jobs: list, args: tuple):
    """Submit ``fn(job, *args)`` for every job, longest first; yield ``(job, result)`` as each finishes, where
    result is the task's return value or the :class:`InputError` it raised. A task whose workers kept dying raises
    :class:`ClusterError`. Each result is released on the cluster once yielded, so memory there stays bounded."""
    distributed = _import_distributed()

    import uuid

    order = sorted(range(len(jobs)), key=lambda i: -sum(b - a for _, a, b, _ in jobs[i].sequences))
    run = uuid.uuid4().hex[:12]  # keys unique to this run: a long-lived cluster must not mistake two runs' tasks
    pending = {}
    try:
        for i in order:
            job = jobs[i]
            fut = client.submit(fn, job, *args, pure=False, key=f"occlu-job-{_key(job.source)}-{i}-{run}")
            pending[fut] = job
        for fut in distributed.as_completed(list(pending)):
            job = pending.pop(fut)
            try:
                result = fut.result()
            except InputError as err:
                result = err
            except distributed.KilledWorker as err:
                raise ClusterError(f"{job.source}: the Dask workers running it kept dying ({err}); finished "
                                   "sequences are kept, rerun with --resume") from None
            finally:
                fut.release()
            yield job, result
    finally:
        for fut in pending:
            fut.cancel()


def _key(source: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", Path(source).name)[-40:]
