"""Probes and OUT on fsspec stores: ``s3://``, ``file://``, ``memory://`` (docs/distributed.md).

``satbake bake URL... -o OUT`` where a probe or OUT is an fsspec URL (``scheme://...``).  Each
probe is a :class:`StoreJob`; :func:`run_store_job` bakes it where it runs (a Dask worker, or
this process for a local bake, :func:`bake_in_process`):

1. **Fetch.**  The probe's bytes are streamed from the store into a local temporary folder (at
   most ``Settings.max_memory`` bytes, the batch's memory budget; a larger probe fails as bad
   input) and baked from there, by the same :func:`satbake.pipeline.flow.bake` as a local bake,
   into a local folder, through a local content cache (so the manifest is the local one, its
   ``input.path`` the URL).
2. **Publish** (OUT a URL).  Every file is uploaded under a hidden staging prefix beside the
   destination (``OUT/.<name>.<batch>-<random>.partial/``), then moved into ``OUT/<name>/``,
   ``manifest.json`` last: **a bake on a store is complete when its manifest.json exists**.  An
   existing ``OUT/<name>/`` is left whole until the new one is whole in staging; then its
   manifest is deleted first, the files are moved over it (a store without rename, such as S3,
   copies then deletes), files of the old bake that the new one lacks are deleted, and the new
   manifest comes last.  With OUT a local folder (URL probes only), the local bake publishes
   into it by its usual rename.
3. **The cache on the store** (``OUT/.satbake-cache/results/<key>/``, the local cache's layout
   and keys: :meth:`satbake.pipeline.cache.Cache.result_key`).  An entry is committed like a
   bake, ``sha256.json`` last, so an entry is complete when its ``sha256.json`` exists.  Before
   baking, a worker looks for ``OUT/<name>/`` already holding this key's result (``unchanged``)
   and then for a complete entry (``reused``: copied on the store into ``OUT/<name>/``), so a
   probe baked by any worker is not baked again.  Two workers racing on one key serialise on a
   **claim**, ``OUT/.satbake-cache/claims/<key>.claim``, created exclusively (``fs.open(path,
   "xb")``: ``O_EXCL`` on a local or shared file system, atomic within the process for
   ``memory://``): the loser waits for it to go and then finds the winner's result.  A claim
   is refreshed every :data:`CLAIM_REFRESH` seconds; one whose holder is a dead process on this
   host, or that was not refreshed for :data:`CLAIM_STALE` seconds, is broken.  Where a store
   cannot create exclusively (plain S3), both workers bake and both publish; the results are
   identical bytes (the default ``wrap`` tables are exact), each file is replaced whole and the
   manifest is written last, so a reader never sees a mix, and the last writer wins.

When the batch ends, :func:`sweep` removes what its killed workers left on the store (staging
prefixes and claims carrying the batch's token).  ``fsspec`` is imported only in the functions
that use it: it comes with the optional cluster extra (Dask depends on it).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import secrets
import shutil
import socket
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from satbake.config import CACHE_DIRNAME
from satbake.errors import (
    OutputError,
    ProbeError,
    SatbakeError,
    SettingsError,
)
from satbake.formats.atomic import json_text, sweep_staging
from satbake.service import batch, naming
from satbake.service.batch import BakeResult, Job
from satbake.settings import Settings

if TYPE_CHECKING:
    from fsspec import AbstractFileSystem

    from satbake.pipeline.scene import SceneNeeds

__all__ = [
    "StoreJob",
    "bake_in_process",
    "expand_inputs",
    "is_url",
    "outside_outputs",
    "plan_jobs",
    "run_store_job",
    "sweep",
    "uses_store",
]

MANIFEST = "manifest.json"
CHECKSUMS = "sha256.json"  # satbake.pipeline.cache.CHECKSUMS_NAME: an entry's last file
CLAIM_REFRESH = 5.0  # seconds between a claim holder's refreshes of its claim
CLAIM_STALE = 60.0  # seconds without a refresh after which a claim is abandoned
CLAIM_POLL = 0.1  # seconds between a waiting worker's looks at a claim
CHUNK = 1 << 20  # bytes per read when a probe is fetched
_URL = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]+://")  # two letters at least: C:// is a path
_EXCLUSIVE = threading.Lock()  # makes memory://'s exists-then-create atomic within the process

_log = logging.getLogger(__name__)


def is_url(text: object) -> bool:
    """Whether ``text`` is an fsspec URL (``scheme://...``); a ``Path`` never is."""
    return isinstance(text, str) and bool(_URL.match(text))


def uses_store(probes: Iterable[object], out: object) -> bool:
    """Whether a batch needs this module: OUT or any probe is a URL."""
    return is_url(out) or any(is_url(p) for p in probes)


def _join(base: str, *parts: str) -> str:
    return "/".join([base.rstrip("/"), *parts])


def _fs(url: str) -> tuple[AbstractFileSystem, str]:
    """(filesystem, path on it) of ``url``; ValueError / ImportError as fsspec raises them."""
    from fsspec.core import url_to_fs  # here: fsspec comes with the optional cluster extra

    fs, path = url_to_fs(url)
    return fs, str(path)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0]


