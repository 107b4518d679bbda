"""CPU backend: every encoding, always available.

Two implementations, chosen by ``CPUBackend(impl=...)`` or ``$SATBAKE_CPU_IMPL``:

``fast``       (default when numba imports) the compiled fused streaming pass of
               :mod:`satbake.backends.cpu_fast` for ``paper`` and ``wrap`` with 1-4 channels;
               anything else still goes to the reference.
``reference``  :func:`satbake.sat.reference_table` (numpy), the oracle every backend is tested
               against.
"""

from __future__ import annotations

import os
import platform
import time

import numpy as np

from satbake.backends import cpu_fast
from satbake.errors import BackendUnavailable, SettingsError
from satbake.sat import ENCODINGS, EncodingPlan, SatTable, reference_table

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
    """Builds tables on the CPU; ``impl`` is ``"auto"``, ``"fast"`` or ``"reference"``."""

    name = "cpu"

    def __init__(self, impl: str | None = None) -> None:
        impl = impl or os.environ.get("SATBAKE_CPU_IMPL") or "auto"
        if impl not in IMPLS:
            raise SettingsError(f"unknown cpu impl {impl!r}; expected one of {IMPLS}")
        if impl == "fast" and not cpu_fast.AVAILABLE:
            raise BackendUnavailable("the fast cpu path needs numba, which is not installed")
        self.impl = "reference" if impl == "reference" or not cpu_fast.AVAILABLE else "fast"

    def device(self, impl: str | None = None) -> str:
        """What builds the tables; ``impl`` names the path one table actually took."""
        if (impl or self.impl) == "fast":
            import numba

            what = f"numba {numba.__version__} fused pass"
        else:
            what = f"numpy {np.__version__} reference"
        return f"{what} on {cpu_model()} ({os.cpu_count()} cores, 1 thread used)"

    def encodings(self) -> tuple[str, ...]:
        return ENCODINGS

    def build(self, image: np.ndarray, plan: EncodingPlan) -> SatTable:
        start = time.perf_counter()
        if self.impl == "fast" and cpu_fast.supports(image, plan):
            data, impl = cpu_fast.build_table(image, plan), "fast"
        else:
            data, impl = reference_table(image, plan), "reference"
        elapsed = time.perf_counter() - start
        return SatTable(data, plan, self.name, self.device(impl), {"build_s": elapsed})

    def close(self) -> None:
        pass
