"""Probe reading: formats, layouts, conventions, colour, value policies and every bad input."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from satbake.errors import ProbeError, SettingsError
from satbake.geometry import projections as proj
from satbake.source import probe as probe_module
from satbake.source.probe import PROJECTIONS, inspect_probe, load_probe
from tests.helpers.paths import SHARED_PROBES
from tests.helpers.probes import (
    cube_faces,
    equirect_image,
    in_memory_probe,
    lobe,
    one_plus_x2,
    pixels_for,
    random_dirs,
    smooth,
    write_image,
    write_multipart,
    write_probe,
)

FLOAT32_STORAGE = 1e-6  # relative: float32 texels (2^-24) plus float64 interpolation arithmetic
SIZES = {"equirect": 64, "cross-h": 12, "cross-v": 12, "strip-h": 12, "strip-v": 12, "faces": 12}
SIZES |= {"angular": 48, "mirrorball": 48}
AUTO = {"equirect", "cross-h", "cross-v", "strip-h", "strip-v", "faces"}  # detected from the file


@pytest.fixture(autouse=True)
def _quiet_colour_assumption(caplog):
    """load_probe warns when it assumes a colour space; most synthetic files carry none."""
    caplog.set_level("ERROR", logger="satbake.source.probe")


def _load(path: Path | str, projection: str, **options) -> probe_module.Probe:
    return load_probe(path, "auto" if projection in AUTO else projection, **options)


# --- bilinear error bound ------------------------------------------------------------------------


def _maps(projection: str, size: int):
    """(dir -> (face, x, y), (face, x, y) -> dir) on the grid the probe interpolates."""
    if projection == "equirect":
        w, h = size, size // 2
        return (lambda d: (None, *proj.dir_to_equirect(d, w, h))), (
            lambda f, x, y: proj.equirect_to_dir(x, y, w, h)
        )
    if projection in ("angular", "mirrorball"):
        to_xy, to_dir = getattr(proj, f"dir_to_{projection}"), getattr(proj, f"{projection}_to_dir")
        return (lambda d: (None, *to_xy(d, size))), (lambda f, x, y: to_dir(x, y, size))
    return (lambda d: proj.dir_to_cube(d, size)), (lambda f, x, y: proj.cube_to_dir(f, x, y, size))


def bilinear_tolerance(f, projection: str, size: int, dirs: np.ndarray):
    """Per-direction tolerance of a bilinear lookup of ``f`` sampled at texel centres, and a mask
    of the directions where that bound applies.

    Bilinear interpolation on a cell of unit spacing errs by at most (max|g_xx| + max|g_yy|) / 8,
    g = f(dir(x, y)) in pixel coordinates; the second derivatives are the second differences at
    the cell's four texel centres.  Factor 2: the maximum over the cell is estimated at its
    corners, and cube padding texels carry their own interpolation error of the same size.
    Where the bound cannot apply: equirect cells clamped at the poles, disc cells whose stencil
    leaves the disc (excluded); cube corners, where three faces meet and the fourth texel of the
    cell is the mean of the other three (first order: half the largest step in the cell).
    """
    to_xy, to_dir = _maps(projection, size)
    face, x, y = to_xy(dirs)
    x0, y0 = np.floor(x - 0.5) + 0.5, np.floor(y - 0.5) + 0.5
    second, step = 0.0, 0.0
    corner_value = f(to_dir(face, x0, y0))
    for cx in (x0, x0 + 1):
        for cy in (y0, y0 + 1):

            def g(dx, dy, cx=cx, cy=cy):
                return f(to_dir(face, cx + dx, cy + dy))

            centre = g(0, 0)
            gxx = np.abs(g(1, 0) - 2 * centre + g(-1, 0))
            gyy = np.abs(g(0, 1) - 2 * centre + g(0, -1))
            second = np.maximum(second, ((gxx + gyy) / 8).max(-1))
            step = np.maximum(step, np.abs(centre - corner_value).max(-1))
    tol = 2.0 * second + FLOAT32_STORAGE * np.abs(f(dirs)).max(-1)
    valid = np.ones(len(dirs), dtype=bool)
    if projection == "equirect":
        valid = (y > 1.5) & (y < size // 2 - 1.5)
    elif projection in ("angular", "mirrorball"):
        valid = np.hypot(2 * x / size - 1, 2 * y / size - 1) < 1 - 3 * 2.0 / size
    else:
        near_x, near_y = np.minimum(x, size - x) < 1, np.minimum(y, size - y) < 1
        tol = np.where(near_x & near_y, tol + 0.5 * step, tol)
    return tol, valid


# --- layouts and conventions through files -------------------------------------------------------


@pytest.mark.parametrize("projection", PROJECTIONS)
def test_analytic_probe_reads_back(tmp_path, rng, projection):
    """An image made from f(direction) at every texel centre looks up f anywhere, within the
    bilinear bound: catches a wrong axis, face, tile, rotation or half-texel offset."""
    size = SIZES[projection]
    path = write_probe(tmp_path, smooth, projection, size)
    probe = _load(path, projection)
    assert probe.projection == projection
    dirs = random_dirs(rng, 4000)
    tol, valid = bilinear_tolerance(smooth, projection, size, dirs)
    err = np.abs(probe.lookup(dirs) - smooth(dirs)).max(-1)
    worst = np.argmax(np.where(valid, err / tol, 0))
    assert (err <= tol)[valid].all(), f"error {err[worst]:.3g} > bound {tol[worst]:.3g}"
    assert valid.mean() > 0.7  # the mirror ball spends 23 % of its area on the last 3 texels
    assert np.isfinite(probe.lookup(dirs[~valid])).all()


@pytest.mark.parametrize("layout", ["cross-h", "cross-v"])
def test_equirect_to_cross_and_back(tmp_path, rng, layout):
    """An equirect probe resampled into a cross file reads back as the same environment.

    Bilinear weights are a convex combination (padding included), so the first resampling's
    largest error e1 carries through unchanged and adds to the cube's own bilinear bound."""
    equirect = in_memory_probe(pixels_for(smooth, "equirect", 256), "equirect")
    size = 24
    x, y = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5)
    texel_dirs = proj.cube_to_dir(np.arange(6)[:, None, None], x, y, size)
    faces = equirect.lookup(texel_dirs)
    e1 = np.abs(faces - smooth(texel_dirs)).max()
    assert e1 < 1e-2
    image = proj.faces_to_layout(faces.astype(np.float32), layout)
    cross = load_probe(write_image(tmp_path / "cross.exr", image))
    assert cross.projection == layout
    dirs = random_dirs(rng, 4000)
    tol, _ = bilinear_tolerance(smooth, "faces", size, dirs)
    err = np.abs(cross.lookup(dirs) - smooth(dirs)).max(-1)
    assert (err <= tol + e1).all(), f"max error {err.max():.3g}"


