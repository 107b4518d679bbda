"""The CPU reference tables and their filters against the float64 direct convolution."""

from __future__ import annotations

import math

import numpy as np
import pytest

from satbake.sat import tables as sat
from tests.helpers import images


def _table(image: np.ndarray, order: int, encoding: str, max_width: int) -> sat.SatTable:
    plan = sat.plan_encoding(image, order, encoding, max_width)
    return sat.SatTable(sat.reference_table(image, plan), plan)


def _assert_within(measured: np.ndarray, bound: np.ndarray, what: str) -> None:
    ok = ~np.isnan(bound)
    worst = float(np.max(measured[ok] / np.maximum(bound[ok], 1e-300)))
    assert worst <= 1.0, f"{what}: error reaches {worst:.3g} x its bound"


@pytest.mark.parametrize("encoding", sat.ENCODINGS)
@pytest.mark.parametrize("order", sat.ORDERS)
@pytest.mark.parametrize("kind", ["lognormal", "sun", "constant", "checkerboard"])
def test_filters_match_direct_convolution_within_error_bound(rng, encoding, order, kind):
    """Any indexing, offset or decode mistake is an O(1) error, far above these bounds."""
    image = images.adversarial(rng, 48)[kind]
    table = _table(image, order, encoding, max_width=9)
    for width in (1, 2, 5, 9):
        got, ref = table.filter(width), sat.direct_filter(image, order, width)
        assert np.array_equal(np.isnan(got), np.isnan(ref)), "NaN exactly where the kernel leaves"
        # Tolerance: SatTable.error_bound - step/2 for wrap; gamma_(2nM+1) * (C_x C_y)^n |F - mu|
        # through the |weights| of the read lattice for float tables (see its docstring).
        bound = table.error_bound(width, image)
        with np.errstate(invalid="ignore"):
            _assert_within(np.abs(got - ref), bound, f"{encoding} n={order} w={width} {kind}")


@pytest.mark.parametrize(("order", "width"), [(1, 3), (1, 9), (2, 5), (2, 9), (3, 9)])
def test_float64_tables_agree_with_direct_convolution_to_1e12(rng, order, width):
    """The float64 reference is exact enough to check GPU tables against: 1e-12 relative.

    Model (sat-math.md 2.2): u64 * 4^n * max|S_n| / (w^(2n) F_min), measured 3-10x below.  On this
    48^2 log-normal image it is < 1e-12 for these (order, width); narrower order-2/3 kernels reach
    1e-11 / 1e-9 and are covered by the rigorous bound in the test above.
    """
    image = images.lognormal(rng, 48)
    table = _table(image, order, "float64", max_width=9)
    got, ref = table.filter(width), sat.direct_filter(image, order, width)
    ok = ~np.isnan(ref)
    rel = np.abs(got[ok] - ref[ok]) / ref[ok]
    model = 4**order * sat.U64 * np.abs(table.data).max() / (width ** (2 * order) * ref[ok].min())
    model += len(sat.kernel_1d(order, width)) ** 2 * sat.U64  # the direct convolution's own error
    assert rel.max() <= min(model, 1e-12), f"max relative error {rel.max():.2e}, model {model:.2e}"


@pytest.mark.parametrize("order", sat.ORDERS)
def test_wrap_tables_equal_exact_integer_prefix_sums(rng, order):
    """The wrap table is (C_x C_y)^n q modulo 2^bits exactly (checked with Python integers)."""
    image = images.sun(12, peak=1e5)
    image += images.lognormal(rng, 12)
    plan = sat.plan_encoding(image, order, "wrap", max_width=3)
    q = sat.quantise(image, plan)
    table = sat.reference_table(image, plan)
    exact = [[[int(q[j, i, c]) for i in range(12)] for j in range(12)] for c in range(3)]
    for _ in range(order):
        for grid in exact:
            for j in range(12):
                for i in range(12):
                    grid[j][i] += (grid[j - 1][i] if j else 0) + (grid[j][i - 1] if i else 0)
                    grid[j][i] -= grid[j - 1][i - 1] if i and j else 0
    modulus = 2**plan.bits
    stored = table.astype(object)
    for c in range(3):
        for j in range(12):
            for i in range(12):
                value = sum(int(stored[j, i, c, k]) << (32 * k) for k in range(plan.limbs))
                assert value == exact[c][j][i] % modulus


