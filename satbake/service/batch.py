"""Many probes at once: inputs and globs -> output folders, in parallel within a memory budget.

:func:`bake_many` is what ``satbake bake`` runs.  Each probe is one :class:`Job`; jobs run in
worker processes (:class:`WorkerPool`: ``concurrent.futures.ProcessPoolExecutor``, spawn start
method) when there are several workers, else in this process.  Jobs start largest estimate first
(the small ones fill in at the end), each only while the sum of the running jobs'
:func:`estimate_memory` stays within the budget (``Settings.max_memory``, default
4 GiB); one job always runs, however large, and then runs alone.  Every job ends in a
:class:`BakeResult`: a failing probe is reported and never stops the others.  A worker that dies
(a crash in a native library, the OOM killer) fails only the job that killed it: the jobs that were
running beside it are retried one at a time, and a job that kills a worker twice is reported as an
internal error.

Worker hook (for tests; documented in ``docs/pipeline.md``): ``SATBAKE_WORKER_HOOK=module:function``
names a function that every process baking jobs (a worker process, a Dask worker, or this process
when it bakes in-process) imports and calls, with no arguments, once before its first job
(:func:`run_worker_hook`).  The reliability tests install their faults through it
(``tests/helpers/faults.py``: a full disk, a slow bake, a worker that dies).
"""

from __future__ import annotations

import atexit
import concurrent.futures
import contextlib
import ctypes
import glob
import importlib
import logging
import math
import multiprocessing
import os
import signal
import stat
import struct
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from satbake.config import plan_cache_bytes
from satbake.errors import ExitCode, OutputError, SatbakeError, SettingsError
from satbake.formats.atomic import sweep_staging
from satbake.service import naming
from satbake.service.logs import LogFormat, configure_logging, library_handler
from satbake.settings import Settings, face_layout

if TYPE_CHECKING:
    from satbake.pipeline.scene import SceneNeeds

__all__ = [
    "PROBE_SUFFIXES",
    "BakeResult",
    "Job",
    "WorkerPool",
    "bake_many",
    "destinations",
    "estimate_memory",
    "expand_inputs",
    "outside_outputs",
    "overall_exit_code",
    "plan_jobs",
    "run_job",
    "run_worker_hook",
]

PROBE_SUFFIXES = (".exr", ".hdr", ".rgbe", ".pic", ".tif", ".tiff", ".pfm", ".png", ".jpg", ".jpeg")
WORKER_HOOK_VARIABLE = "SATBAKE_WORKER_HOOK"
BASELINE_BYTES = 160 << 20  # interpreter, numpy, OIIO, OCIO, lookup temporaries
_CHUNK_BYTES = (1 << 18) * 3 * 8 * 6  # probe.lookup's float64 temporaries per chunk


@dataclass(frozen=True)
class Job:
    """One probe to bake into ``out`` (all fields picklable: jobs cross process boundaries)."""

    probe: str
    out: str
    settings: Settings
    cache_dir: str | None = None
    force: bool = False
    needs: SceneNeeds | None = None
    input_name: str | None = None
    tag: Any = None  # the caller's own reference (a batch's index, the daemon's input name)


@dataclass
class BakeResult:
    """What happened to one job; :meth:`to_json` is one entry of ``satbake bake --json``."""

    probe: str
    out: str
    ok: bool
    exit_code: int
    seconds: float
    error: str = ""
    error_kind: str = ""  # the error class: ProbeError, OutputError, ... (empty when ok)
    outcome: str = ""  # baked | reused | unchanged (the cache's word), empty on failure
    backend: str = ""
    skipped: list[dict[str, Any]] = field(default_factory=list)
    memory_estimate: int = 0
    tag: Any = None  # the job's tag

    @classmethod
    def failure(
        cls,
        job: Job,
        exit_code: int,
        error: str,
        error_kind: str,
        seconds: float = 0.0,
        memory_estimate: int = 0,
    ) -> BakeResult:
        """A failed result of ``job``."""
        return cls(
            job.probe,
            job.out,
            False,
            exit_code,
            seconds,
            error,
            error_kind,
            memory_estimate=memory_estimate,
            tag=job.tag,
        )

    def to_json(self) -> dict[str, Any]:
        data: dict[str, Any] = {
            "probe": self.probe,
            "ok": self.ok,
            "exit_code": self.exit_code,
            "seconds": round(self.seconds, 4),
            "memory_estimate": self.memory_estimate,
        }
        if self.ok:
            data.update(
                out=self.out,
                manifest=(  # OUT on a store: a URL, which Path would mangle
                    f"{self.out}/manifest.json"
                    if "://" in self.out
                    else str(Path(self.out) / "manifest.json")
                ),
                outcome=self.outcome,
                backend=self.backend,
                skipped=self.skipped,
            )
        else:
            data.update(error=self.error, error_kind=self.error_kind)
        return data


