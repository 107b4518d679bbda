"""Compiled (numba) footprint resampling of equirect probes into dual-paraboloid and cube texels.

The numpy path (:func:`satbake.paraboloid.to_dual_paraboloid`, :func:`satbake.cube.from_source`
over :meth:`satbake.probe.Probe.lookup`) builds direction arrays for every sub-sample and reads
them back; for an equirect source these kernels do the same arithmetic per sub-sample in one
fused loop (float64 throughout, the same formulas, so results agree to rounding; tests compare the
two paths):

* dual-paraboloid texel (i, j) of face f: ``k x k`` stratified sub-samples at
  ``(s, t) = c_(i,j) + ((a + 1/2) / k - 1/2) 2 / N``, weights ``J = 4 / (1 + s^2 + t^2)^2``
  (steradians per unit area), direction ``(2 s, +-(1 - r^2), 2 t) / (1 + r^2)``;
* cube texel (i, j) of GL face f: sub-samples at pixel ``(i + (a + 1/2) / k, j + (b + 1/2) / k)``,
  weights ``(1 + u^2 + v^2)^(-3/2)``, direction through the face plane (OpenGL 4.6 table 8.19);
* each direction is taken to the source frame by ``to_source`` (rotation / mirror, row-major
  3 x 3), mapped to equirect pixel coordinates ``x = W (atan2(x, -z) / 2 pi + 1/2)``,
  ``y = H atan2(|(x, z)|, y) / pi`` and read bilinearly (x wraps, y clamps), as
  :meth:`satbake.probe.Probe.lookup` does.

Rows run in parallel (``prange``); compiled once, cached on disk beside this module.
"""

from __future__ import annotations

import math
from typing import Any, TypeGuard

import numba
import numpy as np

from satbake.cube import gl_basis, texel_sample
from satbake.paraboloid import coordinates
from satbake.probe import Probe


def supports(source: Any) -> TypeGuard[Probe]:
    """True when ``source`` is an equirect :class:`~satbake.probe.Probe` these kernels can read."""
    return (
        isinstance(source, Probe)
        and source.projection == "equirect"
        and source.pixels.ndim == 3
        and source.pixels.shape[-1] == 3
    )


def _to_source(source: Probe) -> np.ndarray:
    matrix = source.world_to_source
    return np.eye(3) if matrix is None else np.ascontiguousarray(matrix, dtype=np.float64)


def dual_paraboloid(source: Probe, size: int, padding: int, supersample: int) -> np.ndarray:
    """Faces ``[2, M, M, 3]`` float32 (front, back), ``M = size + 2 padding``: see module doc."""
    pixels = np.ascontiguousarray(source.pixels, dtype=np.float32)
    c = coordinates(size, padding)
    out = np.empty((2, c.size, c.size, 3), dtype=np.float32)
    _dp_kernel(pixels, _to_source(source), c, 2.0 / size, int(supersample), out)
    return out


def cube(source: Probe, size: int, supersample: int) -> np.ndarray:
    """Cube faces ``[6, S, S, 3]`` float32 in GL cube-map addressing: see module doc."""
    pixels = np.ascontiguousarray(source.pixels, dtype=np.float32)
    out = np.empty((6, size, size, 3), dtype=np.float32)
    basis = np.ascontiguousarray(gl_basis(), dtype=np.float64)
    _cube_kernel(pixels, _to_source(source), basis, int(size), int(supersample), out)
    return out


@numba.njit(cache=True, inline="always")
def _equirect_read(pixels, rot, dx, dy, dz, acc, weight):
    """acc += weight * bilinear(pixels, direction) (direction in world frame, unit length)."""
    sx = rot[0, 0] * dx + rot[0, 1] * dy + rot[0, 2] * dz
    sy = rot[1, 0] * dx + rot[1, 1] * dy + rot[1, 2] * dz
    sz = rot[2, 0] * dx + rot[2, 1] * dy + rot[2, 2] * dz
    height, width = pixels.shape[0], pixels.shape[1]
    theta = math.atan2(math.hypot(sx, sz), sy)
    phi = math.atan2(sx, -sz)
    x = width * (phi / (2.0 * math.pi) + 0.5) - 0.5
    y = height * theta / math.pi - 0.5
    x0f = math.floor(x)
    y0f = math.floor(y)
    fx = x - x0f
    fy = y - y0f
    x0 = int(x0f) % width
    x1 = x0 + 1
    if x1 == width:
        x1 = 0
    y0 = int(y0f)
    y1 = min(max(y0 + 1, 0), height - 1)
    y0 = min(max(y0, 0), height - 1)
    w00 = (1.0 - fx) * (1.0 - fy) * weight
    w01 = fx * (1.0 - fy) * weight
    w10 = (1.0 - fx) * fy * weight
    w11 = fx * fy * weight
    for ch in range(3):
        acc[ch] += (
            pixels[y0, x0, ch] * w00
            + pixels[y0, x1, ch] * w01
            + pixels[y1, x0, ch] * w10
            + pixels[y1, x1, ch] * w11
        )


@numba.njit(parallel=True, cache=True)
def _dp_kernel(pixels, rot, coords, texel, k, out):
    m = coords.size
    for row in numba.prange(2 * m):
        face = row // m
        j = row - face * m
        sign = 1.0 if face == 0 else -1.0
        acc = np.zeros(3)
        for i in range(m):
            acc[:] = 0.0
            total = 0.0
            for b in range(k):
                t = coords[j] + ((b + 0.5) / k - 0.5) * texel
                for a in range(k):
                    s = coords[i] + ((a + 0.5) / k - 0.5) * texel
                    r2 = s * s + t * t
                    inv = 1.0 / (1.0 + r2)
                    weight = 4.0 * inv * inv
                    _equirect_read(
                        pixels,
                        rot,
                        2.0 * s * inv,
                        sign * (1.0 - r2) * inv,
                        2.0 * t * inv,
                        acc,
                        weight,
                    )
                    total += weight
            for ch in range(3):
                out[face, j, i, ch] = acc[ch] / total


@numba.njit(parallel=True, cache=True)
def _cube_kernel(pixels, rot, basis, size, k, out):
    for row in numba.prange(6 * size):
        face = row // size
        j = row - face * size
        acc = np.zeros(3)
        for i in range(size):
            acc[:] = 0.0
            total = 0.0
            for b in range(k):
                for a in range(k):
                    dx, dy, dz, weight = texel_sample(basis, face, i, j, a, b, k, size)
                    _equirect_read(pixels, rot, dx, dy, dz, acc, weight)
                    total += weight
            for ch in range(3):
                out[face, j, i, ch] = acc[ch] / total
