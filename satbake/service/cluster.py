"""``satbake bake --cluster ADDRESS``: the batch of :mod:`satbake.service.batch` on Dask.

Each probe is one Dask task that runs :func:`satbake.service.batch.run_job`, the per-probe bake
of the local batch, on a worker; the worker publishes its result into OUT by the same staged
atomic rename (``satbake.formats.atomic.staged_directory``) and through the same content cache,
so OUT and the cache folder must be paths that every worker sees, as they are on this machine (a
shared file system: NFS, Lustre, GPFS; docs/distributed.md).  Results come back as
:class:`BakeResult`, so the command prints the same progress lines, JSON summary and exit codes
as a local bake.

``ADDRESS`` is ``tcp://HOST:PORT`` (or ``tls://``, ``ucx://``, ``inproc://``) of a running
scheduler, or ``local:N`` to start a ``distributed.LocalCluster`` of N single-threaded worker
processes for the length of the batch.

Tasks carry the local batch's annotations: ``priority`` by input order (the first probe first),
and, when every worker declares a ``MEMORY`` resource (``dask worker ... --resources
MEMORY=8e9``; ``local:N`` gives each worker ``max_memory / N``), ``resources={"MEMORY":
estimate}`` from :func:`satbake.service.batch.estimate_memory`, capped at the largest worker's,
so a probe larger than any worker's budget still runs, alone on the largest.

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
import os
import shutil
import tempfile
import uuid
from collections.abc import Callable, Iterator, Sequence
from types import ModuleType
from typing import TYPE_CHECKING, Any

from satbake.config import parse_cluster_address as parse_address
from satbake.errors import BackendUnavailable
from satbake.formats.atomic import sweep_staging
from satbake.service import batch
from satbake.service.batch import BakeResult, Job
from satbake.settings import Settings

if TYPE_CHECKING:
    import distributed

    from satbake.pipeline.scene import SceneNeeds

__all__ = ["ClusterUnavailable", "bake_cluster", "parse_address"]

INSTALL_HINT = "pip install 'satbake[cluster]' (or bash scripts/setup.sh --cluster)"
CONNECT_TIMEOUT = 10.0  # seconds to reach a scheduler before giving up (exit 4)


class ClusterUnavailable(BackendUnavailable):
    """The Dask scheduler cannot be reached (or went away), or Dask is not installed (exit 4)."""


# --- on a worker ---------------------------------------------------------------------------------

_PREPARED_LEVEL: int | None = None


def _bake_task(job: Job, log_level: int) -> BakeResult:
    """One probe on a Dask worker: the local batch's :func:`run_job`, after the set-up the local
    batch's workers get (:func:`satbake.service.batch.prepare_worker`), once per worker process."""
    global _PREPARED_LEVEL
    if log_level != _PREPARED_LEVEL:
        batch.prepare_worker("text", log_level)
        _PREPARED_LEVEL = log_level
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


def worker_memory(client: distributed.Client) -> int | None:
    """The largest ``MEMORY`` resource of the workers, or None unless every worker has one."""
    workers = client.scheduler_info(n_workers=-1).get("workers", {})
    found = [w.get("resources", {}).get("MEMORY") for w in workers.values()]
    if not found or any(m is None for m in found):
        return None
    return int(max(found))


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
    queue, estimates, targets = batch.plan_jobs(probes, out, settings, cache_dir, force, needs)
    if client is not None:
        results = _run(client, queue, estimates, on_result, log_level, info)
    else:
        assert address is not None
        with connect(address, settings, log_level) as own:
            results = _run(own, queue, estimates, on_result, log_level, info)
    for folder in dict.fromkeys(t.parent for t in targets):  # what killed workers left
        sweep_staging(folder)
    return results


def _run(
    client: distributed.Client,
    queue: list[tuple[int, Job]],
    estimates: dict[int, int],
    on_result: Callable[[BakeResult], None] | None,
    log_level: int,
    info: dict[str, int] | None,
) -> list[BakeResult]:
    from distributed import KilledWorker, as_completed  # optional: imported once asked for

    count = len(queue)
    try:
        workers = client.scheduler_info(n_workers=-1).get("workers", {})
        memory = worker_memory(client)
    except (OSError, TimeoutError) as exc:
        raise ClusterUnavailable(f"the Dask scheduler went away: {_first_line(exc)}") from None
    batch_id = uuid.uuid4().hex[:12]
    futures: dict[distributed.Future, int] = {}
    jobs = dict(queue)
    for i, job in queue:
        options: dict[str, Any] = {"priority": count - i}  # input order: the first probe first
        if memory is not None:
            options["resources"] = {"MEMORY": min(estimates[i], memory)}
        future = client.submit(
            _bake_task,
            job,
            log_level,
            key=f"satbake-bake-{batch_id}-{i}",
            pure=False,
            retries=0,  # run_job never raises; a dead worker is the scheduler's to retry
            **options,
        )
        futures[future] = i
    results: dict[int, BakeResult] = {}
    try:
        for future in as_completed(list(futures), loop=client.loop):
            i = futures[future]
            try:
                result = future.result()
            except KilledWorker:
                result = batch.worker_failure(jobs[i], "the Dask workers died while baking it")
            except Exception as exc:
                if future.status == "cancelled" or _comm_error(exc):
                    raise ClusterUnavailable(
                        f"the Dask scheduler went away ({len(results)} of {count} probes done; "
                        f"a rerun reuses them): {_first_line(exc)}"
                    ) from None
                result = batch.worker_failure(jobs[i], f"worker failed: {exc!r}")
            result.memory_estimate = result.memory_estimate or estimates[i]
            results[i] = result
            if on_result is not None:
                on_result(result)
    except BaseException:
        with contextlib.suppress(Exception):
            client.cancel(list(futures), force=True)
        raise
    if info is not None:
        info.update(
            workers=len(workers),
            threads=sum(int(w.get("nthreads", 1)) for w in workers.values()),
            tasks=count,
        )
    return [results[i] for i in range(count)]


def _comm_error(exc: BaseException) -> bool:
    from distributed.comm.core import CommClosedError  # optional: imported once asked for

    return isinstance(exc, (CommClosedError, OSError, TimeoutError)) or (
        type(exc).__name__ in ("CancelledError", "FutureCancelledError")
    )
