"""Projection maths: round trips, the conventions written out by hand, and the cube layouts."""

from __future__ import annotations

import numpy as np
import pytest

from satbake.geometry import projections as proj
from tests.helpers.probes import cube_faces, random_dirs

ROUND_TRIP = 1e-12  # float64 with a few transcendental functions: ~1e-15, far inside this

S = 16  # face / disc size for the coordinate tests
AXES = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)


def _unit(*v: float) -> np.ndarray:
    a = np.array(v, dtype=np.float64)
    return a / np.linalg.norm(a)


def _special_dirs() -> np.ndarray:
    """Axes, cube edges and corners, the equirect seam (phi = +-pi) and near-pole directions."""
    edges = [
        _unit(*e)
        for e in np.array(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1])).T.reshape(-1, 3)
        if any(e)
    ]
    seam = [_unit(1e-17, 0.3, 1.0), _unit(-1e-17, 0.3, 1.0), _unit(1e-9, 1.0, 1e-9)]
    return np.vstack([AXES, *edges, *seam])


def _sphere(rng: np.random.Generator) -> np.ndarray:
    return np.vstack([random_dirs(rng, 20000), _special_dirs()])


# --- direction -> coordinates -> direction -------------------------------------------------------


def test_equirect_round_trip(rng):
    """dir -> (x, y) -> dir; guards atan2/acos argument order and the seam at phi = +-pi."""
    d = _sphere(rng)
    x, y = proj.dir_to_equirect(d, 64, 32)
    assert np.abs(proj.equirect_to_dir(x, y, 64, 32) - d).max() < ROUND_TRIP


def test_cube_round_trip(rng):
    """dir -> (face, x, y) -> dir, including the edges and corners where faces meet."""
    d = _sphere(rng)
    face, x, y = proj.dir_to_cube(d, S)
    assert np.abs(proj.cube_to_dir(face, x, y, S) - d).max() < ROUND_TRIP
    assert x.min() >= 0.0 and x.max() <= S and y.min() >= 0.0 and y.max() <= S


def test_angular_round_trip(rng):
    d = _sphere(rng)
    x, y = proj.dir_to_angular(d, S)
    assert np.abs(proj.angular_to_dir(x, y, S) - d).max() < ROUND_TRIP


def test_mirrorball_round_trip(rng):
    """Away from the rim: near -Z the map squeezes a whole hemisphere-cap into r ~ 1, where the
    coordinates only carry ~sqrt(eps) of the direction (1e-12 holds for z > -0.999)."""
    d = _sphere(rng)
    d = d[d[:, 2] > -0.999]
    x, y = proj.dir_to_mirrorball(d, S)
    assert np.abs(proj.mirrorball_to_dir(x, y, S) - d).max() < ROUND_TRIP


# --- coordinates -> direction -> coordinates -----------------------------------------------------


def test_equirect_coords_round_trip(rng):
    x = rng.uniform(1e-6, 64.0, 5000)
    y = rng.uniform(1e-3, 32.0 - 1e-3, 5000)  # away from the poles, where x is undefined
    x2, y2 = proj.dir_to_equirect(proj.equirect_to_dir(x, y, 64, 32), 64, 32)
    assert np.abs(x2 - x).max() < 1e-10 and np.abs(y2 - y).max() < 1e-10


def test_cube_coords_round_trip(rng):
    face = rng.integers(0, 6, 5000)
    x, y = rng.uniform(1e-9, S - 1e-9, (2, 5000))
    f2, x2, y2 = proj.dir_to_cube(proj.cube_to_dir(face, x, y, S), S)
    assert (f2 == face).all()
    assert np.abs(x2 - x).max() < 1e-12 and np.abs(y2 - y).max() < 1e-12


@pytest.mark.parametrize("name", ["angular", "mirrorball"])
def test_disc_coords_round_trip(rng, name):
    to_dir = getattr(proj, f"{name}_to_dir")
    to_xy = getattr(proj, f"dir_to_{name}")
    r = np.sqrt(rng.uniform(0.0, 0.99**2, 5000))
    a = rng.uniform(0.0, 2.0 * np.pi, 5000)
    x, y = S / 2 * (1 + r * np.cos(a)), S / 2 * (1 - r * np.sin(a))
    x2, y2 = to_xy(to_dir(x, y, S), S)
    assert np.abs(x2 - x).max() < 1e-9 and np.abs(y2 - y).max() < 1e-9


def test_cube_seams_shared(rng):
    """A point on a face edge is the same direction as the matching point of the neighbour face."""
    t = rng.uniform(0.0, S, 200)
    for face in range(6):
        for x, y in ((0 * t, t), (S + 0 * t, t), (t, 0 * t), (t, S + 0 * t)):
            d = proj.cube_to_dir(face, x, y, S)
            other, ox, oy = proj.dir_to_cube(d, S)
            assert np.abs(proj.cube_to_dir(other, ox, oy, S) - d).max() < ROUND_TRIP
            on_edge = np.minimum(np.minimum(ox, S - ox), np.minimum(oy, S - oy))
            assert on_edge.max() < 1e-12  # the neighbour's point is on its edge too


