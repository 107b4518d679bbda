"""Float64 brute-force ground truth over a probe's *source* texels: the oracle of every chain.

Every estimate satbake writes (chain levels, irradiance) is checked against these sums, evaluated
in float64 over every texel of the probe as it was read (``Probe.pixels``), never over the faces:

* prefiltered radiance for a lobe ``w(R . l)`` (GGX split sum or Phong,
  :mod:`satbake.prefilter.lobes`)::

      L_pre(R) = sum_t w(R . d_t) L_t Omega_t / sum_t w(R . d_t) Omega_t

  which is ``conventions.md`` section 5 with the integral replaced by the source texels' midpoint
  rule (texel-centre direction ``d_t``, exact texel solid angle ``Omega_t``, radiance ``L_t``).  The
  same quadrature in numerator and denominator makes a constant probe come back exactly;
* irradiance ``E(N) = sum_t max(N . d_t, 0) L_t Omega_t`` (W m^-2 sr^0 units of the probe times
  steradians; outputs report ``E / pi``);
* the footprint average of an output texel (level r = 0, where the lobe is a delta): the
  solid-angle-weighted mean of ``Probe.lookup`` over the texel, ``k x k`` stratified sub-samples.

Texel directions and solid angles (world frame, after the probe's ``rotate`` / ``flip_x``):
equirect from ``conventions.md`` section 2 (row band ``dphi (cos theta0 - cos theta1)``, exact),
cube layouts from :mod:`satbake.geometry.projections` (exact corner formula).  Disc maps (angular,
mirror ball) are resampled once to an equirect grid of twice their angular resolution by
``Probe.lookup``
(documented approximation: bilinear, not their own texels).

The sums run compiled (parallel over queries, float64 throughout, one fixed summation order per
query, so results are deterministic for any thread count).  Cost: ``queries x texels`` kernel
evaluations, about 1 ns each per core: 1000 queries over a 1024 x 512 probe take ~0.3 s on 2 cores.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from satbake import native
from satbake.geometry import paraboloid as pb
from satbake.geometry import projections as proj
from satbake.prefilter.lobes import KIND_COSINE, Lobe, lobe_sums

if TYPE_CHECKING:
    from satbake.source.probe import Probe

__all__ = [
    "DirectionLookup",
    "PixelReader",
    "SourceProbe",
    "SourceTexels",
    "footprint_average",
    "irradiance",
    "prefiltered",
    "source_texels",
]

_QUERY_CHUNK = 4096  # queries per compiled call


class DirectionLookup(Protocol):
    """Radiance by world direction: a :class:`~satbake.source.probe.Probe` or a
    :class:`PixelReader`."""

    def lookup(self, dirs: np.ndarray) -> np.ndarray: ...


class SourceProbe(DirectionLookup, Protocol):
    """What :func:`source_texels` reads of a probe: a :class:`~satbake.source.probe.Probe`, or
    an array probe of the tests."""

    @property
    def projection(self) -> str: ...

    @property
    def pixels(self) -> np.ndarray: ...

    @property
    def rotate_deg(self) -> float: ...

    @property
    def flip_x(self) -> bool: ...


@dataclass(frozen=True)
class SourceTexels:
    """The probe's texels as a point set: world directions, solid angles (sr), radiance.

    ``dirs`` float64 ``[T, 3]`` unit vectors, ``solid_angle`` float64 ``[T]`` (sums to 4 pi up to
    rounding), ``radiance`` float64 ``[T, 3]``.
    """

    dirs: np.ndarray
    solid_angle: np.ndarray
    radiance: np.ndarray

    @property
    def count(self) -> int:
        return int(self.solid_angle.shape[0])

    def mean_radiance(self) -> np.ndarray:
        """Solid-angle-weighted mean radiance over the sphere, float64 ``[3]``."""
        return np.asarray(self.solid_angle @ self.radiance / self.solid_angle.sum())

    def subset(self, mask: np.ndarray) -> SourceTexels:
        return SourceTexels(self.dirs[mask], self.solid_angle[mask], self.radiance[mask])


def equirect_texels(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Texel-centre directions ``[H * W, 3]`` and exact solid angles ``[H * W]`` (row-major).

    Centre of (column i, row j): u = (i + 1/2) / W, v = (j + 1/2) / H, theta = pi v,
    phi = 2 pi (u - 1/2); row band solid angle ``(2 pi / W) (cos theta_j - cos theta_(j+1))``.
    """
    j, i = np.meshgrid(np.arange(height) + 0.5, np.arange(width) + 0.5, indexing="ij")
    dirs = proj.equirect_to_dir(i, j, width, height).reshape(-1, 3)
    cos_edges = np.cos(np.pi * np.arange(height + 1) / height)
    band = (cos_edges[:-1] - cos_edges[1:]) * (2.0 * np.pi / width)
    return dirs, np.repeat(band, width)