def _spelled(pattern: str, protocol: str, path: str) -> str:
    """A path that ``fs.glob`` returned, as a URL spelled like ``pattern``."""
    after = pattern.split("://", 1)[1]
    if path.startswith("/") and not after.startswith("/"):
        path = path[1:]  # memory:// paths come back rooted: keep the user's memory://bucket/...
    return f"{protocol}://{path}"


# --- the client: inputs, OUT, jobs ---------------------------------------------------------------


def expand_inputs(patterns: Iterable[str | os.PathLike[str]]) -> tuple[list[str], list[str]]:
    """:func:`satbake.service.batch.expand_inputs` where URLs may be among the patterns: a URL
    glob expands with its filesystem's ``glob`` (files only, sorted); any other URL is kept as
    given (its bake reports it); local patterns as the local batch expands them."""
    found: list[str] = []
    unmatched: list[str] = []
    for pattern in patterns:
        text = os.fspath(pattern)
        if not is_url(text):
            more, missing = batch.expand_inputs([text])
            found.extend(more)
            unmatched.extend(missing)
        elif re.search(r"[*?\[]", text) and "{face}" not in text:
            try:
                fs, path = _fs(text)
                protocol = text.split("://", 1)[0]
                listed = fs.glob(path, detail=True)
                matches = sorted(
                    _spelled(text, protocol, str(name))
                    for name, info in listed.items()
                    if info.get("type") != "directory"
                )
            except Exception:  # a bad protocol, an unreachable store: the bake names it
                found.append(text)
                continue
            if not matches:
                unmatched.append(text)
            found.extend(matches)
        else:
            found.append(text)
    return list(dict.fromkeys(found)), unmatched


def check_out(out: str) -> None:
    """A :class:`SettingsError` (exit 2, one line) when OUT's URL names no usable filesystem."""
    try:
        _fs(out)
    except (ImportError, ValueError) as exc:
        raise SettingsError(f"{out}: not a usable output store: {_first_line(exc)}") from None


def cache_location(
    out: str | os.PathLike[str], cache_dir: str | os.PathLike[str] | None, enabled: bool
) -> str | Path | None:
    """The cache folder of a batch with URLs: OUT's (``OUT/.satbake-cache``) when OUT is a
    store (a ``--cache-dir`` elsewhere is a usage error: the workers share the cache through
    the store), else as for a local batch."""
    if not enabled:
        return None
    if is_url(out):
        if cache_dir:
            raise SettingsError(
                f"--cache-dir {cache_dir}: with OUT on a store ({out}) the cache is "
                f"{_join(str(out), CACHE_DIRNAME)}, on the store (or give --no-cache)"
            )
        return _join(str(out), CACHE_DIRNAME)
    return Path(cache_dir) if cache_dir else Path(out) / CACHE_DIRNAME


def outside_outputs(
    probes: Sequence[str], out: str | os.PathLike[str], cache_dir: str | os.PathLike[str] | None
) -> tuple[list[str], list[str]]:
    """:func:`satbake.service.batch.outside_outputs` with URLs: a URL inside a hidden folder of
    a store OUT (its cache, staging) or inside one of its results (a folder with a manifest) is
    skipped; local probes are checked as locally (against a local OUT)."""
    local = [p for p in probes if not is_url(p)]
    kept_local, skipped = (
        batch.outside_outputs(local, out, cache_dir) if not is_url(out) else (local, [])
    )
    kept: list[str] = []
    out_text = os.fspath(out).rstrip("/") + "/"
    for probe in probes:
        if not is_url(probe):
            if probe in kept_local:
                kept.append(probe)
            continue
        if is_url(out) and probe.startswith(out_text):
            first = probe[len(out_text) :].split("/", 1)
            if len(first) > 1 and (
                first[0].startswith(".") or _exists(_join(out_text, first[0], MANIFEST))
            ):
                skipped.append(probe)
                continue
        kept.append(probe)
    return kept, skipped


