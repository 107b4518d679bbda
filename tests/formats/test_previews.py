"""Previews: lat-long sampling, .hdr/.exr/.png files read back by readers other than OpenImageIO.

Readers: EXR through the OpenEXR bindings, PNG through pypng, Radiance ``.hdr`` through the
RGBE decoder of ``tests/helpers/readers.py`` (written from the format description: header,
``-Y H +X W``, adaptive RLE scanlines; value = mantissa 2^(exponent - 136)).  RGBE keeps 8
mantissa bits shared by the three channels: an encoder that truncates (Ward's ``float2rgbe``)
loses less than one unit 2^(e - 8) with 2^(e - 1) <= max(r, g, b), so the decoded value lies in
(L - 2^-7 max, L].
"""

from __future__ import annotations

import numpy as np
import OpenEXR
import png
import pytest

from satbake.errors import OutputError
from satbake.formats import previews
from satbake.geometry import projections
from tests.helpers.cube_chains import direction_faces
from tests.helpers.readers import read_rgbe


def identity(dirs: np.ndarray) -> np.ndarray:
    return np.asarray(dirs, dtype=np.float64)


def test_latlong_pixel_centres_follow_the_conventions():
    """Written out from conventions.md section 2, not through satbake.geometry.projections."""
    height = 8
    image = previews.latlong(identity, height)
    assert image.shape == (8, 16, 3) and image.dtype == np.float32
    j, i = np.meshgrid(np.arange(8), np.arange(16), indexing="ij")
    theta = np.pi * (j + 0.5) / 8
    phi = 2.0 * np.pi * ((i + 0.5) / 16 - 0.5)
    want = np.stack(
        [np.sin(theta) * np.sin(phi), np.cos(theta), -np.sin(theta) * np.cos(phi)], axis=-1
    )
    np.testing.assert_allclose(image, want, atol=1e-6)
    assert image[0, 8, 1] > 0.98  # row 0 looks up
    assert image[4, 8, 2] < -0.95 and image[4, 12, 0] > 0.95  # centre -Z, +X to its right


def test_cube_lookup_reproduces_face_texels_and_directions():
    size = 8
    faces = direction_faces(size)
    lookup = previews.cube_lookup(faces)
    i = np.arange(size) + 0.5
    x, y = np.meshgrid(i, i)
    centres = projections.cube_to_dir(np.arange(6)[:, None, None], x, y, size)
    np.testing.assert_allclose(lookup(centres), faces, atol=1e-6)  # exact at texel centres
    dirs = previews.latlong(identity, 16).reshape(-1, 3)
    angle = np.arccos(
        np.clip(
            np.sum(dirs * (lookup(dirs) - 2.0), -1) / np.linalg.norm(lookup(dirs) - 2.0, axis=-1),
            -1,
            1,
        )
    )
    assert angle.max() < 2.0 / size  # bilinear between centres, clamped at the face edges


def test_latlong_files_read_back(tmp_path, rng):
    image = np.exp(rng.uniform(-6.0, 6.0, (8, 16, 3))).astype(np.float32)
    previews.write_latlong(tmp_path / "pano.exr", image)
    with OpenEXR.File(str(tmp_path / "pano.exr"), separate_channels=True) as exr:
        channels = exr.channels()
        got = np.stack([channels[c].pixels for c in "RGB"], axis=-1)
    np.testing.assert_array_equal(got, image)
    previews.write_latlong(tmp_path / "pano.hdr", image)
    decoded = read_rgbe(tmp_path / "pano.hdr")
    biggest = image.max(axis=-1, keepdims=True).astype(np.float64)
    assert np.all(decoded <= image * (1 + 1e-7))
    assert np.all(image - decoded < 2.0**-7 * biggest)
    with pytest.raises(ValueError, match=r"\.hdr or \.exr"):
        previews.write_latlong(tmp_path / "pano.png", image)


