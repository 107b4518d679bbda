"""Atomic writes: nothing a bake publishes is ever seen half-written.

* :class:`AtomicFile`, :func:`atomic_write` and :func:`write_json`: one file, written to a
  hidden temporary name in its folder and renamed over the destination when complete;
* :func:`staged_directory`: a whole output folder, written into the hidden
  ``.<name>.<random>.partial`` staging folder beside its destination and renamed into place when
  every file is complete.

A bake holds ``flock`` on its staging folder for as long as it exists, and the kernel drops that
lock when the process dies however it dies (SIGKILL, the OOM killer), so :func:`sweep_staging`,
which every ``satbake bake`` runs at its start (:func:`satbake.service.batch.bake_many`), removes
exactly the folders that no live process holds: never a concurrent bake's.  No numpy here: the
batch parent imports this module.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import secrets
import shutil
import tempfile
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO

from satbake.errors import OutputBusy, OutputError

__all__ = [
    "STAGING_SUFFIX",
    "AtomicFile",
    "atomic_path",
    "atomic_write",
    "check_not_watched",
    "json_text",
    "new_staging",
    "staged_directory",
    "sweep_staging",
    "write_json",
]

WATCH_LOCK_NAME = ".satbake-watch.lock"  # satbake.service.watch.LOCK_NAME (no numpy imported here)

STAGING_SUFFIX = ".partial"  # ``.<destination name>.<random>.partial``, beside the destination
_CLAIM_SUFFIX = ".claim"  # a staging folder made but not yet locked (microseconds)
_CLAIM_AGE = 60.0  # seconds after which an unlocked claim is certainly abandoned


def _lock_folder(folder: Path, blocking: bool = True) -> int | None:
    """An open descriptor of ``folder`` holding ``flock(LOCK_EX)``; None if another holds it.

    A file system without flock gives the descriptor unlocked: the bake goes on, and
    :func:`sweep_staging`, which gets the same error, leaves that folder alone.
    """
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
    except BlockingIOError:
        os.close(fd)
        return None
    except OSError:
        if not blocking:
            os.close(fd)
            return None
    return fd


def new_staging(destination: Path, parent: Path) -> tuple[Path, int]:
    """A fresh staging folder beside ``destination`` and the descriptor that locks it.

    The folder is made under a ``.claim`` name, locked, then renamed to its ``.partial`` name, so
    :func:`sweep_staging` never sees a ``.partial`` folder that a live bake has not locked yet.
    """
    claim = Path(tempfile.mkdtemp(prefix=f".{destination.name}.", suffix=_CLAIM_SUFFIX, dir=parent))
    try:
        fd = _lock_folder(claim)
        assert fd is not None
    except BaseException:
        shutil.rmtree(claim, ignore_errors=True)
        raise
    staging = claim.with_name(claim.name[: -len(_CLAIM_SUFFIX)] + STAGING_SUFFIX)
    try:
        os.rename(claim, staging)
    except BaseException:
        os.close(fd)
        shutil.rmtree(claim, ignore_errors=True)
        raise
    return staging, fd


def sweep_staging(folder: str | os.PathLike[str]) -> list[Path]:
    """Remove the staging folders in ``folder`` that no live bake holds; returns them.

    A bake holds ``flock`` on its staging folder from its creation until it is renamed into
    place, and the kernel releases it when the process dies (SIGKILL, the OOM killer), so a
    staging folder whose lock can be taken is a leftover.  A ``.claim`` folder (created, not yet
    locked) is removed only once it is a minute old.  Anything else is left alone.
    """
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return []
    removed = []
    for entry in entries:
        name = entry.name
        if not name.startswith(".") or not name.endswith((STAGING_SUFFIX, _CLAIM_SUFFIX)):
            continue
        try:
            st = entry.stat(follow_symlinks=False)
            if not entry.is_dir(follow_symlinks=False):
                continue
            if name.endswith(_CLAIM_SUFFIX) and time.time() - st.st_mtime < _CLAIM_AGE:
                continue
            fd = _lock_folder(Path(entry.path), blocking=False)
        except OSError:
            continue
        if fd is None:
            continue  # a live bake's
        try:
            held = os.fstat(fd)
            with contextlib.suppress(OSError):
                now = os.lstat(entry.path)
                if (now.st_dev, now.st_ino) == (held.st_dev, held.st_ino):
                    shutil.rmtree(entry.path, ignore_errors=True)
                    removed.append(Path(entry.path))
        finally:
            os.close(fd)
    return removed


def check_not_watched(out: str | os.PathLike[str]) -> None:
    """:class:`~satbake.errors.OutputBusy` (exit 7) when a running ``satbake watch`` holds
    ``out``'s lock: a ``satbake bake`` into a daemon's OUT would silently replace its results.
    A lock file left by a daemon that has exited is not held, so it does not count."""
    try:
        fd = os.open(Path(out) / WATCH_LOCK_NAME, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError:
        return  # no lock file (or unreadable): no daemon we can see
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        raise OutputBusy(
            f"{out}: a running satbake watch owns this OUT; bake into another folder "
            "(or drop the probe in its INBOX)"
        ) from None
    except OSError:
        return  # not lockable (not a regular file...): not a daemon's lock
    finally:
        os.close(fd)


class AtomicFile:
    """A file published whole: written under a hidden temporary name beside ``path``
    (``.<name>.<random>.tmp``) and renamed over ``path`` by :meth:`commit`.

    Readers see the old file or the new one, never a part.  :meth:`abort` (or an exception inside
    ``with AtomicFile(path) as f:``) removes the temporary file and leaves ``path`` as it was.  An
    ``OSError`` becomes an :class:`~satbake.errors.OutputError` naming ``path``.
    """

    def __init__(self, path: str | os.PathLike[str], mode: int = 0o666) -> None:
        """``mode``: the file's permissions before the umask, as for ``open()`` (0o666), or
        0o600 for a private cache file."""
        self.path = Path(path)
        for _ in range(100):  # a clash of 32 random bits, twice in a row, is a broken system
            tmp = self.path.with_name(f".{self.path.name}.{secrets.token_hex(4)}.tmp")
            try:  # O_EXCL: never another's file; the kernel applies the umask, as open() does
                fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, mode)
            except FileExistsError:
                continue
            except OSError as exc:
                raise self._error(exc) from exc
            break
        else:
            raise OutputError(f"{self.path}: cannot write: no free temporary name")
        self._tmp = tmp
        self._file = os.fdopen(fd, "wb")

    def _error(self, exc: OSError) -> OutputError:
        return OutputError(f"{self.path}: cannot write: {exc.strerror or exc}")

    @property
    def file(self) -> BinaryIO:
        """The open temporary file, for writers that need a real file (seek, tell)."""
        return self._file

    @property
    def temporary(self) -> Path:
        """The temporary file's path (renamed to :attr:`path` by :meth:`commit`)."""
        return self._tmp

    def write(self, data: bytes | memoryview) -> None:
        try:
            self._file.write(data)
        except OSError as exc:
            self.abort()
            raise self._error(exc) from exc

    def commit(self) -> None:
        """Close the file and rename it over :attr:`path`."""
        try:
            self._file.close()
            os.replace(self._tmp, self.path)
        except OSError as exc:
            self.abort()
            raise self._error(exc) from exc

    def abort(self) -> None:
        """Close and remove the temporary file (safe to call more than once)."""
        with contextlib.suppress(OSError):
            self._file.close()
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> AtomicFile:
        return self

    def __exit__(self, kind: type[BaseException] | None, *_: object) -> None:
        if kind is None:
            self.commit()
        else:
            self.abort()


