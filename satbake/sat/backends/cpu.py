"""CPU backend: every encoding, always available.

Two implementations, chosen by ``CPUBackend(impl=...)`` or ``$SATBAKE_CPU_IMPL``:

``fast``       (default) the compiled streaming sweep of
               :mod:`satbake.sat.backends.cpu_fast` for ``paper`` and ``wrap`` with 1-4 channels
               (row bands on ``threads`` cores; :meth:`CPUBackend.build_many` builds the
               orders that share an input transform in one sweep); anything else still goes
               to the reference.
``reference``  :func:`satbake.sat.tables.reference_table` (numpy), the oracle every backend is
               tested against.
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Sequence

import numpy as np

from satbake.errors import SettingsError
from satbake.sat.backends import cpu_fast
from satbake.sat.tables import ENCODINGS, EncodingPlan, SatTable, reference_table

IMPLS = ("auto", "fast", "reference")


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo on Linux), else what ``platform`` knows."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            for line in info:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


class CPUBackend:
    """Builds tables on the CPU; ``impl`` is ``"auto"``, ``"fast"`` or ``"reference"``.

    ``threads`` (default ``$SATBAKE_CPU_THREADS``, else :func:`cpu_fast.threads_for`: all cores
    for 128-bit tables, one otherwise) only changes the speed, never a bit of the tables.
    """

    name = "cpu"

    def __init__(self, impl: str | None = None, threads: int | None = None) -> None:
        impl = impl or os.environ.get("SATBAKE_CPU_IMPL") or "auto"
        if impl not in IMPLS:
            raise SettingsError(f"unknown cpu impl {impl!r}; expected one of {IMPLS}")
        self.impl = "reference" if impl == "reference" else "fast"
        if threads is not None and threads < 1:
            raise SettingsError(f"cpu threads must be >= 1, not {threads}")
        try:
            self.threads = cpu_fast.default_threads() if threads is None else threads
        except ValueError as exc:
            raise SettingsError(str(exc)) from exc

    def device(self, impl: str | None = None) -> str:
        """What builds the tables; ``impl`` names the path one table actually took."""
        if (impl or self.impl) == "fast":
            what = "compiled streaming sweep"
            used = (
                f"{self.threads} thread(s)"
                if self.threads is not None
                else "1 thread, all cores for 128-bit tables"
            )
        else:
            what = f"numpy {np.__version__} reference"
            used = "1 thread"
        return f"{what} on {cpu_model()} ({os.cpu_count()} cores, {used})"

    def encodings(self) -> tuple[str, ...]:
        return ENCODINGS

    def build(self, image: np.ndarray, plan: EncodingPlan) -> SatTable:
        return self.build_many(image, [plan])[0]

    def build_many(self, image: np.ndarray, plans: Sequence[EncodingPlan]) -> list[SatTable]:
        """The tables of several plans of one image; the fast path fuses plans that share the
        input transform (e.g. ``paper`` orders 1-3) into one sweep.  Each table's ``build_s``
        is its share of the sweep's time (the sweep's time divided among its tables)."""
        fast = [
            i for i, p in enumerate(plans) if self.impl == "fast" and cpu_fast.supports(image, p)
        ]
        out: list[SatTable | None] = [None] * len(plans)
        if fast:
            img = np.ascontiguousarray(image, dtype=np.float32)
            start = time.perf_counter()
            datas = cpu_fast.build_many(img, [plans[i] for i in fast], self.threads)
            share = (time.perf_counter() - start) / len(fast)
            for i, data in zip(fast, datas, strict=True):
                timings = {"build_s": share}
                out[i] = SatTable(data, plans[i], self.name, self.device("fast"), timings)
        for i, plan in enumerate(plans):
            if out[i] is None:
                start = time.perf_counter()
                data = reference_table(image, plan)
                timings = {"build_s": time.perf_counter() - start}
                out[i] = SatTable(data, plan, self.name, self.device("reference"), timings)
        return [t for t in out if t is not None]

    def close(self) -> None:
        pass
