"""A probe resampled into a bake's faces: two padded dual-paraboloid faces, or six cube faces.

Every texel (padding included) is the solid-angle-weighted mean of the source over the texel's
footprint: exactly for an equirect probe (:mod:`satbake.source.resample`, exact footprints),
otherwise estimated by ``k x k`` stratified sub-samples weighted by the solid-angle density; the
geometry of both face kinds is :mod:`satbake.geometry`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from satbake.geometry import cube
from satbake.geometry import paraboloid as pb
from satbake.geometry import projections as proj
from satbake.settings import padding_for
from satbake.source import resample

__all__ = [
    "Faces",
    "RadianceSource",
    "choose_supersample",
    "supersample_for",
    "to_cube",
    "to_dual_paraboloid",
]


class RadianceSource(Protocol):
    """Anything that returns radiance for world directions (a
    :class:`~satbake.source.probe.Probe`)."""

    def lookup(self, dirs: np.ndarray) -> np.ndarray: ...

    @property
    def texel_angle(self) -> float: ...


@dataclass(frozen=True)
class Faces:
    """Two padded dual-paraboloid faces: ``data`` float32 ``[2, M, M, 3]`` (front, back)."""

    data: np.ndarray
    size: int
    padding: int
    supersample: int = 1  # sub-samples per texel axis; 0 for exact footprints
    resampling: str = (
        "supersampled"  # or "exact-footprints" (equirect sources: satbake.source.resample)
    )

    @property
    def front(self) -> np.ndarray:
        return self.data[pb.FRONT]

    @property
    def back(self) -> np.ndarray:
        return self.data[pb.BACK]

    @property
    def texels(self) -> int:
        """Padded side M = N + 2P."""
        return self.size + 2 * self.padding

    def mean_radiance(self) -> np.ndarray:
        """Solid-angle-weighted mean radiance of the sphere from the two unit discs, float64 [3]."""
        weights = pb.disc_solid_angles(self.size, self.padding)
        total = sum(
            np.einsum("ji,jic->c", weights, self.data[f].astype(np.float64)) for f in (0, 1)
        )
        return np.asarray(total) / (4.0 * math.pi)


OUTPUT_SPACING = 0.5  # sub-samples of an output texel: at most half a source texel apart
WORKING_SPACING = 1.0  # of working faces that are box-downsampled again (satbake.prefilter.chain)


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
    :mod:`satbake.source.resample`); otherwise estimated by ``supersample^2`` stratified sub-samples
    weighted by J.  ``padding`` defaults to the pad order-3 kernels of width N / 8 need.
    """
    if size < 4:
        raise ValueError(f"face size must be >= 4 texels, not {size}")
    pad = padding_for(3, max(1, size // 8)) if padding is None else int(padding)
    k = choose_supersample(probe, size) if supersample is None else int(supersample)
    if resample.supports(probe):
        faces = resample.dual_paraboloid(probe, size, pad, k, pb.coordinates(size, pad))
        if resample.exact(probe):
            return Faces(faces, size, pad, 0, "exact-footprints")
        return Faces(faces, size, pad, k)
    c = pb.coordinates(size, pad)
    m = c.size
    sub = ((np.arange(k) + 0.5) / k - 0.5) * (2.0 / size)
    grid_t, grid_s = np.meshgrid(sub, sub, indexing="ij")
    sub_s, sub_t = grid_s.ravel(), grid_t.ravel()
    out = np.empty((2, m, m, 3), dtype=np.float32)
    jj, ii = np.divmod(np.arange(m * m), m)
    for face in (pb.FRONT, pb.BACK):
        flat = out[face].reshape(-1, 3)
        for start in range(0, m * m, chunk_texels):
            sel = slice(start, start + chunk_texels)
            s = c[ii[sel], None] + sub_s[None, :]
            t = c[jj[sel], None] + sub_t[None, :]
            weight = pb.solid_angle_density(s, t)
            radiance = probe.lookup(pb.face_to_dir(face, s, t))
            flat[sel] = np.einsum("ts,tsc->tc", weight, radiance) / weight.sum(axis=1)[:, None]
    return Faces(out, size, pad, k)


def to_cube(source: RadianceSource, size: int, max_sub: int = 4) -> np.ndarray:
    """Cube faces ``[6, S, S, 3]`` float32: each texel the solid-angle-weighted mean of the
    source over its footprint (the cube's level 0): exact for an equirect probe
    (:mod:`satbake.source.resample`), otherwise ``k x k`` stratified ``source.lookup`` sub-samples.

    ``k`` = :func:`supersample_for` of the face-centre texel (2 / S radians),
    capped at ``max_sub`` for speed.
    """
    k = supersample_for(2.0 / size, source.texel_angle, max_sub)
    if resample.supports(source):
        return resample.cube(source, size, k, cube.gl_basis())
    offsets = (np.arange(k) + 0.5) / k
    oy, ox = np.meshgrid(offsets, offsets, indexing="ij")
    out = np.empty((6, size, size, 3), dtype=np.float32)
    j, i = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
    for f in range(6):
        for row0 in range(0, size, 32):  # bounded temporaries
            jj, ii = j[row0 : row0 + 32], i[row0 : row0 + 32]
            x = ii[..., None] + ox.ravel()
            y = jj[..., None] + oy.ravel()
            u, v = 2.0 * x / size - 1.0, 2.0 * y / size - 1.0
            weight = (1.0 + u * u + v * v) ** -1.5
            values = np.asarray(source.lookup(proj.cube_to_dir(f, x, y, size)))
            total = np.einsum("abk,abkc->abc", weight, values) / weight.sum(axis=-1)[..., None]
            out[f, row0 : row0 + 32] = total
    return out
