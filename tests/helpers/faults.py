"""Faults for the reliability tests, installed in satbake's workers through the worker hook.

A test puts :func:`env` into the environment of the process it starts (or of the workers a
batch spawns): it sets ``SATBAKE_WORKER_HOOK`` to :func:`install`, which every process that
bakes jobs calls once before its first job (:func:`satbake.service.batch.run_worker_hook`), and
the fault variables, which the installed wrappers read when they run:

- ``SATBAKE_FAULT_ENOSPC=FILE``: while the integer in FILE is positive, an EXR write writes a few
  garbage bytes and then fails with ``ENOSPC``, decrementing it (under a lock, across processes).
- ``SATBAKE_FAULT_SLOW=SECONDS``: after the first EXR file of a bake (per staging folder), sleep
  with the staging folder half written.  While it sleeps the folder holds ``<file>.exr.slow``,
  which tests wait for; it is removed before the bake goes on, so it is never published.
- ``SATBAKE_FAULT_CRASH=TEXT``: a worker process (never a batch's parent) that picks up a probe
  whose file name contains TEXT kills itself with SIGKILL.
"""

from __future__ import annotations

import errno
import fcntl
import functools
import multiprocessing
import os
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from satbake.errors import OutputError
from satbake.formats import exr
from satbake.pipeline import flow

HOOK = "tests.helpers.faults:install"
ENOSPC = "SATBAKE_FAULT_ENOSPC"
SLOW = "SATBAKE_FAULT_SLOW"
CRASH = "SATBAKE_FAULT_CRASH"

_slowed: set[Path] = set()  # staging folders whose first EXR file has had its sleep


def env(
    *, enospc: str | os.PathLike[str] | None = None, slow: float | None = None, crash: str = ""
) -> dict[str, str]:
    """The environment variables that install these faults: the hook and the faults given."""
    values = {"SATBAKE_WORKER_HOOK": HOOK}
    if enospc is not None:
        values[ENOSPC] = os.fspath(enospc)
    if slow is not None:
        values[SLOW] = str(slow)
    if crash:
        values[CRASH] = crash
    return values


def install() -> None:
    """Wrap the EXR writer and the bake in this process (the worker hook)."""
    _replace(exr.write_exr, _faulty_write_exr(exr.write_exr))
    _replace(flow.bake, _crashing_bake(flow.bake))


def _replace(original: Callable[..., Any], wrapper: Callable[..., Any]) -> None:
    """Point every name that satbake's loaded modules bind to ``original`` at ``wrapper``
    (``from satbake.formats.exr import write_exr`` made copies of the name)."""
    for name, module in list(sys.modules.items()):
        if name == "satbake" or name.startswith("satbake."):
            for attribute, value in list(vars(module).items()):
                if value is original:
                    setattr(module, attribute, wrapper)


def _faulty_write_exr(original: Callable[..., None]) -> Callable[..., None]:
    @functools.wraps(original)
    def write_exr(path: str | os.PathLike[str], *args: Any, **kwargs: Any) -> None:
        path = Path(path)
        counter = os.environ.get(ENOSPC)
        if counter and _take(Path(counter)):
            path.write_bytes(b"v/1\x01partial")  # what a full disk leaves behind
            err = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
            raise OutputError(f"{path}: cannot write EXR: {err}") from err
        original(path, *args, **kwargs)
        slow = float(os.environ.get(SLOW) or 0)
        if slow > 0 and path.parent not in _slowed:
            _slowed.add(path.parent)
            marker = path.with_name(f"{path.name}.slow")
            marker.touch()
            time.sleep(slow)
            marker.unlink(missing_ok=True)

    return write_exr


def _crashing_bake(original: Callable[..., dict[str, Any]]) -> Callable[..., dict[str, Any]]:
    @functools.wraps(original)
    def bake(probe_path: str | os.PathLike[str], *args: Any, **kwargs: Any) -> dict[str, Any]:
        crash = os.environ.get(CRASH)
        in_worker = multiprocessing.parent_process() is not None
        if crash and crash in os.path.basename(probe_path) and in_worker:
            os.kill(os.getpid(), signal.SIGKILL)  # a worker dying mid-bake
        return original(probe_path, *args, **kwargs)

    return bake


def _take(counter: Path) -> bool:
    """Decrement the integer in ``counter`` under a lock; True while it was positive."""
    try:
        with counter.open("r+") as handle:
            fcntl.flock(handle, fcntl.LOCK_EX)
            left = int(handle.read().strip() or 0)
            if left <= 0:
                return False
            handle.seek(0)
            handle.truncate()
            handle.write(str(left - 1))
            return True
    except (OSError, ValueError):
        return False
