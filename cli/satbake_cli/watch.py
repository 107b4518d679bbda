"""``satbake watch INBOX -o OUT``: bake every probe dropped into INBOX, once per content.

Files are taken when complete (size and mtime unchanged for ``--settle`` seconds, or at
close-after-write with ``--close-write``), baked into ``OUT/<name>/`` (written under a hidden
name, renamed into place), and recorded in ``OUT/.satbake-state.sqlite``, so a restart never
bakes a file twice and a file replaced with new content bakes again.  Bad inputs move to
``OUT/failed/`` with a ``.error.txt``.  inotify through watchdog, or ``--poll`` (network shares).
Logs are JSON lines on stderr.  SIGTERM / SIGINT: running bakes get ``--grace`` seconds, then are
abandoned cleanly; exit 0.  ``--once`` processes what is there and exits: 0, 6 if inputs were
quarantined, 5 if retries are pending.  ``--cluster ADDRESS`` bakes each file as a task on Dask
distributed (OUT on a file system every worker sees; not with ``--jobs``); a scheduler that goes
away is exit 4, and a restart resumes.  See docs/pipeline.md and docs/distributed.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import signal
import sys
from pathlib import Path
from types import FrameType

from satbake.errors import EXIT_CODES_HELP
from satbake.service.logs import EventLog, configure_logging
from satbake_cli.bake import (
    add_config_arguments,
    add_settings_arguments,
    add_skip_arguments,
    check_jobs,
    config_from_args,
    needs_from_args,
)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "watch",
        help="watched-folder daemon: bake what is dropped into a folder",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=EXIT_CODES_HELP,
    )
    p.add_argument("inbox", type=Path, metavar="INBOX", help="folder to watch (recursively)")
    p.add_argument("-o", "--out", type=Path, required=True, help="output folder (not in INBOX)")
    daemon = p.add_argument_group("daemon")
    daemon.add_argument("--once", action="store_true", help="process what is there, then exit")
    daemon.add_argument("--poll", action="store_true", default=None, help="poll, no inotify")
    daemon.add_argument("--poll-interval", type=float, metavar="S", help="seconds between scans")
    daemon.add_argument(
        "--settle", type=float, metavar="S", help="seconds a file must stay unchanged (2)"
    )
    daemon.add_argument(
        "--close-write", action="store_true", help="take a file at close-after-write (inotify)"
    )
    daemon.add_argument(
        "--quarantine-after",
        type=float,
        metavar="S",
        help="a file that fails to read is quarantined once unchanged this long; before, it is "
        "waited for (a paused writer) (max(5 x settle, 10))",
    )
    daemon.add_argument(
        "-j", "--jobs", type=int, metavar="N", help="parallel bakes (1; not with --cluster)"
    )
    daemon.add_argument(
        "--cluster",
        metavar="ADDRESS",
        help="bake on Dask distributed: tcp://HOST:PORT of a scheduler, or local:N worker "
        "processes (OUT on a file system every worker sees; docs/distributed.md)",
    )
    daemon.add_argument(
        "--retry-delay", type=float, metavar="S", help="first retry after a write failure (5)"
    )
    daemon.add_argument("--max-attempts", type=int, metavar="N", help="attempts per input (5)")
    daemon.add_argument(
        "--grace", type=float, metavar="S", help="on SIGTERM, seconds bakes may finish (5)"
    )
    daemon.add_argument("--cache-dir", type=Path, metavar="DIR", help="content cache folder")
    daemon.add_argument("--no-cache", action="store_true", help="do not use the content cache")
    daemon.add_argument(
        "--log-level", choices=("debug", "info", "warning", "error"), default="info"
    )
    add_settings_arguments(p)
    add_skip_arguments(p)
    add_config_arguments(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from satbake.service.watch import Watcher, WatchOptions  # loads numpy (see satbake_cli)

    config = config_from_args(
        args,
        jobs=args.jobs,
        settle=args.settle,
        poll=args.poll,
        poll_interval=args.poll_interval,
        retry_delay=args.retry_delay,
        max_attempts=args.max_attempts,
        grace=args.grace,
        quarantine_after=args.quarantine_after,
        cache_dir=None if args.cache_dir is None else str(args.cache_dir),
        cluster=args.cluster,
    )
    check_jobs(args, config.options.cluster)
    options = WatchOptions.from_pipeline(
        config.options, once=args.once, close_write=args.close_write
    )
    log = EventLog(sys.stderr, args.log_level)
    configure_logging(logging.WARNING, log.handler(), show_compiles=sys.stderr.isatty())
    needs = needs_from_args(args, config.settings.max_memory)
    watcher = Watcher(args.inbox, args.out, config.settings, options, needs=needs, log=log)
    stops = {"count": 0}

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stops["count"] += 1
        if stops["count"] > 1:  # a second signal: abandon running bakes now
            watcher.options = dataclasses.replace(watcher.options, grace=0.0)
        log("signal", signal=signal.Signals(signum).name, count=stops["count"])
        watcher.stop()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        return watcher.run()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
