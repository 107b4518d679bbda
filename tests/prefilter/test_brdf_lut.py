"""Split-sum GGX LUT: importance-sampled LUT against independent float64 quadrature, and files.

Reference: :func:`satbake.prefilter.brdf_lut.quadrature_integrals` (Gauss-Legendre over the
half-vector hemisphere, explicit D and V); it is itself checked against a second quadrature
over the light hemisphere (no change of variables) and against the mirror limit.

Tolerance of the LUT: a Hammersley (quasi-Monte Carlo) estimate of these integrands converges as
1 / N; on 16 x 16 and 32 x 32 grids the measured maximum error is 1.0 .. 1.6 / N (grazing view,
low roughness, where the horizon cuts the lobe) and the mean 0.25 / N.  The tests allow 2 / N
(maximum) and 0.5 / N (mean), and require the error to halve from N = 4096 to N = 16384, which
shows the estimate converges to the reference rather than to a biased value.
"""

from __future__ import annotations

import numpy as np
import OpenEXR
import png
import pytest

from satbake.formats.brdf_lut import write_brdf_lut
from satbake.prefilter import brdf_lut

GRID = 16


def grid_reference(size: int = GRID) -> np.ndarray:
    """Quadrature (A, B) at every texel centre of a size x size LUT, ``[row, column, 2]``."""
    return np.array(
        [
            [brdf_lut.quadrature_integrals((i + 0.5) / size, (j + 0.5) / size) for i in range(size)]
            for j in range(size)
        ]
    )


@pytest.fixture(scope="module")
def reference() -> np.ndarray:
    with np.errstate(all="raise"):
        return grid_reference()


def light_space_integrals(mu: float, roughness: float, order: int = 128) -> tuple[float, float]:
    """(A, B) by Gauss-Legendre directly over the light hemisphere (cos theta_l, phi_l)."""
    alpha2 = roughness**4
    x, w = np.polynomial.legendre.leggauss(order)
    cos_l, w_cos = 0.5 * (x + 1.0), 0.5 * w
    phi, w_phi = 0.5 * np.pi * (x + 1.0), 0.5 * np.pi * w
    c, p = np.meshgrid(cos_l, phi, indexing="ij")
    s = np.sqrt(1.0 - c * c)
    light = np.stack([s * np.cos(p), s * np.sin(p), c], axis=-1)
    view = np.array([np.sqrt(1.0 - mu * mu), 0.0, mu])
    half = light + view
    half /= np.linalg.norm(half, axis=-1, keepdims=True)
    n_dot_h, v_dot_h = half[..., 2], half @ view
    d = alpha2 / (np.pi * (n_dot_h**2 * (alpha2 - 1.0) + 1.0) ** 2)
    vis = 0.5 / (
        c * np.sqrt(mu * mu * (1 - alpha2) + alpha2) + mu * np.sqrt(c * c * (1 - alpha2) + alpha2)
    )
    f = 2.0 * np.outer(w_cos, w_phi) * d * vis * c  # x 2: azimuth symmetric about phi = 0
    fc = (1.0 - v_dot_h) ** 5
    return float(np.sum(f * (1.0 - fc))), float(np.sum(f * fc))


@pytest.mark.parametrize(("mu", "roughness"), [(0.3, 0.7), (0.8, 0.5), (0.1, 1.0), (0.05, 0.6)])
def test_quadrature_agrees_with_light_space_quadrature(mu, roughness):
    np.testing.assert_allclose(
        brdf_lut.quadrature_integrals(mu, roughness),
        light_space_integrals(mu, roughness),
        rtol=0,
        atol=1e-12,
    )


@pytest.mark.parametrize("mu", [0.02, 0.5, 0.95])
@pytest.mark.parametrize("roughness", [0.003, 0.03, 0.3, 1.0])
def test_quadrature_is_converged(mu, roughness):
    np.testing.assert_allclose(
        brdf_lut.quadrature_integrals(mu, roughness),  # the default order, 48
        brdf_lut.quadrature_integrals(mu, roughness, order=96),
        rtol=0,
        atol=1e-12,
    )


@pytest.mark.parametrize("mu", [0.02, 0.5, 0.95])
def test_quadrature_mirror_limit(mu):
    """As roughness -> 0 the lobe is a mirror: A -> 1 - (1 - mu)^5, B -> (1 - mu)^5."""
    a, b = brdf_lut.quadrature_integrals(mu, 1e-3)
    assert a == pytest.approx(1.0 - (1.0 - mu) ** 5, abs=1e-8)
    assert b == pytest.approx((1.0 - mu) ** 5, abs=1e-8)


def test_lut_matches_quadrature(reference):
    worst = {}
    for samples in (4096, 16384):
        error = np.abs(brdf_lut.brdf_lut(GRID, samples=samples) - reference)
        assert error.max() <= 2.0 / samples
        assert error.mean() <= 0.5 / samples
        worst[samples] = error.max()
    assert worst[16384] <= 0.5 * worst[4096]


