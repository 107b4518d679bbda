"""The watched-folder daemon behind ``satbake watch INBOX -o OUT`` (library side).

:class:`Watcher` finds probe files under INBOX (inotify through watchdog, or a polling scan), takes
each one once it is complete, bakes it into ``OUT/<name>/`` through :mod:`satbake.service.batch`
workers, and records what it did in a SQLite state under OUT, so each input is processed exactly
once per content, across restarts; :class:`WatchOptions` says how it runs.  Guarantees (each has
a test in ``tests/service/test_watch.py``):

* **Complete files only.**  A file is taken when its size, mtime and inode have not changed for
  ``settle`` seconds (or, with ``close_write``, at inotify's close-after-write when nothing changed
  since).  The bake reads a private snapshot (``OUT/.satbake-work/``) whose sha256 is checked.
* **Exactly once per content.**  ``processed(name, sha256, settings key)`` is written in the same
  transaction that ends a job; a file replaced with new content has a new sha256 and bakes again.
  A bake interrupted by a crash is redone at the next start (its row is still ``baking``).
* **No partial output.**  Bakes write a hidden staging folder renamed into place
  (:func:`satbake.formats.atomic.staged_directory`); stale staging folders of interrupted jobs
  are removed.
* **Bad input is quarantined.**  Unreadable, truncated, NaN, empty or non-probe files move to
  ``OUT/failed/`` with ``<name>.error.txt`` saying why; the daemon keeps going.
* **A paused writer is not quarantined.**  A file that fails as bad input but was modified less
  than ``quarantine_after`` seconds ago (default ``max(5 x settle, 10)``) is held: it is watched
  again, settles again when it stops changing and is baked again (a ``held`` event).  Only a
  file unchanged for that whole window that still fails is quarantined.
* **Transient failures are retried** (disk full, no backend, a crashed worker): after
  ``retry_delay`` seconds, doubling, up to ``max_attempts`` (then a crashing input is quarantined;
  a write failure waits for new content or a restart).
* **Stays inside its folders.**  Symlinks are followed only when their target is inside INBOX
  (others are quarantined as refused); output folders follow :mod:`satbake.service.naming` (one
  safe, unique folder directly inside OUT, never the daemon's own ``failed``/work folders), and the
  name given to an input is persisted; nothing is written outside OUT except moving bad inputs
  out of INBOX.  One daemon per OUT (an exclusive lock).
* **Clean stop.**  :meth:`Watcher.stop` (SIGTERM / SIGINT in the CLI) lets running bakes finish
  for ``grace`` seconds, then kills them; their rows go back to the queue.

With ``options.cluster`` (``satbake watch --cluster ADDRESS``) the same loop hands its jobs to a
:class:`satbake.service.cluster.ClusterPool` instead of the local :class:`WorkerPool`: each job is
a Dask task, at most two per worker thread in flight, and everything above (the state, the
snapshots, which live in OUT and so must be on a file system every worker sees, quarantine,
retries, ``once``) is unchanged.  A scheduler that goes away ends :meth:`Watcher.run` with
:class:`~satbake.service.cluster.ClusterUnavailable` (exit 4): the running jobs go back to the
queue, as at a clean stop, and the next start bakes them (through the cache: what a worker had
already published is ``unchanged``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import errno
import fcntl
import hashlib
import json
import os
import shutil
import sqlite3
import stat as stat_mod
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path, PurePath
from typing import IO, TYPE_CHECKING, Any

from watchdog.events import FileSystemEvent, FileSystemEventHandler
from watchdog.observers import Observer

from satbake._version import __version__
from satbake.config import PipelineOptions
from satbake.errors import ExitCode, OutputBusy, OutputError, ProbeError, SettingsError
from satbake.formats.atomic import atomic_write, sweep_staging
from satbake.pipeline.cache import CACHE_DIRNAME, output_settings
from satbake.service import naming
from satbake.service.batch import PROBE_SUFFIXES, BakeResult, Job, WorkerPool, estimate_memory
from satbake.service.cluster import ClusterPool, ClusterUnavailable
from satbake.service.logs import EventLog
from satbake.settings import Settings

if TYPE_CHECKING:
    from watchdog.observers.api import BaseObserver

    from satbake.pipeline.scene import SceneNeeds

__all__ = ["WatchBusy", "WatchOptions", "Watcher", "sanitise"]

STATE_NAME = ".satbake-state.sqlite"
LOCK_NAME = ".satbake-watch.lock"
WORK_DIR = ".satbake-work"
FAILED_DIR = "failed"
IGNORED_SUFFIXES = (".tmp", ".part", ".partial", ".crdownload", ".download", ".swp", "~")
BAD_INPUT_CODES = (ExitCode.BAD_INPUT,)  # "this input can never be baked"
TRANSIENT_CODES = (ExitCode.NO_BACKEND, ExitCode.WRITE_FAILED)  # try again later


class WatchBusy(OutputBusy):
    """Another ``satbake watch`` holds this OUT folder."""


@dataclass(frozen=True)
class WatchOptions(PipelineOptions):
    """How the daemon runs: the :class:`~satbake.config.PipelineOptions` (jobs, cache, the settle,
    retry and stop timings: what config files, ``SATBAKE_*`` and flags set) and the switches only
    the daemon has.  ``jobs`` None is one bake at a time; with ``cluster`` (an address, as for
    ``satbake bake``) the bakes are Dask tasks and ``jobs`` is not used.
    ``quarantine_after`` None is ``max(5 x settle, 10)`` seconds (:attr:`hold_window`)."""

    once: bool = False  # process what is there, then stop
    close_write: bool = False  # take a file at inotify's close-after-write
    rescan_interval: float = 30.0  # full scans even with inotify, for missed events
    inline: bool = False  # bake in the loop thread, with no worker process (tests)

    @classmethod
    def from_pipeline(
        cls, options: PipelineOptions, *, once: bool = False, close_write: bool = False
    ) -> WatchOptions:
        """``options`` (from :func:`satbake.config.load_config`) with the daemon's switches."""
        shared = {f.name: getattr(options, f.name) for f in dataclasses.fields(PipelineOptions)}
        return cls(**shared, once=once, close_write=close_write)

    @property
    def workers(self) -> int:
        """Worker processes of the pool (0: inline)."""
        return 0 if self.inline else self.jobs or 1

    @property
    def hold_window(self) -> float:
        """Seconds a failing file must stay unchanged before it is quarantined."""
        if self.quarantine_after is not None:
            return max(0.0, self.quarantine_after)
        return max(5.0 * self.settle, 10.0)