@pytest.mark.parametrize("projection", ["cross-h", "cross-v", "strip-h", "strip-v", "faces"])
def test_cube_pixels_are_gl_faces(tmp_path, projection):
    """Every cube layout yields the same [6, S, S, 3] GL faces (equirect -> cross -> faces)."""
    path = write_probe(tmp_path, smooth, projection, 8)
    pixels = _load(path, projection).pixels
    assert pixels.shape == (6, 8, 8, 3) and pixels.flags.c_contiguous
    assert np.array_equal(pixels, cube_faces(smooth, 8))


@pytest.mark.parametrize(
    ("axis", "pixel"),
    [((1, 0, 0), (48, 16)), ((-1, 0, 0), (16, 16)), ((0, 0, -1), (32, 16)), ((0, 0, 1), (0, 16))],
)
def test_equirect_bright_direction(tmp_path, axis, pixel):
    """conventions.md section 2 by hand: +X is at u = 3/4, -X at 1/4, -Z at the centre, +Z at the
    seam.  A probe bright there (and only there) is bright towards that axis, dark opposite."""
    image = np.full((32, 64, 3), 0.01, dtype=np.float32)
    x, y = pixel
    image[y - 1 : y + 1, [(x - 1) % 64, x % 64]] = 100.0
    probe = load_probe(write_image(tmp_path / "bright.exr", image))
    axis_dir = np.array(axis, dtype=np.float64)
    assert probe.lookup(axis_dir)[0] == pytest.approx(100.0)
    assert probe.lookup(-axis_dir)[0] == pytest.approx(0.01)


@pytest.mark.parametrize("axis", [(0, 1, 0), (0, -1, 0), (1, 0, 0), (0, 0, -1)])
def test_equirect_lobe_direction(tmp_path, axis):
    """A lobe around each axis (poles included) is brightest towards it and dark opposite."""
    probe = load_probe(write_image(tmp_path / "lobe.exr", equirect_image(lobe(axis), 64)))
    a = np.array(axis, dtype=np.float64)
    assert probe.lookup(a)[0] > 0.9 and probe.lookup(-a)[0] == pytest.approx(0.01)


