"""Lobes (satbake.prefilter.lobes): definitions, analytic integrals, quantiles, Funk-Hecke,
stored fits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from satbake.check import groundtruth as gt
from satbake.prefilter.lobes import (
    FIT_GRID,
    STORED_FITS,
    Lobe,
    _FitGrid,
    _quadrature,
    fit_mixture,
    mixture,
)


@pytest.mark.parametrize(
    ("kind", "r"),
    [("ggx", 0.1), ("ggx", 0.5), ("ggx", 1.0), ("phong", 0.3), ("phong", 0.8), ("cosine", 1.0)],
)
def test_integral_is_the_quadrature_of_the_weight(kind, r):
    """The closed-form integrals normalise the exact light sums; a wrong one biases every light.

    Tolerance 1e-8: the 400-node graded Gauss-Legendre rule integrates the smooth weights to
    ~1e-12; Phong with a fractional exponent (n = 0.72 at r = 0.8) has an infinite derivative at
    90 degrees and comes to 2e-9.
    """
    lobe = Lobe(kind, r)
    theta, weight = _quadrature(400)
    numeric = 2 * math.pi * float(lobe.weight(np.cos(theta)) @ weight)
    assert abs(numeric / lobe.integral - 1) < 1e-8, (numeric, lobe.integral)


def test_weight_is_the_ground_truths_weight(rng):
    """satbake.check.groundtruth and the lobes must describe the same function (one definition)."""
    c = rng.uniform(-1, 1, 200)
    for lobe in (Lobe("ggx", 0.3), Lobe("phong", 0.5), Lobe("cosine", 1.0)):
        kernel_w = np.array([gt.lobe_weight(lobe.kind_code, lobe.parameter, float(x)) for x in c])
        assert np.allclose(kernel_w, lobe.weight(c), rtol=1e-13, atol=0)


def test_ggx_weight_is_d_times_cos():
    """conventions.md section 5: w = D_GGX(h) (R.l) with n = v = R, up to the constant a^2/pi."""
    a = 0.3**2
    theta = np.linspace(0, 1.5, 50)
    h = theta / 2  # n = R, h halfway between R and l
    d = a * a / (math.pi * (np.cos(h) ** 2 * (a * a - 1) + 1) ** 2)
    ratio = Lobe("ggx", 0.3).weight(np.cos(theta)) / (d * np.cos(theta))
    assert np.allclose(ratio, ratio[0], rtol=1e-12)


def test_phong_cone_matches_the_closed_form():
    """Phong's energy CDF is 1 - cos^(n+1): theta_q = acos((1 - q)^(1/(n+1))) (sat-math 8.1).

    Tolerance 1e-5 rad: trapezoid CDF on 4096 graded angles, linearly interpolated.
    """
    lobe = Lobe("phong", 0.4)
    n = lobe.exponent
    for q in (0.5, 0.9):
        assert abs(lobe.cone(q) - math.acos((1 - q) ** (1 / (n + 1)))) < 1e-5


def test_phong_exponent_mapping():
    """n = 1 / (2 alpha^2) - 1/2 (sat-math 8.3), clamped at 0; r = 0 is a delta."""
    assert Lobe("phong", 0.5).exponent == pytest.approx(0.5 / 0.25**2 - 0.5)
    assert Lobe("phong", 1.0).exponent == 0.0
    assert Lobe("phong", 0.0).is_delta and Lobe("ggx", 0.0).is_delta
    assert not Lobe("cosine", 1.0).is_delta


def test_funk_hecke_of_the_clamped_cosine():
    """E/pi bands: 1, 2/3, 1/4, 0, -1/24, 0, 1/64 (Ramamoorthi & Hanrahan 2001, divided by pi)."""
    bands = Lobe("cosine", 1.0).funk_hecke(6)
    assert np.allclose(bands, [1, 2 / 3, 1 / 4, 0, -1 / 24, 0, 1 / 64], atol=1e-10)


def test_funk_hecke_of_phong_first_band():
    """Lambda_1 = int c^(n+1) / int c^n = (n + 1) / (n + 2) for a Phong lobe."""
    lobe = Lobe("phong", 0.5)
    n = lobe.exponent
    assert lobe.funk_hecke(1)[1] == pytest.approx((n + 1) / (n + 2), rel=1e-9)


def test_stored_fits_are_complete_and_normalised():
    """Every grid roughness of both lobes has a fit: weights sum to 1, orders 2/3, widths > 0."""
    for kind in ("ggx", "phong"):
        assert tuple(STORED_FITS[kind]) == FIT_GRID
        for comps, l1 in STORED_FITS[kind].values():
            assert sum(a for _, _, a in comps) == pytest.approx(1.0, abs=1e-5)
            assert all(n in (2, 3) and w > 0 for n, w, _ in comps)
            assert 0 < l1 < 0.4
    # the GGX fits used by the SAT path (r < 0.7) misplace under 5 % of the lobe's energy
    assert max(STORED_FITS["ggx"][r][1] for r in FIT_GRID if r < 0.7) < 0.05


def test_stored_fit_is_reproducible():
    """The stored table is what fit_mixture gives (regenerate with
    python -m satbake.prefilter.lobes)."""
    lobe = Lobe("ggx", 0.4)
    fresh = fit_mixture(lobe)
    stored, l1 = STORED_FITS["ggx"][0.4]
    assert [c.order for c in fresh.components] == [n for n, _, _ in stored]
    assert np.allclose(
        [c.width / lobe.s50 for c in fresh.components], [w for _, w, _ in stored], rtol=1e-5
    )
    assert np.allclose([c.weight for c in fresh.components], [a for _, _, a in stored], atol=2e-6)
    assert fresh.l1 == pytest.approx(l1, abs=1e-5)


def test_mixture_reproduces_its_documented_residual():
    """The L1 residual reported in docs/chains.md is the stored mixture's, on the fit grid."""
    lobe = Lobe("ggx", 0.2)
    mix = mixture(lobe)
    grid = _FitGrid(lobe)
    assert grid.l1(mix.kernel(grid.s, grid.t).ravel()) == pytest.approx(mix.l1, abs=1e-4)
    assert mix.energy_shares().sum() == pytest.approx(1.0)


