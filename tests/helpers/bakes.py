"""Bakes shared by the runtime-shader tests: baked once per test process into a temporary folder.

``sunrise``: the shared sunrise probe (a 33000 sun over a 0.45 mean: the hardest case for float32
decoding), 256-texel faces (exact footprints; the ``supersample`` setting here only matters
for non-equirect probes), SAT orders 1-3 (64- and 128-bit wrap tables, P = 99 for kernels up to
64 texels), chain roughness 0, 0.3, 0.6, 1 (each level's cube fits its mip of a 128-texel
chain: nothing is averaged down), every output, KTX2 + DDS cube chains in half floats, a small
BRDF LUT (32 x 32, 256 samples: the LUT's own tests cover accuracy; here it only has to exist
and be sampled).
``sunrise-paper``: the same faces with the paper's float32 tables (orders 1-2), for the float
decode path of the shader.
"""

from __future__ import annotations

import atexit
import functools
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

from tests.helpers.paths import SHARED_PROBES

PROBE = SHARED_PROBES / "bpy_world_sunrise.exr"
PROBE_NAME = "sunrise"

SETTINGS: dict[str, dict[str, Any]] = {
    "sunrise": {
        "face_size": 256,
        "supersample": 4,
        "max_width": 64,
        "orders": (1, 2, 3),
        "backend": "cpu",
        "roughness": (0.0, 0.3, 0.6, 1.0),
        "brdf_lut_size": 32,
        "brdf_lut_samples": 256,
    },
    "sunrise-paper": {
        "face_size": 128,
        "supersample": 4,
        "max_width": 32,
        "orders": (1, 2),
        "encoding": "paper",
        "backend": "cpu",
        "outputs": ("faces", "sat", "shader"),
    },
}


@functools.cache
def _root() -> Path:
    root = Path(tempfile.mkdtemp(prefix="satbake-runtime-tests-"))
    atexit.register(shutil.rmtree, root, True)
    return root


@functools.cache
def bake(name: str) -> Path:
    """The folder of bake ``name`` (see the module docstring), baked on first use."""
    import satbake

    root = _root()
    os.environ.setdefault("SATBAKE_LUT_CACHE", str(root / "lut-cache"))
    out = root / name
    satbake.bake(PROBE, out, **SETTINGS[name])
    return out
