"""Spherical harmonics with reflection symmetry (satbake.prefilter.sh) against the plain kernels.

Both sides are float64 sums of ``(lmax + 1)^2`` terms; they differ only in summation order, so
each comparison allows ``64 eps x sum_k |c_k Y_k|`` (the standard bound for reordered float
sums, ``n eps`` with n up to 1089 terms, taken per point as a multiple of the absolute sum).
"""

from __future__ import annotations

import numpy as np
import pytest

from satbake.geometry import cube
from satbake.geometry import paraboloid as pb
from satbake.prefilter import sh

EPS = np.finfo(np.float64).eps


def _bound(coeffs: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """``64 eps sum_k |c_k| |Y_k(d)|`` per point and channel (module docstring)."""
    lmax = int(np.sqrt(coeffs.shape[0])) - 1
    return 64 * EPS * (np.abs(sh.sh_basis(dirs, lmax)) @ np.abs(coeffs))


def _face_dirs(size: int, padding: int) -> np.ndarray:
    c = pb.coordinates(size, padding)
    t, s = np.meshgrid(c, c, indexing="ij")
    return np.stack([pb.face_to_dir(f, s, t) for f in (pb.FRONT, pb.BACK)])


@pytest.mark.parametrize("lmax", [0, 1, 5, 32])
@pytest.mark.parametrize(("size", "padding"), [(8, 1), (9, 1), (16, 0), (7, 0)])
def test_faces_evaluation_is_the_plain_evaluation(rng, lmax, size, padding):
    """Every texel of both faces, even and odd grids (an odd grid's centre line is its own
    mirror), padding included."""
    coeffs = rng.normal(size=((lmax + 1) ** 2, 3))
    dirs = _face_dirs(size, padding)
    got = sh.sh_evaluate_faces(coeffs, size, padding)
    assert got.shape == (2, size + 2 * padding, size + 2 * padding, 3)
    assert np.all(np.abs(got - sh.sh_evaluate(coeffs, dirs)) <= _bound(coeffs, dirs))


@pytest.mark.parametrize("size", [1, 4, 5, 16])
def test_cube_evaluation_is_the_plain_evaluation(rng, size):
    coeffs = rng.normal(size=(33**2, 2))
    dirs = cube.texel_directions(size)
    got = sh.sh_evaluate_cube(coeffs, size)
    assert np.all(np.abs(got - sh.sh_evaluate(coeffs, dirs)) <= _bound(coeffs, dirs))


@pytest.mark.parametrize("size", [2, 4, 16])
def test_cube_reflections_cover_every_texel_once(size):
    """Even cube faces: no texel centre has a zero coordinate, so the octant's texels and their
    8 reflections are every texel exactly once, and each index holds the reflected direction."""
    dirs, index = sh.cube_reflections(size)
    assert np.array_equal(np.sort(index.ravel()), np.arange(6 * size * size))
    every = cube.texel_directions(size).reshape(-1, 3)
    for p in range(sh.REFLECTIONS):
        sign = np.array([(-1) ** (p & 1), (-1) ** (p >> 1 & 1), (-1) ** (p >> 2 & 1)])
        assert np.allclose(every[index[p]], dirs * sign, atol=1e-15)


@pytest.mark.parametrize("lmax", [2, 32])
def test_faces_projection_is_the_plain_projection(rng, lmax):
    size = 16
    values = rng.normal(size=(2, size, size, 3))
    omega = rng.random((size, size))
    dirs = _face_dirs(size, 0)
    want = sh.sh_project(dirs, np.broadcast_to(omega, (2, size, size)), values, lmax)
    got = sh.sh_project_faces(values, omega, lmax)
    # Per coefficient, 64 eps x sum over texels of |Y_k v Omega| (reordered float sums).
    scale = np.abs(sh.sh_basis(dirs, lmax)).reshape(-1, (lmax + 1) ** 2).T @ np.abs(
        (values * omega[None, :, :, None]).reshape(-1, 3)
    )
    assert np.all(np.abs(got - want) <= 64 * EPS * scale)
    with pytest.raises(ValueError, match="even"):
        sh.sh_project_faces(values[:, :15, :15], omega[:15, :15], lmax)


def test_reflection_classes_are_the_basis_parities(rng):
    """Each basis function has the sign its class says under every reflection (numpy basis)."""
    order, starts, signs = sh._reflection_classes(6)
    d = rng.normal(size=(50, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    y = sh.sh_basis(d, 6)
    for p in range(sh.REFLECTIONS):
        sign = np.array([(-1) ** (p & 1), (-1) ** (p >> 1 & 1), (-1) ** (p >> 2 & 1)])
        flipped = sh.sh_basis(d * sign, 6)
        for g in range(sh.REFLECTIONS):
            members = order[starts[g] : starts[g + 1]]
            assert np.allclose(flipped[:, members], signs[p, g] * y[:, members], atol=1e-13)