@pytest.mark.parametrize(
    ("rotate", "flip_x", "bright"),
    [
        (90.0, False, (0, 0, -1)),
        (-90.0, False, (0, 0, 1)),
        (0.0, True, (-1, 0, 0)),
        (90.0, True, (0, 0, 1)),
    ],
)
def test_rotate_and_flip(tmp_path, rotate, flip_x, bright):
    """rotate turns the environment about +Y by the right-hand rule (counter-clockwise from
    above: +X goes to -Z for +90); flip_x mirrors x first.  The source is bright towards +X."""
    path = write_image(tmp_path / "x.exr", equirect_image(lobe((1, 0, 0), 32.0), 128))
    probe = load_probe(path, rotate=rotate, flip_x=flip_x)
    assert probe.rotate_deg == rotate and probe.flip_x == flip_x
    b = np.array(bright, dtype=np.float64)
    assert probe.lookup(b)[0] > 0.9 and probe.lookup(-b)[0] == pytest.approx(0.01, abs=1e-3)
    np.testing.assert_allclose(probe.mean_radiance(), load_probe(path).mean_radiance(), rtol=1e-12)


def test_lookup_keeps_shape_and_chunks(monkeypatch, rng):
    """Any leading shape; results independent of the chunking that bounds memory."""
    probe = in_memory_probe(pixels_for(smooth, "equirect", 32), "equirect", rotate=10.0)
    dirs = random_dirs(rng, 1000).reshape(10, 25, 4, 3)
    whole = probe.lookup(dirs)
    monkeypatch.setattr(probe_module, "_CHUNK", 7)
    assert whole.shape == (10, 25, 4, 3) and whole.dtype == np.float64
    assert np.array_equal(probe.lookup(dirs), whole)


def test_exr_cube_envmap(tmp_path):
    """EXR envmap = cube (OIIO textureformat "CubeFace Environment") is OpenEXR's own strip,
    whose +X tile shows corner (+1, +1, -1) top-left (ImfEnvmap.h), i.e. GL face +X top-right."""
    image = np.zeros((48, 8, 3), dtype=np.float32)
    image[0, 0] = 50.0  # top-left texel of the +X tile
    path = write_image(tmp_path / "cube.exr", image, textureformat="CubeFace Environment")
    probe = load_probe(path)
    assert probe.projection == "strip-v"
    texel_dir = proj.cube_to_dir(0, 7.5, 0.5, 8)
    assert np.array_equal(np.sign(texel_dir), [1, 1, -1])
    assert probe.lookup(texel_dir)[0] == pytest.approx(50.0)


def test_latlong_envmap_overrides_aspect(tmp_path):
    image = np.ones((16, 16, 3), dtype=np.float32)
    path = write_image(tmp_path / "square.exr", image, textureformat="LatLong Environment")
    assert load_probe(path).projection == "equirect"


def test_face_files_as_sequence_and_pattern(tmp_path):
    pattern = write_probe(tmp_path, smooth, "faces", 8)
    files = [Path(str(pattern).replace("{face}", t)) for t in proj.FACE_TOKENS]
    by_pattern, by_list = load_probe(pattern), load_probe(files)
    assert by_pattern.path == pattern and by_list.path == files[0]
    assert np.array_equal(by_pattern.pixels, by_list.pixels)
    digest = hashlib.sha256(b"".join(f.read_bytes() for f in files)).hexdigest()
    assert by_pattern.sha256 == by_list.sha256 == digest
    info = inspect_probe(pattern)
    assert info["projection"] == "faces" and [f["path"] for f in info["files"]] == list(
        map(str, files)
    )
    with pytest.raises(SettingsError, match="six files"):
        load_probe(files[:5])
    with pytest.raises(SettingsError, match="faces"):
        load_probe(pattern, "equirect")


# --- mean radiance -------------------------------------------------------------------------------


@pytest.mark.parametrize("projection", PROJECTIONS)
def test_mean_radiance_of_constant(projection):
    """Weights normalised by their own sum: a white furnace returns exactly its value."""
    pixels = np.full_like(pixels_for(smooth, projection, SIZES[projection]), 0.75)
    mean = in_memory_probe(pixels, projection).mean_radiance()
    assert mean.dtype == np.float64 and np.abs(mean - 0.75).max() < 1e-9


