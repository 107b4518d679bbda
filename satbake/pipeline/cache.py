"""Content cache: never bake the same thing twice.

Two kinds of entry live under one cache folder (default ``OUT/.satbake-cache``; ``--cache-dir``)::

    results/<key>/        a whole bake (its files, manifest.json and sha256.json), hard-linked
                          into outputs
    sats/<kk>/<key>.npz   one SAT table (of one image, one plan), reused by any bake that needs it

Locks (``fcntl.flock``, released by the kernel when their process dies) live in
:func:`lock_dir`, so a bake that fails leaves nothing in OUT; each lock file is removed on release.

**Result key** = sha256 of: the input bytes (the manifest's ``input.sha256``), the effective
settings (every :class:`~satbake.settings.Settings` field except ``backend`` and ``max_memory``,
which change no output byte), the satbake version plus a hash of satbake's own sources and kernels
(:func:`code_hash`: a development checkout never reuses a stale result), and the backend's
*result class* (:func:`result_class`): ``exact`` for ``wrap`` tables, which are bit-identical on
every backend, ``<backend>:<device>`` for float tables, ``none`` when no table is built.

**SAT key** = sha256 of: the input bytes, a sha256 of the image the table sums (a face, or a chain
level's weighted detail image), its encoding plan (order, encoding, offsets, step), the result
class and the code hash (:class:`TableCache`).  Every stage builds its tables through a
:class:`CachingBackend`, so adding a roughness level or an output kind changes the result key
but leaves every existing table's key alone: only the new level's tables are built.

**Concurrency.**  A cached bake holds an exclusive lock on its destination and then on its result
key for the whole bake, so two processes baking the same probe serialise: the second finds the
first's result and links it.  Every entry is written under a temporary name and renamed into place;
SAT files are idempotent (same key, same bytes), so they need no lock.  A failure to *store* into
the cache (disk full) is logged and never fails the bake.

Outputs share inodes with ``results/`` (hard links, or copies across file systems): satbake
replaces outputs by renaming, never in place; a tool that edits an output file in place edits the
cached copy too.  Deleting the cache folder at any time is safe.

**Integrity.**  Every entry records a sha256 of its content when it is stored (a result's
``sha256.json``: one per file, manifest included; a SAT's ``meta.sha256``), and every reuse checks
it: an "unchanged" destination is hashed against its entry, a result is hashed before it is linked,
a table after it is loaded.  A damaged entry (truncated, garbled, a file missing) is evicted with
one warning naming the probe and the file, and the work is done again; a damaged published output
is rebuilt, never reported unchanged.  There is no other eviction yet.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import functools
import hashlib
import json
import logging
import os
import shutil
import stat
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from satbake import _kernels as kernels
from satbake._version import __version__
from satbake.config import CACHE_DIRNAME
from satbake.errors import OutputError
from satbake.formats.atomic import AtomicFile, staged_directory, write_json
from satbake.geometry.projections import FACE_TOKENS
from satbake.manifest import MANIFEST_NAME
from satbake.sat import backends
from satbake.sat.tables import EncodingPlan, SatTable
from satbake.settings import Settings

__all__ = [
    "CACHE_DIRNAME",
    "Cache",
    "CachingBackend",
    "TableCache",
    "code_hash",
    "input_sha256",
    "result_class",
]

CACHE_FORMAT = 1
NOT_OUTPUT_FIELDS = frozenset({"backend", "max_memory"})
TABLE_OUTPUTS = frozenset({"sat", "chain"})
CHECKSUMS_NAME = "sha256.json"  # per result entry: {relative path: sha256}, written at store

_log = logging.getLogger(__name__)


def _digest(payload: Any) -> str:
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()


def _probe_files(path: str | os.PathLike[str] | Sequence[str | os.PathLike[str]]) -> list[Path]:
    """The file(s) a probe argument names: one file, a ``{face}`` pattern, or six files."""
    if isinstance(path, (str, os.PathLike)):
        text = os.fspath(path)
        if "{face}" in text:
            return [Path(text.replace("{face}", token)) for token in FACE_TOKENS]
        return [Path(text)]
    return [Path(p) for p in path]


def input_sha256(path: str | os.PathLike[str] | Sequence[str | os.PathLike[str]]) -> str:
    """sha256 of the probe's bytes, exactly as the manifest's ``input.sha256``."""
    digest = hashlib.sha256()
    for file in _probe_files(path):
        # O_NONBLOCK and a regular-file check: a FIFO or a device named like a probe never
        # blocks here (the uncached bake then refuses it by name, satbake.source.probe).
        if not stat.S_ISREG(os.stat(file).st_mode):  # before open(): a device is never opened
            raise OSError(errno.EINVAL, "not a regular file", str(file))
        fd = os.open(file, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
        with os.fdopen(fd, "rb") as handle:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                raise OSError(errno.EINVAL, "not a regular file", str(file))
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


@functools.lru_cache(maxsize=1)
def code_hash() -> str:
    """sha256 over satbake's Python sources and its GL / CL kernels (with the version)."""
    digest = hashlib.sha256(__version__.encode())
    package = Path(__file__).resolve().parent
    for path in sorted(package.rglob("*.py")):
        digest.update(path.relative_to(package).as_posix().encode() + b"\0" + path.read_bytes())
    try:
        digest.update(kernels.sources_hash().encode())
    except Exception:  # an installation without kernel sources still has a stable code hash
        digest.update(b"no-kernels")
    return digest.hexdigest()


