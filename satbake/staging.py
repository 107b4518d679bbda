"""Staging folders: the hidden ``.<name>.<random>.partial`` folder a bake writes into.

:func:`satbake.writers.staged_directory` renames it into place when complete.  A bake holds
``flock`` on its staging folder for as long as it exists, and the kernel drops that lock when the
process dies however it dies (SIGKILL, the OOM killer), so :func:`sweep_staging`, which every
``satbake bake`` runs at its start (``satbake.batch.bake_many``), removes exactly the folders that
no live process holds: never a concurrent bake's.  No numpy here: the batch parent imports it.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import tempfile
import time
from pathlib import Path

__all__ = ["STAGING_SUFFIX", "check_not_watched", "new_staging", "sweep_staging"]

WATCH_LOCK_NAME = ".satbake-watch.lock"  # satbake.watchfolder.LOCK_NAME (no numpy imported here)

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
    from satbake.errors import OutputBusy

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
