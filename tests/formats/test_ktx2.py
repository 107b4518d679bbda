"""KTX2 cube maps, checked by readers that are not satbake's.

Independent readers (a test whose reader is missing fails; scripts/setup.sh installs them, and
docs/engine-formats.md says what each one is):

* ``ktx-parse`` (npm; the parser three.js's KTX2Loader and glTF-Transform use) with ``zstddec``
  (npm; the Zstandard decoder three.js ships), run by Node.js from $SATBAKE_NODE_MODULES or the
  checkout's node_modules;
* Khronos libktx (KTX-Software 4.0.0) as a reference writer: files it wrote are committed in
  ``tests/refs`` and compared byte for byte; ``tests/refs/make_libktx_refs.py`` (run by hand
  where libktx is built) regenerates them and checks our files with libktx's reader and
  ``ktx2check``.

Tolerances: float32 data must come back bit for bit; half data must equal the input rounded to
half (IEEE round to nearest), which is within a relative 2^-11 of the input for normal values.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from satbake.errors import OutputError, SettingsError
from satbake.formats import cube_maps as engine_formats
from satbake.formats import cube_texels, ktx2
from tests.helpers.cube_chains import SIZE, VARIANTS, cube_chain, direction_faces, expected
from tests.helpers.paths import ROOT
from tests.helpers.readers import ktx_parse, parsed_levels


@pytest.mark.parametrize(("pixel_type", "scheme"), VARIANTS)
def test_ktx_parse_reads_header_dfd_and_metadata(tmp_path, rng, pixel_type, scheme):
    path = tmp_path / "cube.ktx2"
    ktx2.write_ktx2(path, cube_chain(rng), pixel_type, scheme)
    c = ktx_parse(path, tmp_path)
    type_size = 2 if pixel_type == "half" else 4
    assert c["vkFormat"] == (97 if pixel_type == "half" else 109)
    assert c["typeSize"] == type_size
    assert (c["pixelWidth"], c["pixelHeight"], c["pixelDepth"]) == (SIZE, SIZE, 0)
    assert (c["layerCount"], c["faceCount"], c["levelCount"]) == (0, 6, 5)
    assert c["supercompressionScheme"] == (2 if scheme == "zstd" else 0)
    (block,) = c["dataFormatDescriptor"]
    assert (block["vendorId"], block["descriptorType"], block["versionNumber"]) == (0, 0, 2)
    assert (block["colorModel"], block["colorPrimaries"], block["transferFunction"]) == (1, 1, 1)
    assert block["flags"] == 0
    assert block["texelBlockDimension"] == [0, 0, 0, 0]
    assert block["bytesPlane"] == [4 * type_size, 0, 0, 0, 0, 0, 0, 0]
    samples = block["samples"]
    assert [s["channelType"] & 0x0F for s in samples] == [0, 1, 2, 15]  # R, G, B, A
    assert all(s["channelType"] & 0xF0 == 0xC0 for s in samples)  # float | signed
    assert [s["bitOffset"] for s in samples] == [0, 8 * type_size, 16 * type_size, 24 * type_size]
    assert all(s["bitLength"] == 8 * type_size - 1 for s in samples)
    as_u32 = [(s["sampleLower"] & 0xFFFFFFFF, s["sampleUpper"] & 0xFFFFFFFF) for s in samples]
    assert as_u32 == [(0xBF800000, 0x3F800000)] * 4  # -1.0f, 1.0f
    assert c["keyValue"]["KTXorientation"] == "rd"  # ktx-parse drops the NUL
    assert c["keyValue"]["KTXwriter"].startswith("satbake ")
    assert ("KTXwriterScParams" in c["keyValue"]) == (scheme == "zstd")
    sizes = [max(1, SIZE >> k) for k in range(5)]
    assert [lv["uncompressedByteLength"] for lv in c["levels"]] == [
        6 * s * s * 4 * type_size for s in sizes
    ]


@pytest.mark.parametrize(("pixel_type", "scheme"), VARIANTS)
def test_ktx_parse_round_trips_values(tmp_path, rng, pixel_type, scheme):
    chain = cube_chain(rng)
    path = tmp_path / "cube.ktx2"
    engine_formats.write_cubemap(path, chain, "ktx2", pixel_type, scheme)
    levels = parsed_levels(ktx_parse(path, tmp_path), pixel_type)
    assert len(levels) == len(chain)
    for got, level in zip(levels, chain, strict=True):
        np.testing.assert_array_equal(got, expected(level, pixel_type))
        if pixel_type == "half":
            np.testing.assert_allclose(got[..., :3], level, rtol=2.0**-11, atol=0)


def test_face_order_and_orientation_follow_the_cube_map_table(tmp_path):
    """+X..-Z faces, row 0 at t = 0: checked against the GL/Vulkan table, not our projections.

    Face +X has sc = -z, tc = -y, so its first texel (s, t near 0) looks towards (+1, +1, +1);
    +Y (sc = +x, tc = +z) looks towards (-1, +1, -1); -Z (sc = -x, tc = -y) towards (+1, +1, -1).
    """
    path = tmp_path / "dirs.ktx2"
    ktx2.write_ktx2(path, [direction_faces(SIZE)], "float")
    (level,) = parsed_levels(ktx_parse(path, tmp_path), "float")
    first = level[:, 0, 0, :3] - 2.0
    corners = np.array([[1, 1, 1], [-1, 1, -1], [-1, 1, -1], [-1, -1, 1], [-1, 1, 1], [1, 1, -1]])
    for face, corner in enumerate(corners):
        assert np.dot(first[face], corner / np.sqrt(3.0)) > 0.99, face
    last_column = level[0, 0, -1, :3] - 2.0  # +X, s near 1: sc = -z = +1 -> z < 0
    assert last_column[2] < -0.9 * abs(last_column[0]) < 0


def test_level_index_alignment_and_order(tmp_path, rng):
    """Spec rules read straight from the bytes: smallest level first, lcm(texel, 4) alignment."""
    for pixel_type, scheme, alignment in (
        ("half", None, 8),
        ("float", None, 16),
        ("half", "zstd", 1),
    ):
        data = ktx2.encode_ktx2(cube_chain(rng), pixel_type, scheme)
        assert data[:12] == b"\xabKTX 20\xbb\r\n\x1a\n"
        index = [struct.unpack_from("<3Q", data, 80 + 24 * k) for k in range(5)]
        offsets = [entry[0] for entry in index]
        assert offsets == sorted(offsets, reverse=True)  # level 0 last in the file
        assert all(offset % alignment == 0 for offset in offsets)
        dfd_offset, dfd_length, kvd_offset, kvd_length = struct.unpack_from("<4I", data, 48)
        assert dfd_offset == 80 + 24 * 5 and kvd_offset == dfd_offset + dfd_length
        first = kvd_offset + kvd_length
        assert offsets[-1] == first + (-first % alignment)
        for k in range(4):  # each level ends where the next larger one starts (after padding)
            end = offsets[k + 1] + index[k + 1][1]
            assert offsets[k] == end + (-end % alignment)
        assert offsets[0] + index[0][1] == len(data)
        assert struct.unpack_from("<2Q", data, 64) == (0, 0)  # no supercompression global data


# --- Khronos libktx, through committed reference files ----------------------------------------


@pytest.mark.parametrize("pixel_type", ["half", "float"])
def test_bytes_equal_the_files_khronos_libktx_wrote(rng, monkeypatch, pixel_type):
    """libktx's own writer, given the same images and key/values, wrote these exact bytes.

    ``tests/refs/libktx_cube_<type>.ktx2`` were written by Khronos libktx (KTX-Software 4.0.0)
    from ``cube_chain`` with this test's seed; ``tests/refs/make_libktx_refs.py`` regenerates them
    and also checks our files with libktx's reader and ``ktx2check``.  libktx appends
    `` / libktx <version>`` to KTXwriter; satbake's string is made to match for the comparison.
    """
    theirs = (ROOT / "tests" / "refs" / f"libktx_cube_{pixel_type}.ktx2").read_bytes()
    writer = theirs[theirs.index(b"KTXwriter\0") + 10 :].split(b"\0")[0].decode()
    assert writer.startswith("satbake X / libktx ")
    monkeypatch.setattr(ktx2, "__version__", writer.removeprefix("satbake "))
    assert ktx2.encode_ktx2(cube_chain(rng), pixel_type) == theirs


# --- writer behaviour (no external reader needed) ------------------------------------------------


def test_own_reader_round_trips(tmp_path, rng):
    chain = cube_chain(rng, levels=3)  # a partial chain: 16, 8, 4
    path = tmp_path / "cube.ktx2"
    ktx2.write_ktx2(path, chain, "half", "zstd")
    read = ktx2.read_ktx2(path)
    assert (read.size, read.face_count, read.supercompression) == (SIZE, 6, 2)
    assert read.key_values["KTXorientation"] == b"rd\0"
    for got, level in zip(read.levels, chain, strict=True):
        np.testing.assert_array_equal(got, expected(level, "half"))


def test_half_clamps_instead_of_overflowing(tmp_path):
    level = np.full((6, 1, 1, 3), 1e6, dtype=np.float32)
    level[0, 0, 0] = (-1e9, 65504.0, 0.5)
    read = ktx2.read_ktx2(_written(tmp_path, [level], "half"))
    np.testing.assert_array_equal(read.levels[0][0, 0, 0], [-65504.0, 65504.0, 0.5, 1.0])
    assert np.all(read.levels[0][1:, ..., :3] == 65504.0)


def _written(tmp_path: Path, levels: list, pixel_type: str) -> Path:
    path = tmp_path / "out.ktx2"
    ktx2.write_ktx2(path, levels, pixel_type)
    return path


@pytest.mark.parametrize(
    ("sizes", "message"),
    [
        ([16, 4], "level 1 is 4 texels a side"),
        ([16, 8, 4, 2, 1, 1], "6 levels given"),
        ([], "at least one level"),
    ],
)
def test_bad_chains_are_rejected(tmp_path, sizes, message):
    levels = [np.zeros((6, s, s, 3), np.float32) for s in sizes]
    with pytest.raises(ValueError, match=message):
        engine_formats.write_cubemap(tmp_path / "bad.ktx2", levels)
    assert list(tmp_path.iterdir()) == []


def test_non_power_of_two_chain_rounds_down(tmp_path):
    levels = [np.zeros((6, s, s, 3), np.float32) for s in (12, 6, 3, 1)]
    read = ktx2.read_ktx2(_written(tmp_path, levels, "float"))
    assert [lv.shape[1] for lv in read.levels] == [12, 6, 3, 1]
    with pytest.raises(ValueError, match="level 2 is 5 texels a side"):
        cube_texels.check_cube_levels([np.zeros((6, s, s, 3)) for s in (10, 5, 5)])


@pytest.mark.parametrize("pixel_type", ["half", "float"])
def test_rgba_texels_check_every_value_and_keep_them(pixel_type):
    """One NaN or infinity anywhere is refused; the largest finite float32 everywhere is not (its
    float64 sum cannot overflow); texels are the input (clamped to +-65504 for half), alpha 1."""
    rng = np.random.default_rng(5)
    level = rng.normal(0.0, 1e5, (6, 8, 8, 3)).astype(np.float32)
    rgba = cube_texels.rgba_texels(level, pixel_type)
    expect = np.clip(level, -65504.0, 65504.0) if pixel_type == "half" else level
    assert rgba.dtype == np.dtype("<f2" if pixel_type == "half" else "<f4")
    assert np.array_equal(rgba[..., :3], expect.astype(rgba.dtype)) and np.all(rgba[..., 3] == 1)
    huge = np.full((6, 8, 8, 3), np.finfo(np.float32).max, np.float32)
    cube_texels.rgba_texels(huge, pixel_type)
    for bad in (np.nan, np.inf, -np.inf):
        for index in ((0, 0, 0, 0), (5, 7, 7, 2), (3, 2, 6, 1)):
            broken = level.copy()
            broken[index] = bad
            with pytest.raises(ValueError, match="finite"):
                cube_texels.rgba_texels(broken, pixel_type)


def test_bad_arrays_and_options(tmp_path):
    good = [np.zeros((6, 4, 4, 3), np.float32)]
    with pytest.raises(ValueError, match=r"expected an array \[6, S, S, 3\]"):
        ktx2.write_ktx2(tmp_path / "a.ktx2", [np.zeros((6, 4, 4, 4))])
    with pytest.raises(ValueError, match="finite"):
        ktx2.write_ktx2(tmp_path / "a.ktx2", [np.full((6, 4, 4, 3), np.nan)])
    with pytest.raises(SettingsError, match="pixel type"):
        engine_formats.write_cubemap(tmp_path / "a.ktx2", good, pixel_type="double")
    with pytest.raises(SettingsError, match="cube map format"):
        engine_formats.write_cubemap(tmp_path / "a.exr", good, format="exr")
    with pytest.raises(SettingsError, match="supercompression"):
        engine_formats.write_cubemap(tmp_path / "a.ktx2", good, supercompression="lz4")
    with pytest.raises(SettingsError, match="DDS files are not compressed"):
        engine_formats.write_cubemap(tmp_path / "a.dds", good, "dds", supercompression="zstd")


def test_zstd_without_zstandard_is_a_settings_error(tmp_path, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_zstandard(name, *args, **kwargs):
        if name == "zstandard":
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_zstandard)
    with pytest.raises(SettingsError, match="pip install zstandard"):
        ktx2.write_ktx2(tmp_path / "a.ktx2", [np.zeros((6, 2, 2, 3))], supercompression="zstd")


def test_writes_are_atomic(tmp_path, rng):
    path = tmp_path / "cube.ktx2"
    path.write_bytes(b"previous")
    with pytest.raises(ValueError):
        ktx2.write_ktx2(path, [np.zeros((6, 3, 2, 3))])
    assert path.read_bytes() == b"previous"  # a failed write leaves the old file
    ktx2.write_ktx2(path, cube_chain(rng, levels=1))
    assert path.read_bytes()[:12] == ktx2.IDENTIFIER
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cube.ktx2"]
    with pytest.raises(OutputError, match="missing"):
        ktx2.write_ktx2(tmp_path / "missing" / "cube.ktx2", cube_chain(rng, levels=1))


@pytest.mark.parametrize("pixel_type", ["half", "float"])
def test_a_streamed_cube_map_is_byte_identical_in_any_level_order(tmp_path, pixel_type):
    """Ktx2Stream writes each level at its final offset as it comes, the header last: the file
    is encode_ktx2's, byte for byte, whatever the order; nothing is visible before close."""
    rng = np.random.default_rng(3)
    levels = [rng.normal(0, 100, (6, s, s, 3)).astype(np.float32) for s in (16, 8, 4, 2, 1)]
    path = tmp_path / "c.ktx2"
    stream = ktx2.Ktx2Stream(path, [16, 8, 4, 2, 1], pixel_type)
    for k in (2, 0, 4, 1, 3):
        stream.write_level(k, levels[k])
        assert not path.exists()
    stream.close()
    assert path.read_bytes() == ktx2.encode_ktx2(levels, pixel_type)
    assert [p.name for p in tmp_path.iterdir()] == ["c.ktx2"]


def test_a_stream_missing_a_level_or_aborted_leaves_nothing(tmp_path):
    path = tmp_path / "c.ktx2"
    stream = ktx2.Ktx2Stream(path, [4, 2, 1], "float")
    stream.write_level(0, np.zeros((6, 4, 4, 3), np.float32))
    with pytest.raises(ValueError, match=r"level 1: expected \[6, 2, 2, 3\]"):
        stream.write_level(1, np.zeros((6, 4, 4, 3), np.float32))
    with pytest.raises(ValueError, match=r"levels \[1, 2\] were never written"):
        stream.close()
    assert not list(tmp_path.iterdir())
    other = ktx2.Ktx2Stream(path, [4, 2, 1], "float")
    other.write_level(0, np.zeros((6, 4, 4, 3), np.float32))
    other.abort()
    assert not list(tmp_path.iterdir())
    with pytest.raises(ValueError, match="level 1 is 3 texels"):
        ktx2.Ktx2Stream(path, [4, 3], "float")
