"""The renderer's lookup that ``satbake verify`` samples at random directions
(:mod:`satbake.geometry.sampling`), against answers known independently of it, and verify's
per-direction metric.

Bounds used below (h = the texel side in face coordinates, u = 2^-53):

* bilinear interpolation of a C^2 function f on a grid of side h is within
  ``h^2 / 8 (sup |f_ss| + sup |f_tt|)`` of f (linear interpolation along each axis errs by at most
  ``h^2 / 8 sup |f''|``, and interpolating an error along the other axis does not enlarge it); the
  seam blend is a convex combination of two such reads, so it keeps the larger bound;
* the sups are of the analytic second derivatives of the face maps, sampled 8 times per texel
  over the region the reads touch, plus 10 % for the sup between samples (the third derivatives
  are O(1) there, the sampling step h / 8);
* a constant comes back up to rounding: each lerp ``a (1 - f) + b f`` with ``a = b`` rounds 3
  times (1 - f, the products, the sum: 3u relative); two lerps per face read and the seam blend
  make 9u.
"""

from __future__ import annotations

import numpy as np

from satbake.check.verify import FLOOR, direction_error
from satbake.geometry import paraboloid as pb
from satbake.geometry import projections as proj
from satbake.geometry import sampling
from satbake.geometry.cube import gl_basis
from satbake.runtime.spec import SEAM_TEXELS
from tests.helpers import runtime_eval
from tests.helpers.probes import random_dirs

U = 2.0**-53
N, P = 32, 2  # dual-paraboloid faces as small as bakes make them (irradiance N = 32, P >= 1)
S = 16  # cube faces
B = np.array([[1.0, 0.2, -0.3], [0.5, -1.0, 0.1], [-0.3, 0.4, 1.0]])  # f(d) = 2 + d B (RGB)


def linear(d: np.ndarray) -> np.ndarray:
    return np.asarray(2.0 + d @ B)


def _dp_faces(f, size: int = N, padding: int = P) -> np.ndarray:
    c = pb.coordinates(size, padding)
    t, s = np.meshgrid(c, c, indexing="ij")
    return np.stack([f(pb.face_to_dir(face, s, t)) for face in (pb.FRONT, pb.BACK)])


def _cube_faces(f, size: int = S) -> np.ndarray:
    face, j, i = np.meshgrid(np.arange(6), np.arange(size), np.arange(size), indexing="ij")
    return np.asarray(f(proj.cube_to_dir(face, i + 0.5, j + 0.5, size)))


def _eps(size: int = N) -> float:
    return 2.0 * SEAM_TEXELS / size


