"""Spherical harmonics, the decomposition and irradiance (satbake.prefilter.diffuse)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from satbake.check import groundtruth as gt
from satbake.geometry import cube
from satbake.geometry import paraboloid as pb
from satbake.prefilter.diffuse import (
    DIFFUSE_METHODS,
    Lights,
    decompose,
    face_grid,
    irradiance,
    lights_term,
    sh_basis,
    sh_evaluate,
    sh_evaluate_faces,
    sh_json,
    sh_project,
)
from satbake.prefilter.lobes import Lobe
from satbake.sat import backends
from satbake.source.faces import to_dual_paraboloid
from tests.helpers.array_probes import constant_probe, faces_of, sky_probe


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_sh9_is_the_documented_polynomial_basis(rng):
    """l <= 2 is exactly the basis sh.json documents (Sloan 2008 / three.js, world x y z).

    Tolerance 1e-6: the documented constants have 6 decimals.
    """
    d = _unit(rng, 500)
    x, y, z = d.T
    ref = np.stack(
        [
            0.282095 + 0 * x,
            0.488603 * y,
            0.488603 * z,
            0.488603 * x,
            1.092548 * x * y,
            1.092548 * y * z,
            0.315392 * (3 * z * z - 1),
            1.092548 * x * z,
            0.546274 * (x * x - y * y),
        ],
        -1,
    )
    assert np.max(np.abs(sh_basis(d, 2) - ref)) < 1e-6


def test_sh_basis_is_orthonormal():
    """Gram matrix over a 256 x 512 equirect quadrature: identity to the quadrature's 1e-4."""
    dirs, omega = gt.equirect_texels(256, 512)
    y = sh_basis(dirs, 6)
    gram = (y * omega[:, None]).T @ y
    assert np.max(np.abs(gram - np.eye(y.shape[1]))) < 1e-4


def test_compiled_sh_kernels_agree_with_the_basis(rng):
    """Projection, evaluation and the paired-face evaluation are the same basis (1e-12)."""
    d = _unit(rng, 2000)
    values, weights = rng.random((2000, 3)), rng.random(2000)
    coeffs = rng.normal(size=(49, 3))
    assert np.allclose(
        sh_project(d, weights, values, 6),
        sh_basis(d, 6).T @ (values * weights[:, None]),
        atol=1e-10,
    )
    assert np.allclose(sh_evaluate(coeffs, d), sh_basis(d, 6) @ coeffs, atol=1e-12)
    _, _, dirs = face_grid(8, 1)
    assert np.allclose(sh_evaluate_faces(coeffs, 8, 1), sh_evaluate(coeffs, dirs), atol=1e-12)


def test_decomposition_is_exact():
    """faces = residual + lights, texel by texel; only texels above the cap give up energy."""
    faces = faces_of(sky_probe(), 32, 6)
    env = decompose(faces, threshold=8.0)
    data = faces.data.astype(np.float64)
    lum = data @ np.array([0.2126, 0.7152, 0.0722])
    assert env.cap >= 8.0 * float(env.mean @ np.array([0.2126, 0.7152, 0.0722])) * (1 - 1e-12)
    assert np.all(env.residual <= data + 1e-12)
    assert np.allclose(env.residual[lum <= env.cap], data[lum <= env.cap])
    disc = pb.disc_solid_angles(32, 6)
    lost = np.einsum("fjic,ji->c", data - env.residual, disc)
    assert np.allclose(env.lights.energy.sum(axis=0), lost, rtol=1e-12)
    assert env.lights.count > 0


def test_lights_are_exact_and_binning_keeps_energy(rng):
    """A light's prefiltered value is w(R.d) E / int w; merging keeps energy and the centroid."""
    d = _unit(rng, 40)
    lights = Lights(d, rng.random((40, 3)))
    lobe = Lobe("ggx", 0.5)
    q = _unit(rng, 30)
    expect = lobe.weight(q @ d.T) @ lights.energy / lobe.integral
    assert np.allclose(lights_term(lights, q, lobe), expect, rtol=1e-12)
    merged = lights.binned(2)
    assert merged.count <= 8
    assert np.allclose(merged.energy.sum(axis=0), lights.energy.sum(axis=0))


