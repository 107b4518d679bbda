"""What the GPU-API backends (``gl``, ``cl``) share: a table build in four timed steps,
notices on the ``satbake.compile`` logger while they compile kernels at run time, and the
host-side rules both apply (their options from the environment, the face they accept, the
column-scan chunking, the wrap encoding's reciprocal steps).

A device backend stages the face on the device (``upload``), builds the table there
(``build_on_device``), reads it back (``download``) and recycles both buffers (``release``);
:meth:`StagedBuild.build` runs the steps, releases the staged face even when the build fails, and
records ``upload_s``, ``build_s`` and ``download_s`` in the table's timings (what
``bench/sat_throughput.py`` reports separately).
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, Generic, TypeVar

import numpy as np

from satbake.errors import SettingsError
from satbake.sat.tables import EncodingPlan, SatTable

COMPILE_LOG = logging.getLogger("satbake.compile")
"""INFO records while a GPU-API backend compiles its kernels (the CLI shows them on a terminal):
the only compilation left at run time; each driver caches what it compiled for later runs."""
SLOW_COMPILE_S = 0.5
TARGET_COLUMN_LANES = 1 << 18  # column-scan parallelism to aim for on a real GPU

StagedT = TypeVar("StagedT")
TableT = TypeVar("TableT")


def option(value: str | None, variable: str, choices: tuple[str, ...], what: str) -> str:
    """A backend option: ``value``, else ``$variable``, else the default ``choices[0]``;
    SettingsError naming ``what`` unless it is one of ``choices``."""
    chosen = value or os.environ.get(variable) or choices[0]
    if chosen not in choices:
        raise SettingsError(f"unknown {what} {chosen!r}; expected one of {choices}")
    return chosen


def square_face(image: np.ndarray) -> np.ndarray:
    """``image`` as the C-contiguous float32 ``[M, M, C]`` face (C <= 4) the kernels take."""
    img = np.ascontiguousarray(image, dtype=np.float32)
    if img.ndim != 3 or img.shape[0] != img.shape[1] or not 1 <= img.shape[2] <= 4:
        raise SettingsError(f"GPU backends need a square [M, M, C<=4] face, got {image.shape}")
    return img


def column_chunk_rows(rows: int, lanes: int, chunk_rows: int | None, serial: bool) -> int:
    """Rows per column-scan chunk: ``chunk_rows`` if given (clamped to ``[1, rows]``); all rows
    for a ``serial`` scan (one pass); else about :data:`TARGET_COLUMN_LANES` / ``lanes`` chunks
    of at least 16 rows."""
    if chunk_rows is not None:
        return max(1, min(chunk_rows, rows))
    if serial:
        return rows
    chunks = max(1, min(TARGET_COLUMN_LANES // max(lanes, 1), rows // 16))
    return -(-rows // chunks)


def wrap_inverse_steps(plan: EncodingPlan) -> np.ndarray:
    """``1 / step`` per channel of a ``wrap`` plan, which the kernels multiply by in float32:
    SettingsError unless every step is a power of two within float32 range (then exact)."""
    assert plan.step is not None
    inv = 1.0 / plan.step
    if not np.all(np.frexp(inv)[0] == 0.5) or np.any(np.abs(np.log2(inv)) > 126):
        raise SettingsError("wrap steps must be powers of two within float32 range")
    return np.asarray(inv)


@contextmanager
def compiling(backend: StagedBuild[Any, Any], what: str) -> Iterator[None]:
    """Wrap one run-time kernel compilation of ``backend`` (``what``: the source and its
    variant): the first one of a backend says so, and any that takes over
    :data:`SLOW_COMPILE_S` reports its time."""
    if not backend.compile_noticed:
        backend.compile_noticed = True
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


class StagedBuild(Generic[StagedT, TableT]):
    """Mixin: ``build`` from a backend's ``upload`` / ``build_on_device`` / ``download`` /
    ``release`` (and its ``name`` and ``device()``); ``StagedT`` is the backend's uploaded face,
    ``TableT`` its table on the device."""

    name: str
    compile_noticed = False  # set by the first compiling() of the backend

    def device(self) -> str:
        raise NotImplementedError

    def upload(self, image: np.ndarray) -> StagedT:
        raise NotImplementedError

    def build_on_device(self, staged: StagedT, plan: EncodingPlan) -> TableT:
        raise NotImplementedError

    def download(self, table: TableT) -> np.ndarray:
        raise NotImplementedError

    def release(self, obj: StagedT | TableT) -> None:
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
