"""satbake: HDR image-based-lighting pre-filter with offset summed-area tables.

Public API (stable names; see README and docs/):

* :func:`load_probe` - read an HDR light probe into linear working-space radiance.
* :func:`to_dual_paraboloid` - resample it into two padded dual-paraboloid faces.
* :func:`build_sat` - build an offset summed-area table (orders 1-3) on a backend.
* :func:`bake` - the whole pipeline into an output folder with ``manifest.json``.
* :class:`Settings` - every option that changes a bake's output.

Importing satbake imports no GPU package: backends load lazily (``satbake.sat.backends``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from satbake._version import __version__

__all__ = [
    "Faces",
    "Probe",
    "SatTable",
    "Settings",
    "__version__",
    "bake",
    "build_sat",
    "load_probe",
    "to_dual_paraboloid",
]

_LAZY = {
    "bake": "satbake.pipeline.flow:bake",
    "build_sat": "satbake.sat.backends:build_sat",
    "SatTable": "satbake.sat.tables:SatTable",
    "load_probe": "satbake.source.probe:load_probe",
    "Probe": "satbake.source.probe:Probe",
    "to_dual_paraboloid": "satbake.source.faces:to_dual_paraboloid",
    "Faces": "satbake.source.faces:Faces",
    "Settings": "satbake.settings:Settings",
}

if TYPE_CHECKING:
    from satbake.pipeline.flow import bake
    from satbake.sat.backends import build_sat
    from satbake.sat.tables import SatTable
    from satbake.settings import Settings
    from satbake.source.faces import Faces, to_dual_paraboloid
    from satbake.source.probe import Probe, load_probe


def __getattr__(name: str) -> Any:
    """Load public names on first use, so ``import satbake`` stays light (no OIIO, no GL)."""
    if name not in _LAZY:
        raise AttributeError(f"module 'satbake' has no attribute {name!r}")
    import importlib

    module_name, _, attr = _LAZY[name].partition(":")
    value = getattr(importlib.import_module(module_name), attr)
    globals()[name] = value
    return value
