"""Dual-paraboloid faces about the Y axis: geometry, solid angles, and resampling a probe into them.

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
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from satbake.settings import padding_for  # the padding rule; re-exported here

FRONT, BACK = 0, 1
FACE_NAMES = ("front", "back")


class RadianceSource(Protocol):
    """Anything that returns radiance for world directions (a :class:`satbake.probe.Probe`)."""

    def lookup(self, dirs: np.ndarray) -> np.ndarray: ...

    @property
    def texel_angle(self) -> float: ...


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


@dataclass(frozen=True)
class Faces:
    """Two padded dual-paraboloid faces: ``data`` float32 ``[2, M, M, 3]`` (front, back)."""

    data: np.ndarray
    size: int
    padding: int
    supersample: int = 1  # sub-samples per texel axis; 0 for exact footprints
    resampling: str = "supersampled"  # or "exact-footprints" (equirect sources: satbake.resample)

    @property
    def front(self) -> np.ndarray:
        return self.data[FRONT]

    @property
    def back(self) -> np.ndarray:
        return self.data[BACK]

    @property
    def texels(self) -> int:
        """Padded side M = N + 2P."""
        return self.size + 2 * self.padding

    def mean_radiance(self) -> np.ndarray:
        """Solid-angle-weighted mean radiance of the sphere from the two unit discs, float64 [3]."""
        weights = disc_solid_angles(self.size, self.padding)
        total = sum(
            np.einsum("ji,jic->c", weights, self.data[f].astype(np.float64)) for f in (0, 1)
        )
        return np.asarray(total) / (4.0 * math.pi)


OUTPUT_SPACING = 0.5  # sub-samples of an output texel: at most half a source texel apart
WORKING_SPACING = 1.0  # of working faces that are box-downsampled again (satbake.chain)


def supersample_for(
    texel: float, source_texel: float, cap: int = 16, spacing: float = OUTPUT_SPACING
) -> int:
    """Sub-samples per texel axis for a texel of angular size ``texel`` (radians) over a source
    whose texels are ``source_texel`` across.

    Magnification (``texel <= source_texel``): 1, the bilinear interpolant at the texel centre —
    which *is* its footprint average wherever the footprint stays inside one source texel cell
    (a bilinear function's mean over a centred square is its centre value), as texture hardware
    does.  Minification: ``ceil(texel / (spacing x source_texel))`` in [2, cap], sub-samples at
    most ``spacing`` source texels apart.  Output texels use half a texel: against the 12 x 12
    footprint average ``satbake verify`` checks level 0 with, a 1024 x 512 probe's 512-texel
    faces (1.27x minification) are off by 0.14 % mean at k = 3 and 0.31 % at k = 2 (one texel
    apart; 0.07 % at 4).  Working faces that are averaged down again use one texel
    (:data:`WORKING_SPACING`): their tents still sum to about one over every source texel, so
    each texel's energy reaches the face whatever its phase.
    """
    ratio = texel / max(source_texel, 1e-9)
    if ratio <= 1.0:
        return 1
    return int(min(cap, max(2, math.ceil(ratio / spacing - 1e-9))))


def choose_supersample(source: RadianceSource, size: int, spacing: float = OUTPUT_SPACING) -> int:
    """:func:`supersample_for` of the face-centre texel (``4 / N`` radians, the widest anywhere);
    capped at 16 — beyond it a source is many times sharper than the face and is averaged by 256
    stratified sub-samples per texel."""
    return supersample_for(4.0 / size, source.texel_angle, spacing=spacing)


def to_dual_paraboloid(
    probe: RadianceSource,
    size: int,
    padding: int | None = None,
    supersample: int | None = None,
    chunk_texels: int = 1 << 15,
) -> Faces:
    """Resample a probe into two padded faces, antialiased and energy conserving.

    Every texel (padding included) is the solid-angle-weighted average of the source over its
    footprint: exactly, for an equirect probe (its pixels as constant rectangles,
    :mod:`satbake.resample`); otherwise estimated by ``supersample^2`` stratified sub-samples
    weighted by J.  ``padding`` defaults to the pad order-3 kernels of width N / 8 need.
    """
    if size < 4:
        raise ValueError(f"face size must be >= 4 texels, not {size}")
    pad = padding_for(3, max(1, size // 8)) if padding is None else int(padding)
    k = choose_supersample(probe, size) if supersample is None else int(supersample)
    from satbake import resample  # compiled: equirect (exact footprints) and cube sources

    if resample.supports(probe):
        faces = resample.dual_paraboloid(probe, size, pad, k, coordinates(size, pad))
        if resample.exact(probe):
            return Faces(faces, size, pad, 0, "exact-footprints")
        return Faces(faces, size, pad, k)
    c = coordinates(size, pad)
    m = c.size
    sub = ((np.arange(k) + 0.5) / k - 0.5) * (2.0 / size)
    grid_t, grid_s = np.meshgrid(sub, sub, indexing="ij")
    sub_s, sub_t = grid_s.ravel(), grid_t.ravel()
    out = np.empty((2, m, m, 3), dtype=np.float32)
    jj, ii = np.divmod(np.arange(m * m), m)
    for face in (FRONT, BACK):
        flat = out[face].reshape(-1, 3)
        for start in range(0, m * m, chunk_texels):
            sel = slice(start, start + chunk_texels)
            s = c[ii[sel], None] + sub_s[None, :]
            t = c[jj[sel], None] + sub_t[None, :]
            weight = solid_angle_density(s, t)
            radiance = probe.lookup(face_to_dir(face, s, t))
            flat[sel] = np.einsum("ts,tsc->tc", weight, radiance) / weight.sum(axis=1)[:, None]
    return Faces(out, size, pad, k)