def _exists(url: str) -> bool:
    try:
        fs, path = _fs(url)
        return bool(fs.exists(path))
    except Exception:
        return False


@dataclass(frozen=True)
class StoreJob(Job):
    """A :class:`~satbake.service.batch.Job` whose probe or OUT is a URL: ``out`` is the
    destination (``OUT/<name>``), ``batch`` the batch's token (its staging prefixes and claims
    carry it), ``remote`` whether OUT is a store (else a local folder)."""

    name: str = ""
    batch: str = ""
    remote: bool = True


def _estimate(probe: str, settings: Settings) -> int:
    """:func:`satbake.service.batch.estimate_memory` of a URL, from its header's first 64 KiB."""
    if not is_url(probe):
        return batch.estimate_memory(probe, settings)
    try:
        fs, path = _fs(probe.replace("{face}", "px"))
        with fs.open(path, "rb") as handle:
            head = handle.read(1 << 16)
    except Exception:  # unreadable: its bake reports it
        return batch.BASELINE_BYTES
    return batch.estimate_memory(probe, settings, size=batch.head_size(head))


def plan_jobs(
    probes: Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    settings: Settings,
    cache_dir: str | os.PathLike[str] | None = None,
    force: bool = False,
    needs: SceneNeeds | None = None,
) -> tuple[list[tuple[int, Job]], dict[int, int], list[Path]]:
    """:func:`satbake.service.batch.plan_jobs` of a batch with URLs: ``[(i, StoreJob)]``, the
    estimates (headers read through fsspec), and the local destinations (none when OUT is a
    store)."""
    names = [os.fspath(p) for p in probes]
    token = secrets.token_hex(6)
    remote = is_url(out)
    if remote:
        check_out(str(out))
        out_text = str(out).rstrip("/")
        folders = [n.name for n in naming.plan(names, [CACHE_DIRNAME])]
        targets: list[Path] = []
        dests = [_join(out_text, f) for f in folders]
        cache = None if cache_dir is None else str(cache_dir)
    else:
        local_queue, _, targets = batch.plan_jobs(names, out, settings, cache_dir, force, needs)
        dests = [job.out for _, job in local_queue]
        folders = [Path(d).name for d in dests]
        cache = None if cache_dir is None else os.fspath(cache_dir)
    fixed = (settings, cache, force, needs)
    queue: list[tuple[int, Job]] = [
        (i, StoreJob(p, d, *fixed, tag=i, name=f, batch=token, remote=remote))
        for i, (p, d, f) in enumerate(zip(names, dests, folders, strict=True))
    ]
    estimates = {i: _estimate(job.probe, settings) for i, job in queue}
    return queue, estimates, targets


def sweep(jobs: Iterable[Job]) -> None:
    """After a batch: remove what its killed workers left (staging prefixes and claims of the
    batch's token on a store; staging folders beside local destinations)."""
    stores: dict[tuple[str, str], set[str]] = {}
    for job in jobs:
        if not isinstance(job, StoreJob):
            continue
        if not job.remote:
            sweep_staging(Path(job.out).parent)
            continue
        parent = job.out.rstrip("/").rsplit("/", 1)[0]
        stores.setdefault((job.batch, parent), set())
        if job.cache_dir:
            stores.setdefault((job.batch, _join(job.cache_dir, "results")), set())
            stores.setdefault((job.batch, _join(job.cache_dir, "claims")), set())
    for (token, folder), _ in stores.items():
        with contextlib.suppress(Exception):
            fs, path = _fs(folder)
            for entry in fs.ls(path, detail=False):
                name = str(entry).rstrip("/").rsplit("/", 1)[-1]
                if name.endswith(".partial") and f".{token}-" in name:
                    fs.rm(str(entry), recursive=True)
                elif name.endswith(".claim") and _claim_body(fs, str(entry)).get("batch") == token:
                    fs.rm_file(str(entry))


