"""KTX 2.0 cube maps with mip levels: RGBA half or float, optionally Zstandard-supercompressed.

Written to the KTX 2.0 specification (Khronos, document revision 4; ``docs/engine-formats.md``
has the byte layout), little-endian throughout:

* header: identifier ``«KTX 20»\\r\\n\\x1a\\n``, ``vkFormat`` 97 (VK_FORMAT_R16G16B16A16_SFLOAT,
  ``typeSize`` 2) or 109 (VK_FORMAT_R32G32B32A32_SFLOAT, ``typeSize`` 4), ``pixelWidth`` =
  ``pixelHeight`` = S_0, ``pixelDepth`` 0, ``layerCount`` 0, ``faceCount`` 6, ``levelCount`` = the
  number of levels given, ``supercompressionScheme`` 0 (none) or 2 (Zstandard);
* level index: ``(byteOffset, byteLength, uncompressedByteLength)`` per level, level 0 (largest)
  first, while the level data itself is stored smallest level first;
* a basic Data Format Descriptor as libktx's ``vk2dfd`` makes for these formats: colour model
  RGBSDA, primaries BT.709, transfer LINEAR, straight alpha, 1x1x1 texel blocks, 8 or 16 bytes
  per texel, samples R, G, B, A (channel ids 0, 1, 2, 15) each signed float (qualifiers 0xC0),
  sampleLower = -1.0f and sampleUpper = 1.0f as 32-bit floats (also for half samples);
* key/value data, sorted by key: ``KTXorientation`` = ``rd`` (required for cube maps),
  ``KTXwriter`` = ``satbake <version>`` and, with zstd, ``KTXwriterScParams`` = ``--zcmp <level>``;
* level data: per level, the six faces in order +X, -X, +Y, -Y, +Z, -Z, each S_k rows of S_k
  RGBA texels, row 0 first (t = 0 in GL/Vulkan cube addressing: the ``rd`` orientation).  Without
  supercompression each level starts at a multiple of lcm(texel size, 4) = 8 (half) or 16
  (float) bytes, zero-padded; with zstd each level is one Zstandard frame and levels are packed
  with no padding (required alignment 1).

:func:`read_ktx2` is a minimal reader for satbake's own debugging; tests check the files with
independent readers (``docs/engine-formats.md``).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from math import lcm
from pathlib import Path
from typing import Any

import numpy as np

from satbake._version import __version__
from satbake.errors import OutputError, SettingsError
from satbake.formats.atomic import AtomicFile, atomic_write
from satbake.formats.cube_texels import (
    check_cube_levels,
    check_pixel_type,
    rgba_texels,
)

IDENTIFIER = b"\xabKTX 20\xbb\r\n\x1a\n"
VK_FORMAT_R16G16B16A16_SFLOAT = 97
VK_FORMAT_R32G32B32A32_SFLOAT = 109
SUPERCOMPRESSION_NONE = 0
SUPERCOMPRESSION_ZSTD = 2
ZSTD_LEVEL = 19

_VK_FORMATS = {"half": VK_FORMAT_R16G16B16A16_SFLOAT, "float": VK_FORMAT_R32G32B32A32_SFLOAT}
_TYPE_SIZES = {VK_FORMAT_R16G16B16A16_SFLOAT: 2, VK_FORMAT_R32G32B32A32_SFLOAT: 4}
_HEADER = struct.Struct("<12s9I4I2Q")  # identifier, 9 header words, DFD/KVD index, SGD index
_LEVEL = struct.Struct("<3Q")
_CHANNEL_IDS = (0, 1, 2, 15)  # KHR_DF_CHANNEL_RGBSDA_{RED, GREEN, BLUE, ALPHA}
_SIGNED_FLOAT = 0xC0  # KHR_DF_SAMPLE_DATATYPE_FLOAT | KHR_DF_SAMPLE_DATATYPE_SIGNED
_FLOAT_MINUS_ONE, _FLOAT_ONE = 0xBF800000, 0x3F800000


def data_format_descriptor(type_size: int) -> bytes:
    """The basic DFD (with its dfdTotalSize word) of R{n}G{n}B{n}A{n}_SFLOAT, n = 8 type_size."""
    bits = 8 * type_size
    block_size = 24 + 16 * len(_CHANNEL_IDS)
    words = [
        4 + block_size,  # dfdTotalSize
        0,  # vendorId 0 (Khronos) | descriptorType 0 (basic) << 17
        2 | block_size << 16,  # versionNumber 2 (KDF 1.3) | descriptorBlockSize
        1 | 1 << 8 | 1 << 16,  # colorModel RGBSDA | primaries BT709 | transfer LINEAR | flags 0
        0,  # texelBlockDimension0..3 = 1x1x1x1 (stored minus one)
        4 * type_size,  # bytesPlane0 = bytes per texel, bytesPlane1..3 = 0
        0,  # bytesPlane4..7
    ]
    for index, channel in enumerate(_CHANNEL_IDS):
        words += [
            index * bits | (bits - 1) << 16 | (channel | _SIGNED_FLOAT) << 24,
            0,  # samplePosition0..3
            _FLOAT_MINUS_ONE,
            _FLOAT_ONE,
        ]
    return struct.pack(f"<{len(words)}I", *words)


def _key_value_data(entries: dict[str, bytes]) -> bytes:
    """Key/value data: entries sorted by key, each padded to 4 bytes."""
    out = bytearray()
    for key in sorted(entries):
        pair = key.encode() + b"\0" + entries[key]
        out += struct.pack("<I", len(pair)) + pair + b"\0" * (-len(pair) % 4)
    return bytes(out)


def _zstd_compressor(level: int) -> Any:
    """A ``zstandard.ZstdCompressor`` (SettingsError if the package is missing)."""
    try:
        import zstandard  # lazy: only zstd supercompression needs it (SettingsError if missing)
    except ImportError:
        raise SettingsError(
            "supercompression 'zstd' needs the zstandard package (pip install zstandard)"
        ) from None
    return zstandard.ZstdCompressor(level=level)


def encode_ktx2(
    levels: Sequence[np.ndarray],
    pixel_type: str = "half",
    supercompression: str | None = None,
    zstd_level: int = ZSTD_LEVEL,
) -> bytes:
    """The bytes of a KTX2 cube map file (see the module docstring for the layout)."""
    return b"".join(_ktx2_chunks(levels, pixel_type, supercompression, zstd_level))


def _ktx2_chunks(
    levels: Sequence[np.ndarray],
    pixel_type: str,
    supercompression: str | None,
    zstd_level: int,
) -> list[bytes | memoryview]:
    """:func:`encode_ktx2`'s file as chunks in file order (the level data is not copied)."""
    check_pixel_type(pixel_type)
    if supercompression not in (None, "zstd"):
        raise SettingsError(f"supercompression {supercompression!r}: choose None or 'zstd'")
    sizes = check_cube_levels(levels)
    raw = [rgba_texels(level, pixel_type).data.cast("B") for level in levels]
    if supercompression == "zstd":
        compressor = _zstd_compressor(zstd_level)
        payloads = [compressor.compress(data) for data in raw]
    else:
        payloads = raw
    head, offsets, _ = _layout(
        sizes, pixel_type, [len(x) for x in payloads], supercompression, zstd_level
    )
    body: list[bytes | memoryview] = []
    end = len(head)
    for k in reversed(range(len(levels))):  # smallest level first in the file
        body += [b"\0" * (offsets[k] - end), payloads[k]]
        end = offsets[k] + len(payloads[k])
    return [head, *body]


