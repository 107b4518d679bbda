"""Colour from the file, exactly: EXR chromaticities, Radiance PRIMARIES, EXR default, override.

Every expected matrix here is computed in this file, in float64, from the eight chromaticities the
file holds (as read back with OpenEXR / from the header text) and nothing else: OpenEXR's
``RGBtoXYZ`` transcribed as written in ImfChromaticities.cpp (Cramer's rule with Y = 1; satbake
solves the same system with numpy), the Bradford adaptation, the working space's inverse.
"""

from __future__ import annotations

import json
import logging
import math

import numpy as np
import OpenEXR
import PyOpenColorIO as OCIO
import pytest
from satbake_cli import main

from satbake.errors import ExitCode, ProbeError
from satbake.manifest import read_manifest
from satbake.source.probe import inspect_probe, load_probe
from tests.helpers.probes import write_image

REC709 = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)
AP1 = (0.713, 0.293, 0.165, 0.830, 0.128, 0.044, 0.32168, 0.33767)
SETS = {  # name: (chromaticities, the named colour space satbake reports, None: no name)
    "srgb-d50": ((0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3457, 0.3585), None),
    "aces-ap0": ((0.7347, 0.2653, 0.0, 1.0, 0.0001, -0.077, 0.32168, 0.33767), "ACES2065-1"),
    "acescg-ap1": (AP1, "ACEScg"),
    "display-p3": ((0.680, 0.320, 0.265, 0.690, 0.150, 0.060, 0.3127, 0.3290), "Linear P3-D65"),
    "rec2020": ((0.708, 0.292, 0.170, 0.797, 0.131, 0.046, 0.3127, 0.3290), "Linear Rec.2020"),
    "arbitrary": ((0.69, 0.27, 0.21, 0.74, 0.14, 0.03, 0.33, 0.34), None),
}
WORKING = {"Linear Rec.709 (sRGB)": REC709, "ACEScg": AP1}
BRADFORD = np.array(
    [[0.8951, 0.2664, -0.1614], [-0.7502, 1.7135, 0.0367], [0.0389, -0.0685, 1.0296]]
)
# float32 pixels, float64 matrix: OCIO applies the matrix with float32 coefficients and float32
# arithmetic, so each output channel carries a few float32 roundings (2^-24 = 6e-8 each) of the
# terms |M_ij c_j| it sums; 1e-6 of that sum bounds it with room to spare.
RELATIVE = 1e-6


# --- the float64 reference ------------------------------------------------------------------------


def exr_rgb_to_xyz(chroma) -> np.ndarray:
    """OpenEXR's RGBtoXYZ(chroma, Y=1) (ImfChromaticities.cpp) in float64; XYZ = M @ RGB."""
    rx, ry, gx, gy, bx, by, wx, wy = (float(c) for c in chroma)
    y = 1.0
    x = wx * y / wy
    z = (1 - wx - wy) * y / wy
    d = rx * (by - gy) + bx * (gy - ry) + gx * (ry - by)
    sr = (
        x * (by - gy) - gx * (y * (by - 1) + by * (x + z)) + bx * (y * (gy - 1) + gy * (x + z))
    ) / d
    sg = (
        x * (ry - by) + rx * (y * (by - 1) + by * (x + z)) - bx * (y * (ry - 1) + ry * (x + z))
    ) / d
    sb = (
        x * (gy - ry) - rx * (y * (gy - 1) + gy * (x + z)) + gx * (y * (ry - 1) + ry * (x + z))
    ) / d
    rows = [  # OpenEXR's M[i][j] (row vectors: XYZ = RGB M), transposed below
        [sr * rx, sr * ry, sr * (1 - rx - ry)],
        [sg * gx, sg * gy, sg * (1 - gx - gy)],
        [sb * bx, sb * by, sb * (1 - bx - by)],
    ]
    return np.array(rows).T


def reference_matrix(source, target) -> np.ndarray:
    """Source RGB -> target RGB: RGBtoXYZ, Bradford (source white -> target white), XYZtoRGB."""

    def white(c):
        return np.array([c[6] / c[7], 1.0, (1.0 - c[6] - c[7]) / c[7]])

    cone_gain = (BRADFORD @ white(target)) / (BRADFORD @ white(source))
    adapt = np.linalg.inv(BRADFORD) @ np.diag(cone_gain) @ BRADFORD
    return np.linalg.inv(exr_rgb_to_xyz(target)) @ adapt @ exr_rgb_to_xyz(source)