def atomic_write(
    path: str | os.PathLike[str], data: bytes | str | Sequence[bytes | memoryview]
) -> None:
    """Publish ``data`` (text, bytes, or chunks written in order) at ``path`` whole
    (:class:`AtomicFile`)."""
    with AtomicFile(path) as file:
        if isinstance(data, str):
            file.write(data.encode())
        elif isinstance(data, bytes):
            file.write(data)
        else:
            for chunk in data:
                file.write(chunk)


@contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A hidden temporary path beside ``path`` for a library that writes files by name
    (OpenImageIO); renamed over ``path`` when the block succeeds, removed on any error."""
    file = AtomicFile(path)
    file.file.close()
    try:
        yield file.temporary
    except BaseException:
        file.abort()
        raise
    file.commit()


def json_text(data: Any) -> str:
    """The JSON satbake writes (manifests, sh.json): sorted keys, indent 2, final newline."""
    return json.dumps(data, indent=2, sort_keys=True) + "\n"


def write_json(path: Path, data: Any) -> None:
    """:func:`atomic_write` of :func:`json_text`."""
    atomic_write(path, json_text(data))


@contextmanager
def staged_directory(destination: Path) -> Iterator[Path]:
    """Yield a fresh staging folder; on success it atomically becomes ``destination``.

    An existing ``destination`` is replaced only once the new one is complete.  On any error the
    staging folder is removed, ``destination`` is left as it was (absent stays absent), and folders
    this call created are removed again if they are empty.  The staging folder is locked while it
    exists (:func:`satbake.formats.atomic.sweep_staging` removes those a killed process left).
    """
    destination = Path(destination)
    parent = destination.parent
    created = [p for p in (parent, *parent.parents) if not p.exists()]
    try:
        parent.mkdir(parents=True, exist_ok=True)
        staging, lock = new_staging(destination, parent)
    except OSError as exc:
        raise OutputError(f"{parent}: cannot create output folder: {exc.strerror or exc}") from exc
    try:
        yield staging
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(staging, 0o777 & ~umask)  # mkdtemp makes it 0700; the result is an ordinary folder
        if destination.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{destination.name}.", suffix=".old", dir=parent))
            os.replace(destination, old / "previous")
            os.replace(staging, destination)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(staging, destination)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        for folder in created:  # leave no output folder behind that this bake created
            try:
                folder.rmdir()
            except OSError:
                break
        raise
    finally:
        os.close(lock)