# --- the conventions, written out by hand --------------------------------------------------------


def test_equirect_conventions():
    """conventions.md section 2: centre column -Z, +X right of centre, row 0 looks up."""
    w, h = 8, 4
    cases = {
        (4, 2): (0, 0, -1),
        (6, 2): (1, 0, 0),
        (2, 2): (-1, 0, 0),
        (0, 2): (0, 0, 1),
        (4, 0): (0, 1, 0),
        (4, 4): (0, -1, 0),
    }
    for (x, y), expected in cases.items():
        np.testing.assert_allclose(proj.equirect_to_dir(x, y, w, h), expected, atol=1e-15)


def test_cube_gl_table():
    """OpenGL 4.6 table 8.19 worked by hand: d = (ma, a, b) with s = (sc/|ma| + 1)/2 etc."""
    cases = [  # direction, face, s, t
        ((1.0, 0.5, 0.25), 0, (1 - 0.25) / 2, (1 - 0.5) / 2),  # +X: sc = -z, tc = -y
        ((-1.0, 0.5, 0.25), 1, (1 + 0.25) / 2, (1 - 0.5) / 2),  # -X: sc = +z, tc = -y
        ((0.25, 1.0, 0.5), 2, (1 + 0.25) / 2, (1 + 0.5) / 2),  # +Y: sc = +x, tc = +z
        ((0.25, -1.0, 0.5), 3, (1 + 0.25) / 2, (1 - 0.5) / 2),  # -Y: sc = +x, tc = -z
        ((0.25, 0.5, 1.0), 4, (1 + 0.25) / 2, (1 - 0.5) / 2),  # +Z: sc = +x, tc = -y
        ((0.25, 0.5, -1.0), 5, (1 - 0.25) / 2, (1 - 0.5) / 2),  # -Z: sc = -x, tc = -y
    ]
    for d, face, s, t in cases:
        f, x, y = proj.dir_to_cube(_unit(*d), 1)
        assert (int(f), float(x), float(y)) == pytest.approx((face, s, t), abs=1e-15)


def test_angular_conventions():
    """Debevec angular map: centre -Z, rim +Z, half radius the horizon, image right = +X."""
    c = S / 2
    cases = {
        (c, c): (0, 0, -1),
        (c + S / 4, c): (1, 0, 0),
        (c, c - S / 4): (0, 1, 0),
        (c - S / 4, c): (-1, 0, 0),
        (S, c): (0, 0, 1),
    }
    for (x, y), expected in cases.items():
        np.testing.assert_allclose(proj.angular_to_dir(x, y, S), expected, atol=1e-15)


def test_mirrorball_conventions():
    """Mirror ball seen from +Z: centre reflects +Z, r = sin 45deg the horizon, rim reflects -Z."""
    c, q = S / 2, S / 2 * np.sqrt(0.5)
    cases = {(c, c): (0, 0, 1), (c + q, c): (1, 0, 0), (c, c - q): (0, 1, 0), (c, 0): (0, 0, -1)}
    for (x, y), expected in cases.items():
        np.testing.assert_allclose(proj.mirrorball_to_dir(x, y, S), expected, atol=1e-15)


def test_mirrorball_is_a_reflection(rng):
    """The direction is the view ray -Z reflected about the sphere normal (u, v, sqrt(1 - r^2))."""
    u, v = rng.uniform(-0.7, 0.7, (2, 500))
    n = np.stack([u, v, np.sqrt(1 - u * u - v * v)], -1)
    ray = np.array([0.0, 0.0, -1.0])
    reflected = ray - 2 * (n @ ray)[:, None] * n
    d = proj.mirrorball_to_dir(S / 2 * (1 + u), S / 2 * (1 - v), S)
    assert np.abs(d - reflected).max() < ROUND_TRIP