def bake_in_process(
    probes: Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    settings: Settings,
    *,
    cache_dir: str | os.PathLike[str] | None = None,
    force: bool = False,
    needs: SceneNeeds | None = None,
    on_result: Callable[[BakeResult], None] | None = None,
    log_level: int = logging.WARNING,
    jobs: int | None = None,
) -> list[BakeResult]:
    """A local ``satbake bake`` with URLs: each probe in turn, in this process (``jobs`` is not
    used: ``--cluster local:N`` bakes URLs in parallel)."""
    queue, _, _ = plan_jobs(probes, out, settings, cache_dir, force, needs)
    batch.run_worker_hook()  # this process is the worker
    results = []
    try:
        for _, job in queue:
            result = run_store_job(job)
            results.append(result)
            if on_result is not None:
                on_result(result)
    finally:
        sweep(job for _, job in queue)
    return results


# --- on the worker -------------------------------------------------------------------------------


def _local_name(url: str) -> str:
    base = url.rstrip("/").rsplit("/", 1)[-1] or "probe"
    return base if base not in (".", "..") else "probe"


def _fetch(url: str, folder: Path, cap: int) -> str:
    """Stream the probe at ``url`` (each face of a ``{face}`` pattern) into ``folder``; returns
    the local path (pattern) to bake.  At most ``cap`` bytes in all: a larger probe, a missing or
    unreadable one, is a :class:`ProbeError` naming the URL."""
    from satbake.geometry.projections import FACE_TOKENS

    local = folder / _local_name(url)
    pairs = (
        [(url.replace("{face}", t), str(local).replace("{face}", t)) for t in FACE_TOKENS]
        if "{face}" in url
        else [(url, str(local))]
    )
    total = 0
    for source, target in pairs:
        try:
            fs, path = _fs(source)
            with fs.open(path, "rb") as src, open(target, "wb") as dst:
                while block := src.read(CHUNK):
                    total += len(block)
                    if total > cap:
                        why = f"larger than the memory budget ({cap} bytes; --max-memory)"
                        raise ProbeError(url, why)
                    dst.write(block)
        except SatbakeError:
            raise
        except FileNotFoundError:
            raise ProbeError(source, "cannot read: no such file on the store") from None
        except Exception as exc:  # unknown protocol, no s3fs, a network error
            raise ProbeError(source, f"cannot read: {_first_line(exc)}") from None
    return str(local)


def _files(fs: AbstractFileSystem, root: str) -> dict[str, Any]:
    """{path relative to ``root``: info} of every file under ``root`` ({} when absent)."""
    try:
        found = fs.find(root, detail=True)
    except (FileNotFoundError, NotADirectoryError):
        return {}
    prefix = root.rstrip("/") + "/"
    return {str(p)[len(prefix) :]: info for p, info in found.items() if str(p).startswith(prefix)}


def _parent(path: str) -> str:
    return path.rstrip("/").rsplit("/", 1)[0]


def _staging(dest: str, token: str) -> str:
    name = dest.rstrip("/").rsplit("/", 1)[-1]
    return _join(_parent(dest), f".{name}.{token}-{secrets.token_hex(4)}.partial")


def _commit(fs: AbstractFileSystem, staging: str, dest: str, names: list[str], last: str) -> None:
    """Move the complete ``staging`` prefix into ``dest``, ``last`` (the manifest, an entry's
    checksums) last; an old ``dest``'s ``last`` goes first, its other files once replaced."""
    old = _files(fs, dest)
    if last in old:
        fs.rm_file(_join(dest, last))  # from here on the old bake is not complete
    for name in [n for n in names if n != last]:
        target = _join(dest, name)
        fs.makedirs(_parent(target), exist_ok=True)
        fs.mv(_join(staging, name), target)
    for name in sorted(set(old) - set(names)):
        with contextlib.suppress(FileNotFoundError):
            fs.rm_file(_join(dest, name))
    fs.makedirs(dest, exist_ok=True)
    fs.mv(_join(staging, last), _join(dest, last))
    with contextlib.suppress(Exception):
        fs.rm(staging, recursive=True)


def _publish(
    fs: AbstractFileSystem,
    dest: str,
    token: str,
    names: list[str],
    put: Callable[[str, str], None],
    last: str = MANIFEST,
) -> None:
    """Stage ``names`` (``put(name, staged path)`` writes each one) and commit them into
    ``dest``; on any error the staging prefix is removed and ``dest`` is left as it was."""
    staging = _staging(dest, token)
    try:
        for name in names:
            target = _join(staging, name)
            fs.makedirs(_parent(target), exist_ok=True)
            put(name, target)
    except BaseException:
        with contextlib.suppress(Exception):
            fs.rm(staging, recursive=True)
        raise
    _commit(fs, staging, dest, names, last)


