"""Real spherical harmonics: basis, projection and evaluation (compiled), with reflection symmetry.

**Basis**: real, orthonormal, no Condon-Shortley phase, polar axis world +Z, index
``l^2 + l + m``; for l <= 2 exactly the polynomials of Sloan (2008) / three.js
``SphericalHarmonics3`` evaluated on world (x, y, z): ``0.282095, 0.488603 y, 0.488603 z,
0.488603 x, 1.092548 xy, 1.092548 yz, 0.315392 (3z^2 - 1), 1.092548 xz, 0.546274 (x^2 - y^2)``.

**Reflections.**  Under ``x -> -x``, ``y -> -y`` or ``z -> -z`` every basis function keeps or flips
its sign: with ``c_m + i s_m = (x + i y)^m`` and ``P_l^m(z)`` of parity ``l + m``, the cos term
(m >= 0) flips with x when m is odd, the sin term (m < 0) flips with y always and with x when
``|m|`` is even, and both flip with z when ``l + |m|`` is odd.  So the basis splits into 8 classes,
and one evaluation of the basis at ``d`` gives the SH at all 8 reflections ``(+-x, +-y, +-z)``
(pattern ``p = fx + 2 fy + 4 fz``): 8 partial dot products, one per class, combined with signs.
Texel grids are symmetric under these reflections (a dual-paraboloid face under ``s, t -> -s,
-t``, front <-> back; a cube map as a whole), which makes SH work on them 8x cheaper
(:func:`sh_evaluate_faces`, :func:`sh_project_faces`, :func:`sh_evaluate_cube`).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from satbake import native
from satbake.geometry import cube, projections
from satbake.geometry import paraboloid as pb

__all__ = [
    "band_index",
    "sh_basis",
    "sh_evaluate",
    "sh_evaluate_cube",
    "sh_evaluate_faces",
    "sh_evaluate_reflected",
    "sh_project",
    "sh_project_faces",
]

REFLECTIONS = 8  # sign patterns p = fx + 2 fy + 4 fz of (x, y, z)


def sh_basis(dirs: np.ndarray, lmax: int) -> np.ndarray:
    """Real orthonormal SH ``[..., (lmax + 1)^2]`` of unit directions (module docstring basis)."""
    d = np.asarray(dirs, dtype=np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    out = np.empty((*d.shape[:-1], (lmax + 1) ** 2))
    # P_l^m(z) sin^-m(theta) recursion folded into cos(m phi) sin^m, sin(m phi) sin^m polynomials:
    # c_m + i s_m = (x + i y)^m.
    cm = [np.ones_like(x)]
    sm = [np.zeros_like(x)]
    for _ in range(lmax):
        cm.append(cm[-1] * x - sm[-1] * y)
        sm.append(cm[-2] * y + sm[-1] * x)
    # q[l][m] = P_l^m(z) / sin^m(theta) (associated Legendre without Condon-Shortley phase).
    q: dict[tuple[int, int], np.ndarray] = {(0, 0): np.ones_like(z)}
    for m in range(1, lmax + 1):
        q[m, m] = q[m - 1, m - 1] * (2 * m - 1)
    for m in range(lmax):
        q[m + 1, m] = (2 * m + 1) * z * q[m, m]
    for m in range(lmax + 1):
        for l in range(m + 2, lmax + 1):
            q[l, m] = ((2 * l - 1) * z * q[l - 1, m] - (l + m - 1) * q[l - 2, m]) / (l - m)
    for l in range(lmax + 1):
        for m in range(-l, l + 1):
            am = abs(m)
            k = math.sqrt(
                (2 * l + 1) / (4 * math.pi) * math.factorial(l - am) / math.factorial(l + am)
            )
            if m == 0:
                out[..., l * l + l] = k * q[l, 0]
            elif m > 0:
                out[..., l * l + l + m] = math.sqrt(2.0) * k * cm[am] * q[l, am]
            else:
                out[..., l * l + l + m] = math.sqrt(2.0) * k * sm[am] * q[l, am]
    return out


def band_index(lmax: int) -> np.ndarray:
    """The band l of every SH coefficient index up to ``lmax``."""
    return np.array([l for l in range(lmax + 1) for _ in range(2 * l + 1)])


def sh_project(
    dirs: np.ndarray, solid_angle: np.ndarray, values: np.ndarray, lmax: int
) -> np.ndarray:
    """``c_lm = sum Y_lm(d) v Omega`` ``[(lmax + 1)^2, C]`` over points (compiled, any lmax).

    The points are summed in 64 blocks (in parallel), then the blocks in order.
    """
    d = np.ascontiguousarray(np.asarray(dirs, dtype=np.float64).reshape(-1, 3))
    v = np.asarray(values, dtype=np.float64)
    v = v.reshape(d.shape[0], -1) * np.asarray(solid_angle, dtype=np.float64).reshape(-1, 1)
    blocks = 64
    partial = np.empty((blocks, (lmax + 1) ** 2, v.shape[1]))
    native.load("sh").project(d, np.ascontiguousarray(v), lmax, partial)
    return np.asarray(partial.sum(axis=0))


# --------------------------------------------------------------------------------------------
# Reflection symmetry (module docstring).


@functools.lru_cache(maxsize=8)
def _reflection_classes(lmax: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(order, starts, signs)``: basis indices sorted by reflection class, the class bounds
    ``[9]``, and ``signs[p, g]`` = the sign of class g's functions under pattern p."""
    classes = np.empty((lmax + 1) ** 2, np.int64)
    for l in range(lmax + 1):
        for m in range(-l, l + 1):
            am = abs(m)
            flips_x = am % 2 if m >= 0 else (am + 1) % 2
            flips_y = int(m < 0)
            flips_z = (l + am) % 2
            classes[l * l + l + m] = flips_x + 2 * flips_y + 4 * flips_z
    order = np.argsort(classes, kind="stable")
    starts = np.searchsorted(classes[order], np.arange(REFLECTIONS + 1))
    p = np.arange(REFLECTIONS)[:, None]
    g = np.arange(REFLECTIONS)[None, :]
    parity = (p & 1) * (g & 1) + (p >> 1 & 1) * (g >> 1 & 1) + (p >> 2 & 1) * (g >> 2 & 1)
    signs = np.where(parity % 2 == 0, 1.0, -1.0)
    for a in (order, starts, signs):
        a.flags.writeable = False
    return order, starts, signs


