"""Exceptions raised by satbake, and the exit codes of the ``satbake`` command.

Every error that a user can cause (a bad probe, a bad setting, a full disk) is a
:class:`SatbakeError`; its ``str()`` is one line that names the file and the problem,
which is what the CLI prints, and its ``exit_code`` is the command's exit status.  Anything else
escaping the library is a bug.

:class:`ExitCode` is the one table of exit codes: the exceptions here, the batch's results
(:mod:`satbake.service.batch`), the daemon and the CLI use its names, and ``satbake --help``
prints :data:`EXIT_CODES_HELP`, made from it (docs/pipeline.md has the table per command).
"""

from __future__ import annotations

import enum
import itertools
from pathlib import Path


class ExitCode(enum.IntEnum):
    """The exit status of the ``satbake`` command."""

    OK = 0  # everything asked for was done
    INTERNAL = 1  # a bug: an unexpected exception (the traceback is printed)
    USAGE = 2  # bad command line or settings
    BAD_INPUT = 3  # a probe could not be used (unreadable, truncated, bad layout, NaN, ...)
    NO_BACKEND = (
        4  # the requested backend, or --cluster's Dask scheduler, cannot start / be reached
    )
    WRITE_FAILED = (
        5  # an output could not be written (disk full, permissions); nothing partial left
    )
    PARTIAL = 6  # several probes: some baked, some failed (each failure is reported)
    BUSY = 7  # a satbake watch daemon holds this OUT folder (watch and bake)
    NOT_ACCURATE = 8  # satbake verify --goals / --fail-above: a check is above its limit
    INTERRUPTED = 130  # SIGINT / SIGTERM before the work was done


_HELP_LABELS = {
    ExitCode.OK: "ok",
    ExitCode.INTERNAL: "internal error",
    ExitCode.USAGE: "usage / settings",
    ExitCode.BAD_INPUT: "bad input (probe)",
    ExitCode.NO_BACKEND: "backend unavailable",
    ExitCode.WRITE_FAILED: "output write failed",
    ExitCode.PARTIAL: "some probes failed, others baked",
    ExitCode.BUSY: "OUT in use by a watch",
    ExitCode.NOT_ACCURATE: "verify: above a limit",
    ExitCode.INTERRUPTED: "interrupted",
}
# The help table's columns, top to bottom, each with the width its labels are padded to.
_HELP_COLUMNS = (
    (17, (ExitCode.OK, ExitCode.INTERNAL, ExitCode.USAGE, ExitCode.BAD_INPUT)),
    (32, (ExitCode.NO_BACKEND, ExitCode.WRITE_FAILED, ExitCode.PARTIAL, ExitCode.BUSY)),
    (0, (ExitCode.NOT_ACCURATE, ExitCode.INTERRUPTED)),
)


def _help_table() -> str:
    rows = itertools.zip_longest(*(codes for _, codes in _HELP_COLUMNS))
    widths = [width for width, _ in _HELP_COLUMNS]
    lines = [
        "".join(
            f"{code.value:>3}  {_HELP_LABELS[code]:<{width}}"
            for code, width in zip(row, widths, strict=True)
            if code is not None
        ).rstrip()
        for row in rows
    ]
    return "\n".join(["exit codes:", *lines])


EXIT_CODES_HELP = _help_table()
"""The exit-code table every ``satbake`` subcommand's ``--help`` ends with."""


class SatbakeError(Exception):
    """Base class of the errors a user can cause; ``exit_code`` is the CLI's exit status."""

    exit_code: int = ExitCode.INTERNAL


class ProbeError(SatbakeError):
    """The probe file cannot be used: unreadable, truncated, wrong layout, bad values."""

    exit_code = ExitCode.BAD_INPUT

    def __init__(self, path: str | Path | None, message: str) -> None:
        self.path = None if path is None else str(path)
        self.message = message
        super().__init__(f"{self.path}: {message}" if self.path else message)


class SettingsError(SatbakeError):
    """A setting or command-line option has a value satbake cannot honour."""

    exit_code = ExitCode.USAGE


class BackendUnavailable(SatbakeError):
    """A backend is installed but cannot start here (no EGL display, no OpenCL platform)."""

    exit_code = ExitCode.NO_BACKEND


class OutputBusy(SatbakeError):
    """A running ``satbake watch`` owns the OUT folder that a ``satbake bake`` (or another
    ``satbake watch``) was asked to use."""

    exit_code = ExitCode.BUSY


class OutputError(SatbakeError):
    """An output could not be written (disk full, permissions); nothing partial is left."""

    exit_code = ExitCode.WRITE_FAILED
