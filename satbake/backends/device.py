"""What the GPU-API backends (``gl``, ``cl``) share: a table build in four timed steps, and
notices on the ``satbake.compile`` logger while they compile kernels at run time.

A device backend stages the face on the device (``upload``), builds the table there
(``build_on_device``), reads it back (``download``) and recycles both buffers (``release``);
:meth:`StagedBuild.build` runs the steps, releases the staged face even when the build fails, and
records ``upload_s``, ``build_s`` and ``download_s`` in the table's timings (what
``bench/sat_throughput.py`` reports separately).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from satbake.sat import EncodingPlan, SatTable

COMPILE_LOG = logging.getLogger("satbake.compile")
"""INFO records while a GPU-API backend compiles its kernels (the CLI shows them on a terminal):
the only compilation left at run time; each driver caches what it compiled for later runs."""
SLOW_COMPILE_S = 0.5


@contextmanager
def compiling(backend: Any, what: str) -> Iterator[None]:
    """Wrap one run-time kernel compilation of ``backend`` (``what``: the source and its
    variant): the first one of a backend says so, and any that takes over
    :data:`SLOW_COMPILE_S` reports its time."""
    if not getattr(backend, "_compile_noticed", False):
        backend._compile_noticed = True
        COMPILE_LOG.info(
            "%s: compiling kernels for %s (the driver caches them for later runs)",
            backend.name,
            backend.device().split(" | ")[0].split(" (")[0],
        )
    start = time.perf_counter()
    yield
    elapsed = time.perf_counter() - start
    if elapsed > SLOW_COMPILE_S:
        COMPILE_LOG.info("%s: compiled %s in %.1f s", backend.name, what, elapsed)


class StagedBuild:
    """Mixin: ``build`` from a backend's ``upload`` / ``build_on_device`` / ``download`` /
    ``release`` (and its ``name`` and ``device()``)."""

    name: str

    def device(self) -> str:
        raise NotImplementedError

    def upload(self, image: np.ndarray) -> Any:
        raise NotImplementedError

    def build_on_device(self, staged: Any, plan: EncodingPlan) -> Any:
        raise NotImplementedError

    def download(self, table: Any) -> np.ndarray:
        raise NotImplementedError

    def release(self, obj: Any) -> None:
        raise NotImplementedError

    def build(self, image: np.ndarray, plan: EncodingPlan) -> SatTable:
        t0 = time.perf_counter()
        staged = self.upload(image)
        t1 = time.perf_counter()
        try:
            table = self.build_on_device(staged, plan)
            t2 = time.perf_counter()
            data = self.download(table)
            self.release(table)
        finally:
            self.release(staged)
        t3 = time.perf_counter()
        timings = {"upload_s": t1 - t0, "build_s": t2 - t1, "download_s": t3 - t2}
        return SatTable(data, plan, self.name, self.device(), timings)
