"""Dual-paraboloid faces about the Y axis: geometry and solid angles.

Convention (``docs/conventions.md`` section 3, the contract with engines)::

    front face (y >= 0):  (s, t) = (x, z) / (1 + y)     d = (2s, 1 - r2, 2t) / (1 + r2)
    back face  (y <= 0):  (s, t) = (x, z) / (1 - y)     d = (2s, r2 - 1, 2t) / (1 + r2)

    r2 = s^2 + t^2; the rim r = 1 is the horizon, common to both faces.

Each face is ``M = N + 2P`` texels a side; texel (column i, row j) has its centre at
``s = 2 (i - P + 1/2) / N - 1``, ``t = 2 (j - P + 1/2) / N - 1``; arrays are
``[face, j, i, channel]`` with face 0 = front, 1 = back.  The inverse formulas hold for every
(s, t), and for r > 1 they give the direction in the other hemisphere whose coordinates there
are (s, t) / r2: evaluating them on the padding fills it with real directions (inversion through
the rim), never by clamping.

Solid angle per unit (s, t) area: ``J = 4 / (1 + r2)^2``; exact per texel through the closed-form
antiderivative of sat-math.md section 7.2.

Bilinear reads (the one definition every stage and the tests share): :func:`bilinear` reads one
face at (s, t), :func:`lookup` both faces by direction (compiled, ``native/paraboloid.hpp``, which
the cube resampling of :func:`satbake.geometry.cube.from_dual_paraboloid` also reads through).
"""

from __future__ import annotations

import functools

import numpy as np

from satbake import native

FRONT, BACK = 0, 1
FACE_NAMES = ("front", "back")


def coordinates(size: int, padding: int) -> np.ndarray:
    """Texel-centre coordinate (s or t) of each of the ``size + 2 padding`` columns (or rows)."""
    index = np.arange(size + 2 * padding, dtype=np.float64)
    return 2.0 * (index - padding + 0.5) / size - 1.0


