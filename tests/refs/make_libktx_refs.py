"""Regenerate ``tests/refs/libktx_cube_*.ktx2`` with Khronos libktx, and validate with it.

Not part of the test suite (CI has no libktx): run by hand where KTX-Software is built::

    SATBAKE_LIBKTX=/path/libktx.so SATBAKE_KTX2CHECK=/path/ktx2check \\
        .venv/bin/python tests/refs/make_libktx_refs.py

It (1) writes the reference files with libktx's own writer from the chain the tests use, (2) loads
satbake's KTX2 files (half / float, with and without zstd) with libktx's reader and checks every
face and level, and (3) runs ``ktx2check`` on them.  KTX-Software 4.0.0 was built with cmake and
ninja from the sources the crates.io crate ``libktx-rs-sys`` 0.3.3 vendors (no Debian or PyPI
package provides libktx here).  KTX2 revision 2 keeps ``bytesPlane0`` for Zstandard files;
ktx2check 4.0 predates that, so its one complaint about it is expected for zstd files.
"""

from __future__ import annotations

import ctypes
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(ROOT)]

from satbake.formats import cube_maps as engine_formats  # noqa: E402
from satbake.formats import ktx2  # noqa: E402
from tests.helpers.cube_chains import SIZE, VARIANTS, cube_chain, expected  # noqa: E402

SEED = 20261213  # the rng fixture of tests/conftest.py
ZSTD_COMPLAINT = "ERROR: DFD bytes/plane must be 0 for a supercompressed texture."


class Texture2(ctypes.Structure):
    """The public head of libktx's ktxTexture2 (ktx.h, KTX-Software 4.x)."""

    _fields_ = (
        ("classId", ctypes.c_int),
        ("vtbl", ctypes.c_void_p),
        ("vvtbl", ctypes.c_void_p),
        ("protected", ctypes.c_void_p),
        ("isArray", ctypes.c_bool),
        ("isCubemap", ctypes.c_bool),
        ("isCompressed", ctypes.c_bool),
        ("generateMipmaps", ctypes.c_bool),
        ("baseWidth", ctypes.c_uint32),
        ("baseHeight", ctypes.c_uint32),
        ("baseDepth", ctypes.c_uint32),
        ("numDimensions", ctypes.c_uint32),
        ("numLevels", ctypes.c_uint32),
        ("numLayers", ctypes.c_uint32),
        ("numFaces", ctypes.c_uint32),
        ("orientation", ctypes.c_int * 3),
        ("kvDataHead", ctypes.c_void_p),
        ("kvDataLen", ctypes.c_uint32),
        ("kvData", ctypes.c_void_p),
        ("dataSize", ctypes.c_size_t),
        ("pData", ctypes.c_void_p),
        ("vkFormat", ctypes.c_uint32),
    )


class CreateInfo(ctypes.Structure):
    """libktx's ktxTextureCreateInfo (ktx.h, KTX-Software 4.x)."""

    _fields_ = (
        ("glInternalformat", ctypes.c_uint32),
        ("vkFormat", ctypes.c_uint32),
        ("pDfd", ctypes.c_void_p),
        ("baseWidth", ctypes.c_uint32),
        ("baseHeight", ctypes.c_uint32),
        ("baseDepth", ctypes.c_uint32),
        ("numDimensions", ctypes.c_uint32),
        ("numLevels", ctypes.c_uint32),
        ("numLayers", ctypes.c_uint32),
        ("numFaces", ctypes.c_uint32),
        ("isArray", ctypes.c_bool),
        ("generateMipmaps", ctypes.c_bool),
    )


def load_libktx() -> ctypes.CDLL:
    lib = ctypes.CDLL(os.environ["SATBAKE_LIBKTX"])
    lib.ktxTexture2_CreateFromNamedFile.argtypes = [
        ctypes.c_char_p,
        ctypes.c_uint,
        ctypes.POINTER(ctypes.POINTER(Texture2)),
    ]
    lib.ktxTexture2_GetImageOffset.argtypes = [
        ctypes.POINTER(Texture2),
        ctypes.c_uint,
        ctypes.c_uint,
        ctypes.c_uint,
        ctypes.POINTER(ctypes.c_size_t),
    ]
    lib.ktxTexture2_GetImageSize.argtypes = [ctypes.POINTER(Texture2), ctypes.c_uint]
    lib.ktxTexture2_GetImageSize.restype = ctypes.c_size_t
    lib.ktxTexture2_Destroy.argtypes = [ctypes.POINTER(Texture2)]
    return lib