def _dp_second_derivatives(s: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """d_ss and d_tt ``[..., 3]`` of the front map d = (2s, 1 - r2, 2t) / q, q = 1 + r2 (the back
    face's map is the same with y negated: :func:`_bilinear_bound` ``flip_y``)."""
    q = 1.0 + s * s + t * t
    d_ss = np.stack(
        [
            -12 * s / q**2 + 16 * s**3 / q**3,
            -4 / q**2 + 16 * s**2 / q**3,
            -4 * t / q**2 + 16 * s**2 * t / q**3,
        ],
        axis=-1,
    )
    d_tt = np.stack(
        [
            -4 * s / q**2 + 16 * t**2 * s / q**3,
            -4 / q**2 + 16 * t**2 / q**3,
            -12 * t / q**2 + 16 * t**3 / q**3,
        ],
        axis=-1,
    )
    return d_ss, d_tt


def _bilinear_bound(d_ss: np.ndarray, d_tt: np.ndarray, h: float, flip_y: bool) -> np.ndarray:
    """Per channel ``h^2 / 8 (sup |(d B)_ss| + sup |(d B)_tt|)``, +10 % (module docstring)."""
    sign = np.array([1.0, -1.0 if flip_y else 1.0, 1.0])
    sup_ss = np.abs((d_ss * sign) @ B).reshape(-1, 3).max(axis=0)
    sup_tt = np.abs((d_tt * sign) @ B).reshape(-1, 3).max(axis=0)
    return np.asarray(1.1 * h * h / 8.0 * (sup_ss + sup_tt))


def test_dual_paraboloid_lookup_returns_a_constant_to_rounding():
    dirs = random_dirs(np.random.default_rng(0), 20000)
    for value in (0.75, 0.3, 12345.678):
        got = sampling.dual_paraboloid_lookup(
            np.full((2, N + 2 * P, N + 2 * P, 3), value), P, dirs, _eps()
        )
        assert np.abs(got - value).max() <= 9 * U * value


def test_dual_paraboloid_lookup_reproduces_a_linear_function_within_the_bilinear_bound():
    """Faces holding f(d) = 2 + d B at their texel centres (padding included, as bakes fill it):
    the lookup at 20000 directions, seam band included, is within the interpolation bound of f,
    and the bound is not vacuous (the worst error is over a tenth of it)."""
    h = 2.0 / N
    reach = 1.0 + 3.0 * h  # reads at r <= 1 + eps (= 1 + h) touch texels within sqrt(2) h more
    grid = np.linspace(-reach, reach, int(8 * 2 * reach / h) + 1)
    s, t = np.meshgrid(grid, grid, indexing="ij")
    d_ss, d_tt = _dp_second_derivatives(s, t)
    bound = np.maximum(_bilinear_bound(d_ss, d_tt, h, False), _bilinear_bound(d_ss, d_tt, h, True))
    dirs = random_dirs(np.random.default_rng(1), 20000)
    band = np.random.default_rng(2).uniform(-_eps(), _eps(), 2000)  # 2000 more in the seam band
    ring = random_dirs(np.random.default_rng(3), 2000)
    ring[:, 1] = band * np.linalg.norm(ring[:, [0, 2]], axis=1) / np.sqrt(1 - band**2)
    dirs = np.concatenate([dirs, ring / np.linalg.norm(ring, axis=1, keepdims=True)])
    err = np.abs(sampling.dual_paraboloid_lookup(_dp_faces(linear), P, dirs, _eps()) - linear(dirs))
    assert (err <= bound).all(), (err.max(axis=0), bound)
    assert (err.max(axis=0) > 0.1 * bound).all(), (err.max(axis=0), bound)


def test_dual_paraboloid_lookup_is_the_runtime_shaders_diffuse_read():
    """The same definition as the render tests' float64 evaluator of ``satbake_diffuse``
    (tests/helpers/runtime_eval.py, written separately): equal to 1e-14 relative (both float64,
    the same operations in a different order)."""
    faces = np.random.default_rng(4).uniform(0.5, 2.0, (2, N + 2 * P, N + 2 * P, 3))
    dirs = random_dirs(np.random.default_rng(5), 5000)
    ours = sampling.dual_paraboloid_lookup(faces, P, dirs, _eps())
    theirs = runtime_eval.diffuse(faces, N, P, dirs).value
    assert np.abs(ours - theirs).max() <= 1e-14 * np.abs(theirs).max()


def test_seam_blend_is_continuous_across_the_horizon():
    """Faces of independent random texels (so the two faces disagree at the rim by O(1)): the
    lookup just above and just below y = 0 (y = +-delta, x and z kept) differs by at most its
    Lipschitz bound 2.5 N V 2 delta (front weight slope 1 / (2 eps) = N / 4 times |F - B| <= 2V,
    plus each read's slope: |ds/dy| <= 1, N / 2 texels per unit s, two axes, neighbour
    differences <= 2V, with V the largest texel), while a hard switch at y = 0 would jump by
    the faces' disagreement there."""
    faces = np.random.default_rng(6).uniform(0.0, 1.0, (2, N + 2 * P, N + 2 * P, 3))
    azimuth = np.random.default_rng(7).uniform(0, 2 * np.pi, 500)
    delta = 1e-7
    values = []
    for y in (delta, -delta):
        d = np.stack([np.cos(azimuth), np.full_like(azimuth, y), np.sin(azimuth)], axis=-1)
        values.append(sampling.dual_paraboloid_lookup(faces, P, d, _eps()))
    jump = np.abs(values[0] - values[1]).max()
    assert jump <= 2.5 * N * 1.0 * 2 * delta
    d0 = np.stack([np.cos(azimuth), np.zeros_like(azimuth), np.sin(azimuth)], axis=-1)
    front = pb.bilinear(faces[0], *pb.dir_to_st(pb.FRONT, d0), P)
    back = pb.bilinear(faces[1], *pb.dir_to_st(pb.BACK, d0), P)
    assert np.abs(front - back).max() > 0.1  # what a switch without the blend would jump by


def test_seam_blend_reads_one_face_outside_the_band():
    """Outside |y| < eps the shader reads one face only: the lookup equals that face's
    bilinear read (the other face's weight is exactly 0)."""
    faces = np.random.default_rng(8).uniform(0.0, 1.0, (2, N + 2 * P, N + 2 * P, 3))
    dirs = random_dirs(np.random.default_rng(9), 4000)
    dirs = dirs[np.abs(dirs[:, 1]) >= _eps()]
    got = sampling.dual_paraboloid_lookup(faces, P, dirs, _eps())
    face, s, t = pb.dir_to_face(dirs)
    for f in (pb.FRONT, pb.BACK):
        on = face == f
        # (the lookup normalises its input as the shader does: an ulp of direction, 1e-13 here)
        np.testing.assert_allclose(got[on], pb.bilinear(faces[f], s[on], t[on], P), rtol=1e-13)


def test_cube_lookup_returns_a_constant_to_rounding():
    """Corners are the mean of three equal taps (two roundings, 2u) inside the same bilinear
    read (6u): within 8u."""
    dirs = random_dirs(np.random.default_rng(10), 20000)
    for value in (0.75, 0.3, 12345.678):
        got = sampling.cube_lookup(np.full((6, S, S, 3), value), dirs)
        assert np.abs(got - value).max() <= 8 * U * value


def test_cube_lookup_reproduces_a_linear_function_within_its_bounds():
    """Cube faces holding f(d) = 2 + d B at their texel centres.  Where all four taps lie on the
    face (pixel in [1/2, S - 1/2] on both axes) the error is within the bilinear bound of
    f(v / |v|), v = major + sc e_s + tc e_t (h = 2 / S); elsewhere a tap is a neighbour's texel,
    whose direction is within a texel diagonal of the extended-plane position the interpolation
    assumes (chord < 2 sqrt(2) / S), which adds at most that times |B| (max column L1)."""
    h = 2.0 / S
    grid = np.linspace(-1.0 - h, 1.0 + h, int(8 * (2 + 2 * h) / h) + 1)
    sc, tc = np.meshgrid(grid, grid, indexing="ij")
    q = 1.0 + sc * sc + tc * tc
    bound = np.zeros(3)
    for major, e_s, e_t in gl_basis():
        v = major + sc[..., None] * e_s + tc[..., None] * e_t
        # d = v q^(-1/2): d_ss = -2 e_s sc q^(-3/2) - v q^(-3/2) + 3 v sc^2 q^(-5/2), likewise t
        d_ss = (-2 * e_s * sc[..., None] - v) / q[..., None] ** 1.5 + 3 * v * (sc**2 / q**2.5)[
            ..., None
        ]
        d_tt = (-2 * e_t * tc[..., None] - v) / q[..., None] ** 1.5 + 3 * v * (tc**2 / q**2.5)[
            ..., None
        ]
        bound = np.maximum(bound, _bilinear_bound(d_ss, d_tt, h, False))
    dirs = random_dirs(np.random.default_rng(11), 20000)
    err = np.abs(sampling.cube_lookup(_cube_faces(linear), dirs) - linear(dirs))
    _, x, y = proj.dir_to_cube(dirs, S)
    inside = (np.minimum(x, y) >= 0.5) & (np.maximum(x, y) <= S - 0.5)
    assert (err[inside] <= bound).all(), (err[inside].max(axis=0), bound)
    assert (err[inside].max(axis=0) > 0.1 * bound).all()
    edge = bound + 2.0 * np.sqrt(2.0) / S * np.abs(B).sum(axis=0)
    assert (err[~inside] <= edge).all(), (err[~inside].max(axis=0), edge)


def _edge_points(count: int, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    """For each of the 12 cube edges, ``count`` pairs of directions a small angle either side of
    it, at least two texels from its corners."""
    pairs = []
    delta = 1e-7
    along = rng.uniform(-1.0 + 4.0 / S, 1.0 - 4.0 / S, count)
    for a in range(3):
        for b in range(a + 1, 3):
            c = 3 - a - b
            for sa in (-1.0, 1.0):
                for sb in (-1.0, 1.0):
                    sides = []
                    for shift in (delta, -delta):
                        p = np.zeros((count, 3))
                        p[:, a], p[:, b], p[:, c] = sa * (1 + shift), sb * (1 - shift), along
                        sides.append(p / np.linalg.norm(p, axis=1, keepdims=True))
                    pairs.append((sides[0], sides[1]))
    return pairs


def test_seamless_cube_filtering_is_continuous_across_every_face_edge():
    """Random faces: either side of each of the 12 edges (a 2e-7 step across it, which changes
    the face read) the lookups differ by at most the read's Lipschitz bound 4 S V delta' (S / 2
    texels per unit sc, sc changing twice as fast as the angle at an edge, two axes, neighbour
    differences <= 2 V), delta' the angle between the pair; a per-face bilinear read clamped
    at the face edge (no seamless filtering) would jump by the faces' difference there."""
    faces = np.random.default_rng(12).uniform(0.0, 1.0, (6, S, S, 3))
    pairs = _edge_points(200, np.random.default_rng(13))
    assert len(pairs) == 12
    for one, other in pairs:
        f1, _, _ = proj.dir_to_cube(one, S)
        f2, _, _ = proj.dir_to_cube(other, S)
        assert (f1 != f2).all()  # the pair straddles the edge
        angle = np.arccos(np.clip(np.sum(one * other, axis=1), -1, 1)).max()
        jump = np.abs(sampling.cube_lookup(faces, one) - sampling.cube_lookup(faces, other)).max()
        assert jump <= 4 * S * 1.0 * angle * 1.01, jump
        clamped = []
        for d in (one, other):
            face, x, y = proj.dir_to_cube(d, S)
            clamped.append(
                np.stack(
                    [
                        pb.bilinear(faces[f], 2 * xx / S - 1, 2 * yy / S - 1)
                        for f, xx, yy in zip(face, x, y, strict=True)
                    ]
                )
            )
        assert np.abs(clamped[0] - clamped[1]).max() > 0.05  # the seam a clamped read shows


def test_seamless_border_takes_the_neighbours_edge_texels():
    """Each face's border texel is the neighbour's texel nearest to it: with every texel holding
    its own centre direction, a border texel's direction is within one texel (2 / S rad, a
    generous bound on the half-diagonal plus the half-texel offset) of the extended position."""
    bordered = sampling.seamless_border(_cube_faces(lambda d: d))
    for face in range(6):
        k = np.arange(S)
        for col, row in (
            (np.full(S, -1), k),
            (np.full(S, S), k),
            (k, np.full(S, -1)),
            (k, np.full(S, S)),
        ):
            ideal = proj.cube_to_dir(face, col + 0.5, row + 0.5, S)
            got = bordered[face, row + 1, col + 1]
            assert np.linalg.norm(got - ideal, axis=1).max() < 2.0 / S


def test_direction_error_uses_the_floor_only_where_the_truth_is_small():
    """|got - truth|_1 / max(|truth|_1, FLOOR mean |truth|_1): a dark direction is measured
    against the floor, a bright one against itself."""
    truth = np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [2.0, 2.0, 2.0], [1e-3, 0.0, 0.0]])
    got = truth + 0.01
    mean = np.abs(truth).sum(axis=1).mean()  # (3 + 0 + 6 + 0.001) / 4
    err = direction_error(got, truth)
    np.testing.assert_allclose(
        err, [0.03 / 3, 0.03 / (FLOOR * mean), 0.03 / 6, 0.03 / (FLOOR * mean)], rtol=1e-13
    )
    assert FLOOR == 0.05
    np.testing.assert_allclose(direction_error(got, truth, floor=0.0)[[0, 2]], [0.01, 0.005])
