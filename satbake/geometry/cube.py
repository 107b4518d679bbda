"""GL cube maps resampled from dual-paraboloid outputs (chain levels, irradiance).

Addressing is OpenGL's (OpenGL 4.6 table 8.19, implemented in
:mod:`satbake.geometry.projections`): faces ``+X, -X, +Y, -Y, +Z, -Z`` (index 0..5, EXR part
names ``px nx py ny pz nz``), texel (column i, row j) of an ``S x S`` face at pixel coordinates
``(i + 1/2, j + 1/2)``, row 0 at t = 0 (the first row GL uploads).  Arrays are ``[6, S, S, 3]``
float32, row 0 first in memory and in files.

Each cube texel is the solid-angle-weighted mean of ``k x k`` stratified sub-samples of the source
dual-paraboloid image, each read bilinearly by direction as
:func:`satbake.geometry.paraboloid.lookup` reads it (the same compiled read).  ``k = 1`` (the
texel centre) for prefiltered levels, which are smooth at the texel scale; ``k = 3`` for the
unfiltered level 0, whose texels must stay footprint averages.  Cube size for a dual-paraboloid
level of N texels: ``S = N / 2`` (at least 8): the cube's texel at a face centre (2 / S radians)
then matches the paraboloid's at its rim (2 / N) and is 2x finer than at its centre (4 / N);
6 S^2 = 1.5 N^2 texels against 2 N^2.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from satbake import native
from satbake.geometry import projections as proj

__all__ = ["CUBE_FACES", "CUBE_FACE_NAMES", "cube_directions", "cube_size", "from_dual_paraboloid"]

CUBE_FACES = ("px", "nx", "py", "ny", "pz", "nz")  # EXR part names, GL face order
CUBE_FACE_NAMES = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")


def cube_size(dp_size: int) -> int:
    """Cube face size for a dual-paraboloid level of ``dp_size`` texels: ``max(8, N / 2)``."""
    return max(8, dp_size // 2)


def cube_directions(size: int, sub: int = 1) -> np.ndarray:
    """Sub-sample directions ``[6, S, S, sub * sub, 3]`` (texel centres for ``sub = 1``)."""
    offsets = (np.arange(sub) + 0.5) / sub
    j, i = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
    oy, ox = np.meshgrid(offsets, offsets, indexing="ij")
    x = i[:, :, None] + ox.ravel()[None, None, :]
    y = j[:, :, None] + oy.ravel()[None, None, :]
    faces = np.arange(6)[:, None, None, None]
    return np.asarray(proj.cube_to_dir(faces, x[None], y[None], size))


@lru_cache(maxsize=16)
def texel_directions(size: int) -> np.ndarray:
    """Texel-centre directions ``[6, S, S, 3]`` (cached per size; read-only).

    :func:`projections.cube_to_dir`'s arithmetic at the texel centres, in one compiled pass (the
    same values to the bit: sums left to right, then one division; numpy's temporaries made a
    256-texel cube take 25 ms, now 1 ms).
    """
    dirs = np.empty((6, size, size, 3))
    basis = np.ascontiguousarray(proj._CUBE_BASIS, dtype=np.float64)
    native.load("cube").texel_directions(basis, dirs)
    dirs.flags.writeable = False
    return dirs


@lru_cache(maxsize=1)
def gl_basis() -> np.ndarray:
    """Per face: major axis, s axis, t axis ``[6, 3, 3]``, read off :func:`projections.cube_to_dir`.

    A face point at pixel (x, y) of an S-texel face is ``major + sc s_axis + tc t_axis`` with
    ``sc = 2 x / S - 1``, ``tc = 2 y / S - 1`` (then normalised).
    """
    out = np.empty((6, 3, 3))
    for f in range(6):
        major = proj.cube_to_dir(f, 1.0, 1.0, 2)
        s_axis = proj.cube_to_dir(f, 2.0, 1.0, 2) * math.sqrt(2.0) - major
        t_axis = proj.cube_to_dir(f, 1.0, 2.0, 2) * math.sqrt(2.0) - major
        out[f] = np.rint(np.stack([major, s_axis, t_axis]))
    return out


def from_dual_paraboloid(faces: np.ndarray, padding: int, size: int, sub: int = 1) -> np.ndarray:
    """Cube faces ``[6, S, S, C]`` float32 from dual-paraboloid images ``[2, M, M, C]``.

    Each texel averages ``sub x sub`` stratified sub-samples weighted by the cube's solid angle
    per unit area ``(1 + sc^2 + tc^2)^(-3/2)``, each a bilinear read by direction (one compiled
    pass, rows in parallel): front face for ``y >= 0``, at pixel
    ``((x / (1 + |y|) + 1) N / 2 - 1/2 + padding, (z / (1 + |y|) + 1) N / 2 - 1/2 + padding)``
    clamped to the face, ``N = M - 2 padding``.
    """
    data = np.ascontiguousarray(faces, dtype=np.float64)
    out = np.empty((6, size, size, data.shape[-1]))
    native.load("cube").from_dual_paraboloid(
        data, int(padding), int(size), int(sub), gl_basis(), out
    )
    return np.ascontiguousarray(out, dtype=np.float32)