@pytest.mark.parametrize("projection", PROJECTIONS)
def test_mean_radiance_of_one_plus_x2(projection):
    """f = 1 + x^2 has spherical mean 4/3.  Midpoint rule with exact texel solid angles errs by
    about h^2 max|f''| / 24 per unit solid angle, h the texel angle, |f''| <= 4 for x^2: the
    tolerance h^2 / 2 is that bound with a wide margin (measured errors are ~100x smaller)."""
    size = SIZES[projection]
    probe = in_memory_probe(pixels_for(one_plus_x2, projection, size), projection)
    assert np.abs(probe.mean_radiance() - 4.0 / 3.0).max() < probe.texel_angle**2 / 2


@pytest.mark.parametrize("projection", ["equirect", "faces", "angular", "mirrorball"])
def test_texel_solid_angles_cover_the_sphere(projection):
    """Guards the Jacobians themselves: the per-texel solid angles add up to 4 pi."""
    pixels = pixels_for(smooth, projection, SIZES[projection])
    weights = probe_module._solid_angles(projection, pixels.shape)
    total = weights.sum() * (6 if projection == "faces" else 1)
    exact = projection in ("equirect", "faces")  # closed forms; the discs use quadrature
    assert total == pytest.approx(4 * math.pi, rel=1e-12 if exact else 1e-4)


def test_texel_angle():
    assert in_memory_probe(np.zeros((32, 64, 3)), "equirect").texel_angle == pytest.approx(
        math.pi / 32
    )
    assert in_memory_probe(np.zeros((6, 8, 8, 3)), "faces").texel_angle == pytest.approx(
        math.pi / 16
    )
    assert in_memory_probe(np.zeros((40, 40, 3)), "angular").texel_angle == pytest.approx(
        math.pi / 20
    )


# --- formats -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("suffix", "pixel_type", "compression", "format_name", "atol"),
    [
        (".exr", "float", "zip", "openexr", 0.0),
        (".exr", "float", "piz", "openexr", 0.0),
        (".exr", "half", "zip", "openexr", 2.5 / 2048),  # half: 11-bit significand, values < 2.5
        (".exr", "half", "piz", "openexr", 2.5 / 2048),
        (".exr", "half", "dwab", "openexr", 0.05),  # lossy DCT codec
        (".exr", "float", "dwab", "openexr", 0.05),
        (".hdr", "float", None, "hdr", 2.5 / 128),  # RGBE: 8-bit significands, shared exponent
        (".tif", "float", "zip", "tiff", 0.0),
        (".pfm", "float", None, "pnm", 0.0),
    ],
)
def test_formats(tmp_path, suffix, pixel_type, compression, format_name, atol):
    image = equirect_image(smooth, 64)  # values in [0.5, 2.5]
    attributes = {"compression": compression} if compression else {}
    path = write_image(tmp_path / f"probe{suffix}", image, pixel_type, **attributes)
    probe = load_probe(path)
    assert probe.file_format == format_name and probe.projection == "equirect"
    assert probe.pixels.dtype == np.float32 and probe.pixels.flags.c_contiguous
    np.testing.assert_allclose(probe.pixels, image, rtol=0, atol=atol)


def test_pfm_rows_are_bottom_to_top(tmp_path):
    """PFM stores the bottom row first (Debevec's PFM page); OIIO 3 flips only when asked."""
    image = np.zeros((4, 8, 3), dtype=np.float32)  # the minimum equirect size (8x4)
    image[0] = 7.0  # the top row
    path = tmp_path / "manual.pfm"
    path.write_bytes(b"PF\n8 4\n-1.0\n" + image[::-1].astype("<f4").tobytes())
    assert np.array_equal(load_probe(path, "equirect").pixels, image)


def test_rgba_and_grey(tmp_path):
    image = equirect_image(smooth, 32)
    rgba = np.concatenate([image, np.full((*image.shape[:2], 1), 0.5, np.float32)], -1)
    assert np.array_equal(load_probe(write_image(tmp_path / "rgba.exr", rgba)).pixels, image)
    grey = image[..., :1].copy()
    loaded = load_probe(write_image(tmp_path / "grey.exr", grey)).pixels
    assert np.array_equal(loaded, np.repeat(grey, 3, axis=-1))