def sanitise(component: str, fallback: str = "probe") -> str:
    """A safe file-name component: letters, digits, ``._-``; no leading dot or dash; <= 100.

    For file names inside ``OUT/failed/`` and the work folder; output folder names come from
    :mod:`satbake.service.naming` (:meth:`Watcher._dest`)."""
    chars = [c if (c.isalnum() or c in "._-") and c.isprintable() else "_" for c in component]
    text = "".join(chars).lstrip(".-")
    for run in ("__", ".."):
        while run in text:
            text = text.replace(run, run[0])
    return text[:100] or fallback


def _stem_key(name: str) -> str:
    """What :func:`satbake.service.naming.plan` groups colliding inputs by: the cleaned stem's
    key."""
    return naming.key(naming.clean(PurePath(name.replace("{face}", "")).stem))


def _within(path: Path, folder: Path) -> bool:
    try:
        path.relative_to(folder)
    except ValueError:
        return False
    return True


def _stat(path: Path) -> tuple[tuple[int, int, int], os.stat_result] | None:
    """((size, mtime_ns, inode) of the file, or of a symlink's target; the lstat), or None."""
    try:
        st = os.lstat(path)
        target = os.stat(path) if stat_mod.S_ISLNK(st.st_mode) else st
    except OSError:
        try:
            st = os.lstat(path)  # a dangling symlink is still something to refuse
        except OSError:
            return None
        target = st
    return (target.st_size, target.st_mtime_ns, target.st_ino), st


@dataclass
class _Candidate:
    """A file seen in INBOX, waiting to be stable."""

    stat: tuple[int, int, int]  # size, mtime_ns, inode
    since: float  # clock time the stat was first seen unchanged
    closed: bool = False  # close-after-write seen since the last change
    hold: float = float("-inf")  # held after a failed read: not taken before this clock time


class _State:
    """The SQLite state under OUT (one connection, used by the loop thread only)."""

    SCHEMA = """
    CREATE TABLE IF NOT EXISTS processed (
        name TEXT, sha256 TEXT, settings TEXT, outcome TEXT, dest TEXT, error TEXT, at REAL,
        PRIMARY KEY (name, sha256, settings));
    CREATE TABLE IF NOT EXISTS jobs (
        name TEXT PRIMARY KEY, sha256 TEXT, status TEXT, attempts INTEGER, next_try REAL,
        error TEXT);
    CREATE TABLE IF NOT EXISTS stats (
        name TEXT PRIMARY KEY, size INTEGER, mtime_ns INTEGER, ino INTEGER, sha256 TEXT);
    CREATE TABLE IF NOT EXISTS dests (dest TEXT PRIMARY KEY, name TEXT UNIQUE);
    CREATE TABLE IF NOT EXISTS history (
        id INTEGER PRIMARY KEY, name TEXT, sha256 TEXT, outcome TEXT, dest TEXT, error TEXT,
        seconds REAL, at REAL);
    """

    def __init__(self, path: Path) -> None:
        self.db = sqlite3.connect(path, isolation_level=None, timeout=30)
        try:
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=NORMAL")
            check = self.db.execute("PRAGMA quick_check").fetchone()
            if check is None or check[0] != "ok":
                raise sqlite3.DatabaseError(str(check and check[0]))
            self.db.executescript(self.SCHEMA)
        except sqlite3.DatabaseError as exc:  # garbled: say so once, not a traceback
            self.db.close()
            raise ProbeError(
                path, f"damaged state database ({exc}); move it aside to start afresh"
            ) from None

    @contextlib.contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        self.db.execute("BEGIN IMMEDIATE")
        try:
            yield self.db
        except BaseException:
            self.db.execute("ROLLBACK")
            raise
        self.db.execute("COMMIT")

    def one(self, sql: str, *args: object) -> tuple[Any, ...] | None:
        row: tuple[Any, ...] | None = self.db.execute(sql, args).fetchone()
        return row

    def close(self) -> None:
        self.db.close()


