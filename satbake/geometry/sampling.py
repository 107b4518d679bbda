"""Reads by direction as a renderer makes them: the runtime shader's dual-paraboloid read and GL's
seamless cube-map filtering.  What ``satbake verify`` compares with the ground truth at random
directions (issue #16: a shader reads between texel centres).

* :func:`dual_paraboloid_lookup`: ``satbake_diffuse`` of ``satbake_ibl.glsl`` in float64: each
  face read by :func:`satbake.geometry.paraboloid.bilinear` at the direction's (s, t) on that face
  (clamped at the image edge), the two blended with the front weight
  ``clamp((y + eps) / (2 eps), 0, 1)`` (:func:`front_weight`, ``satbake_front_weight``): only the
  front face for ``y >= eps``, only the back for ``y <= -eps``, linear in between.  The shader's
  band is ``eps = 2 SEAM_TEXELS / N`` (``satbake.runtime.spec``; one rim texel each side); the
  caller passes it, geometry sits below the runtime layer.
* :func:`cube_lookup`: ``texture(samplerCube, d)`` at one mip with ``GL_LINEAR`` and
  ``GL_TEXTURE_CUBE_MAP_SEAMLESS`` (OpenGL 4.6, 8.13 and 8.14.2): the face of the major axis,
  pixel ``(sc + 1) S / 2`` as :func:`satbake.geometry.projections.dir_to_cube` gives it, and a
  bilinear read whose taps past a face edge are the neighbouring face's texels.  It is
  :func:`~satbake.geometry.paraboloid.bilinear` of the face bordered by one texel of its
  neighbours (:func:`seamless_border`; with padding 1 that read's pixel is GL's
  ``u - 1/2``).  A border texel is the neighbour's texel that holds the border texel centre's
  direction (the face plane extended): on an edge of an ``S``-texel cube it lands inside the
  neighbour's edge texel that shares the edge, within ``S / (2 (S + 1)) < 1/2`` of a texel of
  that texel's centre, so the choice is exact.  A corner tap has no neighbouring face; the spec
  recommends the average of the three available taps, which is what is used.
"""

from __future__ import annotations

import numpy as np

from satbake.geometry import paraboloid as pb
from satbake.geometry import projections as proj

__all__ = ["cube_lookup", "dual_paraboloid_lookup", "front_weight", "seamless_border"]


def front_weight(y: np.ndarray, eps: float) -> np.ndarray:
    """Weight of the front face at height ``y``: ``clamp((y + eps) / (2 eps), 0, 1)``."""
    return np.asarray(np.clip((np.asarray(y, dtype=np.float64) + eps) / (2.0 * eps), 0.0, 1.0))


def _unit(dirs: np.ndarray) -> np.ndarray:
    d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    return np.asarray(d / np.linalg.norm(d, axis=1, keepdims=True))


def dual_paraboloid_lookup(
    faces: np.ndarray, padding: int, dirs: np.ndarray, eps: float
) -> np.ndarray:
    """Values ``[..., C]`` (float64) of dual-paraboloid images ``[2, M, M, C]`` by direction:
    bilinear per face, blended across the rim over ``|y| < eps`` (module docstring)."""
    shape = np.shape(dirs)[:-1]
    d = _unit(dirs)
    wf = front_weight(d[:, 1], eps)
    out = np.zeros((d.shape[0], faces.shape[-1]))
    for face, weight in ((pb.FRONT, wf), (pb.BACK, 1.0 - wf)):
        read = weight > 0.0  # the shader reads a face only where its weight is not 0
        s, t = pb.dir_to_st(face, d[read])
        image = np.asarray(faces[face], dtype=np.float64)
        out[read] += weight[read, None] * pb.bilinear(image, s, t, padding)
    return out.reshape((*shape, faces.shape[-1]))


def seamless_border(faces: np.ndarray) -> np.ndarray:
    """GL cube faces ``[6, S, S, C]`` bordered by one texel of their neighbours,
    ``[6, S + 2, S + 2, C]`` float64 (module docstring: edges exact, corners the mean of the
    three taps a seamless read has there)."""
    data = np.asarray(faces, dtype=np.float64)
    size = data.shape[1]
    out = np.zeros((6, size + 2, size + 2, data.shape[-1]))
    out[:, 1:-1, 1:-1] = data
    k = np.arange(size)
    lo, hi = np.full(size, -1), np.full(size, size)
    for face in range(6):
        for col, row in ((lo, k), (hi, k), (k, lo), (k, hi)):  # left, right, top, bottom
            d = proj.cube_to_dir(face, col + 0.5, row + 0.5, size)
            f2, x2, y2 = proj.dir_to_cube(d, size)
            c2 = np.clip(np.floor(x2).astype(np.int64), 0, size - 1)
            r2 = np.clip(np.floor(y2).astype(np.int64), 0, size - 1)
            out[face, row + 1, col + 1] = data[f2, r2, c2]
        for r, c, dr, dc in ((0, 0, 1, 1), (0, -1, 1, -1), (-1, 0, -1, 1), (-1, -1, -1, -1)):
            inner = out[face, r + dr, c + dc]  # the face's own corner texel
            out[face, r, c] = (inner + out[face, r, c + dc] + out[face, r + dr, c]) / 3.0
    return out


def cube_lookup(faces: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Values ``[..., C]`` (float64) of GL cube faces ``[6, S, S, C]`` by direction: bilinear
    with seamless filtering across the face edges (module docstring)."""
    shape = np.shape(dirs)[:-1]
    d = _unit(dirs)
    size = np.shape(faces)[1]
    bordered = seamless_border(faces)
    face, x, y = proj.dir_to_cube(d, size)
    sc, tc = 2.0 * x / size - 1.0, 2.0 * y / size - 1.0
    out = np.empty((d.shape[0], bordered.shape[-1]))
    for f in range(6):
        on = face == f
        out[on] = pb.bilinear(bordered[f], sc[on], tc[on], padding=1)
    return out.reshape((*shape, bordered.shape[-1]))
