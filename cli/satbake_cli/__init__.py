"""The ``satbake`` command line: ``main(argv) -> int`` with named exit codes.

Subcommands: ``bake`` (probes -> output folders), ``watch`` (the watched-folder daemon),
``info`` (what a probe file holds),
``doctor`` (versions and backends on this machine),
``shader`` (the runtime shader of a bake).  Errors a user can cause print one line
``satbake: error: <file>: <problem>`` on stderr and exit non-zero
(see :mod:`satbake_cli.exitcodes`).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from satbake_cli import exitcodes


def build_parser() -> argparse.ArgumentParser:
    from satbake import __version__
    from satbake_cli import bake, doctor, info, shader, verify, watch

    parser = argparse.ArgumentParser(
        prog="satbake",
        description="HDR image-based-lighting pre-filter with offset summed-area tables.",
        epilog=exitcodes.HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"satbake {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in (bake, watch, info, doctor, verify, shader):
        module.register(sub)
    return parser


class _LowerLevelFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        record.levelname = record.levelname.lower()
        return super().format(record)


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is at the time (tests swap it between calls)."""

    @property
    def stream(self) -> object:
        return sys.stderr

    @stream.setter
    def stream(self, value: object) -> None:
        pass


def _configure_logging(quiet: bool) -> None:
    """Library warnings (e.g. an assumed colour space) as ``satbake: warning: ...`` on stderr."""
    logger = logging.getLogger("satbake")
    logger.handlers.clear()
    handler = _StderrHandler()
    handler.setFormatter(_LowerLevelFormatter("satbake: %(levelname)s: %(message)s"))
    logger.addHandler(handler)
    logger.setLevel(logging.ERROR if quiet else logging.WARNING)
    logger.propagate = False
    # What a GPU-API backend compiles at run time, on a terminal (satbake.backends.device).
    shown = not quiet and sys.stderr.isatty()
    logging.getLogger("satbake.compile").setLevel(logging.INFO if shown else logging.NOTSET)


def entry() -> NoReturn:
    """The ``satbake`` console command: :func:`main`, then exit.

    When no worker process was ever started, the process leaves with ``os._exit`` once stdout,
    stderr and the log handlers are flushed: every file was closed and renamed into place
    before :func:`main` returned, and the interpreter's finalisation (unloading OpenEXR,
    OpenColorIO, numpy and the compiled kernels: about 0.1 s here) would only add to a cold
    bake's wall time.  With worker processes it exits normally, so multiprocessing's own
    clean-up runs.  numpy's transparent-huge-page requests are off in this process unless
    ``NUMPY_MADVISE_HUGEPAGE`` is set (:data:`satbake.batch.HUGEPAGE_VARIABLE`; numpy reads it
    when it is first imported, which building the command line does not do).
    """
    os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")
    code = main()
    if "concurrent.futures.process" in sys.modules or "multiprocessing.pool" in sys.modules:
        raise SystemExit(code)
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (never raises for user errors)."""
    from satbake.errors import SatbakeError

    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on usage errors, 0 on --help
        return int(exc.code or 0)
    _configure_logging(quiet=getattr(args, "quiet", False))
    previous = _interrupt_on_sigterm()
    try:
        code: int = args.run(args)
        return code
    except SatbakeError as exc:
        print(f"satbake: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("satbake: interrupted", file=sys.stderr)
        return exitcodes.INTERRUPTED
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _sigterm(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _interrupt_on_sigterm() -> Any:
    """SIGTERM raises KeyboardInterrupt, as SIGINT does: staging is removed, workers are stopped
    and the exit code is 130 (``satbake watch`` installs its own handler).  Returns the previous
    handler, or None where signals cannot be set (not the main thread)."""
    try:
        return signal.signal(signal.SIGTERM, _sigterm)
    except ValueError:
        return None