@pytest.mark.parametrize("encoding", sat.ENCODINGS)
@pytest.mark.parametrize("order", sat.ORDERS)
def test_white_furnace_constant_in_constant_out(encoding, order):
    """A constant face filters to the same constant at every width (offset = the constant)."""
    image = images.constant(40, 0.3)
    table = _table(image, order, encoding, max_width=7)
    for width in (1, 4, 7):
        got = table.filter(width)
        ok = ~np.isnan(got)
        # |G| = |F - mu| = 0 up to float32(mu) rounding: u32 * 0.3 per texel through 4^n / w^2n.
        assert np.max(np.abs(got[ok] - np.float64(np.float32(0.3)))) <= 1e-6 * 0.3


def test_sample_with_per_texel_widths_equals_filter(rng):
    image = images.lognormal(rng, 40)
    table = _table(image, 2, "wrap", max_width=8)
    j, i = rng.integers(10, 30, (2, 200))
    widths = rng.integers(1, 9, 200)
    got = table.sample(j, i, widths)
    for w in np.unique(widths):
        sel = widths == w
        assert np.array_equal(got[sel], table.filter(int(w))[j[sel], i[sel]])


def test_wrap_refuses_widths_beyond_its_overflow_budget(rng):
    table = _table(images.lognormal(rng, 32), 2, "wrap", max_width=5)
    with pytest.raises(ValueError, match="max_width"):
        table.filter(6)


def test_wrap_step_is_a_power_of_two_and_every_filter_result_fits():
    """Soundness of wrap-around (sat-math.md 3.2): each unnormalised result must fit in bits - 1.

    Checked directly: the largest |sum K (x) K q| over all texels and widths <= max_width, from a
    float64 direct convolution of q (relative error ~1e-13, far inside the factor-2 margin).
    """
    image = images.sun(64, peak=1e6)
    image[5:9, 40:50] = 3e4
    for order in sat.ORDERS:
        plan = sat.plan_encoding(image, order, "wrap", max_width=16)
        assert plan.step is not None
        assert all(step == 2.0 ** round(math.log2(step)) for step in plan.step)
        q = sat.quantise(image, plan).astype(np.float64)
        for width in range(1, 17):
            if order * (width - 1) % 2:
                continue  # centred by averaging two anchors; each anchor is an even-h case too
            result = np.abs(sat.direct_filter(q, order, width)) * width ** (2 * order)
            assert np.nanmax(result) < 2.0 ** (plan.bits - 1), f"n={order} w={width} overflows"


@pytest.mark.parametrize("order", sat.ORDERS)
@pytest.mark.parametrize("width", [1, 2, 3, 6])
def test_centred_kernel_is_normalised_symmetric_with_box_variance(order, width):
    taps = sat.kernel_1d(order, width)
    x = np.arange(len(taps)) - (len(taps) - 1) / 2
    assert abs(taps.sum() - 1) < 1e-15
    assert np.allclose(taps, taps[::-1], rtol=0, atol=1e-16)
    extra = 0.25 if order * (width - 1) % 2 else 0.0  # the [1/2, 1/2] centring average
    assert abs(np.sum(taps * x * x) - (order * (width**2 - 1) / 12 + extra)) < 1e-12


def test_paper_encoding_fails_where_the_design_says_and_wrap_does_not(rng):
    """The measured motivation (sat-math.md 2.5): order 3, 1e6 sun, small kernel."""
    image = images.sun(64, peak=1e6)
    ref = sat.direct_filter(image, 3, 3)
    ok = ~np.isnan(ref)
    paper = _table(image, 3, "paper", 3).filter(3)
    wrap = _table(image, 3, "wrap", 3).filter(3)
    assert np.max(np.abs(paper[ok] - ref[ok]) / ref[ok]) > 1.0
    assert np.max(np.abs(wrap[ok] - ref[ok]) / ref[ok]) < 1e-9


