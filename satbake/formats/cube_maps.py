"""Engine-format cube maps: one entry point over the KTX2 and DDS writers.

:func:`write_cubemap` takes a cube map as a list of mip levels, level k an array
``[6, S_k, S_k, 3]`` of linear radiance: faces in GL order +X, -X, +Y, -Y, +Z, -Z, each in GL
cube-map addressing with row 0 at t = 0 (``satbake.geometry.projections``), which is also the
order and orientation both formats store (``docs/engine-formats.md``).  Texels are written as
RGBA with alpha = 1, as half (16-bit) or float (32-bit).

Mip chains: level k must be ``max(1, S_0 >> k)`` texels a side, as GL, Vulkan and Direct3D define
mip sizes.  A full chain ends at 1 x 1 (``floor(log2 S_0) + 1`` levels); fewer levels are valid in
both formats (KTX2 ``levelCount``, DDS ``dwMipMapCount`` = the number of levels in the file), but an
engine then has to clamp sampling to them (GL ``GL_TEXTURE_MAX_LEVEL``, Vulkan/D3D view mip count),
and some importers regenerate or reject a partial chain: write the full chain unless an engine is
known to cope.

Errors: a bad option value (format, pixel type, an unavailable supercompression) raises
:class:`~satbake.errors.SettingsError`; malformed level arrays raise :class:`ValueError`; a file
that cannot be written raises :class:`~satbake.errors.OutputError` naming it.  Files are written to
a hidden temporary name beside the destination and renamed into place, so a reader never sees a
partial file.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from satbake.errors import SettingsError
from satbake.formats import dds, ktx2
from satbake.settings import CUBE_MAP_FORMATS


def write_cubemap(
    path: str | Path,
    levels: Sequence[np.ndarray],
    format: str = "ktx2",
    pixel_type: str = "half",
    supercompression: str | None = None,
) -> None:
    """Write a cube map with its mip levels as KTX2 or DDS (see the module docstring).

    ``format``: "ktx2" (:mod:`satbake.formats.ktx2`) or "dds" (:mod:`satbake.formats.dds`).
    ``pixel_type``: "half" (VK_FORMAT_R16G16B16A16_SFLOAT / DXGI_FORMAT_R16G16B16A16_FLOAT) or
    "float" (R32G32B32A32_SFLOAT / R32G32B32A32_FLOAT).  ``supercompression``: None, or "zstd"
    (KTX2 only; needs the ``zstandard`` package).
    """
    if format not in CUBE_MAP_FORMATS:
        raise SettingsError(
            f"cube map format {format!r}: choose one of {', '.join(CUBE_MAP_FORMATS)}"
        )
    if format == "ktx2":
        ktx2.write_ktx2(path, levels, pixel_type=pixel_type, supercompression=supercompression)
        return
    if supercompression is not None:
        raise SettingsError(f"supercompression {supercompression!r}: DDS files are not compressed")
    dds.write_dds(path, levels, pixel_type=pixel_type)
