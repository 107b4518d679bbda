"""Many bakes: batches in parallel, the watched-folder daemon, Dask clusters, output naming.

Owns :mod:`.batch` (inputs -> output folders within a memory budget, a batch's exit code, the
worker set-up), :mod:`.watch` (``satbake watch``), :mod:`.cluster` (``--cluster``),
:mod:`.naming` (one safe folder per probe) and :mod:`.logs` (how satbake's processes show the
library's log records; the daemon's event log).  Each bake is :func:`satbake.pipeline.flow.bake`
in a worker.

May import: ``satbake.pipeline`` and everything below it.
"""