def assert_converted(
    pixels: np.ndarray, raw: np.ndarray, matrix: np.ndarray, per_pixel: bool = False
) -> None:
    """``pixels`` = ``matrix`` @ ``raw`` within RELATIVE of each channel's sum of |terms| (or, with
    ``per_pixel``, of the largest such sum of the pixel: a relative error of the RGB vector)."""
    raw64 = raw.reshape(-1, 3).astype(np.float64)
    expected = raw64 @ matrix.T
    scale = np.abs(raw64) @ np.abs(matrix).T
    if per_pixel:
        scale = np.broadcast_to(scale.max(axis=1, keepdims=True), scale.shape)
    error = np.abs(pixels.reshape(-1, 3) - expected)
    worst = float(np.max(error / np.where(scale > 0, scale, 1.0)))
    assert np.all(error <= RELATIVE * scale), worst


def assert_matrix(got, expected: np.ndarray, relative: float = 1e-12) -> None:
    got = np.asarray(got, dtype=np.float64)
    assert got.shape == (3, 3)
    assert np.abs(got - expected).max() <= relative * np.abs(expected).max()


# --- files ----------------------------------------------------------------------------------------


def probe_pixels(seed: int = 7) -> np.ndarray:
    """A 2:1 (equirect) float32 image: log-normal values over a few decades, and exact zeros."""
    image = np.random.default_rng(seed).lognormal(0.0, 1.5, (8, 16, 3)).astype(np.float32)
    image[0, 0] = 0.0
    image[1, 1] = (1.0, 0.0, 0.0)  # a pure primary
    return image


def write_exr(path, pixels, chromaticities=None):
    """An EXR written with the OpenEXR library itself (no OIIO), chromaticities if given."""
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    if chromaticities is not None:
        header["chromaticities"] = tuple(chromaticities)
    OpenEXR.File(header, {"RGB": np.ascontiguousarray(pixels, dtype=np.float32)}).write(str(path))
    return path


def stored_chromaticities(path) -> tuple[float, ...]:
    """The attribute as OpenEXR reads it back (float32 values, widened)."""
    return tuple(float(c) for c in OpenEXR.File(str(path)).header()["chromaticities"])


def write_hdr(path, pixels, primaries_line: str | None):
    """A Radiance .hdr (OpenImageIO), with ``PRIMARIES= ...`` inserted in its header if given."""
    write_image(path, pixels)
    if primaries_line is not None:
        head, blank, rest = path.read_bytes().partition(b"\n\n")
        assert head.startswith(b"#?RADIANCE") and blank
        path.write_bytes(head + b"\n" + primaries_line.encode("ascii") + blank + rest)
    return path


@pytest.fixture
def probe_warnings():
    """Every record satbake.source.probe emits at WARNING or above, however the CLI left the
    loggers."""
    records: list[logging.LogRecord] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            records.append(record)

    logger = logging.getLogger("satbake.source.probe")
    handler, level = Keep(logging.WARNING), logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.WARNING)
    yield records
    logger.removeHandler(handler)
    logger.setLevel(level)


# --- chromaticities -> exact matrix ---------------------------------------------------------------


@pytest.mark.parametrize("working", list(WORKING))
@pytest.mark.parametrize("name", list(SETS))
def test_chromaticities_convert_exactly(tmp_path, name, working):
    chroma, named = SETS[name]
    raw = probe_pixels()
    path = write_exr(tmp_path / f"{name}.exr", raw, chroma)
    stored = stored_chromaticities(path)
    expected = reference_matrix(stored, WORKING[working])

    probe = load_probe(path, working_space=working, keep_negative=True)

    assert probe.colour_source == "chromaticities"
    assert probe.chromaticities == stored
    label = "chromaticities (" + " ".join(f"{c:.6g}" for c in stored) + ")"
    assert probe.source_colorspace == (named or label)
    if named != working:
        # The recorded matrix is the float64 one OCIO was given: it differs from this file's only
        # by the rounding of numpy's solve against OpenEXR's Cramer's rule (~1e-15).
        assert_matrix(probe.colour_matrix, expected, 1e-12)
        assert_converted(probe.pixels, raw, expected)
    else:
        # The file's set is the working space's own, up to its float32 storage: the exact matrix
        # is the identity to 1e-7, so it is not applied and the pixels stay bit for bit; that is
        # still within RELATIVE of the exact conversion (of each pixel's RGB vector).
        np.testing.assert_array_equal(probe.colour_matrix, np.eye(3))
        assert np.abs(expected - np.eye(3)).max() <= RELATIVE
        np.testing.assert_array_equal(probe.pixels, raw)
        assert_converted(probe.pixels, raw, expected, per_pixel=True)