def _layout(
    sizes: Sequence[int],
    pixel_type: str,
    lengths: Sequence[int],
    supercompression: str | None = None,
    zstd_level: int = ZSTD_LEVEL,
) -> tuple[bytes, list[int], int]:
    """(header + level index + DFD + key/values, each level's byte offset, the file's length)
    of a cube map with levels of ``sizes`` whose stored data are ``lengths`` bytes."""
    vk_format = _VK_FORMATS[pixel_type]
    type_size = _TYPE_SIZES[vk_format]
    entries = {"KTXorientation": b"rd\0", "KTXwriter": f"satbake {__version__}\0".encode()}
    if supercompression == "zstd":
        entries["KTXwriterScParams"] = f"--zcmp {zstd_level}\0".encode()
        scheme, alignment = SUPERCOMPRESSION_ZSTD, 1
    else:
        scheme, alignment = SUPERCOMPRESSION_NONE, lcm(4 * type_size, 4)
    dfd = data_format_descriptor(type_size)
    kvd = _key_value_data(entries)
    dfd_offset = _HEADER.size + _LEVEL.size * len(sizes)
    kvd_offset = dfd_offset + len(dfd)
    index = [(0, 0, 0)] * len(sizes)
    end = kvd_offset + len(kvd)
    for k in reversed(range(len(sizes))):  # smallest level first in the file
        offset = end + (-end % alignment)
        index[k] = (offset, lengths[k], 6 * sizes[k] ** 2 * 4 * type_size)
        end = offset + lengths[k]
    header = _HEADER.pack(
        IDENTIFIER,
        vk_format,
        type_size,
        sizes[0],  # pixelWidth
        sizes[0],  # pixelHeight
        0,  # pixelDepth
        0,  # layerCount
        6,  # faceCount
        len(sizes),
        scheme,
        dfd_offset,
        len(dfd),
        kvd_offset,
        len(kvd),
        0,  # sgdByteOffset: no supercompression global data
        0,  # sgdByteLength
    )
    level_index = b"".join(_LEVEL.pack(*entry) for entry in index)
    return header + level_index + dfd + kvd, [entry[0] for entry in index], end


