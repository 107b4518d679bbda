"""Work-group geometry shared by the GL and OpenCL scan kernels (one definition for both).

The fields are the kernels' defines (``gl/sat_rows.comp``, ``gl/sat_cols.comp``, ``cl/sat.cl``).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ScanShape:
    """Work-group geometry of the row and column scan kernels."""

    row_mode: int  # 0: one work group per row (shared-memory scan); 1: one invocation per row
    row_threads: int
    row_items: int
    col_threads: int
    col_lanes: int


# Real GPUs: shared-memory block scans of the rows, one invocation per column.
GPU_SCAN = ScanShape(row_mode=0, row_threads=256, row_items=4, col_threads=64, col_lanes=1)
# CPU-side drivers (llvmpipe, PoCL) run 8 invocations per SIMD batch and pay for every barrier
# with a coroutine switch: serial rows, and 8 x 16 lanes per column group give full-vector loads.
SOFTWARE_SCAN = ScanShape(row_mode=1, row_threads=8, row_items=1, col_threads=8, col_lanes=16)