# --- inputs and destinations ---------------------------------------------------------------------


def expand_inputs(patterns: Iterable[str | os.PathLike[str]]) -> tuple[list[str], list[str]]:
    """(probe paths, patterns that matched nothing).

    A glob (``*``, ``?``, ``[``; ``**`` recurses) expands to its matching files, sorted; a folder
    to the probe files directly inside it (:data:`PROBE_SUFFIXES`); anything else is kept as
    given, so a missing file is reported by its bake.  Duplicates are dropped, order kept.  A
    FIFO or device counts as a file here, so its bake refuses it by name (bad input).
    """
    found: list[str] = []
    unmatched: list[str] = []
    for pattern in patterns:
        text = os.fspath(pattern)
        if glob.has_magic(text) and "{face}" not in text:
            # Anything but a folder: a FIFO or device that matches fails by name (bad input).
            matches = sorted(p for p in glob.glob(text, recursive=True) if _not_folder(p))
            if not matches:
                unmatched.append(text)
            found.extend(matches)
        elif Path(text).is_dir():
            inside = sorted(
                str(p)
                for p in Path(text).iterdir()
                if _not_folder(p) and p.suffix.lower() in PROBE_SUFFIXES
            )
            if not inside:
                unmatched.append(text)
            found.extend(inside)
        else:
            found.append(text)
    return list(dict.fromkeys(found)), unmatched


def outside_outputs(
    probes: Sequence[str],
    out: str | os.PathLike[str],
    cache_dir: str | os.PathLike[str] | None = None,
) -> tuple[list[str], list[str]]:
    """(probes to bake, probes skipped as satbake's own files).

    An input inside ``cache_dir``, or inside a folder of ``out`` that satbake made (a result
    folder, one holding ``manifest.json``; a hidden one: staging, cache, the daemon's work) is
    skipped: a recursive glob over a tree that holds OUT would otherwise bake satbake's outputs.
    Other inputs under ``out`` (``-o .`` with probes in subfolders) are kept.  Paths are
    compared resolved (links followed), so ``..`` or a link cannot hide one.
    """
    root = Path(os.path.realpath(out))
    cache = None if cache_dir is None else Path(os.path.realpath(cache_dir))
    kept: list[str] = []
    skipped: list[str] = []
    for probe in probes:
        real = Path(os.path.realpath(probe))
        parts = real.relative_to(root).parts if real.is_relative_to(root) else ()
        inside = len(parts) > 1 and (
            parts[0].startswith(".") or (root / parts[0] / "manifest.json").is_file()
        )
        if inside or (cache is not None and real.is_relative_to(cache)):
            skipped.append(probe)
        else:
            kept.append(probe)
    return kept, skipped