def needs_tables(settings: Settings) -> bool:
    """Whether a bake with these settings builds any SAT."""
    paper_diffuse = getattr(settings, "diffuse_method", "") == "paper"
    return bool(TABLE_OUTPUTS & set(settings.outputs)) or (
        paper_diffuse and "irradiance" in settings.outputs
    )


@functools.lru_cache(maxsize=8)
def _backend_identity(name: str, env_choice: str | None) -> str:
    with backends.open_backend(name) as backend:
        return f"{backend.name}:{backend.device()}"


def result_class(settings: Settings) -> str:
    """Which backends give the same bytes: ``exact`` (wrap), ``none``, else ``<name>:<device>``."""
    if not needs_tables(settings):
        return "none"
    if settings.encoding == "wrap":
        return "exact"
    return _backend_identity(settings.backend, os.environ.get("SATBAKE_BACKEND"))


def output_settings(settings: Settings) -> dict[str, Any]:
    """The settings that can change an output byte (the result key's share of them)."""
    return {k: v for k, v in settings.to_dict().items() if k not in NOT_OUTPUT_FIELDS}


def lock_dir() -> Path:
    """Where cache locks live: a per-user folder in the temporary directory (never in OUT)."""
    return Path(tempfile.gettempdir()) / f"satbake-locks-{os.getuid()}"


@contextlib.contextmanager
def _flock(path: Path) -> Iterator[None]:
    """Exclusive ``fcntl.flock`` on ``path``; the file is removed on release.

    The unlink-on-release protocol: after locking, the holder checks that its file is still the
    one at ``path`` (a releaser may have unlinked it meanwhile) and otherwise tries again.
    """
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            if os.fstat(fd).st_ino == os.stat(path).st_ino:
                break
        except FileNotFoundError:
            pass
        os.close(fd)
    try:
        yield
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)
        os.close(fd)


def _link_or_copy(source: Path, target: Path) -> None:
    try:
        os.link(source, target)
    except OSError:
        shutil.copy2(source, target)


def _plan_fields(plan: EncodingPlan) -> dict[str, Any]:
    return {
        "encoding": plan.encoding,
        "order": plan.order,
        "offset": [float(x) for x in plan.offset],
        "step": None if plan.step is None else [float(x) for x in plan.step],
        "offset_q": None if plan.offset_q is None else [int(x) for x in plan.offset_q],
        "bits": plan.bits,
        "max_width": plan.max_width,
    }