def test_multipart_layers(tmp_path):
    """The first part with R, G, B by default; a part by name; a channel prefix."""
    h, w = 16, 32
    parts = [
        ("depth", ("Z",), np.full((h, w, 1), 9, np.float32)),
        ("beauty", ("R", "G", "B", "A"), np.full((h, w, 4), 1, np.float32)),
        (
            "aovs",
            ("diffuse.R", "diffuse.G", "diffuse.B", "spec.R", "spec.G", "spec.B"),
            np.concatenate(
                [np.full((h, w, 3), 2, np.float32), np.full((h, w, 3), 3, np.float32)], -1
            ),
        ),
    ]
    path = write_multipart(tmp_path / "parts.exr", parts)
    assert load_probe(path).pixels[0, 0, 0] == 1
    assert load_probe(path, layer="beauty").pixels[0, 0, 0] == 1
    assert load_probe(path, layer="diffuse").pixels[0, 0, 0] == 2
    assert load_probe(path, layer="spec").pixels[0, 0, 0] == 3
    with pytest.raises(ProbeError, match=r"no part or layer 'nope'.*beauty.*diffuse"):
        load_probe(path, layer="nope")
    info = inspect_probe(path)
    assert [p["name"] for p in info["subimages"]] == ["depth", "beauty", "aovs"]


# --- colour --------------------------------------------------------------------------------------

ACESCG_TO_REC709 = np.array(  # AP1 -> Rec.709 primaries, Bradford D60 -> D65 (published values)
    [
        [1.70505099, -0.62179212, -0.08325887],
        [-0.13025642, 1.14080474, -0.01054832],
        [-0.02400336, -0.12896898, 1.15297233],
    ]
)
AP1 = (0.713, 0.293, 0.165, 0.830, 0.128, 0.044, 0.32168, 0.33767)


def test_acescg_chromaticities_convert(tmp_path):
    colour = np.array([0.2, 0.5, 0.8])
    image = np.broadcast_to(colour.astype(np.float32), (8, 16, 3))
    path = write_image(tmp_path / "acescg.exr", image, chromaticities=AP1)
    probe = load_probe(path, keep_negative=True)
    assert probe.source_colorspace == "ACEScg" and probe.working_space == "Linear Rec.709 (sRGB)"
    np.testing.assert_allclose(probe.pixels[3, 5], ACESCG_TO_REC709 @ colour, atol=1e-5)
    assert probe.report.negative_count == 8 * 16  # red goes negative: out of the Rec.709 gamut
    assert load_probe(path).pixels.min() == 0.0  # clamped by default


def test_input_colorspace_overrides_and_working_space(tmp_path):
    colour = np.array([0.2, 0.5, 0.8])
    path = write_image(
        tmp_path / "plain.exr", np.broadcast_to(colour.astype(np.float32), (8, 16, 3))
    )
    assert load_probe(path).source_colorspace == "Linear Rec.709 (sRGB)"
    probe = load_probe(path, input_colorspace="lin_ap1", keep_negative=True)  # an alias
    assert probe.source_colorspace == "ACEScg"
    np.testing.assert_allclose(probe.pixels[0, 0], ACESCG_TO_REC709 @ colour, atol=1e-5)
    same = load_probe(path, input_colorspace="ACEScg", working_space="ACEScg")
    np.testing.assert_array_equal(same.pixels[0, 0], colour.astype(np.float32))  # no processor


def test_assumed_colour_space_is_logged(tmp_path, caplog):
    """A float TIFF says nothing about colour (an EXR without chromaticities does: Rec.709)."""
    caplog.set_level("WARNING", logger="satbake.source.probe")
    probe = load_probe(write_image(tmp_path / "plain.tif", equirect_image(smooth, 16)))
    assert "assuming 'Linear Rec.709 (sRGB)'" in caplog.text
    assert probe.colour_source == "assumed"


@pytest.mark.parametrize(
    ("option", "value"), [("input_colorspace", "Rec.907"), ("working_space", "nope")]
)
def test_unknown_colour_space(tmp_path, option, value):
    path = write_image(tmp_path / "plain.exr", equirect_image(smooth, 16))
    with pytest.raises(SettingsError, match=rf"unknown colour space '{value}'.*ACEScg"):
        load_probe(path, **{option: value})


def test_unknown_ocio_config(tmp_path):
    path = write_image(tmp_path / "plain.exr", equirect_image(smooth, 16))
    with pytest.raises(SettingsError, match="OCIO config"):
        load_probe(path, ocio_config="ocio://no-such-config")


