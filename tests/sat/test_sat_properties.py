"""Property-based tests (hypothesis, derandomised): the mappings and the SAT filters.

Mappings: dual-paraboloid and cube / equirect round trips, the paraboloid rim seam and the cube
edges are continuous, and the padding beyond the rim is the inversion into the other face (an
involution that lands inside the other disc).  Filters, on random small images: agreement with the
float64 direct convolution within :meth:`SatTable.error_bound`, linearity, constant preservation,
and the compiled CPU path building exactly the reference tables.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from satbake.geometry import paraboloid as pb
from satbake.geometry import projections as proj
from satbake.sat import tables as sat
from satbake.sat.backends import cpu_fast

PROPS = settings(
    derandomize=True,
    max_examples=100,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
FEW = settings(PROPS, max_examples=40)


# --- strategies ----------------------------------------------------------------------------------


def flush(v: float) -> float:
    """0 for |v| < 1e-100: squaring such values underflows, an error under the suite's strict
    floating-point state (no texel coordinate is ever that small)."""
    return 0.0 if abs(v) < 1e-100 else v


coordinate = st.floats(-1.0, 1.0).map(flush)


@st.composite
def unit_vectors(draw: st.DrawFn) -> np.ndarray:
    """Unit directions from non-degenerate Gaussian-like draws, axes and seams included."""
    v = np.array([draw(coordinate), draw(coordinate), draw(coordinate)])
    norm = float(np.linalg.norm(v))
    if norm < 1e-3:
        v, norm = np.array([0.0, 1.0, 0.0]), 1.0
    return v / norm


@st.composite
def disc_points(draw: st.DrawFn, r_max: float = 1.0) -> tuple[float, float]:
    r = draw(st.floats(0.0, r_max))
    a = draw(st.floats(0.0, 2.0 * math.pi))
    return flush(r * math.cos(a)), flush(r * math.sin(a))


@st.composite
def images(draw: st.DrawFn) -> np.ndarray:
    """Seeded float32 ``[M, M, C]`` HDR images: log-normal texture, optional sun, optional zeros."""
    size = draw(st.integers(6, 20))
    channels = draw(st.integers(1, 3))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    sigma = draw(st.floats(0.0, 3.0))
    img = rng.lognormal(0.0, sigma, (size, size, channels)) * draw(st.floats(1e-3, 1e3))
    if draw(st.booleans()):  # a sun of up to 1e6 x the median
        j, i = rng.integers(0, size, 2)
        img[j, i] += draw(st.floats(1.0, 1e6))
    if draw(st.booleans()):  # black texels
        img[rng.random((size, size)) < 0.2] = 0.0
    return img.astype(np.float32)


def kernel_for(draw: st.DrawFn, size: int) -> tuple[int, int]:
    order = draw(st.sampled_from(sat.ORDERS))
    width = draw(st.integers(1, max(1, (size - 1) // order)))
    return order, width


def table(image: np.ndarray, order: int, encoding: str, max_width: int) -> sat.SatTable:
    plan = sat.plan_encoding(image, order, encoding, max_width)
    return sat.SatTable(sat.reference_table(image, plan), plan)


# --- mappings ------------------------------------------------------------------------------------


@PROPS
@given(unit_vectors())
def test_paraboloid_direction_round_trip(d):
    face, s, t = pb.dir_to_face(d)
    assert s * s + t * t <= 1.0 + 1e-12
    assert np.abs(pb.face_to_dir(face, s, t) - d).max() < 1e-12


@PROPS
@given(st.sampled_from([pb.FRONT, pb.BACK]), disc_points())
def test_paraboloid_coordinate_round_trip(face, st_point):
    s, t = st_point
    d = pb.face_to_dir(face, np.asarray(s), np.asarray(t))
    assert abs(float(np.linalg.norm(d)) - 1.0) < 1e-12
    s2, t2 = pb.dir_to_st(face, d)
    assert abs(s2 - s) < 1e-12 and abs(t2 - t) < 1e-12


@PROPS
@given(st.floats(0.0, 2.0 * math.pi), st.floats(1e-9, 1e-3))
def test_paraboloid_rim_seam_is_continuous(angle, eps):
    """The rim is common to both faces, and points just inside it on either face are close."""
    s, t = flush(math.cos(angle)), flush(math.sin(angle))
    front = pb.face_to_dir(pb.FRONT, np.asarray(s), np.asarray(t))
    back = pb.face_to_dir(pb.BACK, np.asarray(s), np.asarray(t))
    assert np.abs(front - back).max() < 1e-15
    k = 1.0 - eps
    inner_front = pb.face_to_dir(pb.FRONT, np.asarray(k * s), np.asarray(k * t))
    inner_back = pb.face_to_dir(pb.BACK, np.asarray(k * s), np.asarray(k * t))
    # the two points differ only in y = +-(1 - k^2) / (1 + k^2) = +-eps (1 + O(eps))
    assert np.linalg.norm(inner_front - inner_back) <= 2.0 * eps * (1.0 + eps) + 1e-15


@PROPS
@given(st.sampled_from([pb.FRONT, pb.BACK]), disc_points(r_max=1.9))
def test_padding_is_an_inversion_into_the_other_face(face, st_point):
    s, t = st_point
    r2 = s * s + t * t
    assume(r2 > 1.0 + 1e-9)  # a pad texel, outside the unit disc
    other = pb.BACK if face == pb.FRONT else pb.FRONT
    d = pb.face_to_dir(face, np.asarray(s), np.asarray(t))
    si, ti = s / r2, t / r2
    assert si * si + ti * ti < 1.0  # lands inside the other disc
    assert np.abs(d - pb.face_to_dir(other, np.asarray(si), np.asarray(ti))).max() < 1e-12
    f2, s2, t2 = pb.dir_to_face(d)
    assert int(f2) == other and abs(s2 - si) < 1e-12 and abs(t2 - ti) < 1e-12
    r2i = si * si + ti * ti  # applying the inversion twice gives the point back
    assert abs(si / r2i - s) < 1e-9 * r2 and abs(ti / r2i - t) < 1e-9 * r2


@PROPS
@given(st.integers(4, 64), st.data())
def test_padded_texel_grid_inverts_into_the_other_disc(size, data):
    """Every padding texel centre (P < N / 2) maps to a direction of the other hemisphere."""
    padding = data.draw(st.integers(1, max(1, size // 2 - 1)))
    c = pb.coordinates(size, padding)
    t, s = np.meshgrid(c, c, indexing="ij")
    r2 = s * s + t * t
    outside = r2 > 1.0
    d = pb.face_to_dir(pb.FRONT, s[outside], t[outside])
    face, si, ti = pb.dir_to_face(d)
    assert np.all(face == pb.BACK)
    assert np.allclose(si, s[outside] / r2[outside], atol=1e-12)
    assert np.allclose(ti, t[outside] / r2[outside], atol=1e-12)


@PROPS
@given(unit_vectors(), st.sampled_from([1, 7, 64]))
def test_cube_round_trip_and_edge_continuity(d, size):
    face, x, y = proj.dir_to_cube(d, size)
    assert 0.0 <= x <= size and 0.0 <= y <= size
    assert np.abs(proj.cube_to_dir(face, x, y, size) - d).max() < 1e-12
    # Moving the point a hair along the face and re-projecting stays continuous across an edge.
    for dx, dy in ((1e-7, 0.0), (0.0, 1e-7)):
        d2 = proj.cube_to_dir(face, x + dx * size, y + dy * size, size)
        f3, x3, y3 = proj.dir_to_cube(d2, size)
        assert np.linalg.norm(proj.cube_to_dir(f3, x3, y3, size) - d) < 1e-6


@PROPS
@given(unit_vectors())
def test_equirect_round_trip(d):
    assume(math.hypot(d[0], d[2]) >= 1e-9)  # the poles have no azimuth
    x, y = proj.dir_to_equirect(d, 64, 32)
    assert np.abs(proj.equirect_to_dir(x, y, 64, 32) - d).max() < 1e-12


# --- filters -------------------------------------------------------------------------------------


@PROPS
@given(images(), st.sampled_from(sat.ENCODINGS), st.data())
def test_filter_agrees_with_direct_convolution(image, encoding, data):
    order, width = kernel_for(data.draw, image.shape[0])
    tb = table(image, order, encoding, width)
    got = tb.filter(width)
    ref = sat.direct_filter(image, order, width)
    assert np.array_equal(np.isnan(got), np.isnan(ref))
    ok = ~np.isnan(ref)
    bound = tb.error_bound(width, image)
    assert np.all(np.abs(got[ok] - ref[ok]) <= bound[ok])
    if encoding == "wrap":
        assert tb.plan.step is not None
        err = np.abs(got - ref)[ok].reshape(-1, image.shape[-1])
        assert np.all(err <= tb.plan.step / 2 + 1e-12 * (np.abs(ref[ok]).max() + 1.0))


@PROPS
@given(images(), images(), st.floats(1e-2, 1e2), st.floats(1e-2, 1e2), st.data())
def test_filters_are_linear(a_img, b_img, alpha, beta, data):
    """F(alpha A + beta B) = alpha F(A) + beta F(B), within the three tables' error bounds."""
    size = min(a_img.shape[0], b_img.shape[0])
    ch = min(a_img.shape[2], b_img.shape[2])
    a, b = a_img[:size, :size, :ch], b_img[:size, :size, :ch]
    a64, b64 = a.astype(np.float64), b.astype(np.float64)
    mix = (alpha * a64 + beta * b64).astype(np.float32)
    # The float32 rounding of the mix is part of the input: compare against exact linearity of
    # the float64 mix through the direct convolution as well.
    order, width = kernel_for(data.draw, size)
    encoding = data.draw(st.sampled_from(sat.ENCODINGS))
    ta, tb_, tm = (table(x, order, encoding, width) for x in (a, b, mix))
    lhs = tm.filter(width)
    rhs = alpha * ta.filter(width) + beta * tb_.filter(width)
    ok = ~np.isnan(lhs)
    bound = (
        tm.error_bound(width, mix)
        + alpha * ta.error_bound(width, a)
        + beta * tb_.error_bound(width, b)
        + np.abs(sat.direct_filter(mix.astype(np.float64) - alpha * a64 - beta * b64, order, width))
    )
    slack = 8 * sat.U64 * (np.abs(lhs) + np.abs(rhs))  # the float64 arithmetic of this test
    assert np.all(np.abs(lhs - rhs)[ok] <= (bound + slack)[ok])