def test_multiscatter_variant_is_filaments_dfg(reference):
    gltf = brdf_lut.brdf_lut(GRID, samples=4096)
    dfg = brdf_lut.brdf_lut(GRID, samples=4096, variant="multiscatter")
    np.testing.assert_allclose(dfg[..., 0], gltf[..., 1], rtol=0, atol=1e-15)  # Fc-weighted
    np.testing.assert_allclose(dfg[..., 1], gltf.sum(axis=-1), rtol=0, atol=1e-15)  # albedo
    error = np.abs(dfg - np.stack([reference[..., 1], reference.sum(axis=-1)], axis=-1))
    assert error.max() <= 2.0 * 2.0 / 4096  # the sum of two channels: twice the bound
    f0 = 0.04  # Filament: single-scatter albedo mix(x, y, f0), compensation 1 + f0 (1 / y - 1)
    single = (1.0 - f0) * dfg[..., 0] + f0 * dfg[..., 1]
    np.testing.assert_allclose(single, f0 * gltf[..., 0] + gltf[..., 1], rtol=1e-12)
    assert np.all(dfg[..., 1] <= 1.0 + 1e-12) and np.all(1.0 + f0 * (1.0 / dfg[..., 1] - 1) >= 1.0)


def test_axes_rows_are_roughness_columns_are_n_dot_v():
    lut = brdf_lut.brdf_lut(8, height=16, samples=1024)
    assert lut.shape == (16, 8, 2)
    mu = (np.arange(8) + 0.5) / 8
    # Row 0 is the smoothest (r = 1/32): nearly a mirror, A ~ 1 - (1 - n.v)^5 along the row.
    np.testing.assert_allclose(lut[0, :, 0], 1.0 - (1.0 - mu) ** 5, atol=0.005)
    assert np.all(np.diff(lut[:, -1, 0]) < 0)  # at n.v ~ 1, A falls with roughness
    assert np.all(np.diff(lut[0, :, 1]) < 0)  # the Fresnel part falls with n.v


def test_files_read_back_with_independent_readers(tmp_path):
    """EXR through the OpenEXR bindings, PNG through pypng (not OpenImageIO, which wrote them)."""
    lut = brdf_lut.brdf_lut(8, height=4, samples=256)
    write_brdf_lut(tmp_path / "lut.exr", lut)
    with OpenEXR.File(str(tmp_path / "lut.exr"), separate_channels=True) as exr:
        channels = exr.channels()
        assert sorted(channels) == ["G", "R"]
        for c, name in enumerate("RG"):
            assert channels[name].pixels.dtype == np.float32
            np.testing.assert_array_equal(channels[name].pixels, lut[..., c].astype(np.float32))
    write_brdf_lut(tmp_path / "lut.png", lut)
    width, height, rows, info = png.Reader(filename=str(tmp_path / "lut.png")).read()
    assert (width, height, info["bitdepth"], info["planes"]) == (8, 4, 16, 3)
    pixels = np.array([list(row) for row in rows]).reshape(4, 8, 3)  # row 0 = first scanline
    np.testing.assert_array_equal(pixels[..., :2], np.round(lut * 65535))
    assert np.all(pixels[..., 2] == 0)
    with pytest.raises(ValueError, match=r"\.exr or \.png"):
        write_brdf_lut(tmp_path / "lut.tif", lut)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lut.exr", "lut.png"]


def test_hammersley_points():
    points = brdf_lut.hammersley(8)
    np.testing.assert_array_equal(points[:, 0], np.arange(8) / 8)
    np.testing.assert_array_equal(points[:, 1], [0, 0.5, 0.25, 0.75, 0.125, 0.625, 0.375, 0.875])


@pytest.mark.parametrize("samples", [64, 1024])
def test_compiled_sums_are_the_reference_estimator(samples):
    """The compiled estimator of ``brdf_lut`` is ``reference_sample_sums`` (numpy) summed in
    another order.  Each weight G2 / G1(v) is in [0, 1], so each sum of S terms differs by at most
    2 (S - 1) u S between the two orders, plus a few ulps per term where the two evaluate a term
    differently ((1 - v.h)^5 as pow or as products): bound 2 S^2 u + 16 S u, u = 2^-53."""
    width, height = 8, 6
    lut = brdf_lut.brdf_lut(width, height, samples=samples) * samples
    points = brdf_lut.hammersley(samples)
    mu = (np.arange(width) + 0.5) / width
    reference = np.stack(
        [brdf_lut.reference_sample_sums(mu, (j + 0.5) / height, points) for j in range(height)]
    )
    u = 2.0**-53
    np.testing.assert_allclose(lut, reference, rtol=0, atol=2 * samples**2 * u + 16 * samples * u)