def sh_evaluate_reflected(coeffs: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """SH ``[8, K, C]`` at the 8 reflections (``p = fx + 2 fy + 4 fz``) of ``dirs [K, 3]``."""
    lmax = math.isqrt(coeffs.shape[0]) - 1
    order, starts, signs = _reflection_classes(lmax)
    d = np.ascontiguousarray(np.asarray(dirs, dtype=np.float64).reshape(-1, 3))
    channels = coeffs.shape[1]
    by_class = np.zeros((-(-channels // 3) * 3, order.size))  # channels padded to threes
    by_class[:channels] = np.asarray(coeffs, dtype=np.float64)[order].T
    out = np.empty((REFLECTIONS, d.shape[0], channels))
    native.load("sh").evaluate_reflected(d, by_class, order, starts, signs, lmax, out)
    return out


def _face_quadrant(size: int, padding: int) -> tuple[np.ndarray, int]:
    """Front-face directions ``[h, h, 3]`` of the texels with ``s, t >= 0`` (rows/columns from
    ``M // 2``; an odd grid's centre line is its own mirror) and ``h``."""
    c = pb.coordinates(size, padding)
    half = c[c.size // 2 :]
    t, s = np.meshgrid(half, half, indexing="ij")
    return np.asarray(pb.face_to_dir(pb.FRONT, s, t)), half.size


def _mirror(values: np.ndarray, p: int) -> np.ndarray:
    """A quadrant's values ``[h, h, C]`` of pattern p placed as the face region it maps to:
    ``fx`` mirrors columns (``s -> -s``), ``fz`` rows (``t -> -t``); ``fy`` is the face."""
    if p & 1:
        values = values[:, ::-1]
    if p & 4:
        values = values[::-1]
    return values


def sh_evaluate_faces(coeffs: np.ndarray, size: int, padding: int) -> np.ndarray:
    """SH ``[2, M, M, C]`` at every texel centre of both dual-paraboloid faces.

    One basis evaluation per 8 texels: a front-face quadrant's texel and its reflections
    (``x, z -> -x, -z`` mirror the face, ``y -> -y`` is the back face's texel).
    """
    dirs, h = _face_quadrant(size, padding)
    m = size + 2 * padding
    values = sh_evaluate_reflected(coeffs, dirs.reshape(-1, 3)).reshape(REFLECTIONS, h, h, -1)
    out = np.empty((2, m, m, coeffs.shape[1]))
    lo = m - h  # the quadrant's first row / column; the mirrored block ends at h
    for p in range(REFLECTIONS):
        face = out[(p >> 1) & 1]
        rows = slice(lo, m) if not p & 4 else slice(0, h)
        cols = slice(lo, m) if not p & 1 else slice(0, h)
        face[rows, cols] = _mirror(values[p], p)
    return out


def sh_project_faces(values: np.ndarray, solid_angle: np.ndarray, lmax: int) -> np.ndarray:
    """``c_lm = sum Y_lm(d) v Omega`` ``[(lmax + 1)^2, C]`` over both faces' texels (``values
    [2, M, M, C]``, ``solid_angle [M, M]``, unpadded, M even): 8 texels per basis evaluation."""
    m = values.shape[1]
    if m % 2:
        raise ValueError("sh_project_faces needs an even face size (its texels pair up)")
    dirs, h = _face_quadrant(m, 0)
    weighted = np.asarray(values, dtype=np.float64) * np.asarray(solid_angle)[None, :, :, None]
    reflected = np.empty((REFLECTIONS, h, h, values.shape[-1]))
    for p in range(REFLECTIONS):
        face = weighted[(p >> 1) & 1]
        rows = slice(h, m) if not p & 4 else slice(0, h)
        cols = slice(h, m) if not p & 1 else slice(0, h)
        reflected[p] = _mirror(face[rows, cols], p)
    order, starts, signs = _reflection_classes(lmax)
    blocks = 64
    partial = np.empty((blocks, (lmax + 1) ** 2, values.shape[-1]))
    flat = np.ascontiguousarray(reflected.reshape(REFLECTIONS, h * h, -1))
    native.load("sh").project_reflected(
        np.ascontiguousarray(dirs.reshape(-1, 3)), flat, order, starts, signs, lmax, partial
    )
    out = np.empty_like(partial[0])
    out[order] = partial.sum(axis=0)
    return out


@functools.lru_cache(maxsize=8)
def cube_reflections(size: int) -> tuple[np.ndarray, np.ndarray]:
    """``(dirs [K, 3], index [8, K])``: the cube texel-centre directions with ``x, y, z >= 0``
    and the flat texel index (``[6, S, S]`` order) of each one's 8 reflections.  Read-only."""
    every = cube.texel_directions(size).reshape(-1, 3)
    dirs = every[np.all(every >= 0.0, axis=1)]
    index = np.empty((REFLECTIONS, dirs.shape[0]), np.int64)
    for p in range(REFLECTIONS):
        sign = np.array([-1.0 if p & 1 else 1.0, -1.0 if p & 2 else 1.0, -1.0 if p & 4 else 1.0])
        face, x, y = projections.dir_to_cube(dirs * sign, size)
        i = np.clip(np.floor(x).astype(np.int64), 0, size - 1)
        j = np.clip(np.floor(y).astype(np.int64), 0, size - 1)
        index[p] = (face * size + j) * size + i
    for a in (dirs, index):
        a.flags.writeable = False
    return dirs, index


def sh_evaluate_cube(coeffs: np.ndarray, size: int) -> np.ndarray:
    """SH ``[6, S, S, C]`` at every texel centre of a GL cube map, 8 texels per evaluation."""
    dirs, index = cube_reflections(size)
    values = sh_evaluate_reflected(coeffs, dirs)
    out = np.empty((6 * size * size, coeffs.shape[1]))
    for p in range(REFLECTIONS):
        out[index[p]] = values[p]
    return out.reshape(6, size, size, coeffs.shape[1])


def sh_evaluate(
    coeffs: np.ndarray, dirs: np.ndarray, bands: np.ndarray | None = None
) -> np.ndarray:
    """``sum_lm Lambda_l c_lm Y_lm(d)`` ``[..., C]``; ``bands`` = Lambda_l (default all 1)."""
    lmax = math.isqrt(coeffs.shape[0]) - 1
    weighted = coeffs if bands is None else coeffs * bands[band_index(lmax)][:, None]
    d = np.asarray(dirs, dtype=np.float64)
    flat = np.ascontiguousarray(d.reshape(-1, 3))
    out = np.empty((flat.shape[0], coeffs.shape[1]))
    by_channel = np.ascontiguousarray(np.asarray(weighted, dtype=np.float64).T)
    native.load("sh").evaluate(flat, by_channel, lmax, out)
    return out.reshape((*d.shape[:-1], coeffs.shape[1]))