def test_wrap_uses_128_bits_where_64_would_lose_relative_precision():
    """Tables keep every width >= 5 filter result of a non-negative image within 1e-5
    relative (the step's half is <= PRECISION_RELATIVE = 1e-6 of the darkest 5 x 5 box mean):
    a 1e8 dynamic range at N = 1024 needs 128-bit words at order 2; an ordinary image, or a
    signed one (no relative error to keep), stays at 64 bits."""
    m = 1024
    dark = np.full((m, m, 1), 1e-4, dtype=np.float32)
    dark[500:504, 500:504] = 1e4
    plan64 = sat._plan_wrap(
        dark.reshape(-1, 1).astype(np.float64), np.array([dark.mean()]), 2, 256, 64
    )
    assert plan64.step[0] / 2 > 1e-6 * 1e-4  # the case the rule exists for
    plan = sat.plan_encoding(dark, 2, "wrap", 256)
    assert plan.bits == 128 and plan.step[0] / 2 <= sat.PRECISION_RELATIVE * 1e-4
    assert sat.plan_encoding(dark, 1, "wrap", 256).bits == 64  # order 1 has the headroom
    signed = dark - np.float32(dark.mean())
    assert sat.plan_encoding(signed, 2, "wrap", 256).bits == 64
    # Order 3: a signed residual with moderate widths keeps 1e-6 of its peak in 64 bits; the
    # sunny non-negative image needs 128.
    residual = np.random.default_rng(3).normal(0.0, 1.0, (256, 256, 4)).astype(np.float32)
    plan3 = sat.plan_encoding(residual, 3, "wrap", 40)
    assert plan3.bits == 64 and np.all(plan3.step / 2 <= 1e-6 * np.abs(residual).max((0, 1)))
    assert sat.plan_encoding(dark, 3, "wrap", 128).bits == 128
    ordinary = np.random.default_rng(7).uniform(0.1, 10.0, (256, 256, 3)).astype(np.float32)
    assert sat.plan_encoding(ordinary, 2, "wrap", 32).bits == 64
    # At the darkest spot the 128-bit table gives a width-5 tent within step / 2 (+ the float64
    # rounding of the decode, a few ulps of the result).
    table = sat.SatTable(sat.reference_table(dark, plan), plan)
    got = table.sample(np.array([100]), np.array([100]), 5)[0, 0]
    assert abs(got - np.float32(1e-4)) <= plan.step[0] / 2 + 1e-4 * 2.0**-50


def test_compiled_plan_statistics_equal_their_numpy_definitions(rng):
    """``sat._extents`` and ``sat._quantised_extent`` (one compiled pass each) against numpy:
    minima and maxima exactly; sums to the summation-order bound K eps sum |x| (K terms)."""
    data = (rng.normal(size=(4096, 3)) * rng.lognormal(0.0, 4.0, size=(4096, 3))).astype(np.float32)
    wide = data.astype(np.float64)
    mean = wide.mean(axis=0)
    ext = sat._extents(data, mean)
    deviation = np.abs(wide - mean)
    assert np.array_equal(ext[0], wide.min(axis=0))
    assert np.array_equal(ext[1], np.abs(wide).max(axis=0))
    assert np.array_equal(ext[2], deviation.max(axis=0))
    bound = 4096 * np.finfo(np.float64).eps * deviation.sum(axis=0)
    assert np.all(np.abs(ext[3] - deviation.sum(axis=0)) <= bound)
    assert np.array_equal(sat._extents(data[:0], mean), np.zeros((4, 3)))
    for c in range(3):
        step = 2.0 ** (math.floor(math.log2(float(np.abs(wide[:, c]).max()))) - 20)
        m_q = float(np.rint(mean[c] / step))
        q = np.abs(np.rint(wide[:, c] / step) - m_q)
        q_max, q_sum = sat._quantised_extent(data, c, step, m_q)
        assert q_max == q.max() and abs(q_sum - q.sum()) <= 4096 * np.finfo(float).eps * q.sum()


def test_plans_of_float32_and_float64_copies_agree(rng):
    """plan_encoding reads float32 images without a float64 copy: the same plan either way."""
    image = (rng.normal(size=(96, 96, 4)) * 1e3).astype(np.float32)
    for order in (1, 2, 3):
        a = sat.plan_encoding(image, order, "wrap")
        b = sat.plan_encoding(image.astype(np.float64), order, "wrap")
        assert a.bits == b.bits and np.array_equal(a.step, b.step)
        assert np.array_equal(a.offset_q, b.offset_q)
