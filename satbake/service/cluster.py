"""``--cluster ADDRESS``: the batch of :mod:`satbake.service.batch`, and the daemon of
:mod:`satbake.service.watch`, on Dask distributed.

Each probe is one Dask task that runs :func:`satbake.service.batch.run_job`, the per-probe bake
of the local batch, on a worker; the worker publishes its result into OUT by the same staged
atomic rename (``satbake.formats.atomic.staged_directory``) and through the same content cache,
so OUT and the cache folder must be paths that every worker sees, as they are on this machine (a
shared file system: NFS, Lustre, GPFS; docs/distributed.md).  Probes or OUT given as fsspec
URLs (``s3://``, ``file://``, ``memory://``) are :class:`satbake.service.stores.StoreJob` tasks
instead: fetched, baked locally and published on the store (:mod:`satbake.service.stores`).
Results come back as
:class:`BakeResult`, so the command prints the same progress lines, JSON summary and exit codes
as a local bake, and the daemon records them in its state database as it does a local worker's.

``ADDRESS`` is ``tcp://HOST:PORT`` (or ``tls://``, ``ucx://``, ``inproc://``) of a running
scheduler, or ``local:N`` to start a ``distributed.LocalCluster`` of N single-threaded worker
processes for the length of the batch (or of the daemon).

:class:`ClusterPool` is the one place that submits tasks: it has the interface of
:class:`satbake.service.batch.WorkerPool` (``has_room``, ``submit``, ``poll``, ``terminate``...),
so :func:`bake_cluster` and the daemon's loop use it as they would the local pool.  Each task
carries (:func:`task_resources`, read from the workers the scheduler has at submission, at most
:data:`WORKERS_MAX_AGE` seconds old):

* ``priority`` by input order: minus the submission's index (the first probe 0, Dask's default,
  the later ones after it), so satbake never jumps ahead of other clients' default work;
* ``resources={"GPU": 1}`` when the settings' backend is ``gl`` or ``cl`` and at least one worker
  declares a ``GPU`` resource (the task then runs only on those);
* ``resources={"MEMORY": estimate}`` (:func:`satbake.service.batch.estimate_memory`, capped at the
  largest ``MEMORY`` of the workers that may run it) when every one of those declares ``MEMORY``
  (``dask worker ... --resources MEMORY=8e9``; ``local:N`` gives each worker ``max_memory / N``).

A resource no worker declares is never asked for: Dask would keep such a task in its
``no-worker`` state, unrun, for ever.

Failures: a bake error is a failed result, as locally (its one-line error, in the summary).  A
worker that dies mid-task (SIGKILL, the OOM killer) is Dask's to handle: the scheduler runs the
task again on another worker (up to ``distributed.scheduler.allowed-failures`` times, then the
probe fails as ``WorkerDied``, exit 1); the dead worker's staging folder is never published and
is swept when the batch ends.  A scheduler that cannot be reached, or goes away mid-batch, is a
:class:`ClusterUnavailable` (exit 4, one line); what was published stays, and a rerun reuses it
through the cache.  Dask is imported only here, and only when a cluster is asked for.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import shutil
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from types import ModuleType
from typing import TYPE_CHECKING, Any

from satbake.config import parse_cluster_address as parse_address
from satbake.errors import BackendUnavailable
from satbake.formats.atomic import sweep_staging
from satbake.service import batch, stores
from satbake.service.batch import BakeResult, Job
from satbake.service.logs import LogFormat
from satbake.settings import Settings

if TYPE_CHECKING:
    import distributed

    from satbake.pipeline.scene import SceneNeeds

__all__ = ["ClusterPool", "ClusterUnavailable", "bake_cluster", "parse_address", "task_resources"]

INSTALL_HINT = "pip install 'satbake[cluster]' (or bash scripts/setup.sh --cluster)"
CONNECT_TIMEOUT = 10.0  # seconds to reach a scheduler before giving up (exit 4)
GPU_BACKENDS = ("gl", "cl")  # a backend asked for by name that needs a GPU (not "auto")
WORKERS_MAX_AGE = 1.0  # seconds a reading of the scheduler's workers is reused for submissions


class ClusterUnavailable(BackendUnavailable):
    """The Dask scheduler cannot be reached (or went away), or Dask is not installed (exit 4)."""


# --- on a worker ---------------------------------------------------------------------------------

_PREPARED: tuple[LogFormat, int] | None = None


def _bake_task(job: Job, log_level: int, log_format: LogFormat = "text") -> BakeResult:
    """One probe on a Dask worker: the local batch's :func:`run_job`, after the set-up the local
    batch's workers get (:func:`satbake.service.batch.prepare_worker`), once per worker process."""
    global _PREPARED
    if (log_format, log_level) != _PREPARED:
        batch.prepare_worker(log_format, log_level)
        _PREPARED = (log_format, log_level)
    if isinstance(job, stores.StoreJob):  # a URL probe or OUT: fetched, baked, published
        return stores.run_store_job(job)
    return batch.run_job(job)


