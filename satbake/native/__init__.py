"""satbake's compiled CPU kernels: one C++ extension module per stage, built at install.

``native/<stage>.cpp`` (beside the package in a checkout) holds each stage's kernels; the wheel
carries them compiled, so no bake compiles anything at run time and an install in a read-only
location is used as it is.  Every kernel takes numpy arrays (outputs allocated by the caller),
releases the GIL, and computes the IEEE operations of the Python reference in its order, so
results do not depend on the machine or on the number of threads (docs/decisions.md 22).

``set_threads(n)`` limits the threads of every stage's parallel kernels (default: the CPUs this
process may run on, or ``SATBAKE_CPU_THREADS``).
"""

from __future__ import annotations

import importlib
import os
from types import ModuleType

STAGES = (
    "texels",
    "sat_plan",
    "sat_sweep",
    "resample",
    "cube",
    "sh",
    "chain",
    "diffuse",
    "groundtruth",
)


def default_threads() -> int:
    """``SATBAKE_CPU_THREADS`` if set (at least 1), else the CPUs this process may run on."""
    wanted = os.environ.get("SATBAKE_CPU_THREADS", "").strip()
    if wanted:
        return max(1, int(wanted))
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


_threads = default_threads()
_loaded: dict[str, ModuleType] = {}


def load(stage: str) -> ModuleType:
    """The compiled module of ``stage`` (one of :data:`STAGES`), with the current thread limit."""
    module = _loaded.get(stage)
    if module is None:
        module = importlib.import_module(f"{__name__}.{stage}")
        module.set_threads(_threads)
        _loaded[stage] = module
    return module


def set_threads(n: int) -> None:
    """Let every stage's parallel kernels use at most ``n`` threads (at least 1)."""
    global _threads
    _threads = max(1, int(n))
    for module in _loaded.values():
        module.set_threads(_threads)


def get_threads() -> int:
    """The thread limit of the parallel kernels."""
    return _threads
