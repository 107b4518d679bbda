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
from collections.abc import Mapping

from satbake.errors import SettingsError

__all__ = ["plan_cache_bytes"]


def plan_cache_bytes(env: Mapping[str, str] | None = None) -> int:
    """``$SATBAKE_PLAN_CACHE_MIB`` in bytes (0 when unset or negative); not an integer is a
    :class:`~satbake.errors.SettingsError` (``satbake.config`` checks it when it reads the
    environment, before any bake)."""
    value = (os.environ if env is None else env).get("SATBAKE_PLAN_CACHE_MIB", "0") or "0"
    try:
        mib = int(value)
    except ValueError:
        raise SettingsError(
            f"environment: SATBAKE_PLAN_CACHE_MIB must be an integer (MiB), not {value!r}"
        ) from None
    return max(0, mib) << 20