def _not_folder(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` exists (following links) and is not a folder: a file, FIFO, device."""
    try:
        return not stat.S_ISDIR(os.stat(path).st_mode)
    except OSError:
        return False


def destinations(
    probes: Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    reserved: Iterable[str] = (),
) -> list[Path]:
    """``OUT/<name>`` per probe, by the naming policy of :mod:`satbake.service.naming`."""
    return [Path(out) / n.name for n in naming.plan(probes, reserved)]


# --- memory --------------------------------------------------------------------------------------


def _texel_angle(width: int, height: int) -> float:
    """A probe's texel angle from its header alone (projection guessed from the aspect)."""
    aspect = width / max(height, 1)
    if abs(aspect - 2.0) < 0.05:
        return math.pi / height
    if abs(aspect - 1.0) < 0.05:
        return 2 * math.pi / height
    face = min(width, height) / (3 if 0.6 < aspect < 1.5 else 1)  # crosses and strips
    return math.pi / (2 * max(face, 1))


def estimate_memory(
    probe: str | os.PathLike[str],
    settings: Settings,
    size: tuple[int, int] | None = None,
) -> int:
    """Peak bytes one bake of ``probe`` is expected to need, from its header only.

    Source pixels (float32, twice: read + colour conversion), the padded faces, the float64
    lookup temporaries, and per order the table with its build temporaries (``wrap``: 8 or 16
    bytes per channel; ``paper`` 4; ``float64`` 8), plus :data:`BASELINE_BYTES` and the
    resampling plans a worker keeps (:data:`WORKER_PLAN_CACHE_MIB`).  The header is
    parsed here in Python (:func:`image_size`), never by a native library in the calling process,
    so a malicious file cannot crash the scheduler; an unknown header gives the baseline.
    ``size`` (width, height), when given, stands for the header (a probe on a store:
    ``satbake.service.stores`` reads its header through fsspec).
    """
    path = os.fspath(probe).replace("{face}", "px")
    width, height = (image_size(path) if size is None else size) or (0, 0)
    if not width:
        return BASELINE_BYTES
    face, padding, _ = face_layout(settings, _texel_angle(width, height))
    texels = (face + 2 * padding) ** 2
    files = 6 if "{face}" in os.fspath(probe) else 1
    source = files * width * height * 3 * 4 * 2
    faces = 2 * texels * 3 * 4 * 2
    tables = 0
    if "sat" in settings.outputs or "chain" in settings.outputs:
        for order in settings.orders:
            per_channel = {"wrap": 8 if order <= 2 else 16, "paper": 4}.get(settings.encoding, 8)
            tables += 2 * texels * 3 * per_channel * 3
    plans = WORKER_PLAN_CACHE_MIB << 20  # what a worker may keep (satbake.config)
    return int(BASELINE_BYTES + source + faces + tables + _CHUNK_BYTES + plans)


def image_size(path: str | os.PathLike[str]) -> tuple[int, int] | None:
    """(width, height) from the header of an OpenEXR, Radiance HDR, PFM or PNG file, or None."""
    head = read_head(path, 1 << 16)
    return None if head is None else head_size(head)


def head_size(head: bytes) -> tuple[int, int] | None:
    """(width, height) from the first bytes of an image file (:func:`image_size`), or None."""
    try:
        if head[:4] == b"\x76\x2f\x31\x01":  # OpenEXR: attributes until an empty name
            at = 8
            while at < len(head) and head[at] != 0:
                name_end = head.index(b"\0", at)
                type_end = head.index(b"\0", name_end + 1)
                size = struct.unpack_from("<i", head, type_end + 1)[0]
                value = type_end + 5
                if head[at:name_end] == b"dataWindow" and size == 16:
                    x0, y0, x1, y1 = struct.unpack_from("<4i", head, value)
                    return x1 - x0 + 1, y1 - y0 + 1
                at = value + size
            return None
        if head[:2] == b"#?":  # Radiance: header lines, a blank line, then "-Y H +X W"
            lines = head.split(b"\n")
            blank = lines.index(b"")
            fields = lines[blank + 1].split()
            axes = {fields[0][1:]: int(fields[1]), fields[2][1:]: int(fields[3])}
            return axes[b"X"], axes[b"Y"]
        if head[:2] in (b"PF", b"Pf"):  # PFM: "PF\nW H\nscale\n"
            width, height = head.split(b"\n")[1].split()[:2]
            return int(width), int(height)
        if head[:8] == b"\x89PNG\r\n\x1a\n":
            width, height = struct.unpack_from(">2I", head, 16)
            return int(width), int(height)
    except (ValueError, IndexError, KeyError, struct.error):
        return None
    return None


def read_head(path: str | os.PathLike[str], size: int) -> bytes | None:
    """The first ``size`` bytes of a regular file, or None (missing, unreadable, not regular).

    Checked with ``stat`` before it is opened (a device is never opened), then opened with
    ``O_NONBLOCK`` and checked again with ``fstat``, so a FIFO swapped in never blocks.
    """
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            return None
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return None
        return os.read(fd, size)
    except OSError:
        return None
    finally:
        os.close(fd)


# --- running one job -----------------------------------------------------------------------------


def run_job(job: Job) -> BakeResult:
    """Bake one job; never raises (errors become a failed :class:`BakeResult`)."""
    start = time.perf_counter()
    estimate = estimate_memory(job.probe, job.settings)
    return job_result(job, start, lambda: estimate, lambda: bake_job(job))


def bake_job(job: Job, probe: str | None = None) -> dict[str, Any]:
    """:func:`satbake.pipeline.flow.bake` of ``job`` (of the file ``probe`` in its place, e.g. a
    store job's local copy); returns the manifest."""
    # Imported here: the pipeline loads numpy and the compiled stages, which the parent of a
    # batch of worker processes never needs (it schedules from the probes' headers).
    from satbake.pipeline.flow import bake

    return bake(
        job.probe if probe is None else probe,
        job.out,
        settings=job.settings,
        cache=job.cache_dir,
        force=job.force,
        needs=job.needs,
        input_name=job.input_name if probe is None else (job.input_name or job.probe),
    )


def job_result(
    job: Job,
    start: float,
    estimate: Callable[[], int],
    make: Callable[[], dict[str, Any]],
    name_in_errors: Callable[[str], str] = lambda text: text,
) -> BakeResult:
    """The :class:`BakeResult` of ``make()`` (a bake returning its manifest); never raises.

    A :class:`~satbake.errors.SatbakeError` keeps its exit code and line, running out of memory
    and a bug (with its traceback) are internal errors; ``name_in_errors`` rewrites an error's
    text (a store job names the URL, not the worker's local copy); ``estimate()`` is read after
    ``make`` ran or failed (a store job knows it only once its probe is fetched).
    """

    failure: tuple[int, str | None, str] | None = None  # (exit code, line, kind)
    try:
        manifest = make()
    except SatbakeError as exc:
        failure = (exc.exit_code, str(exc), type(exc).__name__)
    except MemoryError:
        failure = (ExitCode.INTERNAL, None, "MemoryError")  # its line names the estimate
    except Exception as exc:  # a bug: report it with its traceback, keep going
        detail = "".join(traceback.format_exception(exc)).rstrip()
        message = f"{job.probe}: internal error: {exc!r}\n{detail}"
        failure = (ExitCode.INTERNAL, message, type(exc).__name__)
    memory = estimate()  # once, after the bake: a store job knows it once its probe is fetched
    seconds = time.perf_counter() - start
    if failure is not None:
        code, error, kind = failure
        if error is None:
            error = f"{job.probe}: out of memory (estimate {memory >> 20} MiB)"
        return BakeResult.failure(job, code, name_in_errors(error), kind, seconds, memory)
    return BakeResult(
        job.probe,
        job.out,
        True,
        ExitCode.OK,
        seconds,
        outcome=manifest.get("cache", {}).get("outcome", "baked"),
        backend=manifest.get("backend", {}).get("name", ""),
        skipped=list(manifest.get("skipped", [])),
        memory_estimate=memory,
        tag=job.tag,
    )


def worker_failure(job: Job, why: str) -> BakeResult:
    """The result of a job whose worker died under it (or could not run it): an internal error."""
    return BakeResult.failure(job, ExitCode.INTERNAL, f"{job.probe}: {why}", "WorkerDied")


BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
HUGEPAGE_VARIABLE = "NUMPY_MADVISE_HUGEPAGE"
"""Set to 0 for satbake's own processes (the CLI, batch workers) unless already set: numpy asks
for transparent huge pages for every array of 4 MB or more, and where the kernel's THP ``defrag``
is ``madvise`` (Debian's and Ubuntu's default) a page fault in such an array may compact memory
synchronously; on the development VM that stalled a bake's 33 MB KTX2 texels for 0.1-0.2 s in
two bakes of three (docs/decisions.md 18).  A library caller's own process is left alone."""


@contextlib.contextmanager
def environment_defaults(**values: str) -> Iterator[None]:
    """``values`` set in ``os.environ`` where unset (a user's own win), for the worker processes
    spawned meanwhile to inherit; this process's environment is restored afterwards."""
    added = {k: v for k, v in values.items() if k not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for name in added:
            os.environ.pop(name, None)


def worker_environment(threads: int) -> contextlib.AbstractContextManager[None]:
    """While workers are spawned, so they inherit them: :data:`BLAS_THREAD_VARIABLES` set to
    ``threads`` and :data:`HUGEPAGE_VARIABLE` to 0, each only where unset."""
    values = dict.fromkeys(BLAS_THREAD_VARIABLES, str(threads))
    return environment_defaults(**values, **{HUGEPAGE_VARIABLE: "0"})


WORKER_PLAN_CACHE_MIB = 256  # satbake.source.resample plans a worker keeps for the probes after


def _leave_worker() -> None:
    """A worker's exit handler: flush the logs and leave with ``os._exit(0)``.

    Registered when the worker starts, so the handlers of everything imported later run before
    it; what it skips is logging's own handler (done here) and the interpreter's
    finalisation (unloading OpenEXR, OpenColorIO, numpy and the compiled kernels: 0.1 s, which
    the pool's shutdown would wait for).  A worker reaches it only through a normal exit, after
    the pool's shutdown sentinel, when its exit status is 0 anyway.
    """
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(0)


def _worker_init(log_format: LogFormat, log_level: int, threads: int = 0) -> None:
    """In each worker: die with the parent, leave SIGINT to the parent, use ``threads``
    compiled-kernel threads (0: all the CPUs this process may run on; a ``SATBAKE_CPU_THREADS``
    already in the environment is kept), then :func:`prepare_worker`.

    Workers share the CPUs: ``jobs`` workers of ``cpu_count`` threads each would oversubscribe
    them, and a parallel kernel then waits at its barrier for a thread the OS has preempted (a
    scheduler slice, milliseconds, per kernel).  :class:`WorkerPool` gives each worker
    ``cpu_count // jobs`` threads.  Their BLAS (numpy's OpenBLAS) gets as many through
    :data:`BLAS_THREAD_VARIABLES`, which the pool sets (unless already set) only while it
    spawns workers: BLAS reads them only when it loads, and its idle threads
    spin; two workers' spinning BLAS threads on two cores made one 400-point eigenproblem take
    1.6 s instead of 20 ms.
    """
    atexit.register(_leave_worker)
    if threads > 0:  # a user's own SATBAKE_CPU_THREADS wins
        os.environ.setdefault("SATBAKE_CPU_THREADS", str(threads))
        from satbake import native  # here: a batch's parent never loads the compiled kernels

        native.set_threads(native.default_threads())
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if sys.platform.startswith("linux"):
        parent = os.getppid()
        with contextlib.suppress(Exception):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        if os.getppid() != parent:  # the parent died before the line above
            os._exit(1)
    prepare_worker(log_format, log_level)


def prepare_worker(log_format: LogFormat, log_level: int) -> None:
    """What every worker process of a batch (local or Dask) does before its first job: keep
    resampling plans for later probes of the same geometry (``satbake.source.resample``;
    ``$SATBAKE_PLAN_CACHE_MIB``, default :data:`WORKER_PLAN_CACHE_MIB`), log the library's records
    like its parent (``text`` lines or ``json`` events on stderr) and run the worker hook."""
    os.environ.setdefault("SATBAKE_PLAN_CACHE_MIB", str(WORKER_PLAN_CACHE_MIB))
    if "satbake.source.resample" in sys.modules:  # imported before this ran: it read the old value
        # Already loaded, so free here; at the top it would load numpy into a batch's parent.
        from satbake.source import resample

        resample.PLAN_CACHE_BYTES = plan_cache_bytes()
    configure_logging(log_level, library_handler(log_format, pid=os.getpid()))
    run_worker_hook()


_hooks_run: set[str] = set()  # the SATBAKE_WORKER_HOOK values this process has called


def run_worker_hook() -> None:
    """Call the function ``$SATBAKE_WORKER_HOOK`` names (``module:function``), once per process.

    A value that names no importable function is a :class:`~satbake.errors.SettingsError`."""
    spec = os.environ.get(WORKER_HOOK_VARIABLE, "")
    if not spec or spec in _hooks_run:
        return
    module_name, _, function_name = spec.partition(":")
    try:
        hook = getattr(importlib.import_module(module_name), function_name)
    except (ImportError, AttributeError, ValueError) as exc:
        raise SettingsError(
            f"environment: {WORKER_HOOK_VARIABLE}={spec!r}: not an importable "
            f"module:function ({exc})"
        ) from None
    _hooks_run.add(spec)
    hook()


# --- the pool ------------------------------------------------------------------------------------


@dataclass
class _Running:
    job: Job
    estimate: int
    solo: bool


class WorkerPool:
    """Bounded parallel bakes: at most ``jobs`` at once, within ``budget`` bytes of estimates.

    ``jobs`` 0 runs each job in this process, synchronously, inside :meth:`submit` (for tests
    and for one-probe runs).  :meth:`poll` returns finished results; :meth:`terminate` kills the
    workers at once (the daemon's abandon path).  ``on_done`` is called (from a pool thread)
    whenever a job ends, so a waiting loop can wake up.
    """

    def __init__(
        self,
        jobs: int,
        budget: int,
        log_format: LogFormat = "text",
        log_level: int = logging.WARNING,
        on_done: Callable[[], None] | None = None,
    ) -> None:
        self.jobs = jobs
        self.budget = budget
        self._log = (log_format, log_level)
        self._threads = max(1, (os.cpu_count() or 1) // max(1, jobs))
        self._on_done = on_done
        self._executor: concurrent.futures.ProcessPoolExecutor | None = None
        self._running: dict[concurrent.futures.Future[BakeResult], _Running] = {}
        self._done: list[BakeResult] = []
        self._retry: list[tuple[Job, int]] = []  # jobs caught in a worker crash, run solo
        self._crashes: dict[int, int] = {}  # id(job) -> crashes seen

    @property
    def running(self) -> list[Job]:
        return [r.job for r in self._running.values()]

    @property
    def busy(self) -> bool:
        return bool(self._running or self._retry or self._done)

    def used(self) -> int:
        return sum(r.estimate for r in self._running.values())

    def has_room(self, estimate: int) -> bool:
        """Whether a job of ``estimate`` bytes may start now."""
        if self._retry or any(r.solo for r in self._running.values()):
            return False
        if self.jobs <= 0 or not self._running:
            return True
        return len(self._running) < self.jobs and self.used() + estimate <= self.budget

    def submit(self, job: Job, estimate: int) -> None:
        if self.jobs <= 0:
            run_worker_hook()  # this process is the worker
            self._done.append(run_job(job))
            return
        self._start(job, estimate, solo=estimate > self.budget)

    def _start(self, job: Job, estimate: int, solo: bool) -> None:
        if self._executor is None:
            self._executor = concurrent.futures.ProcessPoolExecutor(
                max_workers=self.jobs,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_worker_init,
                initargs=(*self._log, self._threads),
            )
        try:
            with worker_environment(self._threads):  # submit is where the pool spawns workers
                future = self._executor.submit(run_job, job)
        except concurrent.futures.process.BrokenProcessPool:
            self._reset()
            self._start(job, estimate, solo)
            return
        self._running[future] = _Running(job, estimate, solo)
        if self._on_done is not None:
            callback = self._on_done
            future.add_done_callback(lambda _: callback())

    def poll(self, timeout: float | None = None) -> list[BakeResult]:
        """Results finished since the last call (waits up to ``timeout`` for the first)."""
        if self._retry and not self._running:
            job, estimate = self._retry.pop(0)
            self._start(job, estimate, solo=True)
        if self._running and not self._done:
            concurrent.futures.wait(
                list(self._running), timeout=timeout, return_when="FIRST_COMPLETED"
            )
        broken = False
        for future in [f for f in self._running if f.done()]:
            running = self._running.pop(future)
            try:
                self._done.append(future.result())
            except concurrent.futures.process.BrokenProcessPool:
                broken = True
                self._crashed(running)
            except Exception as exc:  # pickling problems and the like: a bug, reported
                self._done.append(worker_failure(running.job, f"worker failed: {exc!r}"))
        if broken:
            self._reset()
        done, self._done = self._done, []
        return done

    def _crashed(self, running: _Running) -> None:
        key = id(running.job)
        self._crashes[key] = self._crashes.get(key, 0) + 1
        if running.solo or self._crashes[key] >= 2:
            why = "the worker process died while baking it"
            self._done.append(worker_failure(running.job, why))
        else:
            self._retry.append((running.job, running.estimate))

    def _reset(self) -> None:
        for future, running in list(self._running.items()):  # the rest of the broken pool
            self._running.pop(future)
            self._crashed(running)
        if self._executor is not None:
            self._executor.shutdown(wait=False, cancel_futures=True)
        self._executor = None

    def terminate(self) -> list[Job]:
        """Kill every worker now; returns the jobs that were running (abandoned)."""
        abandoned = self.running + [job for job, _ in self._retry]
        executor, self._executor = self._executor, None
        self._running.clear()
        self._retry.clear()
        if executor is not None:
            processes = dict(getattr(executor, "_processes", None) or {})
            for process in processes.values():
                with contextlib.suppress(Exception):
                    process.kill()
            executor.shutdown(wait=False, cancel_futures=True)
            for process in processes.values():
                with contextlib.suppress(Exception):
                    process.join(timeout=2)
        return abandoned

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None


# --- many probes ---------------------------------------------------------------------------------


def default_jobs(count: int) -> int:
    return max(1, min(count, os.cpu_count() or 1))


def _check_folder(folder: Path) -> None:
    """OutputError when ``folder``, or the nearest part of it that exists, is not a folder."""
    for part in (folder, *folder.parents):
        if part.exists() or part.is_symlink():
            if not part.is_dir():
                what = "is a file" if part == folder else f"cannot be created: {part} is a file"
                raise OutputError(f"{folder}: output folder {what}, not a folder")
            return


def plan_jobs(
    probes: Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    settings: Settings,
    cache_dir: str | os.PathLike[str] | None = None,
    force: bool = False,
    needs: SceneNeeds | None = None,
) -> tuple[list[tuple[int, Job]], dict[int, int], list[Path]]:
    """What every batch (local or ``satbake.service.cluster``) does first: ``([(i, Job)] in
    input order, {i: estimate_memory}, destinations)``, after checking OUT and the cache folder
    and sweeping the staging folders that killed bakes left beside the destinations."""
    names = [os.fspath(p) for p in probes]
    for folder in (out, cache_dir):  # a file in the way fails every probe: say so once (exit 5)
        if folder is not None:
            _check_folder(Path(folder))
    targets = destinations(names, out, naming.reserved_in(out, cache_dir))
    cache = None if cache_dir is None else os.fspath(cache_dir)
    queue = [
        (i, Job(p, str(t), settings, cache, force, needs, tag=i))
        for i, (p, t) in enumerate(zip(names, targets, strict=True))
    ]
    estimates = {i: estimate_memory(job.probe, settings) for i, job in queue}
    for folder in dict.fromkeys(t.parent for t in targets):  # what killed bakes left
        sweep_staging(folder)
    return queue, estimates, targets


def bake_many(
    probes: Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    settings: Settings,
    *,
    jobs: int | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    force: bool = False,
    needs: SceneNeeds | None = None,
    on_result: Callable[[BakeResult], None] | None = None,
    log_level: int = logging.WARNING,
) -> list[BakeResult]:
    """Bake every probe into ``destinations(probes, out)``; results in input order.

    ``jobs`` None: one per CPU (at most one per probe); 1 bakes in this process.  The memory
    budget is ``settings.max_memory``.  ``cache_dir`` None disables the cache.
    """
    queue, estimates, targets = plan_jobs(probes, out, settings, cache_dir, force, needs)
    count = len(queue)
    workers = default_jobs(count) if jobs is None else max(1, jobs)
    # Largest first (longest-processing-time order, the estimate standing in for the time): the
    # small probes fill in at the end, so the workers finish together.  Results keep input order.
    queue.sort(key=lambda item: -estimates[item[0]])
    results: dict[int, BakeResult] = {}
    pool = WorkerPool(
        0 if workers == 1 or count <= 1 else workers, settings.max_memory, "text", log_level
    )
    try:
        while queue or pool.busy:
            while queue:
                fits = [k for k, (i, _) in enumerate(queue) if pool.has_room(estimates[i])]
                if not fits:
                    break
                i, job = queue.pop(fits[0])
                pool.submit(job, estimates[i])
                if pool.jobs <= 0:
                    break  # in-process: hand each result over before the next bake
            for result in pool.poll(timeout=0.5):
                result.memory_estimate = result.memory_estimate or estimates[result.tag]
                results[result.tag] = result
                if on_result is not None:
                    on_result(result)
    except BaseException:  # SIGINT / SIGTERM (KeyboardInterrupt): stop the workers now
        pool.terminate()
        for folder in dict.fromkeys(t.parent for t in targets):  # the staging they held
            sweep_staging(folder)
        raise
    finally:
        pool.close()
    return [results[i] for i in range(count)]


def overall_exit_code(codes: Sequence[int]) -> int:
    """The exit code of a batch from its probes' codes: OK when every probe was done; when every
    probe failed the same way, that code; otherwise PARTIAL."""
    failed = [code for code in codes if code != ExitCode.OK]
    if not failed:
        return ExitCode.OK
    if len(failed) < len(codes):
        return ExitCode.PARTIAL
    return failed[0] if len(set(failed)) == 1 else ExitCode.PARTIAL