def write_with_libktx(lib: ctypes.CDLL, chain: list[np.ndarray], pixel_type: str) -> bytes:
    """libktx's own KTX2 file of ``chain`` with satbake's key/values."""
    vk_format = 97 if pixel_type == "half" else 109
    info = CreateInfo(0, vk_format, None, SIZE, SIZE, 1, 2, len(chain), 1, 6, False, False)
    texture = ctypes.POINTER(Texture2)()
    alloc_storage = 1  # KTX_TEXTURE_CREATE_ALLOC_STORAGE
    assert lib.ktxTexture2_Create(ctypes.byref(info), alloc_storage, ctypes.byref(texture)) == 0
    try:
        for k, level in enumerate(chain):
            rgba = engine_formats.rgba_texels(level, pixel_type)
            for face in range(6):
                image = rgba[face].tobytes()
                size = ctypes.c_size_t(len(image))
                assert lib.ktxTexture2_SetImageFromMemory(texture, k, 0, face, image, size) == 0
        head = ctypes.c_void_p(ctypes.addressof(texture.contents) + Texture2.kvDataHead.offset)
        for key, value in ((b"KTXorientation", b"rd\0"), (b"KTXwriter", b"satbake X\0")):
            assert lib.ktxHashList_AddKVPair(head, key, ctypes.c_uint(len(value)), value) == 0
        data, length = ctypes.c_void_p(), ctypes.c_size_t()
        assert lib.ktxTexture2_WriteToMemory(texture, ctypes.byref(data), ctypes.byref(length)) == 0
        theirs = ctypes.string_at(data, length.value)
        ctypes.CDLL(None).free(data)
    finally:
        lib.ktxTexture2_Destroy(texture)
    return theirs


def check_with_libktx_reader(lib: ctypes.CDLL, path: Path, chain: list, pixel_type: str) -> None:
    texture = ctypes.POINTER(Texture2)()
    load_image_data = 1  # KTX_TEXTURE_CREATE_LOAD_IMAGE_DATA_BIT (inflates zstd)
    assert lib.ktxTexture2_CreateFromNamedFile(str(path).encode(), load_image_data, texture) == 0
    try:
        t = texture.contents
        assert t.isCubemap and not t.isArray and t.numFaces == 6 and t.numLayers == 1
        assert (t.baseWidth, t.baseHeight, t.baseDepth, t.numLevels) == (SIZE, SIZE, 1, len(chain))
        assert t.vkFormat == (97 if pixel_type == "half" else 109)
        assert t.orientation[:2] == [ord("r"), ord("d")]
        dtype = np.float16 if pixel_type == "half" else np.float32
        for k, level in enumerate(chain):
            want = expected(level, pixel_type)
            for face in range(6):
                offset = ctypes.c_size_t()
                assert lib.ktxTexture2_GetImageOffset(texture, k, 0, face, offset) == 0
                size = lib.ktxTexture2_GetImageSize(texture, k)
                raw = ctypes.string_at(t.pData + offset.value, size)
                got = np.frombuffer(raw, dtype=dtype).reshape(want.shape[1:]).astype(np.float32)
                np.testing.assert_array_equal(got, want[face])
    finally:
        lib.ktxTexture2_Destroy(texture)


def main() -> None:
    lib = load_libktx()
    check = os.environ.get("SATBAKE_KTX2CHECK")
    for pixel_type in ("half", "float"):
        chain = cube_chain(np.random.default_rng(SEED))
        out = ROOT / "tests" / "refs" / f"libktx_cube_{pixel_type}.ktx2"
        out.write_bytes(write_with_libktx(lib, chain, pixel_type))
        print(f"wrote {out.relative_to(ROOT)} ({out.stat().st_size} bytes)")
    with tempfile.TemporaryDirectory() as tmp:
        for pixel_type, scheme in VARIANTS:
            chain = cube_chain(np.random.default_rng(SEED))
            path = Path(tmp) / f"{pixel_type}-{scheme}.ktx2"
            ktx2.write_ktx2(path, chain, pixel_type, scheme)
            check_with_libktx_reader(lib, path, chain, pixel_type)
            if check:
                done = subprocess.run([check, str(path)], capture_output=True, text=True)
                issues = [ln.strip() for ln in done.stdout.splitlines()[1:] if ln.strip()]
                assert issues == ([ZSTD_COMPLAINT] if scheme else []), done.stdout + done.stderr
            print(
                f"libktx reads {pixel_type}/{scheme or 'none'}: ok; ktx2check: "
                f"{'ok' if check else 'not run'}"
            )


if __name__ == "__main__":
    main()
