"""Named exit codes of the ``satbake`` command (documented in README and ``satbake --help``)."""

OK = 0  # everything asked for was done
INTERNAL = 1  # a bug: an unexpected exception (the traceback is printed)
USAGE = 2  # bad command line or settings
BAD_INPUT = 3  # a probe could not be used (unreadable, truncated, bad layout, NaN, ...)
NO_BACKEND = 4  # the requested backend, or --cluster's Dask scheduler, cannot start / be reached
WRITE_FAILED = 5  # an output could not be written (disk full, permissions); nothing partial left
PARTIAL = 6  # several probes: some baked, some failed (each failure is reported)
BUSY = 7  # a satbake watch daemon holds this OUT folder (watch and bake)
INTERRUPTED = 130  # SIGINT / SIGTERM before the work was done

HELP = """exit codes:
  0  ok                 3  bad input (probe)        6  some probes failed, others baked
  1  internal error     4  backend unavailable    130  interrupted
  2  usage / settings   5  output write failed      7  OUT in use by a watch"""