@dataclass
class TableCache:
    """SAT tables of one input, keyed by what they are a table *of*: ``get`` / ``put``.

    The key of a table is the input's sha256, a sha256 of the image it sums (so every stage and
    every setting that shapes that image, face size, padding, chain level, is covered), its
    :class:`~satbake.sat.tables.EncodingPlan` (order, encoding, offsets, step), the result class and
    :func:`code_hash`.  Counters ``hits`` and ``builds`` say how much work the cache saved.
    """

    folder: Path
    input_sha: str
    klass: str
    read: bool = True
    probe: str = ""  # the input's name, for warnings
    hits: int = 0
    builds: int = 0

    def _path(self, image: np.ndarray, plan: EncodingPlan) -> Path:
        image = np.ascontiguousarray(image)
        key = _digest(
            {
                "format": CACHE_FORMAT,
                "kind": "sat",
                "input": self.input_sha,
                "image": hashlib.sha256(image.data).hexdigest(),
                "shape": list(image.shape),
                "dtype": str(image.dtype),
                "plan": _plan_fields(plan),
                "result_class": self.klass,
                "code": code_hash(),
            }
        )
        return self.folder / key[:2] / f"{key}.npz"

    def get(self, image: np.ndarray, plan: EncodingPlan) -> SatTable | None:
        """The cached table of ``image`` under ``plan``, or None (damaged entries are misses)."""
        if not self.read:
            return None
        path = self._path(image, plan)
        try:
            with np.load(path, allow_pickle=False) as entry:
                meta = json.loads(str(entry["meta"]))
                data = entry["data"]
                if meta.get("sha256") != _array_sha256(data):
                    raise ValueError("sha256 mismatch")
                table = SatTable(data, plan, meta["backend"], meta["device"], {})
        except FileNotFoundError:
            return None
        except Exception as exc:  # a damaged entry: rebuild it
            _log.warning(
                "%s: cache entry %s is damaged (%s); evicted, rebuilding",
                self.probe or "cache",
                path,
                exc,
            )
            path.unlink(missing_ok=True)
            return None
        self.hits += 1
        return table

    def put(self, image: np.ndarray, table: SatTable) -> None:
        """Store a table (atomically; failures are logged, never raised)."""
        path = self._path(image, table.plan)
        meta = {
            "backend": table.backend,
            "device": table.device,
            "sha256": _array_sha256(table.data),
        }
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with AtomicFile(path, mode=0o600) as out:  # private, like every cache entry
                np.savez(out.file, data=table.data, meta=np.array(json.dumps(meta)))
        except (OSError, OutputError) as exc:
            cause = exc.__cause__ if isinstance(exc.__cause__, OSError) else exc
            reason = cause.strerror if isinstance(cause, OSError) and cause.strerror else cause
            _log.warning("cache: cannot store %s: %s", path.name, reason)