def _world_from_source(probe: SourceProbe) -> np.ndarray:
    """Matrix taking source directions to world directions (inverse of the probe's lookup map).

    ``Probe.lookup`` mirrors (``flip_x``) and then turns ``rotate_deg`` about +Y: it reads the
    source at ``F R_y(-rotate) d``; the inverse of that orthogonal map is its transpose.
    """
    angle = math.radians(float(probe.rotate_deg))
    c, s = math.cos(angle), math.sin(angle)
    unrotate = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])
    flip = np.diag([-1.0 if probe.flip_x else 1.0, 1.0, 1.0])
    return np.asarray((flip @ unrotate).T)


def source_texels(probe: SourceProbe) -> SourceTexels:
    """The texels of a probe (:class:`SourceProbe`) as a point set.

    Cube layouts: faces ``[6, S, S, 3]`` in GL order, texel centres at ``(i + 1/2, j + 1/2)``.
    """
    projection = probe.projection
    pixels = np.asarray(probe.pixels)
    if projection == "equirect":
        height, width = pixels.shape[:2]
        dirs, omega = equirect_texels(height, width)
        radiance = pixels.reshape(-1, 3).astype(np.float64)
    elif pixels.ndim == 4:  # cube layouts: GL faces
        size = pixels.shape[1]
        face, j, i = np.meshgrid(np.arange(6), np.arange(size), np.arange(size), indexing="ij")
        dirs = proj.cube_to_dir(face, i + 0.5, j + 0.5, size).reshape(-1, 3)
        omega = np.tile(proj.cube_texel_solid_angles(size).ravel(), 6)
        radiance = pixels.reshape(-1, 3).astype(np.float64)
    else:  # disc maps: resample to an equirect grid twice as fine as the map's own texels
        lookup = probe.lookup
        height = int(min(4096, max(64, 2 * pixels.shape[0])))
        dirs, omega = equirect_texels(height, 2 * height)
        radiance = np.asarray(lookup(dirs), dtype=np.float64)
        return SourceTexels(dirs, omega, radiance)  # lookup already works in world directions
    world = _world_from_source(probe)
    return SourceTexels(np.ascontiguousarray(dirs @ world.T), omega, radiance)


def lobe_weight(kind: int, param: float, c: float) -> float:
    """Unnormalised lobe weight per unit solid angle at cos(angle to the lobe axis) ``c``.

    The compiled kernels' own definition (``native/lobes.hpp``), one value at a time::

        0 if c <= 0;  GGX: c / (0.5 (1 + c) (alpha^2 - 1) + 1)^2;  Phong: c^n;  cosine: c
    """
    return float(native.load("groundtruth").lobe_weight(int(kind), float(param), float(c)))


