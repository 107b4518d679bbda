"""The budget for probe-independent precomputations a long-lived process keeps.

Batch workers and the watch daemon bake many probes per process; what depends only on the
geometry of a bake (where resampling reads the source: :mod:`satbake.resample`) is recorded once
and replayed, bit-identically, within ``$SATBAKE_PLAN_CACHE_MIB`` MiB (default 0: a one-probe
process records nothing; :mod:`satbake.batch` workers use 256), least recently used dropped
first.  (Recording the SH basis at each texel grid as well was measured and dropped: on the
development VM, first-touching 170 MB of fresh memory per worker cost more than the replays
saved.)
"""

from __future__ import annotations

import os

__all__ = ["plan_cache_bytes"]


def plan_cache_bytes() -> int:
    """``$SATBAKE_PLAN_CACHE_MIB`` in bytes (0 when unset or negative)."""
    value = os.environ.get("SATBAKE_PLAN_CACHE_MIB", "0") or "0"
    try:
        mib = int(value)
    except ValueError:
        raise ValueError(f"SATBAKE_PLAN_CACHE_MIB must be an integer, not {value!r}") from None
    return max(0, mib) << 20