def test_d50_srgb_is_adapted_not_relabelled(tmp_path):
    """sRGB primaries on a D50 white are not Rec.709: the D50 white lands on RGB (1, 1, 1)."""
    chroma = SETS["srgb-d50"][0]
    white = np.full((8, 16, 3), 0.5, np.float32)
    probe = load_probe(write_exr(tmp_path / "d50.exr", white, chroma))
    np.testing.assert_allclose(probe.pixels, 0.5, rtol=RELATIVE)  # Bradford maps white to white
    matrix = np.asarray(probe.colour_matrix)
    assert np.abs(matrix - np.eye(3)).max() > 0.05  # yet colours do move


def test_unknown_working_primaries_go_through_a_known_space(tmp_path):
    """A working space of unknown primaries (ACEScct, a log space): the matrix targets the first
    known space of the config (Linear Rec.709) and the config converts on; no matrix recorded."""
    chroma = SETS["arbitrary"][0]
    raw = probe_pixels()
    path = write_exr(tmp_path / "odd.exr", raw, chroma)
    probe = load_probe(path, working_space="ACEScct", keep_negative=True)
    assert probe.colour_matrix is None
    linear = (
        raw.reshape(-1, 3).astype(np.float64)
        @ reference_matrix(stored_chromaticities(path), REC709).T
    )
    config = OCIO.Config.CreateFromFile("ocio://default")
    processor = config.getProcessor("Linear Rec.709 (sRGB)", "ACEScct")
    expected = linear.astype(np.float32)
    processor.getOptimizedCPUProcessor(OCIO.OPTIMIZATION_LOSSLESS).applyRGB(expected)
    np.testing.assert_allclose(probe.pixels.reshape(-1, 3), expected, rtol=1e-5, atol=1e-6)


# --- degenerate sets ------------------------------------------------------------------------------

DEGENERATE = {
    "collinear": ((0.1, 0.1, 0.3, 0.3, 0.5, 0.5, 0.3127, 0.3290), "collinear primaries"),
    "white-outside": ((0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.70, 0.10), "white point outside"),
    "nan": ((math.nan, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290), "non-finite values"),
}