@pytest.mark.parametrize("method", DIFFUSE_METHODS)
def test_irradiance_white_furnace(method):
    """A constant sky of L has E = pi L: every method returns E / pi = L.

    brute and paper are normalised ratio estimators, SH keeps c_00 exactly: rtol 1e-6 (float32
    faces; the paper's wrap table quantises to 2^-40 relative).
    """
    env = decompose(faces_of(constant_probe(0.6), 32, 6))
    dirs = cube.texel_directions(4)
    with backends.open_backend("cpu") as backend:
        assert np.allclose(irradiance(env, dirs, method, backend), 0.6, rtol=1e-6)


def test_single_light_irradiance():
    """A lone directional light: brute / sh9+lights give ``E max(N.d, 0) / pi`` exactly (the
    lights are integrated exactly, 1e-12), plain SH9 rings on the dark side: sat-math 9.1, the
    order-2 truncation of the clamped cosine reaches -4 % .. +9.4 % of the peak where the exact
    value is 0, so more than 2 % somewhere on the dark hemisphere."""
    faces = faces_of(constant_probe(0.0, 16), 16, 2)
    env = decompose(faces)
    light = np.array([[0.3, 0.8, -0.52]]) / np.linalg.norm([0.3, 0.8, -0.52])
    env = dataclasses.replace(env, lights=Lights(light, np.array([[5.0, 4.0, 3.0]])))
    dirs = cube.texel_directions(8).reshape(-1, 3)
    exact = np.maximum(dirs @ light[0], 0)[:, None] * np.array([5.0, 4.0, 3.0]) / math.pi
    for method in ("brute", "sh9+lights"):
        assert np.allclose(irradiance(env, dirs, method), exact, rtol=1e-12, atol=1e-14), method
    ringing = irradiance(env, dirs, "sh9")
    dark = exact[:, 0] == 0
    assert np.max(np.abs(ringing[dark, 0])) > 0.02 * exact.max()


def test_brute_irradiance_matches_the_ground_truth():
    """Default method against float64 brute force over the source: mean < 0.5 %, max < 5 % (the
    shared probes give 0.01-0.03 % mean, 0.3 % max).  This probe is a 64-row equirect with a
    one-texel 2.8-degree sun; the faces move its centroid by ~0.5 degree, which matters only
    for normals grazing the sun, where its cosine weight is near 0 (measured max 2.8 %)."""
    probe = sky_probe()
    env = decompose(to_dual_paraboloid(probe, 64, 10, supersample=8))
    dirs = cube.texel_directions(6).reshape(-1, 3)
    ref = gt.irradiance(gt.source_texels(probe), dirs) / math.pi
    got = irradiance(env, dirs, "brute")
    err = np.abs(got - ref).sum(axis=1) / ref.sum(axis=1)
    assert err.mean() < 0.005 and err.max() < 0.05, (err.mean(), err.max())


def test_sh_json_is_consistent():
    """sh.json: 9 x 3 radiance coefficients, E/pi = radiance x (1, 2/3, 1/4) per band."""
    env = decompose(faces_of(sky_probe(), 32, 6))
    doc = sh_json(env)
    radiance = np.array(doc["radiance"])
    assert radiance.shape == (9, 3)
    bands = np.array([1, 2 / 3, 2 / 3, 2 / 3, 1 / 4, 1 / 4, 1 / 4, 1 / 4, 1 / 4])[:, None]
    assert np.allclose(np.array(doc["irradiance_over_pi"]), radiance * bands, rtol=1e-9)
    assert radiance[0, 0] * 0.282095 == pytest.approx(env.mean[0], rel=2e-3)
    assert doc["lights"] and {"direction", "energy"} <= set(doc["lights"][0])


def test_vectorised_ggx_light_sums_equal_the_sequential_ones():
    """The GGX light loop runs reassociated in SIMD lanes (diffuse._ggx_light_sums): every term
    is >= 0, so it may differ from the sequential sums by at most K eps relative (K lights)."""
    from satbake.prefilter.diffuse import _ggx_light_sums
    from satbake.prefilter.lobes import KIND_GGX, lobe_sums

    rng = np.random.default_rng(8)
    queries = rng.normal(size=(2000, 3))
    queries /= np.linalg.norm(queries, axis=1)[:, None]
    dirs = rng.normal(size=(41, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    energy = rng.lognormal(0.0, 3.0, (41, 3))
    for alpha in (0.04, 0.3, 1.0):
        fast = _ggx_light_sums(queries, dirs, energy, alpha)
        slow = lobe_sums(queries, dirs, energy, KIND_GGX, alpha)
        assert np.all(np.abs(fast - slow) <= 41 * np.finfo(float).eps * np.abs(slow))
        assert np.all(fast[np.all(queries @ dirs.T <= 0.0, axis=1)] == 0.0)