# --- on the client -------------------------------------------------------------------------------


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0]


def _import_distributed() -> ModuleType:
    try:
        import distributed  # here: Dask is an optional dependency (the cluster extra)
    except ImportError as exc:
        raise ClusterUnavailable(
            f"--cluster needs Dask distributed, which is not installed ({exc.name}): "
            + INSTALL_HINT
        ) from None
    return distributed


@contextlib.contextmanager
def connect(
    address: str, settings: Settings, log_level: int = logging.WARNING
) -> Iterator[distributed.Client]:
    """A ``distributed.Client`` of ``address`` (a LocalCluster for ``local:N``), closed after."""
    target, workers = parse_address(address)
    distributed = _import_distributed()
    for name in ("distributed", "tornado", "bokeh"):  # Dask's own chatter and tracebacks:
        logging.getLogger(name).setLevel(logging.CRITICAL)  # its errors reach us as exceptions
    if target == "local":
        threads = max(1, (os.cpu_count() or 1) // workers)
        scratch = tempfile.mkdtemp(prefix="satbake-dask-")
        # The local batch's worker environment (BLAS threads, huge pages), inherited at spawn.
        try:
            with (
                batch.worker_environment(threads),
                batch.environment_defaults(SATBAKE_CPU_THREADS=str(threads)),
            ):
                cluster = distributed.LocalCluster(
                    n_workers=workers,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=":0",
                    local_directory=scratch,
                    resources={"MEMORY": max(1, settings.max_memory // workers)},
                    silence_logs=max(log_level, logging.ERROR),
                )
        except Exception as exc:  # no processes, no port, no memory: the backend cannot start
            shutil.rmtree(scratch, ignore_errors=True)
            raise ClusterUnavailable(
                f"{address}: cannot start a Dask LocalCluster: {_first_line(exc)}"
            ) from None
        try:
            with distributed.Client(cluster, set_as_default=False) as client:
                yield client
        finally:
            cluster.close()
            shutil.rmtree(scratch, ignore_errors=True)
        return
    try:
        client = distributed.Client(target, timeout=CONNECT_TIMEOUT, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise ClusterUnavailable(
            f"{target}: cannot reach the Dask scheduler: {_first_line(exc)}"
        ) from None
    try:
        yield client
    finally:
        with contextlib.suppress(Exception):
            client.close(timeout=5)


def task_resources(
    workers: Mapping[str, Mapping[str, Any]], estimate: int, gpu: bool
) -> dict[str, float]:
    """The ``resources`` of one probe's task, given the scheduler's ``workers`` (as in
    ``Client.scheduler_info()["workers"]``: address -> ``{"resources": {...}, ...}``).

    ``GPU: 1`` when ``gpu`` (the backend is ``gl`` or ``cl``) and some worker declares ``GPU``;
    the workers that may run the task are then those.  ``MEMORY: estimate``, capped at the
    largest of theirs, when every one of them declares ``MEMORY``.  With no worker connected,
    nothing: the task waits for the first worker, whatever it declares.
    """
    declared = [dict(w.get("resources") or {}) for w in workers.values()]
    resources: dict[str, float] = {}
    if gpu and any(r.get("GPU", 0) >= 1 for r in declared):
        resources["GPU"] = 1
        declared = [r for r in declared if r.get("GPU", 0) >= 1]
    memory = [r.get("MEMORY") for r in declared]
    if memory and all(m is not None for m in memory):
        resources["MEMORY"] = min(estimate, int(max(m for m in memory if m is not None)))
    return resources


class ClusterPool:
    """Probes as tasks on a Dask cluster, with the interface of :class:`batch.WorkerPool`.

    ``submit(job, estimate)`` sends one task (key ``<prefix>-<random>-<n>`` for the n-th
    submission, annotated as the module says); :meth:`poll` returns the results finished since
    the last call (waiting up to ``timeout`` for the first); :meth:`terminate` releases the
    tasks not finished (Dask drops those not started; one already running on a worker runs to
    its end, since Dask cannot interrupt a thread, and what it publishes is whole);
    :meth:`close` also closes the client when the pool opened it (:meth:`open`).

    ``per_thread`` bounds the tasks in flight to that many per worker thread of the cluster (at
    least one: with no worker connected, one task waits for the first), so that a daemon takes
    no more inputs than the cluster can start; None submits whatever it is given (a batch).
    A scheduler that went away is a :class:`ClusterUnavailable` from :meth:`poll`,
    :meth:`has_room` or :meth:`submit`, saying how many tasks were done and then ``hint``.
    ``on_done`` is called (from a Dask thread) whenever a task ends.
    """

    def __init__(
        self,
        client: distributed.Client,
        settings: Settings,
        *,
        prefix: str = "satbake",
        log_format: LogFormat = "text",
        log_level: int = logging.WARNING,
        on_done: Callable[[], None] | None = None,
        per_thread: int | None = None,
        hint: str = "a rerun reuses them",
    ) -> None:
        self.client = client
        self._gpu = settings.backend in GPU_BACKENDS
        self._prefix = f"{prefix}-{uuid.uuid4().hex[:12]}"
        self._log = (log_level, log_format)
        self._on_done = on_done
        self._per_thread = per_thread
        self._hint = hint
        self._futures: dict[distributed.Future, tuple[Job, int]] = {}
        self._ready = threading.Event()
        self._workers: dict[str, Any] = {}
        self._read_at = -math.inf
        self._gone: ClusterUnavailable | None = None
        self._stack: contextlib.ExitStack | None = None
        self.submitted = 0
        self.done = 0

    @classmethod
    def open(
        cls, address: str, settings: Settings, log_level: int = logging.WARNING, **kwargs: Any
    ) -> ClusterPool:
        """A pool on its own client of ``address`` (:func:`connect`), closed by :meth:`close`."""
        stack = contextlib.ExitStack()
        try:
            client = stack.enter_context(connect(address, settings, log_level))
            pool = cls(client, settings, log_level=log_level, **kwargs)
            pool.workers()  # reachable now, or ClusterUnavailable
        except BaseException:
            stack.close()
            raise
        pool._stack = stack
        return pool

    # -- the cluster --------------------------------------------------------------------------

    def workers(self) -> dict[str, Any]:
        """The scheduler's workers (``scheduler_info()["workers"]``), at most
        :data:`WORKERS_MAX_AGE` seconds old."""
        self._alive()
        if time.monotonic() - self._read_at > WORKERS_MAX_AGE:
            try:
                self._workers = dict(self.client.scheduler_info(n_workers=-1).get("workers", {}))
            except (OSError, TimeoutError) as exc:
                raise self._lost(_first_line(exc)) from None
            self._read_at = time.monotonic()
        return self._workers

    def threads(self) -> int:
        return sum(int(w.get("nthreads", 1)) for w in self.workers().values())

    def _lost(self, detail: str) -> ClusterUnavailable:
        self._gone = self._gone or ClusterUnavailable(
            f"the Dask scheduler went away ({self.done} of {self.submitted} probes done; "
            f"{self._hint}): {detail}"
        )
        return self._gone

    def _alive(self) -> None:
        if self._gone is not None:
            raise self._gone
        status = self.client.status
        if status != "running":  # connecting again (its futures are cancelled), or closed
            raise self._lost(f"the client's connection is {status}")

    # -- the WorkerPool interface -------------------------------------------------------------

    @property
    def jobs(self) -> int:
        """The tasks that may be in flight (>= 1), or the number in flight for a batch."""
        if self._per_thread is None:
            return max(1, len(self._futures))
        return max(1, self._per_thread * self.threads())

    @property
    def running(self) -> list[Job]:
        return [job for job, _ in self._futures.values()]

    @property
    def busy(self) -> bool:
        return bool(self._futures)

    def has_room(self, estimate: int) -> bool:
        """Whether another task may be submitted now (the cluster's scheduler places it, within
        its workers' ``MEMORY``: ``estimate`` is not compared here)."""
        self._alive()
        return self._per_thread is None or len(self._futures) < self.jobs

    def submit(self, job: Job, estimate: int) -> None:
        resources = task_resources(self.workers(), estimate, self._gpu)
        index = self.submitted
        future = self.client.submit(
            _bake_task,
            job,
            *self._log,
            key=f"{self._prefix}-{index}",
            pure=False,
            retries=0,  # run_job never raises; a dead worker is the scheduler's to retry
            priority=-index,  # input order: the first probe first
            resources=resources or None,
        )
        self.submitted += 1
        self._futures[future] = (job, estimate)
        future.add_done_callback(self._finished)

    def _finished(self, future: distributed.Future) -> None:
        self._ready.set()
        if self._on_done is not None:
            self._on_done()

    def poll(self, timeout: float | None = None) -> list[BakeResult]:
        """Results finished since the last call (waits up to ``timeout`` for the first)."""
        from distributed import KilledWorker  # optional: imported once asked for

        self._ready.clear()
        done = [f for f in self._futures if f.done()]
        if not done and self._futures and timeout != 0:
            self._ready.wait(timeout)
            done = [f for f in self._futures if f.done()]
        results = []
        for future in done:
            job, estimate = self._futures.pop(future)
            try:
                result = future.result()
            except KilledWorker:
                result = batch.worker_failure(job, "the Dask workers died while baking it")
            except Exception as exc:
                if future.status == "cancelled" or _comm_error(exc):
                    self._futures[future] = (job, estimate)  # still ours to abandon
                    self._lost(_first_line(exc))
                    continue
                result = batch.worker_failure(job, f"worker failed: {exc!r}")
            result.memory_estimate = result.memory_estimate or estimate
            self.done += 1
            results.append(result)
        if not results:  # hand over what finished first; then say the scheduler went away
            self._alive()
        return results

    def terminate(self) -> list[Job]:
        """Release every task not yet collected; returns their jobs (abandoned)."""
        futures, self._futures = self._futures, {}
        for future in futures:  # no round trip to a scheduler that may be gone
            with contextlib.suppress(Exception):
                future.release()
        return [job for job, _ in futures.values()]

    def close(self) -> None:
        self.terminate()
        if self._stack is not None:
            self._stack.close()
            self._stack = None


def bake_cluster(
    probes: Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    settings: Settings,
    *,
    address: str | None = None,
    client: distributed.Client | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    force: bool = False,
    needs: SceneNeeds | None = None,
    on_result: Callable[[BakeResult], None] | None = None,
    log_level: int = logging.WARNING,
    info: dict[str, int] | None = None,
) -> list[BakeResult]:
    """:func:`satbake.service.batch.bake_many` with each probe a task on a Dask cluster; results
    in input order.  Give ``address`` (see :func:`parse_address`) or a connected ``client``.

    ``info`` (when given) is filled with ``workers``, ``threads`` and ``tasks``.
    """
    if (address is None) == (client is None):
        raise TypeError("bake_cluster needs address or client, not both")
    store = stores.uses_store(probes, out)  # URLs: satbake.service.stores, on the workers
    planner = stores.plan_jobs if store else batch.plan_jobs
    queue, estimates, targets = planner(probes, out, settings, cache_dir, force, needs)
    with contextlib.ExitStack() as stack:
        if client is None:
            assert address is not None
            client = stack.enter_context(connect(address, settings, log_level))
        pool = ClusterPool(client, settings, prefix="satbake-bake", log_level=log_level)
        results = _run(pool, queue, estimates, on_result, info)
    if store:  # what killed workers left on the store (staging, claims of this batch's token)
        stores.sweep(job for _, job in queue)
    for folder in dict.fromkeys(t.parent for t in targets):  # what killed workers left
        sweep_staging(folder)
    return results


def _run(
    pool: ClusterPool,
    queue: list[tuple[int, Job]],
    estimates: dict[int, int],
    on_result: Callable[[BakeResult], None] | None,
    info: dict[str, int] | None,
) -> list[BakeResult]:
    workers = pool.workers()
    results: dict[int, BakeResult] = {}
    try:
        for i, job in queue:  # input order: the i-th task's key ends in -i, its priority -i
            pool.submit(job, estimates[i])
        while pool.busy:
            for result in pool.poll(timeout=1.0):
                results[result.tag] = result
                if on_result is not None:
                    on_result(result)
    except BaseException:
        pool.terminate()
        raise
    if info is not None:
        info.update(
            workers=len(workers),
            threads=sum(int(w.get("nthreads", 1)) for w in workers.values()),
            tasks=len(queue),
        )
    return [results[i] for i in range(len(queue))]


def _comm_error(exc: BaseException) -> bool:
    from distributed.comm.core import CommClosedError  # optional: imported once asked for

    return isinstance(exc, (CommClosedError, OSError, TimeoutError)) or (
        type(exc).__name__ in ("CancelledError", "FutureCancelledError")
    )
