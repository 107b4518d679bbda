"""DDS cube maps, checked by readers that are not satbake's.

Independent readers, run by Node.js from $SATBAKE_NODE_MODULES or tests/readers/node_modules
(a missing reader fails the test; scripts/setup.sh installs them):

* Babylon.js's own DDS importer (``@babylonjs/core/Misc/dds``: ``DDSTools.GetDDSInfo`` and
  ``UploadDDSLevels``, driven with a stand-in engine that records every face/mip upload);
* ``parse-dds`` (npm), which understands DX10 files in R32G32B32A32_FLOAT only.

OpenImageIO 3.2's DDS plugin rejects both DXGI float formats ("Unsupported DXGI format"), so it
cannot be one of them.  Tolerances as for KTX2: float32 bit for bit, half equal to the input
rounded to half.
"""

from __future__ import annotations

import base64
import struct

import numpy as np
import pytest

from satbake.formats import cube_maps as engine_formats
from satbake.formats import dds
from tests.helpers.cube_chains import SIZE, cube_chain, direction_faces, expected
from tests.helpers.readers import babylon, package_entry, run_node

_PARSE_DDS_SCRIPT = """
import { readFileSync } from "node:fs";
import { createRequire } from "node:module";
const [entry, file] = process.argv.slice(2);
const parse = createRequire(import.meta.url)(entry);
const bytes = readFileSync(file);
const buffer = bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.length);
console.log(JSON.stringify(parse(buffer)));
"""


def babylon_faces(result: dict, levels: int) -> list[np.ndarray]:
    """Babylon's uploads regrouped as levels ``[6, S, S, 4]``."""
    out = []
    for k in range(levels):
        size = max(1, SIZE >> k)
        faces = []
        for face in range(6):
            (upload,) = [u for u in result["uploads"] if u["face"] == face and u["mip"] == k]
            assert upload["type"] == "Float32Array"
            faces.append(np.frombuffer(base64.b64decode(upload["data"]), np.float32))
        out.append(np.stack(faces).reshape(6, size, size, 4))
    return out


@pytest.mark.parametrize("pixel_type", ["half", "float"])
def test_babylon_reads_info_and_every_face_and_mip(tmp_path, rng, pixel_type):
    chain = cube_chain(rng)
    path = tmp_path / "cube.dds"
    engine_formats.write_cubemap(path, chain, "dds", pixel_type)
    result = babylon(path, tmp_path)
    info = result["info"]
    assert (info["width"], info["height"], info["mipmapCount"]) == (SIZE, SIZE, 5)
    assert info["isCube"] and info["isFourCC"] and not info["isCompressed"]
    assert info["dxgiFormat"] == (10 if pixel_type == "half" else 2)
    assert info["textureType"] == (2 if pixel_type == "half" else 1)  # HALF_FLOAT / FLOAT
    assert len(result["uploads"]) == 6 * 5
    for got, level in zip(babylon_faces(result, 5), chain, strict=True):
        np.testing.assert_array_equal(got, expected(level, pixel_type))


def test_babylon_sees_the_d3d_face_order_and_orientation(tmp_path):
    """First texel of each face towards the cube corner the D3D/GL table gives (see test_ktx2)."""
    path = tmp_path / "dirs.dds"
    dds.write_dds(path, [direction_faces(SIZE)], "float")
    (level,) = babylon_faces(babylon(path, tmp_path), 1)
    first = level[:, 0, 0, :3] - 2.0
    corners = np.array([[1, 1, 1], [-1, 1, -1], [-1, 1, -1], [-1, -1, 1], [-1, 1, 1], [1, 1, -1]])
    for face, corner in enumerate(corners):
        assert np.dot(first[face], corner / np.sqrt(3.0)) > 0.99, face


@pytest.mark.parametrize("levels", [5, 3])
def test_parse_dds_reads_float_cube(tmp_path, rng, levels):
    """parse-dds lists log2(S) + 1 images per cube face whatever the mip count says (a workaround
    for cmft's partial chains); the first ``levels`` of each face are the real ones."""
    chain = cube_chain(rng, levels=levels)
    path = tmp_path / "cube.dds"
    dds.write_dds(path, chain, "float")
    entry = package_entry("parse-dds")
    result = run_node(_PARSE_DDS_SCRIPT, [str(entry), str(path)], tmp_path)
    assert result["format"] == "rgba32f" and result["cubemap"] is True
    assert result["shape"] == [SIZE, SIZE]
    images = result["images"]
    assert len(images) == 6 * 5  # face-major: each face with its (full-length) mip chain
    data = path.read_bytes()
    for n, image in enumerate(images):
        face, k = divmod(n, 5)
        if k >= levels:
            continue
        size = max(1, SIZE >> k)
        assert image["shape"] == [size, size]
        texels = np.frombuffer(data, np.float32, size * size * 4, image["offset"])
        assert image["length"] == texels.nbytes
        np.testing.assert_array_equal(
            texels.reshape(size, size, 4), expected(chain[k], "float")[face]
        )


@pytest.mark.parametrize(("pixel_type", "dxgi", "texel"), [("half", 10, 8), ("float", 2, 16)])
def test_header_fields_per_the_dds_spec(rng, pixel_type, dxgi, texel):
    data = dds.encode_dds(cube_chain(rng), pixel_type)
    assert data[:4] == b"DDS "
    size, flags, height, width, pitch, depth, mips = struct.unpack_from("<7I", data, 4)
    assert (size, height, width, pitch, depth, mips) == (124, SIZE, SIZE, SIZE * texel, 0, 5)
    assert flags == 0x1 | 0x2 | 0x4 | 0x8 | 0x1000 | 0x20000  # CAPS..PIXELFORMAT, MIPMAPCOUNT
    assert data[32:76] == bytes(44)  # dwReserved1
    pf_size, pf_flags, fourcc = struct.unpack_from("<2I4s", data, 76)
    assert (pf_size, pf_flags, fourcc) == (32, 0x4, b"DX10")
    caps, caps2, caps3, caps4 = struct.unpack_from("<4I", data, 108)
    assert caps == 0x8 | 0x1000 | 0x400000  # COMPLEX | TEXTURE | MIPMAP
    assert caps2 == 0x200 | 0x400 | 0x800 | 0x1000 | 0x2000 | 0x4000 | 0x8000  # CUBEMAP, 6 faces
    assert (caps3, caps4) == (0, 0)
    assert struct.unpack_from("<5I", data, 128) == (dxgi, 3, 0x4, 1, 0)
    texels = sum(6 * max(1, SIZE >> k) ** 2 for k in range(5))
    assert len(data) == 148 + texels * texel


def test_partial_chain_and_atomic_write(tmp_path, rng):
    path = tmp_path / "cube.dds"
    dds.write_dds(path, cube_chain(rng, levels=2), "half")
    assert struct.unpack_from("<I", path.read_bytes(), 28) == (2,)
    with pytest.raises(ValueError, match="level 1 is 4 texels"):
        dds.write_dds(path, [np.zeros((6, 16, 16, 3)), np.zeros((6, 4, 4, 3))])
    assert struct.unpack_from("<I", path.read_bytes(), 28) == (2,)  # the old file is intact
    assert [p.name for p in tmp_path.iterdir()] == ["cube.dds"]