class Ktx2Stream:
    """An uncompressed KTX2 cube map written a level at a time, in any order and from any one
    thread at a time: each level goes straight to its final offset (its size fixes the layout),
    the header last; :meth:`close` renames the hidden temporary file into place, :meth:`abort`
    removes it.  The bytes are :func:`encode_ktx2`'s for the same levels.

    So a bake writes its cube chain while it computes the next level instead of after the last.
    """

    def __init__(self, path: str | Path, sizes: Sequence[int], pixel_type: str = "half") -> None:
        check_pixel_type(pixel_type)
        check_cube_levels([np.broadcast_to(np.float32(0), (6, s, s, 3)) for s in sizes])
        self.path = Path(path)
        self.sizes = [int(s) for s in sizes]
        self.pixel_type = pixel_type
        texel = 4 * _TYPE_SIZES[_VK_FORMATS[pixel_type]]
        self._head, self._offsets, total = _layout(
            self.sizes, pixel_type, [6 * s * s * texel for s in self.sizes]
        )
        self._missing = set(range(len(self.sizes)))
        self._file: AtomicFile | None = AtomicFile(self.path)
        self._fd = self._file.file.fileno()
        try:
            os.ftruncate(self._fd, total)  # the alignment padding reads as zeros
        except OSError as exc:
            self.abort()
            raise OutputError(f"{self.path}: cannot write: {exc.strerror or exc}") from exc

    @property
    def missing(self) -> list[int]:
        """The levels not written yet."""
        return sorted(self._missing)

    def write_level(self, k: int, level: np.ndarray) -> None:
        """Level ``k``: ``[6, S_k, S_k, 3]`` radiance (ValueError for another shape)."""
        if np.shape(level) != (6, self.sizes[k], self.sizes[k], 3):
            raise ValueError(f"level {k}: expected [6, {self.sizes[k]}, {self.sizes[k]}, 3]")
        self._write(rgba_texels(level, self.pixel_type).data.cast("B"), self._offsets[k])
        self._missing.discard(k)

    def close(self) -> None:
        """Write the header and rename the file into place (every level must be written)."""
        if self._missing:
            self.abort()
            raise ValueError(f"{self.path}: levels {sorted(self._missing)} were never written")
        self._write(memoryview(self._head), 0)
        assert self._file is not None
        file, self._file = self._file, None
        file.commit()

    def abort(self) -> None:
        """Drop the file (no-op once closed or aborted)."""
        if self._file is not None:
            file, self._file = self._file, None
            file.abort()

    def _write(self, data: memoryview, offset: int) -> None:
        if self._file is None:
            raise ValueError(f"{self.path}: the stream is closed")
        try:
            while data:
                done = os.pwrite(self._fd, data, offset)
                data, offset = data[done:], offset + done
        except OSError as exc:
            self.abort()
            raise OutputError(f"{self.path}: cannot write: {exc.strerror or exc}") from exc


