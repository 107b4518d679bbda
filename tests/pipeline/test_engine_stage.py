"""The bake's engine outputs (``--format exr,ktx2,dds``, ``brdf_lut``, ``preview``, manifest).

Every file is read back by a reader that is not satbake's: KTX2 by ktx-parse (three.js's
parser), DDS by Babylon.js's importer, EXR by the OpenEXR bindings, PNG by pypng, Radiance HDR
by the RGBE decoder of tests/helpers/readers.py (written from the format description).  The
writers' own byte-level tests are tests/formats/test_ktx2.py, test_dds.py and test_previews.py
and tests/prefilter/test_brdf_lut.py; these check what the bake wires in: which data lands in
which mip, the manifest entries (format and shape of every texture), and the settings.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import png
import pytest

import satbake
from satbake.formats.exr import read_exr_parts
from satbake.geometry import projections as proj
from satbake.geometry.cube import CUBE_FACE_NAMES
from satbake.manifest import read_manifest
from satbake.pipeline import engine_stage as engine_outputs
from satbake.settings import Settings
from tests.helpers import bakes
from tests.helpers.readers import babylon, ktx_parse, parsed_levels, read_rgbe

TEXTURE_ROLES = {"face", "sat", "chain", "irradiance", "cubemap", "brdf_lut", "preview"}


def _half(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float32).astype(np.float16).astype(np.float32)


def _exr_cube(folder: Path, path: str) -> np.ndarray:
    parts = read_exr_parts(folder / path)
    return np.stack([parts[name][0] for name in ("px", "nx", "py", "ny", "pz", "nz")])


def _block_average(faces: np.ndarray, factor: int) -> np.ndarray:
    """Solid-angle-weighted block means, written here from the definition (not runtime's)."""
    size = faces.shape[1]
    omega = proj.cube_texel_solid_angles(size)
    out = np.zeros((6, size // factor, size // factor, 3))
    for j in range(size // factor):
        for i in range(size // factor):
            w = omega[j * factor : (j + 1) * factor, i * factor : (i + 1) * factor]
            block = faces[:, j * factor : (j + 1) * factor, i * factor : (i + 1) * factor]
            out[:, j, i] = np.einsum("ab,fabc->fc", w, block) / w.sum()
    return out


def test_manifest_lists_every_file_with_format_and_shape():
    """Every file of the bake has an entry; every texture entry has its format and shape; the
    new roles carry their fields."""
    folder = bakes.bake("sunrise")
    manifest = read_manifest(folder)
    listed = {e["path"] for e in manifest["files"]}
    on_disk = {p.name for p in folder.iterdir() if p.name != "manifest.json"}
    assert on_disk == listed
    roles = {e["role"] for e in manifest["files"]}
    assert {"cubemap", "brdf_lut", "preview", "shader"} <= roles
    for entry in manifest["files"]:
        if entry["role"] in TEXTURE_ROLES:
            assert entry["format"] in ("exr", "ktx2", "dds", "png", "hdr"), entry
            assert all(isinstance(v, int) and v > 0 for v in entry["shape"]), entry
        if entry["role"] == "shader":
            assert entry["language"] == "glsl" and entry["path"].startswith("satbake_")
    cubes = [e for e in manifest["files"] if e["role"] == "cubemap"]
    assert {(e["content"], e["format"]) for e in cubes} == {
        ("chain", "ktx2"),
        ("chain", "dds"),
        ("irradiance", "ktx2"),
        ("irradiance", "dds"),
    }
    assert manifest["skipped"] == []


def test_ktx2_and_dds_chains_hold_the_levels_by_independent_readers(tmp_path):
    """ktx-parse and Babylon read the same full mip chain; mip k holds roughness level k (the
    EXR cube where the sizes match, its solid-angle block average where the mip is smaller),
    then averaged mips down to 1 x 1; half floats are the float32 values rounded."""
    folder = bakes.bake("sunrise")
    manifest = read_manifest(folder)
    (entry,) = [
        e
        for e in manifest["files"]
        if e["role"] == "cubemap" and e["content"] == "chain" and e["format"] == "ktx2"
    ]
    container = ktx_parse(folder / entry["path"], tmp_path)
    size = entry["shape"][1]
    assert container["vkFormat"] == 97 and container["faceCount"] == 6
    assert container["pixelWidth"] == size and container["levelCount"] == size.bit_length()
    levels = parsed_levels(container, "half")
    assert len(entry["mips"]) == len(levels)
    chains = {(e["level"], e["layout"]): e for e in manifest["files"] if e["role"] == "chain"}
    roughness = manifest["settings"]["roughness"]
    for mip, (info, data) in enumerate(zip(entry["mips"], levels, strict=True)):
        assert data.shape == (6, max(1, size >> mip), max(1, size >> mip), 4)
        np.testing.assert_array_equal(data[..., 3], 1.0)
        if info["level"] is not None:
            assert info["level"] == mip and info["roughness"] == roughness[mip]
            exr = chains[mip, "cube"]
            source = _exr_cube(folder, exr["path"])
            if exr["size"] == data.shape[1]:
                assert "as written" in info["source"]
                np.testing.assert_array_equal(data[..., :3], _half(source))
            elif exr["size"] > data.shape[1]:
                expect = _block_average(source, exr["size"] // data.shape[1])
                np.testing.assert_allclose(data[..., :3], expect, rtol=2**-10, atol=1e-7)
            else:
                assert "resampled" in info["source"]
        else:
            expect = _block_average(levels[mip - 1][..., :3], 2)
            np.testing.assert_allclose(data[..., :3], expect, rtol=2**-9, atol=1e-7)
    (dds_entry,) = [
        e
        for e in manifest["files"]
        if e["role"] == "cubemap" and e["content"] == "chain" and e["format"] == "dds"
    ]
    result = babylon(folder / dds_entry["path"], tmp_path)
    assert result["info"]["isCube"] and result["info"]["mipmapCount"] == len(levels)
    for upload in result["uploads"]:
        import base64

        k, face = upload["mip"], upload["face"]
        s = max(1, size >> k)
        got = np.frombuffer(base64.b64decode(upload["data"]), np.float32).reshape(s, s, 4)
        np.testing.assert_array_equal(got, levels[k][face])


def test_irradiance_cubemap_and_its_exr(tmp_path):
    """The irradiance cube (E / pi) in KTX2 is the EXR cube rounded to half, plus its mips."""
    folder = bakes.bake("sunrise")
    manifest = read_manifest(folder)
    (entry,) = [
        e
        for e in manifest["files"]
        if e["role"] == "cubemap" and e["content"] == "irradiance" and e["format"] == "ktx2"
    ]
    levels = parsed_levels(ktx_parse(folder / entry["path"], tmp_path), "half")
    exr = _exr_cube(folder, "irradiance_cube.exr")
    np.testing.assert_array_equal(levels[0][..., :3], _half(exr))
    assert entry["units"] == "E/pi (albedo-1 radiance)" and len(levels) == exr.shape[1].bit_length()


def test_brdf_lut_files(tmp_path):
    """brdf_lut.exr (OpenEXR: R, G float32, bit for bit) and brdf_lut.png (pypng: 16-bit)."""
    import OpenEXR

    folder = bakes.bake("sunrise")
    manifest = read_manifest(folder)
    entries = {e["format"]: e for e in manifest["files"] if e["role"] == "brdf_lut"}
    size = bakes.SETTINGS["sunrise"]["brdf_lut_size"]
    lut, _ = engine_outputs.cached_brdf_lut(
        size, bakes.SETTINGS["sunrise"]["brdf_lut_samples"], "gltf"
    )
    with OpenEXR.File(str(folder / entries["exr"]["path"]), separate_channels=True) as exr:
        channels = exr.parts[0].channels
        assert set(channels) == {"R", "G"}
        np.testing.assert_array_equal(channels["R"].pixels, lut[..., 0].astype(np.float32))
        np.testing.assert_array_equal(channels["G"].pixels, lut[..., 1].astype(np.float32))
    width, height, rows, info = png.Reader(filename=str(folder / entries["png"]["path"])).read()
    assert (width, height, info["bitdepth"], info["planes"]) == (size, size, 16, 3)
    pixels = np.array(list(rows), dtype=np.uint16).reshape(size, size, 3)
    np.testing.assert_array_equal(pixels[..., :2], np.round(np.clip(lut, 0, 1) * 65535))
    assert entries["exr"]["shape"] == [size, size, 2] and entries["png"]["shape"] == [size, size, 3]


def test_brdf_lut_is_computed_once_per_parameters(tmp_path, monkeypatch):
    """The LUT depends on nothing but (variant, size, samples): the second bake loads it."""
    monkeypatch.setenv("SATBAKE_LUT_CACHE", str(tmp_path / "cache"))
    first, cached = engine_outputs.cached_brdf_lut(8, 64, "multiscatter")
    assert not cached
    second, cached = engine_outputs.cached_brdf_lut(8, 64, "multiscatter")
    assert cached and np.array_equal(first, second)
    assert len(list((tmp_path / "cache").iterdir())) == 1


def test_previews_read_back():
    """Lat-long previews (.hdr, RGBE) of every chain level and the irradiance, and the sheet."""
    folder = bakes.bake("sunrise")
    manifest = read_manifest(folder)
    previews = [e for e in manifest["files"] if e["role"] == "preview"]
    latlongs = [e for e in previews if e["kind"] == "latlong"]
    assert len(latlongs) == len(manifest["settings"]["roughness"]) + 1
    for entry in latlongs:
        image = read_rgbe(folder / entry["path"])
        assert list(image.shape) == entry["shape"] == [128, 256, 3]
        assert np.all(np.isfinite(image)) and image.max() > 0.0
    (sheet,) = [e for e in previews if e["kind"] == "contact_sheet"]
    width, height, _, info = png.Reader(filename=str(folder / sheet["path"])).read()
    assert [height, width, info["planes"]] == sheet["shape"]


def test_formats_and_pixel_type_select_the_containers(tmp_path):
    """``--format exr`` writes no KTX2 / DDS; ``--format dds --pixel-type float`` only DDS,
    RGBA32F (DXGI 2).  EXR is always written."""
    common = {
        "face_size": 16,
        "backend": "cpu",
        "roughness": (0.0, 1.0),
        "outputs": ("chain", "irradiance"),
    }
    only_exr = satbake.bake(bakes.PROBE, tmp_path / "exr", formats=("exr",), **common)
    assert not [e for e in only_exr["files"] if e["role"] == "cubemap"]
    assert list(only_exr["settings"]["formats"]) == ["exr"]
    dds = satbake.bake(
        bakes.PROBE, tmp_path / "dds", formats=("dds",), pixel_type="float", **common
    )
    cubes = [e for e in dds["files"] if e["role"] == "cubemap"]
    assert {e["format"] for e in cubes} == {"dds"} and all(
        e["texel_format"] == "DXGI_FORMAT_R32G32B32A32_FLOAT" for e in cubes
    )
    data = (tmp_path / "dds" / cubes[0]["path"]).read_bytes()
    assert int.from_bytes(data[128:132], "little") == 2
    assert list(dds["settings"]["formats"]) == ["exr", "dds"]


def test_a_chain_longer_than_the_mip_chain_is_skipped(tmp_path):
    """More roughness levels than a cube has mips: no KTX2 / DDS chain, and the reason."""
    manifest = satbake.bake(
        bakes.PROBE,
        tmp_path / "long",
        face_size=16,
        backend="cpu",
        levels=6,
        outputs=("chain",),
        formats=("ktx2",),
    )
    assert not [e for e in manifest["files"] if e["role"] == "cubemap"]
    (skip,) = [s for s in manifest["skipped"] if s["what"].startswith("cubemap")]
    assert "mips" in skip["why"]


def test_engine_settings_are_validated_and_reach_the_cli():
    from satbake_cli import build_parser
    from satbake_cli.bake import given_settings

    from satbake.errors import SettingsError

    defaults = Settings()
    assert {"shader", "brdf_lut", "preview"} <= set(defaults.outputs)
    assert defaults.formats == ("exr", "ktx2", "dds") and defaults.pixel_type == "half"
    for bad in (
        {"formats": ("png",)},
        {"pixel_type": "int8"},
        {"shader_languages": ("wgsl",)},
        {"brdf_lut": "x"},
        {"brdf_lut_size": 0},
        {"preview_format": "jpg"},
    ):
        with pytest.raises(SettingsError):
            Settings(**bad)
    args = build_parser().parse_args(
        [
            "bake",
            "p.exr",
            "-o",
            "out",
            "--format",
            "ktx2",
            "--pixel-type",
            "float",
            "--shader-languages",
            "glsl,msl",
            "--brdf-lut-size",
            "64",
            "--preview-format",
            "exr",
        ]
    )
    given = given_settings(args)
    assert given["formats"] == ("ktx2",) and given["pixel_type"] == "float"
    assert Settings.from_mapping(given).formats == ("exr", "ktx2")
    assert given["shader_languages"] == ("glsl", "msl") and given["brdf_lut_size"] == 64


def test_face_order_of_the_cubemap_matches_gl_addressing():
    """Cube face k of every container is GL's face k (+X, -X, +Y, -Y, +Z, -Z) of the EXR."""
    folder = bakes.bake("sunrise")
    manifest = read_manifest(folder)
    parts = read_exr_parts(folder / "irradiance_cube.exr")
    assert list(parts) == ["px", "nx", "py", "ny", "pz", "nz"]
    faces = {e["face"] for e in manifest["files"] if e["path"] == "irradiance_cube.exr"}
    assert faces == set(CUBE_FACE_NAMES)


def test_the_chain_ktx2_is_streamed_while_the_chain_computes(tmp_path, monkeypatch):
    """A cube chain whose levels are the mips of level 0 (by design) goes into its KTX2 level by
    level on the bake's writer thread, the completing mips and the header after the chain: the
    file is byte-identical to writing it afterwards from the EXR levels, and no temporary file
    is left; a failing bake leaves no output at all."""
    import threading

    from satbake.formats import ktx2
    from tests.helpers.paths import EXAMPLE_PROBE

    calls: list[tuple[int, str]] = []
    original = ktx2.Ktx2Stream.write_level

    def spy(self, k, level):
        calls.append((k, threading.current_thread().name))
        return original(self, k, level)

    monkeypatch.setattr(ktx2.Ktx2Stream, "write_level", spy)
    settings = dict(
        face_size=256, outputs=("chain",), chain_layouts=("cube",), formats=("ktx2",), levels=4
    )
    satbake.bake(EXAMPLE_PROBE, tmp_path / "streamed", **settings, pixel_type="float")
    levels = read_manifest(tmp_path / "streamed")["settings"]["levels"]
    assert [k for k, who in calls if who.startswith("satbake-write")] == list(range(levels))
    assert {k for k, who in calls if not who.startswith("satbake-write")} == {4, 5, 6, 7}
    monkeypatch.setattr(engine_outputs, "open_chain_stream", lambda *args: None)
    satbake.bake(EXAMPLE_PROBE, tmp_path / "after", **settings, pixel_type="float")
    name = "chain_ggx_cube.ktx2"
    assert (tmp_path / "streamed" / name).read_bytes() == (tmp_path / "after" / name).read_bytes()
    assert not [p for p in (tmp_path / "streamed").iterdir() if p.name.startswith(".")]
    monkeypatch.undo()

    def broken(*args, **kwargs):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(engine_outputs, "_write_cubes", broken)
    with pytest.raises(RuntimeError, match="disk on fire"):
        satbake.bake(EXAMPLE_PROBE, tmp_path / "failed", **settings)
    assert not (tmp_path / "failed").exists() and not list(tmp_path.glob(".failed*"))