class CachingBackend:
    """A backend that answers ``build`` from a :class:`TableCache`, opening ``name`` on a miss.

    Used as a context manager in place of :func:`satbake.sat.backends.open_backend`; when every
    table is cached no backend is opened at all.  :meth:`info` is the manifest's ``backend``.
    """

    def __init__(self, name: str, tables: TableCache) -> None:
        self._setting = name
        self._real: Any = None
        self.tables = tables
        self._cached_from: SatTable | None = None

    def _backend(self) -> Any:
        if self._real is None:
            self._real = backends.resolve(self._setting)
        return self._real

    @property
    def name(self) -> str:
        return str(self._backend().name)

    def device(self, *args: Any) -> str:
        return str(self._backend().device(*args))

    def encodings(self) -> tuple[str, ...]:
        return tuple(self._backend().encodings())

    def build(self, image: np.ndarray, plan: EncodingPlan) -> SatTable:
        table = self.tables.get(image, plan)
        if table is not None:
            self._cached_from = self._cached_from or table
            return table
        table = self._backend().build(image, plan)
        self.tables.builds += 1
        self.tables.put(image, table)
        return table

    def build_many(self, image: np.ndarray, plans: Sequence[EncodingPlan]) -> list[SatTable]:
        """As :meth:`build` per plan; the misses are built together (``backends.build_many``)."""
        found = [self.tables.get(image, plan) for plan in plans]
        for table in found:
            if table is not None:
                self._cached_from = self._cached_from or table
        missing = [i for i, table in enumerate(found) if table is None]
        if missing:
            built = backends.build_many(self._backend(), image, [plans[i] for i in missing])
            for i, table in zip(missing, built, strict=True):
                self.tables.builds += 1
                self.tables.put(image, table)
                found[i] = table
        return [table for table in found if table is not None]

    def info(self) -> dict[str, Any]:
        """``{name, device}`` of the backend used, or of the one that built the cached tables."""
        if self._real is not None:
            return {"name": self._real.name, "device": self._real.device()}
        if self._cached_from is not None:
            return {
                "name": self._cached_from.backend,
                "device": self._cached_from.device,
                "cached": True,
            }
        return {"name": "none", "device": ""}

    def close(self) -> None:
        if self._real is not None:
            self._real.close()
            self._real = None

    def __enter__(self) -> CachingBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Cache:
    """A cache folder; see the module docstring for its layout, keys and guarantees."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)

    def __repr__(self) -> str:
        return f"Cache({str(self.root)!r})"

    # -- keys ---------------------------------------------------------------------------------

    def result_key(self, input_sha: str, settings: Settings, klass: str) -> str:
        return _digest(
            {
                "format": CACHE_FORMAT,
                "kind": "result",
                "input": input_sha,
                "settings": output_settings(settings),
                "version": __version__,
                "code": code_hash(),
                "result_class": klass,
            }
        )

    def tables(self, input_sha: str, klass: str, read: bool = True, probe: str = "") -> TableCache:
        """The SAT table entries of one input (``read`` False: store only, for ``--force``)."""
        return TableCache(self.root / "sats", input_sha, klass, read, probe=probe)

    # -- locks --------------------------------------------------------------------------------

    @contextlib.contextmanager
    def locked(self, destination: Path, key: str) -> Iterator[None]:
        """Exclusive locks on ``destination`` then on ``key`` (always in that order)."""
        root = str(self.root.resolve())
        dest = hashlib.sha256(str(Path(destination).resolve()).encode()).hexdigest()
        keyed = hashlib.sha256(f"{root}\0{key}".encode()).hexdigest()
        with (
            _flock(lock_dir() / f"dest-{dest[:32]}.lock"),
            _flock(lock_dir() / f"key-{keyed[:32]}.lock"),
        ):
            yield

    # -- whole results ------------------------------------------------------------------------

    def _entry(self, key: str) -> Path:
        return self.root / "results" / key

    def _sums(self, key: str) -> dict[str, str] | None:
        """The entry's recorded sha256 per file (``sha256.json``), or None when unreadable."""
        try:
            sums = json.loads((self._entry(key) / CHECKSUMS_NAME).read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(sums, dict) or not all(
            isinstance(k, str) and isinstance(v, str) for k, v in sums.items()
        ):
            return None
        return sums

    def _evict(self, key: str) -> None:
        """Remove a damaged result entry (renamed away first, so it is never seen half gone)."""
        entry = self._entry(key)
        try:
            gone = Path(
                tempfile.mkdtemp(prefix=f".{key[:12]}.", suffix=".evicted", dir=entry.parent)
            )
            os.replace(entry, gone / "entry")
        except OSError:
            shutil.rmtree(entry, ignore_errors=True)
            return
        shutil.rmtree(gone, ignore_errors=True)

    def unchanged(self, destination: Path, key: str, input_path: str) -> dict[str, Any] | None:
        """The destination's manifest when it already holds this key's result, else None.

        Every published file is checked against the sha256 its cache entry recorded; a damaged
        one is named in one warning and the result is rebuilt (its entry evicted when it shares
        the damaged file's inode).  Without an intact entry nothing can be vouched for: None.
        """
        try:
            manifest: dict[str, Any] = json.loads((destination / MANIFEST_NAME).read_text())
        except (OSError, ValueError):
            return None
        if manifest.get("cache", {}).get("key") != key:
            return None
        if manifest.get("input", {}).get("path") != input_path:
            return None
        names = sorted({f["path"] for f in manifest.get("files", [])})
        if not all((destination / name).is_file() for name in names):
            return None
        sums = self._sums(key)
        if sums is None:
            return None
        for name in names:
            why = _damage(destination / name, sums.get(name))
            if why is not None:
                _log.warning(
                    "%s: published output %s is damaged (%s); rebaking",
                    input_path,
                    destination / name,
                    why,
                )
                with contextlib.suppress(OSError):
                    if os.path.samefile(destination / name, self._entry(key) / name):
                        self._evict(key)
                return None
        return manifest

    def reuse(self, key: str, destination: Path, input_path: str) -> dict[str, Any] | None:
        """Link a cached result into ``destination`` (atomically); None when there is none.

        Every file of the entry (its manifest included) is checked against the sha256 recorded
        when it was stored; a damaged or incomplete entry is evicted with one warning naming the
        probe and the file, and the caller bakes again.
        """
        entry = self._entry(key)
        start = time.perf_counter()
        if not entry.is_dir():
            return None
        damaged = self._damaged_entry(key)
        if damaged is not None:
            _log.warning(
                "%s: cache entry %s is damaged (%s); evicted, rebaking", input_path, *damaged
            )
            self._evict(key)
            return None
        manifest: dict[str, Any] = json.loads((entry / MANIFEST_NAME).read_text())
        names = sorted({f["path"] for f in manifest.get("files", [])})
        with staged_directory(destination) as staging:
            for name in names:
                (staging / name).parent.mkdir(parents=True, exist_ok=True)
                _link_or_copy(entry / name, staging / name)
            manifest["input"]["path"] = input_path
            elapsed = time.perf_counter() - start
            manifest["cache"] = {**manifest.get("cache", {}), "key": key, "outcome": "reused"}
            manifest["timings"] = {"cache": round(elapsed, 6), "total": round(elapsed, 6)}
            write_json(staging / MANIFEST_NAME, manifest)
        return manifest

    def _damaged_entry(self, key: str) -> tuple[Path, str] | None:
        """(file, why) for the first damaged file of the entry ``key``, None when it is intact."""
        entry = self._entry(key)
        sums = self._sums(key)
        if sums is None:
            return entry / CHECKSUMS_NAME, "missing or unreadable checksums"
        why = _damage(entry / MANIFEST_NAME, sums.get(MANIFEST_NAME))
        if why is not None:
            return entry / MANIFEST_NAME, why
        try:
            manifest = json.loads((entry / MANIFEST_NAME).read_text())
            names = sorted({str(f["path"]) for f in manifest.get("files", [])})
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return entry / MANIFEST_NAME, "unreadable manifest"
        for name in names:
            why = _damage(entry / name, sums.get(name))
            if why is not None:
                return entry / name, why
        return None

    def store(self, key: str, folder: Path) -> None:
        """Keep a finished output folder as the result of ``key`` (failures only logged).

        The sha256 of every file is recorded in the entry's ``sha256.json``, written last, so
        an entry without it (or with a file that no longer matches it) is never reused.
        """
        try:
            with staged_directory(self._entry(key)) as staging:
                sums: dict[str, str] = {}
                for path in sorted(folder.rglob("*")):
                    if path.is_file():
                        name = path.relative_to(folder).as_posix()
                        target = staging / name
                        target.parent.mkdir(parents=True, exist_ok=True)
                        _link_or_copy(path, target)
                        sums[name] = file_sha256(target)
                write_json(staging / CHECKSUMS_NAME, sums)
        except Exception as exc:  # the bake succeeded; a cache failure must not undo that
            _log.warning("cache: cannot store result %s: %s", key[:12], exc)


def file_sha256(path: Path) -> str:
    """sha256 of one file's bytes."""
    with path.open("rb") as handle:
        return hashlib.file_digest(handle, "sha256").hexdigest()


def _array_sha256(array: np.ndarray) -> str:
    """sha256 over an array's dtype, shape and bytes (a SAT entry's content hash)."""
    array = np.ascontiguousarray(array)
    digest = hashlib.sha256(f"{array.dtype.str}{array.shape}".encode())
    digest.update(array.data)
    return digest.hexdigest()


def _damage(path: Path, expected: str | None) -> str | None:
    """Why ``path`` does not hold the bytes whose sha256 is ``expected`` (None: it does)."""
    if expected is None:
        return "no recorded checksum"
    try:
        actual = file_sha256(path)
    except FileNotFoundError:
        return "missing"
    except OSError as exc:
        return f"unreadable: {exc.strerror or exc}"
    return None if actual == expected else "sha256 mismatch"
