"""How satbake's own processes show the library's log records, and the daemon's event log.

The library logs to the ``satbake`` logger (a warning such as an assumed colour space) and never
configures logging itself.  Every satbake process does, once, with :func:`configure_logging`:
the command line (one ``satbake: warning: ...`` line per record on stderr), the batch and Dask
workers (the same lines, or JSON lines under ``satbake watch``) and the watch daemon (its
:class:`EventLog`, ``library`` events).  The ``satbake`` logger then writes to that one handler
and never to the root logger.
"""

from __future__ import annotations

import datetime
import json
import logging
import sys
import threading
from typing import IO, Literal

__all__ = ["EventLog", "LogFormat", "configure_logging", "library_handler", "text_handler"]

LogFormat = Literal["text", "json"]
LEVELS = {"debug": 10, "info": 20, "warning": 30, "error": 40}
COMPILE_LOGGER = "satbake.compile"  # what a GPU-API backend compiles (satbake.sat.backends.device)


class EventLog:
    """Structured logs: one JSON object per line (``ts``, ``level``, ``event``, fields).

    Lines go to ``stream``, or to whatever ``sys.stderr`` is when each is written; events below
    ``level`` are dropped."""

    def __init__(self, stream: IO[str] | None = None, level: str = "info") -> None:
        self._stream = stream
        self._min = LEVELS[level]
        self._lock = threading.Lock()

    def __call__(self, event: str, level: str = "info", **fields: object) -> None:
        if LEVELS[level] < self._min:
            return
        now = datetime.datetime.now(datetime.timezone.utc)
        record: dict[str, object] = {
            "ts": now.isoformat(timespec="milliseconds"),
            "level": level,
            "event": event,
        }
        record.update(fields)
        line = json.dumps(record, default=str, sort_keys=False)
        stream = self._stream or sys.stderr
        with self._lock:
            stream.write(line + "\n")
            stream.flush()

    def handler(self, **fields: object) -> logging.Handler:
        """A logging handler that turns library log records into ``library`` events, each with
        ``fields`` after its ``message`` (a worker adds its ``pid``)."""
        log = self

        class _Handler(logging.Handler):
            def emit(self, record: logging.LogRecord) -> None:
                level = record.levelname.lower()
                log(
                    "library",
                    level if level in LEVELS else "warning",
                    message=record.getMessage(),
                    **fields,
                )

        return _Handler()


class _Text(logging.Formatter):
    """``satbake: warning: <message>`` (the level in lower case)."""

    def formatMessage(self, record: logging.LogRecord) -> str:
        return f"satbake: {record.levelname.lower()}: {record.message}"


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is at the time (tests swap it between calls)."""

    @property
    def stream(self) -> object:
        return sys.stderr

    @stream.setter
    def stream(self, value: object) -> None:
        pass


def text_handler() -> logging.Handler:
    """A handler that writes each record as one ``satbake: <level>: <message>`` line on stderr."""
    handler = _StderrHandler()
    handler.setFormatter(_Text())
    return handler


def library_handler(log_format: LogFormat, **fields: object) -> logging.Handler:
    """:func:`text_handler`, or for ``json`` an :class:`EventLog` handler on stderr (``library``
    events with ``fields``), as the daemon's workers write."""
    if log_format == "json":
        return EventLog(level="debug").handler(**fields)
    return text_handler()


def configure_logging(level: int, handler: logging.Handler, *, show_compiles: bool = False) -> None:
    """Send the ``satbake`` logger's records of ``level`` and above to ``handler`` alone.

    ``show_compiles``: also what a GPU-API backend compiles at run time (info records of
    :data:`COMPILE_LOGGER`; the command line shows them on a terminal)."""
    logger = logging.getLogger("satbake")
    logger.handlers[:] = [handler]
    logger.setLevel(level)
    logger.propagate = False
    logging.getLogger(COMPILE_LOGGER).setLevel(logging.INFO if show_compiles else logging.NOTSET)
