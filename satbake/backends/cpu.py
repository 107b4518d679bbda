"""CPU backend: the numpy reference tables (every encoding), always available."""

from __future__ import annotations

import platform
import time

import numpy as np

from satbake.sat import ENCODINGS, EncodingPlan, SatTable, reference_table


class CPUBackend:
    """Builds tables with :func:`satbake.sat.reference_table` (numpy, single thread)."""

    name = "cpu"

    def device(self) -> str:
        return f"numpy {np.__version__} on {platform.processor() or platform.machine()}"

    def encodings(self) -> tuple[str, ...]:
        return ENCODINGS

    def build(self, image: np.ndarray, plan: EncodingPlan) -> SatTable:
        start = time.perf_counter()
        data = reference_table(image, plan)
        elapsed = time.perf_counter() - start
        return SatTable(data, plan, self.name, self.device(), {"build_s": elapsed})

    def close(self) -> None:
        pass