def _sums(source: SourceTexels, queries: np.ndarray, kind: int, param: float) -> np.ndarray:
    """``[sum_t w L_t Omega_t, sum_t w Omega_t]`` ``[Q, 4]`` at unit lobe axes ``queries``."""
    q = np.asarray(queries, dtype=np.float64).reshape(-1, 3)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    weighted = np.ascontiguousarray(source.radiance * source.solid_angle[:, None])
    out = np.empty((q.shape[0], 4))
    for start in range(0, q.shape[0], _QUERY_CHUNK):
        chunk = slice(start, start + _QUERY_CHUNK)
        out[chunk] = lobe_sums(q[chunk], source.dirs, weighted, kind, param, source.solid_angle)
    return out


def prefiltered(source: SourceTexels, dirs: np.ndarray, lobe: Lobe) -> np.ndarray:
    """Prefiltered radiance ``[..., 3]`` float64 at lobe axes ``dirs [..., 3]`` (see module)."""
    dirs = np.asarray(dirs, dtype=np.float64)
    sums = _sums(source, dirs, int(lobe.kind_code), float(lobe.parameter))
    with np.errstate(invalid="ignore", divide="ignore"):
        value = sums[:, :3] / sums[:, 3:4]
    return np.asarray(value.reshape(dirs.shape))


def irradiance(source: SourceTexels, normals: np.ndarray) -> np.ndarray:
    """Irradiance ``E(N)`` ``[..., 3]`` float64 (divide by pi for albedo-1 radiance)."""
    normals = np.asarray(normals, dtype=np.float64)
    sums = _sums(source, normals, KIND_COSINE, 1.0)
    return np.asarray(sums[:, :3].reshape(normals.shape))


class PixelReader:
    """An equirect probe read as exact footprints define it (:mod:`satbake.source.resample`): every
    direction gets the pixel that contains it, nothing interpolated; the probe's rotation and
    mirror as :meth:`satbake.source.probe.Probe.lookup` applies them.  Pass it to
    :func:`footprint_average` for the reference of an exactly resampled texel."""

    def __init__(self, probe: Probe) -> None:
        self.pixels = np.asarray(probe.pixels, dtype=np.float64)
        self.to_source = probe.world_to_source

    def lookup(self, dirs: np.ndarray) -> np.ndarray:
        d = np.asarray(dirs, dtype=np.float64)
        if self.to_source is not None:
            d = d @ np.asarray(self.to_source).T
        height, width = self.pixels.shape[:2]
        u = np.arctan2(d[..., 0], -d[..., 2]) / (2.0 * np.pi) + 0.5
        column = np.floor(u * width).astype(np.int64) % width
        theta = np.arccos(np.clip(d[..., 1], -1.0, 1.0))
        row = np.clip(np.floor(theta * height / np.pi).astype(np.int64), 0, height - 1)
        return np.asarray(self.pixels[row, column])


def footprint_average(
    lookup: DirectionLookup,
    face: int,
    s: np.ndarray,
    t: np.ndarray,
    texel: float,
    samples: int = 12,
) -> np.ndarray:
    """Solid-angle-weighted mean of ``lookup(dirs)`` over dual-paraboloid texels ``[..., 3]``.

    ``(s, t)`` are texel centres on ``face``, ``texel`` the texel side in (s, t) units (2 / N);
    ``samples x samples`` stratified sub-samples weighted by J (the definition of a face texel).
    """
    s = np.asarray(s, dtype=np.float64).reshape(-1)
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    sub = ((np.arange(samples) + 0.5) / samples - 0.5) * texel
    ss = s[:, None, None] + sub[None, None, :]
    tt = t[:, None, None] + sub[None, :, None]
    ss, tt = np.broadcast_arrays(ss, tt)
    weight = pb.solid_angle_density(ss, tt)
    radiance = np.asarray(lookup.lookup(pb.face_to_dir(face, ss, tt)))
    total = np.einsum("qab,qabc->qc", weight, radiance)
    return np.asarray(total / weight.sum(axis=(1, 2))[:, None])