def _read_json(fs: AbstractFileSystem, path: str) -> Any:
    try:
        return json.loads(fs.cat_file(path))
    except (OSError, ValueError):
        return None


class _Store:
    """OUT on its store for one job: the destination, the cache entry of its key, the claim."""

    def __init__(self, job: StoreJob) -> None:
        self.job = job
        self.fs, self.dest = _fs(job.out)
        self.cache = None if job.cache_dir is None else _fs(job.cache_dir)[1]

    def entry(self, key: str) -> str:
        assert self.cache is not None
        return _join(self.cache, "results", key)

    def complete_entry(self, key: str) -> dict[str, Any] | None:
        """{file: info} of the complete entry of ``key`` (its ``sha256.json`` there), or None."""
        if self.cache is None:
            return None
        files = _files(self.fs, self.entry(key))
        sums = _read_json(self.fs, _join(self.entry(key), CHECKSUMS)) if CHECKSUMS in files else 0
        if not isinstance(sums, dict) or not all(n in files for n in sums):
            return None
        return files

    def unchanged(self, key: str) -> dict[str, Any] | None:
        """OUT/<name>'s manifest when it holds this key's result for this input, whole."""
        entry = self.complete_entry(key)
        manifest = _read_json(self.fs, _join(self.dest, MANIFEST))
        if entry is None or not isinstance(manifest, dict):
            return None
        if manifest.get("cache", {}).get("key") != key:
            return None
        if manifest.get("input", {}).get("path") != self.job.probe:
            return None
        published = _files(self.fs, self.dest)
        for name in {str(f["path"]) for f in manifest.get("files", [])}:
            if name not in published or published[name].get("size") != entry.get(name, {}).get(
                "size"
            ):
                return None
        return manifest

    def reuse(self, key: str) -> dict[str, Any] | None:
        """Copy the complete entry of ``key`` into OUT/<name> on the store; None when none."""
        start = time.perf_counter()
        entry_files = self.complete_entry(key)
        manifest = _read_json(self.fs, _join(self.entry(key), MANIFEST))
        if entry_files is None or not isinstance(manifest, dict):
            return None
        names = sorted({str(f["path"]) for f in manifest.get("files", [])} | {MANIFEST})
        if not all(n in entry_files for n in names):
            return None
        manifest["input"]["path"] = self.job.probe
        elapsed = time.perf_counter() - start
        manifest["cache"] = {**manifest.get("cache", {}), "key": key, "outcome": "reused"}
        manifest["timings"] = {"cache": round(elapsed, 6), "total": round(elapsed, 6)}
        data = json_text(manifest).encode()

        def put(name: str, target: str) -> None:
            if name == MANIFEST:
                self.fs.pipe_file(target, data)
            else:
                self.fs.copy(_join(self.entry(key), name), target)  # on the store (S3: no GET)

        _publish(self.fs, self.dest, self.job.batch, names, put)
        return manifest

    def upload(self, folder: Path, dest: str, last: str) -> None:
        names = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())
        _publish(
            self.fs,
            dest,
            self.job.batch,
            names,
            lambda name, target: self.fs.put_file(str(folder / name), target),
            last,
        )

    @contextlib.contextmanager
    def claimed(self, key: str) -> Iterator[None]:
        """Hold the claim of ``key`` on the store (waiting for another holder to let go)."""
        if self.cache is None:
            yield
            return
        path = _join(self.cache, "claims", f"{key}.claim")
        self.fs.makedirs(_parent(path), exist_ok=True)
        mine = secrets.token_hex(8)
        while not self._create(path, mine):
            body = _claim_body(self.fs, path)
            if _stale(body):
                _log.warning("%s: breaking an abandoned claim %s", self.job.probe, path)
                with contextlib.suppress(Exception):
                    self.fs.rm_file(path)
                continue
            time.sleep(CLAIM_POLL)
        stop = threading.Event()

        def refresh() -> None:
            while not stop.wait(CLAIM_REFRESH):
                with contextlib.suppress(Exception):
                    self.fs.pipe_file(path, _claim_data(mine, self.job.batch))

        beat = threading.Thread(target=refresh, name="satbake-claim", daemon=True)
        beat.start()
        try:
            yield
        finally:
            stop.set()
            beat.join()
            with contextlib.suppress(Exception):
                if _claim_body(self.fs, path).get("token") == mine:
                    self.fs.rm_file(path)

    def _create(self, path: str, mine: str) -> bool:
        """Create the claim exclusively; True when this job holds it now."""
        data = _claim_data(mine, self.job.batch)
        try:
            with _EXCLUSIVE, self.fs.open(path, "xb") as handle:
                handle.write(data)
            return True
        except FileExistsError:
            return False
        except (ValueError, NotImplementedError, TypeError):  # no exclusive create (S3)
            self.fs.pipe_file(path, data)  # last writer wins: see the module docstring
            return True