def face_to_dir(face: int | np.ndarray, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """World directions ``[..., 3]`` of face coordinates; valid for any (s, t), padding included."""
    r2 = s * s + t * t
    sign = np.where(np.asarray(face) == FRONT, 1.0, -1.0)
    inv = 1.0 / (1.0 + r2)
    return np.stack(
        np.broadcast_arrays(2.0 * s * inv, sign * (1.0 - r2) * inv, 2.0 * t * inv), axis=-1
    )


def dir_to_face(dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(face, s, t) of unit directions ``[..., 3]``: front for y >= 0, back otherwise; r <= 1."""
    x, y, z = dirs[..., 0], dirs[..., 1], dirs[..., 2]
    face = np.where(y >= 0.0, FRONT, BACK)
    denom = 1.0 + np.abs(y)
    return face, x / denom, z / denom


def dir_to_st(face: int, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(s, t) of directions on a *given* face (r > 1 for the other hemisphere; inf at its pole)."""
    x, y, z = dirs[..., 0], dirs[..., 1], dirs[..., 2]
    denom = 1.0 + (y if face == FRONT else -y)
    with np.errstate(divide="ignore", invalid="ignore"):
        return x / denom, z / denom


def solid_angle_density(s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``J(s, t) = 4 / (1 + s^2 + t^2)^2``: steradians per unit (s, t) area."""
    return 4.0 / (1.0 + s * s + t * t) ** 2


def _phi(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Antiderivative of J over [0, u] x [0, v] (sat-math.md section 7.2)."""
    a, b = np.sqrt(1.0 + u * u), np.sqrt(1.0 + v * v)
    return 2.0 * (u / a * np.arctan(v / a) + v / b * np.arctan(u / b))


@functools.lru_cache(maxsize=32)
def texel_solid_angles(size: int, padding: int) -> np.ndarray:
    """Exact solid angle (sr) of every texel of one face, ``[M, M]`` (same for both faces).

    Cached per (size, padding) and returned read-only: copy before modifying.
    """
    edges = 2.0 * (np.arange(size + 2 * padding + 1) - padding) / size - 1.0
    corners = _phi(edges[None, :], edges[:, None])  # [t edge, s edge]
    out = corners[1:, 1:] - corners[:-1, 1:] - corners[1:, :-1] + corners[:-1, :-1]
    out.flags.writeable = False
    return out


def _strip_integral(s: np.ndarray, t0: np.ndarray, t1: np.ndarray) -> np.ndarray:
    """Closed form of the integral of J(s, t) dt over [t0, t1] at fixed s (a^2 = 1 + s^2)."""
    a2 = 1.0 + s * s
    a = np.sqrt(a2)

    def prim(t: np.ndarray) -> np.ndarray:
        return 2.0 * t / (a2 * (a2 + t * t)) + 2.0 * np.arctan(t / a) / (a2 * a)

    return np.where(t1 > t0, prim(t1) - prim(t0), 0.0)


@functools.lru_cache(maxsize=32)
def disc_solid_angles(size: int, padding: int, samples: int = 256) -> np.ndarray:
    """Solid angle of the part of each texel inside the unit disc, ``[M, M]``.

    The two faces' discs tile the sphere exactly once (summing both gives 4 pi), so
    ``sum(L * disc_solid_angles) / (4 pi)`` over both faces is the sphere's mean radiance.
    Texels wholly inside are exact; texels cut by the rim integrate J exactly along t (clipped
    to the disc) and by the midpoint rule over ``samples`` strips along s (about 1e-7 relative
    in all at N = 64).  Cached per arguments and returned read-only: copy before modifying.
    """
    full = texel_solid_angles(size, padding)
    c = coordinates(size, padding)
    half = 1.0 / size
    near = np.maximum(np.abs(c) - half, 0.0)
    far = np.abs(c) + half
    r_min2 = near[:, None] ** 2 + near[None, :] ** 2
    r_max2 = far[:, None] ** 2 + far[None, :] ** 2
    out = np.where(r_max2 <= 1.0, full, 0.0)
    offsets = ((np.arange(samples) + 0.5) / samples - 0.5) * 2.0 * half
    rim_j, rim_i = np.nonzero((r_max2 > 1.0) & (r_min2 < 1.0))
    for start in range(0, rim_j.size, 1024):  # bounded temporaries [texels, samples]
        j, i = rim_j[start : start + 1024], rim_i[start : start + 1024]
        s = c[i, None] + offsets[None, :]
        reach = np.sqrt(np.maximum(1.0 - s * s, 0.0))
        t0 = np.maximum(c[j, None] - half, -reach)
        t1 = np.minimum(c[j, None] + half, reach)
        out[j, i] = np.sum(_strip_integral(s, t0, t1), axis=1) * (2.0 * half / samples)
    out.flags.writeable = False
    return out


def bilinear_footprint(
    m: int, padding: int, s: np.ndarray, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The 2 x 2 texels a bilinear read of an ``M``-texel face (N = M - 2 padding) takes at
    (s, t): columns and rows ``x0, y0`` of the top-left one and the weights ``fx, fy`` of its
    right and lower neighbours.  The pixel ``((s + 1) N / 2 - 1/2 + padding, likewise t)`` is
    clamped to the face."""
    n = m - 2 * padding
    x = np.clip((np.asarray(s) + 1.0) * 0.5 * n - 0.5 + padding, 0.0, m - 1.0)
    y = np.clip((np.asarray(t) + 1.0) * 0.5 * n - 0.5 + padding, 0.0, m - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), m - 2)
    y0 = np.minimum(np.floor(y).astype(np.int64), m - 2)
    return x0, y0, x - x0, y - y0


def bilinear(image: np.ndarray, s: np.ndarray, t: np.ndarray, padding: int = 0) -> np.ndarray:
    """Bilinear read of one face ``[M, M, C]`` at (s, t) (:func:`bilinear_footprint`)."""
    x0, y0, fx, fy = bilinear_footprint(image.shape[0], padding, s, t)
    fx, fy = fx[..., None], fy[..., None]
    top = image[y0, x0] * (1.0 - fx) + image[y0, x0 + 1] * fx
    bottom = image[y0 + 1, x0] * (1.0 - fx) + image[y0 + 1, x0 + 1] * fx
    return np.asarray(top * (1.0 - fy) + bottom * fy)


def lookup(faces: np.ndarray, padding: int, dirs: np.ndarray) -> np.ndarray:
    """Bilinear lookup ``[..., C]`` of dual-paraboloid images ``[2, M, M, C]`` by direction.

    The face is chosen by the sign of y (front for y >= 0) and read at r <= 1 as
    :func:`bilinear` reads it; reads clamp at the image edge (only the disc's four touching
    points come within half a texel of it).  Compiled, parallel over the directions.
    """
    d = np.asarray(dirs, dtype=np.float64)
    flat = np.ascontiguousarray(d.reshape(-1, 3))
    out = np.empty((flat.shape[0], faces.shape[-1]))
    image = np.ascontiguousarray(faces, dtype=np.float64)
    native.load("diffuse").lookup(image, int(padding), flat, out)
    return out.reshape((*d.shape[:-1], faces.shape[-1]))