def test_mixture_scales_with_the_lobe():
    """Off-grid roughness: nearest grid fit, widths scaled by the lobe's own median radius."""
    a, b = mixture(Lobe("ggx", 0.21)), mixture(Lobe("ggx", 0.2))
    assert a.fitted_roughness == b.fitted_roughness == 0.2
    ratio = Lobe("ggx", 0.21).s50 / Lobe("ggx", 0.2).s50
    assert np.allclose([c.width for c in a.components], [c.width * ratio for c in b.components])
    with pytest.raises(ValueError):
        mixture(Lobe("ggx", 0.0))


@pytest.mark.parametrize(("kind", "r"), [("ggx", 0.4), ("ggx", 1.0), ("phong", 0.8)])
def test_sh_tail_is_the_l1_norm_above_the_bands(kind, r):
    """Against an independent midpoint rule in theta over the whole sphere (200 000 intervals;
    its error on these smooth integrands is far below the 1 % asked)."""
    lobe = Lobe(kind, r)
    theta = (np.arange(200_000) + 0.5) * np.pi / 200_000
    c = np.cos(theta)
    d_omega = 2 * np.pi * np.sin(theta) * np.pi / 200_000
    w = lobe.weight(c)
    density = w / (w @ d_omega)
    coef = (2 * np.arange(33) + 1) / (4 * np.pi) * lobe.funk_hecke(32)
    want = np.abs(density - np.polynomial.legendre.legval(c, coef)) @ d_omega
    assert lobe.sh_tail(32) == pytest.approx(want, rel=1e-2)
    assert Lobe(kind, 0.05).sh_tail(32) > 0.5  # a narrow lobe lives mostly above band 32


@pytest.mark.parametrize("points", [1, 2, 5, 64, 400])
def test_gauss_legendre_is_numpys_rule(points):
    """Newton's nodes and weights against numpy's eigenvalue-based ``leggauss``: both are
    accurate to a few ulps (weights sum to 2; 1e-13 absolute covers the 400-point weights'
    rounding, measured 2.6e-14)."""
    from satbake.prefilter.lobes import gauss_legendre

    x, w = gauss_legendre(points)
    want_x, want_w = np.polynomial.legendre.leggauss(points)
    assert np.max(np.abs(x - want_x)) < 1e-13 and np.max(np.abs(w - want_w)) < 1e-13