@pytest.mark.parametrize("name", list(DEGENERATE))
def test_degenerate_chromaticities_are_refused(tmp_path, name, capsys):
    chroma, problem = DEGENERATE[name]
    path = write_exr(tmp_path / f"{name}.exr", probe_pixels(), chroma)
    pattern = rf"{name}\.exr: chromaticities attribute \(.*\) is unusable: {problem}"
    with pytest.raises(ProbeError, match=pattern + r".*--input-colorspace"):
        load_probe(path)
    out = tmp_path / "out"
    assert main(["bake", str(path), "-o", str(out), "--face-size", "16", "--outputs", "faces"]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert ExitCode.BAD_INPUT == 3 and len(err) == 1 and problem in err[0], err
    assert not out.exists()
    # the option overrides the file, even a broken one
    assert load_probe(path, input_colorspace="ACEScg").source_colorspace == "ACEScg"


# --- no attribute: Rec.709 / D65, silently --------------------------------------------------------


def test_exr_without_chromaticities_is_rec709_d65_silently(
    tmp_path, probe_warnings, recwarn, capfd
):
    raw = probe_pixels()
    path = write_exr(tmp_path / "plain.exr", raw)
    assert "chromaticities" not in OpenEXR.File(str(path)).header()

    probe = load_probe(path)
    assert probe.source_colorspace == "Linear Rec.709 (sRGB)"
    assert probe.colour_source == "exr-default" and probe.chromaticities == REC709
    np.testing.assert_array_equal(probe.pixels, raw)  # no conversion at all
    acescg = load_probe(path, working_space="ACEScg")
    assert_converted(acescg.pixels, raw, reference_matrix(REC709, AP1))

    out = tmp_path / "out"
    assert main(["bake", str(path), "-o", str(out), "--face-size", "16", "--outputs", "faces"]) == 0
    assert not probe_warnings and not recwarn.list
    assert capfd.readouterr().err == ""
    colour = read_manifest(out / "plain")["input"]["colour"]
    assert colour == {
        "source": "exr-default",
        "chromaticities": list(REC709),
        "matrix": np.eye(3).tolist(),
    }


def test_a_file_without_colour_metadata_still_warns(tmp_path, probe_warnings):
    """The check above can see a warning: a float TIFF carries no colour metadata at all."""
    path = write_image(tmp_path / "plain.tif", probe_pixels())
    assert load_probe(path).colour_source == "assumed"
    assert ["assuming 'Linear Rec.709 (sRGB)'" in r.getMessage() for r in probe_warnings] == [True]


# --- Radiance PRIMARIES ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["aces-ap0", "srgb-d50", "arbitrary"])
def test_hdr_primaries_convert_exactly(tmp_path, name):
    chroma, named = SETS[name]
    line = "PRIMARIES= " + " ".join(f"{c:.5f}" for c in chroma)
    path = write_hdr(tmp_path / f"{name}.hdr", probe_pixels(), line)
    stored = tuple(float(v) for v in line.split("=")[1].split())  # the header text, as written
    # the file's RGBE values, unconverted (the option names the working space itself)
    raw = load_probe(path, input_colorspace="Linear Rec.709 (sRGB)").pixels
    probe = load_probe(path, keep_negative=True)
    assert probe.colour_source == "PRIMARIES" and probe.chromaticities == stored
    assert probe.source_colorspace.startswith(named or "chromaticities (")
    expected = reference_matrix(stored, REC709)
    assert_matrix(probe.colour_matrix, expected)
    assert_converted(probe.pixels, raw, expected)


def test_hdr_without_primaries_keeps_oiio_colour_space(tmp_path):
    path = write_hdr(tmp_path / "plain.hdr", probe_pixels(), None)
    probe = load_probe(path)
    assert probe.colour_source == "oiio:ColorSpace"
    assert probe.source_colorspace == "Linear Rec.709 (sRGB)" and probe.chromaticities is None


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("PRIMARIES= 0.64 0.33 0.3 0.6 0.15 0.06 0.3127", r"PRIMARIES header .* is not 8 numbers"),
        ("PRIMARIES= 0.1 0.1 0.3 0.3 0.5 0.5 0.3127 0.329", r"PRIMARIES header .* collinear"),
        ("PRIMARIES= 0.64 0.33 0.3 0.6 0.15 0.06 nan 0.329", r"PRIMARIES header .* non-finite"),
    ],
)
def test_bad_hdr_primaries_are_refused(tmp_path, line, message):
    path = write_hdr(tmp_path / "bad.hdr", probe_pixels(), line)
    with pytest.raises(ProbeError, match=r"bad\.hdr: " + message):
        load_probe(path)


# --- --input-colorspace, info and the manifest ----------------------------------------------------


def test_input_colorspace_overrides_chromaticities(tmp_path):
    raw = probe_pixels()
    path = write_exr(tmp_path / "d50.exr", raw, SETS["srgb-d50"][0])
    probe = load_probe(path, input_colorspace="lin_ap1", keep_negative=True)
    assert probe.colour_source == "input_colorspace" and probe.chromaticities is None
    assert probe.source_colorspace == "ACEScg"
    expected = reference_matrix(AP1, REC709)  # the config's ACEScg -> Rec.709 is this one
    assert_matrix(probe.colour_matrix, expected, 1e-9)
    assert_converted(probe.pixels, raw, expected)


def test_manifest_and_info_record_the_matrix(tmp_path, capsys):
    path = write_exr(tmp_path / "d50.exr", probe_pixels(), SETS["srgb-d50"][0])
    stored = stored_chromaticities(path)
    out = tmp_path / "out"
    assert main(["bake", str(path), "-o", str(out), "--face-size", "16", "--outputs", "faces"]) == 0
    manifest = read_manifest(out / "d50")
    colour = manifest["input"]["colour"]
    assert colour["source"] == "chromaticities" and colour["chromaticities"] == list(stored)
    assert_matrix(colour["matrix"], reference_matrix(stored, REC709))
    assert manifest["input"]["source_colorspace"].startswith("chromaticities (0.64 0.33")
    json.dumps(manifest, allow_nan=False)  # strict JSON

    info = inspect_probe(path)
    assert info["colour_source"] == "chromaticities"
    assert info["declared_colorspace"].startswith("chromaticities (0.64 0.33")
    named = inspect_probe(write_exr(tmp_path / "ap1.exr", probe_pixels(), AP1))
    assert named["declared_colorspace"] == "ACEScg"
    capsys.readouterr()
