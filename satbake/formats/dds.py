"""DDS cube maps with mip levels: DX10 header, RGBA half or float (Unity, Unreal, D3D loaders).

Layout (Microsoft "DDS programming guide", DDS_HEADER and DDS_HEADER_DXT10), little-endian:

* magic ``DDS `` then DDS_HEADER (124 bytes): ``dwFlags`` = CAPS | HEIGHT | WIDTH | PITCH |
  PIXELFORMAT | MIPMAPCOUNT, ``dwHeight`` = ``dwWidth`` = S_0, ``dwPitchOrLinearSize`` = bytes
  per row of level 0 (S_0 x 8 or x 16), ``dwDepth`` 0, ``dwMipMapCount`` = number of levels,
  DDS_PIXELFORMAT with ``dwFlags`` = DDPF_FOURCC and ``dwFourCC`` = ``DX10``, ``dwCaps`` =
  COMPLEX | TEXTURE | MIPMAP, ``dwCaps2`` = CUBEMAP | all six CUBEMAP_* face bits;
* DDS_HEADER_DXT10 (20 bytes): ``dxgiFormat`` 10 (DXGI_FORMAT_R16G16B16A16_FLOAT) or 2
  (DXGI_FORMAT_R32G32B32A32_FLOAT), ``resourceDimension`` 3 (TEXTURE2D), ``miscFlag`` 0x4
  (TEXTURECUBE), ``arraySize`` 1 (one cube), ``miscFlags2`` 0 (alpha mode unknown);
* data face-major: for each face +X, -X, +Y, -Y, +Z, -Z (D3D's face order, the same as GL's),
  its whole mip chain, largest level first; each image S_k rows of S_k RGBA texels, row 0 (v = 0,
  the top row in D3D, t = 0 in GL cube addressing) first, rows tightly packed.

Alpha is 1.  DDS has no supercompression and no metadata block.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from satbake.formats.atomic import atomic_write
from satbake.formats.cube_texels import check_cube_levels, rgba_texels

MAGIC = b"DDS "
DXGI_FORMAT_R32G32B32A32_FLOAT = 2
DXGI_FORMAT_R16G16B16A16_FLOAT = 10

DDSD_CAPS, DDSD_HEIGHT, DDSD_WIDTH, DDSD_PITCH = 0x1, 0x2, 0x4, 0x8
DDSD_PIXELFORMAT, DDSD_MIPMAPCOUNT = 0x1000, 0x20000
DDPF_FOURCC = 0x4
DDSCAPS_COMPLEX, DDSCAPS_TEXTURE, DDSCAPS_MIPMAP = 0x8, 0x1000, 0x400000
DDSCAPS2_CUBEMAP = 0x200
DDSCAPS2_CUBEMAP_ALLFACES = 0xFC00  # POSITIVEX 0x400 ... NEGATIVEZ 0x8000
D3D10_RESOURCE_DIMENSION_TEXTURE2D = 3
D3D10_RESOURCE_MISC_TEXTURECUBE = 0x4

_DXGI_FORMATS = {"half": DXGI_FORMAT_R16G16B16A16_FLOAT, "float": DXGI_FORMAT_R32G32B32A32_FLOAT}
_HEADER = struct.Struct("<4s7I44x8I4I4x")  # magic, DDS_HEADER (reserved words zero)
_HEADER_DXT10 = struct.Struct("<5I")


def encode_dds(levels: Sequence[np.ndarray], pixel_type: str = "half") -> bytes:
    """The bytes of a DDS cube map file (see the module docstring for the layout)."""
    sizes = check_cube_levels(levels)
    texels = [rgba_texels(level, pixel_type) for level in levels]
    texel_bytes = texels[0].itemsize * 4
    header = _HEADER.pack(
        MAGIC,
        124,  # dwSize
        DDSD_CAPS | DDSD_HEIGHT | DDSD_WIDTH | DDSD_PITCH | DDSD_PIXELFORMAT | DDSD_MIPMAPCOUNT,
        sizes[0],  # dwHeight
        sizes[0],  # dwWidth
        sizes[0] * texel_bytes,  # dwPitchOrLinearSize: bytes per row of level 0
        0,  # dwDepth
        len(levels),  # dwMipMapCount
        32,  # ddspf.dwSize
        DDPF_FOURCC,  # ddspf.dwFlags
        int.from_bytes(b"DX10", "little"),  # ddspf.dwFourCC
        0,  # dwRGBBitCount
        0,  # dwRBitMask
        0,  # dwGBitMask
        0,  # dwBBitMask
        0,  # dwABitMask
        DDSCAPS_COMPLEX | DDSCAPS_TEXTURE | DDSCAPS_MIPMAP,  # dwCaps
        DDSCAPS2_CUBEMAP | DDSCAPS2_CUBEMAP_ALLFACES,  # dwCaps2
        0,  # dwCaps3
        0,  # dwCaps4
    )
    dxt10 = _HEADER_DXT10.pack(
        _DXGI_FORMATS[pixel_type],
        D3D10_RESOURCE_DIMENSION_TEXTURE2D,
        D3D10_RESOURCE_MISC_TEXTURECUBE,
        1,  # arraySize: one cube
        0,  # miscFlags2: DDS_ALPHA_MODE_UNKNOWN
    )
    body = b"".join(level[face].tobytes() for face in range(6) for level in texels)
    return header + dxt10 + body


def write_dds(path: str | Path, levels: Sequence[np.ndarray], pixel_type: str = "half") -> None:
    """Write a DDS cube map: levels ``[6, S_k, S_k, 3]`` (GL face order), atomically."""
    atomic_write(path, encode_dds(levels, pixel_type))