class Watcher:
    """The daemon loop.  :meth:`run` until :meth:`stop` (or, with ``once``, until idle).

    ``clock`` (monotonic seconds) is injectable, and :meth:`step` runs one iteration, so tests can
    drive settle and retry timing without sleeping.  ``wall_clock`` (seconds since the epoch, what
    file mtimes are compared with) is injectable too; a fake one advances with the fake ``clock``.
    """

    def __init__(
        self,
        inbox: str | os.PathLike[str],
        out: str | os.PathLike[str],
        settings: Settings,
        options: WatchOptions | None = None,
        *,
        needs: SceneNeeds | None = None,
        log: Callable[..., None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self.inbox = Path(inbox).resolve()
        self.out = Path(out).resolve()
        self.options = options or WatchOptions()
        self.log: Callable[..., None] = log or EventLog()
        self.clock = clock
        self.wall_clock = wall_clock
        self.needs = needs
        effective = needs.apply(settings)[0] if needs is not None else settings
        self.settings = effective  # what is baked (keys, estimates)
        self._job_settings = settings  # jobs narrow it themselves, recording what they skip
        self.settings_key = hashlib.sha256(
            json.dumps(
                {"s": output_settings(effective), "v": __version__}, sort_keys=True, default=str
            ).encode()
        ).hexdigest()[:32]
        self._check_folders()
        self.stop_event = threading.Event()
        self.wake = threading.Event()
        self._dirty: dict[Path, bool] = {}  # path -> close-after-write seen
        self._dirty_lock = threading.Lock()
        self._full_scan_due = True
        self._candidates: dict[str, _Candidate] = {}
        self._known: dict[str, tuple[int, int, int]] = {}  # taken files, by their stat key
        self._running: dict[str, tuple[Job, Path]] = {}  # name -> (job, snapshot)
        # Held after a failed read while maybe still being written: name -> (stat, clock time
        # this content was first held).
        self._held: dict[str, tuple[tuple[int, int, int], float]] = {}
        self._named: dict[str, list[str]] | None = None  # stem key -> input names with a folder
        self._taken: set[str] = set()  # folders directly inside OUT that inputs own
        self._last_scan = -1e18
        self._observer: BaseObserver | None = None
        self._stop_deadline: float | None = None
        self._lock_fd: int | None = None
        self.counts = {
            "baked": 0,
            "quarantined": 0,
            "retried": 0,
            "abandoned": 0,
            "refused": 0,
            "held": 0,
        }
        cache_dir = None
        if self.options.cache:
            cache_dir = self.options.cache_dir or str(self.out / CACHE_DIRNAME)
        self._cache_dir = cache_dir
        # Names directly inside OUT that no input may take (compared case-folded by the policy).
        self._reserved = [
            FAILED_DIR,
            WORK_DIR,
            WORK_DIR.lstrip("."),
            STATE_NAME,
            LOCK_NAME,
            CACHE_DIRNAME,
            *naming.reserved_in(self.out, cache_dir),
        ]
        self._acquire()
        try:
            self.state = _State(self.out / STATE_NAME)
        except BaseException:  # a damaged state database: let go of OUT again
            if self._lock_fd is not None:
                os.close(self._lock_fd)
                self._lock_fd = None
            raise
        try:
            self.pool = self._open_pool(settings)
        except BaseException:  # no scheduler: let go of the state and OUT again
            self.state.close()
            if self._lock_fd is not None:
                os.close(self._lock_fd)
                self._lock_fd = None
            raise
        self._recover()

    # -- set-up -------------------------------------------------------------------------------

    def _check_folders(self) -> None:
        if not self.inbox.is_dir():
            raise SettingsError(f"{self.inbox}: INBOX is not a folder")
        if _within(self.out, self.inbox) or _within(self.inbox, self.out):
            raise SettingsError(f"OUT ({self.out}) and INBOX ({self.inbox}) must not nest")

    def _open_pool(self, settings: Settings) -> WorkerPool | ClusterPool:
        """Local worker processes, or a Dask cluster's workers (``options.cluster``)."""
        if not self.options.cluster:
            return WorkerPool(
                self.options.workers, settings.max_memory, "json", on_done=self.wake.set
            )
        return ClusterPool.open(
            self.options.cluster,
            settings,
            prefix="satbake-watch",
            log_format="json",
            on_done=self.wake.set,
            per_thread=2,  # the next task waits on the scheduler while one runs
            hint="satbake watch resumes from its state database",
        )

    def _acquire(self) -> None:
        try:
            self.out.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.out / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise SettingsError(f"{self.out}: cannot use OUT: {exc.strerror or exc}") from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise WatchBusy(f"{self.out}: another satbake watch is using this OUT") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._lock_fd = fd

    def _recover(self) -> None:
        """After a crash: interrupted jobs go back to the queue, their leftovers are removed."""
        with self.state.transaction() as db:
            interrupted = db.execute("SELECT name FROM jobs WHERE status = 'baking'").fetchall()
            db.execute("UPDATE jobs SET status = 'queued' WHERE status = 'baking'")
            db.execute("UPDATE jobs SET status = 'queued', attempts = 0 WHERE status = 'stalled'")
        for (name,) in interrupted:
            self._remove_staging(self._dest(name))
            self.log("recovered", name=name, why="interrupted by a crash: baking it again")
        sweep_staging(self.out)  # any a killed worker left (an abandoned Dask task's, once done)
        shutil.rmtree(self.out / WORK_DIR, ignore_errors=True)

    # -- public loop --------------------------------------------------------------------------

    def stop(self) -> None:
        """Ask the loop to stop (safe from a signal handler or another thread)."""
        self.stop_event.set()
        self.wake.set()

    def run(self) -> int:
        """Loop until stopped (or idle with ``once``); returns the exit code."""
        self.log(
            "start",
            inbox=str(self.inbox),
            out=str(self.out),
            pid=os.getpid(),
            settle=self.options.settle,
            jobs=self.pool.jobs,
            mode="poll" if self.options.poll else "inotify",
            once=self.options.once,
            **({"cluster": self.options.cluster} if self.options.cluster else {}),
        )
        if not self.options.poll and not self.options.once:
            self._start_observer()
        try:
            try:
                while True:
                    try:
                        delay = self.step()
                    except ClusterUnavailable:  # the Dask scheduler went away: nothing can bake
                        raise
                    except Exception as exc:  # keep going: log it, back off, try again
                        self.log("loop-error", "error", error=repr(exc))
                        delay = max(1.0, min(self.options.retry_delay, 10.0))
                        if self.stop_event.is_set():
                            self._abandon()
                    if self.options.once and self._idle():
                        break
                    if self.stop_event.is_set() and not self._running:
                        break
                    self.wake.wait(delay)
                    self.wake.clear()
                left = self.state.one("SELECT COUNT(*) FROM jobs")
            finally:
                self._shutdown()  # running jobs back to the queue: the next start bakes them
        except ClusterUnavailable as exc:
            self.log("stop", "error", code=exc.exit_code, error=str(exc), **self.counts)
            raise
        code = ExitCode.OK
        if self.options.once and left and left[0]:
            code = ExitCode.WRITE_FAILED  # retries pending: the next run takes them up
        elif self.options.once and self.counts["quarantined"]:
            code = ExitCode.PARTIAL
        self.log("stop", code=code, **self.counts)
        return code

    def close(self) -> None:
        """Release the state and the OUT lock (run() does this itself)."""
        self._shutdown()

    def step(self) -> float:
        """One iteration: collect results, scan, take settled files, dispatch.  Returns the
        seconds until something is due."""
        now = self.clock()
        self._collect(timeout=0.0)
        if self.stop_event.is_set():
            self._stopping(now)
            return 0.05
        self._scan(now)
        self._settle(now)
        self._dispatch(now)
        self._collect(timeout=0.0)
        return self._next_delay(now)

    # -- discovery ----------------------------------------------------------------------------

    def _start_observer(self) -> None:
        watcher = self

        class _Handler(FileSystemEventHandler):
            def on_any_event(self, event: FileSystemEvent) -> None:
                closed = event.event_type == "closed"
                with watcher._dirty_lock:
                    for raw in (getattr(event, "src_path", ""), getattr(event, "dest_path", "")):
                        if raw:
                            path = Path(os.fsdecode(raw))
                            watcher._dirty[path] = watcher._dirty.get(path, False) or closed
                    if event.is_directory and event.event_type in ("created", "moved"):
                        watcher._full_scan_due = True
                watcher.wake.set()

        try:
            observer = Observer()
            observer.schedule(_Handler(), str(self.inbox), recursive=True)
            observer.start()
        except OSError as exc:  # inotify watch limit and the like
            self.log("poll-fallback", "warning", why=f"inotify unavailable: {exc}")
            self.options = dataclasses.replace(self.options, poll=True)
            return
        self._observer = observer

    def _scan(self, now: float) -> None:
        interval = self.options.poll_interval if self.options.poll else self.options.rescan_interval
        with self._dirty_lock:
            dirty, self._dirty = self._dirty, {}
            full = self._full_scan_due or now - self._last_scan >= interval
            self._full_scan_due = False
        if full:
            self._last_scan = now
            for path in self._walk(self.inbox):
                self._observe(path, now)
        for path, closed in dirty.items():
            self._observe(path, now, closed=closed)
        if full:  # forget what is gone
            for table in (self._candidates, self._known, self._held):
                for name in [n for n in table if not os.path.lexists(self.inbox / n)]:
                    del table[name]

    def _walk(self, folder: Path) -> Iterator[Path]:
        """Files under ``folder``, never descending into symlinked or hidden folders."""
        try:
            entries = list(os.scandir(folder))
        except OSError:
            return
        for entry in entries:
            if entry.name.startswith("."):
                continue
            if entry.is_dir(follow_symlinks=False):
                yield from self._walk(Path(entry.path))
            else:
                yield Path(entry.path)

    def _observe(self, path: Path, now: float, closed: bool = False) -> None:
        try:
            name = path.relative_to(self.inbox).as_posix()
        except ValueError:
            return
        if any(part.startswith(".") for part in Path(name).parts) or name.endswith(
            IGNORED_SUFFIXES
        ):
            return
        found = _stat(path)
        if found is None:
            self._candidates.pop(name, None)
            return
        key, st = found
        if stat_mod.S_ISDIR(st.st_mode) or self._known.get(name) == key:
            return
        self._known.pop(name, None)
        seen = self._candidates.get(name)
        if seen is None or seen.stat != key:
            self._candidates[name] = _Candidate(key, now, closed)
        elif closed:
            seen.closed = True

    # -- taking settled files -----------------------------------------------------------------

    def _settle(self, now: float) -> None:
        for name, seen in list(self._candidates.items()):
            if name in self._running:
                continue
            path = self.inbox / name
            found = _stat(path)
            if found is None:
                del self._candidates[name]
                continue
            key, st = found
            if key != seen.stat:
                self._candidates[name] = _Candidate(key, now)
                continue
            ready = now - seen.since >= self.options.settle
            if not ready and not (self.options.close_write and seen.closed):
                continue
            if now < seen.hold:  # held after a failed read: give a paused writer its window
                continue
            del self._candidates[name]
            self._known[name] = key
            try:
                self._take(name, path, st, key)
            except BaseException:  # e.g. the state database on a full disk: take it again later
                self._known.pop(name, None)
                raise

    def _take(self, name: str, path: Path, st: os.stat_result, key: tuple[int, int, int]) -> None:
        """A stable file: refuse, skip (already done), quarantine or queue it."""
        if stat_mod.S_ISLNK(st.st_mode):
            target = Path(os.path.realpath(path))
            if not _within(target, self.inbox) or not target.is_file():
                self._refuse(
                    name,
                    path,
                    f"symlink to {os.readlink(path)!r}, outside INBOX or "
                    "not a file: refused (satbake never follows a link out "
                    "of INBOX)",
                )
                return
        elif not stat_mod.S_ISREG(st.st_mode):
            self.log("ignored", "warning", name=name, why="not a regular file")
            return
        try:
            sha = self._sha256(name, path, key)
        except OSError as exc:
            self._known.pop(name, None)
            self.log("unreadable", "warning", name=name, why=exc.strerror or str(exc))
            return
        done = self.state.one(
            "SELECT outcome, error FROM processed WHERE name = ? AND sha256 = ? AND settings = ?",
            name,
            sha,
            self.settings_key,
        )
        if done is not None:
            if done[0] == "quarantined":  # the same bad bytes dropped again
                self._quarantine(name, sha, done[1] or "bad input", record=False)
            return
        if Path(name).suffix.lower() not in PROBE_SUFFIXES:
            suffix = Path(name).suffix or "(none)"
            why = f"unsupported file type {suffix}: expected one of {' '.join(PROBE_SUFFIXES)}"
            self._quarantine(name, sha, why, kind="UnsupportedType")
            return
        with self.state.transaction() as db:
            row = db.execute("SELECT sha256 FROM jobs WHERE name = ?", (name,)).fetchone()
            if row is None or row[0] != sha:
                db.execute(
                    "INSERT OR REPLACE INTO jobs VALUES (?, ?, 'queued', 0, 0, '')", (name, sha)
                )
        self.log("ready", name=name, sha256=sha, size=key[0])

    def _sha256(self, name: str, path: Path, key: tuple[int, int, int]) -> str:
        """sha256 of the file, from the stats table when (size, mtime, inode) are unchanged."""
        row = self.state.one("SELECT size, mtime_ns, ino, sha256 FROM stats WHERE name = ?", name)
        if row is not None and tuple(row[:3]) == key:
            return str(row[3])
        digest = hashlib.sha256()
        with self._open(path) as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
        sha = digest.hexdigest()
        with self.state.transaction() as db:
            db.execute("INSERT OR REPLACE INTO stats VALUES (?, ?, ?, ?, ?)", (name, *key, sha))
        return sha

    def _open(self, path: Path) -> IO[bytes]:
        """Open for reading without following a final symlink (a link is resolved and checked)."""
        real = Path(os.path.realpath(path)) if path.is_symlink() else path
        if not _within(real, self.inbox):
            raise OSError(errno.ELOOP, "symlink leaves INBOX", str(path))
        fd = os.open(real, os.O_RDONLY | os.O_NOFOLLOW)
        return os.fdopen(fd, "rb")

    # -- dispatch and results -----------------------------------------------------------------

    def _dispatch(self, now: float) -> None:
        rows = self.state.db.execute(
            "SELECT name, sha256, attempts FROM jobs WHERE status = 'queued' AND next_try <= ? "
            "ORDER BY next_try, name",
            (time.time(),),
        ).fetchall()
        self._name([n for n, _, _ in rows if os.path.lexists(self.inbox / n)])
        for name, sha, attempts in rows:
            if name in self._running or self.stop_event.is_set():
                continue
            path = self.inbox / name
            if not path.exists() and not path.is_symlink():
                with self.state.transaction() as db:
                    db.execute("DELETE FROM jobs WHERE name = ?", (name,))
                self.log("vanished", name=name)
                continue
            estimate = estimate_memory(path, self.settings)
            if not self.pool.has_room(estimate):
                break
            try:
                snapshot = self._snapshot(name, path, sha)
            except OSError as exc:
                if exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EROFS):
                    self._retry(name, attempts + 1, f"cannot copy the input: {exc}", now)
                else:
                    self.log("unreadable", "warning", name=name, why=exc.strerror or str(exc))
                    with self.state.transaction() as db:
                        db.execute("DELETE FROM jobs WHERE name = ?", (name,))
                continue
            if snapshot is None:  # the file changed since it settled: watch it again
                with self.state.transaction() as db:
                    db.execute("DELETE FROM jobs WHERE name = ?", (name,))
                self._known.pop(name, None)
                self._observe(path, now)
                continue
            dest = self._dest(name)
            job = Job(
                str(snapshot),
                str(dest),
                self._job_settings,
                self._cache_dir,
                needs=self.needs,
                input_name=str(self.inbox / name),
                tag=name,
            )
            with self.state.transaction() as db:
                db.execute(
                    "UPDATE jobs SET status = 'baking', attempts = ? WHERE name = ?",
                    (attempts + 1, name),
                )
            self._running[name] = (job, snapshot)
            self.log("bake-start", name=name, sha256=sha, dest=str(dest), attempt=attempts + 1)
            self.pool.submit(job, estimate)
            if self.pool.jobs <= 0:
                self._collect(timeout=0.0)

    def _snapshot(self, name: str, path: Path, sha: str) -> Path | None:
        """Copy the input to OUT/.satbake-work; None when its bytes are no longer ``sha``."""
        work = self.out / WORK_DIR / hashlib.sha256(name.encode()).hexdigest()[:16]
        work.mkdir(parents=True, exist_ok=True)
        target = work / sanitise(Path(name).name)
        digest = hashlib.sha256()
        try:
            with self._open(path) as source, open(target, "wb") as copy:
                for block in iter(lambda: source.read(1 << 20), b""):
                    digest.update(block)
                    copy.write(block)
        except OSError:
            target.unlink(missing_ok=True)
            raise
        if digest.hexdigest() != sha:
            target.unlink(missing_ok=True)
            return None
        return target

    def _collect(self, timeout: float) -> None:
        for result in self.pool.poll(timeout=timeout):
            name = result.tag
            job, snapshot = self._running.pop(name, (None, None))
            if snapshot is not None:
                shutil.rmtree(snapshot.parent, ignore_errors=True)
            if job is not None:
                self._finish(name, result, job)

    def _finish(self, name: str, result: BakeResult, job: Job) -> None:
        row = self.state.one("SELECT sha256, attempts FROM jobs WHERE name = ?", name)
        if row is None:
            return
        sha, attempts = row
        error = result.error.replace(job.probe, str(self.inbox / name))
        if result.ok:
            with self.state.transaction() as db:
                db.execute(
                    "INSERT OR REPLACE INTO processed VALUES (?, ?, ?, 'baked', ?, '', ?)",
                    (name, sha, self.settings_key, job.out, time.time()),
                )
                db.execute("DELETE FROM jobs WHERE name = ?", (name,))
                db.execute(
                    "INSERT INTO history VALUES (NULL, ?, ?, 'baked', ?, '', ?, ?)",
                    (name, sha, job.out, result.seconds, time.time()),
                )
            self._held.pop(name, None)
            self.counts["baked"] += 1
            self.log(
                "baked",
                name=name,
                sha256=sha,
                dest=job.out,
                outcome=result.outcome,
                seconds=round(result.seconds, 4),
                backend=result.backend,
            )
        elif result.exit_code in BAD_INPUT_CODES:
            if not self._hold(name, sha, error):
                self._quarantine(name, sha, error, kind=result.error_kind)
        elif attempts >= self.options.max_attempts:
            if result.exit_code in TRANSIENT_CODES:
                with self.state.transaction() as db:
                    db.execute(
                        "UPDATE jobs SET status = 'stalled', error = ? WHERE name = ?",
                        (error, name),
                    )
                self.log(
                    "stalled",
                    "error",
                    name=name,
                    attempts=attempts,
                    error=error,
                    why="giving up until its content changes or the daemon restarts",
                )
            else:
                self._quarantine(
                    name, sha, f"failed {attempts} times: {error}", kind=result.error_kind
                )
        else:
            self._retry(name, attempts, error, self.clock())

    def _retry(self, name: str, attempts: int, error: str, now: float) -> None:
        delay = self.options.retry_delay * 2 ** max(0, attempts - 1)
        with self.state.transaction() as db:
            db.execute(
                "UPDATE jobs SET status = 'queued', attempts = ?, next_try = ?, error = ? "
                "WHERE name = ?",
                (attempts, time.time() + delay, error, name),
            )
        self.counts["retried"] += 1
        self.log("retry", "warning", name=name, attempt=attempts, in_seconds=delay, error=error)

    def _hold(self, name: str, sha: str, error: str) -> bool:
        """A bad-input result: if the file may still be being written, watch it again (True).

        The file counts as unchanged for ``max(wall clock - its mtime, clock - when the daemon
        first held these exact stats)``; below :attr:`WatchOptions.hold_window` it goes back to
        the candidates, not to be taken before the window has passed (sooner if it changes: then
        it settles again as usual).  The daemon's own measure bounds the wait when an mtime is in
        the future (a network share's clock ahead of ours).
        """
        path = self.inbox / name
        found = _stat(path)
        if found is None:  # gone: nothing to wait for
            return False
        key, _ = found
        now = self.clock()
        window = self.options.hold_window
        previous = self._held.get(name)
        held_at = previous[1] if previous is not None and previous[0] == key else now
        age = self.wall_clock() - key[1] / 1e9
        unchanged = max(age, now - held_at)
        if unchanged >= window:
            return False
        self._held[name] = (key, held_at)
        with self.state.transaction() as db:
            db.execute("DELETE FROM jobs WHERE name = ?", (name,))
        self._known.pop(name, None)
        self._candidates[name] = _Candidate(key, now, hold=now + window - unchanged)
        self.counts["held"] += 1
        self.log(
            "held",
            "warning",
            name=name,
            sha256=sha,
            modified_s_ago=round(age, 3),
            quarantine_after=window,
            retry_in_s=round(window - unchanged, 3),
            why="fails to read as a probe but was modified recently (a writer may have paused): "
            "watching it again; quarantined only if it stays unchanged for "
            f"{window:g} s and still fails",
            error=error,
        )
        return True

    # -- quarantine ---------------------------------------------------------------------------

    def _refuse(self, name: str, path: Path, why: str) -> None:
        self.counts["refused"] += 1
        self._quarantine(name, "symlink:" + os.readlink(path), why, kind="Refused")

    def _quarantine(
        self, name: str, sha: str, why: str, *, kind: str = "", record: bool = True
    ) -> None:
        """Move ``INBOX/name`` to ``OUT/failed/`` with ``.error.txt``; record it as processed."""
        source = self.inbox / name
        failed = self.out / FAILED_DIR
        base = sanitise("__".join(Path(name).parts), "input")
        target = failed / base
        if target.exists() or target.is_symlink():
            target = failed / f"{Path(base).stem}.{sha.rpartition(':')[2][:8]}{Path(base).suffix}"
        text = (
            f"satbake {__version__} could not bake this input.\n\n"
            f"input:   {source}\nsha256:  {sha}\nerror:   {kind or 'error'}\nwhen:    "
            f"{datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')}\n\n"
            f"{why}\n"
        )
        try:
            failed.mkdir(parents=True, exist_ok=True)
            atomic_write(target.with_name(target.name + ".error.txt"), text)
            if (source.exists() or source.is_symlink()) and self._still(name, source, sha):
                shutil.move(str(source), str(target))
        except (OSError, OutputError) as exc:
            self.log("quarantine-failed", "error", name=name, why=why, error=str(exc))
            with self.state.transaction() as db:
                db.execute("DELETE FROM jobs WHERE name = ?", (name,))
            return
        with self.state.transaction() as db:
            if record:
                db.execute(
                    "INSERT OR REPLACE INTO processed VALUES (?, ?, ?, 'quarantined', ?, ?, ?)",
                    (name, sha, self.settings_key, str(target), why, time.time()),
                )
                db.execute(
                    "INSERT INTO history VALUES (NULL, ?, ?, 'quarantined', ?, ?, 0, ?)",
                    (name, sha, str(target), why, time.time()),
                )
            db.execute("DELETE FROM jobs WHERE name = ?", (name,))
            db.execute("DELETE FROM stats WHERE name = ?", (name,))
        self._held.pop(name, None)
        self.counts["quarantined"] += 1
        self.log(
            "quarantined",
            "warning",
            name=name,
            sha256=sha,
            moved_to=str(target),
            why=why,
            error_kind=kind,
        )

    def _still(self, name: str, source: Path, sha: str) -> bool:
        """Whether INBOX/name still holds ``sha`` (new content is never quarantined unseen)."""
        if sha.startswith("symlink:"):
            return True
        found = _stat(source)
        if found is None:
            return False
        try:
            return self._sha256(name, source, found[0]) == sha
        except OSError:
            return True

    # -- naming -------------------------------------------------------------------------------

    def _dest(self, name: str) -> Path:
        """``OUT/<folder>`` for the input ``name``: its persisted folder, or a new one."""
        row = self.state.one("SELECT dest FROM dests WHERE name = ?", name)
        if row is not None:
            return self.out / row[0]
        return self._name([name])[name]

    def _name(self, names: list[str]) -> dict[str, Path]:
        """Give folders to the inputs of ``names`` that have none, through one call of
        :func:`satbake.service.naming.plan`, and persist them (the same folder across restarts,
        whatever arrives later); returns ``{name: OUT/folder}`` for the new ones.

        The policy sees the new inputs beside every input already named with the same cleaned
        stem (so colliding stems get their distinguishing parent folders, as in ``satbake
        bake``), with every folder already given and the daemon's own names reserved.  So each
        folder is one safe component directly inside OUT (never OUT, its parent, a hidden name,
        ``failed`` or the work folder), and never another input's folder, compared case-folded.
        Inputs queued together are named together, order-independently, as a batch is;
        a folder once given is never taken back.  Folders persisted by older versions
        (``sub/sky``) are kept; their first component is reserved.
        """
        named = self._named_index()
        new = [
            n
            for n in dict.fromkeys(names)
            if self.state.one("SELECT 1 FROM dests WHERE name = ?", n) is None
        ]
        if not new:
            return {}
        stems = {n: _stem_key(n) for n in new}
        others = [o for stem in dict.fromkeys(stems.values()) for o in named.get(stem, [])]
        planned = naming.plan([*new, *others], [*self._reserved, *self._taken])[: len(new)]
        # plan() never gives a reserved name, so never a folder another input owns.
        with self.state.transaction() as db:
            rows = [(p.name, n) for n, p in zip(new, planned, strict=True)]
            db.executemany("INSERT INTO dests VALUES (?, ?)", rows)
        given = {}
        for n, p in zip(new, planned, strict=True):
            named.setdefault(stems[n], []).append(n)
            self._taken.add(p.name)
            given[n] = self.out / p.name
            if p.renamed:
                self.log("named", name=n, dest=str(given[n]), why=p.renamed)
        return given

    def _named_index(self) -> dict[str, list[str]]:
        """Inputs that have a folder, by stem key, and the folders they own (loaded once)."""
        if self._named is None:
            self._named = {}
            rows = self.state.db.execute("SELECT dest, name FROM dests ORDER BY rowid").fetchall()
            for _, name in rows:
                self._named.setdefault(_stem_key(name), []).append(name)
            self._taken = set(naming.reserved_in(self.out, *(self.out / d for d, _ in rows)))
        return self._named

    def _remove_staging(self, dest: Path) -> None:
        """Remove the staging folders beside ``dest`` that no live bake holds (a Dask task that
        was abandoned may still be running on its worker: what it publishes is whole)."""
        sweep_staging(dest.parent)

    # -- stopping -----------------------------------------------------------------------------

    def _stopping(self, now: float) -> None:
        if self._stop_deadline is None:
            self._stop_deadline = now + self.options.grace
            self.log("stopping", running=sorted(self._running), grace=self.options.grace)
        if self._running and now >= self._stop_deadline:
            self._abandon()

    def _abandon(self) -> None:
        self.pool.terminate()
        for name, (job, snapshot) in list(self._running.items()):
            self._remove_staging(Path(job.out))
            shutil.rmtree(snapshot.parent, ignore_errors=True)
            with self.state.transaction() as db:
                db.execute(
                    "UPDATE jobs SET status = 'queued', attempts = MAX(attempts - 1, 0) "
                    "WHERE name = ?",
                    (name,),
                )
            self.counts["abandoned"] += 1
            self.log("abandoned", "warning", name=name, why="stopped before the bake finished")
        self._running.clear()

    def _idle(self) -> bool:
        if self._candidates or self._running or self.pool.busy:
            return False
        due = self.state.one(
            "SELECT COUNT(*) FROM jobs WHERE status = 'queued' AND next_try <= ?", time.time()
        )
        return not (due and due[0])

    def _next_delay(self, now: float) -> float:
        delays = [self.options.poll_interval if self.options.poll else 1.0]
        for seen in self._candidates.values():
            delays.append(max(seen.since + self.options.settle, seen.hold) - now)
        row = self.state.one("SELECT MIN(next_try) FROM jobs WHERE status = 'queued'")
        if row and row[0]:
            delays.append(row[0] - time.time())
        if self._running:
            delays.append(0.05)
        return min(max(min(delays), 0.01), 1.0)

    def _shutdown(self) -> None:
        if self._observer is not None:
            self._observer.stop()
            self._observer.join(timeout=5)
            self._observer = None
        if self._running:
            self._abandon()
        self.pool.close()
        with contextlib.suppress(Exception):
            self.state.close()
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None