def test_unnamed_chromaticities_convert_by_matrix(tmp_path):
    """Any valid set converts (tests/source/test_colour.py checks the values); the option still
    wins."""
    odd = (0.5, 0.3, 0.3, 0.5, 0.2, 0.1, 0.31, 0.33)
    path = write_image(tmp_path / "odd.exr", equirect_image(smooth, 16), chromaticities=odd)
    label = "chromaticities (0.5 0.3 0.3 0.5 0.2 0.1 0.31 0.33)"
    assert load_probe(path).source_colorspace == label
    assert load_probe(path, input_colorspace="ACEScg").source_colorspace == "ACEScg"


def test_ldr_needs_allow_ldr(tmp_path):
    image = np.full((16, 32, 3), 128 / 255, dtype=np.float32)
    path = write_image(tmp_path / "ldr.png", image, "uint8")
    with pytest.raises(ProbeError, match=r"ldr\.png: 8-bit LDR image.*--allow-ldr"):
        load_probe(path)
    probe = load_probe(path, allow_ldr=True)
    assert probe.source_colorspace == "sRGB Encoded Rec.709 (sRGB)"
    srgb_decoded = ((128 / 255 + 0.055) / 1.055) ** 2.4
    np.testing.assert_allclose(probe.pixels, srgb_decoded, rtol=1e-6)
    path16 = write_image(tmp_path / "ldr16.tif", image, "uint16")
    with pytest.raises(ProbeError, match="16-bit LDR image"):
        load_probe(path16)


# --- values --------------------------------------------------------------------------------------


def _with_bad_values(tmp_path: Path) -> Path:
    image = equirect_image(smooth, 32)
    image[3, 7, 1] = np.nan
    image[9, 2, 0] = np.inf
    image[10, 4] = -2.0
    return write_image(tmp_path / "bad.exr", image)


def test_nonfinite_is_an_error_with_count_and_location(tmp_path):
    with pytest.raises(ProbeError, match=r"bad\.exr: 2 NaN/Inf .*\(x=7, y=3\).*--sanitize"):
        load_probe(_with_bad_values(tmp_path))


def test_sanitize_and_negatives(tmp_path):
    path = _with_bad_values(tmp_path)
    probe = load_probe(path, sanitize=True)
    r = probe.report
    assert (r.nonfinite_count, r.nonfinite_first, r.sanitized) == (2, (7, 3), True)
    assert (r.negative_count, r.negatives_clamped) == (3, True)
    assert probe.pixels[3, 7, 1] == 0 and probe.pixels[10, 4, 0] == 0 and r.min == 0.0
    kept = load_probe(path, sanitize=True, keep_negative=True)
    assert kept.report.negatives_clamped is False and kept.pixels[10, 4, 0] == -2.0
    assert kept.report.min == -2.0
    json.dumps(dataclasses.asdict(kept.report))  # JSON-serialisable


def test_report_statistics(tmp_path):
    image = np.full((8, 16, 3), 0.5, dtype=np.float32)
    image[0, 0] = 8.0
    image[1, 1] = 0.0
    report = load_probe(write_image(tmp_path / "s.exr", image)).report
    assert (report.min, report.max) == (0.0, 8.0)
    assert report.mean == pytest.approx((0.5 * 126 + 8.0) / 128)
    assert report.dynamic_range == pytest.approx(16.0)  # 8 / 0.5; the black pixel is ignored


def test_inspect_reports_without_failing(tmp_path):
    info = inspect_probe(_with_bad_values(tmp_path))
    assert info["nonfinite_count"] == 2 and info["negative_count"] == 3
    assert (info["nonfinite_first"]["x"], info["nonfinite_first"]["y"]) == (7, 3)
    assert info["projection"] == "equirect" and info["format"] == "openexr"
    assert (info["width"], info["height"], info["channels"]) == (32, 16, ["R", "G", "B"])
    assert info["min"] == -2.0 and math.isfinite(info["max"]) and math.isfinite(info["mean"])
    json.dumps(info)
    square = inspect_probe(write_image(tmp_path / "sq.exr", np.ones((8, 8, 3), np.float32)))
    assert square["projection"] is None and "angular|mirrorball" in square["projection_error"]


# --- bad inputs ----------------------------------------------------------------------------------


