"""The ``satbake`` command line: ``main(argv) -> int`` with named exit codes.

Subcommands: ``bake`` (probes -> output folders), ``watch`` (the watched-folder daemon),
``info`` (what a probe file holds),
``doctor`` (versions and backends on this machine),
``shader`` (the runtime shader of a bake).  Errors a user can cause print one line
``satbake: error: <file>: <problem>`` on stderr and exit non-zero
(:class:`satbake.errors.ExitCode`).

Importing this package, and building the parser, never imports numpy: :func:`entry` sets
``NUMPY_MADVISE_HUGEPAGE`` before numpy loads, and ``satbake --help`` stays fast.  So each
subcommand module imports the parts of the library that load numpy inside its ``run``.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import sys
from collections.abc import Callable, Sequence
from types import FrameType
from typing import NoReturn

from satbake._version import __version__
from satbake.errors import EXIT_CODES_HELP, ExitCode, SatbakeError
from satbake.service.logs import configure_logging, text_handler
from satbake_cli import bake, doctor, info, shader, verify, watch

# What signal.signal returns: the previous handler, SIG_DFL / SIG_IGN, or None.
_SignalHandler = Callable[[int, FrameType | None], object] | int | None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="satbake",
        description="HDR image-based-lighting pre-filter with offset summed-area tables.",
        epilog=EXIT_CODES_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"satbake {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in (bake, watch, info, doctor, verify, shader):
        module.register(sub)
    return parser


def entry() -> NoReturn:
    """The ``satbake`` console command: :func:`main`, then exit.

    When no worker process was ever started, the process leaves with ``os._exit`` once stdout,
    stderr and the log handlers are flushed: every file was closed and renamed into place
    before :func:`main` returned, and the interpreter's finalisation (unloading OpenEXR,
    OpenColorIO, numpy and the compiled kernels: about 0.1 s here) would only add to a cold
    bake's wall time.  With worker processes it exits normally, so multiprocessing's own
    clean-up runs.  numpy's transparent-huge-page requests are off in this process unless
    ``NUMPY_MADVISE_HUGEPAGE`` is set (:data:`satbake.service.batch.HUGEPAGE_VARIABLE`; numpy
    reads it when it is first imported, which building the command line does not do).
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
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on usage errors, 0 on --help
        return int(exc.code or 0)
    # Library warnings (e.g. an assumed colour space) as `satbake: warning: ...` on stderr, and
    # what a GPU-API backend compiles at run time on a terminal.
    quiet = getattr(args, "quiet", False)
    configure_logging(
        logging.ERROR if quiet else logging.WARNING,
        text_handler(),
        show_compiles=not quiet and sys.stderr.isatty(),
    )
    previous = _interrupt_on_sigterm()
    try:
        code: int = args.run(args)
        return code
    except SatbakeError as exc:
        print(f"satbake: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("satbake: interrupted", file=sys.stderr)
        return ExitCode.INTERRUPTED
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _sigterm(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def _interrupt_on_sigterm() -> _SignalHandler:
    """SIGTERM raises KeyboardInterrupt, as SIGINT does: staging is removed, workers are stopped
    and the exit code is 130 (``satbake watch`` installs its own handler).  Returns the previous
    handler, or None where signals cannot be set (not the main thread)."""
    try:
        return signal.signal(signal.SIGTERM, _sigterm)
    except ValueError:
        return None
