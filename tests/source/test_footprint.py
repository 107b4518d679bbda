"""Exact footprints of equirect sources (satbake.source.resample, native/footprint.hpp).

What is claimed, and the bound each assertion uses:

* a constant source gives exactly that constant (value = energy / area of the same polygon; the
  float32 result is the constant's float32, so the tolerance is zero);
* each texel's polygon has the texel's solid angle to within the flatness bound: every edge piece
  is straight in the chart to ``FLATNESS`` of its length, so the sliver between it and the true
  edge is under (2/3) FLATNESS of the piece's length squared; four edges: ``AREA_BOUND``;
* the six cube faces' polygons tile the sphere: their areas sum to 4 pi to rounding (shared
  edges, one polygon each side), 1e-12 relative;
* each texel's value is the mean of the pixels over its footprint: against a float64 quadrature
  of ``REFERENCE_SAMPLES``^2 sub-cells per texel that each read the pixel containing their centre,
  the difference is bounded by the share of sub-cells whose corners lie in different pixels
  (the only ones the quadrature can misjudge) plus the polygon's sliver (``AREA_BOUND``), times
  the texel's range of pixel values;
* energy: a bright pixel anywhere, any probe size 8 x 4 to 4096 x 2048 (hypothesis), keeps its
  energy in the dual-paraboloid faces to ``AREA_BOUND`` + the share of the pixel within one rim
  texel of the horizon (those texels hold both hemispheres' mean, docs/pipeline.md), and in the
  cube to ``AREA_BOUND``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from satbake import native
from satbake.geometry import paraboloid as pb
from satbake.geometry import projections as proj
from satbake.geometry.cube import gl_basis
from satbake.settings import padding_for
from satbake.source.faces import to_cube, to_dual_paraboloid

resample = native.load("resample")
FLATNESS = resample.FOOTPRINT_FLATNESS  # native/footprint.hpp kFlatness (1e-3)
AREA_BOUND = 4 * (2.0 / 3.0) * FLATNESS
REFERENCE_SAMPLES = 48


def _rotation(seed: int, mirror: bool) -> np.ndarray:
    """A seeded random rotation (QR of a Gaussian matrix), mirrored in x when asked."""
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1.0
    if mirror:
        q = q @ np.diag([-1.0, 1.0, 1.0])
    return np.ascontiguousarray(q)


def _about_x(degrees: float) -> np.ndarray:
    a = math.radians(degrees)
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


ROTATIONS = {
    "identity": np.eye(3),
    "random": _rotation(3, False),
    "random-mirrored": _rotation(4, True),
    "pole-on-the-rim": _about_x(90.0),  # the source's poles on texel corners of the rim
    "upside-down": _about_x(180.0),
}


def _faces(pixels: np.ndarray, rot: np.ndarray, size: int, padding: int):
    m = size + 2 * padding
    out = np.empty((2, m, m, 3), np.float32)
    area = np.empty((2, m, m))
    resample.paraboloid_footprints(
        np.ascontiguousarray(pixels, np.float32), rot, size, padding,
        resample.FootprintPlan(), False, out, area,
    )  # fmt: skip
    return out, area


def _cube(pixels: np.ndarray, rot: np.ndarray, size: int):
    out = np.empty((6, size, size, 3), np.float32)
    area = np.empty((6, size, size))
    resample.cube_footprints(
        np.ascontiguousarray(pixels, np.float32), rot, np.ascontiguousarray(gl_basis()), size,
        resample.FootprintPlan(), False, out, area,
    )  # fmt: skip
    return out, area


@pytest.mark.parametrize("rotation", sorted(ROTATIONS))
@pytest.mark.parametrize(("width", "size"), [(8, 16), (64, 33), (1000, 64)])
def test_a_constant_source_is_exact_and_polygons_have_the_texels_solid_angles(
    rotation, width, size
):
    rot = ROTATIONS[rotation]
    pixels = np.full((width // 2, width, 3), 0.7, np.float32)
    faces, area = _faces(pixels, rot, size, 5)
    assert np.array_equal(faces, np.full_like(faces, np.float32(0.7)))
    omega = pb.texel_solid_angles(size, 5)
    assert np.abs(area / omega - 1.0).max() <= AREA_BOUND

    cube, cube_area = _cube(pixels, rot, size)
    assert np.array_equal(cube, np.full_like(cube, np.float32(0.7)))
    assert np.abs(cube_area / proj.cube_texel_solid_angles(size) - 1.0).max() <= AREA_BOUND
    assert abs(cube_area.sum() / (4.0 * math.pi) - 1.0) <= 1e-12


def _reference(pixels: np.ndarray, rot: np.ndarray, corners_of, texels: np.ndarray):
    """(mean, bound) per texel: the REFERENCE_SAMPLES^2 quadrature and its error bound."""
    n = REFERENCE_SAMPLES
    height, width = pixels.shape[:2]
    grid = np.arange(n + 1) / n

    def pixel_of(dirs):
        d = dirs @ rot.T
        u = np.arctan2(d[..., 0], -d[..., 2]) / (2.0 * np.pi) + 0.5
        column = np.floor(u * width).astype(np.int64) % width
        theta = np.arccos(np.clip(d[..., 1], -1.0, 1.0))
        row = np.clip(np.floor(theta * height / np.pi).astype(np.int64), 0, height - 1)
        return row, column

    means, bounds = [], []
    for texel in texels:
        corner_dirs, centre_dirs, weights = corners_of(texel, grid)
        row, column = pixel_of(centre_dirs)
        values = pixels[row, column].astype(np.float64)
        mean = np.einsum("ab,abc->c", weights, values) / weights.sum()
        crow, ccol = pixel_of(corner_dirs)
        key = crow * width + ccol
        mixed = (
            (key[:-1, :-1] != key[1:, :-1])
            | (key[:-1, :-1] != key[:-1, 1:])
            | (key[:-1, :-1] != key[1:, 1:])
        )
        seen = pixels[crow, ccol].astype(np.float64).reshape(-1, 3)
        spread = seen.max(axis=0) - seen.min(axis=0)
        share = weights[mixed].sum() / weights.sum()
        means.append(mean)
        bounds.append((share + AREA_BOUND) * spread + 1e-6 * np.abs(mean))
    return np.array(means), np.array(bounds)


def _dp_corners(size: int, padding: int, face: int):
    def corners_of(texel, grid):
        j, i = texel
        s = 2.0 * (i + grid - padding) / size - 1.0
        t = 2.0 * (j + grid - padding) / size - 1.0
        tt, ss = np.meshgrid(t, s, indexing="ij")
        sc, tc = 0.5 * (ss[1:, 1:] + ss[:-1, :-1]), 0.5 * (tt[1:, 1:] + tt[:-1, :-1])
        return (
            pb.face_to_dir(face, ss, tt),
            pb.face_to_dir(face, sc, tc),
            pb.solid_angle_density(sc, tc),
        )

    return corners_of


@pytest.mark.parametrize("rotation", ["identity", "random-mirrored", "pole-on-the-rim"])
def test_each_texel_is_the_mean_of_the_pixels_over_its_footprint(rotation):
    """Random texels of both faces (padding and poles included) against the quadrature."""
    rot = ROTATIONS[rotation]
    rng = np.random.default_rng(7)
    pixels = rng.uniform(0.0, 1.0, (32, 64, 3)).astype(np.float32)
    pixels[0, 5] = pixels[31, 40] = 50.0  # bright pixels at both poles
    size, padding = 24, 4
    faces, _ = _faces(pixels, rot, size, padding)
    m = size + 2 * padding
    for face in (0, 1):
        picks = rng.integers(0, m, (40, 2))
        picks[:4] = [[m // 2, m // 2], [m // 2 - 1, m // 2 - 1], [0, 0], [m // 2, 0]]
        mean, bound = _reference(pixels, rot, _dp_corners(size, padding, face), picks)
        got = faces[face, picks[:, 0], picks[:, 1]].astype(np.float64)
        assert np.all(np.abs(got - mean) <= bound), np.max(np.abs(got - mean) - bound)


@pytest.mark.parametrize(("rotate", "flip_x"), [(0.0, False), (37.0, True)])
def test_a_real_probe_through_the_public_api(rotate, flip_x):
    """satbake.to_dual_paraboloid and faces.to_cube on a shared probe with a sharp sun,
    rotated and mirrored as loading it does: texels against the quadrature in the probe's own
    frame (Probe.world_to_source)."""
    from satbake.source.probe import load_probe
    from tests.helpers.paths import SHARED_PROBES

    probe = load_probe(SHARED_PROBES / "bpy_world_sunrise.exr", rotate=rotate, flip_x=flip_x)
    rot = np.eye(3) if probe.world_to_source is None else probe.world_to_source
    faces = to_dual_paraboloid(probe, 64, padding=9)
    assert faces.resampling == "exact-footprints" and faces.supersample == 0
    rng = np.random.default_rng(9)
    sun = np.unravel_index(np.argmax(faces.data[..., 0]), faces.data.shape[:3])
    for face in (0, 1):
        picks = rng.integers(0, faces.texels, (24, 2))
        if face == sun[0]:
            picks[0] = sun[1:]
        mean, bound = _reference(probe.pixels, rot, _dp_corners(64, 9, face), picks)
        got = faces.data[face, picks[:, 0], picks[:, 1]].astype(np.float64)
        assert np.all(np.abs(got - mean) <= bound), np.max(np.abs(got - mean) - bound)
    cube = to_cube(probe, 32)
    direct, _ = _cube(probe.pixels, np.ascontiguousarray(rot), 32)
    assert np.array_equal(cube, direct)


def test_each_cube_texel_is_the_mean_of_the_pixels_over_its_footprint():
    rot = ROTATIONS["random"]
    rng = np.random.default_rng(8)
    pixels = rng.uniform(0.0, 1.0, (32, 64, 3)).astype(np.float32)
    size = 20
    cube, _ = _cube(pixels, rot, size)
    for face in range(6):

        def corners_of(texel, grid, face=face):
            j, i = texel
            y, x = np.meshgrid(j + grid, i + grid, indexing="ij")
            yc, xc = 0.5 * (y[1:, 1:] + y[:-1, :-1]), 0.5 * (x[1:, 1:] + x[:-1, :-1])
            u, v = 2.0 * xc / size - 1.0, 2.0 * yc / size - 1.0
            weight = (1.0 + u * u + v * v) ** -1.5
            return proj.cube_to_dir(face, x, y, size), proj.cube_to_dir(face, xc, yc, size), weight

        picks = rng.integers(0, size, (12, 2))
        mean, bound = _reference(pixels, rot, corners_of, picks)
        got = cube[face, picks[:, 0], picks[:, 1]].astype(np.float64)
        assert np.all(np.abs(got - mean) <= bound), np.max(np.abs(got - mean) - bound)


def _face_size(width: int) -> int:
    """satbake.settings.auto_face_size for a width x width / 2 equirect."""
    return int(min(2048, max(64, 2 ** math.floor(math.log2(4.0 / (2.0 * math.pi / width))))))


def _row_solid_angle(row: int, height: int, width: int) -> float:
    z0, z1 = math.cos(math.pi * row / height), math.cos(math.pi * (row + 1) / height)
    return (z0 - z1) * 2.0 * math.pi / width


def _horizon_share(row: int, height: int, size: int) -> float:
    """Share of a pixel of `row` within one rim texel (2 sqrt 2 / N rad) of the horizon: its
    radiance is uniform in the chart, so the share of its z extent inside |z| <= sin(band)."""
    z0, z1 = math.cos(math.pi * row / height), math.cos(math.pi * (row + 1) / height)
    band = math.sin(2.0 * math.sqrt(2.0) / size)
    inside = max(0.0, min(z0, band) - max(z1, -band))
    return inside / (z0 - z1)


@settings(max_examples=30, deadline=None, derandomize=True)
@given(
    log_height=st.floats(2.0, 11.0),
    position=st.tuples(
        st.floats(0.0, 1.0, exclude_max=True), st.floats(0.0, 1.0, exclude_max=True)
    ),
    yaw=st.floats(0.0, 360.0),
)
@example(log_height=2.0, position=(0.0, 0.0), yaw=0.0)  # 8 x 4, a pole pixel
@example(log_height=7.0, position=(0.3, 0.0), yaw=0.0)  # 256 x 128, row 0 (the case)
@example(log_height=11.0, position=(0.7, 0.0), yaw=0.0)  # 4096 x 2048, row 0
@example(log_height=11.0, position=(0.2, 0.9999), yaw=33.0)  # 4096 x 2048, the last row
@example(log_height=11.0, position=(0.5, 0.5), yaw=0.0)  # 4096 x 2048, on the horizon
def test_a_bright_pixel_anywhere_keeps_its_energy(log_height, position, yaw):
    height = round(2.0**log_height)
    width = 2 * height
    column, row = int(position[0] * width), int(position[1] * height)
    size = _face_size(width)
    padding = padding_for(3, max(1, size // 8))
    pixels = np.zeros((height, width, 3), np.float32)
    pixels[row, column] = 1e5
    pixels[..., 1] = 1.0  # green: a constant background, the bright pixel on top of it
    pixels[row, column, 1] = 1e5
    a = math.radians(yaw)
    rot = np.array(
        [[math.cos(a), 0.0, -math.sin(a)], [0.0, 1.0, 0.0], [math.sin(a), 0.0, math.cos(a)]]
    )
    bright = 1e5 * _row_solid_angle(row, height, width)
    background = 4.0 * math.pi - _row_solid_angle(row, height, width)

    faces, _ = _faces(pixels, rot, size, padding)
    disc = pb.disc_solid_angles(size, padding)
    energy = sum(np.einsum("ji,jic->c", disc, faces[f].astype(np.float64)) for f in (0, 1))
    share = _horizon_share(row, height, size)
    assert abs(energy[0] / bright - 1.0) <= AREA_BOUND + share
    assert abs(energy[1] - bright - background) <= (AREA_BOUND + share) * bright + 1e-6 * background

    cube_size = max(16, size // 2)
    cube, _ = _cube(pixels, rot, cube_size)
    omega = proj.cube_texel_solid_angles(cube_size)
    cube_energy = sum(np.einsum("ji,jic->c", omega, cube[f].astype(np.float64)) for f in range(6))
    assert abs(cube_energy[0] / bright - 1.0) <= AREA_BOUND


def _axis_rotation(axis, degrees: float) -> np.ndarray:
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    a = math.radians(degrees)
    return np.ascontiguousarray(np.eye(3) + math.sin(a) * cross + (1 - math.cos(a)) * cross @ cross)


@pytest.mark.parametrize("degrees", [90.0, 270.0])
def test_a_texel_holding_both_poles_is_its_own_footprint(degrees):
    """A one-texel face covers more than a hemisphere; turned so both source poles lie inside,
    its boundary goes round neither: its area and mean are still its own (found by an
    adversarial pass: the complement, area A - 4 pi, came back)."""
    rot = _axis_rotation((1.0, 0.0, 1.0), degrees)
    pixels = np.zeros((64, 128, 3), np.float32)
    pixels[:, :64] = 1.0
    faces, area = _faces(pixels, rot, 1, 0)
    assert np.abs(area / pb.texel_solid_angles(1, 0) - 1.0).max() <= AREA_BOUND
    for face in (0, 1):
        mean, bound = _reference(pixels, rot, _dp_corners(1, 0, face), np.array([[0, 0]]))
        assert abs(faces[face, 0, 0, 0] - mean[0, 0]) <= bound[0, 0]


def test_the_kernels_refuse_arrays_of_the_wrong_shape():
    pixels = np.ones((8, 16, 3), np.float32)
    rot, basis = np.eye(3), np.ascontiguousarray(gl_basis())
    empty = np.zeros(0)
    cases = [
        (np.ones((8, 16, 4), np.float32), np.empty((2, 10, 10, 3), np.float32), empty),  # RGBA
        (pixels, np.empty((2, 9, 10, 3), np.float32), empty),  # out of another grid
        (pixels, np.empty((2, 10, 10, 3), np.float32), np.empty(5)),  # area too small
    ]
    for source, out, area in cases:
        with pytest.raises(ValueError):
            resample.paraboloid_footprints(
                source, rot, 8, 1, resample.FootprintPlan(), False, out, area
            )
    plan = resample.FootprintPlan()
    resample.cube_footprints(
        pixels, rot, basis, 8, plan, True, np.empty((6, 8, 8, 3), np.float32), empty
    )
    with pytest.raises(ValueError, match="another grid"):  # a plan replayed on another size
        resample.cube_footprints(
            pixels, rot, basis, 4, plan, False, np.empty((6, 4, 4, 3), np.float32), empty
        )