def test_outside_disc_maps_to_rim():
    np.testing.assert_allclose(proj.angular_to_dir(0.0, 0.0, S), [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(proj.mirrorball_to_dir(0.0, 0.0, S), [0, 0, -1], atol=1e-15)


def test_cube_texel_solid_angles():
    """Exact texel solid angles: six faces make 4 pi; a texel agrees with a fine midpoint sum."""
    w = proj.cube_texel_solid_angles(8)
    assert abs(6 * w.sum() - 4 * np.pi) < 1e-13
    a = np.linspace(-1, -0.75, 2001)[:-1] + 0.25 / 4000  # texel [0, 0] spans [-1, -0.75]^2
    u, v = np.meshgrid(a, a)
    fine = ((1 + u * u + v * v) ** -1.5).sum() * (0.25 / 2000) ** 2
    assert w[0, 0] == pytest.approx(fine, rel=1e-6)


# --- cube layouts --------------------------------------------------------------------------------


@pytest.mark.parametrize("layout", sorted(proj.LAYOUTS))
def test_layout_round_trip(rng, layout):
    faces = rng.random((6, 4, 4, 3)).astype(np.float32)
    image = proj.faces_to_layout(faces, layout)
    grid = proj.LAYOUTS[layout]
    assert image.shape == (grid.rows * 4, grid.columns * 4, 3)
    assert proj.layout_face_size(layout, image.shape[1], image.shape[0]) == 4
    assert np.array_equal(proj.layout_to_faces(image, layout), faces)


def _tile_centre(image: np.ndarray, size: int, col: int, row: int) -> np.ndarray:
    """Mean of the four texels around a tile's centre (exactly the face axis for f(d) = d)."""
    r, c = row * size + size // 2, col * size + size // 2
    return image[r - 1 : r + 1, c - 1 : c + 1].mean(axis=(0, 1))


@pytest.mark.parametrize(
    ("layout", "tiles"),
    [
        ("cross-h", {(1, 1): 4, (0, 1): 1, (2, 1): 0, (3, 1): 5, (1, 0): 2, (1, 2): 3}),
        ("cross-v", {(1, 1): 4, (0, 1): 1, (2, 1): 0, (1, 3): 5, (1, 0): 2, (1, 2): 3}),
        ("strip-h", {(f, 0): f for f in range(6)}),
        ("strip-v", {(0, f): f for f in range(6)}),
    ],
)
def test_layout_tiles(layout, tiles):
    """Each tile of the documented pictures holds the face whose axis its centre looks along."""
    size = 8
    image = proj.faces_to_layout(cube_faces(lambda d: d, size), layout)
    for (col, row), face in tiles.items():
        centre = _tile_centre(image, size, col, row)
        assert np.abs(centre / np.linalg.norm(centre) - AXES[face]).max() < 1e-6, (col, row)


@pytest.mark.parametrize("layout", ["cross-h", "cross-v"])
def test_cross_is_an_unfolding(layout):
    """Across every edge between two used tiles the image stays continuous (a wrongly oriented
    or swapped face would jump by O(1)); f(d) = d moves at most one texel angle per pixel."""
    size = 16
    image = proj.faces_to_layout(cube_faces(lambda d: d, size), layout)
    grid = proj.LAYOUTS[layout]
    used = {(c, r) for c, r, _, _ in grid.tiles}
    step = 2.0 / size  # largest angle between neighbouring texel centres (at a face centre)
    seams = 0
    for c, r in used:
        if (c + 1, r) in used:
            left, right = (
                image[r * size : (r + 1) * size, (c + 1) * size - 1],
                image[r * size : (r + 1) * size, (c + 1) * size],
            )
            assert np.abs(left - right).max() < step, (layout, c, r, "right")
            seams += 1
        if (c, r + 1) in used:
            top, bottom = (
                image[(r + 1) * size - 1, c * size : (c + 1) * size],
                image[(r + 1) * size, c * size : (c + 1) * size],
            )
            assert np.abs(top - bottom).max() < step, (layout, c, r, "below")
            seams += 1
    assert seams == 5


def test_exr_cube_matches_imfenvmap_diagram():
    """OpenEXR's cube strip (ImfEnvmap.h): the corner each face tile shows top-left / bottom-right.

    Corners numbered as in the header: bit 0 = +x, bit 1 = +y, bit 2 = +z.
    """
    corners = {0: (3, 5), 1: (6, 0), 2: (6, 3), 3: (0, 5), 4: (7, 4), 5: (2, 1)}
    size = 8
    image = proj.faces_to_layout(cube_faces(lambda d: d, size), "exr-cube")
    for face, (top_left, bottom_right) in corners.items():
        tile = image[face * size : (face + 1) * size]
        for pixel, corner in ((tile[0, 0], top_left), (tile[-1, -1], bottom_right)):
            expected = [1 if corner & bit else -1 for bit in (1, 2, 4)]
            assert np.array_equal(np.sign(pixel), expected), (face, corner, pixel)


def test_layout_face_size_rejects_misfits():
    assert proj.layout_face_size("cross-h", 64, 48) == 16
    assert proj.layout_face_size("cross-h", 63, 48) is None
    assert proj.layout_face_size("strip-v", 8, 47) is None
    assert proj.layout_face_size("cross-v", 2, 3) is None


@pytest.mark.parametrize("size", [1, 2, 5, 16, 33])
def test_cached_texel_directions_are_cube_to_dir_at_the_centres(size):
    """satbake.geometry.cube.texel_directions (compiled) is cube_to_dir at every texel centre,
    bit for bit, unit length, and read-only."""
    from satbake.geometry import cube

    dirs = cube.texel_directions(size)
    assert np.array_equal(dirs, cube.cube_directions(size, 1)[:, :, :, 0])
    assert np.allclose(np.linalg.norm(dirs, axis=-1), 1.0, rtol=0, atol=4e-16)
    assert not dirs.flags.writeable