def _exr(tmp_path: Path, name: str = "ok.exr", shape=(16, 32, 3)) -> Path:
    return write_image(tmp_path / name, np.ones(shape, np.float32))


def _expect(path: Path, pattern: str, **options) -> ProbeError:
    with pytest.raises(ProbeError) as caught:
        load_probe(path, **options)
    message = str(caught.value)
    assert message.startswith(f"{path}: ") and "\n" not in message
    assert re.search(pattern, message), message
    return caught.value


def test_missing_file(tmp_path):
    _expect(tmp_path / "missing.exr", "no such file")
    with pytest.raises(ProbeError, match=r"unreadable\.exr: no such file"):
        inspect_probe(tmp_path / "unreadable.exr")


def test_zero_size_file(tmp_path):
    path = tmp_path / "empty.exr"
    path.write_bytes(b"")
    _expect(path, r"empty file \(0 bytes\)")


def test_truncated_exr(tmp_path):
    path = write_image(tmp_path / "cut.exr", equirect_image(smooth, 64), compression="zip")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    _expect(path, "read failed.*(missing|corrupt)")
    with pytest.raises(ProbeError):
        inspect_probe(path)


def test_not_an_image(tmp_path):
    path = tmp_path / "notes.exr"
    path.write_text("this is not an image\n" * 20)
    _expect(path, "not a readable image")
    _expect(tmp_path, "not a regular file")


def test_two_channels(tmp_path):
    path = _exr(tmp_path, "rg.exr", (16, 32, 2))
    _expect(path, r"unsupported channel layout \(#0: R,G\)")


@pytest.mark.parametrize(
    ("shape", "projection", "pattern"),
    [
        ((48, 63, 3), "auto", "63x48 image does not fit the cross-h layout"),  # 4:3 within 2 %
        ((40, 31, 3), "cross-v", "31x40 image does not fit the cross-v layout"),
        ((16, 16, 3), "auto", "angular map or a mirror ball: pass --projection angular|mirrorball"),
        ((16, 24, 3), "auto", "cannot detect the projection of a 24x16 image"),
        ((16, 32, 3), "angular", "must be square"),
    ],
)
def test_bad_dimensions(tmp_path, shape, projection, pattern):
    _expect(_exr(tmp_path, "dims.exr", shape), pattern, projection=projection)


def test_mismatched_face_files(tmp_path):
    pattern = write_probe(tmp_path, smooth, "faces", 8)
    py = Path(str(pattern).replace("{face}", "py"))
    write_image(py, np.ones((4, 4, 3), np.float32))
    _expect_faces(pattern, py, "face is 4x4 but .* is 8x8")
    write_image(py, np.ones((8, 6, 3), np.float32))
    _expect_faces(pattern, py, "must be square, got 6x8")


def _expect_faces(pattern: Path, culprit: Path, message: str) -> None:
    with pytest.raises(ProbeError, match=message) as caught:
        load_probe(pattern)
    assert caught.value.path == str(culprit)


def test_memory_budget_checked_before_reading(tmp_path, monkeypatch):
    def no_read(*args):
        raise AssertionError("pixels were read")

    monkeypatch.setattr(probe_module, "_read_pixels", no_read)
    _expect(
        _exr(tmp_path),
        r"needs 6\.0 KiB of float32, over the memory budget max_bytes = 1000 B",
        max_bytes=1000,
    )


def test_bad_options(tmp_path):
    path = _exr(tmp_path)
    with pytest.raises(SettingsError, match="unknown projection 'cubemap'"):
        load_probe(path, "cubemap")
    with pytest.raises(SettingsError, match="rotate"):
        load_probe(path, rotate=float("nan"))
    with pytest.raises(SettingsError, match="faces"):
        load_probe(path, "faces")


# --- the shared real probes ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "negatives", "pixel_type"),
    [
        ("pmndrs_warehouse", 2383, "half"),
        ("bpy_world_sunrise", 358, "float"),
        ("bpy_world_courtyard", 12, "float"),
    ],
)
def test_shared_probes(name, negatives, pixel_type):
    path = SHARED_PROBES / f"{name}.exr"
    probe = load_probe(path)
    assert probe.projection == "equirect" and probe.file_format == "openexr"
    assert (probe.report.negative_count, probe.report.negatives_clamped) == (negatives, True)
    assert probe.pixels.min() >= 0.0 and probe.report.nonfinite_count == 0
    assert probe.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert inspect_probe(path)["pixel_type"] == pixel_type