def test_tonemap_curves():
    srgb_half = 1.055 * 0.5 ** (1 / 2.4) - 0.055
    assert previews.tonemap(np.array([1.0]), operator="reinhard")[0] == pytest.approx(srgb_half)
    assert previews.tonemap(np.array([0.5]), 1.0, "reinhard")[0] == pytest.approx(srgb_half)
    aces_one = 2.54 / 3.16  # x (2.51 x + 0.03) / (x (2.43 x + 0.59) + 0.14) at x = 1
    assert previews.tonemap(np.array([1.0]))[0] == pytest.approx(
        1.055 * aces_one ** (1 / 2.4) - 0.055
    )
    assert previews.tonemap(np.array([1e-4]))[0] == pytest.approx(
        12.92 * 1e-4 * 0.03 / 0.14, rel=1e-2
    )
    values = previews.tonemap(np.array([-1.0, 0.0, 1e-3, 0.1, 1.0, 3.0, 1e6]))
    assert values[0] == values[1] == 0.0 and values[-1] == pytest.approx(1.0, abs=1e-15)
    assert np.all(np.diff(values[1:]) > 0)  # strictly increasing until the curve saturates
    with pytest.raises(ValueError, match="tone map"):
        previews.tonemap(np.ones(3), operator="filmic")


def test_contact_sheet_layout_and_labels(rng):
    face = rng.uniform(0.0, 4.0, (16, 16, 3))
    pano = rng.uniform(0.0, 4.0, (8, 16, 3))
    sheet = previews.contact_sheet([("+X", face), (None, pano)], tile_height=32, columns=2)
    label = 18
    assert sheet.shape == (4 + 32 + label + 4, 4 + 32 + 4 + 64 + 4, 3) and sheet.dtype == np.uint8
    tile = np.round(previews.tonemap(np.repeat(np.repeat(face, 2, 0), 2, 1)) * 255)
    np.testing.assert_array_equal(sheet[4:36, 4:36], tile)
    pano_tile = np.round(previews.tonemap(np.repeat(np.repeat(pano, 4, 0), 4, 1)) * 255)
    np.testing.assert_array_equal(sheet[4:36, 40:104], pano_tile)
    assert sheet[36:54, 4:36].max() > 200  # the caption's white text
    assert sheet[36:54, 40:104].max() == 0  # an unlabelled tile's strip stays black
    bare = previews.contact_sheet([(None, face)], tile_height=16)
    assert bare.shape == (24, 24, 3)


def test_contact_sheet_of_faces_levels_and_irradiance(tmp_path, rng):
    levels = [rng.uniform(0.0, 2.0, (6, s, s, 3)) for s in (16, 8, 4)]
    tiles = [(f"level {k}", previews.cube_cross(level)) for k, level in enumerate(levels)]
    tiles.append(("irradiance", previews.latlong(previews.cube_lookup(levels[-1]), 8)))
    path = tmp_path / "sheet.png"
    previews.write_contact_sheet(path, tiles, tile_height=48, columns=2, exposure=-1.0)
    width, height, rows, info = png.Reader(filename=str(path)).read()
    assert (info["bitdepth"], info["planes"]) == (8, 3)
    pixels = np.array([list(r) for r in rows], dtype=np.uint8).reshape(height, width, 3)
    np.testing.assert_array_equal(
        pixels, previews.contact_sheet(tiles, tile_height=48, columns=2, exposure=-1.0)
    )
    cross = previews.cube_cross(levels[0])
    assert cross.shape == (48, 64, 3)
    np.testing.assert_array_equal(cross[16:32, 32:48], levels[0][0])  # +X right of +Z
    assert [p.name for p in tmp_path.iterdir()] == ["sheet.png"]


def test_write_failures_name_the_file(tmp_path):
    with pytest.raises(OutputError, match="missing"):
        previews.write_latlong(tmp_path / "missing" / "pano.exr", np.zeros((2, 4, 3)))
    with pytest.raises(ValueError, match=r"\.png"):
        previews.write_contact_sheet(tmp_path / "sheet.jpg", [(None, np.zeros((2, 2, 3)))])
    with pytest.raises(ValueError, match="at least one"):
        previews.contact_sheet([])
    assert list(tmp_path.iterdir()) == []