@PROPS
@given(
    st.floats(1e-6, 1e6).map(lambda v: float(np.float32(v))),
    st.integers(4, 24),
    st.sampled_from(sat.ENCODINGS),
    st.data(),
)
def test_constant_images_filter_to_the_constant(value, size, encoding, data):
    order, width = kernel_for(data.draw, size)
    image = np.full((size, size, 2), value, dtype=np.float32)
    got = table(image, order, encoding, width).filter(width)
    ok = ~np.isnan(got)
    assert ok.any() or size < order * (width - 1) + 1
    assert np.all(np.abs(got[ok] - value) <= 4 * sat.U64 * value)


@FEW
@given(images(), st.sampled_from(cpu_fast.FAST_ENCODINGS), st.data())
def test_compiled_cpu_path_builds_the_reference_tables(image, encoding, data):
    """Bit-identical for wrap; float32 tables within the float error bound of the reference."""
    order, width = kernel_for(data.draw, image.shape[0])
    plan = sat.plan_encoding(image, order, encoding, width)
    fast = cpu_fast.build_table(image, plan)
    if encoding == "wrap":
        assert np.array_equal(fast, sat.reference_table(image, plan))
    else:
        tf = sat.SatTable(fast, plan)
        got, want = tf.filter(width), sat.direct_filter(image, order, width)
        ok = ~np.isnan(want)
        assert np.all(np.abs(got - want)[ok] <= tf.error_bound(width, image)[ok])