def _claim_data(token: str, batch_token: str) -> bytes:
    body = {
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "token": token,
        "batch": batch_token,
        "time": time.time(),
    }
    return json.dumps(body).encode()


def _claim_body(fs: AbstractFileSystem, path: str) -> dict[str, Any]:
    body = _read_json(fs, path)
    return body if isinstance(body, dict) else {}


def _stale(body: dict[str, Any]) -> bool:
    """Whether a claim is abandoned: its holder is a dead process of this host, or it was not
    refreshed for :data:`CLAIM_STALE` seconds.  An unreadable claim (being written) is not."""
    if not body:
        return False
    if body.get("host") == socket.gethostname() and isinstance(body.get("pid"), int):
        try:
            os.kill(body["pid"], 0)
        except ProcessLookupError:
            return True
        except OSError:
            pass
    return bool(time.time() - float(body.get("time", 0)) > CLAIM_STALE)


def _store_bake(job: StoreJob, local: str, scratch: Path) -> dict[str, Any]:
    """Bake the fetched ``local`` copy and publish it into OUT on the store (the module's 2, 3)."""
    from satbake.pipeline.cache import Cache, input_sha256, result_class
    from satbake.pipeline.flow import bake

    store = _Store(job)
    cache_root = scratch / "cache"
    klass = result_class(job.settings)
    key = Cache(cache_root).result_key(input_sha256(local), job.settings, klass)

    def unchanged() -> dict[str, Any] | None:
        if job.force or store.cache is None:
            return None
        manifest = store.unchanged(key)
        if manifest is None:
            return None
        return {**manifest, "cache": {**manifest["cache"], "outcome": "unchanged"}}

    manifest = unchanged()  # nothing to write: no claim needed
    if manifest is not None:
        return manifest
    with store.claimed(key):  # another worker may have published it while this one waited
        manifest = unchanged() or (None if job.force else store.reuse(key))
        if manifest is not None:
            return manifest
        folder = scratch / "out" / job.name
        manifest = bake(
            local,
            folder,
            settings=job.settings,
            cache=None if store.cache is None else cache_root,
            force=job.force,
            needs=job.needs,
            input_name=job.probe,
        )
        if store.cache is not None:
            store.upload(cache_root / "results" / key, store.entry(key), CHECKSUMS)
        store.upload(folder, store.dest, MANIFEST)
    return manifest


def run_store_job(job: Job) -> BakeResult:
    """Bake one :class:`StoreJob` (see the module); never raises, as
    :func:`satbake.service.batch.run_job`."""
    assert isinstance(job, StoreJob)
    start = time.perf_counter()
    scratch = Path(tempfile.mkdtemp(prefix="satbake-store-"))
    fetched: dict[str, str] = {}  # "path": this worker's copy of the probe, once fetched

    def estimate() -> int:
        return batch.estimate_memory(fetched["path"], job.settings) if fetched else 0

    def named(text: str) -> str:  # the URL, not this worker's copy
        return text.replace(fetched["path"], job.probe) if fetched else text

    def fetch() -> str:
        (scratch / "in").mkdir()
        fetched["path"] = _fetch(job.probe, scratch / "in", job.settings.max_memory)
        return fetched["path"]

    def store_bake() -> dict[str, Any]:
        local = fetch()
        try:
            return _store_bake(job, local, scratch)
        except OSError as exc:
            raise OutputError(f"{job.out}: cannot write: {_first_line(exc)}") from exc

    try:
        if job.remote:
            return batch.job_result(job, start, estimate, store_bake, named)
        # OUT is a local folder: the local bake, of the fetched copy
        return batch.job_result(
            job, start, estimate, lambda: batch.bake_job(job, probe=fetch()), named
        )
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