def write_ktx2(
    path: str | Path,
    levels: Sequence[np.ndarray],
    pixel_type: str = "half",
    supercompression: str | None = None,
    zstd_level: int = ZSTD_LEVEL,
) -> None:
    """Write a KTX2 cube map: levels ``[6, S_k, S_k, 3]`` (GL face order), atomically."""
    atomic_write(path, _ktx2_chunks(levels, pixel_type, supercompression, zstd_level))


@dataclass(frozen=True)
class Ktx2File:
    """What :func:`read_ktx2` found: header fields, raw DFD, key/values and RGBA levels."""

    vk_format: int
    type_size: int
    size: int
    face_count: int
    supercompression: int
    dfd: bytes
    key_values: dict[str, bytes]
    levels: list[np.ndarray]  # float32 [faces, S_k, S_k, 4], level 0 first


def read_ktx2(path: str | Path) -> Ktx2File:
    """Read a KTX2 RGBA16F/RGBA32F 2-D or cube file (debugging aid; raises ValueError)."""
    data = Path(path).read_bytes()
    if len(data) < _HEADER.size or data[:12] != IDENTIFIER:
        raise ValueError(f"{path}: not a KTX2 file")
    fields = _HEADER.unpack_from(data)
    vk_format, type_size, width, height, depth, layers, faces, level_count, scheme = fields[1:10]
    dfd_offset, dfd_length, kvd_offset, kvd_length = fields[10:14]
    if vk_format not in _TYPE_SIZES or depth or layers or width != height:
        raise ValueError(f"{path}: only square RGBA16F/RGBA32F 2-D or cube textures are read")
    if scheme not in (SUPERCOMPRESSION_NONE, SUPERCOMPRESSION_ZSTD):
        raise ValueError(f"{path}: supercompression scheme {scheme} is not supported")
    key_values: dict[str, bytes] = {}
    pos, end = kvd_offset, kvd_offset + kvd_length
    while pos < end:
        (length,) = struct.unpack_from("<I", data, pos)
        key, _, value = data[pos + 4 : pos + 4 + length].partition(b"\0")
        key_values[key.decode()] = value
        pos += 4 + length + (-length % 4)
    dtype = np.dtype("<f2" if vk_format == VK_FORMAT_R16G16B16A16_SFLOAT else "<f4")
    decompress = None
    if scheme == SUPERCOMPRESSION_ZSTD:
        import zstandard  # lazy: only zstd supercompression needs it (SettingsError if missing)

        decompress = zstandard.ZstdDecompressor().decompress
    levels = []
    for k in range(max(1, level_count)):
        offset, length, raw_length = _LEVEL.unpack_from(data, _HEADER.size + k * _LEVEL.size)
        chunk = data[offset : offset + length]
        if decompress is not None:
            chunk = decompress(chunk, max_output_size=raw_length)
        size = max(1, width >> k)
        texels = np.frombuffer(chunk, dtype=dtype, count=faces * size * size * 4)
        levels.append(texels.reshape(faces, size, size, 4).astype(np.float32))
    return Ktx2File(
        vk_format=vk_format,
        type_size=type_size,
        size=width,
        face_count=faces,
        supercompression=scheme,
        dfd=data[dfd_offset : dfd_offset + dfd_length],
        key_values=key_values,
        levels=levels,
    )
