"""Exceptions raised by satbake.

Every error that a user can cause (a bad probe, a bad setting, a full disk) is a
:class:`SatbakeError`; its ``str()`` is one line that names the file and the problem,
which is what the CLI prints.  Anything else escaping the library is a bug.
"""

from __future__ import annotations

from pathlib import Path


class SatbakeError(Exception):
    """Base class of the errors a user can cause; ``exit_code`` is the CLI's exit status."""

    exit_code = 1


class ProbeError(SatbakeError):
    """The probe file cannot be used: unreadable, truncated, wrong layout, bad values."""

    exit_code = 3

    def __init__(self, path: str | Path | None, message: str) -> None:
        self.path = None if path is None else str(path)
        self.message = message
        super().__init__(f"{self.path}: {message}" if self.path else message)


class SettingsError(SatbakeError):
    """A setting or command-line option has a value satbake cannot honour."""

    exit_code = 2


class BackendUnavailable(SatbakeError):
    """A backend is installed but cannot start here (no EGL display, no OpenCL platform)."""

    exit_code = 4


class OutputBusy(SatbakeError):
    """A running ``satbake watch`` owns the OUT folder a ``satbake bake`` was asked to use."""

    exit_code = 7


class OutputError(SatbakeError):
    """An output could not be written (disk full, permissions); nothing partial is left."""

    exit_code = 5
