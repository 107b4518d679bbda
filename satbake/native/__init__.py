"""satbake's compiled CPU kernels: one C++ extension module per stage, built at install.

``native/<stage>.cpp`` (beside the package in a checkout) holds each stage's kernels; the wheel
carries them compiled, so no bake compiles anything at run time and an install in a read-only
location is used as it is.  Every kernel takes numpy arrays (outputs allocated by the caller),
releases the GIL, and computes the IEEE operations of the Python reference in its order, so
results do not depend on the machine or on the number of threads (docs/decisions.md 23).

``set_threads(n)`` limits the threads of every stage's parallel kernels (default: the CPUs this
process may run on, or ``SATBAKE_CPU_THREADS``).
"""

from __future__ import annotations

import importlib
import os
from types import ModuleType

from satbake.errors import BackendUnavailable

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
    "brdf_lut",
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


def _check_cpu() -> None:
    """Raise BackendUnavailable (exit code 4), before any compiled code runs, if this CPU lacks
    an instruction set the build was compiled for (``build_info.ISA``: x86-64-v3 on x86-64)."""
    from satbake.native import build_info

    if not build_info.CPU_FLAGS:
        return
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            flags = next(
                (line.split(":", 1)[1].split() for line in cpuinfo if line.startswith("flags")),
                None,
            )
    except OSError:
        return  # not Linux: nothing to read the flags from
    if flags is None:
        return
    missing = sorted(set(build_info.CPU_FLAGS) - set(flags))
    if missing:
        raise BackendUnavailable(
            f"this build of satbake's kernels needs a {build_info.ISA} CPU (missing: "
            f"{' '.join(missing)}); rebuild it for this one: pip install --no-binary satbake "
            "-C cmake.define.SATBAKE_ISA=x86-64-v2 satbake"
        )


def load(stage: str) -> ModuleType:
    """The compiled module of ``stage`` (one of :data:`STAGES`), with the current thread limit."""
    module = _loaded.get(stage)
    if module is None:
        if not _loaded:
            _check_cpu()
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
