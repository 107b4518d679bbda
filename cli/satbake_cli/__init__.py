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
import logging
import sys
from collections.abc import Sequence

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


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (never raises for user errors)."""
    from satbake.errors import SatbakeError

    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on usage errors, 0 on --help
        return int(exc.code or 0)
    _configure_logging(quiet=getattr(args, "quiet", False))
    try:
        code: int = args.run(args)
        return code
    except SatbakeError as exc:
        print(f"satbake: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("satbake: interrupted", file=sys.stderr)
        return exitcodes.INTERRUPTED
